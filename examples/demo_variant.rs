//! Runs the demo with a variant of its training options: how the README's table of demo
//! variants was measured.
//!
//! ```text
//! cargo run --release --example demo_variant -- OUT SEED MOTION 'JSON PATCH' [MINUTES]
//! cargo run --release --example demo_variant -- runs/v1 0 none '{"learning_rate": 1e-4, "net": {"pose_input_scale": 1}}'
//! ```
//!
//! The patch is merged into the demo's `TrainOptions` as JSON (objects merge key by key,
//! anything else replaces). The world is `data/synth` (rendered there when absent), or the
//! folder in `DEMO_DATA`. Prints the demo's report as one JSON line (and writes it to
//! `OUT/report.json`).

use anyhow::{Context, Result, bail};
use serde_json::Value;
use swindepth::demo::{DemoHooks, DemoOptions, demo_train_options, demo_with};
use swindepth::loss::velocity::Motion;

fn merge(base: &mut Value, patch: Value) {
    match (base, patch) {
        (Value::Object(b), Value::Object(p)) => {
            for (k, v) in p {
                merge(b.entry(k).or_insert(Value::Null), v);
            }
        }
        (b, p) => *b = p,
    }
}

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.len() < 4 {
        bail!("usage: demo_variant OUT SEED none|velocity|poses 'JSON PATCH' [MINUTES]");
    }
    let motion = match args[2].as_str() {
        "none" => Motion::None,
        "velocity" => Motion::Velocity,
        "poses" => Motion::Poses,
        m => bail!("unknown motion {m}"),
    };
    let opts = DemoOptions {
        data: std::env::var("DEMO_DATA").unwrap_or("data/synth".into()).into(),
        out: args[0].clone().into(),
        minutes: args.get(4).map_or(Ok(14.0), |m| m.parse()).context("MINUTES")?,
        device: burn::tensor::Device::flex(),
        seed: args[1].parse().context("SEED")?,
        motion,
        supervision: swindepth::loss::supervision::Supervision::None,
    };
    let mut options = serde_json::to_value(demo_train_options(&opts))?;
    merge(&mut options, serde_json::from_str(&args[3]).context("the JSON patch")?);
    let t = serde_json::from_value(options).context("the patched options")?;
    let started = std::time::Instant::now();
    let on_step: swindepth::train::StepHook = Box::new(move |s| {
        if s.position.step.is_multiple_of(50) {
            eprintln!(
                "step {} loss {:.4} ({:.1} min)",
                s.position.step,
                s.loss,
                started.elapsed().as_secs_f64() / 60.0
            );
        }
    });
    let on_message: swindepth::train::trainer::MessageHook = Box::new(|m| eprintln!("{m}"));
    let hooks = DemoHooks { rendered: &|| {}, on_step: Some(on_step), on_message: Some(on_message), stop: None };
    let report = demo_with(&opts, t, hooks)?;
    let line = serde_json::to_string(&report)?;
    std::fs::write(opts.out.join("report.json"), &line)?;
    println!("{line}");
    Ok(())
}
