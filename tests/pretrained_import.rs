//! ImageNet-pretrained encoders (`swindepth import --format torchvision|timm|official-imagenet`):
//! checkpoints written by the real libraries in their exact layouts (torchvision's ResNet-18
//! and -101, timm's ViT-B/16 as safetensors, DeiT-B as a torch archive with its `model`
//! entry and the distilled DeiT-B as safetensors, the official ImageNet encoder's `{'encoder': ...}` archive), at full size with
//! periodic weights so that they compress to kilobytes (`tests/data/pretrained/`, made by
//! `scripts/make_pretrained_fixtures.py`), and samples of the features those libraries compute
//! from them. Then `train --weights-init` starts from the imported encoders.

mod common;

use std::path::{Path, PathBuf};

use burn::tensor::{Device, Tensor};
use common::training::{RNG_LOCK, tiny_options, tiny_world};
use common::{TempDir, assert_close, tensor, values};
use swindepth::model::architecture::Architecture;
use swindepth::model::network::{Encoder, EncoderConfig, Networks};
use swindepth::weights::{self, InitPart, PretrainedFormat, PretrainedPaths};

fn data(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/pretrained").join(name)
}

/// The fixture `name` (stored zstd-compressed) decompressed into `dir`.
fn unpack(name: &str, dir: &TempDir) -> PathBuf {
    let packed = std::fs::read(data(&format!("{name}.zst"))).expect("fixture");
    let out = dir.0.join(name);
    std::fs::write(&out, zstd::decode_all(packed.as_slice()).expect("zstd")).expect("write");
    out
}

/// The script's test image: 0.5 + 0.5 sin(0.3 x + 0.7 y + 1.3 c + phase), `[1, 3, H, W]`.
fn image(h: usize, w: usize, phase: f32) -> Vec<f32> {
    let mut v = Vec::with_capacity(3 * h * w);
    for c in 0..3 {
        for y in 0..h {
            for x in 0..w {
                v.push(0.5 + 0.5 * (0.3 * x as f32 + 0.7 * y as f32 + 1.3 * c as f32 + phase).sin());
            }
        }
    }
    v
}

/// `t` against the library's samples `key` (every k-th element) and shape.
fn matches(t: Tensor<4>, key: &str, rtol: f32) {
    let npz = data("expected.npz");
    let shape = swindepth::io::read_npz_f32(&npz, &format!("{key}__shape")).expect("shape");
    let want: Vec<usize> = shape.data.iter().map(|&d| d as usize).collect();
    assert_eq!(t.dims().to_vec(), want, "{key}: shape");
    sampled(values(t), key, rtol);
}

fn sampled(ours: Vec<f32>, key: &str, rtol: f32) {
    let want = swindepth::io::read_npz_f32(&data("expected.npz"), key).expect("samples").data;
    let step = ours.len().div_ceil(1024);
    let ours: Vec<f32> = ours.into_iter().step_by(step).collect();
    let scale = want.iter().fold(0f32, |m, v| m.max(v.abs()));
    assert_close(&ours, &want, rtol * scale, rtol, key);
}

fn import(
    format: PretrainedFormat,
    arch: Architecture,
    encoder: Option<&Path>,
    pose: Option<&Path>,
    size: [usize; 2],
) -> anyhow::Result<weights::Pretrained> {
    let paths = PretrainedPaths { encoder, pose_encoder: pose };
    weights::import_pretrained(format, arch, &paths, size[0], size[1], &Device::flex())
}

fn features(nets: &Networks, img: Vec<f32>, h: usize, w: usize) -> Vec<Tensor<4>> {
    let x = tensor(img, [1, 3, h, w], &Device::flex());
    match &nets.depth.encoder {
        Encoder::Resnet(e) => e.forward(x),
        Encoder::Swin(e) => e.forward(x),
        Encoder::Vit(e) => e.forward(x),
    }
}

#[test]
fn torchvision_resnet18_gives_the_depth_and_the_two_frame_pose_encoder() {
    let dir = TempDir::new("pre-r18");
    let r18 = unpack("resnet18.pth", &dir);
    let _g = RNG_LOCK.lock().unwrap_or_else(|e| e.into_inner());
    let p = import(PretrainedFormat::Torchvision, Architecture::Monodepth2R18, Some(&r18), Some(&r18), [64, 96])
        .expect("import");
    assert_eq!(p.parts, vec!["depth.encoder.", "pose.encoder."]);
    for (i, f) in features(&p.nets, image(64, 96, 0.0), 64, 96).into_iter().enumerate() {
        matches(f, &format!("resnet18_{i}"), 1e-4);
    }
    // Monodepth2's resnet_multiimage_input: conv1 repeated over both frames and halved.
    let mut pair = image(64, 96, 0.0);
    pair.extend(image(64, 96, 2.0));
    let pose = p.nets.pose.as_ref().expect("pose network");
    for (i, f) in pose.encoder.forward(tensor(pair, [1, 6, 64, 96], &Device::flex())).into_iter().enumerate() {
        matches(f, &format!("pose_{i}"), 1e-4);
    }
}

#[test]
fn torchvision_resnet101_is_the_dilated_encoder_with_output_stride_8() {
    let dir = TempDir::new("pre-r101");
    let r101 = unpack("resnet101.pth", &dir);
    let _g = RNG_LOCK.lock().unwrap_or_else(|e| e.into_inner());
    let p = import(PretrainedFormat::Torchvision, Architecture::Resnet101DilatedUnet, Some(&r101), None, [64, 96])
        .expect("import");
    assert!(matches!(p.config.encoder, EncoderConfig::DilatedResnet(_)));
    let feats = features(&p.nets, image(64, 96, 0.0), 64, 96);
    for (i, f) in feats.into_iter().enumerate() {
        matches(f, &format!("resnet101_{i}"), 1e-3);
    }
    // The whole depth network: the U-Net turns the 1/8 maps into the four scales.
    let disps = p.nets.depth.forward(tensor(image(64, 96, 0.0), [1, 3, 64, 96], &Device::flex()));
    for (s, d) in disps.iter().enumerate() {
        assert_eq!(d.dims(), [1, 1, 64 >> s, 96 >> s]);
    }
    // A ResNet-18 file for this architecture is refused, naming both.
    let r18 = unpack("resnet18.pth", &dir);
    let err = import(PretrainedFormat::Torchvision, Architecture::Resnet101DilatedUnet, Some(&r18), None, [64, 96])
        .err()
        .expect("refused")
        .to_string();
    assert!(err.contains("resnet18.pth") && err.contains("ResNet-18") && err.contains("ResNet-101"), "{err}");
}

#[test]
fn timm_vit_and_deit_import_with_the_position_embedding_resampled() {
    let dir = TempDir::new("pre-vit");
    let vit = unpack("vit_b16.safetensors", &dir);
    let deit = unpack("deit_b.pth", &dir);
    let distilled = unpack("deit_b_distilled.safetensors", &dir);
    let _g = RNG_LOCK.lock().unwrap_or_else(|e| e.into_inner());
    for (file, arch, key, prefix) in [
        (&vit, Architecture::VitB16Unet, "vit_b16", 1),
        (&deit, Architecture::DeitBUnet, "deit_b", 1),
        // The class and the distillation token attend with the patches.
        (&distilled, Architecture::DeitBUnet, "deit_b_distilled", 2),
    ] {
        // 32x64: timm resamples the 14x14 grid to 2x4 (antialiased bicubic) for this input.
        let p = import(PretrainedFormat::Timm, arch, Some(file), None, [32, 64]).expect("import");
        let feats = features(&p.nets, image(32, 64, 1.0), 32, 64);
        matches(feats.into_iter().next().expect("one map"), &format!("{key}_features"), 1e-3);
        // At the paper's 640x192 the grid is 12x40 (480 tokens after the prefix tokens).
        let p = import(PretrainedFormat::Timm, arch, Some(file), None, [192, 640]).expect("import");
        let Encoder::Vit(e) = &p.nets.depth.encoder else { panic!("a ViT") };
        assert_eq!(e.pos_embed.dims(), [1, prefix + 480, 768]);
        assert_eq!(e.dist_token.is_some(), prefix == 2, "{key}: distillation token");
        sampled(values(e.pos_embed.val()), &format!("{key}_pos_embed_12x40"), 1e-5);
    }
}

#[test]
fn the_official_imagenet_encoder_loads_into_the_depth_variant() {
    let dir = TempDir::new("pre-swin");
    let file = unpack("imagenet_encoder.pth", &dir);
    let _g = RNG_LOCK.lock().unwrap_or_else(|e| e.into_inner());
    let p = import(PretrainedFormat::OfficialImagenet, Architecture::Swindepth, Some(&file), None, [64, 96])
        .expect("import");
    // The official trainer loads `ckpt['encoder']` into H_Transformer(is_classifier=False),
    // which normalises (x - 0.45) / 0.225 inside: the same features.
    for (i, f) in features(&p.nets, image(64, 96, 0.0), 64, 96).into_iter().enumerate() {
        matches(f, &format!("swin_{i}"), 1e-3);
    }
    // Swin + U-Net takes the same file; a ViT does not.
    import(PretrainedFormat::OfficialImagenet, Architecture::SwinUnet, Some(&file), None, [64, 96]).expect("swin-unet");
    let err = import(PretrainedFormat::OfficialImagenet, Architecture::VitB16Unet, Some(&file), None, [64, 96])
        .err()
        .expect("refused")
        .to_string();
    assert!(err.contains("vit-b16-unet"), "{err}");
}

#[test]
fn a_training_starts_from_the_imported_encoders() {
    let dir = TempDir::new("pre-train");
    let r18 = unpack("resnet18.pth", &dir);
    let world = dir.0.join("world");
    tiny_world(&world);
    let parts = dir.0.join("r18.safetensors");
    {
        let _g = RNG_LOCK.lock().unwrap_or_else(|e| e.into_inner());
        let p = import(PretrainedFormat::Torchvision, Architecture::Monodepth2R18, Some(&r18), Some(&r18), [64, 96])
            .expect("import");
        weights::save_parts(&parts, &p.nets, &p.config, &p.parts).expect("save");
    }
    // A parts file is not a model to predict with.
    let Err(err) = weights::load(&parts, &Device::flex()) else { panic!("a parts file loaded as a model") };
    let err = err.to_string();
    assert!(err.contains("r18.safetensors") && err.contains("--weights-init"), "{err}");

    let mut opts = tiny_options(&world);
    opts.net = swindepth::model::network::NetConfig { height: 64, width: 96, ..Architecture::Monodepth2R18.config() };
    opts.weights_init = vec![parts.clone()];
    opts.weights_init_part = InitPart::All;
    opts.steps = Some(1);
    opts.learning_rate = 1e-12; // the one update leaves the weights as they started
    let run = dir.0.join("run");
    common::training::train(&opts, &run, false).expect("train");
    // Every parameter of both encoders as imported (BatchNorm statistics moved with the step);
    // the file holds nothing else.
    let (imported, trained) = (tensors(&parts), tensors(&run.join("weights.safetensors")));
    assert!(imported.keys().all(|k| k.starts_with("depth.encoder.") || k.starts_with("pose.encoder.")));
    let mut compared = 0;
    for (path, want) in &imported {
        if !path.contains("running_") {
            assert_close(&trained[path], want, 1e-6, 0.0, path);
            compared += 1;
        }
    }
    assert!(compared > 100, "{compared} tensors compared");

    // The same file for another architecture: a clear error naming it.
    let mut other = opts.clone();
    other.net = tiny_options(&world).net;
    let Err(err) = common::training::train(&other, &dir.0.join("run2"), false) else { panic!("trained") };
    let err = err.to_string();
    assert!(err.contains("r18.safetensors"), "{err}");
}

#[test]
fn deit_b_unet_trains_from_a_distilled_deit_with_both_tokens() {
    let dir = TempDir::new("pre-distilled");
    let file = unpack("deit_b_distilled.safetensors", &dir);
    let world = dir.0.join("world");
    tiny_world(&world);
    let parts = dir.0.join("deit.safetensors");
    {
        let _g = RNG_LOCK.lock().unwrap_or_else(|e| e.into_inner());
        let p = import(PretrainedFormat::Timm, Architecture::DeitBUnet, Some(&file), None, [64, 96]).expect("import");
        weights::save_parts(&parts, &p.nets, &p.config, &p.parts).expect("save");
    }
    // `--model deit-b-unet` names the plain DeiT-B (one prefix token); the run takes the
    // file's two, records them in options.json, and starts from the imported tokens.
    let mut opts = tiny_options(&world);
    opts.net = swindepth::model::network::NetConfig { height: 64, width: 96, ..Architecture::DeitBUnet.config() };
    let EncoderConfig::Vit(v) = &opts.net.encoder else { panic!("a ViT") };
    assert_eq!(v.prefix_tokens, 1);
    opts.weights_init = vec![parts.clone()];
    opts.steps = Some(1);
    opts.learning_rate = 1e-12;
    let run = dir.0.join("run");
    common::training::train(&opts, &run, false).expect("train");
    let written: serde_json::Value =
        serde_json::from_slice(&std::fs::read(run.join("options.json")).expect("options")).expect("json");
    assert_eq!(written["net"]["encoder"]["vit"]["prefix_tokens"], 2, "{}", written["net"]["encoder"]);
    let (imported, trained) = (tensors(&parts), tensors(&run.join("weights.safetensors")));
    for key in ["depth.encoder.Vit.dist_token", "depth.encoder.Vit.pos_embed"] {
        assert_close(&trained[key], &imported[key], 1e-6, 0.0, key);
    }
    // And it resumes with them, from the options it wrote.
    let mut resumed = swindepth::train::RunDir(run.clone()).read_options().expect("options.json");
    resumed.steps = Some(2);
    common::training::train(&resumed, &run, true).expect("resume");
}

/// Every tensor of a safetensors file by name, as float32 (our checkpoints hold only float32).
fn tensors(path: &Path) -> std::collections::BTreeMap<String, Vec<f32>> {
    common::safetensors_bytes(path)
        .into_iter()
        .map(|(k, b)| (k, b.chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().unwrap())).collect()))
        .collect()
}

#[test]
fn two_files_combine_the_official_encoder_and_torchvisions_pose_encoder() {
    let dir = TempDir::new("pre-two");
    let (swin, r18) = (unpack("imagenet_encoder.pth", &dir), unpack("resnet18.pth", &dir));
    let world = dir.0.join("world");
    tiny_world(&world);
    let (depth_file, pose_file) = (dir.0.join("swin.safetensors"), dir.0.join("pose.safetensors"));
    {
        let _g = RNG_LOCK.lock().unwrap_or_else(|e| e.into_inner());
        let arch = Architecture::Swindepth;
        let p = import(PretrainedFormat::OfficialImagenet, arch, Some(&swin), None, [64, 96]).expect("swin");
        assert_eq!(p.parts, vec!["depth.encoder."]);
        weights::save_parts(&depth_file, &p.nets, &p.config, &p.parts).expect("save");
        let p = import(PretrainedFormat::OfficialImagenet, arch, None, Some(&r18), [64, 96]).expect("pose");
        assert_eq!(p.parts, vec!["pose.encoder."]);
        weights::save_parts(&pose_file, &p.nets, &p.config, &p.parts).expect("save");
    }
    let mut opts = tiny_options(&world);
    opts.net = swindepth::model::network::NetConfig { height: 64, width: 96, ..Architecture::Swindepth.config() };
    opts.weights_init = vec![depth_file.clone(), pose_file.clone()];
    opts.steps = Some(1);
    opts.learning_rate = 1e-12;
    let run = dir.0.join("run");
    common::training::train(&opts, &run, false).expect("train");
    let trained = tensors(&run.join("weights.safetensors"));
    for file in [&depth_file, &pose_file] {
        for (path, want) in tensors(file) {
            if !path.contains("running_") {
                assert_close(&trained[&path], &want, 1e-6, 0.0, &path);
            }
        }
    }
    // options.json lists both; one written before the list (a single path) still reads.
    let o: serde_json::Value = serde_json::from_slice(&std::fs::read(run.join("options.json")).unwrap()).unwrap();
    assert_eq!(o["weights_init"].as_array().map(Vec::len), Some(2));
    let mut old = o.clone();
    old["weights_init"] = serde_json::json!(depth_file);
    let read: swindepth::train::TrainOptions = serde_json::from_value(old).expect("old options.json");
    assert_eq!(read.weights_init, vec![depth_file]);
}
