//! Known motion as supervision: PackNet-SfM's velocity loss (Guizilini et al., CVPR 2020),
//! the predicted translation's length against the travelled distance, which fixes the
//! scale of the monocular depth to metres.

use burn::tensor::Tensor;

/// How known camera motion enters training (`--motion`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Motion {
    /// Self-supervised only (the paper): depth up to scale.
    #[default]
    None,
    /// PackNet-SfM's velocity loss on the pose network's translations.
    Velocity,
    /// The data set's relative poses replace the pose network.
    Poses,
}

impl Motion {
    /// Whether the depth is metric (known motion) rather than up to scale: metric depth is
    /// scored without median scaling.
    pub fn is_metric(self) -> bool {
        self != Motion::None
    }
}

/// PackNet-SfM's default weight of the velocity loss (`velocity_loss_weight`).
pub const VELOCITY_WEIGHT: f32 = 0.1;

/// PackNet-SfM's `VelocityLoss`: per source frame the mean over the batch of
/// `| |t_pred| - |t_true| |` (translations of `[B, 4, 4]` transforms), averaged over sources.
pub fn velocity_loss(pred: &[Tensor<3>], truth: &[Tensor<3>]) -> Tensor<1> {
    let lengths: Vec<Tensor<1>> = truth.iter().map(length).collect();
    velocity_loss_to(pred, &lengths)
}

/// The translation length of transforms `[B, 4, 4]`, `[B]`; guarded like the rotation
/// angle: a zero translation has a finite gradient.
fn length(t: &Tensor<3>) -> Tensor<1> {
    let [b, _, _] = t.dims();
    t.clone().slice([0..b, 0..3, 3..4]).powi_scalar(2).sum_dim(1).clamp_min(1e-20).sqrt().reshape([b])
}

/// [`velocity_loss`] against the distances travelled `[B]` per source (what speeds give).
pub fn velocity_loss_to(pred: &[Tensor<3>], travelled: &[Tensor<1>]) -> Tensor<1> {
    assert!(!pred.is_empty() && pred.len() == travelled.len(), "velocity_loss: one true motion per source");
    let terms: Vec<Tensor<1>> = pred.iter().zip(travelled).map(|(p, t)| (length(p) - t.clone()).abs().mean()).collect();
    let n = terms.len() as f32;
    terms.into_iter().reduce(|a, b| a + b).expect("non-empty").div_scalar(n)
}
