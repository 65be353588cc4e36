//! Evaluation exactly as Monodepth2's `evaluate_depth.py` and `export_gt_depth.py` do it:
//! LiDAR ground truth for the Eigen split (with the reference code's duplicate-pixel rule),
//! the improved ground truth of the benchmark split, disparities resized to the ground
//! truth with bilinear half-pixel sampling, the Eigen mask and Garg crop, per-image median
//! scaling, clamping, the seven metrics averaged over images.

use std::collections::HashMap;
use std::path::Path;

use anyhow::{Context, Result, bail, ensure};

use crate::data::kitti::{CameraCalib, SplitLine, gt_depth_path, velodyne_path};
use crate::metrics::{DepthMetrics, evaluate_image, median};

/// `evaluate_depth.py`'s depth range.
pub const MIN_DEPTH: f32 = 1e-3;
pub const MAX_DEPTH: f32 = 80.0;

/// The ground truth and masking protocol.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Protocol {
    /// Eigen split: projected raw LiDAR, `1e-3 < gt < 80` and the Garg crop.
    Eigen,
    /// Improved ground truth (`proj_depth/groundtruth`): `gt > 0`, no crop.
    EigenBenchmark,
}

/// A depth or disparity map, row-major.
#[derive(Clone, Debug, PartialEq)]
pub struct Map {
    pub height: usize,
    pub width: usize,
    pub data: Vec<f32>,
}

/// Monodepth2's `sub2ind`: `row * (W - 1) + col - 1` (sic: pixels (r, W-1) and (r+1, 0) share
/// an index, and the reference code treats them as duplicates).
fn sub2ind(width: usize, row: i64, col: i64) -> i64 {
    row * (width as i64 - 1) + col - 1
}

/// `generate_depth_map(calib_dir, velo_filename, cam=2, vel_depth=True)`: LiDAR points
/// `[N, 4]` (x, y, z, reflectance; reflectance ignored) projected into the rectified camera
/// with `P_rect x R_rect x velo_to_cam` in float64, forward-facing points only (x >= 0),
/// pixels `round(u / w) - 1` (half to even), depth = the LiDAR's x; where several points
/// share a linear index the first of them (file order) gets their minimum.
pub fn lidar_depth_map(points: &[[f32; 4]], calib: &CameraCalib) -> Map {
    let (w, h) = calib.size;
    let mut p = [[0f64; 4]; 3];
    let rv = crate::geometry::mat4_mul(&calib.r_rect, &calib.velo_to_cam);
    for i in 0..3 {
        for j in 0..4 {
            p[i][j] = (0..4).map(|k| calib.p_rect[i][k] * rv[k][j]).sum();
        }
    }
    // (col, row, depth) of the points that land in the image, in file order.
    let mut hits: Vec<(i64, i64, f64)> = Vec::new();
    for pt in points.iter().filter(|pt| pt[0] >= 0.0) {
        let v = [pt[0] as f64, pt[1] as f64, pt[2] as f64, 1.0];
        let proj: [f64; 3] = std::array::from_fn(|i| (0..4).map(|k| p[i][k] * v[k]).sum());
        let u = (proj[0] / proj[2]).round_ties_even() - 1.0;
        let r = (proj[1] / proj[2]).round_ties_even() - 1.0;
        if u >= 0.0 && r >= 0.0 && u < w as f64 && r < h as f64 {
            hits.push((u as i64, r as i64, pt[0] as f64));
        }
    }
    let mut depth = vec![0f64; w * h];
    for &(u, r, d) in &hits {
        depth[r as usize * w + u as usize] = d; // the last point per pixel, as numpy assigns
    }
    let mut groups: HashMap<i64, (usize, f64, usize)> = HashMap::new(); // index -> (first, min, count)
    for (i, &(u, r, d)) in hits.iter().enumerate() {
        let e = groups.entry(sub2ind(w, r, u)).or_insert((i, d, 0));
        e.1 = e.1.min(d);
        e.2 += 1;
    }
    for &(first, min, count) in groups.values() {
        if count > 1 {
            let (u, r, _) = hits[first];
            depth[r as usize * w + u as usize] = min;
        }
    }
    Map { height: h, width: w, data: depth.into_iter().map(|d| if d < 0.0 { 0.0 } else { d as f32 }).collect() }
}

/// KITTI velodyne points (`float32` x, y, z, reflectance).
pub fn read_velodyne(path: &Path) -> Result<Vec<[f32; 4]>> {
    let bytes = std::fs::read(path).with_context(|| format!("cannot read LiDAR scan {}", path.display()))?;
    ensure!(
        bytes.len() % 16 == 0,
        "{}: {} bytes is not a whole number of (x, y, z, r) float32 points",
        path.display(),
        bytes.len()
    );
    Ok(bytes
        .chunks_exact(16)
        .map(|c| std::array::from_fn(|i| f32::from_le_bytes(c[4 * i..4 * i + 4].try_into().expect("4 bytes"))))
        .collect())
}

/// The ground truth of one split line under `protocol` (camera 2, as the reference code).
pub fn ground_truth(root: &Path, line: &SplitLine, protocol: Protocol) -> Result<Map> {
    match protocol {
        Protocol::Eigen => {
            let date = line.folder.split('/').next().unwrap_or_default();
            let calib = CameraCalib::read(&root.join(date), 2)?;
            let points = read_velodyne(&velodyne_path(root, &line.folder, line.frame))?;
            Ok(lidar_depth_map(&points, &calib))
        }
        Protocol::EigenBenchmark => {
            let path = gt_depth_path(root, &line.folder, crate::data::kitti::Side::Left, line.frame);
            let (w, h, data) = crate::io::load_depth_png(&path)?;
            Ok(Map { height: h, width: w, data })
        }
    }
}

/// Reads a split file (`folder frame side` lines), naming a bad line.
pub fn read_split(path: &Path) -> Result<Vec<SplitLine>> {
    let text = std::fs::read_to_string(path).with_context(|| format!("cannot read split file {}", path.display()))?;
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| {
            SplitLine::parse(l).with_context(|| format!("{}:{}: malformed split line '{l}'", path.display(), i + 1))
        })
        .collect()
}

/// Bilinear resize with half-pixel centres (OpenCV `INTER_LINEAR`, PyTorch
/// `align_corners=False`): source coordinate `(x + 0.5) * in / out - 0.5`, clamped to the
/// image.
pub fn resize_bilinear(src: &Map, height: usize, width: usize) -> Map {
    if (src.height, src.width) == (height, width) {
        return src.clone();
    }
    let axis = |out: usize, inp: usize| -> Vec<(usize, usize, f32)> {
        let scale = inp as f64 / out as f64;
        (0..out)
            .map(|o| {
                let s = ((o as f64 + 0.5) * scale - 0.5).max(0.0);
                let i0 = (s.floor() as usize).min(inp - 1);
                let i1 = (i0 + 1).min(inp - 1);
                (i0, i1, (s - i0 as f64) as f32)
            })
            .collect()
    };
    let (ys, xs) = (axis(height, src.height), axis(width, src.width));
    let mut data = Vec::with_capacity(height * width);
    for &(y0, y1, fy) in &ys {
        let (r0, r1) = (&src.data[y0 * src.width..], &src.data[y1 * src.width..]);
        for &(x0, x1, fx) in &xs {
            let top = r0[x0] * (1.0 - fx) + r0[x1] * fx;
            let bottom = r1[x0] * (1.0 - fx) + r1[x1] * fx;
            data.push(top * (1.0 - fy) + bottom * fy);
        }
    }
    Map { height, width, data }
}

/// The Garg crop `[rows, cols]` of an `h x w` image (the fractions truncated to integers).
pub fn garg_crop(h: usize, w: usize) -> (std::ops::Range<usize>, std::ops::Range<usize>) {
    let t = |f: f64, n: usize| (f * n as f64) as usize;
    (t(0.40810811, h)..t(0.99189189, h), t(0.03594771, w)..t(0.96405229, w))
}

/// Options of an evaluation.
#[derive(Clone, Copy, Debug)]
pub struct EvalOptions {
    pub protocol: Protocol,
    pub median_scaling: bool,
    /// Multiplies every prediction first (`--pred-depth-scale`, e.g. 5.4 for stereo models).
    pub pred_depth_scale: f32,
}

/// The table and the median-scaling statistics.
#[derive(Clone, Debug, serde::Serialize)]
pub struct EvalReport {
    pub metrics: DepthMetrics,
    pub images: usize,
    /// Median of the scaling ratios and the std of ratios / median (Monodepth2's printout).
    pub ratio_median: f64,
    pub ratio_std: f64,
}

/// Evaluates disparities (any size; resized to each ground truth) against ground truths.
pub fn evaluate(gts: &[Map], disps: &[Map], opts: EvalOptions) -> Result<EvalReport> {
    ensure!(gts.len() == disps.len(), "{} ground-truth maps but {} disparities", gts.len(), disps.len());
    let mut metrics = Vec::with_capacity(gts.len());
    let mut ratios = Vec::with_capacity(gts.len());
    for (i, (gt, disp)) in gts.iter().zip(disps).enumerate() {
        let (h, w) = (gt.height, gt.width);
        let disp = resize_bilinear(disp, h, w);
        let (rows, cols) = garg_crop(h, w);
        let (mut g, mut p) = (Vec::new(), Vec::new());
        for y in 0..h {
            for x in 0..w {
                let v = gt.data[y * w + x];
                let keep = match opts.protocol {
                    Protocol::Eigen => v > MIN_DEPTH && v < MAX_DEPTH && rows.contains(&y) && cols.contains(&x),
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
    let n = ratios.len() as f64;
    let normalised: Vec<f64> = ratios.iter().map(|&r| r as f64 / med).collect();
    let mean = normalised.iter().sum::<f64>() / n;
    let std = (normalised.iter().map(|r| (r - mean).powi(2)).sum::<f64>() / n).sqrt();
    Ok(EvalReport { metrics: DepthMetrics::mean(&metrics), images: gts.len(), ratio_median: med, ratio_std: std })
}

/// Ground truths from an npz: one array per key in sorted key order, or a Monodepth2-style
/// single `(N, H, W)` array under `data`.
pub fn read_gt_npz(path: &Path) -> Result<Vec<Map>> {
    let file = std::fs::File::open(path).with_context(|| format!("cannot open {}", path.display()))?;
    let npz = npyz::npz::NpzArchive::new(std::io::BufReader::new(file))
        .with_context(|| format!("{}: not an npz archive", path.display()))?;
    let mut names: Vec<String> = npz.array_names().map(String::from).collect();
    names.sort();
    ensure!(!names.is_empty(), "{}: no arrays", path.display());
    let arrays: Vec<crate::io::NpyArray> =
        names.iter().map(|n| crate::io::read_npz_f32(path, n)).collect::<Result<_>>()?;
    if names == ["data"] && arrays[0].shape.len() == 3 {
        let a = &arrays[0];
        let (n, h, w) = (a.shape[0], a.shape[1], a.shape[2]);
        return Ok((0..n)
            .map(|i| Map { height: h, width: w, data: a.data[i * h * w..(i + 1) * h * w].to_vec() })
            .collect());
    }
    arrays
        .into_iter()
        .zip(&names)
        .map(|(a, n)| {
            ensure!(a.shape.len() == 2, "{}: array '{n}' has shape {:?}, expected (H, W)", path.display(), a.shape);
            Ok(Map { height: a.shape[0], width: a.shape[1], data: a.data })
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
    Ok((0..n).map(|i| Map { height: h, width: w, data: a.data[i * h * w..(i + 1) * h * w].to_vec() }).collect())
}

/// Writes ground truths as an npz with keys `000000`, `000001`, ... (temporary file + rename).
pub fn write_gt_npz(path: &Path, maps: &[Map]) -> Result<()> {
    crate::io::write_atomic(path, |w| {
        let mut zip = zip::ZipWriter::new(w);
        let options = zip::write::FileOptions::default().compression_method(zip::CompressionMethod::Stored);
        for (i, m) in maps.iter().enumerate() {
            zip.start_file(format!("{i:06}.npy"), options)?;
            std::io::Write::write_all(&mut zip, &crate::io::npy_f32_bytes(&[m.height, m.width], &m.data)?)
                .with_context(|| format!("cannot write {}", path.display()))?;
        }
        zip.finish().with_context(|| format!("cannot write {}", path.display()))?;
        Ok(())
    })
}
