//! The synthetic world: determinism, layout, calibration, splits, LiDAR consistency.

mod common;

use std::collections::HashSet;
use std::path::Path;

use common::TempDir;
use swindepth::data::kitti::{CameraCalib, Side, SplitLine, gt_depth_path, image_path, velodyne_path};
use swindepth::geometry::mat4_rigid_inverse;
use swindepth::io::load_depth_png;
use swindepth::synth::{self, SynthOptions, drive_folder};

fn small() -> SynthOptions {
    SynthOptions { drives: 3, frames: 4, width: 96, height: 32, ..SynthOptions::default() }
}

fn read_split(path: &Path) -> Vec<SplitLine> {
    swindepth::data::kitti::read_split(path).unwrap()
}

fn all_files(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.push((p.strip_prefix(dir).unwrap().display().to_string(), std::fs::read(&p).unwrap()));
            }
        }
    }
    out.sort();
    out
}

#[test]
fn same_seed_same_bytes_other_seed_other_bytes() {
    let (a, b, c) = (TempDir::new("det-a"), TempDir::new("det-b"), TempDir::new("det-c"));
    let opts = SynthOptions { drives: 2, frames: 3, width: 64, height: 24, ..SynthOptions::default() };
    synth::generate(&a.0, &opts, &|| {}).unwrap();
    synth::generate(&b.0, &opts, &|| {}).unwrap();
    synth::generate(&c.0, &SynthOptions { seed: 1, ..opts.clone() }, &|| {}).unwrap();
    let (fa, fb, fc) = (all_files(&a.0), all_files(&b.0), all_files(&c.0));
    assert!(fa.len() > 10);
    assert!(fa == fb, "same seed gave different bytes");
    let img = |f: &[(String, Vec<u8>)]| {
        f.iter().find(|(n, _)| n.ends_with("image_02/data/0000000000.png")).unwrap().1.clone()
    };
    assert_ne!(img(&fa), img(&fc), "another seed gave the same image");
}

#[test]
fn layout_calibration_and_splits() {
    let dir = TempDir::new("layout");
    let opts = small();
    synth::generate(&dir.0, &opts, &|| {}).unwrap();
    let calib = CameraCalib::read(&dir.0.join(synth::DATE), 2).unwrap();
    let (fx, fy, cx, cy) = calib.intrinsics();
    let (efx, efy, ecx, ecy) = opts.intrinsics();
    for (a, b) in [(fx, efx), (fy, efy), (cx, ecx), (cy, ecy)] {
        assert!((a - b).abs() < 1e-3 * b, "{a} vs {b}");
    }
    assert_eq!(calib.size, (opts.width, opts.height));
    let (train, val, test) = (
        read_split(&dir.0.join("splits/train_files.txt")),
        read_split(&dir.0.join("splits/val_files.txt")),
        read_split(&dir.0.join("splits/test_files.txt")),
    );
    assert!(!train.is_empty() && !val.is_empty() && !test.is_empty());
    let drives = |l: &[SplitLine]| l.iter().map(|x| x.folder.clone()).collect::<HashSet<_>>();
    assert!(drives(&train).is_disjoint(&drives(&test)), "test drives overlap training drives");
    assert!(drives(&val).is_disjoint(&drives(&test)));
    for line in train.iter().chain(&val).chain(&test) {
        assert_eq!(line.side, Side::Left);
        for f in [line.frame - 1, line.frame, line.frame + 1] {
            assert!(image_path(&dir.0, &line.folder, Side::Left, f, "png").exists(), "missing neighbour of {line}");
        }
    }
    // Split lines round-trip through the Monodepth2 text format.
    let text = std::fs::read_to_string(dir.0.join("splits/test_files.txt")).unwrap();
    assert!(text.lines().next().unwrap().starts_with(&format!("{} 0000000001 l", drive_folder(2))));
    // Poses: 0.5-1.5 m forward per frame.
    let poses = swindepth::data::kitti::read_poses(&dir.0.join(drive_folder(0)).join("poses.txt")).unwrap();
    assert_eq!(poses.len(), opts.frames);
    for p in poses.windows(2) {
        let rel = swindepth::geometry::mat4_mul(&mat4_rigid_inverse(&p[0]), &p[1]);
        let dist = (rel[0][3].powi(2) + rel[1][3].powi(2) + rel[2][3].powi(2)).sqrt();
        assert!((0.49..=1.51).contains(&dist), "step {dist}");
        assert!(rel[2][3] > 0.45, "not moving forward");
    }
}

#[test]
fn two_drives_split_into_one_train_and_one_test() {
    let opts = SynthOptions { drives: 2, frames: 30, ..SynthOptions::default() };
    let (train, val, test) = synth::splits(&opts);
    assert!(train.iter().all(|l| l.folder == drive_folder(0)));
    assert!(val.iter().all(|l| l.folder == drive_folder(0)));
    assert!(test.iter().all(|l| l.folder == drive_folder(1)));
    assert_eq!(train.len() + val.len(), 28);
    assert_eq!(test.len(), 28);
    assert!(train.iter().all(|t| !val.contains(t)));
}

#[test]
fn lidar_projects_onto_the_exact_depth() {
    let dir = TempDir::new("lidar");
    let opts = SynthOptions { drives: 2, frames: 3, ..SynthOptions::default() };
    synth::generate(&dir.0, &opts, &|| {}).unwrap();
    let calib = CameraCalib::read(&dir.0.join(synth::DATE), 2).unwrap();
    let folder = drive_folder(0);
    let bytes = std::fs::read(velodyne_path(&dir.0, &folder, 1)).unwrap();
    assert_eq!(bytes.len() % 16, 0);
    let pts: Vec<[f32; 4]> = bytes
        .chunks_exact(16)
        .map(|c| std::array::from_fn(|k| f32::from_le_bytes(c[4 * k..4 * k + 4].try_into().unwrap())))
        .collect();
    assert!(pts.len() > 10_000, "only {} LiDAR returns", pts.len());
    let gt = load_depth_png(&gt_depth_path(&dir.0, &folder, Side::Left, 1)).unwrap();
    let (w, h, depth) = (gt.width, gt.height, gt.data);
    let t = calib.velo_to_rect_cam();
    let (fx, fy, cx, cy) = calib.intrinsics();
    let (mut n, mut good) = (0, 0);
    for p in &pts {
        let v = [p[0] as f64, p[1] as f64, p[2] as f64];
        let c: Vec<f64> = (0..3).map(|i| t[i][0] * v[0] + t[i][1] * v[1] + t[i][2] * v[2] + t[i][3]).collect();
        if c[2] < 1.0 {
            continue;
        }
        let (u, vv) = ((fx * c[0] / c[2] + cx).round(), (fy * c[1] / c[2] + cy).round());
        if u < 0.0 || vv < 0.0 || u >= w as f64 || vv >= h as f64 {
            continue;
        }
        let d = depth[vv as usize * w + u as usize] as f64;
        if d <= 0.0 {
            continue;
        }
        n += 1;
        // The LiDAR sees the same surfaces: its camera-z matches the exact depth map except
        // at depth edges, where the rounded pixel may land on the other side.
        if (d - c[2]).abs() < 0.05 * c[2] {
            good += 1;
        }
    }
    assert!(n > 1000, "only {n} LiDAR points project into the image");
    assert!(good as f64 > 0.9 * n as f64, "{good} of {n} LiDAR points agree with the depth map");
}

#[test]
fn without_rotation_the_camera_only_translates_along_the_same_path() {
    let turning = synth::camera_path(7, 40, true);
    let straight = synth::camera_path(7, 40, false);
    let mut max_angle = 0.0f64;
    for (t, s) in turning.iter().zip(&straight) {
        // The same positions; the rotation is the identity only without rotation.
        for r in 0..3 {
            assert!((t[r][3] - s[r][3]).abs() < 1e-12, "{t:?} vs {s:?}");
            for c in 0..3 {
                let eye = if r == c { 1.0 } else { 0.0 };
                assert!((s[r][c] - eye).abs() < 1e-12, "a rotation without rotation: {s:?}");
            }
        }
        max_angle = max_angle.max(((t[0][0] + t[1][1] + t[2][2] - 1.0) / 2.0).clamp(-1.0, 1.0).acos().to_degrees());
    }
    assert!(max_angle > 0.3, "the default path turns: at most {max_angle} degrees");
}
