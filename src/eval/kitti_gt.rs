//! KITTI ground truth as Monodepth2's `export_gt_depth.py` makes it: LiDAR depth for the Eigen
//! split (with the reference code's duplicate-pixel rule) or the improved ground truth of the
//! benchmark split, and the `.npz` files that hold it.

use std::collections::HashMap;
use std::path::Path;

use anyhow::{Context, Result, ensure};

use super::kitti::Protocol;
use crate::data::kitti::{CameraCalib, SplitLine, gt_depth_path, velodyne_path};
use crate::map::Map;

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
            crate::io::load_depth_png(&path)
        }
    }
}

/// The ground truths of `lines` (in parallel, in order); `progress` is called once per line.
pub fn ground_truths(
    root: &Path,
    lines: &[SplitLine],
    protocol: Protocol,
    progress: &(dyn Fn() + Sync),
) -> Result<Vec<Map>> {
    use rayon::prelude::*;
    lines
        .par_iter()
        .map(|l| {
            let m = ground_truth(root, l, protocol);
            progress();
            m.with_context(|| format!("'{l}'"))
        })
        .collect()
}

/// Ground truths from an npz: one `(H, W)` array per key in key order (numbers compared as
/// numbers: `arr_2` before `arr_10`), or a single `(N, H, W)` array under `data`.
pub fn read_gt_npz(path: &Path) -> Result<Vec<Map>> {
    let arrays = crate::io::read_npz_all(path)?;
    ensure!(!arrays.is_empty(), "{}: no arrays", path.display());
    if let [(name, a)] = arrays.as_slice()
        && name == "data"
        && a.shape.len() == 3
    {
        return Ok(Map::split_stack(&a.data, a.shape[0], a.shape[1], a.shape[2]));
    }
    arrays
        .into_iter()
        .map(|(n, a)| {
            ensure!(a.shape.len() == 2, "{}: array '{n}' has shape {:?}, expected (H, W)", path.display(), a.shape);
            Ok(Map::new(a.shape[0], a.shape[1], a.data))
        })
        .collect()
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
