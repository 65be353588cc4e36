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
    /// Also save the predicted frame-to-frame transforms as a float32 (N-1, 4, 4) .npy
    /// (Monodepth2's poses.npy: slot 0's transform of each consecutive pair).
    #[arg(long)]
    save_poses: Option<PathBuf>,
    #[command(flatten)]
    device: super::DeviceArgs,
}

pub fn run(args: EvalPoseArgs) -> Result<()> {
    use crate::io::Input;
    let outputs: Vec<Input> = [Input::given("--json", &args.json), Input::given("--save-poses", &args.save_poses)]
        .into_iter()
        .flatten()
        .collect();
    if !outputs.is_empty() {
        let inputs = [
            Input { option: "--data-path", path: &args.data_path },
            Input { option: "--weights", path: &args.weights },
        ];
        crate::io::check_outputs_apart(&outputs, &inputs)?;
    }
    let predictor = Predictor::load(&args.weights, &args.device.open()?)?;
    anyhow::ensure!(
        predictor.nets.pose.is_some() || predictor.config.pose,
        "{}: the checkpoint has no pose network",
        args.weights.display()
    );
    predictor.config.check_pairwise_pose(&format!("eval-pose {}", args.weights.display()))?;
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
    if let Some(path) = &args.save_poses {
        let flat: Vec<f32> = report.poses.iter().flat_map(|m| m.iter().flatten().map(|&v| v as f32)).collect();
        crate::io::write_npy_f32(path, &[report.poses.len(), 4, 4], &flat)?;
    }
    Ok(())
}
