//! `pedcast eval --modes K`: each pedestrian's samples reduced to at most K modes (`modes::reduce`), scored as
//! Argoverse 2 scores them (`modes::score`), and their probabilities' calibration at the model's temperature and
//! at others (`--temperatures`), for fitting it.

use serde::Serialize;

use crate::contract::PRED_LEN;
use crate::modes::{self, Reduction};
use crate::scene::Track;

/// What to score besides the samples: their reduction to at most K modes, with probabilities at each of
/// `temperatures` (the first, the model's own, is what the brier-minFDE uses).
#[derive(Debug, Clone)]
pub struct ModesScored {
    pub k: usize,
    pub how: Reduction,
    pub temperatures: Vec<f64>,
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
        let shares: Vec<f64> = reduced.iter().map(|m| m.probability).collect();
        let truth: Track = std::array::from_fn(|k| truth[k.min(PRED_LEN - 1)]);
        let at: Vec<Vec<f64>> = scored.temperatures.iter().map(|&t| modes::calibrated(&shares, t)).collect();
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
    /// The model's temperature (`pedcast.mode_temperature`), which the figures above use.
    pub temperature: f64,
    /// How well the probabilities say which mode ends closest, at the model's temperature, then at each of
    /// `--temperatures` (the temperature 1 is the raw shares).
    pub calibration: Vec<CalibrationReport>,
}

#[derive(Debug, Serialize)]
pub struct CalibrationReport {
    pub temperature: f64,
    /// The expected calibration error over 10 equal-width bins.
    pub ece: f64,
    /// The mean negative log probability of the mode that ends closest.
    pub nll: f64,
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
            temperature: s.temperatures[0],
            calibration: s
                .temperatures
                .iter()
                .zip(&t.calibration)
                .map(|(&temperature, c)| CalibrationReport { temperature, ece: c.ece(), nll: c.nll() })
                .collect(),
        })
    }
}
