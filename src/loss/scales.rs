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

/// Sums per-scale losses (scales 0, 1, ...) with the chosen weighting.
pub fn combine_scales(per_scale: &[Tensor<1>], weighting: ScaleWeighting) -> Tensor<1> {
    let scales: Vec<usize> = (0..per_scale.len()).collect();
    combine_scales_at(per_scale, &scales, weighting)
}

/// Sums the losses `per_scale[i]` of decoder scales `scales[i]` (Monodepth2's `--scales`):
/// their mean, or the official weights `10^-s` over the official divisor 1.111 (that of all
/// four scales).
pub fn combine_scales_at(per_scale: &[Tensor<1>], scales: &[usize], weighting: ScaleWeighting) -> Tensor<1> {
    assert!(!per_scale.is_empty(), "combine_scales: no scales");
    assert_eq!(per_scale.len(), scales.len(), "combine_scales: one scale index per loss");
    match weighting {
        ScaleWeighting::Monodepth2 => {
            let sum = per_scale.iter().cloned().reduce(|a, b| a + b).expect("non-empty");
            sum.div_scalar(per_scale.len() as f32)
        }
        ScaleWeighting::Official => {
            let sum = per_scale
                .iter()
                .zip(scales)
                .map(|(l, &s)| l.clone().mul_scalar(10f32.powi(-(s as i32))))
                .reduce(|a, b| a + b)
                .expect("non-empty");
            sum.div_scalar(1.111)
        }
    }
}

/// The decoder scales the view-synthesis loss is computed at (Monodepth2's `--scales`,
/// default `0 1 2 3`); a set of 0..4, written as the list.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(try_from = "Vec<usize>", into = "Vec<usize>")]
pub struct Scales(u8);

impl Scales {
    /// Every decoder scale, 0 to 3.
    pub const ALL: Scales = Scales(0b1111);

    /// Whether scale `s` is used.
    pub fn contains(self, s: usize) -> bool {
        s < 4 && self.0 & (1 << s) != 0
    }

    /// The scales used, in order.
    pub fn list(self) -> Vec<usize> {
        (0..4).filter(|&s| self.contains(s)).collect()
    }
}

impl Default for Scales {
    fn default() -> Self {
        Scales::ALL
    }
}

impl TryFrom<Vec<usize>> for Scales {
    type Error = String;
    fn try_from(v: Vec<usize>) -> Result<Self, String> {
        if v.is_empty() {
            return Err("--scales: at least one of the decoder scales 0, 1, 2, 3".into());
        }
        let mut bits = 0u8;
        for s in v {
            if s > 3 {
                return Err(format!("--scales: {s} is not a decoder scale (0, 1, 2 or 3)"));
            }
            if bits & (1 << s) != 0 {
                return Err(format!("--scales: scale {s} given twice"));
            }
            bits |= 1 << s;
        }
        Ok(Scales(bits))
    }
}

impl From<Scales> for Vec<usize> {
    fn from(s: Scales) -> Self {
        s.list()
    }
}
