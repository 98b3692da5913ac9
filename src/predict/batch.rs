//! Dynamic batching: scenes of concurrent requests for the same model and number of samples run as one B > 1
//! call, each scene padded to the batch's largest with the masks the contract defines (padded pedestrians and
//! vehicles, and extra scenes, change no real output by more than 1e-4 m: models/README.md, "Guarantees").
//!
//! There is no batching thread. A scene that waits for an inference slot is listed here; the scene that gets a
//! slot leads: it takes the listed scenes that fit its batch (same model, same S, within the scene count, the
//! pedestrian budget and the running budget) and runs them with its own. A listed scene whose caller went away is
//! unlisted by its drop guard before any leader sees it, so it never runs. With batching off (`max_scenes` 1)
//! nothing is listed and every scene runs alone, byte for byte as without this module.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use metrics::histogram;
use tokio::sync::oneshot;
use tracing::Instrument;

pub use super::config::BatchConfig;
use super::infer::{assemble, engine_failed, finite, infer, record, Prepared};
use super::schedule::{queue_timed_out, Queued, Schedule};
use super::vehicles::{vehicles, Vehicles};
use crate::contract::{OBS_LEN, PRED_LEN};
use crate::engine::{Engine, ModelInput, OwnedModelInput, OwnedPlans, PlanInput};
use crate::error::PredictError;
use crate::metrics as m;
use crate::sampling;
use crate::scene::Forecast;

/// What a scene may be batched with: the same loaded model (not just the same name: a reload may serve another
/// file under it) and the same number of samples.
#[derive(Clone)]
pub struct BatchKey {
    pub model: Arc<dyn Engine>,
    pub num_samples: u32,
}

impl BatchKey {
    fn matches(&self, other: &BatchKey) -> bool {
        Arc::ptr_eq(&self.model, &other.model) && self.num_samples == other.num_samples
    }
}

/// The scenes waiting for a slot, oldest first. `T` is what a leader needs to run a scene and answer its caller.
/// Bound: a scene is listed only while it holds a place in the queue (`concurrency + queue_capacity` of them), and
/// its drop guard unlists it when its caller goes away.
pub struct Waiting<T> {
    entries: Mutex<Vec<Listed<T>>>,
    next_id: AtomicU64,
}

struct Listed<T> {
    id: u64,
    key: BatchKey,
    pedestrians: usize,
    item: T,
}

impl<T> Default for Waiting<T> {
    fn default() -> Self {
        Waiting { entries: Mutex::new(Vec::new()), next_id: AtomicU64::new(0) }
    }
}

impl<T> Waiting<T> {
    fn entries(&self) -> std::sync::MutexGuard<'_, Vec<Listed<T>>> {
        self.entries.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Lists a scene; the id takes it back.
    pub fn list(&self, key: BatchKey, pedestrians: usize, item: T) -> u64 {
        let id = self.next_id.fetch_add(1, Ordering::Relaxed);
        self.entries().push(Listed { id, key, pedestrians, item });
        id
    }

    /// The scene `id` back, unless a leader took it into its batch.
    pub fn take(&self, id: u64) -> Option<T> {
        let mut entries = self.entries();
        let at = entries.iter().position(|e| e.id == id)?;
        Some(entries.remove(at).item)
    }

    /// Scenes for a leader's batch, oldest first: those with its key, as long as the batch stays within
    /// `max_scenes` and `max_pedestrians` padded rows (counting the leader's `pedestrians` and scene), and `admit`
    /// accepts the item (e.g. its share of the running budget is free). Scenes that do not fit stay listed.
    pub fn take_batch(&self, key: &BatchKey, pedestrians: usize, config: &BatchConfig, mut admit: impl FnMut(&T, usize, usize) -> bool) -> Vec<T> {
        let mut entries = self.entries();
        let (mut taken, mut widest) = (Vec::new(), pedestrians);
        let mut i = 0;
        while i < entries.len() && 1 + taken.len() < config.max_scenes {
            let e = &entries[i];
            let wider = widest.max(e.pedestrians);
            let rows = (2 + taken.len()) * wider;
            if e.key.matches(key) && e.pedestrians > 0 && rows <= config.max_pedestrians && admit(&e.item, 2 + taken.len(), wider) {
                widest = wider;
                taken.push(entries.remove(i).item);
            } else {
                i += 1;
            }
        }
        taken
    }

    pub fn len(&self) -> usize {
        self.entries().len()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// One scene's share of a batch: its tensors (`ped_obs` [N, 8, 2], `veh_obs` [M, 8, 2], `veh_mask` [M, 8],
/// `noise` [S, N, K], and for a model that reads plans any plans [M, 12, 2] and [M, 12]) as it would run alone.
#[derive(Clone, Copy)]
pub struct SceneInput<'a> {
    pub n: usize,
    pub m: usize,
    pub ped_obs: &'a [f32],
    pub veh_obs: &'a [f32],
    pub veh_mask: &'a [f32],
    pub noise: &'a [f32],
    pub plans: Option<PlanInput<'a>>,
}

/// B scenes as one set of contract inputs, each padded to the largest N and M with masked rows.
pub struct Packed(OwnedModelInput);

impl Packed {
    pub fn new(scenes: &[SceneInput], s: usize, k: usize) -> Packed {
        let b = scenes.len();
        let n = scenes.iter().map(|x| x.n).max().unwrap_or(0);
        let m = scenes.iter().map(|x| x.m).max().unwrap_or(0);
        let (ped_row, veh_row) = (OBS_LEN * 2, OBS_LEN * 2);
        let mut p = OwnedModelInput {
            b,
            n,
            m,
            s,
            ped_obs: vec![0.0; b * n * ped_row],
            ped_mask: vec![0.0; b * n],
            veh_obs: vec![0.0; b * m * veh_row],
            veh_mask: vec![0.0; b * m * OBS_LEN],
            noise: vec![0.0; b * s * n * k],
            plans: scenes.iter().any(|x| x.plans.is_some()).then(|| OwnedPlans::none(b * m)),
        };
        for (bi, x) in scenes.iter().enumerate() {
            if let (Some(to), Some(from)) = (p.plans.as_mut(), x.plans) {
                to.veh_future[bi * m * PRED_LEN * 2..][..x.m * PRED_LEN * 2].copy_from_slice(&from.veh_future[..x.m * PRED_LEN * 2]);
                to.veh_future_mask[bi * m * PRED_LEN..][..x.m * PRED_LEN].copy_from_slice(&from.veh_future_mask[..x.m * PRED_LEN]);
            }
            p.ped_obs[bi * n * ped_row..][..x.n * ped_row].copy_from_slice(&x.ped_obs[..x.n * ped_row]);
            p.ped_mask[bi * n..][..x.n].fill(1.0);
            p.veh_obs[bi * m * veh_row..][..x.m * veh_row].copy_from_slice(&x.veh_obs[..x.m * veh_row]);
            p.veh_mask[bi * m * OBS_LEN..][..x.m * OBS_LEN].copy_from_slice(&x.veh_mask[..x.m * OBS_LEN]);
            for si in 0..s {
                let to = (bi * s + si) * n * k;
                p.noise[to..][..x.n * k].copy_from_slice(&x.noise[si * x.n * k..][..x.n * k]);
            }
        }
        Packed(p)
    }

    pub fn input(&self) -> ModelInput<'_> {
        self.0.as_input()
    }

    /// Scene `bi`'s rows of `pred` [B, S, N, 12, 2]: `pred` [S, n, 12, 2], as a run of that scene alone answers.
    pub fn scene_pred(&self, pred: &[f32], bi: usize, n: usize) -> Vec<f32> {
        let row = PRED_LEN * 2;
        let x = &self.0;
        let mut out = Vec::with_capacity(x.s * n * row);
        for si in 0..x.s {
            out.extend_from_slice(&pred[((bi * x.s + si) * x.n) * row..][..n * row]);
        }
        out
    }
}

/// A listed scene, with the channel its leader answers it on.
pub(super) struct Candidate {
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

/// A scene through the queue with batching on: listed while it waits, so that a scene that leads first (gets a
/// slot) may take this one into its run, and this one, when it gets a slot first, leads and takes the listed
/// scenes that fit.
pub(super) async fn queue_and_infer(waiting: &Waiting<Candidate>, schedule: &Schedule, batching: BatchConfig, p: Prepared) -> Result<Forecast, PredictError> {
    let waited = Instant::now();
    let cost = schedule.cost_permits(p.work.pair_samples);
    let key = BatchKey { model: p.model.clone(), num_samples: p.tensors.num_samples };
    let pedestrians = p.tensors.n();
    let queue_wait = p.spans().queue_wait();
    let (reply, mut answer) = oneshot::channel();
    let (taken, mut taken_by_leader) = oneshot::channel::<()>();
    let id = waiting.list(key.clone(), pedestrians, Candidate { prepared: p, cost, reply, _taken: taken, _queued: Queued::new() });
    let _unlist = Unlist { waiting, id };
    let answered = |answer: Result<Result<Forecast, PredictError>, oneshot::error::RecvError>| {
        answer.unwrap_or_else(|_| Err(PredictError::Internal { message: "the batch this scene ran in failed".into() }))
    };
    let turn = tokio::time::timeout(schedule.config().queue_timeout, async {
        tokio::select! {
            biased;
            answer = &mut answer => Err(Some(answer)),
            _ = &mut taken_by_leader => Err(None),
            held = schedule.budget_and_slot(cost) => Ok(held),
        }
    })
    .instrument(queue_wait)
    .await;
    let own = match turn {
        Ok(Err(Some(answer))) => return answered(answer),
        // Taken into another scene's run: its answer comes when that run ends.
        Ok(Err(None)) => return answered(answer.await),
        Ok(Ok(held)) => match waiting.take(id) {
            Some(own) => (own, held),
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
    let (Candidate { prepared, _queued, .. }, mut held) = match own {
        (own, Ok(held)) => (own, held),
        (_, Err(_closed)) => return Err(PredictError::ShuttingDown),
    };
    drop(_queued);
    if !batching.max_wait.is_zero() {
        tokio::time::sleep(batching.max_wait).await;
    }
    let mut joined_budget = Vec::new();
    let others = waiting.take_batch(&key, pedestrians, &batching, |c, _, _| match schedule.try_budget(c.cost) {
        Some(permits) => {
            joined_budget.push(permits);
            true
        }
        None => false,
    });
    held.add(joined_budget);
    // Their `taken` senders drop here, which ends their own waits for a slot.
    let (others, replies): (Vec<Prepared>, Vec<_>) = others.into_iter().map(|c| (c.prepared, c.reply)).unzip();
    histogram!(m::QUEUE_WAIT_SECONDS).record(waited.elapsed().as_secs_f64());
    let parallel = others.is_empty() && schedule.take_idle_cores(&mut held, prepared.work.pair_samples, &*prepared.model);
    let (model, vehicles, samples) = (prepared.model.info().name.as_str(), prepared.tensors.m(), prepared.tensors.num_samples);
    let inference = tracing::debug_span!("inference", model, pedestrians, vehicles, samples, batch_scenes = others.len() + 1);
    schedule
        .on_blocking_pool(inference, held, move |deadline| {
            let scenes: Vec<&Prepared> = std::iter::once(&prepared).chain(&others).collect();
            let mut results = infer_batch(&scenes, deadline, parallel).into_iter();
            let own = results.next().expect("one result per scene");
            for (reply, result) in replies.into_iter().zip(results) {
                // A caller that went away while its scene ran: nobody to answer.
                let _ = reply.send(result);
            }
            own
        })
        .await
}

/// Scenes of one model and S in one run, each padded to the largest; results in the scenes' order. A failed run
/// fails every scene of it; a non-finite output fails only the scene whose rows it is in.
pub(super) fn infer_batch(scenes: &[&Prepared], deadline: Option<Instant>, parallel: bool) -> Vec<Result<Forecast, PredictError>> {
    let [first, ..] = scenes else { return Vec::new() };
    if scenes.len() == 1 {
        return vec![infer(first, deadline, parallel)];
    }
    let started = Instant::now();
    let info = first.model.info();
    let (s, k) = (first.tensors.num_samples as usize, info.noise_dim);
    let noises: Vec<Vec<f32>> = scenes.iter().map(|p| sampling::noise(p.seed, s, p.tensors.n(), k, info.scene_noise_dim)).collect();
    let rows: Vec<Vehicles> = scenes.iter().map(|p| vehicles(&p.tensors, info.uses_plans)).collect();
    let inputs: Vec<SceneInput> = scenes
        .iter()
        .zip(&noises)
        .zip(&rows)
        .map(|((p, noise), v)| {
            let t = &p.tensors;
            let plans = v.plans.as_ref().map(OwnedPlans::as_input);
            SceneInput { n: t.n(), m: v.m, ped_obs: &t.ped_obs, veh_obs: &v.veh_obs, veh_mask: &v.veh_mask, noise, plans }
        })
        .collect();
    let packed = Packed::new(&inputs, s, k);
    let pred = match first.model.run_until(&packed.input(), deadline) {
        Ok(pred) => pred,
        Err(source) => return vec![Err(engine_failed(&info.name, source)); scenes.len()],
    };
    let results = scenes
        .iter()
        .enumerate()
        .map(|(bi, p)| {
            let pred = packed.scene_pred(&pred, bi, p.tensors.n());
            finite(&info.name, &pred).map(|()| assemble(p, &pred))
        })
        .collect();
    let per_scene = started.elapsed().as_secs_f64() / scenes.len() as f64;
    record(&info.name, per_scene, scenes.iter().map(|p| p.tensors.n()));
    histogram!(m::BATCH_SCENES).record(scenes.len() as f64);
    results
}

#[cfg(test)]
mod tests {

    use super::*;
    use crate::engine::{EngineError, ModelInfo};

    /// `pred` = the last observed position plus the pedestrian's first noise value, plus the number of real
    /// pedestrians and observed vehicle steps in its scene: any leak of padding or of another scene shows.
    struct Counter(ModelInfo);

    impl Engine for Counter {
        fn info(&self) -> &ModelInfo {
            &self.0
        }
        fn run_until(&self, x: &ModelInput, _: Option<Instant>) -> Result<Vec<f32>, EngineError> {
            x.check(self.0.noise_dim)?;
            let mut out = Vec::new();
            for b in 0..x.b {
                let real: f32 = x.ped_mask[b * x.n..][..x.n].iter().sum::<f32>() + x.veh_mask[b * x.m * OBS_LEN..][..x.m * OBS_LEN].iter().sum::<f32>();
                for s in 0..x.s {
                    for i in 0..x.n {
                        let last = &x.ped_obs[((b * x.n + i) * OBS_LEN + OBS_LEN - 1) * 2..][..2];
                        let z = x.noise[((b * x.s + s) * x.n + i) * self.0.noise_dim];
                        for _ in 0..PRED_LEN {
                            out.extend([last[0] + z + real, last[1]]);
                        }
                    }
                }
            }
            Ok(out)
        }
    }

    fn counter() -> Arc<dyn Engine> {
        Arc::new(Counter(ModelInfo {
            name: "counter".into(),
            version: "0".into(),
            description: String::new(),
            uses_vehicles: true,
            uses_social: true,
            stochastic: true,
            obs_len: OBS_LEN,
            pred_len: PRED_LEN,
            dt: 0.4,
            trained_on: String::new(),
            noise_dim: 3,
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
        }))
    }

    struct Scene {
        n: usize,
        m: usize,
        ped_obs: Vec<f32>,
        veh_obs: Vec<f32>,
        veh_mask: Vec<f32>,
        noise: Vec<f32>,
    }

    fn scene(n: usize, m: usize, s: usize, at: f32) -> Scene {
        Scene {
            n,
            m,
            ped_obs: (0..n * OBS_LEN * 2).map(|v| at + v as f32).collect(),
            veh_obs: vec![1.0; m * OBS_LEN * 2],
            veh_mask: (0..m * OBS_LEN).map(|v| (v % 3 != 0) as u8 as f32).collect(),
            noise: (0..s * n * 3).map(|v| 0.001 * v as f32).collect(),
        }
    }

    fn input(x: &Scene) -> SceneInput<'_> {
        SceneInput { n: x.n, m: x.m, ped_obs: &x.ped_obs, veh_obs: &x.veh_obs, veh_mask: &x.veh_mask, noise: &x.noise, plans: None }
    }

    #[test]
    fn each_scene_of_a_packed_batch_gets_the_rows_it_gets_alone() {
        let engine = counter();
        let scenes = [scene(3, 1, 4, 0.0), scene(7, 5, 4, 100.0), scene(1, 2, 4, -50.0)];
        let packed = Packed::new(&scenes.iter().map(input).collect::<Vec<_>>(), 4, 3);
        let x = packed.input();
        assert_eq!((x.b, x.n, x.m, x.s), (3, 7, 5, 4));
        let pred = engine.run(&packed.input()).unwrap();
        for (bi, x) in scenes.iter().enumerate() {
            let alone = engine.run(&Packed::new(&[input(x)], 4, 3).input()).unwrap();
            assert_eq!(packed.scene_pred(&pred, bi, x.n), alone, "scene {bi}");
        }
    }

    fn key(model: &Arc<dyn Engine>, s: u32) -> BatchKey {
        BatchKey { model: model.clone(), num_samples: s }
    }

    #[test]
    fn a_leader_takes_the_oldest_scenes_that_fit_and_leaves_the_rest_listed() {
        let (a, b) = (counter(), counter());
        let w: Waiting<&str> = Waiting::default();
        w.list(key(&a, 20), 10, "a20-10");
        w.list(key(&b, 20), 10, "other model");
        w.list(key(&a, 5), 10, "other samples");
        w.list(key(&a, 20), 200, "too wide");
        let id = w.list(key(&a, 20), 20, "a20-20");
        w.list(key(&a, 20), 0, "nobody to predict");
        w.list(key(&a, 20), 30, "a20-30");
        w.list(key(&a, 20), 1, "a20-1 beyond max_scenes");
        let config = BatchConfig { max_scenes: 4, ..BatchConfig::OFF };
        let mut asked = Vec::new();
        let taken = w.take_batch(&key(&a, 20), 12, &config, |item, scenes, widest| {
            asked.push((item.to_string(), scenes, widest));
            true
        });
        assert_eq!(taken, vec!["a20-10", "a20-20", "a20-30"]);
        assert_eq!(asked, vec![("a20-10".into(), 2, 12), ("a20-20".into(), 3, 20), ("a20-30".into(), 4, 30)]);
        assert_eq!(w.len(), 5);
        assert_eq!(w.take(id), None, "taken by the leader");
        // a refusal by `admit` leaves the scene listed
        let taken = w.take_batch(&key(&a, 20), 1, &config, |item, _, _| *item != "a20-1 beyond max_scenes");
        assert!(taken.is_empty());
        assert_eq!(w.len(), 5);
    }
}
