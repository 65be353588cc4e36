//! `swindepth synth`: a deterministic ray-cast driving world written in the KITTI raw
//! layout (images, calibration, exact depth, a simulated 64-beam LiDAR, poses, splits), the
//! embedded default data set that lets swindepth train and test without downloads.

pub mod texture;
pub mod world;

use std::fmt::Write as _;
use std::io::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use crate::data::kitti::{KITTI_DEFAULT_K, Side, SplitLine, calib_line, gt_depth_path, image_path, velodyne_path};
use crate::geometry::{Mat4, mat3_mul, mat4_from_rt, mat4_mul, mat4_translation, rotation_xyz};
use crate::io::{save_rgb_png, save_u16_png, write_atomic, write_bytes_atomic};
use world::World;

/// The recording date folder of the synthetic world.
pub const DATE: &str = "2000_01_01";

/// Options of `swindepth synth`.
#[derive(Clone, Debug, PartialEq)]
pub struct SynthOptions {
    pub seed: u64,
    pub drives: usize,
    pub frames: usize,
    pub width: usize,
    pub height: usize,
    /// Supersampling per axis for the colour image (depth uses the pixel centre).
    pub supersample: usize,
    /// Whether to write the simulated LiDAR scans.
    pub lidar: bool,
    /// Whether the camera yaws and pitches (off: it only translates, the case where Gordon
    /// et al. find the focal length unobservable).
    pub rotation: bool,
    /// The right camera of a stereo pair this many metres to the right of the left one
    /// (`image_03`, its exact depth, `P_rect_03`; KITTI's rig: 0.54 m), or none.
    pub right_camera: Option<f64>,
}

/// KITTI's stereo baseline, metres (`synth`'s default right camera).
pub const KITTI_BASELINE: f64 = 0.54;

impl Default for SynthOptions {
    fn default() -> Self {
        Self {
            seed: 0,
            drives: 8,
            frames: 60,
            width: 320,
            height: 96,
            supersample: 2,
            lidar: true,
            rotation: true,
            right_camera: Some(KITTI_BASELINE),
        }
    }
}

impl SynthOptions {
    /// Checks the options' ranges.
    pub fn check(&self) -> Result<()> {
        if self.drives < 2 {
            bail!("--drives must be at least 2 (one to train, one to test), got {}", self.drives);
        }
        if self.frames < 3 {
            bail!("--frames must be at least 3 (a frame with both neighbours), got {}", self.frames);
        }
        if self.width < 16 || self.height < 16 || self.width > 4096 || self.height > 4096 {
            bail!("--width/--height must be between 16 and 4096, got {}x{}", self.width, self.height);
        }
        if let Some(b) = self.right_camera
            && !(b.is_finite() && b > 0.0 && b <= 10.0)
        {
            bail!("--stereo-baseline must be a positive number of metres up to 10, got {b}");
        }
        if self.supersample == 0 || self.supersample > 4 {
            bail!("--supersample must be 1..4, got {}", self.supersample);
        }
        if self.drives > MAX_DRIVES || self.frames > MAX_FRAMES {
            bail!(
                "--drives and --frames: at most {MAX_DRIVES} drives of {MAX_FRAMES} frames (KITTI's longest drive has \
                 under 5,000), got {} x {}",
                self.drives,
                self.frames
            );
        }
        Ok(())
    }

    /// About how many bytes the world takes on disk: per frame its PNG image (noise textures
    /// compress little: taken at its raw size), its 16-bit depth PNG (about half its raw
    /// size) and, with the LiDAR, a full scan.
    pub fn disk_bytes(&self) -> u128 {
        let pixels = (self.width * self.height) as u128;
        let lidar = if self.lidar { (LIDAR_BEAMS * LIDAR_STEPS * 16) as u128 } else { 0 };
        let cameras = if self.right_camera.is_some() { 2 } else { 1 };
        (self.drives * self.frames) as u128 * (cameras * (pixels * 3 + pixels) + lidar)
    }

    /// Intrinsics `(fx, fy, cx, cy)`: Monodepth2's normalised KITTI camera
    /// ([`KITTI_DEFAULT_K`]) scaled to the image size.
    pub fn intrinsics(&self) -> (f64, f64, f64, f64) {
        let (w, h) = (self.width as f64, self.height as f64);
        let k = KITTI_DEFAULT_K;
        (k[0] * w, k[1] * h, k[2] * w, k[3] * h)
    }
}

/// Camera height above the road (KITTI's colour cameras: 1.65 m).
const CAMERA_HEIGHT: f64 = 1.65;

/// The velodyne -> camera transform (KITTI's axes: velodyne x forward, y left, z up; the
/// scanner sits 0.08 m above and 0.27 m behind the camera).
pub fn velo_to_cam() -> Mat4 {
    let r = [[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]];
    mat4_from_rt(&r, [0.0, -0.08, -0.27])
}

/// Drive folder name relative to the data root: `DATE/DATE_drive_NNNN_sync`.
pub fn drive_folder(drive: usize) -> String {
    format!("{DATE}/{DATE}_drive_{:04}_sync", drive + 1)
}

/// Camera-to-world poses of one drive: forward 0.5-1.5 m per frame, slow yaw and pitch
/// oscillations of a couple of degrees (none without `rotation`), a small lateral sway.
pub fn camera_path(seed: u64, frames: usize, rotation: bool) -> Vec<Mat4> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x00ca_3e7a);
    let speed = rng.random_range(0.6..1.4);
    let (yaw_amp, yaw_per, yaw_ph) =
        (rng.random_range(0.5f64..2.0).to_radians(), rng.random_range(25.0..60.0), rng.random_range(0.0..6.3));
    let (pitch_amp, pitch_per, pitch_ph) =
        (rng.random_range(0.2f64..1.0).to_radians(), rng.random_range(15.0..40.0), rng.random_range(0.0..6.3));
    let (sway, sway_per) = (rng.random_range(0.0..0.4), rng.random_range(30.0..80.0));
    let mut z = 0.0;
    (0..frames)
        .map(|f| {
            let ft = f as f64;
            let step: f64 = (speed * (1.0 + 0.08 * (ft * 0.37).sin())).clamp(0.5, 1.5);
            if f > 0 {
                z += step;
            }
            let turns = if rotation { 1.0 } else { 0.0 };
            let yaw = turns * yaw_amp * (std::f64::consts::TAU * ft / yaw_per + yaw_ph).sin();
            let pitch = turns * pitch_amp * (std::f64::consts::TAU * ft / pitch_per + pitch_ph).sin();
            let x = 1.6 + sway * (std::f64::consts::TAU * ft / sway_per).sin();
            // Yaw about the (down) y axis, pitch about x.
            let r = mat3_mul(&rotation_xyz(0.0, yaw, 0.0), &rotation_xyz(pitch, 0.0, 0.0));
            mat4_from_rt(&r, [x, -CAMERA_HEIGHT, z])
        })
        .collect()
}

fn apply(m: &Mat4, p: [f64; 3]) -> [f64; 3] {
    let mut o = [0.0; 3];
    for (i, v) in o.iter_mut().enumerate() {
        *v = m[i][0] * p[0] + m[i][1] * p[1] + m[i][2] * p[2] + m[i][3];
    }
    o
}

fn rotate(m: &Mat4, d: [f64; 3]) -> [f32; 3] {
    let mut o = [0.0f32; 3];
    for (i, v) in o.iter_mut().enumerate() {
        *v = (m[i][0] * d[0] + m[i][1] * d[1] + m[i][2] * d[2]) as f32;
    }
    o
}

/// One rendered frame: interleaved RGB bytes and depth (camera z, metres; 0 = sky).
pub struct Frame {
    pub rgb: Vec<u8>,
    pub depth: Vec<f32>,
}

/// Renders the view of a camera with pose `cam_to_world`. Pixel `(u, v)` looks through
/// `((u - cx) / fx, (v - cy) / fy, 1)` (integer pixel centres, as Monodepth2 back-projects).
pub fn render(world: &World, cam_to_world: &Mat4, opts: &SynthOptions) -> Frame {
    let (fx, fy, cx, cy) = opts.intrinsics();
    let (w, h, ss) = (opts.width, opts.height, opts.supersample);
    let origin = apply(cam_to_world, [0.0; 3]).map(|v| v as f32);
    let pixel_angle = (1.0 / fx.min(fy)) as f32;
    let rows: Vec<(Vec<u8>, Vec<f32>)> = (0..h)
        .into_par_iter()
        .map(|v| {
            let mut rgb = Vec::with_capacity(w * 3);
            let mut depth = Vec::with_capacity(w);
            for u in 0..w {
                let centre = [(u as f64 - cx) / fx, (v as f64 - cy) / fy, 1.0];
                let d = rotate(cam_to_world, centre);
                depth.push(world.trace(origin, d, pixel_angle).map_or(0.0, |hit| hit.t));
                let mut acc = [0.0f32; 3];
                for sy in 0..ss {
                    for sx in 0..ss {
                        let (ox, oy) = ((sx as f64 + 0.5) / ss as f64 - 0.5, (sy as f64 + 0.5) / ss as f64 - 0.5);
                        let dir = [(u as f64 + ox - cx) / fx, (v as f64 + oy - cy) / fy, 1.0];
                        let d = rotate(cam_to_world, dir);
                        let c = world.trace(origin, d, pixel_angle).map_or_else(|| world.sky(d), |hit| hit.color);
                        for k in 0..3 {
                            acc[k] += c[k];
                        }
                    }
                }
                let n = (ss * ss) as f32;
                rgb.extend(acc.iter().map(|c| ((c / n).clamp(0.0, 1.0) * 255.0).round() as u8));
            }
            (rgb, depth)
        })
        .collect();
    let mut frame = Frame { rgb: Vec::with_capacity(w * h * 3), depth: Vec::with_capacity(w * h) };
    for (rgb, depth) in rows {
        frame.rgb.extend(rgb);
        frame.depth.extend(depth);
    }
    frame
}

/// Beams of the simulated LiDAR.
const LIDAR_BEAMS: usize = 64;

/// HDL-64E-like vertical beam angles: 64 beams from +2.0 to -24.8 degrees.
fn beam_elevations() -> Vec<f64> {
    (0..LIDAR_BEAMS).map(|i| (2.0 - 26.8 * i as f64 / (LIDAR_BEAMS - 1) as f64).to_radians()).collect()
}

/// Horizontal steps of one LiDAR revolution.
const LIDAR_STEPS: usize = 512;
/// LiDAR range (metres).
const LIDAR_RANGE: f32 = 120.0;

/// Simulated LiDAR scan in the velodyne frame: `(x, y, z, reflectance)` per return.
pub fn scan_lidar(world: &World, cam_to_world: &Mat4) -> Vec<[f32; 4]> {
    let velo_to_world = mat4_mul(cam_to_world, &velo_to_cam());
    let origin = apply(&velo_to_world, [0.0; 3]).map(|v| v as f32);
    let elevations = beam_elevations();
    let rings: Vec<Vec<[f32; 4]>> = elevations
        .par_iter()
        .map(|&el| {
            let mut pts = Vec::new();
            for s in 0..LIDAR_STEPS {
                let az = std::f64::consts::TAU * s as f64 / LIDAR_STEPS as f64;
                let dv = [el.cos() * az.cos(), el.cos() * az.sin(), el.sin()];
                let d = rotate(&velo_to_world, dv);
                if let Some(hit) = world.trace(origin, d, 0.003) {
                    // `dv` is a unit vector, so `t` is the range.
                    if hit.t < LIDAR_RANGE {
                        let t = hit.t as f64;
                        pts.push([(t * dv[0]) as f32, (t * dv[1]) as f32, (t * dv[2]) as f32, hit.reflectance]);
                    }
                }
            }
            pts
        })
        .collect();
    rings.into_iter().flatten().collect()
}

/// The rectified projection `P = K [I | t]` (row-major 3x4) of KITTI camera `cam` (0, 2: the
/// left grey and colour ones, the rendered camera; 1, 3: the right ones, `right_camera` metres
/// to the right: `t_x = -B`).
fn projection(opts: &SynthOptions, cam: u8) -> [f64; 12] {
    let (fx, fy, cx, cy) = opts.intrinsics();
    let offset = if cam % 2 == 1 { -fx * opts.right_camera.unwrap_or(0.0) } else { 0.0 };
    [fx, 0.0, cx, offset, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0]
}

/// Writes KITTI's `calib_cam_to_cam.txt` and `calib_velo_to_cam.txt` for the rendered camera
/// (rectified camera 2 = the rendered camera; `R_rect_00` identity, no offset) and the right
/// cameras 1 and 3 at the baseline ([`projection`]).
fn write_calib(date_dir: &Path, opts: &SynthOptions) -> Result<()> {
    let (fx, fy, cx, cy) = opts.intrinsics();
    let (w, h) = (opts.width as f64, opts.height as f64);
    let eye = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];
    let k = [fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0];
    let mut text = String::from("calib_time: 01-Jan-2000 00:00:00\ncorner_dist: 9.950000e-02\n");
    for cam in 0..4 {
        let p = projection(opts, cam);
        let _ = writeln!(text, "{}", calib_line(&format!("S_0{cam}"), &[w, h]));
        let _ = writeln!(text, "{}", calib_line(&format!("K_0{cam}"), &k));
        let _ = writeln!(text, "{}", calib_line(&format!("D_0{cam}"), &[0.0; 5]));
        let _ = writeln!(text, "{}", calib_line(&format!("R_0{cam}"), &eye));
        let _ = writeln!(text, "{}", calib_line(&format!("T_0{cam}"), &[0.0; 3]));
        let _ = writeln!(text, "{}", calib_line(&format!("S_rect_0{cam}"), &[w, h]));
        let _ = writeln!(text, "{}", calib_line(&format!("R_rect_0{cam}"), &eye));
        let _ = writeln!(text, "{}", calib_line(&format!("P_rect_0{cam}"), &p));
    }
    write_bytes_atomic(&date_dir.join("calib_cam_to_cam.txt"), text.as_bytes())?;
    let v = velo_to_cam();
    let r: Vec<f64> = (0..3).flat_map(|i| v[i][..3].to_vec()).collect();
    let t: Vec<f64> = (0..3).map(|i| v[i][3]).collect();
    let text = format!(
        "calib_time: 01-Jan-2000 00:00:00\n{}\n{}\n{}\n{}\n",
        calib_line("R", &r),
        calib_line("T", &t),
        calib_line("delta_f", &[0.0, 0.0]),
        calib_line("delta_c", &[0.0, 0.0])
    );
    write_bytes_atomic(&date_dir.join("calib_velo_to_cam.txt"), text.as_bytes())
}

/// The most drives and frames per drive `synth` renders (folder and file names keep their
/// KITTI widths).
pub const MAX_DRIVES: usize = 9999;
pub const MAX_FRAMES: usize = 100_000;

/// Split assignment: the last `max(1, drives / 8)` drives are the test drives; with three or
/// more drives the drive before them is the validation drive, otherwise every tenth training
/// frame is held out for validation (a drive too short for one gives its middle frame, where
/// that leaves a frame to train on: two drives of three frames have no validation frame).
/// Only frames with both neighbours are listed.
pub fn splits(opts: &SynthOptions) -> (Vec<SplitLine>, Vec<SplitLine>, Vec<SplitLine>) {
    let n_test = (opts.drives / 8).max(1);
    let first_test = opts.drives - n_test;
    let val_drive = (opts.drives >= 3).then(|| first_test - 1);
    let (mut train, mut val, mut test) = (Vec::new(), Vec::new(), Vec::new());
    for drive in 0..opts.drives {
        for frame in 1..opts.frames - 1 {
            let line = SplitLine { folder: drive_folder(drive), frame: frame as u32, side: Side::Left };
            // Frames 1..frames-1 have both neighbours: one of them is a multiple of ten from
            // 12 frames on; below that the middle frame, from 4 frames (two candidates) on.
            let held_out =
                if opts.frames >= 12 { frame % 10 == 0 } else { opts.frames >= 4 && frame == opts.frames / 2 };
            if drive >= first_test {
                test.push(line);
            } else if Some(drive) == val_drive || (val_drive.is_none() && held_out) {
                val.push(line);
            } else {
                train.push(line);
            }
        }
    }
    (train, val, test)
}

fn write_split(path: &Path, lines: &[SplitLine]) -> Result<()> {
    let text: String = lines.iter().map(|l| format!("{l}\n")).collect();
    write_bytes_atomic(path, text.as_bytes())
}

/// Writes the whole world to `out` (a new or empty folder); `progress` is called after each
/// frame. The world is rendered into `.NAME.partial` beside `out` and renamed into place once
/// complete, so `out` never holds a partial world (an interrupted rendering leaves only the
/// hidden folder, which the next `generate` into `out` replaces). A world that would not fit
/// the free disk space is refused before anything is written. An empty validation split (two
/// drives of three frames) is not written.
pub fn generate(out: &Path, opts: &SynthOptions, progress: &(dyn Fn() + Sync)) -> Result<()> {
    opts.check()?;
    let out = std::path::absolute(out).with_context(|| format!("{}: not a usable path", out.display()))?;
    if out.exists() {
        let mut entries = std::fs::read_dir(&out).with_context(|| format!("cannot list {}", out.display()))?;
        anyhow::ensure!(
            entries.next().is_none(),
            "{} is not empty: synth writes a new world into an empty or new folder",
            out.display()
        );
    }
    let need = opts.disk_bytes();
    if let Some(free) = crate::io::free_space(&out) {
        anyhow::ensure!(
            need <= free as u128,
            "{} drives x {} frames at {}x{} take about {} on disk; {} has {} free",
            opts.drives,
            opts.frames,
            opts.width,
            opts.height,
            crate::io::human_bytes(need),
            out.display(),
            crate::io::human_bytes(free as u128)
        );
    }
    let name = out.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| "world".into());
    let staging = out.with_file_name(format!(".{name}.partial"));
    if staging.exists() {
        std::fs::remove_dir_all(&staging).with_context(|| format!("cannot remove {}", staging.display()))?;
    }
    let written = write_world(&staging, opts, progress);
    publish(&staging, &out, written)
}

/// Renames a world rendered into `staging` to `out` (an empty or missing folder) once
/// `written` says it is complete; otherwise removes it and returns the error.
fn publish(staging: &Path, out: &Path, written: Result<()>) -> Result<()> {
    if let Err(e) = written {
        let _ = std::fs::remove_dir_all(staging);
        return Err(e);
    }
    if out.exists() {
        std::fs::remove_dir(out).with_context(|| format!("cannot replace {}", out.display()))?;
    }
    std::fs::rename(staging, out)
        .with_context(|| format!("cannot rename {} to {}", staging.display(), out.display()))?;
    if let Some(parent) = out.parent() {
        crate::io::sync_dir(parent)?;
    }
    Ok(())
}

/// Renders every file of the world under `out`.
fn write_world(out: &Path, opts: &SynthOptions, progress: &(dyn Fn() + Sync)) -> Result<()> {
    let date_dir = out.join(DATE);
    std::fs::create_dir_all(&date_dir).with_context(|| format!("cannot create {}", date_dir.display()))?;
    write_calib(&date_dir, opts)?;
    for drive in 0..opts.drives {
        let drive_seed = opts.seed.wrapping_mul(1_000_003).wrapping_add(drive as u64);
        let poses = camera_path(drive_seed, opts.frames, opts.rotation);
        let z_end = poses.last().map_or(0.0, |p| p[2][3]) as f32;
        let world = World::generate(drive_seed, 0.0, z_end);
        let folder = drive_folder(drive);
        for (f, pose) in poses.iter().enumerate() {
            crate::stop::check()?;
            let right = opts.right_camera.map(|b| (Side::Right, mat4_mul(pose, &mat4_translation([b, 0.0, 0.0]))));
            for (side, cam_to_world) in std::iter::once((Side::Left, *pose)).chain(right) {
                let frame = render(&world, &cam_to_world, opts);
                save_rgb_png(&image_path(out, &folder, side, f as u32, "png"), opts.width, opts.height, &frame.rgb)?;
                let depth16: Vec<u16> = frame
                    .depth
                    .iter()
                    .map(|&d| if d > 0.0 && d * 256.0 < 65535.0 { (d * 256.0).round() as u16 } else { 0 })
                    .collect();
                save_u16_png(&gt_depth_path(out, &folder, side, f as u32), opts.width, opts.height, &depth16)?;
            }
            if opts.lidar {
                let pts = scan_lidar(&world, pose);
                let bytes: Vec<u8> = pts.iter().flatten().flat_map(|v| v.to_le_bytes()).collect();
                write_bytes_atomic(&velodyne_path(out, &folder, f as u32), &bytes)?;
            }
            progress();
        }
        let pose_path: PathBuf = out.join(&folder).join("poses.txt");
        write_atomic(&pose_path, |w| {
            for p in &poses {
                let row: Vec<String> = (0..3).flat_map(|i| (0..4).map(move |j| format!("{:.9e}", p[i][j]))).collect();
                writeln!(w, "{}", row.join(" ")).with_context(|| format!("cannot write {}", pose_path.display()))?;
            }
            Ok(())
        })?;
    }
    let (train, val, test) = splits(opts);
    write_split(&out.join("splits/train_files.txt"), &train)?;
    if !val.is_empty() {
        write_split(&out.join("splits/val_files.txt"), &val)?;
    }
    write_split(&out.join("splits/test_files.txt"), &test)?;
    Ok(())
}

/// Writes the world as sequences for `train --sequences` (the layout a user's camera gives):
/// per drive of each part (`train`, `val`, `test`, split as [`splits`] splits the drives;
/// with two drives there is no validation drive) a frame folder `OUT/PART/drive_NNNN/`
/// (`%06d.png`, SC-Depth's `cam.txt`, the exact depth as `depth/%06d.png`, `poses.txt`) and
/// the same frames as an H.264 MP4 `OUT/videos/PART/drive_NNNN.mp4` at 10 fps (KITTI's rate)
/// with `drive_NNNN.cam.txt` and `drive_NNNN.poses.txt` beside it. With the right camera, a
/// stereo rig (`train --sequences --stereo`): its frames in `drive_NNNN.right/` and
/// `drive_NNNN.right.mp4`, the baseline in `stereo.txt` / `drive_NNNN.stereo.txt`. Atomic as [`generate`]:
/// the KITTI layout is rendered in a hidden folder, converted, then renamed into place.
pub fn generate_sequences(out: &Path, opts: &SynthOptions, progress: &(dyn Fn() + Sync)) -> Result<()> {
    anyhow::ensure!(
        opts.width.is_multiple_of(2) && opts.height.is_multiple_of(2),
        "--sequences writes H.264 videos: --width and --height must be even, got {}x{}",
        opts.width,
        opts.height
    );
    converted(out, opts, progress, "sequences", write_sequences)
}

/// Renders the world in the KITTI raw layout into a hidden folder beside `out`, converts it
/// with `convert(raw, staging, opts)` into another hidden folder (`.NAME.<what>`) and renames
/// that into place: `out` holds the converted world complete, or nothing.
fn converted(
    out: &Path,
    opts: &SynthOptions,
    progress: &(dyn Fn() + Sync),
    what: &str,
    convert: fn(&Path, &Path, &SynthOptions) -> Result<()>,
) -> Result<()> {
    let out = std::path::absolute(out).with_context(|| format!("{}: not a usable path", out.display()))?;
    anyhow::ensure!(
        !out.exists() || std::fs::read_dir(&out).map(|mut d| d.next().is_none()).unwrap_or(false),
        "{} is not empty: synth writes a new world into an empty or new folder",
        out.display()
    );
    let name = out.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| "world".into());
    let kitti = out.with_file_name(format!(".{name}.kitti"));
    if kitti.exists() {
        std::fs::remove_dir_all(&kitti).with_context(|| format!("cannot remove {}", kitti.display()))?;
    }
    generate(&kitti, opts, progress)?;
    let staging = out.with_file_name(format!(".{name}.{what}"));
    let result = (|| {
        if staging.exists() {
            std::fs::remove_dir_all(&staging)?;
        }
        convert(&kitti, &staging, opts)
    })();
    let _ = std::fs::remove_dir_all(&kitti);
    publish(&staging, &out, result)
}

/// Writes the world in KITTI odometry's layout for `train --dataset kitti-odom` and
/// `eval-pose`: per drive `d` a sequence `sequences/DD/` (`image_2/%06d.png`, `image_3/` with
/// the right camera, `calib.txt` with `P0`..`P3`), its camera poses `poses/DD.txt`, and
/// Monodepth2-style odometry splits `splits/{train,val,test}_files.txt` (`D FRAME l`). Atomic
/// as [`generate`]: rendered in the KITTI raw layout in a hidden folder, converted, renamed
/// into place.
pub fn generate_odometry(out: &Path, opts: &SynthOptions, progress: &(dyn Fn() + Sync)) -> Result<()> {
    converted(out, opts, progress, "odometry", write_odometry)
}

/// The drive folders of the world in `kitti` as odometry sequences under `out`.
fn write_odometry(kitti: &Path, out: &Path, opts: &SynthOptions) -> Result<()> {
    let sides: &[Side] = if opts.right_camera.is_some() { &[Side::Left, Side::Right] } else { &[Side::Left] };
    let mut calib = String::new();
    for cam in 0..4 {
        let _ = writeln!(calib, "{}", calib_line(&format!("P{cam}"), &projection(opts, cam)));
    }
    std::fs::create_dir_all(out.join("poses")).with_context(|| format!("cannot create {}", out.display()))?;
    for drive in 0..opts.drives {
        let folder = drive_folder(drive);
        let seq = out.join("sequences").join(format!("{drive:02}"));
        for &side in sides {
            let dir = seq.join(format!("image_{}", side.camera()));
            std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
            for f in 0..opts.frames as u32 {
                crate::stop::check()?;
                let dst = dir.join(format!("{f:06}.png"));
                std::fs::rename(image_path(kitti, &folder, side, f, "png"), &dst)
                    .with_context(|| format!("cannot write {}", dst.display()))?;
            }
        }
        write_bytes_atomic(&seq.join("calib.txt"), calib.as_bytes())?;
        let poses = std::fs::read(kitti.join(&folder).join("poses.txt")).context("the drive's poses")?;
        write_bytes_atomic(&out.join("poses").join(format!("{drive:02}.txt")), &poses)?;
    }
    let (train, val, test) = splits(opts);
    let drive_of: std::collections::HashMap<String, usize> = (0..opts.drives).map(|d| (drive_folder(d), d)).collect();
    for (name, lines) in [("train", &train), ("val", &val), ("test", &test)] {
        if lines.is_empty() {
            continue;
        }
        let text: String =
            lines.iter().map(|l| format!("{} {} {}\n", drive_of[&l.folder], l.frame, l.side.letter())).collect();
        write_bytes_atomic(&out.join("splits").join(format!("{name}_files.txt")), text.as_bytes())?;
    }
    Ok(())
}

/// The drive folders of the world in `kitti` as sequences under `out`.
fn write_sequences(kitti: &Path, out: &Path, opts: &SynthOptions) -> Result<()> {
    let (fx, fy, cx, cy) = opts.intrinsics();
    let cam = format!("{fx} 0 {cx}\n0 {fy} {cy}\n0 0 1\n");
    let (train, val, test) = splits(opts);
    let part_of = |drive: usize| {
        let folder = drive_folder(drive);
        [("train", &train), ("val", &val), ("test", &test)]
            .into_iter()
            .find(|(_, lines)| lines.iter().any(|l| l.folder == folder))
            .map(|(p, _)| p)
    };
    for drive in 0..opts.drives {
        // A drive of two drives' world shares train and val frames: it trains (use
        // --val-fraction to hold out its end).
        let Some(part) = part_of(drive) else { continue };
        let folder = drive_folder(drive);
        let name = format!("drive_{:04}", drive + 1);
        let seq = out.join(part).join(&name);
        std::fs::create_dir_all(seq.join("depth")).with_context(|| format!("cannot create {}", seq.display()))?;
        let videos = out.join("videos").join(part);
        let sides: &[Side] = if opts.right_camera.is_some() { &[Side::Left, Side::Right] } else { &[Side::Left] };
        for &side in sides {
            let suffix = if side == Side::Right { crate::data::sequences::RIGHT_SUFFIX } else { "" };
            let frames = out.join(part).join(format!("{name}{suffix}"));
            std::fs::create_dir_all(&frames).with_context(|| format!("cannot create {}", frames.display()))?;
            let mut video = crate::data::video::VideoWriter::create(
                &videos.join(format!("{name}{suffix}.mp4")),
                opts.width,
                opts.height,
                10.0,
            )?;
            for f in 0..opts.frames as u32 {
                crate::stop::check()?;
                let img = image_path(kitti, &folder, side, f, "png");
                let dst = frames.join(format!("{f:06}.png"));
                std::fs::copy(&img, &dst).with_context(|| format!("cannot write {}", dst.display()))?;
                if side == Side::Left {
                    let depth = seq.join("depth").join(format!("{f:06}.png"));
                    std::fs::copy(gt_depth_path(kitti, &folder, Side::Left, f), &depth)
                        .with_context(|| format!("cannot write {}", depth.display()))?;
                }
                video.push(&crate::io::open_rgb8(&img)?, f as f64 / 10.0)?;
            }
            video.finish()?;
        }
        if let Some(b) = opts.right_camera {
            let baseline = format!("{b}\n");
            write_bytes_atomic(&seq.join("stereo.txt"), baseline.as_bytes())?;
            write_bytes_atomic(&videos.join(format!("{name}.stereo.txt")), baseline.as_bytes())?;
        }
        let poses = std::fs::read(kitti.join(&folder).join("poses.txt")).context("the drive's poses")?;
        for (path, bytes) in [
            (seq.join("cam.txt"), cam.as_bytes()),
            (seq.join("poses.txt"), &poses[..]),
            (videos.join(format!("{name}.cam.txt")), cam.as_bytes()),
            (videos.join(format!("{name}.poses.txt")), &poses[..]),
        ] {
            write_bytes_atomic(&path, bytes)?;
        }
    }
    Ok(())
}

/// Writes a PNG montage of the world under `out`: for the middle frame of up to four drives,
/// the image beside its exact depth (magma on inverse depth; sky black).
pub fn preview(out: &Path, opts: &SynthOptions, path: &Path) -> Result<()> {
    use crate::viz::{Canvas, depth_to_rgb};
    let drives = opts.drives.min(4);
    let (w, h) = (opts.width, opts.height);
    let mut canvas = Canvas::new(2 * w, drives * h);
    let frame = (opts.frames / 2) as u32;
    for d in 0..drives {
        let folder = drive_folder(d);
        let img = image::open(image_path(out, &folder, Side::Left, frame, "png"))
            .with_context(|| format!("cannot read back drive {folder}"))?
            .to_rgb8();
        canvas.paste(0, d * h, w, h, img.as_raw());
        let depth = crate::io::load_depth_png(&gt_depth_path(out, &folder, Side::Left, frame))?;
        canvas.paste(w, d * h, w, h, &depth_to_rgb(&depth.data, crate::eval::metrics::MAX_DEPTH));
    }
    save_rgb_png(path, canvas.width, canvas.height, &canvas.rgb)
}
