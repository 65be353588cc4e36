//! The third reliability probe (issue 34): outputs that would overwrite their inputs, videos
//! read as ffmpeg presents them (the first track, edit lists, display rotation, profiles the
//! built-in decoder does not read), sequences (dangling links, a run folder inside them, the
//! validation depth's size, paths that are not UTF-8, a refused run's folder, a changed clip
//! on resume), options checked before any work, and the depth range a model was trained with.
//!
//! Making the test videos needs the `ffmpeg` executable (CI installs Debian's `ffmpeg`);
//! without it those tests say so and pass.

mod common;

use std::path::{Path, PathBuf};
use std::process::Output;

use common::TempDir;
use common::training::*;

fn swindepth(args: &[&std::ffi::OsStr]) -> Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_swindepth")).args(args).output().expect("run swindepth")
}

/// `swindepth` with string arguments.
fn run(args: &[&str]) -> Output {
    let v: Vec<&std::ffi::OsStr> = args.iter().map(std::ffi::OsStr::new).collect();
    swindepth(&v)
}

fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).to_string()
}

fn p(path: &Path) -> String {
    path.to_str().unwrap().to_string()
}

/// A refusal: exit code 1, no panic, each of `what` in the message.
fn refused(out: &Output, what: &[&str]) {
    let err = stderr(out);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(!err.contains("panicked"), "{err}");
    for w in what {
        assert!(err.contains(w), "'{w}' not in: {err}");
    }
}

fn have_ffmpeg() -> bool {
    let ok = std::process::Command::new("ffmpeg").arg("-version").output().is_ok_and(|o| o.status.success());
    if !ok {
        eprintln!("skipped: no `ffmpeg` executable to make the test videos (apt-get install ffmpeg)");
    }
    ok
}

/// `ffmpeg -v error -y ARGS`, asserting success.
fn ffmpeg(args: &[&str]) {
    let o = std::process::Command::new("ffmpeg").args(["-v", "error", "-y"]).args(args).output().unwrap();
    assert!(o.status.success(), "ffmpeg {args:?}: {}", String::from_utf8_lossy(&o.stderr));
}

/// ffmpeg's own decoding of `path`: its frames as RGB bytes of `w x h` each (rotation and
/// edit list applied, as players show them).
fn ffmpeg_frames(path: &Path, w: usize, h: usize) -> Vec<Vec<u8>> {
    let o = std::process::Command::new("ffmpeg")
        .args(["-v", "error", "-i"])
        .arg(path)
        .args(["-map", "0:v:0", "-f", "rawvideo", "-pix_fmt", "rgb24", "-"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(o.stdout.len() % (w * h * 3), 0, "ffmpeg's frames are not {w}x{h}");
    o.stdout.chunks(w * h * 3).map(<[u8]>::to_vec).collect()
}

/// Our decoding of `path`: its frames (RGB bytes), their times, and what it reports.
fn our_frames(path: &Path) -> (Vec<image::RgbImage>, Vec<f64>, swindepth::data::video::VideoInfo) {
    let (mut frames, mut times) = (Vec::new(), Vec::new());
    let info = swindepth::data::video::decode(path, &mut |i, t, img| {
        assert_eq!(i, frames.len());
        frames.push(img);
        times.push(t);
        Ok(())
    })
    .unwrap();
    (frames, times, info)
}

fn mean_abs_diff(a: &[u8], b: &[u8]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.iter().zip(b).map(|(x, y)| (*x as f64 - *y as f64).abs()).sum::<f64>() / a.len() as f64
}

/// A 2-second 30 fps H.264 High clip of ffmpeg's moving test pattern (each frame differs).
fn test_clip(path: &Path, size: &str) {
    let src = format!("testsrc=size={size}:rate=30");
    ffmpeg(&["-f", "lavfi", "-i", &src, "-t", "2", "-c:v", "libx264", "-pix_fmt", "yuv420p", "-crf", "10", &p(path)]);
}

/// Asserts that our frames are ffmpeg's, frame for frame (the two decoders' colour
/// conversions differ by a grey level or two; a neighbouring frame differs by far more).
fn assert_same_frames(path: &Path) -> swindepth::data::video::VideoInfo {
    let (ours, _, info) = our_frames(path);
    let theirs = ffmpeg_frames(path, info.width, info.height);
    assert_eq!(ours.len(), theirs.len(), "{}: frames presented", path.display());
    assert_eq!(info.frames, theirs.len());
    for (i, (a, b)) in ours.iter().zip(&theirs).enumerate() {
        assert_eq!((a.width() as usize, a.height() as usize), (info.width, info.height));
        let d = mean_abs_diff(a.as_raw(), b);
        assert!(d < 4.0, "{}: frame {i} differs from ffmpeg's by {d:.2} grey levels", path.display());
        if i + 1 < theirs.len() {
            let next = mean_abs_diff(a.as_raw(), &theirs[i + 1]);
            assert!(next > d, "{}: frame {i} is closer to ffmpeg's next frame ({next:.2} <= {d:.2})", path.display());
        }
    }
    info
}

#[test]
fn outputs_onto_inputs_are_refused_before_anything_is_written() {
    let dir = TempDir::new("third-outputs");
    let d = &dir.0;
    let file = |name: &str, text: &str| {
        let f = d.join(name);
        std::fs::create_dir_all(f.parent().unwrap()).unwrap();
        std::fs::write(&f, text).unwrap();
        f
    };
    let gt = file("gt_depths.npz", "ground truth");
    let disps = file("disps.npy", "disparities");
    let weights = file("weights.safetensors", "weights");
    let split = file("splits/test_files.txt", "2000_01_01/2000_01_01_drive_0001_sync 0000000001 l\n");
    let data = d.join("data");
    let image = file("data/2000_01_01/2000_01_01_drive_0001_sync/image_02/data/0000000001.png", "image");
    let poses = file("odometry/poses/00.txt", "poses");
    let all = [&gt, &disps, &weights, &split, &image, &poses];
    let before: Vec<Vec<u8>> = all.iter().map(|f| std::fs::read(f).unwrap()).collect();
    let eval = ["eval", "--split", "eigen"];
    let cases: Vec<(Vec<String>, [&str; 2])> = vec![
        (vec!["--gt", &p(&gt), "--disps", &p(&disps), "--json", &p(&gt)], ["--json", "--gt"]),
        (vec!["--gt", &p(&gt), "--disps", &p(&disps), "--json", &p(&disps)], ["--json", "--disps"]),
        (
            vec!["--gt", &p(&gt), "--weights", &p(&weights), "--data-path", &p(&data), "--split-file", &p(&split)]
                .into_iter()
                .chain(["--save-disps", &p(&gt)])
                .collect(),
            ["--save-disps", "--gt"],
        ),
        (
            vec!["--weights", &p(&weights), "--data-path", &p(&data), "--split-file", &p(&split)]
                .into_iter()
                .chain(["--save-disps", &p(&split)])
                .collect(),
            ["--save-disps", "--split-file"],
        ),
        (
            vec!["--weights", &p(&weights), "--data-path", &p(&data), "--split-file", &p(&split)]
                .into_iter()
                .chain(["--save-disps", &p(&image)])
                .collect(),
            ["--save-disps", "lies inside the input --data-path"],
        ),
        (
            vec!["--weights", &p(&weights), "--data-path", &p(&data), "--split-file", &p(&split)]
                .into_iter()
                .chain(["--json", &p(&weights)])
                .collect(),
            ["--json", "--weights"],
        ),
    ]
    .into_iter()
    .map(|(v, w)| (v.into_iter().map(String::from).collect(), w))
    .collect();
    for (args, what) in &cases {
        let mut v: Vec<&str> = eval.to_vec();
        v.extend(args.iter().map(String::as_str));
        refused(&run(&v), what);
    }
    // A path through `..` is the same file.
    let dotted = d.join("splits/../gt_depths.npz");
    refused(&run(&[&eval[..], &["--gt", &p(&gt), "--disps", &p(&disps), "--json", &p(&dotted)]].concat()), &["--gt"]);
    // Two outputs onto one file.
    let out = d.join("out.npy");
    let both = ["--save-disps", &p(&out), "--json", &p(&out)];
    let base = ["--weights", &p(&weights), "--data-path", &p(&data), "--split-file", &p(&split)];
    refused(&run(&[&eval[..], &base, &both].concat()), &["--save-disps and --json are one file"]);
    assert!(!out.exists());
    // eval-pose onto its own ground truth, export-gt onto its split, import onto its input.
    let odometry = d.join("odometry");
    let pose = ["eval-pose", "--data-path", &p(&odometry), "--sequence", "0", "--weights", &p(&weights)];
    refused(&run(&[&pose[..], &["--json", &p(&poses)]].concat()), &["--json", "lies inside the input --data-path"]);
    let export = ["export-gt", "--data-path", &p(&data), "--split", "eigen", "--split-file", &p(&split)];
    refused(&run(&[&export[..], &["--out", &p(&split)]].concat()), &["--out", "is the input --split-file"]);
    refused(&run(&["import", "--encoder", &p(&weights), "--depth", &p(&disps), "--out", &p(&disps)]), &["--depth"]);
    for (f, b) in all.iter().zip(&before) {
        assert_eq!(&std::fs::read(f).unwrap(), b, "{} changed", f.display());
    }
}

#[test]
fn options_are_checked_before_any_work() {
    let dir = TempDir::new("third-options");
    refused(&run(&["bench", "--model", "demo", "--forward-batch", "0"]), &["--forward-batch must be at least 1"]);
    refused(&run(&["bench", "--model", "demo", "--iterations", "0", "--batch", "0"]), &["--iterations"]);
    // A batch no machine holds: refused before anything is allocated (it was killed by the
    // kernel's out-of-memory killer).
    let huge = ["bench", "--model", "demo", "--batch", "0", "--height", "64", "--width", "64"];
    refused(&run(&[&huge[..], &["--forward-batch", "10000000"]].concat()), &["--forward-batch", "of memory"]);
    // predict --ply with a camera that cannot be: refused once, before the network ran.
    let weights = dir.0.join("w.safetensors");
    {
        let config = tiny_net();
        let nets = config.init(&burn::tensor::Device::flex()).unwrap();
        swindepth::weights::save(&weights, &nets, &config).unwrap();
    }
    let images = dir.0.join("images");
    std::fs::create_dir_all(&images).unwrap();
    for name in ["a.png", "b.png"] {
        image::RgbImage::from_pixel(64, 32, image::Rgb([90, 120, 150])).save(images.join(name)).unwrap();
    }
    let out = dir.0.join("out");
    let predict = ["predict", "--weights", &p(&weights), "--input", &p(&images), "--out", &p(&out), "--ply"];
    let o = run(&[&predict[..], &["--intrinsics", "0", "0", "0", "0"]].concat());
    refused(&o, &["focal lengths must be positive"]);
    assert_eq!(stderr(&o).matches("error").count(), 1, "{}", stderr(&o));
    let o = run(&[&predict[..], &["--intrinsics", "30", "30", "900", "16"]].concat());
    refused(&o, &["principal point (900, 16) lies outside the 64x32 frame", "a.png"]);
    assert!(!out.exists() || std::fs::read_dir(&out).unwrap().next().is_none(), "outputs written");
    let o = run(&[&predict[..], &["--intrinsics", "30", "30", "32", "16"]].concat());
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(out.join("a.ply").is_file() && out.join("b_disp.png").is_file());
}

#[test]
fn the_depth_range_a_model_was_trained_with_decodes_its_disparities() {
    use swindepth::predict::Predictor;
    let dir = TempDir::new("third-range");
    let w = dir.0.join("W");
    let synth = ["synth", "--out", &p(&w), "--drives", "2", "--frames", "6", "--width", "64", "--height", "32"];
    let o = run(&[&synth[..], &["--no-lidar"]].concat());
    assert!(o.status.success(), "{}", stderr(&o));
    let runs = dir.0.join("run");
    let split = w.join("splits/train_files.txt");
    let train = ["train", "--preset", "demo", "--height", "32", "--width", "64", "--batch-size", "1", "--steps", "1"];
    let data = ["--data-path", &p(&w), "--split-file", &p(&split), "--out", &p(&runs), "--feature-metric", "0"];
    let o = run(&[&train[..], &data, &["--min-depth", "1", "--max-depth", "50"]].concat());
    assert!(o.status.success(), "{}", stderr(&o));
    let weights = runs.join("weights.safetensors");
    assert_eq!(swindepth::weights::read_depth_range(&weights).unwrap(), (1.0, 50.0));
    let device = burn::tensor::Device::flex();
    let predictor = Predictor::load(&weights, &device).unwrap();
    assert_eq!(predictor.depth_range, (1.0, 50.0));
    let disp = swindepth::map::Map::new(1, 3, vec![0.0, 0.5, 1.0]);
    let depth = predictor.depth(&disp).data;
    let expect = |d: f32| 1.0 / (1.0 / 50.0 + (1.0 - 1.0 / 50.0) * d);
    for (got, d) in depth.iter().zip([0.0, 0.5, 1.0]) {
        assert!((got - expect(d)).abs() < 1e-4 * expect(d), "depth {got} for disparity {d}, expected {}", expect(d));
    }
    // Weights without the range (older ones, imports) decode with 0.1 to 100.
    let old = dir.0.join("old.safetensors");
    let (config, nets) = swindepth::weights::load(&weights, &device).unwrap();
    swindepth::weights::save(&old, &nets, &config).unwrap();
    assert_eq!(Predictor::load(&old, &device).unwrap().depth_range, (0.1, 100.0));
    assert!((Predictor::load(&old, &device).unwrap().depth(&disp).data[0] - 100.0).abs() < 1e-2);
}

#[test]
fn videos_are_read_as_ffmpeg_presents_them() {
    if !have_ffmpeg() {
        return;
    }
    let dir = TempDir::new("third-video");
    let (src, big) = (dir.0.join("src.mp4"), dir.0.join("big.mp4"));
    test_clip(&src, "64x48");
    test_clip(&big, "96x64");
    let info = assert_same_frames(&src);
    assert_eq!((info.frames, info.trimmed, info.rotation, info.ignored_tracks), (60, 0, 0, 0));
    // Two video tracks: always the first, and said.
    let two = dir.0.join("two.mp4");
    ffmpeg(&["-i", &p(&src), "-i", &p(&big), "-map", "0:v", "-map", "1:v", "-c", "copy", &p(&two)]);
    for _ in 0..4 {
        let (frames, _, info) = our_frames(&two);
        assert_eq!((info.width, info.height, frames.len(), info.ignored_tracks), (64, 48, 60, 1));
    }
    assert!(info_notes(&two).iter().any(|n| n.contains("1 other video track(s) ignored")));
    // An edit list (a stream copy cut at 1.55 s): the presented frames only, timed from the cut.
    let trim = dir.0.join("trim.mp4");
    ffmpeg(&["-ss", "1.55", "-i", &p(&src), "-c", "copy", &p(&trim)]);
    let info = assert_same_frames(&trim);
    assert!(info.frames < 20 && info.trimmed == 60 - info.frames, "{info:?}");
    let (_, times, _) = our_frames(&trim);
    assert!(times[0].abs() < 1e-9 && (times[1] - 1.0 / 30.0).abs() < 1e-6, "{times:?}");
    assert!(info_notes(&trim).iter().any(|n| n.contains("edit list presents")));
    // A display matrix: turned upright as ffmpeg shows it, the size swapped.
    let rot = dir.0.join("rot.mp4");
    ffmpeg(&["-i", &p(&src), "-c", "copy", "-metadata:s:v:0", "rotate=90", &p(&rot)]);
    let info = assert_same_frames(&rot);
    assert_eq!((info.width, info.height), (48, 64));
    assert!(info.rotation == 90 || info.rotation == 270, "{info:?}");
    assert!(info_notes(&rot).iter().any(|n| n.contains("display matrix") && n.contains("as shown")));
    // Profiles OpenH264 does not decode go to ffmpeg.
    for (name, pix) in [("h10.mp4", "yuv420p10le"), ("h444.mp4", "yuv444p")] {
        let f = dir.0.join(name);
        let lavfi = "testsrc=size=64x48:rate=30";
        ffmpeg(&["-f", "lavfi", "-i", lavfi, "-t", "1", "-c:v", "libx264", "-pix_fmt", pix, &p(&f)]);
        let info = assert_same_frames(&f);
        assert_eq!(info.frames, 30);
    }
    // The rotated clip through `predict`: its frames as shown.
    let weights = dir.0.join("w.safetensors");
    {
        let config = tiny_net();
        let nets = config.init(&burn::tensor::Device::flex()).unwrap();
        swindepth::weights::save(&weights, &nets, &config).unwrap();
    }
    let out = dir.0.join("out");
    let o = run(&["predict", "--weights", &p(&weights), "--input", &p(&rot), "--out", &p(&out)]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("display matrix"), "{}", stderr(&o));
    assert_eq!(image::image_dimensions(out.join("rot_000000_disp.png")).unwrap(), (48, 64));
}

fn info_notes(path: &Path) -> Vec<String> {
    our_frames(path).2.notes(path)
}

/// The tiny world's first drive (9 frames at 96x64) as a folder of frames `DIR/NAME/`.
fn frame_folder(w: &Path, dir: &Path, name: &str, frames: u32) -> PathBuf {
    let out = dir.join(name);
    std::fs::create_dir_all(&out).unwrap();
    let drive = swindepth::synth::drive_folder(0);
    for f in 0..frames {
        let src = swindepth::data::kitti::image_path(w, &drive, swindepth::data::kitti::Side::Left, f, "png");
        std::fs::copy(src, out.join(format!("{f:06}.png"))).unwrap();
    }
    out
}

/// `train --sequences SEQS --out OUT` on the demo preset at 64x96, batch 2, with `extra`.
fn train_seq(seqs: &Path, out: &Path, extra: &[&str]) -> Output {
    let mut args = vec![std::ffi::OsString::from("train"), "--sequences".into(), seqs.into(), "--out".into()];
    args.push(out.into());
    let fixed = ["--preset", "demo", "--height", "64", "--batch-size", "2", "--num-workers", "1"];
    args.extend(fixed.iter().chain(&["--feature-metric", "0", "--fov", "60"]).map(std::ffi::OsString::from));
    args.extend(extra.iter().map(std::ffi::OsString::from));
    let v: Vec<&std::ffi::OsStr> = args.iter().map(|a| a.as_os_str()).collect();
    swindepth(&v)
}

#[test]
fn sequences_refuse_what_would_train_on_the_wrong_frames() {
    let dir = TempDir::new("third-seq");
    let w = dir.0.join("world");
    tiny_world(&w);
    let seqs = dir.0.join("seqs");
    let frames = frame_folder(&w, &seqs, "a", 9);
    // A dangling frame link: an error naming it, not a gap.
    let link = frames.join("000004b.png");
    std::os::unix::fs::symlink(dir.0.join("nowhere.png"), &link).unwrap();
    let run_dir = dir.0.join("r1");
    refused(&train_seq(&seqs, &run_dir, &["--steps", "1"]), &["000004b.png", "symbolic link to nothing"]);
    assert!(!run_dir.exists(), "a refused run left its folder");
    std::fs::remove_file(&link).unwrap();
    let clip = seqs.join("gone.mp4");
    std::os::unix::fs::symlink(dir.0.join("nowhere.mp4"), &clip).unwrap();
    refused(&train_seq(&seqs, &run_dir, &["--steps", "1"]), &["gone.mp4", "symbolic link to nothing"]);
    std::fs::remove_file(&clip).unwrap();
    // A run folder inside the sequences, with or without --overwrite.
    for extra in [&["--steps", "1"][..], &["--steps", "1", "--overwrite"]] {
        refused(&train_seq(&seqs, &seqs.join("run"), extra), &["--out", "lies inside the input --sequences"]);
        assert!(!seqs.join("run").exists());
    }
    // --val-sequences that are --sequences.
    refused(&train_seq(&seqs, &run_dir, &["--steps", "1", "--val-sequences", &p(&seqs)]), &["--val-sequences"]);
    // Too few frames: refused, and no folder (nor lock) left behind; an empty folder stays empty.
    let short = dir.0.join("short");
    frame_folder(&w, &short, "s", 2);
    refused(&train_seq(&short, &run_dir, &["--steps", "1"]), &["fewer than the 3"]);
    assert!(!run_dir.exists(), "a refused run left its folder");
    std::fs::create_dir_all(&run_dir).unwrap();
    refused(&train_seq(&short, &run_dir, &["--steps", "1"]), &["fewer than the 3"]);
    assert!(std::fs::read_dir(&run_dir).unwrap().next().is_none(), "a refused run left its lock");
    // A validation depth map of another size: refused before the first step.
    let val = dir.0.join("val");
    let v = frame_folder(&w, &val, "v", 9);
    std::fs::create_dir_all(v.join("depth")).unwrap();
    swindepth::io::save_u16_png(&v.join("depth/000003.png"), 32, 16, &vec![2560u16; 32 * 16]).unwrap();
    let r2 = dir.0.join("r2");
    refused(&train_seq(&seqs, &r2, &["--steps", "1", "--val-sequences", &p(&val)]), &["000003.png is 32x16"]);
    assert!(!r2.join("checkpoints").exists());
    // One whose middle is damaged (its header and end marker whole): found by the validation
    // after the first epoch, which still leaves the epoch's checkpoint.
    let good: Vec<u16> = (0..96 * 64).map(|i| 2560 + (i * 7919 % 5000) as u16).collect();
    swindepth::io::save_u16_png(&v.join("depth/000003.png"), 96, 64, &good).unwrap();
    let mut bytes = std::fs::read(v.join("depth/000003.png")).unwrap();
    let mid = bytes.len() / 2;
    for b in &mut bytes[mid - 40..mid + 40] {
        *b ^= 0x5a;
    }
    std::fs::write(v.join("depth/000003.png"), bytes).unwrap();
    let o = train_seq(&seqs, &r2, &["--epochs", "1", "--val-sequences", &p(&val)]);
    refused(&o, &["validation after epoch 0 failed", "checkpoint"]);
    assert!(r2.join("checkpoints").read_dir().unwrap().next().is_some(), "no checkpoint: {}", stderr(&o));
}

#[test]
fn a_sequence_path_that_is_not_utf8_trains_and_a_changed_clip_stops_a_resume() {
    use std::os::unix::ffi::OsStrExt;
    let dir = TempDir::new("third-seq-utf8");
    let w = dir.0.join("world");
    tiny_world(&w);
    let seqs = dir.0.join(std::ffi::OsStr::from_bytes(b"seq\xff\xfe"));
    frame_folder(&w, &seqs, "a", 9);
    let r = dir.0.join("r");
    let o = train_seq(&seqs, &r, &["--steps", "1"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let opts = swindepth::train::RunDir(r.clone()).read_options().unwrap();
    assert_eq!(opts.sequences.as_ref().unwrap().dir, seqs);
    let o = swindepth(&["train".as_ref(), "--resume".as_ref(), r.as_os_str(), "--steps".as_ref(), "2".as_ref()]);
    assert!(o.status.success(), "{}", stderr(&o));
    // The clip loses frames: the resume is refused, naming it.
    for f in 5..9 {
        std::fs::remove_file(seqs.join(format!("a/{f:06}.png"))).unwrap();
    }
    let o = swindepth(&["train".as_ref(), "--resume".as_ref(), r.as_os_str(), "--steps".as_ref(), "3".as_ref()]);
    refused(&o, &["sequence a changed since the run started", "frames kept 5 now"]);
}
