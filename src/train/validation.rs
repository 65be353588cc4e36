//! Validation: the photometric loss (no augmentation, fixed noise), where the split has
//! ground truth the median-scaled depth metrics, and diagnostics of where the predictions
//! sit (saturated disparities, the scale factor, the predicted motion against the true one);
//! and the metrics of a whole split beside a constant depth (the demo's evaluation).

use std::sync::Arc;

use anyhow::Result;
use burn::tensor::{Device, Tensor};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::batch::{BatchLoss, BatchTensors, batch_loss, collate, learned_frames, scalar};
use super::options::TrainOptions;
use crate::data::dataset::{Dataset, Sample};
use crate::data::loader::{GroundTruth, Loader};
use crate::eval::metrics::{DepthMetrics, evaluate_image, masked_pairs, median, median_ratio, valid_depth};
use crate::geometry::disp_to_depth;
use crate::loss::objective::ObjectiveOptions;
use crate::map::Map;
use crate::model::network::Networks;
use crate::ops::resize::resize;
use crate::tensorboard::Picture;

/// A validation pass.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct ValResult {
    pub loss: f64,
    pub samples: usize,
    pub depth: Option<DepthMetrics>,
    #[serde(default)]
    pub diagnostics: Diagnostics,
    /// The first sample's pictures for TensorBoard (target, disparity per scale, auto-mask); not part of the log.
    #[serde(skip)]
    pub pictures: Vec<Picture>,
}

/// Where a validation's predictions sit (what a failing self-supervision looks like).
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Diagnostics {
    /// Fraction of scale-0 pixels whose depth is within a factor [`SATURATION`] of the
    /// range's far end (the disparity floor) and of its near end (the ceiling). (A margin in
    /// depth, not in sigmoid units: with 0.1-100 m, sigmoid 0.01 is already 9 m.)
    pub disp_floor: f64,
    pub disp_ceiling: f64,
    /// The median over images of `median(gt) / median(pred)` (the median-scaling factor),
    /// where the split has ground truth.
    pub gt_over_pred: Option<f64>,
    /// Where the data set has poses: the mean cosine between the predicted and the true
    /// translation of every (target, source) pair, and the median of |t_pred| / |t_true|.
    pub translation_cos: Option<f64>,
    pub translation_ratio: Option<f64>,
}

/// A depth within this factor of the range's end counts as saturated.
pub const SATURATION: f32 = 1.25;

impl Diagnostics {
    /// The progress line's summary.
    pub fn summary(&self) -> String {
        let mut s = format!("disp floor {:.3} ceiling {:.3}", self.disp_floor, self.disp_ceiling);
        if let Some(r) = self.gt_over_pred {
            s.push_str(&format!(", gt/pred {r:.3}"));
        }
        if let (Some(c), Some(r)) = (self.translation_cos, self.translation_ratio) {
            s.push_str(&format!(", translation cos {c:.3} ratio {r:.4}"));
        }
        s
    }
}

/// Running sums of a validation pass.
#[derive(Default)]
struct Tally {
    loss: f64,
    samples: usize,
    metrics: Vec<DepthMetrics>,
    ratios: Vec<f32>,
    pixels: usize,
    floor: usize,
    ceiling: usize,
    cosines: Vec<f64>,
    magnitudes: Vec<f32>,
    pictures: Vec<Picture>,
}

impl Tally {
    /// Sigmoid disparities `disp` decoded with the depth range `(lo, hi)`.
    fn saturation(&mut self, disp: &[f32], (lo, hi): (f32, f32)) {
        let floor = crate::geometry::depth_to_disp(hi / SATURATION, lo, hi);
        let ceiling = crate::geometry::depth_to_disp(lo * SATURATION, lo, hi);
        self.pixels += disp.len();
        self.floor += disp.iter().filter(|&&d| d <= floor).count();
        self.ceiling += disp.iter().filter(|&&d| d >= ceiling).count();
    }

    /// One predicted transform against the true one (both target camera -> source camera).
    fn translation(&mut self, pred: [f64; 3], truth: [f64; 3]) {
        let norm = |v: [f64; 3]| v.iter().map(|x| x * x).sum::<f64>().sqrt();
        let (np, nt) = (norm(pred), norm(truth));
        if nt > 1e-6 && np > 0.0 {
            self.cosines.push((0..3).map(|k| pred[k] * truth[k]).sum::<f64>() / (np * nt));
            self.magnitudes.push((np / nt) as f32);
        }
    }

    fn result(self) -> ValResult {
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
        let diagnostics = Diagnostics {
            disp_floor: self.floor as f64 / self.pixels.max(1) as f64,
            disp_ceiling: self.ceiling as f64 / self.pixels.max(1) as f64,
            gt_over_pred: (!self.ratios.is_empty()).then(|| median(&self.ratios) as f64),
            translation_cos: (!self.cosines.is_empty()).then(|| mean(&self.cosines)),
            translation_ratio: (!self.magnitudes.is_empty()).then(|| median(&self.magnitudes) as f64),
        };
        ValResult {
            loss: self.loss / self.samples.max(1) as f64,
            samples: self.samples,
            depth: (!self.metrics.is_empty()).then(|| DepthMetrics::mean(&self.metrics)),
            diagnostics,
            pictures: self.pictures,
        }
    }
}

/// The photometric loss (no augmentation, fixed noise) and, where ground truth exists, the
/// median-scaled depth metrics on (up to `val_samples` of) a split, with [`Diagnostics`].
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
    let (h, w) = (opts.net.height, opts.net.width);
    let dev = device.clone();
    let collated = move |s: Vec<Sample>| {
        let b = collate(&s, h, w, &dev);
        (s, b)
    };
    let depth = if opts.objective.supervision.supervised() { GroundTruth::Required } else { GroundTruth::WherePresent };
    let loader = Loader::spawn(data.clone(), batches.clone(), depth, opts.num_workers, 2, collated)?;
    let mut rng = ChaCha8Rng::seed_from_u64(opts.seed);
    let mut tally = Tally::default();
    for (ids, samples) in batches.iter().zip(loader) {
        crate::stop::check()?;
        let (samples, batch) = samples?;
        let out = batch_loss(nets, &batch, &opts.frame_ids, &opts.objective, &mut rng);
        if tally.samples == 0 {
            tally.pictures = pictures(nets, &batch, &out, opts);
        }
        tally.loss += scalar(out.total) * samples.len() as f64;
        tally.samples += samples.len();
        let disp0 = out.disps.into_iter().next().expect("scale 0");
        let range = (opts.objective.min_depth, opts.objective.max_depth);
        tally.saturation(&disp0.clone().into_data().try_to_vec::<f32>().expect("float32 disparity"), range);
        for (i, s) in samples.iter().enumerate() {
            let Some(gt) = &s.depth_gt else { continue };
            let d = disp0.clone().slice([i..i + 1, 0..1, 0..h, 0..w]);
            if let Some((m, ratio)) = depth_metrics_for(d, gt, &opts.objective, opts.eval_max_depth) {
                tally.metrics.push(m);
                tally.ratios.push(ratio);
            }
        }
        for (pose, &id) in out.poses.into_iter().zip(&opts.frame_ids[1..]) {
            let m = pose.into_data().try_to_vec::<f32>().expect("float32 pose");
            for (i, &(index, _)) in ids.iter().enumerate() {
                if let Some(truth) = data.relative_motion(index, id)? {
                    let t = |r: usize| m[i * 16 + r * 4 + 3] as f64;
                    tally.translation([t(0), t(1), t(2)], [truth[0][3], truth[1][3], truth[2][3]]);
                }
            }
        }
    }
    Ok(tally.result())
}

/// The metrics of one disparity `[1, 1, h, w]` against ground truth (valid where
/// `MIN_DEPTH < gt < max_depth`): the disparity is resized to the ground truth's size, turned
/// into depth with the training range, median-scaled unless the run knows its motion (then
/// the depth is metric), and clamped. With the metrics, `median(gt) / median(pred)`.
pub fn depth_metrics_for(
    disp: Tensor<4>,
    gt: &Map,
    objective: &ObjectiveOptions,
    max_depth: f32,
) -> Option<(DepthMetrics, f32)> {
    let scaling = !objective.is_metric();
    metrics_with(disp, gt, objective, max_depth)(scaling)
}

/// [`depth_metrics_for`] with the choice of median scaling left open: the depth is decoded
/// once, and each call of the returned closure scores it one way.
fn metrics_with(
    disp: Tensor<4>,
    gt: &Map,
    objective: &ObjectiveOptions,
    max_depth: f32,
) -> impl Fn(bool) -> Option<(DepthMetrics, f32)> {
    let disp = resize(disp, gt.height, gt.width);
    let (_, depth) = disp_to_depth(disp, objective.min_depth, objective.max_depth);
    let pred = depth.into_data().try_to_vec::<f32>().unwrap_or_default();
    let (g, p) = masked_pairs(&gt.data, &pred, |g| valid_depth(g, max_depth));
    move |scaling| {
        let e = evaluate_image(&g, &p, scaling, crate::eval::metrics::MIN_DEPTH, max_depth)?;
        Some((e.metrics, median_ratio(&g, &p)))
    }
}

/// The demo's evaluation of a split with ground truth.
#[derive(Clone, Debug, serde::Serialize)]
pub struct SplitMetrics {
    /// The networks' depth, median-scaled unless the objective knows the motion (metric).
    pub model: DepthMetrics,
    /// The networks' depth median-scaled in any case (with known motion: how good its shape
    /// is, whatever its scale).
    pub model_median_scaled: DepthMetrics,
    /// A constant depth, median-scaled (which turns it into the median depth).
    pub baseline: DepthMetrics,
}

/// The [`SplitMetrics`] of the networks on a split with ground truth, on `device`.
pub fn evaluate_split(
    nets: &Networks,
    data: &Dataset,
    objective: &ObjectiveOptions,
    max_depth: f32,
    device: &Device,
) -> Result<SplitMetrics> {
    let scaling = !objective.is_metric();
    let (mut model, mut scaled, mut baseline) = (Vec::new(), Vec::new(), Vec::new());
    for i in 0..data.len() {
        let s = data.load(i, None, true)?;
        let Some(gt) = &s.depth_gt else { continue };
        let disp = nets.depth.disparity(s.target_tensor(device));
        let score = metrics_with(disp, gt, objective, max_depth);
        if let (Some((m, _)), Some((ms, _))) = (score(scaling), score(true)) {
            model.push(m);
            scaled.push(ms);
        }
        let g: Vec<f32> = gt.data.iter().copied().filter(|g| valid_depth(*g, max_depth)).collect();
        if let Some(e) = evaluate_image(&g, &vec![1.0; g.len()], true, crate::eval::metrics::MIN_DEPTH, max_depth) {
            baseline.push(e.metrics);
        }
    }
    anyhow::ensure!(!model.is_empty(), "{}: no ground-truth depth to evaluate against", data.split_file.display());
    Ok(SplitMetrics {
        model: DepthMetrics::mean(&model),
        model_median_scaled: DepthMetrics::mean(&scaled),
        baseline: DepthMetrics::mean(&baseline),
    })
}

/// The pictures of a validation for TensorBoard, of the split's first sample as Monodepth2's
/// trainer logs a batch's: the target frame (`val/target`), the sigmoid disparity of each
/// scale in magma (`val/disp_S`, at the scale's size) and the auto-mask at full size
/// (`val/automask`, white where a warped source beats every un-warped one), from the first
/// batch's outputs `out`.
fn pictures(nets: &Networks, batch: &BatchTensors, out: &BatchLoss, opts: &TrainOptions) -> Vec<Picture> {
    let first = |t: &Tensor<4>| {
        let [_, c, h, w] = t.dims();
        (t.clone().slice([0..1, 0..c, 0..h, 0..w]).into_data().try_to_vec::<f32>().expect("float32 map"), h, w)
    };
    let (target, h, w) = first(&batch.frames.target);
    let picture = |tag: String, width, height, rgb| Picture { tag, width, height, rgb };
    let mut images = vec![picture("val/target".into(), w, h, crate::viz::planar_to_rgb8(&target, h * w))];
    for (s, disp) in out.disps.iter().enumerate() {
        let (values, hs, ws) = first(disp);
        images.push(picture(format!("val/disp_{s}"), ws, hs, crate::viz::colorize(&Map::new(hs, ws, values))));
    }
    if !opts.objective.reprojection.disable_automasking && !out.poses.is_empty() {
        let learned = learned_frames(nets, batch);
        let frames = learned.as_ref().unwrap_or(&batch.frames);
        let (_, depth) = disp_to_depth(out.disps[0].clone(), opts.objective.min_depth, opts.objective.max_depth);
        let (mask, _, _) = first(&crate::loss::objective::automask(&depth, &out.poses, frames));
        images.push(picture("val/automask".into(), w, h, mask.iter().flat_map(|&m| [(m * 255.0) as u8; 3]).collect()));
    }
    images
}
