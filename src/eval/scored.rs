//! `pedcast eval --modes K`: each pedestrian's samples reduced to at most K modes (`modes::reduce`), scored as
//! Argoverse 2 scores them (`modes::score`), and their probabilities' calibration as the model makes them and as
//! others would (`--temperatures` × `--distance-weights`), for fitting it.

use serde::Serialize;

use crate::contract::PRED_LEN;
use crate::modes::{self, ModeCalibration, Reduction};
use crate::scene::Track;

/// What to score besides the samples: their reduction to at most K modes, with probabilities by each of
/// `calibrations` (the first, the model's own, is what the brier-minFDE uses).
#[derive(Debug, Clone)]
pub struct ModesScored {
    pub k: usize,
    pub how: Reduction,
    pub calibrations: Vec<ModeCalibration>,
}

pub type ModesToScore = Option<ModesScored>;

/// Sums over pedestrian-windows of the modes' scores, of how many modes each had, and the calibration at each
/// temperature scored.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ModesTotals {
    pub pedestrians: usize,
    pub ade: f64,
    pub fde: f64,
    pub misses: usize,
    pub brier_fde: f64,
    pub count: usize,
    pub calibration: Vec<modes::Calibration>,
}

impl ModesTotals {
    /// One pedestrian: its samples and its true future (12 positions).
    pub fn score(&mut self, samples: &[Track], truth: &[[f64; 2]], scored: &ModesScored) {
        let reduced = modes::reduce(samples, scored.k, scored.how);
        let trajectories: Vec<Track> = reduced.iter().map(|m| m.trajectory).collect();
        let truth: Track = std::array::from_fn(|k| truth[k.min(PRED_LEN - 1)]);
        let at: Vec<Vec<f64>> = scored.calibrations.iter().map(|&c| modes::calibrated(&reduced, c)).collect();
        let s = modes::score(&trajectories, &at[0], &truth);
        self.calibration.resize(at.len(), modes::Calibration::default());
        for (c, probabilities) in self.calibration.iter_mut().zip(&at) {
            c.add(probabilities, s.best);
        }
        self.pedestrians += 1;
        self.ade += s.min_ade;
        self.fde += s.min_fde;
        self.misses += s.missed as usize;
        self.brier_fde += s.brier_min_fde;
        self.count += reduced.len();
    }

    pub fn add(&mut self, o: &ModesTotals) {
        self.pedestrians += o.pedestrians;
        self.ade += o.ade;
        self.fde += o.fde;
        self.misses += o.misses;
        self.brier_fde += o.brier_fde;
        self.count += o.count;
        self.calibration.resize(o.calibration.len().max(self.calibration.len()), modes::Calibration::default());
        for (a, b) in self.calibration.iter_mut().zip(&o.calibration) {
            a.merge(b);
        }
    }
}

#[derive(Debug, Serialize)]
pub struct ModesReport {
    pub k: usize,
    pub reduction: String,
    pub min_ade: f64,
    pub min_fde: f64,
    /// Share of pedestrian-windows whose min FDE over the modes is above `modes::MISS_M`.
    pub miss_rate: f64,
    pub brier_min_fde: f64,
    /// Modes per pedestrian, on average (fewer than K where the samples have fewer distinct trajectories).
    pub modes_per_pedestrian: f64,
    /// The model's calibration (`pedcast.mode_temperature`, `pedcast.mode_distance_weight`), which the figures
    /// above use.
    pub temperature: f64,
    pub distance_weight: f64,
    /// How well the probabilities say which mode ends closest, by the model's calibration, then by each of
    /// `--temperatures` × `--distance-weights` (temperature 1 and weight 0 are the raw shares).
    pub calibration: Vec<CalibrationReport>,
}

#[derive(Debug, Serialize)]
pub struct CalibrationReport {
    pub temperature: f64,
    pub distance_weight: f64,
    /// The expected calibration error over 10 equal-width bins.
    pub ece: f64,
    /// The mean negative log probability of the mode that ends closest.
    pub nll: f64,
    /// The reliability diagram behind `ece`, per bin of probability [i/10, (i+1)/10): its modes, their summed
    /// probability and how many ended closest: what the ECE of several runs adds up (`scripts/modes_report.py` adds
    /// 8 draws of the samples, one seed each).
    pub bins: Vec<modes::CalibrationBin>,
}

impl ModesReport {
    pub fn of(t: &ModesTotals, to_score: &ModesToScore) -> Option<ModesReport> {
        let s = to_score.as_ref()?;
        let n = t.pedestrians.max(1) as f64;
        Some(ModesReport {
            k: s.k,
            reduction: format!("{:?}", s.how),
            min_ade: t.ade / n,
            min_fde: t.fde / n,
            miss_rate: t.misses as f64 / n,
            brier_min_fde: t.brier_fde / n,
            modes_per_pedestrian: t.count as f64 / n,
            temperature: s.calibrations[0].temperature,
            distance_weight: s.calibrations[0].distance_weight,
            calibration: s
                .calibrations
                .iter()
                .zip(&t.calibration)
                .map(|(&m, c)| CalibrationReport { temperature: m.temperature, distance_weight: m.distance_weight, ece: c.ece(), nll: c.nll(), bins: c.bins() })
                .collect(),
        })
    }
}
