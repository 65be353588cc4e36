//! Every parameter tensor starts as the official code's does when it trains from scratch
//! (`model::init`): mean and standard deviation against the formula, within sampling error.

use std::collections::HashMap;

use burn::module::{Module, ModuleVisitor, Param};
use burn::tensor::{Device, Tensor};
use swindepth::model::network::NetConfig;
use swindepth::model::resnet::ResnetLayers;

/// Every float tensor of a module by its path (`depth.encoder.Swin.stages.0...`).
fn tensors<M: Module>(module: &M) -> Vec<(String, Vec<usize>, Vec<f32>)> {
    struct Collect {
        path: Vec<String>,
        out: Vec<(String, Vec<usize>, Vec<f32>)>,
    }
    impl ModuleVisitor for Collect {
        fn enter_module(&mut self, name: &str, _: &str) {
            self.path.push(name.to_string());
        }
        fn exit_module(&mut self, _: &str, _: &str) {
            self.path.pop();
        }
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            let t = param.val();
            let shape = t.dims().to_vec();
            let values = t.into_data().convert::<f32>().try_into_vec::<f32>().unwrap();
            self.out.push((self.path.join("."), shape, values));
        }
    }
    let mut c = Collect { path: Vec::new(), out: Vec::new() };
    module.visit(&mut c);
    c.out
}

#[derive(Debug, Clone, Copy)]
enum Expect {
    Constant(f32),
    Normal(f64),
    /// U(-b, b).
    Uniform(f64),
}

/// The official initialisation of the tensor at `path` (see `swindepth::model::init`).
fn expected(path: &str, shape: &[usize], shapes: &HashMap<String, Vec<usize>>) -> Expect {
    let (parent, leaf) = path.rsplit_once('.').unwrap();
    match leaf {
        "gamma" | "running_var" => return Expect::Constant(1.0),
        "beta" | "running_mean" => return Expect::Constant(0.0),
        "bias_table" => return Expect::Normal(0.02),
        _ => {}
    }
    let resnet = path.contains(".Resnet.") || path.starts_with("pose.encoder.");
    let conv_module = path.contains(".Dcmnet.") && parent.ends_with(".conv");
    if leaf == "weight" && shape.len() == 4 && (resnet || conv_module) {
        let fan_out = shape[0] * shape[2] * shape[3];
        return Expect::Normal((2.0 / fan_out as f64).sqrt());
    }
    // PyTorch's default for nn.Linear / nn.Conv2d: U(±1/√fan_in) for weight and bias.
    let weight = if leaf == "weight" { shape.to_vec() } else { shapes[&format!("{parent}.weight")].clone() };
    let fan_in = match weight.as_slice() {
        [_, cin, kh, kw] => cin * kh * kw,
        [d_in, _] => *d_in, // burn's Linear weight is [in, out]
        s => panic!("{path}: unexpected weight shape {s:?}"),
    };
    Expect::Uniform(1.0 / (fan_in as f64).sqrt())
}

fn check(config: &NetConfig) {
    let nets = config.init(&Device::flex()).unwrap();
    let all = tensors(&nets);
    let shapes: HashMap<String, Vec<usize>> = all.iter().map(|(p, s, _)| (p.clone(), s.clone())).collect();
    let mut kinds = HashMap::new();
    for (path, shape, v) in &all {
        let e = expected(path, shape, &shapes);
        *kinds.entry(format!("{e:?}").split('(').next().unwrap().to_string()).or_insert(0) += 1;
        let n = v.len() as f64;
        let mean = v.iter().map(|&x| x as f64).sum::<f64>() / n;
        let std = (v.iter().map(|&x| (x as f64 - mean).powi(2)).sum::<f64>() / n).sqrt();
        let (want_std, bound) = match e {
            Expect::Constant(c) => {
                assert!(v.iter().all(|&x| x == c), "{path}: expected all {c}");
                continue;
            }
            Expect::Normal(s) => (s, f64::INFINITY),
            Expect::Uniform(b) => (b / 3f64.sqrt(), b),
        };
        assert!(v.iter().all(|&x| (x as f64).abs() <= bound * (1.0 + 1e-6)), "{path}: a value beyond ±{bound}");
        // Five standard errors of the mean and of the standard deviation.
        assert!(mean.abs() <= 5.0 * want_std / n.sqrt(), "{path} {shape:?}: mean {mean} for std {want_std}");
        if n >= 64.0 {
            let rel = (std / want_std - 1.0).abs();
            assert!(rel <= 5.0 * 0.71 / n.sqrt() + 1e-3, "{path} {shape:?}: std {std}, expected {want_std} ({e:?})");
        }
    }
    assert!(kinds.len() == 3 || kinds.len() == 4, "{kinds:?}");
}

#[test]
fn swindepth_and_its_pose_network_start_as_the_official_code() {
    check(&NetConfig::swindepth());
}

#[test]
fn monodepth2_baselines_start_as_torchvision_and_monodepth2() {
    check(&NetConfig::monodepth2(ResnetLayers::R18));
    check(&NetConfig::monodepth2(ResnetLayers::R50));
}

#[test]
fn the_expected_table_tells_the_layers_apart() {
    let shapes: HashMap<String, Vec<usize>> = [
        ("a.Dcmnet.b.conv.weight".to_string(), vec![8, 4, 3, 3]),
        ("pose.decoder.squeeze.weight".into(), vec![256, 512, 1, 1]),
    ]
    .into_iter()
    .collect();
    assert!(
        matches!(expected("a.Dcmnet.b.conv.weight", &[8, 4, 3, 3], &shapes), Expect::Normal(s) if (s - (2.0f64 / 72.0).sqrt()).abs() < 1e-12)
    );
    assert!(
        matches!(expected("pose.decoder.squeeze.bias", &[256], &shapes), Expect::Uniform(b) if (b - 1.0 / 512f64.sqrt()).abs() < 1e-12)
    );
    assert!(matches!(expected("x.bn.running_var", &[8], &shapes), Expect::Constant(1.0)));
}

/// burn draws a parameter at its first use; `materialize` draws them all at once, so that a
/// run's start depends on the seed alone (not on the device's generator at the first forward
/// pass, which stochastic depth reseeds, nor on a move to a GPU, which only moves where an
/// undrawn parameter will be drawn).
#[test]
fn a_materialised_network_no_longer_depends_on_the_generator() {
    let device = Device::flex();
    let config = swindepth::train::options::demo_net();
    let nets = config.init(&device).unwrap();
    assert!(!swindepth::model::is_materialized(&nets), "burn's initializers are expected to be lazy");
    swindepth::model::materialize(&nets);
    assert!(swindepth::model::is_materialized(&nets));
    let before = tensors(&nets);
    device.seed(12345);
    let forked = nets.clone().fork(&device);
    let after = tensors(&forked);
    assert_eq!(before.len(), after.len());
    for ((p, _, a), (_, _, b)) in before.iter().zip(&after) {
        assert_eq!(a, b, "{p} changed after reseeding the generator");
    }
}
