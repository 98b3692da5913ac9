//! Synthetic scenes for tests, examples and load tests: pedestrians walking at about 1.3 m/s with a slowly
//! wandering heading and tracker noise, vehicles driving straight through on axis-aligned lanes.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

use crate::scene::{Agent, AgentId, Frame, PredictRequest};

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

pub fn scene(o: &SynthOptions) -> PredictRequest {
    let mut rng = ChaCha8Rng::seed_from_u64(o.seed);
    let n_frames = (o.history_s * o.hz).round() as usize + 1;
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
    PredictRequest { model: None, num_samples: Some(o.num_samples), seed: Some(o.seed), frames }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::validate::{validate, Limits};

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
}
