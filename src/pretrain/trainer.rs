//! The pretraining loop: the classifier ([`SwinClassifier`]) on ImageNet folders, AdamW with
//! Swin's per-step schedule, top-1 / top-5 on `val` at every epoch end, and the run folder
//! of `train` ([`RunDir`]: lock, `options.json`, `log.jsonl`, atomic checkpoints with the
//! optimiser state and position, pruning, exact resume).
//!
//! Everything random is derived from the seed and the position (epoch order from (seed,
//! epoch), augmentation from (seed, epoch, slot), stochastic depth from (seed, step)), so
//! `--resume` continues exactly.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use burn::module::{Module, ModuleVisitor, Param, ParamGroup, ParamId};
use burn::optim::{AdamWConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::{Device, Tensor, TensorData};

use super::options::PretrainOptions;
use crate::data::imagefolder::{ImageFolder, LabeledImage, open_splits};
use crate::data::loader::Loader;
use crate::loss::classification::{cross_entropy, top_k_hits};
use crate::model::classifier::SwinClassifier;
use crate::model::network::{Encoder, Networks};
use crate::train::batch::{epoch_batches, mix, scalar};
use crate::train::run_dir::{Input, Position, RunDir, RunLog};
use crate::train::run_loop::{
    EpochEnd, EpochLoop, Progress, advance, check_loss, lock_run, nothing_to_do, prepare_run, resumes_from_checkpoint,
    run_epochs,
};
use crate::train::trainer::{MessageHook, StepHook, StepInfo, signal_name};

/// The top-1 / top-5 accuracy (in %) and mean cross-entropy (no smoothing) on `val`.
#[derive(Clone, Debug, serde::Serialize)]
pub struct ClassValidation {
    pub loss: f64,
    pub top1: f64,
    pub top5: f64,
    pub samples: usize,
}

/// How a run ended.
#[derive(Clone, Debug, serde::Serialize)]
pub struct PretrainSummary {
    pub position: Position,
    pub last_loss: Option<f64>,
    pub last_val: Option<ClassValidation>,
    pub stopped_early: bool,
}

/// Trains a new pretraining run in `run` or continues the one there.
pub struct Pretrainer {
    pub opts: PretrainOptions,
    pub run: RunDir,
    /// The training device (with autodiff).
    pub device: Device,
    pub on_step: Option<StepHook>,
    pub on_message: Option<MessageHook>,
    /// A new run may replace what its folder holds (otherwise a non-empty folder is refused).
    pub overwrite: bool,
    /// Set to a signal number to stop at the next step with a checkpoint.
    pub stop: Option<Arc<AtomicUsize>>,
}

/// A batch on the device: images `[B, 3, size, size]` (normalised) and their labels.
struct Batch {
    images: Tensor<4>,
    labels: Vec<usize>,
}

pub struct RunState {
    net: SwinClassifier,
    optim: ModuleOptimizer,
    pos: Position,
    log: RunLog,
    per_epoch: usize,
    total_steps: usize,
    start: Instant,
    base_seconds: f64,
    last_loss: Option<f64>,
    last_val: Option<ClassValidation>,
    last_good: Option<PathBuf>,
    checkpointed: Option<usize>,
    /// The depth networks `encoder.safetensors` is written from (their encoder replaced by
    /// the classifier's at each save).
    export: Networks,
}

impl Pretrainer {
    pub fn new(opts: PretrainOptions, run: RunDir, device: Device) -> Self {
        Self { opts, run, device, on_step: None, on_message: None, overwrite: false, stop: None }
    }

    fn message(&mut self, m: &str) {
        if let Some(f) = self.on_message.as_mut() {
            f(m);
        }
    }

    /// Runs (or resumes) pretraining until the epochs, `steps` or `max_minutes` are done,
    /// under the run folder's lock. A sample that cannot be read mid-run, or a stop request,
    /// ends the run with a checkpoint at the current step and an error naming the cause; a
    /// non-finite loss or weights end it without one.
    pub fn run(&mut self, resume: bool) -> Result<PretrainSummary> {
        self.opts.check()?;
        let inputs = [Input { option: "--data-path", path: &self.opts.data_path }];
        let _lock = lock_run(&self.run, resume, self.overwrite, &inputs)?;
        let (train, val) = open_splits(&self.opts.data_path)?;
        anyhow::ensure!(
            train.len() >= self.opts.batch_size,
            "{}: {} images, fewer than one batch of {}",
            train.dir.display(),
            train.len(),
            self.opts.batch_size
        );
        let run = RunDir(self.run.0.clone());
        prepare_run(&run, resume, self.overwrite, &mut |m| self.message(m))?;
        let (train, val) = (Arc::new(train), Arc::new(val));
        let mut state = self.start(resume, &train)?;
        if nothing_to_do(self, &state) {
            let p = state.pos;
            return Ok(PretrainSummary { position: p, last_loss: None, last_val: None, stopped_early: false });
        }
        let stopped_early = run_epochs(self, &mut state, &(train, val), &run)?;
        self.run.plot_losses()?;
        let RunState { pos, last_loss, last_val, .. } = state;
        Ok(PretrainSummary { position: pos, last_loss, last_val, stopped_early })
    }

    /// A checkpoint at the current position (every tensor checked finite first) and
    /// `encoder.safetensors`, then old checkpoints pruned.
    fn checkpoint(&mut self, state: &mut RunState) -> Result<PathBuf> {
        if !crate::model::all_finite(&state.net) {
            bail!(
                "non-finite weights after step {}: no checkpoint written. Last good checkpoint: {}",
                state.pos.step.saturating_sub(1),
                state.last_good.as_ref().map_or("none".into(), |p| p.display().to_string())
            );
        }
        state.export.depth.encoder = Encoder::Swin(state.net.encoder.valid());
        let config = self.opts.export_config();
        crate::weights::save_parts(&self.run.encoder(), &state.export, &config, &["depth.encoder."])?;
        let dir = self.run.save_checkpoint(&state.net, &state.optim, &state.pos)?;
        self.run.prune(self.opts.keep_checkpoints)?;
        (state.last_good, state.checkpointed) = (Some(dir.clone()), Some(state.pos.step));
        Ok(dir)
    }

    /// A new run (seeded initialisation, `options.json`, `classes.txt`, a fresh log) or the
    /// run folder's newest checkpoint (whose classes must be the data's). A resumed run that
    /// has no checkpoint yet starts again from step 0 with its stored options.
    fn start(&mut self, resume: bool, train: &ImageFolder) -> Result<RunState> {
        let cpu = Device::flex().autodiff();
        cpu.seed(mix(self.opts.seed, 0x1417));
        let mut net = SwinClassifier::new(&self.opts.swin, train.classes.len(), &cpu);
        let run = RunDir(self.run.0.clone());
        let from_checkpoint = resumes_from_checkpoint(&run, resume, &mut |m| self.message(m))?;
        if !from_checkpoint {
            crate::model::materialize(&net);
        }
        let export = self.opts.export_config().init(&Device::flex())?;
        if !crate::ops::kernel_runs(&self.device) {
            net = net.fork(&self.device);
        }
        let classes = train.classes.join("\n") + "\n";
        let mut optim = adamw(&self.opts, &net);
        let mut pos = Position::default();
        if from_checkpoint {
            let path = self.run.classes();
            let saved = std::fs::read_to_string(&path).with_context(|| format!("cannot read {}", path.display()))?;
            anyhow::ensure!(
                saved == classes,
                "{}: the classes of {} differ from those the run was started with ({})",
                self.opts.data_path.display(),
                train.dir.display(),
                path.display()
            );
            let opts = self.opts.clone();
            let load = |dir: &std::path::Path| {
                let fresh = adamw(&opts, &net);
                RunDir::load_checkpoint(dir, &mut net, fresh)
            };
            let point = run.resume_point(load, &mut |m| self.message(m))?;
            let (p, dir, o) =
                point.with_context(|| format!("{}: no checkpoint to resume from", self.run.0.display()))?;
            (pos, optim) = (p, o);
            self.message(&format!("resuming from {} (epoch {}, step {})", dir.display(), pos.epoch, pos.step));
        } else {
            if !resume {
                let options = serde_json::to_string_pretty(&self.opts)?;
                crate::io::write_bytes_atomic(&self.run.options(), options.as_bytes())?;
            }
            crate::io::write_bytes_atomic(&self.run.classes(), classes.as_bytes())?;
        }
        let (log, notes) = RunLog::open(&self.run, from_checkpoint.then_some(&pos))?;
        for note in notes {
            self.message(&note);
        }
        let per_epoch = train.len() / self.opts.batch_size;
        let all = per_epoch * self.opts.epochs;
        Ok(RunState {
            net,
            optim,
            base_seconds: pos.seconds,
            pos,
            log,
            per_epoch,
            total_steps: self.opts.steps.map_or(all, |s| s.min(all)),
            start: Instant::now(),
            last_loss: None,
            last_val: None,
            checkpointed: from_checkpoint.then_some(pos.step),
            last_good: self.run.latest_checkpoint()?.map(|(_, p)| p),
            export,
        })
    }

    /// The rest of the current epoch: each step after checking the budget and the stop flag.
    fn epoch(&mut self, state: &mut RunState, train: &Arc<ImageFolder>) -> Result<EpochEnd> {
        let opts = self.opts.clone();
        let batches = epoch_batches(train.len(), opts.batch_size, opts.seed, state.pos.epoch, true);
        let remaining: Vec<_> = batches.into_iter().skip(state.pos.batch).collect();
        let loader = batch_loader(train.clone(), remaining, &opts, &self.device)?;
        for batch in loader {
            if let Some(signal) = self.stop.as_ref().map(|s| s.load(Ordering::SeqCst)).filter(|&s| s != 0) {
                return Ok(EpochEnd::Interrupted(format!("stop requested by {}", signal_name(signal))));
            }
            if opts.out_of_budget(state.pos.step, state.pos.seconds) {
                return Ok(EpochEnd::Budget);
            }
            let batch = match batch {
                Ok(b) => b,
                Err(e) => return Ok(EpochEnd::Interrupted(format!("{e:#}"))),
            };
            self.step(state, &batch)?;
            if opts.checkpoint_every.is_some_and(|n| state.pos.step.is_multiple_of(n.max(1))) {
                let dir = self.checkpoint(state)?;
                self.message(&format!("step {}: checkpoint {}", state.pos.step, dir.display()));
            }
        }
        Ok(EpochEnd::Completed)
    }

    /// One AdamW step on one batch (gradients clipped to the global norm first), logged every
    /// `log_every` steps.
    fn step(&mut self, state: &mut RunState, batch: &Batch) -> Result<()> {
        let opts = &self.opts;
        let t0 = Instant::now();
        let lr = opts.learning_rate(state.pos.step, state.per_epoch);
        crate::device::seed(&self.device, mix(opts.seed ^ 0xD0D0, state.pos.step as u64));
        let logits = state.net.forward(batch.images.clone());
        let loss = cross_entropy(logits, &batch.labels, opts.label_smoothing);
        let mut grads = GradientsParams::from_grads(loss.backward(), &state.net);
        let grad_norm = opts.clip_grad.map(|max| clip_grad_norm(&state.net, &mut grads, max));
        state.net = state.optim.step(lr, state.net.clone(), grads);
        let value = scalar(loss);
        check_loss(value, &state.pos, state.last_good.as_ref())?;
        let ips = batch.labels.len() as f64 / t0.elapsed().as_secs_f64();
        advance(&mut state.pos, state.base_seconds, state.start);
        let pos = &state.pos;
        state.last_loss = Some(value);
        if (pos.step - 1).is_multiple_of(opts.log_every.max(1)) {
            let record = serde_json::json!({"kind": "train", "step": pos.step - 1, "epoch": pos.epoch,
                "loss": value, "lr": lr, "grad_norm": grad_norm, "images_per_s": ips, "seconds": pos.seconds});
            state.log.record(&record)?;
        }
        if let Some(f) = self.on_step.as_mut() {
            f(&StepInfo { position: &state.pos, total_steps: state.total_steps, loss: value, images_per_s: ips });
        }
        Ok(())
    }

    /// The end of an epoch: top-1 / top-5 on `val`, logged and reported, then a checkpoint.
    fn end_epoch(&mut self, state: &mut RunState, val: &Arc<ImageFolder>) -> Result<()> {
        state.pos.epoch += 1;
        state.pos.batch = 0;
        let (step, epoch) = (state.pos.step, state.pos.epoch - 1);
        let r = validate(&state.net.valid(), val, &self.opts, &self.device.clone().without_autodiff())?;
        let record = serde_json::json!({"kind": "val", "step": step, "epoch": epoch, "loss": r.loss,
            "top1": r.top1, "top5": r.top5, "samples": r.samples});
        state.log.record(&record)?;
        self.message(&format!(
            "epoch {epoch} validation: top-1 {:.2}%, top-5 {:.2}%, loss {:.4} ({} images)",
            r.top1, r.top5, r.loss, r.samples
        ));
        state.last_val = Some(r);
        self.checkpoint(state)?;
        let _ = self.run.plot_losses();
        Ok(())
    }
}

impl EpochLoop for Pretrainer {
    type State = RunState;
    type Data = (Arc<ImageFolder>, Arc<ImageFolder>);

    fn progress(s: &RunState) -> Progress {
        Progress { pos: s.pos, checkpointed: s.checkpointed, last_good: s.last_good.clone() }
    }

    fn epochs(&self) -> usize {
        self.opts.epochs
    }

    fn out_of_budget(&self, step: usize, seconds: f64) -> bool {
        self.opts.out_of_budget(step, seconds)
    }

    fn epoch(&mut self, state: &mut RunState, data: &Self::Data) -> Result<EpochEnd> {
        Pretrainer::epoch(self, state, &data.0)
    }

    fn end_epoch(&mut self, state: &mut RunState, data: &Self::Data) -> Result<()> {
        Pretrainer::end_epoch(self, state, &data.1)
    }

    fn checkpoint(&mut self, state: &mut RunState) -> Result<PathBuf> {
        Pretrainer::checkpoint(self, state)
    }

    fn message(&mut self, m: &str) {
        Pretrainer::message(self, m)
    }
}

/// Batches decoded and transformed on the loader's threads, then stacked on `device`.
fn batch_loader(
    data: Arc<ImageFolder>,
    batches: Vec<Vec<(usize, Option<u64>)>>,
    opts: &PretrainOptions,
    device: &Device,
) -> Result<Loader<Batch>> {
    let (size, device) = (opts.size, device.clone());
    let collate = move |samples: Vec<LabeledImage>| {
        let b = samples.len();
        let labels = samples.iter().map(|s| s.label).collect();
        let data: Vec<f32> = samples.into_iter().flat_map(|s| s.data).collect();
        Batch { images: Tensor::from_data(TensorData::new(data, [b, 3, size, size]), &device), labels }
    };
    Loader::spawn_with(move |i, seed| data.load(i, seed, size), batches, opts.num_workers, 2, collate)
}

/// Top-1 / top-5 and the plain cross-entropy of `net` on `val` (at most `val_samples`
/// images, evenly spaced), in batches of `batch_size` on the inference `device`.
pub fn validate(
    net: &SwinClassifier,
    val: &Arc<ImageFolder>,
    opts: &PretrainOptions,
    device: &Device,
) -> Result<ClassValidation> {
    let n = opts.val_samples.map_or(val.len(), |m| m.min(val.len()));
    let indices: Vec<(usize, Option<u64>)> = (0..n).map(|i| (i * val.len() / n, None)).collect();
    let batches: Vec<_> = indices.chunks(opts.batch_size).map(<[_]>::to_vec).collect();
    let (mut loss, mut hits) = (0.0, [0usize; 2]);
    for batch in batch_loader(val.clone(), batches, opts, device)? {
        let batch = batch?;
        let logits = net.forward(batch.images);
        let b = batch.labels.len();
        loss += scalar(cross_entropy(logits.clone(), &batch.labels, 0.0)) * b as f64;
        let values = logits.into_data().try_to_vec::<f32>().map_err(|e| anyhow::anyhow!("logits: {e:?}"))?;
        let h = top_k_hits(&values, &batch.labels, &[1, 5]);
        (hits[0], hits[1]) = (hits[0] + h[0], hits[1] + h[1]);
    }
    let pct = |h: usize| 100.0 * h as f64 / n as f64;
    Ok(ClassValidation { loss: loss / n as f64, top1: pct(hits[0]), top5: pct(hits[1]), samples: n })
}

/// AdamW as Swin's recipe (betas 0.9, 0.999, eps 1e-8, `weight_decay`), with no decay on
/// [`no_decay_paths`]; the rate is given per step.
pub fn adamw(opts: &PretrainOptions, net: &SwinClassifier) -> ModuleOptimizer {
    let config = AdamWConfig::new().with_beta_1(0.9).with_beta_2(0.999).with_epsilon(1e-8);
    let decayed = config.clone().with_weight_decay(opts.weight_decay as f32).build();
    let plain = config.with_weight_decay(0.0).build();
    ModuleOptimizer::from(decayed).with_group(ParamGroup::from_paths(no_decay_paths(net)), plain, None)
}

/// The parameters Swin's `set_weight_decay` exempts from weight decay: every 1-D one (biases,
/// LayerNorm scales and shifts) and the relative-position bias tables; as module paths
/// (`encoder.stages.0.blocks.0.attn.bias_table`), as the optimiser matches groups.
pub fn no_decay_paths<M: Module>(module: &M) -> Vec<String> {
    struct Paths {
        path: Vec<String>,
        found: Vec<String>,
    }
    impl ModuleVisitor for Paths {
        fn enter_module(&mut self, name: &str, _: &str) {
            self.path.push(name.to_string());
        }
        fn exit_module(&mut self, _: &str, _: &str) {
            self.path.pop();
        }
        fn visit_float<const D: usize>(&mut self, _: &Param<Tensor<D>>) {
            let path = self.path.join(".");
            if D == 1 || path.ends_with("bias_table") {
                self.found.push(path);
            }
        }
    }
    let mut v = Paths { path: Vec::new(), found: Vec::new() };
    module.visit(&mut v);
    v.found
}

/// `torch.nn.utils.clip_grad_norm_`: scales every gradient of `module` by
/// `max / (norm + 1e-6)` when their global L2 norm exceeds `max`; returns the norm.
pub fn clip_grad_norm<M: Module>(module: &M, grads: &mut GradientsParams, max: f64) -> f64 {
    struct SumSquares<'a> {
        grads: &'a GradientsParams,
        total: Option<Tensor<1>>,
    }
    impl ModuleVisitor for SumSquares<'_> {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            if let Some(g) = self.grads.get::<D>(param.id) {
                let s = g.powi_scalar(2).sum();
                self.total = Some(match self.total.take() {
                    Some(t) => t + s,
                    None => s,
                });
            }
        }
    }
    struct Scale<'a> {
        grads: &'a mut GradientsParams,
        factor: f64,
        ids: Vec<ParamId>,
    }
    impl ModuleVisitor for Scale<'_> {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            if let Some(g) = self.grads.remove::<D>(param.id) {
                self.grads.register(param.id, g.mul_scalar(self.factor));
                self.ids.push(param.id);
            }
        }
    }
    let mut sum = SumSquares { grads, total: None };
    module.visit(&mut sum);
    let Some(total) = sum.total else { return 0.0 };
    let norm = scalar(total).sqrt();
    if norm > max {
        let mut scale = Scale { grads, factor: max / (norm + 1e-6), ids: Vec::new() };
        module.visit(&mut scale);
    }
    norm
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::swin::SwinConfig;

    fn tiny() -> SwinConfig {
        SwinConfig {
            embed_dim: 8,
            depths: vec![1, 1],
            num_heads: vec![1, 2],
            window_size: 2,
            ..SwinConfig::swindepth()
        }
    }

    #[test]
    fn no_decay_covers_biases_norms_and_bias_tables_only() {
        let net = SwinClassifier::new(&tiny(), 3, &Device::flex());
        let paths = no_decay_paths(&net);
        for p in ["head.bias", "encoder.patch_norm.gamma", "encoder.stages.0.blocks.0.attn.bias_table"] {
            assert!(paths.iter().any(|q| q == p), "{p} not in {paths:?}");
        }
        assert!(!paths.iter().any(|q| q.ends_with("weight")), "{paths:?}");
    }

    #[test]
    fn clipping_scales_the_global_norm_to_the_maximum() {
        let dev = Device::flex().autodiff();
        let net = SwinClassifier::new(&tiny(), 3, &dev);
        let x = Tensor::<4>::ones([2, 3, 8, 8], &dev);
        let loss = cross_entropy(net.forward(x), &[0, 2], 0.0).mul_scalar(1000.0);
        let mut grads = GradientsParams::from_grads(loss.backward(), &net);
        let norm = clip_grad_norm(&net, &mut grads, 0.5);
        assert!(norm > 0.5, "{norm}");
        assert!((clip_grad_norm(&net, &mut grads, 1e9) - 0.5).abs() < 1e-4);
    }
}
