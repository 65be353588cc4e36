//! Where a trained network's depth error lies: abs_rel per band of the exact depth on a
//! split with ground truth (pixels pooled over the split, depth < 80 m as the demo scores),
//! each band's share of the total error and the median of its pixels' ratios prediction / truth.
//!
//! ```text
//! cargo run --release --example depth_bands -- WEIGHTS DATA [SPLIT] [--median] [--picture PNG]
//! cargo run --release --example depth_bands -- runs/demo/weights.safetensors data/synth test
//! ```
//!
//! Without `--median` the depth is scored as predicted (metric: known motion); with it, each
//! image is median-scaled first, as the monocular demo is. `--picture` writes five frames as
//! rows of image | predicted depth | exact depth | ratio (blue: too near, red: too far, full
//! colour at 2x; black: no ground truth or beyond 80 m).

use anyhow::{Context, Result, bail};
use burn::tensor::Device;
use swindepth::data::dataset::{Dataset, DatasetOptions};
use swindepth::eval::metrics::{MAX_DEPTH, MIN_DEPTH, masked_pairs, median, median_ratio, valid_depth};
use swindepth::geometry::{DEPTH_RANGE, disp_to_depth};
use swindepth::ops::resize::resize;

/// Band edges (metres), up to the demo's cap.
const BANDS: [f32; 6] = [0.0, 5.0, 10.0, 20.0, 40.0, MAX_DEPTH];

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let median_scaled = args.iter().any(|a| a == "--median");
    let picture = args.iter().position(|a| a == "--picture").and_then(|i| args.get(i + 1)).cloned();
    let pos: Vec<&String> = args
        .iter()
        .enumerate()
        .filter(|(i, a)| !a.starts_with("--") && args[i.saturating_sub(1)] != "--picture")
        .map(|(_, a)| a)
        .collect();
    if pos.len() < 2 {
        bail!("usage: depth_bands WEIGHTS DATA [SPLIT] [--median] [--picture PNG]");
    }
    let (weights, root) = (std::path::PathBuf::from(pos[0]), std::path::PathBuf::from(pos[1]));
    let split = pos.get(2).map_or("test", |s| s.as_str());
    let device = Device::flex();
    let (config, nets) = swindepth::weights::load(&weights, &device)?;
    let opts = DatasetOptions::synth_targets(root.clone(), config.height, config.width);
    let ds = Dataset::open(opts, &root.join("splits").join(format!("{split}_files.txt")))?;
    let nb = BANDS.len() - 1;
    let (mut n, mut err) = (vec![0usize; nb], vec![0f64; nb]);
    // Per band the per-pixel ratios prediction / truth.
    let mut ratios: Vec<Vec<f32>> = vec![Vec::new(); nb];
    let rows: Vec<usize> = (0..5).map(|k| k * ds.len() / 5).collect();
    let mut canvas: Option<swindepth::viz::Canvas> = None;
    for i in 0..ds.len() {
        let s = ds.load(i, None, true)?;
        let gt = s.depth_gt.as_ref().with_context(|| format!("sample {i} has no exact depth"))?;
        let disp = resize(nets.depth.disparity(s.target_tensor(&device)), gt.height, gt.width);
        let (_, depth) = disp_to_depth(disp, DEPTH_RANGE.0, DEPTH_RANGE.1);
        let pred = depth.into_data().try_to_vec::<f32>().expect("f32 depth");
        let valid = |g: f32| valid_depth(g, MAX_DEPTH);
        let (g, p) = masked_pairs(&gt.data, &pred, valid);
        let r = if median_scaled { median_ratio(&g, &p) } else { 1.0 };
        if let (Some(_), Some(row)) = (&picture, rows.iter().position(|&k| k == i)) {
            let (w, h) = (gt.width, gt.height);
            let c = canvas.get_or_insert_with(|| swindepth::viz::Canvas::new(4 * w, 5 * h));
            let img = s.target_tensor(&device);
            let img = resize(img, h, w).into_data().try_to_vec::<f32>().expect("f32 image");
            let rgb = swindepth::viz::planar_to_rgb8(&img, h * w);
            let scaled: Vec<f32> = pred.iter().map(|p| p * r).collect();
            let ratio: Vec<u8> = gt
                .data
                .iter()
                .zip(&scaled)
                .flat_map(|(&g, &p)| {
                    if !valid(g) {
                        return [0, 0, 0];
                    }
                    let t = (p / g).log2().clamp(-1.0, 1.0);
                    let fade = (255.0 * (1.0 - t.abs())) as u8;
                    if t > 0.0 { [255, fade, fade] } else { [fade, fade, 255] }
                })
                .collect();
            let gt_only: Vec<f32> = gt.data.iter().map(|&g| if valid(g) { g } else { 0.0 }).collect();
            c.paste(0, row * h, w, h, &rgb);
            // The prediction on the exact depth's colour scale (nearer than its nearest clipped).
            let nearest = gt_only.iter().copied().filter(|&g| g > 0.0).fold(MAX_DEPTH, f32::min);
            let shown: Vec<f32> = scaled.iter().map(|&p| p.max(nearest)).collect();
            c.paste(w, row * h, w, h, &swindepth::viz::depth_to_rgb(&shown, MAX_DEPTH));
            c.paste(2 * w, row * h, w, h, &swindepth::viz::depth_to_rgb(&gt_only, MAX_DEPTH));
            c.paste(3 * w, row * h, w, h, &ratio);
        }
        for (&g, &p) in g.iter().zip(&p) {
            let b = BANDS[..nb].iter().rposition(|&lo| g >= lo).unwrap_or(0);
            let p = (p * r).clamp(MIN_DEPTH, MAX_DEPTH);
            n[b] += 1;
            err[b] += ((p - g).abs() / g) as f64;
            ratios[b].push(p / g);
        }
    }
    if let (Some(path), Some(c)) = (&picture, &canvas) {
        swindepth::io::save_rgb_png(std::path::Path::new(path), c.width, c.height, &c.rgb)?;
    }
    let (total_n, total_err): (usize, f64) = (n.iter().sum(), err.iter().sum());
    println!(
        "{} frames of {split}, {}: pooled abs_rel {:.3}",
        ds.len(),
        if median_scaled { "median-scaled" } else { "metric" },
        total_err / total_n.max(1) as f64
    );
    println!("| band (m) | pixels | abs_rel | share of the error | median pred / truth |");
    println!("| --- | --- | --- | --- | --- |");
    for b in 0..nb {
        println!(
            "| {}-{} | {:.1}% | {:.3} | {:.1}% | {:.2} |",
            BANDS[b],
            BANDS[b + 1],
            100.0 * n[b] as f64 / total_n as f64,
            err[b] / n[b].max(1) as f64,
            100.0 * err[b] / total_err,
            if ratios[b].is_empty() { f32::NAN } else { median(&ratios[b]) }
        );
    }
    Ok(())
}
