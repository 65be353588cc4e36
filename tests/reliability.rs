//! The run folder, checkpoints and inputs under failure (issue 11): locking, fresh runs over
//! old ones, non-finite weights, exact resume of every tensor (BatchNorm buffers included),
//! early checks of everything a run reads, read errors and stop requests mid-run, `--steps`,
//! damaged and stale checkpoints, pruning, and the log across a resume.

mod common;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::AtomicUsize;

use common::TempDir;
use common::training::*;
use swindepth::data::kitti::{Side, image_path};
use swindepth::train::batch::epoch_batches;
use swindepth::train::{RunDir, TrainOptions, read_log};

/// Every tensor of a safetensors file by name, as raw bytes.
fn tensors(path: &Path) -> BTreeMap<String, Vec<u8>> {
    common::safetensors_bytes(path)
}

fn checkpoint_steps(run: &Path) -> Vec<usize> {
    let mut v: Vec<usize> =
        RunDir(run.to_path_buf()).checkpoints_newest_first().unwrap().into_iter().map(|(p, _)| p.step).collect();
    v.sort();
    v
}

fn world(dir: &TempDir) -> PathBuf {
    let w = dir.0.join("world");
    tiny_world(&w);
    w
}

#[test]
fn a_run_folder_in_use_is_refused_naming_the_holder() {
    let dir = TempDir::new("lock");
    let opts = TrainOptions { steps: Some(1), ..tiny_options(&world(&dir)) };
    let run = dir.0.join("run");
    let held = RunDir(run.clone()).lock().unwrap();
    let err = format!("{:#}", train(&opts, &run, false).unwrap_err());
    assert!(err.contains("in use") && err.contains(&std::process::id().to_string()), "{err}");
    assert!(!run.join("options.json").exists(), "nothing written into a folder in use");
    drop(held);
    train(&opts, &run, false).unwrap();
}

#[test]
fn a_fresh_run_into_a_non_empty_folder_needs_overwrite() {
    let dir = TempDir::new("fresh");
    let opts = TrainOptions { steps: Some(2), ..tiny_options(&world(&dir)) };
    let run = dir.0.join("run");
    train(&opts, &run, false).unwrap();
    assert_eq!(checkpoint_steps(&run), [2]);
    let err = format!("{:#}", train(&TrainOptions { steps: Some(1), ..opts.clone() }, &run, false).unwrap_err());
    assert!(err.contains("not empty") && err.contains("--overwrite") && err.contains("--resume"), "{err}");
    assert_eq!(checkpoint_steps(&run), [2], "the refused run changed nothing");
    train_with(&TrainOptions { steps: Some(1), ..opts }, &run, false, |t| t.overwrite = true).unwrap();
    assert_eq!(checkpoint_steps(&run), [1], "the old run's checkpoints are gone");
    assert_eq!(read_log(&run.join("log.jsonl")).unwrap().0.len(), 1);
}

#[test]
fn non_finite_weights_are_never_checkpointed() {
    let dir = TempDir::new("nan-weights");
    // Adam's first step at this rate overflows every weight to infinity; the loss of that
    // step is still finite.
    let opts = TrainOptions { learning_rate: 1e300, steps: Some(1), ..tiny_options(&world(&dir)) };
    let run = dir.0.join("run");
    let err = format!("{:#}", train(&opts, &run, false).unwrap_err());
    assert!(err.contains("non-finite weights after step 0"), "{err}");
    assert!(!run.join("weights.safetensors").exists());
    assert!(checkpoint_steps(&run).is_empty());
}

#[test]
fn calibration_with_a_zero_focal_length_or_a_wrong_size_is_refused_when_opening() {
    let dir = TempDir::new("calib");
    let w = world(&dir);
    let calib = w.join("2000_01_01/calib_cam_to_cam.txt");
    let good = std::fs::read_to_string(&calib).unwrap();
    let line = |key: &str| good.lines().find(|l| l.starts_with(key)).unwrap().to_string();
    let p_rect = line("P_rect_02:");
    let mut values: Vec<String> = p_rect.split_whitespace().skip(1).map(String::from).collect();
    values[0] = "0.000000e+00".into();
    std::fs::write(&calib, good.replace(&p_rect, &format!("P_rect_02: {}", values.join(" ")))).unwrap();
    let err = format!(
        "{:#}",
        swindepth::data::dataset::Dataset::open(dataset_options(&w), &w.join("splits/train_files.txt")).err().unwrap()
    );
    assert!(err.contains("P_rect_02") && err.contains("calib_cam_to_cam.txt"), "{err}");
    // The image size must be the calibrated one.
    let s_rect = line("S_rect_02:");
    std::fs::write(&calib, good.replace(&s_rect, "S_rect_02: 1.242000e+03 3.750000e+02")).unwrap();
    let d = swindepth::data::dataset::Dataset::open(dataset_options(&w), &w.join("splits/train_files.txt")).unwrap();
    let err = format!("{:#}", d.check_files(false).unwrap_err());
    assert!(err.contains("S_rect_02 says 1242x375") && err.contains(&format!("is {W}x{H}")), "{err}");
}

#[test]
fn resume_is_exact_for_every_tensor_including_batchnorm_buffers() {
    let dir = TempDir::new("exact");
    let opts = tiny_options(&world(&dir));
    let full = dir.0.join("full");
    train(&opts, &full, false).unwrap();
    let part = dir.0.join("part");
    train(&TrainOptions { steps: Some(4), ..opts.clone() }, &part, false).unwrap();
    train(&opts, &part, true).unwrap();
    let (a, b) = (tensors(&full.join("weights.safetensors")), tensors(&part.join("weights.safetensors")));
    assert_eq!(a.keys().collect::<Vec<_>>(), b.keys().collect::<Vec<_>>());
    let differ: Vec<&String> = a.keys().filter(|k| a[*k] != b[*k]).collect();
    assert!(differ.is_empty(), "{} tensors differ, e.g. {:?}", differ.len(), &differ[..differ.len().min(5)]);
    assert!(a.keys().filter(|k| k.ends_with("running_var")).count() > 10);
}

#[test]
fn batchnorm_running_statistics_are_saved_with_the_last_update() {
    let dir = TempDir::new("bn");
    let opts = TrainOptions { steps: Some(1), ..tiny_options(&world(&dir)) };
    let run = dir.0.join("run");
    train(&opts, &run, false).unwrap();
    let t = tensors(&run.join("weights.safetensors"));
    let means: Vec<&String> =
        t.keys().filter(|k| k.starts_with("depth.decoder") && k.ends_with("running_mean")).collect();
    assert!(!means.is_empty());
    for k in means {
        let values: Vec<f32> = t[k].chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().unwrap())).collect();
        assert!(values.iter().any(|v| *v != 0.0), "{k} is still the initial zero after a step");
    }
}

#[test]
fn validation_ground_truth_is_checked_before_the_first_step() {
    let dir = TempDir::new("val-gt");
    let w = world(&dir);
    let val = swindepth::data::kitti::read_split(&w.join("splits/val_files.txt")).unwrap();
    let gt = swindepth::data::kitti::gt_depth_path(&w, &val[3].folder, Side::Left, val[3].frame);
    std::fs::write(&gt, b"\x89PNG\r\n\x1a\n corrupt").unwrap();
    let opts = TrainOptions { val_split_file: Some(w.join("splits/val_files.txt")), ..tiny_options(&w) };
    let run = dir.0.join("run");
    let err = format!("{:#}", train(&opts, &run, false).unwrap_err());
    assert!(
        err.contains("val_files.txt:4") && err.contains(&gt.file_name().unwrap().to_string_lossy().to_string()),
        "{err}"
    );
    assert!(
        !run.join("log.jsonl").exists() || read_log(&run.join("log.jsonl")).unwrap().0.is_empty(),
        "trained before failing"
    );
}

/// A seed whose first epoch has the sample of `line` in batch 1 or 2 (of 3).
fn seed_with_line_in_a_later_batch(n: usize, line: usize) -> (u64, usize) {
    (0..200)
        .find_map(|seed| {
            let batches = epoch_batches(n, 2, seed, 0, true);
            batches.iter().position(|b| b.iter().any(|(i, _)| *i == line)).filter(|&b| b > 0).map(|b| (seed, b))
        })
        .expect("a seed")
}

#[test]
fn a_read_error_mid_run_checkpoints_and_names_the_file() {
    let dir = TempDir::new("read-error");
    let w = world(&dir);
    let lines = swindepth::data::kitti::read_split(&w.join("splits/train_files.txt")).unwrap();
    // Frame 0 of a drive is read only as the previous frame of the line with frame 1.
    let line = lines.iter().position(|l| l.frame == 1).unwrap();
    let (seed, batch) = seed_with_line_in_a_later_batch(lines.len(), line);
    let frame0 = image_path(&w, &lines[line].folder, Side::Left, 0, "png");
    let good = std::fs::read(&frame0).unwrap();
    // Header and end marker intact (the checks before training pass), the data corrupt.
    let mut bad = good.clone();
    let mid = bad.len() / 2;
    bad[mid - 64..mid + 64].fill(0xAB);
    std::fs::write(&frame0, &bad).unwrap();
    let opts = TrainOptions { seed, ..tiny_options(&w) };
    let run = dir.0.join("run");
    let err = format!("{:#}", train(&opts, &run, false).unwrap_err());
    assert!(err.contains("0000000000.png") && err.contains(&format!("stopped at step {batch}")), "{err}");
    assert!(err.contains("checkpoint") && err.contains("--resume"), "{err}");
    assert_eq!(checkpoint_steps(&run), [batch]);
    std::fs::write(&frame0, &good).unwrap();
    let s = train(&opts, &run, true).unwrap();
    assert_eq!(s.position.step, 6);
}

#[test]
fn a_stop_request_checkpoints_at_the_current_step() {
    let dir = TempDir::new("stop");
    let opts = tiny_options(&world(&dir));
    let run = dir.0.join("run");
    let stop = Arc::new(AtomicUsize::new(0));
    let flag = stop.clone();
    let err = train_with(&opts, &run, false, |t| {
        t.stop = Some(stop);
        // Request the stop (as SIGTERM's handler does) once two steps are done.
        t.on_step = Some(Box::new(move |s| {
            if s.position.step == 2 {
                flag.store(15, std::sync::atomic::Ordering::SeqCst);
            }
        }));
    })
    .unwrap_err();
    let err = format!("{err:#}");
    assert!(err.contains("SIGTERM") && err.contains("stopped at step 2"), "{err}");
    assert_eq!(checkpoint_steps(&run), [2]);
}

#[test]
fn steps_means_stop_when_the_step_count_is_reached() {
    let dir = TempDir::new("steps");
    let opts = tiny_options(&world(&dir));
    let run = dir.0.join("run");
    let s = train(&TrainOptions { steps: Some(2), ..opts.clone() }, &run, false).unwrap();
    assert_eq!(s.position.step, 2);
    // Resuming with the same budget trains nothing.
    let s = train(&TrainOptions { steps: Some(2), ..opts.clone() }, &run, true).unwrap();
    assert_eq!(s.position.step, 2);
    assert_eq!(read_log(&run.join("log.jsonl")).unwrap().0.len(), 2);
    // --steps 0 on a new run trains nothing either.
    let zero = dir.0.join("zero");
    let s = train(&TrainOptions { steps: Some(0), ..opts }, &zero, false).unwrap();
    assert_eq!(s.position.step, 0);
    assert!(read_log(&zero.join("log.jsonl")).unwrap().0.is_empty());
}

#[test]
fn checkpoints_every_n_steps_are_pruned_to_the_newest() {
    let dir = TempDir::new("every");
    let opts = TrainOptions { checkpoint_every: Some(1), keep_checkpoints: 2, ..tiny_options(&world(&dir)) };
    let run = dir.0.join("run");
    train(&opts, &run, false).unwrap();
    assert_eq!(checkpoint_steps(&run), [5, 6]);
}

#[test]
fn resume_falls_back_to_the_newest_intact_checkpoint_and_cleans_stale_files() {
    let dir = TempDir::new("damaged");
    let opts = TrainOptions { checkpoint_every: Some(1), keep_checkpoints: 10, ..tiny_options(&world(&dir)) };
    let run = dir.0.join("run");
    train(&TrainOptions { steps: Some(3), ..opts.clone() }, &run, false).unwrap();
    assert_eq!(checkpoint_steps(&run), [1, 2, 3]);
    // The newest checkpoint's model file cut short; leftovers of a killed run beside it.
    let newest = run.join("checkpoints/step_00000003/model.bpk");
    let bytes = std::fs::read(&newest).unwrap();
    std::fs::write(&newest, &bytes[..bytes.len() / 3]).unwrap();
    std::fs::create_dir_all(run.join("checkpoints/step_00000004.tmp")).unwrap();
    std::fs::write(run.join(".weights.safetensors.12345.tmp"), b"partial").unwrap();
    let messages = Arc::new(std::sync::Mutex::new(Vec::new()));
    let m = messages.clone();
    let s = train_with(&opts, &run, true, |t| {
        t.on_message = Some(Box::new(move |s| m.lock().unwrap().push(s.to_string())))
    })
    .unwrap();
    assert_eq!(s.position.step, 6);
    let messages = messages.lock().unwrap().join("\n");
    assert!(
        messages.contains("skipping damaged checkpoint") && messages.contains("step_00000002 (epoch 0, step 2)"),
        "{messages}"
    );
    assert!(
        !run.join("checkpoints/step_00000004.tmp").exists() && !run.join(".weights.safetensors.12345.tmp").exists()
    );
    // The resumed run is the uninterrupted one from step 2 on.
    let full = dir.0.join("full");
    train(&tiny_options(&dir.0.join("world")), &full, false).unwrap();
    assert_eq!(tensors(&full.join("weights.safetensors")), tensors(&run.join("weights.safetensors")));
}

#[test]
fn a_checkpoint_that_cannot_be_written_leaves_nothing_behind() {
    let dir = TempDir::new("unwritable");
    let run = RunDir(dir.0.join("run"));
    std::fs::create_dir_all(&run.0).unwrap();
    // `checkpoints` is a file: no checkpoint folder can be made in it.
    std::fs::write(run.checkpoints(), b"in the way").unwrap();
    let _guard = RNG_LOCK.lock().unwrap_or_else(|e| e.into_inner());
    let nets = tiny_net().init(&burn::tensor::Device::flex()).unwrap();
    let optim = burn::optim::AdamConfig::new().init();
    let e = format!("{:#}", run.save_checkpoint(&nets, &optim, &Default::default()).unwrap_err());
    assert!(e.contains("step_00000000") && e.contains("not written"), "{e}");
    assert!(run.checkpoints().is_file());
    assert_eq!(std::fs::read_dir(&run.0).unwrap().count(), 1, "nothing but the obstacle");
}

#[test]
fn resume_keeps_the_validation_of_the_checkpointed_epoch() {
    let dir = TempDir::new("val-log");
    let w = world(&dir);
    let opts =
        TrainOptions { val_split_file: Some(w.join("splits/val_files.txt")), val_samples: Some(2), ..tiny_options(&w) };
    let run = dir.0.join("run");
    train(&TrainOptions { epochs: 1, ..opts.clone() }, &run, false).unwrap();
    train(&opts, &run, true).unwrap();
    let (train_log, val) = read_log(&run.join("log.jsonl")).unwrap();
    assert_eq!(train_log.len(), 6);
    assert_eq!(val.iter().map(|v| v.0).collect::<Vec<_>>(), [3, 6]);
}

fn swindepth(args: &[&str]) -> std::process::Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_swindepth")).args(args).output().expect("run swindepth")
}

fn stderr(out: &std::process::Output) -> String {
    String::from_utf8_lossy(&out.stderr).to_string()
}

fn p(path: &Path) -> String {
    path.to_str().unwrap().to_string()
}

/// `swindepth train` on the tiny world with the demo preset at 64x96 (no batch size given),
/// without its feature-metric term (2.5x the step; its own tests resume runs with it).
fn train_args(w: &Path, run: &Path) -> Vec<String> {
    let v =
        ["train", "--preset", "demo", "--height", "64", "--width", "96", "--num-workers", "1", "--feature-metric", "0"];
    let mut v: Vec<String> = v.iter().map(|s| s.to_string()).collect();
    v.extend(["--data-path".into(), p(w), "--split-file".into(), p(&w.join("splits/train_files.txt"))]);
    v.extend(["--out".into(), p(run)]);
    v
}

fn run_train(args: &[String], extra: &[&str]) -> std::process::Output {
    let mut all: Vec<&str> = args.iter().map(String::as_str).collect();
    all.extend(extra);
    swindepth(&all)
}

#[test]
fn sigterm_stops_training_with_a_checkpoint_and_the_run_resumes() {
    let dir = TempDir::new("sigterm");
    let w = world(&dir);
    let run = dir.0.join("run");
    let args = train_args(&w, &run);
    let child = std::process::Command::new(env!("CARGO_BIN_EXE_swindepth"))
        .args(&args)
        .args(["--epochs", "50", "--batch-size", "2"])
        .stderr(std::process::Stdio::piped())
        .stdout(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let log = run.join("log.jsonl");
    let start = std::time::Instant::now();
    while read_log(&log).map_or(0, |l| l.0.len()) < 2 {
        assert!(start.elapsed().as_secs() < 120, "training did not start");
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    // The shell's built-in kill: no other program needed.
    let kill = std::process::Command::new("sh").args(["-c", &format!("kill -TERM {}", child.id())]).status().unwrap();
    assert!(kill.success());
    let out = child.wait_with_output().unwrap();
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(err.contains("stop requested by SIGTERM") && err.contains("checkpoint"), "{err}");
    let steps = checkpoint_steps(&run);
    assert_eq!(steps.len(), 1, "{err}");
    let at = steps[0];
    assert!(at >= 2 && err.contains(&format!("stopped at step {at}")), "{err}");
    let out = swindepth(&["train", "--resume", &p(&run), "--epochs", "1"]);
    assert!(out.status.success() || stderr(&out).contains("nothing to train"), "{}", stderr(&out));
}

#[test]
fn bad_training_options_are_errors_not_panics_or_silence() {
    let dir = TempDir::new("train-options");
    let w = world(&dir);
    let args = train_args(&w, &dir.0.join("run"));
    for (extra, code, what) in [
        (&["--batch-size", "0"][..], 1, "--batch-size"),
        (&["--batch-size", "-1"], 2, "invalid value '-1'"),
        (&["--min-depth", "10", "--max-depth", "1"], 1, "--min-depth"),
        (&["--scheduler-step", "0"], 1, "--scheduler-step"),
        (&["--val-samples", "0"], 1, "--val-samples"),
        (&["--max-minutes", "nan"], 1, "--max-minutes"),
        (&["--png", "--jpg"], 2, "--jpg"),
    ] {
        let out = run_train(&args, extra);
        let err = stderr(&out);
        assert_eq!(out.status.code(), Some(code), "{extra:?}: {err}");
        assert!(err.contains(what) && !err.contains("panicked"), "{extra:?}: {err}");
    }
    assert!(!dir.0.join("run/options.json").exists());
    // What a run is cannot change on --resume.
    for extra in [&["--learning-rate", "1"][..], &["--batch-size", "4"], &["--seed", "3"]] {
        let mut v = vec!["train", "--resume", "somewhere"];
        v.extend(extra);
        let out = swindepth(&v);
        assert_eq!(out.status.code(), Some(2), "{extra:?}");
        assert!(stderr(&out).contains("--resume"), "{}", stderr(&out));
    }
}

#[test]
fn options_json_holds_absolute_paths_and_the_demo_preset_can_read_jpeg() {
    let dir = TempDir::new("abs");
    let w = world(&dir);
    // A JPEG copy of the world's images (the demo preset reads PNG unless told --jpg).
    let lines = swindepth::data::kitti::read_split(&w.join("splits/train_files.txt")).unwrap();
    for l in &lines {
        for f in [l.frame - 1, l.frame, l.frame + 1] {
            let png = image_path(&w, &l.folder, Side::Left, f, "png");
            image::open(&png).unwrap().to_rgb8().save(png.with_extension("jpg")).unwrap();
        }
    }
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_swindepth"))
        .current_dir(&dir.0)
        .args(["train", "--preset", "demo", "--height", "64", "--width", "96", "--batch-size", "2", "--steps", "1"])
        .args(["--data-path", "world", "--split-file", "world/splits/train_files.txt", "--out", "run", "--jpg"])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", stderr(&out));
    let o = RunDir(dir.0.join("run")).read_options().unwrap();
    assert!(!o.png && o.data_path.is_absolute() && o.split_file.is_absolute(), "{o:?}");
    // Resumes from another working directory.
    let out = swindepth(&["train", "--resume", &p(&dir.0.join("run")), "--steps", "2"]);
    assert!(out.status.success(), "{}", stderr(&out));
}

#[test]
fn a_split_file_with_a_byte_order_mark_reads() {
    let dir = TempDir::new("bom");
    let w = world(&dir);
    let split = w.join("splits/train_files.txt");
    let text = std::fs::read_to_string(&split).unwrap();
    std::fs::write(&split, format!("\u{feff}{text}")).unwrap();
    let lines = swindepth::data::kitti::read_split(&split).unwrap();
    assert_eq!(lines.len(), text.lines().count());
    let empty = dir.0.join("empty.txt");
    std::fs::write(&empty, "\n").unwrap();
    let err = format!("{:#}", swindepth::data::kitti::read_split(&empty).unwrap_err());
    assert!(err.contains("empty.txt") && err.contains("no frames"), "{err}");
}

#[test]
fn truncated_images_are_refused_by_training_and_predict() {
    let dir = TempDir::new("truncated");
    let w = world(&dir);
    let lines = swindepth::data::kitti::read_split(&w.join("splits/train_files.txt")).unwrap();
    let png = image_path(&w, &lines[2].folder, Side::Left, lines[2].frame, "png");
    let bytes = std::fs::read(&png).unwrap();
    std::fs::write(&png, &bytes[..bytes.len() * 2 / 3]).unwrap();
    let d = swindepth::data::dataset::Dataset::open(dataset_options(&w), &w.join("splits/train_files.txt")).unwrap();
    let err = format!("{:#}", d.check_files(false).unwrap_err());
    assert!(
        err.contains("truncated") && err.contains(&png.file_name().unwrap().to_string_lossy().to_string()),
        "{err}"
    );
    // A JPEG cut in half decodes (grey fill) in the image crate; predict refuses it.
    let jpg = dir.0.join("cut.jpg");
    image::open(image_path(&w, &lines[0].folder, Side::Left, lines[0].frame, "png"))
        .unwrap()
        .to_rgb8()
        .save(&jpg)
        .unwrap();
    let bytes = std::fs::read(&jpg).unwrap();
    std::fs::write(&jpg, &bytes[..bytes.len() / 2]).unwrap();
    assert!(image::open(&jpg).is_ok(), "the decoder alone accepts the truncated file");
    let err = format!("{:#}", swindepth::io::open_rgb8(&jpg).unwrap_err());
    assert!(err.contains("cut.jpg") && err.contains("truncated"), "{err}");
}

#[test]
fn evaluation_refuses_what_would_give_wrong_numbers() {
    use swindepth::eval::kitti::{EvalOptions, Protocol, evaluate};
    use swindepth::map::Map;
    let gt = Map::new(2, 2, vec![10.0, 20.0, 30.0, 40.0]);
    let opts = EvalOptions { protocol: Protocol::EigenBenchmark, median_scaling: true, pred_depth_scale: 1.0 };
    for bad in [0.0, -1.0, f32::NAN] {
        let disp = Map::new(2, 2, vec![0.1, bad, 0.2, 0.3]);
        let err = format!("{:#}", evaluate(std::slice::from_ref(&gt), &[disp], opts).unwrap_err());
        assert!(err.contains("disparity map 0") && err.contains("1 of 4"), "{err}");
    }
    let disp = Map::new(2, 2, vec![0.1; 4]);
    for scale in [f32::NAN, -2.0, 0.0] {
        let o = EvalOptions { pred_depth_scale: scale, ..opts };
        assert!(
            format!("{:#}", evaluate(std::slice::from_ref(&gt), std::slice::from_ref(&disp), o).unwrap_err())
                .contains("depth scale")
        );
    }
    assert!(format!("{:#}", evaluate(&[], &[], opts).unwrap_err()).contains("nothing to evaluate"));
}

/// An `.npy` file's bytes with a hand-written header (for layouts our writer never makes).
fn npy_bytes(descr: &str, fortran: bool, shape: &str, data: &[u8]) -> Vec<u8> {
    let mut header = format!(
        "{{'descr': '{descr}', 'fortran_order': {}, 'shape': {shape}, }}",
        if fortran { "True" } else { "False" }
    );
    while (10 + header.len() + 1) % 64 != 0 {
        header.push(' ');
    }
    header.push('\n');
    let mut out = b"\x93NUMPY\x01\x00".to_vec();
    out.extend((header.len() as u16).to_le_bytes());
    out.extend(header.as_bytes());
    out.extend(data);
    out
}

fn write_npz(path: &Path, entries: &[(String, Vec<u8>)]) {
    let mut zip = zip::ZipWriter::new(std::fs::File::create(path).unwrap());
    for (name, bytes) in entries {
        zip.start_file(format!("{name}.npy"), zip::write::FileOptions::default()).unwrap();
        std::io::Write::write_all(&mut zip, bytes).unwrap();
    }
    zip.finish().unwrap();
}

#[test]
fn npz_keys_sort_as_numbers_fortran_order_reads_and_object_arrays_are_explained() {
    let dir = TempDir::new("npz");
    // np.savez(path, *maps) names its arrays arr_0 .. arr_11: arr_10 comes after arr_9.
    let maps: Vec<(String, Vec<u8>)> =
        (0..12).map(|i| (format!("arr_{i}"), npy_bytes("<f4", false, "(1, 1)", &(i as f32).to_le_bytes()))).collect();
    let npz = dir.0.join("gt.npz");
    write_npz(&npz, &maps);
    let read = swindepth::eval::kitti_gt::read_gt_npz(&npz).unwrap();
    let values: Vec<f32> = read.iter().map(|m| m.data[0]).collect();
    assert_eq!(values, (0..12).map(|i| i as f32).collect::<Vec<_>>());
    // A Fortran-order (2, 3) array: stored column by column.
    let column_major: Vec<u8> = [1.0f32, 4.0, 2.0, 5.0, 3.0, 6.0].iter().flat_map(|v| v.to_le_bytes()).collect();
    let npy = dir.0.join("f.npy");
    std::fs::write(&npy, npy_bytes("<f4", true, "(2, 3)", &column_major)).unwrap();
    let a = swindepth::io::read_npy_f32(&npy).unwrap();
    assert_eq!((a.shape, a.data), (vec![2, 3], vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0]));
    // Monodepth2's gt_depths.npz: one pickled object array under `data`.
    let obj = dir.0.join("gt_depths.npz");
    write_npz(&obj, &[("data".into(), npy_bytes("|O", false, "(2,)", b"\x80\x03pickled"))]);
    let err = format!("{:#}", swindepth::eval::kitti_gt::read_gt_npz(&obj).unwrap_err());
    assert!(err.contains("gt_depths.npz") && err.contains("object array") && err.contains("export-gt"), "{err}");
}

#[test]
fn eval_on_an_empty_split_is_an_error_not_a_panic() {
    let dir = TempDir::new("eval-empty");
    let empty = dir.0.join("empty.txt");
    std::fs::write(&empty, "").unwrap();
    let weights = dir.0.join("w.safetensors");
    {
        let _guard = RNG_LOCK.lock().unwrap_or_else(|e| e.into_inner());
        let config = tiny_net();
        let nets = config.init(&burn::tensor::Device::flex()).unwrap();
        swindepth::weights::save(&weights, &nets, &config).unwrap();
    }
    for extra in [&[][..], &["--save-disps", "d.npy"]] {
        let mut v = vec!["eval", "--split", "eigen-benchmark", "--weights", &weights.to_str().unwrap()];
        let (data, split) = (p(&dir.0), p(&empty));
        v.extend(["--data-path", &data, "--split-file", &split]);
        v.extend(extra);
        let out = swindepth(&v);
        let err = stderr(&out);
        assert_eq!(out.status.code(), Some(1), "{err}");
        assert!(err.contains("empty.txt") && err.contains("no frames") && !err.contains("panicked"), "{err}");
    }
}

#[test]
fn predict_names_outputs_of_images_that_share_a_stem_apart() {
    let dir = TempDir::new("stems");
    let w = world(&dir);
    let lines = swindepth::data::kitti::read_split(&w.join("splits/train_files.txt")).unwrap();
    let img = image::open(image_path(&w, &lines[0].folder, Side::Left, lines[0].frame, "png")).unwrap().to_rgb8();
    let input = dir.0.join("in");
    std::fs::create_dir_all(&input).unwrap();
    img.save(input.join("a.png")).unwrap();
    img.save(input.join("a.jpg")).unwrap();
    img.save(input.join("old_disp.png")).unwrap();
    let weights = dir.0.join("w.safetensors");
    {
        let _guard = RNG_LOCK.lock().unwrap_or_else(|e| e.into_inner());
        let config = tiny_net();
        let nets = config.init(&burn::tensor::Device::flex()).unwrap();
        swindepth::weights::save(&weights, &nets, &config).unwrap();
    }
    let out = swindepth(&["predict", "--weights", &p(&weights), "--input", &p(&input)]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(input.join("a_png_disp.png").is_file() && input.join("a_jpg_disp.png").is_file());
    assert!(String::from_utf8_lossy(&out.stdout).contains("wrote 2"));
    assert!(stderr(&out).contains("skipping 1 files named *_disp.*"), "{}", stderr(&out));
}

#[test]
fn a_run_killed_with_sigkill_resumes_to_the_uninterrupted_weights() {
    let dir = TempDir::new("sigkill");
    let w = world(&dir);
    let extra = ["--epochs", "4", "--batch-size", "2", "--checkpoint-every", "1"];
    let full = dir.0.join("full");
    let out = run_train(&train_args(&w, &full), &extra);
    assert!(out.status.success(), "{}", stderr(&out));
    let run = dir.0.join("killed");
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_swindepth"))
        .args(train_args(&w, &run))
        .args(extra)
        .stderr(std::process::Stdio::null())
        .stdout(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let start = std::time::Instant::now();
    while read_log(&run.join("log.jsonl")).map_or(0, |l| l.0.len()) < 4 {
        assert!(start.elapsed().as_secs() < 120, "training did not start");
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    child.kill().unwrap(); // SIGKILL: no handler runs
    child.wait().unwrap();
    let out = swindepth(&["train", "--resume", &p(&run)]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert_eq!(read_log(&full.join("log.jsonl")).unwrap(), read_log(&run.join("log.jsonl")).unwrap());
    let (a, b) = (tensors(&full.join("weights.safetensors")), tensors(&run.join("weights.safetensors")));
    let differ: Vec<&String> = a.keys().filter(|k| a[*k] != b[*k]).collect();
    assert!(differ.is_empty(), "{} tensors differ, e.g. {:?}", differ.len(), &differ[..differ.len().min(5)]);
}
