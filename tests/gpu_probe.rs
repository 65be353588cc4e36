//! Temporary probe (not committed): which part of the trainer's first step differs on the GPU.
#![cfg(feature = "gpu")]
mod common;
use burn::tensor::Device;
use common::training::*;
use common::*;
use swindepth::device::{Adapter, DeviceKind};
use swindepth::train::{TrainOptions, read_log};

fn gpu() -> Device {
    DeviceKind::Wgpu.open(Adapter::from_env().unwrap()).unwrap()
}

fn first(opts: &TrainOptions, dir: &std::path::Path, tag: &str) -> (f64, f64) {
    let (g, f) = (dir.join(format!("{tag}_gpu")), dir.join(format!("{tag}_flex")));
    train_on(opts, &g, false, gpu().autodiff()).unwrap();
    train(opts, &f, false).unwrap();
    let l = |p: &std::path::Path| read_log(&p.join("log.jsonl")).unwrap().0[0].1;
    (l(&g), l(&f))
}

#[test]
fn probe() {
    let dir = TempDir::new("gpu-probe");
    let world = dir.0.join("world");
    tiny_world(&world);
    let mut base = tiny_options(&world);
    if let swindepth::model::network::EncoderConfig::Swin(s) = &mut base.net.encoder {
        s.drop_path_rate = 0.0;
    }
    (base.epochs, base.steps, base.learning_rate, base.val_split_file) = (20, Some(1), 1e-3, None);
    let variants: Vec<(&str, TrainOptions)> = vec![
        ("base", base.clone()),
        ("no priors", TrainOptions { initial_depth: None, initial_motion: None, ..base.clone() }),
        ("one worker", TrainOptions { num_workers: 1, ..base.clone() }),
        ("drop path 0.2", {
            let mut o = base.clone();
            o.net = tiny_options(&world).net;
            o
        }),
    ];
    for (name, o) in variants {
        let (g, f) = first(&o, &dir.0, &name.replace(' ', "_"));
        eprintln!("PROBE {name}: gpu {g:.6} flex {f:.6} rel {:.2e}", (g - f).abs() / f);
    }
}
