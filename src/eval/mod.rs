//! `pedcast eval`: best-of-N ADE/FDE over a dataset, with every window sent through the service's own path
//! (`Predictor::predict_blocking`: validation, noise, inference, assembly), so the number measures what clients
//! get. The window protocol is the training evaluator's (training/pedcast_train/data.py): 20 consecutive
//! 0.4 s steps, pedestrians present in all 20 are fed and scored, vehicles observed at any of the first 8 steps
//! enter with per-step masks (and their true positions over the next 12 score the vehicle proximity rates);
//! ETH/UCY windows need 2 such pedestrians, DUT windows 1.
//!
//! `datasets` reads the files into windows, `metrics` scores one window (with `scored`, `worlds` and `conflicts` for
//! the modes, the joint worlds and the conflicts), `report` turns the totals into the report; this module runs the
//! windows over threads.

use std::sync::atomic::{AtomicUsize, Ordering};

use anyhow::bail;

use crate::predict::Predictor;

mod conflicts;
mod datasets;
mod ellipses;
mod metrics;
mod report;
mod scored;
mod worlds;
pub use conflicts::ConflictReport;
pub use datasets::{data_files, load, DataFormat, Window};
pub use ellipses::EllipseReport;
pub use metrics::Totals;
pub use report::EvalReport;
pub use scored::{ModesReport, ModesScored, ModesToScore};
pub use worlds::WorldReport;

use metrics::{score, Score};

/// Scores every window on `threads` threads; window i draws its noise from seed + i, and the sums run in window
/// order, so the report is the same for any thread count.
pub fn evaluate(
    predictor: &Predictor,
    windows: &[Window],
    model: Option<&str>,
    samples: i64,
    seed: u64,
    modes: &ModesToScore,
    threads: usize,
) -> anyhow::Result<Totals> {
    let next = AtomicUsize::new(0);
    let mut scores: Vec<Option<Score>> = (0..windows.len()).map(|_| None).collect();
    let chunks: Vec<Vec<(usize, Score)>> = std::thread::scope(|scope| {
        let workers: Vec<_> = (0..threads.max(1))
            .map(|_| {
                scope.spawn(|| {
                    let mut mine = Vec::new();
                    loop {
                        let i = next.fetch_add(1, Ordering::Relaxed);
                        if i >= windows.len() {
                            break mine;
                        }
                        mine.push((i, score(predictor, &windows[i], model, samples, seed.wrapping_add(i as u64), modes)));
                    }
                })
            })
            .collect();
        workers.into_iter().map(|w| w.join().expect("eval worker panicked")).collect()
    });
    for (i, r) in chunks.into_iter().flatten() {
        scores[i] = Some(r);
    }
    let mut totals = Totals::default();
    for s in scores {
        totals.add(&s.expect("every window scored")?);
    }
    if totals.pedestrians == 0 {
        bail!("no pedestrian-windows in the data");
    }
    Ok(totals)
}
