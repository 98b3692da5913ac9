//! `pedcast eval`'s joint scores: each window's samples as joint worlds (`joint`), summed the way the training
//! evaluator's `metrics.Totals` sums them: per-scene minADE and minFDE (the one sample best for the window's
//! pedestrians together, weighted by pedestrians), and the rate of predicted pedestrian–pedestrian collisions beside
//! the same rate in the true futures; with `--modes K`, also the samples as at most K scene-level modes
//! (`joint::reduce_worlds`, as `output.worlds` answers them), scored by Argoverse 2's world brier-minFDE.

use serde::Serialize;

use crate::contract::Track;
use crate::joint::{self, BODY_OVERLAP_M, COLLISION_M};
use crate::modes::SERVED_RADIUS_M;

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
    /// With K scene-level modes: sums over windows of the window's pedestrians × the minimum over its worlds of
    /// the world's FDE (and of its brier-FDE, with the worlds' probabilities).
    pub fde_worlds: f64,
    pub brier_fde_worlds: f64,
}

impl WorldTotals {
    /// One window: `worlds[n][s]` pedestrian n's sample s, `truth[n]` its true future; `modes`: K scene-level
    /// modes to score.
    pub fn score(&mut self, worlds: &[Vec<Track>], truth: &[Track], modes: Option<usize>) {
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
        if let Some(k) = modes {
            let modes = joint::reduce_worlds(worlds, k, SERVED_RADIUS_M);
            let chosen: Vec<f64> = modes.iter().map(|w| fde[w.sample as usize]).collect();
            let probabilities: Vec<f64> = modes.iter().map(|w| w.probability).collect();
            self.fde_worlds += n as f64 * min(&chosen);
            self.brier_fde_worlds += n as f64 * min(&joint::world_brier_fde(&chosen, &probabilities));
        }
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
        self.fde_worlds += o.fde_worlds;
        self.brier_fde_worlds += o.brier_fde_worlds;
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
    /// With `--modes K`: the samples as at most K scene-level modes (`output.worlds`), Argoverse 2's world minFDE
    /// and world brier-minFDE (per pedestrian, over windows).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub world_modes_fde_min: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub world_modes_brier_fde_min: Option<f64>,
}

impl WorldReport {
    pub fn of(t: &WorldTotals, modes: Option<usize>) -> WorldReport {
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
            world_modes_fde_min: modes.map(|_| t.fde_worlds / n),
            world_modes_brier_fde_min: modes.map(|_| t.brier_fde_worlds / n),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::contract::PRED_LEN;

    fn still(x: f64) -> Track {
        [[x, 0.0]; PRED_LEN]
    }

    #[test]
    fn scene_level_modes_score_their_worlds_fde_with_their_probability() {
        // One pedestrian, four samples: three near the truth (0), one 10 m off; as 2 worlds of 3/4 and 1/4.
        let worlds = vec![vec![still(0.5), still(0.6), still(10.0), still(0.7)]];
        let mut t = WorldTotals::default();
        t.score(&worlds, &[still(0.0)], Some(2));
        let r = WorldReport::of(&t, Some(2));
        // NMS picks the densest first: sample 0 (three within 1.5 m), then sample 2.
        assert_eq!(r.world_modes_fde_min, Some(0.5));
        assert_eq!(r.world_modes_brier_fde_min, Some(0.5 + 0.25f64.powi(2)));
        // without K, no world modes
        assert_eq!(WorldReport::of(&t, None).world_modes_fde_min, None);
    }
}
