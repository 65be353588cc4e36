//! The classifier variant of SwinDepth's encoder (the official `H_Transformer(is_classifier=True)`,
//! trained on ImageNet-1k for `104checkpoint.pth`): the same [`SwinEncoder`] on
//! ImageNet-normalised input, then timm's Swin head: the last stage's output (after its
//! out-norm, `norm3`) averaged over positions, and a Linear layer to the class scores.

use burn::module::{Module, Param};
use burn::nn::{Linear, LinearConfig};
use burn::tensor::{Device, Distribution, Tensor};

use super::swin::{SwinConfig, SwinEncoder};

/// ImageNet's per-channel mean and standard deviation (torchvision's `Normalize`), which the
/// classifier's input is normalised with.
pub const IMAGENET_MEAN: [f32; 3] = [0.485, 0.456, 0.406];
pub const IMAGENET_STD: [f32; 3] = [0.229, 0.224, 0.225];

/// The encoder with a classification head.
#[derive(Module, Debug)]
pub struct SwinClassifier {
    pub encoder: SwinEncoder,
    /// `head`: Linear(num_features[-1], classes).
    pub head: Linear,
}

impl SwinClassifier {
    /// A fresh classifier over `classes` classes; the head starts as timm's (weights
    /// N(0, 0.02), the truncation at ±2 std left out as for the bias tables; zero bias).
    pub fn new(config: &SwinConfig, classes: usize, device: &Device) -> Self {
        let features = *config.num_features().last().expect("at least one stage");
        let mut head = LinearConfig::new(features, classes).init(device);
        head.weight = Param::from_tensor(Tensor::random([features, classes], Distribution::Normal(0.0, 0.02), device));
        head.bias = Some(Param::from_tensor(Tensor::zeros([classes], device)));
        Self { encoder: config.init(device), head }
    }

    /// The number of classes the head scores.
    pub fn classes(&self) -> usize {
        self.head.weight.dims()[1]
    }

    /// `x` `[B, 3, H, W]` ImageNet-normalised -> class scores (logits) `[B, classes]`.
    pub fn forward(&self, x: Tensor<4>) -> Tensor<2> {
        let last = self.encoder.forward_normalized(x).pop().expect("at least one stage"); // [B, C, h, w]
        let [b, c, h, w] = last.dims();
        let pooled = last.reshape([b, c, h * w]).mean_dim(2).reshape([b, c]); // [B, C]
        self.head.forward(pooled)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn logits_have_one_score_per_class_and_input_is_not_renormalised() {
        let dev = Device::flex();
        let cfg = SwinConfig {
            embed_dim: 8,
            depths: vec![1, 1],
            num_heads: vec![1, 2],
            window_size: 2,
            drop_path_rate: 0.0,
            ..SwinConfig::swindepth()
        };
        let net = SwinClassifier::new(&cfg, 5, &dev);
        assert_eq!(net.classes(), 5);
        let x = Tensor::<4>::random([2, 3, 16, 16], Distribution::Uniform(0.0, 1.0), &dev);
        assert_eq!(net.forward(x.clone()).dims(), [2, 5]);
        // The depth path normalises inside: forward(x) = forward_normalized((x - 0.45) / 0.225).
        let a = net.encoder.forward(x.clone()).pop().unwrap();
        let b = net.encoder.forward_normalized(x.sub_scalar(0.45).div_scalar(0.225)).pop().unwrap();
        let (a, b) = (a.into_data().try_to_vec::<f32>().unwrap(), b.into_data().try_to_vec::<f32>().unwrap());
        assert_eq!(a, b);
    }
}
