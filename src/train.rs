//! The self-supervised trainer (Monodepth2's / SwinDepth's `Trainer`): depth network on the
//! (jittered) target, pose network on each (source, target) pair in temporal order, the
//! multi-scale view-synthesis objective, Adam with a step learning-rate schedule.
//!
//! A run folder holds `options.json`, `log.jsonl` (every logged step and every validation),
//! `weights.safetensors` (the latest weights, loadable by `predict`), `loss.png`, and
//! `checkpoints/step_NNNNNNNN/` (weights with parameter ids, Adam state, position) at the end of
//! every epoch and when training stops early. Everything random is derived from the seed and
//! the position (epoch order from (seed, epoch), augmentation from (seed, epoch, slot), loss
//! noise and stochastic depth from (seed, step)), so `--resume` continues exactly.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use anyhow::{Context, Result, bail, ensure};
use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams};
use burn::store::{BurnpackStore, ModuleSnapshot};
use burn::tensor::{Device, Tensor, TensorData};
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;

use crate::data::dataset::{Dataset, DatasetOptions, Loader, Sample};
use crate::geometry::{disp_to_depth, transformation_from_parameters};
use crate::metrics::{DepthMetrics, evaluate_image};
use crate::model::network::{NetConfig, Networks};
use crate::objective::{Frames, ObjectiveOptions, objective};
use crate::ops::resize::resize;
use crate::weights::InitPart;

/// Everything a run is configured with (written to `RUN/options.json`).
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct TrainOptions {
    pub data_path: PathBuf,
    pub split_file: PathBuf,
    pub val_split_file: Option<PathBuf>,
    pub net: NetConfig,
    pub frame_ids: Vec<i32>,
    pub png: bool,
    pub kitti_default_k: bool,
    pub batch_size: usize,
    pub epochs: usize,
    pub learning_rate: f64,
    /// StepLR: the rate is multiplied by `scheduler_gamma` every `scheduler_step` epochs.
    pub scheduler_step: usize,
    pub scheduler_gamma: f64,
    pub objective: ObjectiveOptions,
    pub seed: u64,
    pub num_workers: usize,
    /// Log (and print) every N steps.
    pub log_every: usize,
    /// Stop after this many steps in all (with a checkpoint).
    pub steps: Option<usize>,
    /// Stop after this many minutes of training (with a checkpoint).
    pub max_minutes: Option<f64>,
    /// Initial weights (ours or imported) and which part of them.
    pub weights_init: Option<PathBuf>,
    pub weights_init_part: InitPart,
    /// Validate on at most this many samples of the validation split.
    pub val_samples: Option<usize>,
    /// Depth cap for the validation metrics.
    pub eval_max_depth: f32,
}

/// Where a run stands: the next (epoch, batch) to train and the global step.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Position {
    pub epoch: usize,
    pub batch: usize,
    pub step: usize,
    /// Training seconds so far (for `--max-minutes` across resumes).
    pub seconds: f64,
}

/// How a run ended.
#[derive(Clone, Debug, serde::Serialize)]
pub struct TrainSummary {
    pub position: Position,
    pub last_loss: Option<f64>,
    pub last_val: Option<ValResult>,
    pub stopped_early: bool,
}

/// A validation pass.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct ValResult {
    pub loss: f64,
    pub samples: usize,
    pub depth: Option<DepthMetrics>,
}

/// `lr * gamma^(epoch / step)`: the paper's "x0.1 after 15 epochs".
pub fn learning_rate(opts: &TrainOptions, epoch: usize) -> f64 {
    opts.learning_rate * opts.scheduler_gamma.powi((epoch / opts.scheduler_step.max(1)) as i32)
}

fn mix(a: u64, b: u64) -> u64 {
    // splitmix64 of the pair: independent streams per (seed, position).
    let mut z = a ^ b.wrapping_mul(0x9E37_79B9_7F4A_7C15).wrapping_add(0x632B_E59B_D9B4_E8E5);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The batches of `epoch`: a seeded permutation, full batches only (`drop_last`), each
/// sample with its own augmentation seed.
pub fn epoch_batches(n: usize, batch: usize, seed: u64, epoch: usize, augment: bool) -> Vec<Vec<(usize, Option<u64>)>> {
    let mut order: Vec<usize> = (0..n).collect();
    order.shuffle(&mut ChaCha8Rng::seed_from_u64(mix(seed, epoch as u64)));
    order
        .chunks_exact(batch)
        .enumerate()
        .map(|(b, idx)| {
            idx.iter()
                .enumerate()
                .map(|(k, &i)| (i, augment.then(|| mix(mix(seed ^ 0xA5A5, epoch as u64), (b * batch + k) as u64))))
                .collect()
        })
        .collect()
}

/// A batch as tensors on a device.
pub struct BatchTensors {
    /// Jittered frames in `frame_ids` order, `[B, 3, H, W]`.
    pub color_aug: Vec<Tensor<4>>,
    pub frames: Frames,
}

pub fn collate(samples: &[Sample], h: usize, w: usize, device: &Device) -> BatchTensors {
    let b = samples.len();
    let stack = |get: &dyn Fn(&Sample) -> &[f32], hh: usize, ww: usize| {
        let data: Vec<f32> = samples.iter().flat_map(|s| get(s).iter().copied()).collect();
        Tensor::<4>::from_data(TensorData::new(data, [b, 3, hh, ww]), device)
    };
    let nf = samples[0].color.len();
    let color: Vec<Tensor<4>> = (0..nf).map(|f| stack(&|s| &s.color[f], h, w)).collect();
    let color_aug = (0..nf).map(|f| stack(&|s| &s.color_aug[f], h, w)).collect();
    let mut target_scaled = vec![color[0].clone()];
    for s in 0..samples[0].target_scaled.len() {
        target_scaled.push(stack(&|x| &x.target_scaled[s], h >> (s + 1), w >> (s + 1)));
    }
    let ks: Vec<f32> = samples.iter().flat_map(|s| s.k).collect();
    let inv: Vec<f32> = samples
        .iter()
        .flat_map(|s| {
            let (fx, fy, cx, cy) = (s.k[0], s.k[5], s.k[2], s.k[6]);
            let mut m = [0f32; 16];
            (m[0], m[2], m[5], m[6], m[10], m[15]) = (1.0 / fx, -cx / fx, 1.0 / fy, -cy / fy, 1.0, 1.0);
            m
        })
        .collect();
    let k = Tensor::<3>::from_data(TensorData::new(ks, [b, 4, 4]), device);
    let inv_k = Tensor::<3>::from_data(TensorData::new(inv, [b, 4, 4]), device);
    let mut color = color.into_iter();
    let target = color.next().expect("target frame");
    BatchTensors { color_aug, frames: Frames { target, target_scaled, sources: color.collect(), k, inv_k } }
}

/// The objective of one batch: depth on the jittered target, one pose pass per source
/// (frames in temporal order, the transform inverted for earlier sources).
pub fn batch_loss(
    nets: &Networks,
    batch: &BatchTensors,
    frame_ids: &[i32],
    opts: &ObjectiveOptions,
    rng: &mut ChaCha8Rng,
) -> (Tensor<1>, Vec<Tensor<1>>, Vec<Tensor<4>>) {
    let disps = nets.depth.forward(batch.color_aug[0].clone());
    let pose = nets.pose.as_ref().expect("training needs the pose network");
    let b = batch.color_aug[0].dims()[0];
    let poses: Vec<Tensor<3>> = frame_ids[1..]
        .iter()
        .enumerate()
        .map(|(i, &f)| {
            let (first, second) = if f < 0 {
                (batch.color_aug[i + 1].clone(), batch.color_aug[0].clone())
            } else {
                (batch.color_aug[0].clone(), batch.color_aug[i + 1].clone())
            };
            let (axisangle, translation) = pose.forward(Tensor::cat(vec![first, second], 1));
            let aa = axisangle.slice([0..b, 0..1, 0..3]).reshape([b, 3]);
            let t = translation.slice([0..b, 0..1, 0..3]).reshape([b, 3]);
            transformation_from_parameters(aa, t, f < 0)
        })
        .collect();
    let out = objective(&disps, &poses, &batch.frames, opts, rng);
    (out.total, out.per_scale, disps)
}

fn scalar(t: Tensor<1>) -> f64 {
    t.into_data().try_to_vec::<f32>().expect("f32 loss")[0] as f64
}

/// A run folder's files.
pub struct RunDir(pub PathBuf);

impl RunDir {
    pub fn options(&self) -> PathBuf {
        self.0.join("options.json")
    }
    pub fn log(&self) -> PathBuf {
        self.0.join("log.jsonl")
    }
    pub fn weights(&self) -> PathBuf {
        self.0.join("weights.safetensors")
    }
    pub fn plot(&self) -> PathBuf {
        self.0.join("loss.png")
    }
    pub fn checkpoints(&self) -> PathBuf {
        self.0.join("checkpoints")
    }

    /// The newest complete checkpoint folder.
    pub fn latest_checkpoint(&self) -> Result<Option<(Position, PathBuf)>> {
        let dir = self.checkpoints();
        if !dir.is_dir() {
            return Ok(None);
        }
        let mut best: Option<(Position, PathBuf)> = None;
        for entry in std::fs::read_dir(&dir).with_context(|| format!("cannot list {}", dir.display()))? {
            let path = entry?.path();
            let name = path.file_name().and_then(|n| n.to_str()).unwrap_or_default();
            if !name.starts_with("step_") || name.ends_with(".tmp") {
                continue;
            }
            let state = path.join("state.json");
            let Ok(text) = std::fs::read_to_string(&state) else { continue };
            let pos: Position =
                serde_json::from_str(&text).with_context(|| format!("{}: not a checkpoint state", state.display()))?;
            if best.as_ref().is_none_or(|(b, _)| pos.step > b.step) {
                best = Some((pos, path));
            }
        }
        Ok(best)
    }
}

/// Writes a resumable checkpoint (model with parameter ids, Adam state, position) as a folder,
/// atomically (a temporary folder renamed into place).
fn save_checkpoint(
    run: &RunDir,
    nets: &Networks,
    optim: &burn::optim::ModuleOptimizer,
    pos: &Position,
) -> Result<PathBuf> {
    let final_dir = run.checkpoints().join(format!("step_{:08}", pos.step));
    let tmp = run.checkpoints().join(format!("step_{:08}.tmp", pos.step));
    let _ = std::fs::remove_dir_all(&tmp);
    std::fs::create_dir_all(&tmp).with_context(|| format!("cannot create {}", tmp.display()))?;
    let mut store = BurnpackStore::from_bytes(None);
    nets.save_into(&mut store).map_err(|e| anyhow::anyhow!("saving the checkpoint: {e}"))?;
    let bytes = store.get_bytes().map_err(|e| anyhow::anyhow!("saving the checkpoint: {e}"))?;
    std::fs::write(tmp.join("model.bpk"), &bytes[..]).with_context(|| format!("cannot write {}", tmp.display()))?;
    let optim_bytes = optim.into_bytes().map_err(|e| anyhow::anyhow!("saving the optimizer state: {e}"))?;
    std::fs::write(tmp.join("optim.bin"), &optim_bytes[..])?;
    std::fs::write(tmp.join("state.json"), serde_json::to_string_pretty(pos)?)?;
    let _ = std::fs::remove_dir_all(&final_dir);
    std::fs::rename(&tmp, &final_dir).with_context(|| format!("cannot write {}", final_dir.display()))?;
    Ok(final_dir)
}

/// One JSONL record.
fn log_line(file: &mut std::fs::File, value: &serde_json::Value) -> Result<()> {
    writeln!(file, "{value}").context("cannot write the training log")?;
    file.flush()?;
    Ok(())
}

/// Keeps the log entries before `step` (a resumed run rewrites what followed its checkpoint).
fn truncate_log(path: &Path, step: usize) -> Result<()> {
    if !path.is_file() {
        return Ok(());
    }
    let text = std::fs::read_to_string(path)?;
    let kept: String = text
        .lines()
        .filter(|l| {
            serde_json::from_str::<serde_json::Value>(l)
                .ok()
                .and_then(|v| v["step"].as_u64())
                .is_some_and(|s| (s as usize) < step)
        })
        .map(|l| format!("{l}\n"))
        .collect();
    crate::io::write_bytes_atomic(path, kept.as_bytes())
}

/// Reads `(step, loss)` of the training records and `(step, loss)` of validations.
/// `(step, loss)` points of a loss curve.
pub type Curve = Vec<(usize, f64)>;

pub fn read_log(path: &Path) -> Result<(Curve, Curve)> {
    let text = std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    let (mut train, mut val) = (Vec::new(), Vec::new());
    for line in text.lines() {
        let v: serde_json::Value =
            serde_json::from_str(line).with_context(|| format!("{}: bad line", path.display()))?;
        let (Some(step), Some(loss)) = (v["step"].as_u64(), v["loss"].as_f64()) else { continue };
        match v["kind"].as_str() {
            Some("train") => train.push((step as usize, loss)),
            Some("val") => val.push((step as usize, loss)),
            _ => {}
        }
    }
    Ok((train, val))
}

/// Per-step callback: (position, loss, images per second).
pub type StepHook = Box<dyn FnMut(&Position, f64, f64)>;
/// Status-line callback (validation results, checkpoints).
pub type MessageHook = Box<dyn FnMut(&str)>;

/// Trains a new run in `out` (`resume = false`) or continues the one there.
pub struct Trainer {
    pub opts: TrainOptions,
    pub run: RunDir,
    pub device: Device,
    /// Called after every step with (position, loss, images per second).
    pub on_step: Option<StepHook>,
    /// Called with status lines (validation results, checkpoints).
    pub on_message: Option<MessageHook>,
}

impl Trainer {
    fn message(&mut self, m: &str) {
        if let Some(f) = self.on_message.as_mut() {
            f(m);
        }
    }

    fn dataset(&self, split: &Path) -> Result<Dataset> {
        let o = &self.opts;
        Dataset::open(
            DatasetOptions {
                root: o.data_path.clone(),
                height: o.net.height,
                width: o.net.width,
                frame_ids: o.frame_ids.clone(),
                ext: if o.png { "png" } else { "jpg" }.into(),
                scales: 4,
                kitti_default_k: o.kitti_default_k,
            },
            split,
        )
    }

    /// Total steps the run would take, for progress bars.
    pub fn total_steps(&self) -> Result<usize> {
        let n = self.dataset(&self.opts.split_file)?.len() / self.opts.batch_size;
        let all = n * self.opts.epochs;
        Ok(self.opts.steps.map_or(all, |s| s.min(all)))
    }

    /// Runs (or resumes) training until the epochs, `--steps` or `--max-minutes` are done.
    pub fn run(&mut self, resume: bool) -> Result<TrainSummary> {
        let opts = self.opts.clone();
        ensure!(opts.batch_size > 0 && opts.epochs > 0, "batch size and epochs must be positive");
        ensure!(opts.learning_rate.is_finite() && opts.learning_rate > 0.0, "the learning rate must be positive");
        ensure!(opts.net.pose, "training needs the pose network");
        ensure!(
            opts.frame_ids.len() >= 2 && opts.frame_ids[0] == 0,
            "frame ids {:?}: the target 0 first and at least one source frame",
            opts.frame_ids
        );
        let train = Arc::new(self.dataset(&opts.split_file)?);
        train.validate()?;
        ensure!(
            train.len() >= opts.batch_size,
            "{}: {} samples, fewer than one batch of {}",
            opts.split_file.display(),
            train.len(),
            opts.batch_size
        );
        let val = match &opts.val_split_file {
            Some(p) => {
                let d = self.dataset(p)?;
                d.validate()?;
                Some(Arc::new(d))
            }
            None => None,
        };
        std::fs::create_dir_all(&self.run.0).with_context(|| format!("cannot create {}", self.run.0.display()))?;
        // Seeded initialisation: the same options give the same run.
        self.device.seed(mix(opts.seed, 0x1417));
        let mut nets = opts.net.init(&self.device)?;
        let mut optim = AdamConfig::new().with_beta_1(0.9).with_beta_2(0.999).with_epsilon(1e-8).init();
        let mut pos = Position::default();
        if resume {
            let (p, dir) = self
                .run
                .latest_checkpoint()?
                .with_context(|| format!("{}: no checkpoint to resume from", self.run.0.display()))?;
            let mut store = BurnpackStore::from_file(dir.join("model.bpk"));
            let r = nets.load_from(&mut store).map_err(|e| anyhow::anyhow!("{}: {e}", dir.display()))?;
            ensure!(
                r.errors.is_empty() && r.missing.is_empty(),
                "{}: checkpoint does not fit the networks of options.json",
                dir.display()
            );
            let bytes = std::fs::read(dir.join("optim.bin"))
                .with_context(|| format!("{}: no optimizer state", dir.display()))?;
            optim = optim
                .from_bytes(burn::tensor::Bytes::from_bytes_vec(bytes))
                .map_err(|e| anyhow::anyhow!("{}: optimizer state: {e}", dir.display()))?;
            pos = p;
            truncate_log(&self.run.log(), pos.step)?;
            self.message(&format!("resuming from {} (epoch {}, step {})", dir.display(), pos.epoch, pos.step));
        } else {
            if let Some(init) = &opts.weights_init {
                crate::weights::load_into(init, &mut nets, opts.weights_init_part)?;
            }
            crate::io::write_bytes_atomic(&self.run.options(), serde_json::to_string_pretty(&opts)?.as_bytes())?;
            let _ = std::fs::remove_file(self.run.log());
        }
        let mut log = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(self.run.log())
            .with_context(|| format!("cannot open {}", self.run.log().display()))?;
        let (h, w) = (opts.net.height, opts.net.width);
        let start = Instant::now();
        let base_seconds = pos.seconds;
        let mut last_loss = None;
        let mut last_val = None;
        let mut stopped_early = false;
        let mut last_good = self.run.latest_checkpoint()?.map(|(_, p)| p);
        'epochs: while pos.epoch < opts.epochs {
            let batches = epoch_batches(train.len(), opts.batch_size, opts.seed, pos.epoch, true);
            let n_batches = batches.len();
            let remaining: Vec<_> = batches.into_iter().skip(pos.batch).collect();
            let loader = Loader::spawn(train.clone(), remaining, false, opts.num_workers, 2)?;
            let lr = learning_rate(&opts, pos.epoch);
            for samples in loader {
                let samples = samples?;
                let t0 = Instant::now();
                let batch = collate(&samples, h, w, &self.device);
                self.device.seed(mix(opts.seed ^ 0xD0D0, pos.step as u64));
                let mut rng = ChaCha8Rng::seed_from_u64(mix(opts.seed ^ 0x10CC, pos.step as u64));
                let (loss, per_scale, _) = batch_loss(&nets, &batch, &opts.frame_ids, &opts.objective, &mut rng);
                let value = scalar(loss.clone());
                if !value.is_finite() {
                    bail!(
                        "non-finite loss ({value}) at step {} (epoch {}); stopped. Last good checkpoint: {}",
                        pos.step,
                        pos.epoch,
                        last_good.as_ref().map_or("none".into(), |p| p.display().to_string())
                    );
                }
                let grads = GradientsParams::from_grads(loss.backward(), &nets);
                nets = optim.step(lr, nets, grads);
                let ips = samples.len() as f64 / t0.elapsed().as_secs_f64();
                pos.step += 1;
                pos.batch += 1;
                pos.seconds = base_seconds + start.elapsed().as_secs_f64();
                last_loss = Some(value);
                if (pos.step - 1) % opts.log_every.max(1) == 0 {
                    let scales: Vec<f64> = per_scale.into_iter().map(scalar).collect();
                    log_line(
                        &mut log,
                        &serde_json::json!({"kind": "train", "step": pos.step - 1, "epoch": pos.epoch,
                            "loss": value, "loss_scales": scales, "lr": lr, "images_per_s": ips,
                            "seconds": pos.seconds}),
                    )?;
                }
                if let Some(f) = self.on_step.as_mut() {
                    f(&pos, value, ips);
                }
                let out_of_steps = opts.steps.is_some_and(|s| pos.step >= s);
                let out_of_time = opts.max_minutes.is_some_and(|m| pos.seconds >= m * 60.0);
                if (out_of_steps || out_of_time) && pos.batch < n_batches {
                    stopped_early = true;
                    break 'epochs;
                }
            }
            // End of epoch: validation, weights, checkpoint.
            pos.epoch += 1;
            pos.batch = 0;
            if let Some(val) = &val {
                let r = validate(&nets.valid(), val, &opts, &self.device.clone().without_autodiff())?;
                log_line(
                    &mut log,
                    &serde_json::json!({"kind": "val", "step": pos.step, "epoch": pos.epoch - 1, "loss": r.loss,
                        "samples": r.samples, "depth": r.depth}),
                )?;
                self.message(&format!(
                    "epoch {} validation: loss {:.5}{}",
                    pos.epoch - 1,
                    r.loss,
                    r.depth.map_or(String::new(), |d| format!(", abs_rel {:.4}, a1 {:.4}", d.abs_rel, d.a1))
                ));
                last_val = Some(r);
            }
            crate::weights::save(&self.run.weights(), &nets, &opts.net)?;
            last_good = Some(save_checkpoint(&self.run, &nets, &optim, &pos)?);
            let _ = crate::viz::plot_losses(&self.run.log(), &self.run.plot());
            let out_of_steps = opts.steps.is_some_and(|s| pos.step >= s);
            let out_of_time = opts.max_minutes.is_some_and(|m| pos.seconds >= m * 60.0);
            if (out_of_steps || out_of_time) && pos.epoch < opts.epochs {
                stopped_early = true;
                break;
            }
        }
        if stopped_early && pos.batch > 0 {
            crate::weights::save(&self.run.weights(), &nets, &opts.net)?;
            let dir = save_checkpoint(&self.run, &nets, &optim, &pos)?;
            self.message(&format!("stopped at step {}; checkpoint {}", pos.step, dir.display()));
        }
        crate::viz::plot_losses(&self.run.log(), &self.run.plot())?;
        Ok(TrainSummary { position: pos, last_loss, last_val, stopped_early })
    }
}

/// The photometric loss (no augmentation, fixed noise) and, where ground truth exists, the
/// median-scaled depth metrics on (up to `val_samples` of) a split.
pub fn validate(nets: &Networks, data: &Arc<Dataset>, opts: &TrainOptions, device: &Device) -> Result<ValResult> {
    let n = opts.val_samples.map_or(data.len(), |m| m.min(data.len()));
    let bs = opts.batch_size.min(n).max(1);
    let batches: Vec<Vec<(usize, Option<u64>)>> =
        (0..n).collect::<Vec<_>>().chunks(bs).map(|c| c.iter().map(|&i| (i, None)).collect()).collect();
    let loader = Loader::spawn(data.clone(), batches, true, opts.num_workers, 2)?;
    let (h, w) = (opts.net.height, opts.net.width);
    let mut rng = ChaCha8Rng::seed_from_u64(opts.seed);
    let (mut loss_sum, mut count) = (0.0, 0);
    let mut metrics = Vec::new();
    for samples in loader {
        let samples = samples?;
        let batch = collate(&samples, h, w, device);
        let (loss, _, disps) = batch_loss(nets, &batch, &opts.frame_ids, &opts.objective, &mut rng);
        loss_sum += scalar(loss) * samples.len() as f64;
        count += samples.len();
        let disp0 = disps.into_iter().next().expect("scale 0");
        for (i, s) in samples.iter().enumerate() {
            let Some((gh, gw, gt)) = &s.depth_gt else { continue };
            let d = disp0.clone().slice([i..i + 1, 0..1, 0..h, 0..w]);
            if let Some(m) = depth_metrics_for(d, *gh, *gw, gt, &opts.objective, opts.eval_max_depth) {
                metrics.push(m);
            }
        }
    }
    Ok(ValResult {
        loss: loss_sum / count.max(1) as f64,
        samples: count,
        depth: (!metrics.is_empty()).then(|| DepthMetrics::mean(&metrics)),
    })
}

/// Median-scaled metrics of one disparity `[1, 1, h, w]` against ground truth `gh x gw`
/// (valid where `1e-3 < gt < max_depth`): the disparity is resized to the ground truth's size,
/// turned into depth with the training range, scaled and clamped.
pub fn depth_metrics_for(
    disp: Tensor<4>,
    gh: usize,
    gw: usize,
    gt: &[f32],
    objective: &ObjectiveOptions,
    max_depth: f32,
) -> Option<DepthMetrics> {
    let disp = resize(disp, gh, gw);
    let (_, depth) = disp_to_depth(disp, objective.min_depth, objective.max_depth);
    let pred = depth.into_data().try_to_vec::<f32>().ok()?;
    let (g, p): (Vec<f32>, Vec<f32>) =
        gt.iter().zip(&pred).filter(|(g, _)| **g > 1e-3 && **g < max_depth).map(|(g, p)| (*g, *p)).unzip();
    evaluate_image(&g, &p, true, 1e-3, max_depth).map(|e| e.metrics)
}
