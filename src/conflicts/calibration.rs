//! A model's calibration of its conflict probabilities (issue 43): two monotone maps from a sample share to a
//! probability, one for the share at some step (`probability`) and one for the share at a step (`per_step`),
//! fitted on DUT select and stored in the file's metadata as `pedcast.conflict_calibration`
//! (training/pedcast_train/conflict_calibration.py fits them; models/MODELS.md, "Conflicts", says how well they
//! hold on DUT val).
//!
//! The maps were fitted on conflicts at the default footprint and margin, so they apply there only: a conflict
//! with another footprint or margin is answered with its raw shares, and says so (`Conflict::calibrated`).

use serde::{Deserialize, Serialize};

use crate::contract::PRED_LEN;

/// The metadata key that holds it.
pub const KEY: &str = "pedcast.conflict_calibration";

/// The two maps, each a probability at each of the increasing shares `share` (0 first, 1 last), read between
/// them on the straight line; and how they were made.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ConflictCalibration {
    /// `isotonic` or `logistic`: the method select chose.
    pub method: String,
    /// The data it was fitted on (`dut select`).
    pub fitted_on: String,
    /// How many (pedestrian, vehicle) cases it was fitted on.
    pub cases: u64,
    pub share: Vec<f64>,
    pub at_some_step: Vec<f64>,
    pub per_step: Vec<f64>,
}

impl ConflictCalibration {
    /// It, checked (the metadata value as read, `engine::contract_check`): what a file says is what it is served
    /// as, or the file is refused.
    pub fn checked(self) -> Result<ConflictCalibration, String> {
        let c = self;
        let n = c.share.len();
        if n < 2 || c.at_some_step.len() != n || c.per_step.len() != n {
            return Err(format!("metadata {KEY}: share, at_some_step and per_step need one value each at 2 or more shares"));
        }
        if c.share[0] != 0.0 || c.share[n - 1] != 1.0 || c.share.windows(2).any(|w| w[0].partial_cmp(&w[1]) != Some(std::cmp::Ordering::Less)) {
            return Err(format!("metadata {KEY}: share must rise from 0 to 1"));
        }
        for (name, map) in [("at_some_step", &c.at_some_step), ("per_step", &c.per_step)] {
            if map.iter().any(|p| !(0.0..=1.0).contains(p)) || map.windows(2).any(|w| w[0] > w[1]) {
                return Err(format!("metadata {KEY}: {name} must be probabilities that never fall as the share rises"));
            }
        }
        Ok(c)
    }

    /// The probabilities of shares `any` (at some step) and `steps` (at each step). That at some step is never
    /// below that at any one step: the two maps are fitted apart, and a pedestrian inside at step k is inside at
    /// some step.
    pub fn apply(&self, any: f64, steps: &[f64; PRED_LEN]) -> (f64, [f64; PRED_LEN]) {
        let per_step = steps.map(|s| interpolate(&self.share, &self.per_step, s));
        let probability = per_step.iter().fold(interpolate(&self.share, &self.at_some_step, any), |a, &b| a.max(b));
        (probability, per_step)
    }
}

/// `ys` at `x` on the straight lines between the points (`xs` rising from 0 to 1).
fn interpolate(xs: &[f64], ys: &[f64], x: f64) -> f64 {
    let x = x.clamp(0.0, 1.0);
    let i = xs.partition_point(|&v| v <= x).clamp(1, xs.len() - 1);
    let (x0, x1, y0, y1) = (xs[i - 1], xs[i], ys[i - 1], ys[i]);
    y0 + (y1 - y0) * (x - x0) / (x1 - x0)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn maps(at_some_step: &[f64], per_step: &[f64]) -> ConflictCalibration {
        let share = vec![0.0, 0.5, 1.0];
        ConflictCalibration {
            method: "isotonic".into(),
            fitted_on: "dut select".into(),
            cases: 10,
            share,
            at_some_step: at_some_step.to_vec(),
            per_step: per_step.to_vec(),
        }
    }

    #[test]
    fn shares_are_read_on_the_lines_between_the_points_and_at_some_step_is_never_below_a_step() {
        let c = maps(&[0.01, 0.2, 0.6], &[0.0, 0.5, 0.9]).checked().unwrap();
        assert_eq!(interpolate(&c.share, &c.at_some_step, 0.0), 0.01);
        assert!((interpolate(&c.share, &c.at_some_step, 0.25) - 0.105).abs() < 1e-12);
        assert_eq!(interpolate(&c.share, &c.at_some_step, 1.0), 0.6);
        let mut steps = [0.0; PRED_LEN];
        let (p, per_step) = c.apply(0.5, &steps);
        assert_eq!((p, per_step[0]), (0.2, 0.0));
        steps[3] = 0.5; // inside at step 4 in half the samples: 0.5 at that step, so at least 0.5 at some step
        let (p, per_step) = c.apply(0.5, &steps);
        assert_eq!((p, per_step[3]), (0.5, 0.5));
    }

    #[test]
    fn a_map_that_is_not_monotone_probabilities_over_shares_from_0_to_1_is_refused() {
        let mut uneven = maps(&[0.0, 0.2, 0.6], &[0.0, 0.5, 0.9]);
        uneven.share = vec![0.0, 0.5, 0.9];
        for (bad, says) in [
            (maps(&[0.3, 0.2, 0.6], &[0.0, 0.5, 0.9]), "at_some_step must be probabilities"),
            (maps(&[0.0, 0.2, 1.5], &[0.0, 0.5, 0.9]), "at_some_step must be probabilities"),
            (maps(&[0.0, 0.2, 0.6], &[0.0, f64::NAN, 0.9]), "per_step must be probabilities"),
            (maps(&[0.0, 0.2, 0.6], &[0.0, 0.5]), "one value each"),
            (uneven, "rise from 0 to 1"),
        ] {
            let e = bad.checked().unwrap_err();
            assert!(e.contains(says) && e.contains(KEY), "{e}");
        }
    }
}
