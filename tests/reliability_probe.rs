//! The second reliability probe (issue 23): `--overwrite` never deletes an input, options
//! checked against their domain before any work (frame ids, the pose input scale, sizes that
//! cannot fit), a panic in a loader thread, non-UTF-8 file names, `--resume` with data
//! options, a run that died before its first checkpoint, damaged logs and `state.json`,
//! non-finite poses and imported tensors, errors that name the right file, and the smaller
//! ones (stored options, a string `height`, short odometry sequences, synth's splits, sizes
//! and interruptions, the exit codes).

mod common;

use std::path::{Path, PathBuf};
use std::process::Output;

use common::TempDir;
use common::training::*;
use swindepth::train::{RunDir, TrainOptions, read_log};

fn swindepth(args: &[&str]) -> Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_swindepth")).args(args).output().expect("run swindepth")
}

fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).to_string()
}

fn p(path: &Path) -> String {
    path.to_str().unwrap().to_string()
}

/// The issue's world W: `synth --drives 2 --frames 6 --width 64 --height 32 --no-lidar`.
fn small_world(dir: &TempDir) -> PathBuf {
    let w = dir.0.join("W");
    let out = swindepth(
        &["synth", "--out", &p(&w), "--drives", "2", "--frames", "6"]
            .into_iter()
            .chain(["--width", "64", "--height", "32", "--no-lidar"])
            .collect::<Vec<_>>(),
    );
    assert!(out.status.success(), "{}", stderr(&out));
    w
}

/// The issue's TR: `train --data-path W --split-file W/splits/train_files.txt --preset demo
/// --height 32 --width 64 --batch-size 1`, one step, into `out`, with `extra`.
/// Options of `extra` replace TR's own.
fn tr(w: &Path, out: &Path, extra: &[&str]) -> Output {
    let split = w.join("splits/train_files.txt");
    let (w, split, out) = (p(w), p(&split), p(out));
    let base = [
        ("--preset", "demo"),
        ("--height", "32"),
        ("--width", "64"),
        ("--batch-size", "1"),
        ("--data-path", &w),
        ("--split-file", &split),
        ("--out", &out),
        ("--steps", "1"),
        ("--num-workers", "1"),
    ];
    let mut args = vec!["train"];
    for (k, v) in base {
        if !extra.contains(&k) {
            args.extend([k, v]);
        }
    }
    args.extend(extra);
    swindepth(&args)
}

/// Every file under `dir`, relative, sorted (what a refused command must leave as it was).
fn listing(dir: &Path) -> Vec<PathBuf> {
    fn walk(root: &Path, dir: &Path, out: &mut Vec<PathBuf>) {
        for e in std::fs::read_dir(dir).unwrap().flatten() {
            let path = e.path();
            if path.is_dir() {
                walk(root, &path, out);
            } else {
                out.push(path.strip_prefix(root).unwrap().to_path_buf());
            }
        }
    }
    let mut v = Vec::new();
    walk(dir, dir, &mut v);
    v.sort();
    v
}

fn refused(out: &Output, what: &[&str]) {
    let err = stderr(out);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(!err.contains("panicked"), "{err}");
    for w in what {
        assert!(err.contains(w), "'{w}' not in: {err}");
    }
}

#[test]
fn overwrite_never_deletes_an_input_and_removes_only_a_runs_files() {
    let dir = TempDir::new("overwrite");
    let w = small_world(&dir);
    let world = listing(&w);
    // --out is the data folder, its parent, or a folder inside it.
    refused(&tr(&w, &w, &["--overwrite"]), &["--data-path", "is the input"]);
    refused(&tr(&w, &dir.0, &["--overwrite"]), &["holds the input"]);
    refused(&tr(&w, &w.join("runs/r"), &["--overwrite"]), &["lies inside the input --data-path"]);
    assert_eq!(listing(&w), world, "the world changed");
    // A run, then a split file inside it, then fine-tuning in place.
    let run = dir.0.join("run");
    assert!(tr(&w, &run, &[]).status.success());
    let before = listing(&run);
    let inside = run.join("split.txt");
    std::fs::copy(w.join("splits/train_files.txt"), &inside).unwrap();
    refused(&tr(&w, &run, &["--split-file", &p(&inside), "--overwrite"]), &["--split-file", "holds the input"]);
    std::fs::remove_file(&inside).unwrap();
    let weights = run.join("weights.safetensors");
    refused(&tr(&w, &run, &["--overwrite", "--weights-init", &p(&weights)]), &["--weights-init", "holds the input"]);
    assert_eq!(listing(&run), before, "the run changed");
    // Inputs are checked before anything is removed: a bad split keeps the old run.
    let bad = dir.0.join("bad.txt");
    std::fs::write(&bad, "2000_01_01/2000_01_01_drive_0001_sync 0000000099 l\n").unwrap();
    refused(&tr(&w, &run, &["--split-file", &p(&bad), "--overwrite"]), &["bad.txt:1"]);
    assert_eq!(listing(&run), before, "the old run was removed before the inputs were checked");
    // A folder that holds files but no run is refused; a run's foreign files are kept.
    let notes = dir.0.join("notes");
    std::fs::create_dir_all(&notes).unwrap();
    std::fs::write(notes.join("todo.txt"), "keep").unwrap();
    refused(&tr(&w, &notes, &["--overwrite"]), &["no run", "todo.txt"]);
    assert!(notes.join("todo.txt").is_file());
    std::fs::write(run.join("todo.txt"), "keep").unwrap();
    let out = tr(&w, &run, &["--overwrite"]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(stderr(&out).contains("kept") && run.join("todo.txt").is_file(), "{}", stderr(&out));
    assert!(run.join("options.json").is_file() && run.join("checkpoints/step_00000001").is_dir());
    // pretrain: --out is its ImageNet folder.
    let imagenet = dir.0.join("imagenet");
    std::fs::create_dir_all(imagenet.join("train/a")).unwrap();
    std::fs::write(imagenet.join("train/a/x.txt"), "data").unwrap();
    let out = swindepth(&["pretrain", "--data-path", &p(&imagenet), "--out", &p(&imagenet), "--overwrite"]);
    refused(&out, &["--data-path", "is the input"]);
    assert!(imagenet.join("train/a/x.txt").is_file());
}

#[test]
fn options_out_of_their_domain_are_errors_before_any_work() {
    let dir = TempDir::new("domains");
    let w = small_world(&dir);
    let run = dir.0.join("run");
    for (extra, what) in [
        (&["--frame-ids", "0,0"][..], "--frame-ids 0,0"),
        (&["--frame-ids", "0,-1,-1"], "each offset once"),
        (&["--frame-ids", "1,0"], "the target 0 first"),
        (&["--frame-ids", "0,1000"], "at most 100"),
        (&["--pose-input-scale", "64"], "pose input scale 64"),
        (&["--pose-input-scale", "1000"], "pose input scale 1000"),
        (&["--pose-input-scale", "0"], "pose input scale 0"),
        (&["--height", "65536", "--width", "65536"], "at most 16384"),
        (&["--height", "16384", "--width", "16384", "--batch-size", "1000"], "of memory"),
    ] {
        refused(&tr(&w, &run, extra), &[what]);
        assert!(!run.join("options.json").exists(), "{extra:?} wrote a run");
    }
    // The bound is a lower bound: the paper's step fits in what this machine has, and the
    // demo's size needs little.
    let paper = swindepth::train::Preset::Paper.options(w.clone(), w.clone());
    let need = paper.net.memory_lower_bound(12, Some(3));
    assert!(need > 512 << 20 && need < 16 << 30, "{need}");
}

#[test]
fn a_panic_in_a_loader_thread_is_an_error_not_the_end_of_the_batches() {
    let batches: Vec<Vec<(usize, Option<u64>)>> = (0..4).map(|b| vec![(b, None)]).collect();
    let loader = swindepth::data::loader::Loader::spawn_with(
        |i, _| if i == 2 { panic!("sample {i} cannot be read") } else { Ok(i) },
        batches,
        2,
        1,
        |v: Vec<usize>| v,
    )
    .unwrap();
    let got: Vec<_> = loader.map(|r| r.map_err(|e| format!("{e:#}"))).collect();
    assert_eq!(got.len(), 3, "{got:?}");
    assert_eq!(got[..2], [Ok(vec![0]), Ok(vec![1])]);
    let err = got[2].as_ref().unwrap_err();
    assert!(err.contains("loader thread") && err.contains("sample 2 cannot be read"), "{err}");
}

#[test]
fn sizes_that_cannot_fit_are_refused_by_import_and_load() {
    use swindepth::model::architecture::Architecture;
    use swindepth::weights::{PretrainedFormat, PretrainedPaths};
    // The size check comes before any file is opened.
    let none = Path::new("/nonexistent.pth");
    let paths = PretrainedPaths { encoder: Some(none), pose_encoder: None };
    let dev = burn::tensor::Device::flex();
    let arch = Architecture::from_name("deit-b-unet").unwrap();
    let Err(e) = swindepth::weights::import_pretrained(PretrainedFormat::Timm, arch, &paths, 1 << 20, 640, &dev) else {
        panic!("a height of 2^20 was accepted")
    };
    let e = format!("{e:#}");
    assert!(e.contains("--height/--width") && e.contains("at most 16384"), "{e}");
    // The official encoder.pth with `height = 10**12`, and with a string height.
    let dir = TempDir::new("import-size");
    let fixture = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/official_tiny");
    let depth = fixture.join("depth.pth");
    for (name, height, what) in [
        ("huge.pth", b"\x8a\x06\x00\x10\xa5\xd4\xe8\x00".to_vec(), "'height' is 1000000000000"),
        ("string.pth", b"X\x03\x00\x00\x00192".to_vec(), "'height' is the string \"192\", not an integer"),
    ] {
        let enc = dir.0.join(name);
        patch_pth(&fixture.join("encoder.pth"), &enc, |pkl| replace_height(pkl, &height));
        let out = dir.0.join("out.safetensors");
        let o = swindepth(&["import", "--encoder", &p(&enc), "--depth", &p(&depth), "--out", &p(&out)]);
        refused(&o, &[name, what]);
        assert!(!out.exists());
    }
}

/// Rewrites a torch zip archive with its `data.pkl` changed by `f` (the fixtures are stored
/// uncompressed).
fn patch_pth(src: &Path, dst: &Path, f: impl Fn(Vec<u8>) -> Vec<u8>) {
    patch_entries(src, dst, |name, bytes| if name.ends_with("data.pkl") { f(bytes) } else { bytes })
}

fn patch_entries(src: &Path, dst: &Path, f: impl Fn(&str, Vec<u8>) -> Vec<u8>) {
    use std::io::{Read, Write};
    let mut zin = zip::ZipArchive::new(std::fs::File::open(src).unwrap()).unwrap();
    let mut zout = zip::ZipWriter::new(std::fs::File::create(dst).unwrap());
    for i in 0..zin.len() {
        let mut entry = zin.by_index(i).unwrap();
        let name = entry.name().to_string();
        let mut bytes = Vec::new();
        entry.read_to_end(&mut bytes).unwrap();
        let opts = zip::write::FileOptions::default().compression_method(zip::CompressionMethod::Stored);
        zout.start_file(name.clone(), opts).unwrap();
        zout.write_all(&f(&name, bytes)).unwrap();
    }
    zout.finish().unwrap();
}

/// The pickle with the int after the `height` key (`X height`, a memo put, `K <byte>`)
/// replaced by the opcodes `value`.
fn replace_height(pkl: Vec<u8>, value: &[u8]) -> Vec<u8> {
    let key = b"\x06\x00\x00\x00height";
    let at = pkl.windows(key.len()).position(|w| w == key).expect("a height key") + key.len();
    // `r` + 4-byte memo index (LONG_BINPUT), then BININT1 `K` + one byte.
    assert_eq!((pkl[at], pkl[at + 5]), (b'r', b'K'), "the fixture's layout");
    let mut out = pkl[..at + 5].to_vec();
    out.extend(value);
    out.extend(&pkl[at + 7..]);
    out
}

#[test]
fn non_utf8_file_names_keep_distinct_outputs() {
    use std::os::unix::ffi::OsStrExt;
    let dir = TempDir::new("non-utf8");
    let w = small_world(&dir);
    let lines = swindepth::data::kitti::read_split(&w.join("splits/train_files.txt")).unwrap();
    let img = swindepth::data::kitti::image_path(&w, &lines[0].folder, swindepth::data::kitti::Side::Left, 1, "png");
    let input = dir.0.join("in");
    std::fs::create_dir_all(&input).unwrap();
    let names: [&[u8]; 5] = [b"a\xff.png", b"b\xfe.png", b"c.png", b"c.jpg", b"c_png.jpg"];
    for n in names {
        let rgb = image::open(&img).unwrap().to_rgb8();
        let path = input.join(std::ffi::OsStr::from_bytes(n));
        let format = if n.ends_with(b"png") { image::ImageFormat::Png } else { image::ImageFormat::Jpeg };
        rgb.save_with_format(&path, format).unwrap();
    }
    let weights = dir.0.join("w.safetensors");
    save_tiny_weights(&weights);
    let out_dir = dir.0.join("out");
    let out = swindepth(&["predict", "--weights", &p(&weights), "--input", &p(&input), "--out", &p(&out_dir)]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(String::from_utf8_lossy(&out.stdout).contains("wrote 5"));
    let outputs: Vec<_> = std::fs::read_dir(&out_dir).unwrap().flatten().map(|e| e.file_name()).collect();
    assert_eq!(outputs.len(), 5, "{outputs:?}");
    for stem in [&b"a\xff"[..], b"b\xfe"] {
        let mut name = stem.to_vec();
        name.extend(b"_disp.png");
        assert!(out_dir.join(std::ffi::OsStr::from_bytes(&name)).is_file(), "{outputs:?}");
    }
}

fn save_tiny_weights(path: &Path) {
    let _guard = RNG_LOCK.lock().unwrap_or_else(|e| e.into_inner());
    let config = tiny_net();
    let nets = config.init(&burn::tensor::Device::flex()).unwrap();
    swindepth::weights::save(path, &nets, &config).unwrap();
}

#[test]
fn resume_refuses_the_data_options() {
    for extra in [&["--data-path", "/nonexistent"][..], &["--split-file", "/nonexistent.txt"]] {
        let mut v = vec!["train", "--resume", "somewhere"];
        v.extend(extra);
        let out = swindepth(&v);
        assert_eq!(out.status.code(), Some(2), "{extra:?}: {}", stderr(&out));
        assert!(stderr(&out).contains("--resume"), "{}", stderr(&out));
    }
    let out = swindepth(&["pretrain", "--resume", "somewhere", "--data-path", "/nonexistent"]);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
}

#[test]
fn a_run_that_died_before_its_first_checkpoint_resumes_from_the_start() {
    let dir = TempDir::new("no-checkpoint");
    let w = dir.0.join("world");
    tiny_world(&w);
    let opts = tiny_options(&w);
    let full = dir.0.join("full");
    train(&opts, &full, false).unwrap();
    // What a run killed during its first steps leaves: options.json, a log, no checkpoint.
    let run = dir.0.join("run");
    train(&TrainOptions { steps: Some(1), ..opts.clone() }, &run, false).unwrap();
    std::fs::remove_dir_all(run.join("checkpoints")).unwrap();
    std::fs::remove_file(run.join("weights.safetensors")).unwrap();
    let (s, messages) = train_collecting(&opts, &run, true);
    assert_eq!(s.unwrap().position.step, 6);
    assert!(messages.contains("no checkpoint yet"), "{messages}");
    assert_eq!(common::safetensors_bytes(&full.join("weights.safetensors")), {
        common::safetensors_bytes(&run.join("weights.safetensors"))
    });
    assert_eq!(read_log(&full.join("log.jsonl")).unwrap(), read_log(&run.join("log.jsonl")).unwrap());
}

#[test]
fn damaged_logs_and_state_files_are_named_or_reported() {
    let dir = TempDir::new("damaged-state");
    let w = dir.0.join("world");
    tiny_world(&w);
    let opts = TrainOptions { checkpoint_every: Some(1), keep_checkpoints: 10, ..tiny_options(&w) };
    let run = dir.0.join("run");
    train(&TrainOptions { steps: Some(3), ..opts.clone() }, &run, false).unwrap();
    // Bytes that are not UTF-8 in the log; the newest checkpoint's state.json garbage, the
    // one before it without one.
    let log = run.join("log.jsonl");
    let mut bytes = std::fs::read(&log).unwrap();
    bytes.extend(b"\xff\xfe{\"kind\": \n");
    std::fs::write(&log, &bytes).unwrap();
    let e = format!("{:#}", read_log(&log).unwrap_err());
    assert!(e.contains("log.jsonl:4") && e.contains("not a JSON record"), "{e}");
    std::fs::write(run.join("checkpoints/step_00000003/state.json"), "garbage").unwrap();
    std::fs::remove_file(run.join("checkpoints/step_00000002/state.json")).unwrap();
    let (s, messages) = train_collecting(&opts, &run, true);
    assert_eq!(s.unwrap().position.step, 6);
    for what in ["step_00000003/state.json", "step_00000002/state.json", "dropped 1 unreadable lines", "step 1)"] {
        assert!(messages.contains(what), "'{what}' not in {messages}");
    }
    assert_eq!(read_log(&log).unwrap().0.len(), 6);
    // Every state.json garbage: an error naming each, not a silent fresh start.
    for step in RunDir(run.clone()).checkpoints_newest_first().unwrap() {
        std::fs::write(step.1.join("state.json"), "{").unwrap();
    }
    let e = format!("{:#}", train(&opts, &run, true).unwrap_err());
    assert!(e.contains("every checkpoint is damaged") && e.contains("state.json"), "{e}");
}

#[test]
fn stored_options_name_their_file() {
    let dir = TempDir::new("stored-options");
    let w = small_world(&dir);
    let run = dir.0.join("run");
    assert!(tr(&w, &run, &[]).status.success());
    let path = run.join("options.json");
    let good = std::fs::read_to_string(&path).unwrap();
    let mut v: serde_json::Value = serde_json::from_str(&good).unwrap();
    v["batch_size"] = 0.into();
    std::fs::write(&path, v.to_string()).unwrap();
    let out = swindepth(&["train", "--resume", &p(&run), "--steps", "2"]);
    refused(&out, &["options.json", "--batch-size must be at least 1"]);
    // An edited network: a short error about the checkpoints and options.json.
    let mut v: serde_json::Value = serde_json::from_str(&good).unwrap();
    v["net"]["decoder"]["dcmnet"]["channels"] = 16.into();
    std::fs::write(&path, v.to_string()).unwrap();
    let out = swindepth(&["train", "--resume", &p(&run), "--steps", "2"]);
    refused(&out, &["every checkpoint is damaged", "options.json"]);
    assert!(stderr(&out).len() < 3000, "{} characters: {}", stderr(&out).len(), stderr(&out));
}

#[test]
fn non_finite_poses_are_refused_before_training() {
    let dir = TempDir::new("nan-poses");
    let w = dir.0.join("world");
    tiny_world(&w);
    let poses = w.join(swindepth::synth::drive_folder(0)).join("poses.txt");
    let text = std::fs::read_to_string(&poses).unwrap();
    let mut lines: Vec<String> = text.lines().map(String::from).collect();
    let mut numbers: Vec<&str> = lines[2].split_whitespace().collect();
    numbers[3] = "nan";
    lines[2] = numbers.join(" ");
    std::fs::write(&poses, lines.join("\n") + "\n").unwrap();
    let mut opts = tiny_options(&w);
    opts.objective.motion = swindepth::loss::velocity::Motion::Poses;
    let run = dir.0.join("run");
    let e = format!("{:#}", train(&opts, &run, false).unwrap_err());
    assert!(e.contains("poses.txt:3") && e.contains("not finite"), "{e}");
    assert!(!run.join("log.jsonl").exists() || read_log(&run.join("log.jsonl")).unwrap().0.is_empty());
}

/// A KITTI odometry folder (`sequences/09/image_2`, `poses/09.txt`) of `n` frames of the
/// world's first drive, with its poses.
fn odometry(dir: &TempDir, w: &Path, n: usize) -> PathBuf {
    let root = dir.0.join("odometry");
    let images = root.join("sequences/09/image_2");
    std::fs::create_dir_all(&images).unwrap();
    std::fs::create_dir_all(root.join("poses")).unwrap();
    let drive = swindepth::synth::drive_folder(0);
    for i in 0..n {
        let src = swindepth::data::kitti::image_path(w, &drive, swindepth::data::kitti::Side::Left, i as u32, "png");
        std::fs::copy(src, images.join(format!("{i:06}.png"))).unwrap();
    }
    let text = std::fs::read_to_string(w.join(&drive).join("poses.txt")).unwrap();
    let kept: Vec<&str> = text.lines().take(n).collect();
    std::fs::write(root.join("poses/09.txt"), kept.join("\n") + "\n").unwrap();
    root
}

#[test]
fn eval_pose_refuses_non_finite_or_too_few_poses() {
    let dir = TempDir::new("eval-pose");
    let w = dir.0.join("world");
    tiny_world(&w);
    let weights = dir.0.join("w.safetensors");
    save_tiny_weights(&weights);
    let root = odometry(&dir, &w, 6);
    let run = |root: &Path| {
        swindepth(&["eval-pose", "--data-path", &p(root), "--sequence", "9", "--weights", &p(&weights), "--png"])
    };
    let out = run(&root);
    assert!(out.status.success(), "{}", stderr(&out));
    let gt = root.join("poses/09.txt");
    let text = std::fs::read_to_string(&gt).unwrap();
    std::fs::write(&gt, text.replacen(text.split_whitespace().nth(3).unwrap(), "NaN", 1)).unwrap();
    refused(&run(&root), &["09.txt:1", "not finite"]);
    let kept: Vec<&str> = text.lines().take(3).collect();
    std::fs::write(&gt, kept.join("\n") + "\n").unwrap();
    refused(&run(&root), &["09.txt", "3 poses", "5-frame snippet"]);
    // A frame missing from the sequence is named before the network runs.
    std::fs::write(&gt, text).unwrap();
    std::fs::remove_file(root.join("sequences/09/image_2/000004.png")).unwrap();
    refused(&run(&root), &["000004.png", "missing"]);
}

#[test]
fn non_finite_weights_are_refused_by_import_and_predict() {
    let dir = TempDir::new("nan-weights-import");
    let fixture = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/official_tiny");
    // Every float of the encoder's first tensor storage NaN.
    let enc = dir.0.join("encoder_nan.pth");
    patch_entries(&fixture.join("encoder.pth"), &enc, |name, bytes| {
        if name.ends_with("data/0") { f32::NAN.to_le_bytes().repeat(bytes.len() / 4) } else { bytes }
    });
    let out = dir.0.join("x.safetensors");
    let depth = fixture.join("depth.pth");
    let o = swindepth(&["import", "--encoder", &p(&enc), "--depth", &p(&depth), "--out", &p(&out)]);
    refused(&o, &["encoder_nan.pth", "non-finite"]);
    assert!(!out.exists());
    // One of our checkpoints with a NaN in a tensor.
    let weights = dir.0.join("w.safetensors");
    save_tiny_weights(&weights);
    let mut bytes = std::fs::read(&weights).unwrap();
    let len = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let at = bytes.len() - 4; // the last float of the last tensor
    assert!(at > 8 + len);
    bytes[at..].copy_from_slice(&f32::NAN.to_le_bytes());
    std::fs::write(&weights, &bytes).unwrap();
    let img = dir.0.join("img.png");
    image::RgbImage::new(96, 64).save(&img).unwrap();
    let o = swindepth(&["predict", "--weights", &p(&weights), "--input", &p(&img), "--save-npy"]);
    refused(&o, &["w.safetensors", "non-finite"]);
    assert!(!dir.0.join("img_disp.png").exists() && !dir.0.join("img_disp.npy").exists());
}

#[test]
fn a_bad_decoder_tensor_names_the_decoder_file() {
    let fixture = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/official_tiny");
    let (enc, dep) = (fixture.join("encoder.pth"), fixture.join("depth_f16_badshape.pth"));
    let paths = swindepth::weights::ImportPaths { encoder: &enc, depth: &dep, pose_encoder: None, pose: None };
    let opts = swindepth::weights::ImportOptions::default();
    let dev = burn::tensor::Device::flex();
    let Err(e) = swindepth::weights::import(swindepth::weights::ImportFormat::Official, &paths, &opts, &dev) else {
        panic!("the bad decoder was imported")
    };
    let e = format!("{e:#}");
    assert!(e.starts_with(&format!("{}: tensor 'last_layer.2.weight' has shape", dep.display())), "{e}");
    assert!(!e.contains("encoder.pth"), "{e}");
}

#[test]
fn synth_splits_sizes_and_interruptions() {
    use swindepth::synth::{SynthOptions, generate, splits};
    // Two drives of six frames: a validation frame that training reads.
    let dir = TempDir::new("synth-probe");
    let w = small_world(&dir);
    let val = swindepth::data::kitti::read_split(&w.join("splits/val_files.txt")).unwrap();
    assert_eq!(val.len(), 1);
    let run = dir.0.join("run");
    let out = tr(&w, &run, &["--val-split-file", &p(&w.join("splits/val_files.txt"))]);
    assert!(out.status.success(), "{}", stderr(&out));
    // Two drives of three frames: no validation frame, no empty file, said.
    let o = SynthOptions { drives: 2, frames: 3, width: 32, height: 16, lidar: false, ..Default::default() };
    assert!(splits(&o).1.is_empty());
    let tiny = dir.0.join("tiny");
    let out = swindepth(&["synth", "--out", &p(&tiny), "--drives", "2", "--frames", "3", "--no-lidar"]);
    assert!(out.status.success() && stderr(&out).contains("no frame for validation"), "{}", stderr(&out));
    assert!(!tiny.join("splits/val_files.txt").exists() && tiny.join("splits/train_files.txt").is_file());
    // Absurd sizes are refused before anything is written.
    let big = dir.0.join("big");
    for (args, what) in [
        (&["--drives", "100000", "--frames", "100000"][..], "at most 9999 drives"),
        (&["--drives", "9999", "--frames", "100000", "--width", "4096", "--height", "4096"], "on disk"),
    ] {
        let mut v = vec!["synth", "--out", big.to_str().unwrap()];
        v.extend(args);
        refused(&swindepth(&v), &[what]);
        assert!(!big.exists());
    }
    // Into a folder that holds anything: refused, nothing touched.
    refused(&swindepth(&["synth", "--out", &p(&w), "--drives", "2", "--frames", "3"]), &["not empty"]);
    // Interrupted (a write fails in the second drive): no world, no partial folder left.
    let cut = dir.0.join("cut");
    let staging = dir.0.join(".cut.partial");
    let obstacle = staging.join(swindepth::synth::drive_folder(1));
    let done = std::sync::atomic::AtomicBool::new(false);
    let e = generate(&cut, &o, &|| {
        if !done.swap(true, std::sync::atomic::Ordering::SeqCst) {
            std::fs::create_dir_all(obstacle.parent().unwrap()).unwrap();
            std::fs::write(&obstacle, b"in the way").unwrap();
        }
    })
    .unwrap_err();
    assert!(format!("{e:#}").contains("drive_0002"), "{e:#}");
    assert!(!cut.exists() && !staging.exists());
    generate(&cut, &o, &|| {}).unwrap();
    assert!(cut.join("splits/test_files.txt").is_file() && !staging.exists());
}

#[test]
fn exit_codes_are_the_readmes() {
    // 2: the command line does not parse (an unknown option, a value of the wrong type).
    for args in [&["synth", "--out", "x", "--bogus"][..], &["synth", "--out", "x", "--drives", "many"], &["train"]] {
        assert_eq!(swindepth(args).status.code(), Some(2), "{args:?}");
    }
    // 1: a value that parses but is out of its domain, or a failure at run time.
    let dir = TempDir::new("exit-codes");
    let x = p(&dir.0.join("x"));
    for args in [
        &["synth", "--out", &x, "--drives", "1"][..],
        &["predict", "--weights", "/nonexistent.safetensors", "--input", "/nonexistent.png"],
        &["train", "--data-path", "/nonexistent", "--split-file", "/nonexistent.txt", "--out", &x],
    ] {
        let out = swindepth(args);
        assert_eq!(out.status.code(), Some(1), "{args:?}: {}", stderr(&out));
        assert!(stderr(&out).starts_with("error: "), "{args:?}: {}", stderr(&out));
    }
}
