//! The self-supervised trainer (Monodepth2's / SwinDepth's `Trainer`): the depth network on
//! the (jittered) target, the pose network on each (source, target) pair in temporal order,
//! the multi-scale view-synthesis objective, Adam with a step learning-rate schedule.
//!
//! Everything random is derived from the seed and the position (epoch order from (seed,
//! epoch), augmentation from (seed, epoch, slot), loss noise and stochastic depth from (seed,
//! step)), so `--resume` continues exactly. A run is: `Trainer::start` (a new run or the
//! newest checkpoint), then per epoch `Trainer::epoch` (its steps, each `Trainer::step`)
//! and `Trainer::end_epoch` (validation, weights, checkpoint), until the epochs or the
//! step/time budget are spent.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use anyhow::{Context, Result, bail, ensure};
use burn::module::Module;
use burn::optim::{GradientsParams, ModuleOptimizer};
use burn::tensor::Device;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::batch::{BatchTensors, batch_loss, collate, epoch_batches, mix, scalar};
use super::options::{TrainOptions, intrinsics_learning_rate, learning_rate, pose_learning_rate};
use super::run_dir::{Input, Position, RunDir, RunLog};
use super::run_loop::{
    EpochEnd, EpochLoop, Progress, advance, check_loss, lock_run, nothing_to_do, prepare_run, resumes_from_checkpoint,
    run_epochs,
};
use super::validation::{ValResult, validation_pass};
use crate::data::dataset::{Dataset, DatasetOptions, Sample};
use crate::data::loader::{GroundTruth, Loader};
use crate::data::sequences::Part;
use crate::model::feature::FeatureNet;
use crate::model::intrinsics::LearnedIntrinsics;
use crate::model::network::Networks;
use crate::ops::adam::adam;

/// How a run ended.
#[derive(Clone, Debug, serde::Serialize)]
pub struct TrainSummary {
    pub position: Position,
    pub last_loss: Option<f64>,
    pub last_val: Option<ValResult>,
    pub stopped_early: bool,
}

/// What the per-step callback is told.
pub struct StepInfo<'a> {
    pub position: &'a Position,
    /// The steps the whole run will take.
    pub total_steps: usize,
    pub loss: f64,
    pub images_per_s: f64,
}

/// Per-step callback.
pub type StepHook = Box<dyn FnMut(&StepInfo)>;
/// Status-line callback (validation results, checkpoints).
pub type MessageHook = Box<dyn FnMut(&str)>;

/// Trains a new run in `run` or continues the one there.
pub struct Trainer {
    pub opts: TrainOptions,
    pub run: RunDir,
    /// The training device (with autodiff).
    pub device: Device,
    pub on_step: Option<StepHook>,
    pub on_message: Option<MessageHook>,
    /// Told of the videos' decoding when sequences open (a progress bar).
    pub on_decode: Option<crate::data::sequences::DecodeHook>,
    /// A new run may replace what its folder holds (otherwise a non-empty folder is refused).
    pub overwrite: bool,
    /// Set to a signal number (by the caller's signal handler) to stop at the next step
    /// with a checkpoint.
    pub stop: Option<Arc<AtomicUsize>>,
}

/// The state of a run between steps.
pub struct RunState {
    nets: Networks,
    optim: ModuleOptimizer,
    pos: Position,
    log: RunLog,
    total_steps: usize,
    /// Wall clock of this session and the training seconds before it.
    start: Instant,
    base_seconds: f64,
    last_loss: Option<f64>,
    last_val: Option<ValResult>,
    last_good: Option<PathBuf>,
    /// The step of the newest checkpoint (none: no checkpoint yet).
    checkpointed: Option<usize>,
    /// The training data (its sequences' cameras, for the learned intrinsics' report).
    train: Option<Arc<Dataset>>,
}

impl Trainer {
    pub fn new(opts: TrainOptions, run: RunDir, device: Device) -> Self {
        Self { opts, run, device, on_step: None, on_message: None, on_decode: None, overwrite: false, stop: None }
    }

    fn message(&mut self, m: &str) {
        if let Some(f) = self.on_message.as_mut() {
            f(m);
        }
    }

    /// The data set of a split file, or the `part` of the run's sequences.
    fn dataset(&self, split: &std::path::Path, part: Part) -> Result<Dataset> {
        let o = &self.opts;
        let opts = DatasetOptions {
            root: o.data_path.clone(),
            height: o.net.height,
            width: o.net.width,
            frame_ids: o.frame_ids.clone(),
            ext: o.ext().into(),
            scales: 4,
            kitti_default_k: o.kitti_default_k,
            stereo: o.stereo,
            scaled_sources: o.objective.v1_multiscale,
            layout: o.layout,
            color_jitter: o.color_jitter,
        };
        match &o.sequences {
            Some(seq) => {
                // Videos' frames go to the frame cache: --frame-cache, else the run's own.
                let mut seq = seq.clone();
                if !seq.frames_in_memory {
                    seq.frame_cache.get_or_insert_with(|| self.run.frame_cache());
                }
                Dataset::open_sequences_with(opts, &seq, part, self.on_decode.as_ref())
            }
            None => Dataset::open(opts, split),
        }
    }

    /// Total steps the run takes with `n` training samples.
    fn total_steps_of(&self, n: usize) -> usize {
        let all = n / self.opts.batch_size * self.opts.epochs;
        self.opts.steps.map_or(all, |s| s.min(all))
    }

    /// Opens the training and validation splits and checks every file they name.
    fn open_data(&mut self) -> Result<(Arc<Dataset>, Option<Arc<Dataset>>)> {
        let opts = self.opts.clone();
        let known_motion = opts.objective.motion.is_metric();
        let poses = opts.objective.motion == crate::loss::velocity::Motion::Poses;
        let supervised = opts.objective.supervision.supervised();
        let train = self.dataset(&opts.split_file, Part::Train)?;
        train.check_files(supervised)?;
        if known_motion {
            train.check_motion(poses)?;
        }
        if supervised {
            train.check_depth_present()?;
        }
        anyhow::ensure!(
            train.len() >= opts.batch_size,
            "{}: {} samples, fewer than one batch of {}",
            opts.split_file.display(),
            train.len(),
            opts.batch_size
        );
        let val_split = match &opts.sequences {
            Some(_) => Some(opts.split_file.clone()),
            None => opts.val_split_file.clone(),
        };
        let val = match &val_split {
            Some(p) => {
                let d = self.dataset(p, Part::Val)?;
                if d.is_empty() {
                    // Sequences too short to hold out a part (or --val-fraction 0).
                    return Ok((Arc::new(train), None));
                }
                d.check_files(true)?;
                let (missing, with_dir) = d.missing_depth();
                if missing > 0 && !supervised {
                    self.message(&format!(
                        "{missing} of {with_dir} validation frames of sequences with depth/ have no depth file: \
                         the depth metrics are over the others"
                    ));
                }
                if known_motion {
                    d.check_motion(poses)?;
                }
                if supervised {
                    d.check_depth_present()?;
                }
                Some(Arc::new(d))
            }
            None => None,
        };
        // What the data holds counts against the memory as the step's tensors do.
        let held: u128 = [Some(&train), val.as_deref()]
            .into_iter()
            .flatten()
            .filter_map(|d| d.sequences())
            .map(|s| s.resident_bytes())
            .sum();
        let frames = match opts.objective.supervision.self_supervised() {
            true => opts.frame_ids.len() + usize::from(opts.stereo.is_some()),
            false => 1,
        };
        opts.net.check_memory_holding(
            opts.batch_size,
            Some(frames),
            (
                held,
                "leave out --frames-in-memory (frames are then read from the frame cache), or keep fewer with --fps",
            ),
            "--height/--width/--batch-size",
        )?;
        Ok((Arc::new(train), val))
    }

    /// Runs (or resumes) training until the epochs, `steps` or `max_minutes` are done. The
    /// run folder is locked for the whole run. A sample that cannot be read mid-run, or a
    /// stop request, ends the run with a checkpoint at the current step and an error naming
    /// the cause; a non-finite loss or weights end it without one.
    pub fn run(&mut self, resume: bool) -> Result<TrainSummary> {
        self.opts.check()?;
        if let Some(seq) = &self.opts.sequences {
            // Every file under a folder of sequences is read as one: a run folder there
            // would be read as a sequence, with or without --overwrite, resumed or not.
            let mut inputs = vec![Input { option: "--sequences", path: &seq.dir }];
            inputs.extend(seq.val_dir.iter().map(|p| Input { option: "--val-sequences", path: p }));
            crate::io::check_outputs_apart(&[Input { option: "--out", path: &self.run.0 }], &inputs)?;
        }
        // A new run refused before it started (its options unwritten) leaves the folder as
        // it found it: new or empty.
        let fresh = !resume && std::fs::read_dir(&self.run.0).map_or(true, |mut d| d.next().is_none());
        let created = !self.run.0.exists();
        let result = self.run_locked(resume);
        if result.is_err() && fresh && !self.run.is_run() {
            self.run.remove_unstarted(created);
        }
        result
    }

    /// [`Trainer::run`] from the lock on.
    fn run_locked(&mut self, resume: bool) -> Result<TrainSummary> {
        let o = &self.opts;
        let mut inputs = match &o.sequences {
            Some(seq) => {
                let mut v = vec![Input { option: "--sequences", path: &seq.dir }];
                v.extend(seq.val_dir.iter().map(|p| Input { option: "--val-sequences", path: p }));
                v
            }
            None => vec![
                Input { option: "--data-path", path: &o.data_path },
                Input { option: "--split-file", path: &o.split_file },
            ],
        };
        inputs.extend(o.val_split_file.iter().map(|p| Input { option: "--val-split-file", path: p }));
        inputs.extend(o.weights_init.iter().map(|p| Input { option: "--weights-init", path: p }));
        let _lock = lock_run(&self.run, resume, self.overwrite, &inputs)?;
        // Every input is checked before the run folder changes (an --overwrite removes the
        // old run only then).
        let data = self.open_data()?;
        if let Some(set) = data.0.sequences() {
            for note in set.sequences.iter().flat_map(|s| &s.notes) {
                self.message(note);
            }
            let summary = set.summary();
            for s in summary.as_array().into_iter().flatten() {
                let right = match &s["right"] {
                    serde_json::Value::Null => String::new(),
                    r => format!(
                        "; second view {} ({:.4} m, {})",
                        r["path"].as_str().unwrap_or_default(),
                        r["baseline_m"].as_f64().unwrap_or(f64::NAN),
                        r["transform_from"].as_str().unwrap_or_default()
                    ),
                };
                self.message(&format!(
                    "sequence {}: {} frames kept ({} static, {} by --fps dropped), {} for training; K {} ({}){right}",
                    s["name"].as_str().unwrap_or_default(),
                    s["frames"],
                    s["dropped_static"],
                    s["dropped_fps"],
                    s["in_part"],
                    s["k"],
                    s["k_from"].as_str().unwrap_or_default()
                ));
            }
            match &self.opts.sequences_read {
                Some(stored) if resume => {
                    same_sequences(stored, &summary).with_context(|| format!("--resume {}", self.run.0.display()))?
                }
                _ => self.opts.sequences_read = Some(summary),
            }
        }
        for init in &self.opts.weights_init {
            crate::weights::read_config(init)?;
        }
        let run = RunDir(self.run.0.clone());
        prepare_run(&run, resume, self.overwrite, &mut |m| self.message(m))?;
        let (w, h) = (self.opts.net.width, self.opts.net.height);
        let cameras = data.0.sequences().filter(|s| s.learn.is_some()).map(|s| s.initial_cameras(w, h));
        let mut state = self.start(resume, data.0.len(), cameras)?;
        state.train = Some(data.0.clone());
        if nothing_to_do(self, &state) {
            let p = state.pos;
            return Ok(TrainSummary { position: p, last_loss: None, last_val: None, stopped_early: false });
        }
        let stopped_early = run_epochs(self, &mut state, &data, &run)?;
        self.run.plot_losses()?;
        let RunState { pos, last_loss, last_val, .. } = state;
        Ok(TrainSummary { position: pos, last_loss, last_val, stopped_early })
    }

    /// Saves the latest weights and a checkpoint at the current position (running statistics
    /// synchronised first, every tensor checked finite), then prunes old checkpoints.
    fn checkpoint(&mut self, state: &mut RunState) -> Result<PathBuf> {
        // Checked once per save, not per step: weights that went non-finite give a
        // non-finite loss at the next step, which stops the run too.
        state.nets.sync_buffers();
        if !crate::model::all_finite(&state.nets) {
            bail!(
                "non-finite weights after step {} (a gradient was not finite): no checkpoint written. Last good \
                 checkpoint: {}",
                state.pos.step.saturating_sub(1),
                state.last_good.as_ref().map_or("none".into(), |p| p.display().to_string())
            );
        }
        let range = (self.opts.objective.min_depth, self.opts.objective.max_depth);
        crate::weights::save_trained(&self.run.weights(), &state.nets, &self.opts.net, range)?;
        if let Some(train) = state.train.clone() {
            self.write_intrinsics(state, &train)?;
        }
        let dir = self.run.save_checkpoint(&state.nets, &state.optim, &state.pos)?;
        self.run.prune(self.opts.keep_checkpoints)?;
        (state.last_good, state.checkpointed) = (Some(dir.clone()), Some(state.pos.step));
        Ok(dir)
    }

    /// A new run (seeded initialisation, `--weights-init`, `options.json`, a fresh log) or the
    /// run folder's newest checkpoint. A resumed run that has no checkpoint yet (it died
    /// before its first) starts again from step 0 with its stored options.
    /// `cameras`: the learned intrinsics' starting values (`--intrinsics learn`).
    fn start(&mut self, resume: bool, samples: usize, cameras: Option<Vec<[f64; 4]>>) -> Result<RunState> {
        // Seeded initialisation on the CPU, then moved: the same options give the same start
        // on every device.
        let cpu = Device::flex().autodiff();
        cpu.seed(mix(self.opts.seed, 0x1417));
        let run = RunDir(self.run.0.clone());
        let from_checkpoint = resumes_from_checkpoint(&run, resume, &mut |m| self.message(m))?;
        if !from_checkpoint {
            // Before the networks are built (and `options.json` written, so a resume builds
            // the same ones).
            for init in self.opts.weights_init.clone() {
                if crate::weights::adopt_prefix_tokens(&init, &mut self.opts.net)? {
                    self.message(&format!("the ViT takes the class and distillation tokens of {}", init.display()));
                }
            }
        }
        let mut nets = self.opts.net.init(&cpu)?;
        nets.intrinsics = cameras.map(|c| LearnedIntrinsics::new(&c, self.opts.net.width, self.opts.net.height, &cpu));
        nets.features = (self.opts.objective.feature_metric > 0.0).then(|| FeatureNet::new(&cpu));
        if self.opts.objective.predictive_mask {
            // One mask per source frame, the stereo pair's included (Monodepth2's
            // `len(frame_ids) - 1` after its "s").
            let sources = self.opts.frame_ids.len() - 1 + usize::from(self.opts.stereo.is_some());
            nets.mask = Some(self.opts.net.init_mask(sources, &cpu)?);
        }
        if !from_checkpoint {
            // Drawn here, not at the first step's forward pass (which would draw them from
            // the training device's generator, after stochastic depth's reseeding).
            crate::model::materialize(&nets);
        }
        if !crate::ops::kernel_runs(&self.device) {
            nets = nets.fork(&self.device);
        }
        let mut optim = adam();
        let mut pos = Position::default();
        if from_checkpoint {
            let (p, dir, o) = self.newest_intact_checkpoint(&mut nets)?;
            (pos, optim) = (p, o);
            self.message(&format!("resuming from {} (epoch {}, step {})", dir.display(), pos.epoch, pos.step));
        } else {
            if let Some(depth) = self.opts.initial_depth {
                let o = &self.opts.objective;
                let sigmoid = crate::geometry::depth_to_disp(depth, o.min_depth, o.max_depth);
                nets.depth = nets.depth.set_initial_disparity(sigmoid);
            }
            if let Some(d) = self.opts.initial_motion {
                nets = nets.set_initial_motion(d, &self.opts.frame_ids);
            }
            for init in &self.opts.weights_init {
                crate::weights::load_into(init, &mut nets, self.opts.weights_init_part)?;
            }
            if !resume {
                let options = serde_json::to_string_pretty(&self.opts)?;
                crate::io::write_bytes_atomic(&self.run.options(), options.as_bytes())?;
            }
        }
        let (log, notes) = RunLog::open(&self.run, from_checkpoint.then_some(&pos))?;
        for note in notes {
            self.message(&note);
        }
        Ok(RunState {
            nets,
            optim,
            base_seconds: pos.seconds,
            pos,
            log,
            total_steps: self.total_steps_of(samples),
            start: Instant::now(),
            last_loss: None,
            last_val: None,
            checkpointed: from_checkpoint.then_some(pos.step),
            last_good: self.run.latest_checkpoint()?.map(|(_, p)| p),
            train: None,
        })
    }

    /// Loads the newest checkpoint that loads; damaged newer ones are reported and skipped.
    fn newest_intact_checkpoint(&mut self, nets: &mut Networks) -> Result<(Position, PathBuf, ModuleOptimizer)> {
        let run = RunDir(self.run.0.clone());
        let point = run.resume_point(|dir| RunDir::load_checkpoint(dir, nets, adam()), &mut |m| self.message(m))?;
        point.with_context(|| format!("{}: no checkpoint to resume from", self.run.0.display()))
    }

    /// The rest of the current epoch: each step after checking the budget and the stop flag.
    fn epoch(&mut self, state: &mut RunState, train: &Arc<Dataset>) -> Result<EpochEnd> {
        let opts = self.opts.clone();
        let batches = epoch_batches(train.len(), opts.batch_size, opts.seed, state.pos.epoch, true);
        let remaining: Vec<_> = batches.into_iter().skip(state.pos.batch).collect();
        // Collated (and so uploaded to the device) on the loader's thread, while the previous
        // step runs.
        let (h, w, device) = (opts.net.height, opts.net.width, self.device.clone());
        let collated = move |s: Vec<Sample>| (s.len(), collate(&s, h, w, &device));
        let depth = if opts.objective.supervision.supervised() { GroundTruth::Required } else { GroundTruth::Skip };
        let loader = Loader::spawn(train.clone(), remaining, depth, opts.num_workers, 2, collated)?;
        for samples in loader {
            if let Some(signal) = self.stop.as_ref().map(|s| s.load(Ordering::SeqCst)).filter(|&s| s != 0) {
                return Ok(EpochEnd::Interrupted(format!("stop requested by {}", signal_name(signal))));
            }
            if opts.out_of_budget(state.pos.step, state.pos.seconds) {
                return Ok(EpochEnd::Budget);
            }
            let (n, batch) = match samples {
                Ok(s) => s,
                Err(e) => return Ok(EpochEnd::Interrupted(format!("{e:#}"))),
            };
            self.step(state, n, &batch)?;
            if opts.checkpoint_every.is_some_and(|n| state.pos.step.is_multiple_of(n.max(1))) {
                let dir = self.checkpoint(state)?;
                self.message(&format!("step {}: checkpoint {}", state.pos.step, dir.display()));
            }
        }
        Ok(EpochEnd::Completed)
    }

    /// One optimisation step on one batch of `n` samples, logged every `log_every` steps.
    /// The loss is read after the update is queued: a GPU runs forward, backward and update
    /// without waiting for the host in between (a non-finite loss still stops the run before
    /// anything is saved).
    fn step(&mut self, state: &mut RunState, n: usize, batch: &BatchTensors) -> Result<()> {
        let opts = &self.opts;
        let t0 = Instant::now();
        let lr = learning_rate(opts, state.pos.epoch);
        let step = state.pos.step as u64;
        crate::device::seed(&self.device, mix(opts.seed ^ 0xD0D0, step));
        let mut rng = ChaCha8Rng::seed_from_u64(mix(opts.seed ^ 0x10CC, step));
        let out = batch_loss(&state.nets, batch, &opts.frame_ids, &opts.objective, &mut rng);
        let (loss, per_scale) = (out.total, out.per_scale);
        let mut grads = loss.backward();
        let pose_lr = pose_learning_rate(opts, state.pos.epoch);
        let k_lr = intrinsics_learning_rate(opts, state.pos.epoch);
        let has_pose = state.nets.pose.is_some() || state.nets.pose_ablation.is_some();
        if state.nets.intrinsics.is_none() && (!has_pose || pose_lr == lr) {
            let grads = GradientsParams::from_grads(grads, &state.nets);
            state.nets = state.optim.step(lr, state.nets.clone(), grads);
        } else {
            // Steps of the one optimiser over disjoint parameters, each at its rate: its
            // state per parameter is the same as one step's.
            let mut groups = Vec::new();
            if let Some(pose) = &state.nets.pose {
                groups.push((pose_lr, GradientsParams::from_module(&mut grads, pose)));
            }
            if let Some(pose) = &state.nets.pose_ablation {
                groups.push((pose_lr, GradientsParams::from_module(&mut grads, pose)));
            }
            if let Some(cameras) = &state.nets.intrinsics {
                groups.push((k_lr, GradientsParams::from_module(&mut grads, cameras)));
            }
            groups.push((lr, GradientsParams::from_module(&mut grads, &state.nets.depth)));
            if let Some(features) = &state.nets.features {
                groups.push((lr, GradientsParams::from_module(&mut grads, features)));
            }
            if let Some(mask) = &state.nets.mask {
                groups.push((lr, GradientsParams::from_module(&mut grads, mask)));
            }
            for (rate, g) in groups {
                state.nets = state.optim.step(rate, state.nets.clone(), g);
            }
        }
        let value = scalar(loss);
        check_loss(value, &state.pos, state.last_good.as_ref())?;
        let ips = n as f64 / t0.elapsed().as_secs_f64();
        advance(&mut state.pos, state.base_seconds, state.start);
        let pos = &state.pos;
        state.last_loss = Some(value);
        if (pos.step - 1).is_multiple_of(opts.log_every.max(1)) {
            let scales: Vec<f64> = per_scale.into_iter().map(scalar).collect();
            let record = serde_json::json!({"kind": "train", "step": pos.step - 1, "epoch": pos.epoch,
                "loss": value, "loss_scales": scales, "lr": lr, "images_per_s": ips, "seconds": pos.seconds});
            state.log.record(&record)?;
        }
        if let Some(f) = self.on_step.as_mut() {
            f(&StepInfo { position: &state.pos, total_steps: state.total_steps, loss: value, images_per_s: ips });
        }
        Ok(())
    }

    /// Writes the learned intrinsics to `RUN/intrinsics.json` (in pixels of the stored
    /// frames, with their error against `cam.txt`), where the run learns them.
    fn write_intrinsics(&self, state: &RunState, train: &Dataset) -> Result<Option<serde_json::Value>> {
        let (Some(cameras), Some(set)) = (&state.nets.intrinsics, train.sequences()) else { return Ok(None) };
        let (w, h) = (self.opts.net.width, self.opts.net.height);
        let report = set.learned_report(&cameras.values(w, h), w, h);
        let json = serde_json::to_string_pretty(&report)?;
        crate::io::write_bytes_atomic(&self.run.intrinsics(), json.as_bytes())?;
        Ok(Some(report))
    }

    /// The end of an epoch: validation, the latest weights, a checkpoint, the loss plot.
    fn end_epoch(&mut self, state: &mut RunState, train: &Dataset, val: Option<&Arc<Dataset>>) -> Result<()> {
        state.pos.epoch += 1;
        state.pos.batch = 0;
        let (step, epoch) = (state.pos.step, state.pos.epoch - 1);
        if let Some(report) = self.write_intrinsics(state, train)? {
            state.log.record(&serde_json::json!({"kind": "intrinsics", "step": step, "epoch": epoch,
                "intrinsics": report}))?;
            self.message(&format!("epoch {epoch} learned intrinsics: {}", describe_intrinsics(&report)));
        }
        if let Some(val) = val {
            let device = self.device.clone().without_autodiff();
            let r = match validation_pass(&state.nets.valid(), val, &self.opts, &device) {
                Ok(r) => r,
                Err(e) => {
                    // The epoch's training is kept: a checkpoint, then the error.
                    let dir = self.checkpoint(state)?;
                    bail!(
                        "the validation after epoch {epoch} failed: {e:#}; stopped at step {step}; checkpoint {} \
                         (continue with --resume {}, from the next epoch)",
                        dir.display(),
                        self.run.0.display()
                    );
                }
            };
            let record = serde_json::json!({"kind": "val", "step": step, "epoch": epoch, "loss": r.loss,
                "samples": r.samples, "depth": r.depth, "diagnostics": r.diagnostics});
            state.log.record(&record)?;
            state.log.images(step, &r.pictures)?;
            let depth = r.depth.map_or(String::new(), |d| format!(", abs_rel {:.4}, a1 {:.4}", d.abs_rel, d.a1));
            let diagnostics = r.diagnostics.summary();
            self.message(&format!("epoch {epoch} validation: loss {:.5}{depth}; {diagnostics}", r.loss));
            state.last_val = Some(r);
        }
        self.checkpoint(state)?;
        if self.opts.keep_epoch_weights != Some(0) {
            // The checkpoint just wrote these weights: linked, not serialised again.
            crate::io::link_or_copy_atomic(&self.run.weights(), &self.run.epoch_weights(epoch))?;
            if let Some(keep) = self.opts.keep_epoch_weights {
                self.run.prune_epoch_weights(keep)?;
            }
        }
        let _ = self.run.plot_losses();
        Ok(())
    }
}

/// Refuses a resume whose sequences differ from what the run started with (`stored`, its
/// `options.json`'s `sequences_read`): the sequences, each one's kept frames, size and K.
fn same_sequences(stored: &serde_json::Value, now: &serde_json::Value) -> Result<()> {
    let name = |v: &serde_json::Value| v["name"].as_str().unwrap_or_default().to_string();
    let (stored, now) = (stored.as_array().cloned().unwrap_or_default(), now.as_array().cloned().unwrap_or_default());
    let names = |v: &[serde_json::Value]| v.iter().map(name).collect::<Vec<_>>();
    ensure!(
        names(&stored) == names(&now),
        "the sequences are {:?}, the run started with {:?} (options.json's sequences_read): a run trains on the data \
         it started with; restore it, or start a new run",
        names(&now),
        names(&stored)
    );
    for (a, b) in stored.iter().zip(&now) {
        for (field, what) in [("frames", "frames kept"), ("size", "frame size"), ("k", "intrinsics")] {
            ensure!(
                a[field] == b[field],
                "sequence {} changed since the run started: {what} {} now, {} then (options.json's sequences_read); \
                 a run trains on the data it started with: restore it, or start a new run",
                name(a),
                b[field],
                a[field]
            );
        }
    }
    Ok(())
}

/// `fx 301.2 fy 299.8 cx 320.4 cy 95.1 (error against cam.txt: fx +3.1%, ...)` of an
/// `intrinsics.json` report's first camera.
fn describe_intrinsics(r: &serde_json::Value) -> String {
    let v = |k: &str| r[k].as_f64().unwrap_or(f64::NAN);
    let mut s = format!("fx {:.1} fy {:.1} cx {:.1} cy {:.1}", v("fx"), v("fy"), v("cx"), v("cy"));
    if let Some(e) = r.get("error") {
        let e = |k: &str| e[k].as_f64().unwrap_or(f64::NAN);
        s.push_str(&format!(
            " (against cam.txt: fx {:+.1}%, fy {:+.1}%, cx {:+.1} px, cy {:+.1} px)",
            100.0 * e("fx"),
            100.0 * e("fy"),
            e("cx_px"),
            e("cy_px")
        ));
    }
    s
}

pub use crate::stop::signal_name;

impl EpochLoop for Trainer {
    type State = RunState;
    type Data = (Arc<Dataset>, Option<Arc<Dataset>>);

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
        Trainer::epoch(self, state, &data.0)
    }

    fn end_epoch(&mut self, state: &mut RunState, data: &Self::Data) -> Result<()> {
        Trainer::end_epoch(self, state, &data.0, data.1.as_ref())
    }

    fn checkpoint(&mut self, state: &mut RunState) -> Result<PathBuf> {
        Trainer::checkpoint(self, state)
    }

    fn message(&mut self, m: &str) {
        Trainer::message(self, m)
    }
}
