//! What a pretraining run is configured with ([`PretrainOptions`], written to
//! `RUN/options.json`) and its learning-rate schedule.
//!
//! The defaults are Swin Transformer's official ImageNet-1k recipe (Liu et al. 2021, its
//! `config.py`): AdamW (betas 0.9, 0.999, eps 1e-8), weight decay 0.05 except on biases,
//! norms and relative-position bias tables, 300 epochs, 20 of them a linear warm-up from
//! 1e-6 to the base rate 1e-3, then a per-step cosine decay to 1e-5, gradient clipping at
//! norm 5, label smoothing 0.1; all three rates are for a batch of 1024 and scale linearly
//! with the batch size (Swin's rule, there per 512 images: 5e-4, 5e-7, 5e-6). The official
//! SwinDepth pretrained its encoder with the PyTorch ImageNet example instead (SGD, step
//! decay); Swin's recipe is the one known to train this kind of encoder. Left out of it:
//! RandAugment, Mixup/CutMix and random erasing (the augmentation here is
//! RandomResizedCrop + horizontal flip).

use std::path::PathBuf;

use anyhow::{Context, Result, ensure};

use crate::model::dcmnet::DcmConfig;
use crate::model::network::{DecoderConfig, EncoderConfig, MAX_SIDE, NetConfig};
use crate::model::swin::SwinConfig;
use crate::train::options::MAX_WORKERS;

/// The batch size the base, warm-up and final rates are given for.
pub const REFERENCE_BATCH: usize = 1024;

/// Everything a pretraining run is configured with.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct PretrainOptions {
    /// The ImageNet root: `train/<class>/*` and `val/<class>/*`.
    #[serde(with = "crate::io::json_path")]
    pub data_path: PathBuf,
    /// The encoder (default: the paper's, [`SwinConfig::swindepth`]).
    pub swin: SwinConfig,
    /// Training crop size (validation: the shorter side resized to `size * 256 / 224`, then
    /// the centre crop).
    pub size: usize,
    pub batch_size: usize,
    pub epochs: usize,
    pub warmup_epochs: usize,
    /// Peak rate for a batch of [`REFERENCE_BATCH`] (scaled linearly with `batch_size`).
    pub base_lr: f64,
    /// The warm-up's first rate, for a batch of [`REFERENCE_BATCH`].
    pub warmup_lr: f64,
    /// The cosine's final rate, for a batch of [`REFERENCE_BATCH`].
    pub min_lr: f64,
    pub weight_decay: f64,
    pub label_smoothing: f64,
    /// Clip the gradients' global L2 norm to this (`torch.nn.utils.clip_grad_norm_`).
    pub clip_grad: Option<f64>,
    pub seed: u64,
    pub num_workers: usize,
    /// Log (and print) every N steps.
    pub log_every: usize,
    /// Validate on at most this many images of `val` (evenly spaced, so every class counts).
    pub val_samples: Option<usize>,
    /// Stop after this many steps in all (with a checkpoint).
    pub steps: Option<usize>,
    /// Stop after this many minutes of training (with a checkpoint).
    pub max_minutes: Option<f64>,
    /// Also checkpoint every this many steps (besides every epoch end).
    pub checkpoint_every: Option<usize>,
    /// Checkpoints kept in `checkpoints/` (the newest ones).
    pub keep_checkpoints: usize,
}

impl PretrainOptions {
    /// Swin's recipe on the paper's encoder at 224, for the data in `data_path`; batch 128
    /// (Swin's per-GPU batch).
    pub fn swin_recipe(data_path: PathBuf) -> Self {
        Self {
            data_path,
            swin: SwinConfig::swindepth(),
            size: 224,
            batch_size: 128,
            epochs: 300,
            warmup_epochs: 20,
            base_lr: 1e-3,
            warmup_lr: 1e-6,
            min_lr: 1e-5,
            weight_decay: 0.05,
            label_smoothing: 0.1,
            clip_grad: Some(5.0),
            seed: 0,
            num_workers: std::thread::available_parallelism().map_or(2, |n| n.get()).min(8),
            log_every: 1,
            val_samples: None,
            steps: None,
            max_minutes: None,
            checkpoint_every: None,
            keep_checkpoints: 3,
        }
    }

    /// Checks what a run needs of the options before anything is read.
    pub fn check(&self) -> Result<()> {
        let c = &self.swin;
        ensure!(c.embed_dim > 0 && c.window_size > 0, "--embed-dim and --window-size must be at least 1");
        ensure!(
            !c.depths.is_empty() && c.depths.len() == c.num_heads.len(),
            "--depths {:?} and --num-heads {:?} must be lists of the same length",
            c.depths,
            c.num_heads
        );
        for (s, (&h, dim)) in c.num_heads.iter().zip(c.num_features()).enumerate() {
            ensure!(h > 0 && dim % h == 0, "stage {s}: {dim} channels do not split into {h} heads (--num-heads)");
        }
        ensure!((0.0..1.0).contains(&c.drop_path_rate), "--drop-path-rate must lie in [0, 1)");
        self.export_config().check().context("the encoder must fit SwinDepth's depth network (four stages)")?;
        ensure!(self.size >= 8, "--size must be at least 8 pixels");
        // The classifier's training step at --size: at least what the depth encoder keeps
        // (no decoder, no frames), with a square input.
        ensure!(self.size <= MAX_SIDE, "--size must be at most {MAX_SIDE} pixels");
        let square = NetConfig { height: self.size, width: self.size, ..self.export_config() };
        square.check_memory(self.batch_size, Some(1), "--size/--batch-size")?;
        ensure!(self.batch_size > 0, "--batch-size must be at least 1");
        ensure!(self.epochs > 0, "--epochs must be at least 1");
        ensure!(self.warmup_epochs <= self.epochs, "--warmup-epochs must not exceed --epochs");
        for (name, v) in [("--learning-rate", self.base_lr), ("--warmup-lr", self.warmup_lr), ("--min-lr", self.min_lr)]
        {
            ensure!(v.is_finite() && v >= 0.0, "{name} must be a non-negative number");
        }
        ensure!(self.base_lr > 0.0, "--learning-rate must be positive");
        ensure!(self.weight_decay.is_finite() && self.weight_decay >= 0.0, "--weight-decay must be non-negative");
        ensure!((0.0..1.0).contains(&self.label_smoothing), "--label-smoothing must lie in [0, 1)");
        ensure!(self.clip_grad.is_none_or(|c| c.is_finite() && c > 0.0), "--clip-grad must be positive");
        ensure!((1..=MAX_WORKERS).contains(&self.num_workers), "--num-workers must be 1 to {MAX_WORKERS}");
        ensure!(self.log_every > 0, "--log-every must be at least 1");
        ensure!(self.val_samples != Some(0), "--val-samples must be at least 1");
        ensure!(self.checkpoint_every != Some(0), "--checkpoint-every must be at least 1 (steps)");
        ensure!(self.keep_checkpoints > 0, "--keep must be at least 1");
        ensure!(
            self.max_minutes.is_none_or(|m| m.is_finite() && m > 0.0),
            "--max-minutes must be a positive number of minutes"
        );
        Ok(())
    }

    /// The configuration `encoder.safetensors` carries: the paper's depth network (192x640,
    /// DCMNet on this encoder's channels, no pose network) with this run's encoder.
    pub fn export_config(&self) -> NetConfig {
        let dcm = DcmConfig { in_channels: self.swin.num_features(), ..DcmConfig::swindepth() };
        NetConfig {
            encoder: EncoderConfig::Swin(self.swin.clone()),
            decoder: DecoderConfig::Dcmnet(dcm),
            pose: false,
            ..NetConfig::swindepth()
        }
    }

    /// Whether the step or time budget is spent at `step` after `seconds` of training.
    pub fn out_of_budget(&self, step: usize, seconds: f64) -> bool {
        self.steps.is_some_and(|s| step >= s) || self.max_minutes.is_some_and(|m| seconds >= m * 60.0)
    }

    /// The rate at global `step` with `per_epoch` steps an epoch (timm's `CosineLRScheduler`
    /// per step, warm-up as a prefix): linear from the warm-up rate over the warm-up steps,
    /// then `min + (peak - min) (1 + cos(π t / T)) / 2` over the `T` steps after it; every
    /// rate times `batch_size / 1024`.
    pub fn learning_rate(&self, step: usize, per_epoch: usize) -> f64 {
        let scale = self.batch_size as f64 / REFERENCE_BATCH as f64;
        let (peak, start, end) = (self.base_lr * scale, self.warmup_lr * scale, self.min_lr * scale);
        let warmup = self.warmup_epochs * per_epoch;
        if step < warmup {
            return start + (peak - start) * step as f64 / warmup as f64;
        }
        let decay = (self.epochs * per_epoch).saturating_sub(warmup).max(1);
        let t = ((step - warmup) as f64 / decay as f64).min(1.0);
        end + (peak - end) * 0.5 * (1.0 + (std::f64::consts::PI * t).cos())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_schedule_warms_up_linearly_then_decays_to_the_minimum() {
        let o = PretrainOptions {
            batch_size: 512,
            epochs: 10,
            warmup_epochs: 2,
            ..PretrainOptions::swin_recipe(".".into())
        };
        let per_epoch = 100;
        assert!((o.learning_rate(0, per_epoch) - 5e-7).abs() < 1e-15);
        assert!((o.learning_rate(100, per_epoch) - (5e-7 + (5e-4 - 5e-7) / 2.0)).abs() < 1e-12);
        assert!((o.learning_rate(200, per_epoch) - 5e-4).abs() < 1e-12);
        assert!((o.learning_rate(600, per_epoch) - (5e-6 + (5e-4 - 5e-6) / 2.0)).abs() < 1e-12);
        assert!((o.learning_rate(1000, per_epoch) - 5e-6).abs() < 1e-12);
        assert!(o.check().is_ok());
        assert!(PretrainOptions { warmup_epochs: 11, ..o }.check().is_err());
    }
}
