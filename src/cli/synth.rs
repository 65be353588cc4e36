//! `swindepth synth`: render the synthetic world.

use std::path::PathBuf;
use std::time::Instant;

use crate::synth::{self, SynthOptions};
use anyhow::Result;
use clap::Args;

#[derive(Args)]
pub struct SynthArgs {
    /// Output folder: a new or empty one (the world appears there complete, or not at all).
    #[arg(long)]
    out: PathBuf,
    /// Random seed: the same seed gives the same bytes.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Number of drives (at least 2: the last drives are the test drives).
    #[arg(long, default_value_t = 8)]
    drives: usize,
    /// Frames per drive (at least 3).
    #[arg(long, default_value_t = 60)]
    frames: usize,
    /// Image width in pixels.
    #[arg(long, default_value_t = 320)]
    width: usize,
    /// Image height in pixels.
    #[arg(long, default_value_t = 96)]
    height: usize,
    /// Colour supersampling per axis (anti-aliasing); depth always uses the pixel centre.
    #[arg(long, default_value_t = 2)]
    supersample: usize,
    /// Do not simulate the LiDAR scans (velodyne_points/).
    #[arg(long)]
    no_lidar: bool,
    /// The camera only translates (no yaw or pitch): the world where a learned focal length
    /// is not observable (Gordon et al., ICCV 2019).
    #[arg(long)]
    no_rotation: bool,
    /// The right camera of the stereo pair (image_03, its depth, P_rect_03) this many metres
    /// to the right of the left camera (KITTI's 0.54).
    #[arg(long, default_value_t = synth::KITTI_BASELINE)]
    stereo_baseline: f64,
    /// The left camera alone (no image_03): half the rendering.
    #[arg(long, conflicts_with = "stereo_baseline")]
    no_right_camera: bool,
    /// Write the world as sequences for `train --sequences` instead of KITTI's layout: frame
    /// folders (with cam.txt, depth/, poses.txt) and H.264 MP4s per drive, in train/, val/,
    /// test/ and videos/{train,val,test}/; with the right camera a stereo rig's second view
    /// beside each (NAME.right/, NAME.right.mp4, the baseline in stereo.txt).
    #[arg(long, conflicts_with = "preview")]
    sequences: bool,
    /// Write the world in KITTI odometry's layout instead (sequences/DD/image_2 and image_3,
    /// calib.txt, poses/DD.txt, splits/*_files.txt with `D FRAME l` lines), for train
    /// --dataset kitti-odom and eval-pose.
    #[arg(long, conflicts_with_all = ["preview", "sequences"])]
    odometry: bool,
    /// Also write a PNG montage of a few frames and their depth to this file.
    #[arg(long)]
    preview: Option<PathBuf>,
}

pub fn run(args: SynthArgs) -> Result<()> {
    let opts = SynthOptions {
        seed: args.seed,
        drives: args.drives,
        frames: args.frames,
        width: args.width,
        height: args.height,
        supersample: args.supersample,
        lidar: !args.no_lidar,
        rotation: !args.no_rotation,
        right_camera: (!args.no_right_camera).then_some(args.stereo_baseline),
    };
    opts.check()?;
    let start = Instant::now();
    let pb = super::bar((opts.drives * opts.frames) as u64, "rendering");
    if args.sequences {
        synth::generate_sequences(&args.out, &opts, &|| pb.inc(1))?;
    } else if args.odometry {
        synth::generate_odometry(&args.out, &opts, &|| pb.inc(1))?;
    } else {
        synth::generate(&args.out, &opts, &|| pb.inc(1))?;
    }
    pb.finish_and_clear();
    if let Some(path) = &args.preview {
        synth::preview(&args.out, &opts, path)?;
    }
    if synth::splits(&opts).1.is_empty() && !args.sequences && !args.odometry {
        eprintln!(
            "note: two drives of {} frames leave no frame for validation: no splits/val_files.txt (4 frames or 3 \
             drives give one)",
            opts.frames
        );
    }
    println!(
        "wrote {} drives x {} frames at {}x{} to {} in {:.1} s",
        opts.drives,
        opts.frames,
        opts.width,
        opts.height,
        args.out.display(),
        start.elapsed().as_secs_f64()
    );
    Ok(())
}
