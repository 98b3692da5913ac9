//! Scores of a scene's forecast as joint worlds: sample s of every pedestrian together is one possible future of
//! the scene (world s), as Argoverse 2's multi-agent metrics read a submission (`compute_world_ade`,
//! `compute_world_fde`, `compute_world_brier_fde`, `compute_world_collisions`; `tests/it/av2.rs` holds these to them).

use serde::{Deserialize, Serialize};

use crate::contract::{Track, PRED_LEN};

/// A scene-level mode: world `sample` (sample s of every pedestrian, one coherent future of the scene) standing
/// for the worlds `samples`, and how likely it is: Argoverse 2's K joint worlds of a scenario, with one
/// probability vector shared by all its tracks.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct World {
    /// The share of the samples it stands for (the worlds of a scene sum to 1).
    pub probability: f64,
    /// The sample whose every pedestrian makes this world: each pedestrian's trajectory in it is that sample.
    pub sample: u32,
    /// Indices of the samples it stands for, ascending (`sample` among them).
    pub samples: Vec<u32>,
}

/// Pedestrians' centres closer than this at the same step collide: Argoverse 2's `collision_threshold_m`, made for
/// vehicles. In DUT's crowds most pedestrians come that close to someone within 4.8 s, truly as in forecasts.
pub const COLLISION_M: f64 = 1.0;
/// Closer than this, two people's bodies overlap (a shoulder width is about 0.45 m): a collision no pedestrian
/// walks into, rare in the truth.
pub const BODY_OVERLAP_M: f64 = 0.3;

fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
}

/// Per world, the mean over the pedestrians of their ADE and of their FDE. `worlds[n][s]` is pedestrian n's
/// trajectory in world s, `truth[n]` its true future.
pub fn world_errors(worlds: &[Vec<Track>], truth: &[Track]) -> (Vec<f64>, Vec<f64>) {
    let k = worlds.first().map_or(0, Vec::len);
    let n = worlds.len().max(1) as f64;
    let (mut ade, mut fde) = (vec![0.0; k], vec![0.0; k]);
    for (samples, gt) in worlds.iter().zip(truth) {
        for (s, t) in samples.iter().enumerate() {
            let errs: Vec<f64> = t.iter().zip(gt).map(|(p, g)| dist(*p, *g)).collect();
            ade[s] += errs.iter().sum::<f64>() / PRED_LEN as f64 / n;
            fde[s] += errs[PRED_LEN - 1] / n;
        }
    }
    (ade, fde)
}

/// Per world, the mean over the pedestrians of their FDE plus (1 − the world's probability)², Argoverse 2's
/// brier-FDE of world-level probabilities.
pub fn world_brier_fde(world_fde: &[f64], probabilities: &[f64]) -> Vec<f64> {
    world_fde.iter().zip(probabilities).map(|(f, p)| f + (1.0 - p).powi(2)).collect()
}

/// At most `k` scene-level modes of the worlds `worlds[n][s]`, most probable first (ties: the one whose first
/// sample comes first): endpoint non-maximum suppression as `modes::reduce` does per pedestrian, on the worlds'
/// distance, the mean over pedestrians of their endpoints' distance. The world with the most others within
/// `radius_m` is a mode, those within the radius are suppressed, and so on; every world then goes to the mode
/// nearest it, whose probability is its share. None for a scene without pedestrians.
pub fn reduce_worlds(worlds: &[Vec<Track>], k: usize, radius_m: f64) -> Vec<World> {
    let s = worlds.first().map_or(0, Vec::len);
    if worlds.is_empty() || s == 0 || k == 0 {
        return Vec::new();
    }
    let apart = |a: usize, b: usize| worlds.iter().map(|t| dist(t[a][PRED_LEN - 1], t[b][PRED_LEN - 1])).sum::<f64>() / worlds.len() as f64;
    let distance: Vec<Vec<f64>> = (0..s).map(|a| (0..s).map(|b| apart(a, b)).collect()).collect();
    let density: Vec<usize> = distance.iter().map(|row| row.iter().filter(|&&d| d <= radius_m).count()).collect();
    let mut order: Vec<usize> = (0..s).collect();
    order.sort_by(|&a, &b| density[b].cmp(&density[a]).then(a.cmp(&b)));
    let mut chosen: Vec<usize> = Vec::new();
    for a in order {
        if chosen.len() == k {
            break;
        }
        if chosen.iter().all(|&c| distance[c][a] > radius_m) {
            chosen.push(a);
        }
    }
    let nearest = |a: usize| (0..chosen.len()).min_by(|&x, &y| distance[a][chosen[x]].total_cmp(&distance[a][chosen[y]])).expect("one chosen");
    let assignment: Vec<usize> = (0..s).map(nearest).collect();
    let mut modes: Vec<World> = chosen
        .iter()
        .enumerate()
        .map(|(c, &sample)| {
            let samples: Vec<u32> = (0..s).filter(|&a| assignment[a] == c).map(|a| a as u32).collect();
            World { probability: samples.len() as f64 / s as f64, sample: sample as u32, samples }
        })
        .collect();
    modes.sort_by(|a, b| b.samples.len().cmp(&a.samples.len()).then(a.samples[0].cmp(&b.samples[0])));
    modes
}

/// `[n][s]`: whether pedestrian n comes closer than `radius_m` to another pedestrian at the same step in world s.
pub fn collisions(worlds: &[Vec<Track>], radius_m: f64) -> Vec<Vec<bool>> {
    worlds
        .iter()
        .enumerate()
        .map(|(n, own)| {
            own.iter()
                .enumerate()
                .map(|(s, t)| {
                    worlds.iter().enumerate().filter(|&(m, _)| m != n).any(|(_, other)| t.iter().zip(&other[s]).any(|(a, b)| dist(*a, *b) < radius_m))
                })
                .collect()
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn still(x: f64) -> Track {
        [[x, 0.0]; PRED_LEN]
    }

    #[test]
    fn worlds_score_their_pedestrians_together() {
        // Two pedestrians, two worlds: world 0 right for a, wrong for b; world 1 the other way, less so.
        let worlds = vec![vec![still(0.0), still(1.0)], vec![still(12.0), still(10.0)]];
        let truth = [still(0.0), still(10.0)];
        let (ade, fde) = world_errors(&worlds, &truth);
        assert_eq!((ade, fde.clone()), (vec![1.0, 0.5], vec![1.0, 0.5]));
        assert_eq!(world_brier_fde(&fde, &[0.25, 0.75]), vec![1.5625, 0.5625]);
        // In world 0 they stand 12 m apart; in world 1, 9 m: no collision at 1 m, both at 12.5 m.
        assert_eq!(collisions(&worlds, COLLISION_M), vec![vec![false, false], vec![false, false]]);
        assert_eq!(collisions(&worlds, 12.5), vec![vec![true, true], vec![true, true]]);
        let close = vec![vec![still(0.0)], vec![still(0.5)], vec![still(5.0)]];
        assert_eq!(collisions(&close, COLLISION_M), vec![vec![true], vec![true], vec![false]]);
    }

    #[test]
    fn worlds_reduce_by_their_pedestrians_together() {
        // Two pedestrians, five worlds: worlds 0, 2 and 3 alike (within 1 m on average), 1 and 4 apart from them
        // and from each other. Pedestrian b alone would put world 1 with 0, 2, 3 (its endpoints agree there).
        let a = vec![still(0.0), still(10.0), still(0.4), still(0.2), still(-10.0)];
        let b = vec![still(5.0), still(5.0), still(5.5), still(5.1), still(-5.0)];
        let worlds = vec![a, b];
        let got = reduce_worlds(&worlds, 6, 1.0);
        assert_eq!(got.iter().map(|w| (w.sample, w.samples.clone())).collect::<Vec<_>>(), vec![(0, vec![0, 2, 3]), (1, vec![1]), (4, vec![4])]);
        assert_eq!(got.iter().map(|w| w.probability).collect::<Vec<_>>(), vec![0.6, 0.2, 0.2]);
        // k = 2: the third world goes to the nearer of the two chosen
        let two = reduce_worlds(&worlds, 2, 1.0);
        assert_eq!((two.len(), two.iter().map(|w| w.samples.len()).sum::<usize>()), (2, 5));
        assert!(reduce_worlds(&[], 3, 1.0).is_empty());
        // identical worlds (a deterministic model): one of probability 1
        let same = vec![vec![still(1.0); 4]];
        assert_eq!(reduce_worlds(&same, 3, 1.5), vec![World { probability: 1.0, sample: 0, samples: vec![0, 1, 2, 3] }]);
    }
}
