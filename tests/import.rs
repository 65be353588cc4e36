//! Official-checkpoint import: a tiny SwinDepth (C = 8, depths 2,2,2,2, heads 1,1,2,2,
//! window 4, DCMNet C' = 8) saved by PyTorch in the official layout, with PyTorch's outputs
//! for one 64x96 input (`tests/data/official_tiny/`, generated outside the repository with a
//! restatement of dsshim0125/SwinDepth's `H_Transformer` and `DCMNet` on torch 2.9.0).

mod common;

use std::path::{Path, PathBuf};

use common::{TempDir, assert_close, tensor, values};
use swindepth::model::network::{DecoderConfig, EncoderConfig};
use swindepth::weights::{self, ImportFormat, ImportOptions, ImportPaths};

fn data(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/official_tiny").join(name)
}

fn npy(name: &str) -> swindepth::io::NpyArray {
    swindepth::io::read_npy_f32(&data(name)).expect("test vector")
}

fn import_with(
    depth: &str,
) -> anyhow::Result<(swindepth::model::network::NetConfig, swindepth::model::network::Networks)> {
    let (enc, dep) = (data("encoder.pth"), data(depth));
    let paths = ImportPaths { encoder: &enc, depth: &dep, pose_encoder: None, pose: None };
    weights::import(ImportFormat::Official, &paths, &ImportOptions::default(), &burn::tensor::Device::flex())
}

fn forward_matches(nets: &swindepth::model::network::Networks, atol: f32) {
    let dev = burn::tensor::Device::flex();
    let x = npy("input.npy");
    let disps = nets.depth.forward(tensor(x.data, [1, 3, 64, 96], &dev));
    for (s, d) in disps.into_iter().enumerate() {
        let want = npy(&format!("disp_{s}.npy"));
        assert_eq!(d.dims().to_vec(), want.shape, "scale {s} shape");
        assert_close(&values(d), &want.data, atol, 0.0, &format!("disparity scale {s} vs PyTorch"));
    }
}

#[test]
fn official_tiny_imports_with_inferred_config_and_matches_pytorch() {
    let (config, nets) = import_with("depth.pth").expect("import");
    assert_eq!((config.height, config.width), (64, 96));
    let EncoderConfig::Swin(swin) = &config.encoder else { panic!("expected a Swin encoder") };
    assert_eq!((swin.embed_dim, swin.window_size), (8, 4));
    assert_eq!(swin.depths, vec![2, 2, 2, 2]);
    assert_eq!(swin.num_heads, vec![1, 1, 2, 2]);
    assert_eq!(swin.mlp_ratio, 4.0);
    let DecoderConfig::Dcmnet(dcm) = &config.decoder else { panic!("expected DCMNet") };
    assert_eq!((dcm.channels, dcm.ppm, dcm.dense, dcm.top_down), (8, true, true, true));
    assert_eq!(dcm.in_channels, vec![8, 16, 32, 64]);
    assert!(!config.pose);

    // Encoder features and disparities agree with PyTorch's (eval-mode BatchNorm).
    let dev = burn::tensor::Device::flex();
    let swindepth::model::network::Encoder::Swin(enc) = &nets.depth.encoder else { unreachable!() };
    let feats = enc.forward(tensor(npy("input.npy").data, [1, 3, 64, 96], &dev));
    for (i, f) in feats.into_iter().enumerate() {
        let want = npy(&format!("feat_{i}.npy"));
        assert_eq!(f.dims().to_vec(), want.shape);
        assert_close(&values(f), &want.data, 1e-4, 1e-4, &format!("encoder feature {i} vs PyTorch"));
    }
    forward_matches(&nets, 1e-4);
}

#[test]
fn half_precision_checkpoint_imports() {
    // The same decoder stored as float16: within float16 rounding of the float32 outputs.
    let (_, nets) = import_with("depth_f16.pth").expect("import f16");
    forward_matches(&nets, 2e-3);
}

#[test]
fn saved_checkpoint_round_trips_config_and_outputs() {
    let (config, nets) = import_with("depth.pth").unwrap();
    let dir = TempDir::new("import_roundtrip");
    let path = dir.0.join("w.safetensors");
    weights::save(&path, &nets, &config).unwrap();
    assert!(!dir.0.join("w.safetensors.tmp").exists());
    let (loaded_config, loaded) = weights::load(&path, &burn::tensor::Device::flex()).unwrap();
    assert_eq!(loaded_config, config);
    forward_matches(&loaded, 1e-4);
}

#[test]
fn bad_checkpoints_are_errors_naming_the_tensor() {
    let err = |depth: &str| format!("{:#}", import_with(depth).expect_err("must fail"));
    let missing = err("depth_f16_missing.pth");
    assert!(missing.contains("fpn_convs.1.bn.running_var") && missing.contains("depth_f16_missing.pth"), "{missing}");
    let extra = err("depth_f16_extra.pth");
    assert!(extra.contains("extra_head.weight") && extra.contains("unexpected"), "{extra}");
    let shape = err("depth_f16_badshape.pth");
    assert!(shape.contains("last_layer.2.weight") && shape.contains("[1, 4, 1, 1]"), "{shape}");
    // The decoder file given as the encoder: no input size, named.
    let (dep, enc) = (data("depth.pth"), data("depth.pth"));
    let paths = ImportPaths { encoder: &enc, depth: &dep, pose_encoder: None, pose: None };
    let e = weights::import(ImportFormat::Official, &paths, &ImportOptions::default(), &burn::tensor::Device::flex())
        .expect_err("must fail");
    assert!(format!("{e:#}").contains("height"), "{e:#}");
    // A non-checkpoint file given to load.
    let bogus = data("input.npy");
    let e = weights::load(&bogus, &burn::tensor::Device::flex()).expect_err("must fail");
    assert!(format!("{e:#}").contains("input.npy"), "{e:#}");
}
