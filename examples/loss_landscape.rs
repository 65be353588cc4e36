//! How much the photometric objective knows about depth, per depth band: the per-pixel
//! minimum reprojection error (with auto-masking, as in training) at the exact depth and the
//! exact poses, and its rise when the depth of one band alone is scaled by a factor. A band
//! whose error hardly rises when its depth is wrong cannot be learned from the images: that
//! is the world's (or the resolution's) limit, not the optimiser's.
//!
//! ```text
//! cargo run --release --example loss_landscape -- DATA [SPLIT] [HEIGHT WIDTH [STEP]]
//! cargo run --release --example loss_landscape -- data/synth val 64 224 1
//! ```
//!
//! `DATA` is a synthetic world (`swindepth synth`: exact depth and poses), `SPLIT` a split
//! file under `DATA/splits` (`val` by default: `val_files.txt`); the size defaults to the
//! demo's 64x224; the source frames are `-STEP` and `+STEP` (1: Monodepth2's `[0, -1, 1]`;
//! the split's lines must have those neighbours). Sky and depths beyond the range are set to
//! the range's far end (100 m).

use anyhow::{Context, Result, bail};
use burn::tensor::{Device, Tensor, TensorData};
use swindepth::data::dataset::{Dataset, DatasetOptions};
use swindepth::loss::objective::warp_error;
use swindepth::loss::photometric_error;
use swindepth::train::batch::collate;

/// Depth bands (metres): lower edges; the last band is everything from 80 m and the sky.
const BANDS: [f32; 6] = [0.0, 5.0, 10.0, 20.0, 40.0, 80.0];
const FACTORS: [f32; 6] = [0.5, 0.7, 0.85, 1.2, 1.4, 2.0];
const FAR: f32 = 100.0;

fn band(d: f32) -> usize {
    BANDS.iter().rposition(|&lo| d >= lo).unwrap_or(0)
}

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let Some(data) = args.first() else { bail!("usage: loss_landscape DATA [SPLIT] [HEIGHT WIDTH [STEP]]") };
    let split = args.get(1).map_or("val", String::as_str);
    let height: usize = args.get(2).map_or(Ok(64), |s| s.parse()).context("HEIGHT")?;
    let width: usize = args.get(3).map_or(Ok(224), |s| s.parse()).context("WIDTH")?;
    let step: i32 = args.get(4).map_or(Ok(1), |s| s.parse()).context("STEP")?;
    let root = std::path::PathBuf::from(data);
    let opts = DatasetOptions {
        root: root.clone(),
        height,
        width,
        frame_ids: vec![0, -step, step],
        ext: "png".into(),
        scales: 1,
        kitti_default_k: false,
        stereo: None,
        scaled_sources: false,
        color_jitter: Default::default(),
        layout: Default::default(),
    };
    let ds = Dataset::open(opts, &root.join("splits").join(format!("{split}_files.txt")))?;
    ds.check_motion(true)?;
    let device = Device::flex();
    let nb = BANDS.len();
    // Per band: pixels, auto-masked pixels at the exact depth, error sums per factor (1 first).
    let mut pixels = vec![0usize; nb];
    let mut masked = vec![0usize; nb];
    let mut err = vec![vec![0f64; FACTORS.len() + 1]; nb];
    for i in 0..ds.len() {
        let s = ds.load(i, None, true)?;
        let gt = s.depth_gt.as_ref().with_context(|| format!("sample {i} has no exact depth"))?;
        let gt = gt.resize_nearest(height, width);
        let depth: Vec<f32> = gt.data.iter().map(|&d| if d <= 0.0 || d > FAR { FAR } else { d }).collect();
        let bands: Vec<usize> = depth.iter().map(|&d| band(d)).collect();
        let batch = collate(std::slice::from_ref(&s), height, width, &device);
        let motions = batch.motions.clone().context("poses")?;
        let f = &batch.frames;
        let identity: Vec<Tensor<4>> =
            f.sources.iter().map(|src| photometric_error(src.clone(), f.target.clone())).collect();
        let min_error = |depth: &[f32]| -> (Vec<f32>, Vec<bool>) {
            let d = Tensor::<4>::from_data(TensorData::new(depth.to_vec(), [1, 1, height, width]), &device);
            let reproj: Vec<Tensor<4>> =
                f.sources.iter().zip(&motions).map(|(src, pose)| warp_error(&d, src, pose, f)).collect();
            let ident = Tensor::cat(identity.clone(), 1).min_dim(1);
            let rep = Tensor::cat(reproj, 1).min_dim(1);
            let id_v = ident.into_data().try_to_vec::<f32>().expect("f32");
            let rep_v = rep.into_data().try_to_vec::<f32>().expect("f32");
            let is_masked = id_v.iter().zip(&rep_v).map(|(a, b)| a < b).collect();
            (id_v.iter().zip(&rep_v).map(|(a, b)| a.min(*b)).collect(), is_masked)
        };
        let (e1, m1) = min_error(&depth);
        for (p, &b) in bands.iter().enumerate() {
            pixels[b] += 1;
            masked[b] += m1[p] as usize;
            err[b][0] += e1[p] as f64;
        }
        for (fi, &factor) in FACTORS.iter().enumerate() {
            for b in 0..nb {
                let scaled: Vec<f32> =
                    depth.iter().zip(&bands).map(|(&d, &bb)| if bb == b { d * factor } else { d }).collect();
                let (e, _) = min_error(&scaled);
                err[b][fi + 1] += bands.iter().zip(&e).filter(|(bb, _)| **bb == b).map(|(_, v)| *v as f64).sum::<f64>();
            }
        }
    }
    let total: usize = pixels.iter().sum();
    println!("{} frames of {split} at {height}x{width}: the minimum reprojection error per depth band", ds.len());
    print!("| band (m) | pixels | auto-masked | error at the exact depth |");
    for f in FACTORS {
        print!(" x{f} |");
    }
    println!();
    println!("|{}", " --- |".repeat(4 + FACTORS.len()));
    for b in 0..nb {
        let hi = BANDS.get(b + 1).map_or("sky".to_string(), |h| format!("{h}"));
        let n = pixels[b].max(1) as f64;
        let e0 = err[b][0] / n;
        print!(
            "| {}-{hi} | {:.1}% | {:.1}% | {e0:.4} |",
            BANDS[b],
            100.0 * pixels[b] as f64 / total as f64,
            100.0 * masked[b] as f64 / n
        );
        for fi in 0..FACTORS.len() {
            print!(" {:+.1}% |", 100.0 * (err[b][fi + 1] / n - e0) / e0.max(1e-9));
        }
        println!();
    }
    Ok(())
}
