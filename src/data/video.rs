//! Video files as frame sequences. MP4 and MOV files holding H.264 (what phones, dashcams and
//! ffmpeg's libx264 write, High profile with B-frames included) are read in-process: the
//! `mp4` crate demuxes, Cisco's OpenH264 (the `openh264` crate, compiled from source) decodes,
//! so the default build needs no system package. Every other container or codec goes through
//! the `ffmpeg` executable (Debian's `ffmpeg`) as a raw RGB pipe; its absence is an error
//! naming the package. Frames come out in display order with their presentation time.
//! [`VideoWriter`] writes frames as an H.264 MP4 with the same two crates (OpenH264's encoder:
//! Constrained Baseline, which every player reads).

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
    /// Frame width, pixels.
    pub width: usize,
    /// Frame height, pixels.
    pub height: usize,
    /// Frames per second of the stream (its mean over the decoded frames).
    pub fps: f64,
    /// Frames decoded.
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

/// Writes RGB frames as an H.264 MP4 (Constrained Baseline, OpenH264's encoder; plays in
/// browsers, players and ffmpeg), with no system package. Frames must share one size, even
/// in both directions (YUV 4:2:0). The file is written to a temporary name and renamed by
/// [`VideoWriter::finish`]; dropped unfinished, nothing is left.
pub struct VideoWriter {
    path: std::path::PathBuf,
    tmp: std::path::PathBuf,
    encoder: openh264::encoder::Encoder,
    mp4: Option<mp4::Mp4Writer<std::io::BufWriter<std::fs::File>>>,
    file: Option<std::fs::File>,
    size: (usize, usize),
    /// The last frame's sample, written once the next frame's time gives its duration.
    pending: Option<(u64, bool, Vec<u8>)>,
    /// The duration of the last sample written (the last frame's, at the end).
    last_duration: u32,
    frames: u64,
}

/// Ticks per second of the written video track.
const TIMESCALE: u32 = 90_000;

impl VideoWriter {
    /// A video of `width x height` frames (even) at about `fps` frames per second (the rate
    /// control's guide; each frame's own time is given to [`Self::push`]), at `path`.
    pub fn create(path: &Path, width: usize, height: usize, fps: f64) -> Result<Self> {
        use openh264::encoder::{BitRate, EncoderConfig, FrameRate};
        ensure!(
            width >= 16 && height >= 16 && width.is_multiple_of(2) && height.is_multiple_of(2),
            "{}: a {width}x{height} video: H.264 needs even sizes of at least 16",
            path.display()
        );
        ensure!(fps.is_finite() && fps > 0.0, "{}: frame rate {fps}", path.display());
        let bitrate = ((width * height) as f64 * fps * 0.5).clamp(200_000.0, 50_000_000.0) as u32;
        let config = EncoderConfig::new()
            .bitrate(BitRate::from_bps(bitrate))
            .max_frame_rate(FrameRate::from_hz(fps as f32))
            .skip_frames(false);
        let encoder = openh264::encoder::Encoder::with_api_config(openh264::OpenH264API::from_source(), config)
            .map_err(|e| anyhow::anyhow!("cannot start the H.264 encoder: {e}"))?;
        let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        let tmp = path.with_file_name(format!(".{name}.{}.tmp", std::process::id()));
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
        }
        let file = std::fs::File::create(&tmp).with_context(|| format!("cannot create {}", tmp.display()))?;
        let last_duration = (TIMESCALE as f64 / fps).round() as u32;
        Ok(Self {
            path: path.to_path_buf(),
            tmp,
            encoder,
            mp4: None,
            file: Some(file),
            size: (width, height),
            pending: None,
            last_duration,
            frames: 0,
        })
    }

    /// Appends one frame shown at `seconds` (later than the frame before).
    pub fn push(&mut self, img: &RgbImage, seconds: f64) -> Result<()> {
        use openh264::formats::{RgbSliceU8, YUVBuffer};
        let (w, h) = self.size;
        ensure!(
            (img.width() as usize, img.height() as usize) == (w, h),
            "{}: frame {} is {}x{}, the video {w}x{h}",
            self.path.display(),
            self.frames,
            img.width(),
            img.height()
        );
        let yuv = YUVBuffer::from_rgb8_source(RgbSliceU8::new(img.as_raw(), (w, h)));
        let stream =
            self.encoder.encode(&yuv).map_err(|e| anyhow::anyhow!("{}: encoding: {e}", self.path.display()))?;
        let (mut sps, mut pps, mut sample) = (None, None, Vec::new());
        for l in 0..stream.num_layers() {
            let layer = stream.layer(l).context("an encoded layer")?;
            for n in 0..layer.nal_count() {
                let nal = layer.nal_unit(n).context("an encoded NAL unit")?;
                let body = strip_start_code(nal);
                match body.first().map(|b| b & 0x1f) {
                    Some(7) => sps = Some(body.to_vec()),
                    Some(8) => pps = Some(body.to_vec()),
                    Some(_) => {
                        sample.extend((body.len() as u32).to_be_bytes());
                        sample.extend(body);
                    }
                    None => {}
                }
            }
        }
        if self.mp4.is_none() {
            let (Some(sps), Some(pps)) = (sps, pps) else {
                bail!("{}: the encoder gave no parameter sets with the first frame", self.path.display())
            };
            let config = mp4::Mp4Config {
                major_brand: str::parse("isom").expect("a four-character code"),
                minor_version: 512,
                compatible_brands: ["isom", "iso2", "avc1", "mp41"].map(|b| str::parse(b).expect("fourcc")).to_vec(),
                timescale: 1000,
            };
            let file = std::io::BufWriter::new(self.file.take().context("the video file")?);
            let mut writer = mp4::Mp4Writer::write_start(file, &config)
                .map_err(|e| anyhow::anyhow!("{}: {e}", self.tmp.display()))?;
            let avc = mp4::AvcConfig { width: w as u16, height: h as u16, seq_param_set: sps, pic_param_set: pps };
            let track = mp4::TrackConfig {
                track_type: mp4::TrackType::Video,
                timescale: TIMESCALE,
                language: "und".into(),
                media_conf: mp4::MediaConfig::AvcConfig(avc),
            };
            writer.add_track(&track).map_err(|e| anyhow::anyhow!("{}: {e}", self.tmp.display()))?;
            self.mp4 = Some(writer);
        }
        let start = (seconds.max(0.0) * TIMESCALE as f64).round() as u64;
        let is_sync =
            matches!(stream.frame_type(), openh264::encoder::FrameType::IDR | openh264::encoder::FrameType::I);
        self.flush_pending(Some(start))?;
        self.pending = Some((start, is_sync, sample));
        self.frames += 1;
        Ok(())
    }

    /// Writes the pending sample, lasting until `next` (the end: as long as the one before).
    fn flush_pending(&mut self, next: Option<u64>) -> Result<()> {
        let Some((start, is_sync, bytes)) = self.pending.take() else { return Ok(()) };
        let duration = match next {
            Some(n) => {
                ensure!(n > start, "{}: frame {} is not later than the one before", self.path.display(), self.frames);
                (n - start) as u32
            }
            None => self.last_duration,
        };
        self.last_duration = duration;
        let s = mp4::Mp4Sample { start_time: start, duration, rendering_offset: 0, is_sync, bytes: bytes.into() };
        let writer = self.mp4.as_mut().expect("started with the first frame");
        writer.write_sample(1, &s).map_err(|e| anyhow::anyhow!("{}: {e}", self.tmp.display()))
    }

    /// Completes the file (index, fsync) and renames it into place; the frames written.
    pub fn finish(mut self) -> Result<u64> {
        self.flush_pending(None)?;
        let mut writer = self.mp4.take().with_context(|| format!("{}: no frames", self.path.display()))?;
        writer.write_end().map_err(|e| anyhow::anyhow!("{}: {e}", self.tmp.display()))?;
        let file = writer.into_writer().into_inner().map_err(|e| anyhow::anyhow!("{}: {e}", self.tmp.display()))?;
        file.sync_all().with_context(|| format!("cannot write {}", self.tmp.display()))?;
        std::fs::rename(&self.tmp, &self.path).with_context(|| format!("cannot write {}", self.path.display()))?;
        Ok(self.frames)
    }
}

impl Drop for VideoWriter {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.tmp);
    }
}

/// An Annex B NAL unit without its start code.
fn strip_start_code(nal: &[u8]) -> &[u8] {
    if nal.starts_with(&[0, 0, 0, 1]) {
        &nal[4..]
    } else if nal.starts_with(&[0, 0, 1]) {
        &nal[3..]
    } else {
        nal
    }
}
