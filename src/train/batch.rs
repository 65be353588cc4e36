//! From samples to the objective: the seeded batch order of an epoch, the collation of
//! samples into tensors, and the loss of one batch (depth network on the jittered target,
//! one pose pass per source frame).

use burn::tensor::{Device, Tensor, TensorData};
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;

use crate::data::dataset::Sample;
use crate::geometry::{Mat4, intrinsics, mat4_tensor};
use crate::loss::feature_metric::feature_net_loss;
use crate::loss::objective::{
    Extras, FrameFeatures, Frames, ObjectiveOptions, combine_scales, objective_with, translations_by_mean_inverse_depth,
};
use crate::loss::supervision::supervised_loss;
use crate::loss::velocity::{Motion, velocity_loss_to};
use crate::model::feature::FeatureNet;
use crate::model::network::{Networks, PoseAblation, PoseNet};

/// splitmix64 of the pair: independent random streams per (seed, position).
pub fn mix(a: u64, b: u64) -> u64 {
    let mut z = a ^ b.wrapping_mul(0x9E37_79B9_7F4A_7C15).wrapping_add(0x632B_E59B_D9B4_E8E5);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The batches of `epoch`: a seeded permutation, full batches only (`drop_last`), each
/// sample with its own augmentation seed.
pub fn epoch_batches(n: usize, batch: usize, seed: u64, epoch: usize, augment: bool) -> Vec<Vec<(usize, Option<u64>)>> {
    let mut order: Vec<usize> = (0..n).collect();
    order.shuffle(&mut ChaCha8Rng::seed_from_u64(mix(seed, epoch as u64)));
    order
        .chunks_exact(batch)
        .enumerate()
        .map(|(b, idx)| {
            idx.iter()
                .enumerate()
                .map(|(k, &i)| (i, augment.then(|| mix(mix(seed ^ 0xA5A5, epoch as u64), (b * batch + k) as u64))))
                .collect()
        })
        .collect()
}

/// A batch as tensors on a device.
pub struct BatchTensors {
    /// Jittered frames in `frame_ids` order, `[B, 3, H, W]`.
    pub color_aug: Vec<Tensor<4>>,
    pub frames: Frames,
    /// Per source frame the true motion from the target `[B, 4, 4]`, when every sample has it.
    pub motions: Option<Vec<Tensor<3>>>,
    /// Per source frame the distance travelled from the target `[B]`, when every sample has
    /// it (poses or speeds).
    pub travelled: Option<Vec<Tensor<1>>>,
    /// Ground-truth depth at the training size `[B, 1, H, W]` (0 = none;
    /// [`crate::map::Map::pool_nearest`]), when every sample has it.
    pub depth_gt: Option<Tensor<4>>,
    /// Per sample, its camera (the index of its learned intrinsics) and whether it is
    /// mirrored.
    pub cameras: Vec<usize>,
    pub flipped: Vec<bool>,
    /// With stereo, the transform from the target camera into the other camera of the pair
    /// `[B, 4, 4]`, whose image is the last of the sources.
    pub stereo: Option<Tensor<3>>,
}

/// Stacks samples into a batch on `device` (images `[B, 3, h, w]`, intrinsics `[B, 4, 4]`).
pub fn collate(samples: &[Sample], h: usize, w: usize, device: &Device) -> BatchTensors {
    let b = samples.len();
    let stack = |get: &dyn Fn(&Sample) -> &[f32], hh: usize, ww: usize| {
        let data: Vec<f32> = samples.iter().flat_map(|s| get(s).iter().copied()).collect();
        Tensor::<4>::from_data(TensorData::new(data, [b, 3, hh, ww]), device)
    };
    let nf = samples[0].color.len();
    let color: Vec<Tensor<4>> = (0..nf).map(|f| stack(&|s| &s.color[f], h, w)).collect();
    let color_aug = (0..nf).map(|f| stack(&|s| &s.color_aug[f], h, w)).collect();
    let mut target_scaled = vec![color[0].clone()];
    for s in 0..samples[0].target_scaled.len() {
        target_scaled.push(stack(&|x| &x.target_scaled[s], h >> (s + 1), w >> (s + 1)));
    }
    // Intrinsics rounded to float32 first: the inverse of the rounded values, computed in f64
    // and rounded once, is exactly their float32 inverse.
    let (ks, inv): (Vec<Mat4>, Vec<Mat4>) = samples
        .iter()
        .map(|s| {
            let [fx, fy, cx, cy] = s.k.map(|v| v as f32 as f64);
            intrinsics(fx, fy, cx, cy)
        })
        .unzip();
    let (k, inv_k) = (mat4_tensor(&ks, device), mat4_tensor(&inv, device));
    let sources = samples[0].motion.len();
    let motions = (0..sources)
        .map(|j| samples.iter().map(|s| s.motion[j]).collect::<Option<Vec<Mat4>>>().map(|m| mat4_tensor(&m, device)))
        .collect::<Option<Vec<_>>>();
    let travelled = (0..sources)
        .map(|j| {
            let d = samples.iter().map(|s| s.travelled[j].map(|d| d as f32)).collect::<Option<Vec<f32>>>()?;
            Some(Tensor::<1>::from_data(TensorData::new(d, [b]), device))
        })
        .collect::<Option<Vec<_>>>();
    let depth_gt = samples
        .iter()
        .map(|s| s.depth_gt.as_ref().map(|m| m.pool_nearest(h, w).data))
        .collect::<Option<Vec<Vec<f32>>>>()
        .map(|maps| Tensor::<4>::from_data(TensorData::new(maps.concat(), [b, 1, h, w]), device));
    let mut color = color.into_iter();
    let target = color.next().expect("target frame");
    let sources_scaled = (0..samples[0].sources_scaled.len())
        .map(|s| {
            let n = samples[0].sources_scaled[s].len();
            (0..n).map(|i| stack(&|x| &x.sources_scaled[s][i], h >> (s + 1), w >> (s + 1))).collect()
        })
        .collect();
    let frames = Frames {
        target,
        target_scaled,
        sources: color.collect(),
        sources_scaled,
        k,
        inv_k,
        learned_k: false,
        features: None,
    };
    let cameras = samples.iter().map(|s| s.camera).collect();
    let flipped = samples.iter().map(|s| s.flipped).collect();
    let stereo = samples.iter().map(|s| s.stereo).collect::<Option<Vec<Mat4>>>().map(|t| mat4_tensor(&t, device));
    BatchTensors { color_aug, frames, motions, travelled, depth_gt, cameras, flipped, stereo }
}

/// The objective of one batch and what it was computed from.
pub struct BatchLoss {
    pub total: Tensor<1>,
    pub per_scale: Vec<Tensor<1>>,
    /// Sigmoid disparities per scale, `[B, 1, H/2^s, W/2^s]`.
    pub disps: Vec<Tensor<4>>,
    /// Per source frame, the predicted transform from the target camera into it, `[B, 4, 4]`.
    pub poses: Vec<Tensor<3>>,
}

/// The objective of one batch: depth on the jittered target, the poses from the pose network
/// (or, with `Motion::Poses`, the known ones), plus the velocity loss with `Motion::Velocity`,
/// plus the weighted depth loss with supervision (alone with `Supervision::Depth`: no poses).
pub fn batch_loss(
    nets: &Networks,
    batch: &BatchTensors,
    frame_ids: &[i32],
    opts: &ObjectiveOptions,
    rng: &mut ChaCha8Rng,
) -> BatchLoss {
    // The depth encoder's features feed the depth decoder and, with the predictive mask,
    // its decoder too (Monodepth2: both on the same features, both training the encoder).
    let [b, _, h, w] = batch.color_aug[0].dims();
    // With the shared pose network, every frame goes through the depth encoder as one batch
    // (Monodepth2's `pose_model_type shared`), the target's features first.
    let shared = matches!(nets.pose_ablation, Some(PoseAblation::Shared(_))) && frame_ids.len() > 1;
    let (encoded, last_features) = if shared {
        let all = nets.depth.encode(Tensor::cat(batch.color_aug[..frame_ids.len()].to_vec(), 0));
        let per_frame: Vec<Tensor<4>> = all.last().expect("encoder features").clone().chunk(frame_ids.len(), 0);
        let target = all.into_iter().map(|f| f.slice_dim(0, 0..b)).collect::<Vec<_>>();
        (target, Some(per_frame))
    } else {
        (nets.depth.encode(batch.color_aug[0].clone()), None)
    };
    let disps = nets.depth.decoder.forward(&encoded, [h, w]);
    let masks = nets.mask.as_ref().map(|m| m.forward(&encoded, [h, w]));
    let supervised = opts.supervision.supervised().then(|| {
        let gt = batch.depth_gt.as_ref().expect("ground truth: checked when each sample is read");
        let range = (opts.min_depth, opts.max_depth);
        let (_, per_scale) = supervised_loss(&disps, gt, range, opts.supervision_loss, opts.scale_weighting);
        per_scale.into_iter().map(|l| l.mul_scalar(opts.supervision_weight)).collect::<Vec<_>>()
    });
    if !opts.supervision.self_supervised() {
        let per_scale = supervised.expect("supervised");
        let total = combine_scales(&per_scale, opts.scale_weighting);
        return BatchLoss { total, per_scale, disps, poses: Vec::new() };
    }
    let known = || batch.motions.clone().expect("known motion: checked when the data set is opened");
    let predicted = opts.motion != Motion::Poses;
    let mut poses = if predicted { predicted_poses(nets, batch, frame_ids, last_features.as_deref()) } else { known() };
    let posecnn = predicted && matches!(nets.pose_ablation, Some(PoseAblation::Cnn(_)));
    // The stereo pair's fixed transform for its last source (Monodepth2's `stereo_T`).
    let temporal = poses.len();
    poses.extend(batch.stereo.clone());
    let mut frames = learned_frames(nets, batch).unwrap_or_else(|| batch.frames.clone());
    let feature_loss = nets.features.as_ref().map(|net| {
        let (features, loss) = frame_features(net, &frames);
        frames.features = Some(features);
        loss
    });
    let extras = Extras { masks: masks.as_deref(), depth_scaled_poses: if posecnn { temporal } else { 0 } };
    let mut out = objective_with(&disps, &poses, &frames, opts, rng, extras);
    if posecnn {
        // PoseCNN's translations made metric-free as at scale 0, for validation and the log.
        let full = crate::ops::resize::resize(disps[0].clone(), h, w);
        let (_, depth) = crate::geometry::disp_to_depth(full, opts.min_depth, opts.max_depth);
        let scaled = translations_by_mean_inverse_depth(&poses[..temporal], &depth);
        poses.splice(..temporal, scaled);
    }
    if let Some(l) = feature_loss {
        // Only the feature network depends on it (its maps enter the objective detached).
        out.total = out.total + l;
    }
    if let Some(terms) = supervised {
        // The scales combine linearly: the total is the combination of the summed terms.
        out.total = out.total + combine_scales(&terms, opts.scale_weighting);
        out.per_scale = out.per_scale.into_iter().zip(terms).map(|(a, b)| a + b).collect();
    }
    let total = match opts.motion {
        Motion::Velocity => {
            let travelled = batch.travelled.as_ref().expect("distances: checked when the data set is opened");
            out.total + velocity_loss_to(&poses[..temporal], travelled).mul_scalar(opts.velocity_weight)
        }
        _ => out.total,
    };
    BatchLoss { total, per_scale: out.per_scale, disps, poses }
}

/// The feature network's maps of the target and the sources (detached, for the
/// feature-metric error) and its own loss on all of them (reconstruction, discriminative,
/// convergent), from one pass at the frames' resolution. (At half resolution, with the loss on
/// the target alone and the error at the finest scale only, the step cost 1.1-1.3x the
/// photometric one instead of 2.4-2.6x, but the near band no longer improved:
/// docs/demo.md.)
fn frame_features(net: &FeatureNet, frames: &Frames) -> (FrameFeatures, Tensor<1>) {
    let images: Vec<Tensor<4>> = std::iter::once(&frames.target).chain(&frames.sources).cloned().collect();
    let all = Tensor::cat(images, 0);
    let (features, recon) = net.forward(all.clone());
    let loss = feature_net_loss(features.clone(), recon, all);
    let mut maps = features.detach().chunk(frames.sources.len() + 1, 0).into_iter();
    let target = maps.next().expect("the target's features");
    (FrameFeatures { target, sources: maps.collect() }, loss)
}

/// With learned intrinsics, the batch's frames with the learned K (mirrored where the
/// sample is); `None` where the batch's own K holds.
pub fn learned_frames(nets: &Networks, batch: &BatchTensors) -> Option<Frames> {
    let cameras = nets.intrinsics.as_ref()?;
    let f = &batch.frames;
    let [_, _, h, w] = f.target.dims();
    let (k, inv_k) = cameras.matrices(&batch.cameras, &batch.flipped, w, h);
    Some(Frames {
        target: f.target.clone(),
        target_scaled: f.target_scaled.clone(),
        sources: f.sources.clone(),
        sources_scaled: f.sources_scaled.clone(),
        k,
        inv_k,
        learned_k: true,
        features: None,
    })
}

/// The pose network's transform from the target into each source frame, `[B, 4, 4]` each,
/// as Monodepth2's `predict_poses`: on pairs, the two frames in temporal order and the
/// transform inverted for earlier sources; on every frame at once (`pose_model_input all`),
/// the frames in `frame_ids` order and transform `i` the one to source `i`, not inverted.
/// `frame_features`: with the shared pose network, each frame's last depth-encoder feature.
/// PoseCNN's translations come out in units of the mean inverse depth
/// ([`translations_by_mean_inverse_depth`]).
fn predicted_poses(
    nets: &Networks,
    batch: &BatchTensors,
    frame_ids: &[i32],
    frame_features: Option<&[Tensor<4>]>,
) -> Vec<Tensor<3>> {
    if frame_ids.len() < 2 {
        // Stereo alone (S): no temporal source, no pose network.
        return Vec::new();
    }
    let n = frame_ids.len();
    let frames = &batch.color_aug[..n];
    let slot = |aa: &Tensor<3>, t: &Tensor<3>, i: usize, invert: bool| {
        let b = aa.dims()[0];
        let pick = |x: &Tensor<3>| x.clone().slice([0..b, i..i + 1, 0..3]).reshape([b, 3]);
        crate::geometry::transformation_from_parameters(pick(aa), pick(t), invert)
    };
    // Pairs: the target and each source, in temporal order.
    let pairs = |predict: &dyn Fn(usize, usize) -> (Tensor<3>, Tensor<3>)| -> Vec<Tensor<3>> {
        (1..n)
            .map(|i| {
                let f = frame_ids[i];
                let (first, second) = if f < 0 { (i, 0) } else { (0, i) };
                let (aa, t) = predict(first, second);
                slot(&aa, &t, 0, f < 0)
            })
            .collect()
    };
    let all = |(aa, t): (Tensor<3>, Tensor<3>)| (0..n - 1).map(|i| slot(&aa, &t, i, false)).collect();
    match (&nets.pose, &nets.pose_ablation) {
        (Some(pose), _) if n > 2 && pose_frames(pose) == n => all(pose.forward(Tensor::cat(frames.to_vec(), 1))),
        (Some(pose), _) => pairs(&|a, b| pose.forward(Tensor::cat(vec![frames[a].clone(), frames[b].clone()], 1))),
        (None, Some(PoseAblation::Shared(decoder))) => {
            let lasts = frame_features.expect("the shared pose network's features");
            if decoder.frames() == n - 1 && n > 2 {
                all(decoder.forward_features(lasts))
            } else {
                pairs(&|a, b| decoder.forward_features(&[lasts[a].clone(), lasts[b].clone()]))
            }
        }
        (None, Some(PoseAblation::Cnn(cnn))) => {
            pairs(&|a, b| cnn.forward(Tensor::cat(vec![frames[a].clone(), frames[b].clone()], 1)))
        }
        (None, None) => panic!("training needs the pose network"),
    }
}

/// The frames a separate pose network's ResNet takes at once (its first convolution's input
/// channels / 3).
fn pose_frames(pose: &PoseNet) -> usize {
    pose.encoder.in_channels() / 3
}

/// The value of a one-element loss.
pub fn scalar(t: Tensor<1>) -> f64 {
    t.into_data().try_to_vec::<f32>().expect("f32 loss")[0] as f64
}
