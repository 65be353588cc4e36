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
    /// Monodepth2's post-processing (`--post_process`): every disparity is the blend of the
    /// image's and its mirror image's ([`post_process`]), at twice the network's work.
    pub post_process: bool,
}

/// Monodepth2's `batch_post_process_disparity`: `disp` `[B, 1, h, w]` of the images and
/// `mirrored` of their mirror images (as the network gave it, not flipped back) blended into
/// one `[B, 1, h, w]`: the mirrored prediction flipped back and averaged with the plain one,
/// except over the outer 5% of the width, where ramps over the next 5% hand over to the
/// prediction that saw that border's neighbourhood (the plain one on the right edge, the
/// mirrored one on the left). The weights sum to 1, so the blend commutes with
/// `disp_to_depth`'s affine scaling (Monodepth2 applies it to the scaled disparity).
pub fn post_process(disp: Tensor<4>, mirrored: Tensor<4>) -> Tensor<4> {
    let [_, _, h, w] = disp.dims();
    let (own, other) = post_process_weights(w);
    let device = disp.device();
    let row = |v: Vec<f32>| {
        Tensor::<4>::from_data(burn::tensor::TensorData::new(v, [1, 1, 1, w]), &device).expand([1, 1, h, w])
    };
    disp * row(own) + mirrored.flip([3]) * row(other)
}

/// The per-column weights of [`post_process`] for a width `w`: `(plain, mirrored)`. With
/// Monodepth2's `l = linspace(0, 1, w)`, `l_mask = 1 - clip(20 (l - 0.05), 0, 1)` and
/// `r_mask` its mirror image, the blend `r_mask l_disp + l_mask r_disp + (1 - l_mask - r_mask)
/// (l_disp + r_disp) / 2` weighs the plain prediction by `r_mask + m` and the mirrored one by
/// `l_mask + m`, `m = (1 - l_mask - r_mask) / 2` (computed in float64, as NumPy does).
pub fn post_process_weights(w: usize) -> (Vec<f32>, Vec<f32>) {
    let l = |x: usize| if w == 1 { 0.0 } else { x as f64 / (w - 1) as f64 };
    let l_mask = |x: usize| 1.0 - (20.0 * (l(x) - 0.05)).clamp(0.0, 1.0);
    let r_mask = |x: usize| l_mask(w - 1 - x);
    let mid = |x: usize| 0.5 * (1.0 - l_mask(x) - r_mask(x));
    ((0..w).map(|x| (r_mask(x) + mid(x)) as f32).collect(), (0..w).map(|x| (l_mask(x) + mid(x)) as f32).collect())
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
        Ok(Self { config, nets: nets.valid(), device: device.clone(), depth_range, post_process: false })
    }

    /// The scale-0 sigmoid disparity `[B, 1, h, w]` of network-size images `x` `[B, 3, h, w]`,
    /// post-processed when [`Self::post_process`] is set (the images and their mirror images in
    /// one batch).
    pub fn network_disparity(&self, x: Tensor<4>) -> Tensor<4> {
        if !self.post_process {
            return self.nets.depth.disparity(x);
        }
        let b = x.dims()[0];
        let both = self.nets.depth.disparity(Tensor::cat(vec![x.clone(), x.flip([3])], 0));
        post_process(both.clone().narrow(0, 0, b), both.narrow(0, b, b))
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
        let disp = self.network_disparity(x);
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
        let (scaled, _) = disp_to_depth(self.network_disparity(self.input(img)), lo, hi);
        tensor_map(scaled)
    }

    /// The pose network on frames (`first`, `second`) at the network's size: the transform of
    /// slot 0, as `evaluate_pose.py` takes it, row-major 4x4.
    pub fn relative_pose(&self, first: image::RgbImage, second: image::RgbImage) -> Result<Mat4> {
        self.config.check_pairwise_pose("the pose of a frame pair")?;
        let pose = self.nets.pose.as_ref().context("the checkpoint has no pose network")?;
        let m = pose.transform(self.input(first), self.input(second), false);
        let v = m.into_data().try_to_vec::<f32>().expect("float32");
        Ok(std::array::from_fn(|r| std::array::from_fn(|c| v[r * 4 + c] as f64)))
    }
}
