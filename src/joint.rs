//! Scores of a scene's forecast as joint worlds: sample s of every pedestrian together is one possible future of
//! the scene (world s), as Argoverse 2's multi-agent metrics read a submission (`compute_world_ade`,
//! `compute_world_fde`, `compute_world_brier_fde`, `compute_world_collisions`; `tests/av2.rs` holds these to them).

use crate::contract::{Track, PRED_LEN};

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
}
