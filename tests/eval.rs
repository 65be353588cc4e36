//! Evaluation protocol: metrics with known answers, medians of even counts, the Garg crop,
//! bilinear resizing, median scaling, the LiDAR projection's duplicate-pixel rule, npz/npy
//! round trips, and `export-gt` on a synthetic world against its exact depth.

mod common;

use common::TempDir;
use swindepth::data::kitti::CameraCalib;
use swindepth::eval::kitti::{self as eval, EvalOptions, Protocol};
use swindepth::eval::metrics::{DepthMetrics, median};
use swindepth::eval::{kitti_gt, make3d, pose};
use swindepth::map::Map;

/// A synthetic world of 2 drives under `dir/world` (`frames` each, `width x height`).
fn world(dir: &TempDir, frames: usize, width: usize, height: usize, lidar: bool) -> std::path::PathBuf {
    let path = dir.0.join("world");
    let o = swindepth::synth::SynthOptions {
        drives: 2,
        frames,
        width,
        height,
        supersample: 1,
        lidar,
        ..Default::default()
    };
    swindepth::synth::generate(&path, &o, &|| {}).unwrap();
    path
}

#[test]
fn metrics_of_hand_made_arrays() {
    let m = DepthMetrics::compute(&[1.0, 2.0, 4.0], &[1.0, 1.0, 8.0]);
    let ln2 = 2f64.ln();
    let want = [0.5, 1.5, (17.0f64 / 3.0).sqrt(), (2.0 * ln2 * ln2 / 3.0).sqrt(), 1.0 / 3.0, 1.0 / 3.0, 1.0 / 3.0];
    for ((name, got), want) in DepthMetrics::NAMES.iter().zip(m.values()).zip(want) {
        assert!((got - want).abs() < 1e-9, "{name}: {got} vs {want}");
    }
    // Ratios just under 1.25^k count, 1.25^k itself does not.
    let m = DepthMetrics::compute(&[1.0, 1.0, 1.0, 1.0], &[1.2499, 1.25, 1.5624, 1.95]);
    assert_eq!((m.a1, m.a2, m.a3), (0.25, 0.75, 1.0));
    assert_eq!(DepthMetrics::mean(&[m, DepthMetrics::default()]).a3, 0.5);
}

#[test]
fn median_of_even_counts_is_the_mean_of_the_middle_two() {
    assert_eq!(median(&[4.0, 1.0, 3.0, 2.0]), 2.5);
    assert_eq!(median(&[5.0, 1.0, 3.0]), 3.0);
    assert_eq!(median(&[7.0]), 7.0);
}

#[test]
fn garg_crop_of_kitti_is_monodepth2s() {
    // evaluate_depth.py's crop on 375x1242, which trainer.py hard-codes as [153:371, 44:1197].
    assert_eq!(eval::garg_crop(375, 1242), (153..371, 44..1197));
    assert_eq!(eval::garg_crop(100, 100), (40..99, 3..96));
}

#[test]
fn bilinear_resize_uses_half_pixel_centres() {
    let src = Map { height: 1, width: 2, data: vec![0.0, 1.0] };
    assert_eq!(src.resize_bilinear(1, 4).data, vec![0.0, 0.25, 0.75, 1.0]);
    let src = Map { height: 2, width: 2, data: vec![0.0, 2.0, 4.0, 6.0] };
    let up = src.resize_bilinear(4, 4);
    assert_eq!(&up.data[..4], &[0.0, 0.5, 1.5, 2.0]);
    // Row 1 samples y = 0.25: column 1 (x = 0.25) is 0.75 * 0.5 + 0.25 * 4.5.
    assert_eq!(up.data[5], 1.5);
    // Downsampling by 2 averages pairs.
    let down = Map { height: 1, width: 4, data: vec![0.0, 2.0, 4.0, 6.0] }.resize_bilinear(1, 2);
    assert_eq!(down.data, vec![1.0, 5.0]);
}

fn eigen_gt(h: usize, w: usize, depth: impl Fn(usize, usize) -> f32) -> Map {
    Map { height: h, width: w, data: (0..h * w).map(|i| depth(i / w, i % w)).collect() }
}

#[test]
fn median_scaling_and_masks() {
    let gt = eigen_gt(40, 60, |r, c| 5.0 + r as f32 * 0.5 + c as f32 * 0.1);
    // Disparity of twice the depth at half the resolution: exact after median scaling.
    let disp = eigen_gt(20, 30, |_, _| 0.0);
    let disp = Map { data: (0..20 * 30).map(|_| 1.0).collect(), ..disp };
    let truth = Map { data: gt.data.iter().map(|d| 1.0 / (2.0 * d)).collect(), ..gt.clone() };
    let opts = EvalOptions { protocol: Protocol::EigenBenchmark, median_scaling: true, pred_depth_scale: 1.0 };
    let r = eval::evaluate(std::slice::from_ref(&gt), std::slice::from_ref(&truth), opts).unwrap();
    assert!(r.metrics.abs_rel < 1e-6 && r.metrics.a1 == 1.0, "{:?}", r.metrics);
    assert!((r.ratio_median - 0.5).abs() < 1e-6 && r.ratio_std < 1e-6);
    let r = eval::evaluate(
        std::slice::from_ref(&gt),
        std::slice::from_ref(&truth),
        EvalOptions { median_scaling: false, ..opts },
    )
    .unwrap();
    assert!((r.metrics.abs_rel - 1.0).abs() < 1e-5);
    // --pred-depth-scale 0.5 undoes the factor.
    let r = eval::evaluate(
        std::slice::from_ref(&gt),
        &[truth],
        EvalOptions { median_scaling: false, pred_depth_scale: 0.5, ..opts },
    )
    .unwrap();
    assert!(r.metrics.abs_rel < 1e-6);
    // A constant prediction: median scaling makes it the median depth; the Eigen mask ignores
    // depths outside (1e-3, 80) and pixels outside the crop.
    let mut gt2 = gt.clone();
    gt2.data[0] = 500.0; // row 0 is outside the crop anyway
    gt2.data[30 * 60 + 30] = 90.0; // inside the crop but beyond 80 m
    let r_eigen = eval::evaluate(
        std::slice::from_ref(&gt2),
        std::slice::from_ref(&disp),
        EvalOptions { protocol: Protocol::Eigen, ..opts },
    )
    .unwrap();
    let (rows, cols) = eval::garg_crop(40, 60);
    let kept: Vec<f32> = rows
        .flat_map(|r| cols.clone().map(move |c| (r, c)))
        .map(|(r, c)| gt2.data[r * 60 + c])
        .filter(|&d| d < 80.0)
        .collect();
    let m = median(&kept);
    let want = DepthMetrics::compute(&kept, &vec![m; kept.len()]);
    assert!((r_eigen.metrics.abs_rel - want.abs_rel).abs() < 1e-6, "{} vs {}", r_eigen.metrics.abs_rel, want.abs_rel);
    assert!((r_eigen.metrics.rmse - want.rmse).abs() < 1e-4);
    // Predictions are clamped to 80 m after scaling.
    let far = Map { data: vec![1e-6; 20 * 30], ..disp };
    let r = eval::evaluate(std::slice::from_ref(&gt), &[far], EvalOptions { median_scaling: false, ..opts }).unwrap();
    let want = DepthMetrics::compute(&gt.data, &vec![80.0; gt.data.len()]);
    assert!((r.metrics.abs_rel - want.abs_rel).abs() < 1e-6 && (r.metrics.rmse - want.rmse).abs() < 1e-4);
}

/// A calibration where camera (x, y, z) = velodyne (y, z, x) and P is the identity
/// projection on a 5x4 image: pixel col = round(y / x) - 1, row = round(z / x) - 1.
fn toy_calib() -> CameraCalib {
    let mut v = swindepth::geometry::mat4_identity();
    v[0] = [0.0, 1.0, 0.0, 0.0];
    v[1] = [0.0, 0.0, 1.0, 0.0];
    v[2] = [1.0, 0.0, 0.0, 0.0];
    CameraCalib {
        p_rect: [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0]],
        r_rect: swindepth::geometry::mat4_identity(),
        velo_to_cam: v,
        size: (5, 4),
    }
}

/// A point at pixel (row, col) of the toy calibration with LiDAR depth `x`.
fn at(row: f32, col: f32, x: f32) -> [f32; 4] {
    [x, (col + 1.0) * x, (row + 1.0) * x, 0.3]
}

#[test]
fn lidar_projection_reproduces_monodepth2s_duplicate_rule() {
    let points = vec![
        at(0.0, 1.0, 10.0),
        at(0.0, 1.0, 5.0),                // same pixel: the first point's pixel gets the minimum
        at(0.0, 4.0, 7.0),                // (0, W-1) ...
        at(1.0, 0.0, 3.0),                // ... and (1, 0) share index 0*(W-1) + 4 - 1 = 1*(W-1) + 0 - 1 = 3
        [-1.0, 1.0, 1.0, 0.0],            // behind the scanner
        [2.0, 2.0 * 3.5, 2.0 * 4.5, 0.0], // u = 3.5 -> 4 (half to even) -> col 3; v = 4.5 -> 4 -> row 3
        [2.0, 2.0 * 0.4, 2.0 * 1.0, 0.0], // u = 0.4 -> 0 -> col -1: outside
        at(2.0, 2.0, 6.0),
        at(2.0, 2.0, 4.0),
        at(2.0, 2.0, 8.0), // three at one pixel: min 4 at it
    ];
    let m = kitti_gt::lidar_depth_map(&points, &toy_calib());
    assert_eq!((m.height, m.width), (4, 5));
    let px = |r: usize, c: usize| m.data[r * 5 + c];
    assert_eq!(px(0, 1), 5.0);
    assert_eq!(px(0, 4), 3.0, "the first of the index pair takes the minimum of both");
    assert_eq!(px(1, 0), 3.0);
    assert_eq!(px(3, 3), 2.0);
    assert_eq!(px(2, 2), 4.0);
    let nonzero = m.data.iter().filter(|d| **d > 0.0).count();
    assert_eq!(nonzero, 5);
    // In the other file order the pair's first point is the (1, 0) one: (0, 4) keeps its own 7.
    let swapped = vec![at(1.0, 0.0, 3.0), at(0.0, 4.0, 7.0)];
    let m = kitti_gt::lidar_depth_map(&swapped, &toy_calib());
    assert_eq!((m.data[4], m.data[5]), (7.0, 3.0));
    let swapped = vec![at(1.0, 0.0, 9.0), at(0.0, 4.0, 7.0)];
    let m = kitti_gt::lidar_depth_map(&swapped, &toy_calib());
    assert_eq!((m.data[4], m.data[5]), (7.0, 7.0));
}

#[test]
fn npz_and_npy_round_trips() {
    let dir = TempDir::new("npz");
    let maps = vec![
        Map { height: 2, width: 3, data: vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0] },
        Map { height: 1, width: 2, data: vec![7.0, 8.0] },
    ];
    let path = dir.0.join("gt.npz");
    kitti_gt::write_gt_npz(&path, &maps).unwrap();
    assert_eq!(kitti_gt::read_gt_npz(&path).unwrap(), maps);
    // Monodepth2's layout: one (N, H, W) array under "data".
    let mono = dir.0.join("mono.npz");
    {
        let mut zip = zip::ZipWriter::new(std::fs::File::create(&mono).unwrap());
        zip.start_file("data.npy", zip::write::FileOptions::default()).unwrap();
        let bytes = swindepth::io::npy_f32_bytes(&[2, 1, 2], &[1.0, 2.0, 3.0, 4.0]).unwrap();
        std::io::Write::write_all(&mut zip, &bytes).unwrap();
        zip.finish().unwrap();
    }
    let read = kitti_gt::read_gt_npz(&mono).unwrap();
    assert_eq!(read.len(), 2);
    assert_eq!(read[1], Map { height: 1, width: 2, data: vec![3.0, 4.0] });
    let npy = dir.0.join("disps.npy");
    swindepth::io::write_npy_f32(&npy, &[2, 1, 3], &[1.0, 2.0, 3.0, 4.0, 5.0, 6.0]).unwrap();
    let d = eval::read_disps_npy(&npy).unwrap();
    assert_eq!(d[1].data, vec![4.0, 5.0, 6.0]);
    // A 2-D array is not a stack of disparities.
    swindepth::io::write_npy_f32(&npy, &[2, 3], &[0.0; 6]).unwrap();
    assert!(format!("{:#}", eval::read_disps_npy(&npy).unwrap_err()).contains("expected (N, h, w)"));
}

#[test]
fn export_gt_on_a_synthetic_world_agrees_with_its_exact_depth() {
    let dir = TempDir::new("export-gt");
    let world = world(&dir, 4, 320, 96, true);
    let out = dir.0.join("gt.npz");
    let status = std::process::Command::new(env!("CARGO_BIN_EXE_swindepth"))
        .args(["export-gt", "--data-path", world.to_str().unwrap(), "--split", "eigen", "--split-file"])
        .arg(world.join("splits/test_files.txt"))
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(status.status.success(), "{}", String::from_utf8_lossy(&status.stderr));
    let lines = swindepth::data::kitti::read_split(&world.join("splits/test_files.txt")).unwrap();
    let gts = kitti_gt::read_gt_npz(&out).unwrap();
    assert_eq!(gts.len(), lines.len());
    for (l, g) in lines.iter().zip(&gts) {
        let exact = kitti_gt::ground_truth(&world, l, Protocol::EigenBenchmark).unwrap();
        assert_eq!((g.height, g.width), (exact.height, exact.width));
        // Monodepth2's pixel (r, c) is the true pixel (r + 1, c + 1); the LiDAR's x is the
        // camera's z plus the scanner's 0.27 m offset behind the camera.
        let mut rel = Vec::new();
        for r in 0..g.height - 1 {
            for c in 0..g.width - 1 {
                let (lidar, z) = (g.data[r * g.width + c], exact.data[(r + 1) * g.width + c + 1]);
                if lidar > 0.0 && z > 0.0 {
                    rel.push(((lidar - 0.27 - z) / z).abs());
                }
            }
        }
        assert!(rel.len() > 500, "{} LiDAR pixels", rel.len());
        let med = median(&rel);
        assert!(med < 0.02, "{l}: median relative difference {med}");
    }
}

#[test]
fn eval_cli_on_exported_benchmark_ground_truth() {
    let dir = TempDir::new("eval-cli");
    let world = world(&dir, 4, 64, 32, false);
    // A Monodepth2-style splits folder: DIR/eigen_benchmark/test_files.txt.
    let splits = dir.0.join("splits");
    std::fs::create_dir_all(splits.join("eigen_benchmark")).unwrap();
    std::fs::copy(world.join("splits/test_files.txt"), splits.join("eigen_benchmark/test_files.txt")).unwrap();
    let run = |args: &[&str]| {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_swindepth")).args(args).output().unwrap();
        assert!(out.status.success(), "{args:?}: {}", String::from_utf8_lossy(&out.stderr));
        String::from_utf8_lossy(&out.stdout).to_string()
    };
    let gt = dir.0.join("gt.npz");
    let p = |x: &std::path::Path| x.to_str().unwrap().to_string();
    run(&[
        "export-gt",
        "--data-path",
        &p(&world),
        "--split",
        "eigen-benchmark",
        "--splits-dir",
        &p(&splits),
        "--out",
        &p(&gt),
    ]);
    let gts = kitti_gt::read_gt_npz(&gt).unwrap();
    // Disparities at half resolution proportional to the exact inverse depth.
    let (h, w) = (16, 32);
    let mut flat = Vec::new();
    for g in &gts {
        let inv = Map { data: g.data.iter().map(|&d| if d > 0.0 { 0.3 / d } else { 0.01 }).collect(), ..g.clone() };
        flat.extend(inv.resize_bilinear(h, w).data);
    }
    let disps = dir.0.join("disps.npy");
    swindepth::io::write_npy_f32(&disps, &[gts.len(), h, w], &flat).unwrap();
    let json = dir.0.join("m.json");
    let out = run(&["eval", "--split", "eigen-benchmark", "--gt", &p(&gt), "--disps", &p(&disps), "--json", &p(&json)]);
    assert!(out.contains("abs_rel") && out.contains("Scaling ratios"), "{out}");
    let m: DepthMetrics = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    // Resizing blurs depth edges; most pixels are still within 25%.
    assert!(m.abs_rel < 0.15 && m.a1 > 0.8, "{m:?}");
    // Mismatched counts are an error.
    swindepth::io::write_npy_f32(&disps, &[1, h, w], &flat[..h * w]).unwrap();
    let bad = std::process::Command::new(env!("CARGO_BIN_EXE_swindepth"))
        .args(["eval", "--split", "eigen-benchmark", "--gt", &p(&gt), "--disps", &p(&disps)])
        .output()
        .unwrap();
    assert_eq!(bad.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("disparities"));
}

/// A minimal MATLAB v5 file (uncompressed) holding one double array `name` of size `dims`
/// with `values` in column-major order.
fn write_mat(path: &std::path::Path, name: &str, dims: &[usize], values: &[f64]) {
    fn element(kind: u32, data: &[u8]) -> Vec<u8> {
        let mut v = Vec::new();
        v.extend(kind.to_le_bytes());
        v.extend((data.len() as u32).to_le_bytes());
        v.extend(data);
        while v.len() % 8 != 0 {
            v.push(0);
        }
        v
    }
    let mut header = vec![b' '; 128];
    let text = b"MATLAB 5.0 MAT-file, written by swindepth's tests";
    header[..text.len()].copy_from_slice(text);
    header[116..124].fill(0);
    header[124..126].copy_from_slice(&0x0100u16.to_le_bytes());
    header[126..128].copy_from_slice(b"IM");
    let mut body = Vec::new();
    body.extend(element(6, &[6u32.to_le_bytes(), 0u32.to_le_bytes()].concat())); // flags: mxDOUBLE_CLASS
    body.extend(element(5, &dims.iter().flat_map(|&d| (d as i32).to_le_bytes()).collect::<Vec<u8>>()));
    body.extend(element(1, name.as_bytes()));
    body.extend(element(9, &values.iter().flat_map(|v| v.to_le_bytes()).collect::<Vec<u8>>()));
    let mut file = header;
    file.extend(14u32.to_le_bytes());
    file.extend((body.len() as u32).to_le_bytes());
    file.extend(body);
    std::fs::write(path, file).unwrap();
}

#[test]
fn make3d_ground_truth_reads_position3dgrid_depth_column_major() {
    let dir = TempDir::new("make3d");
    let (h, w) = (55, 305);
    let value = |i: usize, j: usize, k: usize| (k * 1000 + i) as f64 + j as f64 * 1e-3;
    let mut values = vec![0.0; h * w * 4];
    for k in 0..4 {
        for j in 0..w {
            for i in 0..h {
                values[i + j * h + k * h * w] = value(i, j, k);
            }
        }
    }
    let path = dir.0.join("depth_sph_corr-test.mat");
    write_mat(&path, "Position3DGrid", &[h, w, 4], &values);
    let m = make3d::read_make3d_depth(&path).unwrap();
    assert_eq!((m.height, m.width), (h, w));
    for (i, j) in [(0, 0), (17, 100), (54, 304), (30, 7)] {
        assert_eq!(m.data[i * w + j], value(i, j, 3) as f32, "({i}, {j})");
    }
    // A corrupt file is an error naming it.
    let bad = dir.0.join("depth_sph_corr-bad.mat");
    std::fs::write(&bad, b"MATLAB 5.0 MAT-file, truncated").unwrap();
    assert!(format!("{:#}", make3d::read_make3d_depth(&bad).unwrap_err()).contains("depth_sph_corr-bad.mat"));
    // The protocol: rows 17..38, nearest resize of the prediction, median scaling, cap 70.
    let gt = Map { height: h, width: w, data: (0..h * w).map(|p| 5.0 + (p % w) as f32 * 0.1).collect() };
    let pred = Map {
        height: 42,
        width: 610,
        data: (0..42 * 610).map(|p| 2.0 * (5.0 + ((p % 610) / 2) as f32 * 0.1)).collect(),
    };
    let r = make3d::make3d_image(&gt, &pred).unwrap();
    assert!(r.abs_rel < 1e-6 && r.rmse < 1e-4 && r.rmse_log10 < 1e-6, "{r:?}");
    let far = Map { height: 21, width: 305, data: vec![1e4; 21 * 305] };
    let mut gt_far = gt.clone();
    gt_far.data.iter_mut().for_each(|d| *d = 60.0);
    gt_far.data[20 * w] = 80.0; // beyond 70: masked
    let r = make3d::make3d_image(&gt_far, &far).unwrap();
    assert!(r.abs_rel < 1e-6, "a constant prediction scaled to the constant ground truth: {r:?}");
}

#[test]
fn ate_of_known_trajectories() {
    let line = |s: f64| -> Vec<[f64; 3]> { (0..5).map(|i| [i as f64 * s, 0.0, 0.5 * i as f64 * s]).collect() };
    // Scale and the first position are aligned away.
    let gt = line(1.0);
    let shifted: Vec<[f64; 3]> = line(0.3).iter().map(|p| [p[0] + 4.0, p[1] - 1.0, p[2]]).collect();
    assert!(pose::compute_ate(&gt, &shifted) < 1e-12);
    // A sideways error of 1 at the last frame only: sqrt(1 - projection onto the scale) / N.
    let mut bent = gt.clone();
    bent[4][1] = 1.0;
    let ate = pose::compute_ate(&gt, &bent);
    let dot: f64 = gt.iter().zip(&bent).map(|(a, b)| a.iter().zip(b).map(|(x, y)| x * y).sum::<f64>()).sum();
    let norm: f64 = bent.iter().map(|p| p.iter().map(|v| v * v).sum::<f64>()).sum();
    let s = dot / norm;
    let err: f64 =
        gt.iter().zip(&bent).map(|(a, b)| a.iter().zip(b).map(|(x, y)| (y * s - x).powi(2)).sum::<f64>()).sum();
    assert!((ate - err.sqrt() / 5.0).abs() < 1e-12 && ate > 0.0);
    // Snippets: predictions equal to the ground-truth local motions (up to scale) score 0.
    let global: Vec<swindepth::geometry::Mat4> = (0..8)
        .map(|i| {
            let r = swindepth::geometry::rotation_xyz(0.0, 0.05 * i as f64, 0.0);
            swindepth::geometry::mat4_from_rt(&r, [0.2 * i as f64, 0.0, 1.0 * i as f64])
        })
        .collect();
    use swindepth::geometry::{mat4_mul, mat4_rigid_inverse};
    let local: Vec<_> =
        (1..8).map(|i| mat4_rigid_inverse(&mat4_mul(&mat4_rigid_inverse(&global[i - 1]), &global[i]))).collect();
    let scaled: Vec<_> = local
        .iter()
        .map(|m| {
            let mut m = *m;
            (0..3).for_each(|k| m[k][3] *= 0.25);
            m
        })
        .collect();
    let (mean, std) = pose::snippet_ate(&global, &scaled);
    assert!(mean < 1e-9 && std < 1e-9, "{mean} {std}");
    let still = vec![swindepth::geometry::mat4_identity(); 7];
    assert!(pose::snippet_ate(&global, &still).0 > 0.1);
}

#[test]
fn eval_pose_runs_on_an_odometry_layout() {
    let dir = TempDir::new("eval-pose");
    let world = world(&dir, 6, 96, 64, false);
    // KITTI odometry layout: sequences/09/image_2/%06d.png and poses/09.txt.
    let odom = dir.0.join("odom");
    let images = odom.join("sequences/09/image_2");
    std::fs::create_dir_all(&images).unwrap();
    std::fs::create_dir_all(odom.join("poses")).unwrap();
    let folder = swindepth::synth::drive_folder(0);
    for f in 0..6u32 {
        let src = swindepth::data::kitti::image_path(&world, &folder, swindepth::data::kitti::Side::Left, f, "png");
        std::fs::copy(src, images.join(format!("{f:06}.png"))).unwrap();
    }
    std::fs::copy(world.join(&folder).join("poses.txt"), odom.join("poses/09.txt")).unwrap();
    // A tiny depth network with the (full-size) pose network, untrained.
    let w = dir.0.join("w.safetensors");
    tiny_checkpoint(&w, 64, 96, true);
    let json = dir.0.join("ate.json");
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_swindepth"))
        .args(["eval-pose", "--sequence", "9", "--png"])
        .arg("--data-path")
        .arg(&odom)
        .arg("--weights")
        .arg(&w)
        .arg("--json")
        .arg(&json)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(String::from_utf8_lossy(&out.stdout).contains("Trajectory error"));
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert!(v["ate_mean"].as_f64().unwrap().is_finite() && v["frames"] == 6);
}

#[test]
fn agrees_with_monodepth2s_own_evaluation_code() {
    let data = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/monodepth2_eval");
    let dir = TempDir::new("mono-ref");
    let world = world(&dir, 6, 320, 96, true);
    let lines = swindepth::data::kitti::read_split(&world.join("splits/test_files.txt")).unwrap();
    // Ground truth: Monodepth2's generate_depth_map, saved as its export_gt_depth.py does.
    let reference = kitti_gt::read_gt_npz(&data.join("gt_eigen.npz")).unwrap();
    assert_eq!(reference.len(), lines.len());
    let ours: Vec<Map> = lines.iter().map(|l| kitti_gt::ground_truth(&world, l, Protocol::Eigen).unwrap()).collect();
    for (i, (a, b)) in ours.iter().zip(&reference).enumerate() {
        assert_eq!((a.height, a.width), (b.height, b.width));
        let differing = a.data.iter().zip(&b.data).filter(|(x, y)| x != y).count();
        assert_eq!(differing, 0, "line {i}: {differing} pixels differ from generate_depth_map");
    }
    let benchmark: Vec<Map> =
        lines.iter().map(|l| kitti_gt::ground_truth(&world, l, Protocol::EigenBenchmark).unwrap()).collect();
    let disps = eval::read_disps_npy(&data.join("disps.npy")).unwrap();
    let expected: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(data.join("expected.json")).unwrap()).unwrap();
    for (split, protocol, gts) in
        [("eigen", Protocol::Eigen, &ours), ("eigen_benchmark", Protocol::EigenBenchmark, &benchmark)]
    {
        for (mode, median_scaling, scale) in
            [("median", true, 1.0), ("no_median", false, 1.0), ("scaled_2", false, 2.0)]
        {
            let r =
                eval::evaluate(gts, &disps, EvalOptions { protocol, median_scaling, pred_depth_scale: scale }).unwrap();
            let want = &expected[split][mode];
            for (name, got) in DepthMetrics::NAMES.iter().zip(r.metrics.values()) {
                let w = want[name].as_f64().unwrap();
                assert!((got - w).abs() <= 1e-4 * w.abs().max(1e-3), "{split}/{mode}/{name}: {got} vs Monodepth2 {w}");
            }
            if median_scaling {
                for (name, got) in [("ratio_median", r.ratio_median), ("ratio_std", r.ratio_std)] {
                    let w = want[name].as_f64().unwrap();
                    assert!((got - w).abs() <= 1e-4 * w.abs().max(1e-3), "{split}/{name}: {got} vs {w}");
                }
            }
        }
    }
}

/// A tiny depth network (with or without the pose network) saved as a checkpoint.
fn tiny_checkpoint(path: &std::path::Path, height: usize, width: usize, pose: bool) {
    let swin = swindepth::model::swin::SwinConfig {
        embed_dim: 8,
        depths: vec![1, 1, 1, 1],
        num_heads: vec![1, 1, 1, 1],
        ..swindepth::model::swin::SwinConfig::swindepth()
    };
    let dcm = swindepth::model::dcmnet::DcmConfig {
        in_channels: swin.num_features(),
        channels: 8,
        ..swindepth::model::dcmnet::DcmConfig::swindepth()
    };
    let config = swindepth::model::network::NetConfig {
        encoder: swindepth::model::network::EncoderConfig::Swin(swin),
        decoder: swindepth::model::network::DecoderConfig::Dcmnet(dcm),
        height,
        width,
        pose,
        pose_input_scale: 1,
        init: Default::default(),
        translation_gain: 1.0,
        pose_model: Default::default(),
        pose_frames: 2,
    };
    let nets = config.init(&burn::tensor::Device::flex()).unwrap();
    swindepth::weights::save(path, &nets, &config).unwrap();
}

#[test]
fn eval_with_a_model_on_kitti_layout_and_on_make3d() {
    let dir = TempDir::new("eval-model");
    let world = world(&dir, 4, 96, 64, true);
    let w = dir.0.join("w.safetensors");
    tiny_checkpoint(&w, 32, 64, false);
    let disps = dir.0.join("disps.npy");
    let json = dir.0.join("m.json");
    let run = |args: &[&std::ffi::OsStr]| {
        std::process::Command::new(env!("CARGO_BIN_EXE_swindepth")).args(args).output().unwrap()
    };
    let os = |s: &str| std::ffi::OsString::from(s);
    let out = run(&[
        &os("eval"),
        &os("--split"),
        &os("eigen"),
        &os("--png"),
        &os("--weights"),
        w.as_os_str(),
        &os("--data-path"),
        world.as_os_str(),
        &os("--split-file"),
        world.join("splits/test_files.txt").as_os_str(),
        &os("--save-disps"),
        disps.as_os_str(),
        &os("--json"),
        json.as_os_str(),
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let saved = eval::read_disps_npy(&disps).unwrap();
    assert_eq!(saved.len(), 2);
    assert_eq!((saved[0].height, saved[0].width), (32, 64));
    // disp_to_depth's scaled disparity: within [1/100, 1/0.1].
    assert!(saved.iter().flat_map(|m| &m.data).all(|d| *d >= 0.01 && *d <= 10.0));
    let m: DepthMetrics = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert!(m.abs_rel.is_finite() && m.a1 >= 0.0);

    // Make3D: Test134/img-NAME.jpg (1704x2272) and Gridlaserdata/depth_sph_corr-NAME.mat.
    let make3d = dir.0.join("make3d");
    std::fs::create_dir_all(make3d.join("Test134")).unwrap();
    std::fs::create_dir_all(make3d.join("Gridlaserdata")).unwrap();
    let img = image::RgbImage::from_fn(1704, 2272, |x, y| image::Rgb([(x / 7) as u8, (y / 9) as u8, 90]));
    let (h, wd) = (55, 305);
    let mut grid = vec![0.0; h * wd * 4];
    for j in 0..wd {
        for i in 0..h {
            grid[i + j * h + 3 * h * wd] = 5.0 + i as f64 * 0.5;
        }
    }
    for name in ["a", "b"] {
        img.save(make3d.join(format!("Test134/img-{name}.jpg"))).unwrap();
    }
    write_mat(&make3d.join("Gridlaserdata/depth_sph_corr-a.mat"), "Position3DGrid", &[h, wd, 4], &grid);
    std::fs::write(make3d.join("Gridlaserdata/depth_sph_corr-b.mat"), b"corrupt").unwrap();
    let names = dir.0.join("make3d_files.txt");
    std::fs::write(&names, "a\nb\n").unwrap();
    let args = |skip: bool| {
        let mut v = vec![
            os("eval"),
            os("--split"),
            os("make3d"),
            os("--data-path"),
            make3d.clone().into_os_string(),
            os("--weights"),
            w.clone().into_os_string(),
            os("--split-file"),
            names.clone().into_os_string(),
            os("--json"),
            json.clone().into_os_string(),
        ];
        if skip {
            v.push(os("--skip-bad"));
        }
        v
    };
    let strict: Vec<std::ffi::OsString> = args(false);
    let out = run(&strict.iter().map(|s| s.as_os_str()).collect::<Vec<_>>());
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("depth_sph_corr-b.mat"));
    let lenient = args(true);
    let out = run(&lenient.iter().map(|s| s.as_os_str()).collect::<Vec<_>>());
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!((v["images"].as_u64(), v["skipped"].as_u64()), (Some(1), Some(1)));
    assert!(v["abs_rel"].as_f64().unwrap().is_finite() && v["rmse_log10"].as_f64().unwrap() >= 0.0);
}
