//! `pedcast eval`'s joint scores: each window's samples as joint worlds (`joint`), summed the way the training
//! evaluator's `metrics.Totals` sums them: per-scene minADE and minFDE (the one sample best for the window's
//! pedestrians together, weighted by pedestrians), and the rate of predicted pedestrian–pedestrian collisions beside
//! the same rate in the true futures.

use serde::Serialize;

use crate::contract::Track;
use crate::joint::{self, BODY_OVERLAP_M, COLLISION_M};

#[derive(Debug, Clone, Default, PartialEq)]
pub struct WorldTotals {
    /// Sums over windows of the window's pedestrians × the minimum over worlds of their mean ADE (FDE).
    pub ade_scene: f64,
    pub fde_scene: f64,
    /// (pedestrian, sample) pairs that collide in their world, of all such pairs.
    pub collided: usize,
    pub cases: usize,
    /// Pedestrians whose true future collides with another's, of all pedestrians.
    pub collided_true: usize,
    /// The same two counts at `BODY_OVERLAP_M`.
    pub overlapped: usize,
    pub overlapped_true: usize,
    pub pedestrians: usize,
}

impl WorldTotals {
    /// One window: `worlds[n][s]` pedestrian n's sample s, `truth[n]` its true future.
    pub fn score(&mut self, worlds: &[Vec<Track>], truth: &[Track]) {
        let n = worlds.len();
        if n == 0 {
            return;
        }
        let (ade, fde) = joint::world_errors(worlds, truth);
        let min = |v: &[f64]| v.iter().copied().fold(f64::INFINITY, f64::min);
        self.ade_scene += n as f64 * min(&ade);
        self.fde_scene += n as f64 * min(&fde);
        let count = |radius_m| joint::collisions(worlds, radius_m).iter().flatten().filter(|&&c| c).count();
        self.collided += count(COLLISION_M);
        self.overlapped += count(BODY_OVERLAP_M);
        self.cases += n * worlds[0].len();
        let true_worlds: Vec<Vec<Track>> = truth.iter().map(|t| vec![*t]).collect();
        let count_true = |radius_m| joint::collisions(&true_worlds, radius_m).iter().filter(|c| c[0]).count();
        self.collided_true += count_true(COLLISION_M);
        self.overlapped_true += count_true(BODY_OVERLAP_M);
        self.pedestrians += n;
    }

    pub fn add(&mut self, o: &WorldTotals) {
        self.ade_scene += o.ade_scene;
        self.fde_scene += o.fde_scene;
        self.collided += o.collided;
        self.cases += o.cases;
        self.collided_true += o.collided_true;
        self.overlapped += o.overlapped;
        self.overlapped_true += o.overlapped_true;
        self.pedestrians += o.pedestrians;
    }
}

#[derive(Debug, Serialize)]
pub struct WorldReport {
    /// Per-scene (joint) minADE and minFDE: over windows, the sample best for all the window's pedestrians
    /// together, per pedestrian.
    pub ade_scene_min: f64,
    pub fde_scene_min: f64,
    /// Share of (pedestrian, sample) pairs in which the pedestrian comes within `collision_m` of another at the
    /// same step, in that sample's world (Argoverse 2's `compute_world_collisions`).
    pub collision_rate: f64,
    /// The same of the true futures (not zero where people walk side by side).
    pub collision_rate_true: f64,
    pub collision_m: f64,
    /// Both at `overlap_m`, where bodies would overlap.
    pub overlap_rate: f64,
    pub overlap_rate_true: f64,
    pub overlap_m: f64,
}

impl WorldReport {
    pub fn of(t: &WorldTotals) -> WorldReport {
        let n = t.pedestrians.max(1) as f64;
        WorldReport {
            ade_scene_min: t.ade_scene / n,
            fde_scene_min: t.fde_scene / n,
            collision_rate: t.collided as f64 / t.cases.max(1) as f64,
            collision_rate_true: t.collided_true as f64 / n,
            collision_m: COLLISION_M,
            overlap_rate: t.overlapped as f64 / t.cases.max(1) as f64,
            overlap_rate_true: t.overlapped_true as f64 / n,
            overlap_m: BODY_OVERLAP_M,
        }
    }
}
