//! `swindepth pretrain`: ImageNet classification training of the encoder (a new run from
//! Swin's recipe overridden by the flags, or `--resume`).

use std::path::PathBuf;

use crate::model::swin::SwinConfig;
use crate::pretrain::{PretrainOptions, Pretrainer};
use crate::train::RunDir;
use crate::train::trainer::{MessageHook, StepHook, StepInfo};
use anyhow::{Context, Result};
use clap::Args;

#[derive(Args)]
pub struct PretrainArgs {
    /// The ImageNet root: train/<class>/*.JPEG and val/<class>/*.JPEG (.jpg, .jpeg, .png).
    #[arg(long, required_unless_present = "resume", conflicts_with = "resume")]
    data_path: Option<PathBuf>,
    /// Run folder (options.json, classes.txt, log.jsonl, encoder.safetensors, checkpoints/).
    #[arg(long, required_unless_present = "resume", conflicts_with = "resume")]
    out: Option<PathBuf>,
    /// Continue the run in this folder from its newest checkpoint, with its options (only
    /// --epochs, --steps, --max-minutes, --num-workers, --checkpoint-every, --keep and
    /// --device may change).
    #[arg(long)]
    resume: Option<PathBuf>,
    /// Training crop size (validation: shorter side to size * 256 / 224, centre crop).
    #[arg(long, conflicts_with = "resume", default_value_t = 224)]
    size: usize,
    /// Encoder channels C after the patch embedding (default: the paper's 64).
    #[arg(long, conflicts_with = "resume")]
    embed_dim: Option<usize>,
    /// Blocks per stage, comma separated (default 2,2,18,2).
    #[arg(long, conflicts_with = "resume", value_delimiter = ',')]
    depths: Option<Vec<usize>>,
    /// Attention heads per stage, comma separated (default 4,8,16,32).
    #[arg(long, conflicts_with = "resume", value_delimiter = ',')]
    num_heads: Option<Vec<usize>>,
    /// Attention window (default 4).
    #[arg(long, conflicts_with = "resume")]
    window_size: Option<usize>,
    /// Stochastic depth rate of the last block (default 0.2).
    #[arg(long, conflicts_with = "resume")]
    drop_path_rate: Option<f64>,
    #[arg(long, conflicts_with = "resume", default_value_t = 128)]
    batch_size: usize,
    /// Epochs in all (default 300; a resumed run keeps its own unless given).
    #[arg(long)]
    epochs: Option<usize>,
    #[arg(long, conflicts_with = "resume", default_value_t = 20)]
    warmup_epochs: usize,
    /// Peak AdamW rate for a batch of 1024 (used times batch-size / 1024).
    #[arg(long, conflicts_with = "resume", default_value_t = 1e-3)]
    learning_rate: f64,
    /// First warm-up rate for a batch of 1024.
    #[arg(long, conflicts_with = "resume", default_value_t = 1e-6)]
    warmup_lr: f64,
    /// Final cosine rate for a batch of 1024.
    #[arg(long, conflicts_with = "resume", default_value_t = 1e-5)]
    min_lr: f64,
    #[arg(long, conflicts_with = "resume", default_value_t = 0.05)]
    weight_decay: f64,
    #[arg(long, conflicts_with = "resume", default_value_t = 0.1)]
    label_smoothing: f64,
    /// Clip the global gradient norm to this (0: no clipping).
    #[arg(long, conflicts_with = "resume", default_value_t = 5.0)]
    clip_grad: f64,
    #[arg(long, conflicts_with = "resume", default_value_t = 0)]
    seed: u64,
    /// Threads decoding and augmenting images in the background.
    #[arg(long)]
    num_workers: Option<usize>,
    #[arg(long, conflicts_with = "resume", default_value_t = 1)]
    log_every: usize,
    /// Validate on at most this many images of val (evenly spaced; default all).
    #[arg(long, conflicts_with = "resume")]
    val_samples: Option<usize>,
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
    /// Replace what the --out folder holds (a new run into a non-empty folder is refused).
    #[arg(long, conflicts_with = "resume")]
    overwrite: bool,
    #[command(flatten)]
    device: super::DeviceArgs,
}

impl PretrainArgs {
    /// What may change on a resume (and is given for a new run too).
    fn apply_limits(&self, o: &mut PretrainOptions) {
        o.epochs = self.epochs.unwrap_or(o.epochs);
        o.steps = self.steps.or(o.steps);
        o.max_minutes = self.max_minutes.or(o.max_minutes);
        o.num_workers = self.num_workers.unwrap_or(o.num_workers);
        o.checkpoint_every = self.checkpoint_every.or(o.checkpoint_every);
        o.keep_checkpoints = self.keep.unwrap_or(o.keep_checkpoints);
    }

    /// The options of a new run: Swin's recipe overridden by the flags.
    fn options(&self, data: PathBuf) -> Result<PretrainOptions> {
        let data = std::path::absolute(&data).map_err(|e| anyhow::anyhow!("{}: {e}", data.display()))?;
        let paper = SwinConfig::swindepth();
        let mut o = PretrainOptions::swin_recipe(data);
        o.swin = SwinConfig {
            embed_dim: self.embed_dim.unwrap_or(paper.embed_dim),
            depths: self.depths.clone().unwrap_or(paper.depths.clone()),
            num_heads: self.num_heads.clone().unwrap_or(paper.num_heads.clone()),
            window_size: self.window_size.unwrap_or(paper.window_size),
            drop_path_rate: self.drop_path_rate.unwrap_or(paper.drop_path_rate),
            ..paper
        };
        o.size = self.size;
        o.batch_size = self.batch_size;
        o.warmup_epochs = self.warmup_epochs;
        (o.base_lr, o.warmup_lr, o.min_lr) = (self.learning_rate, self.warmup_lr, self.min_lr);
        o.weight_decay = self.weight_decay;
        o.label_smoothing = self.label_smoothing;
        o.clip_grad = (self.clip_grad != 0.0).then_some(self.clip_grad);
        o.seed = self.seed;
        o.log_every = self.log_every;
        o.val_samples = self.val_samples;
        self.apply_limits(&mut o);
        Ok(o)
    }
}

/// Progress hooks: a bar that follows the steps, status lines (validations, checkpoints)
/// printed above it.
fn progress_hooks() -> (StepHook, MessageHook) {
    let pb = super::bar(0, "pretraining");
    let pb2 = pb.clone();
    let on_step = move |s: &StepInfo| {
        pb.set_length(s.total_steps as u64);
        pb.set_position(s.position.step as u64);
        pb.set_message(format!(
            "pretraining: epoch {} loss {:.4} {:.1} img/s",
            s.position.epoch, s.loss, s.images_per_s
        ));
    };
    (Box::new(on_step), Box::new(move |m: &str| pb2.suspend(|| eprintln!("{m}"))))
}

pub fn run(args: PretrainArgs) -> Result<()> {
    let (opts, out, resume) = match &args.resume {
        Some(run) => {
            let dir = RunDir(run.clone());
            let mut o: PretrainOptions = dir.read_options_as()?;
            o.check().with_context(|| format!("{}: the run's stored options", dir.options().display()))?;
            // A resumed run stops where it is told to now, not where it was told before.
            (o.steps, o.max_minutes) = (None, None);
            args.apply_limits(&mut o);
            (o, run.clone(), true)
        }
        None => {
            let data = args.data_path.clone().expect("clap requires it");
            (args.options(data)?, args.out.clone().expect("clap requires it"), false)
        }
    };
    let mut trainer = Pretrainer::new(opts, RunDir(out), args.device.open()?.autodiff());
    let (on_step, on_message) = progress_hooks();
    (trainer.on_step, trainer.on_message) = (Some(on_step), Some(on_message));
    trainer.overwrite = args.overwrite;
    trainer.stop = Some(super::stop_on_signals()?);
    let summary = trainer.run(resume)?;
    let val = summary
        .last_val
        .as_ref()
        .map_or(String::new(), |v| format!("; val top-1 {:.2}%, top-5 {:.2}%", v.top1, v.top5));
    println!(
        "pretrained to epoch {} step {}{}{val}; encoder {} (start a depth training from it with train --weights-init)",
        summary.position.epoch,
        summary.position.step,
        if summary.stopped_early { " (stopped early, resumable)" } else { "" },
        trainer.run.encoder().display()
    );
    Ok(())
}
