//! Predicting files as `swindepth predict` does (and the Python package's `predict`): the
//! images of a folder (or one image, or a video's frames) through the network in batches, each
//! written as `<stem>_disp.png` (magma, named as Monodepth2's `test_simple.py` names them) and,
//! as asked, `<stem>_disp.npy` and a coloured point cloud `<stem>.ply`; a video also as
//! `<stem>_depth.mp4`. Reading runs ahead on one thread and writing behind on another, both
//! overlapped with the network.

use std::ffi::{OsStr, OsString};
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};

use super::Predictor;

/// What to write per image besides its disparity picture.
#[derive(Clone, Debug, Default)]
pub struct Outputs {
    /// `<stem>_disp.npy` (float32, the image's size).
    pub npy: bool,
    /// `<stem>.ply`: a coloured point cloud at the predicted depth.
    pub ply: bool,
    /// The camera for `ply`, `fx, fy, cx, cy` in pixels of the input (else `<stem>.cam.txt`,
    /// `cam.txt` in its folder, or `learned`).
    pub intrinsics: Option<[f64; 4]>,
    /// A run's learned intrinsics (`intrinsics.json` beside its weights), where they are.
    pub learned: Option<PathBuf>,
    /// In a folder, only the images with this extension (any case; Monodepth2's
    /// `test_simple.py --ext`); all jpg, jpeg and png where `None`.
    pub ext: Option<String>,
}

/// What the caller hears while files are predicted: messages (files skipped, how a video was
/// read, an image that failed) and progress (items done, of how many: 0 while unknown).
pub struct Hooks<'a> {
    /// A line for the user.
    pub message: &'a (dyn Fn(&str) + Sync),
    /// `(done, total)` after each item.
    pub progress: &'a (dyn Fn(u64, u64) + Sync),
}

/// What [`predict_files`] wrote.
#[derive(Clone, Debug, serde::Serialize)]
pub struct Report {
    /// The output folder.
    pub out: PathBuf,
    /// Images or frames whose outputs were written.
    pub written: usize,
    /// Images that could not be read or written, each with its error (a folder's bad image
    /// is its own error, not the run's).
    pub failed: Vec<String>,
    /// A video's depth video (`<stem>_depth.mp4`), where the input was a video.
    pub video: Option<PathBuf>,
}

/// Predicts `input` (an image, a folder of images or a video) into `out` (created if
/// missing; default: the input's folder, as `test_simple.py`), `batch` images at a time.
/// The camera for point clouds is checked for every input before any work. A folder's
/// image that fails is reported in [`Report::failed`]; anything else is an error.
pub fn predict_files(
    predictor: &Predictor,
    input: &Path,
    out: Option<&Path>,
    outputs: &Outputs,
    batch: usize,
    hooks: &Hooks,
) -> Result<Report> {
    anyhow::ensure!(batch >= 1, "the batch must be at least 1 image");
    if let Some(k) = &outputs.intrinsics {
        crate::data::sequences::check_given_intrinsics(k)?;
    }
    if input.is_file() && crate::data::video::is_video(input) {
        let out = out.map(Path::to_path_buf).unwrap_or_else(|| input.parent().map(PathBuf::from).unwrap_or_default());
        std::fs::create_dir_all(&out).with_context(|| format!("cannot create {}", out.display()))?;
        let (frames, video) = predict_video(predictor, input, &out, outputs, batch, hooks)?;
        return Ok(Report { out, written: frames as usize, failed: Vec::new(), video: Some(video) });
    }
    let (images, default_out) = inputs(input, outputs.ext.as_deref(), hooks)?;
    let out = out.map(Path::to_path_buf).unwrap_or(default_out);
    std::fs::create_dir_all(&out).with_context(|| format!("cannot create {}", out.display()))?;
    let stems = output_stems(&images);
    // Every image's camera before any work (the sizes from the headers): a bad --intrinsics
    // or cam.txt is one error, not one per image after the network ran.
    let total = images.len() as u64;
    let (failed, done) = (std::sync::Mutex::new(Vec::new()), std::sync::atomic::AtomicU64::new(0));
    let cameras: Vec<Option<[f64; 4]>> = match outputs.ply {
        true => images
            .iter()
            .map(|p| match image::image_dimensions(p) {
                // Its read fails in the pipeline, as that image's own error.
                Err(_) => Ok(None),
                Ok((w, h)) => camera(outputs, p, (w as usize, h as usize)).map(Some),
            })
            .collect::<Result<_>>()?,
        false => vec![None; images.len()],
    };
    let produce = |send: &mut dyn FnMut(usize, Result<image::RgbImage>) -> Result<()>| {
        for (i, path) in images.iter().enumerate() {
            crate::stop::check()?;
            send(i, crate::io::open_rgb8(path))?;
        }
        Ok(())
    };
    let consume = |i: usize, result: Result<(image::RgbImage, crate::map::Map)>| {
        let written = result.and_then(|(img, disp)| {
            anyhow::ensure!(!outputs.ply || cameras[i].is_some(), "{}: no readable header", images[i].display());
            write_outputs(predictor, &img, &disp, &out, &stems[i], outputs, cameras[i])
        });
        if let Err(e) = written {
            (hooks.message)(&format!("error: {e:#}"));
            failed.lock().unwrap_or_else(|e| e.into_inner()).push(format!("{e:#}"));
        }
        let n = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
        (hooks.progress)(n, total);
        Ok(())
    };
    pipeline(predictor, batch, produce, consume)?;
    let failed = failed.into_inner().unwrap_or_else(|e| e.into_inner());
    Ok(Report { out, written: images.len() - failed.len(), failed, video: None })
}

/// Whether `p` has an image extension (jpg, jpeg, png, any case).
fn has_image_ext(p: &Path) -> bool {
    let ext = p.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase);
    matches!(ext.as_deref(), Some("jpg" | "jpeg" | "png"))
}

/// Whether `p` is one of predict's outputs (`<stem>_disp.png`).
fn is_output(p: &Path) -> bool {
    p.file_stem().is_some_and(|s| s.as_encoded_bytes().ends_with(b"_disp"))
}

/// The images to predict and the default output folder. In a folder, files named
/// `*_disp.*` (predict's own outputs; `test_simple.py` skips them too) are left out, with a
/// message.
fn inputs(input: &Path, ext: Option<&str>, hooks: &Hooks) -> Result<(Vec<PathBuf>, PathBuf)> {
    if input.is_dir() {
        let entries: Vec<PathBuf> = std::fs::read_dir(input)
            .with_context(|| format!("cannot list {}", input.display()))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .collect();
        let videos = entries.iter().filter(|p| p.is_file() && crate::data::video::is_video(p)).count();
        if videos > 0 {
            (hooks.message)(&format!(
                "skipping {videos} video(s) in {}: a folder is predicted image by image; give each video as the input",
                input.display()
            ));
        }
        let wanted = |p: &Path| match ext {
            Some(e) => p.extension().is_some_and(|x| x.eq_ignore_ascii_case(e.trim_start_matches('.'))),
            None => true,
        };
        let files: Vec<PathBuf> =
            entries.into_iter().filter(|p| p.is_file() && has_image_ext(p) && wanted(p)).collect();
        let (outputs, mut v): (Vec<PathBuf>, Vec<PathBuf>) = files.into_iter().partition(|p| is_output(p));
        v.sort();
        if !outputs.is_empty() {
            (hooks.message)(&format!(
                "skipping {} files named *_disp.* in {} (predict's outputs)",
                outputs.len(),
                input.display()
            ));
        }
        match ext {
            Some(e) => anyhow::ensure!(!v.is_empty(), "{}: no .{e} images (--ext)", input.display()),
            None => anyhow::ensure!(!v.is_empty(), "{}: no jpg or png images", input.display()),
        }
        Ok((v, input.to_path_buf()))
    } else {
        anyhow::ensure!(input.is_file(), "{}: no such image or folder", input.display());
        Ok((vec![input.to_path_buf()], input.parent().map(PathBuf::from).unwrap_or_default()))
    }
}

/// The output stem of each image: its file stem (as the file system has it: names that are
/// not UTF-8 stay distinct), or `<stem>_<ext>` where two inputs share a stem (`a.png` and
/// `a.jpg` give `a_png_disp.png` and `a_jpg_disp.png`), with `_<n>` added where that still
/// collides: two inputs never write one output.
fn output_stems(images: &[PathBuf]) -> Vec<OsString> {
    let stem = |p: &PathBuf| p.file_stem().map_or_else(|| OsString::from("image"), OsString::from);
    let stems: Vec<OsString> = images.iter().map(stem).collect();
    let mut out: Vec<OsString> = images
        .iter()
        .zip(&stems)
        .map(|(p, s)| {
            let mut s = s.clone();
            if stems.iter().filter(|t| **t == s).count() > 1 {
                s.push("_");
                s.push(p.extension().unwrap_or_default());
            }
            s
        })
        .collect();
    for i in 0..out.len() {
        if out[..i].contains(&out[i]) {
            let base = out[i].clone();
            let mut n = 2;
            out[i] = loop {
                let mut candidate = base.clone();
                candidate.push(format!("_{n}"));
                if !out.contains(&candidate) {
                    break candidate;
                }
                n += 1;
            };
        }
    }
    out
}

/// `name` followed by `suffix` (an output file name from an output stem).
fn with_suffix(name: &OsStr, suffix: &str) -> OsString {
    let mut s = name.to_os_string();
    s.push(suffix);
    s
}

/// The camera of `input` for `--ply`: `--intrinsics`, else `<stem>.cam.txt` beside it, else
/// `cam.txt` in its folder, else the run's learned intrinsics.
fn camera(outputs: &Outputs, input: &Path, size: (usize, usize)) -> Result<[f64; 4]> {
    if let Some(k) = outputs.intrinsics {
        crate::data::sequences::check_principal_point(&k, size)
            .with_context(|| format!("--intrinsics for {}", input.display()))?;
        return Ok(k);
    }
    let own = with_suffix(input.file_stem().unwrap_or_default(), ".cam.txt");
    let folder =
        if input.is_dir() { input.to_path_buf() } else { input.parent().map(PathBuf::from).unwrap_or_default() };
    for cam in [input.with_file_name(own), folder.join("cam.txt")] {
        if cam.is_file() {
            return crate::data::sequences::read_cam_txt(&cam, size);
        }
    }
    if let Some(learned) = &outputs.learned {
        return crate::data::sequences::read_intrinsics_json(learned, size);
    }
    anyhow::bail!(
        "{}: --ply needs the camera: --intrinsics fx,fy,cx,cy, SC-Depth's 3x3 K in {} or {}, or weights from a run \
         that learned it (intrinsics.json beside them)",
        input.display(),
        input.with_file_name(with_suffix(input.file_stem().unwrap_or_default(), ".cam.txt")).display(),
        folder.join("cam.txt").display()
    )
}

/// `<stem>_disp.png` and, as asked, `<stem>_disp.npy` and `<stem>.ply` of one image and its
/// disparity.
fn write_outputs(
    predictor: &Predictor,
    img: &image::RgbImage,
    disp: &crate::map::Map,
    out: &Path,
    stem: &OsStr,
    outputs: &Outputs,
    k: Option<[f64; 4]>,
) -> Result<()> {
    let rgb = crate::viz::colorize(disp);
    crate::io::save_rgb_png(&out.join(with_suffix(stem, "_disp.png")), disp.width, disp.height, &rgb)?;
    if outputs.npy {
        let path = out.join(with_suffix(stem, "_disp.npy"));
        crate::io::write_npy_f32(&path, &[disp.height, disp.width], &disp.data)?;
    }
    if let Some(k) = k {
        let (points, colours) = crate::predict::point_cloud(img, &predictor.depth(disp), k);
        crate::io::write_ply(&out.join(with_suffix(stem, ".ply")), &points, &colours)?;
    }
    Ok(())
}

/// The three-stage pipeline of predict: `produce` reads (or decodes) on its own thread and
/// hands each item with its image (or the error reading it) to the network, which runs them
/// `batch` at a time ([`Predictor::disparities`]) on this thread; `consume` writes each
/// result in input order on a third thread. The first error of `produce` or `consume` stops
/// all three (the channels close) and is returned; an `Err` image is handed on to `consume`
/// (a folder's unreadable image is its error, not the run's).
fn pipeline<T: Send>(
    predictor: &Predictor,
    batch: usize,
    produce: impl FnOnce(&mut dyn FnMut(T, Result<image::RgbImage>) -> Result<()>) -> Result<()> + Send,
    mut consume: impl FnMut(T, Result<(image::RgbImage, crate::map::Map)>) -> Result<()> + Send,
) -> Result<()> {
    use std::sync::mpsc::{Receiver, SyncSender, sync_channel};
    type Computed<T> = (T, Result<(image::RgbImage, crate::map::Map)>);
    let (to_net, from_reader): (SyncSender<(T, Result<image::RgbImage>)>, Receiver<_>) = sync_channel(2 * batch);
    let (to_writer, from_net): (SyncSender<Computed<T>>, Receiver<Computed<T>>) = sync_channel(2 * batch);
    std::thread::scope(|scope| {
        let reader = scope.spawn(move || {
            produce(&mut |item, img| to_net.send((item, img)).map_err(|_| anyhow::anyhow!("predict stopped")))
        });
        let writer = scope.spawn(move || -> Result<()> {
            for (item, result) in from_net {
                consume(item, result)?;
            }
            Ok(())
        });
        // The network: gather up to `batch` images (waiting for the reader), run them, pass
        // them on in order; an unreadable image goes on after the batch before it.
        let network = || -> Result<()> {
            let mut pending: Vec<(T, image::RgbImage)> = Vec::with_capacity(batch);
            let flush = |pending: &mut Vec<(T, image::RgbImage)>| -> Result<()> {
                if pending.is_empty() {
                    return Ok(());
                }
                let (items, imgs): (Vec<T>, Vec<image::RgbImage>) = pending.drain(..).unzip();
                let disps = predictor.disparities(imgs.clone());
                for ((item, img), disp) in items.into_iter().zip(imgs).zip(disps) {
                    to_writer.send((item, Ok((img, disp)))).map_err(|_| anyhow::anyhow!("predict stopped"))?;
                }
                Ok(())
            };
            for (item, img) in &from_reader {
                match img {
                    Ok(img) => {
                        pending.push((item, img));
                        if pending.len() == batch {
                            flush(&mut pending)?;
                        }
                    }
                    Err(e) => {
                        flush(&mut pending)?;
                        to_writer.send((item, Err(e))).map_err(|_| anyhow::anyhow!("predict stopped"))?;
                    }
                }
            }
            flush(&mut pending)
        };
        let net = network();
        drop(from_reader);
        drop(to_writer);
        let read = reader.join().expect("the reader thread does not panic");
        let written = writer.join().expect("the writer thread does not panic");
        // The writer's error first (it is why the others stopped), then the reader's.
        written.and(read).and(net)
    })
}

/// Every frame of a video: `<stem>_<index>_disp.png` (and `.npy`, `.ply`), and
/// `<stem>_depth.mp4`: each frame above its disparity in magma, at the frames' own times.
fn predict_video(
    predictor: &Predictor,
    path: &Path,
    out: &Path,
    outputs: &Outputs,
    batch: usize,
    hooks: &Hooks,
) -> Result<(u64, PathBuf)> {
    let stem = path.file_stem().unwrap_or_default().to_os_string();
    let video = out.join(with_suffix(&stem, "_depth.mp4"));
    let mut writer: Option<crate::data::video::VideoWriter> = None;
    // The camera before any work: its checks need only the frame size.
    let k = match outputs.ply {
        true => Some(camera(outputs, path, crate::data::video::frame_size(path)?)?),
        false => None,
    };
    let produce = |send: &mut dyn FnMut((usize, f64), Result<image::RgbImage>) -> Result<()>| {
        let info = crate::data::video::decode(path, &mut |i, t, img| send((i, t), Ok(img)))?;
        for note in info.notes(path) {
            (hooks.message)(&note);
        }
        Ok(())
    };
    let consume = |(i, t): (usize, f64), result: Result<(image::RgbImage, crate::map::Map)>| -> Result<()> {
        let (img, disp) = result?;
        let (w, h) = (img.width() as usize, img.height() as usize);
        let frame_stem = with_suffix(&stem, &format!("_{i:06}"));
        write_outputs(predictor, &img, &disp, out, &frame_stem, outputs, k)?;
        // H.264 needs even sizes: the last odd row or column is left out of the video.
        let (ew, eh) = (w & !1, h & !1);
        if writer.is_none() {
            writer = Some(crate::data::video::VideoWriter::create(&video, ew, 2 * eh, 30.0)?);
        }
        let magma = image::RgbImage::from_raw(w as u32, h as u32, crate::viz::colorize(&disp))
            .expect("a picture of the frame's size");
        let mut both = image::RgbImage::new(ew as u32, 2 * eh as u32);
        image::imageops::replace(
            &mut both,
            &image::imageops::crop_imm(&img, 0, 0, ew as u32, eh as u32).to_image(),
            0,
            0,
        );
        image::imageops::replace(
            &mut both,
            &image::imageops::crop_imm(&magma, 0, 0, ew as u32, eh as u32).to_image(),
            0,
            eh as i64,
        );
        writer.as_mut().expect("created above").push(&both, t)?;
        (hooks.progress)(i as u64 + 1, 0);
        Ok(())
    };
    pipeline(predictor, batch, produce, consume)?;
    let frames = writer.context("no frames")?.finish()?;
    Ok((frames, video))
}
