//! `pedcast eval`: best-of-N ADE/FDE over a dataset, with every window sent through the service's own path
//! (`Predictor::predict_blocking`: validation, noise, inference, assembly), so the number measures what clients
//! get. The window protocol is the training evaluator's (training/pedcast_train/data.py): 20 consecutive
//! 0.4 s steps, pedestrians present in all 20 are fed and scored, vehicles observed at any of the first 8 steps
//! enter with per-step masks (and their true positions over the next 12 score the vehicle proximity rates);
//! ETH/UCY windows need 2 such pedestrians, DUT windows 1.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};

use anyhow::{bail, Context};
use serde::Serialize;

use crate::contract::{Track, DT, OBS_LEN, PRED_LEN};
use crate::modes;
use crate::predict::Predictor;
use crate::scene::{Agent, AgentId, Frame, OutputRequest, PredictRequest};

mod conflicts;
mod scored;
mod worlds;
pub use conflicts::{ConflictReport, ConflictTotals};
pub use scored::{ModesReport, ModesScored, ModesToScore, ModesTotals};
pub use worlds::{WorldReport, WorldTotals};

const SEQ_LEN: usize = OBS_LEN + PRED_LEN;

/// Rows of one sequence on the 0.4 s grid: (grid frame, agent id, x, y, is_vehicle).
type Table = Vec<(i64, i64, f64, f64, bool)>;

/// How a dataset's files are written.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DataFormat {
    /// Tab-separated `frame ped_id x y`, frames stepping by 10 = 0.4 s.
    EthUcy,
    /// CSV `frame_id,agent_id,x,y,type_id` at 10 Hz (type 0 pedestrian, 1 vehicle).
    Dut,
}

#[derive(Debug, Clone)]
pub struct Window {
    pub source: String,
    /// [N][20] positions
    pub peds: Vec<(i64, Vec<[f64; 2]>)>,
    /// Vehicles observed at any of the first 8 steps: id, position at each of the 20 steps where observed (the
    /// first 8 are sent, the next 12 are the truth that the proximity rates compare with).
    pub vehs: Vec<(i64, Vec<Option<[f64; 2]>>)>,
}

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
    pub samples: i64,
    pub seed: u64,
    pub seconds: f64,
}

/// The data files of DIR (or DIR itself when it is a file), sorted, optionally only the named stems.
pub fn data_files(path: &Path, only: &[String]) -> anyhow::Result<Vec<PathBuf>> {
    let mut files: Vec<PathBuf> = if path.is_file() {
        vec![path.to_path_buf()]
    } else {
        std::fs::read_dir(path)
            .with_context(|| format!("cannot read {}", path.display()))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.is_file() && p.extension().is_some_and(|e| e == "txt" || e == "csv"))
            .collect()
    };
    if !only.is_empty() {
        files.retain(|f| f.file_stem().and_then(|s| s.to_str()).is_some_and(|s| only.iter().any(|o| o == s)));
    }
    files.sort();
    if files.is_empty() {
        bail!("no data files in {}", path.display());
    }
    Ok(files)
}

/// ETH/UCY: tab-separated `frame ped_id x y`; 10 file frames are one 0.4 s step.
pub fn read_eth_ucy(text: &str) -> anyhow::Result<Table> {
    let mut rows = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let f: Vec<&str> = line.split_whitespace().collect();
        if f.is_empty() {
            continue;
        }
        if f.len() < 4 {
            bail!("line {}: expected `frame ped_id x y`", i + 1);
        }
        let num = |s: &str| s.parse::<f64>().with_context(|| format!("line {}: {s:?} is not a number", i + 1));
        rows.push(((num(f[0])? / 10.0).round() as i64, num(f[1])? as i64, num(f[2])?, num(f[3])?, false));
    }
    Ok(rows)
}

/// DUT: CSV `frame_id,agent_id,x,y,type_id` at 10 Hz, as its four 2.5 Hz phases (frame_id % 4 == phase).
pub fn read_dut(text: &str) -> anyhow::Result<Vec<Table>> {
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap_or_default().split(',').map(str::trim).collect();
    let col = |name: &str| header.iter().position(|h| *h == name).with_context(|| format!("no column {name} in the header {header:?}"));
    let (cf, ca, cx, cy, ct) = (col("frame_id")?, col("agent_id")?, col("x")?, col("y")?, col("type_id")?);
    let mut phases: Vec<Table> = vec![Vec::new(); 4];
    for (i, line) in lines.enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let f: Vec<&str> = line.split(',').map(str::trim).collect();
        let num = |c: usize| f.get(c).and_then(|s| s.parse::<f64>().ok()).with_context(|| format!("line {}: column {c} is not a number", i + 2));
        let frame = num(cf)? as i64;
        let phase = frame.rem_euclid(4);
        phases[phase as usize].push(((frame - phase) / 4, num(ca)? as i64, num(cx)?, num(cy)?, num(ct)? > 0.5));
    }
    Ok(phases)
}

/// Slides a 20-step window by one step over a sequence.
pub fn windows(table: &Table, source: &str, min_peds: usize) -> Vec<Window> {
    if table.is_empty() {
        return Vec::new();
    }
    // Tracks in first-appearance order, as the Python evaluator builds them.
    let mut peds: Vec<(i64, HashMap<i64, [f64; 2]>)> = Vec::new();
    let mut vehs: Vec<(i64, HashMap<i64, [f64; 2]>)> = Vec::new();
    let (mut pidx, mut vidx) = (HashMap::new(), HashMap::new());
    for &(f, id, x, y, is_veh) in table {
        let (tracks, index) = if is_veh { (&mut vehs, &mut vidx) } else { (&mut peds, &mut pidx) };
        let k = *index.entry(id).or_insert_with(|| {
            tracks.push((id, HashMap::new()));
            tracks.len() - 1
        });
        tracks[k].1.insert(f, [x, y]);
    }
    let lo = table.iter().map(|r| r.0).min().expect("not empty");
    let hi = table.iter().map(|r| r.0).max().expect("not empty");
    let mut out = Vec::new();
    for start in lo..=(hi - SEQ_LEN as i64 + 1) {
        let steps: Vec<i64> = (start..start + SEQ_LEN as i64).collect();
        let full: Vec<(i64, Vec<[f64; 2]>)> =
            peds.iter().filter_map(|(id, tr)| steps.iter().map(|f| tr.get(f).copied()).collect::<Option<Vec<_>>>().map(|p| (*id, p))).collect();
        if full.len() < min_peds || full.is_empty() {
            continue;
        }
        let seen: Vec<(i64, Vec<Option<[f64; 2]>>)> = vehs
            .iter()
            .map(|(id, tr)| (*id, steps.iter().map(|f| tr.get(f).copied()).collect::<Vec<_>>()))
            .filter(|(_, seen)| seen[..OBS_LEN].iter().any(Option::is_some))
            .collect();
        out.push(Window { source: source.to_string(), peds: full, vehs: seen });
    }
    out
}

/// A window's vehicle as the requests name it.
fn vehicle_id(id: i64) -> AgentId {
    AgentId::Str(format!("v{id}"))
}

/// The window's first 8 steps as a request, t0 = 2.8 s.
pub fn window_request(w: &Window, model: Option<&str>, samples: i64, seed: u64) -> PredictRequest {
    let frames = (0..OBS_LEN)
        .map(|k| {
            let mut agents: Vec<Agent> =
                w.peds.iter().map(|(id, p)| Agent { id: AgentId::Str(format!("p{id}")), kind: "pedestrian".into(), x: p[k][0], y: p[k][1] }).collect();
            agents.extend(w.vehs.iter().filter_map(|(id, obs)| obs[k].map(|[x, y]| Agent { id: vehicle_id(*id), kind: "vehicle".into(), x, y })));
            Frame { t: DT * k as f64, agents }
        })
        .collect();
    PredictRequest { model: model.map(str::to_string), num_samples: Some(samples), seed: Some(seed), frames, output: None, plans: Vec::new() }
}

pub fn load(format: DataFormat, files: &[PathBuf]) -> anyhow::Result<Vec<Window>> {
    let mut out = Vec::new();
    for f in files {
        let text = std::fs::read_to_string(f).with_context(|| format!("cannot read {}", f.display()))?;
        let stem = f.file_stem().and_then(|s| s.to_str()).unwrap_or_default();
        match format {
            DataFormat::EthUcy => out.extend(windows(&read_eth_ucy(&text).with_context(|| f.display().to_string())?, stem, 2)),
            DataFormat::Dut => {
                for phase in read_dut(&text).with_context(|| f.display().to_string())? {
                    out.extend(windows(&phase, stem, 1));
                }
            }
        }
    }
    Ok(out)
}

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
}

impl Totals {
    fn add(&mut self, o: &Totals) {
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

type Score = anyhow::Result<Totals>;

fn score(predictor: &Predictor, w: &Window, model: Option<&str>, samples: i64, seed: u64, modes: &ModesToScore) -> Score {
    // Each vehicle observed at t0 whose future covers the 12 steps, as its own plan: conflicts against what it did.
    let plans: Vec<(crate::scene::Plan, &[Option<[f64; 2]>])> =
        w.vehs.iter().filter_map(|(id, seen)| conflicts::true_plan(&format!("v{id}"), seen).map(|p| (p, seen.as_slice()))).collect();
    let mut request = window_request(w, model, samples, seed);
    request.plans = plans.iter().map(|(p, _)| p.clone()).collect();
    request.output = Some(OutputRequest { conflicts: Some(Default::default()), ..Default::default() });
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

/// Scores every window on `threads` threads; window i draws its noise from seed + i, and the sums run in window
/// order, so the report is the same for any thread count.
pub fn evaluate(
    predictor: &Predictor,
    windows: &[Window],
    model: Option<&str>,
    samples: i64,
    seed: u64,
    modes: &ModesToScore,
    threads: usize,
) -> anyhow::Result<Totals> {
    let next = AtomicUsize::new(0);
    let mut scores: Vec<Option<Score>> = (0..windows.len()).map(|_| None).collect();
    let chunks: Vec<Vec<(usize, Score)>> = std::thread::scope(|scope| {
        let workers: Vec<_> = (0..threads.max(1))
            .map(|_| {
                scope.spawn(|| {
                    let mut mine = Vec::new();
                    loop {
                        let i = next.fetch_add(1, Ordering::Relaxed);
                        if i >= windows.len() {
                            break mine;
                        }
                        mine.push((i, score(predictor, &windows[i], model, samples, seed.wrapping_add(i as u64), modes)));
                    }
                })
            })
            .collect();
        workers.into_iter().map(|w| w.join().expect("eval worker panicked")).collect()
    });
    for (i, r) in chunks.into_iter().flatten() {
        scores[i] = Some(r);
    }
    let mut totals = Totals::default();
    for s in scores {
        totals.add(&s.expect("every window scored")?);
    }
    if totals.pedestrians == 0 {
        bail!("no pedestrian-windows in the data");
    }
    Ok(totals)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn windows_follow_the_protocol() {
        // pedestrian 1 in grid frames 0..25, pedestrian 2 in 3..25, vehicle 7 in frames 5..9 only, vehicle 8 in 20..25
        let mut t: Table = Vec::new();
        for f in 0..25 {
            t.push((f, 1, f as f64, 0.0, false));
            if f >= 3 {
                t.push((f, 2, 0.0, f as f64, false));
            }
            if (5..9).contains(&f) {
                t.push((f, 7, 1.0, 1.0, true));
            }
            // vehicle 8: only ever in a window's future steps (frames 20..25 are steps 15..19 at start 5)
            if f >= 20 {
                t.push((f, 8, 2.0, 2.0, true));
            }
        }
        let one = windows(&t, "x", 1);
        assert_eq!(one.len(), 25 - 20 + 1);
        let two = windows(&t, "x", 2);
        assert_eq!(two.len(), 25 - 3 - 20 + 1);
        // window at start 0: vehicle observed at steps 5, 6, 7, and seen at 8 (a future step)
        assert_eq!(one[0].vehs.len(), 1);
        let seen = |w: &Window, steps: std::ops::Range<usize>| w.vehs[0].1[steps].iter().filter(|o| o.is_some()).count();
        assert_eq!((seen(&one[0], 0..OBS_LEN), seen(&one[0], OBS_LEN..SEQ_LEN)), (3, 1));
        // window at start 2: vehicle at steps 3..7
        assert_eq!(seen(&one[2], 0..OBS_LEN), 4);
        // vehicle 8, never observed among a window's first 8 steps, enters none
        assert!(one.iter().all(|w| w.vehs.iter().all(|v| v.0 == 7)));
        assert!(one.iter().all(|w| w.vehs.iter().all(|v| v.1.len() == SEQ_LEN && v.1[..OBS_LEN].iter().any(Option::is_some))));
    }

    #[test]
    fn dut_phases_and_eth_frames_map_to_the_grid() {
        let dut = "frame_id,agent_id,x,y,type_id\n0,1,0,0,0\n1,1,0.1,0,0\n4,1,0.4,0,0\n5,2,9,9,1\n";
        let phases = read_dut(dut).unwrap();
        assert_eq!(phases[0], vec![(0, 1, 0.0, 0.0, false), (1, 1, 0.4, 0.0, false)]);
        assert_eq!(phases[1], vec![(0, 1, 0.1, 0.0, false), (1, 2, 9.0, 9.0, true)]);
        let eth = read_eth_ucy("780\t1.0\t8.46\t3.59\n790\t1.0\t9.57\t3.79\n").unwrap();
        assert_eq!(eth, vec![(78, 1, 8.46, 3.59, false), (79, 1, 9.57, 3.79, false)]);
    }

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
