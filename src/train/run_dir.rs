//! The run folder: `options.json`, `log.jsonl` (every logged step and every validation),
//! `weights.safetensors` (the latest weights, loadable by `predict`; `weights_<epoch>.safetensors`
//! each epoch's, as Monodepth2's `weights_N/`; `pretrain` writes
//! `encoder.safetensors` and `classes.txt` instead), `loss.png`,
//! `checkpoints/step_NNNNNNNN/` (`model.bpk` with parameter ids, `optim.bin` with the Adam
//! state, `state.json` with the [`Position`]) and the demo's `depth/` pictures. [`RunDir`]
//! owns every one of these names.

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, ensure};
use burn::module::Module;
use burn::optim::ModuleOptimizer;
use burn::store::{BurnpackStore, ModuleSnapshot};

use crate::viz::Curve;

/// Where a run stands: the next (epoch, batch) to train and the global step.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Position {
    pub epoch: usize,
    pub batch: usize,
    pub step: usize,
    /// Training seconds so far (for `--max-minutes` across resumes).
    pub seconds: f64,
}

/// The advisory lock on a run folder; released when dropped (or when the process dies).
pub struct RunLock {
    _file: std::fs::File,
}

/// A run folder and the names of its files.
pub struct RunDir(pub PathBuf);

/// The run folder's frame cache ([`RunDir::frame_cache`]).
pub const FRAME_CACHE: &str = "frame-cache";

/// Every entry a run writes into its folder (besides `lock` and the temporary files of
/// atomic writes): what `--overwrite` may remove, and nothing else.
pub const RUN_ENTRIES: [&str; 10] = [
    "options.json",
    "intrinsics.json",
    "log.jsonl",
    "tensorboard",
    "weights.safetensors",
    "encoder.safetensors",
    "classes.txt",
    "loss.png",
    "checkpoints",
    "depth",
];

/// An input a run reads, for the check that `--overwrite` cannot delete it: the option that
/// names it and its path ([`crate::io::Input`]).
pub use crate::io::Input;
use crate::io::resolved;

/// The epoch of a per-epoch weights file name, `weights_<epoch>.safetensors`.
fn epoch_of(name: &str) -> Option<usize> {
    let n = name.strip_prefix("weights_")?.strip_suffix(".safetensors")?;
    n.bytes().all(|b| b.is_ascii_digit()).then(|| n.parse().ok()).flatten()
}

/// Checkpoint folders and their positions, newest first.
pub type Checkpoints = Vec<(Position, PathBuf)>;

/// A checkpoint folder that cannot serve a resume, and why.
pub struct Damaged {
    pub dir: PathBuf,
    pub why: String,
}

impl RunDir {
    pub fn options(&self) -> PathBuf {
        self.0.join("options.json")
    }
    pub fn log(&self) -> PathBuf {
        self.0.join("log.jsonl")
    }
    /// TensorBoard's event files (`tensorboard --logdir RUN/..`).
    pub fn tensorboard(&self) -> PathBuf {
        self.0.join("tensorboard")
    }
    /// The learned intrinsics (`--intrinsics learn`), rewritten at every validation.
    pub fn intrinsics(&self) -> PathBuf {
        self.0.join("intrinsics.json")
    }
    pub fn weights(&self) -> PathBuf {
        self.0.join("weights.safetensors")
    }
    /// The weights at the end of epoch `epoch` (0-based, as Monodepth2's `weights_N/`), in
    /// `weights.safetensors`' format.
    pub fn epoch_weights(&self, epoch: usize) -> PathBuf {
        self.0.join(format!("weights_{epoch}.safetensors"))
    }
    /// Every epoch's weights in the folder, by epoch.
    pub fn epoch_weights_list(&self) -> Result<Vec<(usize, PathBuf)>> {
        let mut all = Vec::new();
        for entry in std::fs::read_dir(&self.0).with_context(|| format!("cannot list {}", self.0.display()))? {
            let path = entry.with_context(|| format!("cannot list {}", self.0.display()))?.path();
            if let Some(epoch) = path.file_name().and_then(|n| epoch_of(&n.to_string_lossy())) {
                all.push((epoch, path));
            }
        }
        all.sort();
        Ok(all)
    }
    /// Removes all but the newest `keep` epochs' weights.
    pub fn prune_epoch_weights(&self, keep: usize) -> Result<()> {
        let all = self.epoch_weights_list()?;
        for (_, path) in &all[..all.len().saturating_sub(keep)] {
            std::fs::remove_file(path).with_context(|| format!("cannot remove {}", path.display()))?;
        }
        Ok(())
    }
    /// `pretrain`: the encoder for `train --weights-init` (a parts file).
    pub fn encoder(&self) -> PathBuf {
        self.0.join("encoder.safetensors")
    }
    /// `pretrain`: the class names, one a line (line i: label i).
    pub fn classes(&self) -> PathBuf {
        self.0.join("classes.txt")
    }
    pub fn plot(&self) -> PathBuf {
        self.0.join("loss.png")
    }
    pub fn checkpoints(&self) -> PathBuf {
        self.0.join("checkpoints")
    }
    /// The demo's test pictures (image | predicted depth | exact depth).
    pub fn depth_pictures(&self) -> PathBuf {
        self.0.join("depth")
    }

    /// The options of the run in this folder.
    pub fn read_options(&self) -> Result<super::TrainOptions> {
        self.read_options_as()
    }

    /// The options of the run in this folder, as `T` (`train`'s or `pretrain`'s).
    pub fn read_options_as<T: serde::de::DeserializeOwned>(&self) -> Result<T> {
        let path = self.options();
        let text = std::fs::read_to_string(&path).with_context(|| format!("cannot read {}", path.display()))?;
        serde_json::from_str(&text).with_context(|| format!("{}: not a run's options", path.display()))
    }

    /// Whether the folder holds a run (its `options.json`).
    pub fn is_run(&self) -> bool {
        self.options().is_file()
    }

    /// The lock file held for a training's life.
    /// The run's frame cache (`frame-cache/`: its videos' decoded frames, [`crate::data::frame_cache`]),
    /// where `--frame-cache` names no other. Not a run entry: `--overwrite` keeps it, and a new
    /// run in a folder that holds only it (and the lock) starts as in an empty one.
    pub fn frame_cache(&self) -> PathBuf {
        self.0.join(FRAME_CACHE)
    }

    fn lock_path(&self) -> PathBuf {
        self.0.join("lock")
    }

    /// Takes the run folder for this process (creating it): an advisory lock on `RUN/lock`,
    /// held until the returned guard is dropped, with this process's id written in it. A
    /// folder another training holds is an error naming that process.
    pub fn lock(&self) -> Result<RunLock> {
        std::fs::create_dir_all(&self.0).with_context(|| format!("cannot create {}", self.0.display()))?;
        let path = self.lock_path();
        let mut file = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(&path)
            .with_context(|| format!("cannot open {}", path.display()))?;
        // A lock just released can still be held for a moment by a child process another
        // thread is starting (a fork holds every open file until its exec closes them), so
        // a busy lock is tried again for a second before it counts as another training's.
        let mut result = file.try_lock();
        for _ in 0..20 {
            if !matches!(result, Err(std::fs::TryLockError::WouldBlock)) {
                break;
            }
            std::thread::sleep(std::time::Duration::from_millis(50));
            result = file.try_lock();
        }
        if let Err(e) = result {
            let holder = std::fs::read_to_string(&path).unwrap_or_default();
            return Err(match e {
                std::fs::TryLockError::WouldBlock => anyhow::anyhow!(
                    "{} is in use by another training (process {}); wait for it to finish or choose another folder",
                    self.0.display(),
                    holder.trim()
                ),
                std::fs::TryLockError::Error(e) => anyhow::anyhow!("cannot lock {}: {e}", path.display()),
            });
        }
        file.set_len(0).and_then(|_| file.write_all(std::process::id().to_string().as_bytes())).ok();
        Ok(RunLock { _file: file })
    }

    /// Removes what a refused new run left in its folder (the lock, temporary files) and the
    /// folder itself where the run `created` it and it is empty again; best effort (a
    /// failure here leaves the folder as it is, which a new run still accepts).
    pub fn remove_unstarted(&self, created: bool) {
        let _ = std::fs::remove_file(self.lock_path());
        let _ = self.clean_stale();
        if created {
            // Its frame cache too: nothing of a refused run stays where there was nothing.
            let _ = std::fs::remove_dir_all(self.frame_cache());
            let _ = std::fs::remove_dir(&self.0);
        }
    }

    /// Whether `name` is an entry a run writes (or leaves behind: the lock, temporary files).
    fn is_run_entry(name: &str) -> bool {
        RUN_ENTRIES.contains(&name) || epoch_of(name).is_some() || name == "lock" || crate::io::is_atomic_tmp(name)
    }

    /// Prepares the folder for a new run (under the lock, after every input was checked):
    /// an empty or missing folder (the lock and temporary files aside) is used as it is. One
    /// that holds anything else is refused unless `overwrite`, which needs a run there (its
    /// `options.json`) and removes only the entries a run writes ([`RUN_ENTRIES`]); what else
    /// the folder holds is kept and returned.
    pub fn prepare_fresh(&self, overwrite: bool) -> Result<Vec<PathBuf>> {
        let lock = self.lock_path();
        let entries: Vec<PathBuf> = std::fs::read_dir(&self.0)
            .with_context(|| format!("cannot list {}", self.0.display()))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| *p != lock && !p.file_name().is_some_and(|n| crate::io::is_atomic_tmp(&n.to_string_lossy())))
            .filter(|p| p.file_name().is_none_or(|n| n != FRAME_CACHE))
            .collect();
        if entries.is_empty() {
            return Ok(Vec::new());
        }
        let names = |v: &[PathBuf]| {
            v.iter().filter_map(|p| p.file_name()).map(|n| n.to_string_lossy()).collect::<Vec<_>>().join(", ")
        };
        ensure!(
            overwrite,
            "{} is not empty (it holds {}); continue that run with --resume, or replace it with --overwrite",
            self.0.display(),
            names(&entries)
        );
        ensure!(
            self.is_run(),
            "{} holds {} but no run (no options.json): --overwrite replaces only a run folder; choose an empty or new \
             --out",
            self.0.display(),
            names(&entries)
        );
        let (ours, kept): (Vec<PathBuf>, Vec<PathBuf>) =
            entries.into_iter().partition(|p| p.file_name().is_some_and(|n| Self::is_run_entry(&n.to_string_lossy())));
        // options.json last: a removal that fails half-way still leaves a run folder.
        let mut ours = ours;
        ours.sort_by_key(|p| p.file_name().is_some_and(|n| n == "options.json"));
        for p in ours {
            let r = if p.is_dir() { std::fs::remove_dir_all(&p) } else { std::fs::remove_file(&p) };
            r.with_context(|| format!("cannot remove {}", p.display()))?;
        }
        Ok(kept)
    }

    /// Refuses a run folder that is or holds one of `inputs` (a data folder, a split file,
    /// initial weights) and, with `overwrite`, one that lies inside one: the run would write
    /// over them, or `--overwrite` delete them. Paths are compared resolved (symbolic links
    /// and `..` followed).
    pub fn check_apart_from(&self, inputs: &[Input], overwrite: bool) -> Result<()> {
        let out = resolved(&self.0)?;
        for input in inputs {
            // Lying inside an input matters only to --overwrite, which deletes.
            let relation = match crate::io::relation(&out, &resolved(input.path)?) {
                Some("lies inside") if !overwrite => continue,
                Some(r) => r,
                None => continue,
            };
            anyhow::bail!(
                "the run folder {} {relation} the input {} {}: a run (and --overwrite) must not touch what it \
                 reads; choose another --out",
                self.0.display(),
                input.option,
                input.path.display()
            );
        }
        Ok(())
    }

    /// Removes what killed processes leave behind: unfinished `checkpoints/step_N.tmp`
    /// folders and temporary files of atomic writes. Call under the lock.
    pub fn clean_stale(&self) -> Result<()> {
        let mut stale = Vec::new();
        for dir in [self.0.clone(), self.checkpoints()] {
            let Ok(list) = std::fs::read_dir(&dir) else { continue };
            for entry in list.flatten() {
                let name = entry.file_name().to_string_lossy().into_owned();
                if crate::io::is_atomic_tmp(&name) || (dir == self.checkpoints() && name.ends_with(".tmp")) {
                    stale.push(entry.path());
                }
            }
        }
        for p in stale {
            let r = if p.is_dir() { std::fs::remove_dir_all(&p) } else { std::fs::remove_file(&p) };
            r.with_context(|| format!("cannot remove {}", p.display()))?;
        }
        Ok(())
    }

    /// The complete checkpoint folders (a readable `state.json`), newest first.
    pub fn checkpoints_newest_first(&self) -> Result<Vec<(Position, PathBuf)>> {
        Ok(self.scan_checkpoints()?.0)
    }

    /// The checkpoint folders: those with a readable `state.json`, newest first, and those
    /// whose `state.json` is missing or unreadable.
    pub fn scan_checkpoints(&self) -> Result<(Checkpoints, Vec<Damaged>)> {
        let dir = self.checkpoints();
        let (mut all, mut damaged) = (Vec::new(), Vec::new());
        if !dir.is_dir() {
            return Ok((all, damaged));
        }
        for entry in std::fs::read_dir(&dir).with_context(|| format!("cannot list {}", dir.display()))? {
            let path = entry.with_context(|| format!("cannot list {}", dir.display()))?.path();
            let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
            if !name.starts_with("step_") || name.ends_with(".tmp") || !path.is_dir() {
                continue;
            }
            let state = path.join("state.json");
            let read = std::fs::read(&state)
                .map_err(|e| format!("{}: {e}", state.display()))
                .and_then(|b| serde_json::from_slice::<Position>(&b).map_err(|e| format!("{}: {e}", state.display())));
            match read {
                Ok(pos) => all.push((pos, path)),
                Err(why) => damaged.push(Damaged { dir: path, why }),
            }
        }
        all.sort_by_key(|(pos, _)| std::cmp::Reverse(pos.step));
        damaged.sort_by(|a, b| b.dir.cmp(&a.dir));
        Ok((all, damaged))
    }

    /// Whether the run has any checkpoint folder (intact or not).
    pub fn has_checkpoints(&self) -> Result<bool> {
        let (ok, damaged) = self.scan_checkpoints()?;
        Ok(!ok.is_empty() || !damaged.is_empty())
    }

    /// The newest complete checkpoint folder.
    pub fn latest_checkpoint(&self) -> Result<Option<(Position, PathBuf)>> {
        Ok(self.checkpoints_newest_first()?.into_iter().next())
    }

    /// Where a resume starts: the newest checkpoint that `load` (which loads one folder into
    /// the networks and returns the optimiser) accepts, each damaged one (newer ones that
    /// fail to load, folders without a readable `state.json`) reported to `skipped`. `None`:
    /// the run has no checkpoint at all (it died before its first), so it starts again from
    /// step 0 with its options. Checkpoints that all fail are an error naming each.
    pub fn resume_point(
        &self,
        mut load: impl FnMut(&Path) -> Result<ModuleOptimizer>,
        skipped: &mut dyn FnMut(&str),
    ) -> Result<Option<(Position, PathBuf, ModuleOptimizer)>> {
        let (candidates, damaged) = self.scan_checkpoints()?;
        let mut failures = Vec::new();
        for d in damaged {
            let why = format!("skipping damaged checkpoint {}: {}", d.dir.display(), d.why);
            skipped(&why);
            failures.push(why);
        }
        if candidates.is_empty() && failures.is_empty() {
            return Ok(None);
        }
        for (pos, dir) in candidates {
            match load(&dir) {
                Ok(o) => return Ok(Some((pos, dir, o))),
                Err(e) => {
                    let why = format!("skipping damaged checkpoint {}: {e:#}", dir.display());
                    skipped(&why);
                    failures.push(why);
                }
            }
        }
        anyhow::bail!("{}: every checkpoint is damaged ({})", self.0.display(), failures.join("; "))
    }

    /// Writes a resumable checkpoint (model with parameter ids, optimiser state, position) as
    /// a folder: every file fsynced in a temporary folder that is renamed into place, so a
    /// checkpoint folder is complete or absent. On an error nothing of it is left behind.
    pub fn save_checkpoint<M: Module>(&self, nets: &M, optim: &ModuleOptimizer, pos: &Position) -> Result<PathBuf> {
        let checkpoints = self.checkpoints();
        let final_dir = checkpoints.join(format!("step_{:08}", pos.step));
        let tmp = checkpoints.join(format!("step_{:08}.tmp", pos.step));
        let _ = std::fs::remove_dir_all(&tmp);
        let result = (|| {
            std::fs::create_dir_all(&tmp).with_context(|| format!("cannot create {}", tmp.display()))?;
            let mut store = BurnpackStore::from_bytes(None);
            nets.save_into(&mut store).map_err(|e| anyhow::anyhow!("saving the checkpoint: {e}"))?;
            let bytes = store.get_bytes().map_err(|e| anyhow::anyhow!("saving the checkpoint: {e}"))?;
            crate::io::write_synced(&tmp.join("model.bpk"), &bytes[..])?;
            let optim_bytes = optim.into_bytes().map_err(|e| anyhow::anyhow!("saving the optimizer state: {e}"))?;
            crate::io::write_synced(&tmp.join("optim.bin"), &optim_bytes[..])?;
            crate::io::write_synced(&tmp.join("state.json"), serde_json::to_string_pretty(pos)?.as_bytes())?;
            crate::io::sync_dir(&tmp)?;
            let _ = std::fs::remove_dir_all(&final_dir);
            std::fs::rename(&tmp, &final_dir).with_context(|| format!("cannot write {}", final_dir.display()))?;
            crate::io::sync_dir(&checkpoints)
        })();
        if let Err(e) = result {
            let _ = std::fs::remove_dir_all(&tmp);
            return Err(e.context(format!("checkpoint {} not written", final_dir.display())));
        }
        Ok(final_dir)
    }

    /// Removes all but the newest `keep` checkpoints.
    pub fn prune(&self, keep: usize) -> Result<()> {
        for (_, dir) in self.checkpoints_newest_first()?.into_iter().skip(keep.max(1)) {
            std::fs::remove_dir_all(&dir).with_context(|| format!("cannot remove {}", dir.display()))?;
        }
        Ok(())
    }

    /// Loads checkpoint folder `dir` into `nets` and `optim` (which must be built from the
    /// run's options).
    pub fn load_checkpoint<M: Module>(dir: &Path, nets: &mut M, optim: ModuleOptimizer) -> Result<ModuleOptimizer> {
        let model = dir.join("model.bpk");
        ensure!(model.is_file(), "{}: no model.bpk", dir.display());
        let mut store = BurnpackStore::from_file(&model);
        let r = nets.load_from(&mut store).map_err(|e| {
            let text = e.to_string();
            let misfit = if text.contains("ShapeMismatch") { NOT_THE_NETWORKS } else { "" };
            anyhow::anyhow!("{}: {misfit}{}", model.display(), brief(&text))
        })?;
        ensure!(
            r.errors.is_empty() && r.missing.is_empty(),
            "{}: {NOT_THE_NETWORKS}{} tensors of another shape, {} missing",
            model.display(),
            r.errors.len(),
            r.missing.len()
        );
        let optim_path = dir.join("optim.bin");
        let bytes =
            std::fs::read(&optim_path).with_context(|| format!("{}: no optimizer state", optim_path.display()))?;
        optim
            .from_bytes(burn::tensor::Bytes::from_bytes_vec(bytes))
            .map_err(|e| anyhow::anyhow!("{}: optimizer state: {}", optim_path.display(), brief(&e.to_string())))
    }

    /// Redraws `loss.png` from the log.
    pub fn plot_losses(&self) -> Result<()> {
        let (train, val) = read_log(&self.log())?;
        crate::viz::plot_losses(&train, &val, &self.plot())
    }
}

/// A run's log: every record in `log.jsonl`, and its numbers as TensorBoard scalars
/// (`KIND/key/subkey` at the record's `step`: `train/loss`, `train/loss_scales/0`,
/// `val/depth/abs_rel`, `intrinsics/fx`, ...) beside the images of each validation.
pub struct RunLog {
    jsonl: std::fs::File,
    events: crate::tensorboard::EventWriter,
}

impl RunLog {
    /// Opens the log of `run`: a new one for a new run, or for a run resumed at `resume` the
    /// records and events before it ([`truncate_log`]'s rule: training values of earlier
    /// steps, epoch-end values up to its step), so that what the resume repeats is not shown
    /// twice. With it, a note for each file that had unreadable lines or a torn record.
    pub fn open(run: &RunDir, resume: Option<&Position>) -> Result<(Self, Vec<String>)> {
        let mut notes = Vec::new();
        match resume {
            Some(pos) => {
                let dropped = truncate_log(&run.log(), pos)?;
                if dropped > 0 {
                    notes.push(format!("{}: dropped {dropped} unreadable lines", run.log().display()));
                }
            }
            None => {
                let _ = std::fs::remove_file(run.log());
            }
        }
        let jsonl = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(run.log())
            .with_context(|| format!("cannot open {}", run.log().display()))?;
        let cut = resume.map(|p| p.step as i64);
        let keep = |tag: &str, step: i64| {
            let cut = cut.expect("a resume");
            if tag.starts_with("train/") { step < cut } else { step <= cut }
        };
        let keep: Option<crate::tensorboard::Keep> = if cut.is_some() { Some(&keep) } else { None };
        let (events, torn) = crate::tensorboard::EventWriter::open(&run.tensorboard(), keep)?;
        if torn > 0 {
            notes.push(format!("{}: dropped the torn end of {torn} event files", run.tensorboard().display()));
        }
        Ok((Self { jsonl, events }, notes))
    }

    /// Appends `record` (with `kind` and `step`) to `log.jsonl` and its numbers to TensorBoard.
    pub fn record(&mut self, record: &serde_json::Value) -> Result<()> {
        log_line(&mut self.jsonl, record)?;
        let kind = record["kind"].as_str().unwrap_or("log");
        let step = record["step"].as_u64().unwrap_or(0) as usize;
        let scalars = crate::tensorboard::json_scalars(kind, record, &["kind", "step", "epoch", "seconds"]);
        self.events.scalars(step, &scalars)
    }

    /// Writes pictures of `step` to TensorBoard.
    pub fn images(&mut self, step: usize, images: &[crate::tensorboard::Picture]) -> Result<()> {
        self.events.images(step, images)
    }
}

/// Appends one JSONL record.
pub fn log_line(file: &mut std::fs::File, value: &serde_json::Value) -> Result<()> {
    writeln!(file, "{value}").context("cannot write the training log")?;
    file.flush()?;
    Ok(())
}

/// What a checkpoint that does not fit its run's networks says first.
const NOT_THE_NETWORKS: &str = "does not fit the networks of the run's options.json (was its `net` edited?): ";

/// An error text cut to its first 300 characters (burn's load errors list every tensor).
fn brief(text: &str) -> String {
    match text.char_indices().nth(300) {
        Some((i, _)) => format!("{}... ({} characters in all)", &text[..i], text.chars().count()),
        None => text.to_string(),
    }
}

/// Keeps the log entries of a run up to its checkpoint at `pos`: training records before
/// `pos.step`, validations of the epochs before `pos.epoch` (a resumed run rewrites what
/// followed). Lines that are not JSON records (a line torn by a kill, bytes that are not
/// UTF-8) are dropped; their count is returned.
pub fn truncate_log(path: &Path, pos: &Position) -> Result<usize> {
    if !path.is_file() {
        return Ok(0);
    }
    let bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    let mut dropped = 0;
    let mut kept = String::new();
    for line in bytes.split(|&b| b == b'\n').filter(|l| !l.is_empty()) {
        let Some(v) = std::str::from_utf8(line).ok().and_then(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        else {
            dropped += 1;
            continue;
        };
        let (step, epoch) = (v["step"].as_u64().map(|s| s as usize), v["epoch"].as_u64().map(|e| e as usize));
        let keep = match v["kind"].as_str() {
            Some("val") => epoch.is_some_and(|e| e < pos.epoch) && step.is_some_and(|s| s <= pos.step),
            _ => step.is_some_and(|s| s < pos.step),
        };
        if keep {
            kept.push_str(&format!("{v}\n"));
        }
    }
    crate::io::write_bytes_atomic(path, kept.as_bytes())?;
    Ok(dropped)
}

/// Reads `(step, loss)` of the training records and of the validations of a log; a line
/// that is not a JSON record is an error naming the file and the line.
pub fn read_log(path: &Path) -> Result<(Curve, Curve)> {
    let bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    let (mut train, mut val) = (Vec::new(), Vec::new());
    for (n, line) in bytes.split(|&b| b == b'\n').enumerate().filter(|(_, l)| !l.is_empty()) {
        let v: serde_json::Value = std::str::from_utf8(line)
            .map_err(anyhow::Error::from)
            .and_then(|l| Ok(serde_json::from_str(l)?))
            .with_context(|| format!("{}:{}: not a JSON record", path.display(), n + 1))?;
        let (Some(step), Some(loss)) = (v["step"].as_u64(), v["loss"].as_f64()) else { continue };
        match v["kind"].as_str() {
            Some("train") => train.push((step as usize, loss)),
            Some("val") => val.push((step as usize, loss)),
            _ => {}
        }
    }
    Ok((train, val))
}
