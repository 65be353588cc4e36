//! The KITTI raw data layout: calibration files, OXTS GPS/IMU records turned into poses
//! (as pykitti and the KITTI devkit do), and Monodepth2-style split lines.
//!
//! Layout: `DATE/calib_cam_to_cam.txt`, `DATE/calib_velo_to_cam.txt`,
//! `DATE/calib_imu_to_velo.txt`, `DATE/DATE_drive_XXXX_sync/image_0{2,3}/data/%010d.png`,
//! `.../oxts/data/%010d.txt`, `.../velodyne_points/data/%010d.bin` (the LiDAR scans, projected
//! into a camera as Monodepth2's `generate_depth_map`).

use std::collections::{BTreeMap, HashMap};
use std::fmt;
use std::fs;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, anyhow, bail, ensure};

use crate::geometry::{
    Mat4, mat4_from_rt, mat4_identity, mat4_mul, mat4_rigid_inverse, mat4_translation, rotation_xyz,
};

/// Monodepth2's normalised KITTI intrinsics (fx/W, fy/H, cx/W, cy/H): `--kitti-default-k`,
/// and the camera of the synthetic world.
pub const KITTI_DEFAULT_K: [f64; 4] = [0.58, 1.92, 0.5, 0.5];

/// A KITTI calibration text file: `KEY: v1 v2 ...` lines. Keys whose values are not
/// numbers (such as `calib_time`) are left out.
#[derive(Clone, Debug, Default)]
pub struct CalibFile {
    /// The file read.
    pub path: PathBuf,
    /// The numbers of each key.
    pub values: BTreeMap<String, Vec<f64>>,
}

impl CalibFile {
    /// Reads `path`; a line that is not `KEY: values` is an error naming the file and line.
    pub fn read(path: &Path) -> Result<Self> {
        let text = fs::read_to_string(path).with_context(|| format!("cannot read calibration {}", path.display()))?;
        let mut values = BTreeMap::new();
        for (n, line) in text.lines().enumerate() {
            if line.trim().is_empty() {
                continue;
            }
            let (key, rest) =
                line.split_once(':').ok_or_else(|| anyhow!("{}:{}: expected `KEY: values`", path.display(), n + 1))?;
            let nums: Result<Vec<f64>, _> = rest.split_whitespace().map(str::parse::<f64>).collect();
            if let Ok(nums) = nums {
                values.insert(key.trim().to_string(), nums);
            }
        }
        Ok(Self { path: path.to_path_buf(), values })
    }

    /// The values of `key`, which must have exactly `n` numbers.
    pub fn get(&self, key: &str, n: usize) -> Result<&[f64]> {
        let v = self.values.get(key).ok_or_else(|| anyhow!("{}: no {key} entry", self.path.display()))?;
        if v.len() != n {
            bail!("{}: {key} has {} values, expected {n}", self.path.display(), v.len());
        }
        Ok(v)
    }

    fn mat3(&self, key: &str) -> Result<[[f64; 3]; 3]> {
        let v = self.get(key, 9)?;
        Ok([[v[0], v[1], v[2]], [v[3], v[4], v[5]], [v[6], v[7], v[8]]])
    }

    /// `[R | T]` from the `R` and `T` entries (velo-to-cam, imu-to-velo files).
    pub fn rigid(&self) -> Result<Mat4> {
        let r = self.mat3("R")?;
        let t = self.get("T", 3)?;
        Ok(mat4_from_rt(&r, [t[0], t[1], t[2]]))
    }
}

/// Formats one calibration line as KITTI does (`%e` with 6 decimals).
pub fn calib_line(key: &str, values: &[f64]) -> String {
    let nums: Vec<String> = values.iter().map(|v| format_e(*v)).collect();
    format!("{key}: {}", nums.join(" "))
}

/// C's `%e`: `1.234560e+02`.
fn format_e(v: f64) -> String {
    let s = format!("{v:.6e}");
    let (mant, exp) = s.split_once('e').expect("exponent");
    let exp: i32 = exp.parse().expect("exponent digits");
    format!("{mant}e{}{:02}", if exp < 0 { '-' } else { '+' }, exp.abs())
}

/// The rectified colour camera 2 or 3 of a drive date.
#[derive(Clone, Debug)]
pub struct CameraCalib {
    /// `P_rect_0{cam}` (3x4, row-major).
    pub p_rect: [[f64; 4]; 3],
    /// `R_rect_00` in a 4x4 identity.
    pub r_rect: Mat4,
    /// `velo -> cam0` rigid transform (`calib_velo_to_cam.txt`).
    pub velo_to_cam: Mat4,
    /// Image size `(width, height)` from `S_rect_0{cam}`.
    pub size: (usize, usize),
}

/// The stereo pair's transform from the `side` camera into the other one (target-camera
/// points into the source camera, as the pose network predicts it): the difference of the
/// rectified cameras' offsets from `P_rect_02` and `P_rect_03` (KITTI: about 0.54 m along x,
/// negative from the left camera). Monodepth2's `stereo_T` is this with x alone, 0.1 m.
pub fn stereo_transform(date_dir: &Path, side: Side) -> Result<Mat4> {
    let own = CameraCalib::read(date_dir, side.camera())?.offset();
    let other = CameraCalib::read(date_dir, side.other().camera())?.offset();
    pair_transform(own, other, &date_dir.join("calib_cam_to_cam.txt"))
}

impl CameraCalib {
    /// The rectified camera's offset from rectified camera 0 in metres, `K^-1 P_rect[:, 3]`
    /// (a point `X` in camera 0's frame is `X + offset` in this camera's).
    pub fn offset(&self) -> [f64; 3] {
        projection_offset(&self.p_rect)
    }

    /// Reads the calibration of camera `cam` (2 = left colour, 3 = right) from `date_dir`.
    pub fn read(date_dir: &Path, cam: u8) -> Result<Self> {
        let c2c = CalibFile::read(&date_dir.join("calib_cam_to_cam.txt"))?;
        let v2c = CalibFile::read(&date_dir.join("calib_velo_to_cam.txt"))?;
        let p = c2c.get(&format!("P_rect_0{cam}"), 12)?;
        let mut p_rect = [[0.0; 4]; 3];
        for (i, row) in p_rect.iter_mut().enumerate() {
            row.copy_from_slice(&p[4 * i..4 * i + 4]);
        }
        let r = c2c.mat3("R_rect_00")?;
        let s = c2c.get(&format!("S_rect_0{cam}"), 2)?;
        if !(s[0] >= 1.0 && s[1] >= 1.0 && s[0].is_finite() && s[1].is_finite()) {
            bail!("{}: S_rect_0{cam} is not an image size", c2c.path.display());
        }
        let (fx, fy, cx, cy) = (p_rect[0][0], p_rect[1][1], p_rect[0][2], p_rect[1][2]);
        if !(fx > 0.0 && fy > 0.0 && fx.is_finite() && fy.is_finite() && cx.is_finite() && cy.is_finite()) {
            bail!(
                "{}: P_rect_0{cam} has focal lengths ({fx}, {fy}) and centre ({cx}, {cy}): the focal lengths must be \
                 positive and all four finite",
                c2c.path.display()
            );
        }
        ensure!(p.iter().all(|v| v.is_finite()), "{}: P_rect_0{cam} has a non-finite value", c2c.path.display());
        Ok(Self {
            p_rect,
            r_rect: mat4_from_rt(&r, [0.0; 3]),
            velo_to_cam: v2c.rigid()?,
            size: (s[0].round() as usize, s[1].round() as usize),
        })
    }

    /// Intrinsics `(fx, fy, cx, cy)` in pixels of the full-size image.
    pub fn intrinsics(&self) -> (f64, f64, f64, f64) {
        (self.p_rect[0][0], self.p_rect[1][1], self.p_rect[0][2], self.p_rect[1][2])
    }

    /// velo -> rectified camera `cam` (pykitti's `T_camN_velo`: the rectified camera-0 frame
    /// shifted by the baseline `P_rect[0][3] / P_rect[0][0]`).
    pub fn velo_to_rect_cam(&self) -> Mat4 {
        let mut shift = mat4_identity();
        shift[0][3] = self.p_rect[0][3] / self.p_rect[0][0];
        mat4_mul(&shift, &mat4_mul(&self.r_rect, &self.velo_to_cam))
    }
}

/// Monodepth2's `sub2ind`: `row * (W - 1) + col - 1` (sic: pixels (r, W-1) and (r+1, 0) share
/// an index, and the reference code treats them as duplicates).
fn sub2ind(width: usize, row: i64, col: i64) -> i64 {
    row * (width as i64 - 1) + col - 1
}

/// `generate_depth_map(calib_dir, velo_filename, cam=2, vel_depth=True)`: LiDAR points
/// `[N, 4]` (x, y, z, reflectance; reflectance ignored) projected into the rectified camera
/// with `P_rect x R_rect x velo_to_cam` in float64, forward-facing points only (x >= 0),
/// pixels `round(u / w) - 1` (half to even), depth = the LiDAR's x; where several points
/// share a linear index the first of them (file order) gets their minimum.
pub fn lidar_depth_map(points: &[[f32; 4]], calib: &CameraCalib) -> crate::map::Map {
    let (w, h) = calib.size;
    let mut p = [[0f64; 4]; 3];
    let rv = crate::geometry::mat4_mul(&calib.r_rect, &calib.velo_to_cam);
    for i in 0..3 {
        for j in 0..4 {
            p[i][j] = (0..4).map(|k| calib.p_rect[i][k] * rv[k][j]).sum();
        }
    }
    // (col, row, depth) of the points that land in the image, in file order.
    let mut hits: Vec<(i64, i64, f64)> = Vec::new();
    for pt in points.iter().filter(|pt| pt[0] >= 0.0) {
        let v = [pt[0] as f64, pt[1] as f64, pt[2] as f64, 1.0];
        let proj: [f64; 3] = std::array::from_fn(|i| (0..4).map(|k| p[i][k] * v[k]).sum());
        let u = (proj[0] / proj[2]).round_ties_even() - 1.0;
        let r = (proj[1] / proj[2]).round_ties_even() - 1.0;
        if u >= 0.0 && r >= 0.0 && u < w as f64 && r < h as f64 {
            hits.push((u as i64, r as i64, pt[0] as f64));
        }
    }
    let mut depth = vec![0f64; w * h];
    for &(u, r, d) in &hits {
        depth[r as usize * w + u as usize] = d; // the last point per pixel, as numpy assigns
    }
    let mut groups: HashMap<i64, (usize, f64, usize)> = HashMap::new(); // index -> (first, min, count)
    for (i, &(u, r, d)) in hits.iter().enumerate() {
        let e = groups.entry(sub2ind(w, r, u)).or_insert((i, d, 0));
        e.1 = e.1.min(d);
        e.2 += 1;
    }
    for &(first, min, count) in groups.values() {
        if count > 1 {
            let (u, r, _) = hits[first];
            depth[r as usize * w + u as usize] = min;
        }
    }
    crate::map::Map {
        height: h,
        width: w,
        data: depth.into_iter().map(|d| if d < 0.0 { 0.0 } else { d as f32 }).collect(),
    }
}

/// KITTI velodyne points (`float32` x, y, z, reflectance).
pub fn read_velodyne(path: &Path) -> Result<Vec<[f32; 4]>> {
    let bytes = std::fs::read(path).with_context(|| format!("cannot read LiDAR scan {}", path.display()))?;
    ensure!(
        bytes.len() % 16 == 0,
        "{}: {} bytes is not a whole number of (x, y, z, r) float32 points",
        path.display(),
        bytes.len()
    );
    Ok(bytes
        .chunks_exact(16)
        .map(|c| std::array::from_fn(|i| f32::from_le_bytes(c[4 * i..4 * i + 4].try_into().expect("4 bytes"))))
        .collect())
}

/// One OXTS record's pose fields (the first six of 30 numbers).
#[derive(Clone, Copy, Debug)]
pub struct Oxts {
    /// Latitude, degrees.
    pub lat: f64,
    /// Longitude, degrees.
    pub lon: f64,
    /// Altitude, metres.
    pub alt: f64,
    /// Roll, radians.
    pub roll: f64,
    /// Pitch, radians.
    pub pitch: f64,
    /// Yaw (heading), radians.
    pub yaw: f64,
}

impl Oxts {
    /// Reads one `oxts/data/*.txt` record (30 numbers; the first six must be finite).
    pub fn read(path: &Path) -> Result<Self> {
        let text = fs::read_to_string(path).with_context(|| format!("cannot read OXTS record {}", path.display()))?;
        let v: Result<Vec<f64>, _> = text.split_whitespace().map(str::parse::<f64>).collect();
        let v = v.with_context(|| format!("{}: not a list of numbers", path.display()))?;
        if v.len() < 6 {
            bail!("{}: expected at least 6 numbers, found {}", path.display(), v.len());
        }
        if let Some(i) = v[..6].iter().position(|x| !x.is_finite()) {
            bail!("{}: number {} (of lat, lon, alt, roll, pitch, yaw) is {}", path.display(), i + 1, v[i]);
        }
        Ok(Self { lat: v[0], lon: v[1], alt: v[2], roll: v[3], pitch: v[4], yaw: v[5] })
    }
}

/// Earth radius of the KITTI devkit's Mercator projection (metres).
const EARTH_RADIUS: f64 = 6378137.0;

/// IMU-to-world poses of a sequence of OXTS records (pykitti's `poses_from_oxts`): Mercator
/// projection with the scale of the first record's latitude, rotation `Rz(yaw) Ry(pitch)
/// Rx(roll)`, translation relative to the first record.
pub fn poses_from_oxts(records: &[Oxts]) -> Vec<Mat4> {
    let Some(first) = records.first() else { return Vec::new() };
    let scale = (first.lat * std::f64::consts::PI / 180.0).cos();
    let position = |o: &Oxts| {
        let tx = scale * o.lon * std::f64::consts::PI * EARTH_RADIUS / 180.0;
        let ty = scale * EARTH_RADIUS * ((90.0 + o.lat) * std::f64::consts::PI / 360.0).tan().ln();
        [tx, ty, o.alt]
    };
    let origin = position(first);
    records
        .iter()
        .map(|o| {
            let p = position(o);
            let r = rotation_xyz(o.roll, o.pitch, o.yaw);
            mat4_from_rt(&r, [p[0] - origin[0], p[1] - origin[1], p[2] - origin[2]])
        })
        .collect()
}

/// Camera-to-world poses of rectified camera `cam` from IMU-to-world poses:
/// `T_w_cam = T_w_imu * inv(T_cam_imu)` with `T_cam_imu = T_cam_velo * T_velo_imu`.
pub fn camera_poses(imu_poses: &[Mat4], cam: &CameraCalib, imu_to_velo: &Mat4) -> Vec<Mat4> {
    let cam_imu = mat4_mul(&cam.velo_to_rect_cam(), imu_to_velo);
    let imu_cam = mat4_rigid_inverse(&cam_imu);
    imu_poses.iter().map(|p| mat4_mul(p, &imu_cam)).collect()
}

/// Left (`l`, image_02) or right (`r`, image_03) camera.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Side {
    /// The left colour camera, `image_02`.
    Left,
    /// The right colour camera, `image_03`.
    Right,
}

impl Side {
    /// The other camera of the stereo pair.
    pub fn other(self) -> Side {
        match self {
            Side::Left => Side::Right,
            Side::Right => Side::Left,
        }
    }
    /// KITTI's camera number (2 or 3).
    pub fn camera(self) -> u8 {
        match self {
            Side::Left => 2,
            Side::Right => 3,
        }
    }
    /// The split files' letter (`l` or `r`).
    pub fn letter(self) -> char {
        match self {
            Side::Left => 'l',
            Side::Right => 'r',
        }
    }
}

/// One line of a Monodepth2 split file: `2011_09_26/2011_09_26_drive_0002_sync 69 l`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SplitLine {
    /// The drive folder, `DATE/DATE_drive_NNNN_sync`.
    pub folder: String,
    /// The frame index.
    pub frame: u32,
    /// The camera.
    pub side: Side,
}

impl SplitLine {
    /// Parses `FOLDER FRAME l|r`; anything else is an error saying what it expected.
    pub fn parse(line: &str) -> Result<Self> {
        let parts: Vec<&str> = line.split_whitespace().collect();
        if parts.len() != 3 {
            bail!("expected `FOLDER FRAME l|r`, found {line:?}");
        }
        let frame = parts[1].parse().with_context(|| format!("frame index {:?} is not a number", parts[1]))?;
        let side = match parts[2] {
            "l" => Side::Left,
            "r" => Side::Right,
            s => bail!("side {s:?} is neither l nor r"),
        };
        Ok(Self { folder: parts[0].to_string(), frame, side })
    }
}

impl fmt::Display for SplitLine {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} {:010} {}", self.folder, self.frame, self.side.letter())
    }
}

/// Which of KITTI's folder layouts a data set is in (Monodepth2's `--dataset`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Layout {
    /// KITTI raw: `DATE/DRIVE_sync/image_0{2,3}/data/%010d.EXT`, calibration per date.
    #[default]
    Raw,
    /// KITTI odometry: `sequences/NN/image_{2,3}/%06d.EXT`, `sequences/NN/calib.txt`,
    /// `poses/NN.txt`; split lines `N FRAME l|r` (Monodepth2's `kitti_odom`).
    Odometry,
}

impl Layout {
    /// The image of frame `frame` of `folder` seen by `side`'s camera.
    pub fn image_path(self, root: &Path, folder: &str, side: Side, frame: u32, ext: &str) -> PathBuf {
        match self {
            Layout::Raw => image_path(root, folder, side, frame, ext),
            Layout::Odometry => {
                odometry_dir(root, folder).join(format!("image_{}", side.camera())).join(format!("{frame:06}.{ext}"))
            }
        }
    }

    /// The stereo pair's transform from `side`'s camera into the other (see
    /// [`stereo_transform`]) for a split line's `folder`.
    pub fn stereo_transform(self, root: &Path, folder: &str, side: Side) -> Result<Mat4> {
        match self {
            Layout::Raw => stereo_transform(&root.join(folder.split('/').next().unwrap_or(folder)), side),
            Layout::Odometry => {
                let calib = odometry_calib(root, folder)?;
                let (own, other) = (calib[side.camera() as usize], calib[side.other().camera() as usize]);
                pair_transform(own, other, &odometry_dir(root, folder).join("calib.txt"))
            }
        }
    }

    /// Camera-to-world poses of `side`'s camera over `folder`'s frames, where the data set
    /// has them: raw as [`drive_camera_poses`]; odometry from `poses/NN.txt` (camera 0's),
    /// moved to the colour camera by its offset in `calib.txt`.
    pub fn camera_poses(self, root: &Path, folder: &str, side: Side) -> Result<Option<Vec<Mat4>>> {
        match self {
            Layout::Raw => drive_camera_poses(root, folder, side),
            Layout::Odometry => {
                let n = odometry_sequence(folder)?;
                let path = root.join("poses").join(format!("{n:02}.txt"));
                if !path.is_file() {
                    return Ok(None);
                }
                let t = odometry_calib(root, folder)?[side.camera() as usize];
                // X_cam = X_0 + t, so the camera's pose is P_0 [I | -t].
                let shift = mat4_translation([-t[0], -t[1], -t[2]]);
                Ok(Some(read_poses(&path)?.iter().map(|p| mat4_mul(p, &shift)).collect()))
            }
        }
    }
}

/// The sequence number of an odometry split line's folder (`8` in `8 4056 r`).
pub fn odometry_sequence(folder: &str) -> Result<u32> {
    folder.parse().with_context(|| {
        format!("'{folder}' is not an odometry sequence number (KITTI odometry lines are `N FRAME l|r`)")
    })
}

/// `sequences/NN` of an odometry line's folder.
fn odometry_dir(root: &Path, folder: &str) -> PathBuf {
    let n = folder.parse::<u32>().map_or_else(|_| folder.to_string(), |n| format!("{n:02}"));
    root.join("sequences").join(n)
}

/// The offsets of cameras 0..3 from camera 0 in an odometry sequence's `calib.txt`
/// (`P0`..`P3`, each `K [I | t]`).
fn odometry_calib(root: &Path, folder: &str) -> Result<[[f64; 3]; 4]> {
    let path = odometry_dir(root, folder).join("calib.txt");
    let c = CalibFile::read(&path)?;
    let mut out = [[0.0; 3]; 4];
    for (cam, o) in out.iter_mut().enumerate() {
        let p = c.get(&format!("P{cam}"), 12)?;
        let p: [[f64; 4]; 3] = std::array::from_fn(|i| std::array::from_fn(|j| p[4 * i + j]));
        ensure!(p[0][0] > 0.0 && p[1][1] > 0.0, "{}: P{cam} has no positive focal lengths", path.display());
        *o = projection_offset(&p);
    }
    Ok(out)
}

/// A rectified camera's offset from camera 0 in metres, `K^-1 P[:, 3]` for `P = K [I | t]`.
fn projection_offset(p: &[[f64; 4]; 3]) -> [f64; 3] {
    let (fx, fy, cx, cy) = (p[0][0], p[1][1], p[0][2], p[1][2]);
    let tz = p[2][3];
    [(p[0][3] - cx * tz) / fx, (p[1][3] - cy * tz) / fy, tz]
}

/// The transform from the camera at offset `own` into the one at `other` (a translation),
/// refused where they coincide (`calib` names the file).
fn pair_transform(own: [f64; 3], other: [f64; 3], calib: &Path) -> Result<Mat4> {
    let t = [other[0] - own[0], other[1] - own[1], other[2] - own[2]];
    let baseline = (t[0] * t[0] + t[1] * t[1] + t[2] * t[2]).sqrt();
    if !(baseline > 1e-6 && baseline.is_finite()) {
        bail!(
            "{}: the two colour cameras' projections place them {baseline} m apart: stereo needs a baseline (the \
             fourth column of the right camera's P, -fx times the baseline)",
            calib.display()
        );
    }
    Ok(mat4_translation(t))
}

/// Paths inside a drive folder `DATE/DRIVE_sync`.
pub fn image_path(root: &Path, folder: &str, side: Side, frame: u32, ext: &str) -> PathBuf {
    root.join(folder).join(format!("image_0{}", side.camera())).join("data").join(format!("{frame:010}.{ext}"))
}

/// The projected-LiDAR ground truth of a frame (`proj_depth/groundtruth`, KITTI's depth benchmark).
pub fn gt_depth_path(root: &Path, folder: &str, side: Side, frame: u32) -> PathBuf {
    root.join(folder)
        .join("proj_depth/groundtruth")
        .join(format!("image_0{}", side.camera()))
        .join(format!("{frame:010}.png"))
}

/// A frame's Velodyne scan (`velodyne_points/data/*.bin`).
pub fn velodyne_path(root: &Path, folder: &str, frame: u32) -> PathBuf {
    root.join(folder).join("velodyne_points/data").join(format!("{frame:010}.bin"))
}

/// A frame's OXTS record (`oxts/data/*.txt`).
pub fn oxts_path(root: &Path, folder: &str, frame: u32) -> PathBuf {
    root.join(folder).join("oxts/data").join(format!("{frame:010}.txt"))
}

/// The camera-to-world pose of every frame of a drive for camera `side`, where the data set
/// has them: the drive's `poses.txt` (the synthetic world), else its OXTS records (KITTI raw,
/// through the calibration as the devkit does). `None` when the drive has neither.
pub fn drive_camera_poses(root: &Path, folder: &str, side: Side) -> Result<Option<Vec<Mat4>>> {
    let drive = root.join(folder);
    let poses = drive.join("poses.txt");
    if poses.is_file() {
        return read_poses(&poses).map(Some);
    }
    let oxts_dir = drive.join("oxts/data");
    if !oxts_dir.is_dir() {
        return Ok(None);
    }
    let mut records = Vec::new();
    for frame in 0.. {
        let path = oxts_path(root, folder, frame);
        if !path.is_file() {
            break;
        }
        records.push(Oxts::read(&path)?);
    }
    let date = root.join(folder.split('/').next().unwrap_or(folder));
    let cam = CameraCalib::read(&date, side.camera())?;
    let imu_to_velo = CalibFile::read(&date.join("calib_imu_to_velo.txt"))?.rigid()?;
    Ok(Some(camera_poses(&poses_from_oxts(&records), &cam, &imu_to_velo)))
}

/// Parses every non-blank line of a text file with `parse`; an error names the file and the
/// line number. `what` names the file's kind in the error when it cannot be read.
fn parse_lines<T>(path: &Path, what: &str, parse: impl Fn(&str) -> Result<T>) -> Result<Vec<T>> {
    let text = fs::read_to_string(path).with_context(|| format!("cannot read {what} {}", path.display()))?;
    // A UTF-8 byte-order mark (some Windows editors write one) is not part of the first line.
    let text = text.strip_prefix('\u{feff}').unwrap_or(&text);
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(n, l)| parse(l).with_context(|| format!("{}:{}", path.display(), n + 1)))
        .collect()
}

/// One line of Monodepth2's `benchmark` split (`splits/benchmark/test_files.txt`): `FOLDER N`,
/// the KITTI depth prediction benchmark's test image `FOLDER/NNNNNNNNNN.png` (its
/// `test_depth_prediction_anonymous` folder holds `image/0000000000.png` ..).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct BenchmarkLine {
    /// The folder under the data path (`image`).
    pub folder: String,
    /// The image's number.
    pub frame: u32,
}

impl BenchmarkLine {
    /// The image file under `root`.
    pub fn image_path(&self, root: &Path) -> PathBuf {
        root.join(&self.folder).join(format!("{:010}.png", self.frame))
    }
}

/// Reads a `benchmark` split file: `FOLDER N` per line; anything else is an error naming the
/// line.
pub fn read_benchmark_split(path: &Path) -> Result<Vec<BenchmarkLine>> {
    let lines = parse_lines(path, "benchmark split file", |l| {
        let parts: Vec<&str> = l.split_whitespace().collect();
        ensure!(parts.len() == 2, "malformed benchmark split line '{l}': expected FOLDER N (as `image 0`)");
        let frame =
            parts[1].parse().with_context(|| format!("malformed benchmark split line '{l}': N is not a number"))?;
        Ok(BenchmarkLine { folder: parts[0].to_string(), frame })
    })?;
    ensure!(!lines.is_empty(), "{}: the split file lists no images", path.display());
    Ok(lines)
}

/// Reads a pose file in KITTI odometry's format (`poses/NN.txt`, and the synthetic world's
/// `poses.txt`): one camera-to-world 3x4 row-major matrix per line, 12 numbers.
pub fn read_poses(path: &Path) -> Result<Vec<Mat4>> {
    parse_lines(path, "poses", |l| {
        let v: Vec<f64> =
            l.split_whitespace().map(str::parse).collect::<Result<_, _>>().context("not a list of numbers")?;
        ensure!(v.len() == 12, "expected 12 numbers, found {}", v.len());
        ensure!(v.iter().all(|x| x.is_finite()), "a number is not finite (NaN or infinity): not a pose");
        let mut m = mat4_identity();
        for i in 0..3 {
            m[i].copy_from_slice(&v[4 * i..4 * i + 4]);
        }
        Ok(m)
    })
}

/// Reads a split file (`folder frame side` lines), naming a bad line.
pub fn read_split(path: &Path) -> Result<Vec<SplitLine>> {
    let lines = parse_lines(path, "split file", |l| {
        SplitLine::parse(l).with_context(|| format!("malformed split line '{l}'"))
    })?;
    ensure!(!lines.is_empty(), "{}: the split file lists no frames", path.display());
    Ok(lines)
}
