//! TensorBoard logs: the TFRecord framing, and a training run's `tensorboard/` read back by
//! the `tensorboard` PyPI package's own event reader (`EventAccumulator`): its scalars at the
//! right steps with the values of `log.jsonl`, each step once after a resume that repeats
//! steps, and images that decode at their sizes.
//!
//! The read-back needs a Python with `tensorboard` (`pip install tensorboard`): the one named
//! by `SWINDEPTH_PYTHON`, else `python3`. Without it that test is skipped with a printed reason
//! (CI installs it).

mod common;

use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;

use common::TempDir;
use common::training::*;
use swindepth::tensorboard::{frame, masked_crc, records};
use swindepth::train::TrainOptions;

#[test]
fn records_are_framed_with_tensorflow_masked_crc32c() {
    // CRC-32C("123456789") = 0xE3069283 (RFC 3720's check value), masked as TensorFlow's
    // crc32c::Mask does, ((crc >> 15) | (crc << 17)) + 0xa282ead8, worked out by hand.
    assert_eq!(masked_crc(b"123456789"), 0xC78A_B0E5);
    let rec = frame(b"event");
    assert_eq!(rec.len(), 8 + 4 + 5 + 4);
    assert_eq!(&rec[..8], &5u64.to_le_bytes());
    assert_eq!(&rec[12..17], b"event");
    let mut two = rec.clone();
    two.extend(frame(b"second"));
    assert_eq!(records(&two), (vec![&b"event"[..], &b"second"[..]], false));
    // A torn or corrupted last record is cut, the ones before it kept.
    assert_eq!(records(&two[..two.len() - 2]), (vec![&b"event"[..]], true));
    let mut bad = two.clone();
    let n = bad.len();
    bad[n - 6] ^= 1;
    assert_eq!(records(&bad), (vec![&b"event"[..]], true));
}

/// What `EventAccumulator` reads from `dir`: scalars as `(step, value)` and images as
/// `(step, width, height, PNG bytes)` per tag; `None` (with the reason printed) where no
/// Python with `tensorboard` is at hand.
#[allow(clippy::type_complexity)]
fn read_back(
    dir: &Path,
) -> Option<(BTreeMap<String, Vec<(i64, f64)>>, BTreeMap<String, Vec<(i64, u32, u32, Vec<u8>)>>)> {
    let python = std::env::var("SWINDEPTH_PYTHON").unwrap_or_else(|_| "python3".into());
    let script = r#"
import json, sys
from tensorboard.backend.event_processing import event_accumulator as ea
acc = ea.EventAccumulator(sys.argv[1], size_guidance={ea.SCALARS: 0, ea.IMAGES: 0})
acc.Reload()
tags = acc.Tags()
print(json.dumps({
    "scalars": {t: [[e.step, e.value] for e in acc.Scalars(t)] for t in tags["scalars"]},
    "images": {t: [[e.step, e.width, e.height, e.encoded_image_string.hex()] for e in acc.Images(t)]
               for t in tags["images"]},
}))
"#;
    let out = match Command::new(&python).arg("-c").arg(script).arg(dir).output() {
        Ok(o) => o,
        Err(e) => {
            println!("skipped: cannot run {python} ({e}); set SWINDEPTH_PYTHON to a Python with tensorboard");
            return None;
        }
    };
    let stderr = String::from_utf8_lossy(&out.stderr);
    if !out.status.success() && stderr.contains("No module named 'tensorboard'") {
        println!("skipped: {python} has no tensorboard (pip install tensorboard; or set SWINDEPTH_PYTHON)");
        return None;
    }
    assert!(out.status.success(), "the tensorboard reader failed: {stderr}");
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("the reader's JSON");
    let scalars = v["scalars"]
        .as_object()
        .unwrap()
        .iter()
        .map(|(t, e)| {
            let e = e.as_array().unwrap().iter().map(|p| (p[0].as_i64().unwrap(), p[1].as_f64().unwrap())).collect();
            (t.clone(), e)
        })
        .collect();
    let hex = |s: &str| (0..s.len()).step_by(2).map(|i| u8::from_str_radix(&s[i..i + 2], 16).unwrap()).collect();
    let images = v["images"]
        .as_object()
        .unwrap()
        .iter()
        .map(|(t, e)| {
            let e = e
                .as_array()
                .unwrap()
                .iter()
                .map(|p| {
                    let n = |i: usize| p[i].as_u64().unwrap() as u32;
                    (p[0].as_i64().unwrap(), n(1), n(2), hex(p[3].as_str().unwrap()))
                })
                .collect();
            (t.clone(), e)
        })
        .collect();
    Some((scalars, images))
}

#[test]
fn a_resumed_run_shows_each_step_once_with_the_logs_values_and_its_images() {
    let dir = TempDir::new("tensorboard");
    tiny_world(&dir.0.join("world"));
    let mut opts = tiny_options(&dir.0.join("world"));
    opts.val_split_file = Some(dir.0.join("world/splits/val_files.txt"));
    let run = dir.0.join("run");
    // 2 epochs x 3 steps, validated at steps 3 and 6. Stopped at step 4 (a checkpoint), run
    // to the end, then the end's checkpoint removed and resumed from step 4 again: steps 4
    // and 5 and the validation at 6 are logged twice, as after a kill.
    train(&TrainOptions { steps: Some(4), ..opts.clone() }, &run, false).unwrap();
    train(&opts, &run, true).unwrap();
    std::fs::remove_dir_all(run.join("checkpoints/step_00000006")).unwrap();
    let s = train(&opts, &run, true).unwrap();
    assert_eq!(s.position.step, 6);
    let files: Vec<_> = std::fs::read_dir(run.join("tensorboard")).unwrap().map(|e| e.unwrap().file_name()).collect();
    assert_eq!(files.len(), 1, "one events file: {files:?}");
    assert!(files[0].to_string_lossy().starts_with("events.out.tfevents."), "{files:?}");

    let Some((scalars, images)) = read_back(&run.join("tensorboard")) else { return };
    let log: Vec<serde_json::Value> = std::fs::read_to_string(run.join("log.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let of = |kind: &str, key: &str| -> Vec<(i64, f64)> {
        log.iter()
            .filter(|r| r["kind"] == kind)
            .map(|r| (r["step"].as_i64().unwrap(), r[key].as_f64().unwrap() as f32 as f64))
            .collect()
    };
    let train_loss = of("train", "loss");
    assert_eq!(train_loss.iter().map(|p| p.0).collect::<Vec<_>>(), vec![0, 1, 2, 3, 4, 5]);
    assert_eq!(scalars["train/loss"], train_loss, "the training loss, each step once");
    assert_eq!(scalars["train/lr"], of("train", "lr"));
    assert_eq!(scalars["train/loss_scales/3"].len(), 6);
    assert_eq!(scalars["train/images_per_s"].len(), 6);
    let val_loss = of("val", "loss");
    assert_eq!(val_loss.iter().map(|p| p.0).collect::<Vec<_>>(), vec![3, 6]);
    assert_eq!(scalars["val/loss"], val_loss, "the validation loss, each validation once");
    let abs_rel: Vec<(i64, f64)> = log
        .iter()
        .filter(|r| r["kind"] == "val")
        .map(|r| (r["step"].as_i64().unwrap(), r["depth"]["abs_rel"].as_f64().unwrap() as f32 as f64))
        .collect();
    assert_eq!(scalars["val/depth/abs_rel"], abs_rel);
    assert_eq!(scalars["val/diagnostics/disp_floor"].len(), 2);

    let (w, h) = (W as u32, H as u32);
    let mut expected = vec![("val/target".to_string(), w, h), ("val/automask".to_string(), w, h)];
    expected.extend((0..4).map(|s| (format!("val/disp_{s}"), w >> s, h >> s)));
    for (tag, ew, eh) in expected {
        let shots = images.get(&tag).unwrap_or_else(|| panic!("no {tag} image: {:?}", images.keys()));
        assert_eq!(shots.iter().map(|s| s.0).collect::<Vec<_>>(), vec![3, 6], "{tag}");
        for (_, sw, sh, png) in shots {
            assert_eq!((*sw, *sh), (ew, eh), "{tag}");
            let img = image::load_from_memory(png).unwrap_or_else(|e| panic!("{tag} does not decode: {e}"));
            assert_eq!((img.width(), img.height()), (ew, eh), "{tag}");
        }
    }
    // The target frame is the picture of the first validation frame, not a blank.
    let target = image::load_from_memory(&images["val/target"][0].3).unwrap().to_rgb8();
    let mean =
        target.pixels().map(|p| p.0.iter().map(|&c| c as f64).sum::<f64>()).sum::<f64>() / (3.0 * (w * h) as f64);
    assert!(mean > 10.0 && mean < 245.0, "target mean {mean}");
}

/// `(tag, step, value)` of every scalar in the events files of `dir`.
fn scalars_in(dir: &Path) -> Vec<(String, i64, f32)> {
    use prost::Message;
    use swindepth::tensorboard::{Event, event, value};
    let mut out = Vec::new();
    let mut files: Vec<_> = std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().path()).collect();
    files.sort();
    for f in files {
        let bytes = std::fs::read(&f).unwrap();
        let (recs, torn) = records(&bytes);
        assert!(!torn, "{}", f.display());
        for r in recs {
            let e = Event::decode(r).unwrap();
            if let Some(event::What::Summary(s)) = e.what {
                for v in s.value {
                    if let Some(value::Kind::SimpleValue(x)) = v.kind {
                        out.push((v.tag, e.step, x));
                    }
                }
            }
        }
    }
    out
}

#[test]
fn a_rewrite_keeps_each_value_once_as_last_written_and_drops_a_torn_tail() {
    use swindepth::tensorboard::EventWriter;
    let dir = TempDir::new("tensorboard_rewrite");
    let tb = dir.0.join("tb");
    let (mut w, _) = EventWriter::open(&tb, None).unwrap();
    w.scalars(1, &[("train/loss".into(), 1.0)]).unwrap();
    w.scalars(2, &[("train/loss".into(), 2.0), ("train/lr".into(), 0.5)]).unwrap();
    let old = std::fs::read(w.path()).unwrap();
    drop(w);
    // A new writer replaces the file; the old one put back under an earlier name with a torn
    // record after it, as if a rewrite had stopped before removing it.
    let (mut w, _) = EventWriter::open(&tb, None).unwrap();
    w.scalars(2, &[("train/loss".into(), 5.0)]).unwrap();
    drop(w);
    let mut torn = old.clone();
    torn.extend_from_slice(&frame(b"cut short")[..10]);
    std::fs::write(tb.join("events.out.tfevents.0000000000.swindepth"), torn).unwrap();
    let (w, dropped) = EventWriter::open(&tb, Some(&|_: &str, _: i64| true)).unwrap();
    drop(w);
    assert_eq!(dropped, 1, "the torn record");
    assert_eq!(std::fs::read_dir(&tb).unwrap().count(), 1, "one file after the rewrite");
    let mut got = scalars_in(&tb);
    got.sort_by(|a, b| (&a.0, a.1).cmp(&(&b.0, b.1)));
    let want = [("train/loss", 1, 1.0), ("train/loss", 2, 5.0), ("train/lr", 2, 0.5)];
    assert_eq!(got, want.map(|(t, s, v)| (t.to_string(), s, v)).to_vec());
}
