//! The networks: `swin` (SwinDepth's hierarchical Transformer encoder), `classifier` (its
//! ImageNet classifier variant, for `pretrain`), `dcmnet` (its decoder), Monodepth2's `resnet`
//! encoders, U-Net `unet` decoder and `pose` decoder, and the ablation's plain `vit` encoders;
//! `architecture` names every network of the paper's ablation tables; `init` says how each
//! layer is initialised (as the official code from scratch).

pub mod architecture;
pub mod classifier;
pub mod dcmnet;
pub mod feature;
pub mod init;
pub mod intrinsics;
pub mod network;
pub mod norm;
pub mod pose;
pub mod resnet;
pub mod swin;
pub mod unet;
pub mod vit;

use burn::module::{Module, ModuleVisitor, Param};
use burn::tensor::Tensor;

/// The number of trainable parameters of `module` (PyTorch's `parameters()`): burn's
/// `num_params` also counts BatchNorm running statistics, which are buffers.
pub fn trainable_params<M: Module>(module: &M) -> usize {
    struct Count {
        path: Vec<String>,
        total: usize,
    }
    impl ModuleVisitor for Count {
        fn enter_module(&mut self, name: &str, _: &str) {
            self.path.push(name.to_string());
        }
        fn exit_module(&mut self, _: &str, _: &str) {
            self.path.pop();
        }
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            if !matches!(self.path.last().map(String::as_str), Some("running_mean" | "running_var")) {
                self.total += param.lazy_shape().num_elements();
            }
        }
    }
    let mut count = Count { path: Vec::new(), total: 0 };
    module.visit(&mut count);
    count.total
}

/// Draws every lazily initialised tensor of `module` now, in the module's visiting order.
///
/// burn's initializers are lazy: a parameter is drawn at its first use, from whatever the
/// generator of the device it lives on holds then, and moving an undrawn parameter to another
/// device (`fork`) only moves where it will be drawn. A new run materialises its networks on
/// the CPU before anything else uses the generator, so its start depends on the seed alone:
/// not on the device it trains on, nor on when the first forward pass (or stochastic depth)
/// draws.
pub fn materialize<M: Module>(module: &M) {
    struct Draw;
    impl ModuleVisitor for Draw {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            let _ = param.val();
        }
        fn visit_int<const D: usize>(&mut self, param: &Param<Tensor<D, burn::tensor::Int>>) {
            let _ = param.val();
        }
        fn visit_bool<const D: usize>(&mut self, param: &Param<Tensor<D, burn::tensor::Bool>>) {
            let _ = param.val();
        }
    }
    module.visit(&mut Draw);
}

/// Whether every tensor of `module` has been drawn (none is still lazy; see [`materialize`]).
pub fn is_materialized<M: Module>(module: &M) -> bool {
    struct Drawn(bool);
    impl ModuleVisitor for Drawn {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            self.0 &= param.is_initialized();
        }
        fn visit_int<const D: usize>(&mut self, param: &Param<Tensor<D, burn::tensor::Int>>) {
            self.0 &= param.is_initialized();
        }
        fn visit_bool<const D: usize>(&mut self, param: &Param<Tensor<D, burn::tensor::Bool>>) {
            self.0 &= param.is_initialized();
        }
    }
    let mut d = Drawn(true);
    module.visit(&mut d);
    d.0
}

/// Whether every float tensor of `module` (parameters and buffers) is finite.
pub fn all_finite<M: Module>(module: &M) -> bool {
    first_non_finite(module).is_none()
}

/// The path of the first float tensor of `module` (parameters and buffers) holding a NaN or
/// an infinity, and how many of its values are.
pub fn first_non_finite<M: Module>(module: &M) -> Option<(String, usize)> {
    struct Finite {
        path: Vec<String>,
        found: Option<(String, usize)>,
    }
    impl ModuleVisitor for Finite {
        fn enter_module(&mut self, name: &str, _: &str) {
            self.path.push(name.to_string());
        }
        fn exit_module(&mut self, _: &str, _: &str) {
            self.path.pop();
        }
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            if self.found.is_none() {
                let data = param.val().into_data();
                let bad = data.iter::<f32>().filter(|v| !v.is_finite()).count();
                if bad > 0 {
                    self.found = Some((self.path.join("."), bad));
                }
            }
        }
    }
    let mut f = Finite { path: Vec::new(), found: None };
    module.visit(&mut f);
    f.found
}
