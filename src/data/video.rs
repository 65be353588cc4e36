//! Video files as frame sequences. MP4 and MOV files holding H.264 (what phones, dashcams and
//! ffmpeg's libx264 write, High profile with B-frames included) are read in-process: the
//! `mp4` crate demuxes, Cisco's OpenH264 (the `openh264` crate, compiled from source) decodes,
//! so the default build needs no system package. Every other container or codec goes through
//! the `ffmpeg` executable (Debian's `ffmpeg`) as a raw RGB pipe; its absence is an error
//! naming the package. Frames come out in display order with their presentation time.

use std::io::{BufReader, Read};
use std::path::Path;
use std::process::{Command, Stdio};

use anyhow::{Context, Result, bail, ensure};
use image::RgbImage;

/// The file extensions read as videos (any case).
pub const VIDEO_EXTENSIONS: [&str; 5] = ["mp4", "mov", "mkv", "avi", "webm"];

/// Whether `path` names a video file by its extension.
pub fn is_video(path: &Path) -> bool {
    path.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| VIDEO_EXTENSIONS.iter().any(|v| e.eq_ignore_ascii_case(v)))
}

/// What a decoded video held.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VideoInfo {
    pub width: usize,
    pub height: usize,
    /// Frames per second of the stream (its mean over the decoded frames).
    pub fps: f64,
    pub frames: usize,
}

/// Decodes every frame of `path` in display order, calling `frame(index, seconds, image)`
/// with the frame number from 0 and its presentation time. A file that does not decode, or
/// stops early (truncated), is an error naming it and the frame where it stops.
pub fn decode(path: &Path, frame: &mut dyn FnMut(usize, f64, RgbImage) -> Result<()>) -> Result<VideoInfo> {
    ensure!(path.is_file(), "{}: no such video", path.display());
    let ext = path.extension().and_then(|e| e.to_str()).unwrap_or_default().to_ascii_lowercase();
    if matches!(ext.as_str(), "mp4" | "mov") {
        match Mp4H264::open(path)? {
            Some(v) => return v.decode(path, frame),
            None => return decode_ffmpeg(path, frame, "its video track is not H.264"),
        }
    }
    decode_ffmpeg(path, frame, &format!(".{ext} files"))
}

/// The frame size `(width, height)` of a video: its first frame's.
pub fn frame_size(path: &Path) -> Result<(usize, usize)> {
    let mut size = None;
    let r = decode(path, &mut |_, _, img| {
        size = Some((img.width() as usize, img.height() as usize));
        Err(anyhow::anyhow!(FIRST_FRAME))
    });
    match (size, r) {
        (Some(s), _) => Ok(s),
        (None, Err(e)) => Err(e),
        (None, Ok(_)) => bail!("{}: no frames", path.display()),
    }
}

/// The error [`frame_size`] stops decoding with.
const FIRST_FRAME: &str = "the first frame is enough";

/// An MP4/MOV file's H.264 track, demuxed.
struct Mp4H264 {
    reader: mp4::Mp4Reader<BufReader<std::fs::File>>,
    track: u32,
    samples: u32,
    timescale: f64,
    /// SPS and PPS in Annex B form (start codes), fed before the first frame.
    parameter_sets: Vec<u8>,
    /// Bytes of each NAL unit's length prefix.
    length_size: usize,
}

impl Mp4H264 {
    /// The file's H.264 track (`None`: it has a video track of another codec).
    fn open(path: &Path) -> Result<Option<Self>> {
        let file = std::fs::File::open(path).with_context(|| format!("cannot open {}", path.display()))?;
        let size = file.metadata().with_context(|| format!("cannot read {}", path.display()))?.len();
        let reader = mp4::Mp4Reader::read_header(BufReader::new(file), size)
            .map_err(|e| anyhow::anyhow!("{}: not a readable MP4/MOV file (truncated?): {e}", path.display()))?;
        let mut video = None;
        let mut other = false;
        for (&id, t) in reader.tracks() {
            match t.media_type() {
                Ok(mp4::MediaType::H264) => video = Some((id, t)),
                Ok(mp4::MediaType::H265 | mp4::MediaType::VP9) => other = true,
                _ => {}
            }
        }
        let Some((track, t)) = video else {
            if other {
                return Ok(None);
            }
            bail!("{}: no video track", path.display());
        };
        let avc = t.trak.mdia.minf.stbl.stsd.avc1.as_ref().context("an H.264 track without its avcC box")?;
        let mut parameter_sets = Vec::new();
        for ps in avc.avcc.sequence_parameter_sets.iter().chain(&avc.avcc.picture_parameter_sets) {
            parameter_sets.extend([0, 0, 0, 1]);
            parameter_sets.extend(&ps.bytes);
        }
        let (samples, timescale) = (t.sample_count(), t.timescale() as f64);
        let length_size = avc.avcc.length_size_minus_one as usize + 1;
        ensure!(timescale > 0.0, "{}: the video track has no time scale", path.display());
        Ok(Some(Self { reader, track, samples, timescale, parameter_sets, length_size }))
    }

    fn decode(mut self, path: &Path, frame: &mut dyn FnMut(usize, f64, RgbImage) -> Result<()>) -> Result<VideoInfo> {
        use openh264::decoder::{Decoder, DecoderConfig, Flush};
        use openh264::formats::YUVSource;
        // Without flushing after each packet: B-frames are reordered inside the decoder, and
        // a flush there breaks the reference list (measured on libx264's defaults).
        let config = DecoderConfig::new().flush_after_decode(Flush::NoFlush);
        let mut decoder = Decoder::with_api_config(openh264::OpenH264API::from_source(), config)
            .map_err(|e| anyhow::anyhow!("cannot start the H.264 decoder: {e}"))?;
        decoder
            .decode(&self.parameter_sets)
            .map_err(|e| anyhow::anyhow!("{}: bad H.264 parameter sets: {e}", path.display()))?;
        // Display times: decode order plus each sample's composition offset, sorted.
        let mut times = Vec::with_capacity(self.samples as usize);
        let (mut out, mut size) = (0usize, None);
        let mut emit = |yuv: &openh264::decoder::DecodedYUV<'_>, times: &mut Vec<f64>, out: &mut usize| {
            let (w, h) = yuv.dimensions();
            let mut rgb = vec![0u8; w * h * 3];
            yuv.write_rgb8(&mut rgb);
            match size {
                None => size = Some((w, h)),
                Some(s) => {
                    ensure!(s == (w, h), "{}: frame {out} is {w}x{h}, the first {}x{}", path.display(), s.0, s.1)
                }
            }
            times.sort_by(f64::total_cmp);
            // From the first frame shown (libx264's B-frames delay every composition time;
            // the file's edit list takes that delay back).
            let t = times.get(*out).copied().unwrap_or_default() - times.first().copied().unwrap_or_default();
            let img = RgbImage::from_raw(w as u32, h as u32, rgb).context("a decoded frame of the wrong size")?;
            frame(*out, t, img)?;
            *out += 1;
            Ok(())
        };
        for i in 1..=self.samples {
            let sample = match self.reader.read_sample(self.track, i) {
                Ok(Some(s)) => s,
                Ok(None) => bail!("{}: truncated: frame {} of {} is missing", path.display(), i - 1, self.samples),
                Err(e) => bail!("{}: truncated at frame {} of {}: {e}", path.display(), i - 1, self.samples),
            };
            times.push((sample.start_time as f64 + sample.rendering_offset as f64) / self.timescale);
            let annexb = to_annexb(&sample.bytes, self.length_size)
                .with_context(|| format!("{}: frame {} is not H.264 (truncated?)", path.display(), i - 1))?;
            let decoded = decoder
                .decode(&annexb)
                .map_err(|e| anyhow::anyhow!("{}: frame {} does not decode: {e}", path.display(), i - 1))?;
            if let Some(yuv) = decoded {
                emit(&yuv, &mut times, &mut out)?;
            }
        }
        let rest =
            decoder.flush_remaining().map_err(|e| anyhow::anyhow!("{}: the last frames: {e}", path.display()))?;
        for yuv in &rest {
            emit(yuv, &mut times, &mut out)?;
        }
        ensure!(
            out == self.samples as usize,
            "{}: {} of {} frames decoded (damaged or truncated stream)",
            path.display(),
            out,
            self.samples
        );
        let (width, height) = size.with_context(|| format!("{}: no frame", path.display()))?;
        times.sort_by(f64::total_cmp);
        let span = times.last().copied().unwrap_or_default() - times.first().copied().unwrap_or_default();
        let fps = if out > 1 && span > 0.0 { (out - 1) as f64 / span } else { 0.0 };
        Ok(VideoInfo { width, height, fps, frames: out })
    }
}

/// Length-prefixed NAL units (MP4's AVC layout) as an Annex B stream (start codes).
fn to_annexb(bytes: &[u8], length_size: usize) -> Result<Vec<u8>> {
    let mut out = Vec::with_capacity(bytes.len() + 16);
    let mut k = 0;
    while k < bytes.len() {
        ensure!(k + length_size <= bytes.len(), "a NAL length past the end");
        let len = bytes[k..k + length_size].iter().fold(0usize, |a, &b| (a << 8) | b as usize);
        k += length_size;
        ensure!(k + len <= bytes.len(), "a NAL unit past the end");
        out.extend([0, 0, 0, 1]);
        out.extend(&bytes[k..k + len]);
        k += len;
    }
    Ok(out)
}

/// Decodes through the `ffmpeg` executable (raw RGB24 frames on a pipe), for what the
/// built-in decoder does not read (`why`). Frames are timed at the stream's mean rate.
fn decode_ffmpeg(
    path: &Path,
    frame: &mut dyn FnMut(usize, f64, RgbImage) -> Result<()>,
    why: &str,
) -> Result<VideoInfo> {
    let missing = |tool: &str| {
        anyhow::anyhow!(
            "{}: {why} are decoded by the `{tool}` executable, which is not installed (Debian's package `ffmpeg`: \
             apt-get install ffmpeg); H.264 in MP4/MOV needs nothing",
            path.display()
        )
    };
    let probe = Command::new("ffprobe")
        .args(["-v", "error", "-select_streams", "v:0", "-show_entries", "stream=width,height,avg_frame_rate"])
        .args(["-of", "default=noprint_wrappers=1"])
        .arg(path)
        .output()
        .map_err(|_| missing("ffprobe"))?;
    ensure!(
        probe.status.success(),
        "{}: not a readable video: {}",
        path.display(),
        String::from_utf8_lossy(&probe.stderr).trim()
    );
    let text = String::from_utf8_lossy(&probe.stdout);
    let field = |k: &str| text.lines().find_map(|l| l.strip_prefix(&format!("{k}="))).map(str::trim);
    let (width, height) = match (field("width").map(str::parse::<usize>), field("height").map(str::parse::<usize>)) {
        (Some(Ok(w)), Some(Ok(h))) if w > 0 && h > 0 => (w, h),
        _ => bail!("{}: no video stream", path.display()),
    };
    let fps = field("avg_frame_rate")
        .and_then(|r| {
            let (a, b) = r.split_once('/').unwrap_or((r, "1"));
            Some(a.parse::<f64>().ok()? / b.parse::<f64>().ok()?)
        })
        .filter(|f| f.is_finite() && *f > 0.0)
        .with_context(|| format!("{}: the video stream has no frame rate", path.display()))?;
    let mut child = Command::new("ffmpeg")
        .args(["-v", "error", "-nostdin", "-i"])
        .arg(path)
        .args(["-map", "0:v:0", "-f", "rawvideo", "-pix_fmt", "rgb24", "-"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .map_err(|_| missing("ffmpeg"))?;
    let mut stdout = child.stdout.take().context("ffmpeg's output")?;
    let mut stderr = child.stderr.take().context("ffmpeg's errors")?;
    let errors = std::thread::spawn(move || {
        let mut s = String::new();
        let _ = stderr.read_to_string(&mut s);
        s
    });
    let mut buf = vec![0u8; width * height * 3];
    let mut n = 0;
    let result = loop {
        match read_full(&mut stdout, &mut buf) {
            Ok(0) => break Ok(()),
            Ok(k) if k == buf.len() => {}
            Ok(_) => break Err(anyhow::anyhow!("{}: truncated in frame {n}", path.display())),
            Err(e) => break Err(anyhow::anyhow!("{}: reading frame {n}: {e}", path.display())),
        }
        let img = RgbImage::from_raw(width as u32, height as u32, buf.clone()).context("frame size")?;
        if let Err(e) = frame(n, n as f64 / fps, img) {
            break Err(e);
        }
        n += 1;
    };
    drop(stdout);
    let status = child.wait().context("ffmpeg")?;
    let errors = errors.join().unwrap_or_default();
    result?;
    ensure!(
        status.success() && errors.trim().is_empty(),
        "{}: ffmpeg stopped after {n} frames: {}",
        path.display(),
        errors.trim()
    );
    ensure!(n > 0, "{}: no frame decodes", path.display());
    Ok(VideoInfo { width, height, fps, frames: n })
}

/// Reads until `buf` is full or the stream ends; the bytes read.
fn read_full(r: &mut impl Read, buf: &mut [u8]) -> std::io::Result<usize> {
    let mut k = 0;
    while k < buf.len() {
        match r.read(&mut buf[k..])? {
            0 => break,
            n => k += n,
        }
    }
    Ok(k)
}
