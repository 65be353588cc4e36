//! TensorBoard event files, what `tensorboard --logdir runs` shows live: TFRecord framing
//! (the length as u64 little-endian, its masked CRC-32C, the data, the data's masked CRC-32C)
//! around `Event` protocol buffers that hold scalar and PNG image `Summary` values. The
//! messages are TensorFlow's `event.proto` and `summary.proto` (only the fields written here,
//! with their field numbers), encoded by `prost`.
//!
//! One events file per run folder; a resumed run rewrites it without what the resume will
//! log again ([`EventWriter::open`]'s `keep`), then appends, so no step is shown twice.

use std::fs::{self, File};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

use anyhow::{Context, Result};
use prost::Message;

/// `tensorflow.Event`.
#[derive(Clone, PartialEq, prost::Message)]
pub struct Event {
    /// Seconds since the Unix epoch.
    #[prost(double, tag = "1")]
    pub wall_time: f64,
    /// The training step the values belong to.
    #[prost(int64, tag = "2")]
    pub step: i64,
    /// What the event holds.
    #[prost(oneof = "event::What", tags = "3, 5")]
    pub what: Option<event::What>,
}

/// `tensorflow.Event`'s `what`.
pub mod event {
    /// A file's first event names the format version; the rest hold summaries.
    #[derive(Clone, PartialEq, prost::Oneof)]
    pub enum What {
        /// `file_version`: `brain.Event:2`.
        #[prost(string, tag = "3")]
        FileVersion(String),
        /// `summary`.
        #[prost(message, tag = "5")]
        Summary(super::Summary),
    }
}

/// `tensorflow.Summary`: tagged values of one step.
#[derive(Clone, PartialEq, prost::Message)]
pub struct Summary {
    /// The values.
    #[prost(message, repeated, tag = "1")]
    pub value: Vec<Value>,
}

/// `tensorflow.Summary.Value`.
#[derive(Clone, PartialEq, prost::Message)]
pub struct Value {
    /// The name TensorBoard groups by (`train/loss`).
    #[prost(string, tag = "1")]
    pub tag: String,
    /// A scalar or an image.
    #[prost(oneof = "value::Kind", tags = "2, 4")]
    pub kind: Option<value::Kind>,
}

/// `tensorflow.Summary.Value`'s `value`.
pub mod value {
    /// The kinds written here.
    #[derive(Clone, PartialEq, prost::Oneof)]
    pub enum Kind {
        /// `simple_value`: a scalar.
        #[prost(float, tag = "2")]
        SimpleValue(f32),
        /// `image`.
        #[prost(message, tag = "4")]
        Image(super::Image),
    }
}

/// `tensorflow.Summary.Image`: an encoded (PNG) image.
#[derive(Clone, PartialEq, prost::Message)]
pub struct Image {
    /// Pixels.
    #[prost(int32, tag = "1")]
    pub height: i32,
    /// Pixels.
    #[prost(int32, tag = "2")]
    pub width: i32,
    /// Channels: 3 for RGB.
    #[prost(int32, tag = "3")]
    pub colorspace: i32,
    /// The PNG file's bytes.
    #[prost(bytes = "vec", tag = "4")]
    pub encoded_image_string: Vec<u8>,
}

/// TFRecord's masked CRC-32C (TensorFlow's `crc32c::Mask`).
pub fn masked_crc(bytes: &[u8]) -> u32 {
    let crc = crc32c::crc32c(bytes);
    crc.rotate_right(15).wrapping_add(0xa282_ead8)
}

/// One TFRecord around `data`.
pub fn frame(data: &[u8]) -> Vec<u8> {
    let len = (data.len() as u64).to_le_bytes();
    let mut out = Vec::with_capacity(data.len() + 16);
    out.extend_from_slice(&len);
    out.extend_from_slice(&masked_crc(&len).to_le_bytes());
    out.extend_from_slice(data);
    out.extend_from_slice(&masked_crc(data).to_le_bytes());
    out
}

/// The records of a TFRecord file's bytes, up to the first that is torn or fails its
/// checksums (a run killed mid-write), and whether one did.
pub fn records(bytes: &[u8]) -> (Vec<&[u8]>, bool) {
    let mut out = Vec::new();
    let mut at = 0;
    while at < bytes.len() {
        let Some(head) = bytes.get(at..at + 12) else { return (out, true) };
        let len_bytes: [u8; 8] = head[..8].try_into().expect("8 bytes");
        if masked_crc(&len_bytes) != u32::from_le_bytes(head[8..12].try_into().expect("4 bytes")) {
            return (out, true);
        }
        let len = u64::from_le_bytes(len_bytes) as usize;
        let Some(data) = bytes.get(at + 12..at + 12 + len) else { return (out, true) };
        let Some(crc) = bytes.get(at + 12 + len..at + 16 + len) else { return (out, true) };
        if masked_crc(data) != u32::from_le_bytes(crc.try_into().expect("4 bytes")) {
            return (out, true);
        }
        out.push(data);
        at += 16 + len;
    }
    (out, false)
}

/// Whether `name` is an events file (TensorBoard reads names that hold `tfevents`).
fn is_events_file(name: &str) -> bool {
    name.starts_with("events.out.tfevents.")
}

/// Which values of earlier events a resumed run keeps: `keep(tag, step)`.
pub type Keep<'a> = &'a dyn Fn(&str, i64) -> bool;

/// An image to log: interleaved 8-bit RGB.
#[derive(Clone, Debug)]
pub struct Picture {
    /// Its TensorBoard tag (`val/disp_0`).
    pub tag: String,
    /// Pixels.
    pub width: usize,
    /// Pixels.
    pub height: usize,
    /// `[H, W, 3]`.
    pub rgb: Vec<u8>,
}

/// Appends events to a run's events file.
pub struct EventWriter {
    file: File,
    path: PathBuf,
}

impl EventWriter {
    /// Opens the events file of the folder `dir` (created if needed). A new run (`keep`
    /// `None`) starts a file; a resumed run keeps, of the events files there, the values for
    /// which `keep(tag, step)` holds (once per tag and step), written as one new file that
    /// replaces them (a torn last record is dropped; their count is returned with the writer).
    pub fn open(dir: &Path, keep: Option<Keep>) -> Result<(Self, usize)> {
        fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
        let mut old: Vec<PathBuf> = fs::read_dir(dir)
            .with_context(|| format!("cannot list {}", dir.display()))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.file_name().and_then(|n| n.to_str()).is_some_and(is_events_file))
            .collect();
        old.sort();
        let mut kept = Vec::new();
        let mut torn = 0;
        if let Some(keep) = keep {
            for path in &old {
                let bytes = fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
                let (recs, cut) = records(&bytes);
                torn += cut as usize;
                for rec in recs {
                    let mut event = Event::decode(rec)
                        .with_context(|| format!("{}: a record that is not a TensorBoard event", path.display()))?;
                    if let Some(event::What::Summary(s)) = &mut event.what {
                        s.value.retain(|v| keep(&v.tag, event.step));
                        kept.push(event);
                    }
                }
            }
        }
        // A value logged twice at one step (a rewrite cut short before the old files went)
        // is kept once, as last written; events left empty go.
        let mut seen = std::collections::HashSet::new();
        for e in kept.iter_mut().rev() {
            if let Some(event::What::Summary(s)) = &mut e.what {
                s.value.retain(|v| seen.insert((v.tag.clone(), e.step)));
            }
        }
        kept.retain(|e| matches!(&e.what, Some(event::What::Summary(s)) if !s.value.is_empty()));
        let path = dir.join(new_name(dir));
        let mut bytes = frame(
            &Event { wall_time: now(), step: 0, what: Some(event::What::FileVersion("brain.Event:2".into())) }
                .encode_to_vec(),
        );
        for e in &kept {
            bytes.extend(frame(&e.encode_to_vec()));
        }
        crate::io::write_bytes_atomic(&path, &bytes)?;
        for p in old {
            fs::remove_file(&p).with_context(|| format!("cannot remove {}", p.display()))?;
        }
        let file = fs::OpenOptions::new()
            .append(true)
            .open(&path)
            .with_context(|| format!("cannot open {} for appending", path.display()))?;
        Ok((Self { file, path }, torn))
    }

    /// The events file written.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Writes scalars of `step` (one event, unbuffered: a live TensorBoard sees it at once).
    pub fn scalars(&mut self, step: usize, values: &[(String, f32)]) -> Result<()> {
        let value = values
            .iter()
            .map(|(tag, v)| Value { tag: tag.clone(), kind: Some(value::Kind::SimpleValue(*v)) })
            .collect();
        self.write(step, value)
    }

    /// Writes pictures of `step` as PNGs.
    pub fn images(&mut self, step: usize, images: &[Picture]) -> Result<()> {
        let mut value = Vec::with_capacity(images.len());
        for Picture { tag, width: w, height: h, rgb } in images {
            let png = crate::io::rgb_png_bytes(*w, *h, rgb).with_context(|| format!("the {tag} image"))?;
            let img = Image { height: *h as i32, width: *w as i32, colorspace: 3, encoded_image_string: png };
            value.push(Value { tag: tag.clone(), kind: Some(value::Kind::Image(img)) });
        }
        self.write(step, value)
    }

    fn write(&mut self, step: usize, value: Vec<Value>) -> Result<()> {
        if value.is_empty() {
            return Ok(());
        }
        let event = Event { wall_time: now(), step: step as i64, what: Some(event::What::Summary(Summary { value })) };
        self.file
            .write_all(&frame(&event.encode_to_vec()))
            .with_context(|| format!("cannot write {}", self.path.display()))
    }
}

/// The numbers of a JSON record as scalars tagged `prefix/key/subkey` (array elements by
/// index), leaving out `leave_out` keys at the top level and everything that is not a number.
pub fn json_scalars(prefix: &str, record: &serde_json::Value, leave_out: &[&str]) -> Vec<(String, f32)> {
    fn walk(tag: String, v: &serde_json::Value, out: &mut Vec<(String, f32)>) {
        match v {
            serde_json::Value::Number(n) => out.extend(n.as_f64().map(|x| (tag, x as f32))),
            serde_json::Value::Array(a) => a.iter().enumerate().for_each(|(i, x)| walk(format!("{tag}/{i}"), x, out)),
            serde_json::Value::Object(m) => m.iter().for_each(|(k, x)| walk(format!("{tag}/{k}"), x, out)),
            _ => {}
        }
    }
    let mut out = Vec::new();
    if let serde_json::Value::Object(m) = record {
        for (k, v) in m.iter().filter(|(k, _)| !leave_out.contains(&k.as_str())) {
            // A record's body under its own kind (`"intrinsics": {..}`) is not named twice.
            walk(if k == prefix { prefix.to_string() } else { format!("{prefix}/{k}") }, v, &mut out);
        }
    }
    out
}

fn now() -> f64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map_or(0.0, |d| d.as_secs_f64())
}

/// `events.out.tfevents.<seconds>.swindepth[.<n>]`, a name not yet in `dir` (TensorBoard
/// reads the files of a folder in name order).
fn new_name(dir: &Path) -> String {
    let secs = now() as u64;
    let base = format!("events.out.tfevents.{secs:010}.swindepth");
    (0..)
        .map(|n| if n == 0 { base.clone() } else { format!("{base}.{n}") })
        .find(|n| !dir.join(n).exists())
        .expect("a free name")
}
