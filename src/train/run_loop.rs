//! The epoch loop that `train` and `pretrain` share: the run folder locked and prepared, the
//! epochs run until done or out of budget, a checkpoint where a run stops early, and the
//! error of an interrupted run (after a checkpoint at the current step).

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Result;

use super::run_dir::{Input, Position, RunDir, RunLock};

/// How the steps of an epoch ended.
pub enum EpochEnd {
    /// Every batch was trained.
    Completed,
    /// The step or time budget ran out.
    Budget,
    /// A sample could not be read, or a stop was requested: the reason.
    Interrupted(String),
}

/// A run's state as the loop reads it.
pub struct Progress {
    pub pos: Position,
    /// The step of the newest checkpoint of this process (or of the resumed one).
    pub checkpointed: Option<usize>,
    /// The newest checkpoint folder known good.
    pub last_good: Option<PathBuf>,
}

/// What a trainer gives the loop.
pub trait EpochLoop {
    type State;
    /// The training and validation data.
    type Data;
    fn progress(state: &Self::State) -> Progress;
    fn epochs(&self) -> usize;
    fn out_of_budget(&self, step: usize, seconds: f64) -> bool;
    fn epoch(&mut self, state: &mut Self::State, data: &Self::Data) -> Result<EpochEnd>;
    fn end_epoch(&mut self, state: &mut Self::State, data: &Self::Data) -> Result<()>;
    fn checkpoint(&mut self, state: &mut Self::State) -> Result<PathBuf>;
    fn message(&mut self, m: &str);
}

/// Locks `run` for the run's life: a resume needs a run there; a new run's folder must keep
/// apart from its `inputs` ([`RunDir::check_apart_from`]). Nothing is changed in the folder
/// yet: the caller checks its inputs, then calls [`prepare_run`].
pub fn lock_run(run: &RunDir, resume: bool, overwrite: bool, inputs: &[Input]) -> Result<RunLock> {
    if !resume {
        run.check_apart_from(inputs, overwrite)?;
    }
    let lock = run.lock()?;
    if resume {
        anyhow::ensure!(run.is_run(), "{}: no run to resume (no options.json)", run.0.display());
    }
    Ok(lock)
}

/// Prepares a locked run folder once every input has been checked: a fresh run needs an
/// empty folder (or `overwrite`, which removes only an old run's entries; what else is kept
/// is said in a message); stale temporary files go.
pub fn prepare_run(run: &RunDir, resume: bool, overwrite: bool, message: &mut dyn FnMut(&str)) -> Result<()> {
    if !resume {
        let kept = run.prepare_fresh(overwrite)?;
        if !kept.is_empty() {
            let names: Vec<_> = kept.iter().filter_map(|p| p.file_name()).map(|n| n.to_string_lossy()).collect();
            message(&format!("--overwrite kept what a run does not write: {}", names.join(", ")));
        }
    }
    run.clean_stale()
}

/// Whether a run starts from a checkpoint: a resume of a run that has one (intact or not).
/// A resumed run without any (it died before its first) starts again from step 0 with its
/// stored options, said in a message.
pub fn resumes_from_checkpoint(run: &RunDir, resume: bool, message: &mut dyn FnMut(&str)) -> Result<bool> {
    let from_checkpoint = resume && run.has_checkpoints()?;
    if resume && !from_checkpoint {
        message(&format!("{} has no checkpoint yet: training it from step 0 with its options", run.0.display()));
    }
    Ok(from_checkpoint)
}

/// Whether there is nothing left to train (said in a message), before the loop.
pub fn nothing_to_do<L: EpochLoop>(l: &mut L, state: &L::State) -> bool {
    let p = L::progress(state).pos;
    let done = p.epoch >= l.epochs() || l.out_of_budget(p.step, p.seconds);
    if done {
        l.message(&format!("nothing to train: the run is at epoch {}, step {} already", p.epoch, p.step));
    }
    done
}

/// Runs the epochs until the last, or until the budget runs out (then a checkpoint at the
/// current step, and `Ok(true)`: stopped early). An interruption is an error after its
/// checkpoint ([`interrupted`]).
pub fn run_epochs<L: EpochLoop>(l: &mut L, state: &mut L::State, data: &L::Data, run: &RunDir) -> Result<bool> {
    let mut stopped_early = false;
    while L::progress(state).pos.epoch < l.epochs() {
        match l.epoch(state, data)? {
            EpochEnd::Completed => {}
            EpochEnd::Budget => {
                stopped_early = true;
                break;
            }
            EpochEnd::Interrupted(why) => return Err(interrupted(l, state, &why, run)),
        }
        l.end_epoch(state, data)?;
        let p = L::progress(state).pos;
        if l.out_of_budget(p.step, p.seconds) && p.epoch < l.epochs() {
            stopped_early = true;
            break;
        }
    }
    let p = L::progress(state);
    if stopped_early && p.checkpointed != Some(p.pos.step) {
        let dir = l.checkpoint(state)?;
        l.message(&format!("stopped at step {}; checkpoint {}", p.pos.step, dir.display()));
    }
    Ok(stopped_early)
}

/// The error of an interrupted run, after a checkpoint at the current step (when it is
/// past the newest one).
pub fn interrupted<L: EpochLoop>(l: &mut L, state: &mut L::State, why: &str, run: &RunDir) -> anyhow::Error {
    let p = L::progress(state);
    let step = p.pos.step;
    let saved = if p.checkpointed == Some(step) || step == 0 { Ok(p.last_good) } else { l.checkpoint(state).map(Some) };
    let run = run.0.display();
    match saved {
        Ok(Some(dir)) => {
            anyhow::anyhow!(
                "{why}: stopped at step {step}; checkpoint {} (continue with --resume {run})",
                dir.display()
            )
        }
        Ok(None) => anyhow::anyhow!("{why}: stopped at step {step}, before any checkpoint"),
        Err(e) => anyhow::anyhow!("{why}: stopped at step {step}; the checkpoint failed too: {e:#}"),
    }
}

/// A non-finite loss stops the run before anything is saved: the error names the step and
/// the last good checkpoint.
pub fn check_loss(value: f64, pos: &Position, last_good: Option<&PathBuf>) -> Result<()> {
    anyhow::ensure!(
        value.is_finite(),
        "non-finite loss ({value}) at step {} (epoch {}); stopped. Last good checkpoint: {}",
        pos.step,
        pos.epoch,
        last_good.map_or("none".into(), |p| p.display().to_string())
    );
    Ok(())
}

/// Counts a finished step: step and batch advance; the training seconds are those before
/// this session plus this session's since `start`.
pub fn advance(pos: &mut Position, base_seconds: f64, start: Instant) {
    (pos.step, pos.batch) = (pos.step + 1, pos.batch + 1);
    pos.seconds = base_seconds + start.elapsed().as_secs_f64();
}
