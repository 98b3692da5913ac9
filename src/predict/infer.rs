//! A validated scene through its model and back into the caller's frame: the noise its seed gives, one run (alone
//! or with other scenes in a batch), the check that every output is finite, and the assembly of the forecast.

use std::sync::Arc;
use std::time::Instant;

use metrics::histogram;

use super::schedule::Spans;
use super::vehicles::vehicles;
use crate::contract::round_tenth_mm;
use crate::contract::{self, DT, PRED_LEN};
use crate::engine::{Engine, EngineError, ModelInput, OwnedPlans};
use crate::error::PredictError;
use crate::metrics as m;
use crate::sampling;
use crate::scene::{Conflict, Ellipse, Forecast, Mode, Output, PedestrianForecast, StepGaussian, Track, World};
use crate::validate::{SceneTensors, Work};
use crate::{conflicts, joint, modes};

/// A scene that passed validation, with the model and seed it will run with and what it costs that model.
pub(super) struct Prepared {
    pub model: Arc<dyn Engine>,
    pub tensors: SceneTensors,
    pub seed: u64,
    pub work: Work,
    /// The model the request would have gone to, where a crowd went to the crowd model instead.
    pub routed_from: Option<String>,
}

impl Prepared {
    pub fn spans(&self) -> Spans {
        let t = &self.tensors;
        Spans {
            model: self.model.info().name.clone(),
            pedestrians: t.n(),
            vehicles: t.m(),
            samples: t.num_samples as usize,
            pair_samples: self.work.pair_samples,
        }
    }
}

/// One scene alone (B = 1); on the engine's parallel runner when `parallel` (the caller holds the cores).
pub(super) fn infer(p: &Prepared, deadline: Option<Instant>, parallel: bool) -> Result<Forecast, PredictError> {
    let started = Instant::now();
    let t = &p.tensors;
    let info = p.model.info();
    let (n, s) = (t.n(), t.num_samples as usize);
    // A scene with nobody to predict is an answer (all skipped), not an error, and needs no model.
    let pred = if n == 0 {
        Vec::new()
    } else {
        let noise = sampling::noise(p.seed, s, n, info.noise_dim, info.scene_noise_dim);
        let mask = vec![1.0f32; n];
        let v = vehicles(t, info.uses_plans);
        let plans = v.plans.as_ref().map(OwnedPlans::as_input);
        let input = ModelInput { b: 1, n, m: v.m, s, ped_obs: &t.ped_obs, ped_mask: &mask, veh_obs: &v.veh_obs, veh_mask: &v.veh_mask, noise: &noise, plans };
        let run = if parallel { p.model.run_parallel_until(&input, deadline) } else { p.model.run_until(&input, deadline) };
        run.map_err(|source| engine_failed(&info.name, source))?
    };
    finite(&info.name, &pred)?;
    let forecast = assemble(p, &pred);
    record(&info.name, started.elapsed().as_secs_f64(), [n]);
    histogram!(m::BATCH_SCENES).record(1.0);
    Ok(forecast)
}

/// The inference metrics of a run: `seconds` per scene, and each scene's pedestrians (none for raw tensors).
pub(super) fn record(model: &str, seconds: f64, pedestrians: impl IntoIterator<Item = usize>) {
    let mut scenes = 0;
    for n in pedestrians {
        histogram!(m::SCENE_PEDESTRIANS).record(n as f64);
        scenes += 1;
    }
    for _ in 0..scenes.max(1) {
        histogram!(m::INFERENCE_SECONDS, "model" => model.to_string()).record(seconds);
    }
}

pub(super) fn engine_failed(model: &str, source: EngineError) -> PredictError {
    match source {
        EngineError::DeadlineExceeded { seconds } => PredictError::InferenceTimeout { model: model.to_string(), seconds },
        source => PredictError::Inference { model: model.to_string(), source },
    }
}

/// A model must answer finite positions: the first value that is not fails the scene (or the raw request).
pub(super) fn finite(model: &str, pred: &[f32]) -> Result<(), PredictError> {
    match pred.iter().position(|v| !v.is_finite()) {
        Some(index) => Err(PredictError::Inference { model: model.to_string(), source: EngineError::NonFiniteOutput { index } }),
        None => Ok(()),
    }
}

/// `pred` [1, S, N, 12, 2], relative to the scene origin, as the caller's forecast: positions moved back into the
/// caller's frame and rounded to 0.1 mm, with the per-step mean over the samples (of the unrounded positions).
pub(super) fn assemble(p: &Prepared, pred: &[f32]) -> Forecast {
    let t = &p.tensors;
    let (n, s) = (t.n(), t.num_samples as usize);
    let [ox, oy] = t.origin;
    let at = |si: usize, i: usize, k: usize| {
        let base = ((si * n + i) * PRED_LEN + k) * 2;
        [ox + pred[base] as f64, oy + pred[base + 1] as f64]
    };
    let (means, tracks): (Vec<Track>, Vec<Vec<Track>>) = t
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
            (sum.map(|[x, y]| [round_tenth_mm(x / s as f64), round_tenth_mm(y / s as f64)]), samples)
        })
        .unzip();
    let worlds: Vec<World> = t.output.worlds.map_or_else(Vec::new, |k| {
        let mut worlds = joint::reduce_worlds(&tracks, k, modes::SERVED_RADIUS_M);
        worlds.iter_mut().for_each(|w| w.probability = (w.probability * 1e9).round() / 1e9);
        worlds
    });
    let pedestrians = t
        .listed
        .iter()
        .zip(means.into_iter().zip(tracks))
        .map(|(&i, (mean, samples))| {
            let (modes, gaussian) = summaries(&samples, &t.output, p.model.info().mode_calibration(), p.model.info().gaussian_scale.as_ref());
            let calibration = p.model.info().conflict_calibration.as_ref();
            let in_worlds = worlds.iter().map(|w| samples[w.sample as usize]).collect();
            let conflicts = t.output.conflicts.map_or_else(Vec::new, |settings| {
                let rounded = |c: Conflict| Conflict { min_distance: round_tenth_mm(c.min_distance), ..c };
                t.futures.iter().map(|v| rounded(conflicts::conflict(&samples, v, &settings, calibration))).collect()
            });
            let samples = if t.output.samples { samples } else { Vec::new() };
            PedestrianForecast { id: t.ped_ids[i].clone(), observed_steps: t.observed_steps[i], mean, samples, modes, gaussian, worlds: in_worlds, conflicts }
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
        worlds,
        stochastic: t.output.gaussian.then_some(info.stochastic),
        worlds_joint: t.output.worlds.map(|_| info.joint),
        alternatives: Vec::new(),
        uses_plans: None,
        routed_from: p.routed_from.clone(),
    }
}

/// The modes and Gaussians the request asked for, of one pedestrian's (rounded) samples, the modes' probabilities
/// as the model's calibration makes them, most probable first; all rounded as every number of an answer is: positions to 0.1 mm, covariances to
/// 0.01 mm², probabilities and angles to 1e-9.
fn summaries(samples: &[Track], output: &Output, calibration: modes::ModeCalibration, scale: Option<&[f64; PRED_LEN]>) -> (Vec<Mode>, Vec<StepGaussian>) {
    let round_track = |t: Track| t.map(|[x, y]| [round_tenth_mm(x), round_tenth_mm(y)]);
    let fine = |v: f64, unit: f64| (v / unit).round() * unit;
    let modes = output.modes.map_or_else(Vec::new, |k| {
        let reduced = modes::reduce(samples, k, modes::SERVED);
        let probabilities = modes::calibrated(&reduced, calibration);
        let mut modes: Vec<Mode> = reduced
            .into_iter()
            .zip(probabilities)
            .map(|(m, p)| Mode { probability: fine(p, 1e-9), trajectory: round_track(m.trajectory), samples: m.samples })
            .collect();
        // A distance weight can put a mode of a smaller share ahead; equal ones keep reduce's order.
        modes.sort_by(|a, b| b.probability.total_cmp(&a.probability));
        modes
    });
    let gaussian = if output.gaussian {
        modes::gaussians(samples)
            .into_iter()
            .enumerate()
            .map(|(k, g)| scale.map_or(g, |c| g.scaled(c[k])))
            .map(|g| StepGaussian {
                mean: g.mean.map(round_tenth_mm),
                cov: g.cov.map(|row| row.map(|v| fine(v, 1e-8))),
                ellipse: Ellipse {
                    semi_major: round_tenth_mm(g.ellipse.semi_major),
                    semi_minor: round_tenth_mm(g.ellipse.semi_minor),
                    angle: fine(g.ellipse.angle, 1e-9),
                },
                scale: g.scale,
            })
            .collect()
    } else {
        Vec::new()
    };
    (modes, gaussian)
}
