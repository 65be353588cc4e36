//! The run folder: `options.json`, `log.jsonl` (every logged step and every validation),
//! `weights.safetensors` (the latest weights, loadable by `predict`; `pretrain` writes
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

impl RunDir {
    pub fn options(&self) -> PathBuf {
        self.0.join("options.json")
    }
    pub fn log(&self) -> PathBuf {
        self.0.join("log.jsonl")
    }
    pub fn weights(&self) -> PathBuf {
        self.0.join("weights.safetensors")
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
        if let Err(e) = file.try_lock() {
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

    /// Prepares the folder for a new run (under the lock): an empty or missing folder is
    /// used as it is; one that holds anything else is refused unless `overwrite`, which
    /// removes its contents first.
    pub fn prepare_fresh(&self, overwrite: bool) -> Result<()> {
        let lock = self.lock_path();
        let entries: Vec<PathBuf> = std::fs::read_dir(&self.0)
            .with_context(|| format!("cannot list {}", self.0.display()))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| *p != lock)
            .collect();
        if entries.is_empty() {
            return Ok(());
        }
        ensure!(
            overwrite,
            "{} is not empty (it holds {}); continue that run with --resume, or replace it with --overwrite",
            self.0.display(),
            entries.iter().filter_map(|p| p.file_name()).map(|n| n.to_string_lossy()).collect::<Vec<_>>().join(", ")
        );
        for p in entries {
            let r = if p.is_dir() { std::fs::remove_dir_all(&p) } else { std::fs::remove_file(&p) };
            r.with_context(|| format!("cannot remove {}", p.display()))?;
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
        let dir = self.checkpoints();
        if !dir.is_dir() {
            return Ok(Vec::new());
        }
        let mut all = Vec::new();
        for entry in std::fs::read_dir(&dir).with_context(|| format!("cannot list {}", dir.display()))? {
            let path = entry?.path();
            let name = path.file_name().and_then(|n| n.to_str()).unwrap_or_default();
            if !name.starts_with("step_") || name.ends_with(".tmp") {
                continue;
            }
            let Ok(text) = std::fs::read_to_string(path.join("state.json")) else { continue };
            let Ok(pos) = serde_json::from_str::<Position>(&text) else { continue };
            all.push((pos, path));
        }
        all.sort_by_key(|(pos, _)| std::cmp::Reverse(pos.step));
        Ok(all)
    }

    /// The newest complete checkpoint folder.
    pub fn latest_checkpoint(&self) -> Result<Option<(Position, PathBuf)>> {
        Ok(self.checkpoints_newest_first()?.into_iter().next())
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
        let r = nets.load_from(&mut store).map_err(|e| anyhow::anyhow!("{}: {e}", model.display()))?;
        ensure!(
            r.errors.is_empty() && r.missing.is_empty(),
            "{}: checkpoint does not fit the networks of options.json",
            dir.display()
        );
        let bytes =
            std::fs::read(dir.join("optim.bin")).with_context(|| format!("{}: no optimizer state", dir.display()))?;
        optim
            .from_bytes(burn::tensor::Bytes::from_bytes_vec(bytes))
            .map_err(|e| anyhow::anyhow!("{}: optimizer state: {e}", dir.display()))
    }

    /// Redraws `loss.png` from the log.
    pub fn plot_losses(&self) -> Result<()> {
        let (train, val) = read_log(&self.log())?;
        crate::viz::plot_losses(&train, &val, &self.plot())
    }
}

/// Appends one JSONL record.
pub fn log_line(file: &mut std::fs::File, value: &serde_json::Value) -> Result<()> {
    writeln!(file, "{value}").context("cannot write the training log")?;
    file.flush()?;
    Ok(())
}

/// Keeps the log entries of a run up to its checkpoint at `pos`: training records before
/// `pos.step`, validations of the epochs before `pos.epoch` (a resumed run rewrites what
/// followed).
pub fn truncate_log(path: &Path, pos: &Position) -> Result<()> {
    if !path.is_file() {
        return Ok(());
    }
    let text = std::fs::read_to_string(path)?;
    let kept: String = text
        .lines()
        .filter(|l| {
            let Ok(v) = serde_json::from_str::<serde_json::Value>(l) else { return false };
            let (step, epoch) = (v["step"].as_u64().map(|s| s as usize), v["epoch"].as_u64().map(|e| e as usize));
            match v["kind"].as_str() {
                Some("val") => epoch.is_some_and(|e| e < pos.epoch) && step.is_some_and(|s| s <= pos.step),
                _ => step.is_some_and(|s| s < pos.step),
            }
        })
        .map(|l| format!("{l}\n"))
        .collect();
    crate::io::write_bytes_atomic(path, kept.as_bytes())
}

/// Reads `(step, loss)` of the training records and of the validations of a log.
pub fn read_log(path: &Path) -> Result<(Curve, Curve)> {
    let text = std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    let (mut train, mut val) = (Vec::new(), Vec::new());
    for line in text.lines() {
        let v: serde_json::Value =
            serde_json::from_str(line).with_context(|| format!("{}: bad line", path.display()))?;
        let (Some(step), Some(loss)) = (v["step"].as_u64(), v["loss"].as_f64()) else { continue };
        match v["kind"].as_str() {
            Some("train") => train.push((step as usize, loss)),
            Some("val") => val.push((step as usize, loss)),
            _ => {}
        }
    }
    Ok((train, val))
}
