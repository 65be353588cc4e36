//! The run folder: `options.json`, `log.jsonl` (every logged step and every validation),
//! `weights.safetensors` (the latest weights, loadable by `predict`), `loss.png`,
//! `checkpoints/step_NNNNNNNN/` (`model.bpk` with parameter ids, `optim.bin` with the Adam
//! state, `state.json` with the [`Position`]) and the demo's `depth/` pictures. [`RunDir`]
//! owns every one of these names.

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, ensure};
use burn::optim::ModuleOptimizer;
use burn::store::{BurnpackStore, ModuleSnapshot};

use crate::model::network::Networks;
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
        let path = self.options();
        let text = std::fs::read_to_string(&path).with_context(|| format!("cannot read {}", path.display()))?;
        serde_json::from_str(&text).with_context(|| format!("{}: not a run's options", path.display()))
    }

    /// Whether the folder holds a run (its `options.json`).
    pub fn is_run(&self) -> bool {
        self.options().is_file()
    }

    /// The newest complete checkpoint folder.
    pub fn latest_checkpoint(&self) -> Result<Option<(Position, PathBuf)>> {
        let dir = self.checkpoints();
        if !dir.is_dir() {
            return Ok(None);
        }
        let mut best: Option<(Position, PathBuf)> = None;
        for entry in std::fs::read_dir(&dir).with_context(|| format!("cannot list {}", dir.display()))? {
            let path = entry?.path();
            let name = path.file_name().and_then(|n| n.to_str()).unwrap_or_default();
            if !name.starts_with("step_") || name.ends_with(".tmp") {
                continue;
            }
            let state = path.join("state.json");
            let Ok(text) = std::fs::read_to_string(&state) else { continue };
            let pos: Position =
                serde_json::from_str(&text).with_context(|| format!("{}: not a checkpoint state", state.display()))?;
            if best.as_ref().is_none_or(|(b, _)| pos.step > b.step) {
                best = Some((pos, path));
            }
        }
        Ok(best)
    }

    /// Writes a resumable checkpoint (model with parameter ids, Adam state, position) as a
    /// folder, atomically (a temporary folder renamed into place).
    pub fn save_checkpoint(&self, nets: &Networks, optim: &ModuleOptimizer, pos: &Position) -> Result<PathBuf> {
        let final_dir = self.checkpoints().join(format!("step_{:08}", pos.step));
        let tmp = self.checkpoints().join(format!("step_{:08}.tmp", pos.step));
        let _ = std::fs::remove_dir_all(&tmp);
        std::fs::create_dir_all(&tmp).with_context(|| format!("cannot create {}", tmp.display()))?;
        let mut store = BurnpackStore::from_bytes(None);
        nets.save_into(&mut store).map_err(|e| anyhow::anyhow!("saving the checkpoint: {e}"))?;
        let bytes = store.get_bytes().map_err(|e| anyhow::anyhow!("saving the checkpoint: {e}"))?;
        std::fs::write(tmp.join("model.bpk"), &bytes[..]).with_context(|| format!("cannot write {}", tmp.display()))?;
        let optim_bytes = optim.into_bytes().map_err(|e| anyhow::anyhow!("saving the optimizer state: {e}"))?;
        std::fs::write(tmp.join("optim.bin"), &optim_bytes[..])?;
        std::fs::write(tmp.join("state.json"), serde_json::to_string_pretty(pos)?)?;
        let _ = std::fs::remove_dir_all(&final_dir);
        std::fs::rename(&tmp, &final_dir).with_context(|| format!("cannot write {}", final_dir.display()))?;
        Ok(final_dir)
    }

    /// Loads checkpoint folder `dir` into `nets` and `optim` (which must be built from the
    /// run's options).
    pub fn load_checkpoint(dir: &Path, nets: &mut Networks, optim: ModuleOptimizer) -> Result<ModuleOptimizer> {
        let mut store = BurnpackStore::from_file(dir.join("model.bpk"));
        let r = nets.load_from(&mut store).map_err(|e| anyhow::anyhow!("{}: {e}", dir.display()))?;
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

/// Keeps the log entries before `step` (a resumed run rewrites what followed its checkpoint).
pub fn truncate_log(path: &Path, step: usize) -> Result<()> {
    if !path.is_file() {
        return Ok(());
    }
    let text = std::fs::read_to_string(path)?;
    let kept: String = text
        .lines()
        .filter(|l| {
            serde_json::from_str::<serde_json::Value>(l)
                .ok()
                .and_then(|v| v["step"].as_u64())
                .is_some_and(|s| (s as usize) < step)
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
