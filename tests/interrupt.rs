//! SIGTERM in every phase of the long commands (issue 40): `train` while it decodes its
//! videos, `synth`, `predict` on a long video, `eval` and `export-gt` on long splits. Each is
//! started on a workload long enough, signalled after it began, and must exit within 2
//! seconds with exit code 1 and the signal named, leaving nothing a rerun trips over.
//!
//! Making the long video needs the `ffmpeg` executable (CI installs Debian's `ffmpeg`);
//! without it those tests say so and pass.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use common::TempDir;
use common::training::*;

fn have_ffmpeg() -> bool {
    let ok = Command::new("ffmpeg").arg("-version").output().is_ok_and(|o| o.status.success());
    if !ok {
        eprintln!("skipped: no `ffmpeg` executable to make the test video (apt-get install ffmpeg)");
    }
    ok
}

fn start(args: &[&std::ffi::OsStr]) -> Child {
    Command::new(env!("CARGO_BIN_EXE_swindepth"))
        .args(args)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start swindepth")
}

/// Waits until `ready` holds (the command is at work), sends SIGTERM, and asserts that the
/// process exits within 2 seconds with code 1, naming the signal. Returns its stderr.
fn interrupt(mut child: Child, what: &str, ready: &dyn Fn() -> bool) -> String {
    let begun = Instant::now();
    while !ready() {
        assert!(child.try_wait().unwrap().is_none(), "{what} ended before it was signalled");
        assert!(begun.elapsed() < Duration::from_secs(60), "{what} never began");
        std::thread::sleep(Duration::from_millis(50));
    }
    // At work a moment longer, then the shell's built-in kill (no other program needed).
    std::thread::sleep(Duration::from_millis(500));
    assert!(child.try_wait().unwrap().is_none(), "{what} ended before it was signalled: make its workload longer");
    let sent = Instant::now();
    let kill = Command::new("sh").args(["-c", &format!("kill -TERM {}", child.id())]).status().unwrap();
    assert!(kill.success());
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        assert!(sent.elapsed() < Duration::from_secs(10), "{what}: still running 10 s after SIGTERM");
        std::thread::sleep(Duration::from_millis(20));
    };
    let took = sent.elapsed();
    let mut err = String::new();
    std::io::Read::read_to_string(&mut child.stderr.take().unwrap(), &mut err).unwrap();
    assert!(took < Duration::from_secs(2), "{what}: {took:?} from SIGTERM to exit: {err}");
    assert_eq!(status.code(), Some(1), "{what}: {err}");
    assert!(err.contains("stop requested by SIGTERM"), "{what}: {err}");
    assert!(!err.contains("panicked"), "{what}: {err}");
    err
}

/// Every file under `dir` (recursively), for what a command left.
fn files(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).into_iter().flatten().flatten() {
            if e.path().is_dir() {
                stack.push(e.path());
            } else {
                out.push(e.path());
            }
        }
    }
    out
}

/// A 60-second 640x360 clip at 30 fps (1800 frames; decoding it takes several seconds).
fn long_video(path: &Path) {
    let o = Command::new("ffmpeg")
        .args(["-v", "error", "-y", "-f", "lavfi", "-i", "testsrc=size=640x360:rate=30", "-t", "60"])
        .args(["-c:v", "libx264", "-preset", "ultrafast", "-pix_fmt", "yuv420p"])
        .arg(path)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

fn tiny_weights(path: &Path) {
    let config = tiny_net();
    let nets = config.init(&burn::tensor::Device::flex()).unwrap();
    swindepth::weights::save(path, &nets, &config).unwrap();
}

#[test]
fn train_and_predict_stop_while_they_decode_a_long_video() {
    if !have_ffmpeg() {
        return;
    }
    let dir = TempDir::new("interrupt-video");
    let seqs = dir.0.join("seqs");
    std::fs::create_dir_all(&seqs).unwrap();
    let video = seqs.join("long.mp4");
    long_video(&video);
    // train: the run folder made for the lock is removed again (no options yet), so the
    // same command starts again without --overwrite.
    let run = dir.0.join("run");
    let args: Vec<std::ffi::OsString> = ["train", "--preset", "demo", "--height", "64", "--fov", "60"]
        .iter()
        .map(Into::into)
        .chain([
            "--sequences".into(),
            seqs.clone().into(),
            "--out".into(),
            run.clone().into(),
            "--steps".into(),
            "1".into(),
        ])
        .collect();
    let argv: Vec<&std::ffi::OsStr> = args.iter().map(|a| a.as_os_str()).collect();
    let child = start(&argv);
    interrupt(child, "train", &|| run.join("lock").exists());
    assert!(!run.exists(), "the interrupted run left {:?}", files(&run));
    // predict: the frames written so far are whole; the depth video's temporary is gone.
    let weights = dir.0.join("w.safetensors");
    tiny_weights(&weights);
    let out = dir.0.join("out");
    let child = start(&[
        "predict".as_ref(),
        "--weights".as_ref(),
        weights.as_os_str(),
        "--input".as_ref(),
        video.as_os_str(),
        "--out".as_ref(),
        out.as_os_str(),
    ]);
    interrupt(child, "predict", &|| files(&out).iter().any(|p| p.to_string_lossy().ends_with("_disp.png")));
    let left = files(&out);
    assert!(left.iter().all(|p| p.to_string_lossy().ends_with("_disp.png")), "{left:?}");
    for p in &left {
        image::open(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    }
}

#[test]
fn synth_eval_and_export_gt_stop_on_sigterm_leaving_no_output() {
    let dir = TempDir::new("interrupt-eval");
    // synth: a large world; nothing of it is left (its hidden staging folder removed).
    let big = dir.0.join("big");
    let args = ["synth", "--drives", "40", "--frames", "200", "--width", "320", "--height", "96", "--no-lidar"];
    let mut argv: Vec<&std::ffi::OsStr> = args.iter().map(std::ffi::OsStr::new).collect();
    argv.extend(["--out".as_ref(), big.as_os_str()]);
    let staging = dir.0.join(".big.partial");
    interrupt(start(&argv), "synth", &|| files(&staging).len() > 4);
    assert!(!big.exists() && !staging.exists(), "synth left {:?}", files(&dir.0));
    // A small world with LiDAR, and a split that names its test frames 60,000 times over
    // (export-gt takes about 13 s on it, eval far longer).
    let w = dir.0.join("w");
    let o = Command::new(env!("CARGO_BIN_EXE_swindepth"))
        .args(["synth", "--drives", "2", "--frames", "6", "--width", "64", "--height", "32", "--out"])
        .arg(&w)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let test = std::fs::read_to_string(w.join("splits/test_files.txt")).unwrap();
    let long = dir.0.join("long_files.txt");
    std::fs::write(&long, test.repeat(60_000 / test.lines().count().max(1))).unwrap();
    // export-gt (Eigen: each scan projected) and eval (a model on each image): no output.
    let gt = dir.0.join("gt.npz");
    let export = [
        "export-gt".as_ref(),
        "--data-path".as_ref(),
        w.as_os_str(),
        "--split".as_ref(),
        "eigen".as_ref(),
        "--split-file".as_ref(),
        long.as_os_str(),
        "--out".as_ref(),
        gt.as_os_str(),
    ];
    let begun = Instant::now();
    interrupt(start(&export), "export-gt", &|| begun.elapsed() > Duration::from_millis(700));
    assert!(files(&dir.0).iter().all(|p| !p.to_string_lossy().contains("gt.npz")), "export-gt left its output");
    let weights = dir.0.join("weights.safetensors");
    tiny_weights(&weights);
    let json = dir.0.join("metrics.json");
    let eval = [
        "eval".as_ref(),
        "--split".as_ref(),
        "eigen-benchmark".as_ref(),
        "--weights".as_ref(),
        weights.as_os_str(),
        "--data-path".as_ref(),
        w.as_os_str(),
        "--split-file".as_ref(),
        long.as_os_str(),
        "--png".as_ref(),
        "--json".as_ref(),
        json.as_os_str(),
    ];
    let begun = Instant::now();
    interrupt(start(&eval), "eval", &|| begun.elapsed() > Duration::from_millis(700));
    assert!(files(&dir.0).iter().all(|p| !p.to_string_lossy().contains("metrics.json")), "eval left its output");
}
