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

/// Bilinear resize with half-pixel centres (OpenCV `INTER_LINEAR`, PyTorch
/// `align_corners=False`), as [`crate::ops::resize::forward`].
pub fn resize_bilinear(src: &Map, height: usize, width: usize) -> Map {
    if (src.height, src.width) == (height, width) {
        return src.clone();
    }
    let data = crate::ops::resize::forward(&src.data, 1, src.height, src.width, height, width);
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
    let mut npz = npyz::npz::NpzArchive::new(std::io::BufReader::new(file))
        .with_context(|| format!("{}: not an npz archive", path.display()))?;
    let mut names: Vec<String> = npz.array_names().map(String::from).collect();
    names.sort();
    ensure!(!names.is_empty(), "{}: no arrays", path.display());
    let mut arrays = Vec::with_capacity(names.len());
    for n in &names {
        let arr = npz
            .by_name(n)
            .with_context(|| format!("{}: cannot read '{n}'", path.display()))?
            .with_context(|| format!("{}: no array '{n}'", path.display()))?;
        let shape: Vec<usize> = arr.shape().iter().map(|&d| d as usize).collect();
        let data: Vec<f32> = arr.into_vec().with_context(|| format!("{}: '{n}' is not float32", path.display()))?;
        arrays.push(crate::io::NpyArray { shape, data });
    }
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

/// Make3D's metrics (Monodepth2's Make3D evaluation): abs_rel, sq_rel, rmse and the rmse of
/// log10 depths.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Make3dMetrics {
    pub abs_rel: f64,
    pub sq_rel: f64,
    pub rmse: f64,
    pub rmse_log10: f64,
}

/// Make3D's depth cap.
pub const MAKE3D_MAX_DEPTH: f32 = 70.0;

/// `depth = Position3DGrid[:, :, 3]` of a Make3D laser file (55x305x4, stored column-major)
/// as a row-major 55x305 map.
pub fn read_make3d_depth(path: &Path) -> Result<Map> {
    let file = std::fs::File::open(path).with_context(|| format!("cannot open {}", path.display()))?;
    let mat = matfile::MatFile::parse(std::io::BufReader::new(file))
        .map_err(|e| anyhow::anyhow!("{}: not a readable MATLAB v5 file: {e}", path.display()))?;
    let a = mat.find_by_name("Position3DGrid").with_context(|| format!("{}: no Position3DGrid", path.display()))?;
    let size = a.size().clone();
    ensure!(
        size.len() == 3 && size[2] >= 4,
        "{}: Position3DGrid has size {size:?}, expected (H, W, 4)",
        path.display()
    );
    let (h, w) = (size[0], size[1]);
    let values: Vec<f64> = match a.data() {
        matfile::NumericData::Double { real, .. } => real.clone(),
        matfile::NumericData::Single { real, .. } => real.iter().map(|&v| v as f64).collect(),
        _ => bail!("{}: Position3DGrid is not floating point", path.display()),
    };
    ensure!(values.len() == size.iter().product::<usize>(), "{}: Position3DGrid data is truncated", path.display());
    // Column-major: element (i, j, k) at i + j*h + k*h*w.
    let data = (0..h * w).map(|p| values[(p / w) + (p % w) * h + 3 * h * w] as f32).collect();
    Ok(Map { height: h, width: w, data })
}

/// OpenCV's `INTER_NEAREST`: source index `floor(dst * in / out)`.
pub fn resize_nearest(src: &Map, height: usize, width: usize) -> Map {
    let (sy, sx) = (src.height as f64 / height as f64, src.width as f64 / width as f64);
    let data = (0..height * width)
        .map(|p| {
            let (y, x) = (p / width, p % width);
            let (iy, ix) =
                (((y as f64 * sy) as usize).min(src.height - 1), ((x as f64 * sx) as usize).min(src.width - 1));
            src.data[iy * src.width + ix]
        })
        .collect();
    Map { height, width, data }
}

/// One Make3D image: the ground truth's rows 17..38 (21x305), the predicted depth resized to
/// that nearest, `0 < gt < 70`, median scaling, the prediction capped at 70.
pub fn make3d_image(gt: &Map, pred_depth: &Map) -> Option<Make3dMetrics> {
    if gt.height < 38 {
        return None;
    }
    let crop = Map { height: 21, width: gt.width, data: gt.data[17 * gt.width..38 * gt.width].to_vec() };
    let pred = resize_nearest(pred_depth, crop.height, crop.width);
    let (g, p): (Vec<f32>, Vec<f32>) = crop
        .data
        .iter()
        .zip(&pred.data)
        .filter(|(g, _)| **g > 0.0 && **g < MAKE3D_MAX_DEPTH)
        .map(|(g, p)| (*g, *p))
        .unzip();
    if g.is_empty() {
        return None;
    }
    let ratio = median(&g) / median(&p);
    let n = g.len() as f64;
    let mut m = Make3dMetrics::default();
    let (mut se, mut sle) = (0.0, 0.0);
    for (&g, &p) in g.iter().zip(&p) {
        let (g, p) = (g as f64, (p * ratio).min(MAKE3D_MAX_DEPTH) as f64);
        m.abs_rel += (g - p).abs() / g / n;
        m.sq_rel += (g - p).powi(2) / g / n;
        se += (g - p).powi(2) / n;
        sle += (g.log10() - p.log10()).powi(2) / n;
    }
    m.rmse = se.sqrt();
    m.rmse_log10 = sle.sqrt();
    Some(m)
}

/// The 2:1 crop of a Make3D image (rows 710..1562 of the 2272-row originals).
pub fn make3d_crop(img: image::RgbImage) -> Result<image::RgbImage> {
    ensure!(img.height() >= 1562, "a Make3D image has 2272 rows; this one has {}", img.height());
    Ok(image::imageops::crop_imm(&img, 0, 710, img.width(), 852).to_image())
}

/// The mean of per-image Make3D metrics.
pub fn make3d_mean(all: &[Make3dMetrics]) -> Make3dMetrics {
    let n = all.len().max(1) as f64;
    all.iter().fold(Make3dMetrics::default(), |a, m| Make3dMetrics {
        abs_rel: a.abs_rel + m.abs_rel / n,
        sq_rel: a.sq_rel + m.sq_rel / n,
        rmse: a.rmse + m.rmse / n,
        rmse_log10: a.rmse_log10 + m.rmse_log10 / n,
    })
}

/// Camera positions along a chain of relative transforms (Monodepth2's `dump_xyz`): starting
/// at the origin, `cam_to_world = cam_to_world · T` for each `T`.
pub fn dump_xyz(transforms: &[crate::geometry::Mat4]) -> Vec<[f64; 3]> {
    let mut m = crate::geometry::mat4_identity();
    let mut out = vec![[0.0; 3]];
    for t in transforms {
        m = crate::geometry::mat4_mul(&m, t);
        out.push([m[0][3], m[1][3], m[2][3]]);
    }
    out
}

/// Monodepth2's `compute_ate`: align the first positions, least-squares scale, then
/// `sqrt(sum |err|^2) / N`.
pub fn compute_ate(gt: &[[f64; 3]], pred: &[[f64; 3]]) -> f64 {
    let n = gt.len().min(pred.len());
    let offset: [f64; 3] = std::array::from_fn(|k| gt[0][k] - pred[0][k]);
    let pred: Vec<[f64; 3]> = pred[..n].iter().map(|p| std::array::from_fn(|k| p[k] + offset[k])).collect();
    let dot: f64 = (0..n).map(|i| (0..3).map(|k| gt[i][k] * pred[i][k]).sum::<f64>()).sum();
    let norm: f64 = pred.iter().map(|p| p.iter().map(|v| v * v).sum::<f64>()).sum();
    let scale = if norm > 0.0 { dot / norm } else { 0.0 };
    let err: f64 = (0..n).map(|i| (0..3).map(|k| (pred[i][k] * scale - gt[i][k]).powi(2)).sum::<f64>()).sum();
    err.sqrt() / n as f64
}

/// ATE over 5-frame snippets as `evaluate_pose.py`: `pred[i]` is the predicted transform
/// from frame i+1 to frame i (the pose network on frames (i, i+1)); ground-truth local poses
/// are `inv(inv(G[i-1]) G[i])`; snippets `i..i+4` (shorter at the end). Returns (mean, std).
pub fn snippet_ate(gt_global: &[crate::geometry::Mat4], pred: &[crate::geometry::Mat4]) -> (f64, f64) {
    use crate::geometry::{mat4_mul, mat4_rigid_inverse};
    let gt_local: Vec<_> = (1..gt_global.len())
        .map(|i| mat4_rigid_inverse(&mat4_mul(&mat4_rigid_inverse(&gt_global[i - 1]), &gt_global[i])))
        .collect();
    let track = 5;
    let ates: Vec<f64> = (0..gt_global.len().saturating_sub(1))
        .map(|i| {
            let p = &pred[i.min(pred.len())..(i + track - 1).min(pred.len())];
            let g = &gt_local[i.min(gt_local.len())..(i + track - 1).min(gt_local.len())];
            compute_ate(&dump_xyz(g), &dump_xyz(p))
        })
        .collect();
    let n = ates.len().max(1) as f64;
    let mean = ates.iter().sum::<f64>() / n;
    let std = (ates.iter().map(|a| (a - mean).powi(2)).sum::<f64>() / n).sqrt();
    (mean, std)
}
