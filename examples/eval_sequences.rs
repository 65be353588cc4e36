//! A trained network's depth on a folder of sequences with ground truth (`depth/` beside the
//! frames, as `synth --sequences` writes the test drives): abs_rel and a1 of every frame
//! with both neighbours, median-scaled, beside a constant depth (median-scaled too), as the
//! demo scores its test drives; the frames are cropped and resized as training reads them.
//!
//! ```text
//! cargo run --release --example eval_sequences -- WEIGHTS SEQUENCES
//! cargo run --release --example eval_sequences -- runs/mine/weights.safetensors data/seqs/test
//! ```

use anyhow::{Context, Result};
use burn::tensor::Device;
use swindepth::data::dataset::{Dataset, DatasetOptions};
use swindepth::data::sequences::{Part, SequenceOptions};

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [weights, dir] = &args[..] else {
        anyhow::bail!("usage: eval_sequences WEIGHTS SEQUENCES");
    };
    let device = Device::flex();
    let (config, nets) = swindepth::weights::load(weights.as_ref(), &device)?;
    let nets = burn::module::Module::valid(&nets);
    let dir = std::path::PathBuf::from(dir);
    let opts = DatasetOptions {
        root: dir.clone(),
        height: config.height,
        width: config.width,
        frame_ids: vec![0, -1, 1],
        ext: "png".into(),
        scales: 4,
        kitti_default_k: false,
        stereo: None,
        scaled_sources: false,
        color_jitter: Default::default(),
        layout: Default::default(),
    };
    let seq = SequenceOptions { val_fraction: 0.0, ..SequenceOptions::new(dir.clone()) };
    let data = Dataset::open_sequences(opts, &seq, Part::Train).context("the evaluation sequences")?;
    let objective = Default::default();
    let r = swindepth::train::validation::evaluate_split(&nets, &data, &objective, 80.0, &device)?;
    println!(
        "{} frames of {}: abs_rel {:.3} (a1 {:.3}) median-scaled; constant depth {:.3} ({:.2}x)",
        data.len(),
        dir.display(),
        r.model_median_scaled.abs_rel,
        r.model_median_scaled.a1,
        r.baseline.abs_rel,
        r.model_median_scaled.abs_rel / r.baseline.abs_rel
    );
    Ok(())
}
