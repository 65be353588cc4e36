//! View synthesis end to end: warping a source frame into the target view by the exact
//! depth and relative pose reproduces the target (synthetic world), and lowers the error
//! clearly on real KITTI frames with LiDAR depth and OXTS poses.

mod common;

use burn::tensor::{Device, Tensor};
use common::*;
use swindepth::data::kitti::{
    CalibFile, CameraCalib, Oxts, Side, camera_poses, gt_depth_path, image_path, oxts_path, poses_from_oxts,
};
use swindepth::geometry::{Mat4, backproject, intrinsics, mat4_mul, mat4_rigid_inverse, mat4_tensor, project};
use swindepth::io::{load_depth_png, load_rgb, read_npz_f32};
use swindepth::loss::photometric_error;
use swindepth::ops::grid_sample::grid_sample_border;
use swindepth::synth::{self, SynthOptions, drive_folder};

/// Warps `source` into the target view: returns the warped image `[1, 3, H, W]`, the grid and
/// the projected depth in the source camera `[H * W]`.
fn warp(
    source: Tensor<4>,
    depth: &[f32],
    cam: (f64, f64, f64, f64),
    target_to_source: &Mat4,
) -> (Tensor<4>, Tensor<4>, Vec<f32>) {
    let [_, _, h, w] = source.dims();
    let dev = source.device();
    let (k, inv_k) = intrinsics(cam.0, cam.1, cam.2, cam.3);
    let pts = backproject(tensor(depth.to_vec(), [1, 1, h, w], &dev), mat4_tensor(&[inv_k], &dev));
    let t = mat4_tensor(&[*target_to_source], &dev);
    let z = values(t.clone().matmul(pts.clone()).slice([0..1, 2..3, 0..h * w]));
    let grid = project(pts, mat4_tensor(&[k], &dev), t, h, w);
    (grid_sample_border(source, grid.clone()), grid, z)
}

fn image_tensor(path: &std::path::Path, dev: &Device) -> Tensor<4> {
    let img = load_rgb(path).unwrap();
    tensor(img.data, [1, 3, img.height, img.width], dev)
}

#[test]
fn exact_depth_and_pose_reproduce_the_target_frame() {
    let dir = TempDir::new("warp");
    let opts = SynthOptions { drives: 2, frames: 3, lidar: false, ..SynthOptions::default() };
    synth::generate(&dir.0, &opts, &|| {}).unwrap();
    let dev = Device::flex();
    let folder = drive_folder(0);
    let calib = CameraCalib::read(&dir.0.join(synth::DATE), 2).unwrap();
    assert_eq!(calib.size, (opts.width, opts.height));
    let poses = swindepth::data::kitti::read_poses(&dir.0.join(&folder).join("poses.txt")).unwrap();
    let gt = load_depth_png(&gt_depth_path(&dir.0, &folder, Side::Left, 1)).unwrap();
    let (w, h, depth) = (gt.width, gt.height, gt.data);
    let depth_src_all = [0u32, 2].map(|f| load_depth_png(&gt_depth_path(&dir.0, &folder, Side::Left, f)).unwrap().data);
    let target = image_tensor(&image_path(&dir.0, &folder, Side::Left, 1, "png"), &dev);
    for (si, src) in [0u32, 2].into_iter().enumerate() {
        let source = image_tensor(&image_path(&dir.0, &folder, Side::Left, src, "png"), &dev);
        let t = mat4_mul(&mat4_rigid_inverse(&poses[src as usize]), &poses[1]);
        let (warped, grid, z_proj) = warp(source.clone(), &depth, calib.intrinsics(), &t);
        // Non-occluded: the source sees the same surface (its own depth agrees).
        let src_depth = tensor::<4>(depth_src_all[si].clone(), [1, 1, h, w], &dev);
        let z_seen = values(grid_sample_border(src_depth, grid.clone()));
        let g = values(grid);
        let err = values(photometric_error(warped, target.clone()));
        let ident = values(photometric_error(source.clone(), target.clone()));
        // Pixels whose whole 3x3 SSIM window sees one surface (no depth edge) that the
        // source also sees (its own depth agrees with the projected depth).
        let smooth = |i: usize| {
            let (y, x) = (i / w, i % w);
            (y - 1..=y + 1).all(|yy| (x - 1..=x + 1).all(|xx| (depth[yy * w + xx] - depth[i]).abs() < 0.03 * depth[i]))
        };
        let mask: Vec<usize> = (w..w * (h - 1))
            .filter(|&i| {
                let border = i % w == 0 || i % w == w - 1;
                let inside = g[2 * i].abs() < 0.98 && g[2 * i + 1].abs() < 0.98;
                let visible =
                    depth[i] > 0.0 && z_seen[i] > 0.0 && (z_seen[i] - z_proj[i]).abs() < 0.03 * z_proj[i] + 0.05;
                !border && inside && visible && smooth(i)
            })
            .collect();
        let n = mask.len();
        let mean = |v: &[f32]| mask.iter().map(|&i| v[i] as f64).sum::<f64>() / n as f64;
        let (e, e0) = (mean(&err), mean(&ident));
        let mut errs: Vec<f32> = mask.iter().map(|&i| err[i]).collect();
        errs.sort_by(f32::total_cmp);
        let median = errs[n / 2];
        eprintln!("source {src}: {n} pixels, warped error mean {e:.4} median {median:.4}, identity {e0:.4}");
        assert!(n > w * h / 3, "too few non-occluded pixels: {n}");
        assert!(median < 0.01, "median warped photometric error {median} is not small");
        assert!(e < 0.05, "mean warped photometric error {e} is not small");
        assert!(e < 0.35 * e0, "warp ({e}) is not far better than identity ({e0})");
        // Control: the same warp with the pose 15 cm off along x is clearly worse, so the
        // bounds above do measure the geometry.
        let mut off = t;
        off[0][3] += 0.15;
        let (warped_off, _, _) = warp(source.clone(), &depth, calib.intrinsics(), &off);
        let e_off = mean(&values(photometric_error(warped_off, target.clone())));
        eprintln!("source {src}: pose 15 cm off: {e_off:.4}");
        assert!(e < 0.7 * e_off, "exact pose ({e}) is not clearly better than a perturbed one ({e_off})");
    }
}

#[test]
fn kitti_lidar_depth_and_oxts_pose_explain_the_motion() {
    let Some(root) = shared_data("kitti_tiny") else { return };
    let date = root.join("2011_09_26");
    let folder = "2011_09_26/2011_09_26_drive_0023_sync";
    let dev = Device::flex();
    let calib = CameraCalib::read(&date, 2).unwrap();
    let imu_to_velo = CalibFile::read(&date.join("calib_imu_to_velo.txt")).unwrap().rigid().unwrap();
    let records: Vec<Oxts> = (0..7).map(|f| Oxts::read(&oxts_path(&root, folder, f)).unwrap()).collect();
    let cams = camera_poses(&poses_from_oxts(&records), &calib, &imu_to_velo);
    let lidar =
        read_npz_f32(&root.join(folder).join("proj_depth/velodyne/image_02/0000000003.npz"), "velodyne_depth").unwrap();
    let (w, h) = calib.size;
    assert_eq!(lidar.shape, vec![h, w]);
    let target = image_tensor(&image_path(&root, folder, Side::Left, 3, "png"), &dev);
    let source = image_tensor(&image_path(&root, folder, Side::Left, 2, "png"), &dev);
    let t = mat4_mul(&mat4_rigid_inverse(&cams[2]), &cams[3]);
    // The car moves forward about a metre per frame at 10 Hz.
    assert!(t[2][3] > 0.3 && t[2][3] < 3.0, "implausible forward motion {}", t[2][3]);
    let (warped, grid, _) = warp(source.clone(), &lidar.data, calib.intrinsics(), &t);
    let (wv, sv, tv, g) = (values(warped), values(source), values(target), values(grid));
    let (mut e, mut e0, mut n) = (0.0f64, 0.0f64, 0usize);
    let hw = h * w;
    for i in 0..hw {
        if lidar.data[i] <= 0.0 || g[2 * i].abs() > 0.98 || g[2 * i + 1].abs() > 0.98 {
            continue;
        }
        let l1 = |a: &[f32]| (0..3).map(|c| (a[c * hw + i] - tv[c * hw + i]).abs() as f64).sum::<f64>() / 3.0;
        e += l1(&wv);
        e0 += l1(&sv);
        n += 1;
    }
    let (e, e0) = (e / n as f64, e0 / n as f64);
    eprintln!("kitti_tiny 2->3: {n} LiDAR pixels, warped L1 {e:.4}, identity {e0:.4}");
    assert!(n > 10_000, "too few LiDAR pixels {n}");
    assert!(e < 0.6 * e0, "warp ({e}) is not clearly better than identity ({e0})");
}
