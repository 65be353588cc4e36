//! Make3D (Test134) evaluation as Monodepth2's: image rows 710..1562 (2:1) resized to the
//! network, depth = `Position3DGrid[:, :, 3]` of the laser `.mat`, ground-truth rows 17..38,
//! the prediction resized to them nearest, `0 < gt < 70`, median scaling, cap 70; abs_rel,
//! sq_rel, rmse and the rmse of log10 depths.

use std::path::Path;

use anyhow::{Context, Result, bail, ensure};

use super::metrics::{DepthMetrics, masked_pairs, median_ratio};
use crate::map::Map;
use crate::predict::Predictor;

/// Make3D's metrics: abs_rel, sq_rel, rmse and the rmse of log10 depths.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Make3dMetrics {
    /// Mean of `|gt - pred| / gt`.
    pub abs_rel: f64,
    /// Mean of `(gt - pred)^2 / gt`.
    pub sq_rel: f64,
    /// Root mean square error, metres.
    pub rmse: f64,
    /// Root mean square of `log10 gt - log10 pred`.
    pub rmse_log10: f64,
}

impl From<DepthMetrics> for Make3dMetrics {
    /// The Make3D subset of the standard metrics (`rmse_log10 = rmse_log / ln 10`).
    fn from(m: DepthMetrics) -> Self {
        Self { abs_rel: m.abs_rel, sq_rel: m.sq_rel, rmse: m.rmse, rmse_log10: m.rmse_log / std::f64::consts::LN_10 }
    }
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
    Ok(Map::new(h, w, data))
}

/// The metrics of one Make3D image (see the module documentation); `None` when the ground
/// truth is too small or has no valid pixel.
pub fn make3d_image(gt: &Map, pred_depth: &Map) -> Option<Make3dMetrics> {
    image_metrics(gt, pred_depth).map(Make3dMetrics::from)
}

/// [`make3d_image`] as the standard metrics (averaged over images before the conversion).
fn image_metrics(gt: &Map, pred_depth: &Map) -> Option<DepthMetrics> {
    if gt.height < 38 {
        return None;
    }
    let crop = gt.rows(17..38);
    let pred = pred_depth.resize_nearest(crop.height, crop.width);
    let (g, p) = masked_pairs(&crop.data, &pred.data, |g| g > 0.0 && g < MAKE3D_MAX_DEPTH);
    if g.is_empty() {
        return None;
    }
    let ratio = median_ratio(&g, &p);
    let p: Vec<f32> = p.iter().map(|&p| (p * ratio).min(MAKE3D_MAX_DEPTH)).collect();
    Some(DepthMetrics::compute(&g, &p))
}

/// The 2:1 crop of a Make3D image (rows 710..1562 of the 2272-row originals).
pub fn make3d_crop(img: image::RgbImage) -> Result<image::RgbImage> {
    ensure!(img.height() >= 1562, "a Make3D image has 2272 rows; this one has {}", img.height());
    Ok(image::imageops::crop_imm(&img, 0, 710, img.width(), 852).to_image())
}

/// The result of a Make3D evaluation.
#[derive(Clone, Debug, serde::Serialize)]
pub struct Make3dReport {
    #[serde(flatten)]
    /// The four metrics, averaged over the images.
    pub metrics: Make3dMetrics,
    /// Images evaluated.
    pub images: usize,
    /// Images whose ground truth could not be read, left out (`skip_bad`).
    pub skipped: usize,
}

/// The Test134 names of a list file (one per line).
pub fn read_names(list: &Path) -> Result<Vec<String>> {
    let text = std::fs::read_to_string(list).with_context(|| format!("cannot read {}", list.display()))?;
    Ok(text.lines().map(str::trim).filter(|l| !l.is_empty()).map(String::from).collect())
}

/// Evaluates `predictor` on the Make3D images `names` under `root` (`Test134/img-NAME.jpg`,
/// `Gridlaserdata/depth_sph_corr-NAME.mat`). An unreadable `.mat` stops the run, or with
/// `skip_bad` is passed to `on_skip` and counted; `progress` is called once per name.
pub fn evaluate_make3d(
    predictor: &Predictor,
    root: &Path,
    names: &[String],
    skip_bad: bool,
    on_skip: &dyn Fn(&anyhow::Error),
    progress: &dyn Fn(),
) -> Result<Make3dReport> {
    let (mut all, mut skipped) = (Vec::new(), 0);
    for name in names {
        crate::stop::check()?;
        progress();
        let mat = root.join("Gridlaserdata").join(format!("depth_sph_corr-{name}.mat"));
        let gt = match read_make3d_depth(&mat) {
            Ok(g) => g,
            Err(e) if skip_bad => {
                on_skip(&e);
                skipped += 1;
                continue;
            }
            Err(e) => return Err(e.context("use --skip-bad to skip unreadable files")),
        };
        let img_path = root.join("Test134").join(format!("img-{name}.jpg"));
        let img = make3d_crop(crate::io::open_rgb8(&img_path)?).with_context(|| img_path.display().to_string())?;
        let depth = predictor.scaled_disparity(img).map_values(|d| 1.0 / d);
        if let Some(m) = image_metrics(&gt, &depth) {
            all.push(m);
        }
    }
    ensure!(!all.is_empty(), "no Make3D image could be evaluated");
    Ok(Make3dReport { metrics: DepthMetrics::mean(&all).into(), images: all.len(), skipped })
}
