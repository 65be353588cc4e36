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
use crate::geometry::{Mat4, mat3_mul, mat4_from_rt, mat4_mul, rotation_xyz};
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
}

impl Default for SynthOptions {
    fn default() -> Self {
        Self { seed: 0, drives: 8, frames: 60, width: 320, height: 96, supersample: 2, lidar: true }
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
        if self.supersample == 0 || self.supersample > 4 {
            bail!("--supersample must be 1..4, got {}", self.supersample);
        }
        Ok(())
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
/// oscillations of a couple of degrees, a small lateral sway.
pub fn camera_path(seed: u64, frames: usize) -> Vec<Mat4> {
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
            let yaw = yaw_amp * (std::f64::consts::TAU * ft / yaw_per + yaw_ph).sin();
            let pitch = pitch_amp * (std::f64::consts::TAU * ft / pitch_per + pitch_ph).sin();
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

/// HDL-64E-like vertical beam angles: 64 beams from +2.0 to -24.8 degrees.
fn beam_elevations() -> Vec<f64> {
    (0..64).map(|i| (2.0 - 26.8 * i as f64 / 63.0).to_radians()).collect()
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

/// Writes KITTI's `calib_cam_to_cam.txt` and `calib_velo_to_cam.txt` for the rendered camera
/// (rectified camera 2 = the rendered camera; `R_rect_00` identity, no baseline offset).
fn write_calib(date_dir: &Path, opts: &SynthOptions) -> Result<()> {
    let (fx, fy, cx, cy) = opts.intrinsics();
    let (w, h) = (opts.width as f64, opts.height as f64);
    let eye = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];
    let k = [fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0];
    let p = [fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0];
    let mut text = String::from("calib_time: 01-Jan-2000 00:00:00\ncorner_dist: 9.950000e-02\n");
    for cam in 0..4 {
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

/// Split assignment: the last `max(1, drives / 8)` drives are the test drives; with three or
/// more drives the drive before them is the validation drive, otherwise every tenth training
/// frame is held out for validation. Only frames with both neighbours are listed.
pub fn splits(opts: &SynthOptions) -> (Vec<SplitLine>, Vec<SplitLine>, Vec<SplitLine>) {
    let n_test = (opts.drives / 8).max(1);
    let first_test = opts.drives - n_test;
    let val_drive = (opts.drives >= 3).then(|| first_test - 1);
    let (mut train, mut val, mut test) = (Vec::new(), Vec::new(), Vec::new());
    for drive in 0..opts.drives {
        for frame in 1..opts.frames - 1 {
            let line = SplitLine { folder: drive_folder(drive), frame: frame as u32, side: Side::Left };
            if drive >= first_test {
                test.push(line);
            } else if Some(drive) == val_drive || (val_drive.is_none() && frame % 10 == 0) {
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

/// Writes the whole world under `out`; `progress` is called after each frame.
pub fn generate(out: &Path, opts: &SynthOptions, progress: &(dyn Fn() + Sync)) -> Result<()> {
    opts.check()?;
    let date_dir = out.join(DATE);
    std::fs::create_dir_all(&date_dir).with_context(|| format!("cannot create {}", date_dir.display()))?;
    write_calib(&date_dir, opts)?;
    for drive in 0..opts.drives {
        let drive_seed = opts.seed.wrapping_mul(1_000_003).wrapping_add(drive as u64);
        let poses = camera_path(drive_seed, opts.frames);
        let z_end = poses.last().map_or(0.0, |p| p[2][3]) as f32;
        let world = World::generate(drive_seed, 0.0, z_end);
        let folder = drive_folder(drive);
        for (f, pose) in poses.iter().enumerate() {
            let frame = render(&world, pose, opts);
            save_rgb_png(&image_path(out, &folder, Side::Left, f as u32, "png"), opts.width, opts.height, &frame.rgb)?;
            let depth16: Vec<u16> = frame
                .depth
                .iter()
                .map(|&d| if d > 0.0 && d * 256.0 < 65535.0 { (d * 256.0).round() as u16 } else { 0 })
                .collect();
            save_u16_png(&gt_depth_path(out, &folder, Side::Left, f as u32), opts.width, opts.height, &depth16)?;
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
    write_split(&out.join("splits/val_files.txt"), &val)?;
    write_split(&out.join("splits/test_files.txt"), &test)?;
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
