//! Depth supervision (`train --supervision depth|both`): the losses against their formulas,
//! the ground truth at the training size, a supervised run against a self-supervised one on
//! the synthetic world, LiDAR scans as the teacher (through the calibration), KITTI's
//! projected LiDAR on the real kitti_tiny frames, and what is refused.

mod common;

use std::path::Path;

use burn::tensor::Device;
use common::training::*;
use common::{TempDir, ad, central_diff, tensor, values};
use swindepth::data::dataset::Dataset;
use swindepth::loss::objective::ScaleWeighting;
use swindepth::loss::supervision::{DepthLoss, SILOG_LAMBDA, Supervision, berhu, silog, supervised_loss};
use swindepth::map::Map;
use swindepth::train::validation::evaluate_split;
use swindepth::train::{Preset, RunDir, read_log};

/// Two images of 2x3: the first with four valid pixels (a hole and one beyond 100 m), the
/// second without ground truth.
fn hand_made() -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let depth = vec![2.0, 4.0, 1.0, 8.0, 3.0, 5.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0];
    let gt = vec![1.0, 4.0, 0.0, 10.0, 150.0, 2.5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
    let valid = gt.iter().map(|&g| if g > 0.1 && g < 100.0 { 1.0 } else { 0.0 }).collect();
    (depth, gt, valid)
}

/// SILog of the first image by hand, in f64.
fn silog_by_hand(depth: &[f32], gt: &[f32], lambda: f64) -> f64 {
    let g: Vec<f64> = [0, 1, 3, 5].iter().map(|&i| (depth[i] as f64).ln() - (gt[i] as f64).ln()).collect();
    let mean = g.iter().sum::<f64>() / 4.0;
    let mean_sq = g.iter().map(|x| x * x).sum::<f64>() / 4.0;
    (mean_sq - lambda * mean * mean).sqrt()
}

fn scalar(t: burn::tensor::Tensor<1>) -> f64 {
    values(t)[0] as f64
}

#[test]
fn silog_and_berhu_equal_their_formulas_on_a_hand_made_case() {
    let dev = Device::flex();
    let (depth, gt, valid) = hand_made();
    let t = |v: &[f32]| tensor(v.to_vec(), [2, 1, 2, 3], &dev);
    let s = scalar(silog(t(&depth), t(&gt), t(&valid), SILOG_LAMBDA));
    let want = silog_by_hand(&depth, &gt, SILOG_LAMBDA as f64);
    assert!((s - want).abs() < 1e-6, "silog {s} vs {want}");
    // With lambda 1 the loss ignores the scale: the depth times 3 scores the same.
    let tripled: Vec<f32> = depth.iter().map(|d| 3.0 * d).collect();
    let (a, b) = (scalar(silog(t(&depth), t(&gt), t(&valid), 1.0)), scalar(silog(t(&tripled), t(&gt), t(&valid), 1.0)));
    assert!((a - b).abs() < 1e-5 && (a - silog_by_hand(&depth, &gt, 1.0)).abs() < 1e-5, "{a} vs {b}");
    // With 0.85 it does not (the depth is metric): 0.425 -> 0.677.
    let scaled = scalar(silog(t(&tripled), t(&gt), t(&valid), SILOG_LAMBDA));
    assert!((scaled - silog_by_hand(&tripled, &gt, SILOG_LAMBDA as f64)).abs() < 1e-5 && scaled > 1.5 * s, "{scaled}");

    // BerHu: errors |x| = 1, 0, 2, 2.5 on the valid pixels; c = 0.2 x 2.5 = 0.5.
    let b = scalar(berhu(t(&depth), t(&gt), t(&valid)));
    let c = 0.5f64;
    let rev = |x: f64| if x <= c { x } else { (x * x + c * c) / (2.0 * c) };
    let want = (rev(1.0) + rev(0.0) + rev(2.0) + rev(2.5)) / 4.0;
    assert!((b - want).abs() < 1e-5, "berhu {b} vs {want}");

    // Through the multi-scale loss: one scale whose sigmoid disparity decodes to `depth`.
    let (lo, hi) = (0.1f32, 100.0f32);
    let disp: Vec<f32> = depth.iter().map(|d| (1.0 / d - 1.0 / hi) / (1.0 / lo - 1.0 / hi)).collect();
    let (total, per_scale) =
        supervised_loss(&[t(&disp)], &t(&gt), (lo, hi), DepthLoss::Silog, ScaleWeighting::Monodepth2);
    assert_eq!(per_scale.len(), 1);
    assert!((scalar(total) - silog_by_hand(&depth, &gt, SILOG_LAMBDA as f64)).abs() < 1e-4);
    // A batch without any ground truth gives 0, not NaN.
    let none = vec![0.0; 12];
    let (zero, _) = supervised_loss(&[t(&disp)], &t(&none), (lo, hi), DepthLoss::Silog, ScaleWeighting::Official);
    assert_eq!(scalar(zero), 0.0);
}

#[test]
fn the_depth_losses_gradients_match_finite_differences() {
    let dev = ad();
    let (depth, gt, valid) = hand_made();
    for loss in [DepthLoss::Silog, DepthLoss::Berhu] {
        let f = |x: &[f32]| {
            let t = |v: &[f32]| tensor(v.to_vec(), [2, 1, 2, 3], &Device::flex());
            scalar(swindepth::loss::supervision::depth_loss(t(x), t(&gt), t(&valid), loss))
        };
        let p = tensor(depth.clone(), [2, 1, 2, 3], &dev).require_grad();
        let l = swindepth::loss::supervision::depth_loss(
            p.clone(),
            tensor(gt.clone(), [2, 1, 2, 3], &dev),
            tensor(valid.clone(), [2, 1, 2, 3], &dev),
            loss,
        );
        let g = values(p.grad(&l.backward()).unwrap());
        for k in 0..12 {
            // BerHu's threshold is a fifth of the largest error, held constant (detached):
            // the largest error's own finite difference moves the threshold too.
            if loss == DepthLoss::Berhu && k == 5 {
                continue;
            }
            let fd = central_diff(f, &depth, k, 1e-3);
            assert!((g[k] - fd).abs() < 2e-3, "{loss:?}[{k}]: {} vs {fd}", g[k]);
            // Pixels without ground truth get no gradient.
            if valid[k] == 0.0 {
                assert_eq!(g[k], 0.0, "{loss:?}[{k}]");
            }
        }
    }
}

#[test]
fn ground_truth_reaches_the_training_size_keeping_sparse_points_and_the_nearest() {
    // 4x6 -> 2x3: each cell holds 2x2 pixels; the nearest positive depth wins, holes stay 0.
    let mut data = vec![0.0; 24];
    data[0] = 5.0; // cell (0, 0)
    data[7] = 3.0; // cell (0, 0), nearer
    data[4] = 9.0; // cell (0, 2)
    data[23] = 7.0; // cell (1, 2)
    let m = Map::new(4, 6, data).pool_nearest(2, 3);
    assert_eq!(m.data, vec![3.0, 0.0, 9.0, 0.0, 0.0, 7.0]);
    // A non-integer ratio: column x goes to cell floor(5 x / 19) (4, 4, 4, 4, 3 columns).
    let sparse = Map::new(1, 19, (0..19).map(|i| 1.0 + i as f32).collect()).pool_nearest(1, 5);
    assert_eq!(sparse.data, vec![1.0, 5.0, 9.0, 13.0, 17.0]);
    // Smaller than the training size: nearest neighbour.
    let up = Map::new(1, 2, vec![1.0, 2.0]).pool_nearest(2, 4);
    assert_eq!(up.data, vec![1.0, 1.0, 2.0, 2.0, 1.0, 1.0, 2.0, 2.0]);
}

/// The tiny world's options supervised with its exact depth alone, as `--supervision depth`
/// sets them (the target frame, no pose network).
fn supervised(world: &Path, epochs: usize) -> swindepth::train::TrainOptions {
    let over = swindepth::train::options::Overrides { supervision: Some(Supervision::Depth), ..Default::default() };
    let mut o = over.apply(Preset::Demo, world.to_path_buf(), world.join("splits/train_files.txt")).unwrap();
    assert_eq!((o.frame_ids.as_slice(), o.net.pose), (&[0][..], false));
    let base = tiny_options(world);
    o.net = swindepth::model::network::NetConfig { pose: false, ..base.net };
    (o.batch_size, o.num_workers, o.epochs) = (base.batch_size, base.num_workers, epochs);
    o
}

#[test]
fn a_short_supervised_run_beats_the_self_supervised_one_and_is_metric() {
    let dir = TempDir::new("supervised-vs-self");
    let world = dir.0.join("world");
    tiny_world(&world);
    let test = dataset(&world, "test_files.txt");
    let score = |opts: &swindepth::train::TrainOptions, run: &Path| {
        train(opts, run, false).unwrap();
        let (_, nets) = load_weights(&RunDir(run.to_path_buf()).weights());
        let valid = burn::module::Module::valid(&nets);
        evaluate_split(&valid, &test, &opts.objective, 80.0, &Device::flex()).unwrap()
    };
    let epochs = 12;
    let mut own = tiny_options(&world);
    own.epochs = epochs;
    let self_supervised = score(&own, &dir.0.join("self"));
    let opts = supervised(&world, epochs);
    let sup = score(&opts, &dir.0.join("sup"));
    println!(
        "36 steps: supervised abs_rel {:.3} (metric; median-scaled {:.3}) vs self-supervised {:.3} (median-scaled); \
         constant {:.3}",
        sup.model.abs_rel, sup.model_median_scaled.abs_rel, self_supervised.model.abs_rel, sup.baseline.abs_rel
    );
    // The same scoring (median-scaled: the shape of the depth) for both; the supervised run
    // is scored without it by default (its depth is metric). Measured: 0.325 against 0.463;
    // its metric scale needs more steps than these 36 (SILog keeps 15% of the scale term).
    assert!(opts.objective.is_metric() && !own.objective.is_metric());
    let (a, b) = (sup.model_median_scaled.abs_rel, self_supervised.model_median_scaled.abs_rel);
    assert!(a < 0.8 * b, "supervised {a} vs self-supervised {b}");
    // The run stored what it trained with, has no pose network, and logged the depth loss.
    let stored = RunDir(dir.0.join("sup")).read_options().unwrap();
    assert_eq!(stored.objective.supervision, Supervision::Depth);
    let (_, nets) = load_weights(&dir.0.join("sup/weights.safetensors"));
    assert!(nets.pose.is_none());
    // The loss falls (per step it is noisy at batch 2: the means of the first and last six).
    let losses = read_log(&dir.0.join("sup/log.jsonl")).unwrap().0;
    let mean = |l: &[(usize, f64)]| l.iter().map(|(_, v)| v).sum::<f64>() / l.len() as f64;
    let (first, last) = (mean(&losses[..6]), mean(&losses[losses.len() - 6..]));
    assert!(last < 0.85 * first, "{first} -> {last}: {losses:?}");
}

#[test]
fn lidar_scans_supervise_through_the_calibration_and_the_checkpoint_predicts_and_evaluates() {
    let dir = TempDir::new("supervised-lidar");
    let world = dir.0.join("world");
    let o = swindepth::synth::SynthOptions {
        drives: 3,
        frames: 9,
        width: W,
        height: H,
        supersample: 1,
        lidar: true,
        ..Default::default()
    };
    swindepth::synth::generate(&world, &o, &|| {}).unwrap();
    // Without the exact depth the LiDAR scans are the ground truth: projected into the line's
    // camera as export-gt does.
    for d in 0..3 {
        std::fs::remove_dir_all(world.join(swindepth::synth::drive_folder(d)).join("proj_depth")).unwrap();
    }
    let ds = dataset(&world, "train_files.txt");
    let s = ds.load(0, None, true).unwrap();
    let gt = s.depth_gt.expect("LiDAR ground truth");
    let path = ds.depth_gt_path(0).unwrap();
    assert_eq!(path.extension().unwrap(), "bin");
    let calib = swindepth::data::kitti::CameraCalib::read(&world.join("2000_01_01"), 2).unwrap();
    let points = swindepth::data::kitti::read_velodyne(&path).unwrap();
    assert_eq!(gt, swindepth::data::kitti::lidar_depth_map(&points, &calib));
    let hits = gt.data.iter().filter(|&&d| d > 0.0).count();
    assert!(hits > 200 && hits < gt.data.len(), "{hits} LiDAR pixels of {}", gt.data.len());

    // The command line: semi-supervised (view synthesis + LiDAR), then predict and eval.
    let bin = env!("CARGO_BIN_EXE_swindepth");
    let p = |x: &Path| x.to_str().unwrap().to_string();
    let run = dir.0.join("run");
    let out = std::process::Command::new(bin)
        .args(["train", "--preset", "demo", "--png", "--data-path", &p(&world), "--split-file"])
        .arg(world.join("splits/train_files.txt"))
        .args(["--val-split-file", &p(&world.join("splits/val_files.txt")), "--out", &p(&run)])
        .args(["--height", "64", "--width", "96", "--batch-size", "2", "--steps", "2"])
        .args(["--supervision", "both", "--supervision-weight", "0.5", "--supervision-loss", "berhu"])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let stored = RunDir(run.clone()).read_options().unwrap();
    assert_eq!(
        (stored.objective.supervision, stored.objective.supervision_loss, stored.objective.supervision_weight),
        (Supervision::Both, DepthLoss::Berhu, 0.5)
    );
    assert_eq!(stored.frame_ids, vec![0, -1, 1]);
    let (_, nets) = load_weights(&run.join("weights.safetensors"));
    assert!(nets.pose.is_some(), "both trains the pose network");
    let weights = run.join("weights.safetensors");
    let image = world.join(swindepth::synth::drive_folder(2)).join("image_02/data/0000000004.png");
    let out = std::process::Command::new(bin)
        .args(["predict", "--weights", &p(&weights), "--input", &p(&image), "--out", &p(&dir.0)])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(dir.0.join("0000000004_disp.png").is_file());
    let json = dir.0.join("m.json");
    let out = std::process::Command::new(bin)
        .args(["eval", "--split", "eigen", "--png", "--weights", &p(&weights), "--data-path", &p(&world)])
        .args(["--split-file", &p(&world.join("splits/test_files.txt")), "--json", &p(&json)])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let m: swindepth::eval::metrics::DepthMetrics =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert!(m.abs_rel.is_finite() && m.a1 > 0.0, "{m:?}");
}

#[test]
fn supervision_refuses_data_without_ground_truth_and_flags_that_do_not_apply() {
    let dir = TempDir::new("supervised-refused");
    let world = dir.0.join("world");
    tiny_world(&world);
    // One frame's exact depth gone (the tiny world has no LiDAR): named, with the count.
    let lines = swindepth::data::kitti::read_split(&world.join("splits/train_files.txt")).unwrap();
    let first = &lines[0];
    std::fs::remove_file(swindepth::data::kitti::gt_depth_path(&world, &first.folder, first.side, first.frame))
        .unwrap();
    let err = format!("{:#}", train(&supervised(&world, 1), &dir.0.join("run"), false).unwrap_err());
    assert!(err.contains("train_files.txt:1") && err.contains("no ground-truth depth"), "{err}");
    assert!(err.contains(&format!("1 of {} lines", lines.len())), "{err}");
    assert!(!dir.0.join("run/options.json").exists(), "nothing written");
    // Flags that do not go with the depth loss alone.
    let bin = env!("CARGO_BIN_EXE_swindepth");
    let base = ["train", "--preset", "demo", "--data-path", world.to_str().unwrap(), "--split-file"];
    for (extra, want) in [
        (&["--supervision", "depth", "--frame-ids", "0,-1,1"][..], "--frame-ids has no use"),
        (&["--supervision", "depth", "--motion", "poses"][..], "--motion goes with the view-synthesis loss"),
        (
            &["--supervision", "depth", "--feature-metric", "1"][..],
            "--feature-metric goes with the view-synthesis loss",
        ),
        (&["--supervision", "both", "--supervision-weight", "0"][..], "--supervision-weight must be a positive"),
    ] {
        let out = std::process::Command::new(bin)
            .args(base)
            .arg(world.join("splits/train_files.txt"))
            .args(["--out", dir.0.join("flags").to_str().unwrap()])
            .args(extra)
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{extra:?}: {stderr}");
        assert!(stderr.contains(want), "{extra:?}: {stderr}");
    }
}

#[test]
fn kitti_lidar_supervises_the_real_kitti_tiny_frames() {
    let Some(root) = common::shared_data("kitti_tiny") else { return };
    let dir = TempDir::new("supervised-kitti");
    let split = dir.0.join("split.txt");
    let lines: String = (1..=5).map(|f| format!("2011_09_26/2011_09_26_drive_0023_sync {f:010} l\n")).collect();
    std::fs::write(&split, lines).unwrap();
    // The demo preset at 96x320, the projected LiDAR (proj_depth/velodyne npz) as the teacher.
    let over = swindepth::train::options::Overrides {
        supervision: Some(Supervision::Depth),
        height: Some(96),
        width: Some(320),
        batch_size: Some(5),
        png: true,
        ..Default::default()
    };
    let mut opts = over.apply(Preset::Demo, root.clone(), split.clone()).unwrap();
    (opts.epochs, opts.num_workers) = (20, 2);
    let run = dir.0.join("run");
    train(&opts, &run, false).unwrap();
    let losses = read_log(&run.join("log.jsonl")).unwrap().0;
    let (_, nets) = load_weights(&RunDir(run).weights());
    let data = Dataset::open(
        swindepth::data::dataset::DatasetOptions {
            root: root.clone(),
            height: 96,
            width: 320,
            frame_ids: vec![0],
            ext: "png".into(),
            scales: 4,
            kitti_default_k: false,
            stereo: None,
            scaled_sources: false,
            color_jitter: Default::default(),
            layout: Default::default(),
        },
        &split,
    )
    .unwrap();
    let valid = burn::module::Module::valid(&nets);
    let m = evaluate_split(&valid, &data, &opts.objective, 80.0, &Device::flex()).unwrap();
    println!(
        "kitti_tiny LiDAR-supervised, 20 steps: loss {:.3} -> {:.3}; abs_rel {:.3} (metric; median-scaled {:.3}) vs \
         constant {:.3}",
        losses[0].1,
        losses.last().unwrap().1,
        m.model.abs_rel,
        m.model_median_scaled.abs_rel,
        m.baseline.abs_rel
    );
    assert!(losses.last().unwrap().1 < 0.6 * losses[0].1, "{losses:?}");
    // Metric depth, scored without median scaling, beats the median-scaled constant.
    assert!(m.model.abs_rel < 0.75 * m.baseline.abs_rel, "{m:?}");
}
