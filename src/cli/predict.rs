//! `swindepth predict`: disparity pictures (and arrays) for an image or a folder of images,
//! named as Monodepth2's `test_simple.py` names them.

use std::ffi::{OsStr, OsString};
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use clap::Args;
use swindepth::predict::Predictor;

#[derive(Args)]
pub struct PredictArgs {
    /// A checkpoint: ours (`swindepth train`) or imported (`swindepth import`).
    #[arg(long)]
    weights: PathBuf,
    /// An image (jpg/png) or a folder of them.
    #[arg(long)]
    input: PathBuf,
    /// Output folder (created if missing); default: the image's folder, as test_simple.py.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Also write `<stem>_disp.npy`.
    #[arg(long)]
    save_npy: bool,
    #[command(flatten)]
    device: super::DeviceArgs,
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
fn inputs(input: &Path) -> Result<(Vec<PathBuf>, PathBuf)> {
    if input.is_dir() {
        let files: Vec<PathBuf> = std::fs::read_dir(input)
            .with_context(|| format!("cannot list {}", input.display()))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.is_file() && has_image_ext(p))
            .collect();
        let (outputs, mut v): (Vec<PathBuf>, Vec<PathBuf>) = files.into_iter().partition(|p| is_output(p));
        v.sort();
        if !outputs.is_empty() {
            eprintln!("skipping {} files named *_disp.* in {} (predict's outputs)", outputs.len(), input.display());
        }
        anyhow::ensure!(!v.is_empty(), "{}: no jpg or png images", input.display());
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

/// `<stem>_disp.png` and, with `npy`, `<stem>_disp.npy` of one image.
fn predict_one(predictor: &Predictor, path: &Path, out: &Path, stem: &OsStr, npy: bool) -> Result<()> {
    let disp = predictor.disparity(swindepth::io::open_rgb8(path)?);
    let rgb = swindepth::viz::colorize(&disp);
    swindepth::io::save_rgb_png(&out.join(with_suffix(stem, "_disp.png")), disp.width, disp.height, &rgb)?;
    if npy {
        let path = out.join(with_suffix(stem, "_disp.npy"));
        swindepth::io::write_npy_f32(&path, &[disp.height, disp.width], &disp.data)?;
    }
    Ok(())
}

pub fn run(args: PredictArgs) -> Result<()> {
    let predictor = Predictor::load(&args.weights, &args.device.open()?)?;
    let (images, default_out) = inputs(&args.input)?;
    let out = args.out.unwrap_or(default_out);
    std::fs::create_dir_all(&out).with_context(|| format!("cannot create {}", out.display()))?;
    let pb = super::bar(images.len() as u64, "predicting");
    if images.len() == 1 {
        pb.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    let mut failed = 0;
    for (path, stem) in images.iter().zip(output_stems(&images)) {
        if let Err(e) = predict_one(&predictor, path, &out, &stem, args.save_npy) {
            pb.suspend(|| eprintln!("error: {e:#}"));
            failed += 1;
        }
        pb.inc(1);
    }
    pb.finish_and_clear();
    println!("wrote {} disparity maps to {}", images.len() - failed, out.display());
    anyhow::ensure!(failed == 0, "{failed} of {} images failed", images.len());
    Ok(())
}
