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

/// One (pedestrian, vehicle) case: what was answered, the raw share it came from, and what happened.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Case {
    pub probability: f64,
    pub sample_share: f64,
    pub calibrated: bool,
    pub happened: bool,
}

/// Every case of the run (a few thousand on DUT val): the ranking (AUC) needs them all.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ConflictTotals {
    pub cases: Vec<Case>,
}

impl ConflictTotals {
    /// One window's forecast (asked with its vehicles' true futures as `plans`), its pedestrians' true futures by
    /// the answer's ids, and its vehicles' observations by the plans' ids.
    pub fn score(&mut self, forecast: &Forecast, truth: impl Fn(&str) -> Track, plans: &[(Plan, &[Option<[f64; 2]>])]) {
        for ped in &forecast.pedestrians {
            let own = truth(&ped.id.to_string());
            for c in ped.conflicts.iter().filter(|c| c.source == FutureSource::Plan) {
                let Some((plan, seen)) = plans.iter().find(|(p, _)| p.id == c.vehicle) else { continue };
                let happened = conflict(&[own], &true_future(plan, seen), &settings(), None).sample_share > 0.5;
                self.cases.push(Case { probability: c.probability, sample_share: c.sample_share, calibrated: c.calibrated, happened });
            }
        }
    }

    pub fn add(&mut self, o: &ConflictTotals) {
        self.cases.extend_from_slice(&o.cases);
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

/// How one set of predictions (the answered probabilities, or the raw shares) fares against what happened.
#[derive(Debug, Serialize)]
pub struct ConflictScores {
    pub mean_predicted: f64,
    /// Mean of (predicted − happened)².
    pub brier: f64,
    /// 1 − brier / brier_of_the_rate: above 0, better than always predicting the observed rate.
    pub brier_skill: Option<f64>,
    /// The area under the ROC curve (ties count half); none without both outcomes.
    pub auc: Option<f64>,
    pub bins: Vec<ConflictBin>,
}

impl ConflictScores {
    fn of(predicted: &[f64], happened: &[bool], brier_of_the_rate: f64) -> ConflictScores {
        let n = predicted.len().max(1) as f64;
        let mut sums = [(0usize, 0.0f64, 0usize); BINS];
        for (&p, &h) in predicted.iter().zip(happened) {
            let b = &mut sums[bin(p)];
            (b.0, b.1, b.2) = (b.0 + 1, b.1 + p, b.2 + h as usize);
        }
        let bins = sums
            .iter()
            .enumerate()
            .map(|(i, &(cases, total, positives))| {
                let (lo, hi) = if i == 0 { (0.0, 0.0) } else { ((i - 1) as f64 / 10.0, i as f64 / 10.0) };
                let of = |v: f64| (cases > 0).then(|| v / cases as f64);
                ConflictBin { lo, hi, cases, mean_predicted: of(total), observed_rate: of(positives as f64) }
            })
            .collect();
        let brier = predicted.iter().zip(happened).map(|(&p, &h)| (p - h as u8 as f64).powi(2)).sum::<f64>() / n;
        ConflictScores {
            mean_predicted: predicted.iter().sum::<f64>() / n,
            brier,
            brier_skill: (brier_of_the_rate > 0.0).then(|| 1.0 - brier / brier_of_the_rate),
            auc: auc(predicted, happened),
            bins,
        }
    }
}

/// The Mann-Whitney U over the cases, ties counting half: the chance that a case that conflicted was given more
/// than one that did not.
fn auc(predicted: &[f64], happened: &[bool]) -> Option<f64> {
    let mut negatives: Vec<f64> = predicted.iter().zip(happened).filter(|(_, &h)| !h).map(|(&p, _)| p).collect();
    let positives: Vec<f64> = predicted.iter().zip(happened).filter(|(_, &h)| h).map(|(&p, _)| p).collect();
    if positives.is_empty() || negatives.is_empty() {
        return None;
    }
    negatives.sort_by(f64::total_cmp);
    let wins: f64 = positives
        .iter()
        .map(|&p| {
            let below = negatives.partition_point(|&q| q < p);
            let ties = negatives.partition_point(|&q| q <= p) - below;
            below as f64 + 0.5 * ties as f64
        })
        .sum();
    Some(wins / (positives.len() * negatives.len()) as f64)
}

#[derive(Debug, Serialize)]
pub struct ConflictReport {
    /// (pedestrian, vehicle) pairs: every pedestrian with every vehicle observed at t0 whose true future covers
    /// the 12 steps.
    pub cases: usize,
    /// The share whose true futures conflicted.
    pub observed_rate: f64,
    /// The Brier of always predicting the observed rate (a forecast without skill), to compare.
    pub brier_of_the_rate: f64,
    /// How many cases were answered calibrated (all, for a model with a calibration; none without).
    pub calibrated_cases: usize,
    /// The answered probabilities (`probability`: calibrated where the model has a calibration).
    #[serde(flatten)]
    pub answered: ConflictScores,
    /// The raw sample shares (`sample_share`), scored the same way.
    pub raw: ConflictScores,
    pub margin_m: f64,
    pub footprint_m: [f64; 2],
}

impl ConflictReport {
    pub fn of(t: &ConflictTotals) -> ConflictReport {
        let happened: Vec<bool> = t.cases.iter().map(|c| c.happened).collect();
        let rate = happened.iter().filter(|&&h| h).count() as f64 / t.cases.len().max(1) as f64;
        let brier_of_the_rate = rate * (1.0 - rate);
        let answered = ConflictScores::of(&t.cases.iter().map(|c| c.probability).collect::<Vec<_>>(), &happened, brier_of_the_rate);
        let raw = ConflictScores::of(&t.cases.iter().map(|c| c.sample_share).collect::<Vec<_>>(), &happened, brier_of_the_rate);
        ConflictReport {
            cases: t.cases.len(),
            observed_rate: rate,
            brier_of_the_rate,
            calibrated_cases: t.cases.iter().filter(|c| c.calibrated).count(),
            answered,
            raw,
            margin_m: DEFAULT_MARGIN_M,
            footprint_m: [DEFAULT_FOOTPRINT.length, DEFAULT_FOOTPRINT.width],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn probabilities_fall_in_the_zero_bin_or_their_tenth_and_are_scored_raw_and_answered() {
        assert_eq!([0.0, 0.05, 0.1, 0.15, 0.95, 1.0].map(bin), [0, 1, 1, 2, 10, 10]);
        let case = |probability, sample_share, happened| Case { probability, sample_share, calibrated: true, happened };
        // three misses the shares put at 0, 0 and 0.5, one conflict at 1; calibrated, 0.01, 0.01, 0.2 and 0.8
        let t = ConflictTotals { cases: vec![case(0.01, 0.0, false), case(0.01, 0.0, false), case(0.2, 0.5, false), case(0.8, 1.0, true)] };
        let r = ConflictReport::of(&t);
        assert_eq!((r.cases, r.calibrated_cases, r.observed_rate, r.brier_of_the_rate), (4, 4, 0.25, 0.1875));
        assert!((r.raw.brier - 0.0625).abs() < 1e-12 && (r.answered.brier - (0.0001 * 2.0 + 0.04 + 0.04) / 4.0).abs() < 1e-12);
        assert!((r.raw.brier_skill.unwrap() - (1.0 - 0.0625 / 0.1875)).abs() < 1e-12);
        assert_eq!((r.answered.auc, r.raw.auc), (Some(1.0), Some(1.0)));
        assert_eq!((r.raw.bins[0].cases, r.raw.bins[5].cases, r.raw.bins[10].observed_rate), (2, 1, Some(1.0)));
        assert_eq!((r.answered.bins[0].cases, r.answered.bins[1].cases, r.answered.bins[1].mean_predicted), (0, 2, Some(0.01)));
        // ties count half: a conflict given 0 beside two misses given 0
        let tied = ConflictTotals { cases: vec![case(0.0, 0.0, false), case(0.0, 0.0, false), case(0.0, 0.0, true), case(0.5, 0.5, false)] };
        assert_eq!(ConflictReport::of(&tied).answered.auc, Some(1.0 / 3.0));
        assert_eq!(ConflictReport::of(&ConflictTotals { cases: vec![case(0.3, 0.3, false)] }).answered.auc, None);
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
