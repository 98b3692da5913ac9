//! What a planner reads in a forecast's samples: a few weighted modes, and a Gaussian per step; and how modes are
//! scored (Argoverse 2's definitions, which `tests/it/av2.rs` holds to the `av2` package's own functions).

use serde::{Deserialize, Serialize};

use crate::contract::{Track, PRED_LEN};

/// Most modes an answer may ask for: what Argoverse 2 and Waymo score (K = 6).
pub const MAX_MODES: usize = 6;

/// A mode: a trajectory standing for some of the samples, and its probability (the modes' sum to 1).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Mode {
    pub probability: f64,
    pub trajectory: Track,
    /// Indices of the samples it stands for, ascending.
    pub samples: Vec<u32>,
}

/// How samples become modes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Reduction {
    /// k-means on whole trajectories (24 coordinates), started from farthest points: the modes are the clusters'
    /// means, their probabilities the clusters' shares of the samples.
    KMeans,
    /// Non-maximum suppression on endpoints (as MTR and EDA select modes): the sample whose endpoint has the most
    /// others within `radius_m` is a mode, those within the radius are suppressed, and so on; every sample then
    /// goes to the mode with the nearest endpoint, whose probability is its share.
    EndpointNms { radius_m: f64 },
}

/// The reduction the service answers with: of k-means and endpoint NMS at radii from 0.5 to 3 m, NMS at 1.5 m
/// scored the lowest brier-minFDE_6 on DUT select with the default model (`models/MODELS.md`, "Modes").
pub const SERVED: Reduction = Reduction::EndpointNms { radius_m: SERVED_RADIUS_M };
/// Its radius, which scene-level modes (`joint::reduce_worlds`) use too.
pub const SERVED_RADIUS_M: f64 = 1.5;

/// At most `k` modes of `samples`, most probable first (ties: the one whose first sample comes first). Fewer when
/// the samples hold fewer distinct trajectories: a deterministic model's identical samples are one mode of
/// probability 1. Deterministic: the same samples give the same modes.
pub fn reduce(samples: &[Track], k: usize, how: Reduction) -> Vec<Mode> {
    if samples.is_empty() || k == 0 {
        return Vec::new();
    }
    let mut modes = match how {
        Reduction::KMeans => kmeans(samples, k),
        Reduction::EndpointNms { radius_m } => endpoint_nms(samples, k, radius_m),
    };
    modes.sort_by(|a, b| b.samples.len().cmp(&a.samples.len()).then(a.samples[0].cmp(&b.samples[0])));
    modes
}

fn sq_dist(a: &Track, b: &Track) -> f64 {
    a.iter().zip(b).map(|(p, q)| (p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)).sum()
}

fn end_dist(a: &Track, b: &Track) -> f64 {
    let (p, q) = (a[PRED_LEN - 1], b[PRED_LEN - 1]);
    ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)).sqrt()
}

fn mean_of<'a>(tracks: impl Iterator<Item = &'a Track>) -> Track {
    let mut sum = [[0.0; 2]; PRED_LEN];
    let mut n = 0.0;
    for t in tracks {
        for (s, p) in sum.iter_mut().zip(t) {
            s[0] += p[0];
            s[1] += p[1];
        }
        n += 1.0;
    }
    sum.map(|[x, y]| [x / n, y / n])
}

/// The index of the smallest value, the first of equals.
fn argmin(values: impl Iterator<Item = f64>) -> usize {
    let mut best = (0, f64::INFINITY);
    for (i, v) in values.enumerate() {
        if v < best.1 {
            best = (i, v);
        }
    }
    best.0
}

fn modes_of(samples: &[Track], assignment: &[usize], centres: usize, trajectory: impl Fn(usize, &[u32]) -> Track) -> Vec<Mode> {
    let s = samples.len() as f64;
    (0..centres)
        .filter_map(|c| {
            let members: Vec<u32> = (0..samples.len()).filter(|&i| assignment[i] == c).map(|i| i as u32).collect();
            (!members.is_empty()).then(|| Mode { probability: members.len() as f64 / s, trajectory: trajectory(c, &members), samples: members })
        })
        .collect()
}

fn kmeans(samples: &[Track], k: usize) -> Vec<Mode> {
    // Farthest-point start: the sample nearest the mean, then each time the sample farthest from all chosen.
    let overall = mean_of(samples.iter());
    let mut centres = vec![samples[argmin(samples.iter().map(|t| sq_dist(t, &overall)))]];
    let mut nearest: Vec<f64> = samples.iter().map(|t| sq_dist(t, &centres[0])).collect();
    while centres.len() < k {
        let far = argmin(nearest.iter().map(|d| -d));
        if nearest[far] == 0.0 {
            break; // no sample differs from every centre: fewer distinct trajectories than k
        }
        centres.push(samples[far]);
        for (d, t) in nearest.iter_mut().zip(samples) {
            *d = d.min(sq_dist(t, &samples[far]));
        }
    }
    let mut assignment = vec![usize::MAX; samples.len()];
    for _ in 0..100 {
        let next: Vec<usize> = samples.iter().map(|t| argmin(centres.iter().map(|c| sq_dist(t, c)))).collect();
        if next == assignment {
            break;
        }
        assignment = next;
        for (c, centre) in centres.iter_mut().enumerate() {
            if assignment.contains(&c) {
                *centre = mean_of(samples.iter().zip(&assignment).filter(|(_, a)| **a == c).map(|(t, _)| t));
            }
        }
    }
    modes_of(samples, &assignment, centres.len(), |c, _| centres[c])
}

fn endpoint_nms(samples: &[Track], k: usize, radius_m: f64) -> Vec<Mode> {
    let density: Vec<usize> = samples.iter().map(|a| samples.iter().filter(|b| end_dist(a, b) <= radius_m).count()).collect();
    let mut order: Vec<usize> = (0..samples.len()).collect();
    order.sort_by(|&a, &b| density[b].cmp(&density[a]).then(a.cmp(&b)));
    let mut chosen: Vec<usize> = Vec::new();
    for i in order {
        if chosen.len() == k {
            break;
        }
        if chosen.iter().all(|&c| end_dist(&samples[c], &samples[i]) > radius_m) {
            chosen.push(i);
        }
    }
    let assignment: Vec<usize> = samples.iter().map(|t| argmin(chosen.iter().map(|&c| end_dist(t, &samples[c])))).collect();
    modes_of(samples, &assignment, chosen.len(), |c, _| samples[chosen[c]])
}

/// How a model's modes become probabilities (`pedcast.mode_temperature` T and `pedcast.mode_distance_weight` w in
/// its file, fitted on DUT select: models/MODELS.md, "Modes").
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct ModeCalibration {
    pub temperature: f64,
    pub distance_weight: f64,
}

impl ModeCalibration {
    /// The samples' shares as they are.
    pub const RAW: ModeCalibration = ModeCalibration { temperature: 1.0, distance_weight: 0.0 };
}

/// Probabilities of `modes` (as `reduce` orders them, the largest share first): the softmax of
/// ln(share) / T + w · ln(1 + d), d the distance in metres from the mode's endpoint to the first mode's. T = 1 and
/// w = 0 give the shares; T < 1 sharpens them, T > 1 flattens them, and w < 0 makes a mode that ends far from the
/// likeliest one less likely than its share says.
pub fn calibrated(modes: &[Mode], c: ModeCalibration) -> Vec<f64> {
    if c == ModeCalibration::RAW {
        return modes.iter().map(|m| m.probability).collect();
    }
    let Some(first) = modes.first().map(|m| m.trajectory[PRED_LEN - 1]) else { return Vec::new() };
    let logits: Vec<f64> = modes
        .iter()
        .map(|m| {
            let end = m.trajectory[PRED_LEN - 1];
            let d = ((end[0] - first[0]).powi(2) + (end[1] - first[1]).powi(2)).sqrt();
            m.probability.ln() / c.temperature + c.distance_weight * d.ln_1p()
        })
        .collect();
    let top = logits.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let powered: Vec<f64> = logits.iter().map(|l| (l - top).exp()).collect();
    let total: f64 = powered.iter().sum();
    powered.iter().map(|p| p / total).collect()
}

/// How well probabilities say which mode is the one closest to the truth at the end (the event calibrated):
/// the expected calibration error over `BINS` equal-width bins of probability, and the mean negative log
/// probability of that mode.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Calibration {
    /// Per bin: modes, their summed probabilities, and how many were the closest.
    bins: [(usize, f64, usize); Calibration::BINS],
    nll: f64,
    pedestrians: usize,
}

impl Calibration {
    pub const BINS: usize = 10;

    /// One pedestrian's modes: their probabilities and which was the closest at the end.
    pub fn add(&mut self, probabilities: &[f64], best: usize) {
        for (i, &p) in probabilities.iter().enumerate() {
            let bin = ((p * Self::BINS as f64) as usize).min(Self::BINS - 1);
            let b = &mut self.bins[bin];
            b.0 += 1;
            b.1 += p;
            b.2 += (i == best) as usize;
        }
        self.nll -= probabilities[best].max(1e-12).ln();
        self.pedestrians += 1;
    }

    pub fn merge(&mut self, o: &Calibration) {
        for (a, b) in self.bins.iter_mut().zip(&o.bins) {
            a.0 += b.0;
            a.1 += b.1;
            a.2 += b.2;
        }
        self.nll += o.nll;
        self.pedestrians += o.pedestrians;
    }

    /// Σ over bins of (its share of the modes) × |mean probability − the rate at which its modes were the closest|.
    pub fn ece(&self) -> f64 {
        let total: usize = self.bins.iter().map(|b| b.0).sum();
        self.bins.iter().filter(|b| b.0 > 0).map(|&(n, p, hits)| (n as f64 / total as f64) * (p / n as f64 - hits as f64 / n as f64).abs()).sum()
    }

    pub fn nll(&self) -> f64 {
        self.nll / self.pedestrians.max(1) as f64
    }

    pub fn bins(&self) -> Vec<CalibrationBin> {
        self.bins.iter().map(|&(modes, probability_sum, closest)| CalibrationBin { modes, probability_sum, closest }).collect()
    }
}

/// One bin of a reliability diagram: `closest` of its `modes` ended closest, against `probability_sum` expected.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct CalibrationBin {
    pub modes: usize,
    pub probability_sum: f64,
    pub closest: usize,
}

/// A Gaussian of one step: the samples' mean and covariance, and its 90% ellipse.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct StepGaussian {
    pub mean: [f64; 2],
    /// [[xx, xy], [xy, yy]], the unbiased sample covariance (÷ (S − 1)) times `scale`; zero for one sample.
    pub cov: [[f64; 2]; 2],
    #[serde(rename = "ellipse_90")]
    pub ellipse: Ellipse,
    /// The variance scale the covariance carries (the model's `pedcast.gaussian_scale` at this step; 1 without
    /// one): the sample covariance is `cov / scale`.
    pub scale: f64,
}

impl StepGaussian {
    /// Whether `t` lies inside its 90% ellipse: the Mahalanobis distance² at most χ²₂(0.9). A degenerate
    /// Gaussian (one sample, a deterministic model) holds only its mean, within the 0.1 mm answers are rounded to.
    pub fn holds_90(&self, t: [f64; 2]) -> bool {
        let (dx, dy) = (t[0] - self.mean[0], t[1] - self.mean[1]);
        let [[a, b], [_, d]] = self.cov;
        let det = a * d - b * b;
        if det <= 1e-18 {
            return dx.hypot(dy) <= 1e-4;
        }
        (d * dx * dx - 2.0 * b * dx * dy + a * dy * dy) / det <= chi2_2_90()
    }

    /// The samples' own Gaussian, without the scale it carries.
    pub fn unscaled(self) -> StepGaussian {
        self.scaled(1.0 / self.scale)
    }

    /// The same Gaussian with its covariance times `scale`, its ellipse grown to match (issue 44: a model's
    /// samples are too sure, and 20 of them are too few, for their own covariance's 90% ellipse to hold 90%).
    pub fn scaled(self, scale: f64) -> StepGaussian {
        let cov = self.cov.map(|row| row.map(|v| v * scale));
        StepGaussian { cov, ellipse: ellipse(cov[0][0], cov[0][1], cov[1][1]), scale: self.scale * scale, ..self }
    }
}

/// The ellipse holding 90% of a 2-d Gaussian's mass: semi-axes √(χ²₂(0.9)·λ) along its covariance's
/// eigenvectors, `angle` that of the major axis from +x, in radians, in (−π/2, π/2].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Ellipse {
    pub semi_major: f64,
    pub semi_minor: f64,
    pub angle: f64,
}

/// χ²₂(0.9): for two degrees of freedom the quantile is −2 ln(1 − p).
pub fn chi2_2_90() -> f64 {
    -2.0 * 0.1f64.ln()
}

/// The Gaussian of each of the 12 steps.
pub fn gaussians(samples: &[Track]) -> Vec<StepGaussian> {
    if samples.is_empty() {
        return Vec::new();
    }
    let s = samples.len() as f64;
    (0..PRED_LEN)
        .map(|k| {
            // Sums of the offsets from the first sample (the shifted-data algorithm): exact zeros for identical
            // samples, and no cancellation far from the origin.
            let origin = samples[0][k];
            let (mut sx, mut sy, mut xx, mut xy, mut yy) = (0.0, 0.0, 0.0, 0.0, 0.0);
            for t in samples {
                let (dx, dy) = (t[k][0] - origin[0], t[k][1] - origin[1]);
                sx += dx;
                sy += dy;
                xx += dx * dx;
                xy += dx * dy;
                yy += dy * dy;
            }
            let mean = [origin[0] + sx / s, origin[1] + sy / s];
            let n = (s - 1.0).max(1.0);
            let (xx, xy, yy) = ((xx - sx * sx / s) / n, (xy - sx * sy / s) / n, (yy - sy * sy / s) / n);
            StepGaussian { mean, cov: [[xx, xy], [xy, yy]], ellipse: ellipse(xx, xy, yy), scale: 1.0 }
        })
        .collect()
}

fn ellipse(xx: f64, xy: f64, yy: f64) -> Ellipse {
    let half_trace = (xx + yy) / 2.0;
    let root = (((xx - yy) / 2.0).powi(2) + xy * xy).sqrt();
    // Rounding can leave the smaller eigenvalue a hair below zero for a degenerate covariance.
    let (major, minor) = ((half_trace + root).max(0.0), (half_trace - root).max(0.0));
    let chi2 = chi2_2_90();
    Ellipse { semi_major: (chi2 * major).sqrt(), semi_minor: (chi2 * minor).sqrt(), angle: 0.5 * (2.0 * xy).atan2(xx - yy) }
}

/// How k weighted trajectories score against the truth, as Argoverse 2 scores them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ModeScores {
    /// The smallest of the trajectories' average displacements.
    pub min_ade: f64,
    /// The smallest final displacement, and the trajectory that has it (the first of equals).
    pub min_fde: f64,
    pub best: usize,
    /// `min_fde` strictly above `MISS_M` (av2's `compute_is_missed_prediction` for the best trajectory).
    pub missed: bool,
    /// The best trajectory's FDE plus (1 − its probability)²: AV2's brier-minFDE.
    pub brier_min_fde: f64,
}

/// A miss: the final displacement strictly above this (metres), AV2's threshold and the evaluators' miss rate.
pub const MISS_M: f64 = 2.0;

/// Scores `trajectories` with `probabilities` against `truth`.
pub fn score(trajectories: &[Track], probabilities: &[f64], truth: &Track) -> ModeScores {
    let dist = |a: [f64; 2], b: [f64; 2]| ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt();
    let ade = |t: &Track| t.iter().zip(truth).map(|(p, g)| dist(*p, *g)).sum::<f64>() / PRED_LEN as f64;
    let fde = |t: &Track| dist(t[PRED_LEN - 1], truth[PRED_LEN - 1]);
    let min_ade = trajectories.iter().map(ade).fold(f64::INFINITY, f64::min);
    let best = argmin(trajectories.iter().map(fde));
    let min_fde = fde(&trajectories[best]);
    ModeScores { min_ade, min_fde, best, missed: min_fde > MISS_M, brier_min_fde: min_fde + (1.0 - probabilities[best]).powi(2) }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn straight(vx: f64, vy: f64) -> Track {
        std::array::from_fn(|k| [vx * (k + 1) as f64 * 0.4, vy * (k + 1) as f64 * 0.4])
    }

    #[test]
    fn two_groups_of_samples_are_two_modes_with_their_shares_and_members() {
        let mut samples: Vec<Track> = (0..14).map(|i| straight(1.0 + 0.01 * i as f64, 0.0)).collect();
        samples.extend((0..6).map(|i| straight(0.0, 1.0 + 0.01 * i as f64)));
        for how in [Reduction::KMeans, Reduction::EndpointNms { radius_m: 1.0 }] {
            let modes = reduce(&samples, 2, how);
            assert_eq!(modes.len(), 2, "{how:?}: {modes:?}");
            assert_eq!(modes[0].samples, (0..14).collect::<Vec<u32>>(), "{how:?}");
            assert_eq!(modes[1].samples, (14..20).collect::<Vec<u32>>(), "{how:?}");
            assert!((modes[0].probability - 0.7).abs() < 1e-12 && (modes[1].probability - 0.3).abs() < 1e-12);
            assert!(modes[0].trajectory[11][0] > 4.0 && modes[1].trajectory[11][1] > 4.0, "{how:?}");
            assert_eq!(reduce(&samples, 2, how), modes, "{how:?}: not deterministic");
        }
        // k-means makes k clusters of k distinct samples; NMS as many as the radius separates.
        assert_eq!(reduce(&samples, 6, Reduction::KMeans).len(), 6);
        assert_eq!(reduce(&samples, 6, Reduction::EndpointNms { radius_m: 1.0 }).len(), 2);
        let one = reduce(&samples, 1, Reduction::KMeans);
        assert_eq!((one.len(), one[0].samples.len(), one[0].probability), (1, 20, 1.0));
    }

    #[test]
    fn identical_samples_are_one_mode_and_a_zero_gaussian() {
        let samples = vec![straight(1.0, 0.5); 20];
        let modes = reduce(&samples, 6, Reduction::KMeans);
        assert_eq!((modes.len(), modes[0].probability), (1, 1.0));
        let g = gaussians(&samples);
        assert_eq!(g.len(), 12);
        assert_eq!((g[11].cov, g[11].ellipse.semi_major, g[11].ellipse.semi_minor), ([[0.0; 2]; 2], 0.0, 0.0));
        assert_eq!(gaussians(&samples[..1])[3].cov, [[0.0; 2]; 2]);
    }

    #[test]
    fn the_ellipse_has_the_covariances_axes_and_angle() {
        // Points on the line y = x, spread ±1 along it: variance along the diagonal only.
        let samples: Vec<Track> = [-1.0, 1.0].iter().map(|d| [[*d, *d]; PRED_LEN]).collect();
        let g = gaussians(&samples)[0];
        assert_eq!(g.mean, [0.0, 0.0]);
        assert_eq!(g.cov, [[2.0, 2.0], [2.0, 2.0]]);
        assert!((g.ellipse.semi_major - (chi2_2_90() * 4.0).sqrt()).abs() < 1e-12, "{g:?}");
        assert!(g.ellipse.semi_minor.abs() < 1e-12);
        assert!((g.ellipse.angle - std::f64::consts::FRAC_PI_4).abs() < 1e-12);
        assert!((chi2_2_90() - 4.605170185988091).abs() < 1e-12);
    }

    #[test]
    fn a_temperature_sharpens_or_flattens_the_shares_a_distance_weight_discounts_far_modes_and_calibration_error_is_binned() {
        // Three modes of 0.5, 0.3, 0.2 ending 0, 3 and e − 1 m from the first mode's endpoint.
        let modes: Vec<Mode> = [(0.5, 0.0), (0.3, 3.0), (0.2, std::f64::consts::E - 1.0)]
            .iter()
            .map(|&(p, x)| Mode { probability: p, trajectory: [[x, 0.0]; PRED_LEN], samples: vec![] })
            .collect();
        let at = |temperature, distance_weight| calibrated(&modes, ModeCalibration { temperature, distance_weight });
        assert_eq!(at(1.0, 0.0), vec![0.5, 0.3, 0.2]);
        let sharp = at(0.5, 0.0);
        let want = [0.25 / 0.38, 0.09 / 0.38, 0.04 / 0.38];
        assert!(sharp.iter().zip(want).all(|(a, b)| (a - b).abs() < 1e-12), "{sharp:?}");
        let flat = at(2.0, 0.0);
        assert!(flat[0] < 0.5 && flat[2] > 0.2 && (flat.iter().sum::<f64>() - 1.0).abs() < 1e-12, "{flat:?}");
        // w = −1: shares divided by 1 + d (1, 4, e), normalized.
        let far = at(1.0, -1.0);
        let total = 0.5 + 0.3 / 4.0 + 0.2 / std::f64::consts::E;
        let want = [0.5 / total, 0.075 / total, 0.2 / std::f64::consts::E / total];
        assert!(far.iter().zip(want).all(|(a, b)| (a - b).abs() < 1e-12), "{far:?}");
        // Two pedestrians, 0.7 / 0.3 each, the likelier mode closest once: 0.7 said, 0.5 seen, in both bins.
        let mut c = Calibration::default();
        c.add(&[0.7, 0.3], 0);
        c.add(&[0.7, 0.3], 1);
        assert!((c.ece() - 0.2).abs() < 1e-12, "{}", c.ece());
        assert!((c.nll() - (-(0.7f64.ln()) - 0.3f64.ln()) / 2.0).abs() < 1e-12);
        let bins = c.bins();
        assert_eq!((bins[3].modes, bins[3].closest, bins[7].modes, bins[7].closest), (2, 1, 2, 1));
        assert!((bins[3].probability_sum - 0.6).abs() < 1e-12 && (bins[7].probability_sum - 1.4).abs() < 1e-12);
        assert_eq!(bins.iter().map(|b| b.modes).sum::<usize>(), 4);
        let mut both = Calibration::default();
        both.merge(&c);
        both.merge(&c);
        assert!((both.ece() - c.ece()).abs() < 1e-12 && (both.nll() - c.nll()).abs() < 1e-12);
    }

    #[test]
    fn scores_take_the_closest_endpoint_and_its_probability() {
        let truth = straight(1.0, 0.0);
        let modes = [straight(0.0, 1.0), straight(1.0, 0.1), straight(1.2, 0.0)];
        let s = score(&modes, &[0.5, 0.2, 0.3], &truth);
        assert_eq!(s.best, 1);
        assert!((s.min_fde - 0.48).abs() < 1e-12, "{s:?}");
        assert!((s.brier_min_fde - (0.48 + 0.64)).abs() < 1e-12);
        assert!(!s.missed);
        assert!(score(&modes[..1], &[1.0], &truth).missed);
    }
}
