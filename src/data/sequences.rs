//! Sequences as a data source (`train --sequences DIR`): any moving camera's frames, without
//! split files. DIR holds sequences in name order: each subfolder of images (frames sorted by
//! file name; png/jpg, any case) and each video file ([`super::video`]) is one. The camera's
//! intrinsics come from the command line (`--intrinsics fx,fy,cx,cy`, or `--fov` for an
//! approximate K), else SC-Depth's `cam.txt` (the 3x3 K, row-major, in pixels of the stored
//! frames) in the sequence folder, `<video stem>.cam.txt` beside a video, or `DIR/cam.txt`.
//!
//! Frames are centre-cropped to the training size's aspect ratio (the principal point
//! follows the crop) and resized; `--fps` subsamples by timestamps; static frames (the camera
//! standing still) are dropped by a photometric test against the last kept frame. A sequence
//! folder may hold `depth/` (KITTI's 16-bit PNGs, metres x 256, same stems as the frames) for
//! validation and `poses.txt` (camera-to-world, 3x4 per stored frame) for known motion.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{Context, Result, bail, ensure};
use image::RgbImage;

use super::dataset::Stereo;
use super::kitti::{Side, SplitLine};
use crate::geometry::Mat4;

/// Where a sequence's intrinsics come from when the command line gives them.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GivenIntrinsics {
    /// `fx, fy, cx, cy` in pixels of the frames as stored.
    Pixels([f64; 4]),
    /// An approximate K: this horizontal field of view in degrees, the principal point at
    /// the centre, square pixels.
    Fov(f64),
}

/// `--intrinsics learn`: the intrinsics are learned with the networks
/// ([`crate::model::intrinsics`]), one K for every sequence (one camera) or one per
/// sequence. A `cam.txt` found as usual is then the reference the learned K is scored
/// against; `--fov` is the starting point (else `fx = fy = ln 2 x width`, softplus(0)).
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum LearnIntrinsics {
    /// One K for every sequence (`--intrinsics learn`): one camera.
    Shared,
    /// One K per sequence (`--intrinsics learn-per-sequence`).
    PerSequence,
}

/// How sequences are read (part of a run's options).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SequenceOptions {
    /// The folder of sequences (`--sequences`).
    #[serde(with = "crate::io::json_path")]
    pub dir: PathBuf,
    /// A folder of validation sequences; without it the last `val_fraction` of each
    /// sequence is held out.
    #[serde(default, with = "crate::io::json_path::option")]
    pub val_dir: Option<PathBuf>,
    /// Without `val_dir`, the last fraction of each sequence held out for validation
    /// (`--val-fraction`).
    pub val_fraction: f64,
    /// Intrinsics for every sequence (else each sequence's `cam.txt`).
    pub intrinsics: Option<GivenIntrinsics>,
    /// Learn the intrinsics (`intrinsics` then holds only a `--fov` starting point).
    #[serde(default)]
    pub learn_intrinsics: Option<LearnIntrinsics>,
    /// Keep frames at about this rate (by timestamps); `None`: every frame.
    pub fps: Option<f64>,
    /// The frame rate of image folders (their frames have no timestamps): needed with `fps`.
    pub source_fps: Option<f64>,
    /// A frame whose mean absolute difference to the last kept frame (grey levels in [0, 1],
    /// at 1/8 of the size) is below this is static and dropped.
    pub static_threshold: f64,
    /// Where videos' decoded frames are kept ([`super::frame_cache`]): a cache folder, or
    /// `None` for memory (the default of a data set opened on its own; a trainer caches in
    /// its run's `frame-cache/` where this names none, unless `frames_in_memory`).
    #[serde(default, with = "crate::io::json_path::option")]
    pub frame_cache: Option<PathBuf>,
    /// Keep videos' decoded frames in memory even in a trainer (`--frames-in-memory`: short
    /// clips, no disk written; the memory check counts them).
    #[serde(default)]
    pub frames_in_memory: bool,
}

impl SequenceOptions {
    /// Options reading `dir` with the defaults: validation on the last 0.1 of each sequence,
    /// each sequence's own `cam.txt`, every frame, static frames below 0.01.
    pub fn new(dir: PathBuf) -> Self {
        Self {
            dir,
            val_dir: None,
            val_fraction: 0.1,
            intrinsics: None,
            learn_intrinsics: None,
            fps: None,
            source_fps: None,
            static_threshold: DEFAULT_STATIC_THRESHOLD,
            frame_cache: None,
            frames_in_memory: false,
        }
    }

    /// Checks the options' values before anything is read.
    pub fn check(&self) -> Result<()> {
        ensure!(
            self.val_fraction.is_finite() && (0.0..1.0).contains(&self.val_fraction),
            "--val-fraction must lie in [0, 1), got {}",
            self.val_fraction
        );
        match self.intrinsics {
            Some(GivenIntrinsics::Pixels(k)) => check_given_intrinsics(&k)?,
            Some(GivenIntrinsics::Fov(f)) => {
                ensure!(f.is_finite() && f > 1.0 && f < 179.0, "--fov must be a field of view in degrees (1 to 179)")
            }
            None => {}
        }
        match (self.learn_intrinsics, self.intrinsics, &self.val_dir) {
            (Some(_), Some(GivenIntrinsics::Pixels(_)), _) => {
                bail!("--intrinsics learn replaces fx,fy,cx,cy: give one")
            }
            (Some(LearnIntrinsics::PerSequence), _, Some(v)) => bail!(
                "--intrinsics learn-per-sequence learns a K for each training sequence, and the validation \
                 sequences of --val-sequences {} have none: use --intrinsics learn (one K for all) or --val-fraction",
                v.display()
            ),
            _ => {}
        }
        ensure!(
            !(self.frames_in_memory && self.frame_cache.is_some()),
            "--frames-in-memory and --frame-cache: the frames go to one of them; give one"
        );
        for (name, v) in [("--fps", self.fps), ("--source-fps", self.source_fps)] {
            ensure!(
                v.is_none_or(|f| f.is_finite() && f > 0.0),
                "{name} must be a positive number of frames per second"
            );
        }
        ensure!(
            self.static_threshold.is_finite() && self.static_threshold >= 0.0,
            "--static-threshold must be a non-negative number"
        );
        if let Some(v) = &self.val_dir {
            ensure!(
                crate::io::resolved(v)? != crate::io::resolved(&self.dir)?,
                "--val-sequences {} is --sequences: validating on the training frames holds nothing out; give \
                 other sequences, or leave --val-sequences out (the last --val-fraction of each sequence is held out)",
                v.display()
            );
        }
        Ok(())
    }
}

/// The default static-frame threshold: 1% of the grey range (sensor noise and compression
/// stay below it; a camera moving at walking pace is far above it).
pub const DEFAULT_STATIC_THRESHOLD: f64 = 0.01;

/// Where a frame's pixels are.
#[derive(Clone)]
enum FrameData {
    /// An image file, at its stored size.
    File(PathBuf),
    /// A decoded video frame, already cropped and resized to the training size.
    Decoded(Arc<RgbImage>),
    /// Frame `i` of a video's frame cache entry (at the training size).
    Cached(Arc<super::frame_cache::Frames>, usize),
}

/// One sequence: its kept frames, its camera and what it has for validation and motion.
pub struct Sequence {
    /// The folder or file name (unique in its directory).
    pub name: String,
    /// The folder or video file.
    pub path: PathBuf,
    frames: Vec<FrameData>,
    /// Each kept frame's index among the stored ones.
    pub stored_index: Vec<usize>,
    /// Each kept frame's file stem (`depth/` is matched by it); videos: the frame number.
    stems: Vec<String>,
    /// `(fx, fy, cx, cy)` in pixels of the stored frames, and where it came from.
    pub k_stored: [f64; 4],
    /// Where `k_stored` came from (`cam.txt`'s path, `--fov`, `--intrinsics`, learned).
    pub k_source: String,
    /// With learned intrinsics, the K found as usual (`cam.txt`) and where: what the learned
    /// one is scored against.
    pub k_reference: Option<([f64; 4], String)>,
    /// Stored frame size `(width, height)`.
    pub stored_size: (usize, usize),
    /// The centre crop `(x0, y0, width, height)` of the stored frames that keeps the
    /// training size's aspect ratio.
    pub crop: (usize, usize, usize, usize),
    /// Camera-to-world poses of the stored frames (`poses.txt`).
    poses: Option<Arc<Vec<Mat4>>>,
    /// The speed in m/s at each stored frame (`speeds.txt`), and each kept frame's time in
    /// seconds: the distance travelled between frames for `--motion velocity`.
    speeds: Option<Arc<Vec<f64>>>,
    times: Vec<f64>,
    /// An image folder's `speeds.txt` left unread: without `--source-fps` its frames have no
    /// times.
    pub speeds_without_rate: Option<PathBuf>,
    /// `depth/` beside the frames.
    depth_dir: Option<PathBuf>,
    /// Frames the sequence holds (kept or not).
    pub stored_frames: usize,
    /// A stereo rig's second camera (`--stereo`), its frames beside the kept ones.
    pub right: Option<RightView>,
    /// Frames dropped as static, and by `--fps`.
    pub dropped_static: usize,
    /// Frames dropped by `--fps`.
    pub dropped_fps: usize,
    /// How a video was read, for the user ([`super::video::VideoInfo::notes`]).
    pub notes: Vec<String>,
}

/// The second camera of a stereo rig: `NAME.right/` beside a frame folder `NAME/`,
/// `NAME.right.mp4` beside a video `NAME.mp4` ([`right_view_path`]). A rectified pair: the
/// same K and stored size as the first view, and the same frames (one per stored frame of
/// the first view, in the same order); the kept frames are the first view's.
pub struct RightView {
    /// The folder or video.
    pub path: PathBuf,
    frames: Vec<FrameData>,
    /// The pair's transform: left-camera points into the right camera (a translation by
    /// minus the right camera's centre in the left camera's frame).
    pub transform: Mat4,
    /// Where the transform came from (`stereo.txt`'s path, `--stereo-baseline`).
    pub transform_source: String,
}

impl Sequence {
    /// Kept frames.
    pub fn len(&self) -> usize {
        self.frames.len()
    }

    /// Whether no frame was kept.
    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }

    /// Kept frame `i` cropped to the training aspect ratio (videos: already at the
    /// training size).
    pub fn frame(&self, i: usize) -> Result<RgbImage> {
        self.read(&self.frames[i])
    }

    /// Kept frame `i` as the stereo rig's second camera saw it (cropped as [`Self::frame`]).
    pub fn right_frame(&self, i: usize) -> Result<RgbImage> {
        let right = self.right.as_ref().with_context(|| format!("{}: no second view", self.path.display()))?;
        self.read(&right.frames[i])
    }

    fn read(&self, data: &FrameData) -> Result<RgbImage> {
        match data {
            FrameData::Decoded(img) => Ok((**img).clone()),
            FrameData::Cached(frames, i) => frames.read(*i),
            FrameData::File(p) => {
                let img = crate::io::open_rgb8(p)?;
                ensure!(
                    (img.width() as usize, img.height() as usize) == self.stored_size,
                    "{} is {}x{}, the sequence's first frame {}x{}",
                    p.display(),
                    img.width(),
                    img.height(),
                    self.stored_size.0,
                    self.stored_size.1
                );
                let (x0, y0, w, h) = self.crop;
                Ok(image::imageops::crop_imm(&img, x0 as u32, y0 as u32, w as u32, h as u32).to_image())
            }
        }
    }

    /// `(fx, fy, cx, cy)` at the training size `width x height`: the crop moves the principal
    /// point, the resize scales everything.
    pub fn k_at(&self, width: usize, height: usize) -> [f64; 4] {
        let [fx, fy, cx, cy] = self.k_stored;
        let (x0, y0, w, h) = self.crop;
        let (sx, sy) = (width as f64 / w as f64, height as f64 / h as f64);
        [fx * sx, fy * sy, (cx - x0 as f64) * sx, (cy - y0 as f64) * sy]
    }

    /// `(fx, fy, cx, cy)` at the training size `width x height` back in pixels of the stored
    /// frames (the inverse of [`Sequence::k_at`]).
    pub fn k_stored_of(&self, k: [f64; 4], width: usize, height: usize) -> [f64; 4] {
        let (x0, y0, w, h) = self.crop;
        let (sx, sy) = (width as f64 / w as f64, height as f64 / h as f64);
        [k[0] / sx, k[1] / sy, k[2] / sx + x0 as f64, k[3] / sy + y0 as f64]
    }

    /// The true motion from kept frame `target` to kept frame `source` (target-camera points
    /// into the source camera), where the sequence has `poses.txt`.
    pub fn relative_motion(&self, target: usize, source: usize) -> Option<Mat4> {
        let poses = self.poses.as_ref()?;
        let (t, s) = (poses.get(self.stored_index[target])?, poses.get(self.stored_index[source])?);
        Some(crate::geometry::mat4_mul(&crate::geometry::mat4_rigid_inverse(s), t))
    }

    /// The distance in metres the camera travelled from kept frame `target` to `source`: the
    /// length of the true motion (`poses.txt`), else the mean of the two frames' speeds
    /// (`speeds.txt`) times the time between them.
    pub fn travelled(&self, target: usize, source: usize) -> Option<f64> {
        if let Some(m) = self.relative_motion(target, source) {
            return Some(crate::geometry::translation_length(&m));
        }
        let speeds = self.speeds.as_ref()?;
        let (vt, vs) = (speeds.get(self.stored_index[target])?, speeds.get(self.stored_index[source])?);
        Some((self.times[source] - self.times[target]).abs() * (vt + vs) / 2.0)
    }

    /// Whether the sequence has only speeds (`speeds.txt`, no `poses.txt`).
    pub fn has_speeds_only(&self) -> bool {
        self.poses.is_none() && self.speeds.is_some()
    }

    /// Whether the sequence has a `depth/` folder.
    pub fn has_depth_dir(&self) -> bool {
        self.depth_dir.is_some()
    }

    /// Kept frame `i`'s ground-truth depth file (`depth/<stem>.png`), where there is one.
    pub fn depth_path(&self, i: usize) -> Option<PathBuf> {
        let p = self.depth_dir.as_ref()?.join(format!("{}.png", self.stems[i]));
        p.is_file().then_some(p)
    }

    /// Kept frame `i`'s ground truth cropped as the frames are (0 = no value).
    pub fn depth(&self, i: usize) -> Result<Option<crate::map::Map>> {
        let Some(p) = self.depth_path(i) else { return Ok(None) };
        let m = crate::io::load_depth_png(&p)?;
        ensure!(
            (m.width, m.height) == self.stored_size,
            "{} is {}x{}, the frames {}x{}",
            p.display(),
            m.width,
            m.height,
            self.stored_size.0,
            self.stored_size.1
        );
        let (x0, y0, w, h) = self.crop;
        let data = (y0..y0 + h).flat_map(|y| m.data[y * m.width + x0..y * m.width + x0 + w].to_vec()).collect();
        Ok(Some(crate::map::Map::new(h, w, data)))
    }
}

/// Reads SC-Depth's `cam.txt`: a 3x3 K, row-major (whitespace separated), in pixels of the
/// stored frames: `(fx, fy, cx, cy)`, checked (positive focal lengths, principal point
/// inside the `size` frame, a pinhole matrix).
pub fn read_cam_txt(path: &Path, size: (usize, usize)) -> Result<[f64; 4]> {
    let text = std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    let v: Vec<f64> =
        text.split_whitespace().map(|t| t.trim_matches(',').parse::<f64>()).collect::<Result<_, _>>().map_err(
            |_| anyhow::anyhow!("{}: not a list of numbers (SC-Depth's cam.txt: the 3x3 K)", path.display()),
        )?;
    ensure!(v.len() == 9, "{}: {} numbers, a 3x3 K has 9", path.display(), v.len());
    ensure!(v.iter().all(|x| x.is_finite()), "{}: a number is not finite", path.display());
    let k = [v[0], v[4], v[2], v[5]];
    ensure!(k[0] > 0.0 && k[1] > 0.0, "{}: the focal lengths ({}, {}) must be positive", path.display(), k[0], k[1]);
    ensure!(
        v[1] == 0.0 && v[3] == 0.0 && v[6] == 0.0 && v[7] == 0.0 && v[8] == 1.0,
        "{}: not a pinhole K (expected 0 skew and a last row 0 0 1)",
        path.display()
    );
    check_principal_point(&k, size).with_context(|| path.display().to_string())?;
    Ok(k)
}

/// Checks `--intrinsics fx,fy,cx,cy` before anything is read: finite, positive focal lengths
/// (the principal point is checked against each frame's size, [`check_principal_point`]).
pub fn check_given_intrinsics(k: &[f64; 4]) -> Result<()> {
    ensure!(
        k.iter().all(|v| v.is_finite()) && k[0] > 0.0 && k[1] > 0.0,
        "--intrinsics fx,fy,cx,cy: the focal lengths must be positive numbers, got {k:?}"
    );
    Ok(())
}

/// Checks that the principal point `(cx, cy)` of `k` lies inside a `w x h` frame.
pub fn check_principal_point(k: &[f64; 4], (w, h): (usize, usize)) -> Result<()> {
    ensure!(
        (0.0..=w as f64).contains(&k[2]) && (0.0..=h as f64).contains(&k[3]),
        "the principal point ({}, {}) lies outside the {w}x{h} frame",
        k[2],
        k[3]
    );
    Ok(())
}

/// Reads a run's learned intrinsics (`RUN/intrinsics.json`, [`SequenceSet::learned_report`]:
/// its first camera) for frames of `size`: the K scaled from the stored size it was learned
/// at. Frames of another aspect ratio (beyond 1%) are refused: their crop is unknown.
pub fn read_intrinsics_json(path: &Path, (width, height): (usize, usize)) -> Result<[f64; 4]> {
    let text = std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    let v: serde_json::Value = serde_json::from_str(&text)
        .with_context(|| format!("{}: not JSON (a run's intrinsics.json)", path.display()))?;
    let num = |k: &str| {
        v[k].as_f64()
            .filter(|x| x.is_finite())
            .with_context(|| format!("{}: no number '{k}' (a run's intrinsics.json)", path.display()))
    };
    let (k, (w0, h0)) = ([num("fx")?, num("fy")?, num("cx")?, num("cy")?], (num("width")?, num("height")?));
    ensure!(k[0] > 0.0 && k[1] > 0.0 && w0 > 0.0 && h0 > 0.0, "{}: non-positive focal length or size", path.display());
    let (sx, sy) = (width as f64 / w0, height as f64 / h0);
    ensure!(
        (sx / sy - 1.0).abs() <= 0.01,
        "{}: learned on {w0}x{h0} frames, these are {width}x{height} (another aspect ratio): give --intrinsics",
        path.display()
    );
    Ok([k[0] * sx, k[1] * sy, k[2] * sx, k[3] * sy])
}

/// Reads `speeds.txt`: one speed in m/s per stored frame, one per line (finite, not
/// negative); a bad line is named.
pub fn read_speeds(path: &Path) -> Result<Vec<f64>> {
    let text = std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    let mut v = Vec::new();
    for (i, line) in text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty()) {
        let x: f64 = line.trim().parse().map_err(|_| {
            anyhow::anyhow!(
                "{}:{}: '{}' is not a speed in m/s (one number per frame)",
                path.display(),
                i + 1,
                line.trim()
            )
        })?;
        ensure!(x.is_finite() && x >= 0.0, "{}:{}: the speed {x} must be a finite number >= 0", path.display(), i + 1);
        v.push(x);
    }
    Ok(v)
}

/// K of an approximate camera: horizontal field of view `fov` degrees, centre principal
/// point, square pixels, for `width x height` frames.
pub fn fov_k(fov: f64, (width, height): (usize, usize)) -> [f64; 4] {
    let f = width as f64 / 2.0 / (fov.to_radians() / 2.0).tan();
    [f, f, width as f64 / 2.0, height as f64 / 2.0]
}

/// The centre crop `(x0, y0, w, h)` of a `stored` frame with the aspect ratio of `target`.
pub fn centre_crop((sw, sh): (usize, usize), (tw, th): (usize, usize)) -> (usize, usize, usize, usize) {
    // Compare sw/sh with tw/th in integers.
    if sw * th > tw * sh {
        let w = (sh * tw).div_ceil(th).min(sw);
        ((sw - w) / 2, 0, w, sh)
    } else {
        let h = (sw * th).div_ceil(tw).min(sh);
        (0, (sh - h) / 2, sw, h)
    }
}

/// The training size that keeps `stored`'s aspect ratio at `height`: the width rounded to
/// a multiple of `multiple` (at least one).
pub fn default_width((sw, sh): (usize, usize), height: usize, multiple: usize) -> usize {
    let w = height as f64 * sw as f64 / sh as f64;
    ((w / multiple as f64).round() as usize).max(1) * multiple
}

/// The stored frame size `(width, height)` of a sequence (its first frame; a video's stream).
pub fn stored_size(path: &Path) -> Result<(usize, usize)> {
    if path.is_dir() {
        let files = image_files(path)?;
        let first = files.first().with_context(|| format!("{}: no png/jpg frames", path.display()))?;
        let (w, h) = image::image_dimensions(first).with_context(|| format!("cannot read {}", first.display()))?;
        return Ok((w as usize, h as usize));
    }
    super::video::frame_size(path)
}

/// The sequences of a folder in name order: subfolders that hold images, and video files.
/// Each is `(name, path)`.
pub fn discover(dir: &Path) -> Result<Vec<(String, PathBuf)>> {
    ensure!(dir.is_dir(), "{}: no such folder of sequences", dir.display());
    let mut found = Vec::new();
    for e in std::fs::read_dir(dir).with_context(|| format!("cannot list {}", dir.display()))? {
        let path = e.with_context(|| format!("cannot list {}", dir.display()))?.path();
        let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        if name.starts_with('.') {
            continue;
        }
        ensure!(
            !is_dangling(&path),
            "{}: a symbolic link to nothing ({}): a sequence (or a clip) that is not there",
            path.display(),
            link_target(&path)
        );
        if (path.is_dir() && !image_files(&path)?.is_empty()) || (path.is_file() && super::video::is_video(&path)) {
            found.push((name, path));
        }
    }
    found.sort();
    // A stereo rig's second views are read with their first ones, not as sequences.
    let seconds: Vec<PathBuf> = found.iter().filter_map(|(_, p)| right_view_path(p)).collect();
    found.retain(|(_, p)| !seconds.contains(p));
    ensure!(
        !found.is_empty(),
        "{}: no sequences (subfolders of png/jpg frames, or {} videos)",
        dir.display(),
        super::video::VIDEO_EXTENSIONS.join("/")
    );
    Ok(found)
}

/// The name suffix of a stereo rig's second view.
pub const RIGHT_SUFFIX: &str = ".right";

/// The stereo rig's second view of sequence `path`, where there is one: `NAME.right/` (a
/// folder of frames) beside a frame folder `NAME/`, `NAME.right.EXT` (a video) beside a video
/// `NAME.EXT`.
pub fn right_view_path(path: &Path) -> Option<PathBuf> {
    let name = path.file_name()?.to_string_lossy().into_owned();
    if path.is_dir() {
        let p = path.with_file_name(format!("{name}{RIGHT_SUFFIX}"));
        return (p.is_dir() && image_files(&p).is_ok_and(|f| !f.is_empty())).then_some(p);
    }
    let stem = path.file_stem()?.to_string_lossy().into_owned();
    super::video::VIDEO_EXTENSIONS
        .iter()
        .flat_map(|e| [e.to_string(), e.to_uppercase()])
        .map(|e| path.with_file_name(format!("{stem}{RIGHT_SUFFIX}.{e}")))
        .find(|p| p.is_file())
}

/// Where a sequence's second view is looked for, for messages.
fn right_view_expected(path: &Path) -> String {
    let name = path.file_name().unwrap_or_default().to_string_lossy().into_owned();
    match path.is_dir() {
        true => path.with_file_name(format!("{name}{RIGHT_SUFFIX}")).display().to_string(),
        false => {
            let stem = path.file_stem().unwrap_or_default().to_string_lossy().into_owned();
            let ext = path.extension().unwrap_or_default().to_string_lossy().into_owned();
            path.with_file_name(format!("{stem}{RIGHT_SUFFIX}.{ext}")).display().to_string()
        }
    }
}

/// Reads a stereo rig's `stereo.txt`: one number, the baseline in metres (the second camera
/// that far along the first camera's +x, a rectified pair), or three, the second camera's
/// centre `x y z` in the first camera's frame in metres. The pair's transform (first-camera
/// points into the second camera) is the translation by minus that centre.
pub fn read_stereo_txt(path: &Path) -> Result<Mat4> {
    let text = std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    let v: Vec<f64> =
        text.split_whitespace().map(|t| t.trim_matches(',').parse::<f64>()).collect::<Result<_, _>>().map_err(
            |_| anyhow::anyhow!("{}: not a list of numbers (the stereo baseline in metres)", path.display()),
        )?;
    let centre = match v[..] {
        [b] => [b, 0.0, 0.0],
        [x, y, z] => [x, y, z],
        _ => bail!(
            "{}: {} numbers: give one (the baseline in metres, the second camera along +x) or three (its centre x y z              in the first camera's frame, metres)",
            path.display(),
            v.len()
        ),
    };
    let length = centre.iter().map(|c| c * c).sum::<f64>().sqrt();
    ensure!(
        length.is_finite() && length > 1e-6,
        "{}: the two cameras coincide ({length} m apart): stereo needs a baseline",
        path.display()
    );
    Ok(crate::geometry::mat4_translation([-centre[0], -centre[1], -centre[2]]))
}

/// The image files of a folder, sorted by name. A frame that is a symbolic link to nothing
/// is an error naming it (left out, its neighbours would become neighbours).
fn image_files(dir: &Path) -> Result<Vec<PathBuf>> {
    let is_image = |p: &Path| {
        p.extension()
            .and_then(|e| e.to_str())
            .is_some_and(|e| ["png", "jpg", "jpeg"].iter().any(|x| e.eq_ignore_ascii_case(x)))
    };
    let entries: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("cannot list {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .collect();
    if let Some(p) = entries.iter().find(|p| is_image(p) && is_dangling(p)) {
        bail!(
            "{}: a symbolic link to nothing ({}): a sequence's frames must all be there",
            p.display(),
            link_target(p)
        );
    }
    let mut v: Vec<PathBuf> = entries.into_iter().filter(|p| p.is_file() && is_image(p)).collect();
    v.sort();
    Ok(v)
}

/// Whether `p` is a symbolic link whose target does not exist.
fn is_dangling(p: &Path) -> bool {
    p.symlink_metadata().is_ok_and(|m| m.file_type().is_symlink()) && !p.exists()
}

/// Where the symbolic link `p` points, for messages.
fn link_target(p: &Path) -> String {
    std::fs::read_link(p).map_or_else(|_| "?".into(), |t| t.display().to_string())
}

/// The intrinsics of a sequence in pixels of its stored frames, and where they came from:
/// the command line, else `cam.txt` in the folder, `<stem>.cam.txt` beside a video, or
/// `DIR/cam.txt`.
fn intrinsics(opts: &SequenceOptions, dir: &Path, path: &Path, size: (usize, usize)) -> Result<([f64; 4], String)> {
    if opts.learn_intrinsics.is_some() {
        return Ok(match opts.intrinsics {
            Some(GivenIntrinsics::Fov(f)) => (fov_k(f, size), format!("learned, starting at --fov {f}")),
            _ => {
                let f = std::f64::consts::LN_2 * size.0 as f64;
                ([f, f, size.0 as f64 / 2.0, size.1 as f64 / 2.0], "learned, starting at fx = fy = ln 2 x width".into())
            }
        });
    }
    match opts.intrinsics {
        Some(GivenIntrinsics::Pixels(k)) => {
            check_principal_point(&k, size).with_context(|| format!("--intrinsics for {}", path.display()))?;
            return Ok((k, "--intrinsics".into()));
        }
        Some(GivenIntrinsics::Fov(f)) => return Ok((fov_k(f, size), format!("--fov {f}"))),
        None => {}
    }
    let (own, shared) = sidecar_paths(dir, path, "cam.txt");
    if let Some(found) = cam_txt(dir, path, size)? {
        return Ok(found);
    }
    bail!(
        "{}: no intrinsics: give --intrinsics fx,fy,cx,cy (pixels of the stored frames), --fov DEG (an \
         approximate K) or --intrinsics learn, or write SC-Depth's 3x3 K to {} or {}",
        path.display(),
        own.display(),
        shared.display()
    )
}

/// Where a sequence's file `name` (`cam.txt`, `stereo.txt`) may be: its own (`name` in the
/// folder, `<stem>.name` beside a video), and `DIR/name`.
fn sidecar_paths(dir: &Path, path: &Path, name: &str) -> (PathBuf, PathBuf) {
    let own = if path.is_dir() {
        path.join(name)
    } else {
        path.with_file_name(format!("{}.{name}", path.file_stem().unwrap_or_default().to_string_lossy()))
    };
    (own, dir.join(name))
}

/// The first `cam.txt` of a sequence that exists, read, and its path.
fn cam_txt(dir: &Path, path: &Path, size: (usize, usize)) -> Result<Option<([f64; 4], String)>> {
    let (own, shared) = sidecar_paths(dir, path, "cam.txt");
    for cam in [own, shared] {
        if cam.is_file() {
            return Ok(Some((read_cam_txt(&cam, size)?, cam.display().to_string())));
        }
    }
    Ok(None)
}

/// Grey levels of `img` at about 1/8 of its size (the static-frame test's view).
fn thumbnail(img: &RgbImage) -> Vec<f32> {
    grey(&thumbnail_rgb(img))
}

/// `img` at about 1/8 of its size, the static-frame test's view in colour.
fn thumbnail_rgb(img: &RgbImage) -> RgbImage {
    let (w, h) = ((img.width() / 8).max(1), (img.height() / 8).max(1));
    crate::resample::resize(img, w as usize, h as usize, crate::resample::Filter::Triangle)
}

/// Grey levels in [0, 1] (BT.601 luma weights).
fn grey(img: &RgbImage) -> Vec<f32> {
    img.pixels().map(|p| (p[0] as f32 * 0.299 + p[1] as f32 * 0.587 + p[2] as f32 * 0.114) / 255.0).collect()
}

fn mean_abs_diff(a: &[f32], b: &[f32]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y).abs() as f64).sum::<f64>() / a.len().max(1) as f64
}

/// Keeps frames by time (`--fps`) and motion (static frames dropped): `keep(time, thumb)`
/// is asked per frame in order and says whether it is kept; the counts of frames dropped by
/// rate and as static. By time: the first frame (not static) of each `1 / fps` interval of
/// the timeline, so that a 30 fps clip at `--fps 10` keeps frames 0, 3, 6, ... and one at
/// 10 fps with `--fps 8` keeps 8 frames a second.
struct Selector {
    /// A stereo rig's second view: exactly these stored frames (the first view's), sorted.
    only: Option<Vec<usize>>,
    fps: Option<f64>,
    threshold: f64,
    /// The interval (`floor(time x fps)`) of the last kept frame.
    last_interval: Option<i64>,
    last: Option<Vec<f32>>,
    dropped_fps: usize,
    dropped_static: usize,
}

impl Selector {
    fn new(opts: &SequenceOptions) -> Self {
        Self {
            only: None,
            fps: opts.fps,
            threshold: opts.static_threshold,
            last_interval: None,
            last: None,
            dropped_fps: 0,
            dropped_static: 0,
        }
    }

    /// Keeps the stored frames `indices` (sorted), whatever their time and motion: a stereo
    /// rig's second view, whose frames are the first view's.
    fn fixed(indices: Vec<usize>) -> Self {
        Self { only: Some(indices), ..Self::new(&SequenceOptions::new(PathBuf::new())) }
    }

    fn keep(&mut self, index: usize, time: f64, img: &RgbImage) -> bool {
        self.keep_with(index, time, || thumbnail(img))
    }

    /// [`Self::keep`] with the frame's thumbnail made only where it is needed.
    fn keep_with(&mut self, index: usize, time: f64, thumb: impl FnOnce() -> Vec<f32>) -> bool {
        if let Some(only) = &self.only {
            return only.binary_search(&index).is_ok();
        }
        // A tenth of an interval of slack for timestamps' rounding (a frame at 0.0999 s is the
        // 0.1 s one).
        let interval = self.fps.map(|fps| (time * fps + 0.1).floor() as i64);
        if interval.is_some() && interval <= self.last_interval {
            self.dropped_fps += 1;
            return false;
        }
        let thumb = thumb();
        if let Some(last) = &self.last
            && mean_abs_diff(last, &thumb) < self.threshold
        {
            self.dropped_static += 1;
            return false;
        }
        self.last_interval = interval;
        self.last = Some(thumb);
        true
    }
}

/// The frames a sequence keeps, as read: each kept frame's pixels, index among the stored
/// ones, stem and time, and what was read beside them.
#[derive(Default)]
struct Kept {
    frames: Vec<FrameData>,
    stored_index: Vec<usize>,
    stems: Vec<String>,
    times: Vec<f64>,
    stored_size: (usize, usize),
    /// Frames the sequence holds, kept or not.
    decoded: usize,
    depth_dir: Option<PathBuf>,
    poses_file: Option<PathBuf>,
    speeds_file: Option<PathBuf>,
    notes: Vec<String>,
}

impl Kept {
    fn push(&mut self, data: FrameData, time: f64, index: usize, stem: String) {
        self.frames.push(data);
        self.push_times(time, index, stem);
    }

    /// A kept frame's time, stored index and stem (its pixels listed apart).
    fn push_times(&mut self, time: f64, index: usize, stem: String) {
        self.times.push(time);
        self.stored_index.push(index);
        self.stems.push(stem);
    }
}

/// A folder of frames read once: every frame's size checked, static frames found.
fn read_folder(opts: &SequenceOptions, path: &Path, selector: &mut Selector) -> Result<Kept> {
    let files = image_files(path)?;
    let first = files.first().with_context(|| format!("{}: no png/jpg frames", path.display()))?;
    let (w0, h0) = image::image_dimensions(first).with_context(|| format!("cannot read {}", first.display()))?;
    ensure!(
        opts.fps.is_none() || opts.source_fps.is_some(),
        "{}: --fps needs --source-fps for image folders (their frames have no timestamps)",
        path.display()
    );
    let mut kept = Kept { stored_size: (w0 as usize, h0 as usize), decoded: files.len(), ..Kept::default() };
    for (i, f) in files.iter().enumerate() {
        crate::stop::check()?;
        let img = crate::io::open_rgb8(f)?;
        ensure!(
            (img.width(), img.height()) == (w0, h0),
            "{}: {} is {}x{}, the first frame {} is {w0}x{h0}: a sequence's frames share one size",
            path.display(),
            f.file_name().unwrap_or_default().to_string_lossy(),
            img.width(),
            img.height(),
            first.file_name().unwrap_or_default().to_string_lossy()
        );
        let time = i as f64 / opts.source_fps.unwrap_or(1.0);
        if selector.keep(i, time, &img) {
            let stem = f.file_stem().unwrap_or_default().to_string_lossy().into_owned();
            kept.push(FrameData::File(f.clone()), time, i, stem);
        }
    }
    let d = path.join("depth");
    kept.depth_dir = d.is_dir().then_some(d);
    kept.poses_file = Some(path.join("poses.txt")).filter(|p| p.is_file());
    kept.speeds_file = Some(path.join("speeds.txt")).filter(|p| p.is_file());
    Ok(kept)
}

/// What the opening of sequences reports while it decodes videos (for a progress bar).
pub enum DecodeEvent<'a> {
    /// A video is about to be decoded: about `frames` frames, kept in memory or written to
    /// the frame cache folder (`cache`: the folder and about how many bytes).
    Start {
        /// The video.
        video: &'a Path,
        /// Frames it holds, about (its header's count).
        frames: usize,
        /// The cache folder and the bytes its entry will take, about; `None`: in memory.
        cache: Option<(&'a Path, u64)>,
        /// Why the cache's entry for it is not reused (the video changed), where it has one.
        stale: Option<&'a str>,
    },
    /// This many more frames decoded.
    Decoded(usize),
    /// A video is done: it held `correction` frames more than its `Start` said (or fewer).
    Done {
        /// Decoded frames less the estimate.
        correction: i64,
    },
}

/// The receiver of [`DecodeEvent`]s (called from the decoding threads).
pub type DecodeHook = Arc<dyn Fn(DecodeEvent<'_>) + Send + Sync>;

/// Where a video's kept frames go while it decodes.
enum Sink {
    Memory,
    Cache(super::frame_cache::Writer),
}

/// The most threads one video decodes on (keyframe-aligned ranges; each holds a range of
/// processed frames: about 75 MB for libx264's 250-frame ranges of a 1920x1080 clip at 192x352).
const MAX_RANGE_WORKERS: usize = 4;

/// The fewest frames in a range decoded on its own (ranges split at IDR frames only).
const MIN_RANGE: u32 = 64;

/// The error the decoding thread stops with when the frames' consumer stopped first.
const CONSUMER_STOPPED: &str = "the frames' consumer stopped";

/// A video decoded once, or read from its frame cache entry: its kept frames cropped and
/// resized to the training size. With `decode_threads` of 2 or more an MP4 in several
/// keyframe-aligned ranges decodes on that many threads (at most [`MAX_RANGE_WORKERS`]);
/// else the decoding runs on its own thread, and the selection, crop and resize (and the
/// cache's writes) on this one, a few frames behind.
fn read_video(
    opts: &SequenceOptions,
    path: &Path,
    (width, height): (usize, usize),
    selector: &mut Selector,
    progress: Option<&DecodeHook>,
    decode_threads: usize,
) -> Result<Kept> {
    use super::frame_cache::{Contents, Key, Lookup};
    let (estimate, rate) = super::video::estimate(path)?;
    // The frames kept, about: all of them, or --fps of the stream's rate (a second view: the
    // first view's).
    let kept_estimate = match (&selector.only, opts.fps) {
        (Some(only), _) => only.len(),
        (None, Some(f)) if rate > f => ((estimate as f64 * f / rate).ceil() as usize + 1).min(estimate),
        _ => estimate,
    };
    let mut stale = None;
    let mut sink = match &opts.frame_cache {
        Some(dir) => {
            let mut key = Key::of(path, (width, height), opts.fps, opts.static_threshold)?;
            key.selection = selector.only.as_ref().map(|only| {
                let list: Vec<u8> = only.iter().flat_map(|i| (*i as u64).to_le_bytes()).collect();
                super::frame_cache::fnv1a(&list)
            });
            match super::frame_cache::lookup(dir, &key, kept_estimate)? {
                Lookup::Hit(frames, contents) => return Ok(Kept::cached(path, dir, frames, contents, selector)),
                Lookup::Miss(writer, why) => {
                    stale = why;
                    Sink::Cache(writer)
                }
            }
        }
        None => Sink::Memory,
    };
    let bytes = kept_estimate as u64 * (width * height * 3) as u64;
    if let (Sink::Memory, Some(have)) = (&sink, crate::device::host_memory()) {
        // Refused before the decoding, not when the memory runs out half-way.
        ensure!(
            (bytes as u128) < have as u128,
            "{}: keeping its {kept_estimate} frames at {width}x{height} in memory needs about {}, this machine has {}: \
             leave out --frames-in-memory (the frames are then read from the frame cache), or keep fewer with --fps",
            path.display(),
            crate::io::human_bytes(bytes as u128),
            crate::io::human_bytes(have as u128)
        );
    }
    if let Some(p) = progress {
        let cache = opts.frame_cache.as_deref().map(|d| (d, bytes));
        p(DecodeEvent::Start { video: path, frames: estimate, cache, stale: stale.as_deref() });
    }
    let mut kept = Kept::default();
    let (mut size, mut decoded) = (None, 0usize);
    let info = {
        // One decoded frame `i` at `time` of `stored` size: kept or not by its thumbnail,
        // then its frame at the training size into the sink.
        let mut accept = |i: usize,
                          time: f64,
                          stored: (usize, usize),
                          thumb: &mut dyn FnMut() -> Vec<f32>,
                          small: &mut dyn FnMut() -> RgbImage|
         -> Result<()> {
            decoded += 1;
            if let Some(p) = progress {
                p(DecodeEvent::Decoded(1));
            }
            size.get_or_insert(stored);
            if !selector.keep_with(i, time, thumb) {
                return Ok(());
            }
            match &mut sink {
                Sink::Memory => kept.frames.push(FrameData::Decoded(Arc::new(small()))),
                // The cached frames are listed once the entry is complete.
                Sink::Cache(w) => w.push(&small())?,
            }
            kept.push_times(time, i, video_stem(i));
            Ok(())
        };
        let resized = |img: &RgbImage| {
            let crop = centre_crop((img.width() as usize, img.height() as usize), (width, height));
            crate::resample::resize_region(img, crop, width, height, crate::resample::Filter::Lanczos3)
        };
        // A long clip on several threads: keyframe-aligned ranges, each frame's thumbnail and
        // training-size frame made beside its decoding (for every frame: which are kept is
        // decided here, in order).
        let process =
            |img: RgbImage| ((img.width() as usize, img.height() as usize), thumbnail_rgb(&img), resized(&img));
        let workers = decode_threads.min(MAX_RANGE_WORKERS);
        let parallel = super::video::decode_parallel(path, workers, MIN_RANGE, &process, &mut |i, time, p| {
            let (stored, thumb, small) = p;
            let mut small = Some(small);
            accept(i, time, stored, &mut || grey(&thumb), &mut || small.take().expect("made once"))
        })?;
        match parallel {
            Some(info) => info,
            // Else the decoding on its own thread, the selection and resize on this one.
            None => {
                let (info, consumed) = std::thread::scope(|scope| {
                    let (tx, rx) = std::sync::mpsc::sync_channel::<(usize, f64, RgbImage)>(4);
                    let decoder = scope.spawn(move || {
                        super::video::decode(path, &mut |i, time, img| {
                            tx.send((i, time, img)).map_err(|_| anyhow::anyhow!(CONSUMER_STOPPED))
                        })
                    });
                    let consumed = (|| -> Result<()> {
                        for (i, time, img) in rx {
                            let stored = (img.width() as usize, img.height() as usize);
                            accept(i, time, stored, &mut || thumbnail(&img), &mut || resized(&img))?;
                        }
                        Ok(())
                    })();
                    (decoder.join().expect("the decoding thread does not panic"), consumed)
                });
                // The consumer's error first: the decoder then only says that it stopped.
                consumed?;
                info?
            }
        }
    };
    if let Some(p) = progress {
        p(DecodeEvent::Done { correction: decoded as i64 - estimate as i64 });
    }
    kept.notes = info.notes(path);
    kept.decoded = decoded;
    kept.stored_size = size.with_context(|| format!("{}: no frames", path.display()))?;
    if let Sink::Cache(writer) = sink {
        let contents = Contents {
            stored_size: kept.stored_size,
            stored_index: kept.stored_index.clone(),
            times: kept.times.clone(),
            decoded,
            dropped_static: selector.dropped_static,
            dropped_fps: selector.dropped_fps,
            notes: kept.notes.clone(),
        };
        let frames = Arc::new(writer.finish(contents)?);
        kept.frames = (0..frames.len()).map(|i| FrameData::Cached(frames.clone(), i)).collect();
    }
    kept.beside_video(path);
    Ok(kept)
}

/// A video frame's stem (`depth/` is matched by it): its decoded index, six digits.
fn video_stem(index: usize) -> String {
    format!("{index:06}")
}

impl Kept {
    /// A video's kept frames from its frame cache entry in `dir`, and the selection's counts
    /// as they were.
    fn cached(
        path: &Path,
        dir: &Path,
        frames: super::frame_cache::Frames,
        contents: super::frame_cache::Contents,
        selector: &mut Selector,
    ) -> Self {
        let frames = Arc::new(frames);
        let super::frame_cache::Contents {
            stored_size,
            stored_index,
            times,
            decoded,
            dropped_static,
            dropped_fps,
            mut notes,
        } = contents;
        (selector.dropped_static, selector.dropped_fps) = (dropped_static, dropped_fps);
        notes.push(format!("{}: {} frames from the frame cache {}", path.display(), frames.len(), dir.display()));
        let mut kept = Kept {
            frames: (0..frames.len()).map(|i| FrameData::Cached(frames.clone(), i)).collect(),
            stems: stored_index.iter().map(|&i| video_stem(i)).collect(),
            stored_index,
            times,
            stored_size,
            decoded,
            notes,
            ..Kept::default()
        };
        kept.beside_video(path);
        kept
    }

    /// The files beside a video: `<stem>.poses.txt` and `<stem>.speeds.txt`.
    fn beside_video(&mut self, path: &Path) {
        let stem = path.file_stem().unwrap_or_default().to_string_lossy();
        self.poses_file = Some(path.with_file_name(format!("{stem}.poses.txt"))).filter(|p| p.is_file());
        self.speeds_file = Some(path.with_file_name(format!("{stem}.speeds.txt"))).filter(|p| p.is_file());
    }
}

/// Opens sequence `path` of folder `dir` for training at `width x height`: every frame is
/// read once (sizes checked, static frames found; a video is decoded at the training size,
/// into the frame cache where the options name one, else into memory, on up to
/// `decode_threads` threads); with `stereo`, its stereo rig's second view too.
#[allow(clippy::too_many_arguments)]
pub fn open_sequence(
    opts: &SequenceOptions,
    dir: &Path,
    name: &str,
    path: &Path,
    size: (usize, usize),
    progress: Option<&DecodeHook>,
    decode_threads: usize,
    stereo: Option<Stereo>,
) -> Result<Sequence> {
    let mut selector = Selector::new(opts);
    let kept = if path.is_dir() {
        read_folder(opts, path, &mut selector)?
    } else {
        read_video(opts, path, size, &mut selector, progress, decode_threads)?
    };
    let Kept {
        frames,
        stored_index,
        stems,
        times,
        stored_size,
        decoded,
        depth_dir,
        poses_file,
        speeds_file,
        mut notes,
    } = kept;
    let right = match stereo {
        Some(stereo) => {
            let (right, note) = open_right_view(
                opts,
                dir,
                path,
                size,
                (stored_size, decoded, &stored_index),
                progress,
                decode_threads,
                stereo,
            )?;
            notes.extend(note);
            Some(right)
        }
        None => None,
    };
    let needed = stored_index.last().map_or(0, |&i| i + 1);
    // An image folder's frame times need its rate: without it, its speeds give no distance.
    let timed = !path.is_dir() || opts.source_fps.is_some();
    let speeds_without_rate = speeds_file.clone().filter(|_| !timed);
    let speeds = match speeds_file.filter(|_| timed) {
        Some(p) => {
            let v = read_speeds(&p)?;
            ensure!(v.len() >= needed, "{}: {} speeds for {needed} frames", p.display(), v.len());
            Some(Arc::new(v))
        }
        None => None,
    };
    let (k_stored, k_source) = intrinsics(opts, dir, path, stored_size)?;
    let k_reference = match opts.learn_intrinsics {
        Some(_) => cam_txt(dir, path, stored_size)?,
        None => None,
    };
    let poses = match poses_file {
        Some(p) => {
            let poses = super::kitti::read_poses(&p)?;
            let needed = stored_index.last().map_or(0, |&i| i + 1);
            ensure!(poses.len() >= needed, "{}: {} poses for {needed} frames", p.display(), poses.len());
            Some(Arc::new(poses))
        }
        None => None,
    };
    ensure!(
        stored_index.len() > 1 || selector.dropped_static == 0,
        "{}: every frame is static (the camera does not move): a still camera cannot train self-supervised depth, \
         which needs the parallax of a moving one",
        path.display()
    );
    Ok(Sequence {
        name: name.to_string(),
        path: path.to_path_buf(),
        frames,
        stored_index,
        stems,
        k_stored,
        k_source,
        k_reference,
        stored_size,
        crop: centre_crop(stored_size, size),
        poses,
        speeds,
        speeds_without_rate,
        times,
        depth_dir,
        stored_frames: decoded,
        right,
        dropped_static: selector.dropped_static,
        dropped_fps: selector.dropped_fps,
        notes,
    })
}

/// The stereo rig's second view of sequence `path` (`first`: the first view's stored size,
/// frame count and kept stored frames): the same frames kept, its size and frame count
/// checked against the first view's, and the pair's transform (`--stereo-baseline`, else
/// `stereo.txt`); with the notes of its decoding.
#[allow(clippy::too_many_arguments)]
fn open_right_view(
    opts: &SequenceOptions,
    dir: &Path,
    path: &Path,
    size: (usize, usize),
    (stored_size, stored_frames, kept): ((usize, usize), usize, &[usize]),
    progress: Option<&DecodeHook>,
    decode_threads: usize,
    stereo: Stereo,
) -> Result<(RightView, Vec<String>)> {
    let right = right_view_path(path).with_context(|| {
        format!(
            "{}: --stereo reads each sequence's second camera, and {} is not there (a stereo rig: the right camera's \
             frames in NAME{RIGHT_SUFFIX}/ beside NAME/, or its video NAME{RIGHT_SUFFIX}.mp4 beside NAME.mp4)",
            path.display(),
            right_view_expected(path)
        )
    })?;
    let (transform, transform_source) = match stereo {
        Stereo::Baseline(b) => (crate::geometry::mat4_translation([-b, 0.0, 0.0]), format!("--stereo-baseline {b}")),
        Stereo::Calibrated => {
            let (own, shared) = sidecar_paths(dir, path, "stereo.txt");
            let file = [&own, &shared].into_iter().find(|p| p.is_file()).with_context(|| {
                format!(
                    "{}: no stereo baseline: write it to {} or {} (one number: the baseline in metres, the right \
                     camera along +x; or three: its centre x y z in the left camera's frame), or give --stereo-baseline B",
                    path.display(),
                    own.display(),
                    shared.display()
                )
            })?;
            (read_stereo_txt(file)?, file.display().to_string())
        }
    };
    let mismatch = |n: usize| {
        anyhow::anyhow!(
            "{}: {n} frames, and {} has {stored_frames}: a stereo rig's two views hold the same frames, one per \
             moment",
            right.display(),
            path.display()
        )
    };
    let (frames, notes) = if right.is_dir() {
        let files = image_files(&right)?;
        if files.len() != stored_frames {
            return Err(mismatch(files.len()));
        }
        let mut frames = Vec::with_capacity(kept.len());
        for &i in kept {
            crate::stop::check()?;
            let (w, h) =
                image::image_dimensions(&files[i]).with_context(|| format!("cannot read {}", files[i].display()))?;
            ensure!(
                (w as usize, h as usize) == stored_size,
                "{} is {w}x{h}, the first view's frames {}x{}: a stereo rig's two views share one size",
                files[i].display(),
                stored_size.0,
                stored_size.1
            );
            frames.push(FrameData::File(files[i].clone()));
        }
        (frames, Vec::new())
    } else {
        let mut selector = Selector::fixed(kept.to_vec());
        let got = read_video(opts, &right, size, &mut selector, progress, decode_threads)?;
        if got.decoded != stored_frames {
            return Err(mismatch(got.decoded));
        }
        ensure!(
            got.stored_size == stored_size,
            "{} is {}x{}, {} is {}x{}: a stereo rig's two views share one size",
            right.display(),
            got.stored_size.0,
            got.stored_size.1,
            path.display(),
            stored_size.0,
            stored_size.1
        );
        (got.frames, got.notes)
    };
    Ok((RightView { path: right, frames, transform, transform_source }, notes))
}

/// `open(item)` for every item, on as many threads at once as the machine has cores (each
/// video's decoding takes a second thread of its own), the results in the items' order.
fn open_parallel<T: Sync, R: Send>(items: &[T], open: impl Fn(&T) -> Result<R> + Sync) -> Vec<Result<R>> {
    let workers = std::thread::available_parallelism().map_or(1, |n| n.get()).min(items.len()).max(1);
    let next = std::sync::atomic::AtomicUsize::new(0);
    let results: Vec<std::sync::Mutex<Option<Result<R>>>> = items.iter().map(|_| Default::default()).collect();
    std::thread::scope(|scope| {
        for _ in 0..workers {
            scope.spawn(|| {
                loop {
                    let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    let Some(item) = items.get(i) else { break };
                    let r = open(item);
                    // Past an error no other item is started: it is reported, in order.
                    let failed = r.is_err();
                    *results[i].lock().expect("no poisoned result") = Some(r);
                    if failed {
                        next.fetch_max(items.len(), std::sync::atomic::Ordering::Relaxed);
                    }
                }
            });
        }
    });
    let mut out = Vec::with_capacity(items.len());
    for r in results {
        match r.into_inner().expect("no poisoned result") {
            Some(r) => out.push(r),
            // Not started after an earlier item's error: that error comes first.
            None => break,
        }
    }
    out
}

/// Which part of the sequences a data set reads.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Part {
    /// The training part.
    Train,
    /// The validation part (`--val-sequences`, or each sequence's end).
    Val,
}

/// The sequences of a run, opened, and the samples of one part: `(sequence, kept frame)`
/// targets whose neighbours (`frame_ids`) lie in the same sequence and part.
pub struct SequenceSet {
    /// Every sequence opened, in name order.
    pub sequences: Vec<Sequence>,
    /// As split lines: folder = the sequence's name, frame = the kept frame.
    pub lines: Vec<SplitLine>,
    /// Per sequence, the kept frames of this part (`start..end`).
    pub ranges: Vec<std::ops::Range<usize>>,
    /// Learned intrinsics: one camera for all, or one per sequence.
    pub learn: Option<LearnIntrinsics>,
}

impl SequenceSet {
    /// Opens the sequences of `opts` for `part` at the training size; with no validation
    /// folder, the last `val_fraction` of each sequence is the validation part (a sequence
    /// too short to give both parts a target trains whole).
    pub fn open(opts: &SequenceOptions, part: Part, frame_ids: &[i32], size: (usize, usize)) -> Result<Self> {
        Self::open_with(opts, part, frame_ids, size, None, None)
    }

    /// [`Self::open`], reporting the videos' decoding to `progress`, with each sequence's
    /// stereo rig's second view where `stereo` is given ([`RightView`]). The sequences are
    /// read in parallel (as many at once as the machine has cores); the first error in name
    /// order is the one returned.
    pub fn open_with(
        opts: &SequenceOptions,
        part: Part,
        frame_ids: &[i32],
        size: (usize, usize),
        progress: Option<&DecodeHook>,
        stereo: Option<Stereo>,
    ) -> Result<Self> {
        opts.check()?;
        let dir = match (part, &opts.val_dir) {
            (Part::Val, Some(v)) => v.clone(),
            _ => opts.dir.clone(),
        };
        let (lo, hi) = (*frame_ids.iter().min().unwrap_or(&0), *frame_ids.iter().max().unwrap_or(&0));
        let span = (hi - lo) as usize + 1;
        let mut sequences = Vec::new();
        let mut ranges = Vec::new();
        let mut lines = Vec::new();
        let found = discover(&dir)?;
        // The cores shared: the sequences opened at once, and each video's decoding threads.
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        let threads = (cores / found.len().min(cores)).max(1);
        let opened = open_parallel(&found, |(name, path)| {
            open_sequence(opts, &dir, name, path, size, progress, threads, stereo)
        });
        for ((name, path), seq) in found.iter().zip(opened) {
            let seq = seq?;
            let n = seq.len();
            let range = if opts.val_dir.is_some() {
                0..n
            } else {
                let held = (n as f64 * opts.val_fraction).ceil() as usize;
                let split = n - held;
                // Both parts need a target (span frames each), else the whole trains.
                let both = held >= span && split >= span;
                match (part, both) {
                    (Part::Train, true) => 0..split,
                    (Part::Val, true) => split..n,
                    (Part::Train, false) => 0..n,
                    (Part::Val, false) => 0..0,
                }
            };
            ensure!(
                part == Part::Val || range.len() >= span,
                "{}: {} frames kept ({} static, {} by --fps), fewer than the {span} that --frame-ids {:?} need",
                path.display(),
                n,
                seq.dropped_static,
                seq.dropped_fps,
                frame_ids
            );
            for t in range.clone() {
                if (t as i64 + lo as i64) >= range.start as i64 && (t as i64 + hi as i64) < range.end as i64 {
                    lines.push(SplitLine { folder: name.clone(), frame: t as u32, side: Side::Left });
                }
            }
            sequences.push(seq);
            ranges.push(range);
        }
        ensure!(part == Part::Val || !lines.is_empty(), "{}: no training samples", dir.display());
        Ok(Self { sequences, lines, ranges, learn: opts.learn_intrinsics })
    }

    /// The bytes the opened sequences hold in memory: videos' frames decoded into memory
    /// (none with a frame cache: those are read per sample), and per kept frame its
    /// bookkeeping (where its pixels are, its index, stem and time, its sample line).
    pub fn resident_bytes(&self) -> u128 {
        let per_frame = (std::mem::size_of::<FrameData>()
            + std::mem::size_of::<usize>()
            + std::mem::size_of::<String>()
            + 8
            + std::mem::size_of::<f64>()
            + std::mem::size_of::<SplitLine>()
            + self.sequences.first().map_or(0, |s| s.name.len())) as u128;
        let pixels: u128 = self
            .sequences
            .iter()
            .flat_map(|s| s.frames.iter().chain(s.right.iter().flat_map(|r| &r.frames)))
            .map(|f| match f {
                FrameData::Decoded(img) => img.as_raw().len() as u128,
                _ => 0,
            })
            .sum();
        let second = std::mem::size_of::<FrameData>() as u128;
        let frames = |s: &Sequence| s.len() as u128 * (per_frame + if s.right.is_some() { second } else { 0 });
        pixels + self.sequences.iter().map(frames).sum::<u128>()
    }

    /// The sequence a line names.
    pub fn sequence(&self, line: &SplitLine) -> &Sequence {
        self.sequences.iter().find(|s| s.name == line.folder).expect("a line of this set")
    }

    /// The learned camera of a line's sequence: its index with one per sequence, else 0.
    pub fn camera_of(&self, line: &SplitLine) -> usize {
        match self.learn {
            Some(LearnIntrinsics::PerSequence) => {
                self.sequences.iter().position(|s| s.name == line.folder).expect("a line of this set")
            }
            _ => 0,
        }
    }

    /// The learned cameras' starting intrinsics at the training size: per sequence, or
    /// their mean for one shared camera.
    pub fn initial_cameras(&self, width: usize, height: usize) -> Vec<[f64; 4]> {
        let per: Vec<[f64; 4]> = self.sequences.iter().map(|s| s.k_at(width, height)).collect();
        match self.learn {
            Some(LearnIntrinsics::PerSequence) => per,
            _ => {
                let n = per.len() as f64;
                vec![std::array::from_fn(|j| per.iter().map(|k| k[j]).sum::<f64>() / n)]
            }
        }
    }

    /// The learned intrinsics `values` (per camera, at the training size `width x height`)
    /// in pixels of the stored frames, for `RUN/intrinsics.json`: `fx, fy, cx, cy` and the
    /// stored `width, height` of the first sequence, and under `sequences` every other one
    /// whose K differs; each with its `error` against the sequence's `cam.txt` where it has
    /// one (focal lengths relative, the principal point in pixels).
    pub fn learned_report(&self, values: &[[f64; 4]], width: usize, height: usize) -> serde_json::Value {
        let entry = |i: usize, s: &Sequence| {
            let k = s.k_stored_of(values[if values.len() == 1 { 0 } else { i }], width, height);
            let mut e = serde_json::json!({"fx": k[0], "fy": k[1], "cx": k[2], "cy": k[3],
                "width": s.stored_size.0, "height": s.stored_size.1});
            if let Some((r, from)) = &s.k_reference {
                e["error"] = serde_json::json!({"fx": k[0] / r[0] - 1.0, "fy": k[1] / r[1] - 1.0,
                    "cx_px": k[2] - r[2], "cy_px": k[3] - r[3], "against": from});
            }
            e
        };
        let mut report = entry(0, &self.sequences[0]);
        report["sequence"] = self.sequences[0].name.clone().into();
        let mut others = serde_json::Map::new();
        for (i, s) in self.sequences.iter().enumerate().skip(1) {
            let e = entry(i, s);
            // Listed where the K or its error differs from the first's (`against` aside).
            let plain = |v: &serde_json::Value| {
                let mut v = v.clone();
                if let Some(err) = v.get_mut("error").and_then(|e| e.as_object_mut()) {
                    err.remove("against");
                }
                v.as_object_mut().map(|o| o.remove("sequence"));
                v
            };
            if plain(&e) != plain(&report) {
                others.insert(s.name.clone(), e);
            }
        }
        if !others.is_empty() {
            report["sequences"] = serde_json::Value::Object(others);
        }
        report
    }

    /// What was read, per sequence, for the run's log: frames kept, dropped, the K's source.
    pub fn summary(&self) -> serde_json::Value {
        let per: Vec<serde_json::Value> = self
            .sequences
            .iter()
            .zip(&self.ranges)
            .map(|(s, r)| {
                serde_json::json!({"name": s.name, "frames": s.len(), "in_part": r.len(),
                    "dropped_static": s.dropped_static, "dropped_fps": s.dropped_fps,
                    "size": [s.stored_size.0, s.stored_size.1], "k": s.k_stored, "k_from": s.k_source,
                    "k_reference": s.k_reference.as_ref().map(|r| serde_json::json!({"k": r.0, "from": r.1})),
                    "right": s.right.as_ref().map(|r| serde_json::json!({"path": r.path, "transform_from": r.transform_source,
                        "baseline_m": crate::geometry::translation_length(&r.transform)}))})
            })
            .collect();
        serde_json::Value::Array(per)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The stored frames `--fps target` keeps of a clip at `rate` (no frame static).
    fn kept(rate: f64, target: f64, frames: usize) -> Vec<usize> {
        let opts = SequenceOptions { fps: Some(target), static_threshold: 0.0, ..SequenceOptions::new(PathBuf::new()) };
        let mut s = Selector::new(&opts);
        // Each frame differs from the last (a rising grey level), so none is static.
        (0..frames).filter(|&i| s.keep_with(i, i as f64 / rate, || vec![i as f32])).collect()
    }

    #[test]
    fn fps_keeps_the_first_frame_of_each_interval() {
        assert_eq!(kept(30.0, 10.0, 10), vec![0, 3, 6, 9]);
        assert_eq!(kept(10.0, 5.0, 9), vec![0, 2, 4, 6, 8]);
        assert_eq!(kept(10.0, 8.0, 20).len(), 16, "8 of every 10 frames");
        assert_eq!(kept(10.0, 20.0, 5), vec![0, 1, 2, 3, 4], "a rate above the clip's keeps every frame");
        // Timestamps a little early still fall in their interval.
        let opts = SequenceOptions { fps: Some(10.0), static_threshold: 0.0, ..SequenceOptions::new(PathBuf::new()) };
        let mut s = Selector::new(&opts);
        let times = [0.0, 0.0333, 0.0666, 0.0999, 0.1333, 0.1666, 0.1999];
        let got: Vec<usize> = (0..7).filter(|&i| s.keep_with(i, times[i], || vec![i as f32])).collect();
        assert_eq!(got, vec![0, 3, 6]);
        assert_eq!(s.dropped_fps, 4);
    }
}
