//! The rows of Monodepth2's tables that swindepth had not (issue 36): post-processing,
//! per-epoch weights scored by `eval`, the loss ablations and stereo training.

mod common;

use std::path::Path;
use std::process::Output;

use burn::tensor::Device;
use common::training::*;
use common::{TempDir, tensor, values};
use swindepth::predict::{Predictor, post_process};

fn run(args: &[&str]) -> Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_swindepth")).args(args).output().expect("run swindepth")
}

fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).to_string()
}

fn p(path: &Path) -> String {
    path.to_str().unwrap().to_string()
}

/// `swindepth train` on the tiny world `w`: the demo preset at its size, 2 samples a step,
/// 2 steps, 2 validation samples, then `extra`.
fn tiny_train(w: &Path, out: &Path, extra: &[&str]) -> Output {
    let split = w.join("splits/train_files.txt");
    let base = ["train", "--preset", "demo", "--height", "64", "--width", "96", "--batch-size", "2", "--steps", "2"];
    let data = ["--data-path", &p(w), "--split-file", &p(&split), "--out", &p(out), "--val-samples", "2"];
    run(&[&base[..], &data, extra].concat())
}

/// A freshly initialised tiny network saved at `path` (untrained: its outputs are arbitrary
/// but not mirror-symmetric), returned.
fn tiny_weights(path: &Path) -> std::path::PathBuf {
    let _guard = RNG_LOCK.lock().unwrap_or_else(|e| e.into_inner());
    let config = tiny_net();
    swindepth::weights::save(path, &config.init(&Device::flex()).unwrap(), &config).unwrap();
    path.to_path_buf()
}

/// Monodepth2's `batch_post_process_disparity` in float64, as NumPy computes it: `l` and `r`
/// are `[h, w]` row-major, `r` already flipped back (`pred_disp[N:, :, ::-1]`).
fn monodepth2_post_process(l: &[f32], r: &[f32], h: usize, w: usize) -> Vec<f64> {
    let lin = |x: usize| if w == 1 { 0.0 } else { x as f64 / (w - 1) as f64 };
    let l_mask = |x: usize| 1.0 - (20.0 * (lin(x) - 0.05)).clamp(0.0, 1.0);
    let r_mask = |x: usize| l_mask(w - 1 - x);
    let mut out = Vec::with_capacity(h * w);
    for y in 0..h {
        for x in 0..w {
            let (a, b) = (l[y * w + x] as f64, r[y * w + x] as f64);
            let m = 0.5 * (a + b);
            out.push(r_mask(x) * a + l_mask(x) * b + (1.0 - l_mask(x) - r_mask(x)) * m);
        }
    }
    out
}

fn flip_rows(v: &[f32], h: usize, w: usize) -> Vec<f32> {
    (0..h).flat_map(|y| (0..w).rev().map(move |x| v[y * w + x])).collect()
}

fn assert_close64(got: &[f32], want: &[f64], tol: f64, what: &str) {
    assert_eq!(got.len(), want.len(), "{what}: length");
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        assert!((*g as f64 - w).abs() <= tol * w.abs().max(1e-3), "{what}[{i}]: {g} vs {w}");
    }
}

#[test]
fn post_processing_is_monodepth2s_blend() {
    let device = Device::flex();
    // A hand-made pair: the plain prediction a ramp in x, the mirrored one constant, so that
    // every region of the blend shows (width 41: the ramps cover columns 0..4 and 37..41).
    let (h, w) = (2, 41);
    let plain: Vec<f32> = (0..h * w).map(|i| 0.1 + (i % w) as f32 * 0.01).collect();
    let mirrored: Vec<f32> = (0..h * w).map(|i| 0.9 - (i / w) as f32 * 0.1).collect();
    let got = values(post_process(
        tensor(plain.clone(), [1, 1, h, w], &device),
        tensor(mirrored.clone(), [1, 1, h, w], &device),
    ));
    let want = monodepth2_post_process(&plain, &flip_rows(&mirrored, h, w), h, w);
    assert_close64(&got, &want, 1e-6, "blend");
    // The left border is the mirrored prediction's, the right the plain one's, the middle
    // their mean.
    assert!((got[0] - mirrored[w - 1]).abs() < 1e-6 && (got[w - 1] - plain[w - 1]).abs() < 1e-6);
    assert!((got[20] - 0.5 * (plain[20] + mirrored[20])).abs() < 1e-6);

    // A real image through a network at its own size: the predictor's post-processed
    // scaled disparity is the formula applied to its two passes.
    let Some(images) = common::shared_data("test_images") else { return };
    let img = image::open(images.join("kitti_eigen_028.jpg")).unwrap().to_rgb8();
    let dir = TempDir::new("post-process");
    let weights = tiny_weights(&dir.0.join("w.safetensors"));
    let mut predictor = Predictor::load(&weights, &device).unwrap();
    let (nh, nw) = (predictor.config.height, predictor.config.width);
    let x = swindepth::io::rgb_planar(&swindepth::io::resize_lanczos(img.clone(), nw, nh)).tensor(&device);
    let (lo, hi) = predictor.depth_range;
    let scaled = |d| values(swindepth::geometry::disp_to_depth(d, lo, hi).0);
    let a = scaled(predictor.nets.depth.disparity(x.clone()));
    let b = scaled(predictor.nets.depth.disparity(x.flip([3])));
    let want = monodepth2_post_process(&a, &flip_rows(&b, nh, nw), nh, nw);
    predictor.post_process = true;
    let got = predictor.scaled_disparity(img.clone()).data;
    assert_close64(&got, &want, 1e-5, "post-processed scaled disparity");
    assert!(got.iter().zip(&a).any(|(g, a)| (g - a).abs() > 1e-4), "post-processing changed nothing");
    // At the image's size, through the batched path, the post-processed map resized.
    let full = predictor.disparities(vec![img.clone(), img]);
    assert_eq!(full[0].data, full[1].data);
}

#[test]
fn every_epoch_writes_weights_that_eval_scores() {
    let dir = TempDir::new("epoch-weights");
    let w = dir.0.join("W");
    tiny_world(&w);
    let runs = dir.0.join("run");
    let train = ["train", "--preset", "demo", "--height", "64", "--width", "96", "--batch-size", "2", "--epochs", "3"];
    let split = w.join("splits/train_files.txt");
    let data = ["--data-path", &p(&w), "--split-file", &p(&split), "--out", &p(&runs), "--feature-metric", "0"];
    let o = run(&[&train[..], &data, &["--val-samples", "2", "--keep-epoch-weights", "2"]].concat());
    assert!(o.status.success(), "{}", stderr(&o));
    // Three epochs, the newest two kept; the last one is the run's weights.
    assert!(!runs.join("weights_0.safetensors").exists());
    let tensors = |name: &str| common::safetensors_bytes(&runs.join(name));
    let last = tensors("weights_2.safetensors");
    assert!(last == tensors("weights.safetensors"), "the last epoch's weights are not the run's");
    assert!(last != tensors("weights_1.safetensors"), "epochs 1 and 2 wrote the same weights");

    let test = w.join("splits/test_files.txt");
    let json = dir.0.join("epochs.json");
    let eval = ["eval", "--split", "eigen-benchmark", "--weights", &p(&runs), "--data-path", &p(&w)];
    let o = run(&[&eval[..], &["--split-file", &p(&test), "--png", "--json", &p(&json)]].concat());
    assert!(o.status.success(), "{}", stderr(&o));
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(out.contains("epoch 1") && out.contains("epoch 2"), "{out}");
    let scores: serde_json::Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    let scores = scores.as_array().unwrap();
    assert_eq!(scores.iter().map(|s| s["epoch"].as_u64().unwrap()).collect::<Vec<_>>(), [1, 2]);
    // Each row is what eval gives that file alone; post-processing changes the score.
    let single = |weights: &Path, extra: &[&str]| {
        let j = dir.0.join("one.json");
        let _ = std::fs::remove_file(&j);
        let eval = ["eval", "--split", "eigen-benchmark", "--weights", &p(weights), "--data-path", &p(&w)];
        let o = run(&[&eval[..], &["--split-file", &p(&test), "--png", "--json", &p(&j)], extra].concat());
        assert!(o.status.success(), "{}", stderr(&o));
        let m: serde_json::Value = serde_json::from_slice(&std::fs::read(&j).unwrap()).unwrap();
        m["abs_rel"].as_f64().unwrap()
    };
    let epoch1 = single(&runs.join("weights_1.safetensors"), &[]);
    assert_eq!(epoch1, scores[0]["metrics"]["abs_rel"].as_f64().unwrap());
    let pp = single(&runs.join("weights_1.safetensors"), &["--post-process"]);
    assert!(pp != epoch1 && (pp - epoch1).abs() < 0.2 * epoch1, "post-processed {pp} vs {epoch1}");
    // A folder that is not a run of finished epochs is a clear error.
    let empty = dir.0.join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let eval = ["eval", "--split", "eigen-benchmark", "--weights", &p(&empty), "--data-path", &p(&w)];
    let o = run(&[&eval[..], &["--split-file", &p(&test), "--png"]].concat());
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("no weights_<epoch>.safetensors"), "{}", stderr(&o));
}

fn stereo_dataset(world: &Path, split: &str, frame_ids: Vec<i32>) -> anyhow::Result<swindepth::data::dataset::Dataset> {
    stereo_dataset_with(world, split, frame_ids, swindepth::data::dataset::Stereo::Calibrated)
}

fn stereo_dataset_with(
    world: &Path,
    split: &str,
    frame_ids: Vec<i32>,
    stereo: swindepth::data::dataset::Stereo,
) -> anyhow::Result<swindepth::data::dataset::Dataset> {
    use swindepth::data::dataset::Dataset;
    let opts = swindepth::data::dataset::DatasetOptions { frame_ids, stereo: Some(stereo), ..dataset_options(world) };
    Dataset::open(opts, &world.join("splits").join(split))
}

#[test]
fn the_stereo_warp_shifts_each_pixel_by_fx_b_over_z() {
    let dir = TempDir::new("stereo-warp");
    let w = dir.0.join("W");
    tiny_world(&w);
    let d = stereo_dataset(&w, "train_files.txt", vec![0]).unwrap();
    d.check_files(true).unwrap();
    let device = Device::flex();
    let s = d.load(3, None, true).unwrap();
    // The pair's transform from the calibration: the right camera 0.54 m to the right.
    let t = s.stereo.expect("stereo transform");
    assert!((t[0][3] + 0.54).abs() < 1e-6 && t[1][3].abs() < 1e-9 && t[2][3].abs() < 1e-9, "{t:?}");
    assert_eq!(s.color.len(), 2, "the target and the other camera");
    let gt = s.depth_gt.clone().expect("exact depth");
    let batch = swindepth::train::batch::collate(std::slice::from_ref(&s), H, W, &device);
    let depth = tensor(gt.data.clone(), [1, 1, H, W], &device);
    let stereo = batch.stereo.clone().expect("stereo in the batch");
    let grid = values(swindepth::loss::objective::warp_grid(&depth, &stereo, &batch.frames));
    let fx = s.k[0];
    let (mut checked, mut worst) = (0, 0.0f64);
    for v in 0..H {
        for u in 0..W {
            let z = gt.data[v * W + u] as f64;
            if z <= 0.0 {
                continue;
            }
            // The projected pixel, normalised as Monodepth2's Project3D does (by W - 1 and H - 1;
            // its grid_sample then reads it with align_corners false, a quirk kept for parity).
            let (gx, gy) = (grid[(v * W + u) * 2] as f64, grid[(v * W + u) * 2 + 1] as f64);
            let (x, y) = ((gx + 1.0) * (W - 1) as f64 / 2.0, (gy + 1.0) * (H - 1) as f64 / 2.0);
            let want = u as f64 - fx * 0.54 / z;
            worst = worst.max((x - want).abs()).max((y - v as f64).abs());
            checked += 1;
        }
    }
    assert!(checked > H * W / 2 && worst < 2e-3, "{checked} pixels, worst {worst} px from u - fx B / z");
    // The right image warped by the exact depth is the left image, where it lands inside.
    let frames = &batch.frames;
    let warped = swindepth::loss::objective::warp_error(&depth, &frames.sources[0], &stereo, frames);
    let plain = swindepth::loss::photometric_error(frames.sources[0].clone(), frames.target.clone());
    let inside = |e: Vec<f32>| {
        let keep: Vec<f32> = (0..H * W)
            .filter(|&i| gt.data[i] > 0.0 && (i % W) as f64 - fx * 0.54 / gt.data[i] as f64 > 2.0)
            .map(|i| e[i])
            .collect();
        keep.iter().sum::<f32>() / keep.len() as f32
    };
    let (warped, plain) = (inside(values(warped)), inside(values(plain)));
    assert!(warped < 0.5 * plain, "warped right image error {warped} vs unwarped {plain}");
    // A mirrored sample: the mirrored left image is a right camera's view.
    let flipped = (0..64u64).map(|seed| d.load(3, Some(seed), false).unwrap()).find(|s| s.flipped).unwrap();
    assert!((flipped.stereo.unwrap()[0][3] - 0.54).abs() < 1e-6);
    // KITTI's real calibration: 0.54 m from P_rect_02 and P_rect_03.
    if let Some(root) = common::shared_data("kitti_tiny") {
        use swindepth::data::kitti::{Side, stereo_transform};
        let left = stereo_transform(&root.join("2011_09_26"), Side::Left).unwrap();
        let right = stereo_transform(&root.join("2011_09_26"), Side::Right).unwrap();
        assert!((-0.545..-0.525).contains(&left[0][3]) && (right[0][3] + left[0][3]).abs() < 1e-9, "{left:?}");
    }
    // A world without the right camera: its calibration has no baseline, and with a given
    // baseline the missing image is named, before any training.
    let mono = dir.0.join("mono");
    let o = swindepth::synth::SynthOptions { right_camera: None, ..tiny_world_options() };
    swindepth::synth::generate(&mono, &o, &|| {}).unwrap();
    let err = format!("{:#}", stereo_dataset(&mono, "train_files.txt", vec![0]).err().unwrap());
    assert!(err.contains("calib_cam_to_cam.txt") && err.contains("0 m apart"), "{err}");
    let given = swindepth::data::dataset::Stereo::Baseline(0.1);
    let err = stereo_dataset_with(&mono, "train_files.txt", vec![0], given).unwrap().check_files(false).unwrap_err();
    let err = format!("{err:#}");
    assert!(err.contains("image_03") && err.contains("stereo") && err.contains("train_files.txt:1"), "{err}");
}

#[test]
fn stereo_and_mono_plus_stereo_train_end_to_end() {
    let dir = TempDir::new("stereo-train");
    let w = dir.0.join("W");
    tiny_world(&w);
    let train = |out: &Path, extra: &[&str]| tiny_train(&w, out, &[&["--feature-metric", "0"], extra].concat());
    // S: the target and the other camera, no pose network; the depth is metric.
    let s = dir.0.join("S");
    let o = train(&s, &["--frame-ids", "0", "--stereo"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let (config, nets) = load_weights(&s.join("weights.safetensors"));
    assert!(!config.pose && nets.pose.is_none());
    let options: serde_json::Value = serde_json::from_slice(&std::fs::read(s.join("options.json")).unwrap()).unwrap();
    assert_eq!(options["stereo"], "calibrated");
    assert_eq!(options["objective"]["known_baseline"], true);
    // MS: the temporal sources and the pair, with the pose network.
    let ms = dir.0.join("MS");
    let o = train(&ms, &["--stereo", "--stereo-baseline", "0.1"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(load_weights(&ms.join("weights.safetensors")).0.pose);
    let options: serde_json::Value = serde_json::from_slice(&std::fs::read(ms.join("options.json")).unwrap()).unwrap();
    assert_eq!(options["stereo"]["baseline"], 0.1);
    assert_eq!(options["objective"]["known_baseline"], false);
    // Refused before anything is written: no source at all, a baseline that is no length.
    for (extra, what) in
        [(&["--frame-ids", "0"][..], "--stereo"), (&["--stereo", "--stereo-baseline", "-1"][..], "--stereo-baseline")]
    {
        let out = dir.0.join("refused");
        let o = train(&out, extra);
        assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
        assert!(stderr(&o).contains(what) && !stderr(&o).contains("panicked"), "{}", stderr(&o));
        assert!(!out.exists(), "a refused run wrote {}", out.display());
    }
    // The real stereo pairs of kitti_tiny (image_02 and image_03 with KITTI's calibration).
    let Some(root) = common::shared_data("kitti_tiny") else { return };
    let list = dir.0.join("kitti.txt");
    let lines: String = (1..=5).map(|f| format!("2011_09_26/2011_09_26_drive_0023_sync {f:010} l\n")).collect();
    std::fs::write(&list, lines).unwrap();
    let out = dir.0.join("kitti-S");
    let args = ["train", "--preset", "demo", "--height", "96", "--width", "320", "--batch-size", "2", "--steps", "2"];
    let data = ["--data-path", &p(&root), "--split-file", &p(&list), "--out", &p(&out), "--feature-metric", "0"];
    let o = run(&[&args[..], &data, &["--frame-ids", "0", "--stereo"]].concat());
    assert!(o.status.success(), "{}", stderr(&o));
    let log = std::fs::read_to_string(out.join("log.jsonl")).unwrap();
    assert!(log.lines().filter(|l| l.contains("\"kind\":\"train\"")).count() >= 2, "{log}");
}

/// A batch of the tiny world (every source at every scale too) with its true motions, and a
/// disparity pyramid that is not the truth (so that every term is non-zero).
fn ablation_batch(
    world: &Path,
) -> (swindepth::train::BatchTensors, Vec<burn::tensor::Tensor<4>>, Vec<burn::tensor::Tensor<3>>) {
    let opts = swindepth::data::dataset::DatasetOptions { scaled_sources: true, ..dataset_options(world) };
    let d = swindepth::data::dataset::Dataset::open(opts, &world.join("splits/train_files.txt")).unwrap();
    let samples: Vec<_> = (0..2).map(|i| d.load(i, None, false).unwrap()).collect();
    let device = Device::flex();
    let batch = swindepth::train::batch::collate(&samples, H, W, &device);
    let disps = (0..4)
        .map(|s| {
            let (h, w) = (H >> s, W >> s);
            let v: Vec<f32> = (0..2 * h * w).map(|i| 0.02 + 0.01 * ((i * 7919) % 13) as f32 / 13.0).collect();
            tensor(v, [2, 1, h, w], &device)
        })
        .collect();
    let poses = batch.motions.clone().expect("the world's poses");
    (batch, disps, poses)
}

#[test]
fn the_loss_ablations_follow_their_formulas() {
    use swindepth::loss::objective::{ObjectiveOptions, ScaleWeighting, Scales, objective, warp_grid};
    use swindepth::loss::{l1_error, min_reprojection, photometric_error};
    use swindepth::ops::grid_sample::grid_sample_border;
    let dir = TempDir::new("ablations");
    let w = dir.0.join("W");
    tiny_world(&w);
    let (batch, disps, poses) = ablation_batch(&w);
    let frames = &batch.frames;
    let mut rng = common::rng(0);
    // Automasking's noise off: every term is deterministic.
    let mut base = ObjectiveOptions { smoothness: 0.0, ..Default::default() };
    base.reprojection.disable_automasking = true;
    let total = |o: &ObjectiveOptions, rng: &mut _| values(objective(&disps, &poses, frames, o, rng).total)[0] as f64;
    let all = objective(&disps, &poses, frames, &base, &mut rng);
    let terms: Vec<f64> = all.per_scale.iter().map(|t| values(t.clone())[0] as f64).collect();
    let close = |a: f64, b: f64, what: &str| assert!((a - b).abs() <= 1e-5 * b.abs(), "{what}: {a} vs {b}");

    // --scales 0,2: the chosen scales' terms, each weighted as at its own index.
    let some = Scales::try_from(vec![0, 2]).unwrap();
    close(
        total(&ObjectiveOptions { scales: some, ..base }, &mut rng),
        (terms[0] + 0.01 * terms[2]) / 1.111,
        "official",
    );
    let md2 = ObjectiveOptions { scales: some, scale_weighting: ScaleWeighting::Monodepth2, ..base };
    close(total(&md2, &mut rng), (terms[0] + terms[2]) / 2.0, "monodepth2 mean");
    assert!(Scales::try_from(vec![0, 4]).is_err() && Scales::try_from(vec![]).is_err());

    // --no-ssim: the per-pixel minimum over sources of the L1 error of each warped source.
    let full = |d: &burn::tensor::Tensor<4>| {
        let up = swindepth::ops::resize::resize(d.clone(), H, W);
        swindepth::geometry::disp_to_depth(up, base.min_depth, base.max_depth).1
    };
    let depth = full(&disps[0]);
    let by_hand = |error: &dyn Fn(burn::tensor::Tensor<4>, burn::tensor::Tensor<4>) -> burn::tensor::Tensor<4>| {
        let errs: Vec<_> = (0..2)
            .map(|i| {
                let warped = grid_sample_border(frames.sources[i].clone(), warp_grid(&depth, &poses[i], frames));
                error(warped, frames.target.clone())
            })
            .collect();
        values(min_reprojection(errs, None, base.reprojection, &mut common::rng(1)).0)[0] as f64
    };
    let scale0 = ObjectiveOptions { scales: Scales::try_from(vec![0]).unwrap(), ..base };
    close(total(&scale0, &mut rng) * 1.111, by_hand(&|a, b| photometric_error(a, b)), "SSIM + L1");
    let no_ssim = ObjectiveOptions { no_ssim: true, ..scale0 };
    close(total(&no_ssim, &mut rng) * 1.111, by_hand(&|a, b| l1_error(a, b)), "--no-ssim");
    let l1 = by_hand(&|a, b| (b - a).abs().mean_dim(1));
    close(total(&no_ssim, &mut rng) * 1.111, l1, "--no-ssim is the mean absolute difference");

    // --v1-multiscale: scale 1 at its own resolution: the half-size disparity, K's first two
    // rows halved, the half-size frames (a ray through pixel (u, v) at 1/2 lands at half the
    // full-resolution pixel of the same ray).
    let half = frames.at_scale(1, true);
    let (k, k1) = (values(frames.k.clone()), values(half.k.clone()));
    for r in 0..4 {
        for c in 0..4 {
            let f = if r < 2 { 0.5 } else { 1.0 };
            close(k1[r * 4 + c] as f64 + 1.0, (k[r * 4 + c] * f) as f64 + 1.0, "K at scale 1");
        }
    }
    assert_eq!(half.target.dims(), [2, 3, H / 2, W / 2]);
    let depth1 = swindepth::geometry::disp_to_depth(disps[1].clone(), base.min_depth, base.max_depth).1;
    let errs: Vec<_> = (0..2)
        .map(|i| {
            let warped = grid_sample_border(half.sources[i].clone(), warp_grid(&depth1, &poses[i], &half));
            photometric_error(warped, half.target.clone())
        })
        .collect();
    let want = values(min_reprojection(errs, None, base.reprojection, &mut common::rng(1)).0)[0] as f64;
    let v1 = ObjectiveOptions { v1_multiscale: true, scales: Scales::try_from(vec![0, 1]).unwrap(), ..base };
    let got = objective(&disps, &poses, frames, &v1, &mut rng);
    close(values(got.per_scale[1].clone())[0] as f64, want, "--v1-multiscale scale 1");
    close(values(got.per_scale[0].clone())[0] as f64, terms[0], "--v1-multiscale scale 0 is the full-size term");
    // The same ray at both resolutions: a constant depth's projection at 1/2 is half the
    // full one's (in pixels, Monodepth2's normalisation by size - 1).
    let flat = |h: usize, w: usize| tensor(vec![7.0; 2 * h * w], [2, 1, h, w], &Device::flex());
    let g0 = values(warp_grid(&flat(H, W), &poses[0], frames));
    let g1 = values(warp_grid(&flat(H / 2, W / 2), &poses[0], &half));
    let px = |g: f32, n: usize| (g as f64 + 1.0) * (n - 1) as f64 / 2.0;
    for (v, u) in [(3usize, 5usize), (10, 20), (20, 40)] {
        let (i0, i1) = ((2 * v) * W + 2 * u, v * (W / 2) + u);
        close(px(g1[i1 * 2], W / 2) * 2.0 + 1.0, px(g0[i0 * 2], W) + 1.0, "x at 1/2");
        close(px(g1[i1 * 2 + 1], H / 2) * 2.0 + 1.0, px(g0[i0 * 2 + 1], H) + 1.0, "y at 1/2");
    }
}

#[test]
fn the_predictive_mask_follows_monodepth2s_formula() {
    use swindepth::loss::objective::{Extras, ObjectiveOptions, Scales, objective, objective_with, warp_grid};
    use swindepth::loss::{min_reprojection, photometric_error};
    use swindepth::ops::grid_sample::grid_sample_border;
    let dir = TempDir::new("predictive-mask");
    let w = dir.0.join("W");
    tiny_world(&w);
    let (batch, disps, poses) = ablation_batch(&w);
    let frames = &batch.frames;
    let device = Device::flex();
    let mut base = ObjectiveOptions { smoothness: 0.0, predictive_mask: true, ..Default::default() };
    base.reprojection.disable_automasking = true;
    let close = |a: f64, b: f64, what: &str| assert!((a - b).abs() <= 2e-5 * b.abs(), "{what}: {a} vs {b}");
    // A mask per source at each scale's size, varying over pixels and between sources.
    let masks: Vec<_> = (0..4)
        .map(|s| {
            let (h, w) = (H >> s, W >> s);
            let v: Vec<f32> = (0..2 * 2 * h * w).map(|i| 0.1 + 0.8 * ((i * 2654435761) % 97) as f32 / 97.0).collect();
            tensor(v, [2, 2, h, w], &device)
        })
        .collect();
    let value = |t: burn::tensor::Tensor<1>| values(t)[0] as f64;
    // Scale 0 and scale 1 (the mask upsampled as the disparity is) by hand: each warped
    // source's error times its mask, the per-pixel minimum's mean, plus 0.2 BCE(mask, 1).
    let got = objective_with(
        &disps,
        &poses,
        frames,
        &base,
        &mut common::rng(0),
        Extras { masks: Some(&masks), ..Default::default() },
    );
    for scale in [0, 1] {
        let up = |t: &burn::tensor::Tensor<4>| swindepth::ops::resize::resize(t.clone(), H, W);
        let depth = swindepth::geometry::disp_to_depth(up(&disps[scale]), base.min_depth, base.max_depth).1;
        let mask = up(&masks[scale]);
        let errs: Vec<_> = (0..2)
            .map(|i| {
                let warped = grid_sample_border(frames.sources[i].clone(), warp_grid(&depth, &poses[i], frames));
                photometric_error(warped, frames.target.clone()) * mask.clone().slice([0..2, i..i + 1, 0..H, 0..W])
            })
            .collect();
        let reprojection = value(min_reprojection(errs, None, base.reprojection, &mut common::rng(1)).0);
        let m = values(mask);
        let bce = m.iter().map(|&x| -(x as f64).ln()).sum::<f64>() / m.len() as f64;
        close(value(got.per_scale[scale].clone()), reprojection + 0.2 * bce, &format!("scale {scale}"));
    }
    // Masks of one: no weighting and no penalty, the plain objective's terms.
    let ones: Vec<_> = masks.iter().map(|m| m.ones_like()).collect();
    let plain =
        objective(&disps, &poses, frames, &ObjectiveOptions { predictive_mask: false, ..base }, &mut common::rng(0));
    let masked = objective_with(
        &disps,
        &poses,
        frames,
        &base,
        &mut common::rng(0),
        Extras { masks: Some(&ones), ..Default::default() },
    );
    close(value(masked.total), value(plain.total), "masks of one");
    // A mask of exactly 0 costs BCE's clamp (100), not infinity.
    let zeros: Vec<_> = masks.iter().map(|m| m.zeros_like()).collect();
    let scale0 = ObjectiveOptions { scales: Scales::try_from(vec![0]).unwrap(), ..base };
    let extras = Extras { masks: Some(&zeros), ..Default::default() };
    let z = value(objective_with(&disps, &poses, frames, &scale0, &mut common::rng(0), extras).total);
    close(z * 1.111, 0.2 * 100.0, "a mask of 0");
}

#[test]
fn the_loss_ablations_train_from_the_command_line() {
    let dir = TempDir::new("ablation-cli");
    let w = dir.0.join("W");
    tiny_world(&w);
    // The demo preset's feature-metric weight (1) unless given.
    let train = |out: &Path, extra: &[&str]| tiny_train(&w, out, extra);
    let out = dir.0.join("run");
    let o = train(&out, &["--no-ssim", "--scales", "0,2", "--v1-multiscale", "--feature-metric", "0"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let options: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("options.json")).unwrap()).unwrap();
    let obj = &options["objective"];
    assert!(obj["no_ssim"] == true && obj["v1_multiscale"] == true && obj["scales"] == serde_json::json!([0, 2]));
    // --predictive-mask: the mask decoder trains and resumes with the run, and stays out of
    // the weights a model predicts with.
    let masked = dir.0.join("masked");
    let o = train(&masked, &["--predictive-mask", "--disable-automasking", "--stereo", "--feature-metric", "0"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let options: serde_json::Value =
        serde_json::from_slice(&std::fs::read(masked.join("options.json")).unwrap()).unwrap();
    assert_eq!(options["objective"]["predictive_mask"], true);
    let o = run(&["train", "--resume", &p(&masked), "--steps", "3"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let log = std::fs::read_to_string(masked.join("log.jsonl")).unwrap();
    assert_eq!(log.lines().filter(|l| l.contains("\"kind\":\"train\"")).count(), 3, "{log}");
    let (_, nets) = load_weights(&masked.join("weights.safetensors"));
    assert!(nets.mask.is_none());
    let tensors = common::safetensors_bytes(&masked.join("weights.safetensors"));
    assert!(
        tensors.keys().all(|k| !k.starts_with("mask")),
        "{:?}",
        tensors.keys().filter(|k| k.contains("mask")).collect::<Vec<_>>()
    );
    for (extra, what) in [
        (&["--scales", "1,2"][..], "--scales must include 0"),
        (&["--scales", "0,0"][..], "given twice"),
        (&["--v1-multiscale"][..], "--feature-metric 0"),
        (&["--predictive-mask"][..], "--disable-automasking"),
    ] {
        let refused = dir.0.join("refused");
        let o = train(&refused, extra);
        assert_eq!(o.status.code(), Some(1), "{extra:?}: {}", stderr(&o));
        assert!(stderr(&o).contains(what), "{}", stderr(&o));
        assert!(!refused.exists());
    }
}

#[test]
fn training_on_the_kitti_odometry_layout_then_eval_pose() {
    use swindepth::data::kitti::{Layout, Side};
    let dir = TempDir::new("odometry");
    let w = dir.0.join("odom");
    let synth = ["synth", "--out", &p(&w), "--drives", "3", "--frames", "9", "--width", "96", "--height", "64"];
    let o = run(&[&synth[..], &["--supersample", "1", "--no-lidar", "--odometry"]].concat());
    assert!(o.status.success(), "{}", stderr(&o));
    for f in
        ["sequences/00/image_2/000000.png", "sequences/02/image_3/000008.png", "sequences/01/calib.txt", "poses/02.txt"]
    {
        assert!(w.join(f).is_file(), "{f}");
    }
    let lines = std::fs::read_to_string(w.join("splits/train_files.txt")).unwrap();
    assert!(lines.lines().next().unwrap() == "0 1 l", "{lines}");
    // The odometry layout reads the same frames and motion as the raw layout of the world.
    let raw = dir.0.join("raw");
    tiny_world(&raw);
    let odom = swindepth::data::dataset::Dataset::open(
        swindepth::data::dataset::DatasetOptions { layout: Layout::Odometry, ..dataset_options(&w) },
        &w.join("splits/train_files.txt"),
    )
    .unwrap();
    odom.check_files(false).unwrap();
    let same = dataset(&raw, "train_files.txt");
    let (a, b) = (odom.load(2, None, false).unwrap(), same.load(2, None, false).unwrap());
    assert!(a.color == b.color && a.k == b.k, "the odometry sample differs from the raw one");
    assert!(a.motion == b.motion && a.motion[0].is_some(), "{:?} vs {:?}", a.motion, b.motion);
    let t = Layout::Odometry.stereo_transform(&w, "1", Side::Left).unwrap();
    assert!((t[0][3] + 0.54).abs() < 1e-5, "{t:?}");

    // MS on it (its val split validated), then the pose network on the test sequence.
    let out = dir.0.join("run");
    let train = ["train", "--preset", "demo", "--height", "64", "--width", "96", "--batch-size", "2", "--steps", "3"];
    let data = ["--data-path", &p(&w), "--split-file", &p(&w.join("splits/train_files.txt")), "--out", &p(&out)];
    let extra = ["--dataset", "kitti-odom", "--stereo", "--feature-metric", "0", "--val-samples", "2"];
    let val = ["--val-split-file", &p(&w.join("splits/val_files.txt"))];
    let o = run(&[&train[..], &data, &extra, &val].concat());
    assert!(o.status.success(), "{}", stderr(&o));
    let weights = out.join("weights.safetensors");
    let npy = dir.0.join("poses.npy");
    let pose = ["eval-pose", "--data-path", &p(&w), "--sequence", "2", "--weights", &p(&weights), "--png"];
    let o = run(&[&pose[..], &["--save-poses", &p(&npy)]].concat());
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(String::from_utf8_lossy(&o.stdout).contains("Trajectory error"), "{}", String::from_utf8_lossy(&o.stdout));
    let poses = swindepth::io::read_npy_f32(&npy).unwrap();
    assert_eq!(poses.shape, [8, 4, 4]);
    assert!(poses.data.chunks(16).all(|m| (m[15] - 1.0).abs() < 1e-6 && m[12..15].iter().all(|v| *v == 0.0)));

    // A raw-layout line in an odometry run is refused, naming the line.
    let o = run(&[
        &train[..],
        &["--data-path", &p(&raw), "--split-file", &p(&raw.join("splits/train_files.txt"))],
        &["--out", &p(&dir.0.join("bad")), "--dataset", "kitti-odom", "--feature-metric", "0"],
    ]
    .concat());
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(stderr(&o).contains("train_files.txt:1") && stderr(&o).contains("SEQUENCE FRAME"), "{}", stderr(&o));
    // Monodepth2's own odometry split reads as such: its first line's frames are looked for
    // where KITTI odometry keeps them.
    let Some(splits) = common::shared_data("splits/kitti/odom") else { return };
    let opts = swindepth::data::dataset::DatasetOptions {
        layout: Layout::Odometry,
        ext: "jpg".into(),
        ..dataset_options(&dir.0.join("KITTI_ODOM"))
    };
    let d = swindepth::data::dataset::Dataset::open(opts, &splits.join("train_files.txt")).unwrap();
    assert_eq!(d.len(), 36671);
    let err = format!("{:#}", d.check_files(false).unwrap_err());
    assert!(err.contains("sequences/") && err.contains("/image_3/") && err.contains(".jpg"), "{err}");
}

#[test]
fn predict_ext_and_eval_no_eval() {
    let dir = TempDir::new("small-flags");
    let w = dir.0.join("W");
    tiny_world(&w);
    let weights = tiny_weights(&dir.0.join("w.safetensors"));
    // predict --ext: only the folder's images of that extension.
    let images = dir.0.join("images");
    std::fs::create_dir_all(&images).unwrap();
    let frame = swindepth::data::kitti::image_path(
        &w,
        &swindepth::synth::drive_folder(0),
        swindepth::data::kitti::Side::Left,
        1,
        "png",
    );
    std::fs::copy(&frame, images.join("a.png")).unwrap();
    image::open(&frame).unwrap().save(images.join("b.jpg")).unwrap();
    let out = dir.0.join("out");
    let o = run(&["predict", "--weights", &p(&weights), "--input", &p(&images), "--out", &p(&out), "--ext", "PNG"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(out.join("a_disp.png").is_file() && !out.join("b_disp.png").exists());
    let o = run(&["predict", "--weights", &p(&weights), "--input", &p(&images), "--out", &p(&out), "--ext", "jpeg"]);
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("no .jpeg images"), "{}", stderr(&o));
    // eval --no-eval: the disparities saved, no ground truth read (there is none for these
    // lines here: the split is the world's, its ground truth moved away).
    let test = w.join("splits/test_files.txt");
    let npy = dir.0.join("disps.npy");
    let eval =
        ["eval", "--split", "eigen", "--weights", &p(&weights), "--data-path", &p(&w), "--split-file", &p(&test)];
    std::fs::rename(w.join("2000_01_01/2000_01_01_drive_0003_sync/proj_depth"), dir.0.join("moved")).unwrap();
    let o = run(&[&eval[..], &["--png", "--no-eval", "--save-disps", &p(&npy)]].concat());
    assert!(o.status.success(), "{}", stderr(&o));
    let disps = swindepth::io::read_npy_f32(&npy).unwrap();
    let lines = std::fs::read_to_string(&test).unwrap().lines().count();
    assert_eq!(disps.shape, [lines, H, W]);
    let o = run(&[&eval[..], &["--png", "--no-eval"]].concat());
    assert_eq!(o.status.code(), Some(2), "clap refuses --no-eval without --save-disps");
}

#[test]
fn eigen_predictions_scored_on_the_improved_ground_truth() {
    use swindepth::data::kitti::read_split;
    use swindepth::eval::kitti::eigen_to_benchmark_ids;
    // Monodepth2's own lists: every improved-ground-truth line is an Eigen test line.
    if let Some(splits) = common::shared_data("splits/kitti") {
        let eigen = read_split(&splits.join("eigen/test_files.txt")).unwrap();
        let bench = read_split(&splits.join("eigen_benchmark/test_files.txt")).unwrap();
        let ids = eigen_to_benchmark_ids(&eigen, &bench).unwrap();
        assert_eq!((eigen.len(), ids.len()), (697, 652));
        assert_eq!(ids[..10], [0, 1, 2, 3, 4, 5, 6, 8, 9, 10]);
        assert!(ids.iter().zip(&bench).all(|(&i, b)| eigen[i] == *b));
        let err = format!("{:#}", eigen_to_benchmark_ids(&bench, &eigen).unwrap_err());
        assert!(err.contains("is not in the Eigen split's 652 lines"), "{err}");
    }
    // From the command line: an "Eigen" list with extra lines whose disparities would spoil
    // the score, and the benchmark list; mapped, the score is the benchmark disparities' own.
    let dir = TempDir::new("eigen-to-benchmark");
    let w = dir.0.join("W");
    tiny_world(&w);
    let bench_file = w.join("splits/test_files.txt");
    let bench = read_split(&bench_file).unwrap();
    let extra = read_split(&w.join("splits/val_files.txt")).unwrap();
    let eigen: Vec<_> = extra.iter().chain(&bench).cloned().collect();
    let eigen_file = dir.0.join("eigen.txt");
    std::fs::write(&eigen_file, eigen.iter().map(|l| format!("{l}\n")).collect::<String>()).unwrap();
    let gts =
        swindepth::eval::kitti_gt::ground_truths(&w, &bench, swindepth::eval::kitti::Protocol::EigenBenchmark, &|| {})
            .unwrap();
    let gt = dir.0.join("gt.npz");
    swindepth::eval::kitti_gt::write_gt_npz(&gt, &gts).unwrap();
    let disp = |v: f32| swindepth::map::Map::new(H, W, vec![v; H * W]);
    let good: Vec<_> = (0..bench.len()).map(|i| disp(0.05 + 0.01 * i as f32)).collect();
    let all: Vec<_> = extra.iter().map(|_| disp(50.0)).chain(good.iter().cloned()).collect();
    let (d_all, d_good) = (dir.0.join("all.npy"), dir.0.join("good.npy"));
    swindepth::eval::kitti::write_disps_npy(&d_all, &all).unwrap();
    swindepth::eval::kitti::write_disps_npy(&d_good, &good).unwrap();
    let score = |extra: &[&str]| {
        let j = dir.0.join("m.json");
        let _ = std::fs::remove_file(&j);
        let base = ["eval", "--split", "eigen-benchmark", "--gt", &p(&gt), "--json", &p(&j), "--no-median-scaling"];
        let o = run(&[&base[..], extra].concat());
        assert!(o.status.success(), "{}", stderr(&o));
        std::fs::read_to_string(&j).unwrap()
    };
    let mapped = score(&[
        "--disps",
        &p(&d_all),
        "--eigen-to-benchmark",
        "--eigen-split-file",
        &p(&eigen_file),
        "--split-file",
        &p(&bench_file),
    ]);
    assert_eq!(mapped, score(&["--disps", &p(&d_good)]));
    // Disparities that are not the Eigen list's: refused, naming both counts.
    let o = run(&[
        "eval",
        "--split",
        "eigen-benchmark",
        "--gt",
        &p(&gt),
        "--disps",
        &p(&d_good),
        "--eigen-to-benchmark",
        "--eigen-split-file",
        &p(&eigen_file),
        "--split-file",
        &p(&bench_file),
    ]);
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains(&format!("{} disparities, but the Eigen split", bench.len())), "{}", stderr(&o));
}

#[test]
fn benchmark_submission_pngs_follow_monodepth2s_formula() {
    use swindepth::eval::kitti::{BENCHMARK_SIZE, benchmark_depth_png};
    use swindepth::map::Map;
    let (bh, bw) = BENCHMARK_SIZE;
    assert_eq!((bh, bw), (352, 1216));
    // A constant disparity: 5.4 / 0.5 = 10.8 m, x256 = 2764.8, truncated as np.uint16.
    let v = benchmark_depth_png(&Map::new(2, 3, vec![0.5; 6]), 5.4);
    assert_eq!(v.len(), bh * bw);
    assert!(v.iter().all(|&x| x == 2764));
    // Far (5.4 / 0.01 = 540 m) clips to 80 m; 0 and negative disparities to 80 and 0 m.
    assert!(benchmark_depth_png(&Map::new(1, 1, vec![0.01]), 5.4).iter().all(|&x| x == 80 * 256));
    assert!(benchmark_depth_png(&Map::new(1, 1, vec![0.0]), 5.4).iter().all(|&x| x == 80 * 256));
    assert!(benchmark_depth_png(&Map::new(1, 1, vec![-1.0]), 5.4).iter().all(|&x| x == 0));
    // Two columns 0.2 | 0.4 resized to 1216 (cv2.resize's half-pixel bilinear): the ends keep
    // their values (the source coordinate clamped), column x blends with weight
    // (x + 0.5) * 2 / 1216 - 0.5.
    let v = benchmark_depth_png(&Map::new(1, 2, vec![0.2, 0.4]), 5.4);
    for x in [0usize, 100, 303, 304, 608, 911, 912, 1215] {
        let src = ((x as f64 + 0.5) * 2.0 / 1216.0 - 0.5).clamp(0.0, 1.0);
        let disp = 0.2 * (1.0 - src) + 0.4 * src;
        let want = ((5.4 / disp).clamp(0.0, 80.0) * 256.0).floor();
        for y in [0, 351] {
            let got = v[y * bw + x] as f64;
            assert!((got - want).abs() <= 1.0, "column {x}: {got} against {want}");
        }
    }

    // End to end: a folder of benchmark-layout images (`image/NNNNNNNNNN.png`), predicted.
    let dir = TempDir::new("benchmark-pngs");
    let w = dir.0.join("W");
    tiny_world(&w);
    let weights = tiny_weights(&dir.0.join("w.safetensors"));
    let data = dir.0.join("test_depth_prediction_anonymous");
    std::fs::create_dir_all(data.join("image")).unwrap();
    for i in 0..3u32 {
        let frame = swindepth::data::kitti::image_path(
            &w,
            &swindepth::synth::drive_folder(0),
            swindepth::data::kitti::Side::Left,
            i + 1,
            "png",
        );
        std::fs::copy(&frame, data.join("image").join(format!("{i:010}.png"))).unwrap();
    }
    let list = dir.0.join("test_files.txt");
    std::fs::write(&list, "image 0\nimage 1\nimage 2\n").unwrap();
    let out = dir.0.join("submission");
    let npy = dir.0.join("disps.npy");
    let eval = ["eval", "--split", "benchmark", "--weights", &p(&weights), "--data-path", &p(&data)];
    let o = run(&[&eval[..], &["--split-file", &p(&list), "--out", &p(&out), "--save-disps", &p(&npy)]].concat());
    assert!(o.status.success(), "{}", stderr(&o));
    let mut names: Vec<String> =
        std::fs::read_dir(&out).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
    names.sort();
    assert_eq!(names, ["0000000000.png", "0000000001.png", "0000000002.png"]);
    // Each file is the formula on the saved disparity (scale 1: --pred-depth-scale's default).
    let disps = swindepth::eval::kitti::read_disps_npy(&npy).unwrap();
    for (i, d) in disps.iter().enumerate() {
        let img = image::open(out.join(format!("{i:010}.png"))).unwrap().into_luma16();
        assert_eq!(img.dimensions(), (bw as u32, bh as u32));
        assert_eq!(img.into_raw(), benchmark_depth_png(d, 1.0), "image {i}");
    }
    // From the saved disparities with Monodepth2's scale: the same files as its formula.
    let out2 = dir.0.join("submission2");
    let o =
        run(&["eval", "--split", "benchmark", "--disps", &p(&npy), "--out", &p(&out2), "--pred-depth-scale", "5.4"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let img = image::open(out2.join("0000000001.png")).unwrap().into_luma16();
    assert_eq!(img.into_raw(), benchmark_depth_png(&disps[1], 5.4));
    // Refusals: the folder exists; a malformed line; --out with another split.
    let o = run(&["eval", "--split", "benchmark", "--disps", &p(&npy), "--out", &p(&out2)]);
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("exists") && stderr(&o).contains("submission2"), "{}", stderr(&o));
    std::fs::write(&list, "image 0\n2011_09_26/2011_09_26_drive_0001_sync 5 l\n").unwrap();
    let out3 = dir.0.join("submission3");
    let o = run(&[&eval[..], &["--split-file", &p(&list), "--out", &p(&out3)]].concat());
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("test_files.txt:2") && stderr(&o).contains("FOLDER N"), "{}", stderr(&o));
    assert!(!out3.exists());
    let o = run(&["eval", "--split", "eigen", "--disps", &p(&npy), "--gt", &p(&npy), "--out", &p(&out3)]);
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("--out is the submission folder"), "{}", stderr(&o));
}

/// The tiny world's first drive seen by `side`'s camera as a folder of frames `DIR/NAME/`.
fn camera_folder(w: &Path, dir: &Path, name: &str, side: swindepth::data::kitti::Side) -> std::path::PathBuf {
    let out = dir.join(name);
    std::fs::create_dir_all(&out).unwrap();
    for f in 0..9 {
        let src = swindepth::data::kitti::image_path(w, &swindepth::synth::drive_folder(0), side, f, "png");
        std::fs::copy(src, out.join(format!("{f:06}.png"))).unwrap();
    }
    out
}

#[test]
fn a_stereo_rig_through_sequences_gives_the_kitti_layouts_samples() {
    use swindepth::data::dataset::{Dataset, DatasetOptions, Stereo};
    use swindepth::data::kitti::Side;
    use swindepth::data::sequences::{Part, SequenceOptions};
    let dir = TempDir::new("stereo-rig");
    let w = dir.0.join("W");
    tiny_world(&w);
    // A rig: rig/ (left), rig.right/ (right), the K in cam.txt, the baseline in stereo.txt.
    let seqs = dir.0.join("seqs");
    let left = camera_folder(&w, &seqs, "rig", Side::Left);
    let right = camera_folder(&w, &seqs, "rig.right", Side::Right);
    common::video::write_cam(&left.join("cam.txt"));
    std::fs::write(left.join("stereo.txt"), "0.54\n").unwrap();
    let s_opts = |root: &Path| DatasetOptions {
        root: root.to_path_buf(),
        frame_ids: vec![0],
        stereo: Some(Stereo::Calibrated),
        ..dataset_options(root)
    };
    let open = |seq: &SequenceOptions, stereo: Stereo| {
        Dataset::open_sequences(DatasetOptions { stereo: Some(stereo), ..s_opts(&seq.dir) }, seq, Part::Train)
    };
    let rig = open(&SequenceOptions::new(seqs.clone()), Stereo::Calibrated).unwrap();
    // The second view is not a sequence of its own.
    assert_eq!(rig.sequences().unwrap().sequences.len(), 1);
    assert_eq!(rig.len(), 8, "9 frames, the last held out for validation");
    // The same frames in KITTI's layout with its calibration give the same samples.
    let split = dir.0.join("kitti.txt");
    let lines: String = (0..8).map(|f| format!("{} {f} l\n", swindepth::synth::drive_folder(0))).collect();
    std::fs::write(&split, lines).unwrap();
    let kitti = Dataset::open(s_opts(&w), &split).unwrap();
    let mut flipped = Vec::new();
    for (i, seed) in [(3, None), (5, Some(7)), (1, Some(11)), (6, Some(12)), (2, Some(13))] {
        let (a, b) = (rig.load(i, seed, false).unwrap(), kitti.load(i, seed, false).unwrap());
        flipped.push(a.flipped);
        assert_eq!(a.color, b.color, "sample {i}: the target and the right image");
        assert_eq!((a.color_aug, a.flipped), (b.color_aug, b.flipped), "sample {i}: augmented as KITTI's");
        let (ta, tb) = (a.stereo.unwrap(), b.stereo.unwrap());
        assert!((0..3).all(|r| (0..4).all(|c| (ta[r][c] - tb[r][c]).abs() < 1e-9)), "{ta:?} vs {tb:?}");
        assert!((ta[0][3] + if a.flipped { -0.54 } else { 0.54 }).abs() < 1e-12, "{ta:?}");
        assert!(a.k.iter().zip(b.k).all(|(x, y)| (x - y).abs() < 1e-9), "{:?} vs {:?}", a.k, b.k);
    }
    assert!(flipped.contains(&true) && flipped.contains(&false), "mirrored and plain samples: {flipped:?}");
    // --stereo-baseline B replaces stereo.txt; three numbers are the right camera's centre.
    let given = open(&SequenceOptions::new(seqs.clone()), Stereo::Baseline(0.3)).unwrap();
    assert!((given.load(0, None, false).unwrap().stereo.unwrap()[0][3] + 0.3).abs() < 1e-12);
    std::fs::write(left.join("stereo.txt"), "0.5 0.01 0\n").unwrap();
    let t = open(&SequenceOptions::new(seqs.clone()), Stereo::Calibrated).unwrap().load(0, None, false).unwrap();
    let t = t.stereo.unwrap();
    assert!((t[0][3] + 0.5).abs() < 1e-12 && (t[1][3] + 0.01).abs() < 1e-12 && t[2][3] == 0.0, "{t:?}");

    // Refusals, each naming the file.
    let err = |seq: &SequenceOptions| format!("{:#}", open(seq, Stereo::Calibrated).err().expect("refused"));
    for (text, what) in [("abc", "not a list of numbers"), ("0", "coincide"), ("1 2", "2 numbers")] {
        std::fs::write(left.join("stereo.txt"), text).unwrap();
        let e = err(&SequenceOptions::new(seqs.clone()));
        assert!(e.contains("stereo.txt") && e.contains(what), "{text}: {e}");
    }
    std::fs::remove_file(left.join("stereo.txt")).unwrap();
    let e = err(&SequenceOptions::new(seqs.clone()));
    assert!(e.contains("no stereo baseline") && e.contains("stereo.txt") && e.contains("--stereo-baseline"), "{e}");
    std::fs::write(seqs.join("stereo.txt"), "0.54").unwrap();
    assert!(open(&SequenceOptions::new(seqs.clone()), Stereo::Calibrated).is_ok(), "DIR/stereo.txt for all");
    std::fs::remove_file(right.join("000004.png")).unwrap();
    let e = err(&SequenceOptions::new(seqs.clone()));
    assert!(e.contains("rig.right") && e.contains("8 frames") && e.contains("has 9"), "{e}");
    std::fs::remove_dir_all(&right).unwrap();
    let e = err(&SequenceOptions::new(seqs.clone()));
    assert!(e.contains("rig.right") && e.contains("--stereo") && e.contains("not there"), "{e}");
    // From the command line: a rig trains S; a missing second view is refused before any output.
    camera_folder(&w, &seqs, "rig.right", Side::Right);
    let train = |out: &Path, seqs: &Path| {
        let base = ["train", "--preset", "demo", "--height", "64", "--width", "96", "--batch-size", "2"];
        let rest = ["--steps", "2", "--sequences", &p(seqs), "--out", &p(out), "--frame-ids", "0", "--stereo"];
        run(&[&base[..], &rest, &["--feature-metric", "0", "--val-samples", "1"]].concat())
    };
    let out = dir.0.join("S");
    let o = train(&out, &seqs);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(out.join("weights.safetensors").is_file());
    let options: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("options.json")).unwrap()).unwrap();
    let read = &options["sequences_read"][0]["right"];
    assert!(read["path"].as_str().unwrap().ends_with("rig.right"), "{read}");
    assert!(read["transform_from"].as_str().unwrap().ends_with("seqs/stereo.txt"), "{read}");
    assert!((read["baseline_m"].as_f64().unwrap() - 0.54).abs() < 1e-12, "{read}");
    assert!(stderr(&o).contains("second view"), "{}", stderr(&o));
    let mono = dir.0.join("mono");
    camera_folder(&w, &mono, "cam", Side::Left);
    common::video::write_cam(&mono.join("cam").join("cam.txt"));
    let out = dir.0.join("refused");
    let o = train(&out, &mono);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(stderr(&o).contains("cam.right") && !stderr(&o).contains("panicked"), "{}", stderr(&o));
    assert!(!out.exists(), "a refused run wrote {}", out.display());

    // Videos: the second view keeps the first view's frames (here every other one, --fps 5
    // of 10), through the frame cache too.
    if !common::video::have_ffmpeg() {
        return;
    }
    let vids = dir.0.join("vids");
    std::fs::create_dir_all(&vids).unwrap();
    common::video::encode_mp4(&left, &vids.join("rig.mp4"), &[]);
    common::video::encode_mp4(&seqs.join("rig.right"), &vids.join("rig.right.mp4"), &[]);
    common::video::write_cam(&vids.join("rig.cam.txt"));
    std::fs::write(vids.join("rig.stereo.txt"), "0.54").unwrap();
    let cache = dir.0.join("cache");
    let v = SequenceOptions { fps: Some(5.0), frame_cache: Some(cache.clone()), ..SequenceOptions::new(vids.clone()) };
    let (a, b) = (open(&v, Stereo::Calibrated).unwrap(), open(&v, Stereo::Calibrated).unwrap());
    let seq = &a.sequences().unwrap().sequences[0];
    assert_eq!(seq.stored_index, vec![0, 2, 4, 6, 8]);
    assert_eq!(std::fs::read_dir(&cache).unwrap().count(), 2, "one entry per view");
    for i in 0..seq.len() {
        let got = seq.right_frame(i).unwrap();
        assert_eq!(got, b.sequences().unwrap().sequences[0].right_frame(i).unwrap(), "cached frame {i}");
        let want = swindepth::io::open_rgb8(&seqs.join("rig.right").join(format!("{:06}.png", seq.stored_index[i])));
        let want = want.unwrap();
        let mad = got.as_raw().iter().zip(want.as_raw()).map(|(x, y)| (*x as f64 - *y as f64).abs()).sum::<f64>()
            / got.as_raw().len() as f64
            / 255.0;
        assert!(mad < 0.05, "frame {i}: {mad} from the right camera's stored frame {}", seq.stored_index[i]);
    }
    // A second view with another frame count is refused, naming both.
    common::video::encode_mp4(&seqs.join("rig.right"), &vids.join("rig.right.mp4"), &["-frames:v", "7"]);
    let e = format!("{:#}", open(&SequenceOptions::new(vids.clone()), Stereo::Calibrated).err().unwrap());
    assert!(e.contains("rig.right.mp4") && e.contains("7 frames") && e.contains("has 9"), "{e}");
}

#[test]
fn the_pose_ablations_follow_monodepth2() {
    use swindepth::geometry::transformation_from_parameters;
    use swindepth::loss::objective::translations_by_mean_inverse_depth;
    use swindepth::loss::objective::{Extras, ObjectiveOptions, objective, objective_with};
    use swindepth::model::network::{NetConfig, PoseAblation, PoseModel};
    use swindepth::model::trainable_params;
    let dir = TempDir::new("pose-ablations");
    let w = dir.0.join("W");
    tiny_world(&w);
    let device = Device::flex();
    let samples: Vec<_> = {
        let d = dataset(&w, "train_files.txt");
        (0..2).map(|i| d.load(i, None, false).unwrap()).collect()
    };
    let batch = swindepth::train::batch::collate(&samples, H, W, &device);
    let ids = [0, -1, 1];
    let config = |model: PoseModel, frames: usize| NetConfig {
        pose_model: model,
        pose_frames: frames,
        pose_input_scale: 1,
        ..tiny_net()
    };
    let nets = |c: &NetConfig| {
        let _guard = RNG_LOCK.lock().unwrap_or_else(|e| e.into_inner());
        c.init(&device).unwrap()
    };
    let opts = ObjectiveOptions::default();
    let poses = |n: &swindepth::model::network::Networks| {
        swindepth::train::batch_loss(n, &batch, &ids, &opts, &mut common::rng(0)).poses
    };
    let close = |a: burn::tensor::Tensor<3>, b: burn::tensor::Tensor<3>, what: &str| {
        common::assert_close(&values(a), &values(b), 1e-6, 1e-5, what)
    };
    let slot = |aa: &burn::tensor::Tensor<3>, t: &burn::tensor::Tensor<3>, i: usize, invert: bool| {
        let pick = |x: &burn::tensor::Tensor<3>| x.clone().slice([0..2, i..i + 1, 0..3]).reshape([2, 3]);
        transformation_from_parameters(pick(aa), pick(t), invert)
    };
    let [prev, target, next] = [&batch.color_aug[1], &batch.color_aug[0], &batch.color_aug[2]];
    let cat = |v: Vec<&burn::tensor::Tensor<4>>| burn::tensor::Tensor::cat(v.into_iter().cloned().collect(), 1);

    // --pose-model-input all: ResNet-18 on the three frames in frame_ids order (9 channels),
    // transform i to source i, not inverted.
    let all = nets(&config(PoseModel::SeparateResnet, 3));
    let pose = all.pose.as_ref().unwrap();
    assert_eq!(pose.encoder.in_channels(), 9);
    let (aa, t) = pose.forward(cat(vec![target, prev, next]));
    let got = poses(&all);
    close(got[0].clone(), slot(&aa, &t, 0, false), "all: the -1 source");
    close(got[1].clone(), slot(&aa, &t, 1, false), "all: the +1 source");

    // shared: Monodepth2's PoseDecoder(num_ch_enc, 2) on the depth encoder's last features of
    // the pair in temporal order (every frame through the encoder as one batch), one slot.
    let shared = nets(&config(PoseModel::Shared, 2));
    assert!(shared.pose.is_none());
    let Some(PoseAblation::Shared(decoder)) = &shared.pose_ablation else { panic!("the shared pose network") };
    let c = *tiny_net().encoder_channels().last().unwrap();
    // squeeze 1x1 C->256, pose_0 3x3 2x256->256, pose_1 3x3, pose_2 1x1 to 6 x 1.
    let want = (c * 256 + 256) + (2 * 256 * 256 * 9 + 256) + (256 * 256 * 9 + 256) + (256 * 6 + 6);
    assert_eq!((trainable_params(decoder), decoder.frames()), (want, 1));
    let feats = shared.depth.encode(burn::tensor::Tensor::cat(vec![target.clone(), prev.clone(), next.clone()], 0));
    let lasts = feats.last().unwrap().clone().chunk(3, 0);
    let got = poses(&shared);
    let (aa, t) = decoder.forward_features(&[lasts[1].clone(), lasts[0].clone()]);
    close(got[0].clone(), slot(&aa, &t, 0, true), "shared: the -1 source, inverted");
    let (aa, t) = decoder.forward_features(&[lasts[0].clone(), lasts[2].clone()]);
    close(got[1].clone(), slot(&aa, &t, 0, false), "shared: the +1 source");
    // shared, all: the three frames' features at once, two slots.
    let shared_all = nets(&config(PoseModel::Shared, 3));
    let Some(PoseAblation::Shared(decoder)) = &shared_all.pose_ablation else { panic!("the shared pose network") };
    assert_eq!(decoder.frames(), 2);
    let feats = shared_all.depth.encode(burn::tensor::Tensor::cat(vec![target.clone(), prev.clone(), next.clone()], 0));
    let lasts = feats.last().unwrap().clone().chunk(3, 0);
    let (aa, t) = decoder.forward_features(&lasts);
    let got = poses(&shared_all);
    close(got[1].clone(), slot(&aa, &t, 1, false), "shared all: the +1 source");

    // posecnn: Monodepth2's PoseCNN(2) (1,586,774 parameters), its translation times the mean
    // inverse depth of each scale.
    let cnn_nets = nets(&config(PoseModel::Posecnn, 2));
    let Some(PoseAblation::Cnn(cnn)) = &cnn_nets.pose_ablation else { panic!("PoseCNN") };
    assert_eq!(trainable_params(cnn), 1_586_774);
    let (aa, t) = cnn.forward(cat(vec![prev, target]));
    let raw = slot(&aa, &t, 0, true);
    let disps = cnn_nets.depth.forward(target.clone());
    let depth = |s: usize| {
        let up = swindepth::ops::resize::resize(disps[s].clone(), H, W);
        swindepth::geometry::disp_to_depth(up, opts.min_depth, opts.max_depth).1
    };
    let got = poses(&cnn_nets);
    let scaled = translations_by_mean_inverse_depth(std::slice::from_ref(&raw), &depth(0)).remove(0);
    close(got[0].clone(), scaled.clone(), "posecnn: scale 0's mean inverse depth");
    // By hand: the translation column times mean(1 / depth), the rotation kept.
    let (r, s) = (values(raw.clone()), values(scaled));
    let m: Vec<f64> = (0..2)
        .map(|b| {
            let d = values(depth(0));
            let n = H * W;
            d[b * n..(b + 1) * n].iter().map(|&z| 1.0 / z as f64).sum::<f64>() / n as f64
        })
        .collect();
    for b in 0..2 {
        for i in 0..16 {
            let want = if i % 4 == 3 && i < 12 { r[b * 16 + i] as f64 * m[b] } else { r[b * 16 + i] as f64 };
            assert!((s[b * 16 + i] as f64 - want).abs() <= 1e-6 + 1e-5 * want.abs(), "{b} {i}");
        }
    }
    // In the objective each scale takes its own depth's mean: scale 1's term equals the
    // plain objective's with the poses scaled by scale 1's depth.
    let frames = &batch.frames;
    let raw_poses = vec![raw.clone(), raw.clone()];
    let extras = Extras { depth_scaled_poses: 2, ..Default::default() };
    let with = objective_with(&disps, &raw_poses, frames, &opts, &mut common::rng(3), extras);
    let pre = translations_by_mean_inverse_depth(&raw_poses, &depth(1));
    let plain = objective(&disps, &pre, frames, &opts, &mut common::rng(3));
    let (a, b) = (values(with.per_scale[1].clone())[0], values(plain.per_scale[1].clone())[0]);
    assert!((a - b).abs() <= 1e-6 * b.abs(), "scale 1: {a} vs {b}");

    // posecnn on every frame at once is refused (Monodepth2 uses its first transform for
    // every source there).
    let e = config(PoseModel::Posecnn, 3).check().unwrap_err().to_string();
    assert!(e.contains("posecnn") && e.contains("all"), "{e}");

    // From the command line: each trains; eval-pose and export --pose refuse them.
    let runs = [
        ("shared", vec!["--pose-model-type", "shared"]),
        ("posecnn", vec!["--pose-model-type", "posecnn", "--initial-motion", "0"]),
        ("all", vec!["--pose-model-input", "all"]),
    ];
    for (name, extra) in &runs {
        let out = dir.0.join(name);
        let o = tiny_train(&w, &out, &[&extra[..], &["--feature-metric", "0"]].concat());
        assert!(o.status.success(), "{name}: {}", stderr(&o));
    }
    let weights = dir.0.join("shared/weights.safetensors");
    let o = run(&["eval-pose", "--data-path", &p(&w), "--sequence", "0", "--weights", &p(&weights)]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(stderr(&o).contains("pose ablation") && !stderr(&o).contains("panicked"), "{}", stderr(&o));
    let onnx = dir.0.join("m.onnx");
    let o = run(&["export", "--weights", &p(&dir.0.join("all/weights.safetensors")), "--out", &p(&onnx), "--pose"]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(stderr(&o).contains("pose ablation") && !onnx.exists(), "{}", stderr(&o));
    for (extra, what) in [
        (&["--pose-model-type", "posecnn"][..], "--initial-motion 0"),
        (&["--pose-model-type", "posecnn", "--initial-motion", "0", "--pose-model-input", "all"][..], "posecnn"),
    ] {
        let refused = dir.0.join("refused");
        let o = tiny_train(&w, &refused, &[extra, &["--feature-metric", "0"]].concat());
        assert_eq!(o.status.code(), Some(1), "{extra:?}: {}", stderr(&o));
        assert!(stderr(&o).contains(what), "{}", stderr(&o));
        assert!(!refused.exists());
    }
}

#[test]
fn the_paper_preset_jitters_each_frame_as_the_official_trainer() {
    use rand::{Rng, SeedableRng};
    use swindepth::data::augment::{ColorJitter, JitterDraws};
    use swindepth::data::dataset::{Dataset, DatasetOptions};
    use swindepth::train::Preset;
    let dir = TempDir::new("jitter");
    let w = dir.0.join("W");
    tiny_world(&w);
    let (paper, demo) = (Preset::Paper.options(w.clone(), w.clone()), Preset::Demo.options(w.clone(), w.clone()));
    assert_eq!((paper.color_jitter, demo.color_jitter), (JitterDraws::PerFrame, JitterDraws::PerSample));
    let split = w.join("splits/train_files.txt");
    let open = |mode| Dataset::open(DatasetOptions { color_jitter: mode, ..dataset_options(&w) }, &split).unwrap();
    let (per_frame, per_sample) = (open(JitterDraws::PerFrame), open(JitterDraws::PerSample));
    let n = H * W;
    let mut jittered = 0;
    for seed in 0..12u64 {
        // The draws in order: jitter or not, (one jitter,) flip, (one jitter per frame).
        let mut r = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let on = r.random::<f64>() > 0.5;
        let _flip = r.random::<f64>() > 0.5;
        let frames: Vec<ColorJitter> = (0..3).map(|_| ColorJitter::sample(&mut r)).collect();
        let s = per_frame.load(2, Some(seed), false).unwrap();
        for i in 0..3 {
            let want = if on { frames[i].apply(&s.color[i], n) } else { s.color[i].clone() };
            assert_eq!(s.color_aug[i], want, "seed {seed}, frame {i}");
        }
        if on {
            jittered += 1;
            assert!(frames[0].brightness != frames[1].brightness, "independent draws");
            // One jitter for the sample: the same factors on every frame.
            let mut r = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            let _ = r.random::<f64>();
            let one = ColorJitter::sample(&mut r);
            let s = per_sample.load(2, Some(seed), false).unwrap();
            for i in 0..3 {
                assert_eq!(s.color_aug[i], one.apply(&s.color[i], n), "per sample: seed {seed}, frame {i}");
            }
        }
    }
    assert!((3..12).contains(&jittered), "{jittered} of 12 samples jittered");
}
