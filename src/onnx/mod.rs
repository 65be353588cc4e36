//! ONNX export (`swindepth export --format onnx`, `swindepth.export_onnx`): a checkpoint's
//! depth network, and optionally its pose network, as ONNX files that ONNX Runtime, TensorRT
//! and onnxruntime-web run.
//!
//! The graphs are written from the networks' own description ([`networks`]), not traced, in
//! opset 17 (the first with `LayerNormalization`; TensorRT 8.6 and later, every ONNX Runtime
//! since 1.12 and onnxruntime-web run it), with the batch dimension dynamic and the image size
//! the checkpoint's (the ViT's position embedding and DCMNet's tabulated resizes and pooling
//! fix it).
//!
//! Depth model: input `image` `[batch, 3, H, W]` float32 RGB in [0, 1]; outputs `disp_0` ..
//! `disp_3` (the sigmoid disparities `[batch, 1, H/2^s, W/2^s]`, or `disp_0` alone) and
//! `depth` (`[batch, 1, H, W]`: Monodepth2's `disp_to_depth` of `disp_0` with the checkpoint's
//! depth range, relative unless the model was trained at metric scale). Pose model: inputs
//! `first`, `second` `[batch, 3, H, W]` in temporal order; outputs `axisangle`, `translation`
//! `[batch, 2, 3]` (Monodepth2's `PoseDecoder`) and `transform` `[batch, 4, 4]` (slot 0 as a
//! matrix, what `eval-pose` and `Predictor::relative_pose` use).

pub mod graph;
pub mod networks;
pub mod proto;

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use burn::tensor::Device;
use prost::Message;

use crate::model::architecture::Architecture;
use crate::model::network::{NetConfig, Networks};
use graph::{Graph, V};
use proto::{
    Dimension, GraphProto, ModelProto, OperatorSetIdProto, StringStringEntryProto, TensorShapeProto, TensorTypeProto,
    TypeProto, ValueInfoProto, dimension,
};

/// The operator set written (see the module's documentation).
pub const OPSET: i64 = 17;
/// The ONNX IR version of opset 17 (ONNX 1.12).
pub const IR_VERSION: i64 = 8;

/// Which disparity scales the depth model outputs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Scales {
    /// `disp_0` .. `disp_3`.
    All,
    /// `disp_0` alone (what inference uses).
    Finest,
}

/// What to export.
#[derive(Clone, Debug)]
pub struct ExportOptions {
    /// Also write the pose network ([`pose_path`]).
    pub pose: bool,
    /// The disparities written.
    pub scales: Scales,
    /// Replace existing output files (else they are refused).
    pub overwrite: bool,
}

/// Where a network comes from.
pub enum Source<'a> {
    /// A checkpoint (ours or imported).
    Weights(&'a Path),
    /// A freshly initialised network of a configuration (for runtime tests and timing).
    Fresh(NetConfig),
}

/// What an export wrote.
#[derive(Clone, Debug, serde::Serialize)]
pub struct Exported {
    /// The depth model's file.
    pub depth: PathBuf,
    /// Its size.
    pub depth_bytes: u64,
    /// The pose model's file (with [`ExportOptions::pose`]).
    pub pose: Option<PathBuf>,
    /// Its size.
    pub pose_bytes: Option<u64>,
    /// The architecture's name ([`Architecture::name`]), or "custom".
    pub architecture: String,
    /// The input size.
    pub height: usize,
    /// The input size.
    pub width: usize,
    /// The operator set ([`OPSET`]).
    pub opset: i64,
    /// The depth graph's nodes.
    pub nodes: usize,
    /// The depth graph's initializers (weights and constants).
    pub initializers: usize,
}

/// The pose model's file beside the depth model's `out`: `<stem>_pose.onnx`.
pub fn pose_path(out: &Path) -> PathBuf {
    let stem = out.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| "model".into());
    out.with_file_name(format!("{stem}_pose.onnx"))
}

/// Writes the depth model to `out` (and with `pose`, the pose model to [`pose_path`]). Both
/// files are built in memory first, then written atomically; on any error nothing is left.
pub fn export(source: Source, out: &Path, opts: &ExportOptions) -> Result<Exported> {
    let pose_out = opts.pose.then(|| pose_path(out));
    let outputs: Vec<&Path> = std::iter::once(out).chain(pose_out.as_deref()).collect();
    for path in &outputs {
        if path.exists() && !opts.overwrite {
            bail!("{}: exists; pass --overwrite (overwrite=True) to replace it", path.display());
        }
        if path.is_dir() {
            bail!("{}: is a folder; give the .onnx file to write", path.display());
        }
    }
    if let Source::Weights(w) = &source {
        let input = crate::io::Input { option: "--weights", path: w };
        let outs: Vec<crate::io::Input> =
            outputs.iter().map(|p| crate::io::Input { option: "--out", path: p }).collect();
        crate::io::check_outputs_apart(&outs, &[input])?;
    }
    let device = Device::flex();
    let (config, nets, depth_range, origin) = match source {
        Source::Weights(w) => {
            let (config, nets) = crate::weights::load(w, &device)?;
            let range = crate::weights::read_depth_range(w)?;
            let name = w.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
            (config, nets, range, name)
        }
        Source::Fresh(config) => {
            let nets = config.init(&device)?;
            (config, nets, crate::geometry::DEPTH_RANGE, "freshly initialised".to_string())
        }
    };
    if opts.pose && config.pose && !config.pose_is_pairwise_resnet() {
        config.check_pairwise_pose(&format!("{origin}: --pose"))?;
    }
    if opts.pose && nets.pose.is_none() {
        bail!("{origin}: has no pose network (trained or imported without one): drop --pose");
    }
    let architecture = architecture_name(&config);
    let depth = depth_model(&nets, &config, opts.scales, depth_range, &architecture, &origin);
    let nodes = depth.graph.as_ref().map_or(0, |g| g.node.len());
    let initializers = depth.graph.as_ref().map_or(0, |g| g.initializer.len());
    let depth_bytes = encode(&depth, out)?;
    let pose_bytes = match &pose_out {
        Some(p) => Some(encode(&pose_model(&nets, &config, &architecture, &origin), p)?),
        None => None,
    };
    crate::io::write_bytes_atomic(out, &depth_bytes)?;
    // The pair is whole or absent: a failed pose file takes the depth file with it.
    if let (Some(p), Some(bytes)) = (&pose_out, &pose_bytes)
        && let Err(e) = crate::io::write_bytes_atomic(p, bytes)
    {
        let _ = std::fs::remove_file(out);
        return Err(e);
    }
    Ok(Exported {
        depth: out.to_path_buf(),
        depth_bytes: depth_bytes.len() as u64,
        pose: pose_out,
        pose_bytes: pose_bytes.map(|b| b.len() as u64),
        architecture,
        height: config.height,
        width: config.width,
        opset: OPSET,
        nodes,
        initializers,
    })
}

/// The model's bytes, refused over protobuf's 2 GiB message limit.
fn encode(model: &ModelProto, path: &Path) -> Result<Vec<u8>> {
    let len = model.encoded_len();
    if len >= i32::MAX as usize {
        bail!("{}: the model would be {len} bytes, over ONNX's 2 GiB limit for one file", path.display());
    }
    Ok(model.encode_to_vec())
}

/// The named architecture a configuration is (at any input size), or "custom".
pub fn architecture_name(config: &NetConfig) -> String {
    Architecture::ALL
        .into_iter()
        .find(|a| {
            let c = a.config();
            c.encoder == config.encoder && c.decoder == config.decoder
        })
        .map_or_else(|| "custom".into(), |a| a.name().into())
}

fn tensor_info(name: &str, dims: &[usize], doc: &str) -> ValueInfoProto {
    let dim = std::iter::once(Dimension { value: Some(dimension::Value::DimParam("batch".into())) })
        .chain(dims.iter().map(|&d| Dimension { value: Some(dimension::Value::DimValue(d as i64)) }))
        .collect();
    ValueInfoProto {
        name: name.into(),
        r#type: Some(TypeProto {
            tensor_type: Some(TensorTypeProto { elem_type: proto::FLOAT, shape: Some(TensorShapeProto { dim }) }),
        }),
        doc_string: doc.into(),
    }
}

/// `value` renamed to `name` (an `Identity` node) for a graph output.
fn output(g: &mut Graph, value: &V, name: &str) -> V {
    let out = g.node("Identity", &[&value.name], vec![], name);
    assert_eq!(out, name, "output names are unique");
    V { name: out, dims: value.dims.clone() }
}

fn model(
    g: Graph,
    name: &str,
    inputs: Vec<ValueInfoProto>,
    outputs: Vec<ValueInfoProto>,
    meta: Vec<(&str, String)>,
) -> ModelProto {
    ModelProto {
        ir_version: IR_VERSION,
        opset_import: vec![OperatorSetIdProto { domain: String::new(), version: OPSET }],
        producer_name: "swindepth".into(),
        producer_version: env!("CARGO_PKG_VERSION").into(),
        domain: String::new(),
        model_version: 1,
        doc_string: String::new(),
        graph: Some(GraphProto {
            node: g.nodes,
            name: name.into(),
            initializer: g.initializers,
            doc_string: String::new(),
            input: inputs,
            output: outputs,
        }),
        metadata_props: meta.into_iter().map(|(k, v)| StringStringEntryProto { key: k.into(), value: v }).collect(),
    }
}

fn common_metadata(config: &NetConfig, architecture: &str, origin: &str) -> Vec<(&'static str, String)> {
    vec![
        ("swindepth.architecture", architecture.into()),
        ("swindepth.config", serde_json::to_string(config).expect("a configuration serialises")),
        ("swindepth.weights", origin.into()),
        ("input_size", format!("{}x{} (height x width)", config.height, config.width)),
    ]
}

fn depth_model(
    nets: &Networks,
    config: &NetConfig,
    scales: Scales,
    (min_depth, max_depth): (f32, f32),
    architecture: &str,
    origin: &str,
) -> ModelProto {
    let (h, w) = (config.height, config.width);
    let mut g = Graph::default();
    let image = V { name: g.fresh("image"), dims: vec![3, h, w] };
    let disps = networks::depth(&mut g, &image, &nets.depth);
    let keep = if scales == Scales::All { disps.len() } else { 1 };
    let mut outputs = Vec::new();
    for (s, d) in disps.iter().take(keep).enumerate() {
        let o = output(&mut g, d, &format!("disp_{s}"));
        outputs.push(tensor_info(&o.name, &o.dims, &format!("sigmoid disparity at 1/{} of the input", 1 << s)));
    }
    // Monodepth2's disp_to_depth of disp_0.
    let (min_disp, max_disp) = (1.0 / max_depth, 1.0 / min_depth);
    let span = g.scalar(max_disp - min_disp);
    let lo = g.scalar(min_disp);
    let scaled = g.binary("Mul", &disps[0], &span);
    let scaled = g.binary("Add", &scaled, &lo);
    let depth = g.unary("Reciprocal", &scaled);
    let depth = output(&mut g, &depth, "depth");
    outputs.push(tensor_info("depth", &depth.dims, "depth of disp_0: 1 / (1/max + (1/min - 1/max) disp_0)"));
    let inputs = vec![tensor_info("image", &image.dims, "RGB in [0, 1], NCHW float32")];
    let mut meta = common_metadata(config, architecture, origin);
    meta.extend([
        ("input", format!("image: [batch, 3, {h}, {w}] float32 RGB in [0, 1] (resize frames to {w}x{h})")),
        (
            "outputs",
            format!(
                "disp_0{}: sigmoid disparities [batch, 1, H/2^s, W/2^s]; depth: [batch, 1, {h}, {w}]",
                if keep > 1 { "..disp_3" } else { "" }
            ),
        ),
        ("depth_range", format!("{min_depth} {max_depth}")),
        (
            "depth_from_disparity",
            format!(
                "depth = 1 / ({min_disp} + {} * disp) (Monodepth2's disp_to_depth with min_depth {min_depth}, \
                 max_depth {max_depth}); relative depth unless trained at metric scale: median-scale it against \
                 ground truth",
                max_disp - min_disp
            ),
        ),
    ]);
    model(g, "swindepth_depth", inputs, outputs, meta)
}

fn pose_model(nets: &Networks, config: &NetConfig, architecture: &str, origin: &str) -> ModelProto {
    let (h, w) = (config.height, config.width);
    let pose = nets.pose.as_ref().expect("checked: a pose network");
    let mut g = Graph::default();
    let first = V { name: g.fresh("first"), dims: vec![3, h, w] };
    let second = V { name: g.fresh("second"), dims: vec![3, h, w] };
    let (aa, t, m) = networks::pose(&mut g, &first, &second, pose);
    let aa = output(&mut g, &aa, "axisangle");
    let t = output(&mut g, &t, "translation");
    let m = output(&mut g, &m, "transform");
    let inputs = vec![
        tensor_info("first", &first.dims, "the earlier frame, RGB in [0, 1], NCHW float32"),
        tensor_info("second", &second.dims, "the later frame, RGB in [0, 1], NCHW float32"),
    ];
    let outputs = vec![
        tensor_info("axisangle", &aa.dims, "PoseDecoder axis-angle, 2 slots (slot 0 is used)"),
        tensor_info("translation", &t.dims, "PoseDecoder translation, 2 slots (slot 0 is used)"),
        tensor_info("transform", &m.dims, "transformation_from_parameters(axisangle[:, 0], translation[:, 0])"),
    ];
    let mut meta = common_metadata(config, architecture, origin);
    meta.push(("input", format!("first, second: [batch, 3, {h}, {w}] float32 RGB in [0, 1], in temporal order")));
    meta.push((
        "outputs",
        "axisangle, translation: [batch, 2, 3]; transform: [batch, 4, 4], the camera motion from first to second \
         as Monodepth2's transformation_from_parameters (invert=False)"
            .into(),
    ));
    model(g, "swindepth_pose", inputs, outputs, meta)
}

/// The configuration of a named architecture at `height` x `width` (for [`Source::Fresh`]).
pub fn fresh_config(arch: Architecture, height: usize, width: usize, pose: bool) -> Result<NetConfig> {
    let mut config = arch.config();
    config.height = height;
    config.width = width;
    config.pose = pose;
    config.check().context("the export's network")?;
    Ok(config)
}
