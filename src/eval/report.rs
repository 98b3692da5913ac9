//! `pedcast eval`'s report: the totals as means and rates, one JSON object.

use serde::Serialize;

use super::conflicts::ConflictReport;
use super::ellipses::EllipseReport;
use super::scored::ModesReport;
use super::worlds::WorldReport;

#[derive(Debug, Serialize)]
pub struct EvalReport {
    pub model: String,
    pub format: String,
    pub files: Vec<String>,
    pub windows: usize,
    pub pedestrians: usize,
    pub ade: f64,
    pub fde: f64,
    /// Share of pedestrian-windows whose best-of-N FDE is above `MISS_M`.
    pub miss_rate: f64,
    /// Trajectron++'s KDE negative log-likelihood of the true future (`kde_log_pdf`), in nats per pedestrian-step;
    /// absent with one sample.
    pub kde_nll: Option<f64>,
    /// Share of pedestrian-steps whose samples have a singular covariance (counted at the floor).
    pub kde_degenerate_rate: Option<f64>,
    /// Share of predicted points (sample, pedestrian, step) strictly within `PROXIMITY_M` of a vehicle's true
    /// position at that step, over the points of steps where a vehicle is observed; 0 without such steps.
    pub vehicle_proximity_rate: f64,
    /// The same within `PROXIMITY_05_M`.
    pub vehicle_proximity_rate_05: f64,
    /// Each window's samples as joint worlds: per-scene minADE/minFDE and pedestrian collisions (`worlds`).
    #[serde(flatten)]
    pub worlds: WorldReport,
    /// With `--modes K`: the samples reduced to at most K modes (`modes::reduce`), scored as Argoverse 2 scores
    /// them (`modes::score`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub modes: Option<ModesReport>,
    /// The conflict probabilities against the vehicles' true futures as plans, and what happened (`conflicts`).
    pub conflicts: ConflictReport,
    /// The share of true positions inside the `gaussian` answer's 90% ellipses, served and unscaled (`ellipses`).
    pub ellipses: EllipseReport,
    pub samples: i64,
    pub seed: u64,
    pub seconds: f64,
}
