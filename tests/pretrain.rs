//! `swindepth pretrain` (issue 14): a tiny encoder learns synthetic textures from an
//! ImageFolder well above chance, `--resume` continues exactly, bad folders and images are
//! errors naming the path, and `encoder.safetensors` starts a depth training
//! (`train --weights-init`).

mod common;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use burn::module::{Module, ModuleVisitor, Param};
use burn::tensor::{Device, Tensor, TensorData};
use common::TempDir;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use swindepth::model::classifier::SwinClassifier;
use swindepth::model::dcmnet::DcmConfig;
use swindepth::model::network::{DecoderConfig, Encoder, EncoderConfig, NetConfig};
use swindepth::pretrain::PretrainOptions;
use swindepth::train::RunDir;

const CLASSES: [&str; 4] = ["checker", "horizontal", "plain", "vertical"];

/// One 40x40 texture of class `c`: stripes across rows or columns, a checkerboard, or a plain
/// colour, with a random period, phase and colour pair and pixel noise.
fn texture(c: usize, rng: &mut ChaCha8Rng) -> image::RgbImage {
    let period = rng.random_range(4..9u32);
    let phase = rng.random_range(0..period);
    let a: [u8; 3] = std::array::from_fn(|_| rng.random_range(0..110));
    let b: [u8; 3] = std::array::from_fn(|_| rng.random_range(145..=255));
    let mut noise = ChaCha8Rng::seed_from_u64(rng.random());
    image::RgbImage::from_fn(40, 40, |x, y| {
        let on = match c {
            0 => ((x + phase) / period + (y + phase) / period) % 2 == 0,
            1 => ((y + phase) / period) % 2 == 0,
            2 => true,
            _ => ((x + phase) / period) % 2 == 0,
        };
        let base = if on { b } else { a };
        image::Rgb(base.map(|v| (v as i32 + noise.random_range(-20..=20)).clamp(0, 255) as u8))
    })
}

/// `ROOT/{train,val}/<class>/` with `train_n` and `val_n` textures per class; every third
/// image a JPEG named `.JPEG`, the rest PNG.
fn image_folder(root: &Path, train_n: usize, val_n: usize) {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    for (split, n) in [("train", train_n), ("val", val_n)] {
        for (c, name) in CLASSES.iter().enumerate() {
            let dir = root.join(split).join(name);
            std::fs::create_dir_all(&dir).unwrap();
            for i in 0..n {
                let img = texture(c, &mut rng);
                let ext = if i % 3 == 2 { "JPEG" } else { "png" };
                let path = dir.join(format!("{i:03}.{ext}"));
                let format = if ext == "png" { image::ImageFormat::Png } else { image::ImageFormat::Jpeg };
                img.save_with_format(&path, format).unwrap();
            }
        }
    }
}

fn p(path: &Path) -> String {
    path.to_str().unwrap().to_string()
}

/// The tiny encoder and recipe of these tests (`extra` appended: at least `--batch-size`,
/// `--epochs`, `--warmup-epochs`).
fn pretrain(data: &Path, run: &Path, extra: &[&str]) -> std::process::Output {
    let mut args: Vec<String> = ["pretrain", "--data-path", &p(data), "--out", &p(run)].map(String::from).to_vec();
    args.extend(
        "--size 32 --embed-dim 16 --depths 1,1,1,1 --num-heads 1,1,2,2 --window-size 2 --drop-path-rate 0.1 \
         --learning-rate 0.064 --warmup-lr 0.0001 --min-lr 0.0064 --num-workers 2"
            .split(' ')
            .map(String::from),
    );
    args.extend(extra.iter().map(|s| s.to_string()));
    swindepth(&args.iter().map(String::as_str).collect::<Vec<_>>())
}

fn swindepth(args: &[&str]) -> std::process::Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_swindepth")).args(args).output().expect("run swindepth")
}

fn ok(out: &std::process::Output) {
    assert!(out.status.success(), "failed: {}", String::from_utf8_lossy(&out.stderr));
}

/// An error exit (code 1, not a panic) whose message names `what`.
fn fails_naming(out: &std::process::Output, what: &str) -> String {
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(!err.contains("panicked"), "{err}");
    assert!(err.contains(what), "the error does not name {what}: {err}");
    err
}

fn log(run: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(run.join("log.jsonl")).unwrap().lines().map(|l| serde_json::from_str(l).unwrap()).collect()
}

/// The classifier of a run's newest checkpoint.
fn checkpointed(run: &Path) -> SwinClassifier {
    let dir = RunDir(run.to_path_buf());
    let opts: PretrainOptions = dir.read_options_as().unwrap();
    let mut net = SwinClassifier::new(&opts.swin, CLASSES.len(), &Device::flex());
    let (_, ckpt) = dir.latest_checkpoint().unwrap().unwrap();
    RunDir::load_checkpoint(&ckpt, &mut net, burn::optim::AdamConfig::new().init()).unwrap();
    net
}

/// Every tensor of a safetensors file by name, as raw bytes.
fn safetensors(path: &Path) -> BTreeMap<String, Vec<u8>> {
    let bytes = std::fs::read(path).unwrap();
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let header: serde_json::Value = serde_json::from_slice(&bytes[8..8 + n]).unwrap();
    let data = &bytes[8 + n..];
    let tensors = header.as_object().unwrap().iter().filter(|(k, _)| *k != "__metadata__");
    tensors
        .map(|(k, v)| {
            let (a, b) = (v["data_offsets"][0].as_u64().unwrap() as usize, v["data_offsets"][1].as_u64().unwrap());
            (k.clone(), data[a..b as usize].to_vec())
        })
        .collect()
}

/// Every float tensor of a module in visiting order, as values.
fn tensors<M: Module>(m: &M) -> Vec<Vec<f32>> {
    struct All(Vec<Vec<f32>>);
    impl ModuleVisitor for All {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            self.0.push(param.val().into_data().try_to_vec::<f32>().unwrap());
        }
    }
    let mut all = All(Vec::new());
    m.visit(&mut all);
    all.0
}

#[test]
fn a_tiny_encoder_learns_textures_well_above_chance() {
    let dir = TempDir::new("pretrain-learn");
    let data = dir.0.join("data");
    image_folder(&data, 24, 8);
    let run = dir.0.join("run");
    let t0 = std::time::Instant::now();
    ok(&pretrain(&data, &run, &["--batch-size", "16", "--epochs", "30", "--warmup-epochs", "2"]));
    let vals: Vec<_> = log(&run).into_iter().filter(|v| v["kind"] == "val").collect();
    assert_eq!(vals.len(), 30);
    let (first, last) = (&vals[0], &vals[29]);
    let top1 = last["top1"].as_f64().unwrap();
    eprintln!(
        "top-1 {} after epoch 0, {top1} after 30 (chance 25); {:.1} s",
        first["top1"],
        t0.elapsed().as_secs_f64()
    );
    assert!(top1 >= 75.0, "top-1 {top1}% (chance 25%)");
    assert_eq!(last["top5"].as_f64(), Some(100.0));
    assert_eq!(std::fs::read_to_string(run.join("classes.txt")).unwrap(), CLASSES.join("\n") + "\n");
}

#[test]
fn resume_continues_exactly() {
    let dir = TempDir::new("pretrain-resume");
    let data = dir.0.join("data");
    image_folder(&data, 8, 2);
    let (full, part) = (dir.0.join("full"), dir.0.join("part"));
    // 2 steps an epoch: the interruption at step 3 falls inside the second epoch.
    let recipe = ["--batch-size", "16", "--epochs", "3", "--warmup-epochs", "1"];
    ok(&pretrain(&data, &full, &recipe));
    ok(&pretrain(&data, &part, &[&recipe[..], &["--steps", "3"]].concat()));
    // The resumed run keeps its 3 epochs.
    let out = swindepth(&["pretrain", "--resume", &p(&part)]);
    ok(&out);
    let losses = |run: &Path| -> Vec<(String, u64, f64)> {
        log(run)
            .iter()
            .map(|v| {
                (v["kind"].as_str().unwrap().to_string(), v["step"].as_u64().unwrap(), v["loss"].as_f64().unwrap())
            })
            .collect()
    };
    assert_eq!(losses(&full), losses(&part));
    assert_eq!(losses(&full).iter().filter(|l| l.0 == "train").count(), 6);
    assert_eq!(tensors(&checkpointed(&full)), tensors(&checkpointed(&part)));
    let (a, b) = (safetensors(&full.join("encoder.safetensors")), safetensors(&part.join("encoder.safetensors")));
    assert!(a.len() > 10);
    assert_eq!(a, b);
}

#[test]
fn bad_folders_and_images_are_errors_naming_the_path() {
    let dir = TempDir::new("pretrain-errors");
    let data = dir.0.join("data");
    image_folder(&data, 2, 1);
    let run = dir.0.join("run");
    let recipe = ["--batch-size", "2", "--epochs", "1", "--warmup-epochs", "0"];
    let pretrain = |data: &Path, extra: &[&str]| pretrain(data, &run, &[&recipe[..], extra].concat());
    // No train/.
    fails_naming(&pretrain(&dir.0.join("nowhere"), &[]), &p(&dir.0.join("nowhere/train")));
    // val/ lacks a class.
    std::fs::rename(data.join("val/plain"), dir.0.join("plain")).unwrap();
    let err = fails_naming(&pretrain(&data, &["--overwrite"]), &p(&data.join("val")));
    assert!(err.contains("plain"), "{err}");
    std::fs::rename(dir.0.join("plain"), data.join("val/plain")).unwrap();
    // An empty class folder.
    std::fs::create_dir_all(data.join("train/zebra")).unwrap();
    std::fs::create_dir_all(data.join("val/zebra")).unwrap();
    fails_naming(&pretrain(&data, &["--overwrite"]), &p(&data.join("train/zebra")));
    std::fs::remove_dir(data.join("train/zebra")).unwrap();
    std::fs::remove_dir(data.join("val/zebra")).unwrap();
    // A corrupt image: every image is read in the first epoch.
    let bad = data.join("train/plain/001.png");
    std::fs::write(&bad, b"not a png at all").unwrap();
    fails_naming(&pretrain(&data, &["--overwrite"]), &p(&bad));
    // A new run into a used folder needs --overwrite.
    fails_naming(&pretrain(&data, &[]), "--overwrite");
    // An encoder the depth network cannot take (two stages).
    let err = swindepth(&[
        "pretrain",
        "--data-path",
        &p(&data),
        "--out",
        &p(&dir.0.join("two")),
        "--depths",
        "2,2",
        "--num-heads",
        "1,2",
    ]);
    fails_naming(&err, "four stages");
}

#[test]
fn the_encoder_file_starts_a_depth_training() {
    let dir = TempDir::new("pretrain-init");
    let data = dir.0.join("data");
    image_folder(&data, 4, 1);
    let run = dir.0.join("run");
    ok(&pretrain(&data, &run, &["--batch-size", "4", "--epochs", "1", "--warmup-epochs", "0"]));
    let classifier = checkpointed(&run);
    let encoder = run.join("encoder.safetensors");
    assert_eq!(swindepth::weights::read_parts(&encoder).unwrap(), Some(vec!["depth.encoder.".to_string()]));
    // A depth training with this encoder (and its own decoder and pose network) as
    // `train --weights-init` builds it: the start's encoder is the pretrained one.
    let swin = match swindepth::weights::read_config(&encoder).unwrap().encoder {
        EncoderConfig::Swin(s) => s,
        other => panic!("{other:?}"),
    };
    let dcm = DcmConfig { in_channels: swin.num_features(), channels: 8, ..DcmConfig::swindepth() };
    let config = NetConfig {
        encoder: EncoderConfig::Swin(swin),
        decoder: DecoderConfig::Dcmnet(dcm),
        height: 64,
        width: 96,
        ..NetConfig::swindepth()
    };
    let mut nets = config.init(&Device::flex()).unwrap();
    let Encoder::Swin(fresh) = &nets.depth.encoder else { unreachable!() };
    assert_ne!(tensors(fresh), tensors(&classifier.encoder));
    swindepth::weights::load_into(&encoder, &mut nets, swindepth::weights::InitPart::All).unwrap();
    let Encoder::Swin(started) = &nets.depth.encoder else { unreachable!() };
    assert_eq!(tensors(started), tensors(&classifier.encoder));
    // The depth path normalises inside, the classifier's data pipeline outside: the same
    // features from the same image.
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let img: Vec<f32> = (0..3 * 32 * 32).map(|_| rng.random()).collect();
    let img = Tensor::<4>::from_data(TensorData::new(img, [1, 3, 32, 32]), &Device::flex());
    let depth = started.forward(img.clone()).pop().unwrap().into_data().try_to_vec::<f32>().unwrap();
    let normalised = img.sub_scalar(0.45).div_scalar(0.225);
    let cls = classifier.encoder.forward_normalized(normalised).pop().unwrap().into_data().try_to_vec::<f32>().unwrap();
    assert_eq!(depth, cls);
}

#[test]
fn options_json_holds_the_absolute_data_path() {
    // So that a run resumes from any working directory.
    let dir = TempDir::new("pretrain-abs");
    let data = dir.0.join("data");
    image_folder(&data, 2, 1);
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_swindepth"))
        .current_dir(&dir.0)
        .args("pretrain --data-path data --out run --size 32 --embed-dim 8 --depths 1,1,1,1 --num-heads 1,1,2,2 --window-size 2 --batch-size 4 --epochs 1 --warmup-epochs 0".split(' '))
        .output()
        .unwrap();
    ok(&out);
    let opts: PretrainOptions = RunDir(dir.0.join("run")).read_options_as().unwrap();
    assert_eq!(opts.data_path, PathBuf::from(&dir.0).join("data"));
}
