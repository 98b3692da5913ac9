//! pedcast's mode scores against Argoverse 2's own functions (issue 26): `pedcast::modes::score`, which
//! `pedcast eval --modes` sums, on arrays this test makes (random trajectories, ties, a final error of exactly
//! 2 m, and the modes `pedcast::modes::reduce` makes of random samples), is recomputed by tests/av2/check.py with
//! av2's `compute_ade`, `compute_fde`, `compute_is_missed_prediction` and `compute_brier_fde`, from `.venv-av2`;
//! and the joint-world scores of `pedcast::joint` (issue 30), by tests/av2/check_worlds.py with av2's
//! `compute_world_ade`, `compute_world_fde`, `compute_world_brier_fde` and `compute_world_collisions`.

use crate::common;

use common::*;
use pedcast::contract::{Track, PRED_LEN};
use pedcast::modes::{self, Reduction};
use serde_json::{json, Value};

/// xorshift64*: the cases are the same on every run.
struct Rng(u64);

impl Rng {
    fn unit(&mut self) -> f64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        (self.0.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 11) as f64 / (1u64 << 53) as f64
    }

    fn walk(&mut self, scale: f64) -> Track {
        let (vx, vy) = (scale * (self.unit() - 0.5), scale * (self.unit() - 0.5));
        let mut at = [10.0 * (self.unit() - 0.5), 10.0 * (self.unit() - 0.5)];
        std::array::from_fn(|_| {
            at = [at[0] + vx + 0.1 * (self.unit() - 0.5), at[1] + vy + 0.1 * (self.unit() - 0.5)];
            at
        })
    }
}

fn case(trajectories: &[Track], probabilities: &[f64], truth: &Track) -> Value {
    let s = modes::score(trajectories, probabilities, truth);
    json!({
        "trajectories": trajectories,
        "probabilities": probabilities,
        "truth": truth,
        "pedcast": {"min_ade": s.min_ade, "min_fde": s.min_fde, "best": s.best, "missed": s.missed, "brier_min_fde": s.brier_min_fde},
    })
}

/// `script` (from `.venv-av2`) recomputes every case with av2's functions; it must agree on all of them.
fn av2_agrees(script: &str, cases: &[Value]) {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("cases.json");
    std::fs::write(&path, serde_json::to_vec(cases).unwrap()).unwrap();
    let python = root().join(".venv-av2/bin/python");
    assert!(python.is_file(), "{} is missing: run `make test` (it creates .venv-av2 from tests/av2/requirements.txt)", python.display());
    let out = std::process::Command::new(python).arg(root().join(script)).arg(&path).output().expect("python runs");
    let said = String::from_utf8_lossy(&out.stdout);
    eprintln!("{said}{}", String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "pedcast's scores disagree with av2's ({script}):\n{said}");
    assert!(said.contains(&format!("{} cases", cases.len())), "{said}");
}

#[test]
fn mode_scores_equal_argoverse_2s_own_functions() {
    let mut rng = Rng(0x9e37_79b9_7f4a_7c15);
    let mut cases = Vec::new();
    for k in 1..=modes::MAX_MODES {
        for _ in 0..50 {
            let truth = rng.walk(1.0);
            let trajectories: Vec<Track> = (0..k).map(|_| rng.walk(1.0)).collect();
            let weights: Vec<f64> = (0..k).map(|_| rng.unit() + 1e-3).collect();
            let total: f64 = weights.iter().sum();
            cases.push(case(&trajectories, &weights.iter().map(|w| w / total).collect::<Vec<_>>(), &truth));
        }
    }
    // Ties: the first of equal final errors is the best, in both.
    let truth: Track = [[0.0, 0.0]; PRED_LEN];
    let mut a = [[1.0, 0.0]; PRED_LEN];
    let b = [[0.0, 1.0]; PRED_LEN];
    cases.push(case(&[a, b], &[0.3, 0.7], &truth));
    // A final error of exactly 2 m is not a miss (strictly above), 2 m and a hair is.
    a[PRED_LEN - 1] = [2.0, 0.0];
    cases.push(case(&[a], &[1.0], &truth));
    a[PRED_LEN - 1] = [2.0 + 1e-9, 0.0];
    cases.push(case(&[a], &[1.0], &truth));
    // The modes the service makes, from spread samples, both reductions.
    for how in [modes::SERVED, Reduction::KMeans] {
        for _ in 0..20 {
            let samples: Vec<Track> = (0..20).map(|_| rng.walk(1.5)).collect();
            let reduced = modes::reduce(&samples, 6, how);
            let trajectories: Vec<Track> = reduced.iter().map(|m| m.trajectory).collect();
            let probabilities: Vec<f64> = reduced.iter().map(|m| m.probability).collect();
            cases.push(case(&trajectories, &probabilities, &rng.walk(1.5)));
        }
    }
    av2_agrees("tests/av2/check.py", &cases);
}

#[test]
fn world_scores_equal_argoverse_2s_own_functions() {
    use pedcast::joint;
    let mut rng = Rng(0x2545_f491_4f6c_dd1d);
    let mut cases = Vec::new();
    for actors in 1..=6 {
        for worlds_n in [1, 3, 20] {
            for _ in 0..5 {
                // Actors a few metres apart, so that some worlds collide at 1 m and some do not.
                let truth: Vec<Track> = (0..actors).map(|_| rng.walk(0.6)).collect();
                let worlds: Vec<Vec<Track>> = (0..actors).map(|_| (0..worlds_n).map(|_| rng.walk(0.6)).collect()).collect();
                let weights: Vec<f64> = (0..worlds_n).map(|_| rng.unit() + 1e-3).collect();
                let total: f64 = weights.iter().sum();
                let probabilities: Vec<f64> = weights.iter().map(|w| w / total).collect();
                let (ade, fde) = joint::world_errors(&worlds, &truth);
                cases.push(json!({
                    "worlds": worlds, "truth": truth, "probabilities": probabilities,
                    "pedcast": {"ade": ade, "fde": fde, "brier_fde": joint::world_brier_fde(&fde, &probabilities),
                                "collisions": joint::collisions(&worlds, joint::COLLISION_M)},
                }));
            }
        }
    }
    let collided = cases
        .iter()
        .flat_map(|c| c["pedcast"]["collisions"].as_array().unwrap().iter().flat_map(|a| a.as_array().unwrap().clone()))
        .filter(|v| v == &json!(true))
        .count();
    assert!(collided > 0, "the cases must hold collisions");
    av2_agrees("tests/av2/check_worlds.py", &cases);
}
