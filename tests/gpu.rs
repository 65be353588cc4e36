//! The GPU path (burn's wgpu backend, `cargo test --release --features gpu --test gpu`) against
//! Flex, on whatever adapter `SWINDEPTH_ADAPTER` names (default: a discrete GPU first; CI runs
//! it on Mesa's lavapipe, a Vulkan device on the CPU): forward passes, the objective and its
//! gradients, training, checkpoints moved between devices, predict's outputs.
//!
//! Built without the `gpu` feature this file is empty. Built with it, a missing adapter is a
//! failure: the build says a GPU is there to test.
#![cfg(feature = "gpu")]

mod common;

use std::path::Path;

use burn::module::{Module, ModuleVisitor, Param};
use burn::tensor::{Device, Tensor};
use common::training::*;
use common::*;
use rand::SeedableRng;
use swindepth::device::{Adapter, DeviceKind};
use swindepth::model::network::{NetConfig, Networks};
use swindepth::model::resnet::ResnetLayers;
use swindepth::train::batch::{batch_loss, collate};
use swindepth::train::{TrainOptions, read_log};

fn gpu() -> Device {
    let adapter = Adapter::from_env().expect("SWINDEPTH_ADAPTER");
    DeviceKind::Wgpu.open(adapter).unwrap_or_else(|e| panic!("{e:#}"))
}

/// A network's config without drop-path, for comparisons outside the trainer: its masks come
/// from Flex's generator on every device, but two forward passes in a row draw different ones
/// (the trainer seeds the generator at every step, so its runs keep drop-path).
fn deterministic(mut net: NetConfig) -> NetConfig {
    if let swindepth::model::network::EncoderConfig::Swin(s) = &mut net.encoder {
        s.drop_path_rate = 0.0;
    }
    net
}

/// Networks initialised (seeded) on Flex.
fn flex_networks(net: &NetConfig, device: &Device) -> Networks {
    let _guard = RNG_LOCK.lock().unwrap_or_else(|e| e.into_inner());
    device.seed(7);
    let nets = net.init(device).unwrap();
    // Drawn now, under the lock, not at first use.
    swindepth::model::materialize(&nets);
    nets
}

/// `max |a - b| / max(max |b|, floor)`.
fn relative_error(a: &[f32], b: &[f32], floor: f32) -> f32 {
    assert_eq!(a.len(), b.len());
    let diff = a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max);
    let scale = b.iter().map(|y| y.abs()).fold(floor, f32::max);
    diff / scale
}

#[test]
fn the_adapter_opens_and_says_what_it_is() {
    let device = gpu();
    let name = swindepth::device::describe(&device);
    eprintln!("GPU tests on {name}");
    assert!(name.starts_with("wgpu: ") && name.len() > 6, "{name}");
    // The same selector opened twice is the same device (burn initialises it once).
    assert_eq!(gpu(), device);
    // A `gpu` build without `vulkan`: that backend is an error naming the feature.
    if !DeviceKind::Vulkan.compiled() {
        let e = DeviceKind::Vulkan.open(Adapter::Default).unwrap_err().to_string();
        assert!(e.contains("without the `vulkan` feature"), "{e}");
    }
}

#[test]
fn swindepth_and_resnet_forward_passes_match_flex() {
    let gpu = gpu();
    let flex = Device::flex();
    let mut resnet = NetConfig::monodepth2(ResnetLayers::R18);
    (resnet.height, resnet.width) = (H, W);
    for (name, net) in [("swindepth", deterministic(tiny_net())), ("resnet18", resnet)] {
        let nets = flex_networks(&net, &flex);
        let on_gpu = nets.clone().to_device(&gpu);
        let x = uniform(&mut rng(3), 2 * 3 * H * W, 0.0, 1.0);
        let out = |nets: &Networks, d: &Device| {
            let img = tensor(x.clone(), [2, 3, H, W], d);
            let disps = nets.depth.forward(img.clone());
            let pair = Tensor::cat(vec![img.clone(), img.flip([3])], 1);
            let (axis, translation) = nets.pose.as_ref().unwrap().forward(pair);
            (disps.into_iter().map(values).collect::<Vec<_>>(), values(axis), values(translation))
        };
        let (d0, a0, t0) = out(&nets, &flex);
        let (d1, a1, t1) = out(&on_gpu, &gpu);
        assert_eq!(d0.len(), d1.len());
        for (s, (a, b)) in d1.iter().zip(&d0).enumerate() {
            assert_close(a, b, 1e-4, 0.0, &format!("{name} disparity scale {s}"));
        }
        // Pose outputs are ~0.01 (Monodepth2's scaling): compare relative to their size.
        assert!(relative_error(&a1, &a0, 1e-6) < 1e-3, "{name} axis-angle {a1:?} vs {a0:?}");
        assert!(relative_error(&t1, &t0, 1e-6) < 1e-3, "{name} translation {t1:?} vs {t0:?}");
    }
}

/// `f`'s value and its gradient with respect to the first of `inputs` (random-weighted sum of the output,
/// so the upstream gradient is dense), on `device` (with autodiff).
fn value_and_grads<const D: usize>(
    inputs: &[(Vec<f32>, [usize; 4])],
    weights_seed: u64,
    device: &Device,
    f: &dyn Fn(Vec<Tensor<4>>) -> Tensor<D>,
) -> (Vec<f32>, Vec<Vec<f32>>) {
    // The first input is trained, the others are constants (as the target frame is).
    let xs: Vec<Tensor<4>> = inputs
        .iter()
        .enumerate()
        .map(|(i, (v, s))| {
            let t = tensor(v.clone(), *s, device);
            if i == 0 { t.require_grad() } else { t }
        })
        .collect();
    let y = f(xs.clone());
    let shape = y.dims();
    let w = uniform(&mut rng(weights_seed), shape.iter().product(), -1.0, 1.0);
    let loss = (y.clone() * Tensor::<D>::from_data(burn::tensor::TensorData::new(w, shape), device)).sum();
    let grads = loss.backward();
    (values(y), vec![values(xs[0].grad(&grads).expect("the input's gradient"))])
}

/// Compares `f` on the GPU and on Flex: the output to `tol` relative to its largest entry,
/// the first input's gradient likewise.
fn same_on_both<const D: usize>(
    what: &str,
    inputs: &[(Vec<f32>, [usize; 4])],
    tol: f32,
    f: &dyn Fn(Vec<Tensor<4>>) -> Tensor<D>,
) {
    let (y0, g0) = value_and_grads(inputs, 5, &Device::flex().autodiff(), f);
    let (y1, g1) = value_and_grads(inputs, 5, &gpu().autodiff(), f);
    let e = relative_error(&y1, &y0, 1e-6);
    assert!(e <= tol, "{what}: output differs by {e:.2e}");
    for (i, (a, b)) in g1.iter().zip(&g0).enumerate() {
        let e = relative_error(a, b, 1e-9);
        assert!(e <= tol, "{what}: gradient {i} differs by {e:.2e} of its largest entry");
    }
}

#[test]
fn the_objectives_operations_and_their_gradients_match_flex() {
    use swindepth::ops::{grid_sample, photometric, projection, resize};
    let mut r = rng(21);
    let (b, h, w) = (2, 16, 24);
    let img = |r: &mut rand_chacha::ChaCha8Rng, c: usize, h: usize, w: usize| {
        (uniform(r, b * c * h * w, 0.0, 1.0), [b, c, h, w])
    };
    // Disparities upsampled to the full size (the objective's scales 1-3), features resized in
    // DCMNet (several channels), and a downsampling.
    for (c, ih, iw, oh, ow) in [(1, 8, 12, h, w), (1, 4, 6, h, w), (1, 2, 3, h, w), (3, 8, 12, h, w), (2, h, w, 5, 7)] {
        let x = img(&mut r, c, ih, iw);
        same_on_both(&format!("resize {ih}x{iw} -> {oh}x{ow}, {c} channels"), &[x], 1e-4, &|x| {
            resize::resize(x[0].clone(), oh, ow)
        });
    }
    let (pred, target) = (img(&mut r, 3, h, w), img(&mut r, 3, h, w));
    same_on_both("photometric error", &[pred.clone(), target.clone()], 1e-4, &|x| {
        photometric::photometric_error(x[0].clone(), x[1].clone())
    });
    same_on_both("SSIM", &[pred.clone(), target.clone()], 1e-4, &|x| photometric::ssim(x[0].clone(), x[1].clone()));
    // On the GPU the photometric error is our CubeCL kernel: against the composed formula there,
    // at odd sizes (and the smallest, 2x2, where reflection reads a pixel twice per window).
    for (c, h, w) in [(3, h, w), (3, 7, 5), (1, 2, 2)] {
        let (p, t) = (img(&mut r, c, h, w), img(&mut r, c, h, w));
        let dev = gpu().autodiff();
        let (y0, g0) =
            value_and_grads(&[p.clone(), t.clone()], 5, &dev, &|x| photometric::reference(x[0].clone(), x[1].clone()));
        let (y1, g1) =
            value_and_grads(&[p, t], 5, &dev, &|x| photometric::photometric_error(x[0].clone(), x[1].clone()));
        let e = relative_error(&y1, &y0, 1e-6);
        assert!(e <= 1e-4, "photometric kernel {c}x{h}x{w}: output differs from the reference by {e:.2e}");
        let e = relative_error(&g1[0], &g0[0], 1e-9);
        assert!(e <= 1e-4, "photometric kernel {c}x{h}x{w}: gradient differs from the reference by {e:.2e}");
    }
    // A view-synthesis grid reaching past the border on the left.
    let mut grid = Vec::with_capacity(b * h * w * 2);
    for _ in 0..b {
        for y in 0..h {
            for x in 0..w {
                grid.push(-1.1 + 2.1 * x as f32 / (w - 1) as f32 + 0.01 * (y as f32).sin());
                grid.push(-1.0 + 2.0 * y as f32 / (h - 1) as f32 * 0.97);
            }
        }
    }
    same_on_both("grid sample", &[pred.clone(), (grid, [b, h, w, 2])], 1e-4, &|x| {
        grid_sample::grid_sample_border(x[0].clone(), x[1].clone())
    });
    let depth = (uniform(&mut r, b * h * w, 1.0, 20.0), [b, 1, h, w]);
    let n = swindepth::data::kitti::KITTI_DEFAULT_K;
    let (k, inv) = swindepth::geometry::intrinsics(n[0] * w as f64, n[1] * h as f64, n[2] * w as f64, n[3] * h as f64);
    let pose = |d: &Device| {
        let t = swindepth::geometry::mat4_tensor(&vec![k; b], d).matmul(swindepth::geometry::mat4_tensor(
            &vec![[[1.0, 0.01, 0.0, 0.1], [-0.01, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, -0.5], [0.0, 0.0, 0.0, 1.0]]; b],
            d,
        ));
        t.slice([0..b, 0..3, 0..4])
    };
    same_on_both("projection", &[depth], 1e-4, &|x| {
        let d = x[0].device();
        projection::project_depth(x[0].clone(), swindepth::geometry::mat4_tensor(&vec![inv; b], &d), pose(&d))
    });
    let disp = img(&mut r, 1, h, w);
    same_on_both("smoothness", &[disp, target], 1e-4, &|x| {
        swindepth::loss::smoothness::normalised_smooth_loss(x[0].clone(), x[1].clone())
    });
}

/// Every parameter's gradient by path.
fn gradients(nets: &Networks, grads: &burn::tensor::Gradients) -> Vec<(String, Vec<f32>)> {
    struct Collect<'a> {
        grads: &'a burn::tensor::Gradients,
        path: Vec<String>,
        out: Vec<(String, Vec<f32>)>,
    }
    impl ModuleVisitor for Collect<'_> {
        fn enter_module(&mut self, name: &str, _: &str) {
            self.path.push(name.to_string());
        }
        fn exit_module(&mut self, _: &str, _: &str) {
            self.path.pop();
        }
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            if let Some(g) = param.val().grad(self.grads) {
                self.out.push((self.path.join("."), values(g)));
            }
        }
    }
    let mut c = Collect { grads, path: Vec::new(), out: Vec::new() };
    nets.visit(&mut c);
    c.out
}

/// Two gradients of the same parameters agree: `max |a - b| <= tol * max |b|`, tensor by
/// tensor; a tensor whose reference gradient is below `floor` of the largest entry of the
/// whole set is skipped (gradients that are zero in exact arithmetic, such as the bias of a
/// LayerNorm feeding a 1x1 convolution and a training-mode BatchNorm, are rounding on both).
fn assert_gradients_agree(
    what: &str,
    got: &[(String, Vec<f32>)],
    want: &[(String, Vec<f32>)],
    tol: f32,
    floor: f32,
) -> usize {
    assert_eq!(got.len(), want.len(), "{what}: parameters with a gradient");
    let largest = want.iter().flat_map(|(_, v)| v.iter().map(|x| x.abs())).fold(0.0, f32::max);
    let mut worse = Vec::new();
    let mut compared = 0;
    for ((p0, v0), (p1, v1)) in want.iter().zip(got) {
        assert_eq!(p0, p1, "{what}");
        if v0.iter().map(|x| x.abs()).fold(0.0, f32::max) < floor * largest {
            continue;
        }
        compared += 1;
        let e = relative_error(v1, v0, 1e-12);
        if e > tol {
            worse.push(format!("{p0}: {e:.2e}"));
        }
    }
    assert!(worse.is_empty(), "{what}: gradients that differ by more than {tol} of their largest entry: {worse:?}");
    compared
}

#[test]
fn the_objective_and_its_gradients_match_flex() {
    let dir = TempDir::new("gpu-objective");
    tiny_world(&dir.0);
    let data = dataset(&dir.0, "train_files.txt");
    let samples: Vec<_> = (0..2).map(|i| data.load(i, Some(i as u64), false).unwrap()).collect();
    let opts = tiny_options(&dir.0);
    let flex = Device::flex().autodiff();
    let mut nets = flex_networks(&deterministic(opts.net.clone()), &flex);
    // The demo preset's start priors (as the trainer applies them): a depth of about
    // `initial_depth` and `initial_motion` forward per frame, so that the warps are real.
    let o = &opts.objective;
    let sigmoid = swindepth::geometry::depth_to_disp(opts.initial_depth.expect("demo prior"), o.min_depth, o.max_depth);
    nets.depth = nets.depth.set_initial_disparity(sigmoid);
    let pose = nets.pose.take().expect("pose network");
    nets.pose = Some(pose.set_initial_translation([0.0, 0.0, -opts.initial_motion.expect("demo prior")]));
    // The paper's objective, and the same without the per-pixel minimum (sources averaged, no
    // identity errors): where a warped and an identity error are within rounding of each
    // other the minimum picks either, and the pixel's gradient moves from one term to the other.
    let mut smooth = opts.objective;
    (smooth.reprojection.avg_reprojection, smooth.reprojection.disable_automasking) = (true, true);
    let run = |nets: &Networks, device: &Device, objective: &swindepth::loss::objective::ObjectiveOptions| {
        let batch = collate(&samples, H, W, device);
        let mut r = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let out = batch_loss(nets, &batch, &opts.frame_ids, objective, &mut r);
        let grads = out.total.backward();
        let per_scale: Vec<f32> = out.per_scale.into_iter().flat_map(values).collect();
        let disps: Vec<_> = out.disps.into_iter().map(|t| (values(t.clone()), t.dims())).collect();
        let poses: Vec<_> = out.poses.into_iter().map(|t| (values(t.clone()), t.dims())).collect();
        (values(out.total)[0], per_scale, gradients(nets, &grads), disps, poses)
    };
    let gpu_nets = nets.clone().fork(&gpu().autodiff());
    let pose = |g: &[(String, Vec<f32>)]| g.iter().filter(|(p, _)| p.starts_with("pose")).cloned().collect::<Vec<_>>();
    let (l0, s0, g0, disps, poses) = run(&nets, &flex, &opts.objective);
    let (l1, s1, g1, _, _) = run(&gpu_nets, &gpu().autodiff(), &opts.objective);
    eprintln!("objective: flex {l0:.6}, gpu {l1:.6}");
    assert!((l1 - l0).abs() <= 1e-3 * l0.abs(), "objective {l1} vs {l0}");
    assert!(relative_error(&s1, &s0, 1e-6) <= 1e-3, "per-scale {s1:?} vs {s0:?}");
    // The pose network's gradient: 1.2e-2 at most with the paper's objective (the minimum's
    // choices), 1e-3 without the minimum.
    let n = assert_gradients_agree("pose network, paper objective", &pose(&g1), &pose(&g0), 3e-2, 1e-4);
    assert!(n > 20, "pose gradients compared: {n}");
    let (_, _, g0, _, _) = run(&nets, &flex, &smooth);
    let (_, _, g1, _, _) = run(&gpu_nets, &gpu().autodiff(), &smooth);
    assert_gradients_agree("pose network, no minimum", &pose(&g1), &pose(&g0), 1e-3, 1e-4);
    // The depth network's, the four scales' terms summed through it (burn-cubecl's fusion made
    // the coarser heads' gradients differ by 0.7 to 2.7 of their largest entry here: `gpu` now
    // builds without it, see the README).
    let depth =
        |g: &[(String, Vec<f32>)]| g.iter().filter(|(p, _)| p.starts_with("depth")).cloned().collect::<Vec<_>>();
    let n = assert_gradients_agree("depth network, no minimum", &depth(&g1), &depth(&g0), 2e-3, 1e-4);
    assert!(n > 20, "depth gradients compared: {n}");

    // The objective alone (no minimum), with respect to the disparities (Flex's network
    // outputs as leaves) and the poses.
    let objective_grads = |device: &Device| {
        let batch = collate(&samples, H, W, device);
        let d: Vec<Tensor<4>> = disps.iter().map(|(v, s)| tensor(v.clone(), *s, device).require_grad()).collect();
        let p: Vec<Tensor<3>> = poses.iter().map(|(v, s)| tensor(v.clone(), *s, device).require_grad()).collect();
        let mut r = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let out = swindepth::loss::objective::objective(&d, &p, &batch.frames, &smooth, &mut r);
        let grads = out.total.backward();
        let mut all: Vec<(String, Vec<f32>)> = d
            .iter()
            .enumerate()
            .map(|(s, t)| (format!("disparity {s}"), values(t.grad(&grads).expect("gradient"))))
            .collect();
        all.extend(p.iter().enumerate().map(|(i, t)| (format!("pose {i}"), values(t.grad(&grads).expect("gradient")))));
        all
    };
    let (a0, a1) = (objective_grads(&flex), objective_grads(&gpu().autodiff()));
    for ((what, b), (_, a)) in a0.iter().zip(&a1) {
        let e = relative_error(a, b, 1e-12);
        eprintln!("the objective's gradient with respect to the {what}: {e:.2e}");
        assert!(e <= 1e-3, "the objective's gradient with respect to the {what} differs by {e:.2e}");
    }
}

#[test]
fn the_depth_networks_backward_matches_flex_at_each_output_scale() {
    let flex = Device::flex().autodiff();
    let nets = flex_networks(&deterministic(tiny_net()), &flex);
    let gpu_nets = nets.clone().fork(&gpu().autodiff());
    let x = uniform(&mut rng(3), 2 * 3 * H * W, 0.0, 1.0);
    for scale in 0..4 {
        // A random-weighted sum of the disparity at `scale`: a dense upstream gradient.
        let run = |nets: &Networks, d: &Device| {
            let disps = nets.depth.forward(tensor(x.clone(), [2, 3, H, W], d));
            let y = disps[scale].clone();
            let w = uniform(&mut rng(9 + scale as u64), y.dims().iter().product(), -1.0, 1.0);
            let loss = (y.clone() * tensor(w, y.dims(), d)).sum();
            gradients(nets, &loss.backward())
        };
        // 2e-3: float32 sums in another order through the network (1.1e-3 measured at most).
        let n = assert_gradients_agree(
            &format!("scale {scale}"),
            &run(&gpu_nets, &gpu().autodiff()),
            &run(&nets, &flex),
            2e-3,
            1e-4,
        );
        assert!(n > 20, "scale {scale}: depth gradients compared: {n}");
    }
}

/// The same with the four scales' terms summed, as the objective sums them.
#[test]
fn the_depth_networks_backward_matches_flex_over_all_scales_together() {
    let flex = Device::flex().autodiff();
    let nets = flex_networks(&deterministic(tiny_net()), &flex);
    let gpu_nets = nets.clone().fork(&gpu().autodiff());
    let x = uniform(&mut rng(3), 2 * 3 * H * W, 0.0, 1.0);
    let run = |nets: &Networks, d: &Device| {
        let disps = nets.depth.forward(tensor(x.clone(), [2, 3, H, W], d));
        let mut loss: Option<Tensor<1>> = None;
        for (scale, y) in disps.iter().enumerate() {
            let w = uniform(&mut rng(9 + scale as u64), y.dims().iter().product(), -1.0, 1.0);
            let term = (y.clone() * tensor(w, y.dims(), d)).sum();
            loss = Some(match loss {
                Some(l) => l + term,
                None => term,
            });
        }
        gradients(nets, &loss.expect("four scales").backward())
    };
    let n = assert_gradients_agree("all scales", &run(&gpu_nets, &gpu().autodiff()), &run(&nets, &flex), 2e-3, 1e-4);
    assert!(n > 20, "depth gradients compared: {n}");
}

fn losses(run: &Path) -> Vec<f64> {
    read_log(&run.join("log.jsonl")).unwrap().0.into_iter().map(|(_, l)| l).collect()
}

/// A tiny-world run of `steps` steps of batch 2 (lr 1e-3), with drop-path (seeded per step,
/// drawn the same on both devices).
fn short_options(world: &Path, steps: usize) -> TrainOptions {
    let mut o = tiny_options(world);
    (o.epochs, o.steps, o.learning_rate, o.val_split_file) = (20, Some(steps), 1e-3, None);
    o
}

#[test]
fn training_on_the_gpu_lowers_the_loss() {
    let dir = TempDir::new("gpu-train");
    let world = dir.0.join("world");
    tiny_world(&world);
    let opts = short_options(&world, 20);
    train_on(&opts, &dir.0.join("gpu"), false, gpu().autodiff()).unwrap();
    let l = losses(&dir.0.join("gpu"));
    assert_eq!(l.len(), 20);
    let (first, last) = (l[..4].iter().sum::<f64>() / 4.0, l[16..].iter().sum::<f64>() / 4.0);
    eprintln!("gpu training: first 4 steps {first:.4}, last 4 {last:.4}");
    assert!(last < 0.9 * first, "the loss did not fall: {l:?}");
    // The first step's loss equals Flex's (same options and seed): the run starts from the
    // same weights on both devices (drawn on the CPU before anything else uses the generator;
    // burn's lazy initializers would otherwise draw them on the GPU at the first forward pass).
    let flex_run = dir.0.join("flex");
    train(&TrainOptions { steps: Some(1), ..opts }, &flex_run, false).unwrap();
    let flex_first = losses(&flex_run)[0];
    eprintln!("first step: gpu {:.6}, flex {flex_first:.6}", l[0]);
    assert!((l[0] - flex_first).abs() <= 1e-3 * flex_first, "first step: gpu {} vs flex {flex_first}", l[0]);
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap() {
        let path = entry.unwrap().path();
        let dest = to.join(path.file_name().unwrap());
        if path.is_dir() { copy_dir(&path, &dest) } else { std::fs::copy(&path, &dest).map(|_| ()).unwrap() }
    }
}

/// A checkpoint written on one device resumes on the other: 3 steps on one device, then the
/// run folder copied and resumed for 3 more on each device. The first resumed step's loss
/// (the checkpoint's weights, before any further update) is the same on both, and each
/// continues to step 6.
#[test]
fn checkpoints_resume_on_the_other_device() {
    let dir = TempDir::new("gpu-resume");
    let world = dir.0.join("world");
    tiny_world(&world);
    let opts = short_options(&world, 6);
    let part = TrainOptions { steps: Some(3), ..opts.clone() };
    for (name, first) in [("written on the gpu", gpu().autodiff()), ("written on flex", Device::flex().autodiff())] {
        let run = dir.0.join(name.replace(' ', "_"));
        train_on(&part, &run, false, first).unwrap();
        let mut step4 = Vec::new();
        for (device_name, device) in [("flex", Device::flex().autodiff()), ("gpu", gpu().autodiff())] {
            let copy = dir.0.join(format!("{}_{device_name}", name.replace(' ', "_")));
            copy_dir(&run, &copy);
            let s = train_on(&opts, &copy, true, device).unwrap();
            assert_eq!(s.position.step, 6, "{name}, resumed on {device_name}");
            let l = losses(&copy);
            assert_eq!(l.len(), 6, "{name}, resumed on {device_name}");
            assert!(l.iter().all(|v| v.is_finite()), "{name}, resumed on {device_name}: {l:?}");
            step4.push(l[3]);
        }
        eprintln!("{name}: step 4 resumed on flex {:.6}, on the gpu {:.6}", step4[0], step4[1]);
        assert!(
            (step4[0] - step4[1]).abs() <= 1e-3 * step4[0],
            "{name}: step 4 on flex {} vs gpu {}",
            step4[0],
            step4[1]
        );
    }
}

#[test]
fn predict_writes_the_same_pictures_and_arrays_as_flex() {
    let dir = TempDir::new("gpu-predict");
    let world = dir.0.join("world");
    tiny_world(&world);
    let net = deterministic(tiny_net());
    let nets = flex_networks(&net, &Device::flex());
    let weights = dir.0.join("tiny.safetensors");
    swindepth::weights::save(&weights, &nets, &net).unwrap();
    let image = swindepth::data::kitti::image_path(
        &world,
        &swindepth::synth::drive_folder(0),
        swindepth::data::kitti::Side::Left,
        4,
        "png",
    );
    let predict = |device: &str| {
        let out = dir.0.join(device);
        let status = std::process::Command::new(env!("CARGO_BIN_EXE_swindepth"))
            .args(["predict", "--weights", weights.to_str().unwrap(), "--input", image.to_str().unwrap()])
            .args(["--out", out.to_str().unwrap(), "--save-npy", "--device", device])
            .status()
            .unwrap();
        assert!(status.success(), "predict --device {device}");
        let stem = image.file_stem().unwrap().to_str().unwrap().to_string();
        let png = image::open(out.join(format!("{stem}_disp.png"))).unwrap().to_rgb8().into_raw();
        let npy = std::fs::read(out.join(format!("{stem}_disp.npy"))).unwrap();
        let npy: Vec<f32> = npyz::NpyFile::new(&npy[..]).unwrap().into_vec().unwrap();
        (png, npy)
    };
    let (png0, npy0) = predict("flex");
    let (png1, npy1) = predict("wgpu");
    assert_close(&npy1, &npy0, 1e-4, 1e-4, "disparity array");
    let worst = png0.iter().zip(&png1).map(|(a, b)| a.abs_diff(*b)).max().unwrap();
    assert!(worst <= 2, "the colour-mapped pictures differ by {worst} levels");
}
