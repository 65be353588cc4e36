//! `swindepth predict`: its flags, progress and summary; the work is the library's
//! ([`crate::predict::files`]).

use std::path::PathBuf;

use crate::predict::Predictor;
use anyhow::Result;
use clap::Args;

#[derive(Args)]
pub struct PredictArgs {
    /// A checkpoint: ours (`swindepth train`) or imported (`swindepth import`).
    #[arg(long)]
    weights: PathBuf,
    /// An image (jpg/png), a folder of them, or a video (mp4 mov mkv avi webm): per frame
    /// `<stem>_<index>_disp.png`, and `<stem>_depth.mp4` (the frames above their disparity).
    #[arg(long)]
    input: PathBuf,
    /// Output folder (created if missing); default: the image's folder, as test_simple.py.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Also write `<stem>_disp.npy`.
    #[arg(long)]
    save_npy: bool,
    /// Also write a coloured point cloud per image or frame (`<stem>.ply`, `<stem>_<index>.ply`:
    /// binary PLY, x y z in the camera frame, at the depth as the model predicts it: metres
    /// where it was trained with known motion).
    #[arg(long)]
    ply: bool,
    /// The camera for --ply: fx,fy,cx,cy in pixels of the input (default: SC-Depth's cam.txt:
    /// `<stem>.cam.txt` beside the input, or `cam.txt` in its folder; else the run's learned
    /// intrinsics, `intrinsics.json` beside the weights).
    #[arg(long, requires = "ply", value_delimiter = ',', num_args = 4, allow_negative_numbers = true)]
    intrinsics: Option<Vec<f64>>,
    /// Images or frames per batch through the network (on the CPU a batch is no faster per
    /// image: 0.52 / 0.62 / 0.68 s per image at batch 1 / 2 / 4 at 640x192; batches pay off on
    /// a GPU); reading and decoding run ahead on
    /// one thread and writing the outputs (and encoding the depth video) behind on another,
    /// both overlapped with the network.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u16).range(1..=256))]
    batch: u16,
    /// Monodepth2's post-processing: each disparity blended with that of the mirrored image
    /// (twice the network's work).
    #[arg(long)]
    post_process: bool,
    /// In a folder, only the images with this extension (Monodepth2's --ext; default: jpg,
    /// jpeg and png).
    #[arg(long, value_parser = ["jpg", "jpeg", "png"], ignore_case = true)]
    ext: Option<String>,
    #[command(flatten)]
    device: super::DeviceArgs,
}

pub fn run(args: PredictArgs) -> Result<()> {
    use crate::predict::files::{Hooks, Outputs, predict_files};
    let outputs = Outputs {
        npy: args.save_npy,
        ply: args.ply,
        intrinsics: args.intrinsics.as_ref().map(|k| [k[0], k[1], k[2], k[3]]),
        learned: Some(args.weights.with_file_name("intrinsics.json")).filter(|p| p.is_file()),
        ext: args.ext.clone(),
    };
    let mut predictor = Predictor::load(&args.weights, &args.device.open()?)?;
    predictor.post_process = args.post_process;
    let pb = super::bar(0, "predicting");
    let (pb_message, pb_progress) = (pb.clone(), pb.clone());
    let message = move |m: &str| pb_message.suspend(|| eprintln!("{m}"));
    let progress = move |done: u64, total: u64| {
        pb_progress.set_length(total.max(done));
        pb_progress.set_position(done);
    };
    let hooks = Hooks { message: &message, progress: &progress };
    let report = predict_files(&predictor, &args.input, args.out.as_deref(), &outputs, args.batch as usize, &hooks)?;
    pb.finish_and_clear();
    match &report.video {
        Some(video) => println!(
            "wrote {} frames' disparity maps to {} and the depth video {}",
            report.written,
            report.out.display(),
            video.display()
        ),
        None => println!("wrote {} disparity maps to {}", report.written, report.out.display()),
    }
    let n = report.written + report.failed.len();
    anyhow::ensure!(report.failed.is_empty(), "{} of {n} images failed", report.failed.len());
    Ok(())
}
