//! Depth metrics as Monodepth2's `evaluate_depth.py` computes them: per image, over the
//! masked pixels, optional median scaling (`median(gt) / median(pred)`, the median of an even
//! count being the mean of the two middle values), the prediction clamped to
//! `[min_depth, max_depth]`, then abs_rel, sq_rel, rmse, rmse_log (natural log) and the
//! threshold accuracies a1..a3 (`max(gt/pred, pred/gt) < 1.25^k`); the table is the mean
//! over images. Every evaluation (KITTI, Make3D, training validation, the demo) takes its
//! depth mask, median scaling and mean/std from here.

/// `evaluate_depth.py`'s depth range: ground truth counts where `MIN_DEPTH < gt < MAX_DEPTH`,
/// predictions are clamped to it.
pub const MIN_DEPTH: f32 = 1e-3;
/// The depth cap in metres (Monodepth2's `MAX_DEPTH`).
pub const MAX_DEPTH: f32 = 80.0;

/// Whether a ground-truth depth counts under a cap of `max_depth` (`MIN_DEPTH < gt < max`).
pub fn valid_depth(gt: f32, max_depth: f32) -> bool {
    gt > MIN_DEPTH && gt < max_depth
}

/// The matched (ground truth, prediction) pairs where `keep(gt)` holds.
pub fn masked_pairs(gt: &[f32], pred: &[f32], keep: impl Fn(f32) -> bool) -> (Vec<f32>, Vec<f32>) {
    gt.iter().zip(pred).filter(|(g, _)| keep(**g)).map(|(g, p)| (*g, *p)).unzip()
}

/// Monodepth2's per-image median scaling factor `median(gt) / median(pred)`.
pub fn median_ratio(gt: &[f32], pred: &[f32]) -> f32 {
    median(gt) / median(pred)
}

/// The mean and the population standard deviation (NumPy's `std`) of `values`.
pub fn mean_std(values: &[f64]) -> (f64, f64) {
    let n = values.len().max(1) as f64;
    let mean = values.iter().sum::<f64>() / n;
    let std = (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n).sqrt();
    (mean, std)
}

/// The seven standard metrics (JSON keys as the field writes them).
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DepthMetrics {
    /// Mean of `|gt - pred| / gt`.
    pub abs_rel: f64,
    /// Mean of `(gt - pred)^2 / gt`.
    pub sq_rel: f64,
    /// Root mean square error, metres.
    pub rmse: f64,
    /// Root mean square of `ln gt - ln pred`.
    pub rmse_log: f64,
    /// Share of pixels with `max(gt / pred, pred / gt) < 1.25`.
    pub a1: f64,
    /// The same below `1.25^2`.
    pub a2: f64,
    /// The same below `1.25^3`.
    pub a3: f64,
}

impl DepthMetrics {
    /// The metrics' names in Monodepth2's table order.
    pub const NAMES: [&'static str; 7] = ["abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3"];

    /// The values in [`Self::NAMES`]' order.
    pub fn values(&self) -> [f64; 7] {
        [self.abs_rel, self.sq_rel, self.rmse, self.rmse_log, self.a1, self.a2, self.a3]
    }

    /// The metrics of matched `gt` and `pred` depths (all positive).
    pub fn compute(gt: &[f32], pred: &[f32]) -> Self {
        assert_eq!(gt.len(), pred.len(), "metrics: gt and pred differ in length");
        let n = gt.len() as f64;
        let mut m = DepthMetrics::default();
        let (mut se, mut sle) = (0.0, 0.0);
        for (&g, &p) in gt.iter().zip(pred) {
            let (g, p) = (g as f64, p as f64);
            let thresh = (g / p).max(p / g);
            m.a1 += (thresh < 1.25) as u8 as f64;
            m.a2 += (thresh < 1.25f64.powi(2)) as u8 as f64;
            m.a3 += (thresh < 1.25f64.powi(3)) as u8 as f64;
            let d = g - p;
            se += d * d;
            sle += (g.ln() - p.ln()).powi(2);
            m.abs_rel += d.abs() / g;
            m.sq_rel += d * d / g;
        }
        m.rmse = (se / n).sqrt();
        m.rmse_log = (sle / n).sqrt();
        for v in [&mut m.a1, &mut m.a2, &mut m.a3, &mut m.abs_rel, &mut m.sq_rel] {
            *v /= n;
        }
        m
    }

    /// The mean of per-image metrics.
    pub fn mean(all: &[DepthMetrics]) -> Self {
        let n = all.len().max(1) as f64;
        let mut out = [0.0; 7];
        for m in all {
            for (o, v) in out.iter_mut().zip(m.values()) {
                *o += v / n;
            }
        }
        DepthMetrics {
            abs_rel: out[0],
            sq_rel: out[1],
            rmse: out[2],
            rmse_log: out[3],
            a1: out[4],
            a2: out[5],
            a3: out[6],
        }
    }

    /// The metric names and values as fixed-width columns (`%8s`, `%8.3f`).
    fn columns(&self) -> (Vec<String>, Vec<String>) {
        let head = Self::NAMES.iter().map(|n| format!("{n:>8}")).collect();
        (head, self.values().iter().map(|v| format!("{v:8.3}")).collect())
    }

    /// Monodepth2's table row: `abs_rel | sq_rel | rmse | rmse_log | a1 | a2 | a3`.
    pub fn table(&self) -> String {
        let (head, vals) = self.columns();
        format!("  {}\n& {}  \\\\", head.join(" | "), vals.join(" & "))
    }

    /// A header line and one labelled row per entry (the demo's comparison table).
    pub fn labelled_table(rows: &[(&str, &DepthMetrics)]) -> String {
        let mut out = format!("{:<16}{}", "", DepthMetrics::default().columns().0.join(" "));
        for (name, m) in rows {
            out.push_str(&format!("\n{name:<16}{}", m.columns().1.join(" ")));
        }
        out
    }
}

/// NumPy's median (mean of the two middle values for an even count).
pub fn median(values: &[f32]) -> f32 {
    assert!(!values.is_empty(), "median of nothing");
    let mut v = values.to_vec();
    let n = v.len();
    let (_, &mut hi, _) = v.select_nth_unstable_by(n / 2, f32::total_cmp);
    if n % 2 == 1 {
        hi
    } else {
        let lo = v[..n / 2].iter().copied().fold(f32::NEG_INFINITY, f32::max);
        ((lo as f64 + hi as f64) / 2.0) as f32
    }
}

/// Evaluation of one image: masked ground truth and prediction (depth), median scaling, clamp.
pub struct ImageEval {
    /// This image's metrics.
    pub metrics: DepthMetrics,
    /// The median-scaling ratio used (1 without scaling).
    pub ratio: f32,
}

/// Median-scales (when asked) and clamps `pred` to `[min_depth, max_depth]`, then computes the
/// metrics against `gt` (both already masked). `None` when no pixel is valid.
pub fn evaluate_image(
    gt: &[f32],
    pred: &[f32],
    median_scaling: bool,
    min_depth: f32,
    max_depth: f32,
) -> Option<ImageEval> {
    if gt.is_empty() {
        return None;
    }
    let ratio = if median_scaling { median_ratio(gt, pred) } else { 1.0 };
    let pred: Vec<f32> = pred.iter().map(|&p| (p * ratio).clamp(min_depth, max_depth)).collect();
    Some(ImageEval { metrics: DepthMetrics::compute(gt, &pred), ratio })
}
