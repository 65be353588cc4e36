//! Training presets and `swindepth demo`, the embedded default job: render the default
//! synthetic world (cached), train a small SwinDepth on its training drives self-supervised,
//! and evaluate it on its test drives against the exact depth beside a constant-depth
//! baseline.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};
use burn::module::Module;
use burn::tensor::{Tensor, TensorData};
use indicatif::{ProgressBar, ProgressStyle};

use crate::data::dataset::{Dataset, DatasetOptions};
use crate::device::DeviceKind;
use crate::metrics::{DepthMetrics, evaluate_image};
use crate::model::dcmnet::DcmConfig;
use crate::model::network::{DecoderConfig, EncoderConfig, NetConfig, Networks};
use crate::model::swin::SwinConfig;
use crate::objective::ObjectiveOptions;
use crate::synth::SynthOptions;
use crate::train::{TrainOptions, TrainSummary, Trainer};
use crate::weights::InitPart;

/// Option defaults of `swindepth train`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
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
    }
}

impl Preset {
    pub fn options(self, data_path: PathBuf, split_file: PathBuf) -> TrainOptions {
        let paper = TrainOptions {
            data_path,
            split_file,
            val_split_file: None,
            net: NetConfig::swindepth(),
            frame_ids: vec![0, -1, 1],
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
            weights_init: None,
            weights_init_part: InitPart::All,
            val_samples: Some(500),
            eval_max_depth: 80.0,
        };
        match self {
            Preset::Paper => paper,
            Preset::Demo => TrainOptions {
                net: demo_net(),
                png: true,
                batch_size: 6,
                epochs: 8,
                learning_rate: 3e-4,
                scheduler_step: 6,
                val_samples: Some(48),
                ..paper
            },
        }
    }
}

fn bar(len: u64) -> ProgressBar {
    let pb = ProgressBar::new(len);
    pb.set_style(
        ProgressStyle::with_template("training [{bar:30}] step {pos}/{len} {msg} (ETA {eta})")
            .expect("valid template")
            .progress_chars("=> "),
    );
    pb
}

/// Runs a [`Trainer`] with a progress bar (step, loss, images/s, ETA) when `progress`.
pub fn run_training(
    opts: TrainOptions,
    out: &Path,
    resume: bool,
    device: DeviceKind,
    progress: bool,
) -> Result<TrainSummary> {
    let mut trainer = Trainer {
        opts,
        run: crate::train::RunDir(out.to_path_buf()),
        device: device.autodiff(),
        on_step: None,
        on_message: None,
    };
    if progress {
        let pb = bar(trainer.total_steps()? as u64);
        let pb2 = pb.clone();
        trainer.on_step = Some(Box::new(move |pos, loss, ips| {
            pb.set_position(pos.step as u64);
            pb.set_message(format!("epoch {} loss {loss:.4} {ips:.1} img/s", pos.epoch));
        }));
        trainer.on_message = Some(Box::new(move |m| pb2.suspend(|| eprintln!("{m}"))));
        let r = trainer.run(resume);
        return r;
    }
    trainer.run(resume)
}

/// Result of `swindepth demo`.
#[derive(Clone, Debug, serde::Serialize)]
pub struct DemoReport {
    pub model: DepthMetrics,
    pub baseline: DepthMetrics,
    pub minutes: f64,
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
    pub device: DeviceKind,
    pub seed: u64,
}

/// Renders the default world unless `data` already holds it (its splits and its last frame).
pub fn ensure_world(data: &Path, opts: &SynthOptions) -> Result<bool> {
    let last = crate::data::kitti::image_path(
        data,
        &crate::synth::drive_folder(opts.drives - 1),
        crate::data::kitti::Side::Left,
        opts.frames as u32 - 1,
        "png",
    );
    if data.join("splits/test_files.txt").is_file() && last.is_file() {
        return Ok(false);
    }
    let pb = ProgressBar::new((opts.drives * opts.frames) as u64);
    pb.set_style(ProgressStyle::with_template("rendering the synthetic world [{bar:30}] {pos}/{len} (ETA {eta})")?);
    crate::synth::generate(data, opts, &|| pb.inc(1))?;
    pb.finish_and_clear();
    Ok(true)
}

/// Median-scaled metrics of the networks and of a constant depth on a split with exact depth.
pub fn evaluate_split(
    nets: &Networks,
    config: &NetConfig,
    data: &Dataset,
    max_depth: f32,
) -> Result<(DepthMetrics, DepthMetrics)> {
    let device = crate::device::DeviceKind::Flex.device();
    let (h, w) = (config.height, config.width);
    let opts = ObjectiveOptions::default();
    let (mut model, mut baseline) = (Vec::new(), Vec::new());
    for i in 0..data.len() {
        let s = data.load(i, None, true)?;
        let Some((gh, gw, gt)) = &s.depth_gt else { continue };
        let x = Tensor::<4>::from_data(TensorData::new(s.color[0].clone(), [1, 3, h, w]), &device);
        let disp = nets.depth.forward(x).swap_remove(0);
        if let Some(m) = crate::train::depth_metrics_for(disp, *gh, *gw, gt, &opts, max_depth) {
            model.push(m);
        }
        let g: Vec<f32> = gt.iter().copied().filter(|g| *g > 1e-3 && *g < max_depth).collect();
        if let Some(e) = evaluate_image(&g, &vec![1.0; g.len()], true, 1e-3, max_depth) {
            baseline.push(e.metrics);
        }
    }
    anyhow::ensure!(!model.is_empty(), "{}: no ground-truth depth to evaluate against", data.split_file.display());
    Ok((DepthMetrics::mean(&model), DepthMetrics::mean(&baseline)))
}

/// The demo: world, training, evaluation, depth PNGs, report.
pub fn demo(opts: &DemoOptions) -> Result<DemoReport> {
    let start = Instant::now();
    let world = SynthOptions::default();
    if !ensure_world(&opts.data, &world)? {
        eprintln!("using the synthetic world in {}", opts.data.display());
    }
    let splits = opts.data.join("splits");
    let mut t = Preset::Demo.options(opts.data.clone(), splits.join("train_files.txt"));
    t.val_split_file = Some(splits.join("val_files.txt"));
    t.seed = opts.seed;
    let left = opts.minutes - start.elapsed().as_secs_f64() / 60.0 - 1.0;
    anyhow::ensure!(left > 0.5, "the demo's {} minutes leave no time to train", opts.minutes);
    t.max_minutes = Some(left);
    if opts.out.join("options.json").is_file() {
        let _ = std::fs::remove_dir_all(&opts.out);
    }
    let summary = run_training(t.clone(), &opts.out, false, opts.device, true)?;
    eprintln!("trained {} steps ({} epochs)", summary.position.step, summary.position.epoch);
    let (config, nets) = crate::weights::load(&opts.out.join("weights.safetensors"), &opts.device.device())?;
    let nets = nets.valid();
    let test = Dataset::open(
        DatasetOptions {
            root: opts.data.clone(),
            height: config.height,
            width: config.width,
            // Evaluation needs the target frames only.
            frame_ids: vec![0],
            ext: "png".into(),
            scales: 4,
            kitti_default_k: false,
        },
        &splits.join("test_files.txt"),
    )?;
    let (model, baseline) = evaluate_split(&nets, &config, &test, t.eval_max_depth)?;
    write_depth_pngs(&nets, &config, &test, &opts.out.join("depth"))?;
    Ok(DemoReport { model, baseline, minutes: start.elapsed().as_secs_f64() / 60.0 })
}

/// Image | predicted depth | exact depth for four test frames, one PNG each (at the network's
/// input size).
fn write_depth_pngs(nets: &Networks, config: &NetConfig, test: &Dataset, dir: &Path) -> Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let device = crate::device::DeviceKind::Flex.device();
    let (h, w) = (config.height, config.width);
    let n = test.len();
    for k in 0..4.min(n) {
        let i = k * n / 4 + n / 8;
        let s = test.load(i.min(n - 1), None, true)?;
        let x = Tensor::<4>::from_data(TensorData::new(s.color[0].clone(), [1, 3, h, w]), &device);
        let disp = nets.depth.forward(x).swap_remove(0);
        let (_, depth) = crate::geometry::disp_to_depth(disp, 0.1, 100.0);
        let mut depth = depth.into_data().try_to_vec::<f32>().expect("f32");
        let mut canvas = crate::viz::Canvas::new(w * 3, h);
        let rgb: Vec<u8> = (0..h * w)
            .flat_map(|p| (0..3).map(move |c| (c, p)))
            .map(|(c, p)| (s.color[0][c * h * w + p] * 255.0) as u8)
            .collect();
        canvas.paste(0, 0, w, h, &rgb);
        if let Some((gh, gw, gt)) = &s.depth_gt {
            // The exact depth at the network's size (nearest), and the prediction
            // median-scaled against it for display, as the metrics do.
            let gt = crate::eval::Map { height: *gh, width: *gw, data: gt.clone() };
            let gt = crate::eval::resize_nearest(&gt, h, w).data;
            let valid: Vec<(f32, f32)> =
                gt.iter().zip(&depth).filter(|(g, _)| **g > 1e-3).map(|(g, d)| (*g, *d)).collect();
            if !valid.is_empty() {
                let g: Vec<f32> = valid.iter().map(|v| v.0).collect();
                let p: Vec<f32> = valid.iter().map(|v| v.1).collect();
                let ratio = crate::metrics::median(&g) / crate::metrics::median(&p);
                depth.iter_mut().for_each(|d| *d *= ratio);
            }
            canvas.paste(2 * w, 0, w, h, &crate::viz::depth_to_rgb(&gt, 80.0));
        }
        canvas.paste(w, 0, w, h, &crate::viz::depth_to_rgb(&depth, 80.0));
        crate::io::save_rgb_png(&dir.join(format!("test_{k}.png")), w * 3, h, &canvas.rgb)?;
    }
    Ok(())
}
