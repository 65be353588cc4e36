//! Video files as frame sequences. MP4 and MOV files holding H.264 (what phones, dashcams and
//! ffmpeg's libx264 write, High profile with B-frames included) are read in-process: the
//! `mp4` crate demuxes, Cisco's OpenH264 (the `openh264` crate, compiled from source) decodes,
//! so the default build needs no system package. Every other container or codec goes through
//! the `ffmpeg` executable (Debian's `ffmpeg`) as a raw RGB pipe; its absence is an error
//! naming the package. Frames come out in display order with their presentation time.
//! [`VideoWriter`] writes frames as an H.264 MP4 with the same two crates (OpenH264's encoder:
//! Constrained Baseline, which every player reads).

use std::cmp::Reverse;
use std::collections::BinaryHeap;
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
    /// Frames decoded and presented (an MP4 edit list's trimmed frames left out).
    pub frames: usize,
    /// Frames the file stores (decoded as references) that its edit list does not present.
    pub trimmed: usize,
    /// Degrees clockwise the stored frames were turned to be shown upright (the track's
    /// display matrix: 0, 90, 180 or 270); the frames come out as shown.
    pub rotation: u16,
    /// Other video tracks of the file, not read (the first video track is).
    pub ignored_tracks: usize,
}

impl VideoInfo {
    /// What a user should be told of how the file was read: the tracks left out, the frames
    /// an edit list trims, a rotation applied.
    pub fn notes(&self, path: &Path) -> Vec<String> {
        let mut notes = Vec::new();
        if self.ignored_tracks > 0 {
            notes.push(format!(
                "{}: {} other video track(s) ignored; the first video track is read",
                path.display(),
                self.ignored_tracks
            ));
        }
        if self.trimmed > 0 {
            notes.push(format!(
                "{}: its edit list presents {} of {} stored frames; the {} others are left out, as players do",
                path.display(),
                self.frames,
                self.frames + self.trimmed,
                self.trimmed
            ));
        }
        if self.rotation != 0 {
            notes.push(format!(
                "{}: turned {} degrees clockwise as its display matrix says ({}x{} as shown): the camera's \
                 intrinsics (cam.txt, --intrinsics) are those of the frames as shown",
                path.display(),
                self.rotation,
                self.width,
                self.height
            ));
        }
        notes
    }
}

/// Decodes every frame of `path` in display order, calling `frame(index, seconds, image)`
/// with the frame number from 0 and its presentation time. A file that does not decode, or
/// stops early (truncated), is an error naming it and the frame where it stops.
pub fn decode(path: &Path, frame: &mut dyn FnMut(usize, f64, RgbImage) -> Result<()>) -> Result<VideoInfo> {
    ensure!(path.is_file(), "{}: no such video", path.display());
    let ext = path.extension().and_then(|e| e.to_str()).unwrap_or_default().to_ascii_lowercase();
    if matches!(ext.as_str(), "mp4" | "mov") {
        match Mp4H264::open(path)? {
            Ok(v) => return v.decode(path, frame),
            Err(why) => return decode_ffmpeg(path, frame, &why),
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

/// About how many frames `path` holds and at what rate, from its header (MP4/MOV: the first
/// video track's sample count and duration; else ffprobe's frame count or duration), without
/// decoding: what the frame cache and the progress bar are sized by.
pub fn estimate(path: &Path) -> Result<(usize, f64)> {
    let ext = path.extension().and_then(|e| e.to_str()).unwrap_or_default().to_ascii_lowercase();
    if matches!(ext.as_str(), "mp4" | "mov") {
        let (reader, videos) = read_header(path)?;
        let track = reader.tracks().get(&videos[0]).with_context(|| format!("{}: video track", path.display()))?;
        let seconds = track.duration().as_secs_f64();
        let n = track.sample_count() as usize;
        return Ok((n, if seconds > 0.0 { n as f64 / seconds } else { 0.0 }));
    }
    let missing =
        |tool: &str| anyhow::anyhow!("{}: reading it needs `{tool}` (apt-get install ffmpeg)", path.display());
    let p = probe(path, &missing)?;
    Ok((p.frames, p.fps))
}

/// An MP4/MOV file's header, and its video tracks in file order (the order ffmpeg numbers
/// streams in; the crate's own map of tracks has none), at least one: the first is read, as
/// ffmpeg's `-map 0:v:0`.
fn read_header(path: &Path) -> Result<(mp4::Mp4Reader<BufReader<std::fs::File>>, Vec<u32>)> {
    let file = std::fs::File::open(path).with_context(|| format!("cannot open {}", path.display()))?;
    let size = file.metadata().with_context(|| format!("cannot read {}", path.display()))?.len();
    let reader = mp4::Mp4Reader::read_header(BufReader::new(file), size)
        .map_err(|e| anyhow::anyhow!("{}: not a readable MP4/MOV file (truncated?): {e}", path.display()))?;
    let videos: Vec<u32> = reader
        .moov
        .traks
        .iter()
        .filter(|t| &t.mdia.hdlr.handler_type.value == b"vide")
        .map(|t| t.tkhd.track_id)
        .collect();
    ensure!(!videos.is_empty(), "{}: no video track", path.display());
    Ok((reader, videos))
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
    /// The presented part of the media timeline `[start, end)` in media ticks (the edit
    /// list's one segment; `end` open where its duration is not given); `None`: no edit list.
    window: Option<(i64, Option<i64>)>,
    /// Degrees clockwise to turn the stored frames to show them (the display matrix).
    rotation: u16,
    /// Other video tracks, not read.
    ignored_tracks: usize,
}

/// The H.264 profiles OpenH264 decodes (`profile_idc`): Baseline, Main, Extended and High
/// (8-bit 4:2:0). High 10, 4:2:2 and 4:4:4 go to ffmpeg.
const DECODED_PROFILES: [u8; 4] = [66, 77, 88, 100];

/// The name of an H.264 `profile_idc`.
fn profile_name(idc: u8) -> String {
    let name = match idc {
        44 => "CAVLC 4:4:4 Intra",
        110 => "High 10",
        122 => "High 4:2:2",
        244 => "High 4:4:4 Predictive",
        118 | 128 => "Multiview/Stereo High",
        83 | 86 => "Scalable",
        _ => "",
    };
    if name.is_empty() { format!("profile_idc {idc}") } else { format!("{name} (profile_idc {idc})") }
}

/// Degrees clockwise a track's display matrix turns its frames (`a, b, c, d` in 16.16: the
/// QuickTime convention `x' = a x + c y`, `y' = b x + d y`, as ffmpeg reads it); `None` for
/// any other transform (a mirror, a scale).
fn matrix_rotation(abcd: (i32, i32, i32, i32)) -> Option<u16> {
    const ONE: i32 = 0x10000;
    match abcd {
        (ONE, 0, 0, ONE) => Some(0),
        (0, ONE, n, 0) if n == -ONE => Some(90),
        (n, 0, 0, k) if n == -ONE && k == -ONE => Some(180),
        (0, n, ONE, 0) if n == -ONE => Some(270),
        _ => None,
    }
}

/// One edit list entry: `(segment_duration, media_time, media_rate, media_rate_fraction)`.
type EditEntry = (u64, u64, u16, u16);

/// The presented window of a track's edit list in media ticks (`movie` and `media`: the two
/// time scales): `Ok(None)` without one, `Err(why)` for lists the built-in reader does not
/// follow (several segments, another rate).
fn edit_window(entries: &[EditEntry], movie: u32, media: u32) -> Result<Option<(i64, Option<i64>)>, String> {
    let empty = |t: u64| t == u32::MAX as u64 || t as i64 == -1;
    let segments: Vec<&EditEntry> = entries.iter().filter(|e| !empty(e.1)).collect();
    match segments[..] {
        [] => Ok(None),
        [&(duration, time, 1, 0)] => {
            let start = time as i64;
            let end =
                (duration > 0 && movie > 0).then(|| start + (duration as u128 * media as u128 / movie as u128) as i64);
            Ok(Some((start, end)))
        }
        [_] => Err("an edit list at another rate".into()),
        _ => Err(format!("an edit list of {} segments", segments.len())),
    }
}

impl Mp4H264 {
    /// The file's first video track, when the built-in decoder reads it: H.264 in a profile
    /// OpenH264 decodes, an edit list of one segment, a rotation (not a mirror). `Ok(Err(why))`:
    /// the file is for ffmpeg, for that reason.
    fn open(path: &Path) -> Result<std::result::Result<Self, String>> {
        let (reader, videos) = read_header(path)?;
        let track = videos[0];
        let ignored_tracks = videos.len() - 1;
        let t = reader.tracks().get(&track).with_context(|| format!("{}: video track {track}", path.display()))?;
        let Some(avc) = t.trak.mdia.minf.stbl.stsd.avc1.as_ref() else {
            return Ok(Err("clips whose first video track is not H.264".into()));
        };
        let profile = avc.avcc.sequence_parameter_sets.first().and_then(|sps| sps.bytes.get(1).copied());
        let profile = profile.unwrap_or(avc.avcc.avc_profile_indication);
        if !DECODED_PROFILES.contains(&profile) {
            return Ok(Err(format!("H.264 {} clips", profile_name(profile))));
        }
        let m = &t.trak.tkhd.matrix;
        let Some(rotation) = matrix_rotation((m.a, m.b, m.c, m.d)) else {
            return Ok(Err("clips whose display matrix is not a rotation (a mirror or a scale)".into()));
        };
        let (samples, media) = (t.sample_count(), t.timescale());
        let edits: Vec<EditEntry> = t
            .trak
            .edts
            .iter()
            .flat_map(|e| &e.elst)
            .flat_map(|l| &l.entries)
            .map(|e| (e.segment_duration, e.media_time, e.media_rate, e.media_rate_fraction))
            .collect();
        let window = match edit_window(&edits, reader.moov.mvhd.timescale, media) {
            Ok(w) => w,
            Err(why) => return Ok(Err(format!("clips with {why}"))),
        };
        let mut parameter_sets = Vec::new();
        for ps in avc.avcc.sequence_parameter_sets.iter().chain(&avc.avcc.picture_parameter_sets) {
            parameter_sets.extend([0, 0, 0, 1]);
            parameter_sets.extend(&ps.bytes);
        }
        let length_size = avc.avcc.length_size_minus_one as usize + 1;
        ensure!(media > 0, "{}: the video track has no time scale", path.display());
        Ok(Ok(Self {
            reader,
            track,
            samples,
            timescale: media as f64,
            parameter_sets,
            length_size,
            window,
            rotation,
            ignored_tracks,
        }))
    }

    /// OpenH264's decoder, fed the track's parameter sets.
    fn decoder(&self, path: &Path) -> Result<openh264::decoder::Decoder> {
        use openh264::decoder::{Decoder, DecoderConfig, Flush};
        // Without flushing after each packet: B-frames are reordered inside the decoder, and
        // a flush there breaks the reference list (measured on libx264's defaults).
        let config = DecoderConfig::new().flush_after_decode(Flush::NoFlush);
        let mut decoder = Decoder::with_api_config(openh264::OpenH264API::from_source(), config)
            .map_err(|e| anyhow::anyhow!("cannot start the H.264 decoder: {e}"))?;
        decoder
            .decode(&self.parameter_sets)
            .map_err(|e| anyhow::anyhow!("{}: bad H.264 parameter sets: {e}", path.display()))?;
        Ok(decoder)
    }

    /// Decodes samples `range` (1-based; the first of them an IDR frame, or the stream's
    /// first) with a fresh decoder, calling `out(composition time in media ticks, picture as
    /// shown)` for each frame in display order; the frames decoded and their stored size.
    /// Frames of a range starting at an IDR frame neither reference nor display among those
    /// before it, so ranges decode alone to the frames (and times) of the whole stream.
    fn decode_samples(
        &mut self,
        path: &Path,
        range: std::ops::Range<u32>,
        out: &mut dyn FnMut(i64, RgbImage) -> Result<()>,
    ) -> Result<(usize, Option<(usize, usize)>)> {
        use openh264::formats::YUVSource;
        let mut decoder = self.decoder(path)?;
        // Composition times in media ticks (decode time plus the sample's offset) not yet
        // shown: frames leave the decoder in display order, so each frame out is shown at
        // the smallest of them (a heap: a clip of hours is not sorted again per frame).
        let mut times: BinaryHeap<Reverse<i64>> = BinaryHeap::with_capacity(range.len());
        let rotation = self.rotation;
        let (mut decoded, mut size) = (0usize, None);
        let first = range.start;
        let mut emit = |yuv: &openh264::decoder::DecodedYUV<'_>, times: &mut BinaryHeap<Reverse<i64>>| {
            let (w, h) = yuv.dimensions();
            let n = first as usize - 1 + decoded;
            match size {
                None => size = Some((w, h)),
                Some(s) => ensure!(s == (w, h), "{}: frame {n} is {w}x{h}, the first {}x{}", path.display(), s.0, s.1),
            }
            let t = times.pop().map(|Reverse(t)| t).unwrap_or_default();
            decoded += 1;
            let mut rgb = vec![0u8; w * h * 3];
            yuv.write_rgb8(&mut rgb);
            let img = RgbImage::from_raw(w as u32, h as u32, rgb).context("a decoded frame of the wrong size")?;
            let img = match rotation {
                90 => image::imageops::rotate90(&img),
                180 => image::imageops::rotate180(&img),
                270 => image::imageops::rotate270(&img),
                _ => img,
            };
            out(t, img)
        };
        for i in range {
            crate::stop::check()?;
            let sample = match self.reader.read_sample(self.track, i) {
                Ok(Some(s)) => s,
                Ok(None) => bail!("{}: truncated: frame {} of {} is missing", path.display(), i - 1, self.samples),
                Err(e) => bail!("{}: truncated at frame {} of {}: {e}", path.display(), i - 1, self.samples),
            };
            times.push(Reverse(sample.start_time as i64 + sample.rendering_offset as i64));
            let annexb = to_annexb(&sample.bytes, self.length_size)
                .with_context(|| format!("{}: frame {} is not H.264 (truncated?)", path.display(), i - 1))?;
            let out = decoder
                .decode(&annexb)
                .map_err(|e| anyhow::anyhow!("{}: frame {} does not decode: {e}", path.display(), i - 1))?;
            if let Some(yuv) = out {
                emit(&yuv, &mut times)?;
            }
        }
        let rest =
            decoder.flush_remaining().map_err(|e| anyhow::anyhow!("{}: the last frames: {e}", path.display()))?;
        for yuv in &rest {
            emit(yuv, &mut times)?;
        }
        Ok((decoded, size))
    }

    /// Checks that every sample decoded and some frame is presented; what was read.
    fn finish(&self, path: &Path, decoded: usize, size: Option<(usize, usize)>, shown: &[i64]) -> Result<VideoInfo> {
        ensure!(
            decoded == self.samples as usize,
            "{}: {} of {} frames decoded (damaged or truncated stream)",
            path.display(),
            decoded,
            self.samples
        );
        let size = size.with_context(|| format!("{}: no frame", path.display()))?;
        ensure!(!shown.is_empty(), "{}: its edit list presents none of its {decoded} frames", path.display());
        Ok(self.info(size, shown, decoded))
    }

    fn decode(mut self, path: &Path, frame: &mut dyn FnMut(usize, f64, RgbImage) -> Result<()>) -> Result<VideoInfo> {
        let mut shown = Shown::of(&self);
        let samples = self.samples;
        let (decoded, size) = self.decode_samples(path, 1..samples + 1, &mut |t, img| match shown.present(t) {
            Some((i, seconds)) => frame(i, seconds, img),
            None => Ok(()),
        })?;
        self.finish(path, decoded, size, &shown.times)
    }

    /// Keyframe-aligned ranges of samples (1-based) of at least `min_len` samples each: each
    /// starts at a sync sample that is an IDR frame (checked in its bytes: an open GOP's
    /// I-frame, marked sync too, has frames after it that reference those before).
    fn ranges(&mut self, min_len: u32) -> Result<Vec<std::ops::Range<u32>>> {
        let stbl = &self.reader.tracks()[&self.track].trak.mdia.minf.stbl;
        // No sync sample table: every sample is one.
        let syncs: Vec<u32> = match &stbl.stss {
            Some(stss) => stss.entries.clone(),
            None => (1..=self.samples).collect(),
        };
        let mut starts = vec![1u32];
        for s in syncs {
            let last = *starts.last().expect("one start");
            if s < last + min_len.max(1) || s + min_len.max(1) > self.samples + 1 {
                continue;
            }
            let Ok(Some(sample)) = self.reader.read_sample(self.track, s) else { continue };
            if nal_types(&sample.bytes, self.length_size).contains(&5) {
                starts.push(s);
            }
        }
        let mut ends: Vec<u32> = starts[1..].to_vec();
        ends.push(self.samples + 1);
        Ok(starts.into_iter().zip(ends).map(|(a, b)| a..b).collect())
    }

    /// What was read: the frames as shown (`size` as stored), at the times `shown` (media
    /// ticks) of the `decoded` ones.
    fn info(&self, (w, h): (usize, usize), shown: &[i64], decoded: usize) -> VideoInfo {
        let (width, height) = if self.rotation % 180 == 90 { (h, w) } else { (w, h) };
        let span = (shown[shown.len() - 1] - shown[0]) as f64 / self.timescale;
        let fps = if shown.len() > 1 && span > 0.0 { (shown.len() - 1) as f64 / span } else { 0.0 };
        VideoInfo {
            width,
            height,
            fps,
            frames: shown.len(),
            trimmed: decoded - shown.len(),
            rotation: self.rotation,
            ignored_tracks: self.ignored_tracks,
        }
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

/// The frames presented so far, numbered and timed as players show them.
struct Shown {
    /// The edit list's window in media ticks ([`Mp4H264::window`]).
    window: Option<(i64, Option<i64>)>,
    timescale: f64,
    /// The media times of the frames presented, in display order.
    times: Vec<i64>,
}

impl Shown {
    fn of(v: &Mp4H264) -> Self {
        Self { window: v.window, timescale: v.timescale, times: Vec::new() }
    }

    /// The next frame in display order, at media time `t`: its index among the presented
    /// frames and its time in seconds from the first presented one, or `None` outside the
    /// edit list's window (as players and ffmpeg do; an edit may start inside a frame, which
    /// ffmpeg shows whole). Timed from the first frame shown: libx264's B-frames delay every
    /// composition time.
    fn present(&mut self, t: i64) -> Option<(usize, f64)> {
        if !self.window.is_none_or(|(start, end)| t >= start && end.is_none_or(|e| t < e)) {
            return None;
        }
        let origin = self.times.first().copied().unwrap_or(t);
        self.times.push(t);
        Some((self.times.len() - 1, (t - origin) as f64 / self.timescale))
    }
}

/// One range's frames as processed, for [`decode_parallel`]: `(media time, processed)` in
/// display order, the frames decoded and their stored size.
type RangeFrames<P> = (Vec<(i64, P)>, usize, Option<(usize, usize)>);

/// What [`decode_parallel`] handed over: the frames decoded, their stored size, and the
/// presented frames' media times.
type Handed = (usize, Option<(usize, usize)>, Vec<i64>);

/// Decodes an MP4/MOV H.264 file in keyframe-aligned ranges of at least `min_range` frames
/// on `workers` threads, for a long clip on a machine of many cores: `process(picture)` runs
/// on the decoding threads, `frame(index, seconds, processed)` on this one, in display order,
/// as [`decode`] would call it with the pictures. At most `workers` ranges are ahead of the
/// one being handed over, so what is held is `workers` ranges of processed frames. `Ok(None)`:
/// the file does not decode so (another container or codec, a single range, one worker):
/// [`decode`] reads it.
pub fn decode_parallel<P: Send>(
    path: &Path,
    workers: usize,
    min_range: u32,
    process: &(dyn Fn(RgbImage) -> P + Sync),
    frame: &mut dyn FnMut(usize, f64, P) -> Result<()>,
) -> Result<Option<VideoInfo>> {
    use std::sync::atomic::{AtomicUsize, Ordering};
    use std::sync::{Condvar, Mutex};
    let ext = path.extension().and_then(|e| e.to_str()).unwrap_or_default().to_ascii_lowercase();
    if workers < 2 || !matches!(ext.as_str(), "mp4" | "mov") || !path.is_file() {
        return Ok(None);
    }
    let Ok(mut first) = Mp4H264::open(path)? else { return Ok(None) };
    let ranges = first.ranges(min_range)?;
    if ranges.len() < 2 {
        return Ok(None);
    }
    let workers = workers.min(ranges.len());
    // Under one lock: each range's result, how many were handed over, whether to stop.
    struct State<P> {
        slots: Vec<Option<Result<RangeFrames<P>>>>,
        consumed: usize,
        abort: bool,
    }
    let state = Mutex::new(State { slots: ranges.iter().map(|_| None).collect(), consumed: 0, abort: false });
    let changed = Condvar::new();
    let next = AtomicUsize::new(0);
    let stop = |state: &Mutex<State<P>>| {
        state.lock().expect("no poisoned state").abort = true;
        changed.notify_all();
    };
    let mut shown = Shown::of(&first);
    let readers: Vec<Mutex<Option<Mp4H264>>> = (0..workers).map(|_| Mutex::new(None)).collect();
    *readers[0].lock().expect("no poisoned reader") = Some(first);
    let result = std::thread::scope(|scope| {
        for reader in &readers {
            let (state, changed, next, ranges) = (&state, &changed, &next, &ranges);
            scope.spawn(move || {
                let mut reader = reader.lock().expect("no poisoned reader");
                loop {
                    let k = next.fetch_add(1, Ordering::SeqCst);
                    if k >= ranges.len() {
                        break;
                    }
                    // Not more than `workers` ranges ahead of the one handed over.
                    let mut s = state.lock().expect("no poisoned state");
                    while k >= s.consumed + workers && !s.abort {
                        s = changed.wait(s).expect("no poisoned state");
                    }
                    if s.abort {
                        break;
                    }
                    drop(s);
                    let aborted = || state.lock().map_or(true, |s| s.abort);
                    let r = (|| -> Result<RangeFrames<P>> {
                        if reader.is_none() {
                            *reader = Some(Mp4H264::open(path)?.map_err(|why| anyhow::anyhow!("{why}"))?);
                        }
                        let v = reader.as_mut().expect("opened");
                        let mut frames = Vec::with_capacity(ranges[k].len());
                        let (decoded, size) = v.decode_samples(path, ranges[k].clone(), &mut |t, img| {
                            ensure!(!aborted(), "stopped");
                            frames.push((t, process(img)));
                            Ok(())
                        })?;
                        Ok((frames, decoded, size))
                    })();
                    // An error is handed over in its range's turn (the frames before it first,
                    // as the sequential decoding gives them); this worker stops there.
                    let failed = r.is_err();
                    state.lock().expect("no poisoned state").slots[k] = Some(r);
                    changed.notify_all();
                    if failed {
                        break;
                    }
                }
            });
        }
        // Hands the ranges over in order.
        let handed = (|| -> Result<Handed> {
            let (mut decoded, mut size) = (0usize, None);
            for k in 0..ranges.len() {
                let mut s = state.lock().expect("no poisoned state");
                while s.slots[k].is_none() {
                    s = changed.wait(s).expect("no poisoned state");
                }
                let taken = s.slots[k].take().expect("a result");
                drop(s);
                let (frames, n, sz) = taken?;
                decoded += n;
                match (size, sz) {
                    (None, _) => size = sz,
                    (Some(a), Some(b)) if a != b => bail!(
                        "{}: frames from {} on are {}x{}, the first {}x{}",
                        path.display(),
                        ranges[k].start - 1,
                        b.0,
                        b.1,
                        a.0,
                        a.1
                    ),
                    _ => {}
                }
                for (t, p) in frames {
                    if let Some((i, seconds)) = shown.present(t) {
                        frame(i, seconds, p)?;
                    }
                }
                state.lock().expect("no poisoned state").consumed = k + 1;
                changed.notify_all();
            }
            Ok((decoded, size, shown.times))
        })();
        if handed.is_err() {
            stop(&state);
        }
        handed
    });
    let (decoded, size, shown) = result?;
    let v = readers[0].lock().expect("no poisoned reader");
    let v = v.as_ref().context("the first reader")?;
    v.finish(path, decoded, size, &shown).map(Some)
}

/// The NAL unit types of a length-prefixed sample (5: an IDR slice); a malformed one gives
/// those before the fault.
fn nal_types(bytes: &[u8], length_size: usize) -> Vec<u8> {
    let (mut types, mut k) = (Vec::new(), 0);
    while k + length_size <= bytes.len() {
        let len = bytes[k..k + length_size].iter().fold(0usize, |a, &b| (a << 8) | b as usize);
        k += length_size;
        match bytes.get(k) {
            Some(b) if len > 0 => types.push(b & 0x1f),
            _ => break,
        }
        k += len;
    }
    types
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
    let Probed { width, height, fps, rotation, streams, .. } = probe(path, &missing)?;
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
        if let Err(e) = crate::stop::check() {
            break Err(e);
        }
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
    Ok(VideoInfo { width, height, fps, frames: n, trimmed: 0, rotation, ignored_tracks: streams - 1 })
}

/// What ffprobe says of a file's first video stream: its frame size as ffmpeg outputs it
/// (turned upright), frame rate and display rotation, and how many video streams there are.
struct Probed {
    width: usize,
    height: usize,
    fps: f64,
    rotation: u16,
    streams: usize,
    /// Frames in the stream (its count where the container gives one, else duration x rate).
    frames: usize,
}

/// Asks `ffprobe` about `path` (`missing`: the error where it is not installed).
fn probe(path: &Path, missing: &dyn Fn(&str) -> anyhow::Error) -> Result<Probed> {
    let probe = Command::new("ffprobe")
        .args(["-v", "error", "-select_streams", "v", "-show_entries"])
        .args(["stream=width,height,avg_frame_rate,nb_frames,duration:stream_side_data=rotation:format=duration"])
        .args(["-of", "json"])
        .arg(path)
        .output()
        .map_err(|_| missing("ffprobe"))?;
    ensure!(
        probe.status.success(),
        "{}: not a readable video: {}",
        path.display(),
        String::from_utf8_lossy(&probe.stderr).trim()
    );
    let probed: serde_json::Value = serde_json::from_slice(&probe.stdout)
        .with_context(|| format!("{}: ffprobe's report is not JSON", path.display()))?;
    let streams = probed["streams"].as_array().cloned().unwrap_or_default();
    let Some(stream) = streams.first() else { bail!("{}: no video stream", path.display()) };
    let (width, height) = match (stream["width"].as_u64(), stream["height"].as_u64()) {
        (Some(w), Some(h)) if w > 0 && h > 0 => (w as usize, h as usize),
        _ => bail!("{}: no video stream", path.display()),
    };
    // ffmpeg turns the frames upright (its autorotation); its side data gives the display
    // matrix's angle counter-clockwise.
    let ccw =
        stream["side_data_list"].as_array().into_iter().flatten().find_map(|d| d["rotation"].as_f64()).unwrap_or(0.0);
    let rotation = ((-ccw / 90.0).round() as i64).rem_euclid(4) as u16 * 90;
    let (width, height) = if rotation % 180 == 90 { (height, width) } else { (width, height) };
    let fps = stream["avg_frame_rate"]
        .as_str()
        .and_then(|r| {
            let (a, b) = r.split_once('/').unwrap_or((r, "1"));
            Some(a.parse::<f64>().ok()? / b.parse::<f64>().ok()?)
        })
        .filter(|f| f.is_finite() && *f > 0.0)
        .with_context(|| format!("{}: the video stream has no frame rate", path.display()))?;
    let number = |v: &serde_json::Value| v.as_str().and_then(|s| s.parse::<f64>().ok()).filter(|x| x.is_finite());
    let frames = number(&stream["nb_frames"])
        .or_else(|| Some(number(&stream["duration"]).or_else(|| number(&probed["format"]["duration"]))? * fps))
        .map_or(0, |n| n.round() as usize);
    Ok(Probed { width, height, fps, rotation, streams: streams.len(), frames })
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
