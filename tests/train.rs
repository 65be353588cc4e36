//! The data reader and the trainer on a tiny synthetic world: intrinsics, augmentation
//! determinism, split validation, resume-equals-uninterrupted, the NaN stop; the reader on
//! real KITTI frames.

mod common;

use std::path::Path;

use common::TempDir;
use swindepth::data::augment::{ColorJitter, hsv_to_rgb, rgb_to_hsv};
use swindepth::data::dataset::{Dataset, DatasetOptions};
use swindepth::train::validation::evaluate_split;
use swindepth::train::{Preset, RunDir, TrainOptions, read_log};

use common::training::*;

#[test]
fn reader_gives_scaled_intrinsics_targets_and_depth() {
    let dir = TempDir::new("reader");
    let world = tiny_world(&dir.0);
    let d = dataset(&dir.0, "val_files.txt");
    let s = d.load(0, None, true).unwrap();
    assert_eq!(s.color.len(), 3);
    assert_eq!(s.color[0].len(), 3 * H * W);
    let sizes: Vec<usize> = s.target_scaled.iter().map(Vec::len).collect();
    assert_eq!(sizes, vec![3 * H * W / 4, 3 * H * W / 16, 3 * H * W / 64]);
    let (fx, fy, cx, cy) = world.intrinsics();
    for (got, want) in [(s.k[0], fx), (s.k[1], fy), (s.k[2], cx), (s.k[3], cy)] {
        assert!((got - want).abs() < 1e-3, "{got} vs {want}");
    }
    // Without augmentation the network sees the plain frames.
    assert_eq!(s.color, s.color_aug);
    let gt = s.depth_gt.expect("the world has exact depth");
    assert_eq!((gt.height, gt.width), (H, W));
    assert!(gt.data.iter().filter(|d| **d > 0.0).count() > H * W / 2);
    // The previous frame is a different image.
    assert_ne!(s.color[0], s.color[1]);
}

#[test]
fn augmentation_is_deterministic_given_the_seed_and_the_same_for_all_frames() {
    let dir = TempDir::new("augment");
    tiny_world(&dir.0);
    let d = dataset(&dir.0, "train_files.txt");
    let a = d.load(3, Some(42), false).unwrap();
    let b = d.load(3, Some(42), false).unwrap();
    assert_eq!(a.color_aug, b.color_aug);
    assert_eq!(a.color, b.color);
    // Over many seeds both flips and jitters happen, about half the time each.
    let plain = d.load(3, None, false).unwrap();
    let (mut flipped, mut jittered) = (0, 0);
    for seed in 0..40 {
        let s = d.load(3, Some(seed), false).unwrap();
        let is_flipped = s.color[0] != plain.color[0];
        let is_jittered = s.color_aug[0] != s.color[0];
        flipped += is_flipped as usize;
        jittered += is_jittered as usize;
        if is_flipped {
            // A horizontal flip: row 5 reversed.
            let row = |img: &[f32]| img[5 * W..6 * W].to_vec();
            let mut r = row(&plain.color[0]);
            r.reverse();
            let diff: f32 = r.iter().zip(row(&s.color[0])).map(|(a, b)| (a - b).abs()).sum::<f32>() / W as f32;
            assert!(diff < 0.02, "flipped row differs by {diff}");
        }
        if is_jittered {
            // The same jitter on every frame: the source frames are jittered too.
            assert!(s.color_aug[1] != s.color[1] && s.color_aug[2] != s.color[2]);
        } else {
            assert_eq!(s.color_aug, s.color);
        }
    }
    assert!((10..=30).contains(&flipped) && (10..=30).contains(&jittered), "flips {flipped}, jitters {jittered}");
}

#[test]
fn colour_jitter_parts_behave_as_torchvision() {
    for &(r, g, b) in &[(0.2f32, 0.5f32, 0.9f32), (0.9, 0.1, 0.1), (0.3, 0.3, 0.3), (0.0, 1.0, 0.5)] {
        let (h, s, v) = rgb_to_hsv(r, g, b);
        let (r2, g2, b2) = hsv_to_rgb(h, s, v);
        assert!((r - r2).abs() + (g - g2).abs() + (b - b2).abs() < 1e-5, "hsv round trip of {r},{g},{b}");
    }
    let img = vec![0.2, 0.6, 0.4, 0.8, 0.1, 0.3];
    let id = ColorJitter { order: [0, 1, 2, 3], brightness: 1.0, contrast: 1.0, saturation: 1.0, hue: 0.0 };
    let out = id.apply(&img, 2);
    assert!(out.iter().zip(&img).all(|(a, b)| (a - b).abs() < 1e-6), "identity jitter");
    let bright = ColorJitter { brightness: 1.2, ..id.clone() }.apply(&img, 2);
    assert!((bright[1] - 0.72).abs() < 1e-6 && (bright[3] - 0.96).abs() < 1e-6);
    // Saturation 0 is grey: all channels equal to the luma.
    let grey = ColorJitter { saturation: 0.0, ..id }.apply(&img, 2);
    let luma = 0.299 * 0.2 + 0.587 * 0.4 + 0.114 * 0.1;
    assert!((grey[0] - luma).abs() < 1e-6 && (grey[2] - luma).abs() < 1e-6 && (grey[4] - luma).abs() < 1e-6);
}

#[test]
fn split_validation_names_the_file_and_line() {
    let dir = TempDir::new("split-check");
    tiny_world(&dir.0);
    let opts = |split: &Path| Dataset::open(dataset_options(&dir.0), split).and_then(|d| d.check_files(false));
    let good = std::fs::read_to_string(dir.0.join("splits/train_files.txt")).unwrap();
    let first = good.lines().next().unwrap().to_string();
    let folder = first.split(' ').next().unwrap();
    let cases: [(&str, String, &str); 4] = [
        ("missing.txt", format!("{first}\n{folder} 0000000008 l\n"), "missing image"),
        ("first.txt", format!("{first}\n{first}\n{folder} 0000000000 l\n"), "before the first frame"),
        ("malformed.txt", format!("{first}\n{folder} notanumber l\n"), "malformed"),
        ("nodrive.txt", format!("{first}\n2000_01_01/no_such_drive 0000000003 l\n"), "missing image"),
    ];
    for (name, text, what) in cases {
        let path = dir.0.join(name);
        std::fs::write(&path, text).unwrap();
        let err = format!("{:#}", opts(&path).expect_err(name));
        let line = if name == "first.txt" { 3 } else { 2 };
        assert!(err.contains(&format!("{name}:{line}")) && err.contains(what), "{name}: {err}");
    }
    // A frame file that is not an image.
    let bad = dir.0.join(swindepth::synth::drive_folder(0)).join("image_02/data/0000000004.png");
    std::fs::write(&bad, b"not a png").unwrap();
    let err = format!("{:#}", opts(&dir.0.join("splits/train_files.txt")).unwrap_err());
    assert!(err.contains("cannot decode") && err.contains("0000000004.png"), "{err}");
}

fn train_losses(run: &Path) -> Vec<(usize, f64)> {
    read_log(&run.join("log.jsonl")).unwrap().0
}

#[test]
fn resume_after_a_stop_equals_the_uninterrupted_run() {
    let dir = TempDir::new("resume");
    tiny_world(&dir.0.join("world"));
    let opts = tiny_options(&dir.0.join("world"));
    // Uninterrupted: 2 epochs x 3 batches.
    let full = dir.0.join("full");
    let s = train(&opts, &full, false).unwrap();
    assert_eq!((s.position.epoch, s.position.step), (2, 6));
    let reference = train_losses(&full);
    assert_eq!(reference.len(), 6);
    // Stopped mid-epoch after 4 steps (a checkpoint is written), then resumed.
    let part = dir.0.join("part");
    let s = train(&TrainOptions { steps: Some(4), ..opts.clone() }, &part, false).unwrap();
    assert!(s.stopped_early);
    assert_eq!(s.position.step, 4);
    assert!(part.join("checkpoints/step_00000004/optim.bin").is_file());
    // A kill after the checkpoint leaves log lines the resumed run replaces.
    let s = train(&opts, &part, true).unwrap();
    assert_eq!(s.position.step, 6);
    let resumed = train_losses(&part);
    assert_eq!(resumed.len(), 6, "{resumed:?}");
    for ((sa, a), (sb, b)) in reference.iter().zip(&resumed) {
        assert_eq!(sa, sb);
        assert!((a - b).abs() <= 1e-5 * a.abs(), "step {sa}: {a} vs {b}");
    }
    // The loss moves (training happens) and the run folder has its files.
    assert!(reference.iter().any(|(_, l)| (l - reference[0].1).abs() > 1e-6));
    for f in ["options.json", "weights.safetensors", "loss.png", "checkpoints/step_00000006/model.bpk"] {
        assert!(part.join(f).is_file(), "{f}");
    }
    let (config, _) = load_weights(&part.join("weights.safetensors"));
    assert_eq!(config, opts.net);
}

#[test]
fn a_runs_stored_options_read_back_bit_for_bit() {
    // A resumed run trains with the options read back from options.json. serde_json's default
    // parser lands one ULP off for some values (this learning rate among them); they must
    // come back as written, or a resumed run is not the run that was started.
    let dir = TempDir::new("options");
    tiny_world(&dir.0.join("world"));
    let mut opts = TrainOptions { steps: Some(1), ..tiny_options(&dir.0.join("world")) };
    opts.learning_rate = "0.12109387665987015".parse().unwrap();
    let run = dir.0.join("run");
    train(&opts, &run, false).unwrap();
    let back = RunDir(run).read_options().unwrap();
    assert_eq!(back.learning_rate.to_bits(), opts.learning_rate.to_bits());
    assert_eq!(serde_json::to_string(&back).unwrap(), serde_json::to_string(&opts).unwrap());
}

#[test]
fn validation_reports_loss_and_depth_metrics() {
    let dir = TempDir::new("val");
    tiny_world(&dir.0.join("world"));
    let mut opts = tiny_options(&dir.0.join("world"));
    opts.epochs = 1;
    opts.val_split_file = Some(dir.0.join("world/splits/val_files.txt"));
    let s = train(&opts, &dir.0.join("run"), false).unwrap();
    let v = s.last_val.expect("validation ran");
    assert_eq!(v.samples, 7);
    let d = v.depth.expect("the world has depth");
    // Three steps from the demo's start: any depth, but the metrics of a real comparison
    // (0.7 to 1.4 abs_rel over seeds 0 to 3; thresholds nested as they must be).
    assert!(d.abs_rel.is_finite() && d.abs_rel > 0.0 && d.rmse > 0.0, "{d:?}");
    assert!(0.0 < d.a1 && d.a1 <= d.a2 && d.a2 <= d.a3 && d.a3 <= 1.0, "{d:?}");
    let (_, val) = read_log(&dir.0.join("run/log.jsonl")).unwrap();
    assert_eq!(val.len(), 1);
}

#[test]
fn non_finite_loss_stops_naming_the_step() {
    let dir = TempDir::new("nan");
    tiny_world(&dir.0.join("world"));
    let mut opts = tiny_options(&dir.0.join("world"));
    // Adam's first step moves every weight by ~1e30; the normalisations (LayerNorm and
    // BatchNorm, their statistics summed in f64) divide that scale out of the first forward
    // after it, and the loss or its gradients overflow within the next steps.
    opts.learning_rate = 1e30;
    let err = format!("{:#}", train(&opts, &dir.0.join("run"), false).unwrap_err());
    let step: Option<usize> =
        err.split("at step ").nth(1).and_then(|r| r.split(' ').next()).and_then(|n| n.parse().ok());
    assert!(err.contains("non-finite loss") && step.is_some_and(|s| (1..=3).contains(&s)), "{err}");
    assert!(err.contains("(epoch 0)") && err.contains("Last good checkpoint: none"), "{err}");
    assert!(!dir.0.join("run/weights.safetensors").exists(), "no weights from a diverged run");
}

/// A split of kitti_tiny's frames 1..=5 (the frames with both neighbours), written into `dir`.
fn kitti_tiny_split(dir: &Path) -> std::path::PathBuf {
    let split = dir.join("split.txt");
    let lines: String = (1..=5).map(|f| format!("2011_09_26/2011_09_26_drive_0023_sync {f:010} l\n")).collect();
    std::fs::write(&split, lines).unwrap();
    split
}

fn kitti_tiny_options(root: &Path, height: usize, width: usize) -> DatasetOptions {
    DatasetOptions {
        root: root.to_path_buf(),
        height,
        width,
        frame_ids: vec![0, -1, 1],
        ext: "png".into(),
        scales: 4,
        kitti_default_k: false,
        stereo: None,
        scaled_sources: false,
        color_jitter: Default::default(),
        layout: Default::default(),
    }
}

#[test]
fn kitti_tiny_reader_uses_calibration_and_projected_lidar() {
    let Some(root) = common::shared_data("kitti_tiny") else { return };
    let dir = TempDir::new("kitti-reader");
    let split = kitti_tiny_split(&dir.0);
    let opts = kitti_tiny_options(&root, 192, 640);
    let d = Dataset::open(opts.clone(), &split).unwrap();
    d.check_files(true).unwrap();
    let s = d.load(2, None, true).unwrap();
    let calib = swindepth::data::kitti::CameraCalib::read(&root.join("2011_09_26"), 2).unwrap();
    let (fx, _, cx, _) = calib.intrinsics();
    assert!((s.k[0] - fx / calib.size.0 as f64 * 640.0).abs() < 1e-2);
    assert!((s.k[2] - cx / calib.size.0 as f64 * 640.0).abs() < 1e-2);
    // KITTI's normalised fx is about Monodepth2's 0.58.
    assert!((s.k[0] / 640.0 - 0.58).abs() < 0.03);
    let gt = s.depth_gt.unwrap();
    assert_eq!((gt.height, gt.width), (375, 1242));
    assert!(gt.data.iter().filter(|d| **d > 0.0).count() > 10_000);
    // --kitti-default-k
    let d = Dataset::open(DatasetOptions { kitti_default_k: true, ..opts }, &split).unwrap();
    assert!((d.load(0, None, false).unwrap().k[0] - 0.58 * 640.0).abs() < 1e-3);
}

#[test]
fn demo_evaluation_scores_the_constant_baseline_as_the_median_depth() {
    let dir = TempDir::new("demo-eval");
    tiny_world(&dir.0);
    let d = dataset(&dir.0, "test_files.txt");
    let config = tiny_net();
    let _guard = RNG_LOCK.lock().unwrap_or_else(|e| e.into_inner());
    let nets = config.init(&burn::tensor::Device::flex()).unwrap();
    let split = evaluate_split(&nets, &d, &Default::default(), 80.0, &burn::tensor::Device::flex()).unwrap();
    let (model, baseline) = (split.model, split.baseline);
    // The baseline by hand: per image, every valid pixel predicted at the median depth.
    let mut per_image = Vec::new();
    for i in 0..d.len() {
        let gt = d.load(i, None, true).unwrap().depth_gt.unwrap();
        let g: Vec<f32> = gt.data.into_iter().filter(|g| *g > 1e-3 && *g < 80.0).collect();
        let m = swindepth::eval::metrics::median(&g);
        per_image.push(swindepth::eval::metrics::DepthMetrics::compute(&g, &vec![m; g.len()]));
    }
    let want = swindepth::eval::metrics::DepthMetrics::mean(&per_image);
    for (a, b) in baseline.values().iter().zip(want.values()) {
        assert!((a - b).abs() < 1e-6, "{baseline:?} vs {want:?}");
    }
    assert!(model.values().iter().all(|v| v.is_finite()) && model.a1 > 0.0);
}

#[test]
fn short_fit_on_real_kitti_frames_beats_a_constant_depth() {
    let Some(root) = common::shared_data("kitti_tiny") else { return };
    let dir = TempDir::new("kitti-fit");
    let split = kitti_tiny_split(&dir.0);
    // The demo preset at 96x320 on the five frames (one batch), 30 steps.
    let mut opts = Preset::Demo.options(root.clone(), split.clone());
    opts.png = true;
    opts.net.height = 96;
    opts.net.width = 320;
    opts.batch_size = 5;
    opts.epochs = 30;
    let run = dir.0.join("run");
    train(&opts, &run, false).unwrap();
    let (_, nets) = load_weights(&RunDir(run.clone()).weights());
    let data = Dataset::open(kitti_tiny_options(&root, 96, 320), &split).unwrap();
    let valid = burn::module::Module::valid(&nets);
    let split = evaluate_split(&valid, &data, &opts.objective, 80.0, &burn::tensor::Device::flex()).unwrap();
    let (model, constant) = (split.model, split.baseline);
    println!("kitti_tiny fit: abs_rel {:.3} vs constant {:.3}", model.abs_rel, constant.abs_rel);
    // 0.266 vs 0.454 with the demo's start priors (0.367 from the official start).
    assert!(model.abs_rel < 0.75 * constant.abs_rel, "abs_rel {} vs constant {}", model.abs_rel, constant.abs_rel);
}

#[test]
fn relative_motion_of_the_synthetic_world_is_its_forward_drive() {
    let dir = TempDir::new("motion");
    tiny_world(&dir.0);
    let d = dataset(&dir.0, "val_files.txt");
    for i in 0..d.len() {
        for (id, sign) in [(-1, 1.0), (1, -1.0)] {
            let t = d.relative_motion(i, id).unwrap().expect("the world has poses");
            let (x, y, z) = (t[0][3], t[1][3], t[2][3]);
            let norm = (x * x + y * y + z * z).sqrt();
            // 0.5-1.5 m a frame, forward: target points lie farther from the previous camera.
            assert!((0.4..1.6).contains(&norm) && z * sign > 0.9 * norm, "line {i} id {id}: {t:?}");
        }
    }
}

#[test]
fn relative_motion_of_kitti_comes_from_oxts() {
    let Some(root) = common::shared_data("kitti_tiny") else { return };
    let dir = TempDir::new("kitti-motion");
    let split = kitti_tiny_split(&dir.0);
    let d = Dataset::open(kitti_tiny_options(&root, 192, 640), &split).unwrap();
    for i in 0..d.len() {
        let t = d.relative_motion(i, -1).unwrap().expect("kitti_tiny has OXTS records");
        let (x, y, z) = (t[0][3], t[1][3], t[2][3]);
        let norm = (x * x + y * y + z * z).sqrt();
        assert!((0.2..3.0).contains(&norm) && z.abs() > 0.9 * norm, "line {i}: {t:?}");
    }
}

#[test]
fn validation_logs_diagnostics_of_disparity_scale_and_motion() {
    let dir = TempDir::new("diagnostics");
    tiny_world(&dir.0.join("world"));
    let mut opts = tiny_options(&dir.0.join("world"));
    opts.epochs = 1;
    opts.val_split_file = Some(dir.0.join("world/splits/val_files.txt"));
    let s = train(&opts, &dir.0.join("run"), false).unwrap();
    let d = s.last_val.expect("validation ran").diagnostics;
    assert!(d.disp_floor >= 0.0 && d.disp_ceiling >= 0.0 && d.disp_floor + d.disp_ceiling <= 1.0, "{d:?}");
    assert!(d.gt_over_pred.is_some_and(|r| r > 0.0 && r.is_finite()), "{d:?}");
    assert!(d.translation_cos.is_some_and(|c| (-1.0..=1.0).contains(&c)), "{d:?}");
    assert!(d.translation_ratio.is_some_and(|r| r > 0.0), "{d:?}");
    let log = std::fs::read_to_string(dir.0.join("run/log.jsonl")).unwrap();
    let val: serde_json::Value = serde_json::from_str(log.lines().find(|l| l.contains("\"val\"")).unwrap()).unwrap();
    for key in ["disp_floor", "disp_ceiling", "gt_over_pred", "translation_cos", "translation_ratio"] {
        assert!(val["diagnostics"][key].is_number(), "{key}: {val}");
    }
}

#[test]
fn known_motion_trains_with_the_velocity_loss_or_the_poses_and_needs_poses() {
    use swindepth::loss::velocity::Motion;
    let dir = TempDir::new("known-motion");
    let world = dir.0.join("world");
    tiny_world(&world);
    for motion in [Motion::Velocity, Motion::Poses] {
        let mut opts = tiny_options(&world);
        opts.epochs = 1;
        opts.objective.motion = motion;
        opts.val_split_file = Some(world.join("splits/val_files.txt"));
        let run = dir.0.join(format!("{motion:?}"));
        let s = train(&opts, &run, false).unwrap();
        let v = s.last_val.expect("validation ran");
        assert!(s.last_loss.is_some_and(f64::is_finite) && v.depth.is_some(), "{motion:?}");
        let stored = RunDir(run).read_options().unwrap();
        assert_eq!(stored.objective.motion, motion);
    }
    // Without poses known motion is refused before training, naming the line.
    std::fs::remove_file(world.join(swindepth::synth::drive_folder(0)).join("poses.txt")).unwrap();
    let mut opts = tiny_options(&world);
    opts.objective.motion = Motion::Velocity;
    let err = format!("{:#}", train(&opts, &dir.0.join("none"), false).unwrap_err());
    assert!(err.contains("train_files.txt:1") && err.contains("no poses"), "{err}");
}

#[test]
fn with_known_motion_depth_is_scored_without_median_scaling() {
    use swindepth::loss::objective::ObjectiveOptions;
    use swindepth::loss::velocity::Motion;
    use swindepth::train::validation::depth_metrics_for;
    let dev = burn::tensor::Device::flex();
    // A constant disparity of 0.5: depth 1 / (0.01 + 9.99 * 0.5) = 0.1998 m; ground truth twice that.
    let disp = burn::tensor::Tensor::<4>::full([1, 1, 4, 6], 0.5, &dev);
    let depth = 1.0 / (0.01 + (10.0 - 0.01) * 0.5);
    let gt = swindepth::map::Map::new(4, 6, vec![2.0 * depth as f32; 24]);
    let (scaled, ratio) = depth_metrics_for(disp.clone(), &gt, &ObjectiveOptions::default(), 80.0).unwrap();
    assert!(scaled.abs_rel < 1e-6 && (ratio - 2.0).abs() < 1e-5, "{scaled:?} {ratio}");
    let metric = ObjectiveOptions { motion: Motion::Velocity, ..Default::default() };
    let (unscaled, ratio) = depth_metrics_for(disp, &gt, &metric, 80.0).unwrap();
    assert!((unscaled.abs_rel - 0.5).abs() < 1e-5 && (ratio - 2.0).abs() < 1e-5, "{unscaled:?} {ratio}");
}

/// The paper's preset (no start priors: `initial_motion` and `initial_depth` unset) trains
/// with its pose network (a regression: the pose network was dropped when no initial motion
/// was given, and the first step panicked).
#[test]
fn the_paper_preset_trains_with_its_pose_network() {
    let dir = TempDir::new("paper-preset");
    let world = dir.0.join("world");
    tiny_world(&world);
    let mut opts = Preset::Paper.options(world.clone(), world.join("splits/train_files.txt"));
    assert!(opts.initial_motion.is_none() && opts.initial_depth.is_none());
    (opts.net.height, opts.net.width, opts.png, opts.batch_size, opts.steps) = (H, W, true, 2, Some(1));
    opts.num_workers = 1;
    let run = dir.0.join("run");
    let summary = train(&opts, &run, false).expect("the paper preset trains");
    assert_eq!(summary.position.step, 1);
    let (_, nets) = load_weights(&run.join("weights.safetensors"));
    assert!(nets.pose.is_some(), "the pose network was saved");
}
