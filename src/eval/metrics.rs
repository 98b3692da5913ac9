//! What `pedcast eval` adds up per pedestrian-window: best-of-N ADE/FDE, misses, the KDE log-density of the truth,
//! the vehicle proximity rates, and the modes', worlds' and conflicts' own totals (their modules).

use std::collections::BTreeMap;

use anyhow::bail;

use super::conflicts::{self, ConflictTotals};
use super::datasets::{window_request, Window, SEQ_LEN};
use super::ellipses::EllipseTotals;
use super::scored::{ModesToScore, ModesTotals};
use super::worlds::WorldTotals;
use crate::contract::{Track, OBS_LEN, PRED_LEN};
use crate::modes;
use crate::predict::Predictor;
use crate::scene::{AgentId, OutputRequest};

/// A pedestrian misses when its best-of-N final error is above this (metres): AV2's threshold.
pub const MISS_M: f64 = modes::MISS_M;
/// Log-densities are clipped below here, as Trajectron++ does.
pub const KDE_LOG_PDF_FLOOR: f64 = -20.0;
/// Below this determinant (m⁴) the samples' covariance counts as singular: the step scores the floor.
pub const KDE_MIN_DET: f64 = 1e-12;
/// A predicted point this close to a vehicle's true position (metres, strictly) counts as near it.
pub const PROXIMITY_M: f64 = 1.0;
pub const PROXIMITY_05_M: f64 = 0.5;

/// Sums over pedestrian-windows, the way `training/pedcast_train/metrics.py` (`Totals`) adds them up.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Totals {
    pub pedestrians: usize,
    /// Sums of best-of-N ADE and FDE.
    pub ade: f64,
    pub fde: f64,
    pub misses: usize,
    /// Sum over pedestrian-steps of the clipped KDE log-density of the truth.
    pub kde_log_pdf: f64,
    pub kde_degenerate: usize,
    pub ped_steps: usize,
    /// Predicted points within `PROXIMITY_M` / `PROXIMITY_05_M` of a vehicle's true position at their step, and
    /// the predicted points of steps where some vehicle is observed.
    pub near_vehicle: usize,
    pub near_vehicle_05: usize,
    pub points_with_vehicles: usize,
    /// With `--modes`: the modes' scores and calibration.
    pub modes: ModesTotals,
    pub worlds: WorldTotals,
    pub conflicts: ConflictTotals,
    pub ellipses: EllipseTotals,
}

impl Totals {
    pub(super) fn add(&mut self, o: &Totals) {
        self.pedestrians += o.pedestrians;
        self.ade += o.ade;
        self.fde += o.fde;
        self.misses += o.misses;
        self.kde_log_pdf += o.kde_log_pdf;
        self.kde_degenerate += o.kde_degenerate;
        self.ped_steps += o.ped_steps;
        self.near_vehicle += o.near_vehicle;
        self.near_vehicle_05 += o.near_vehicle_05;
        self.points_with_vehicles += o.points_with_vehicles;
        self.modes.add(&o.modes);
        self.worlds.add(&o.worlds);
        self.conflicts.add(&o.conflicts);
        self.ellipses.add(&o.ellipses);
    }

    pub fn vehicle_proximity_rates(&self) -> (f64, f64) {
        let points = self.points_with_vehicles.max(1) as f64;
        (self.near_vehicle as f64 / points, self.near_vehicle_05 as f64 / points)
    }

    pub fn miss_rate(&self) -> f64 {
        self.misses as f64 / self.pedestrians.max(1) as f64
    }

    pub fn kde_nll(&self) -> Option<f64> {
        (self.ped_steps > 0).then(|| -self.kde_log_pdf / self.ped_steps as f64)
    }

    pub fn kde_degenerate_rate(&self) -> Option<f64> {
        (self.ped_steps > 0).then(|| self.kde_degenerate as f64 / self.ped_steps as f64)
    }
}

/// Log-density of `truth` under scipy's default Gaussian KDE of `samples` (Scott's rule: kernel covariance
/// H = S^(-1/3)·Σ for 2-d data, Σ the unbiased sample covariance), clipped below at `KDE_LOG_PDF_FLOOR`; and
/// whether Σ was singular (then the floor). The training evaluator's `metrics.kde_log_pdf`, in f64.
pub fn kde_log_pdf(samples: &[[f64; 2]], truth: [f64; 2]) -> (f64, bool) {
    let s = samples.len() as f64;
    let mean = samples.iter().fold([0.0, 0.0], |m, p| [m[0] + p[0] / s, m[1] + p[1] / s]);
    let (mut sxx, mut sxy, mut syy) = (0.0, 0.0, 0.0);
    for p in samples {
        let (dx, dy) = (p[0] - mean[0], p[1] - mean[1]);
        sxx += dx * dx;
        sxy += dx * dy;
        syy += dy * dy;
    }
    let (sxx, sxy, syy) = (sxx / (s - 1.0), sxy / (s - 1.0), syy / (s - 1.0));
    let det = sxx * syy - sxy * sxy;
    if det < KDE_MIN_DET {
        return (KDE_LOG_PDF_FLOOR, true);
    }
    let f2 = s.powf(-2.0 / 6.0);
    let det_h = f2 * f2 * det;
    // H⁻¹ = Σ⁻¹ / f2, written out for 2 × 2
    let (ixx, ixy, iyy) = (syy / (f2 * det), -sxy / (f2 * det), sxx / (f2 * det));
    let q: Vec<f64> = samples
        .iter()
        .map(|p| {
            let (dx, dy) = (truth[0] - p[0], truth[1] - p[1]);
            dx * dx * ixx + 2.0 * dx * dy * ixy + dy * dy * iyy
        })
        .collect();
    let top = q.iter().map(|q| -0.5 * q).fold(f64::NEG_INFINITY, f64::max);
    let log_sum = top + q.iter().map(|q| (-0.5 * q - top).exp()).sum::<f64>().ln();
    let log_pdf = log_sum - s.ln() - (2.0 * std::f64::consts::PI).ln() - 0.5 * det_h.ln();
    (log_pdf.max(KDE_LOG_PDF_FLOOR), false)
}

pub(super) type Score = anyhow::Result<Totals>;

pub(super) fn score(predictor: &Predictor, w: &Window, model: Option<&str>, samples: i64, seed: u64, modes: &ModesToScore) -> Score {
    // Each vehicle observed at t0 whose future covers the 12 steps, as its own plan: conflicts against what it did.
    let plans: Vec<(crate::scene::Plan, &[Option<[f64; 2]>])> =
        w.vehs.iter().filter_map(|(id, seen)| conflicts::true_plan(&format!("v{id}"), seen).map(|p| (p, seen.as_slice()))).collect();
    let mut request = window_request(w, model, samples, seed);
    request.plans = plans.iter().map(|(p, _)| p.clone()).collect();
    request.output = Some(OutputRequest { conflicts: Some(Default::default()), gaussian: Some(true), ..Default::default() });
    let forecast = predictor.predict_blocking(&request).map_err(|e| anyhow::anyhow!("window of {}: {e}", w.source))?;
    let truth: BTreeMap<String, &Vec<[f64; 2]>> = w.peds.iter().map(|(id, p)| (AgentId::Str(format!("p{id}")).to_string(), p)).collect();
    let mut t = Totals { pedestrians: forecast.pedestrians.len(), ..Totals::default() };
    // The vehicles' true positions at each future step.
    let vehicles_at: Vec<Vec<[f64; 2]>> = (OBS_LEN..SEQ_LEN).map(|k| w.vehs.iter().filter_map(|(_, seen)| seen[k]).collect()).collect();
    for ped in &forecast.pedestrians {
        let gt = &truth[&ped.id.to_string()][OBS_LEN..];
        let dist = |a: &[f64; 2], b: &[f64; 2]| ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt();
        let (mut best_ade, mut best_fde) = (f64::INFINITY, f64::INFINITY);
        for s in &ped.samples {
            let errs: Vec<f64> = s.iter().zip(gt).map(|(p, g)| dist(p, g)).collect();
            best_ade = best_ade.min(errs.iter().sum::<f64>() / PRED_LEN as f64);
            best_fde = best_fde.min(errs[PRED_LEN - 1]);
        }
        t.ade += best_ade;
        t.fde += best_fde;
        t.misses += (best_fde > MISS_M) as usize;
        if let Some(scored) = modes {
            t.modes.score(&ped.samples, gt, scored);
        }
        t.ellipses.score(&ped.gaussian, &std::array::from_fn(|k| gt[k]));
        for s in &ped.samples {
            for (p, vehicles) in s.iter().zip(&vehicles_at).filter(|(_, v)| !v.is_empty()) {
                let nearest = vehicles.iter().map(|v| dist(p, v)).fold(f64::INFINITY, f64::min);
                t.near_vehicle += (nearest < PROXIMITY_M) as usize;
                t.near_vehicle_05 += (nearest < PROXIMITY_05_M) as usize;
                t.points_with_vehicles += 1;
            }
        }
        // a density needs samples
        if ped.samples.len() > 1 {
            for (k, g) in gt.iter().enumerate() {
                let at_k: Vec<[f64; 2]> = ped.samples.iter().map(|s| s[k]).collect();
                let (log_pdf, degenerate) = kde_log_pdf(&at_k, *g);
                t.kde_log_pdf += log_pdf;
                t.kde_degenerate += degenerate as usize;
                t.ped_steps += 1;
            }
        }
    }
    let worlds: Vec<Vec<Track>> = forecast.pedestrians.iter().map(|p| p.samples.clone()).collect();
    let futures: Vec<Track> = forecast.pedestrians.iter().map(|p| std::array::from_fn(|k| truth[&p.id.to_string()][OBS_LEN + k])).collect();
    t.worlds.score(&worlds, &futures, modes.as_ref().map(|m| m.k));
    let track = |id: &str| -> Track { std::array::from_fn(|k| truth[id][OBS_LEN + k]) };
    t.conflicts.score(&forecast, track, &plans);
    if forecast.pedestrians.len() != w.peds.len() {
        bail!("window of {}: {} pedestrians fed, {} predicted", w.source, w.peds.len(), forecast.pedestrians.len());
    }
    Ok(t)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_kde_is_scotts_gaussian_kde() {
        let samples = [[0.0, 0.0], [1.0, 0.2], [0.3, 1.1], [-0.4, 0.5]];
        let truth = [0.2, 0.4];
        // the same density summed kernel by kernel: H = f² Σ, f = 4^(-1/6), each kernel N(sample, H)
        let n = samples.len() as f64;
        let mean = [samples.iter().map(|p| p[0]).sum::<f64>() / n, samples.iter().map(|p| p[1]).sum::<f64>() / n];
        let cov = |a: usize, b: usize| samples.iter().map(|p| (p[a] - mean[a]) * (p[b] - mean[b])).sum::<f64>() / (n - 1.0);
        let f2 = n.powf(-1.0 / 3.0);
        let h = [[f2 * cov(0, 0), f2 * cov(0, 1)], [f2 * cov(1, 0), f2 * cov(1, 1)]];
        let det = h[0][0] * h[1][1] - h[0][1] * h[1][0];
        let density: f64 = samples
            .iter()
            .map(|p| {
                let d = [truth[0] - p[0], truth[1] - p[1]];
                let q = (d[0] * (h[1][1] * d[0] - h[0][1] * d[1]) + d[1] * (h[0][0] * d[1] - h[1][0] * d[0])) / det;
                (-0.5 * q).exp() / (2.0 * std::f64::consts::PI * det.sqrt())
            })
            .sum::<f64>()
            / n;
        let (log_pdf, degenerate) = kde_log_pdf(&samples, truth);
        assert!(!degenerate);
        assert!((log_pdf - density.ln()).abs() < 1e-12, "{log_pdf} vs {}", density.ln());
        // identical samples (a deterministic model) have no density: the floor
        assert_eq!(kde_log_pdf(&[[1.0, 1.0]; 20], [0.0, 0.0]), (KDE_LOG_PDF_FLOOR, true));
        // far from every sample: clipped at the floor
        assert_eq!(kde_log_pdf(&samples, [100.0, 100.0]).0, KDE_LOG_PDF_FLOOR);
    }
}
