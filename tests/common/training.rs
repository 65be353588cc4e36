//! A tiny synthetic world, a tiny network and a serialised trainer for the training tests.

use std::path::Path;

use swindepth::data::dataset::{Dataset, DatasetOptions};
use swindepth::model::dcmnet::DcmConfig;
use swindepth::model::network::{DecoderConfig, EncoderConfig, NetConfig};
use swindepth::model::swin::SwinConfig;
use swindepth::synth::SynthOptions;
use swindepth::train::{Preset, RunDir, TrainOptions, Trainer};

pub const W: usize = 96;
pub const H: usize = 64;

/// 3 drives x 9 frames at 96x64: 7 training samples, 7 validation, 7 test.
pub fn tiny_world(dir: &Path) -> SynthOptions {
    let o = tiny_world_options();
    swindepth::synth::generate(dir, &o, &|| {}).unwrap();
    o
}

/// The options of [`tiny_world`].
pub fn tiny_world_options() -> SynthOptions {
    SynthOptions { drives: 3, frames: 9, width: W, height: H, supersample: 1, lidar: false, ..Default::default() }
}

pub fn tiny_net() -> NetConfig {
    let swin =
        SwinConfig { embed_dim: 8, depths: vec![1, 1, 1, 1], num_heads: vec![1, 1, 2, 2], ..SwinConfig::swindepth() };
    let dcm = DcmConfig { in_channels: swin.num_features(), channels: 8, ..DcmConfig::swindepth() };
    NetConfig {
        encoder: EncoderConfig::Swin(swin),
        decoder: DecoderConfig::Dcmnet(dcm),
        height: H,
        width: W,
        pose: true,
        pose_input_scale: 2,
        init: Default::default(),
        translation_gain: 1.0,
        pose_model: Default::default(),
        pose_frames: 2,
    }
}

pub fn tiny_options(world: &Path) -> TrainOptions {
    let mut o = Preset::Demo.options(world.to_path_buf(), world.join("splits/train_files.txt"));
    o.net = tiny_net();
    o.batch_size = 2;
    o.epochs = 2;
    o.num_workers = 2;
    // The demo preset's feature-metric term off: these runs test the machinery (its own
    // tests train with it), and it makes every step 2.5x the cost.
    o.objective.feature_metric = 0.0;
    o
}

pub fn dataset_options(world: &Path) -> DatasetOptions {
    DatasetOptions {
        root: world.to_path_buf(),
        height: H,
        width: W,
        frame_ids: vec![0, -1, 1],
        ext: "png".into(),
        scales: 4,
        kitti_default_k: false,
        stereo: None,
        scaled_sources: false,
        color_jitter: Default::default(),
        layout: Default::default(),
    }
}

pub fn dataset(world: &Path, split: &str) -> Dataset {
    Dataset::open(dataset_options(world), &world.join("splits").join(split)).unwrap()
}

/// burn-flex's random generator is process-wide: every test here that creates networks
/// (training, `config.init`, and `weights::load`, which initialises before it loads) holds
/// this lock, so that a seeded run is not disturbed by another test's draws.
pub static RNG_LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());

pub fn load_weights(path: &Path) -> (NetConfig, swindepth::model::network::Networks) {
    let _guard = RNG_LOCK.lock().unwrap_or_else(|e| e.into_inner());
    swindepth::weights::load(path, &burn::tensor::Device::flex()).unwrap()
}

pub fn train(opts: &TrainOptions, run: &Path, resume: bool) -> anyhow::Result<swindepth::train::TrainSummary> {
    train_with(opts, run, resume, |_| {})
}

/// [`train`] with the trainer adjusted by `setup` first (overwrite, stop flag, hooks).
pub fn train_with(
    opts: &TrainOptions,
    run: &Path,
    resume: bool,
    setup: impl FnOnce(&mut Trainer),
) -> anyhow::Result<swindepth::train::TrainSummary> {
    train_setup_on(opts, run, resume, burn::tensor::Device::flex().autodiff(), setup)
}

/// [`train`] on `device` (an autodiff device).
pub fn train_on(
    opts: &TrainOptions,
    run: &Path,
    resume: bool,
    device: burn::tensor::Device,
) -> anyhow::Result<swindepth::train::TrainSummary> {
    train_setup_on(opts, run, resume, device, |_| {})
}

fn train_setup_on(
    opts: &TrainOptions,
    run: &Path,
    resume: bool,
    device: burn::tensor::Device,
    setup: impl FnOnce(&mut Trainer),
) -> anyhow::Result<swindepth::train::TrainSummary> {
    let _guard = RNG_LOCK.lock().unwrap_or_else(|e| e.into_inner());
    let mut trainer = Trainer::new(opts.clone(), RunDir(run.to_path_buf()), device);
    setup(&mut trainer);
    trainer.run(resume)
}

/// [`train`] with the trainer's status messages collected, one a line.
#[allow(dead_code)]
pub fn train_collecting(
    opts: &TrainOptions,
    run: &Path,
    resume: bool,
) -> (anyhow::Result<swindepth::train::TrainSummary>, String) {
    let messages = std::sync::Arc::new(std::sync::Mutex::new(Vec::<String>::new()));
    let m = messages.clone();
    let r = train_with(opts, run, resume, |t| t.on_message = Some(Box::new(move |s| m.lock().unwrap().push(s.into()))));
    let text = messages.lock().unwrap().join("\n");
    (r, text)
}
