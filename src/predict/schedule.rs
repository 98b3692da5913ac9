//! Every gate a request passes in the core, in one place. A request takes a request place (`Schedule::admit`,
//! the one call a transport makes, once per request: at most `max_in_flight` over both transports, from its
//! parsed body to its answer); each of its valid scenes then takes a place in the queue (at most
//! `concurrency + queue_capacity`, all of a batch or none), and waits at most `queue_timeout` until its cost fits
//! the running budget and one of `concurrency` inference slots is free. Every refusal is `Overloaded` at once:
//! overload never hangs and never queues without bound. The engine's session pool is no gate where `concurrency`
//! is its pool size, as `serve` and the offline commands set it: the slots never let more runs of one model start
//! than it has sessions.

use std::sync::Arc;
use std::time::Instant;

use metrics::{counter, gauge, histogram};
use tokio::sync::{AcquireError, OwnedSemaphorePermit, Semaphore};
use tracing::Instrument;

use super::config::PredictorConfig;
use crate::engine::Engine;
use crate::error::PredictError;
use crate::metrics as m;

pub(super) struct Schedule {
    config: PredictorConfig,
    requests: Arc<Semaphore>,
    queue: Arc<Semaphore>,
    slots: Arc<Semaphore>,
    running_cost: Arc<Semaphore>,
}

/// A request's place, from its parsed body to its answer; given back when dropped.
pub struct RequestPlace(#[allow(dead_code)] OwnedSemaphorePermit);

/// What a run holds while it runs: its slot (and the idle cores' slots for a parallel run) and its share of the
/// running budget. Dropped with the run.
pub(super) struct Held(#[allow(dead_code)] Vec<OwnedSemaphorePermit>);

impl Schedule {
    pub fn new(config: PredictorConfig) -> Schedule {
        let concurrency = config.concurrency.max(1);
        Schedule {
            requests: Arc::new(Semaphore::new(config.max_in_flight.max(1))),
            queue: Arc::new(Semaphore::new(concurrency + config.queue_capacity)),
            slots: Arc::new(Semaphore::new(concurrency)),
            running_cost: Arc::new(Semaphore::new(config.max_running_cost.clamp(1, u32::MAX as u64) as usize)),
            config,
        }
    }

    /// The core's configuration, which the schedule is made of (the predictor reads its limits and batching here).
    pub fn config(&self) -> &PredictorConfig {
        &self.config
    }

    /// A request place, or `Overloaded` at once when every place is taken.
    pub fn admit(&self) -> Result<RequestPlace, PredictError> {
        self.requests.clone().try_acquire_owned().map(RequestPlace).map_err(|_| {
            counter!(m::REJECTED, "reason" => "in_flight_limit").increment(1);
            PredictError::Overloaded { reason: "too many requests in flight", retry_after_s: 1 }
        })
    }

    /// `scenes` places in the queue at once, or none.
    pub fn queue(&self, scenes: usize) -> Result<OwnedSemaphorePermit, PredictError> {
        let capacity = self.config.concurrency.max(1) + self.config.queue_capacity;
        let refused = |reason| {
            counter!(m::REJECTED, "reason" => "queue_full").increment(1);
            PredictError::Overloaded { reason, retry_after_s: 1 }
        };
        if scenes > capacity {
            return Err(refused("the batch has more scenes than the server queues; split it"));
        }
        self.queue.clone().try_acquire_many_owned(scenes as u32).map_err(|_| refused("queue full"))
    }

    /// Places in the queue free now (the core's tests wait on it).
    #[cfg(test)]
    pub fn queue_places_free(&self) -> usize {
        self.queue.available_permits()
    }

    /// A scene's share of the running budget, in permits: its pair-samples, within what the budget can give.
    pub fn cost_permits(&self, pair_samples: u64) -> u32 {
        pair_samples.clamp(1, self.config.max_running_cost.clamp(1, u32::MAX as u64)) as u32
    }

    /// `cost` more permits of the running budget if they are free now (a scene joining a leader's batch).
    pub fn try_budget(&self, cost: u32) -> Option<OwnedSemaphorePermit> {
        self.running_cost.clone().try_acquire_many_owned(cost).ok()
    }

    /// The running budget first (FIFO: a costly scene is not starved by cheap ones behind it), then a slot.
    pub fn budget_and_slot(&self, cost: u32) -> impl std::future::Future<Output = Result<Held, AcquireError>> {
        let (budget, slots) = (self.running_cost.clone(), self.slots.clone());
        async move {
            let budget = budget.acquire_many_owned(cost).await?;
            let slot = slots.acquire_owned().await?;
            Ok(Held(vec![budget, slot]))
        }
    }

    /// The other cores' slots, for a scene large enough to run on all of them, when all are free (so nothing
    /// waits for them); the scene's own slot is already in `held`. True when taken.
    pub fn take_idle_cores(&self, held: &mut Held, pair_samples: u64, model: &dyn Engine) -> bool {
        let min_cost = self.config.parallel_min_cost;
        let threads = model.parallelism().min(self.config.concurrency.max(1));
        if min_cost == 0 || pair_samples < min_cost || threads < 2 {
            return false;
        }
        match self.slots.clone().try_acquire_many_owned(threads as u32 - 1) {
            Ok(cores) => {
                held.0.push(cores);
                true
            }
            Err(_) => false,
        }
    }

    /// `run` on the blocking pool under the inference deadline, once `cost` fits and a slot is free; for a scene
    /// (`scene`: its pair-samples and model) large enough, on all cores when they are idle (`run`'s second
    /// argument). Dropping the future while it waits gives the place back at once.
    pub async fn run_admitted<T: Send + 'static>(
        &self,
        cost: u32,
        scene: Option<(u64, Arc<dyn Engine>)>,
        spans: Spans,
        run: impl FnOnce(Option<Instant>, bool) -> Result<T, PredictError> + Send + 'static,
    ) -> Result<T, PredictError> {
        let waited = Instant::now();
        let queued = Queued::new();
        let slot = tokio::time::timeout(self.config.queue_timeout, self.budget_and_slot(cost)).instrument(spans.queue_wait()).await;
        drop(queued);
        histogram!(m::QUEUE_WAIT_SECONDS).record(waited.elapsed().as_secs_f64());
        let mut held = match slot {
            Ok(Ok(held)) => held,
            Ok(Err(_closed)) => return Err(PredictError::ShuttingDown),
            Err(_elapsed) => return Err(queue_timed_out()),
        };
        let parallel = scene.is_some_and(|(pair_samples, model)| self.take_idle_cores(&mut held, pair_samples, &*model));
        self.on_blocking_pool(spans.inference(), held, move |deadline| run(deadline, parallel)).await
    }

    /// `run` on the blocking pool with what it holds, counted in the running gauge, with its deadline. A panic in
    /// it is a bug: the caller gets `internal`, the server stays up.
    pub async fn on_blocking_pool<T: Send + 'static>(
        &self,
        span: tracing::Span,
        held: Held,
        run: impl FnOnce(Option<Instant>) -> Result<T, PredictError> + Send + 'static,
    ) -> Result<T, PredictError> {
        let timeout = self.config.inference_timeout;
        let joined = tokio::task::spawn_blocking(move || {
            let _span = span.entered();
            let _held = held;
            gauge!(m::INFERENCES_RUNNING).increment(1.0);
            let out = run(timeout.map(|t| Instant::now() + t));
            gauge!(m::INFERENCES_RUNNING).decrement(1.0);
            out
        })
        .await;
        joined.unwrap_or_else(|e| Err(PredictError::Internal { message: format!("inference task failed: {e}") }))
    }
}

impl Held {
    /// More of the running budget, for the scenes a leader took into its run.
    pub fn add(&mut self, permits: impl IntoIterator<Item = OwnedSemaphorePermit>) {
        self.0.extend(permits);
    }
}

/// What the core's spans of one request say (DEBUG spans: off unless tracing export or a debug filter asks for
/// them). Each span is made when its part starts: a span's start time is when it is made.
pub(super) struct Spans {
    pub model: String,
    pub pedestrians: usize,
    pub vehicles: usize,
    pub samples: usize,
    pub pair_samples: u64,
}

impl Spans {
    pub fn queue_wait(&self) -> tracing::Span {
        let Spans { model, pedestrians, vehicles, samples, pair_samples } = self;
        tracing::debug_span!("queue_wait", model = model.as_str(), pedestrians, vehicles, samples, pair_samples)
    }

    pub fn inference(&self) -> tracing::Span {
        let Spans { model, pedestrians, vehicles, samples, pair_samples } = self;
        tracing::debug_span!("inference", model = model.as_str(), pedestrians, vehicles, samples, pair_samples)
    }
}

pub(super) fn queue_timed_out() -> PredictError {
    counter!(m::REJECTED, "reason" => "queue_timeout").increment(1);
    PredictError::Overloaded { reason: "queue wait timed out", retry_after_s: 1 }
}

/// A scene waiting for an inference slot, counted in the queue gauge until it gets one or its caller goes away
/// (a dropped future, e.g. a cancelled gRPC stream, must not leave the gauge up).
pub(super) struct Queued;

impl Queued {
    pub fn new() -> Self {
        gauge!(m::QUEUE_DEPTH).increment(1.0);
        Queued
    }
}

impl Drop for Queued {
    fn drop(&mut self) {
        gauge!(m::QUEUE_DEPTH).decrement(1.0);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config(max_in_flight: usize, concurrency: usize, queue_capacity: usize) -> PredictorConfig {
        PredictorConfig { max_in_flight, concurrency, queue_capacity, max_running_cost: 100, ..PredictorConfig::default() }
    }

    #[test]
    fn request_places_refuse_at_once_when_taken() {
        let schedule = Schedule::new(config(2, 1, 0));
        let (a, _b) = (schedule.admit().unwrap(), schedule.admit().unwrap());
        assert_eq!(schedule.admit().err().map(|e| e.code()), Some("overloaded"));
        drop(a);
        assert!(schedule.admit().is_ok());
    }

    #[test]
    fn queue_places_are_taken_all_or_none() {
        let schedule = Schedule::new(config(8, 1, 2));
        let refused = schedule.queue(4).err().map(|e| e.to_string()).unwrap_or_default();
        assert!(refused.contains("split it"), "{refused}");
        let two = schedule.queue(2).unwrap();
        assert_eq!(schedule.queue_places_free(), 1);
        assert!(schedule.queue(2).is_err(), "two places asked for, one free: none taken");
        assert_eq!(schedule.queue_places_free(), 1);
        drop(two);
        assert_eq!(schedule.queue_places_free(), 3);
    }

    #[test]
    fn a_scene_costs_its_pair_samples_within_the_budget() {
        let schedule = Schedule::new(config(8, 1, 0));
        assert_eq!((schedule.cost_permits(0), schedule.cost_permits(40), schedule.cost_permits(1_000_000)), (1, 40, 100));
    }
}
