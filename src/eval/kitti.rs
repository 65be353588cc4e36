//! KITTI depth evaluation exactly as Monodepth2's `evaluate_depth.py`: disparities resized to
//! the ground truth with bilinear half-pixel sampling, the Eigen mask and Garg crop (or the
//! improved ground truth's `gt > 0`), per-image median scaling, clamping, the seven metrics
//! averaged over images. The ground truth itself comes from [`super::kitti_gt`].

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail, ensure};

use super::metrics::{DepthMetrics, MAX_DEPTH, MIN_DEPTH, evaluate_image, mean_std, median, valid_depth};
use crate::data::kitti::SplitLine;
use crate::map::Map;
use crate::predict::Predictor;

/// The ground truth and masking protocol.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Protocol {
    /// Eigen split: projected raw LiDAR, `1e-3 < gt < 80` and the Garg crop.
    Eigen,
    /// Improved ground truth (`proj_depth/groundtruth`): `gt > 0`, no crop.
    EigenBenchmark,
}

impl Protocol {
    /// The split's folder name in Monodepth2's `splits/` (`eigen`, `eigen_benchmark`).
    pub fn split_name(self) -> &'static str {
        match self {
            Protocol::Eigen => "eigen",
            Protocol::EigenBenchmark => "eigen_benchmark",
        }
    }

    /// The frame list of the split: `split_file`, else `DIR/<split>/test_files.txt` of a
    /// Monodepth2-style `splits/` folder.
    pub fn split_list(self, split_file: Option<&Path>, splits_dir: Option<&Path>) -> Result<PathBuf> {
        match (split_file, splits_dir) {
            (Some(f), _) => Ok(f.to_path_buf()),
            (None, Some(d)) => Ok(d.join(self.split_name()).join("test_files.txt")),
            (None, None) => bail!("give --split-file or --splits-dir"),
        }
    }
}

/// The evaluation disparities ([`Predictor::scaled_disparity`]) of the left images of `lines`.
pub fn predict_split(
    predictor: &Predictor,
    root: &Path,
    lines: &[SplitLine],
    ext: &str,
    progress: &dyn Fn(),
) -> Result<Vec<Map>> {
    let paths = lines.iter().map(|l| crate::data::kitti::image_path(root, &l.folder, l.side, l.frame, ext));
    predict_images(predictor, paths, progress)
}

/// The evaluation disparities of the image files `paths`, in order.
fn predict_images(
    predictor: &Predictor,
    paths: impl ExactSizeIterator<Item = PathBuf>,
    progress: &dyn Fn(),
) -> Result<Vec<Map>> {
    let mut disps = Vec::with_capacity(paths.len());
    for path in paths {
        crate::stop::check()?;
        disps.push(predictor.scaled_disparity(crate::io::open_rgb8(&path)?));
        progress();
    }
    Ok(disps)
}

/// The Garg crop `[rows, cols]` of an `h x w` image (the fractions truncated to integers).
pub fn garg_crop(h: usize, w: usize) -> (std::ops::Range<usize>, std::ops::Range<usize>) {
    let t = |f: f64, n: usize| (f * n as f64) as usize;
    (t(0.40810811, h)..t(0.99189189, h), t(0.03594771, w)..t(0.96405229, w))
}

/// Options of an evaluation.
#[derive(Clone, Copy, Debug)]
pub struct EvalOptions {
    /// Which ground truth and crop (Eigen with the Garg crop, or the improved ground truth).
    pub protocol: Protocol,
    /// Per-image median scaling (Monodepth2's default for monocular models).
    pub median_scaling: bool,
    /// Multiplies every prediction first (`--pred-depth-scale`, e.g. 5.4 for stereo models).
    pub pred_depth_scale: f32,
}

/// The table and the median-scaling statistics.
#[derive(Clone, Debug, serde::Serialize)]
pub struct EvalReport {
    /// The seven metrics, averaged over the images.
    pub metrics: DepthMetrics,
    /// Images evaluated.
    pub images: usize,
    /// Median of the scaling ratios and the std of ratios / median (Monodepth2's printout).
    pub ratio_median: f64,
    /// The standard deviation of the ratios divided by their median.
    pub ratio_std: f64,
}

/// Evaluates disparities (any size; resized to each ground truth) against ground truths.
/// Every disparity must be positive and finite, the depth scale too: anything else is an error
/// naming the image, not a metric.
pub fn evaluate(gts: &[Map], disps: &[Map], opts: EvalOptions) -> Result<EvalReport> {
    ensure!(gts.len() == disps.len(), "{} ground-truth maps but {} disparities", gts.len(), disps.len());
    ensure!(!gts.is_empty(), "nothing to evaluate: no ground-truth maps");
    let scale = opts.pred_depth_scale;
    ensure!(scale.is_finite() && scale > 0.0, "the depth scale must be a positive number (got {scale})");
    for (i, d) in disps.iter().enumerate() {
        ensure!(d.width > 0 && d.height > 0, "disparity map {i} is {}x{}: empty", d.height, d.width);
        let g = &gts[i];
        ensure!(g.width > 0 && g.height > 0, "ground-truth map {i} is {}x{}: empty", g.height, g.width);
        let bad = d.data.iter().filter(|v| !(v.is_finite() && **v > 0.0)).count();
        ensure!(bad == 0, "disparity map {i}: {bad} of {} values are zero, negative or not finite", d.data.len());
    }
    let mut metrics = Vec::with_capacity(gts.len());
    let mut ratios = Vec::with_capacity(gts.len());
    for (i, (gt, disp)) in gts.iter().zip(disps).enumerate() {
        let (h, w) = (gt.height, gt.width);
        let disp = disp.resize_bilinear(h, w);
        let (rows, cols) = garg_crop(h, w);
        let (mut g, mut p) = (Vec::new(), Vec::new());
        for y in 0..h {
            for x in 0..w {
                let v = gt.data[y * w + x];
                let keep = match opts.protocol {
                    Protocol::Eigen => valid_depth(v, MAX_DEPTH) && rows.contains(&y) && cols.contains(&x),
                    Protocol::EigenBenchmark => v > 0.0,
                };
                if keep {
                    g.push(v);
                    p.push((1.0 / disp.data[y * w + x]) * opts.pred_depth_scale);
                }
            }
        }
        let Some(e) = evaluate_image(&g, &p, opts.median_scaling, MIN_DEPTH, MAX_DEPTH) else {
            bail!("image {i}: no valid ground-truth pixel");
        };
        metrics.push(e.metrics);
        ratios.push(e.ratio);
    }
    let med = median(&ratios) as f64;
    let normalised: Vec<f64> = ratios.iter().map(|&r| r as f64 / med).collect();
    let (_, std) = mean_std(&normalised);
    Ok(EvalReport { metrics: DepthMetrics::mean(&metrics), images: gts.len(), ratio_median: med, ratio_std: std })
}

/// For each line of `benchmark` (the improved ground truth's split, `eigen_benchmark`) its
/// index in `eigen` (the Eigen test split): Monodepth2's `eigen_to_benchmark_ids.npy`, which
/// `--eval_eigen_to_benchmark` uses to score Eigen-split predictions on the improved ground
/// truth. A benchmark line the Eigen split lacks is an error naming it.
pub fn eigen_to_benchmark_ids(eigen: &[SplitLine], benchmark: &[SplitLine]) -> Result<Vec<usize>> {
    let index: std::collections::HashMap<(&str, u32, char), usize> =
        eigen.iter().enumerate().map(|(i, l)| ((l.folder.as_str(), l.frame, l.side.letter()), i)).collect();
    benchmark
        .iter()
        .enumerate()
        .map(|(n, l)| {
            index.get(&(l.folder.as_str(), l.frame, l.side.letter())).copied().with_context(|| {
                format!(
                    "line {} of the benchmark split, '{l}', is not in the Eigen split's {} lines",
                    n + 1,
                    eigen.len()
                )
            })
        })
        .collect()
}

/// Disparities from a float32 `(N, h, w)` `.npy` (Monodepth2's `--ext_disp_to_eval`).
pub fn read_disps_npy(path: &Path) -> Result<Vec<Map>> {
    let a = crate::io::read_npy_f32(path)?;
    let (n, h, w) = match a.shape.as_slice() {
        &[n, h, w] => (n, h, w),
        &[n, 1, h, w] => (n, h, w),
        s => bail!("{}: disparities have shape {s:?}, expected (N, h, w)", path.display()),
    };
    Ok(Map::split_stack(&a.data, n, h, w))
}

/// Writes disparities of one size as a float32 `(N, h, w)` `.npy` (Monodepth2's
/// `--save_pred_disps`).
pub fn write_disps_npy(path: &Path, disps: &[Map]) -> Result<()> {
    let first = disps.first().with_context(|| format!("{}: no disparities to save", path.display()))?;
    let (h, w) = (first.height, first.width);
    ensure!(disps.iter().all(|d| (d.height, d.width) == (h, w)), "{}: disparities differ in size", path.display());
    let flat: Vec<f32> = disps.iter().flat_map(|d| d.data.iter().copied()).collect();
    crate::io::write_npy_f32(path, &[disps.len(), h, w], &flat)
}

/// The KITTI depth prediction benchmark's image size, `(height, width)`.
pub const BENCHMARK_SIZE: (usize, usize) = (352, 1216);

/// A submission file's values for the KITTI depth prediction benchmark, as Monodepth2's
/// `evaluate_depth.py --eval_split benchmark` writes them: the evaluation disparity resized
/// bilinearly to 1216x352 (`cv2.resize`), depth `scale / disparity` (Monodepth2's `scale` is
/// its `STEREO_SCALE_FACTOR`, 5.4), clipped to [0, 80] m, times 256, truncated to `u16`
/// (`np.uint16`); row-major, 352 rows.
pub fn benchmark_depth_png(disp: &Map, scale: f32) -> Vec<u16> {
    let (h, w) = BENCHMARK_SIZE;
    let resized = disp.resize_bilinear(h, w);
    resized
        .data
        .iter()
        .map(|&d| {
            let depth = (scale / d).clamp(0.0, 80.0);
            // NaN (0 / 0) clamps to NaN; it and any other non-number write 0 (no depth).
            if depth.is_nan() { 0 } else { (depth * 256.0) as u16 }
        })
        .collect()
}

/// Refuses a submission folder that exists (it must be new: [`write_benchmark_pngs`]).
pub fn check_submission_folder(out: &Path) -> Result<()> {
    ensure!(
        !out.exists(),
        "{}: exists; the submission folder must be new (remove it or give another --out)",
        out.display()
    );
    Ok(())
}

/// Writes one submission PNG per disparity (`0000000000.png`, ... in split order, 16-bit
/// grey, 1216x352) into the new folder `out`: written into a temporary sibling and renamed
/// into place when all are there, so `out` is whole or absent. `out` must not exist.
pub fn write_benchmark_pngs(out: &Path, disps: &[Map], scale: f32, progress: &dyn Fn()) -> Result<()> {
    check_submission_folder(out)?;
    let tmp = crate::io::tmp_path(out);
    let _ = std::fs::remove_dir_all(&tmp);
    std::fs::create_dir_all(&tmp).with_context(|| format!("cannot create {}", tmp.display()))?;
    let result = (|| {
        let (h, w) = BENCHMARK_SIZE;
        for (i, d) in disps.iter().enumerate() {
            crate::stop::check()?;
            crate::io::save_u16_png(&tmp.join(format!("{i:010}.png")), w, h, &benchmark_depth_png(d, scale))?;
            progress();
        }
        std::fs::rename(&tmp, out).with_context(|| format!("cannot rename {} to {}", tmp.display(), out.display()))?;
        crate::io::sync_dir(out.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new(".")))
    })();
    if result.is_err() {
        let _ = std::fs::remove_dir_all(&tmp);
    }
    result
}

/// The evaluation disparities of the benchmark split's images (its test images are the
/// benchmark's own 1216x352 frames; any size is resized to the network's).
pub fn predict_benchmark(
    predictor: &Predictor,
    root: &Path,
    lines: &[crate::data::kitti::BenchmarkLine],
    progress: &dyn Fn(),
) -> Result<Vec<Map>> {
    predict_images(predictor, lines.iter().map(|l| l.image_path(root)), progress)
}
