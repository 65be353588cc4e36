//! `swindepth eval-pose`: the pose network's ATE on a KITTI odometry sequence.

use std::path::PathBuf;

use crate::predict::Predictor;
use anyhow::Result;
use clap::Args;

#[derive(Args)]
pub struct EvalPoseArgs {
    /// KITTI odometry folder (sequences/NN/image_2, poses/NN.txt).
    #[arg(long)]
    data_path: PathBuf,
    #[arg(long)]
    sequence: u32,
    /// A checkpoint with the pose network.
    #[arg(long)]
    weights: PathBuf,
    /// Images are .png (default .jpg).
    #[arg(long)]
    png: bool,
    #[arg(long)]
    json: Option<PathBuf>,
    #[command(flatten)]
    device: super::DeviceArgs,
}

pub fn run(args: EvalPoseArgs) -> Result<()> {
    use crate::io::Input;
    if let Some(json) = &args.json {
        let inputs = [
            Input { option: "--data-path", path: &args.data_path },
            Input { option: "--weights", path: &args.weights },
        ];
        crate::io::check_outputs_apart(&[Input { option: "--json", path: json }], &inputs)?;
    }
    let predictor = Predictor::load(&args.weights, &args.device.open()?)?;
    anyhow::ensure!(predictor.nets.pose.is_some(), "{}: the checkpoint has no pose network", args.weights.display());
    let pb = super::bar(0, "poses");
    let ext = if args.png { "png" } else { "jpg" };
    let report = crate::eval::pose::evaluate_odometry(&predictor, &args.data_path, args.sequence, ext, &|n| {
        pb.set_length(n as u64);
        pb.inc(1)
    })?;
    pb.finish_and_clear();
    println!("   Trajectory error: {:0.3}, std: {:0.3}", report.ate_mean, report.ate_std);
    if let Some(path) = &args.json {
        super::write_json(path, &report)?;
    }
    Ok(())
}
