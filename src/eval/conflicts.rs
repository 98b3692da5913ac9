//! `pedcast eval`'s conflict calibration (issue 27): each vehicle observed at t0 whose true future covers the 12
//! steps is sent as its own plan (its true future), and each pedestrian's predicted conflict probability with it
//! (`output.conflicts` at the defaults) is set against what happened: whether the pedestrian's true future came
//! inside the vehicle's true footprint, grown by the margin, at some step. The training evaluator's
//! `metrics.Totals.add_conflicts` computes the same; `tests/it/cli.rs` holds the two together.

use serde::Serialize;

use crate::conflicts::{conflict, ConflictSettings, FutureSource, VehicleFuture, DEFAULT_FOOTPRINT, DEFAULT_MARGIN_M, DEFAULT_THRESHOLD};
use crate::contract::{Track, OBS_LEN, PRED_LEN};
use crate::scene::{Forecast, Plan};

/// Reliability bins of the predicted probability: exactly 0 (most cases: positives are rare), then tenths.
pub const BINS: usize = 11;

fn bin(p: f64) -> usize {
    if p <= 0.0 {
        0
    } else {
        ((p * 10.0).ceil() as usize).clamp(1, 10)
    }
}

/// The conflict settings calibrated: the defaults an answer gets.
pub fn settings() -> ConflictSettings {
    ConflictSettings { margin: DEFAULT_MARGIN_M, threshold: DEFAULT_THRESHOLD }
}

/// A window's vehicle as a plan of its true future, where it is observed at t0 and its future covers the 12 steps.
pub fn true_plan(id: &str, seen: &[Option<[f64; 2]>]) -> Option<Plan> {
    seen[OBS_LEN - 1]?;
    let path: Option<Vec<[f64; 2]>> = seen[OBS_LEN..OBS_LEN + PRED_LEN].iter().copied().collect();
    Some(Plan { id: id.to_string(), path: path?, footprint: None })
}

/// The vehicle's true future as the service builds a plan's (`validate::plans::futures`).
fn true_future(plan: &Plan, seen: &[Option<[f64; 2]>]) -> VehicleFuture {
    let last = seen[OBS_LEN - 1].expect("a plan's vehicle is observed at t0");
    let path: Track = std::array::from_fn(|k| plan.path[k]);
    VehicleFuture::observed(plan.id.clone(), path, last, seen[OBS_LEN - 2], DEFAULT_FOOTPRINT, FutureSource::Plan)
}

#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct BinSums {
    pub cases: usize,
    pub predicted: f64,
    pub positives: usize,
}

/// Sums over (pedestrian, vehicle) cases.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ConflictTotals {
    pub cases: usize,
    pub positives: usize,
    pub predicted: f64,
    pub squared_error: f64,
    pub bins: [BinSums; BINS],
}

impl ConflictTotals {
    /// One window's forecast (asked with its vehicles' true futures as `plans`), its pedestrians' true futures by
    /// the answer's ids, and its vehicles' observations by the plans' ids.
    pub fn score(&mut self, forecast: &Forecast, truth: impl Fn(&str) -> Track, plans: &[(Plan, &[Option<[f64; 2]>])]) {
        for ped in &forecast.pedestrians {
            let own = truth(&ped.id.to_string());
            for c in ped.conflicts.iter().filter(|c| c.source == FutureSource::Plan) {
                let Some((plan, seen)) = plans.iter().find(|(p, _)| p.id == c.vehicle) else { continue };
                let happened = conflict(&[own], &true_future(plan, seen), &settings()).probability > 0.5;
                self.cases += 1;
                self.positives += happened as usize;
                self.predicted += c.probability;
                self.squared_error += (c.probability - happened as u8 as f64).powi(2);
                let b = &mut self.bins[bin(c.probability)];
                b.cases += 1;
                b.predicted += c.probability;
                b.positives += happened as usize;
            }
        }
    }

    pub fn add(&mut self, o: &ConflictTotals) {
        self.cases += o.cases;
        self.positives += o.positives;
        self.predicted += o.predicted;
        self.squared_error += o.squared_error;
        for (a, b) in self.bins.iter_mut().zip(&o.bins) {
            a.cases += b.cases;
            a.predicted += b.predicted;
            a.positives += b.positives;
        }
    }
}

#[derive(Debug, Serialize)]
pub struct ConflictBin {
    /// The bin's probabilities: (lo, hi], and [0, 0] for exactly 0.
    pub lo: f64,
    pub hi: f64,
    pub cases: usize,
    pub mean_predicted: Option<f64>,
    pub observed_rate: Option<f64>,
}

#[derive(Debug, Serialize)]
pub struct ConflictReport {
    /// (pedestrian, vehicle) pairs: every pedestrian with every vehicle observed at t0 whose true future covers
    /// the 12 steps.
    pub cases: usize,
    /// The share whose true futures conflicted.
    pub observed_rate: f64,
    pub mean_predicted: f64,
    /// Mean of (predicted − happened)²; and the same for always predicting the observed rate (a forecast without
    /// skill), to compare.
    pub brier: f64,
    pub brier_of_the_rate: f64,
    pub bins: Vec<ConflictBin>,
    pub margin_m: f64,
    pub footprint_m: [f64; 2],
}

impl ConflictReport {
    pub fn of(t: &ConflictTotals) -> ConflictReport {
        let n = t.cases.max(1) as f64;
        let rate = t.positives as f64 / n;
        let bins = t
            .bins
            .iter()
            .enumerate()
            .map(|(i, b)| {
                let (lo, hi) = if i == 0 { (0.0, 0.0) } else { ((i - 1) as f64 / 10.0, i as f64 / 10.0) };
                let of = |v: f64| (b.cases > 0).then(|| v / b.cases as f64);
                ConflictBin { lo, hi, cases: b.cases, mean_predicted: of(b.predicted), observed_rate: of(b.positives as f64) }
            })
            .collect();
        ConflictReport {
            cases: t.cases,
            observed_rate: rate,
            mean_predicted: t.predicted / n,
            brier: t.squared_error / n,
            brier_of_the_rate: rate * (1.0 - rate),
            bins,
            margin_m: DEFAULT_MARGIN_M,
            footprint_m: [DEFAULT_FOOTPRINT.length, DEFAULT_FOOTPRINT.width],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn probabilities_fall_in_the_zero_bin_or_their_tenth() {
        assert_eq!([0.0, 0.05, 0.1, 0.15, 0.95, 1.0].map(bin), [0, 1, 1, 2, 10, 10]);
        let mut t = ConflictTotals::default();
        t.bins[0] = BinSums { cases: 3, predicted: 0.0, positives: 0 };
        t.bins[10] = BinSums { cases: 1, predicted: 1.0, positives: 1 };
        (t.cases, t.positives, t.squared_error) = (4, 1, 0.0);
        let r = ConflictReport::of(&t);
        assert_eq!((r.observed_rate, r.brier, r.brier_of_the_rate), (0.25, 0.0, 0.1875));
        assert_eq!((r.bins[0].cases, r.bins[1].mean_predicted, r.bins[10].observed_rate), (3, None, Some(1.0)));
    }

    #[test]
    fn a_true_plan_needs_the_vehicle_at_t0_and_its_whole_future() {
        let mut seen: Vec<Option<[f64; 2]>> = (0..20).map(|k| Some([k as f64, 0.0])).collect();
        assert_eq!(true_plan("v1", &seen).unwrap().path[11], [19.0, 0.0]);
        seen[19] = None;
        assert!(true_plan("v1", &seen).is_none());
        seen[19] = Some([19.0, 0.0]);
        seen[7] = None;
        assert!(true_plan("v1", &seen).is_none());
    }
}
