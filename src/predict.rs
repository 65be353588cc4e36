//! Single-image inference as Monodepth2's `test_simple.py` does it: resize the image to the
//! network's input size (Lanczos), run the depth network in eval mode, resize the scale-0
//! sigmoid disparity back to the image's size (bilinear, half-pixel centres), and colour it
//! with magma between its minimum and its 95th percentile.

use std::path::Path;

use anyhow::Result;
use burn::module::Module;
use burn::tensor::{Device, Tensor, TensorData};

use crate::model::network::{NetConfig, Networks};
use crate::ops::resize::resize;

/// A loaded depth network ready for inference.
pub struct Predictor {
    pub config: NetConfig,
    pub nets: Networks,
    pub device: Device,
}

/// A disparity map `[h, w]` row-major.
pub struct Disparity {
    pub width: usize,
    pub height: usize,
    pub data: Vec<f32>,
}

impl Predictor {
    /// Loads one of our checkpoints (own or imported) on `device`, in eval mode.
    pub fn load(weights: &Path, device: &Device) -> Result<Self> {
        let (config, nets) = crate::weights::load(weights, device)?;
        Ok(Self { config, nets: nets.valid(), device: device.clone() })
    }

    /// `img` resized to the network's input size (Lanczos), planar in [0, 1].
    fn planar(&self, img: image::RgbImage) -> Vec<f32> {
        crate::io::rgb_planar(&crate::io::resize_lanczos(img, self.config.width, self.config.height)).data
    }

    /// The depth network's scale-0 sigmoid disparity `[1, 1, h, w]` at the network's size.
    fn forward(&self, img: image::RgbImage) -> Tensor<4> {
        let (h, w) = (self.config.height, self.config.width);
        let x = Tensor::<4>::from_data(TensorData::new(self.planar(img), [1, 3, h, w]), &self.device);
        self.nets.depth.forward(x).swap_remove(0)
    }

    /// The scale-0 disparity of `img` at the image's own size.
    pub fn disparity(&self, img: image::RgbImage) -> Disparity {
        let (w0, h0) = (img.width() as usize, img.height() as usize);
        let disp = resize(self.forward(img), h0, w0);
        let data = disp.into_data().try_to_vec::<f32>().expect("float32 disparity");
        Disparity { width: w0, height: h0, data }
    }

    /// The evaluation disparity of `img` at the network's size: `disp_to_depth`'s scaled
    /// disparity (depth range 0.1–100), which Monodepth2's `evaluate_depth.py` stores and inverts.
    pub fn scaled_disparity(&self, img: image::RgbImage) -> crate::eval::Map {
        let (h, w) = (self.config.height, self.config.width);
        let (scaled, _) = crate::geometry::disp_to_depth(self.forward(img), 0.1, 100.0);
        crate::eval::Map { height: h, width: w, data: scaled.into_data().try_to_vec::<f32>().expect("float32") }
    }

    /// The pose network on frames (`first`, `second`) at the network's size: the transform of
    /// slot 0 (`transformation_from_parameters(axisangle[:, 0], translation[:, 0])`, as
    /// `evaluate_pose.py`), row-major 4x4.
    pub fn relative_pose(&self, first: image::RgbImage, second: image::RgbImage) -> crate::geometry::Mat4 {
        let (h, w) = (self.config.height, self.config.width);
        let pair = [self.planar(first), self.planar(second)].concat();
        let x = Tensor::<4>::from_data(TensorData::new(pair, [1, 6, h, w]), &self.device);
        let pose = self.nets.pose.as_ref().expect("a pose network");
        let (aa, t) = pose.forward(x);
        let aa = aa.slice([0..1, 0..1, 0..3]).reshape([1, 3]);
        let t = t.slice([0..1, 0..1, 0..3]).reshape([1, 3]);
        let m = crate::geometry::transformation_from_parameters(aa, t, false);
        let v = m.into_data().try_to_vec::<f32>().expect("float32");
        std::array::from_fn(|r| std::array::from_fn(|c| v[r * 4 + c] as f64))
    }
}

/// NumPy's default (linear) percentile of `values`, `q` in [0, 100].
pub fn percentile(values: &[f32], q: f64) -> f32 {
    let mut v: Vec<f32> = values.to_vec();
    v.sort_by(f32::total_cmp);
    if v.is_empty() {
        return f32::NAN;
    }
    let pos = q / 100.0 * (v.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    let t = pos - lo as f64;
    (v[lo] as f64 * (1.0 - t) + v[hi] as f64 * t) as f32
}

/// `test_simple.py`'s colouring: magma over [min, 95th percentile] (values above clip).
pub fn colorize(disp: &Disparity) -> Vec<u8> {
    let vmin = disp.data.iter().copied().fold(f32::INFINITY, f32::min);
    let vmax = percentile(&disp.data, 95.0);
    let span = vmax - vmin;
    disp.data.iter().flat_map(|&d| crate::viz::magma(if span > 0.0 { (d - vmin) / span } else { 0.0 })).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentile_interpolates_linearly_as_numpy() {
        // np.percentile([4, 1, 3, 2], 95) = 3.85; 50 -> 2.5; 0 and 100 are the extremes.
        let v = [4.0, 1.0, 3.0, 2.0];
        assert!((percentile(&v, 95.0) - 3.85).abs() < 1e-6);
        assert_eq!(percentile(&v, 50.0), 2.5);
        assert_eq!((percentile(&v, 0.0), percentile(&v, 100.0)), (1.0, 4.0));
    }

    #[test]
    fn colouring_clips_above_the_95th_percentile() {
        let data: Vec<f32> = (0..100).map(|i| i as f32).collect();
        let rgb = colorize(&Disparity { width: 100, height: 1, data });
        assert_eq!(&rgb[0..3], &crate::viz::magma(0.0));
        assert_eq!(&rgb[99 * 3..], &crate::viz::magma(1.0));
        assert_eq!(&rgb[98 * 3..99 * 3], &crate::viz::magma(1.0));
    }
}
