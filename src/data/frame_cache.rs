//! Decoded video frames on disk at the training size, so that hours of footage train in
//! bounded memory. A video is decoded once into an entry of the cache folder (the run's
//! `frame-cache/`, or `--frame-cache DIR` shared between runs): `frames.rgb`, the kept frames
//! as raw 8-bit RGB rows one after another (each `width x height x 3` bytes, the decoded frame
//! to the bit), and `index.json`, what they were made from and what the decoding pass found
//! (each frame's stored index and time, the frames dropped, the notes). Frames are read back
//! per sample with one positioned read (`pread`): no codec, no memory map, nothing kept
//! resident but the page cache the kernel may drop.
//!
//! An entry is named by the video's file name and a hash of what selects its frames (its
//! path, the training size, `--fps`, the static threshold), and reused only when the video's
//! size and modification time are still the ones recorded; one that no longer matches is
//! decoded again (said in a message). An entry is written to a temporary folder, fsynced and
//! renamed into place: a killed or failed decoding leaves no entry, and the next run removes
//! the temporary folders of processes that no longer run.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail, ensure};
use image::RgbImage;

/// The layout version of an entry (an older one is decoded again).
const VERSION: u32 = 2;

/// The frames file of an entry.
const FRAMES: &str = "frames.rgb";
/// The index of an entry.
const INDEX: &str = "index.json";

/// What an entry was made from: all of it must match for the entry to be reused.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Key {
    /// The video, resolved (symbolic links followed).
    #[serde(with = "crate::io::json_path")]
    pub source: PathBuf,
    /// Its size in bytes when it was decoded.
    pub source_bytes: u64,
    /// Its modification time (nanoseconds since 1970) when it was decoded.
    pub source_modified_ns: u64,
    /// The training width the frames were cropped and resized to.
    pub width: usize,
    /// The training height.
    pub height: usize,
    /// `--fps`: which frames were kept by time.
    pub fps: Option<f64>,
    /// The static-frame threshold: which frames were kept by motion.
    pub static_threshold: f64,
    /// A stereo rig's second view keeps the frames its first view kept: a hash of their
    /// stored indices (`None`: kept by `fps` and `static_threshold`).
    #[serde(default)]
    pub selection: Option<u64>,
    /// The entry layout's version.
    pub version: u32,
}

impl Key {
    /// The key of `source` as it is now, for frames at `width x height` kept with `fps` and
    /// `static_threshold`.
    pub fn of(source: &Path, (width, height): (usize, usize), fps: Option<f64>, static_threshold: f64) -> Result<Self> {
        let resolved = crate::io::resolved(source)?;
        let meta = std::fs::metadata(&resolved).with_context(|| format!("cannot read {}", source.display()))?;
        let modified = meta
            .modified()
            .ok()
            .and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok())
            .map_or(0, |d| d.as_nanos() as u64);
        Ok(Self {
            source: resolved,
            source_bytes: meta.len(),
            source_modified_ns: modified,
            width,
            height,
            fps,
            static_threshold,
            selection: None,
            version: VERSION,
        })
    }

    /// The entry's folder name: the video's file name and a hash of what selects the frames
    /// (not the video's size and time: a changed video finds its old entry and replaces it).
    fn entry_name(&self) -> String {
        let mut selects = serde_json::json!([self.source, self.width, self.height, self.fps, self.static_threshold]);
        if let Some(h) = self.selection {
            selects.as_array_mut().expect("an array").push(h.into());
        }
        let name = self.source.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        format!("{name}-{:016x}", fnv1a(selects.to_string().as_bytes()))
    }

    /// Bytes of one frame.
    pub fn frame_bytes(&self) -> u64 {
        (self.width * self.height * 3) as u64
    }
}

/// FNV-1a, 64 bits: a hash that stays the same across builds and platforms (entry names).
pub fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, &b| (h ^ b as u64).wrapping_mul(0x100_0000_01b3))
}

/// What the decoding pass found, stored in the index beside the frames.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Contents {
    /// The video's frame size `(width, height)` as shown.
    pub stored_size: (usize, usize),
    /// Each kept frame's index among the decoded ones.
    pub stored_index: Vec<usize>,
    /// Each kept frame's time in seconds.
    pub times: Vec<f64>,
    /// Frames the video held (decoded), kept or not.
    pub decoded: usize,
    /// Frames dropped as static.
    pub dropped_static: usize,
    /// Frames dropped by `--fps`.
    pub dropped_fps: usize,
    /// How the video was read ([`super::video::VideoInfo::notes`]).
    pub notes: Vec<String>,
}

/// The index file: the key and the contents.
#[derive(serde::Serialize, serde::Deserialize)]
struct Index {
    key: Key,
    contents: Contents,
}

/// The kept frames of an entry, read per frame.
pub struct Frames {
    file: File,
    path: PathBuf,
    width: usize,
    height: usize,
    count: usize,
}

impl Frames {
    /// Opens `path` holding `count` frames of `width x height` (its length checked).
    fn open(path: &Path, width: usize, height: usize, count: usize) -> Result<Self> {
        let file = File::open(path).with_context(|| format!("cannot open {}", path.display()))?;
        let len = file.metadata().with_context(|| format!("cannot read {}", path.display()))?.len();
        let want = (width * height * 3 * count) as u64;
        ensure!(len == want, "{}: {len} bytes, {count} frames of {width}x{height} are {want}", path.display());
        Ok(Self { file, path: path.to_path_buf(), width, height, count })
    }

    /// Frames held.
    pub fn len(&self) -> usize {
        self.count
    }

    /// Whether it holds no frame.
    pub fn is_empty(&self) -> bool {
        self.count == 0
    }

    /// Kept frame `i`, as decoded (one positioned read; safe from several threads at once).
    pub fn read(&self, i: usize) -> Result<RgbImage> {
        ensure!(i < self.count, "{}: frame {i} of {}", self.path.display(), self.count);
        let bytes = self.width * self.height * 3;
        let mut buf = vec![0u8; bytes];
        read_at(&self.file, &mut buf, (i * bytes) as u64)
            .with_context(|| format!("{}: cannot read frame {i} (changed or truncated?)", self.path.display()))?;
        Ok(RgbImage::from_raw(self.width as u32, self.height as u32, buf).expect("the buffer of one frame"))
    }
}

#[cfg(unix)]
fn read_at(file: &File, buf: &mut [u8], offset: u64) -> std::io::Result<()> {
    std::os::unix::fs::FileExt::read_exact_at(file, buf, offset)
}

#[cfg(not(unix))]
fn read_at(file: &File, buf: &mut [u8], offset: u64) -> std::io::Result<()> {
    use std::io::{Read, Seek};
    let mut f = file.try_clone()?;
    f.seek(std::io::SeekFrom::Start(offset))?;
    f.read_exact(buf)
}

/// An entry being written: frames appended in order into a temporary folder; nothing is
/// left if it is dropped unfinished.
pub struct Writer {
    tmp: PathBuf,
    dir: PathBuf,
    frames: BufWriter<File>,
    key: Key,
    count: usize,
}

impl Writer {
    /// Appends the next kept frame (of the key's size).
    pub fn push(&mut self, img: &RgbImage) -> Result<()> {
        ensure!(
            (img.width() as usize, img.height() as usize) == (self.key.width, self.key.height),
            "a frame of {}x{} for a cache of {}x{}",
            img.width(),
            img.height(),
            self.key.width,
            self.key.height
        );
        self.frames.write_all(img.as_raw()).with_context(|| {
            format!("cannot write the frame cache {} (is the disk full?)", self.tmp.join(FRAMES).display())
        })?;
        self.count += 1;
        Ok(())
    }

    /// Completes the entry (frames and index fsynced, the folder renamed into place) and
    /// opens it for reading.
    pub fn finish(mut self, contents: Contents) -> Result<Frames> {
        ensure!(
            contents.stored_index.len() == self.count,
            "{} frames kept, {} written",
            contents.stored_index.len(),
            self.count
        );
        let frames_path = self.tmp.join(FRAMES);
        let fail = |e: std::io::Error| anyhow::anyhow!("cannot write the frame cache {}: {e}", frames_path.display());
        self.frames.flush().map_err(fail)?;
        self.frames.get_ref().sync_all().map_err(fail)?;
        let index = Index { key: self.key.clone(), contents };
        crate::io::write_atomic(&self.tmp.join(INDEX), |w| Ok(serde_json::to_writer(w, &index)?))?;
        if self.dir.exists() {
            // A stale entry (its video changed), or one another run finished meanwhile.
            std::fs::remove_dir_all(&self.dir).with_context(|| format!("cannot remove {}", self.dir.display()))?;
        }
        std::fs::rename(&self.tmp, &self.dir).with_context(|| format!("cannot write {}", self.dir.display()))?;
        if let Some(parent) = self.dir.parent() {
            crate::io::sync_dir(parent)?;
        }
        Frames::open(&self.dir.join(FRAMES), self.key.width, self.key.height, self.count)
    }
}

impl Drop for Writer {
    fn drop(&mut self) {
        // Finished: the folder was renamed and this removes nothing.
        let _ = std::fs::remove_dir_all(&self.tmp);
    }
}

/// What the cache holds for a key.
pub enum Lookup {
    /// A matching entry: its frames and contents.
    Hit(Frames, Contents),
    /// None (or a stale one, and why): a writer for a new entry.
    Miss(Writer, Option<String>),
}

/// Looks `key` up in the cache folder `dir`: the entry when it matches, else a writer for a
/// new one, after checking that about `estimate` frames fit on its disk. Temporary entries of
/// processes that no longer run are removed first.
pub fn lookup(dir: &Path, key: &Key, estimate: usize) -> Result<Lookup> {
    remove_dead_tmps(dir);
    let entry = dir.join(key.entry_name());
    let stale = match read_index(&entry) {
        Ok(None) => None,
        Ok(Some(index)) if index.key == *key => {
            let n = index.contents.stored_index.len();
            match Frames::open(&entry.join(FRAMES), key.width, key.height, n) {
                Ok(frames) => return Ok(Lookup::Hit(frames, index.contents)),
                Err(e) => Some(format!("{e:#}")),
            }
        }
        Ok(Some(index)) => Some(mismatch(&index.key, key)),
        Err(e) => Some(format!("{e:#}")),
    };
    // Refused before anything is created.
    check_space(dir, key, estimate, crate::io::free_space(dir))?;
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create the frame cache {}", dir.display()))?;
    let tmp = crate::io::tmp_path(&entry);
    let _ = std::fs::remove_dir_all(&tmp);
    std::fs::create_dir_all(&tmp).with_context(|| format!("cannot create {}", tmp.display()))?;
    let file =
        File::create(tmp.join(FRAMES)).with_context(|| format!("cannot create {}", tmp.join(FRAMES).display()))?;
    let writer =
        Writer { tmp, dir: entry, frames: BufWriter::with_capacity(1 << 20, file), key: key.clone(), count: 0 };
    Ok(Lookup::Miss(writer, stale))
}

/// Refuses an entry of `frames` frames of `key` where the cache folder `dir`'s disk has
/// `free` bytes (less a margin of 1%, at least 64 MiB, for everything else the run writes).
pub fn check_space(dir: &Path, key: &Key, frames: usize, free: Option<u64>) -> Result<()> {
    let Some(free) = free else { return Ok(()) };
    let need = frames as u64 * key.frame_bytes();
    let margin = (free / 100).max(64 << 20);
    if need + margin > free {
        bail!(
            "{}: its frame cache needs about {} ({frames} frames at {}x{}), and {} has {} free: free space, give \
             --frame-cache DIR on a larger disk, or keep fewer frames (--fps)",
            key.source.display(),
            crate::io::human_bytes(need as u128),
            key.width,
            key.height,
            dir.display(),
            crate::io::human_bytes(free as u128)
        );
    }
    Ok(())
}

/// Why an entry made from `old` is not reused for `new`.
fn mismatch(old: &Key, new: &Key) -> String {
    if old.version != new.version {
        return format!("it is of an older layout ({} < {})", old.version, new.version);
    }
    if (old.source_bytes, old.source_modified_ns) != (new.source_bytes, new.source_modified_ns) {
        return match old.source_bytes == new.source_bytes {
            true => "the video was modified since its frames were cached".into(),
            false => format!(
                "the video changed since its frames were cached ({} bytes then, {} now)",
                old.source_bytes, new.source_bytes
            ),
        };
    }
    "it was made with other options".into()
}

/// An entry's index, `None` where there is no entry.
fn read_index(entry: &Path) -> Result<Option<Index>> {
    let path = entry.join(INDEX);
    if !entry.exists() {
        return Ok(None);
    }
    let text = std::fs::read_to_string(&path).with_context(|| format!("cannot read {}", path.display()))?;
    let index = serde_json::from_str(&text).with_context(|| format!("{}: not a frame cache index", path.display()))?;
    Ok(Some(index))
}

/// Removes the temporary entries (`.NAME.PID.tmp`) of processes that no longer run.
fn remove_dead_tmps(dir: &Path) {
    let Ok(list) = std::fs::read_dir(dir) else { return };
    for entry in list.flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        let pid = name.strip_suffix(".tmp").and_then(|n| n.rsplit('.').next()).and_then(|p| p.parse::<u32>().ok());
        if let Some(pid) = pid
            && name.starts_with('.')
            && pid != std::process::id()
            && !Path::new(&format!("/proc/{pid}")).exists()
            && Path::new("/proc/self").exists()
        {
            let _ = std::fs::remove_dir_all(entry.path());
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn key(dir: &Path) -> Key {
        let src = dir.join("clip.mp4");
        std::fs::write(&src, b"not a video: only its size and time matter here").unwrap();
        Key::of(&src, (8, 4), Some(10.0), 0.01).unwrap()
    }

    fn frame(v: u8) -> RgbImage {
        RgbImage::from_fn(8, 4, |x, y| image::Rgb([v, x as u8, y as u8]))
    }

    #[test]
    fn an_entry_is_written_reused_and_rebuilt_when_its_video_changes() {
        let dir = std::env::temp_dir().join(format!("swindepth-frame-cache-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let k = key(&dir);
        let cache = dir.join("cache");
        let Lookup::Miss(mut w, None) = lookup(&cache, &k, 3).unwrap() else { panic!("a new cache has no entry") };
        for v in [10, 20, 30] {
            w.push(&frame(v)).unwrap();
        }
        let contents = Contents { stored_index: vec![0, 2, 4], times: vec![0.0, 0.1, 0.2], ..Contents::default() };
        let frames = w.finish(contents.clone()).unwrap();
        assert_eq!(frames.read(1).unwrap(), frame(20));
        // Reused as it is, frames to the byte.
        let Lookup::Hit(frames, c) = lookup(&cache, &k, 3).unwrap() else { panic!("the entry is reused") };
        assert_eq!((c, frames.read(2).unwrap()), (contents, frame(30)));
        assert!(frames.read(3).is_err(), "past the last frame");
        // An unfinished writer leaves nothing; other options make another entry.
        let other = Key { fps: None, ..k.clone() };
        let Lookup::Miss(mut w, None) = lookup(&cache, &other, 1).unwrap() else { panic!("another entry") };
        w.push(&frame(1)).unwrap();
        drop(w);
        assert_eq!(std::fs::read_dir(&cache).unwrap().count(), 1, "only the finished entry");
        // The video changes: the entry is stale, and says why.
        std::fs::write(&k.source, b"another video").unwrap();
        let changed = Key::of(&k.source, (8, 4), Some(10.0), 0.01).unwrap();
        let Lookup::Miss(_, Some(why)) = lookup(&cache, &changed, 1).unwrap() else { panic!("a stale entry") };
        assert!(why.contains("changed"), "{why}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn an_entry_that_does_not_fit_is_refused_naming_the_sizes() {
        let dir = std::env::temp_dir().join(format!("swindepth-frame-space-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let k = key(&dir);
        // 8x4 frames of 96 bytes: 11.2 million of them are 1.1 GB.
        let e = check_space(&dir, &k, 11_184_811, Some(512 << 20)).unwrap_err().to_string();
        assert!(e.contains("clip.mp4") && e.contains("1.1 GB") && e.contains("--frame-cache"), "{e}");
        assert!(check_space(&dir, &k, 10_000, Some(512 << 20)).is_ok());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
