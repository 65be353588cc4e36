//! Odometry evaluation as Monodepth2's `evaluate_pose.py`: the pose network on frames
//! (i, i+1) of a KITTI odometry sequence, the absolute trajectory error over 5-frame
//! snippets (first frame aligned, least-squares scale), mean and std.

use std::path::Path;

use anyhow::{Context, Result, ensure};

use super::metrics::mean_std;
use crate::geometry::{Mat4, mat4_identity, mat4_mul, mat4_rigid_inverse};
use crate::predict::Predictor;

/// Camera positions along a chain of relative transforms (Monodepth2's `dump_xyz`): starting
/// at the origin, `cam_to_world = cam_to_world · T` for each `T`.
pub fn dump_xyz(transforms: &[Mat4]) -> Vec<[f64; 3]> {
    let mut m = mat4_identity();
    let mut out = vec![[0.0; 3]];
    for t in transforms {
        m = mat4_mul(&m, t);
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

/// Frames per snippet of the ATE (Monodepth2's `evaluate_pose.py`: `track_length = 5`).
pub const SNIPPET: usize = 5;

/// ATE over 5-frame snippets as `evaluate_pose.py`: `pred[i]` is the predicted transform
/// from frame i+1 to frame i (the pose network on frames (i, i+1)); ground-truth local poses
/// are `inv(inv(G[i-1]) G[i])`; snippets `i..i+4` (shorter at the end). Returns (mean, std).
pub fn snippet_ate(gt_global: &[Mat4], pred: &[Mat4]) -> (f64, f64) {
    let gt_local: Vec<_> = (1..gt_global.len())
        .map(|i| mat4_rigid_inverse(&mat4_mul(&mat4_rigid_inverse(&gt_global[i - 1]), &gt_global[i])))
        .collect();
    let track = SNIPPET;
    let ates: Vec<f64> = (0..gt_global.len().saturating_sub(1))
        .map(|i| {
            let p = &pred[i.min(pred.len())..(i + track - 1).min(pred.len())];
            let g = &gt_local[i.min(gt_local.len())..(i + track - 1).min(gt_local.len())];
            compute_ate(&dump_xyz(g), &dump_xyz(p))
        })
        .collect();
    mean_std(&ates)
}

/// The result of an odometry evaluation.
#[derive(Clone, Debug, serde::Serialize)]
pub struct PoseReport {
    /// Mean absolute trajectory error, metres (Monodepth2's `evaluate_pose.py`).
    pub ate_mean: f64,
    /// Its standard deviation.
    pub ate_std: f64,
    /// Frames of the sequence (ground-truth poses).
    pub frames: usize,
    /// The predicted transform of each consecutive frame pair (Monodepth2's `poses.npy`).
    #[serde(skip)]
    pub poses: Vec<crate::geometry::Mat4>,
}

/// Evaluates the pose network of `predictor` on sequence `sequence` of a KITTI odometry
/// folder (`sequences/NN/image_2/%06d.EXT`, `poses/NN.txt`); `progress(pairs)` is called
/// once per frame pair with the number of pairs.
pub fn evaluate_odometry(
    predictor: &Predictor,
    root: &Path,
    sequence: u32,
    ext: &str,
    progress: &dyn Fn(usize),
) -> Result<PoseReport> {
    let seq = root.join("sequences").join(format!("{sequence:02}"));
    let gt_path = root.join("poses").join(format!("{sequence:02}.txt"));
    let gt = crate::data::kitti::read_poses(&gt_path)?;
    ensure!(
        gt.len() >= SNIPPET,
        "{}: {} poses, too few for one {SNIPPET}-frame snippet (the ATE is computed over snippets of {SNIPPET})",
        gt_path.display(),
        gt.len()
    );
    let frame = |i: usize| seq.join("image_2").join(format!("{i:06}.{ext}"));
    // Every frame is there before the network runs on the first pair.
    if let Some(i) = (0..gt.len()).find(|&i| !frame(i).is_file()) {
        anyhow::bail!(
            "{}: missing: {} has {} poses, so the sequence needs frames 0 to {}",
            frame(i).display(),
            gt_path.display(),
            gt.len(),
            gt.len() - 1
        );
    }
    let mut pred = Vec::with_capacity(gt.len() - 1);
    let mut prev = crate::io::open_rgb8(&frame(0)).with_context(|| format!("sequence {sequence:02}"))?;
    for i in 1..gt.len() {
        crate::stop::check()?;
        let next = crate::io::open_rgb8(&frame(i))?;
        pred.push(predictor.relative_pose(prev, next.clone())?);
        prev = next;
        progress(gt.len() - 1);
    }
    let (ate_mean, ate_std) = snippet_ate(&gt, &pred);
    ensure!(
        ate_mean.is_finite() && ate_std.is_finite(),
        "sequence {sequence:02}: the trajectory error is not finite (the pose network gave non-finite poses)"
    );
    Ok(PoseReport { ate_mean, ate_std, frames: gt.len(), poses: pred })
}
