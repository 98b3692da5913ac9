//! The inference deadline: one thread stops runs at their deadlines (ONNX Runtime's terminate flag, checked
//! between operators), so that a deadline costs a heap entry, not a thread per run.

use std::cmp::Reverse;
use std::collections::BinaryHeap;
use std::sync::{Arc, Condvar, Mutex, OnceLock, Weak};
use std::time::Instant;

use ort::session::RunOptions;

/// Stops the run of `run` (its options) at `deadline`, unless it has finished by then.
pub(super) fn stop_at(deadline: Instant, run: &Arc<RunOptions>) {
    watchdog().stop_at(deadline, run);
}

struct Watchdog {
    due: Mutex<Deadlines<RunOptions>>,
    changed: Condvar,
}

/// The deadlines not yet passed. A run that finishes leaves its entry behind (a heap cannot remove from the
/// middle), so without pruning the heap would hold one entry per run of the last inference timeout: at 2,000 runs/s
/// and a 30 s timeout, 60,000. Bound: pruning the finished runs' entries whenever the heap doubles keeps it under
/// twice the runs in flight (at most the sessions of all models) plus `PRUNE_FLOOR`, at O(1) amortized per run.
struct Deadlines<T> {
    heap: BinaryHeap<Reverse<Due<T>>>,
    prune_at: usize,
}

const PRUNE_FLOOR: usize = 64;

impl<T> Deadlines<T> {
    fn push(&mut self, due: Due<T>) {
        self.heap.push(Reverse(due));
        if self.heap.len() > self.prune_at {
            self.heap.retain(|Reverse(d)| d.1.strong_count() > 0);
            self.heap.shrink_to(2 * self.heap.len().max(PRUNE_FLOOR));
            self.prune_at = (2 * self.heap.len()).max(PRUNE_FLOOR);
        }
    }
}

struct Due<T>(Instant, Weak<T>);

impl<T> PartialEq for Due<T> {
    fn eq(&self, other: &Self) -> bool {
        self.0 == other.0
    }
}
impl<T> Eq for Due<T> {}
impl<T> PartialOrd for Due<T> {
    fn partial_cmp(&self, other: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(other))
    }
}
impl<T> Ord for Due<T> {
    fn cmp(&self, other: &Self) -> std::cmp::Ordering {
        self.0.cmp(&other.0)
    }
}

impl Watchdog {
    fn stop_at(&self, deadline: Instant, run: &Arc<RunOptions>) {
        self.due.lock().unwrap_or_else(|p| p.into_inner()).push(Due(deadline, Arc::downgrade(run)));
        self.changed.notify_one();
    }

    fn watch(&self) {
        let mut due = self.due.lock().unwrap_or_else(|p| p.into_inner());
        loop {
            let now = Instant::now();
            while due.heap.peek().is_some_and(|Reverse(d)| d.0 <= now) {
                let Reverse(Due(_, run)) = due.heap.pop().expect("peeked");
                // A run that already finished has dropped its options: nothing to stop.
                if let Some(run) = run.upgrade() {
                    let _ = run.terminate();
                }
            }
            due = match due.heap.peek().map(|Reverse(d)| d.0) {
                Some(next) => self.changed.wait_timeout(due, next - now).unwrap_or_else(|p| p.into_inner()).0,
                None => self.changed.wait(due).unwrap_or_else(|p| p.into_inner()),
            };
        }
    }
}

fn watchdog() -> &'static Watchdog {
    static WATCHDOG: OnceLock<&'static Watchdog> = OnceLock::new();
    WATCHDOG.get_or_init(|| {
        let dog: &'static Watchdog =
            Box::leak(Box::new(Watchdog { due: Mutex::new(Deadlines { heap: BinaryHeap::new(), prune_at: PRUNE_FLOOR }), changed: Condvar::new() }));
        std::thread::Builder::new().name("pedcast-deadlines".into()).spawn(|| dog.watch()).expect("spawn the deadline thread");
        dog
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    #[test]
    fn finished_runs_do_not_pile_up_in_the_deadline_heap() {
        let far = Instant::now() + Duration::from_secs(3600);
        let mut deadlines = Deadlines { heap: BinaryHeap::new(), prune_at: PRUNE_FLOOR };
        let in_flight: Vec<Arc<()>> = (0..10).map(|_| Arc::new(())).collect();
        for run in &in_flight {
            deadlines.push(Due(far, Arc::downgrade(run)));
        }
        for _ in 0..100_000 {
            // A run that finished before its deadline: its options are gone, its entry is not due for an hour.
            let finished = Arc::new(());
            deadlines.push(Due(far, Arc::downgrade(&finished)));
        }
        assert!(deadlines.heap.len() <= 2 * in_flight.len() + PRUNE_FLOOR + 1, "{} entries", deadlines.heap.len());
        assert!(deadlines.heap.capacity() <= 4 * PRUNE_FLOOR, "capacity {}", deadlines.heap.capacity());
        let live = deadlines.heap.iter().filter(|Reverse(d)| d.1.strong_count() > 0).count();
        assert_eq!(live, in_flight.len(), "a run still in flight lost its deadline");
    }
}
