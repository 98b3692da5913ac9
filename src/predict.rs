//! The transport-independent core: a scene request in, a forecast out. Admission control, validation, noise,
//! inference and the assembly of forecasts live here; HTTP (and gRPC later) only translate.
//!
//! Overload never hangs and never queues without bound: a request first takes an admission slot (at most
//! `concurrency + queue_capacity` of them; none free → `Overloaded` at once), then waits at most `queue_timeout`
//! for one of `concurrency` inference slots. Each scene runs alone (B = 1) so that its bytes do not depend on
//! which other scenes happen to share a batch.

use std::sync::Arc;
use std::time::{Duration, Instant};

use metrics::{counter, gauge, histogram};
use tokio::sync::{OwnedSemaphorePermit, Semaphore};

use crate::error::PredictError;
use crate::metrics as m;
use crate::model::{Model, ModelInput, Registry};
use crate::sampling;
use crate::scene::{Forecast, PedestrianForecast, PredictRequest};
use crate::validate::{self, Limits, SceneTensors, DT, PRED_LEN};

#[derive(Debug, Clone)]
pub struct PredictorConfig {
    pub limits: Limits,
    /// Inferences at once; one per core keeps every core busy without oversubscribing.
    pub concurrency: usize,
    /// Requests admitted beyond those running.
    pub queue_capacity: usize,
    pub queue_timeout: Duration,
}

impl Default for PredictorConfig {
    fn default() -> Self {
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        Self { limits: Limits::default(), concurrency: cores, queue_capacity: 64, queue_timeout: Duration::from_secs(2) }
    }
}

#[derive(Clone)]
pub struct Predictor {
    inner: Arc<Inner>,
}

struct Inner {
    registry: Registry,
    config: PredictorConfig,
    admission: Arc<Semaphore>,
    slots: Arc<Semaphore>,
}

/// A scene that passed validation, with the model and seed it will run with.
struct Prepared {
    model: Arc<Model>,
    tensors: SceneTensors,
    seed: u64,
}

impl Predictor {
    pub fn new(registry: Registry, config: PredictorConfig) -> Self {
        let concurrency = config.concurrency.max(1);
        let inner = Inner {
            registry,
            admission: Arc::new(Semaphore::new(concurrency + config.queue_capacity)),
            slots: Arc::new(Semaphore::new(concurrency)),
            config,
        };
        Predictor { inner: Arc::new(inner) }
    }

    pub fn registry(&self) -> &Registry {
        &self.inner.registry
    }

    pub fn limits(&self) -> &Limits {
        &self.inner.config.limits
    }

    pub async fn predict(&self, req: PredictRequest) -> Result<Forecast, PredictError> {
        let prepared = self.prepare_async(req).await?;
        let _admitted = self.admit()?;
        self.run(prepared).await
    }

    /// Scenes in, results in the same order out; one bad scene fails only itself. The batch as a whole fails
    /// only when it is too large or the server cannot admit it.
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
        let _admitted = self.admit()?;
        let tasks: Vec<_> = prepared
            .into_iter()
            .map(|p| {
                let this = self.clone();
                tokio::spawn(async move {
                    match p {
                        Ok(p) => this.run(p).await,
                        Err(e) => Err(e),
                    }
                })
            })
            .collect();
        let mut results = Vec::with_capacity(tasks.len());
        for task in tasks {
            results.push(task.await.unwrap_or_else(|e| Err(PredictError::Internal { message: format!("scene task failed: {e}") })));
        }
        Ok(results)
    }

    /// The same path without admission or async: for the CLI, the evaluator and benchmarks, which bound their
    /// own concurrency.
    pub fn predict_blocking(&self, req: &PredictRequest) -> Result<Forecast, PredictError> {
        let p = self.prepare(req)?;
        infer(&p)
    }

    fn model(&self, name: Option<&str>) -> Result<&Arc<Model>, PredictError> {
        let reg = &self.inner.registry;
        match name {
            None => Ok(reg.default_model()),
            Some(name) => reg.get(name).ok_or_else(|| PredictError::UnknownModel { name: name.to_string(), available: reg.names() }),
        }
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
        let model = self.model(req.model.as_deref())?.clone();
        let started = Instant::now();
        let tensors = validate::validate(req, self.limits())?;
        histogram!(m::VALIDATION_SECONDS).record(started.elapsed().as_secs_f64());
        let seed = req.seed.unwrap_or_else(sampling::fresh_seed);
        Ok(Prepared { model, tensors, seed })
    }

    fn admit(&self) -> Result<OwnedSemaphorePermit, PredictError> {
        self.inner.admission.clone().try_acquire_owned().map_err(|_| {
            counter!(m::REJECTED, "reason" => "queue_full").increment(1);
            PredictError::Overloaded { reason: "queue full", retry_after_s: 1 }
        })
    }

    async fn run(&self, p: Prepared) -> Result<Forecast, PredictError> {
        let waited = Instant::now();
        let queued = Queued::new();
        let slot = tokio::time::timeout(self.inner.config.queue_timeout, self.inner.slots.clone().acquire_owned()).await;
        drop(queued);
        histogram!(m::QUEUE_WAIT_SECONDS).record(waited.elapsed().as_secs_f64());
        let slot = match slot {
            Ok(Ok(slot)) => slot,
            Ok(Err(_closed)) => return Err(PredictError::ShuttingDown),
            Err(_elapsed) => {
                counter!(m::REJECTED, "reason" => "queue_timeout").increment(1);
                return Err(PredictError::Overloaded { reason: "queue wait timed out", retry_after_s: 1 });
            }
        };
        let joined = tokio::task::spawn_blocking(move || {
            let _slot = slot;
            gauge!(m::INFERENCES_RUNNING).increment(1.0);
            let out = infer(&p);
            gauge!(m::INFERENCES_RUNNING).decrement(1.0);
            out
        })
        .await;
        // A panic in inference is a bug: the caller gets `internal`, the server stays up.
        joined.unwrap_or_else(|e| Err(PredictError::Internal { message: format!("inference task failed: {e}") }))
    }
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

fn infer(p: &Prepared) -> Result<Forecast, PredictError> {
    let started = Instant::now();
    let t = &p.tensors;
    let info = &p.model.info;
    let (n, m, s) = (t.n(), t.m(), t.num_samples as usize);
    // A scene with nobody to predict is an answer (all skipped), not an error, and needs no model.
    let pred = if n == 0 {
        Vec::new()
    } else {
        let noise = sampling::noise(p.seed, s, n, info.noise_dim);
        let mask = vec![1.0f32; n];
        let input = ModelInput { b: 1, n, m, s, ped_obs: &t.ped_obs, ped_mask: &mask, veh_obs: &t.veh_obs, veh_mask: &t.veh_mask, noise: &noise };
        p.model.run(&input).map_err(|message| PredictError::Inference { model: info.name.clone(), message })?
    };
    if let Some(i) = pred.iter().position(|v| !v.is_finite()) {
        return Err(PredictError::Inference { model: info.name.clone(), message: format!("non-finite output at flat index {i}") });
    }
    let forecast = assemble(p, &pred);
    histogram!(m::INFERENCE_SECONDS, "model" => info.name.clone()).record(started.elapsed().as_secs_f64());
    histogram!(m::SCENE_PEDESTRIANS).record(n as f64);
    Ok(forecast)
}

/// 0.1 mm: below any tracker's precision, and short decimals keep responses small.
fn round_m(v: f64) -> f64 {
    crate::scene::round_tenth_mm(v)
}

fn assemble(p: &Prepared, pred: &[f32]) -> Forecast {
    let t = &p.tensors;
    let (n, s) = (t.n(), t.num_samples as usize);
    let [ox, oy] = t.origin;
    let at = |si: usize, i: usize, k: usize| {
        let base = ((si * n + i) * PRED_LEN + k) * 2;
        [ox + pred[base] as f64, oy + pred[base + 1] as f64]
    };
    let pedestrians = (0..n)
        .map(|i| {
            let mut sum = [[0.0f64; 2]; PRED_LEN];
            let samples: Vec<Vec<[f64; 2]>> = (0..s)
                .map(|si| {
                    (0..PRED_LEN)
                        .map(|k| {
                            let [x, y] = at(si, i, k);
                            sum[k][0] += x;
                            sum[k][1] += y;
                            [round_m(x), round_m(y)]
                        })
                        .collect()
                })
                .collect();
            let mean = sum.iter().map(|[x, y]| [round_m(x / s as f64), round_m(y / s as f64)]).collect();
            PedestrianForecast { id: t.ped_ids[i].clone(), observed_steps: t.observed_steps[i], mean, samples }
        })
        .collect();
    Forecast {
        model: p.model.info.name.clone(),
        model_version: p.model.info.version.clone(),
        dt: DT,
        t0: t.t0,
        horizon: (1..=PRED_LEN).map(|k| ((t.t0 + DT * k as f64) * 1e6).round() / 1e6).collect(),
        num_samples: t.num_samples,
        seed: p.seed,
        pedestrians,
        skipped: t.skipped.clone(),
    }
}
