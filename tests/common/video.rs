//! Test videos: the tiny world's frames as a folder and as an H.264 MP4 (made with the
//! `ffmpeg` executable; without it the tests that need one are skipped, the reason printed).

use std::path::{Path, PathBuf};

use super::training::{H, W};

pub fn have_ffmpeg() -> bool {
    let ok = std::process::Command::new("ffmpeg").arg("-version").output().is_ok_and(|o| o.status.success());
    if !ok {
        eprintln!("skipped: no `ffmpeg` executable to make the test videos (apt-get install ffmpeg)");
    }
    ok
}

/// The tiny world's first drive (9 frames at 96x64) as a folder of frames `DIR/NAME/`.
pub fn frame_folder(w: &Path, dir: &Path, name: &str) -> PathBuf {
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
pub fn write_cam(path: &Path) -> [f64; 4] {
    let o = swindepth::synth::SynthOptions { width: W, height: H, ..Default::default() };
    let (fx, fy, cx, cy) = o.intrinsics();
    std::fs::write(path, format!("{fx} 0 {cx}\n0 {fy} {cy}\n0 0 1\n")).unwrap();
    [fx, fy, cx, cy]
}

/// An H.264 High-profile MP4 (libx264's defaults: B-frames, CABAC) of a folder's frames.
pub fn encode_mp4(frames: &Path, out: &Path, extra: &[&str]) {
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
