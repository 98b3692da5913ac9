//! `pedcast eval`'s coverage of the 90% ellipses (issue 44): the share of true positions inside each step's 90%
//! ellipse of the `gaussian` answer, as served (scaled by the model's `pedcast.gaussian_scale`) and as the
//! samples' own covariance makes it, over all steps and per step. The online `coverage_90` is the served one.

use serde::Serialize;

use crate::contract::{Track, PRED_LEN};
use crate::modes::StepGaussian;

/// Pedestrians whose true positions were inside the ellipse at each step, served and unscaled.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct EllipseTotals {
    pub pedestrians: usize,
    pub inside: [usize; PRED_LEN],
    pub inside_unscaled: [usize; PRED_LEN],
}

impl EllipseTotals {
    /// One pedestrian's answered Gaussians (one a step) against its true future.
    pub fn score(&mut self, gaussians: &[StepGaussian], truth: &Track) {
        if gaussians.len() != PRED_LEN {
            return;
        }
        self.pedestrians += 1;
        for (k, (g, t)) in gaussians.iter().zip(truth).enumerate() {
            self.inside[k] += g.holds_90(*t) as usize;
            self.inside_unscaled[k] += g.unscaled().holds_90(*t) as usize;
        }
    }

    pub fn add(&mut self, o: &EllipseTotals) {
        self.pedestrians += o.pedestrians;
        for k in 0..PRED_LEN {
            self.inside[k] += o.inside[k];
            self.inside_unscaled[k] += o.inside_unscaled[k];
        }
    }
}

/// The share of true positions inside the 90% ellipse, over the 12 steps and at each.
#[derive(Debug, Serialize)]
pub struct Coverage {
    pub coverage_90: f64,
    pub per_step: [f64; PRED_LEN],
}

impl Coverage {
    fn of(inside: &[usize; PRED_LEN], pedestrians: usize) -> Coverage {
        let n = pedestrians.max(1) as f64;
        let per_step = inside.map(|c| c as f64 / n);
        Coverage { coverage_90: per_step.iter().sum::<f64>() / PRED_LEN as f64, per_step }
    }
}

#[derive(Debug, Serialize)]
pub struct EllipseReport {
    pub pedestrians: usize,
    /// The ellipses as answered.
    #[serde(flatten)]
    pub served: Coverage,
    /// Of the samples' own covariance (`cov / scale`).
    pub unscaled: Coverage,
}

impl EllipseReport {
    pub fn of(t: &EllipseTotals) -> EllipseReport {
        EllipseReport { pedestrians: t.pedestrians, served: Coverage::of(&t.inside, t.pedestrians), unscaled: Coverage::of(&t.inside_unscaled, t.pedestrians) }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_wider_ellipse_holds_what_the_samples_own_misses_and_both_are_counted_per_step() {
        let truth: Track = [[1.0, 0.0]; PRED_LEN];
        // samples at x = ±0.2: variance 0.08 · 2/1 along x; the truth 1 m out is outside that ellipse
        let samples: Vec<Track> = vec![[[-0.2, 0.0]; PRED_LEN], [[0.2, 0.0]; PRED_LEN], [[0.0, 0.1]; PRED_LEN], [[0.0, -0.1]; PRED_LEN]];
        let own = crate::modes::gaussians(&samples);
        let served: Vec<StepGaussian> = own.iter().enumerate().map(|(k, g)| g.scaled(if k < 6 { 1.0 } else { 100.0 })).collect();
        let mut t = EllipseTotals::default();
        t.score(&served, &truth);
        t.score(&own, &truth);
        let r = EllipseReport::of(&t);
        assert_eq!((r.pedestrians, r.unscaled.coverage_90), (2, 0.0));
        assert_eq!((r.served.per_step[0], r.served.per_step[6], r.served.coverage_90), (0.0, 0.5, 0.25));
    }
}
