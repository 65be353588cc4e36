//! `swindepth info`: parameter counts and configuration of an architecture, and every row of
//! the paper's ablation tables with our count beside the paper's.

use crate::model::architecture::Architecture;
use crate::model::network::NetConfig;
use crate::model::trainable_params;
use anyhow::Result;
use clap::Args;
use serde_json::json;

#[derive(Args)]
pub struct InfoArgs {
    /// The depth architecture (each comes with Monodepth2's ResNet-18 pose network).
    #[arg(long, default_value = "swindepth", value_parser = super::architecture_parser())]
    model: Architecture,
    /// Print one JSON object (keys model, encoder, depth_decoder, depth_total, pose, config,
    /// ablation).
    #[arg(long)]
    json: bool,
    #[command(flatten)]
    device: super::DeviceArgs,
}

/// Trainable parameter counts (as PyTorch's `parameters()`) of a network at 192x640.
#[derive(serde::Serialize)]
struct Counts {
    encoder: usize,
    depth_decoder: usize,
    depth_total: usize,
    pose: usize,
}

fn counts(config: &NetConfig, device: &burn::tensor::Device) -> Result<Counts> {
    let nets = config.init(device)?;
    let encoder = trainable_params(&nets.depth.encoder);
    let depth_decoder = trainable_params(&nets.depth.decoder);
    let pose = nets.pose.as_ref().map_or(0, trainable_params) + nets.pose_ablation.as_ref().map_or(0, trainable_params);
    Ok(Counts { encoder, depth_decoder, depth_total: encoder + depth_decoder, pose })
}

/// The architecture's counts and the depth network's count of every architecture.
fn gather(model: Architecture, device: &burn::tensor::Device) -> Result<(Counts, Vec<(Architecture, usize)>)> {
    let own = counts(&model.config(), device)?;
    let mut rows = Vec::new();
    for arch in Architecture::ALL {
        let c = if arch == model { own.depth_total } else { counts(&arch.config(), device)?.depth_total };
        rows.push((arch, c));
    }
    Ok((own, rows))
}

/// What `info --json` prints (and the Python package's `swindepth.info` returns): keys model,
/// encoder, depth_decoder, depth_total, pose, config, ablation.
pub fn info_json(model: Architecture, device: &burn::tensor::Device) -> Result<serde_json::Value> {
    let (own, rows) = gather(model, device)?;
    let ablation: Vec<_> = rows
        .iter()
        .map(|&(a, n)| {
            let paper = a.paper_row();
            json!({"model": a.name(), "depth_total": n, "table": paper.map(|p| p.0),
                "paper_label": paper.map(|p| p.1), "paper_millions": paper.map(|p| p.2),
                "difference": a.difference()})
        })
        .collect();
    Ok(json!({"model": model.name(), "encoder": own.encoder, "depth_decoder": own.depth_decoder,
        "depth_total": own.depth_total, "pose": own.pose, "config": model.config(), "ablation": ablation}))
}

pub fn run(args: InfoArgs) -> Result<()> {
    let device = args.device.open()?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&info_json(args.model, &device)?)?);
        return Ok(());
    }
    let config = args.model.config();
    let (own, rows) = gather(args.model, &device)?;
    println!("model          {}", args.model.name());
    println!("encoder        {:>12}", own.encoder);
    println!("depth decoder  {:>12}", own.depth_decoder);
    println!("depth total    {:>12}", own.depth_total);
    println!("pose network   {:>12}", own.pose);
    println!("config         {}", serde_json::to_string(&config)?);
    println!();
    println!("the paper's ablation tables (depth network at 192x640, millions of parameters):");
    println!("{:<24} {:<5} {:<28} {:>8} {:>7}", "model", "table", "paper's row", "ours", "paper");
    for (arch, n) in rows {
        let (table, label, paper) = match arch.paper_row() {
            Some((t, l, p)) => (t, l, format!("{p:.1}")),
            None => ("-", "(not in the paper)", "-".to_string()),
        };
        println!("{:<24} {:<5} {:<28} {:>8.2} {:>7}", arch.name(), table, label, n as f64 / 1e6, paper);
        if let Some(why) = arch.difference() {
            println!("    {why}");
        }
    }
    Ok(())
}
