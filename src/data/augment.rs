//! Monodepth2's training augmentation: torchvision's `ColorJitter` with Monodepth2's ranges,
//! drawn per sample or per frame (the horizontal flip is applied where the images are read), and the HSV conversions it
//! and the synthetic world's palette use.

use rand::Rng;
use rand::seq::SliceRandom;

/// How often a training sample's colour jitter is drawn.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum JitterDraws {
    /// One jitter for every frame of the sample (Monodepth2: `ColorJitter.get_params` once,
    /// so that the pose network sees its frames jittered alike).
    #[default]
    PerSample,
    /// A jitter drawn for each frame (the official SwinDepth trainer: its `ColorJitter`
    /// module draws new factors at every call, once per frame and scale; only scale 0's
    /// jittered frames reach the networks).
    PerFrame,
}

/// torchvision's `ColorJitter` with Monodepth2's ranges: factors drawn once per sample and
/// the four adjustments applied in a random order, on float images as torchvision does on
/// tensors (results clamped to [0, 1]).
#[derive(Clone, Debug)]
pub struct ColorJitter {
    /// The order of the four adjustments (0 brightness, 1 contrast, 2 saturation, 3 hue).
    pub order: [usize; 4],
    /// Brightness factor, drawn from [0.8, 1.2].
    pub brightness: f32,
    /// Contrast factor, drawn from [0.8, 1.2].
    pub contrast: f32,
    /// Saturation factor, drawn from [0.8, 1.2].
    pub saturation: f32,
    /// Hue shift, drawn from [-0.1, 0.1] (a fraction of the hue circle).
    pub hue: f32,
}

impl ColorJitter {
    /// Draws the factors and the order as torchvision's `ColorJitter.get_params`.
    pub fn sample(rng: &mut impl Rng) -> Self {
        let mut order = [0, 1, 2, 3];
        order.shuffle(rng);
        Self {
            order,
            brightness: rng.random_range(0.8..1.2),
            contrast: rng.random_range(0.8..1.2),
            saturation: rng.random_range(0.8..1.2),
            hue: rng.random_range(-0.1..0.1),
        }
    }

    /// Applies the jitter to a planar `[3, n]` image.
    pub fn apply(&self, img: &[f32], n: usize) -> Vec<f32> {
        let mut x = img.to_vec();
        let gray = |x: &[f32], i: usize| luma(x[i], x[n + i], x[2 * n + i]);
        for &op in &self.order {
            match op {
                0 => x.iter_mut().for_each(|v| *v = (*v * self.brightness).clamp(0.0, 1.0)),
                1 => {
                    let mean = (0..n).map(|i| gray(&x, i) as f64).sum::<f64>() as f32 / n as f32;
                    let f = self.contrast;
                    x.iter_mut().for_each(|v| *v = (f * *v + (1.0 - f) * mean).clamp(0.0, 1.0));
                }
                2 => {
                    let f = self.saturation;
                    for i in 0..n {
                        let g = gray(&x, i);
                        for c in 0..3 {
                            x[c * n + i] = (f * x[c * n + i] + (1.0 - f) * g).clamp(0.0, 1.0);
                        }
                    }
                }
                _ => {
                    for i in 0..n {
                        let (h, s, v) = rgb_to_hsv(x[i], x[n + i], x[2 * n + i]);
                        let (r, g, b) = hsv_to_rgb((h + self.hue).rem_euclid(1.0), s, v);
                        (x[i], x[n + i], x[2 * n + i]) = (r, g, b);
                    }
                }
            }
        }
        x
    }
}

/// ITU-R 601 luma, torchvision's `rgb_to_grayscale` (and the simulated LiDAR's reflectance).
pub fn luma(r: f32, g: f32, b: f32) -> f32 {
    0.299 * r + 0.587 * g + 0.114 * b
}

/// RGB in [0, 1] -> (hue in [0, 1), saturation, value).
pub fn rgb_to_hsv(r: f32, g: f32, b: f32) -> (f32, f32, f32) {
    let max = r.max(g).max(b);
    let min = r.min(g).min(b);
    let d = max - min;
    let s = if max > 0.0 { d / max } else { 0.0 };
    let h = if d <= 0.0 {
        0.0
    } else if max == r {
        ((g - b) / d).rem_euclid(6.0) / 6.0
    } else if max == g {
        ((b - r) / d + 2.0) / 6.0
    } else {
        ((r - g) / d + 4.0) / 6.0
    };
    (h, s, max)
}

/// HSV (each in [0, 1]) to RGB, as torchvision's `_hsv2rgb`.
pub fn hsv_to_rgb(h: f32, s: f32, v: f32) -> (f32, f32, f32) {
    let h6 = h * 6.0;
    let i = (h6.floor() as i32).rem_euclid(6);
    let f = h6 - h6.floor();
    let (p, q, t) = (v * (1.0 - s), v * (1.0 - s * f), v * (1.0 - s * (1.0 - f)));
    match i {
        0 => (v, t, p),
        1 => (q, v, p),
        2 => (p, v, t),
        3 => (p, q, v),
        4 => (t, p, v),
        _ => (v, p, q),
    }
}
