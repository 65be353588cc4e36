//! Your own camera (issue 24): folders of frames and videos as sequences, their intrinsics
//! (given, approximate, `cam.txt`) through a crop, static frames, the built-in H.264 decoder
//! on libx264's High profile, a training run and its exact resume, and bad inputs.
//! Making the test videos needs the `ffmpeg` executable (CI installs Debian's `ffmpeg`);
//! without it those tests are skipped with the reason printed.

mod common;

use std::path::{Path, PathBuf};

use common::TempDir;
use common::training::*;
use swindepth::data::dataset::{Dataset, DatasetOptions};
use swindepth::data::sequences::{
    GivenIntrinsics, Part, SequenceOptions, SequenceSet, centre_crop, default_width, fov_k,
};

fn have_ffmpeg() -> bool {
    let ok = std::process::Command::new("ffmpeg").arg("-version").output().is_ok_and(|o| o.status.success());
    if !ok {
        eprintln!("skipped: no `ffmpeg` executable to make the test videos (apt-get install ffmpeg)");
    }
    ok
}

/// The tiny world's first drive (9 frames at 96x64) as a folder of frames `DIR/NAME/`.
fn frame_folder(w: &Path, dir: &Path, name: &str) -> PathBuf {
    let out = dir.join(name);
    std::fs::create_dir_all(&out).unwrap();
    let drive = swindepth::synth::drive_folder(0);
    for f in 0..9 {
        let src = swindepth::data::kitti::image_path(w, &drive, swindepth::data::kitti::Side::Left, f, "png");
        std::fs::copy(src, out.join(format!("{f:06}.png"))).unwrap();
    }
    out
}

/// Writes the world's K (`cam.txt`, SC-Depth's 3x3) to `path`.
fn write_cam(path: &Path) -> [f64; 4] {
    let o = swindepth::synth::SynthOptions { width: W, height: H, ..Default::default() };
    let (fx, fy, cx, cy) = o.intrinsics();
    std::fs::write(path, format!("{fx} 0 {cx}\n0 {fy} {cy}\n0 0 1\n")).unwrap();
    [fx, fy, cx, cy]
}

/// An H.264 High-profile MP4 (libx264's defaults: B-frames, CABAC) of a folder's frames.
fn encode_mp4(frames: &Path, out: &Path, extra: &[&str]) {
    let pattern = frames.join("%06d.png");
    let status = std::process::Command::new("ffmpeg")
        .args(["-v", "error", "-y", "-framerate", "10", "-i"])
        .arg(&pattern)
        .args(["-c:v", "libx264", "-profile:v", "high", "-pix_fmt", "yuv420p", "-crf", "12"])
        .args(extra)
        .arg(out)
        .status()
        .unwrap();
    assert!(status.success());
}

fn dataset_opts(root: &Path, width: usize, height: usize) -> DatasetOptions {
    DatasetOptions { root: root.to_path_buf(), width, height, ..dataset_options(root) }
}

#[test]
fn a_high_profile_mp4_and_its_frames_give_the_same_samples() {
    if !have_ffmpeg() {
        return;
    }
    let dir = TempDir::new("mp4-vs-frames");
    let w = dir.0.join("world");
    tiny_world(&w);
    let (folders, videos) = (dir.0.join("folders"), dir.0.join("videos"));
    let frames = frame_folder(&w, &folders, "drive");
    std::fs::create_dir_all(&videos).unwrap();
    encode_mp4(&frames, &videos.join("drive.mp4"), &[]);
    let probe = std::process::Command::new("ffprobe")
        .args(["-v", "error", "-show_entries", "stream=profile,has_b_frames", "-of", "csv=p=0"])
        .arg(videos.join("drive.mp4"))
        .output()
        .unwrap();
    let probe = String::from_utf8_lossy(&probe.stdout);
    assert!(probe.contains("High") && !probe.contains(",0"), "not High profile with B-frames: {probe}");
    let k = write_cam(&folders.join("cam.txt"));
    write_cam(&videos.join("drive.cam.txt"));
    let open = |dir: &Path| {
        let opts = SequenceOptions { val_fraction: 0.0, ..SequenceOptions::new(dir.to_path_buf()) };
        Dataset::open_sequences(dataset_opts(dir, W, H), &opts, Part::Train).unwrap()
    };
    let (a, b) = (open(&folders), open(&videos));
    assert_eq!(a.lines.len(), 7);
    assert_eq!(a.lines.len(), b.lines.len());
    let mut worst = 0.0f64;
    for i in 0..a.len() {
        let (sa, sb) = (a.load(i, None, false).unwrap(), b.load(i, None, false).unwrap());
        assert_eq!(sa.k, sb.k);
        assert_eq!(sa.k, k);
        for (fa, fb) in sa.color.iter().zip(&sb.color) {
            let mad = fa.iter().zip(fb).map(|(x, y)| (x - y).abs() as f64).sum::<f64>() / fa.len() as f64;
            worst = worst.max(mad);
        }
    }
    eprintln!("mean absolute difference, MP4 against frames: {worst:.4} at most");
    // Codec noise at crf 12 and YUV 4:2:0 colour: measured 0.015 of the range.
    assert!(worst < 0.025, "mean absolute difference {worst}");
    // Display order: each decoded frame is nearest its own PNG.
    let mut decoded = Vec::new();
    swindepth::data::video::decode(&videos.join("drive.mp4"), &mut |_, t, img| {
        decoded.push((t, img));
        Ok(())
    })
    .unwrap();
    assert_eq!(decoded.len(), 9);
    for (i, (t, img)) in decoded.iter().enumerate() {
        assert!((t - i as f64 / 10.0).abs() < 1e-6, "frame {i} at {t} s");
        let png = image::open(frames.join(format!("{i:06}.png"))).unwrap().to_rgb8();
        let mad = |a: &image::RgbImage| {
            a.as_raw().iter().zip(img.as_raw()).map(|(x, y)| (*x as f64 - *y as f64).abs()).sum::<f64>()
                / a.as_raw().len() as f64
        };
        for j in [i.wrapping_sub(1), i + 1].into_iter().filter(|&j| j < 9) {
            let other = image::open(frames.join(format!("{j:06}.png"))).unwrap().to_rgb8();
            assert!(mad(&png) < mad(&other), "frame {i} looks more like frame {j}");
        }
    }
}

#[test]
fn static_frames_are_dropped_and_counted() {
    let dir = TempDir::new("static");
    let w = dir.0.join("world");
    tiny_world(&w);
    let seqs = dir.0.join("seqs");
    let frames = frame_folder(&w, &seqs, "drive");
    write_cam(&seqs.join("cam.txt"));
    // Three copies of frame 4 (a stop at a traffic light), one with sensor noise.
    let four = image::open(frames.join("000004.png")).unwrap().to_rgb8();
    for (k, noise) in [("a", 0i16), ("b", 2), ("c", 0)] {
        let mut img = four.clone();
        for (i, p) in img.as_mut().iter_mut().enumerate() {
            *p = (*p as i16 + if i % 2 == 0 { noise } else { -noise }).clamp(0, 255) as u8;
        }
        img.save(frames.join(format!("000004{k}.png"))).unwrap();
    }
    let opts = SequenceOptions { val_fraction: 0.0, ..SequenceOptions::new(seqs.clone()) };
    let set = SequenceSet::open(&opts, Part::Train, &[0, -1, 1], (W, H)).unwrap();
    assert_eq!(set.sequences[0].dropped_static, 3);
    assert_eq!(set.sequences[0].len(), 9);
    assert_eq!(set.lines.len(), 7);
    // A still camera: every frame the same.
    let still = dir.0.join("still");
    std::fs::create_dir_all(still.join("cam")).unwrap();
    for i in 0..5 {
        four.save(still.join("cam").join(format!("{i}.png"))).unwrap();
    }
    write_cam(&still.join("cam.txt"));
    let e = format!(
        "{:#}",
        SequenceSet::open(&SequenceOptions::new(still), Part::Train, &[0, -1, 1], (W, H)).err().unwrap()
    );
    assert!(e.contains("every frame is static") && e.contains("still camera"), "{e}");
}

#[test]
fn fov_and_cam_txt_give_the_expected_k_through_a_crop() {
    // 320x96 frames trained at 128x64 (aspect 2): the centre 192x96 is kept.
    assert_eq!(centre_crop((320, 96), (128, 64)), (64, 0, 192, 96));
    assert_eq!(centre_crop((96, 320), (64, 64)), (0, 112, 96, 96));
    assert_eq!(default_width((1920, 1080), 192, 32), 352);
    let fov = fov_k(90.0, (320, 96));
    assert!((fov[0] - 160.0).abs() < 1e-9 && fov[1] == fov[0] && fov[2] == 160.0 && fov[3] == 48.0, "{fov:?}");
    let dir = TempDir::new("k-crop");
    let w = dir.0.join("world");
    tiny_world(&w);
    let seqs = dir.0.join("seqs");
    frame_folder(&w, &seqs, "drive");
    let k = write_cam(&seqs.join("drive/cam.txt"));
    // Training at 32x32 from 96x64 frames: the centre 64x64 (x0 = 16), scaled by 1/2.
    let expect = [k[0] / 2.0, k[1] / 2.0, (k[2] - 16.0) / 2.0, k[3] / 2.0];
    let opts = SequenceOptions { val_fraction: 0.0, ..SequenceOptions::new(seqs.clone()) };
    let d = Dataset::open_sequences(dataset_opts(&seqs, 32, 32), &opts, Part::Train).unwrap();
    let s = d.load(0, None, false).unwrap();
    for (a, b) in s.k.iter().zip(expect) {
        assert!((a - b).abs() < 1e-9, "{:?} vs {expect:?}", s.k);
    }
    assert_eq!((s.width, s.height), (32, 32));
    // --fov replaces cam.txt: 60 degrees over the 96-pixel width.
    let opts = SequenceOptions { intrinsics: Some(GivenIntrinsics::Fov(60.0)), ..opts };
    let d = Dataset::open_sequences(dataset_opts(&seqs, 32, 32), &opts, Part::Train).unwrap();
    let f = 48.0 / (30f64).to_radians().tan();
    let expect = [f / 2.0, f / 2.0, (48.0 - 16.0) / 2.0, 32.0 / 2.0];
    let k = d.load(0, None, false).unwrap().k;
    for (a, b) in k.iter().zip(expect) {
        assert!((a - b).abs() < 1e-9, "{k:?} vs {expect:?}");
    }
}

#[test]
fn bad_sequences_are_errors_naming_the_file() {
    let dir = TempDir::new("bad-seqs");
    let w = dir.0.join("world");
    tiny_world(&w);
    let seqs = dir.0.join("seqs");
    let frames = frame_folder(&w, &seqs, "drive");
    let open = |o: &SequenceOptions| SequenceSet::open(o, Part::Train, &[0, -1, 1], (W, H)).map(|_| ());
    let err = |o: &SequenceOptions| format!("{:#}", open(o).unwrap_err());
    let opts = SequenceOptions::new(seqs.clone());
    // No intrinsics anywhere.
    let e = err(&opts);
    assert!(e.contains("drive") && e.contains("--intrinsics") && e.contains("--fov") && e.contains("cam.txt"), "{e}");
    // cam.txt: not 3x3, a non-positive focal length, a principal point outside the frame.
    let cam = frames.join("cam.txt");
    for (text, what) in [
        ("1 0 2\n0 1 2\n", "6 numbers"),
        ("-5 0 48\n0 50 32\n0 0 1\n", "must be positive"),
        ("50 0 480\n0 50 32\n0 0 1\n", "outside the 96x64 frame"),
        ("50 0 48\n0 50 x\n0 0 1\n", "not a list of numbers"),
    ] {
        std::fs::write(&cam, text).unwrap();
        let e = err(&opts);
        assert!(e.contains("cam.txt") && e.contains(what), "{what}: {e}");
    }
    write_cam(&cam);
    open(&opts).unwrap();
    // A frame of another size.
    image::RgbImage::new(48, 32).save(frames.join("000009.png")).unwrap();
    let e = err(&opts);
    assert!(e.contains("000009.png") && e.contains("48x32") && e.contains("one size"), "{e}");
    std::fs::remove_file(frames.join("000009.png")).unwrap();
    // Too few frames for the frame ids.
    let e = format!("{:#}", SequenceSet::open(&opts, Part::Train, &[0, -5, 5], (W, H)).err().unwrap());
    assert!(e.contains("fewer than the 11"), "{e}");
    // Videos that do not decode, or stop early.
    let videos = dir.0.join("videos");
    std::fs::create_dir_all(&videos).unwrap();
    std::fs::write(videos.join("cam.txt"), std::fs::read(&cam).unwrap()).unwrap();
    std::fs::write(videos.join("noise.mp4"), vec![7u8; 5000]).unwrap();
    let e = err(&SequenceOptions::new(videos.clone()));
    assert!(e.contains("noise.mp4") && e.contains("not a readable MP4"), "{e}");
    std::fs::remove_file(videos.join("noise.mp4")).unwrap();
    if have_ffmpeg() {
        let clip = videos.join("clip.mp4");
        encode_mp4(&frames, &clip, &["-movflags", "+faststart"]);
        let bytes = std::fs::read(&clip).unwrap();
        std::fs::write(&clip, &bytes[..bytes.len() * 2 / 3]).unwrap();
        let e = err(&SequenceOptions::new(videos.clone()));
        assert!(e.contains("clip.mp4") && e.contains("truncated"), "{e}");
    }
}

#[test]
fn training_on_sequences_runs_and_resumes_exactly() {
    if !have_ffmpeg() {
        return;
    }
    let dir = TempDir::new("seq-train");
    let w = dir.0.join("world");
    tiny_world(&w);
    let seqs = dir.0.join("seqs");
    let frames = frame_folder(&w, &seqs, "a_frames");
    encode_mp4(&frames, &seqs.join("b_video.mp4"), &[]);
    write_cam(&seqs.join("cam.txt"));
    let bin = env!("CARGO_BIN_EXE_swindepth");
    let train = |out: &Path, extra: &[&str]| {
        let o = std::process::Command::new(bin)
            .args(["train", "--sequences"])
            .arg(&seqs)
            .arg("--out")
            .arg(out)
            .args(["--preset", "demo", "--height", "64", "--batch-size", "2", "--num-workers", "1"])
            .args(extra)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        String::from_utf8_lossy(&o.stderr).to_string()
    };
    let full = dir.0.join("full");
    let said = train(&full, &["--steps", "4"]);
    assert!(said.contains("sequence b_video.mp4: 9 frames kept"), "{said}");
    let o = swindepth::train::RunDir(full.clone()).read_options().unwrap();
    // The width keeps the frames' 3:2 aspect at height 64 (96, a multiple of 32).
    assert_eq!((o.net.height, o.net.width), (64, 96));
    assert_eq!(o.sequences_read.as_ref().unwrap().as_array().unwrap().len(), 2);
    let part = dir.0.join("part");
    train(&part, &["--steps", "2"]);
    let o = std::process::Command::new(bin).args(["train", "--resume"]).arg(&part).args(["--steps", "4"]).output();
    assert!(o.unwrap().status.success());
    assert_eq!(
        common::safetensors_bytes(&full.join("weights.safetensors")),
        common::safetensors_bytes(&part.join("weights.safetensors"))
    );
}
