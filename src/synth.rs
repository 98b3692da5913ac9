//! Synthetic scenes for tests, examples and load tests: pedestrians walking at about 1.3 m/s with a slowly
//! wandering heading and tracker noise, vehicles driving straight through on axis-aligned lanes.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

use crate::error::PredictError;
use crate::scene::{Agent, AgentId, Frame, PredictRequest};
use crate::validate::{Limits, MAX_SAMPLES};

#[derive(Debug, Clone)]
pub struct SynthOptions {
    pub pedestrians: usize,
    pub vehicles: usize,
    pub seed: u64,
    pub hz: f64,
    pub history_s: f64,
    pub t0: f64,
    pub num_samples: i64,
}

fn round(v: f64, digits: i32) -> f64 {
    let f = 10f64.powi(digits);
    (v * f).round() / f
}

/// Frame rates and history spans a synthetic scene may have: within them every agent stays far inside the
/// coordinate limit (2.2 m/s and 12 m/s for two minutes), so a scene that passes `check` is a valid request.
pub const HZ_RANGE: (f64, f64) = (0.1, 100.0);
pub const HISTORY_S_RANGE: (f64, f64) = (0.0, 120.0);
pub const T0_LIMIT: f64 = 1e10;

/// The options a server accepts (`GET /v1/synth`): under the predictor's own limits, so that whatever it makes
/// can be sent back to `POST /v1/predict`, and checked before generating, so that a huge request costs nothing.
pub fn check(o: &SynthOptions, limits: &Limits) -> Result<(), PredictError> {
    let out_of = |name: &'static str, value: f64, (lo, hi): (f64, f64)| PredictError::ParameterOutOfRange {
        name,
        value: value.to_string(),
        allowed: format!("[{lo}, {hi}]"),
    };
    if !(HZ_RANGE.0..=HZ_RANGE.1).contains(&o.hz) {
        return Err(out_of("hz", o.hz, HZ_RANGE));
    }
    if !(HISTORY_S_RANGE.0..=HISTORY_S_RANGE.1).contains(&o.history_s) {
        return Err(out_of("history_s", o.history_s, HISTORY_S_RANGE));
    }
    // The first frame too: the scene must be one that POST /v1/predict takes (its timestamps within ±T0_LIMIT).
    if !(-T0_LIMIT + o.history_s..=T0_LIMIT).contains(&o.t0) {
        return Err(out_of("t0", o.t0, (-T0_LIMIT + o.history_s, T0_LIMIT)));
    }
    if !(1..=MAX_SAMPLES as i64).contains(&o.num_samples) {
        return Err(PredictError::NumSamplesOutOfRange { value: o.num_samples, max: MAX_SAMPLES });
    }
    if o.pedestrians > limits.max_pedestrians {
        return Err(PredictError::TooManyPedestrians { count: o.pedestrians, limit: limits.max_pedestrians });
    }
    if o.vehicles > limits.max_vehicles {
        return Err(PredictError::TooManyVehicles { count: o.vehicles, limit: limits.max_vehicles });
    }
    let agents = o.pedestrians.saturating_add(o.vehicles);
    if agents > limits.max_agents_per_frame {
        return Err(PredictError::TooManyAgents { frame: 0, count: agents, limit: limits.max_agents_per_frame });
    }
    let frames = frame_count(o);
    if frames > limits.max_frames {
        return Err(PredictError::TooManyFrames { count: frames, limit: limits.max_frames });
    }
    Ok(())
}

fn frame_count(o: &SynthOptions) -> usize {
    (o.history_s * o.hz).round() as usize + 1
}

pub fn scene(o: &SynthOptions) -> PredictRequest {
    let mut rng = ChaCha8Rng::seed_from_u64(o.seed);
    let n_frames = frame_count(o);
    let dt = 1.0 / o.hz;
    let normal = |sd: f64| Normal::new(0.0, sd).expect("positive sd");
    let speed = Normal::new(1.3, 0.25).expect("positive sd");
    let tracker = normal(0.02);
    let wander = normal(0.15 * dt.sqrt()); // heading random walk, rad per step

    // (x, y, heading, speed) at the first frame
    let mut peds: Vec<(f64, f64, f64, f64)> = (0..o.pedestrians)
        .map(|_| {
            let v: f64 = speed.sample(&mut rng);
            (rng.random_range(-20.0..20.0), rng.random_range(-20.0..20.0), rng.random_range(0.0..std::f64::consts::TAU), v.clamp(0.3, 2.2))
        })
        .collect();
    // (x, y, vx, vy): a lane along x or y, driving through the middle of the scene during the history
    let vehs: Vec<(f64, f64, f64, f64)> = (0..o.vehicles)
        .map(|_| {
            let v: f64 = rng.random_range(3.0..12.0) * if rng.random_bool(0.5) { 1.0 } else { -1.0 };
            let lane = rng.random_range(-15.0..15.0);
            let along = rng.random_range(-25.0..5.0) * v.signum();
            if rng.random_bool(0.5) {
                (along, lane, v, 0.0)
            } else {
                (lane, along, 0.0, v)
            }
        })
        .collect();

    let frames = (0..n_frames)
        .map(|i| {
            let t = round(o.t0 - (n_frames - 1 - i) as f64 * dt, 3);
            let mut agents = Vec::with_capacity(peds.len() + vehs.len());
            for (p, ped) in peds.iter_mut().enumerate() {
                if i > 0 {
                    ped.2 += wander.sample(&mut rng);
                    ped.0 += ped.3 * ped.2.cos() * dt;
                    ped.1 += ped.3 * ped.2.sin() * dt;
                }
                let (x, y) = (ped.0 + tracker.sample(&mut rng), ped.1 + tracker.sample(&mut rng));
                agents.push(Agent { id: AgentId::Str(format!("ped-{p}")), kind: "pedestrian".into(), x: round(x, 3), y: round(y, 3) });
            }
            for (j, v) in vehs.iter().enumerate() {
                let s = i as f64 * dt;
                agents.push(Agent { id: AgentId::Str(format!("veh-{j}")), kind: "vehicle".into(), x: round(v.0 + v.2 * s, 3), y: round(v.1 + v.3 * s, 3) });
            }
            Frame { t, agents }
        })
        .collect();
    PredictRequest { model: None, num_samples: Some(o.num_samples), seed: Some(o.seed), frames, output: None, plans: Vec::new(), alternatives: None }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::validate::validate;

    fn opts(hz: f64) -> SynthOptions {
        SynthOptions { pedestrians: 12, vehicles: 6, seed: 3, hz, history_s: 2.8, t0: 1000.0, num_samples: 20 }
    }

    #[test]
    fn synthetic_scenes_validate_and_are_reproducible() {
        for hz in [2.5, 10.0, 30.0] {
            let s = scene(&opts(hz));
            assert_eq!(s.frames.len(), (2.8 * hz).round() as usize + 1);
            let t = validate(&s, &Limits::default()).unwrap();
            assert_eq!((t.n(), t.num_vehicles), (12, 6));
        }
        assert_eq!(serde_json::to_string(&scene(&opts(2.5))).unwrap(), serde_json::to_string(&scene(&opts(2.5))).unwrap());
    }

    #[test]
    fn check_accepts_the_defaults_and_refuses_what_the_server_would_refuse() {
        let limits = Limits::default();
        assert!(check(&opts(2.5), &limits).is_ok());
        let code = |f: fn(&mut SynthOptions)| {
            let mut o = opts(2.5);
            f(&mut o);
            check(&o, &limits).err().map(|e| e.code())
        };
        assert_eq!(code(|o| o.pedestrians = Limits::DEFAULT.max_pedestrians + 1), Some("too_many_pedestrians"));
        assert_eq!(code(|o| o.vehicles = 513), Some("too_many_vehicles"));
        let few_agents = Limits { max_agents_per_frame: 900, ..Limits::default() };
        let o = SynthOptions { pedestrians: 500, vehicles: 500, ..opts(2.5) };
        assert_eq!(check(&o, &few_agents).err().map(|e| e.code()), Some("too_many_agents"));
        assert_eq!(code(|o| (o.hz, o.history_s) = (30.0, 60.0)), Some("too_many_frames"));
        assert_eq!(code(|o| o.hz = 0.0), Some("parameter_out_of_range"));
        assert_eq!(code(|o| o.hz = f64::NAN), Some("parameter_out_of_range"));
        assert_eq!(code(|o| o.history_s = f64::INFINITY), Some("parameter_out_of_range"));
        assert_eq!(code(|o| o.t0 = -1e11), Some("parameter_out_of_range"));
        // a t0 within range whose first frame is not (schemathesis found it: the scene did not fit its own schema)
        assert_eq!(code(|o| o.t0 = -T0_LIMIT + 1.0), Some("parameter_out_of_range"));
        let o = SynthOptions { t0: -T0_LIMIT + 2.8, ..opts(2.5) };
        check(&o, &limits).unwrap();
        validate(&scene(&o), &limits).unwrap();
        assert_eq!(code(|o| o.num_samples = 0), Some("num_samples_out_of_range"));
        // the extremes it accepts still make scenes that validate
        for (hz, history_s) in [(HZ_RANGE.0, HISTORY_S_RANGE.1), (HZ_RANGE.1, 5.99)] {
            let o = SynthOptions { pedestrians: 5, vehicles: 5, hz, history_s, ..opts(2.5) };
            check(&o, &limits).unwrap();
            if history_s >= 2.8 {
                validate(&scene(&o), &limits).unwrap();
            }
        }
    }
}
