//! Samples decoded ahead of training on background threads, in a fixed order.

use anyhow::{Context, Result};
use rayon::prelude::*;

use super::dataset::{Dataset, Sample};

/// Batches of samples loaded in background threads: a producer thread walks the batches in
/// order, decoding each batch's samples in parallel on its own `workers` threads, then runs
/// `prepare` on them (the trainer collates them into tensors there, so that a GPU's upload of
/// the next batch overlaps the current step), and hands the results over through a bounded
/// queue of `prefetch` batches, so the order (and so training) is the same whatever the
/// thread timing.
pub struct Loader<T> {
    rx: std::sync::mpsc::Receiver<Result<T>>,
    _thread: std::thread::JoinHandle<()>,
}

/// What the samples' ground-truth depth is read for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum GroundTruth {
    /// Not read.
    Skip,
    /// Read where the line has it (the validation's metrics).
    WherePresent,
    /// Every sample must have it (depth supervision): a line without is an error.
    Required,
}

impl<T: Send + 'static> Loader<T> {
    /// `batches[i]` lists the (line index, augmentation seed) of batch `i`'s samples.
    pub fn spawn(
        dataset: std::sync::Arc<Dataset>,
        batches: Vec<Vec<(usize, Option<u64>)>>,
        depth: GroundTruth,
        workers: usize,
        prefetch: usize,
        prepare: impl Fn(Vec<Sample>) -> T + Send + 'static,
    ) -> Result<Self> {
        let load = move |i, seed| match depth {
            GroundTruth::Skip => dataset.load(i, seed, false),
            GroundTruth::WherePresent => dataset.load(i, seed, true),
            GroundTruth::Required => dataset.load_with_depth(i, seed),
        };
        Self::spawn_with(load, batches, workers, prefetch, prepare)
    }

    /// [`Self::spawn`] for any data set: `load(index, augmentation seed)` reads one sample
    /// (the first error ends the batches, after it is handed over).
    pub fn spawn_with<S: Send>(
        load: impl Fn(usize, Option<u64>) -> Result<S> + Send + Sync + 'static,
        batches: Vec<Vec<(usize, Option<u64>)>>,
        workers: usize,
        prefetch: usize,
        prepare: impl Fn(Vec<S>) -> T + Send + 'static,
    ) -> Result<Self> {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(workers.max(1))
            .thread_name(|i| format!("loader-{i}"))
            .build()
            .context("cannot start the loader threads")?;
        let (tx, rx) = std::sync::mpsc::sync_channel(prefetch.max(1));
        let thread = std::thread::Builder::new()
            .name("loader".into())
            .spawn(move || {
                for batch in batches {
                    // A panic while loading or preparing (a bug, or a case no check caught)
                    // is handed over as an error, so the run stops with a checkpoint and a
                    // non-zero exit instead of seeing the batches end early.
                    let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                        let samples: Result<Vec<S>> =
                            pool.install(|| batch.par_iter().map(|&(i, seed)| load(i, seed)).collect());
                        samples.map(&prepare)
                    }))
                    .unwrap_or_else(|panic| Err(anyhow::anyhow!("a loader thread failed: {}", panic_message(&panic))));
                    let failed = result.is_err();
                    if tx.send(result).is_err() || failed {
                        return;
                    }
                }
            })
            .context("cannot start the loader thread")?;
        Ok(Self { rx, _thread: thread })
    }
}

/// The message of a caught panic.
fn panic_message(panic: &Box<dyn std::any::Any + Send>) -> String {
    panic
        .downcast_ref::<String>()
        .cloned()
        .or_else(|| panic.downcast_ref::<&str>().map(|s| s.to_string()))
        .unwrap_or_else(|| "a panic".into())
}

impl<T> Iterator for Loader<T> {
    type Item = Result<T>;
    fn next(&mut self) -> Option<Self::Item> {
        self.rx.recv().ok()
    }
}
