//! KITTI ground truth as Monodepth2's `export_gt_depth.py` makes it: LiDAR depth for the Eigen
//! split (with the reference code's duplicate-pixel rule) or the improved ground truth of the
//! benchmark split, and the `.npz` files that hold it.

use std::path::Path;

use anyhow::{Context, Result, ensure};

use super::kitti::Protocol;
use crate::data::kitti::{CameraCalib, SplitLine, gt_depth_path, velodyne_path};
pub use crate::data::kitti::{lidar_depth_map, read_velodyne};
use crate::map::Map;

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
            crate::stop::check()?;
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
