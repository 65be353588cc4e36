//! `swindepth::onnx`: every depth architecture family and the pose network exported and run
//! by ONNX Runtime against our own forward (max abs diff <= 1e-4 on every output), with
//! `onnx.checker`'s full check; the export's refusals.
//!
//! The runtime is the Python named by `SWINDEPTH_PYTHON` (CI's virtual environment, with
//! `onnx` and `onnxruntime`), else `python3`; without them the runtime half is skipped with a
//! printed reason (the files are still written and checked for their refusals).
//!
//! The networks are small configurations of each family (the same code paths as the paper's
//! sizes, which `python/tests` and `scripts/onnx_bench.py` export at 640x192), with weights
//! away from their initial values: one training-mode forward moves the BatchNorm statistics,
//! then every parameter is perturbed, so folding BatchNorm into the convolutions is tested
//! on non-trivial statistics.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use burn::module::{Module, ModuleMapper, Param};
use burn::tensor::{Device, Distribution, Tensor};
use swindepth::model::dcmnet::DcmConfig;
use swindepth::model::network::{DecoderConfig, EncoderConfig, NetConfig, Networks};
use swindepth::model::resnet::ResnetLayers;
use swindepth::model::swin::SwinConfig;
use swindepth::model::vit::VitConfig;
use swindepth::onnx::{ExportOptions, Scales, Source, export};

struct Perturb;

impl ModuleMapper for Perturb {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        param.map(|t| {
            let noise = t.random_like(Distribution::Normal(0.0, 1.0));
            let small = t.random_like(Distribution::Normal(0.0, 0.02));
            t.clone() + t * noise.mul_scalar(0.2) + small
        })
    }
}

fn small_swin() -> SwinConfig {
    SwinConfig { embed_dim: 16, depths: vec![2, 2, 2, 2], num_heads: vec![1, 2, 2, 4], ..SwinConfig::swindepth() }
}

fn dcm(f: impl Fn(&mut DcmConfig)) -> DecoderConfig {
    let mut d = DcmConfig { in_channels: vec![16, 32, 64, 128], channels: 16, ..DcmConfig::swindepth() };
    f(&mut d);
    DecoderConfig::Dcmnet(d)
}

/// A small SwinDepth (the paper's structure, fewer channels) at `height` x `width`, no pose
/// network.
fn small_swindepth(height: usize, width: usize) -> NetConfig {
    NetConfig {
        encoder: EncoderConfig::Swin(small_swin()),
        decoder: dcm(|_| {}),
        height,
        width,
        pose: false,
        ..NetConfig::swindepth()
    }
}

/// A network of `config` with its BatchNorm statistics moved by one training-mode forward
/// and every parameter perturbed, saved to `path`.
fn trained_checkpoint(config: &NetConfig, path: &Path) -> Networks {
    let train = Device::flex().autodiff();
    swindepth::device::seed(&train, 7);
    let nets = config.init(&train).expect("a valid configuration");
    let x = Tensor::<4>::random([2, 3, config.height, config.width], Distribution::Uniform(0.0, 1.0), &train);
    let _ = nets.depth.forward(x.clone());
    if let Some(p) = &nets.pose {
        let _ = p.forward(Tensor::cat(vec![x.clone(), x.flip([3])], 1));
    }
    nets.sync_buffers();
    let nets = nets.valid().map(&mut Perturb);
    swindepth::weights::checkpoint::save(path, &nets, config).expect("saved");
    nets
}

/// `t` as a float32 `.npy` file.
fn write<const D: usize>(path: &Path, t: Tensor<D>) {
    let dims = t.dims();
    let v = t.into_data().convert::<f32>().try_to_vec::<f32>().unwrap();
    swindepth::io::write_npy_f32(path, &dims, &v).unwrap();
}

/// What the runtime must reproduce: `(model file, inputs by name, expected outputs by name)`.
struct Case {
    model: PathBuf,
    inputs: Vec<(String, PathBuf)>,
    outputs: Vec<(String, PathBuf)>,
}

/// Exports `config`'s networks from a perturbed checkpoint and writes our forward's outputs
/// on a random batch of two.
fn case(dir: &Path, name: &str, config: NetConfig) -> Vec<Case> {
    let weights = dir.join(format!("{name}.safetensors"));
    let nets = trained_checkpoint(&config, &weights);
    let out = dir.join(format!("{name}.onnx"));
    let pose = config.pose;
    let exported =
        export(Source::Weights(&weights), &out, &ExportOptions { pose, scales: Scales::All, overwrite: false })
            .expect("exported");
    assert_eq!(exported.pose.is_some(), pose);
    let dev = Device::flex();
    let (h, w) = (config.height, config.width);
    let x = Tensor::<4>::random([2, 3, h, w], Distribution::Uniform(0.0, 1.0), &dev);
    let image = dir.join(format!("{name}.image.npy"));
    write(&image, x.clone());
    let disps = nets.depth.forward(x.clone());
    let mut outputs = Vec::new();
    for (s, d) in disps.iter().enumerate() {
        let p = dir.join(format!("{name}.disp_{s}.npy"));
        write(&p, d.clone());
        outputs.push((format!("disp_{s}"), p));
    }
    let (lo, hi) = swindepth::geometry::DEPTH_RANGE;
    let (_, depth) = swindepth::geometry::disp_to_depth(disps[0].clone(), lo, hi);
    let p = dir.join(format!("{name}.depth.npy"));
    write(&p, depth);
    outputs.push(("depth".into(), p));
    let mut cases = vec![Case { model: out.clone(), inputs: vec![("image".into(), image)], outputs }];
    if let Some(net) = &nets.pose {
        let second = Tensor::<4>::random([2, 3, h, w], Distribution::Uniform(0.0, 1.0), &dev);
        let p2 = dir.join(format!("{name}.second.npy"));
        write(&p2, second.clone());
        let (aa, t) = net.forward(Tensor::cat(vec![x.clone(), second.clone()], 1));
        let m = net.transform(x, second, false);
        let (pa, pt, pm) =
            (dir.join(format!("{name}.aa.npy")), dir.join(format!("{name}.t.npy")), dir.join(format!("{name}.m.npy")));
        write(&pa, aa);
        write(&pt, t);
        write(&pm, m);
        cases.push(Case {
            model: exported.pose.expect("a pose file"),
            inputs: vec![("first".into(), dir.join(format!("{name}.image.npy"))), ("second".into(), p2)],
            outputs: vec![("axisangle".into(), pa), ("translation".into(), pt), ("transform".into(), pm)],
        });
    }
    cases
}

/// Runs every case in ONNX Runtime; `None` (the reason printed) without one.
fn run_cases(cases: &[Case]) -> Option<Vec<String>> {
    let python = std::env::var("SWINDEPTH_PYTHON").unwrap_or_else(|_| "python3".into());
    let script = r#"
import json, sys
import numpy as np
import onnx, onnxruntime as ort
out = []
for c in json.loads(sys.argv[1]):
    model = onnx.load(c["model"])
    onnx.checker.check_model(model, full_check=True)
    s = ort.InferenceSession(c["model"], providers=["CPUExecutionProvider"])
    feeds = {n: np.load(p) for n, p in c["inputs"]}
    names = [n for n, _ in c["outputs"]]
    got = s.run(names, feeds)
    for (n, p), g in zip(c["outputs"], got):
        want = np.load(p)
        assert g.shape == want.shape, (c["model"], n, g.shape, want.shape)
        # Not a saturated output: the comparison has something to compare.
        assert n == "transform" or want.std() > 1e-5, (c["model"], n, "constant output", want.std())
        if n == "depth":
            # Compared as the scaled disparity 1/depth (depth's error grows with the distance).
            g, want = 1 / g, 1 / want
        out.append("%s %s %.3g %.3g" % (c["model"], n, float(np.abs(want).max()), float(np.abs(g - want).max())))
print("\n".join(out))
"#;
    let spec: Vec<serde_json::Value> = cases
        .iter()
        .map(|c| {
            serde_json::json!({
                "model": c.model,
                "inputs": c.inputs,
                "outputs": c.outputs,
            })
        })
        .collect();
    let run = Command::new(&python).arg("-c").arg(script).arg(serde_json::to_string(&spec).unwrap()).output();
    let out = match run {
        Ok(o) => o,
        Err(e) => {
            println!(
                "skipped the runtime: cannot run {python} ({e}); set SWINDEPTH_PYTHON to a Python with onnxruntime"
            );
            return None;
        }
    };
    let stderr = String::from_utf8_lossy(&out.stderr);
    if !out.status.success() && stderr.contains("No module named") {
        println!("skipped the runtime: {python} lacks onnx or onnxruntime (pip install onnx onnxruntime)");
        return None;
    }
    assert!(out.status.success(), "ONNX Runtime's check failed: {stderr}");
    Some(String::from_utf8_lossy(&out.stdout).lines().map(String::from).collect())
}

#[test]
fn every_architecture_family_and_the_pose_network_run_in_onnx_runtime_as_our_forward() {
    let dir = common::TempDir::new("onnx-families");
    let dir = &dir.0;
    let base = small_swindepth(96, 160);
    let configs = vec![
        // 96x160: the last stage's 6x10 map pads to whole windows.
        ("swindepth", base.clone()),
        // The demo preset's network (64x224, its pose network on half-size frames, gain 100).
        ("demo", swindepth::train::options::demo_net()),
        ("no_ppm", NetConfig { decoder: dcm(|d| d.ppm = false), height: 64, width: 96, ..base.clone() }),
        ("no_ta", NetConfig { decoder: dcm(|d| d.top_down = false), height: 64, width: 96, ..base.clone() }),
        ("no_dc", NetConfig { decoder: dcm(|d| d.dense = false), height: 64, width: 96, ..base.clone() }),
        ("swin_unet", NetConfig { decoder: DecoderConfig::Unet, height: 64, width: 96, ..base.clone() }),
        (
            "monodepth2",
            NetConfig {
                pose: true,
                pose_input_scale: 2,
                translation_gain: 100.0,
                ..swindepth::model::architecture::Architecture::Monodepth2R18.config()
            },
        ),
        (
            "dilated_r50",
            NetConfig {
                encoder: EncoderConfig::DilatedResnet(ResnetLayers::R50),
                decoder: DecoderConfig::Unet,
                height: 64,
                width: 96,
                ..base.clone()
            },
        ),
        (
            "deit",
            NetConfig {
                encoder: EncoderConfig::Vit(VitConfig {
                    embed_dim: 64,
                    depth: 2,
                    num_heads: 4,
                    prefix_tokens: 2,
                    ..VitConfig::deit_b()
                }),
                decoder: DecoderConfig::Unet,
                height: 64,
                width: 96,
                ..base.clone()
            },
        ),
    ];
    let mut cases = Vec::new();
    for (name, mut config) in configs {
        if name == "monodepth2" {
            (config.height, config.width) = (64, 96);
        }
        cases.extend(case(dir, name, config));
    }
    let Some(lines) = run_cases(&cases) else { return };
    assert_eq!(lines.len(), cases.iter().map(|c| c.outputs.len()).sum::<usize>(), "{lines:?}");
    for line in &lines {
        let mut fields = line.rsplit(' ');
        let diff: f64 = fields.next().unwrap().parse().unwrap();
        let scale: f64 = fields.next().unwrap().parse().unwrap();
        // depth is compared as 1/depth, the disparity times (1/min - 1/max) = 9.99.
        let tol = if line.contains(" depth ") { 1e-3 } else { 1e-4 };
        assert!(diff <= tol, "{line}");
        // The pose outputs are small (x0.01): relative to their size too.
        assert!(diff <= 1e-3 * scale.max(1e-3), "{line} (relative)");
        println!("{line}");
    }
}

#[test]
fn refusals_name_the_file_and_leave_nothing() {
    let dir = common::TempDir::new("onnx-refusals");
    let dir = &dir.0;
    let config = small_swindepth(64, 96);
    let weights = dir.join("w.safetensors");
    trained_checkpoint(&config, &weights);
    let out = dir.join("m.onnx");
    let opts = ExportOptions { pose: false, scales: Scales::Finest, overwrite: false };
    // A checkpoint without a pose network, with --pose: refused, nothing written.
    let e = export(Source::Weights(&weights), &out, &ExportOptions { pose: true, ..opts.clone() }).unwrap_err();
    assert!(format!("{e:#}").contains("has no pose network"), "{e:#}");
    assert!(!out.exists() && !swindepth::onnx::pose_path(&out).exists());
    // An existing output: refused without overwrite, replaced with it.
    export(Source::Weights(&weights), &out, &opts).unwrap();
    let e = export(Source::Weights(&weights), &out, &opts).unwrap_err();
    assert!(format!("{e:#}").contains("exists") && format!("{e:#}").contains("m.onnx"), "{e:#}");
    export(Source::Weights(&weights), &out, &ExportOptions { overwrite: true, ..opts.clone() }).unwrap();
    // The output over the input.
    let e =
        export(Source::Weights(&weights), &weights, &ExportOptions { overwrite: true, ..opts.clone() }).unwrap_err();
    assert!(format!("{e:#}").contains("may not be"), "{e:#}");
    // A folder that cannot be made (a file stands where it would be).
    let file = dir.join("file");
    std::fs::write(&file, b"x").unwrap();
    let e = export(Source::Weights(&weights), &file.join("m.onnx"), &opts).unwrap_err();
    assert!(format!("{e:#}").contains("file"), "{e:#}");
    // Not a checkpoint.
    let bad = dir.join("bad.safetensors");
    std::fs::write(&bad, b"not safetensors").unwrap();
    let e = export(Source::Weights(&bad), &dir.join("b.onnx"), &opts).unwrap_err();
    assert!(format!("{e:#}").contains("bad.safetensors"), "{e:#}");
    assert!(!dir.join("b.onnx").exists());
    // Scales::Finest: one disparity and the depth.
    let bytes = std::fs::read(&out).unwrap();
    let model = <swindepth::onnx::proto::ModelProto as prost::Message>::decode(bytes.as_slice()).unwrap();
    let names: Vec<String> = model.graph.unwrap().output.into_iter().map(|o| o.name).collect();
    assert_eq!(names, ["disp_0", "depth"]);
    assert_eq!(model.opset_import[0].version, 17);
    assert!(model.metadata_props.iter().any(|p| p.key == "depth_from_disparity"));
}
