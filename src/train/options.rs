//! What a run is configured with ([`TrainOptions`], written to the run folder), the presets
//! that fill it (the paper's, the demo's) and the learning-rate schedule.

use std::path::PathBuf;

use anyhow::{Context, Result, ensure};

use crate::loss::objective::ObjectiveOptions;
use crate::model::dcmnet::DcmConfig;
use crate::model::init::Init;
use crate::model::network::{DecoderConfig, EncoderConfig, NetConfig, PoseModel};
use crate::model::resnet::ResnetLayers;
use crate::model::swin::SwinConfig;
use crate::weights::InitPart;

/// Everything a run is configured with (written to `RUN/options.json`).
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct TrainOptions {
    /// The KITTI raw folder; with `sequences`, the folder of sequences.
    #[serde(with = "crate::io::json_path")]
    pub data_path: PathBuf,
    /// The training split file; with `sequences`, the folder of sequences too (no split).
    #[serde(with = "crate::io::json_path")]
    pub split_file: PathBuf,
    /// Train on a folder of frame sequences and videos instead of split files
    /// (`--sequences`): how they are read.
    #[serde(default)]
    pub sequences: Option<crate::data::sequences::SequenceOptions>,
    /// What the sequences held when the run started: per sequence the frames kept, those
    /// dropped as static or by `--fps`, the stored size and K and where K came from.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sequences_read: Option<serde_json::Value>,
    /// The validation split file (`--val-split-file`), validated on at every epoch's end.
    #[serde(default, with = "crate::io::json_path::option")]
    pub val_split_file: Option<PathBuf>,
    /// The networks: architecture and training size.
    pub net: NetConfig,
    /// Frame offsets, the target first (Monodepth2's `frame_ids`: `[0, -1, 1]`).
    pub frame_ids: Vec<i32>,
    /// The other camera of the stereo pair as one more source (Monodepth2's `--use_stereo`):
    /// `[0]` with it is S, `[0, -1, 1]` MS.
    #[serde(default)]
    pub stereo: Option<crate::data::dataset::Stereo>,
    /// The KITTI folder layout of `data_path` (Monodepth2's `--dataset kitti|kitti_odom`).
    #[serde(default)]
    pub layout: crate::data::kitti::Layout,
    /// Images are `.png` (else `.jpg`, as Monodepth2's KITTI conversion).
    pub png: bool,
    /// Monodepth2's normalised KITTI intrinsics instead of the calibration files.
    pub kitti_default_k: bool,
    /// Samples per step (the paper: 12).
    pub batch_size: usize,
    /// Epochs in all (the paper: 40).
    pub epochs: usize,
    /// The networks' Adam rate (the paper: 1e-4).
    pub learning_rate: f64,
    /// StepLR: the rate is multiplied by `scheduler_gamma` every `scheduler_step` epochs.
    pub scheduler_step: usize,
    /// The factor of StepLR (the paper: 0.1).
    pub scheduler_gamma: f64,
    /// What the loss is made of (reprojection, smoothness, masking, known motion).
    pub objective: ObjectiveOptions,
    /// The seed of the weights drawn at the start, the batch order and the augmentation.
    pub seed: u64,
    /// Threads decoding and augmenting images in the background.
    pub num_workers: usize,
    /// Log (and print) every N steps.
    pub log_every: usize,
    /// Stop after this many steps in all (with a checkpoint).
    pub steps: Option<usize>,
    /// Stop after this many minutes of training (with a checkpoint).
    pub max_minutes: Option<f64>,
    /// Initial weights (ours or imported), loaded in order (a later file overrides an
    /// earlier one where both hold a tensor), and which part of them.
    #[serde(deserialize_with = "one_or_many", serialize_with = "crate::io::json_path::vec::serialize")]
    pub weights_init: Vec<PathBuf>,
    /// Which part of `weights_init` is taken (every network, or the depth encoder only).
    pub weights_init_part: InitPart,
    /// Validate on at most this many samples of the validation split.
    pub val_samples: Option<usize>,
    /// Depth cap for the validation metrics.
    pub eval_max_depth: f32,
    /// Also checkpoint every this many steps (besides every epoch end).
    #[serde(default)]
    pub checkpoint_every: Option<usize>,
    /// Checkpoints kept in `checkpoints/` (the newest ones).
    #[serde(default = "default_keep")]
    pub keep_checkpoints: usize,
    /// Per-epoch weights `weights_<epoch>.safetensors` kept (the newest; Monodepth2's
    /// `weights_N/`): all where `None`, none with 0.
    #[serde(default)]
    pub keep_epoch_weights: Option<usize>,
    /// A fresh depth network's disparity heads start at this depth in metres (their bias
    /// set so; without it they start at sigmoid 0.5, as the official code: 0.2 m in
    /// 0.1-100 m). Beyond the paper: with known motion the depth must reach metric scale.
    #[serde(default)]
    pub initial_depth: Option<f32>,
    /// A fresh pose network starts predicting this forward motion in metres per frame (the
    /// last layer's bias; without it the official start, about no motion). Beyond the paper.
    #[serde(default)]
    pub initial_motion: Option<f32>,
    /// The pose network's own Adam rate (the schedule scales it as the depth network's);
    /// without it both use `learning_rate`, as the official code.
    #[serde(default)]
    pub pose_learning_rate: Option<f64>,
    /// The learned intrinsics' Adam rate (`--intrinsics learn`; the schedule scales it as
    /// the depth network's); without it [`INTRINSICS_RATE_FACTOR`] times `learning_rate`.
    #[serde(default)]
    pub intrinsics_learning_rate: Option<f64>,
    /// The colour jitter drawn once per sample (Monodepth2's, the demo's) or per frame (the
    /// official trainer's, the paper preset's). Runs from before this option: per sample.
    #[serde(default)]
    pub color_jitter: crate::data::augment::JitterDraws,
}

/// The learned intrinsics' rate against the networks' without `--intrinsics-learning-rate`:
/// four numbers that every sample informs move faster than a network's weights
/// (docs/own-camera.md).
pub const INTRINSICS_RATE_FACTOR: f64 = 10.0;

/// `weights_init` as written before it took several files (one path or null) or as a list.
fn one_or_many<'de, D: serde::Deserializer<'de>>(d: D) -> std::result::Result<Vec<PathBuf>, D::Error> {
    #[derive(serde::Deserialize)]
    #[serde(untagged)]
    enum Paths {
        One(crate::io::PathRepr),
        Many(Vec<crate::io::PathRepr>),
    }
    Ok(match <Option<Paths> as serde::Deserialize>::deserialize(d)? {
        None => Vec::new(),
        Some(Paths::One(p)) => vec![p.into()],
        Some(Paths::Many(v)) => v.into_iter().map(PathBuf::from).collect(),
    })
}

/// The most loader threads (`--num-workers`).
pub const MAX_WORKERS: usize = 256;

/// The largest `--frame-ids` offset (frames apart from the target).
pub const MAX_FRAME_OFFSET: u32 = 100;

fn default_keep() -> usize {
    3
}

impl TrainOptions {
    /// Checks what training needs of the options before anything is read.
    pub fn check(&self) -> Result<()> {
        self.check_schedule()?;
        self.check_objective()?;
        self.check_frames()
    }

    /// The budget, the rates and the run's bookkeeping.
    fn check_schedule(&self) -> Result<()> {
        ensure!(self.batch_size > 0, "--batch-size must be at least 1");
        ensure!(self.epochs > 0, "--epochs must be at least 1");
        ensure!(self.learning_rate.is_finite() && self.learning_rate > 0.0, "the learning rate must be positive");
        ensure!(self.scheduler_step > 0, "--scheduler-step must be at least 1 (epochs)");
        ensure!(self.val_samples != Some(0), "--val-samples must be at least 1");
        ensure!(self.checkpoint_every != Some(0), "--checkpoint-every must be at least 1 (steps)");
        ensure!(self.keep_checkpoints > 0, "--keep must be at least 1");
        ensure!(self.log_every > 0, "--log-every must be at least 1");
        ensure!((1..=MAX_WORKERS).contains(&self.num_workers), "--num-workers must be 1 to {MAX_WORKERS}");
        ensure!(
            self.max_minutes.is_none_or(|m| m.is_finite() && m > 0.0),
            "--max-minutes must be a positive number of minutes"
        );
        ensure!(
            self.pose_learning_rate.is_none_or(|r| r.is_finite() && r > 0.0),
            "--pose-learning-rate must be positive"
        );
        ensure!(
            self.intrinsics_learning_rate.is_none_or(|r| r.is_finite() && r > 0.0),
            "--intrinsics-learning-rate must be positive"
        );
        Ok(())
    }

    /// The objective's weights, the depth range and the start priors.
    fn check_objective(&self) -> Result<()> {
        let (lo, hi) = (self.objective.min_depth, self.objective.max_depth);
        ensure!(
            lo.is_finite() && hi.is_finite() && lo > 0.0 && lo < hi,
            "the depth range must satisfy 0 < --min-depth < --max-depth (got {lo} and {hi})"
        );
        ensure!(
            self.objective.smoothness.is_finite() && self.objective.smoothness >= 0.0,
            "--disparity-smoothness must be a non-negative number"
        );
        ensure!(
            self.objective.velocity_weight.is_finite() && self.objective.velocity_weight >= 0.0,
            "--velocity-weight must be a non-negative number"
        );
        ensure!(
            self.initial_depth.is_none_or(|d| d > lo && d < hi),
            "--initial-depth must lie inside the depth range ({lo}, {hi}) m"
        );
        ensure!(
            self.initial_motion.is_none_or(f32::is_finite),
            "--initial-motion must be a number of metres per frame"
        );
        ensure!(
            self.net.pose_model != PoseModel::Posecnn || self.initial_motion.is_none_or(|d| d == 0.0),
            "--pose-model-type posecnn predicts its translation in units of the mean inverse depth, so a prior in \
             metres does not apply: give --initial-motion 0 (the demo preset sets one)"
        );
        let supervision = self.objective.supervision;
        ensure!(
            self.objective.supervision_weight.is_finite() && self.objective.supervision_weight > 0.0,
            "--supervision-weight must be a positive number"
        );
        ensure!(
            self.net.pose || !supervision.self_supervised() || self.frame_ids.len() < 2,
            "training on frames of a sequence needs the pose network"
        );
        let fm = self.objective.feature_metric;
        ensure!(fm.is_finite() && fm >= 0.0, "--feature-metric must be a non-negative weight");
        let scales = self.objective.scales;
        ensure!(scales.contains(0), "--scales must include 0, the scale predictions are made at");
        ensure!(
            scales == crate::loss::objective::Scales::ALL || !supervision.supervised(),
            "--scales applies to the view-synthesis loss alone; the depth supervision uses every scale"
        );
        ensure!(
            !self.objective.v1_multiscale || fm == 0.0,
            "--v1-multiscale compares each scale at its own resolution; the feature-metric term is at full \
             resolution: give --feature-metric 0"
        );
        ensure!(
            fm == 0.0 || supervision.self_supervised(),
            "--feature-metric goes with the view-synthesis loss: --supervision both, not depth"
        );
        if self.objective.predictive_mask {
            ensure!(
                self.objective.reprojection.disable_automasking,
                "--predictive-mask replaces auto-masking: add --disable-automasking (Monodepth2 asserts the same)"
            );
            ensure!(
                supervision.self_supervised(),
                "--predictive-mask masks the view-synthesis loss: --supervision both, not depth"
            );
        }
        Ok(())
    }

    /// The data (sequences), the frames a sample reads, the networks and the memory a step
    /// needs.
    fn check_frames(&self) -> Result<()> {
        let supervision = self.objective.supervision;
        if let Some(seq) = &self.sequences {
            seq.check()?;
            ensure!(
                self.val_split_file.is_none(),
                "--val-split-file goes with --split-file; sequences take --val-sequences or --val-fraction"
            );
            ensure!(
                !self.kitti_default_k,
                "--kitti-default-k is for KITTI's layout; sequences take --intrinsics or --fov"
            );
        }
        let ids = &self.frame_ids;
        if self.layout == crate::data::kitti::Layout::Odometry {
            ensure!(self.sequences.is_none(), "--dataset kitti-odom reads --data-path, not --sequences");
            ensure!(
                !supervision.supervised(),
                "--supervision needs ground-truth depth, which the KITTI odometry layout does not have"
            );
        }
        if !supervision.self_supervised() {
            ensure!(
                self.objective.motion == crate::loss::velocity::Motion::None,
                "--motion goes with the view-synthesis loss: --supervision both, not depth"
            );
            ensure!(
                self.sequences.as_ref().is_none_or(|s| s.learn_intrinsics.is_none()),
                "--intrinsics learn needs the view-synthesis loss: --supervision both, not depth"
            );
            ensure!(ids == &[0], "--supervision depth reads the target frame alone (frame ids [0])");
            self.net.check()?;
            return self.net.check_memory(self.batch_size, Some(1), "--height/--width/--batch-size");
        }
        let distinct = ids.iter().enumerate().all(|(i, a)| !ids[..i].contains(a));
        let list = ids.iter().map(i32::to_string).collect::<Vec<_>>().join(",");
        ensure!(
            ids.len() >= 2 || self.stereo.is_some(),
            "--frame-ids {list}: no source frame to synthesise the target from; add one (0,-1,1) or --stereo (the \
             other camera of the pair: stereo training, Monodepth2's S)"
        );
        ensure!(
            !ids.is_empty() && ids[0] == 0 && distinct,
            "--frame-ids {list}: the target 0 first, then the source frames, each offset once"
        );
        if let Some(stereo) = self.stereo {
            if let crate::data::dataset::Stereo::Baseline(b) = stereo {
                ensure!(b.is_finite() && b > 0.0, "--stereo-baseline must be a positive number of metres (got {b})");
            }
            ensure!(
                ids.len() >= 2 || self.objective.motion == crate::loss::velocity::Motion::None,
                "--motion needs temporal source frames (--frame-ids 0,-1,1); with --frame-ids 0 the stereo pair's \
                 baseline already gives the scale"
            );
        }
        ensure!(
            ids.iter().all(|i| i.unsigned_abs() <= MAX_FRAME_OFFSET),
            "--frame-ids: offsets of at most {MAX_FRAME_OFFSET} frames"
        );
        self.net.check()?;
        let frames = ids.len() + usize::from(self.stereo.is_some());
        self.net.check_memory(self.batch_size, Some(frames), "--height/--width/--batch-size")
    }

    /// Sets the objective's depth supervision; the depth loss alone (`Supervision::Depth`)
    /// reads the target frame only and trains no pose network, and the view-synthesis loss's
    /// feature-metric term (the demo preset's) goes with it.
    pub fn set_supervision(&mut self, supervision: crate::loss::supervision::Supervision) {
        self.objective.supervision = supervision;
        if !supervision.self_supervised() {
            self.frame_ids = vec![0];
            self.net.pose = false;
            self.objective.feature_metric = 0.0;
        }
    }

    /// The image file extension of the data set.
    pub fn ext(&self) -> &'static str {
        if self.png { "png" } else { "jpg" }
    }

    /// Whether the step or time budget is spent at `step` after `seconds` of training.
    pub fn out_of_budget(&self, step: usize, seconds: f64) -> bool {
        self.steps.is_some_and(|s| step >= s) || self.max_minutes.is_some_and(|m| seconds >= m * 60.0)
    }
}

/// `lr * gamma^(epoch / step)`: the paper's "x0.1 after 15 epochs".
pub fn learning_rate(opts: &TrainOptions, epoch: usize) -> f64 {
    opts.learning_rate * schedule(opts, epoch)
}

/// The learned intrinsics' rate at `epoch`.
pub fn intrinsics_learning_rate(opts: &TrainOptions, epoch: usize) -> f64 {
    opts.intrinsics_learning_rate.unwrap_or(opts.learning_rate * INTRINSICS_RATE_FACTOR) * schedule(opts, epoch)
}

/// The pose network's rate at `epoch` (its own, or the depth network's).
pub fn pose_learning_rate(opts: &TrainOptions, epoch: usize) -> f64 {
    opts.pose_learning_rate.unwrap_or(opts.learning_rate) * schedule(opts, epoch)
}

fn schedule(opts: &TrainOptions, epoch: usize) -> f64 {
    opts.scheduler_gamma.powi((epoch / opts.scheduler_step.max(1)) as i32)
}

/// Option defaults of `swindepth train`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Preset {
    /// The paper: SwinDepth at 192x640, batch 12, Adam 1e-4 for 40 epochs, x0.1 after 15.
    Paper,
    /// The demo: a small SwinDepth at 64x224 that learns the synthetic world in minutes.
    Demo,
}

/// The demo's network: C = 32, depths (2, 2, 2, 2), heads (1, 2, 4, 8), window 4; DCMNet with
/// C' = 32; input 64x224 (the 96x320 world resized: 2.1x fewer pixels, so about twice the
/// steps in the demo's minutes).
pub fn demo_net() -> NetConfig {
    let swin = SwinConfig {
        embed_dim: 32,
        depths: vec![2, 2, 2, 2],
        num_heads: vec![1, 2, 4, 8],
        drop_path_rate: 0.1,
        ..SwinConfig::swindepth()
    };
    let dcm = DcmConfig { in_channels: swin.num_features(), channels: 32, ..DcmConfig::swindepth() };
    NetConfig {
        encoder: EncoderConfig::Swin(swin),
        decoder: DecoderConfig::Dcmnet(dcm),
        height: 64,
        width: 224,
        pose: true,
        pose_input_scale: 2,
        // Measured: on kitti_tiny's 30-step fit the official kaiming fan-out start gives
        // abs_rel 0.434 against 0.367 for the uniform one (constant depth: 0.454).
        init: Init::Uniform,
        // Translation in metres from the start (with `initial_motion`, see Preset::Demo).
        translation_gain: 100.0,
        pose_model: PoseModel::SeparateResnet,
        pose_frames: 2,
    }
}

impl Preset {
    /// The preset's options for a training split of a data folder.
    pub fn options(self, data_path: PathBuf, split_file: PathBuf) -> TrainOptions {
        let paper = TrainOptions {
            data_path,
            split_file,
            sequences: None,
            sequences_read: None,
            val_split_file: None,
            net: NetConfig::swindepth(),
            frame_ids: vec![0, -1, 1],
            stereo: None,
            layout: Default::default(),
            png: false,
            kitti_default_k: false,
            batch_size: 12,
            epochs: 40,
            learning_rate: 1e-4,
            scheduler_step: 15,
            scheduler_gamma: 0.1,
            objective: ObjectiveOptions::default(),
            seed: 0,
            num_workers: std::thread::available_parallelism().map_or(2, |n| n.get()).min(4),
            log_every: 1,
            steps: None,
            max_minutes: None,
            weights_init: Vec::new(),
            weights_init_part: InitPart::All,
            val_samples: Some(500),
            eval_max_depth: crate::eval::metrics::MAX_DEPTH,
            checkpoint_every: None,
            keep_checkpoints: default_keep(),
            keep_epoch_weights: None,
            initial_depth: None,
            initial_motion: None,
            pose_learning_rate: None,
            intrinsics_learning_rate: None,
            color_jitter: crate::data::augment::JitterDraws::PerFrame,
        };
        match self {
            Preset::Paper => paper,
            // The demo starts from a driving camera's priors, measured on the demo world
            // (docs/demo.md): disparity heads at 10 m and the pose network at 1 m
            // forward per frame (KITTI: about 1 m at 10 Hz). From the official start (0.2 m,
            // no motion) the pose network settled on a lateral motion and abs_rel stayed
            // near 0.46; from these it finds the forward motion in the first epoch (0.24).
            // FeatDepth's feature-metric term (weight 1): on the demo world it moved every
            // comparison measured (monocular seeds 0 and 1, velocity, exact poses;
            // docs/demo.md, "The supervised ceiling"), the near band most, at 2.4-2.6x the step.
            Preset::Demo => TrainOptions {
                net: demo_net(),
                objective: ObjectiveOptions { feature_metric: 1.0, ..paper.objective },
                initial_depth: Some(10.0),
                initial_motion: Some(1.0),
                png: true,
                batch_size: 6,
                epochs: 8,
                learning_rate: 3e-4,
                scheduler_step: 6,
                val_samples: Some(48),
                // Monodepth2's one jitter per sample: the pose network sees its frames alike.
                color_jitter: crate::data::augment::JitterDraws::PerSample,
                ..paper
            },
        }
    }
}

/// The depth encoder a run may choose (`--encoder`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum EncoderChoice {
    /// The paper's Swin Transformer encoder.
    Swindepth,
    /// ResNet-18 (Monodepth2's encoder).
    Resnet18,
    /// ResNet-34 (Monodepth2's `--num_layers 34`).
    Resnet34,
    /// ResNet-50.
    Resnet50,
    /// ResNet-152 (Monodepth2's `--num_layers 152`).
    Resnet152,
    /// ResNet-101 with dilated layers 3 and 4 (the ablation's).
    Resnet101Dilated,
    /// ViT-B/16 (timm's).
    VitB16,
    /// DeiT-B (timm's).
    DeitB,
}

/// The depth decoder a run may choose (`--decoder`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DecoderChoice {
    /// The paper's DCMNet.
    Dcmnet,
    /// Monodepth2's U-Net decoder.
    Unet,
}

/// What may change when a run is resumed: where it stops and how fast it reads.
#[derive(Clone, Debug, Default)]
pub struct RunLimits {
    /// Epochs in all (the run's own where not given).
    pub epochs: Option<usize>,
    /// Stop after this many steps in all.
    pub steps: Option<usize>,
    /// Stop after this many minutes of training.
    pub max_minutes: Option<f64>,
    /// Threads decoding and augmenting images.
    pub num_workers: Option<usize>,
    /// Also checkpoint every this many steps.
    pub checkpoint_every: Option<usize>,
    /// Checkpoints kept in `checkpoints/`.
    pub keep_checkpoints: Option<usize>,
    /// Per-epoch weights kept (`Some(None)`: all).
    pub keep_epoch_weights: Option<Option<usize>>,
}

impl RunLimits {
    /// Writes the limits given into `o`, keeping its own where none is given.
    pub fn apply(&self, o: &mut TrainOptions) {
        o.epochs = self.epochs.unwrap_or(o.epochs);
        o.steps = self.steps.or(o.steps);
        o.max_minutes = self.max_minutes.or(o.max_minutes);
        o.num_workers = self.num_workers.unwrap_or(o.num_workers);
        o.checkpoint_every = self.checkpoint_every.or(o.checkpoint_every);
        o.keep_checkpoints = self.keep_checkpoints.unwrap_or(o.keep_checkpoints);
        o.keep_epoch_weights = self.keep_epoch_weights.unwrap_or(o.keep_epoch_weights);
    }
}

/// The options a user gives for a new run; what is not given comes from the preset.
#[derive(Clone, Debug, Default)]
pub struct Overrides {
    /// `--val-split-file`.
    pub val_split_file: Option<PathBuf>,
    /// Train on these sequences (with `apply_sequences`).
    pub sequences: Option<crate::data::sequences::SequenceOptions>,
    /// A named architecture: its encoder and decoder (with `--encoder`/`--decoder` and the
    /// DCMNet ablations, an error).
    pub model: Option<crate::model::architecture::Architecture>,
    /// `--encoder`: the depth encoder.
    pub encoder: Option<EncoderChoice>,
    /// `--decoder`: the depth decoder.
    pub decoder: Option<DecoderChoice>,
    /// DCMNet ablations: no pyramid pooling, no top-down addition, no dense concatenation.
    pub no_ppm: bool,
    /// `--no-top-down`.
    pub no_top_down: bool,
    /// `--no-dense`.
    pub no_dense: bool,
    /// `--init`: how the convolutions start.
    pub init: Option<Init>,
    /// `--pose-input-scale`: the pose network's frames pooled by this factor.
    pub pose_input_scale: Option<usize>,
    /// `--translation-gain`: the pose translation's factor over Monodepth2's x0.01.
    pub translation_gain: Option<f32>,
    /// `--pose-model-type`: Monodepth2's pose ablation.
    pub pose_model: Option<PoseModel>,
    /// `--pose-model-input all`: the pose network sees every frame at once.
    pub pose_input_all: bool,
    /// `--color-jitter`: one jitter per sample or per frame.
    pub color_jitter: Option<crate::data::augment::JitterDraws>,
    /// `--initial-depth`: the disparity heads' start, metres.
    pub initial_depth: Option<f32>,
    /// `--initial-motion`: the pose network's start, metres per frame forward.
    pub initial_motion: Option<f32>,
    /// `--pose-learning-rate`: the pose network's own Adam rate.
    pub pose_learning_rate: Option<f64>,
    /// `--intrinsics-learning-rate`: the learned intrinsics' Adam rate.
    pub intrinsics_learning_rate: Option<f64>,
    /// `--height`: the training height (a multiple of 32).
    pub height: Option<usize>,
    /// `--width`: the training width (a multiple of 32).
    pub width: Option<usize>,
    /// `--frame-ids`: frame offsets, the target first.
    pub frame_ids: Option<Vec<i32>>,
    /// `--stereo` (and `--stereo-baseline`): the stereo pair's other camera as a source.
    pub stereo: Option<crate::data::dataset::Stereo>,
    /// `--dataset`: the KITTI folder layout.
    pub layout: Option<crate::data::kitti::Layout>,
    /// `--png`: images are `.png`.
    pub png: bool,
    /// Images are JPEG even where the preset says PNG.
    pub jpg: bool,
    /// `--kitti-default-k`: Monodepth2's normalised KITTI intrinsics.
    pub kitti_default_k: bool,
    /// `--batch-size`.
    pub batch_size: Option<usize>,
    /// `--learning-rate`.
    pub learning_rate: Option<f64>,
    /// `--scheduler-step`: epochs between the rate's reductions.
    pub scheduler_step: Option<usize>,
    /// `--scale-weighting`: how the four scales' losses are weighted.
    pub scale_weighting: Option<crate::loss::objective::ScaleWeighting>,
    /// `--disparity-smoothness`: the smoothness weight (Monodepth2: 1e-3).
    pub disparity_smoothness: Option<f32>,
    /// `--motion`: known motion (velocity or poses) for metric scale.
    pub motion: Option<crate::loss::velocity::Motion>,
    /// `--velocity-weight`: the velocity loss's weight.
    pub velocity_weight: Option<f32>,
    /// `--supervision`: ground-truth depth in the loss. `depth` takes the pose network and
    /// the source frames away (the target only).
    pub supervision: Option<crate::loss::supervision::Supervision>,
    /// `--supervision-loss`: SILog or BerHu.
    pub supervision_loss: Option<crate::loss::supervision::DepthLoss>,
    /// `--supervision-weight`: the depth loss's weight.
    pub supervision_weight: Option<f32>,
    /// `--feature-metric`: the weight of FeatDepth's feature-metric error (0: off).
    pub feature_metric: Option<f32>,
    /// `--min-depth`: the near end of `disp_to_depth`, metres.
    pub min_depth: Option<f32>,
    /// `--max-depth`: the far end of `disp_to_depth`, metres.
    pub max_depth: Option<f32>,
    /// `--avg-reprojection`: the mean over sources instead of the per-pixel minimum.
    pub avg_reprojection: bool,
    /// `--disable-automasking`.
    pub disable_automasking: bool,
    /// `--no-ssim`: the L1 error alone.
    pub no_ssim: bool,
    /// `--scales`: the decoder scales the loss uses.
    pub scales: Option<crate::loss::objective::Scales>,
    /// `--v1-multiscale`: each scale's loss at its own resolution.
    pub v1_multiscale: bool,
    /// `--predictive-mask`: Monodepth2's predictive-mask baseline (a mask decoder).
    pub predictive_mask: bool,
    /// `--seed`.
    pub seed: Option<u64>,
    /// `--log-every`: steps between log lines.
    pub log_every: Option<usize>,
    /// `--weights-init`: initial weights, loaded in order.
    pub weights_init: Vec<PathBuf>,
    /// `--weights-init-part`: which part of them.
    pub weights_init_part: Option<InitPart>,
    /// `--val-samples`: validate on at most this many samples.
    pub val_samples: Option<usize>,
    /// Where the run stops and how fast it reads.
    pub limits: RunLimits,
}

impl Overrides {
    /// The options of a new run on `data_path`/`split_file`: `preset`'s, overridden by these.
    /// Paths are made absolute, so that the run resumes from any working directory.
    pub fn apply(&self, preset: Preset, data_path: PathBuf, split_file: PathBuf) -> Result<TrainOptions> {
        let mut o = preset.options(absolute(&data_path)?, absolute(&split_file)?);
        o.val_split_file = self.val_split_file.as_deref().map(absolute).transpose()?;
        o.net = self.network(o.net)?;
        o.frame_ids = self.frame_ids.clone().unwrap_or(o.frame_ids);
        if self.pose_input_all {
            // Monodepth2's `num_pose_frames`: every input frame (the stereo view aside).
            o.net.pose_frames = o.frame_ids.len().max(2);
        }
        o.layout = self.layout.unwrap_or(o.layout);
        if let Some(stereo) = self.stereo {
            o.stereo = Some(stereo);
            // S: no temporal source, no pose network (Monodepth2's `use_pose_net`).
            o.net.pose &= o.frame_ids.len() > 1;
            o.objective.known_baseline = stereo == crate::data::dataset::Stereo::Calibrated;
        }
        ensure!(!(self.png && self.jpg), "--png and --jpg exclude each other");
        o.png = (o.png || self.png) && !self.jpg;
        o.kitti_default_k |= self.kitti_default_k;
        o.batch_size = self.batch_size.unwrap_or(o.batch_size);
        o.learning_rate = self.learning_rate.unwrap_or(o.learning_rate);
        o.pose_learning_rate = self.pose_learning_rate.or(o.pose_learning_rate);
        o.intrinsics_learning_rate = self.intrinsics_learning_rate.or(o.intrinsics_learning_rate);
        o.initial_depth = self.initial_depth.or(o.initial_depth);
        o.initial_motion = self.initial_motion.or(o.initial_motion);
        o.scheduler_step = self.scheduler_step.unwrap_or(o.scheduler_step);
        o.color_jitter = self.color_jitter.unwrap_or(o.color_jitter);
        let obj = &mut o.objective;
        obj.scale_weighting = self.scale_weighting.unwrap_or(obj.scale_weighting);
        obj.smoothness = self.disparity_smoothness.unwrap_or(obj.smoothness);
        obj.motion = self.motion.unwrap_or(obj.motion);
        obj.velocity_weight = self.velocity_weight.unwrap_or(obj.velocity_weight);
        obj.supervision_loss = self.supervision_loss.unwrap_or(obj.supervision_loss);
        obj.supervision_weight = self.supervision_weight.unwrap_or(obj.supervision_weight);
        obj.min_depth = self.min_depth.unwrap_or(obj.min_depth);
        obj.max_depth = self.max_depth.unwrap_or(obj.max_depth);
        obj.reprojection.avg_reprojection |= self.avg_reprojection;
        obj.reprojection.disable_automasking |= self.disable_automasking;
        obj.no_ssim |= self.no_ssim;
        obj.scales = self.scales.unwrap_or(obj.scales);
        obj.v1_multiscale |= self.v1_multiscale;
        obj.predictive_mask |= self.predictive_mask;
        if let Some(supervision) = self.supervision {
            if !supervision.self_supervised() {
                // The depth loss alone: no pose network to train, the target frame only (what
                // else does not go with it, `check` refuses).
                ensure!(
                    self.frame_ids.is_none(),
                    "--frame-ids has no use with --supervision depth (the target frame alone is read)"
                );
            }
            o.set_supervision(supervision);
        }
        // After the supervision, which drops the preset's term: a given one stays, for `check`.
        o.objective.feature_metric = self.feature_metric.unwrap_or(o.objective.feature_metric);
        o.seed = self.seed.unwrap_or(o.seed);
        self.limits.apply(&mut o);
        o.log_every = self.log_every.unwrap_or(o.log_every);
        o.weights_init = self.weights_init.iter().map(|p| absolute(p)).collect::<Result<_>>()?;
        o.weights_init_part = self.weights_init_part.unwrap_or(o.weights_init_part);
        o.val_samples = self.val_samples.or(o.val_samples);
        Ok(o)
    }

    /// The options of a new run on the sequences of `self.sequences`: `preset`'s, overridden
    /// by these; without `--width`, the width keeps the first sequence's aspect ratio at the
    /// training height (rounded to a multiple of 32), without `--height` too, the preset's
    /// height.
    pub fn apply_sequences(&self, preset: Preset) -> Result<TrainOptions> {
        let mut seq = self.sequences.clone().context("no sequences")?;
        seq.dir = absolute(&seq.dir)?;
        seq.val_dir = seq.val_dir.as_deref().map(absolute).transpose()?;
        let mut me = self.clone();
        if me.width.is_none() {
            let first = crate::data::sequences::discover(&seq.dir)?.remove(0).1;
            let stored = crate::data::sequences::stored_size(&first)?;
            let height = me.height.unwrap_or(preset.options(PathBuf::new(), PathBuf::new()).net.height);
            me.width = Some(crate::data::sequences::default_width(stored, height, 32));
        }
        let mut o = me.apply(preset, seq.dir.clone(), seq.dir.clone())?;
        o.sequences = Some(seq);
        Ok(o)
    }

    /// The preset's network with the chosen encoder, decoder (DCMNet wired to the encoder's
    /// channels, with the ablations) and input size.
    fn network(&self, mut net: NetConfig) -> Result<NetConfig> {
        if let Some(arch) = self.model {
            ensure!(
                self.encoder.is_none() && self.decoder.is_none() && !(self.no_ppm || self.no_top_down || self.no_dense),
                "--model {} names the encoder and decoder: it excludes --encoder, --decoder and the DCMNet ablations",
                arch.name()
            );
            let named = arch.config();
            (net.encoder, net.decoder) = (named.encoder, named.decoder);
        }
        if let Some(e) = self.encoder {
            net.encoder = match e {
                EncoderChoice::Swindepth => EncoderConfig::Swin(SwinConfig::swindepth()),
                EncoderChoice::Resnet18 => EncoderConfig::Resnet(ResnetLayers::R18),
                EncoderChoice::Resnet34 => EncoderConfig::Resnet(ResnetLayers::R34),
                EncoderChoice::Resnet50 => EncoderConfig::Resnet(ResnetLayers::R50),
                EncoderChoice::Resnet152 => EncoderConfig::Resnet(ResnetLayers::R152),
                EncoderChoice::Resnet101Dilated => EncoderConfig::DilatedResnet(ResnetLayers::R101),
                EncoderChoice::VitB16 => EncoderConfig::Vit(crate::model::vit::VitConfig::vit_b16()),
                EncoderChoice::DeitB => EncoderConfig::Vit(crate::model::vit::VitConfig::deit_b()),
            };
        }
        let decoder = self.decoder.unwrap_or(match net.decoder {
            DecoderConfig::Unet => DecoderChoice::Unet,
            DecoderConfig::Dcmnet(_) => DecoderChoice::Dcmnet,
        });
        let ablated = self.no_ppm || self.no_top_down || self.no_dense;
        ensure!(
            decoder == DecoderChoice::Dcmnet || !ablated,
            "--no-ppm, --no-top-down and --no-dense are DCMNet ablations"
        );
        net.decoder = match decoder {
            DecoderChoice::Unet => DecoderConfig::Unet,
            DecoderChoice::Dcmnet => {
                let mut d = match &net.decoder {
                    DecoderConfig::Dcmnet(d) => d.clone(),
                    DecoderConfig::Unet => DcmConfig::swindepth(),
                };
                d.in_channels = net.encoder_channels();
                d.ppm &= !self.no_ppm;
                d.top_down &= !self.no_top_down;
                d.dense &= !self.no_dense;
                DecoderConfig::Dcmnet(d)
            }
        };
        net.init = self.init.unwrap_or(net.init);
        net.pose_input_scale = self.pose_input_scale.unwrap_or(net.pose_input_scale);
        net.translation_gain = self.translation_gain.unwrap_or(net.translation_gain);
        net.pose_model = self.pose_model.unwrap_or(net.pose_model);
        net.height = self.height.unwrap_or(net.height);
        net.width = self.width.unwrap_or(net.width);
        net.check()?;
        Ok(net)
    }
}

/// `path` made absolute against the working directory (not resolved: it need not exist yet).
fn absolute(path: &std::path::Path) -> Result<PathBuf> {
    std::path::absolute(path).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))
}
