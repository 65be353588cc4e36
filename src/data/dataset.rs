//! Monodepth2's `KITTIRAWDataset` for monocular training: split lines `folder frame side`,
//! frames `frame + id` for each of `frame_ids` from `image_0{2,3}/data/`, resized to the
//! training size (Lanczos, PIL's filter), the target also at 1/2 .. 1/8 for smoothness, and
//! normalised intrinsics from the calibration files (or Monodepth2's KITTI default) scaled to
//! the training size. Training samples are augmented as the official code does: horizontal
//! flip with p = 0.5 and, with p = 0.5, one colour jitter (brightness, contrast, saturation in
//! 0.8–1.2, hue ± 0.1, in a random order) applied identically to every frame; the networks see
//! the jittered frames, the loss the plain ones. The synthetic world is in the same layout.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail, ensure};
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use super::kitti::{CameraCalib, Side, SplitLine, gt_depth_path, image_path};

/// Monodepth2's normalised KITTI intrinsics (fx/W, fy/H, cx/W, cy/H).
pub const KITTI_DEFAULT_K: [f64; 4] = [0.58, 1.92, 0.5, 0.5];

/// How a dataset is read.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct DatasetOptions {
    pub root: PathBuf,
    /// Training size.
    pub height: usize,
    pub width: usize,
    /// Frame offsets, the target (0) first: Monodepth2's `[0, -1, 1]` (`[0]` to read targets only).
    pub frame_ids: Vec<i32>,
    /// Image extension: `jpg` (Monodepth2's default) or `png`.
    pub ext: String,
    /// Number of decoder scales (targets at 1/2^s for s < scales).
    pub scales: usize,
    /// Use [`KITTI_DEFAULT_K`] instead of the calibration files.
    pub kitti_default_k: bool,
}

/// One loaded sample (planar `[3, H, W]` images in [0, 1]).
pub struct Sample {
    /// Frames in `frame_ids` order, not jittered (the loss's images).
    pub color: Vec<Vec<f32>>,
    /// The same frames as the networks see them (jittered when augmenting).
    pub color_aug: Vec<Vec<f32>>,
    /// The target at scales 1.. (`[3, H/2^s, W/2^s]`); scale 0 is `color[0]`.
    pub target_scaled: Vec<Vec<f32>>,
    /// Intrinsics at the training size, row-major 4x4.
    pub k: [f32; 16],
    /// Ground-truth depth in metres at its own size `(h, w, values)` (0 = none), when asked
    /// for and present; flipped with the sample.
    pub depth_gt: Option<(usize, usize, Vec<f32>)>,
}

/// A split file read against a data folder.
pub struct Dataset {
    pub opts: DatasetOptions,
    pub split_file: PathBuf,
    pub lines: Vec<SplitLine>,
    /// Normalised intrinsics per (date folder, camera).
    k_norm: HashMap<(String, u8), [f64; 4]>,
}

impl Dataset {
    /// Reads `split_file`; a malformed line is an error naming the file and line number.
    pub fn open(opts: DatasetOptions, split_file: &Path) -> Result<Self> {
        ensure!(opts.frame_ids.first() == Some(&0), "frame ids {:?} must start with 0 (the target)", opts.frame_ids);
        ensure!(
            opts.height.is_multiple_of(1 << (opts.scales - 1)) && opts.width.is_multiple_of(1 << (opts.scales - 1)),
            "training size {}x{} must be divisible by {}",
            opts.height,
            opts.width,
            1 << (opts.scales - 1)
        );
        let lines = crate::data::kitti::read_split(split_file)?;
        ensure!(!lines.is_empty(), "{}: no samples", split_file.display());
        let mut k_norm = HashMap::new();
        if !opts.kitti_default_k {
            for (i, l) in lines.iter().enumerate() {
                let date = date_of(&l.folder);
                let key = (date.clone(), l.side.camera());
                if k_norm.contains_key(&key) {
                    continue;
                }
                let calib = CameraCalib::read(&opts.root.join(&date), l.side.camera())
                    .with_context(|| format!("{}:{}: calibration for '{}'", split_file.display(), i + 1, l.folder))?;
                let (fx, fy, cx, cy) = calib.intrinsics();
                let (w, h) = (calib.size.0 as f64, calib.size.1 as f64);
                k_norm.insert(key, [fx / w, fy / h, cx / w, cy / h]);
            }
        }
        Ok(Self { opts, split_file: split_file.to_path_buf(), lines, k_norm })
    }

    pub fn len(&self) -> usize {
        self.lines.len()
    }

    pub fn is_empty(&self) -> bool {
        self.lines.is_empty()
    }

    fn frame_path(&self, line: &SplitLine, id: i32) -> Option<PathBuf> {
        let frame = line.frame as i64 + id as i64;
        (frame >= 0).then(|| image_path(&self.opts.root, &line.folder, line.side, frame as u32, &self.opts.ext))
    }

    /// Checks before training that every frame and neighbour of every line exists and has a
    /// readable image header; the first bad line is named with its line number.
    pub fn validate(&self) -> Result<()> {
        let bad = self.lines.par_iter().enumerate().find_map_first(|(i, line)| {
            for &id in &self.opts.frame_ids {
                let problem = match self.frame_path(line, id) {
                    None => Some(format!("frame {} {id:+} is before the first frame", line.frame)),
                    Some(p) if !p.is_file() => Some(format!("missing image {}", p.display())),
                    Some(p) => image::image_dimensions(&p).err().map(|e| format!("cannot decode {}: {e}", p.display())),
                };
                if let Some(problem) = problem {
                    return Some((i, problem));
                }
            }
            None
        });
        if let Some((i, problem)) = bad {
            bail!("{}:{}: '{}': {problem}", self.split_file.display(), i + 1, self.lines[i]);
        }
        Ok(())
    }

    /// Whether line `index` has ground-truth depth (`proj_depth/groundtruth/*.png`, or
    /// KITTI's projected LiDAR `proj_depth/velodyne/*.npz`).
    pub fn depth_gt_path(&self, index: usize) -> Option<PathBuf> {
        let l = &self.lines[index];
        let png = gt_depth_path(&self.opts.root, &l.folder, l.side, l.frame);
        if png.is_file() {
            return Some(png);
        }
        let npz = velodyne_npz_path(&self.opts.root, &l.folder, l.side, l.frame);
        npz.is_file().then_some(npz)
    }

    fn k(&self, line: &SplitLine) -> [f32; 16] {
        let n = if self.opts.kitti_default_k {
            KITTI_DEFAULT_K
        } else {
            self.k_norm[&(date_of(&line.folder), line.side.camera())]
        };
        let (w, h) = (self.opts.width as f64, self.opts.height as f64);
        let mut k = [0f32; 16];
        k[0] = (n[0] * w) as f32;
        k[2] = (n[2] * w) as f32;
        k[5] = (n[1] * h) as f32;
        k[6] = (n[3] * h) as f32;
        k[10] = 1.0;
        k[15] = 1.0;
        k
    }

    /// Loads line `index`; `augment` is the sample's own seed (training) or `None`.
    pub fn load(&self, index: usize, augment: Option<u64>, with_depth: bool) -> Result<Sample> {
        let line = &self.lines[index];
        let (w, h) = (self.opts.width, self.opts.height);
        let mut rng = augment.map(ChaCha8Rng::seed_from_u64);
        // Monodepth2 draws colour first, then flip.
        let jitter = rng.as_mut().and_then(|r| (r.random::<f64>() > 0.5).then(|| ColorJitter::sample(r)));
        let flip = rng.as_mut().is_some_and(|r| r.random::<f64>() > 0.5);
        let mut color = Vec::with_capacity(self.opts.frame_ids.len());
        let mut target_scaled = Vec::new();
        for &id in &self.opts.frame_ids {
            let path = self
                .frame_path(line, id)
                .with_context(|| format!("'{line}': frame {} {id:+} is before the first frame", line.frame))?;
            let mut img = crate::io::open_rgb8(&path)?;
            if flip {
                image::imageops::flip_horizontal_in_place(&mut img);
            }
            let img = crate::io::resize_lanczos(img, w, h);
            if id == 0 {
                let mut prev = img.clone();
                for s in 1..self.opts.scales {
                    prev = crate::io::resize_lanczos(prev, w >> s, h >> s);
                    target_scaled.push(crate::io::rgb_planar(&prev).data);
                }
            }
            color.push(crate::io::rgb_planar(&img).data);
        }
        let color_aug = match &jitter {
            Some(j) => color.iter().map(|c| j.apply(c, w * h)).collect(),
            None => color.clone(),
        };
        let depth_gt =
            if with_depth { self.depth_gt_path(index).map(|p| load_depth_gt(&p, flip)).transpose()? } else { None };
        Ok(Sample { color, color_aug, target_scaled, k: self.k(line), depth_gt })
    }
}

/// `DATE/DRIVE_sync` -> `DATE`.
fn date_of(folder: &str) -> String {
    folder.split('/').next().unwrap_or(folder).to_string()
}

/// KITTI's LiDAR projected into the camera (packnet-sfm layout, key `velodyne_depth`).
pub fn velodyne_npz_path(root: &Path, folder: &str, side: Side, frame: u32) -> PathBuf {
    root.join(folder)
        .join("proj_depth/velodyne")
        .join(format!("image_0{}", side.camera()))
        .join(format!("{frame:010}.npz"))
}

/// Ground-truth depth from a KITTI depth PNG or a `velodyne_depth` npz, optionally flipped.
pub fn load_depth_gt(path: &Path, flip: bool) -> Result<(usize, usize, Vec<f32>)> {
    let (h, w, mut d) = if path.extension().is_some_and(|e| e == "npz") {
        let a = crate::io::read_npz_f32(path, "velodyne_depth")?;
        ensure!(a.shape.len() == 2, "{}: velodyne_depth has shape {:?}, expected (H, W)", path.display(), a.shape);
        (a.shape[0], a.shape[1], a.data)
    } else {
        let (w, h, d) = crate::io::load_depth_png(path)?;
        (h, w, d)
    };
    if flip {
        for row in d.chunks_mut(w) {
            row.reverse();
        }
    }
    Ok((h, w, d))
}

/// torchvision's `ColorJitter` with Monodepth2's ranges: factors drawn once per sample and
/// the four adjustments applied in a random order, on float images as torchvision does on
/// tensors (results clamped to [0, 1]).
#[derive(Clone, Debug)]
pub struct ColorJitter {
    pub order: [usize; 4],
    pub brightness: f32,
    pub contrast: f32,
    pub saturation: f32,
    pub hue: f32,
}

impl ColorJitter {
    pub fn sample(rng: &mut impl Rng) -> Self {
        let mut order = [0, 1, 2, 3];
        order.shuffle(rng);
        Self {
            order,
            brightness: rng.random_range(0.8..1.2),
            contrast: rng.random_range(0.8..1.2),
            saturation: rng.random_range(0.8..1.2),
            hue: rng.random_range(-0.1..0.1),
        }
    }

    /// Applies the jitter to a planar `[3, n]` image.
    pub fn apply(&self, img: &[f32], n: usize) -> Vec<f32> {
        let mut x = img.to_vec();
        let gray = |x: &[f32], i: usize| 0.299 * x[i] + 0.587 * x[n + i] + 0.114 * x[2 * n + i];
        for &op in &self.order {
            match op {
                0 => x.iter_mut().for_each(|v| *v = (*v * self.brightness).clamp(0.0, 1.0)),
                1 => {
                    let mean = (0..n).map(|i| gray(&x, i) as f64).sum::<f64>() as f32 / n as f32;
                    let f = self.contrast;
                    x.iter_mut().for_each(|v| *v = (f * *v + (1.0 - f) * mean).clamp(0.0, 1.0));
                }
                2 => {
                    let f = self.saturation;
                    for i in 0..n {
                        let g = gray(&x, i);
                        for c in 0..3 {
                            x[c * n + i] = (f * x[c * n + i] + (1.0 - f) * g).clamp(0.0, 1.0);
                        }
                    }
                }
                _ => {
                    for i in 0..n {
                        let (h, s, v) = rgb_to_hsv(x[i], x[n + i], x[2 * n + i]);
                        let (r, g, b) = hsv_to_rgb((h + self.hue).rem_euclid(1.0), s, v);
                        (x[i], x[n + i], x[2 * n + i]) = (r, g, b);
                    }
                }
            }
        }
        x
    }
}

/// RGB in [0, 1] -> (hue in [0, 1), saturation, value).
pub fn rgb_to_hsv(r: f32, g: f32, b: f32) -> (f32, f32, f32) {
    let max = r.max(g).max(b);
    let min = r.min(g).min(b);
    let d = max - min;
    let s = if max > 0.0 { d / max } else { 0.0 };
    let h = if d <= 0.0 {
        0.0
    } else if max == r {
        ((g - b) / d).rem_euclid(6.0) / 6.0
    } else if max == g {
        ((b - r) / d + 2.0) / 6.0
    } else {
        ((r - g) / d + 4.0) / 6.0
    };
    (h, s, max)
}

pub fn hsv_to_rgb(h: f32, s: f32, v: f32) -> (f32, f32, f32) {
    let h6 = h * 6.0;
    let i = (h6.floor() as i32).rem_euclid(6);
    let f = h6 - h6.floor();
    let (p, q, t) = (v * (1.0 - s), v * (1.0 - s * f), v * (1.0 - s * (1.0 - f)));
    match i {
        0 => (v, t, p),
        1 => (q, v, p),
        2 => (p, v, t),
        3 => (p, q, v),
        4 => (t, p, v),
        _ => (v, p, q),
    }
}

/// Batches of samples loaded in background threads: a producer thread walks the batches in
/// order, decoding each batch's samples in parallel on its own `workers` threads, and hands
/// them over through a bounded queue of `prefetch` batches, so the order (and so training) is
/// the same whatever the thread timing.
pub struct Loader {
    rx: std::sync::mpsc::Receiver<Result<Vec<Sample>>>,
    _thread: std::thread::JoinHandle<()>,
}

impl Loader {
    /// `batches[i]` lists the (line index, augmentation seed) of batch `i`'s samples.
    pub fn spawn(
        dataset: std::sync::Arc<Dataset>,
        batches: Vec<Vec<(usize, Option<u64>)>>,
        with_depth: bool,
        workers: usize,
        prefetch: usize,
    ) -> Result<Self> {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(workers.max(1))
            .thread_name(|i| format!("loader-{i}"))
            .build()
            .context("cannot start the loader threads")?;
        let (tx, rx) = std::sync::mpsc::sync_channel(prefetch.max(1));
        let thread = std::thread::Builder::new()
            .name("loader".into())
            .spawn(move || {
                for batch in batches {
                    let samples: Result<Vec<Sample>> =
                        pool.install(|| batch.par_iter().map(|&(i, seed)| dataset.load(i, seed, with_depth)).collect());
                    let failed = samples.is_err();
                    if tx.send(samples).is_err() || failed {
                        return;
                    }
                }
            })
            .context("cannot start the loader thread")?;
        Ok(Self { rx, _thread: thread })
    }
}

impl Iterator for Loader {
    type Item = Result<Vec<Sample>>;
    fn next(&mut self) -> Option<Self::Item> {
        self.rx.recv().ok()
    }
}
