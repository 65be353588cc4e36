//! The command line: help, usage errors (exit 2), runtime errors (exit 1), success.

mod common;

use std::process::Command;

use common::TempDir;

fn swindepth(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_swindepth")).args(args).output().expect("run swindepth")
}

/// The official parity fixture imported with `swindepth import` into `dir/tiny.safetensors`:
/// (the fixture's folder, the checkpoint).
fn import_tiny(dir: &TempDir) -> (std::path::PathBuf, std::path::PathBuf) {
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
    (t, w)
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
    assert_eq!(v["config"]["encoder"]["swin"]["depths"], serde_json::json!([2, 2, 18, 2]));
    let out = swindepth(&["info", "--model", "monodepth2-r18", "--json"]);
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON");
    assert_eq!(v["depth_total"].as_u64(), Some(14_329_236));
    assert_eq!(swindepth(&["info", "--model", "vgg"]).status.code(), Some(2));
}

#[test]
fn info_lists_every_ablation_row_beside_the_papers_count() {
    let out = swindepth(&["info"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8_lossy(&out.stdout);
    for (name, paper) in [
        ("monodepth2-r18", "14.8"),
        ("resnet101-dilated-unet", "51.6"),
        ("vit-b16-unet", "88.9"),
        ("deit-b-unet", "88.9"),
        ("swin-unet", "23.0"),
        ("swindepth ", "25.2"),
        ("swindepth-no-ppm", "23.9"),
        ("swindepth-no-ta", "25.2"),
        ("swindepth-no-dc", "24.3"),
    ] {
        let line = text.lines().find(|l| l.starts_with(name)).unwrap_or_else(|| panic!("no row {name}:\n{text}"));
        assert!(line.trim_end().ends_with(paper), "{line}");
    }
    let out = swindepth(&["info", "--model", "vit-b16-unet", "--json"]);
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON");
    // timm's vit_base_patch16_224: 86,567,656 parameters, 769,000 in its head; the position
    // embedding of the 40x12 grid holds (481 - 197) x 768 more than the 14x14 one.
    assert_eq!(v["encoder"].as_u64(), Some(86_567_656 - 769_000 + (481 - 197) * 768));
    assert_eq!(v["ablation"].as_array().map(Vec::len), Some(12));
    let out = swindepth(&["info", "--model", "resnet101-dilated-unet", "--json"]);
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON");
    // torchvision's resnet101: 44,549,160 parameters, 2,049,000 in its classifier.
    assert_eq!(v["encoder"].as_u64(), Some(44_549_160 - 2_049_000));
}

#[test]
fn import_of_pretrained_encoders_from_the_command_line() {
    let dir = TempDir::new("cli-pretrained");
    let packed = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/pretrained/resnet18.pth.zst");
    let r18 = dir.0.join("resnet18-f37072fd.pth");
    std::fs::write(&r18, zstd::decode_all(std::fs::read(packed).unwrap().as_slice()).unwrap()).unwrap();
    let (r18, parts) = (r18.to_str().unwrap(), dir.0.join("r18.safetensors"));
    let parts_s = parts.to_str().unwrap();
    let base = ["import", "--format", "torchvision", "--encoder", r18, "--out", parts_s];
    let err = |args: &[&str]| {
        let out = swindepth(args);
        assert_eq!(out.status.code(), Some(1), "{args:?}");
        String::from_utf8_lossy(&out.stderr).to_string()
    };
    assert!(err(&base).contains("--model"));
    assert!(err(&[&base[..], &["--model", "monodepth2-r18", "--depth", r18]].concat()).contains("--depth"));
    let e = err(&["import", "--format", "timm", "--model", "monodepth2-r18", "--encoder", r18, "--out", parts_s]);
    assert!(e.contains("resnet18-f37072fd.pth") && e.contains("monodepth2-r18"), "{e}");
    assert!(!parts.exists(), "nothing written on an error");
    let out = swindepth(&[&base[..], &["--model", "monodepth2-r18", "--pose-encoder", r18]].concat());
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(String::from_utf8_lossy(&out.stdout).contains("depth.encoder., pose.encoder."));
    // Not a model to predict with: the error says what it is for.
    let e = err(&["predict", "--weights", parts_s, "--input", r18, "--out", dir.0.join("p").to_str().unwrap()]);
    assert!(e.contains("r18.safetensors") && e.contains("--weights-init"), "{e}");
}

#[test]
fn import_then_predict_writes_disparity_png_and_npy() {
    let dir = TempDir::new("cli-predict");
    let (t, w) = import_tiny(&dir);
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
fn predict_in_batches_writes_what_one_image_at_a_time_writes() {
    let dir = TempDir::new("cli-predict-batch");
    let (_, w) = import_tiny(&dir);
    // Five images of different sizes and an unreadable one among them.
    let imgs = dir.0.join("imgs");
    std::fs::create_dir_all(&imgs).unwrap();
    for (i, (iw, ih)) in [(150, 50), (64, 96), (33, 20), (200, 120), (96, 64)].into_iter().enumerate() {
        let img = image::RgbImage::from_fn(iw, ih, |x, y| image::Rgb([(x * 7 + i as u32) as u8, (y * 5) as u8, 90]));
        img.save(imgs.join(format!("{i}.png"))).unwrap();
    }
    std::fs::write(imgs.join("2b.png"), b"\x89PNG but cut short").unwrap();
    let run = |batch: &str, res: &std::path::Path| {
        swindepth(&[
            "predict",
            "--weights",
            w.to_str().unwrap(),
            "--input",
            imgs.to_str().unwrap(),
            "--out",
            res.to_str().unwrap(),
            "--save-npy",
            "--batch",
            batch,
        ])
    };
    let (one, three) = (dir.0.join("one"), dir.0.join("three"));
    for (batch, res) in [("1", &one), ("3", &three)] {
        let out = run(batch, res);
        assert_eq!(out.status.code(), Some(1), "the unreadable image fails the run");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains("2b.png") && err.contains("1 of 6 images failed"), "{err}");
        assert_eq!(std::fs::read_dir(res).unwrap().count(), 10, "the other five written");
    }
    for i in 0..5 {
        for suffix in ["_disp.npy", "_disp.png"] {
            let name = format!("{i}{suffix}");
            assert!(std::fs::read(one.join(&name)).unwrap() == std::fs::read(three.join(&name)).unwrap(), "{name}");
        }
    }
    let out = run("0", &dir.0.join("zero"));
    assert_eq!(out.status.code(), Some(2), "--batch 0 is refused");
}

#[test]
fn predict_on_the_shared_test_images() {
    let Some(images) = common::shared_data("test_images") else { return };
    let dir = TempDir::new("cli-predict-real");
    let (_, w) = import_tiny(&dir);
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
