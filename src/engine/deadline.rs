//! The inference deadline: one thread stops runs at their deadlines (ONNX Runtime's terminate flag, checked
//! between operators), so that a deadline costs a map entry for as long as its run lasts, not a thread per run.

use std::collections::BTreeMap;
use std::sync::{Arc, Condvar, Mutex, OnceLock};
use std::time::Instant;

use ort::session::RunOptions;

/// Stops the run of `run` (its options) at `deadline`, unless the returned guard is dropped first: the run drops
/// it when it ends, which takes its deadline out at once. The watchdog holds the runs in flight and nothing else.
pub(super) fn stop_at(deadline: Instant, run: &Arc<RunOptions>) -> Armed {
    let dog = watchdog();
    let (key, earliest) = dog.due.lock().unwrap_or_else(|p| p.into_inner()).arm(deadline, run.clone());
    // Only a new earliest deadline changes when the thread must wake.
    if earliest {
        dog.changed.notify_one();
    }
    Armed(key)
}

/// A deadline in force until dropped.
pub(super) struct Armed(Key);

impl Drop for Armed {
    fn drop(&mut self) {
        watchdog().due.lock().unwrap_or_else(|p| p.into_inner()).disarm(self.0);
    }
}

/// A deadline, and a sequence number that tells apart runs with the same deadline.
type Key = (Instant, u64);

struct Watchdog {
    due: Mutex<Deadlines<RunOptions>>,
    changed: Condvar,
}

/// The deadlines of the runs in flight, earliest first.
struct Deadlines<T> {
    by_time: BTreeMap<Key, Arc<T>>,
    next: u64,
}

impl<T> Deadlines<T> {
    fn new() -> Self {
        Deadlines { by_time: BTreeMap::new(), next: 0 }
    }

    /// Adds a deadline; also says whether it is now the earliest.
    fn arm(&mut self, deadline: Instant, run: Arc<T>) -> (Key, bool) {
        let key = (deadline, self.next);
        self.next += 1;
        self.by_time.insert(key, run);
        (key, self.by_time.first_key_value().is_some_and(|(first, _)| *first == key))
    }

    /// Takes a deadline out; nothing when it has passed already.
    fn disarm(&mut self, key: Key) {
        self.by_time.remove(&key);
    }

    /// Takes out the runs whose deadline is at or before `now`.
    fn take_due(&mut self, now: Instant) -> Vec<Arc<T>> {
        let later = self.by_time.split_off(&(now, u64::MAX));
        std::mem::replace(&mut self.by_time, later).into_values().collect()
    }

    fn earliest(&self) -> Option<Instant> {
        self.by_time.first_key_value().map(|((at, _), _)| *at)
    }
}

impl Watchdog {
    fn watch(&self) {
        let mut due = self.due.lock().unwrap_or_else(|p| p.into_inner());
        loop {
            let now = Instant::now();
            for run in due.take_due(now) {
                let _ = run.terminate();
            }
            due = match due.earliest() {
                Some(next) => self.changed.wait_timeout(due, next - now).unwrap_or_else(|p| p.into_inner()).0,
                None => self.changed.wait(due).unwrap_or_else(|p| p.into_inner()),
            };
        }
    }
}

fn watchdog() -> &'static Watchdog {
    static WATCHDOG: OnceLock<&'static Watchdog> = OnceLock::new();
    WATCHDOG.get_or_init(|| {
        let dog: &'static Watchdog = Box::leak(Box::new(Watchdog { due: Mutex::new(Deadlines::new()), changed: Condvar::new() }));
        std::thread::Builder::new().name("pedcast-deadlines".into()).spawn(|| dog.watch()).expect("spawn the deadline thread");
        dog
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    #[test]
    fn a_finished_run_leaves_nothing_behind_and_a_due_one_is_taken_once() {
        let now = Instant::now();
        let far = now + Duration::from_secs(3600);
        let mut deadlines = Deadlines::new();
        let in_flight: Vec<Key> = (0..10).map(|_| deadlines.arm(far, Arc::new(())).0).collect();
        for _ in 0..100_000 {
            // A run that finished long before its deadline.
            let (key, _) = deadlines.arm(far, Arc::new(()));
            deadlines.disarm(key);
        }
        assert_eq!(deadlines.by_time.len(), in_flight.len());
        let (due, earliest) = deadlines.arm(now, Arc::new(()));
        assert!(earliest, "the nearest deadline is the earliest");
        assert_eq!(deadlines.take_due(now).len(), 1);
        assert!(deadlines.take_due(now).is_empty(), "a run is stopped once");
        // Its run ends after the deadline stopped it: the guard's drop finds nothing to take out.
        deadlines.disarm(due);
        assert_eq!(deadlines.earliest(), Some(far));
        for key in in_flight {
            deadlines.disarm(key);
        }
        assert!(deadlines.by_time.is_empty());
    }
}
