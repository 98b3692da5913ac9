//! The transport-independent core: a scene request in, a forecast out. Validation, admission, queueing, noise,
//! inference and the assembly of forecasts live here; the REST and gRPC adapters only translate.
//!
//! A request is validated first, so that a scene that breaks a rule is answered without taking capacity. Then it
//! takes an admission place, a batch one per scene (at most `concurrency + queue_capacity` of them; none free →
//! `Overloaded` at once), and waits at most `queue_timeout` until its cost fits the running budget and one of
//! `concurrency` inference slots is free. Overload never hangs and never queues without bound. With batching off
//! each scene runs alone (B = 1), so that its bytes do not depend on which other scenes happen to share a run;
//! with it on (`batch`), a scene that gets a slot takes the waiting scenes of the same model and S into its run.

use std::sync::{Arc, Mutex, RwLock};
use std::time::{Duration, Instant};

use metrics::{counter, gauge, histogram};
use tokio::sync::{oneshot, OwnedSemaphorePermit, Semaphore};
use tracing::Instrument;

use crate::batch::{BatchConfig, BatchKey, Packed, SceneInput, Waiting};
use crate::contract::{self, DT, PRED_LEN};
use crate::engine::{Engine, EngineError, ModelInfo, ModelInput, OwnedModelInput};
use crate::error::PredictError;
use crate::metrics as m;
use crate::registry::{Registry, ReloadStatus};
use crate::sampling;
use crate::scene::{round_tenth_mm, Forecast, PedestrianForecast, PredictRequest, Track};
use crate::validate::{self, Limits, SceneTensors, Work};

#[derive(Debug, Clone)]
pub struct PredictorConfig {
    pub limits: Limits,
    /// Inferences at once; one per core keeps every core busy without oversubscribing.
    pub concurrency: usize,
    /// Requests admitted beyond those running.
    pub queue_capacity: usize,
    pub queue_timeout: Duration,
    /// Longest inference; a run still going is stopped and answered `inference_timeout`.
    pub inference_timeout: Option<Duration>,
    /// Most pair-samples (`SceneTensors::cost`) running at once: what bounds the memory of inference whatever
    /// the core count, while cheap scenes still run side by side.
    pub max_running_cost: u64,
    /// A scene of at least this many pair-samples runs on the engine's parallel runner when every inference slot
    /// is free and nothing waits; 0 = never.
    pub parallel_min_cost: u64,
    pub batching: BatchConfig,
}

impl PredictorConfig {
    pub const DEFAULT_QUEUE_CAPACITY: usize = 64;
    pub const DEFAULT_QUEUE_TIMEOUT: Duration = Duration::from_secs(2);
    /// A safety net, not a budget: the scene limits keep the costliest legal scene of the slowest model
    /// (social-lstm) well under it.
    /// One costliest legal scene (`Limits::DEFAULT.max_scene_cost`) at a time.
    pub const DEFAULT_MAX_RUNNING_COST: u64 = Limits::DEFAULT.max_scene_cost;
    pub const DEFAULT_INFERENCE_TIMEOUT: Duration = Duration::from_secs(30);
    /// About 5 ms of the pairwise models on one thread (si-pvi-conv: the crowded scene, 570,000, takes ~39 ms):
    /// below it, waking a second thread costs more than it saves.
    pub const DEFAULT_PARALLEL_MIN_COST: u64 = 100_000;

    /// One inference per core.
    pub fn default_concurrency() -> usize {
        std::thread::available_parallelism().map_or(1, |n| n.get())
    }
}

impl Default for PredictorConfig {
    fn default() -> Self {
        Self {
            limits: Limits::DEFAULT,
            concurrency: Self::default_concurrency(),
            queue_capacity: Self::DEFAULT_QUEUE_CAPACITY,
            queue_timeout: Self::DEFAULT_QUEUE_TIMEOUT,
            inference_timeout: Some(Self::DEFAULT_INFERENCE_TIMEOUT),
            max_running_cost: Self::DEFAULT_MAX_RUNNING_COST,
            parallel_min_cost: 0,
            batching: BatchConfig::OFF,
        }
    }
}

#[derive(Clone)]
pub struct Predictor {
    inner: Arc<Inner>,
}

struct Inner {
    /// Replaced whole by a reload; a request holds the model it resolved until it is answered.
    registry: RwLock<Arc<Registry>>,
    last_reload: Mutex<Option<ReloadStatus>>,
    config: PredictorConfig,
    admission: Arc<Semaphore>,
    slots: Arc<Semaphore>,
    running_cost: Arc<Semaphore>,
    /// Scenes waiting for a slot that a leading scene may take into its run (batching on only).
    waiting: Waiting<Candidate>,
}

/// A listed scene, with the channel its leader answers it on.
struct Candidate {
    prepared: Prepared,
    /// Its share of the running budget, in permits.
    cost: u32,
    reply: oneshot::Sender<Result<Forecast, PredictError>>,
    /// Dropped when a leader takes the scene, so that its own wait for a slot ends at once: a taken scene still
    /// queued for a slot would be handed one when it frees, and hand it on, a task wake-up per taken scene in
    /// which the slot sits idle.
    _taken: oneshot::Sender<()>,
    _queued: Queued,
}

/// Unlists a scene when its caller goes away before it ran (and does nothing once it was taken).
struct Unlist<'a> {
    waiting: &'a Waiting<Candidate>,
    id: u64,
}

impl Drop for Unlist<'_> {
    fn drop(&mut self) {
        self.waiting.take(self.id);
    }
}

/// A scene that passed validation, with the model and seed it will run with and what it costs that model.
struct Prepared {
    model: Arc<dyn Engine>,
    tensors: SceneTensors,
    seed: u64,
    work: Work,
}

impl Predictor {
    pub fn new(registry: Registry, config: PredictorConfig) -> Self {
        let concurrency = config.concurrency.max(1);
        let inner = Inner {
            registry: RwLock::new(Arc::new(registry)),
            last_reload: Mutex::new(None),
            admission: Arc::new(Semaphore::new(concurrency + config.queue_capacity)),
            slots: Arc::new(Semaphore::new(concurrency)),
            running_cost: Arc::new(Semaphore::new(config.max_running_cost.clamp(1, u32::MAX as u64) as usize)),
            waiting: Waiting::default(),
            config,
        };
        Predictor { inner: Arc::new(inner) }
    }

    /// The models in service now.
    pub fn registry(&self) -> Arc<Registry> {
        self.inner.registry.read().unwrap_or_else(|poisoned| poisoned.into_inner()).clone()
    }

    /// Puts a reloaded model set in service: requests from now on resolve their model in it, those already
    /// running finish on the model they resolved.
    pub fn replace_registry(&self, registry: Registry) {
        *self.inner.registry.write().unwrap_or_else(|poisoned| poisoned.into_inner()) = Arc::new(registry);
    }

    pub fn record_reload(&self, status: ReloadStatus) {
        *self.inner.last_reload.lock().unwrap_or_else(|poisoned| poisoned.into_inner()) = Some(status);
    }

    pub fn last_reload(&self) -> Option<ReloadStatus> {
        self.inner.last_reload.lock().unwrap_or_else(|poisoned| poisoned.into_inner()).clone()
    }

    pub fn limits(&self) -> &Limits {
        &self.inner.config.limits
    }

    pub async fn predict(&self, req: PredictRequest) -> Result<Forecast, PredictError> {
        let prepared = self.prepare_async(req).await?;
        let _admitted = self.admit(1)?;
        self.queue_and_infer(prepared).await
    }

    /// Scenes in, results in the same order out; one bad scene fails only itself. The batch as a whole fails
    /// only when it is too large or the server cannot admit it. Every valid scene takes its own place in the queue
    /// (all or none), and the scenes wait in this future: when the caller goes away, those not yet running are
    /// dropped with it.
    pub async fn predict_batch(&self, scenes: Vec<Result<PredictRequest, PredictError>>) -> Result<Vec<Result<Forecast, PredictError>>, PredictError> {
        let limit = self.limits().max_batch_scenes;
        if scenes.len() > limit {
            return Err(PredictError::TooManyScenes { count: scenes.len(), limit });
        }
        let mut prepared: Vec<Result<Prepared, PredictError>> = Vec::with_capacity(scenes.len());
        for scene in scenes {
            prepared.push(match scene {
                Ok(req) => self.prepare_async(req).await,
                Err(e) => Err(e),
            });
        }
        let _admitted = self.admit(prepared.iter().filter(|p| p.is_ok()).count())?;
        let runs = prepared.into_iter().map(|p| async move {
            match p {
                Ok(p) => self.queue_and_infer(p).await,
                Err(e) => Err(e),
            }
        });
        Ok(futures_util::future::join_all(runs).await)
    }

    /// The same path without admission or async: for the CLI, the evaluator and benchmarks, which bound their
    /// own concurrency.
    pub fn predict_blocking(&self, req: &PredictRequest) -> Result<Forecast, PredictError> {
        let p = self.prepare(req)?;
        infer(&p, None, false)
    }

    /// The scenes of `reqs` as one batched run where they share model and S (else each alone), without admission:
    /// what the server's batching does, for the tests and benchmarks that compare it with scenes run alone.
    pub fn predict_blocking_batched(&self, reqs: &[PredictRequest]) -> Vec<Result<Forecast, PredictError>> {
        let prepared: Vec<Result<Prepared, PredictError>> = reqs.iter().map(|r| self.prepare(r)).collect();
        let ok: Vec<&Prepared> = prepared.iter().filter_map(|p| p.as_ref().ok()).collect();
        let same = ok.windows(2).all(|w| Arc::ptr_eq(&w[0].model, &w[1].model) && w[0].tensors.num_samples == w[1].tensors.num_samples);
        let mut runs = match same && ok.iter().all(|p| p.tensors.n() > 0) {
            true => infer_batch(&ok, None, false).into_iter(),
            false => ok.iter().map(|p| infer(p, None, false)).collect::<Vec<_>>().into_iter(),
        };
        prepared.into_iter().map(|p| p.and_then(|_| runs.next().expect("one result per scene"))).collect()
    }

    /// Validation of a large scene (up to 600 frames of 2,000 agents) takes milliseconds: those run on the
    /// blocking pool so that they do not stall the other requests of an async worker.
    async fn prepare_async(&self, req: PredictRequest) -> Result<Prepared, PredictError> {
        const INLINE_MAX_AGENTS: usize = 4096;
        if req.frames.iter().map(|f| f.agents.len()).sum::<usize>() <= INLINE_MAX_AGENTS {
            return self.prepare(&req);
        }
        let this = self.clone();
        tokio::task::spawn_blocking(move || this.prepare(&req))
            .await
            .unwrap_or_else(|e| Err(PredictError::Internal { message: format!("validation task failed: {e}") }))
    }

    fn prepare(&self, req: &PredictRequest) -> Result<Prepared, PredictError> {
        let model = self.registry().resolve(req.model.as_deref())?.clone();
        let started = Instant::now();
        let tensors = validate::validate(req, self.limits())?;
        let info = model.info();
        let work = Work::of(&tensors, info.uses_social, info.uses_vehicles);
        work.check(&info.name, self.limits())?;
        histogram!(m::VALIDATION_SECONDS).record(started.elapsed().as_secs_f64());
        let seed = req.seed.unwrap_or_else(sampling::fresh_seed);
        Ok(Prepared { model, tensors, seed, work })
    }

    /// `scenes` places in the queue at once, or none.
    fn admit(&self, scenes: usize) -> Result<OwnedSemaphorePermit, PredictError> {
        let capacity = self.inner.config.concurrency.max(1) + self.inner.config.queue_capacity;
        let refused = |reason| {
            counter!(m::REJECTED, "reason" => "queue_full").increment(1);
            PredictError::Overloaded { reason, retry_after_s: 1 }
        };
        if scenes > capacity {
            return Err(refused("the batch has more scenes than the server queues; split it"));
        }
        self.inner.admission.clone().try_acquire_many_owned(scenes as u32).map_err(|_| refused("queue full"))
    }

    /// A scene's share of the running budget, in permits: its pair-samples, within what the budget can give.
    fn cost_permits(&self, p: &Prepared) -> u32 {
        self.budget_permits(p.work.pair_samples)
    }

    fn budget_permits(&self, pair_samples: u64) -> u32 {
        pair_samples.clamp(1, self.inner.config.max_running_cost.clamp(1, u32::MAX as u64)) as u32
    }

    /// Waits for the scene's share of the running budget and an inference slot, then infers on the blocking pool
    /// under the inference deadline. Dropping the future while it waits gives the place in the queue back at once.
    async fn queue_and_infer(&self, p: Prepared) -> Result<Forecast, PredictError> {
        if self.inner.config.batching.enabled() && p.tensors.n() > 0 {
            return self.queue_and_infer_batched(p).await;
        }
        let (cost, work, spans) = (self.cost_permits(&p), Some((p.work.pair_samples, p.model.clone())), Spans::of(&p));
        self.run_admitted(cost, work, spans, move |deadline, parallel| infer(&p, deadline, parallel)).await
    }

    /// `run` on the blocking pool under the inference deadline, once `cost` (permits of the running budget) fits
    /// and an inference slot is free; for a scene (`scene`: its pair-samples and model) large enough, on all cores
    /// when they are idle (`run`'s second argument). Dropping the future while it waits gives the place back.
    async fn run_admitted<T: Send + 'static>(
        &self,
        cost: u32,
        scene: Option<(u64, Arc<dyn Engine>)>,
        spans: Spans,
        run: impl FnOnce(Option<Instant>, bool) -> Result<T, PredictError> + Send + 'static,
    ) -> Result<T, PredictError> {
        let waited = Instant::now();
        let queued = Queued::new();
        let slot = tokio::time::timeout(self.inner.config.queue_timeout, self.budget_and_slot(cost)).instrument(spans.queue_wait()).await;
        drop(queued);
        histogram!(m::QUEUE_WAIT_SECONDS).record(waited.elapsed().as_secs_f64());
        let slot = match slot {
            Ok(Ok(slot)) => slot,
            Ok(Err(_closed)) => return Err(PredictError::ShuttingDown),
            Err(_elapsed) => return Err(queue_timed_out()),
        };
        let timeout = self.inner.config.inference_timeout;
        let idle_cores = scene.and_then(|(pair_samples, model)| self.idle_cores(pair_samples, &*model));
        let inference = spans.inference();
        let joined = tokio::task::spawn_blocking(move || {
            let _span = inference.entered();
            let parallel = idle_cores.is_some();
            let _slots_and_budget = (slot, idle_cores);
            gauge!(m::INFERENCES_RUNNING).increment(1.0);
            let out = run(timeout.map(|t| Instant::now() + t), parallel);
            gauge!(m::INFERENCES_RUNNING).decrement(1.0);
            out
        })
        .await;
        // A panic in inference is a bug: the caller gets `internal`, the server stays up.
        joined.unwrap_or_else(|e| Err(PredictError::Internal { message: format!("inference task failed: {e}") }))
    }

    /// The other cores' inference slots, for a scene large enough to run on all of them, when all are free (so
    /// nothing waits for them); the scene's own slot is already held.
    fn idle_cores(&self, pair_samples: u64, model: &dyn Engine) -> Option<OwnedSemaphorePermit> {
        let min_cost = self.inner.config.parallel_min_cost;
        let threads = model.parallelism().min(self.inner.config.concurrency.max(1));
        if min_cost == 0 || pair_samples < min_cost || threads < 2 {
            return None;
        }
        self.inner.slots.clone().try_acquire_many_owned(threads as u32 - 1).ok()
    }

    /// The running budget first (FIFO: a costly scene is not starved by cheap ones behind it), then a core.
    fn budget_and_slot(&self, cost: u32) -> impl std::future::Future<Output = Result<(OwnedSemaphorePermit, OwnedSemaphorePermit), tokio::sync::AcquireError>> {
        let (budget, slots) = (self.inner.running_cost.clone(), self.inner.slots.clone());
        async move {
            let budget = budget.acquire_many_owned(cost).await?;
            let slot = slots.acquire_owned().await?;
            Ok((budget, slot))
        }
    }

    /// As `queue_and_infer`, but listed while it waits: a scene that leads first (gets a slot) may take this one
    /// into its run, and this one, when it gets a slot first, leads and takes the listed scenes that fit.
    async fn queue_and_infer_batched(&self, p: Prepared) -> Result<Forecast, PredictError> {
        let waited = Instant::now();
        let cost = self.cost_permits(&p);
        let key = BatchKey { model: p.model.clone(), num_samples: p.tensors.num_samples };
        let pedestrians = p.tensors.n();
        let queue_wait = Spans::of(&p).queue_wait();
        let (reply, mut answer) = oneshot::channel();
        let (taken, mut taken_by_leader) = oneshot::channel::<()>();
        let waiting = &self.inner.waiting;
        let id = waiting.list(key.clone(), pedestrians, Candidate { prepared: p, cost, reply, _taken: taken, _queued: Queued::new() });
        let _unlist = Unlist { waiting, id };
        let answered = |answer: Result<Result<Forecast, PredictError>, oneshot::error::RecvError>| {
            answer.unwrap_or_else(|_| Err(PredictError::Internal { message: "the batch this scene ran in failed".into() }))
        };
        let turn = tokio::time::timeout(self.inner.config.queue_timeout, async {
            tokio::select! {
                biased;
                answer = &mut answer => Err(Some(answer)),
                _ = &mut taken_by_leader => Err(None),
                slot = self.budget_and_slot(cost) => Ok(slot),
            }
        })
        .instrument(queue_wait)
        .await;
        let own = match turn {
            Ok(Err(Some(answer))) => return answered(answer),
            // Taken into another scene's run: its answer comes when that run ends.
            Ok(Err(None)) => return answered(answer.await),
            Ok(Ok(slot)) => match waiting.take(id) {
                Some(own) => (own, slot),
                // Taken into another scene's run while this one waited for its slot.
                None => return answered(answer.await),
            },
            Err(_elapsed) => match waiting.take(id) {
                Some(_) => {
                    histogram!(m::QUEUE_WAIT_SECONDS).record(waited.elapsed().as_secs_f64());
                    return Err(queue_timed_out());
                }
                None => return answered(answer.await),
            },
        };
        let (Candidate { prepared, _queued, .. }, slot) = match own {
            (own, Ok(slot)) => (own, slot),
            (_, Err(_closed)) => return Err(PredictError::ShuttingDown),
        };
        drop(_queued);
        let batching = self.inner.config.batching;
        if !batching.max_wait.is_zero() {
            tokio::time::sleep(batching.max_wait).await;
        }
        let budget = &self.inner.running_cost;
        let mut joined_budget = Vec::new();
        let others = waiting.take_batch(&key, pedestrians, &batching, |c, _, _| match budget.clone().try_acquire_many_owned(c.cost) {
            Ok(permits) => {
                joined_budget.push(permits);
                true
            }
            Err(_) => false,
        });
        // Their `taken` senders drop here, which ends their own waits for a slot.
        let (others, replies): (Vec<Prepared>, Vec<_>) = others.into_iter().map(|c| (c.prepared, c.reply)).unzip();
        histogram!(m::QUEUE_WAIT_SECONDS).record(waited.elapsed().as_secs_f64());
        let timeout = self.inner.config.inference_timeout;
        let idle_cores = if others.is_empty() { self.idle_cores(prepared.work.pair_samples, &*prepared.model) } else { None };
        let (model, vehicles, samples) = (prepared.model.info().name.as_str(), prepared.tensors.m(), prepared.tensors.num_samples);
        let inference = tracing::debug_span!("inference", model, pedestrians, vehicles, samples, batch_scenes = others.len() + 1);
        let joined = tokio::task::spawn_blocking(move || {
            let _span = inference.entered();
            let parallel = idle_cores.is_some();
            let _slots_and_budget = (slot, idle_cores, joined_budget);
            let scenes: Vec<&Prepared> = std::iter::once(&prepared).chain(&others).collect();
            gauge!(m::INFERENCES_RUNNING).increment(1.0);
            let mut results = infer_batch(&scenes, timeout.map(|t| Instant::now() + t), parallel).into_iter();
            gauge!(m::INFERENCES_RUNNING).decrement(1.0);
            let own = results.next().expect("one result per scene");
            for (reply, result) in replies.into_iter().zip(results) {
                // A caller that went away while its scene ran: nobody to answer.
                let _ = reply.send(result);
            }
            own
        })
        .await;
        joined.unwrap_or_else(|e| Err(PredictError::Internal { message: format!("inference task failed: {e}") }))
    }
}

/// What the core's spans of one request say (DEBUG spans: off unless tracing export or a debug filter asks for
/// them). Each span is made when its part starts: a span's start time is when it is made.
struct Spans {
    model: String,
    pedestrians: usize,
    vehicles: usize,
    samples: usize,
    pair_samples: u64,
}

impl Spans {
    fn of(p: &Prepared) -> Spans {
        let t = &p.tensors;
        Spans::sized(&p.model.info().name, t.n(), t.m(), t.num_samples as usize, p.work.pair_samples)
    }

    fn sized(model: &str, pedestrians: usize, vehicles: usize, samples: usize, pair_samples: u64) -> Spans {
        Spans { model: model.to_string(), pedestrians, vehicles, samples, pair_samples }
    }

    fn queue_wait(&self) -> tracing::Span {
        let Spans { model, pedestrians, vehicles, samples, pair_samples } = self;
        tracing::debug_span!("queue_wait", model = model.as_str(), pedestrians, vehicles, samples, pair_samples)
    }

    fn inference(&self) -> tracing::Span {
        let Spans { model, pedestrians, vehicles, samples, pair_samples } = self;
        tracing::debug_span!("inference", model = model.as_str(), pedestrians, vehicles, samples, pair_samples)
    }
}

fn queue_timed_out() -> PredictError {
    counter!(m::REJECTED, "reason" => "queue_timeout").increment(1);
    PredictError::Overloaded { reason: "queue wait timed out", retry_after_s: 1 }
}

/// A scene waiting for an inference slot, counted in the queue gauge until it gets one or its caller goes away
/// (a dropped future, e.g. a cancelled gRPC stream, must not leave the gauge up).
struct Queued;

impl Queued {
    fn new() -> Self {
        gauge!(m::QUEUE_DEPTH).increment(1.0);
        Queued
    }
}

impl Drop for Queued {
    fn drop(&mut self) {
        gauge!(m::QUEUE_DEPTH).decrement(1.0);
    }
}

/// One scene alone (B = 1); on the engine's parallel runner when `parallel` (the caller holds the cores).
fn infer(p: &Prepared, deadline: Option<Instant>, parallel: bool) -> Result<Forecast, PredictError> {
    let started = Instant::now();
    let t = &p.tensors;
    let info = p.model.info();
    let (n, m, s) = (t.n(), t.m(), t.num_samples as usize);
    // A scene with nobody to predict is an answer (all skipped), not an error, and needs no model.
    let pred = if n == 0 {
        Vec::new()
    } else {
        let noise = sampling::noise(p.seed, s, n, info.noise_dim);
        let mask = vec![1.0f32; n];
        let input = ModelInput { b: 1, n, m, s, ped_obs: &t.ped_obs, ped_mask: &mask, veh_obs: &t.veh_obs, veh_mask: &t.veh_mask, noise: &noise };
        let run = if parallel { p.model.run_parallel_until(&input, deadline) } else { p.model.run_until(&input, deadline) };
        run.map_err(|source| engine_failed(&info.name, source))?
    };
    let forecast = answer(p, &pred)?;
    histogram!(m::INFERENCE_SECONDS, "model" => info.name.clone()).record(started.elapsed().as_secs_f64());
    histogram!(m::SCENE_PEDESTRIANS).record(n as f64);
    histogram!(m::BATCH_SCENES).record(1.0);
    Ok(forecast)
}

/// Scenes of one model and S in one run, each padded to the largest; results in the scenes' order. A failed run
/// fails every scene of it; a non-finite output fails only the scene whose rows it is in.
fn infer_batch(scenes: &[&Prepared], deadline: Option<Instant>, parallel: bool) -> Vec<Result<Forecast, PredictError>> {
    let [first, ..] = scenes else { return Vec::new() };
    if scenes.len() == 1 {
        return vec![infer(first, deadline, parallel)];
    }
    let started = Instant::now();
    let info = first.model.info();
    let (s, k) = (first.tensors.num_samples as usize, info.noise_dim);
    let noises: Vec<Vec<f32>> = scenes.iter().map(|p| sampling::noise(p.seed, s, p.tensors.n(), k)).collect();
    let inputs: Vec<SceneInput> = scenes
        .iter()
        .zip(&noises)
        .map(|(p, noise)| {
            let t = &p.tensors;
            SceneInput { n: t.n(), m: t.m(), ped_obs: &t.ped_obs, veh_obs: &t.veh_obs, veh_mask: &t.veh_mask, noise }
        })
        .collect();
    let packed = Packed::new(&inputs, s, k);
    let pred = match first.model.run_until(&packed.input(), deadline) {
        Ok(pred) => pred,
        Err(source) => return vec![Err(engine_failed(&info.name, source)); scenes.len()],
    };
    let results = scenes.iter().enumerate().map(|(bi, p)| answer(p, &packed.scene_pred(&pred, bi, p.tensors.n()))).collect();
    let per_scene = started.elapsed().as_secs_f64() / scenes.len() as f64;
    for p in scenes {
        histogram!(m::INFERENCE_SECONDS, "model" => info.name.clone()).record(per_scene);
        histogram!(m::SCENE_PEDESTRIANS).record(p.tensors.n() as f64);
    }
    histogram!(m::BATCH_SCENES).record(scenes.len() as f64);
    results
}

fn engine_failed(model: &str, source: EngineError) -> PredictError {
    match source {
        EngineError::DeadlineExceeded { seconds } => PredictError::InferenceTimeout { model: model.to_string(), seconds },
        source => PredictError::Inference { model: model.to_string(), source },
    }
}

/// The scene's forecast from its rows of `pred` ([S, N, 12, 2]), which must all be finite.
fn answer(p: &Prepared, pred: &[f32]) -> Result<Forecast, PredictError> {
    if let Some(i) = pred.iter().position(|v| !v.is_finite()) {
        let model = p.model.info().name.clone();
        return Err(PredictError::Inference { model, source: EngineError::NonFiniteOutput { index: i } });
    }
    Ok(assemble(p, pred))
}

/// `pred` [1, S, N, 12, 2], relative to the scene origin, as the caller's forecast: positions moved back into the
/// caller's frame and rounded to 0.1 mm, with the per-step mean over the samples (of the unrounded positions).
fn assemble(p: &Prepared, pred: &[f32]) -> Forecast {
    let t = &p.tensors;
    let (n, s) = (t.n(), t.num_samples as usize);
    let [ox, oy] = t.origin;
    let at = |si: usize, i: usize, k: usize| {
        let base = ((si * n + i) * PRED_LEN + k) * 2;
        [ox + pred[base] as f64, oy + pred[base + 1] as f64]
    };
    let pedestrians = t
        .listed
        .iter()
        .map(|&i| {
            let mut sum = [[0.0f64; 2]; PRED_LEN];
            let samples: Vec<Track> = (0..s)
                .map(|si| {
                    std::array::from_fn(|k| {
                        let [x, y] = at(si, i, k);
                        sum[k][0] += x;
                        sum[k][1] += y;
                        [round_tenth_mm(x), round_tenth_mm(y)]
                    })
                })
                .collect();
            let mean = sum.map(|[x, y]| [round_tenth_mm(x / s as f64), round_tenth_mm(y / s as f64)]);
            PedestrianForecast { id: t.ped_ids[i].clone(), observed_steps: t.observed_steps[i], mean, samples }
        })
        .collect();
    let info = p.model.info();
    Forecast {
        model: info.name.clone(),
        model_version: info.version.clone(),
        dt: DT,
        t0: t.t0,
        horizon: contract::horizon(t.t0),
        num_samples: t.num_samples,
        seed: p.seed,
        pedestrians,
        skipped: t.skipped.clone(),
    }
}

/// Raw tensors of the contract (the Open Inference Protocol, `v2`) through the same admission, queue, running
/// budget, inference slots, deadline and metrics as scenes.
impl Predictor {
    /// `pred` [B, S, N, 12, 2] for raw contract inputs, with the model that computed it. The transport has checked
    /// the tensors' names, shapes and values (`v2::model_input`); here they are checked against the model (K),
    /// costed like B scenes (`Work::of_sizes`) against the same limits, and take B places in the queue.
    pub async fn infer_tensors(&self, model: Option<&str>, input: OwnedModelInput) -> Result<(ModelInfo, Vec<f32>), PredictError> {
        let model = self.registry().resolve(model)?.clone();
        let info = model.info().clone();
        if input.b == 0 || input.n == 0 || input.m == 0 || input.s == 0 {
            let reason = format!("B, N, M and S must be at least 1, got {}, {}, {}, {}", input.b, input.n, input.m, input.s);
            return Err(PredictError::InvalidTensor { input: "inputs".into(), reason });
        }
        if let Err(EngineError::InputSize { input: name, got, expected }) = input.as_input().check(info.noise_dim) {
            let reason = format!("has {got} values, its shape needs {expected} (noise's last axis K is {} for model {})", info.noise_dim, info.name);
            return Err(PredictError::InvalidTensor { input: name.into(), reason });
        }
        let limit = self.limits().max_batch_scenes;
        if input.b > limit {
            return Err(PredictError::TooManyScenes { count: input.b, limit });
        }
        let work = Work::of_sizes(input.b, input.n, input.m, input.s, info.uses_social, info.uses_vehicles);
        work.check(&info.name, self.limits())?;
        let _admitted = self.admit(input.b)?;
        let name = info.name.clone();
        let cost = self.budget_permits(work.pair_samples);
        let pred = self
            .run_admitted(cost, None, Spans::sized(&info.name, input.b * input.n, input.b * input.m, input.s, work.pair_samples), move |deadline, _| {
                let started = Instant::now();
                let pred = model.run_until(&input.as_input(), deadline).map_err(|source| engine_failed(&name, source))?;
                if let Some(i) = pred.iter().position(|v| !v.is_finite()) {
                    return Err(PredictError::Inference { model: name, source: EngineError::NonFiniteOutput { index: i } });
                }
                histogram!(m::INFERENCE_SECONDS, "model" => name).record(started.elapsed().as_secs_f64());
                Ok(pred)
            })
            .await?;
        Ok((info, pred))
    }
}

#[cfg(test)]
mod tests {
    //! The core on an engine of the test's own (constant velocity plus 1 cm per unit of noise), so that every
    //! number can be computed by hand and a run can be held at a gate. The real models and ONNX Runtime are
    //! tested through the server in tests/.

    use std::sync::atomic::{AtomicUsize, Ordering};
    use std::sync::{Condvar, Mutex};

    use super::*;
    use crate::contract::OBS_LEN;
    use crate::engine::{EngineError, ModelInfo};
    use crate::scene::{Agent, AgentId, Frame};

    #[derive(Default)]
    struct Gate {
        open: Mutex<bool>,
        changed: Condvar,
    }

    impl Gate {
        fn wait(&self) {
            let mut open = self.open.lock().unwrap();
            while !*open {
                open = self.changed.wait(open).unwrap();
            }
        }
        fn open(&self) {
            *self.open.lock().unwrap() = true;
            self.changed.notify_all();
        }
    }

    struct Walker {
        info: ModelInfo,
        gate: Option<Arc<Gate>>,
        entered: AtomicUsize,
        output_nan: bool,
        /// B of every run, in the order they started.
        batches: Mutex<Vec<usize>>,
        /// Threads of its parallel runner (1: none), and the runs it made.
        threads: usize,
        parallel_runs: AtomicUsize,
    }

    const K: usize = 4;

    fn walker(name: &str) -> Walker {
        let info = ModelInfo {
            name: name.into(),
            version: "0123456789ab".into(),
            description: "constant velocity, 1 cm per unit of noise".into(),
            uses_vehicles: false,
            uses_social: false,
            stochastic: true,
            obs_len: OBS_LEN,
            pred_len: PRED_LEN,
            dt: DT,
            trained_on: "nothing".into(),
            noise_dim: K,
            use_for: None,
        };
        Walker {
            info,
            gate: None,
            entered: AtomicUsize::new(0),
            output_nan: false,
            batches: Mutex::new(Vec::new()),
            threads: 1,
            parallel_runs: AtomicUsize::new(0),
        }
    }

    impl Engine for Walker {
        fn info(&self) -> &ModelInfo {
            &self.info
        }

        fn run_until(&self, x: &ModelInput, deadline: Option<Instant>) -> Result<Vec<f32>, EngineError> {
            x.check(K)?;
            if deadline.is_some_and(|d| d <= Instant::now()) {
                return Err(EngineError::DeadlineExceeded { seconds: 0.0 });
            }
            self.batches.lock().unwrap().push(x.b);
            self.entered.fetch_add(1, Ordering::SeqCst);
            if let Some(gate) = &self.gate {
                gate.wait();
            }
            let mut out = Vec::with_capacity(x.b * x.s * x.n * PRED_LEN * 2);
            for b in 0..x.b {
                for si in 0..x.s {
                    for i in 0..x.n {
                        let p = |k: usize, c: usize| x.ped_obs[((b * x.n + i) * OBS_LEN + k) * 2 + c];
                        let z = |c: usize| x.noise[((b * x.s + si) * x.n + i) * K + c];
                        for k in 1..=PRED_LEN {
                            for c in 0..2 {
                                let v = p(OBS_LEN - 1, c) - p(OBS_LEN - 2, c);
                                out.push(if self.output_nan { f32::NAN } else { p(OBS_LEN - 1, c) + v * k as f32 + 0.01 * z(c) });
                            }
                        }
                    }
                }
            }
            Ok(out)
        }

        fn parallelism(&self) -> usize {
            self.threads
        }

        fn run_parallel_until(&self, x: &ModelInput, deadline: Option<Instant>) -> Result<Vec<f32>, EngineError> {
            self.parallel_runs.fetch_add(1, Ordering::SeqCst);
            self.run_until(x, deadline)
        }
    }

    fn predictor(engine: Walker, config: PredictorConfig) -> (Predictor, Arc<Walker>) {
        let engine = Arc::new(engine);
        let registry = Registry::new(vec![engine.clone() as Arc<dyn Engine>], None).unwrap();
        (Predictor::new(registry, config), engine)
    }

    fn config(concurrency: usize, queue_capacity: usize, queue_timeout_ms: u64) -> PredictorConfig {
        PredictorConfig {
            limits: Limits::DEFAULT,
            concurrency,
            queue_capacity,
            queue_timeout: Duration::from_millis(queue_timeout_ms),
            inference_timeout: None,
            max_running_cost: u64::MAX,
            parallel_min_cost: 0,
            batching: BatchConfig::OFF,
        }
    }

    /// Pedestrian p walks +x at 1 m/s from (x0 + p, 50.00004) over 8 frames at 2.5 Hz ending at t = 100.
    fn scene(peds: usize, x0: f64, seed: u64, samples: i64) -> PredictRequest {
        let frames = (0..OBS_LEN)
            .map(|k| {
                let t = 100.0 - DT * (OBS_LEN - 1 - k) as f64;
                let agents =
                    (0..peds).map(|p| Agent { id: AgentId::Int(p as i64), kind: "pedestrian".into(), x: x0 + p as f64 + t - 100.0, y: 50.00004 }).collect();
                Frame { t, agents }
            })
            .collect();
        PredictRequest { model: None, num_samples: Some(samples), seed: Some(seed), frames }
    }

    #[test]
    fn forecasts_are_the_engine_output_in_the_callers_frame_rounded_with_their_mean() {
        let (p, _) = predictor(walker("walker"), config(1, 0, 100));
        let f = p.predict_blocking(&scene(2, 1000.0, 3, 5)).unwrap();
        assert_eq!((f.model.as_str(), f.model_version.as_str(), f.num_samples, f.seed, f.t0), ("walker", "0123456789ab", 5, 3, 100.0));
        assert_eq!(f.horizon, (1..=12).map(|k| ((100.0 + 0.4 * k as f64) * 1e6).round() / 1e6).collect::<Vec<_>>());
        let noise = sampling::noise(3, 5, 2, K);
        for (i, ped) in f.pedestrians.iter().enumerate() {
            assert_eq!((ped.id.clone(), ped.observed_steps, ped.samples.len()), (AgentId::Int(i as i64), 8, 5));
            for (si, sample) in ped.samples.iter().enumerate() {
                let z = |c: usize| noise[(si * 2 + i) * K + c] as f64;
                for (k, [x, y]) in sample.iter().enumerate() {
                    // 0.4 m per step; y = 50.00004 is 50.0000 at 0.1 mm
                    let want_x = 1000.0 + i as f64 + 0.4 * (k + 1) as f64 + 0.01 * z(0);
                    let want_y = 50.00004 + 0.01 * z(1);
                    assert!((x - want_x).abs() < 2e-4 && (y - want_y).abs() < 2e-4, "{x},{y} vs {want_x},{want_y}");
                    assert_eq!(*x, round_tenth_mm(*x));
                    assert_eq!(*y, round_tenth_mm(*y));
                }
            }
            for k in 0..PRED_LEN {
                let mean_x = ped.samples.iter().map(|s| s[k][0]).sum::<f64>() / 5.0;
                assert!((ped.mean[k][0] - mean_x).abs() <= 1e-4, "step {k}: {} vs {mean_x}", ped.mean[k][0]);
            }
        }
    }

    #[test]
    fn the_seed_decides_the_samples() {
        let (p, _) = predictor(walker("walker"), config(1, 0, 100));
        let a = p.predict_blocking(&scene(3, 0.0, 11, 20)).unwrap();
        assert_eq!(a, p.predict_blocking(&scene(3, 0.0, 11, 20)).unwrap());
        let b = p.predict_blocking(&scene(3, 0.0, 12, 20)).unwrap();
        assert_ne!(a.pedestrians[0].samples, b.pedestrians[0].samples);
        let fresh = p.predict_blocking(&PredictRequest { seed: None, ..scene(3, 0.0, 0, 20) }).unwrap();
        assert!(fresh.seed < 1 << 53);
    }

    #[test]
    fn a_scene_with_nobody_to_predict_is_answered_without_inference() {
        let (p, engine) = predictor(walker("walker"), config(1, 0, 100));
        let f = p.predict_blocking(&scene(0, 0.0, 1, 20)).unwrap();
        assert!(f.pedestrians.is_empty() && f.skipped.is_empty());
        assert_eq!(engine.entered.load(Ordering::SeqCst), 0);
    }

    #[test]
    fn unknown_models_and_bad_outputs_are_errors() {
        let (p, _) = predictor(Walker { output_nan: true, ..walker("nan") }, config(1, 0, 100));
        let e = p.predict_blocking(&PredictRequest { model: Some("nope".into()), ..scene(1, 0.0, 1, 2) }).unwrap_err();
        assert_eq!(e.code(), "unknown_model");
        assert!(e.to_string().contains("loaded models: nan"), "{e}");
        let e = p.predict_blocking(&scene(1, 0.0, 1, 2)).unwrap_err();
        assert_eq!(e.code(), "inference_failed");
        assert!(e.to_string().contains("non-finite"), "{e}");
    }

    async fn until(what: impl Fn() -> bool) {
        let deadline = Instant::now() + Duration::from_secs(5);
        while !what() {
            assert!(Instant::now() < deadline, "timed out waiting");
            tokio::time::sleep(Duration::from_millis(2)).await;
        }
    }

    /// A predictor whose one inference slot is held by a request parked at the gate.
    async fn busy(
        queue_capacity: usize,
        queue_timeout_ms: u64,
    ) -> (Predictor, Arc<Walker>, Arc<Gate>, tokio::task::JoinHandle<Result<Forecast, PredictError>>) {
        busy_with(config(1, queue_capacity, queue_timeout_ms)).await
    }

    async fn busy_with(config: PredictorConfig) -> (Predictor, Arc<Walker>, Arc<Gate>, tokio::task::JoinHandle<Result<Forecast, PredictError>>) {
        let gate = Arc::new(Gate::default());
        let (p, engine) = predictor(Walker { gate: Some(gate.clone()), ..walker("walker") }, config);
        let running = tokio::spawn({
            let p = p.clone();
            async move { p.predict(scene(1, 0.0, 1, 2)).await }
        });
        until(|| engine.entered.load(Ordering::SeqCst) == 1).await;
        (p, engine, gate, running)
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_full_queue_refuses_at_once_and_the_queued_run_later() {
        let (p, _, gate, running) = busy(1, 5_000).await;
        let queued = tokio::spawn({
            let p = p.clone();
            async move { p.predict(scene(2, 0.0, 2, 2)).await }
        });
        until(|| p.inner.admission.available_permits() == 0).await;
        let started = Instant::now();
        let e = p.predict(scene(1, 0.0, 3, 2)).await.unwrap_err();
        assert_eq!((e.code(), e.retry_after()), ("overloaded", Some(1)));
        assert!(e.to_string().contains("queue full"), "{e}");
        assert!(started.elapsed() < Duration::from_secs(1), "refused at once");
        gate.open();
        assert_eq!(running.await.unwrap().unwrap().pedestrians.len(), 1);
        assert_eq!(queued.await.unwrap().unwrap().pedestrians.len(), 2);
        assert_eq!(p.inner.admission.available_permits(), 2);
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_queued_request_gives_up_after_the_queue_timeout() {
        let (p, _, gate, running) = busy(4, 50).await;
        let started = Instant::now();
        let e = p.predict(scene(1, 0.0, 2, 2)).await.unwrap_err();
        assert!(started.elapsed() >= Duration::from_millis(50));
        assert_eq!(e.code(), "overloaded");
        assert!(e.to_string().contains("queue wait timed out"), "{e}");
        gate.open();
        running.await.unwrap().unwrap();
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_caller_that_goes_away_frees_its_place_in_the_queue() {
        let (p, engine, gate, running) = busy(1, 5_000).await;
        let abandoned = tokio::spawn({
            let p = p.clone();
            async move { p.predict(scene(1, 0.0, 2, 2)).await }
        });
        until(|| p.inner.admission.available_permits() == 0).await;
        abandoned.abort();
        until(|| p.inner.admission.available_permits() == 1).await;
        let next = tokio::spawn({
            let p = p.clone();
            async move { p.predict(scene(3, 0.0, 3, 2)).await }
        });
        gate.open();
        running.await.unwrap().unwrap();
        assert_eq!(next.await.unwrap().unwrap().pedestrians.len(), 3);
        // the abandoned scene never reached the engine
        assert_eq!(engine.entered.load(Ordering::SeqCst), 2);
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_batch_answers_in_order_and_one_bad_scene_fails_only_itself() {
        let (p, _) = predictor(walker("walker"), config(2, 8, 1_000));
        let mut no_history = scene(1, 0.0, 1, 2);
        no_history.frames.drain(..4);
        let scenes = vec![
            Ok(scene(1, 0.0, 1, 2)),
            Err(PredictError::InvalidRequest { path: "frames".into(), reason: "missing".into() }),
            Ok(no_history),
            Ok(scene(3, 0.0, 4, 2)),
            Ok(scene(2, 0.0, 5, 2)),
        ];
        let results = p.predict_batch(scenes).await.unwrap();
        let shape: Vec<Result<usize, &str>> = results.iter().map(|r| r.as_ref().map(|f| f.pedestrians.len()).map_err(|e| e.code())).collect();
        assert_eq!(shape, vec![Ok(1), Err("invalid_request"), Err("insufficient_history"), Ok(3), Ok(2)]);
        assert_eq!(results[3].as_ref().unwrap(), &p.predict_blocking(&scene(3, 0.0, 4, 2)).unwrap());
        let too_many = (0..65).map(|_| Ok(scene(1, 0.0, 1, 2))).collect();
        assert_eq!(p.predict_batch(too_many).await.unwrap_err().code(), "too_many_scenes");
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn every_scene_of_a_batch_takes_a_place_and_a_dropped_batch_gives_them_back() {
        let (p, engine, gate, running) = busy(3, 5_000).await;
        // 4 places: one is running, a batch of 4 does not fit
        let four = (0..4).map(|i| Ok(scene(1, 0.0, i, 2))).collect();
        let e = p.predict_batch(four).await.unwrap_err();
        assert!(e.code() == "overloaded" && e.to_string().contains("queue full"), "{e}");
        let batch = tokio::spawn({
            let p = p.clone();
            async move { p.predict_batch((0..3).map(|i| Ok(scene(1, 0.0, i, 2))).collect()).await }
        });
        until(|| p.inner.admission.available_permits() == 0).await;
        assert_eq!(p.predict(scene(1, 0.0, 9, 2)).await.unwrap_err().code(), "overloaded");
        batch.abort();
        until(|| p.inner.admission.available_permits() == 3).await;
        gate.open();
        running.await.unwrap().unwrap();
        assert_eq!(engine.entered.load(Ordering::SeqCst), 1, "no scene of the dropped batch ran");
        let huge = (0..5).map(|i| Ok(scene(1, 0.0, i, 2))).collect();
        assert!(p.predict_batch(huge).await.unwrap_err().to_string().contains("split it"));
    }

    fn batching(max_scenes: usize, queue_timeout_ms: u64) -> PredictorConfig {
        PredictorConfig { batching: BatchConfig { max_scenes, ..BatchConfig::DEFAULT }, ..config(1, 16, queue_timeout_ms) }
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn scenes_waiting_for_a_slot_run_as_one_batch_and_answer_as_they_do_alone() {
        let (p, engine, gate, running) = busy_with(batching(3, 5_000)).await;
        let spawn = |req: PredictRequest| {
            let p = p.clone();
            tokio::spawn(async move { p.predict(req).await })
        };
        // three of one kind (one beyond max_scenes), one with other samples
        let same = [scene(2, 0.0, 21, 4), scene(5, 10.0, 22, 4), scene(1, -3.0, 23, 4), scene(3, 0.0, 24, 4)];
        let other = scene(2, 0.0, 25, 7);
        let mut waiting = Vec::new();
        for req in same.iter().chain([&other]) {
            waiting.push(spawn(req.clone()));
            let listed = waiting.len();
            until(|| p.inner.waiting.len() == listed).await;
        }
        gate.open();
        running.await.unwrap().unwrap();
        let (alone, _) = predictor(walker("walker"), config(1, 0, 100));
        for (task, req) in waiting.into_iter().zip(same.iter().chain([&other])) {
            let mut want = alone.predict_blocking(req).unwrap();
            want.model_version = "0123456789ab".into();
            assert_eq!(task.await.unwrap().unwrap(), want);
        }
        let mut batches = engine.batches.lock().unwrap().clone();
        assert_eq!(batches.remove(0), 1, "the run that held the slot");
        batches.sort();
        assert_eq!(batches, vec![1, 1, 3], "3 of a kind in one run; the 4th and the other S alone");
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_listed_scene_whose_caller_went_away_never_runs_and_a_listed_one_times_out() {
        let (p, engine, gate, running) = busy_with(batching(8, 300)).await;
        let abandoned = tokio::spawn({
            let p = p.clone();
            async move { p.predict(scene(1, 0.0, 2, 2)).await }
        });
        until(|| p.inner.waiting.len() == 1).await;
        abandoned.abort();
        until(|| p.inner.waiting.is_empty()).await;
        let started = Instant::now();
        let e = p.predict(scene(1, 0.0, 3, 2)).await.unwrap_err();
        assert!(started.elapsed() >= Duration::from_millis(300));
        assert!(e.to_string().contains("queue wait timed out"), "{e}");
        assert!(p.inner.waiting.is_empty());
        let next = tokio::spawn({
            let p = p.clone();
            async move { p.predict(scene(2, 0.0, 4, 2)).await }
        });
        until(|| p.inner.waiting.len() == 1).await;
        gate.open();
        running.await.unwrap().unwrap();
        assert_eq!(next.await.unwrap().unwrap().pedestrians.len(), 2);
        assert_eq!(*engine.batches.lock().unwrap(), vec![1, 1], "neither the abandoned nor the timed-out scene ran");
    }

    #[test]
    fn a_blocking_batch_equals_its_scenes_run_alone() {
        let (p, engine) = predictor(walker("walker"), config(1, 0, 100));
        let reqs = [scene(4, 0.0, 1, 6), scene(1, 7.0, 2, 6), scene(9, -2.0, 3, 6)];
        let batched = p.predict_blocking_batched(&reqs);
        assert_eq!(*engine.batches.lock().unwrap(), vec![3]);
        for (got, req) in batched.into_iter().zip(&reqs) {
            assert_eq!(got.unwrap(), p.predict_blocking(req).unwrap());
        }
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_large_scene_runs_on_all_cores_only_when_they_are_idle() {
        let gate = Arc::new(Gate::default());
        let (p, engine) = predictor(Walker { threads: 2, gate: Some(gate.clone()), ..walker("walker") }, config_with_min_cost(20));
        gate.open();
        // 5 pedestrians × 2 samples = 10 pair-samples (a model without interactions): below the threshold
        p.predict(scene(5, 0.0, 1, 2)).await.unwrap();
        assert_eq!(engine.parallel_runs.load(Ordering::SeqCst), 0);
        let large = p.predict(scene(10, 0.0, 1, 2)).await.unwrap();
        assert_eq!(engine.parallel_runs.load(Ordering::SeqCst), 1);
        assert_eq!(large, p.predict_blocking(&scene(10, 0.0, 1, 2)).unwrap(), "the same answer on one thread");
        // with one scene running, the other core is not idle
        let gate = Arc::new(Gate::default());
        let (p, engine) = predictor(Walker { threads: 2, gate: Some(gate.clone()), ..walker("walker") }, config_with_min_cost(20));
        let running = tokio::spawn({
            let p = p.clone();
            async move { p.predict(scene(1, 0.0, 1, 2)).await }
        });
        until(|| engine.entered.load(Ordering::SeqCst) == 1).await;
        let large = tokio::spawn({
            let p = p.clone();
            async move { p.predict(scene(10, 0.0, 1, 2)).await }
        });
        until(|| engine.entered.load(Ordering::SeqCst) == 2).await;
        gate.open();
        running.await.unwrap().unwrap();
        large.await.unwrap().unwrap();
        assert_eq!(engine.parallel_runs.load(Ordering::SeqCst), 0);
    }

    fn config_with_min_cost(min_cost: u64) -> PredictorConfig {
        PredictorConfig { parallel_min_cost: min_cost, ..config(2, 4, 5_000) }
    }
}
