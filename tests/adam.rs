//! The fused Adam update against burn's `Adam` (its reference): the same parameters and
//! moments to the bit over several steps and rates, on parameters of one to several chunks;
//! checkpoints passed between the two; a cloned optimiser's moments left as they were.

mod common;

use burn::module::{Module, Param};
use burn::nn::{Linear, LinearConfig};
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::Tensor;
use common::*;
use swindepth::ops::adam::adam;

#[derive(Module, Debug)]
struct Net {
    /// 300 x 200: three of the kernel's chunks of 16,384 and a part.
    a: Linear,
    b: Linear,
}

fn net(seed: u64) -> Net {
    let dev = ad();
    let mut r = rng(seed);
    let mut layer = |i: usize, o: usize| {
        let mut l = LinearConfig::new(i, o).init(&dev);
        l.weight = Param::from_tensor(tensor(uniform(&mut r, i * o, -0.3, 0.3), [i, o], &dev));
        l.bias = Some(Param::from_tensor(tensor(uniform(&mut r, o, -0.1, 0.1), [o], &dev)));
        l
    };
    Net { a: layer(300, 200), b: layer(200, 7) }
}

/// The gradients of a random quadratic-ish loss at the net's parameters (step `k`'s data).
fn grads(n: &Net, k: u64) -> GradientsParams {
    let dev = ad();
    let mut r = rng(100 + k);
    let x: Tensor<2> = tensor(uniform(&mut r, 5 * 300, -1.0, 1.0), [5, 300], &dev);
    let w: Tensor<2> = tensor(uniform(&mut r, 5 * 7, -2.0, 2.0), [5, 7], &dev);
    let y = n.b.forward(n.a.forward(x).tanh());
    let loss = (y.clone() * w).sum() + y.powi_scalar(2).sum().mul_scalar(0.01);
    GradientsParams::from_grads(loss.backward(), n)
}

/// Every parameter's bits.
fn bits(n: &Net) -> Vec<Vec<u32>> {
    let t = |p: &Param<Tensor<2>>| values(p.val()).iter().map(|v| v.to_bits()).collect();
    let b = |p: &Option<Param<Tensor<1>>>| values(p.as_ref().unwrap().val()).iter().map(|v| v.to_bits()).collect();
    vec![t(&n.a.weight), b(&n.a.bias), t(&n.b.weight), b(&n.b.bias)]
}

fn burns() -> ModuleOptimizer {
    AdamConfig::new().with_beta_1(0.9).with_beta_2(0.999).with_epsilon(1e-8).init()
}

const RATES: [f64; 5] = [1e-3, 1e-3, 3e-4, 1e-4, 1e-2];

#[test]
fn the_fused_update_is_burns_adam_to_the_bit() {
    let (mut ours, mut theirs) = (net(1), net(1));
    let (mut o, mut t) = (adam(), burns());
    for (k, lr) in RATES.into_iter().enumerate() {
        let (go, gt) = (grads(&ours, k as u64), grads(&theirs, k as u64));
        ours = o.step(lr, ours, go);
        theirs = t.step(lr, theirs, gt);
        assert_eq!(bits(&ours), bits(&theirs), "step {k}");
    }
    // The parameters moved (the moments match through the next test's continued runs).
    assert_ne!(bits(&ours), bits(&net(1)));
}

#[test]
fn checkpoints_pass_between_burns_adam_and_the_fused_one() {
    for fused_first in [true, false] {
        let (mut first, mut second) = (net(2), net(2));
        let (mut a, mut b) = if fused_first { (adam(), burns()) } else { (burns(), adam()) };
        for (k, lr) in RATES[..2].iter().enumerate() {
            let (gf, gs) = (grads(&first, k as u64), grads(&second, k as u64));
            first = a.step(*lr, first, gf);
            second = b.step(*lr, second, gs);
        }
        // The second optimiser continues from the first's record, the first from its own.
        let mut b = b.load_record(a.to_record());
        second = Net { a: first.a.clone(), b: first.b.clone() };
        for (k, lr) in RATES[2..].iter().enumerate() {
            let k = k as u64 + 2;
            let (gf, gs) = (grads(&first, k), grads(&second, k));
            first = a.step(*lr, first, gf);
            second = b.step(*lr, second, gs);
            assert_eq!(bits(&first), bits(&second), "fused first: {fused_first}, step {k}");
        }
    }
}

#[test]
fn a_cloned_optimisers_moments_stay_as_they_were() {
    // The kernel updates the moments in place where it holds them alone; a clone shares them.
    let (mut n, mut reference) = (net(3), net(3));
    let (mut o, mut r) = (adam(), burns());
    let (g, gr) = (grads(&n, 0), grads(&reference, 0));
    n = o.step(1e-3, n, g);
    reference = r.step(1e-3, reference, gr);
    let mut copy = o.clone();
    let g = grads(&n, 1);
    let _ = copy.step(1e-3, Net { a: n.a.clone(), b: n.b.clone() }, g);
    let (g, gr) = (grads(&n, 1), grads(&reference, 1));
    n = o.step(1e-3, n, g);
    reference = r.step(1e-3, reference, gr);
    assert_eq!(bits(&n), bits(&reference));
}
