//! Hours of video in bounded memory (issue 39): the frame cache's frames are the decoded
//! frames to the bit, an entry is reused and decoded again when its video changes, a cache
//! the disk cannot hold is refused before anything is written, and the memory check counts
//! what the data holds. The videos need the `ffmpeg` executable (skipped without it).

mod common;

use std::path::Path;
use std::sync::{Arc, Mutex};

use common::TempDir;
use common::training::*;
use common::video::*;
use swindepth::data::sequences::{DecodeEvent, DecodeHook, Part, SequenceOptions, SequenceSet};

/// A folder of one clip (the tiny world's 9 frames, H.264 High profile) and its `cam.txt`.
fn clip_folder(dir: &Path) -> std::path::PathBuf {
    let w = dir.join("world");
    tiny_world(&w);
    let seqs = dir.join("seqs");
    std::fs::create_dir_all(&seqs).unwrap();
    let frames = frame_folder(&w, dir, "frames");
    encode_mp4(&frames, &seqs.join("clip.mp4"), &[]);
    write_cam(&seqs.join("cam.txt"));
    seqs
}

#[test]
fn cached_frames_are_the_decoded_ones_reused_and_decoded_again_when_the_video_changes() {
    if !have_ffmpeg() {
        return;
    }
    let dir = TempDir::new("frame-cache");
    let seqs = clip_folder(&dir.0);
    let cache = dir.0.join("cache");
    let memory = SequenceOptions { static_threshold: 0.0, ..SequenceOptions::new(seqs.clone()) };
    let cached = SequenceOptions { frame_cache: Some(cache.clone()), ..memory.clone() };
    // The decoding's events: each video started (and why again), frames decoded.
    let events: Arc<Mutex<Vec<String>>> = Default::default();
    let log = events.clone();
    let hook: DecodeHook = Arc::new(move |e: DecodeEvent<'_>| {
        let mut log = log.lock().unwrap();
        match e {
            DecodeEvent::Start { frames, cache, stale, .. } => {
                log.push(format!("start {frames} cached={} stale={stale:?}", cache.is_some()))
            }
            DecodeEvent::Decoded(n) => log.push(format!("decoded {n}")),
            DecodeEvent::Done { correction } => log.push(format!("done {correction}")),
        }
    });
    // A crop and a resize on the way (3:2 frames at 4:3), as training does.
    let open = |o: &SequenceOptions| SequenceSet::open_with(o, Part::Train, &[0, -1, 1], (64, 48), Some(&hook), None);
    let same = |a: &SequenceSet, b: &SequenceSet| {
        let (a, b) = (&a.sequences[0], &b.sequences[0]);
        assert_eq!((a.len(), &a.stored_index), (b.len(), &b.stored_index));
        for i in 0..a.len() {
            assert!(a.frame(i).unwrap() == b.frame(i).unwrap(), "frame {i} differs from the decoded one");
        }
    };
    let (a, b) = (open(&memory).unwrap(), open(&cached).unwrap());
    assert_eq!(a.sequences[0].len(), 9);
    same(&a, &b);
    let said = std::mem::take(&mut *events.lock().unwrap());
    assert_eq!(said.iter().filter(|e| e.starts_with("decoded")).count(), 18, "{said:?}");
    assert!(said.contains(&"start 9 cached=true stale=None".to_string()), "{said:?}");
    // Its entry: the frames file holds the 9 frames at 64x48, nothing else in the folder.
    let entries: Vec<_> = std::fs::read_dir(&cache).unwrap().map(|e| e.unwrap().path()).collect();
    assert_eq!(entries.len(), 1, "{entries:?}");
    assert_eq!(std::fs::metadata(entries[0].join("frames.rgb")).unwrap().len(), 9 * 64 * 48 * 3);
    // Opened again (a resume, the validation part): read from the cache, nothing decoded.
    let again = open(&cached).unwrap();
    same(&a, &again);
    assert!(events.lock().unwrap().is_empty(), "{:?}", events.lock().unwrap());
    assert!(again.sequences[0].notes.iter().any(|n| n.contains("from the frame cache")));
    // The video changes (other frames: the sequence reversed): decoded again, and said why.
    let frames = dir.0.join("frames");
    let reversed = dir.0.join("reversed");
    std::fs::create_dir_all(&reversed).unwrap();
    for f in 0..9 {
        std::fs::copy(frames.join(format!("{f:06}.png")), reversed.join(format!("{:06}.png", 8 - f))).unwrap();
    }
    encode_mp4(&reversed, &seqs.join("clip.mp4"), &["-crf", "20"]);
    let (a, b) = (open(&memory).unwrap(), open(&cached).unwrap());
    same(&a, &b);
    let said = events.lock().unwrap().clone();
    assert!(said.iter().any(|e| e.contains("cached=true stale=Some(\"the video changed")), "{said:?}");
    assert_eq!(std::fs::read_dir(&cache).unwrap().count(), 1, "the stale entry replaced");
}

#[test]
fn a_frame_cache_the_disk_cannot_hold_is_refused_before_anything_is_written() {
    if !have_ffmpeg() {
        return;
    }
    // A 1 MB file system of its own: a tmpfs mounted in a user and mount namespace.
    let dir = TempDir::new("frame-cache-full");
    let small = dir.0.join("small");
    std::fs::create_dir_all(&small).unwrap();
    let mount = format!("mount -t tmpfs -o size=1m tmpfs '{}'", small.display());
    let probe = std::process::Command::new("unshare").args(["-rm", "sh", "-c", &mount]).output();
    if !probe.as_ref().is_ok_and(|o| o.status.success()) {
        eprintln!("skipped: cannot mount a small tmpfs in a user namespace here (unshare -rm), to fill a disk");
        return;
    }
    let seqs = clip_folder(&dir.0);
    let out = dir.0.join("run");
    let script = format!(
        "{mount} && '{}' train --sequences '{}' --frame-cache '{}/cache' --out '{}' --preset demo --height 64 \
         --batch-size 2 --steps 1; echo \"rc=$?\"; ls -A '{}'",
        env!("CARGO_BIN_EXE_swindepth"),
        seqs.display(),
        small.display(),
        out.display(),
        small.display()
    );
    let o = std::process::Command::new("unshare").args(["-rm", "sh", "-c", &script]).output().unwrap();
    let (stdout, stderr) = (String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
    assert!(stdout.trim() == "rc=1", "refused, and nothing on the small disk: {stdout}\n{stderr}");
    assert!(
        stderr.contains("clip.mp4: its frame cache needs about")
            && stderr.contains("--frame-cache DIR on a larger disk"),
        "{stderr}"
    );
    assert!(!out.exists(), "the refused run left {}", out.display());
}

#[test]
fn the_memory_check_counts_what_the_data_holds() {
    let net = swindepth::model::network::NetConfig::swindepth();
    assert!(net.check_memory_holding(1, Some(3), (0, ""), "--height").is_ok());
    let e = net.check_memory_holding(1, Some(3), (1 << 62, "keep fewer with --fps"), "--height").unwrap_err();
    assert!(e.to_string().contains("of it the data's frames: keep fewer with --fps"), "{e}");
}

#[test]
fn a_clip_decoded_in_keyframe_ranges_on_several_threads_is_the_clip_decoded_in_order() {
    if !have_ffmpeg() {
        return;
    }
    let dir = TempDir::new("frame-ranges");
    let w = dir.0.join("world");
    tiny_world(&w);
    let frames = frame_folder(&w, &dir.0, "frames");
    // An IDR frame every 3 frames (B-frames between, libx264's High profile): 3 ranges.
    let clip = dir.0.join("clip.mp4");
    encode_mp4(&frames, &clip, &["-g", "3", "-keyint_min", "3", "-sc_threshold", "0"]);
    let mut order = Vec::new();
    let info = swindepth::data::video::decode(&clip, &mut |i, t, img| {
        order.push((i, t, img));
        Ok(())
    })
    .unwrap();
    let mut ranged = Vec::new();
    let identity = |img: image::RgbImage| img;
    let got = swindepth::data::video::decode_parallel(&clip, 3, 2, &identity, &mut |i, t, img| {
        ranged.push((i, t, img));
        Ok(())
    })
    .unwrap();
    assert_eq!(got, Some(info), "the same frames read");
    assert_eq!(order.len(), 9);
    for ((i, t, a), (j, u, b)) in order.iter().zip(&ranged) {
        assert!((i, t) == (j, u) && a == b, "frame {i} at {t} s differs from the ranged frame {j} at {u} s");
    }
    // A range that stops early is the error the decoding in order gives, after the frames
    // before it.
    let cut = dir.0.join("cut.mp4");
    encode_mp4(&frames, &cut, &["-g", "3", "-keyint_min", "3", "-sc_threshold", "0", "-movflags", "+faststart"]);
    let whole = std::fs::read(&cut).unwrap();
    std::fs::write(&cut, &whole[..whole.len() - whole.len() / 5]).unwrap();
    let (mut a, mut b) = (0, 0);
    let e1 = swindepth::data::video::decode(&cut, &mut |_, _, _| {
        a += 1;
        Ok(())
    })
    .unwrap_err();
    let e2 = swindepth::data::video::decode_parallel(&cut, 3, 2, &identity, &mut |_, _, _| {
        b += 1;
        Ok(())
    })
    .unwrap_err();
    assert_eq!((format!("{e1:#}"), a), (format!("{e2:#}"), b), "the same error after the same frames");
}
