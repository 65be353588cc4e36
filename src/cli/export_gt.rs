//! `swindepth export-gt`: ground truth of a KITTI test split as Monodepth2's
//! `export_gt_depth.py` writes it.

use std::path::PathBuf;

use anyhow::Result;
use clap::Args;

use super::eval::ProtocolArg;

#[derive(Args)]
pub struct ExportGtArgs {
    /// KITTI raw folder.
    #[arg(long)]
    data_path: PathBuf,
    /// Ground truth: projected raw LiDAR (eigen) or the improved ground truth (eigen_benchmark).
    #[arg(long, value_enum)]
    split: ProtocolArg,
    /// The split's frame list.
    #[arg(long, conflicts_with = "splits_dir", required_unless_present = "splits_dir")]
    split_file: Option<PathBuf>,
    /// A Monodepth2-style `splits/` folder: the list is DIR/<split>/test_files.txt.
    #[arg(long)]
    splits_dir: Option<PathBuf>,
    /// Output .npz (one float32 (H, W) array per line, keys 000000, 000001, ...).
    #[arg(long)]
    out: PathBuf,
}

pub fn run(args: ExportGtArgs) -> Result<()> {
    let protocol = args.split.protocol();
    let list = protocol.split_list(args.split_file.as_deref(), args.splits_dir.as_deref())?;
    use crate::io::Input;
    let list_option = if args.split_file.is_some() { "--split-file" } else { "--splits-dir" };
    let inputs = [Input { option: "--data-path", path: &args.data_path }, Input { option: list_option, path: &list }];
    crate::io::check_outputs_apart(&[Input { option: "--out", path: &args.out }], &inputs)?;
    let lines = crate::data::kitti::read_split(&list)?;
    let pb = super::bar(lines.len() as u64, "exporting");
    let maps = crate::eval::kitti_gt::ground_truths(&args.data_path, &lines, protocol, &|| pb.inc(1))
        .map_err(|e| e.context(list.display().to_string()))?;
    pb.finish_and_clear();
    crate::eval::kitti_gt::write_gt_npz(&args.out, &maps)?;
    println!("wrote {} ground-truth maps to {}", maps.len(), args.out.display());
    Ok(())
}
