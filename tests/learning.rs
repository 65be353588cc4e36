//! The levers the demo's recipe is tuned with (beyond the paper): the disparity heads'
//! initial depth, the pose translation's gain and the pose network's own learning rate.

mod common;

use burn::module::Module;
use burn::tensor::{Device, Tensor};
use common::TempDir;
use common::training::{RNG_LOCK, load_weights, tiny_net, tiny_options, tiny_world, train};
use swindepth::geometry::{DEPTH_RANGE, depth_to_disp, disp_to_depth};

/// Every trainable float parameter of a module (not BatchNorm's running statistics, which
/// a training forward updates whatever the rate), flattened, in visiting order.
fn flat<M: Module>(m: &M) -> Vec<f32> {
    struct Collect(Vec<String>, Vec<f32>);
    impl burn::module::ModuleVisitor for Collect {
        fn enter_module(&mut self, name: &str, _: &str) {
            self.0.push(name.to_string());
        }
        fn exit_module(&mut self, _: &str, _: &str) {
            self.0.pop();
        }
        fn visit_float<const D: usize>(&mut self, p: &burn::module::Param<Tensor<D>>) {
            if !self.0.last().is_some_and(|n| n.starts_with("running_")) {
                self.1.extend(p.val().into_data().convert::<f32>().try_into_vec::<f32>().unwrap());
            }
        }
    }
    let mut c = Collect(Vec::new(), Vec::new());
    m.visit(&mut c);
    c.1
}

fn median(mut v: Vec<f32>) -> f32 {
    v.sort_by(f32::total_cmp);
    v[v.len() / 2]
}

#[test]
fn depth_to_disp_inverts_disp_to_depth() {
    let (lo, hi) = DEPTH_RANGE;
    for d in [0.15f32, 1.0, 10.0, 80.0] {
        let s = depth_to_disp(d, lo, hi);
        let (_, depth) = disp_to_depth(Tensor::<1>::from_floats([s], &Device::flex()), lo, hi);
        let back = depth.into_data().try_to_vec::<f32>().unwrap()[0];
        assert!((back - d).abs() < 1e-4 * d, "{d} -> {s} -> {back}");
    }
}

#[test]
fn initial_depth_sets_where_a_fresh_network_predicts() {
    let dev = Device::flex();
    let _guard = RNG_LOCK.lock().unwrap_or_else(|e| e.into_inner());
    let config = tiny_net();
    dev.seed(7);
    let nets = config.init(&dev).unwrap();
    let img =
        Tensor::<4>::random([2, 3, config.height, config.width], burn::tensor::Distribution::Uniform(0.0, 1.0), &dev);
    let depth_of = |net: &swindepth::model::network::DepthNet| {
        let (_, d) = disp_to_depth(net.valid().disparity(img.clone()), DEPTH_RANGE.0, DEPTH_RANGE.1);
        median(d.into_data().try_to_vec::<f32>().unwrap())
    };
    // The official start: sigmoid about 0.5, about 0.2 m.
    let plain = depth_of(&nets.depth);
    assert!(plain < 0.5, "fresh network's median depth {plain}");
    for want in [3.0f32, 10.0, 30.0] {
        let net = nets.depth.clone().set_initial_disparity(depth_to_disp(want, DEPTH_RANGE.0, DEPTH_RANGE.1));
        let got = depth_of(&net);
        assert!(got > want / 2.0 && got < want * 2.0, "initial depth {want}: median {got}");
    }
}

#[test]
fn translation_gain_scales_the_pose_translation_only() {
    let dev = Device::flex();
    let _guard = RNG_LOCK.lock().unwrap_or_else(|e| e.into_inner());
    let config = tiny_net();
    dev.seed(8);
    let mut pose = config.init(&dev).unwrap().pose.unwrap().valid();
    let pair = Tensor::<4>::random([1, 6, config.height, config.width], burn::tensor::Distribution::Default, &dev);
    let values = |t: Tensor<3>| t.into_data().try_to_vec::<f32>().unwrap();
    let (a1, t1) = pose.forward(pair.clone());
    pose.translation_gain = 100.0;
    let (a100, t100) = pose.forward(pair);
    assert_eq!(values(a1), values(a100));
    for (x, y) in values(t1).into_iter().zip(values(t100)) {
        assert!((y - 100.0 * x).abs() <= 1e-4 * y.abs().max(1e-6), "{x} x100 != {y}");
    }
}

#[test]
fn the_pose_network_can_have_its_own_learning_rate() {
    let dir = TempDir::new("pose-lr");
    let world = dir.0.join("world");
    tiny_world(&world);
    let mut opts = tiny_options(&world);
    opts.steps = Some(1);
    train(&opts, &dir.0.join("same"), false).unwrap();
    opts.pose_learning_rate = Some(1e-9);
    train(&opts, &dir.0.join("slow"), false).unwrap();
    let (_, same) = load_weights(&dir.0.join("same/weights.safetensors"));
    let (_, slow) = load_weights(&dir.0.join("slow/weights.safetensors"));
    // The depth network's step is unchanged, bit for bit; the pose network barely moved.
    assert_eq!(flat(&same.depth), flat(&slow.depth));
    // Adam's first step moves every parameter with a gradient by about its rate: the pose
    // parameters of the two runs are apart by the common rate less 1e-9.
    let (p_same, p_slow) = (flat(same.pose.as_ref().unwrap()), flat(slow.pose.as_ref().unwrap()));
    let apart = p_same.iter().zip(&p_slow).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
    let lr = opts.learning_rate as f32;
    assert!((apart - lr).abs() < 0.02 * lr, "pose parameters apart by {apart}, the rate is {lr}");
}

#[test]
fn the_new_options_are_checked() {
    let dir = TempDir::new("lever-checks");
    let mut opts = tiny_options(&dir.0);
    opts.initial_depth = Some(150.0);
    assert!(format!("{:#}", opts.check().unwrap_err()).contains("--initial-depth"));
    opts.initial_depth = Some(10.0);
    opts.pose_learning_rate = Some(0.0);
    assert!(format!("{:#}", opts.check().unwrap_err()).contains("--pose-learning-rate"));
    opts.pose_learning_rate = None;
    opts.net.translation_gain = -1.0;
    let _guard = RNG_LOCK.lock().unwrap_or_else(|e| e.into_inner());
    assert!(format!("{:#}", opts.net.init(&Device::flex()).unwrap_err()).contains("translation gain"));
}

#[test]
fn the_command_line_sets_the_levers() {
    let dir = TempDir::new("lever-cli");
    let world = dir.0.join("world");
    tiny_world(&world);
    let run = dir.0.join("run");
    let path = |p: &std::path::Path| p.to_str().unwrap().to_string();
    let args = [
        "train",
        "--preset",
        "demo",
        "--data-path",
        &path(&world),
        "--split-file",
        &path(&world.join("splits/train_files.txt")),
        "--out",
        &path(&run),
        "--height",
        "64",
        "--width",
        "96",
        "--steps",
        "1",
        "--initial-depth",
        "12.5",
        "--translation-gain",
        "100",
        "--pose-learning-rate",
        "1e-4",
        "--pose-input-scale",
        "1",
    ];
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_swindepth")).args(args).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let o = swindepth::train::RunDir(run).read_options().unwrap();
    assert_eq!(
        (o.initial_depth, o.net.translation_gain, o.pose_learning_rate, o.net.pose_input_scale),
        (Some(12.5), 100.0, Some(1e-4), 1)
    );
}

#[test]
fn initial_motion_starts_the_pose_network_driving_forward() {
    let dev = Device::flex();
    let _guard = RNG_LOCK.lock().unwrap_or_else(|e| e.into_inner());
    dev.seed(9);
    for gain in [1.0f32, 100.0] {
        let mut config = tiny_net();
        config.translation_gain = gain;
        let pose = config.init(&dev).unwrap().pose.unwrap();
        let plain = pose.clone().valid();
        let primed = pose.set_initial_translation([0.0, 0.0, -1.5]).valid();
        let (h, w) = (config.height, config.width);
        let first = Tensor::<4>::random([2, 3, h, w], burn::tensor::Distribution::Uniform(0.0, 1.0), &dev);
        let second = Tensor::<4>::random([2, 3, h, w], burn::tensor::Distribution::Uniform(0.0, 1.0), &dev);
        let t = |p: &swindepth::model::network::PoseNet| {
            let m = p.transform(first.clone(), second.clone(), false).into_data().try_to_vec::<f32>().unwrap();
            (0..2).map(|b| [m[b * 16 + 3], m[b * 16 + 7], m[b * 16 + 11]]).collect::<Vec<_>>()
        };
        // The official start is about no motion; the primed one about the prior, whatever
        // the gain (the input's contribution is the same small noise around it).
        for (p, q) in t(&plain).into_iter().zip(t(&primed)) {
            let norm = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
            assert!(gain > 1.0 || norm < 0.05, "fresh translation {p:?}");
            assert!(q[0].abs() < 0.5 && q[1].abs() < 0.5 && (q[2] + 1.5).abs() < 0.5, "gain {gain}: {q:?}");
        }
    }
}

#[test]
fn saturation_diagnostics_count_depths_at_the_ends_of_the_range() {
    let dir = TempDir::new("saturation");
    let world = dir.0.join("world");
    tiny_world(&world);
    let opts = tiny_options(&world);
    let data = std::sync::Arc::new(common::training::dataset(&world, "val_files.txt"));
    let dev = Device::flex();
    let _guard = RNG_LOCK.lock().unwrap_or_else(|e| e.into_inner());
    dev.seed(10);
    let nets = opts.net.init(&dev).unwrap();
    // Heads with zero weights predict exactly the prior depth everywhere.
    let at = |depth: f32| {
        let mut n = nets.clone();
        if let swindepth::model::network::Decoder::Dcmnet(d) = &mut n.depth.decoder {
            for conv in &mut d.last_layer {
                conv.weight = conv.weight.clone().map(|w| w.zeros_like());
            }
        }
        n.depth = n.depth.set_initial_disparity(depth_to_disp(depth, DEPTH_RANGE.0, DEPTH_RANGE.1));
        swindepth::train::validation::validation_pass(&n.valid(), &data, &opts, &dev).unwrap().diagnostics
    };
    // 0.1-100 m with the factor 1.25: beyond 80 m is the floor, below 0.125 m the ceiling.
    let (far, middle, near) = (at(85.0), at(10.0), at(0.12));
    assert_eq!((far.disp_floor, far.disp_ceiling), (1.0, 0.0), "{far:?}");
    assert_eq!((middle.disp_floor, middle.disp_ceiling), (0.0, 0.0), "{middle:?}");
    assert_eq!((near.disp_floor, near.disp_ceiling), (0.0, 1.0), "{near:?}");
}
