//! How the per-scale losses are summed: the official SwinDepth code's `10^-s` weights or
//! Monodepth2's mean (the view-synthesis objective and the depth supervision both sum their
//! four scales so).

use burn::tensor::Tensor;

/// How the per-scale losses are summed.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ScaleWeighting {
    /// The official SwinDepth code: scale `s` weighted by `10^-s`, the sum divided by 1.111.
    #[default]
    Official,
    /// Monodepth2: the mean over scales.
    Monodepth2,
}

/// Sums per-scale losses with the chosen weighting.
pub fn combine_scales(per_scale: &[Tensor<1>], weighting: ScaleWeighting) -> Tensor<1> {
    assert!(!per_scale.is_empty(), "combine_scales: no scales");
    match weighting {
        ScaleWeighting::Monodepth2 => {
            let sum = per_scale.iter().cloned().reduce(|a, b| a + b).expect("non-empty");
            sum.div_scalar(per_scale.len() as f32)
        }
        ScaleWeighting::Official => {
            let sum = per_scale
                .iter()
                .enumerate()
                .map(|(s, l)| l.clone().mul_scalar(10f32.powi(-(s as i32))))
                .reduce(|a, b| a + b)
                .expect("non-empty");
            sum.div_scalar(1.111)
        }
    }
}
