//! `swindepth train`: a new run (the preset's options overridden by the flags) or `--resume`.

use std::path::PathBuf;

use crate::loss::objective::ScaleWeighting;
use crate::loss::supervision::DepthLoss;
use crate::train::options::{DecoderChoice, EncoderChoice, Overrides, RunLimits};
use crate::train::trainer::MessageHook;
use crate::train::{Preset, RunDir, StepHook, StepInfo, Trainer};
use crate::weights::InitPart;
use anyhow::{Context, Result};
use clap::Args;

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum PresetArg {
    /// The paper: SwinDepth at 192x640, batch 12, Adam 1e-4 for 40 epochs, x0.1 after 15.
    Paper,
    /// The demo: a small SwinDepth at 64x224 that learns the synthetic world in minutes.
    Demo,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum EncoderArg {
    Swindepth,
    Resnet18,
    Resnet34,
    Resnet50,
    Resnet152,
    /// ResNet-101, layers 3 and 4 dilated (output stride 8).
    Resnet101Dilated,
    /// timm's ViT-B/16 (one 1/16 map: U-Net without skips).
    VitB16,
    /// timm's DeiT-B.
    DeitB,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum DecoderArg {
    Dcmnet,
    Unet,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum ScaleWeightingArg {
    /// The official SwinDepth code: scale `s` weighted by `10^-s`, the sum divided by 1.111.
    Official,
    /// Monodepth2: the mean over scales.
    Monodepth2,
}

/// `--supervision-loss` ([`crate::loss::supervision::DepthLoss`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum SupervisionLossArg {
    /// Eigen et al.'s scale-invariant log error, lambda 0.85 (BTS's square-root form).
    Silog,
    /// The reverse Huber of Laina et al. on metres.
    Berhu,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum InitArg {
    Official,
    Uniform,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum InitPartArg {
    /// Depth encoder only.
    Encoder,
    /// Every network in the file.
    All,
}

/// `--intrinsics`: given in pixels, or learned.
#[derive(Clone, Copy, Debug)]
enum IntrinsicsArg {
    Pixels([f64; 4]),
    Learn(crate::data::sequences::LearnIntrinsics),
}

fn parse_intrinsics(s: &str) -> Result<IntrinsicsArg, String> {
    use crate::data::sequences::LearnIntrinsics;
    match s {
        "learn" => return Ok(IntrinsicsArg::Learn(LearnIntrinsics::Shared)),
        "learn-per-sequence" => return Ok(IntrinsicsArg::Learn(LearnIntrinsics::PerSequence)),
        _ => {}
    }
    let v: Vec<f64> = s
        .split(',')
        .map(|t| t.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|_| format!("'{s}': expected fx,fy,cx,cy (pixels), learn or learn-per-sequence"))?;
    match v[..] {
        [fx, fy, cx, cy] => Ok(IntrinsicsArg::Pixels([fx, fy, cx, cy])),
        _ => Err(format!("'{s}': {} numbers, expected fx,fy,cx,cy", v.len())),
    }
}

/// `--pose-model-type`: Monodepth2's pose networks.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum PoseModelArg {
    /// ResNet-18 on the stacked frames (the default, the paper's).
    SeparateResnet,
    /// Monodepth2's PoseDecoder on the depth encoder's features of each frame.
    Shared,
    /// Monodepth2's PoseCNN (Wang et al.), its translation times the mean inverse depth.
    Posecnn,
}

/// `--pose-model-input`: what the pose network sees at once.
#[derive(Clone, Copy, clap::ValueEnum)]
enum PoseInputArg {
    /// Each source with the target, in temporal order (the default).
    Pairs,
    /// Every frame at once, one transform per source.
    All,
}

/// `--color-jitter`: how often the colour jitter is drawn.
#[derive(Clone, Copy, clap::ValueEnum)]
enum JitterArg {
    /// One jitter for all the sample's frames (Monodepth2).
    PerSample,
    /// One per frame (the official SwinDepth trainer).
    PerFrame,
}

/// `--dataset`: which KITTI layout `--data-path` is in.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum DatasetArg {
    /// KITTI raw (DATE/DRIVE_sync/image_02/data), as the Eigen splits.
    Kitti,
    /// KITTI odometry (sequences/NN/image_2), as Monodepth2's odom split.
    KittiOdom,
}

#[derive(Args)]
#[command(allow_negative_numbers = true)]
pub struct TrainArgs {
    /// The data folder (KITTI raw layout; a `swindepth synth` world is one).
    #[arg(long, required_unless_present_any = ["resume", "sequences"], conflicts_with_all = ["resume", "sequences"])]
    data_path: Option<PathBuf>,
    /// Training split file (Monodepth2 format: `folder frame side`).
    #[arg(long, required_unless_present_any = ["resume", "sequences"], conflicts_with_all = ["resume", "sequences"])]
    split_file: Option<PathBuf>,
    /// Train on your own camera: a folder whose subfolders of frames (png/jpg, in name order)
    /// and video files (mp4 mov mkv avi webm) are sequences; no split files.
    #[arg(long, conflicts_with = "resume")]
    sequences: Option<PathBuf>,
    /// Validation sequences (default: the last --val-fraction of each sequence).
    #[arg(long, requires = "sequences")]
    val_sequences: Option<PathBuf>,
    /// The share of each sequence held out for validation without --val-sequences.
    #[arg(long, requires = "sequences", conflicts_with = "val_sequences", default_value_t = 0.1)]
    val_fraction: f64,
    /// The camera's intrinsics: fx,fy,cx,cy in pixels of the stored frames; `learn` (one K
    /// for all sequences, learned with the networks) or `learn-per-sequence` (default: each
    /// sequence's cam.txt, SC-Depth's 3x3 K).
    #[arg(long, requires = "sequences", value_parser = parse_intrinsics, allow_hyphen_values = true)]
    intrinsics: Option<IntrinsicsArg>,
    /// An approximate camera: this horizontal field of view in degrees, the principal point
    /// at the centre (with --intrinsics learn: where the learned K starts).
    #[arg(long, requires = "sequences")]
    fov: Option<f64>,
    /// The learned intrinsics' Adam rate (default: 10x --learning-rate).
    #[arg(long, requires = "intrinsics", conflicts_with = "resume")]
    intrinsics_learning_rate: Option<f64>,
    /// Keep frames at about this rate (videos by their timestamps; folders with
    /// --source-fps). KITTI's 10 fps is what the presets were tuned for.
    #[arg(long, requires = "sequences")]
    fps: Option<f64>,
    /// The frame rate image folders were recorded at (for --fps).
    #[arg(long, requires = "sequences")]
    source_fps: Option<f64>,
    /// Frames whose mean absolute grey difference to the last kept one is below this are
    /// static and dropped.
    #[arg(long, requires = "sequences", default_value_t = crate::data::sequences::DEFAULT_STATIC_THRESHOLD)]
    static_threshold: f64,
    /// Where videos' decoded frames are cached at the training size, to be read per batch
    /// (default: the run folder's frame-cache/; a folder shared between runs decodes each
    /// video once for all of them).
    #[arg(long, requires = "sequences")]
    frame_cache: Option<PathBuf>,
    /// Keep videos' decoded frames in memory instead of the frame cache (short clips: no
    /// disk written; a minute of 30 fps at 192x352 is 365 MB).
    #[arg(long, requires = "sequences", conflicts_with = "frame_cache")]
    frames_in_memory: bool,
    /// Validation split file (validated on at the end of every epoch).
    #[arg(long, conflicts_with = "resume")]
    val_split_file: Option<PathBuf>,
    /// Run folder (options.json, log.jsonl, weights.safetensors, checkpoints/, loss.png).
    #[arg(long, required_unless_present = "resume", conflicts_with = "resume")]
    out: Option<PathBuf>,
    /// Continue the run in this folder from its newest checkpoint, with its options (only
    /// --epochs, --steps, --max-minutes, --num-workers and --device may change).
    #[arg(long)]
    resume: Option<PathBuf>,
    /// Defaults for everything not given: `paper` (SwinDepth at 192x640, batch 12, 40 epochs)
    /// or `demo` (a small SwinDepth at 64x224 that trains in minutes on a CPU).
    #[arg(long, conflicts_with = "resume", value_enum, default_value = "paper")]
    preset: PresetArg,
    /// A named architecture of the paper's ablation tables (`swindepth info` lists them):
    /// its encoder and decoder; the rest (input size, batch, ...) from the preset.
    #[arg(long, conflicts_with_all = ["resume", "encoder", "decoder", "no_ppm", "no_top_down", "no_dense"],
        value_parser = super::architecture_parser())]
    model: Option<crate::model::architecture::Architecture>,
    #[arg(long, conflicts_with = "resume", value_enum)]
    encoder: Option<EncoderArg>,
    #[arg(long, conflicts_with = "resume", value_enum)]
    decoder: Option<DecoderArg>,
    /// DCMNet ablation: a plain 1x1 lateral instead of the pyramid pooling module.
    #[arg(long, conflicts_with = "resume")]
    no_ppm: bool,
    /// DCMNet ablation: no top-down cascade addition.
    #[arg(long, conflicts_with = "resume")]
    no_top_down: bool,
    /// DCMNet ablation: each scale uses only its own level (no dense concatenation).
    #[arg(long, conflicts_with = "resume")]
    no_dense: bool,
    /// How the ConvModule and ResNet convolutions start: as the official code (kaiming normal,
    /// fan-out) or PyTorch's default uniform (default: the preset's).
    #[arg(long, conflicts_with = "resume", value_enum)]
    init: Option<InitArg>,
    /// The pose network sees its frames average-pooled by this factor (1: full size, as the
    /// paper; default: the preset's).
    #[arg(long, conflicts_with = "resume")]
    pose_input_scale: Option<usize>,
    /// Start the disparity heads at this depth in metres (beyond the paper; default: sigmoid
    /// 0.5, as the official code).
    #[arg(long, conflicts_with = "resume")]
    initial_depth: Option<f32>,
    /// Start the pose network predicting this forward motion in metres per frame (beyond the
    /// paper; default: about no motion, as the official code).
    #[arg(long, conflicts_with = "resume", allow_negative_numbers = true)]
    initial_motion: Option<f32>,
    /// The pose network's own Adam rate (default: --learning-rate).
    #[arg(long, conflicts_with = "resume")]
    pose_learning_rate: Option<f64>,
    /// The pose translation is Monodepth2's (x0.01) times this (default 1, the paper; 100 with
    /// known motion in metres lets a fresh pose network reach metres per frame).
    #[arg(long, conflicts_with = "resume")]
    translation_gain: Option<f32>,
    /// Monodepth2's pose ablation (--pose_model_type): separate-resnet (default), shared (its
    /// PoseDecoder on the depth encoder's features) or posecnn.
    #[arg(long, conflicts_with = "resume", value_enum)]
    pose_model_type: Option<PoseModelArg>,
    /// Monodepth2's --pose_model_input: pairs (default) or all (every frame at once, one
    /// transform per source; not with posecnn).
    #[arg(long, conflicts_with = "resume", value_enum)]
    pose_model_input: Option<PoseInputArg>,
    /// The colour jitter drawn once per sample for all its frames (Monodepth2's; the demo
    /// preset's) or per frame (the official SwinDepth trainer's; the paper preset's).
    #[arg(long, conflicts_with = "resume", value_enum)]
    color_jitter: Option<JitterArg>,
    #[arg(long, conflicts_with = "resume")]
    height: Option<usize>,
    #[arg(long, conflicts_with = "resume")]
    width: Option<usize>,
    /// Frame offsets, the target first (comma separated).
    #[arg(long, conflicts_with = "resume", value_delimiter = ',', allow_hyphen_values = true)]
    frame_ids: Option<Vec<i32>>,
    /// Stereo training (Monodepth2's --use_stereo): the other camera of each line's stereo
    /// pair (image_03 for an `l` line, image_02 for `r`) as one more source view with the
    /// pair's transform from the calibration (P_rect_02/P_rect_03), so that the depth comes
    /// out in metres. --frame-ids 0 --stereo is Monodepth2's S (no pose network), the default
    /// frames with --stereo its MS. With --sequences, a stereo rig: each sequence's second
    /// camera is NAME.right/ beside NAME/ (or NAME.right.mp4 beside NAME.mp4), the same
    /// frames, and its baseline is in stereo.txt (the sequence folder's, <stem>.stereo.txt
    /// beside a video, or DIR/stereo.txt: the baseline in metres, or the right camera's
    /// centre x y z in the left camera's frame).
    #[arg(long, conflicts_with = "resume")]
    stereo: bool,
    /// The layout of --data-path (Monodepth2's --dataset): KITTI raw, or KITTI odometry
    /// (sequences/NN/image_{2,3}/%06d, calib.txt, poses/NN.txt; split lines `N FRAME l|r`,
    /// Monodepth2's odom split; its default intrinsics, as Monodepth2).
    #[arg(long, conflicts_with = "resume", value_enum)]
    dataset: Option<DatasetArg>,
    /// The stereo baseline in metres instead of the calibration's (Monodepth2's convention:
    /// 0.1, whose depths are evaluated with --pred-depth-scale 5.4 on KITTI).
    #[arg(long, requires = "stereo", conflicts_with = "resume")]
    stereo_baseline: Option<f64>,
    /// Images are .png (default .jpg, as Monodepth2's KITTI conversion; the demo preset: png).
    #[arg(long, conflicts_with = "resume")]
    png: bool,
    /// Images are .jpg even where the preset says png.
    #[arg(long, conflicts_with_all = ["resume", "png"])]
    jpg: bool,
    /// Monodepth2's normalised KITTI intrinsics instead of the calibration files.
    #[arg(long, conflicts_with = "resume")]
    kitti_default_k: bool,
    #[arg(long, conflicts_with = "resume")]
    batch_size: Option<usize>,
    #[arg(long)]
    epochs: Option<usize>,
    #[arg(long, conflicts_with = "resume")]
    learning_rate: Option<f64>,
    /// Multiply the learning rate by 0.1 every this many epochs.
    #[arg(long, conflicts_with = "resume")]
    scheduler_step: Option<usize>,
    /// Per-scale loss weighting.
    #[arg(long, conflicts_with = "resume", value_enum)]
    scale_weighting: Option<ScaleWeightingArg>,
    #[arg(long, conflicts_with = "resume")]
    disparity_smoothness: Option<f32>,
    #[arg(long, conflicts_with = "resume")]
    min_depth: Option<f32>,
    #[arg(long, conflicts_with = "resume")]
    max_depth: Option<f32>,
    /// Known camera motion from the data set's poses (the synthetic world's poses.txt, KITTI's
    /// OXTS): PackNet-SfM's velocity loss, or the poses in place of the pose network.
    #[arg(long, conflicts_with = "resume", value_enum)]
    motion: Option<super::MotionArg>,
    /// Weight of the velocity loss (PackNet-SfM: 0.1).
    #[arg(long, conflicts_with = "resume")]
    velocity_weight: Option<f32>,
    /// Ground-truth depth in the loss, where every training (and validation) sample has it:
    /// the synthetic world's exact depth, KITTI's proj_depth/groundtruth PNGs, projected LiDAR
    /// (proj_depth/velodyne npz, or velodyne_points bins through the calibration), a
    /// sequence's depth/. The depth is then metric (scored without median scaling).
    #[arg(long, conflicts_with = "resume", value_enum)]
    supervision: Option<super::SupervisionArg>,
    /// The depth loss (default silog).
    #[arg(long, conflicts_with = "resume", value_enum)]
    supervision_loss: Option<SupervisionLossArg>,
    /// Weight of the depth loss (default 1; with --supervision both, against the
    /// view-synthesis loss).
    #[arg(long, conflicts_with = "resume")]
    supervision_weight: Option<f32>,
    /// Weight of FeatDepth's feature-metric error beside the photometric error (default: the
    /// preset's, 1 for demo, 0 (off) for paper): a small feature network, trained with the
    /// run and kept in its checkpoints, whose features vary across textureless regions.
    #[arg(long, conflicts_with = "resume")]
    feature_metric: Option<f32>,
    /// Average the reprojection errors over sources instead of the per-pixel minimum.
    #[arg(long, conflicts_with = "resume")]
    avg_reprojection: bool,
    #[arg(long, conflicts_with = "resume")]
    disable_automasking: bool,
    /// Loss ablation: the L1 error alone instead of 0.85 SSIM + 0.15 L1 (Monodepth2's
    /// --no_ssim).
    #[arg(long, conflicts_with = "resume")]
    no_ssim: bool,
    /// Loss ablation: the decoder scales the view-synthesis loss uses, comma separated
    /// (Monodepth2's --scales; default 0,1,2,3; 0 must be among them).
    #[arg(long, conflicts_with = "resume", value_delimiter = ',', value_parser = clap::value_parser!(u8).range(0..4))]
    scales: Option<Vec<u8>>,
    /// Loss ablation: each scale's loss at its own resolution, the disparity not upsampled
    /// (Monodepth2's --v1_multiscale).
    #[arg(long, conflicts_with = "resume")]
    v1_multiscale: bool,
    /// Loss ablation: Monodepth2's predictive-mask baseline (--predictive_mask, Zhou et al.'s
    /// explainability mask): a second decoder of the depth decoder's architecture predicts
    /// one mask per source frame that multiplies its reprojection error, with 0.2 BCE(mask,
    /// 1); it replaces auto-masking, so it needs --disable-automasking.
    #[arg(long, conflicts_with = "resume")]
    predictive_mask: bool,
    #[arg(long, conflicts_with = "resume")]
    seed: Option<u64>,
    /// Threads decoding and augmenting images in the background.
    #[arg(long)]
    num_workers: Option<usize>,
    #[arg(long, conflicts_with = "resume")]
    log_every: Option<usize>,
    /// Stop after this many steps in all (a checkpoint is written).
    #[arg(long)]
    steps: Option<usize>,
    /// Stop after this many minutes of training (a checkpoint is written).
    #[arg(long)]
    max_minutes: Option<f64>,
    /// Also write a checkpoint every this many steps (besides every epoch end).
    #[arg(long)]
    checkpoint_every: Option<usize>,
    /// Keep this many checkpoints (the newest; default 3).
    #[arg(long)]
    keep: Option<usize>,
    /// Keep the newest N epochs' weights_<epoch>.safetensors (default: every epoch's, as
    /// Monodepth2's weights_N; 0: none).
    #[arg(long)]
    keep_epoch_weights: Option<usize>,
    /// Replace what the --out folder holds (a new run into a non-empty folder is refused).
    #[arg(long, conflicts_with = "resume")]
    overwrite: bool,
    /// Initial weights: one of our checkpoints (`swindepth import` for official ones), or
    /// pretrained encoders (`import --format official-imagenet|torchvision|timm`, `pretrain`'s
    /// `encoder.safetensors`); repeat it to combine files (loaded in order).
    #[arg(long, conflicts_with = "resume")]
    weights_init: Vec<PathBuf>,
    /// Which part of --weights-init to take.
    #[arg(long, conflicts_with = "resume", value_enum, default_value = "all")]
    weights_init_part: InitPartArg,
    /// Validate on at most this many samples.
    #[arg(long, conflicts_with = "resume")]
    val_samples: Option<usize>,
    #[command(flatten)]
    device: super::DeviceArgs,
}

impl TrainArgs {
    fn limits(&self) -> RunLimits {
        RunLimits {
            epochs: self.epochs,
            steps: self.steps,
            max_minutes: self.max_minutes,
            num_workers: self.num_workers,
            checkpoint_every: self.checkpoint_every,
            keep_checkpoints: self.keep,
            keep_epoch_weights: self.keep_epoch_weights.map(Some),
        }
    }

    /// The library's view of the flags of a new run.
    /// How `--sequences` is read.
    fn sequence_options(&self) -> Result<Option<crate::data::sequences::SequenceOptions>> {
        use crate::data::sequences::{GivenIntrinsics, LearnIntrinsics, SequenceOptions};
        let Some(dir) = self.sequences.clone() else { return Ok(None) };
        let fov = self.fov.map(GivenIntrinsics::Fov);
        let (intrinsics, learn_intrinsics) = match self.intrinsics {
            Some(IntrinsicsArg::Pixels(k)) => {
                anyhow::ensure!(fov.is_none(), "--fov and --intrinsics fx,fy,cx,cy give the camera twice: give one");
                (Some(GivenIntrinsics::Pixels(k)), None)
            }
            Some(IntrinsicsArg::Learn(l)) => (fov, Some(l)),
            None => (fov, None),
        };
        if self.intrinsics_learning_rate.is_some() && learn_intrinsics.is_none() {
            anyhow::bail!("--intrinsics-learning-rate goes with --intrinsics learn");
        }
        let _: Option<LearnIntrinsics> = learn_intrinsics;
        Ok(Some(SequenceOptions {
            val_dir: self.val_sequences.clone(),
            val_fraction: self.val_fraction,
            intrinsics,
            learn_intrinsics,
            fps: self.fps,
            source_fps: self.source_fps,
            static_threshold: self.static_threshold,
            frame_cache: self.frame_cache.clone(),
            frames_in_memory: self.frames_in_memory,
            ..SequenceOptions::new(dir)
        }))
    }

    fn overrides(&self) -> Result<Overrides> {
        Ok(Overrides {
            sequences: self.sequence_options()?,
            val_split_file: self.val_split_file.clone(),
            encoder: self.encoder.map(|e| match e {
                EncoderArg::Swindepth => EncoderChoice::Swindepth,
                EncoderArg::Resnet18 => EncoderChoice::Resnet18,
                EncoderArg::Resnet34 => EncoderChoice::Resnet34,
                EncoderArg::Resnet50 => EncoderChoice::Resnet50,
                EncoderArg::Resnet152 => EncoderChoice::Resnet152,
                EncoderArg::Resnet101Dilated => EncoderChoice::Resnet101Dilated,
                EncoderArg::VitB16 => EncoderChoice::VitB16,
                EncoderArg::DeitB => EncoderChoice::DeitB,
            }),
            model: self.model,
            decoder: self.decoder.map(|d| match d {
                DecoderArg::Dcmnet => DecoderChoice::Dcmnet,
                DecoderArg::Unet => DecoderChoice::Unet,
            }),
            no_ppm: self.no_ppm,
            no_top_down: self.no_top_down,
            no_dense: self.no_dense,
            init: self.init.map(|i| match i {
                InitArg::Official => crate::model::init::Init::Official,
                InitArg::Uniform => crate::model::init::Init::Uniform,
            }),
            pose_input_scale: self.pose_input_scale,
            initial_depth: self.initial_depth,
            initial_motion: self.initial_motion,
            pose_learning_rate: self.pose_learning_rate,
            intrinsics_learning_rate: self.intrinsics_learning_rate,
            translation_gain: self.translation_gain,
            pose_model: self.pose_model_type.map(|m| match m {
                PoseModelArg::SeparateResnet => crate::model::network::PoseModel::SeparateResnet,
                PoseModelArg::Shared => crate::model::network::PoseModel::Shared,
                PoseModelArg::Posecnn => crate::model::network::PoseModel::Posecnn,
            }),
            pose_input_all: matches!(self.pose_model_input, Some(PoseInputArg::All)),
            color_jitter: self.color_jitter.map(|j| match j {
                JitterArg::PerSample => crate::data::augment::JitterDraws::PerSample,
                JitterArg::PerFrame => crate::data::augment::JitterDraws::PerFrame,
            }),
            height: self.height,
            width: self.width,
            no_ssim: self.no_ssim,
            scales: self
                .scales
                .as_ref()
                .map(|v| crate::loss::objective::Scales::try_from(v.iter().map(|&s| s as usize).collect::<Vec<_>>()))
                .transpose()
                .map_err(anyhow::Error::msg)?,
            v1_multiscale: self.v1_multiscale,
            predictive_mask: self.predictive_mask,
            layout: self.dataset.map(|d| match d {
                DatasetArg::Kitti => crate::data::kitti::Layout::Raw,
                DatasetArg::KittiOdom => crate::data::kitti::Layout::Odometry,
            }),
            frame_ids: self.frame_ids.clone(),
            stereo: self.stereo.then_some(match self.stereo_baseline {
                Some(b) => crate::data::dataset::Stereo::Baseline(b),
                None => crate::data::dataset::Stereo::Calibrated,
            }),
            png: self.png,
            jpg: self.jpg,
            kitti_default_k: self.kitti_default_k,
            batch_size: self.batch_size,
            learning_rate: self.learning_rate,
            scheduler_step: self.scheduler_step,
            scale_weighting: self.scale_weighting.map(|s| match s {
                ScaleWeightingArg::Official => ScaleWeighting::Official,
                ScaleWeightingArg::Monodepth2 => ScaleWeighting::Monodepth2,
            }),
            disparity_smoothness: self.disparity_smoothness,
            motion: self.motion.map(super::MotionArg::motion),
            velocity_weight: self.velocity_weight,
            supervision: self.supervision.map(super::SupervisionArg::supervision),
            supervision_loss: self.supervision_loss.map(|l| match l {
                SupervisionLossArg::Silog => DepthLoss::Silog,
                SupervisionLossArg::Berhu => DepthLoss::Berhu,
            }),
            supervision_weight: self.supervision_weight,
            feature_metric: self.feature_metric,
            min_depth: self.min_depth,
            max_depth: self.max_depth,
            avg_reprojection: self.avg_reprojection,
            disable_automasking: self.disable_automasking,
            seed: self.seed,
            log_every: self.log_every,
            weights_init: self.weights_init.clone(),
            weights_init_part: Some(match self.weights_init_part {
                InitPartArg::Encoder => InitPart::Encoder,
                InitPartArg::All => InitPart::All,
            }),
            val_samples: self.val_samples,
            limits: self.limits(),
        })
    }
}

/// A bar for the videos' decoding when sequences open (frames/s and the time left), the
/// frame cache's size printed above it before each video is written.
pub fn decode_hook() -> crate::data::sequences::DecodeHook {
    use crate::data::sequences::DecodeEvent;
    // The bar, and when its first video started.
    let bar: std::sync::Mutex<Option<(indicatif::ProgressBar, std::time::Instant)>> = Default::default();
    std::sync::Arc::new(move |e: DecodeEvent<'_>| {
        let mut bar = bar.lock().expect("no poisoned bar");
        let (pb, started) = bar.get_or_insert_with(|| (super::bar(0, "decoding videos"), std::time::Instant::now()));
        match e {
            DecodeEvent::Start { video, frames, cache, stale } => {
                pb.inc_length(frames as u64);
                let to = match cache {
                    Some((dir, bytes)) => {
                        format!(
                            "into the frame cache {} (about {})",
                            dir.display(),
                            crate::io::human_bytes(bytes as u128)
                        )
                    }
                    None => "into memory".into(),
                };
                let again = stale.map_or(String::new(), |why| format!(" again ({why})"));
                pb.suspend(|| eprintln!("{}: decoding{again} about {frames} frames {to}", video.display()));
            }
            DecodeEvent::Decoded(n) => pb.inc(n as u64),
            DecodeEvent::Done { correction } => {
                let len = pb.length().unwrap_or(0) as i64;
                pb.set_length((len + correction).max(pb.position() as i64) as u64);
                if pb.position() >= pb.length().unwrap_or(0) {
                    pb.finish_and_clear();
                    let (n, s) = (pb.position(), started.elapsed().as_secs_f64());
                    eprintln!("decoded {n} frames in {s:.1} s ({:.1} frames/s)", n as f64 / s.max(1e-9));
                    *bar = None;
                }
            }
        }
    })
}

/// Progress hooks for a trainer: a bar that follows the steps, status lines printed above it.
pub fn progress_hooks() -> (StepHook, MessageHook) {
    let pb = super::bar(0, "training");
    let pb2 = pb.clone();
    let on_step = move |s: &StepInfo| {
        pb.set_length(s.total_steps as u64);
        pb.set_position(s.position.step as u64);
        pb.set_message(format!("training: epoch {} loss {:.4} {:.1} img/s", s.position.epoch, s.loss, s.images_per_s));
    };
    (Box::new(on_step), Box::new(move |m: &str| pb2.suspend(|| eprintln!("{m}"))))
}

pub fn run(args: TrainArgs) -> Result<()> {
    let (opts, out, resume) = match &args.resume {
        Some(run) => {
            let dir = RunDir(run.clone());
            let mut o = dir.read_options()?;
            o.check().with_context(|| format!("{}: the run's stored options", dir.options().display()))?;
            // A resumed run stops where it is told to now, not where it was told before.
            (o.steps, o.max_minutes) = (None, None);
            args.limits().apply(&mut o);
            (o, run.clone(), true)
        }
        None => {
            let preset = match args.preset {
                PresetArg::Paper => Preset::Paper,
                PresetArg::Demo => Preset::Demo,
            };
            let overrides = args.overrides()?;
            let opts = if overrides.sequences.is_some() {
                overrides.apply_sequences(preset)?
            } else {
                let (data, split) = (args.data_path.clone(), args.split_file.clone());
                overrides.apply(preset, data.expect("clap requires it"), split.expect("clap requires it"))?
            };
            (opts, args.out.clone().expect("clap requires it"), false)
        }
    };
    let mut trainer = Trainer::new(opts, RunDir(out), args.device.open()?.autodiff());
    let (on_step, on_message) = progress_hooks();
    (trainer.on_step, trainer.on_message) = (Some(on_step), Some(on_message));
    trainer.on_decode = Some(decode_hook());
    trainer.overwrite = args.overwrite;
    trainer.stop = Some(super::stop_on_signals()?);
    let summary = trainer.run(resume)?;
    println!(
        "trained to epoch {} step {}{}; weights {}",
        summary.position.epoch,
        summary.position.step,
        if summary.stopped_early { " (stopped early, resumable)" } else { "" },
        trainer.run.weights().display()
    );
    Ok(())
}
