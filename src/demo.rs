//! `swindepth demo`, the embedded default job: render the default synthetic world (cached),
//! train the demo preset on its training drives self-supervised, and evaluate it on its test
//! drives against the exact depth beside a constant-depth baseline, with depth pictures.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};
use burn::module::Module;
use burn::tensor::Device;

use crate::data::dataset::{Dataset, DatasetOptions};
use crate::data::kitti::{Side, image_path};
use crate::eval::metrics::{DepthMetrics, MIN_DEPTH, masked_pairs, median_ratio};
use crate::geometry::disp_to_depth;
use crate::loss::supervision::Supervision;
use crate::loss::velocity::Motion;
use crate::model::network::Networks;
use crate::synth::SynthOptions;
use crate::train::trainer::MessageHook;
use crate::train::{Preset, RunDir, StepHook, TrainSummary, Trainer};

/// Result of `swindepth demo`.
#[derive(Clone, Debug, serde::Serialize)]
pub struct DemoReport {
    pub model: DepthMetrics,
    /// The model median-scaled in any case (with known motion: its shape, whatever its scale).
    pub model_median_scaled: DepthMetrics,
    pub baseline: DepthMetrics,
    pub minutes: f64,
    /// The known motion the run used (`none`: the paper's monocular self-supervision).
    pub motion: Motion,
    /// The depth supervision the run used (`none`: self-supervised).
    pub supervision: Supervision,
    /// Whether the model's depth was median-scaled (not with known motion or depth
    /// supervision: metric depth).
    pub median_scaling: bool,
}

/// Options of `swindepth demo`.
pub struct DemoOptions {
    /// Where the synthetic world is rendered (reused when already there).
    pub data: PathBuf,
    /// The run folder.
    pub out: PathBuf,
    /// Time budget of the whole demo in minutes: training gets what rendering the world
    /// (first run only) leaves, less a minute for evaluation.
    pub minutes: f64,
    /// The compute device (inference; training adds autodiff).
    pub device: Device,
    pub seed: u64,
    /// Known motion from the world's poses (beyond the paper).
    pub motion: Motion,
    /// The world's exact depth in the loss (beyond the paper: the supervised ceiling).
    pub supervision: Supervision,
}

/// What the demo reports while it runs: a rendered frame, a training step, a status line.
pub struct DemoHooks<'a> {
    pub rendered: &'a (dyn Fn() + Sync),
    pub on_step: Option<StepHook>,
    pub on_message: Option<MessageHook>,
    /// A stop request for training (see [`Trainer::stop`]).
    pub stop: Option<std::sync::Arc<std::sync::atomic::AtomicUsize>>,
}

/// Renders the world unless `data` already holds it (its splits and its last frame); `true`
/// when it rendered. `rendered` is called once per frame.
pub fn ensure_world(data: &Path, opts: &SynthOptions, rendered: &(dyn Fn() + Sync)) -> Result<bool> {
    let last =
        image_path(data, &crate::synth::drive_folder(opts.drives - 1), Side::Left, opts.frames as u32 - 1, "png");
    if data.join("splits/test_files.txt").is_file() && last.is_file() {
        return Ok(false);
    }
    crate::synth::generate(data, opts, rendered)
        .with_context(|| format!("the demo renders its world into {} (an empty or new folder)", data.display()))?;
    Ok(true)
}

/// The demo's training options: the demo preset on the world's training drives, validated
/// on its validation drive, with the demo's seed and motion.
pub fn demo_train_options(opts: &DemoOptions) -> crate::train::TrainOptions {
    let splits = opts.data.join("splits");
    let mut t = Preset::Demo.options(opts.data.clone(), splits.join("train_files.txt"));
    t.val_split_file = Some(splits.join("val_files.txt"));
    t.seed = opts.seed;
    t.objective.motion = opts.motion;
    t.set_supervision(opts.supervision);
    t
}

/// The demo: world, training, evaluation, depth pictures, report.
pub fn demo(opts: &DemoOptions, hooks: DemoHooks) -> Result<DemoReport> {
    demo_with(opts, demo_train_options(opts), hooks)
}

/// The demo with other training options `t` (a variant of [`demo_train_options`]'s: how the
/// table of variants in docs/demo.md was measured); its time limit is set from `opts.minutes`.
pub fn demo_with(opts: &DemoOptions, mut t: crate::train::TrainOptions, hooks: DemoHooks) -> Result<DemoReport> {
    let start = Instant::now();
    let DemoHooks { rendered, on_step, mut on_message, stop } = hooks;
    if !ensure_world(&opts.data, &SynthOptions::default(), rendered)?
        && let Some(f) = on_message.as_mut()
    {
        f(&format!("using the synthetic world in {}", opts.data.display()));
    }
    let splits = opts.data.join("splits");
    let left = opts.minutes - start.elapsed().as_secs_f64() / 60.0 - 1.0;
    anyhow::ensure!(left > 0.5, "the demo's {} minutes leave no time to train", opts.minutes);
    t.max_minutes = Some(left);
    let run = RunDir(opts.out.clone());
    let (eval_max_depth, objective) = (t.eval_max_depth, t.objective);
    let mut trainer = Trainer::new(t, RunDir(opts.out.clone()), opts.device.clone().autodiff());
    // The previous demo's run is replaced (only what a run writes: see RunDir::prepare_fresh).
    trainer.overwrite = run.is_run();
    (trainer.on_step, trainer.on_message, trainer.stop) = (on_step, on_message, stop);
    let summary: TrainSummary = trainer.run(false)?;
    if let Some(f) = trainer.on_message.as_mut() {
        f(&format!("trained {} steps ({} epochs)", summary.position.step, summary.position.epoch));
    }
    let device = opts.device.clone();
    let (config, nets) = crate::weights::load(&run.weights(), &device)?;
    let nets = nets.valid();
    let test_opts = DatasetOptions::synth_targets(opts.data.clone(), config.height, config.width);
    let test = Dataset::open(test_opts, &splits.join("test_files.txt"))?;
    let split = crate::train::validation::evaluate_split(&nets, &test, &objective, eval_max_depth, &device)?;
    let range = (objective.min_depth, objective.max_depth);
    write_depth_pictures(&nets, &test, &run.depth_pictures(), range, &device)?;
    let minutes = start.elapsed().as_secs_f64() / 60.0;
    Ok(DemoReport {
        model: split.model,
        model_median_scaled: split.model_median_scaled,
        baseline: split.baseline,
        minutes,
        motion: objective.motion,
        supervision: objective.supervision,
        median_scaling: !objective.is_metric(),
    })
}

/// Image | predicted depth | exact depth for four test frames, one PNG each (at the network's
/// input size; the prediction median-scaled against the exact depth, as the metrics do).
fn write_depth_pictures(
    nets: &Networks,
    test: &Dataset,
    dir: &Path,
    (lo, hi): (f32, f32),
    device: &Device,
) -> Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let n = test.len();
    for k in 0..4.min(n) {
        let s = test.load((k * n / 4 + n / 8).min(n - 1), None, true)?;
        let (h, w) = (s.height, s.width);
        let disp = nets.depth.disparity(s.target_tensor(device));
        let (_, depth) = disp_to_depth(disp, lo, hi);
        let mut depth = depth.into_data().try_to_vec::<f32>().expect("f32");
        let mut canvas = crate::viz::Canvas::new(w * 3, h);
        canvas.paste(0, 0, w, h, &crate::viz::planar_to_rgb8(&s.color[0], h * w));
        if let Some(gt) = &s.depth_gt {
            let gt = gt.resize_nearest(h, w).data;
            let (g, p) = masked_pairs(&gt, &depth, |g| g > MIN_DEPTH);
            if !g.is_empty() {
                let ratio = median_ratio(&g, &p);
                depth.iter_mut().for_each(|d| *d *= ratio);
            }
            canvas.paste(2 * w, 0, w, h, &crate::viz::depth_to_rgb(&gt, crate::eval::metrics::MAX_DEPTH));
        }
        canvas.paste(w, 0, w, h, &crate::viz::depth_to_rgb(&depth, crate::eval::metrics::MAX_DEPTH));
        crate::io::save_rgb_png(&dir.join(format!("test_{k}.png")), w * 3, h, &canvas.rgb)?;
    }
    Ok(())
}
