//! Validation: the photometric loss (no augmentation, fixed noise) and, where the split has
//! ground truth, the median-scaled depth metrics; and the same metrics of a whole split beside
//! a constant depth (the demo's evaluation).

use std::sync::Arc;

use anyhow::Result;
use burn::tensor::{Device, Tensor};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::batch::{batch_loss, collate, scalar};
use super::options::TrainOptions;
use crate::data::dataset::Dataset;
use crate::data::loader::Loader;
use crate::eval::metrics::{DepthMetrics, evaluate_image, masked_pairs, valid_depth};
use crate::geometry::disp_to_depth;
use crate::loss::objective::ObjectiveOptions;
use crate::map::Map;
use crate::model::network::Networks;
use crate::ops::resize::resize;

/// A validation pass.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct ValResult {
    pub loss: f64,
    pub samples: usize,
    pub depth: Option<DepthMetrics>,
}

/// The photometric loss (no augmentation, fixed noise) and, where ground truth exists, the
/// median-scaled depth metrics on (up to `val_samples` of) a split.
pub fn validation_pass(
    nets: &Networks,
    data: &Arc<Dataset>,
    opts: &TrainOptions,
    device: &Device,
) -> Result<ValResult> {
    let n = opts.val_samples.map_or(data.len(), |m| m.min(data.len()));
    let bs = opts.batch_size.min(n).max(1);
    let batches: Vec<Vec<(usize, Option<u64>)>> =
        (0..n).collect::<Vec<_>>().chunks(bs).map(|c| c.iter().map(|&i| (i, None)).collect()).collect();
    let loader = Loader::spawn(data.clone(), batches, true, opts.num_workers, 2)?;
    let (h, w) = (opts.net.height, opts.net.width);
    let mut rng = ChaCha8Rng::seed_from_u64(opts.seed);
    let (mut loss_sum, mut count) = (0.0, 0);
    let mut metrics = Vec::new();
    for samples in loader {
        let samples = samples?;
        let batch = collate(&samples, h, w, device);
        let (loss, _, disps) = batch_loss(nets, &batch, &opts.frame_ids, &opts.objective, &mut rng);
        loss_sum += scalar(loss) * samples.len() as f64;
        count += samples.len();
        let disp0 = disps.into_iter().next().expect("scale 0");
        for (i, s) in samples.iter().enumerate() {
            let Some(gt) = &s.depth_gt else { continue };
            let d = disp0.clone().slice([i..i + 1, 0..1, 0..h, 0..w]);
            if let Some(m) = depth_metrics_for(d, gt, &opts.objective, opts.eval_max_depth) {
                metrics.push(m);
            }
        }
    }
    Ok(ValResult {
        loss: loss_sum / count.max(1) as f64,
        samples: count,
        depth: (!metrics.is_empty()).then(|| DepthMetrics::mean(&metrics)),
    })
}

/// Median-scaled metrics of one disparity `[1, 1, h, w]` against ground truth (valid where
/// `MIN_DEPTH < gt < max_depth`): the disparity is resized to the ground truth's size,
/// turned into depth with the training range, scaled and clamped.
pub fn depth_metrics_for(
    disp: Tensor<4>,
    gt: &Map,
    objective: &ObjectiveOptions,
    max_depth: f32,
) -> Option<DepthMetrics> {
    let disp = resize(disp, gt.height, gt.width);
    let (_, depth) = disp_to_depth(disp, objective.min_depth, objective.max_depth);
    let pred = depth.into_data().try_to_vec::<f32>().ok()?;
    let (g, p) = masked_pairs(&gt.data, &pred, |g| valid_depth(g, max_depth));
    evaluate_image(&g, &p, true, crate::eval::metrics::MIN_DEPTH, max_depth).map(|e| e.metrics)
}

/// Median-scaled metrics of the networks and of a constant depth (which median scaling turns
/// into the median depth) on a split with ground truth, on `device`.
pub fn evaluate_split(
    nets: &Networks,
    data: &Dataset,
    max_depth: f32,
    device: &Device,
) -> Result<(DepthMetrics, DepthMetrics)> {
    let opts = ObjectiveOptions::default();
    let (mut model, mut baseline) = (Vec::new(), Vec::new());
    for i in 0..data.len() {
        let s = data.load(i, None, true)?;
        let Some(gt) = &s.depth_gt else { continue };
        let disp = nets.depth.disparity(s.target_tensor(device));
        if let Some(m) = depth_metrics_for(disp, gt, &opts, max_depth) {
            model.push(m);
        }
        let g: Vec<f32> = gt.data.iter().copied().filter(|g| valid_depth(*g, max_depth)).collect();
        if let Some(e) = evaluate_image(&g, &vec![1.0; g.len()], true, crate::eval::metrics::MIN_DEPTH, max_depth) {
            baseline.push(e.metrics);
        }
    }
    anyhow::ensure!(!model.is_empty(), "{}: no ground-truth depth to evaluate against", data.split_file.display());
    Ok((DepthMetrics::mean(&model), DepthMetrics::mean(&baseline)))
}
