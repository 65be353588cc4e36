//! The command line: help, usage errors (exit 2), runtime errors (exit 1), success.

mod common;

use std::process::Command;

use common::TempDir;

fn swindepth(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_swindepth")).args(args).output().expect("run swindepth")
}

#[test]
fn help_lists_the_options() {
    let out = swindepth(&["synth", "--help"]);
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    for opt in ["--out", "--seed", "--drives", "--frames", "--width", "--height"] {
        assert!(text.contains(opt), "help misses {opt}");
    }
}

#[test]
fn usage_errors_exit_2_with_a_message() {
    for args in
        [&["synth"][..], &["synth", "--out", "x", "--bogus"], &["synth", "--out", "x", "--drives", "many"], &["nope"]]
    {
        let out = swindepth(args);
        assert_eq!(out.status.code(), Some(2), "{args:?}");
        assert!(!out.stderr.is_empty());
    }
}

#[test]
fn bad_values_exit_1_naming_the_option() {
    let dir = TempDir::new("cli-bad");
    let out_dir = dir.0.join("w");
    let out = swindepth(&["synth", "--out", out_dir.to_str().unwrap(), "--drives", "1"]);
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--drives"));
    assert!(!out_dir.exists(), "a failed run left output behind");
}

#[test]
fn unwritable_output_is_a_runtime_error() {
    let dir = TempDir::new("cli-file");
    let file = dir.0.join("file");
    std::fs::write(&file, b"x").unwrap();
    let out = swindepth(&["synth", "--out", file.join("sub").to_str().unwrap(), "--drives", "2", "--frames", "3"]);
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("error:") && err.contains("file"), "{err}");
}

#[test]
fn synth_runs() {
    let dir = TempDir::new("cli-ok");
    let out = swindepth(&[
        "synth",
        "--out",
        dir.0.to_str().unwrap(),
        "--drives",
        "2",
        "--frames",
        "3",
        "--width",
        "64",
        "--height",
        "32",
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(dir.0.join("splits/test_files.txt").exists());
}

#[test]
fn info_json_has_the_parameter_counts() {
    let out = swindepth(&["info", "--model", "swindepth", "--json"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON");
    assert_eq!(v["encoder"].as_u64(), Some(21_729_976));
    assert_eq!(v["depth_decoder"].as_u64(), Some(3_420_420));
    assert_eq!(v["depth_total"].as_u64(), Some(25_150_396));
    assert_eq!(v["pose"].as_u64(), Some(12_500_492));
    assert_eq!(v["config"]["encoder"]["depths"], serde_json::json!([2, 2, 18, 2]));
    let out = swindepth(&["info", "--model", "monodepth2-r18", "--json"]);
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON");
    assert_eq!(v["depth_total"].as_u64(), Some(14_329_236));
    assert_eq!(swindepth(&["info", "--model", "vgg"]).status.code(), Some(2));
}

#[test]
fn import_then_predict_writes_disparity_png_and_npy() {
    let dir = TempDir::new("cli-predict");
    let t = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/official_tiny");
    let w = dir.0.join("tiny.safetensors");
    let out = swindepth(&[
        "import",
        "--encoder",
        t.join("encoder.pth").to_str().unwrap(),
        "--depth",
        t.join("depth.pth").to_str().unwrap(),
        "--out",
        w.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    // Two images of other sizes than the network's 64x96 (one png, one jpg) and a non-image.
    let imgs = dir.0.join("imgs");
    std::fs::create_dir_all(&imgs).unwrap();
    let img = image::RgbImage::from_fn(150, 50, |x, y| image::Rgb([(x * 3) as u8, (y * 5) as u8, 128]));
    img.save(imgs.join("a.png")).unwrap();
    img.save(imgs.join("b.jpg")).unwrap();
    std::fs::write(imgs.join("notes.txt"), "not an image").unwrap();
    let res = dir.0.join("res");
    let out = swindepth(&[
        "predict",
        "--weights",
        w.to_str().unwrap(),
        "--input",
        imgs.to_str().unwrap(),
        "--out",
        res.to_str().unwrap(),
        "--save-npy",
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    for stem in ["a", "b"] {
        let png = image::open(res.join(format!("{stem}_disp.png"))).unwrap().to_rgb8();
        assert_eq!(png.dimensions(), (150, 50));
        let npy = swindepth::io::read_npy_f32(&res.join(format!("{stem}_disp.npy"))).unwrap();
        assert_eq!(npy.shape, vec![50, 150]);
        assert!(npy.data.iter().all(|d| *d > 0.0 && *d < 1.0), "sigmoid disparity");
        // magma spans dark to bright between the minimum and the 95th percentile.
        let lum: Vec<u32> = png.pixels().map(|p| p.0.iter().map(|&c| c as u32).sum()).collect();
        assert!(lum.iter().min().unwrap() < &60 && lum.iter().max().unwrap() > &500);
    }
    assert_eq!(std::fs::read_dir(&res).unwrap().count(), 4);
    // A checkpoint that is not ours: exit 1 naming the file.
    let out = swindepth(&[
        "predict",
        "--weights",
        t.join("encoder.pth").to_str().unwrap(),
        "--input",
        imgs.to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("encoder.pth"));
}

#[test]
fn predict_on_the_shared_test_images() {
    let Some(images) = common::shared_data("test_images") else { return };
    let dir = TempDir::new("cli-predict-real");
    let t = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/official_tiny");
    let w = dir.0.join("tiny.safetensors");
    let e = t.join("encoder.pth");
    let d = t.join("depth.pth");
    let out = swindepth(&[
        "import",
        "--encoder",
        e.to_str().unwrap(),
        "--depth",
        d.to_str().unwrap(),
        "--out",
        w.to_str().unwrap(),
    ]);
    assert!(out.status.success());
    let img = images.join("kitti_eigen_028.jpg");
    let out = swindepth(&[
        "predict",
        "--weights",
        w.to_str().unwrap(),
        "--input",
        img.to_str().unwrap(),
        "--out",
        dir.0.to_str().unwrap(),
        "--save-npy",
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let (iw, ih) = image::image_dimensions(&img).unwrap();
    let npy = swindepth::io::read_npy_f32(&dir.0.join("kitti_eigen_028_disp.npy")).unwrap();
    assert_eq!(npy.shape, vec![ih as usize, iw as usize]);
}

#[test]
fn device_errors_name_what_is_missing() {
    let out = swindepth(&["info", "--device", "flex", "--adapter", "cpu"]);
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("--adapter cpu applies to --device wgpu or vulkan"), "{err}");
    let out = swindepth(&["info", "--device", "wgpu", "--adapter", "gpu0"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("unknown adapter `gpu0`"));
    // The backend this build lacks: an error naming the feature to build with.
    let missing = if cfg!(feature = "vulkan") {
        None
    } else if cfg!(feature = "gpu") {
        Some(("vulkan", "vulkan"))
    } else {
        Some(("wgpu", "gpu"))
    };
    if let Some((device, feature)) = missing {
        let out = swindepth(&["info", "--device", device]);
        assert_eq!(out.status.code(), Some(1), "--device {device}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(&format!("without the `{feature}` feature")) && err.contains("--features"), "{err}");
    }
}
