//! Monodepth2's `KITTIRAWDataset` for monocular training: split lines `folder frame side`,
//! frames `frame + id` for each of `frame_ids` from `image_0{2,3}/data/`, resized to the
//! training size (Lanczos, PIL's filter), the target also at 1/2 .. 1/8 for smoothness, and
//! normalised intrinsics from the calibration files (or Monodepth2's KITTI default) scaled to
//! the training size. Training samples are augmented as Monodepth2 does: horizontal flip with
//! p = 0.5 and, with p = 0.5, colour jitter (brightness, contrast, saturation in 0.8–1.2, hue
//! ± 0.1, in a random order), one for every frame (Monodepth2) or one per frame (the official
//! SwinDepth trainer, [`JitterDraws`]); the networks see the jittered frames, the loss the
//! plain ones. With stereo the other camera of the pair is one more
//! source; the KITTI odometry layout reads as Monodepth2's `KITTIOdomDataset`. The synthetic
//! world is in the same layout.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail, ensure};
use burn::tensor::{Device, Tensor};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use super::augment::{ColorJitter, JitterDraws};
use super::kitti::{
    CameraCalib, KITTI_DEFAULT_K, Layout, Side, SplitLine, gt_depth_path, lidar_depth_map, read_velodyne, velodyne_path,
};
use super::sequences::{Part, SequenceOptions, SequenceSet};
use crate::geometry::{Mat4, mat4_mul, mat4_rigid_inverse, mirror_x};
use crate::map::Map;

/// How a dataset is read.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct DatasetOptions {
    /// The data folder: KITTI raw, or the folder of sequences.
    pub root: PathBuf,
    /// Training size.
    pub height: usize,
    /// Training width.
    pub width: usize,
    /// Frame offsets, the target (0) first: Monodepth2's `[0, -1, 1]` (`[0]` to read targets only).
    pub frame_ids: Vec<i32>,
    /// Image extension: `jpg` (Monodepth2's default) or `png`.
    pub ext: String,
    /// Number of decoder scales (targets at 1/2^s for s < scales).
    pub scales: usize,
    /// Use [`KITTI_DEFAULT_K`] instead of the calibration files.
    pub kitti_default_k: bool,
    /// Also read the other camera of the stereo pair as a source view (Monodepth2's frame
    /// `"s"`, `--use_stereo`), with the pair's fixed transform.
    #[serde(default)]
    pub stereo: Option<Stereo>,
    /// Also resize the source frames to every decoder scale (Monodepth2's
    /// `--v1_multiscale` compares each scale at its own resolution).
    #[serde(default)]
    pub scaled_sources: bool,
    /// The KITTI folder layout under `root` (raw, or odometry with Monodepth2's intrinsics).
    #[serde(default)]
    pub layout: Layout,
    /// One colour jitter per sample (Monodepth2) or per frame (the official trainer).
    #[serde(default)]
    pub color_jitter: JitterDraws,
}

/// Where the stereo pair's transform comes from.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Stereo {
    /// The calibration (`P_rect_02`, `P_rect_03`): the depth comes out in metres.
    Calibrated,
    /// A baseline in metres along x, Monodepth2's `stereo_T` (0.1: its convention, evaluated
    /// with `--pred-depth-scale 5.4` on KITTI).
    Baseline(f64),
}

impl DatasetOptions {
    /// Target frames only (what evaluation reads) of a synthetic world (`swindepth synth`:
    /// PNG, its own calibration) at `height x width`, with every decoder scale's target.
    pub fn synth_targets(root: PathBuf, height: usize, width: usize) -> Self {
        Self {
            root,
            height,
            width,
            frame_ids: vec![0],
            ext: "png".into(),
            scales: 4,
            kitti_default_k: false,
            stereo: None,
            scaled_sources: false,
            layout: Layout::Raw,
            color_jitter: JitterDraws::PerSample,
        }
    }
}

/// One loaded sample (planar `[3, H, W]` images in [0, 1] at the training size).
pub struct Sample {
    /// Frame height at the training size.
    pub height: usize,
    /// Frame width at the training size.
    pub width: usize,
    /// Frames in `frame_ids` order, not jittered (the loss's images).
    pub color: Vec<Vec<f32>>,
    /// The same frames as the networks see them (jittered when augmenting).
    pub color_aug: Vec<Vec<f32>>,
    /// The target at scales 1.. (`[3, H/2^s, W/2^s]`); scale 0 is `color[0]`.
    pub target_scaled: Vec<Vec<f32>>,
    /// With [`DatasetOptions::scaled_sources`], the sources (`color[1..]`, not jittered) at
    /// scales 1..: `sources_scaled[s - 1][i]`; empty otherwise.
    pub sources_scaled: Vec<Vec<Vec<f32>>>,
    /// Intrinsics `(fx, fy, cx, cy)` in pixels of the training size.
    pub k: [f64; 4],
    /// Ground-truth depth in metres at its own size (0 = none), when asked for and present;
    /// flipped with the sample.
    pub depth_gt: Option<Map>,
    /// Per source frame (in `frame_ids` order after the target), the true camera motion from
    /// the target ([`Dataset::relative_motion`], mirrored with the sample), where the data set
    /// has poses.
    pub motion: Vec<Option<Mat4>>,
    /// The index of the sample's camera among the learned intrinsics (`--intrinsics learn`;
    /// 0 with one camera) and whether the sample is mirrored.
    pub camera: usize,
    /// Whether the sample is mirrored (left-right).
    pub flipped: bool,
    /// Per source frame, the distance in metres travelled from the target
    /// ([`Dataset::travelled`]), where the data set has poses or speeds.
    pub travelled: Vec<Option<f64>>,
    /// With stereo, the transform from the target camera into the other camera of the pair
    /// (mirrored with the sample: a mirrored left image is a right camera's view), whose
    /// image is the last of `color` (after the `frame_ids` sources).
    pub stereo: Option<Mat4>,
}

impl Sample {
    /// The (un-jittered) target frame as a batch of one, `[1, 3, H, W]`.
    pub fn target_tensor(&self, device: &Device) -> Tensor<4> {
        let target = crate::io::PlanarRgb { height: self.height, width: self.width, data: self.color[0].clone() };
        target.tensor(device)
    }
}

/// A split file read against a data folder.
pub struct Dataset {
    /// How the data set is read.
    pub opts: DatasetOptions,
    /// The split file the samples come from.
    pub split_file: PathBuf,
    /// One line per sample: folder, frame and side.
    pub lines: Vec<SplitLine>,
    /// Normalised intrinsics per (date folder, camera).
    k_norm: HashMap<(String, u8), [f64; 4]>,
    /// Image size `(width, height)` per (date folder, camera) from the calibration.
    sizes: HashMap<(String, u8), (usize, usize)>,
    /// Camera poses per (drive folder, side), read when first asked for.
    poses: std::sync::Mutex<HashMap<(String, Side), DrivePoses>>,
    /// The source when it is a folder of sequences ([`super::sequences`]): its lines are
    /// `(sequence name, kept frame)`; otherwise the KITTI raw layout under `opts.root`.
    sequences: Option<std::sync::Arc<SequenceSet>>,
    /// With stereo, the pair's transform from each (date folder, side) camera into the other.
    stereo_t: HashMap<(String, Side), Mat4>,
}

/// The camera-to-world poses of a drive's frames, where it has them.
type DrivePoses = Option<std::sync::Arc<Vec<Mat4>>>;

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
        let (mut k_norm, mut sizes) = (HashMap::new(), HashMap::new());
        if opts.layout == Layout::Odometry {
            // Monodepth2's KITTIOdomDataset: its default intrinsics, no size check.
            if let Some((i, l)) =
                lines.iter().enumerate().find(|(_, l)| super::kitti::odometry_sequence(&l.folder).is_err())
            {
                bail!(
                    "{}:{}: '{}': the odometry layout's lines are `SEQUENCE FRAME l|r` (Monodepth2's odom split, e.g. \
                     `8 4056 r`)",
                    split_file.display(),
                    i + 1,
                    l
                );
            }
        } else if !opts.kitti_default_k {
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
                k_norm.insert(key.clone(), [fx / w, fy / h, cx / w, cy / h]);
                sizes.insert(key, calib.size);
            }
        }
        let mut stereo_t = HashMap::new();
        if let Some(stereo) = opts.stereo {
            for (i, l) in lines.iter().enumerate() {
                let key = (date_of(&l.folder), l.side);
                if stereo_t.contains_key(&key) {
                    continue;
                }
                let t = match stereo {
                    Stereo::Calibrated => opts
                        .layout
                        .stereo_transform(&opts.root, &l.folder, l.side)
                        .with_context(|| format!("{}:{}: the stereo pair of '{}'", split_file.display(), i + 1, l))?,
                    Stereo::Baseline(b) => {
                        let sign = if l.side == Side::Left { -1.0 } else { 1.0 };
                        crate::geometry::mat4_translation([sign * b, 0.0, 0.0])
                    }
                };
                stereo_t.insert(key, t);
                // The other camera's image size, for the frame check.
                let other = (date_of(&l.folder), l.side.other().camera());
                if opts.layout == Layout::Raw && !opts.kitti_default_k && !sizes.contains_key(&other) {
                    let calib = CameraCalib::read(&opts.root.join(&other.0), other.1).with_context(|| {
                        format!("{}:{}: calibration for '{}'", split_file.display(), i + 1, l.folder)
                    })?;
                    sizes.insert(other, calib.size);
                }
            }
        }
        let poses = Default::default();
        Ok(Self { opts, split_file: split_file.to_path_buf(), lines, k_norm, sizes, poses, sequences: None, stereo_t })
    }

    /// The `part` of a folder of sequences as a data set (every frame read once: sizes,
    /// static frames, intrinsics; see [`super::sequences`]). `opts.root` is the folder.
    pub fn open_sequences(opts: DatasetOptions, seq: &SequenceOptions, part: Part) -> Result<Self> {
        Self::open_sequences_with(opts, seq, part, None)
    }

    /// [`Self::open_sequences`], reporting the videos' decoding to `progress`.
    pub fn open_sequences_with(
        opts: DatasetOptions,
        seq: &SequenceOptions,
        part: Part,
        progress: Option<&super::sequences::DecodeHook>,
    ) -> Result<Self> {
        ensure!(opts.frame_ids.first() == Some(&0), "frame ids {:?} must start with 0 (the target)", opts.frame_ids);
        let set = SequenceSet::open_with(seq, part, &opts.frame_ids, (opts.width, opts.height), progress, opts.stereo)?;
        let dir =
            if part == Part::Val { seq.val_dir.clone().unwrap_or_else(|| seq.dir.clone()) } else { seq.dir.clone() };
        Ok(Self {
            opts,
            split_file: dir,
            lines: set.lines.clone(),
            k_norm: HashMap::new(),
            sizes: HashMap::new(),
            poses: Default::default(),
            sequences: Some(std::sync::Arc::new(set)),
            stereo_t: HashMap::new(),
        })
    }

    /// The sequences behind this data set, when it reads a folder of them.
    pub fn sequences(&self) -> Option<&SequenceSet> {
        self.sequences.as_deref()
    }

    /// Frame `line.frame + id` at its stored size (a sequence's: cropped to the training
    /// aspect ratio).
    fn frame_image(&self, line: &SplitLine, id: i32) -> Result<image::RgbImage> {
        let frame = line.frame as i64 + id as i64;
        ensure!(frame >= 0, "'{line}': frame {} {id:+} is before the first frame", line.frame);
        if let Some(set) = &self.sequences {
            return set.sequence(line).frame(frame as usize);
        }
        let path = self.opts.layout.image_path(&self.opts.root, &line.folder, line.side, frame as u32, &self.opts.ext);
        crate::io::open_rgb8(&path)
    }

    /// Samples in the data set.
    pub fn len(&self) -> usize {
        self.lines.len()
    }

    /// Whether the data set has no sample.
    pub fn is_empty(&self) -> bool {
        self.lines.is_empty()
    }

    fn frame_path(&self, line: &SplitLine, id: i32) -> Option<PathBuf> {
        let frame = line.frame as i64 + id as i64;
        (frame >= 0).then(|| {
            self.opts.layout.image_path(&self.opts.root, &line.folder, line.side, frame as u32, &self.opts.ext)
        })
    }

    /// Checks before training that every frame and neighbour of every line exists, is a
    /// whole image (header and end marker) of the calibrated size, and, `with_depth`, that
    /// the line's ground truth (where it has one) is readable; the first bad line is named
    /// with its line number.
    pub fn check_files(&self, with_depth: bool) -> Result<()> {
        if let Some(set) = &self.sequences {
            // Every frame was read when the sequences were opened; their depth here, its
            // size from the PNG header.
            if with_depth {
                for i in 0..self.lines.len() {
                    if let Some(p) = self.depth_gt_path(i) {
                        check_depth_gt(&p).with_context(|| format!("'{}'", self.lines[i]))?;
                        let (w, h) =
                            image::image_dimensions(&p).with_context(|| format!("cannot read {}", p.display()))?;
                        let (fw, fh) = set.sequence(&self.lines[i]).stored_size;
                        ensure!(
                            (w as usize, h as usize) == (fw, fh),
                            "{} is {w}x{h}, the sequence's frames {fw}x{fh}: a depth map has its frame's size",
                            p.display()
                        );
                    }
                }
            }
            return Ok(());
        }
        let bad = self.lines.par_iter().enumerate().find_map_first(|(i, line)| {
            if let Err(e) = crate::stop::check() {
                return Some((i, e));
            }
            let frames = self.opts.frame_ids.iter().map(|&id| self.check_frame(line, id));
            let frames = frames.chain(self.opts.stereo.map(|_| self.check_stereo_frame(line)));
            let depth = with_depth.then(|| self.depth_gt_path(i).map_or(Ok(()), |p| check_depth_gt(&p)));
            frames.chain(depth).find_map(|r| r.err()).map(|e| (i, e))
        });
        if let Some((i, problem)) = bad {
            bail!("{}:{}: '{}': {problem:#}", self.split_file.display(), i + 1, self.lines[i]);
        }
        Ok(())
    }

    /// Frame `line.frame + id`: present, whole, and of the size its calibration states.
    fn check_frame(&self, line: &SplitLine, id: i32) -> Result<()> {
        let p = self
            .frame_path(line, id)
            .with_context(|| format!("frame {} {id:+} is before the first frame", line.frame))?;
        ensure!(p.is_file(), "missing image {}", p.display());
        self.check_image(&p, line, line.side)
    }

    /// The image `p` of `line`'s drive seen by `side`'s camera: whole, and of the size its
    /// calibration states (where the layout has one).
    fn check_image(&self, p: &Path, line: &SplitLine, side: Side) -> Result<()> {
        let (w, h) = image::image_dimensions(p).with_context(|| format!("cannot decode {}", p.display()))?;
        crate::io::check_complete(p)?;
        if let Some(&(cw, ch)) = self.sizes.get(&(date_of(&line.folder), side.camera())) {
            ensure!(
                (w as usize, h as usize) == (cw, ch),
                "{} is {w}x{h}, but the calibration's S_rect_0{} says {cw}x{ch}",
                p.display(),
                side.camera()
            );
        }
        Ok(())
    }

    /// The other camera's image of `line`'s frame: present, whole, of its calibrated size.
    fn check_stereo_frame(&self, line: &SplitLine) -> Result<()> {
        let other = line.side.other();
        let p = self.opts.layout.image_path(&self.opts.root, &line.folder, other, line.frame, &self.opts.ext);
        ensure!(
            p.is_file(),
            "missing image {}: stereo reads the other camera of the pair (image_0{}) beside image_0{}",
            p.display(),
            other.camera(),
            line.side.camera()
        );
        self.check_image(&p, line, other)
    }

    /// The true camera motion from line `index`'s target frame to its frame `frame + id`
    /// (`inv(P_source) P_target`: target-camera points into the source camera, as the pose
    /// network predicts it), where the data set has poses.
    pub fn relative_motion(&self, index: usize, id: i32) -> Result<Option<Mat4>> {
        let line = &self.lines[index];
        if let Some(set) = &self.sequences {
            let source = (line.frame as i64 + id as i64) as usize;
            return Ok(set.sequence(line).relative_motion(line.frame as usize, source));
        }
        let key = (line.folder.clone(), line.side);
        let poses = {
            let mut cache = self.poses.lock().unwrap_or_else(|e| e.into_inner());
            match cache.get(&key) {
                Some(p) => p.clone(),
                None => {
                    let p = self
                        .opts
                        .layout
                        .camera_poses(&self.opts.root, &line.folder, line.side)?
                        .map(std::sync::Arc::new);
                    cache.insert(key, p.clone());
                    p
                }
            }
        };
        let Some(poses) = poses else { return Ok(None) };
        let (target, source) = (line.frame as i64, line.frame as i64 + id as i64);
        let get = |f: i64| usize::try_from(f).ok().and_then(|f| poses.get(f));
        Ok(get(target).zip(get(source)).map(|(t, s)| mat4_mul(&mat4_rigid_inverse(s), t)))
    }

    /// The distance in metres travelled from line `index`'s target frame to its frame
    /// `frame + id`: the true motion's length, or (a sequence with `speeds.txt`) its speeds
    /// over the time between the frames.
    pub fn travelled(&self, index: usize, id: i32) -> Result<Option<f64>> {
        let line = &self.lines[index];
        if let Some(set) = &self.sequences {
            let source = (line.frame as i64 + id as i64) as usize;
            return Ok(set.sequence(line).travelled(line.frame as usize, source));
        }
        Ok(self.relative_motion(index, id)?.map(|m| crate::geometry::translation_length(&m)))
    }

    /// Checks that every line has what known motion needs to each of its source frames: the
    /// true motion (`poses`, `--motion poses`) or the distance travelled (`--motion
    /// velocity`); the first line without is named.
    pub fn check_motion(&self, poses: bool) -> Result<()> {
        for i in 0..self.lines.len() {
            for &id in &self.opts.frame_ids[1..] {
                let line = &self.lines[i];
                let speeds_only = self.sequences.as_ref().is_some_and(|s| s.sequence(line).has_speeds_only());
                if poses && speeds_only {
                    bail!(
                        "{}: '{}' has speeds (speeds.txt) but no poses: --motion poses needs poses.txt; --motion \
                         velocity takes speeds",
                        self.split_file.display(),
                        line.folder
                    );
                }
                let known =
                    if poses { self.relative_motion(i, id)?.is_some() } else { self.travelled(i, id)?.is_some() };
                if let Some(p) = self.sequences.as_ref().and_then(|s| s.sequence(line).speeds_without_rate.clone())
                    && !known
                {
                    bail!("{}: needs --source-fps for an image folder (the time between its frames)", p.display());
                }
                if !known {
                    bail!(
                        "{}:{}: '{}': the data set has no poses for this drive (poses.txt, or KITTI's oxts/data \
                         with calib_imu_to_velo.txt; KITTI odometry: poses/NN.txt; a sequence: poses.txt or \
                         speeds.txt in its folder, <video stem>.poses.txt or .speeds.txt beside a video), which \
                         known motion (--motion) needs",
                        self.split_file.display(),
                        i + 1,
                        self.lines[i]
                    );
                }
            }
        }
        Ok(())
    }

    /// Of the samples whose sequence has a `depth/` folder, those without their own depth
    /// file (validated without depth metrics): `(missing, with a depth folder)`.
    pub fn missing_depth(&self) -> (usize, usize) {
        let Some(set) = &self.sequences else { return (0, 0) };
        let with_dir: Vec<usize> =
            (0..self.lines.len()).filter(|&i| set.sequence(&self.lines[i]).has_depth_dir()).collect();
        let missing = with_dir.iter().filter(|&&i| self.depth_gt_path(i).is_none()).count();
        (missing, with_dir.len())
    }

    /// Whether line `index` has ground-truth depth, and where: the first of
    /// `proj_depth/groundtruth/*.png` (KITTI's depth benchmark, the synthetic world's exact
    /// depth), KITTI's LiDAR projected into the camera `proj_depth/velodyne/*.npz`
    /// (packnet-sfm's layout) and the raw scan `velodyne_points/data/*.bin` (projected when
    /// loaded, as Monodepth2's `get_depth`).
    pub fn depth_gt_path(&self, index: usize) -> Option<PathBuf> {
        let l = &self.lines[index];
        if let Some(set) = &self.sequences {
            return set.sequence(l).depth_path(l.frame as usize);
        }
        if self.opts.layout == Layout::Odometry {
            // KITTI odometry has no depth ground truth (Monodepth2 evaluates its poses only).
            return None;
        }
        let png = gt_depth_path(&self.opts.root, &l.folder, l.side, l.frame);
        if png.is_file() {
            return Some(png);
        }
        let npz = velodyne_npz_path(&self.opts.root, &l.folder, l.side, l.frame);
        if npz.is_file() {
            return Some(npz);
        }
        let bin = velodyne_path(&self.opts.root, &l.folder, l.frame);
        bin.is_file().then_some(bin)
    }

    /// The ground truth of line `index` from `path` ([`Self::depth_gt_path`]), mirrored with
    /// `flip`: a LiDAR scan is projected into the line's camera through its date's calibration.
    fn load_depth_gt(&self, index: usize, path: &Path, flip: bool) -> Result<Map> {
        if path.extension().is_none_or(|e| e != "bin") {
            return load_depth_gt(path, flip);
        }
        let l = &self.lines[index];
        let calib = CameraCalib::read(&self.opts.root.join(date_of(&l.folder)), l.side.camera())?;
        let mut map = lidar_depth_map(&read_velodyne(path)?, &calib);
        if flip {
            map.flip_horizontal();
        }
        Ok(map)
    }

    /// `(fx, fy, cx, cy)` of `line`'s camera at the training size.
    fn k(&self, line: &SplitLine) -> [f64; 4] {
        if let Some(set) = &self.sequences {
            return set.sequence(line).k_at(self.opts.width, self.opts.height);
        }
        let n = if self.opts.kitti_default_k || self.opts.layout == Layout::Odometry {
            KITTI_DEFAULT_K
        } else {
            self.k_norm[&(date_of(&line.folder), line.side.camera())]
        };
        let (w, h) = (self.opts.width as f64, self.opts.height as f64);
        [n[0] * w, n[1] * h, n[2] * w, n[3] * h]
    }

    /// Checks that every line has ground-truth depth (what depth supervision needs): the
    /// first line without is named, with how many lack it.
    pub fn check_depth_present(&self) -> Result<()> {
        let missing: Vec<usize> = (0..self.lines.len()).filter(|&i| self.depth_gt_path(i).is_none()).collect();
        if let Some(&i) = missing.first() {
            bail!(
                "{}:{}: '{}': no ground-truth depth ({} of {} lines have none; {}), which --supervision needs",
                self.split_file.display(),
                i + 1,
                self.lines[i],
                missing.len(),
                self.lines.len(),
                if self.sequences.is_some() {
                    "a sequence's depth/%06d.png beside its frames"
                } else {
                    "proj_depth/groundtruth/image_0N/*.png, proj_depth/velodyne/image_0N/*.npz or \
                     velodyne_points/data/*.bin in the drive folder"
                }
            );
        }
        Ok(())
    }

    /// [`Self::load`] with ground truth, which the sample must have (depth supervision: a
    /// file gone since [`Self::check_depth_present`] is an error naming the line).
    pub fn load_with_depth(&self, index: usize, augment: Option<u64>) -> Result<Sample> {
        let s = self.load(index, augment, true)?;
        ensure!(
            s.depth_gt.is_some(),
            "{}:{}: '{}': its ground-truth depth is gone (the run was started with it)",
            self.split_file.display(),
            index + 1,
            self.lines[index]
        );
        Ok(s)
    }

    /// Loads line `index`; `augment` is the sample's own seed (training) or `None`.
    pub fn load(&self, index: usize, augment: Option<u64>, with_depth: bool) -> Result<Sample> {
        let line = &self.lines[index];
        let (w, h) = (self.opts.width, self.opts.height);
        let mut rng = augment.map(ChaCha8Rng::seed_from_u64);
        // Monodepth2 draws colour first, then flip; one jitter for the sample there, and with
        // the official trainer's per-frame draws one per frame after the flip.
        let jitter_on = rng.as_mut().is_some_and(|r| r.random::<f64>() > 0.5);
        let per_frame = self.opts.color_jitter == JitterDraws::PerFrame;
        let jitter = rng.as_mut().filter(|_| jitter_on && !per_frame).map(ColorJitter::sample);
        let flip = rng.as_mut().is_some_and(|r| r.random::<f64>() > 0.5);
        let mut color = Vec::with_capacity(self.opts.frame_ids.len());
        let mut target_scaled = Vec::new();
        let mut sources_scaled: Vec<Vec<Vec<f32>>> =
            if self.opts.scaled_sources { vec![Vec::new(); self.opts.scales - 1] } else { Vec::new() };
        // A frame at the training size, and at 1/2 .. 1/2^(scales-1) where asked for (each
        // from the one before, as Monodepth2's resize chain).
        let mut add = |img: image::RgbImage, target: bool| {
            let img = crate::io::resize_lanczos(img, w, h);
            if target || self.opts.scaled_sources {
                let mut prev = img.clone();
                for s in 1..self.opts.scales {
                    prev = crate::io::resize_lanczos(prev, w >> s, h >> s);
                    let planes = crate::io::rgb_planar(&prev).data;
                    if target { target_scaled.push(planes) } else { sources_scaled[s - 1].push(planes) }
                }
            }
            color.push(crate::io::rgb_planar(&img).data);
        };
        for &id in &self.opts.frame_ids {
            let mut img = self.frame_image(line, id)?;
            if flip {
                image::imageops::flip_horizontal_in_place(&mut img);
            }
            add(img, id == 0);
        }
        let stereo = match (self.opts.stereo, &self.sequences) {
            (Some(_), Some(set)) => {
                // A stereo rig's second view, its transform from the sequence's stereo.txt.
                let seq = set.sequence(line);
                let mut img = seq.right_frame(line.frame as usize)?;
                if flip {
                    image::imageops::flip_horizontal_in_place(&mut img);
                }
                add(img, false);
                let t = seq.right.as_ref().expect("opened with its second view").transform;
                Some(if flip { mirror_x(&t) } else { t })
            }
            (Some(_), None) => {
                let path = self.opts.layout.image_path(
                    &self.opts.root,
                    &line.folder,
                    line.side.other(),
                    line.frame,
                    &self.opts.ext,
                );
                let mut img = crate::io::open_rgb8(&path)?;
                if flip {
                    image::imageops::flip_horizontal_in_place(&mut img);
                }
                add(img, false);
                let t = self.stereo_t[&(date_of(&line.folder), line.side)];
                Some(if flip { mirror_x(&t) } else { t })
            }
            (None, _) => None,
        };
        let color_aug = match (&jitter, rng.as_mut().filter(|_| jitter_on && per_frame)) {
            (Some(j), _) => color.iter().map(|c| j.apply(c, w * h)).collect(),
            (None, Some(r)) => color.iter().map(|c| ColorJitter::sample(r).apply(c, w * h)).collect(),
            (None, None) => color.clone(),
        };
        let depth_gt = match (&self.sequences, with_depth) {
            (_, false) => None,
            (Some(set), true) => set.sequence(line).depth(line.frame as usize)?.map(|mut m| {
                if flip {
                    m.flip_horizontal();
                }
                m
            }),
            (None, true) => self.depth_gt_path(index).map(|p| self.load_depth_gt(index, &p, flip)).transpose()?,
        };
        let motion = self.opts.frame_ids[1..]
            .iter()
            .map(|&id| Ok(self.relative_motion(index, id)?.map(|m| if flip { mirror_x(&m) } else { m })))
            .collect::<Result<Vec<_>>>()?;
        let camera = self.sequences.as_ref().map_or(0, |set| set.camera_of(line));
        let travelled = (motion.iter().zip(&self.opts.frame_ids[1..]))
            .map(|(m, &id)| match m {
                Some(m) => Ok(Some(crate::geometry::translation_length(m))),
                None => self.travelled(index, id),
            })
            .collect::<Result<Vec<_>>>()?;
        let k = self.k(line);
        Ok(Sample {
            height: h,
            width: w,
            color,
            color_aug,
            target_scaled,
            sources_scaled,
            k,
            depth_gt,
            motion,
            camera,
            flipped: flip,
            travelled,
            stereo,
        })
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

/// Checks a ground-truth file without decoding it all: a KITTI depth PNG must be a whole
/// 16-bit grayscale PNG, an npz must hold a `velodyne_depth` array, a LiDAR scan whole
/// points.
pub fn check_depth_gt(path: &Path) -> Result<()> {
    if path.extension().is_some_and(|e| e == "bin") {
        let len = std::fs::metadata(path).with_context(|| format!("cannot read LiDAR scan {}", path.display()))?.len();
        ensure!(
            len > 0 && len.is_multiple_of(16),
            "{}: {len} bytes is not a whole number of (x, y, z, r) float32 points",
            path.display()
        );
        return Ok(());
    }
    if path.extension().is_some_and(|e| e == "npz") {
        let mut npz =
            npyz::npz::NpzArchive::open(path).with_context(|| format!("cannot open npz {}", path.display()))?;
        npz.by_name("velodyne_depth")
            .with_context(|| format!("cannot read {}", path.display()))?
            .with_context(|| format!("{}: no array named velodyne_depth", path.display()))?;
        return Ok(());
    }
    let decoder = image::ImageReader::open(path)
        .and_then(|r| r.with_guessed_format())
        .with_context(|| format!("cannot read depth PNG {}", path.display()))?
        .into_decoder()
        .with_context(|| format!("cannot decode depth PNG {}", path.display()))?;
    ensure!(
        image::ImageDecoder::color_type(&decoder) == image::ColorType::L16,
        "{}: expected a 16-bit grayscale PNG (KITTI depth format)",
        path.display()
    );
    crate::io::check_complete(path)
}

/// Ground-truth depth from a KITTI depth PNG or a `velodyne_depth` npz, optionally flipped.
pub fn load_depth_gt(path: &Path, flip: bool) -> Result<Map> {
    let mut map = if path.extension().is_some_and(|e| e == "npz") {
        let a = crate::io::read_npz_f32(path, "velodyne_depth")?;
        ensure!(a.shape.len() == 2, "{}: velodyne_depth has shape {:?}, expected (H, W)", path.display(), a.shape);
        Map::new(a.shape[0], a.shape[1], a.data)
    } else {
        crate::io::load_depth_png(path)?
    };
    if flip {
        map.flip_horizontal();
    }
    Ok(map)
}
