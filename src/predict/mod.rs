//! Single-image inference as Monodepth2's `test_simple.py` does it: resize the image to the
//! network's input size (Lanczos), run the depth network in eval mode, resize the scale-0
//! sigmoid disparity back to the image's size (bilinear, half-pixel centres). The evaluation
//! disparity (`scaled_disparity`) and the pose of a frame pair come from here too; [`files`]
//! predicts images, folders and videos into files as `swindepth predict` does.

pub mod files;

use std::path::Path;

use anyhow::{Context, Result};
use burn::module::Module;
use burn::tensor::{Device, Tensor};

use crate::geometry::{Mat4, disp_to_depth};
use crate::map::Map;
use crate::model::network::{NetConfig, Networks};
use crate::ops::resize::resize;

/// A loaded checkpoint ready for inference (eval mode).
pub struct Predictor {
    /// The networks' configuration (architecture and input size).
    pub config: NetConfig,
    /// The networks, in eval mode.
    pub nets: Networks,
    /// Where they run.
    pub device: Device,
    /// The depth range `(min, max)` in metres the disparities decode to: the one the model
    /// was trained with ([`crate::weights::read_depth_range`]).
    pub depth_range: (f32, f32),
}

/// The coloured point cloud of an image and its depth (same size) seen by a camera `k`
/// (`fx, fy, cx, cy` in the image's pixels): one point per pixel, in the camera frame (x
/// right, y down, z forward).
pub fn point_cloud(img: &image::RgbImage, depth: &Map, k: [f64; 4]) -> (Vec<[f32; 3]>, Vec<[u8; 3]>) {
    let (w, h) = (depth.width, depth.height);
    let mut points = Vec::with_capacity(w * h);
    let mut colours = Vec::with_capacity(w * h);
    for v in 0..h {
        for u in 0..w {
            let p = crate::geometry::backproject_pixel(k, u as f64, v as f64, depth.data[v * w + u] as f64);
            points.push(p.map(|x| x as f32));
            colours.push(img.get_pixel(u as u32, v as u32).0);
        }
    }
    (points, colours)
}

/// The values of a `[1, 1, h, w]` tensor as a map.
pub fn tensor_map(t: Tensor<4>) -> Map {
    let [_, _, h, w] = t.dims();
    Map::new(h, w, t.into_data().try_to_vec::<f32>().expect("float32 map"))
}

impl Predictor {
    /// Loads one of our checkpoints (own or imported) on `device`, in eval mode.
    pub fn load(weights: &Path, device: &Device) -> Result<Self> {
        let (config, nets) = crate::weights::load(weights, device)?;
        let depth_range = crate::weights::read_depth_range(weights)?;
        Ok(Self { config, nets: nets.valid(), device: device.clone(), depth_range })
    }

    /// `img` resized to the network's input size (Lanczos), as `[1, 3, h, w]` in [0, 1].
    fn input(&self, img: image::RgbImage) -> Tensor<4> {
        let img = crate::io::resize_lanczos(img, self.config.width, self.config.height);
        crate::io::rgb_planar(&img).tensor(&self.device)
    }

    /// The scale-0 disparity of `img` at the image's own size.
    pub fn disparity(&self, img: image::RgbImage) -> Map {
        self.disparities(vec![img]).pop().expect("one image, one map")
    }

    /// The scale-0 disparities of `images` (of any sizes), one batch `[B, 3, h, w]` through the
    /// network, each resized back to its image's own size; one image gives exactly what
    /// [`Predictor::disparity`] gives.
    pub fn disparities(&self, images: Vec<image::RgbImage>) -> Vec<Map> {
        if images.is_empty() {
            return Vec::new();
        }
        let sizes: Vec<(usize, usize)> = images.iter().map(|i| (i.height() as usize, i.width() as usize)).collect();
        let mut inputs: Vec<Tensor<4>> = images.into_iter().map(|i| self.input(i)).collect();
        let x = if inputs.len() == 1 { inputs.pop().expect("one input") } else { Tensor::cat(inputs, 0) };
        let disp = self.nets.depth.disparity(x);
        if sizes.len() == 1 {
            return vec![tensor_map(resize(disp, sizes[0].0, sizes[0].1))];
        }
        sizes.iter().enumerate().map(|(i, &(h, w))| tensor_map(resize(disp.clone().narrow(0, i, 1), h, w))).collect()
    }

    /// Depth from a disparity map (`disp_to_depth` with the model's depth range): metres where
    /// the model was trained with known motion, otherwise at the scale the training settled on.
    pub fn depth(&self, disp: &Map) -> Map {
        let t = Tensor::<4>::from_data(
            burn::tensor::TensorData::new(disp.data.clone(), [1, 1, disp.height, disp.width]),
            &self.device,
        );
        tensor_map(disp_to_depth(t, self.depth_range.0, self.depth_range.1).1)
    }

    /// The evaluation disparity of `img` at the network's size: `disp_to_depth`'s scaled
    /// disparity (with the model's depth range), which `evaluate_depth.py` stores and inverts.
    pub fn scaled_disparity(&self, img: image::RgbImage) -> Map {
        let (lo, hi) = self.depth_range;
        let (scaled, _) = disp_to_depth(self.nets.depth.disparity(self.input(img)), lo, hi);
        tensor_map(scaled)
    }

    /// The pose network on frames (`first`, `second`) at the network's size: the transform of
    /// slot 0, as `evaluate_pose.py` takes it, row-major 4x4.
    pub fn relative_pose(&self, first: image::RgbImage, second: image::RgbImage) -> Result<Mat4> {
        let pose = self.nets.pose.as_ref().context("the checkpoint has no pose network")?;
        let m = pose.transform(self.input(first), self.input(second), false);
        let v = m.into_data().try_to_vec::<f32>().expect("float32");
        Ok(std::array::from_fn(|r| std::array::from_fn(|c| v[r * 4 + c] as f64)))
    }
}
