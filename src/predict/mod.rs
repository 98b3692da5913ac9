//! The transport-independent core: a scene request in, a forecast out. Validation, admission, queueing, noise,
//! inference and the assembly of forecasts live here; the REST and gRPC adapters only translate.
//!
//! A transport admits each request once (`Predictor::admit`: a request place, or `Overloaded` at once) and asks
//! the core through the `Admitted` it gets. A scene is validated first, so that a scene that breaks a rule is
//! answered without taking capacity; then it waits in the queue for the running budget and an inference slot
//! (`schedule`, every gate in one place). With batching off each scene runs alone (B = 1), so that its bytes do
//! not depend on which other scenes happen to share a run; with it on (`batch`), a scene that gets a slot takes
//! the waiting scenes of the same model and S into its run. `infer` runs a scene and assembles its forecast;
//! `tensors` checks the raw tensors of the Open Inference Protocol, which share every gate with scenes.

mod alternatives;
pub mod batch;
mod config;
pub mod exactness;
mod infer;
pub mod online;
mod schedule;
pub mod session;
pub(crate) mod tensors;
mod vehicles;

use std::sync::{Arc, Mutex, RwLock};
use std::time::Instant;

use metrics::histogram;

pub use alternatives::PreparedAlternatives;
pub use config::PredictorConfig;
pub use schedule::RequestPlace;
pub use session::{SeedPolicy, Session, SessionLimits, SessionOptions};

use crate::engine::registry::{Registry, ReloadStatus};
use crate::engine::{Engine, EngineError, ModelInfo, OwnedModelInput};
use crate::error::PredictError;
use crate::metrics as m;
use crate::sampling;
use crate::scene::{Forecast, PredictRequest};
use crate::validate::{self, Checked, Costing, Limits, Work};
use batch::{Candidate, Waiting};
use infer::{engine_failed, finite, infer, record, Prepared};
use schedule::{Schedule, Spans};

#[derive(Clone)]
pub struct Predictor {
    inner: Arc<Inner>,
}

struct Inner {
    /// Replaced whole by a reload; a request holds the model it resolved until it is answered.
    registry: RwLock<Arc<Registry>>,
    last_reload: Mutex<Option<ReloadStatus>>,
    /// Every gate, and the configuration (`Schedule::config`).
    schedule: Schedule,
    /// Scenes waiting for a slot that a leading scene may take into its run (batching on only).
    waiting: Waiting<Candidate>,
    sessions: session::SessionCap,
}

/// A request the core has admitted: what a transport asks through, once it has parsed the request. Its place is
/// given back when this is dropped, so a transport holds it until the answer is sent.
pub struct Admitted {
    predictor: Predictor,
    _place: RequestPlace,
}

impl Predictor {
    pub fn new(registry: Registry, config: PredictorConfig) -> Self {
        let sessions = session::SessionCap::new(config.sessions.max_sessions);
        let inner = Inner {
            registry: RwLock::new(Arc::new(registry)),
            last_reload: Mutex::new(None),
            schedule: Schedule::new(config),
            waiting: Waiting::default(),
            sessions,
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
        &self.inner.schedule.config().limits
    }

    /// The one admission of a request, for every transport: a request place, or `Overloaded` at once when all
    /// are taken. Probes and metrics take none: an overloaded server must still say so.
    pub fn admit(&self) -> Result<Admitted, PredictError> {
        Ok(Admitted { predictor: self.clone(), _place: self.inner.schedule.admit()? })
    }

    /// A session (`session`): its options checked as a `Predict`'s would be (the model named is loaded, the samples
    /// and output options in range), under the sessions-per-process cap. Its forecasts are admitted one by one.
    /// A session that names no model gets the joint default (a simulation reads sample s of every pedestrian as
    /// one world), else the default; its options then name it.
    pub fn open_session(&self, mut options: SessionOptions) -> Result<Session, PredictError> {
        let model = self.registry().resolve_joint(options.model.as_deref())?.info().name.clone();
        options.model.get_or_insert(model);
        let config = self.inner.schedule.config();
        Session::open(&self.inner.sessions, options, config.sessions.clone(), config.limits.clone(), Instant::now())
    }

    /// `admit`, then `Admitted::predict` (the core's tests; a transport admits once and asks through `Admitted`).
    #[cfg(test)]
    pub async fn predict(&self, req: PredictRequest) -> Result<Forecast, PredictError> {
        self.admit()?.predict(req).await
    }

    /// `admit`, then `Admitted::predict_batch` (the core's tests).
    #[cfg(test)]
    pub async fn predict_batch(&self, scenes: Vec<Result<PredictRequest, PredictError>>) -> Result<Vec<Result<Forecast, PredictError>>, PredictError> {
        self.admit()?.predict_batch(scenes).await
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
            true => batch::infer_batch(&ok, None, false).into_iter(),
            false => ok.iter().map(|p| infer(p, None, false)).collect::<Vec<_>>().into_iter(),
        };
        prepared.into_iter().map(|p| p.and_then(|_| runs.next().expect("one result per scene"))).collect()
    }

    /// Validation of a large scene (up to 600 frames of 2,000 agents) takes milliseconds: those run on the
    /// blocking pool so that they do not stall the other requests of an async worker.
    async fn prepare_async(&self, req: PredictRequest) -> Result<Prepared, PredictError> {
        self.validated(req, |p, req| p.prepare(req)).await
    }

    /// `validate` of `req`, inline for a small scene and on the blocking pool for a large one.
    async fn validated<T: Send + 'static>(
        &self,
        req: PredictRequest,
        validate: fn(&Predictor, &PredictRequest) -> Result<T, PredictError>,
    ) -> Result<T, PredictError> {
        const INLINE_MAX_AGENTS: usize = 4096;
        if req.frames.iter().map(|f| f.agents.len()).sum::<usize>() <= INLINE_MAX_AGENTS {
            return validate(self, &req);
        }
        let this = self.clone();
        tokio::task::spawn_blocking(move || validate(&this, &req))
            .await
            .unwrap_or_else(|e| Err(PredictError::Internal { message: format!("validation task failed: {e}") }))
    }

    fn prepare(&self, req: &PredictRequest) -> Result<Prepared, PredictError> {
        self.prepare_checked(req, Checked::No)
    }

    fn prepare_checked(&self, req: &PredictRequest, checked: Checked) -> Result<Prepared, PredictError> {
        let registry = self.registry();
        let model = registry.resolve(req.model.as_deref())?.clone();
        let started = Instant::now();
        let tensors = validate::scene_tensors(req, self.limits(), checked)?;
        let cost = |model: &Arc<dyn Engine>| {
            let info = model.info();
            let costing = Costing { model: &info.name, with: info.interactions(), neighbourhood_models: &|| registry.neighbourhood_models() };
            validate::cost(&tensors, self.limits(), Some(&costing)).map(|work| work.expect("costed"))
        };
        // A crowd that names no model goes to the crowd model (`Registry::with_crowd`): above its pedestrian count,
        // or where the default may not take it at all.
        let crowd = registry.crowd().filter(|_| req.model.is_none());
        let (model, work, routed_from) = match (cost(&model), crowd) {
            (Ok(_), Some((crowd, above))) if tensors.n() > above => (crowd.clone(), cost(crowd)?, Some(model.info().name.clone())),
            (Ok(work), _) => (model, work, None),
            (Err(PredictError::TooManyPairs { .. } | PredictError::SceneTooCostly { .. }), Some((crowd, _))) => {
                (crowd.clone(), cost(crowd)?, Some(model.info().name.clone()))
            }
            (Err(e), _) => return Err(e),
        };
        if let Some(from) = &routed_from {
            tracing::info!(from = %from, to = %model.info().name, pedestrians = tensors.n(), "a crowd that names no model goes to the crowd model");
        }
        histogram!(m::VALIDATION_SECONDS).record(started.elapsed().as_secs_f64());
        let seed = req.seed.unwrap_or_else(sampling::fresh_seed);
        Ok(Prepared { model, tensors, seed, work, routed_from })
    }

    /// Waits for the scene's share of the running budget and an inference slot, then infers on the blocking pool
    /// under the inference deadline. Dropping the future while it waits gives the place in the queue back at once.
    async fn queue_and_infer(&self, p: Prepared) -> Result<Forecast, PredictError> {
        let schedule = &self.inner.schedule;
        let batching = schedule.config().batching;
        let max_scenes = batching.max_scenes_for(p.model.info());
        if max_scenes > 1 && p.tensors.n() > 0 {
            return batch::queue_and_infer(&self.inner.waiting, schedule, batch::BatchConfig { max_scenes, ..batching }, p).await;
        }
        let (cost, scene, spans) = (schedule.cost_permits(p.work.pair_samples), Some((p.work.pair_samples, p.model.clone())), p.spans());
        schedule.run_admitted(cost, scene, spans, move |deadline, parallel| infer(&p, deadline, parallel)).await
    }
}

/// A scene validated into tensors for its model (`Predictor::prepare_scene`), waiting to be admitted.
pub struct PreparedScene(Prepared);

impl Predictor {
    /// What `Admitted::predict` does first, on a borrowed request whose frames each passed
    /// `validate::check_frame` in order as they arrived: a session validates the frames it holds without copying
    /// or checking them again, then admits the forecast (`Admitted::predict_prepared`).
    pub fn prepare_scene(&self, req: &PredictRequest) -> Result<PreparedScene, PredictError> {
        self.prepare_checked(req, Checked::EachFrame).map(PreparedScene)
    }
}

impl Admitted {
    pub async fn predict(&self, req: PredictRequest) -> Result<Forecast, PredictError> {
        if req.alternatives.is_some() {
            return self.predict_alternatives(req).await;
        }
        let prepared = self.predictor.prepare_async(req).await?;
        self.predict_prepared(PreparedScene(prepared)).await
    }

    /// The rest of `predict`: the queue and the inference.
    pub async fn predict_prepared(&self, prepared: PreparedScene) -> Result<Forecast, PredictError> {
        let p = &self.predictor;
        let _queued = p.inner.schedule.queue(1)?;
        p.queue_and_infer(prepared.0).await
    }

    /// Scenes in, results in the same order out; one bad scene fails only itself. The batch as a whole fails
    /// only when it is too large or the server cannot queue it. Every valid scene takes its own place in the queue
    /// (all or none), and the scenes wait in this future: when the caller goes away, those not yet running are
    /// dropped with it.
    pub async fn predict_batch(&self, scenes: Vec<Result<PredictRequest, PredictError>>) -> Result<Vec<Result<Forecast, PredictError>>, PredictError> {
        let p = &self.predictor;
        let limit = p.limits().max_batch_scenes;
        if scenes.len() > limit {
            return Err(PredictError::TooManyScenes { count: scenes.len(), limit });
        }
        let mut prepared: Vec<Result<Prepared, PredictError>> = Vec::with_capacity(scenes.len());
        for scene in scenes {
            prepared.push(match scene {
                Ok(req) => p.prepare_async(req).await,
                Err(e) => Err(e),
            });
        }
        let _queued = p.inner.schedule.queue(prepared.iter().filter(|p| p.is_ok()).count())?;
        let runs = prepared.into_iter().map(|prepared| async move {
            match prepared {
                Ok(prepared) => p.queue_and_infer(prepared).await,
                Err(e) => Err(e),
            }
        });
        Ok(futures_util::future::join_all(runs).await)
    }

    /// `pred` [B, S, N, 12, 2] for raw contract inputs (the Open Inference Protocol), with the model that computed
    /// it, through the same queue, running budget, inference slots, deadline and metrics as scenes. The transport
    /// has checked the tensors' names, shapes and values (`tensors::model_input`); here they are checked against
    /// the model (K), costed like B scenes (`Work::of_sizes`) against the same limits, and take B places in the
    /// queue.
    pub async fn infer_tensors(&self, model: Option<&str>, input: OwnedModelInput) -> Result<(ModelInfo, Vec<f32>), PredictError> {
        let p = &self.predictor;
        let model = p.registry().resolve(model)?.clone();
        let info = model.info().clone();
        if input.b == 0 || input.n == 0 || input.m == 0 || input.s == 0 {
            let reason = format!("B, N, M and S must be at least 1, got {}, {}, {}, {}", input.b, input.n, input.m, input.s);
            return Err(PredictError::InvalidTensor { input: "inputs".into(), reason });
        }
        if let Err(EngineError::InputSize { input: name, got, expected }) = input.as_input().check(info.noise_dim) {
            let reason = format!("has {got} values, its shape needs {expected} (noise's last axis K is {} for model {})", info.noise_dim, info.name);
            return Err(PredictError::InvalidTensor { input: name.into(), reason });
        }
        let limit = p.limits().max_batch_scenes;
        if input.b > limit {
            return Err(PredictError::TooManyScenes { count: input.b, limit });
        }
        let work = Work::of_sizes(input.b, input.n, input.m, input.s, info.interactions());
        work.check(&info.name, p.limits(), || p.registry().neighbourhood_models())?;
        let schedule = &p.inner.schedule;
        let _queued = schedule.queue(input.b)?;
        let name = info.name.clone();
        let cost = schedule.cost_permits(work.pair_samples);
        let spans =
            Spans { model: info.name.clone(), pedestrians: input.b * input.n, vehicles: input.b * input.m, samples: input.s, pair_samples: work.pair_samples };
        let pred = schedule
            .run_admitted(cost, None, spans, move |deadline, _| {
                let started = Instant::now();
                let pred = model.run_until(&input.as_input(), deadline).map_err(|source| engine_failed(&name, source))?;
                finite(&name, &pred)?;
                record(&name, started.elapsed().as_secs_f64(), []);
                Ok(pred)
            })
            .await?;
        Ok((info, pred))
    }
}

// Alternatives in one call (`alternatives`): a request's own scene and one per path, with one seed, as one batch.
impl Predictor {
    /// Every scene of a request with alternatives, validated (`checked` as `prepare_checked` takes it), with one
    /// seed: the request's, else one drawn for all.
    fn prepare_alternatives(&self, req: &PredictRequest, checked: Checked) -> Result<PreparedAlternatives, PredictError> {
        // One copy of the request (a session lends its held frames): the paths' scenes take turns in it.
        let seed = req.seed.unwrap_or_else(sampling::fresh_seed);
        let mut scene = PredictRequest { seed: Some(seed), ..req.clone() };
        let own = self.prepare_checked(&scene, checked)?;
        let uses_plans = own.model.info().uses_plans;
        let mut scenes = vec![own];
        scene.alternatives = None;
        for plans in alternatives::plans_per_path(req) {
            scene.plans = plans;
            scenes.push(self.prepare_checked(&scene, checked)?);
        }
        Ok(PreparedAlternatives { scenes, uses_plans })
    }

    /// `prepare_alternatives` for a session's held frames, each checked as it arrived.
    pub fn prepare_scene_alternatives(&self, req: &PredictRequest) -> Result<PreparedAlternatives, PredictError> {
        self.prepare_alternatives(req, Checked::EachFrame)
    }
}

impl Admitted {
    async fn predict_alternatives(&self, req: PredictRequest) -> Result<Forecast, PredictError> {
        let prepared = self.predictor.validated(req, |p, req| p.prepare_alternatives(req, Checked::No)).await?;
        self.predict_prepared_alternatives(prepared).await
    }

    /// The scenes of a request with alternatives through the queue (all or none, as a batch's), then the answer.
    pub async fn predict_prepared_alternatives(&self, prepared: PreparedAlternatives) -> Result<Forecast, PredictError> {
        let p = &self.predictor;
        let limit = p.limits().max_batch_scenes;
        if prepared.scenes.len() > limit {
            return Err(PredictError::TooManyScenes { count: prepared.scenes.len(), limit });
        }
        let _queued = p.inner.schedule.queue(prepared.scenes.len())?;
        let answers = futures_util::future::join_all(prepared.scenes.into_iter().map(|scene| p.queue_and_infer(scene))).await;
        alternatives::answer(answers, prepared.uses_plans)
    }
}

#[cfg(test)]
mod tests {
    //! The core on an engine of the test's own (constant velocity plus 1 cm per unit of noise), so that every
    //! number can be computed by hand and a run can be held at a gate. The real models and ONNX Runtime are
    //! tested through the server in tests/.

    use std::sync::atomic::{AtomicUsize, Ordering};
    use std::sync::{Condvar, Mutex};

    use std::time::Duration;

    use super::*;
    use crate::contract::round_tenth_mm;
    use crate::contract::{DT, OBS_LEN, PRED_LEN};
    use crate::engine::{Engine, EngineError, ModelInfo, ModelInput};
    use crate::predict::batch::BatchConfig;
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
            mode_temperature: 1.0,
            mode_distance_weight: 0.0,
            conflict_calibration: None,
            gaussian_scale: None,
            checked_on_val: None,
            scene_noise_dim: 0,
            neighbours: 0,
            vehicle_neighbours: 0,
            uses_plans: false,
            neighbour_input: false,
            batch_exact: false,
            joint: false,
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
            max_in_flight: PredictorConfig::DEFAULT_MAX_IN_FLIGHT,
            concurrency,
            queue_capacity,
            queue_timeout: Duration::from_millis(queue_timeout_ms),
            inference_timeout: None,
            max_running_cost: u64::MAX,
            parallel_min_cost: 0,
            batching: BatchConfig::OFF,
            sessions: SessionLimits::DEFAULT,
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
        PredictRequest { model: None, num_samples: Some(samples), seed: Some(seed), frames, output: None, plans: Vec::new(), alternatives: None }
    }

    #[test]
    fn forecasts_are_the_engine_output_in_the_callers_frame_rounded_with_their_mean() {
        let (p, _) = predictor(walker("walker"), config(1, 0, 100));
        let f = p.predict_blocking(&scene(2, 1000.0, 3, 5)).unwrap();
        assert_eq!((f.model.as_str(), f.model_version.as_str(), f.num_samples, f.seed, f.t0), ("walker", "0123456789ab", 5, 3, 100.0));
        assert_eq!(f.horizon, (1..=12).map(|k| ((100.0 + 0.4 * k as f64) * 1e6).round() / 1e6).collect::<Vec<_>>());
        let noise = sampling::noise(3, 5, 2, K, 0);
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
        until(|| p.inner.schedule.queue_places_free() == 0).await;
        let started = Instant::now();
        let e = p.predict(scene(1, 0.0, 3, 2)).await.unwrap_err();
        assert_eq!((e.code(), e.retry_after()), ("overloaded", Some(1)));
        assert!(e.to_string().contains("queue full"), "{e}");
        assert!(started.elapsed() < Duration::from_secs(1), "refused at once");
        gate.open();
        assert_eq!(running.await.unwrap().unwrap().pedestrians.len(), 1);
        assert_eq!(queued.await.unwrap().unwrap().pedestrians.len(), 2);
        assert_eq!(p.inner.schedule.queue_places_free(), 2);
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
        until(|| p.inner.schedule.queue_places_free() == 0).await;
        abandoned.abort();
        until(|| p.inner.schedule.queue_places_free() == 1).await;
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
        until(|| p.inner.schedule.queue_places_free() == 0).await;
        assert_eq!(p.predict(scene(1, 0.0, 9, 2)).await.unwrap_err().code(), "overloaded");
        batch.abort();
        until(|| p.inner.schedule.queue_places_free() == 3).await;
        gate.open();
        running.await.unwrap().unwrap();
        assert_eq!(engine.entered.load(Ordering::SeqCst), 1, "no scene of the dropped batch ran");
        let huge = (0..5).map(|i| Ok(scene(1, 0.0, i, 2))).collect();
        assert!(p.predict_batch(huge).await.unwrap_err().to_string().contains("split it"));
    }

    fn batching(max_scenes: usize, queue_timeout_ms: u64) -> PredictorConfig {
        PredictorConfig { batching: BatchConfig { max_scenes, ..BatchConfig::OFF }, ..config(1, 16, queue_timeout_ms) }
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
