//! `swindepth demo`: the embedded default job, and its metrics table.

use std::path::PathBuf;

use crate::demo::{DemoHooks, DemoOptions};
use crate::eval::metrics::DepthMetrics;
use crate::train::RunDir;
use anyhow::Result;
use clap::Args;

#[derive(Args)]
pub struct DemoArgs {
    /// Where the synthetic world is rendered (reused when it is already there).
    #[arg(long, default_value = "data/synth")]
    data: PathBuf,
    /// The run folder (replaced if it holds an earlier demo run).
    #[arg(long, default_value = "runs/demo")]
    out: PathBuf,
    /// Time budget in minutes (rendering the world the first time, training, evaluation).
    #[arg(long, default_value_t = 14.0)]
    minutes: f64,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Also write the report as JSON to this file: `model`, `model_median_scaled` and
    /// `baseline` (the seven metrics each), `minutes`, `motion`, `supervision`, `median_scaling`.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Known motion from the world's poses (beyond the paper): the velocity loss, or the
    /// poses in place of the pose network. The depth is then metric (no median scaling).
    #[arg(long, value_enum, default_value = "none")]
    motion: super::MotionArg,
    /// The world's exact depth in the loss (beyond the paper; the supervised ceiling):
    /// `depth` alone (no pose network), `both` with the view-synthesis loss. Metric depth.
    #[arg(long, value_enum, default_value = "none")]
    supervision: super::SupervisionArg,
    #[command(flatten)]
    device: super::DeviceArgs,
}

pub fn run(args: DemoArgs) -> Result<()> {
    if let Some(json) = &args.json {
        use crate::io::Input;
        let input = Input { option: "--data", path: &args.data };
        crate::io::check_outputs_apart(&[Input { option: "--json", path: json }], &[input])?;
    }
    let opts = DemoOptions {
        data: args.data,
        out: args.out.clone(),
        minutes: args.minutes,
        device: args.device.open()?,
        seed: args.seed,
        motion: args.motion.motion(),
        supervision: args.supervision.supervision(),
    };
    let world = crate::synth::SynthOptions::default();
    let render = super::bar((world.drives * world.frames) as u64, "rendering the synthetic world");
    let (on_step, on_message) = super::train::progress_hooks();
    let hooks = DemoHooks {
        rendered: &|| render.inc(1),
        on_step: Some(on_step),
        on_message: Some(on_message),
        stop: Some(super::stop_on_signals()?),
    };
    let report = crate::demo::demo(&opts, hooks)?;
    render.finish_and_clear();
    let scaling =
        if report.median_scaling { "median-scaled" } else { "metric (no median scaling; baseline median-scaled)" };
    println!("synthetic test drives, {scaling}, depth < 80 m");
    let rows = [("swindepth-small", &report.model), ("constant depth", &report.baseline)];
    println!("{}", DepthMetrics::labelled_table(&rows));
    let run = RunDir(args.out);
    println!(
        "{:.1} minutes; depth PNGs in {}, loss plot {}",
        report.minutes,
        run.depth_pictures().display(),
        run.plot().display()
    );
    if let Some(path) = &args.json {
        super::write_json(path, &report)?;
    }
    Ok(())
}
