//! Online scoring: in a session, a scene's later frames are the truth of its earlier forecasts, so the server
//! scores itself as a simulation runs, and an operator sees accuracy drift without an offline evaluation.
//!
//! A forecast of a scene at t0 leaves an `Outstanding` entry as it is asked: the pedestrians of the frame at t0,
//! each with its position there. Every frame that arrives after it fills in the pedestrians' true positions at
//! the 12 steps t0 + 0.4 k, interpolated linearly between the frames that hold the pedestrian across gaps of at
//! most `max_gap_s`, as `validate` interpolates observations. The answer's samples (and modes) join the entry when
//! the forecast is answered; once every step of a pedestrian is known, its forecast is scored with `pedcast
//! eval`'s definitions (best-of-S ADE and FDE, each minimised on its own; the mean's ADE; a miss above 2 m) plus
//! coverage: the share of true positions inside the step's 90% ellipse of the samples' Gaussian, scaled as the
//! `gaussian` answer scales it (the model's `gaussian_scale`).
//!
//! Where the forecast asked `output.conflicts`, its conflicts are scored too, against the vehicles' true paths
//! (`conflicts`).
//!
//! Nothing is dropped silently: a pedestrian missing from its horizon is "vanished", a scene that ends first is
//! "scene_ended", a forecast whose buffers the session's bytes could not hold is "session_bytes", and one
//! outstanding when the session ends is "session_ended" (counted in `/metrics` only, since no one can ask).

use std::collections::{BTreeMap, HashMap, HashSet, VecDeque};

use metrics::{counter, histogram};

use crate::contract::{Track, PRED_LEN};
use crate::metrics as m;
use crate::modes;
use crate::scene::{AgentId, Forecast, Frame};
use crate::validate::TIME_EPS;

mod conflicts;
mod truth;
use conflicts::VehicleTruth;
pub use conflicts::{Asked, ConflictTotals};
use truth::Truth;

/// Why a pedestrian's forecast was not scored. The codes are stable: they label `/metrics` and SessionStats.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Unscored {
    Vanished,
    SceneEnded,
    SessionBytes,
    SessionEnded,
}

impl Unscored {
    pub fn code(self) -> &'static str {
        match self {
            Unscored::Vanished => "vanished",
            Unscored::SceneEnded => "scene_ended",
            Unscored::SessionBytes => "session_bytes",
            Unscored::SessionEnded => "session_ended",
        }
    }
}

/// What an answered forecast leaves for scoring, taken from the forecast before it is sent.
#[derive(Debug, Clone)]
pub struct Predicted {
    model: String,
    pedestrians: Vec<PredictedPedestrian>,
    /// The model's variance scale of its Gaussians (`ModelInfo::gaussian_scale`): coverage is of the ellipses it
    /// answers.
    gaussian_scale: Option<[f64; PRED_LEN]>,
}

#[derive(Debug, Clone)]
struct PredictedPedestrian {
    id: AgentId,
    mean: Track,
    /// f32: half the bytes held, and finer than the 0.1 mm the answer is rounded to.
    samples: Vec<[[f32; 2]; PRED_LEN]>,
    modes: Vec<(Track, f64)>,
    /// Its conflicts: (vehicle id as text, the answered probability).
    conflicts: Vec<(String, f64)>,
}

impl Predicted {
    /// What scoring needs of `forecast` (by a model whose Gaussians carry `gaussian_scale`); its samples are then
    /// removed where the client did not ask for them.
    pub fn take(forecast: &mut Forecast, keep_samples: bool, gaussian_scale: Option<[f64; PRED_LEN]>) -> Predicted {
        let pedestrians = forecast
            .pedestrians
            .iter_mut()
            .map(|p| {
                let samples = p.samples.iter().map(|t| t.map(|[x, y]| [x as f32, y as f32])).collect();
                if !keep_samples {
                    p.samples = Vec::new();
                }
                let modes = p.modes.iter().map(|m| (m.trajectory, m.probability)).collect();
                let conflicts = p.conflicts.iter().map(|c| (c.vehicle.clone(), c.probability)).collect();
                PredictedPedestrian { id: p.id.clone(), mean: p.mean, samples, modes, conflicts }
            })
            .collect();
        Predicted { model: forecast.model.clone(), pedestrians, gaussian_scale }
    }

    fn bytes(&self) -> usize {
        self.pedestrians
            .iter()
            .map(|p| {
                std::mem::size_of::<PredictedPedestrian>()
                    + p.samples.len() * std::mem::size_of::<[[f32; 2]; PRED_LEN]>()
                    + p.modes.len() * std::mem::size_of::<(Track, f64)>()
                    + p.conflicts.iter().map(|(v, _)| std::mem::size_of::<(String, f64)>() + v.len()).sum::<usize>()
            })
            .sum::<usize>()
            + self.model.len()
    }
}

/// The scores of one model's forecasts in a session.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ModelScores {
    pub scored: u64,
    pub unscored: BTreeMap<&'static str, u64>,
    pub sum_min_ade: f64,
    pub sum_min_fde: f64,
    pub sum_mean_ade: f64,
    pub missed: u64,
    pub steps_covered: u64,
    pub modes: Option<ModeTotals>,
    /// Where conflicts were asked and their vehicles' paths were seen.
    pub conflicts: Option<ConflictTotals>,
}

#[derive(Debug, Clone, Default, PartialEq)]
pub struct ModeTotals {
    pub scored: u64,
    pub sum_min_ade: f64,
    pub sum_min_fde: f64,
    pub missed: u64,
    pub sum_brier_min_fde: f64,
}

impl ModeTotals {
    /// Means over the scored forecasts: (min ADE, min FDE, miss rate, brier-minFDE); zeros before any.
    pub fn means(&self) -> (f64, f64, f64, f64) {
        let n = self.scored.max(1) as f64;
        (self.sum_min_ade / n, self.sum_min_fde / n, self.missed as f64 / n, self.sum_brier_min_fde / n)
    }
}

impl ModelScores {
    /// Means over the scored forecasts: (min ADE, min FDE, mean ADE, miss rate, coverage); zeros before any.
    pub fn means(&self) -> (f64, f64, f64, f64, f64) {
        let n = self.scored.max(1) as f64;
        (self.sum_min_ade / n, self.sum_min_fde / n, self.sum_mean_ade / n, self.missed as f64 / n, self.steps_covered as f64 / (n * PRED_LEN as f64))
    }
}

/// A session's outstanding forecasts and its scores so far.
#[derive(Debug)]
pub struct OnlineScores {
    scenes: HashMap<String, VecDeque<Outstanding>>,
    models: BTreeMap<String, ModelScores>,
    bytes: usize,
    pending: usize,
    /// A pedestrian unseen for longer than this (`--max-gap-s`) has vanished: no later frame can fill its steps.
    max_gap_s: f64,
}

#[derive(Debug)]
struct Outstanding {
    t0: f64,
    truths: Vec<Truth>,
    /// With conflicts asked: the vehicles of the frame at t0, and the margin the conflicts were asked at.
    vehicles: Vec<VehicleTruth>,
    margin: f64,
    predicted: Option<Predicted>,
    /// Refused for the session's bytes: counted as such once the answer names its model.
    refused: bool,
    bytes: usize,
}

impl OnlineScores {
    /// Scores for a session whose frames may leave a pedestrian unseen for up to `max_gap_s` (`--max-gap-s`).
    pub fn new(max_gap_s: f64) -> OnlineScores {
        OnlineScores { scenes: HashMap::new(), models: BTreeMap::new(), bytes: 0, pending: 0, max_gap_s }
    }

    /// Bytes held for scoring (counted in the session's bytes).
    pub fn bytes(&self) -> usize {
        self.bytes
    }

    /// Pedestrian forecasts waiting for their horizon or their answer.
    pub fn pending(&self) -> usize {
        self.pending
    }

    pub fn models(&self) -> &BTreeMap<String, ModelScores> {
        &self.models
    }

    /// A forecast of `scene_id` at t0 is asked, on frames whose last is `at_t0` (and `before` it, when held), with
    /// the conflicts `conflicts` says, if any. `room` is what the session's bytes still allow; an entry that needs
    /// more is refused (counted when the answer names its model). Returns the bytes now held for it.
    pub fn asked(&mut self, scene_id: &str, at_t0: &Frame, before: Option<&Frame>, conflicts: Option<&Asked>, room: usize) -> usize {
        let truths: Vec<Truth> = at_t0.agents.iter().filter(|a| a.kind == "pedestrian").map(|a| Truth::at(a.id.clone(), at_t0.t, [a.x, a.y])).collect();
        let vehicles = conflicts.map_or_else(Vec::new, |asked| VehicleTruth::of(at_t0, before, asked));
        let margin = conflicts.map_or(0.0, |asked| asked.margin);
        let bytes =
            std::mem::size_of::<Outstanding>() + truths.iter().map(Truth::bytes).sum::<usize>() + vehicles.iter().map(VehicleTruth::bytes).sum::<usize>();
        let entry = if bytes > room {
            Outstanding { t0: at_t0.t, truths: Vec::new(), vehicles: Vec::new(), margin, predicted: None, refused: true, bytes: 0 }
        } else {
            self.pending += truths.len();
            Outstanding { t0: at_t0.t, truths, vehicles, margin, predicted: None, refused: false, bytes }
        };
        let held = entry.bytes;
        self.bytes += held;
        self.scenes.entry(scene_id.to_string()).or_default().push_back(entry);
        held
    }

    /// The forecast of `scene_id` at `t0` was answered. Its pedestrians' truths are kept, the others' dropped; if
    /// `room` cannot hold its samples it is refused for the session's bytes.
    pub fn answered(&mut self, scene_id: &str, t0: f64, predicted: Predicted, room: usize) {
        let Some(i) = self.waiting(scene_id, t0) else {
            // The scene ended while its forecast ran.
            self.count_unscored(&predicted.model, Unscored::SceneEnded, predicted.pedestrians.len() as u64);
            return;
        };
        let queue = self.scenes.get_mut(scene_id).expect("found by waiting");
        let extra = predicted.bytes();
        if queue[i].refused || extra > room {
            let entry = queue.remove(i).expect("found by waiting");
            self.pending -= entry.truths.len();
            self.bytes -= entry.bytes;
            self.remove_if_empty(scene_id);
            self.count_unscored(&predicted.model, Unscored::SessionBytes, predicted.pedestrians.len() as u64);
            return;
        }
        let entry = &mut queue[i];
        let forecast: HashSet<&AgentId> = predicted.pedestrians.iter().map(|p| &p.id).collect();
        let all = std::mem::take(&mut entry.truths);
        let asked = all.len();
        entry.truths = all.into_iter().filter(|t| forecast.contains(&t.id)).collect();
        let held = std::mem::size_of::<Outstanding>()
            + entry.truths.iter().map(Truth::bytes).sum::<usize>()
            + entry.vehicles.iter().map(VehicleTruth::bytes).sum::<usize>()
            + extra;
        self.pending -= asked - entry.truths.len();
        self.bytes = self.bytes - entry.bytes + held;
        entry.bytes = held;
        entry.predicted = Some(predicted);
        self.settle(scene_id);
    }

    /// The forecast of `scene_id` at `t0` failed: nothing to score.
    pub fn failed(&mut self, scene_id: &str, t0: f64) {
        let Some(i) = self.waiting(scene_id, t0) else { return };
        let entry = self.scenes.get_mut(scene_id).and_then(|q| q.remove(i)).expect("found by waiting");
        self.pending -= entry.truths.len();
        self.bytes -= entry.bytes;
        self.remove_if_empty(scene_id);
    }

    /// The entry of the forecast of `scene_id` at `t0` that waits for its answer.
    fn waiting(&self, scene_id: &str, t0: f64) -> Option<usize> {
        self.scenes.get(scene_id)?.iter().position(|e| (e.t0 - t0).abs() <= TIME_EPS && e.predicted.is_none())
    }

    /// A frame of `scene_id` arrived: the truths it gives, and the pedestrians whose horizon it completes scored.
    pub fn observe(&mut self, scene_id: &str, frame: &Frame) {
        let max_gap_s = self.max_gap_s;
        let Some(queue) = self.scenes.get_mut(scene_id) else { return };
        let positions: HashMap<&AgentId, [f64; 2]> = frame.agents.iter().map(|a| (&a.id, [a.x, a.y])).collect();
        for entry in queue.iter_mut() {
            let paths = entry.truths.iter_mut().chain(entry.vehicles.iter_mut().map(|v| &mut v.path));
            for truth in paths.filter(|t| !t.vanished && t.known < PRED_LEN) {
                match positions.get(&truth.id) {
                    Some(&p) => truth.see(entry.t0, frame.t, p, max_gap_s),
                    // Unseen for longer than a gap interpolation bridges: its next position could not fill the steps.
                    None => truth.vanished = frame.t - truth.last.0 > max_gap_s + TIME_EPS,
                }
            }
        }
        self.settle(scene_id);
    }

    /// `scene_id` is no longer held: each pedestrian still outstanding is counted as `reason`. None of them has
    /// vanished: a pedestrian unseen for longer than `max_gap_s` was counted so by the frame that showed it
    /// (`observe`), the scene's last frame included. Returns the bytes freed.
    pub fn end_scene(&mut self, scene_id: &str, reason: Unscored) -> usize {
        let Some(queue) = self.scenes.remove(scene_id) else { return 0 };
        let mut freed = 0;
        for entry in queue {
            self.pending -= entry.truths.len();
            freed += entry.bytes;
            if let Some(p) = &entry.predicted {
                self.count_unscored(&p.model, reason, entry.truths.len() as u64);
            }
        }
        self.bytes -= freed;
        freed
    }

    /// The session ends: every scene's outstanding forecasts counted as `session_ended`.
    pub fn end_all(&mut self) {
        let scenes: Vec<String> = self.scenes.keys().cloned().collect();
        for id in scenes {
            self.end_scene(&id, Unscored::SessionEnded);
        }
    }

    /// Each pedestrian of an answered forecast of `scene_id` whose horizon is known is scored, and one that has
    /// vanished is counted, on its own: the others of its forecast do not hold it back. A forecast with no
    /// pedestrian left is dropped.
    fn settle(&mut self, scene_id: &str) {
        let OnlineScores { scenes, models, bytes, pending, .. } = self;
        let Some(queue) = scenes.get_mut(scene_id) else { return };
        queue.retain_mut(|entry| {
            let Outstanding { truths, vehicles, margin, predicted, .. } = entry;
            let Some(predicted) = predicted.as_ref() else { return true };
            let mut gone = 0;
            truths.retain(|truth| {
                if !truth.vanished && truth.known < PRED_LEN {
                    return true;
                }
                gone += truth.bytes();
                *pending -= 1;
                if let Some(p) = predicted.pedestrians.iter().find(|p| p.id == truth.id) {
                    if truth.vanished {
                        count_unscored(models, &predicted.model, Unscored::Vanished, 1);
                    } else {
                        let scores = models.entry(predicted.model.clone()).or_default();
                        score(&predicted.model, scores, p, &truth.steps, predicted.gaussian_scale.as_ref());
                        if !p.conflicts.is_empty() && !vehicles.is_empty() {
                            let totals = scores.conflicts.get_or_insert_with(ConflictTotals::default);
                            conflicts::score(&predicted.model, totals, &p.conflicts, &truth.steps, vehicles, *margin);
                        }
                    }
                }
                false
            });
            entry.bytes -= gone;
            *bytes -= gone;
            if truths.is_empty() {
                *bytes -= entry.bytes;
                return false;
            }
            true
        });
        self.remove_if_empty(scene_id);
    }

    fn remove_if_empty(&mut self, scene_id: &str) {
        if self.scenes.get(scene_id).is_some_and(VecDeque::is_empty) {
            self.scenes.remove(scene_id);
        }
    }

    fn count_unscored(&mut self, model: &str, reason: Unscored, n: u64) {
        count_unscored(&mut self.models, model, reason, n);
    }
}

/// `n` pedestrian forecasts of `model` not scored, for `reason`: in the session's scores and in /metrics.
fn count_unscored(models: &mut BTreeMap<String, ModelScores>, model: &str, reason: Unscored, n: u64) {
    if n == 0 {
        return;
    }
    *models.entry(model.to_string()).or_default().unscored.entry(reason.code()).or_default() += n;
    counter!(m::ONLINE_UNSCORED, "model" => model.to_string(), "reason" => reason.code()).increment(n);
}

impl Drop for OnlineScores {
    fn drop(&mut self) {
        self.end_all();
    }
}

/// One pedestrian's forecast against its true positions, into `scores` and the model's histograms.
fn score(model: &str, scores: &mut ModelScores, p: &PredictedPedestrian, truth: &Track, gaussian_scale: Option<&[f64; PRED_LEN]>) {
    let samples: Vec<Track> = p.samples.iter().map(|t| t.map(|[x, y]| [f64::from(x), f64::from(y)])).collect();
    let candidates: &[Track] = if samples.is_empty() { std::slice::from_ref(&p.mean) } else { &samples };
    // modes::score minimises ADE and FDE each on its own, as `pedcast eval`'s best-of-S does; its probabilities
    // only enter the brier term, unused here.
    let best = modes::score(candidates, &vec![0.0; candidates.len()], truth);
    let (min_ade, min_fde) = (best.min_ade, best.min_fde);
    let mean_ade = modes::score(std::slice::from_ref(&p.mean), &[0.0], truth).min_ade;
    let gaussians = modes::gaussians(candidates).into_iter().enumerate().map(|(k, g)| gaussian_scale.map_or(g, |c| g.scaled(c[k])));
    let covered = gaussians.zip(truth).filter(|(g, t)| g.holds_90(**t)).count();
    scores.scored += 1;
    scores.sum_min_ade += min_ade;
    scores.sum_min_fde += min_fde;
    scores.sum_mean_ade += mean_ade;
    scores.missed += u64::from(best.missed);
    scores.steps_covered += covered as u64;
    let model = model.to_string();
    counter!(m::ONLINE_SCORED, "model" => model.clone()).increment(1);
    counter!(m::ONLINE_MISSED, "model" => model.clone()).increment(u64::from(best.missed));
    histogram!(m::ONLINE_MIN_ADE, "model" => model.clone()).record(min_ade);
    histogram!(m::ONLINE_MIN_FDE, "model" => model.clone()).record(min_fde);
    histogram!(m::ONLINE_MEAN_ADE, "model" => model.clone()).record(mean_ade);
    histogram!(m::ONLINE_COVERAGE, "model" => model.clone()).record(covered as f64 / PRED_LEN as f64);
    if !p.modes.is_empty() {
        let (trajectories, probabilities): (Vec<Track>, Vec<f64>) = p.modes.iter().copied().unzip();
        let s = modes::score(&trajectories, &probabilities, truth);
        let t = scores.modes.get_or_insert_with(ModeTotals::default);
        t.scored += 1;
        t.sum_min_ade += s.min_ade;
        t.sum_min_fde += s.min_fde;
        t.missed += u64::from(s.missed);
        t.sum_brier_min_fde += s.brier_min_fde;
        histogram!(m::ONLINE_MODES_MIN_FDE, "model" => model.clone()).record(s.min_fde);
        histogram!(m::ONLINE_MODES_BRIER_MIN_FDE, "model" => model).record(s.brier_min_fde);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::contract::DT;
    use crate::scene::Agent;

    fn frame(t: f64, peds: &[(i64, f64)]) -> Frame {
        Frame { t, agents: peds.iter().map(|&(id, x)| Agent { id: AgentId::Int(id), kind: "pedestrian".into(), x, y: 0.0 }).collect() }
    }

    /// One pedestrian predicted at x = 1.0 · (t − t0) with S identical samples.
    fn predicted(ids: &[i64]) -> Predicted {
        let track: Track = std::array::from_fn(|k| [DT * (k + 1) as f64, 0.0]);
        let pedestrians = ids
            .iter()
            .map(|&id| PredictedPedestrian {
                id: AgentId::Int(id),
                mean: track,
                samples: vec![track.map(|[x, y]| [x as f32, y as f32]); 3],
                modes: vec![],
                conflicts: vec![],
            })
            .collect();
        Predicted { model: "m".into(), pedestrians, gaussian_scale: None }
    }

    #[test]
    fn truths_are_interpolated_between_jittered_frames_and_score_a_right_forecast_exact() {
        let mut o = OnlineScores::new(2.0);
        o.asked("a", &frame(0.0, &[(1, 0.0)]), None, None, usize::MAX);
        o.answered("a", 0.0, predicted(&[1]), usize::MAX);
        // Frames every 0.3 s, the pedestrian at 1 m/s: every 0.4 s step falls between two frames.
        for k in 1..=16 {
            let t = 0.3 * k as f64;
            o.observe("a", &frame(t, &[(1, t)]));
        }
        let s = &o.models()["m"];
        assert_eq!((s.scored, s.missed, o.pending(), o.bytes()), (1, 0, 0, 0));
        assert!(s.sum_min_ade < 1e-6 && s.sum_mean_ade < 1e-6, "{s:?}");
        assert_eq!(s.steps_covered, 12, "identical samples hold the truth at their mean");
    }

    #[test]
    fn a_pedestrian_unseen_for_longer_than_the_gap_vanishes_and_a_scene_ended_counts_the_rest() {
        let mut o = OnlineScores::new(2.0);
        o.asked("a", &frame(0.0, &[(1, 0.0), (2, 0.0)]), None, None, usize::MAX);
        o.asked("a", &frame(0.0, &[(1, 0.0), (2, 0.0)]), None, None, usize::MAX);
        o.answered("a", 0.0, predicted(&[1, 2]), usize::MAX);
        assert_eq!(o.pending(), 4);
        // 2 is seen until 1.0 s, then not again: vanished once 2 s have passed without it (at 3.1 s).
        for k in 1..=50 {
            let t = 0.1 * k as f64;
            let peds: &[(i64, f64)] = if t <= 1.0 + 1e-9 { &[(1, t), (2, t)] } else { &[(1, t)] };
            o.observe("a", &frame(t, peds));
        }
        let s = &o.models()["m"];
        assert_eq!((s.scored, s.unscored.get("vanished")), (1, Some(&1)), "{s:?}");
        // The second forecast was never answered; its answer after the scene ended counts as scene_ended.
        assert!(o.end_scene("a", Unscored::SceneEnded) > 0);
        o.answered("a", 0.0, predicted(&[1, 2]), usize::MAX);
        assert_eq!((o.models()["m"].unscored.get("scene_ended"), o.pending(), o.bytes()), (Some(&2), 0, 0));
    }

    #[test]
    fn what_the_bytes_cannot_hold_is_refused_and_counted_and_a_failed_forecast_frees_its_entry() {
        let mut o = OnlineScores::new(2.0);
        assert_eq!(o.asked("a", &frame(0.0, &[(1, 0.0)]), None, None, 0), 0);
        o.answered("a", 0.0, predicted(&[1]), usize::MAX);
        let held = o.asked("a", &frame(0.4, &[(1, 0.4)]), None, None, usize::MAX);
        assert!(held > 0 && o.bytes() == held);
        o.answered("a", 0.4, predicted(&[1]), 10);
        assert_eq!((o.models()["m"].unscored.get("session_bytes"), o.pending(), o.bytes()), (Some(&2), 0, 0));
        o.asked("a", &frame(0.8, &[(1, 0.8)]), None, None, usize::MAX);
        o.failed("a", 0.8);
        assert_eq!((o.pending(), o.bytes(), o.models()["m"].scored), (0, 0, 0));
    }

    /// The documented rule, tick by tick: a pedestrian's forecast at t0 is scored once the frames cover t0 + 4.8 s,
    /// whatever the other pedestrians of that forecast do; one unseen for longer than the gap is vanished when a
    /// frame shows that, and at the scene's end only what is still uncovered is `scene_ended`.
    #[test]
    fn each_pedestrian_is_scored_by_its_own_horizon_when_another_leaves_early() {
        let mut o = OnlineScores::new(2.0);
        let (horizon, eps) = (DT * PRED_LEN as f64, 1e-6);
        // 10 Hz for 12 s; pedestrian 1 walks the whole time, pedestrian 2 leaves after t = 3.0; a forecast every 0.4 s.
        let mut asked: Vec<f64> = Vec::new();
        for k in 0..=120 {
            let t = 0.1 * k as f64;
            let peds: Vec<(i64, f64)> = if t <= 3.0 + eps { vec![(1, t), (2, t)] } else { vec![(1, t)] };
            let frame = frame(t, &peds);
            o.observe("a", &frame);
            if k % 4 == 0 {
                o.asked("a", &frame, None, None, usize::MAX);
                o.answered("a", t, predicted(&peds.iter().map(|p| p.0).collect::<Vec<_>>()), usize::MAX);
                asked.push(t);
            }
            // The rule: pedestrian 1's forecasts whose horizon the frames cover are scored; pedestrian 2's (t0 ≤ 3.0,
            // none of whose horizons end by 3.0) vanish at the first frame more than 2 s after its last, 5.1 s.
            let scored = asked.iter().filter(|&&t0| t0 + horizon <= t + eps).count() as u64;
            let vanished = if t >= 5.1 - eps { asked.iter().filter(|&&t0| t0 <= 3.0 + eps).count() as u64 } else { 0 };
            let m = o.models().get("m").cloned().unwrap_or_default();
            assert_eq!((m.scored, m.unscored.get("vanished").copied().unwrap_or(0)), (scored, vanished), "at t = {t:.1}");
        }
        // The scene ends at 12.0: pedestrian 1's forecasts whose horizon is not covered (t0 > 7.2) are scene_ended.
        o.end_scene("a", Unscored::SceneEnded);
        let m = &o.models()["m"];
        let uncovered = asked.iter().filter(|&&t0| t0 + horizon > 12.0 + eps).count() as u64;
        assert_eq!((m.unscored.get("scene_ended").copied(), o.pending(), o.bytes()), (Some(uncovered), 0, 0), "{m:?}");
        assert_eq!(m.scored + uncovered + m.unscored["vanished"], asked.len() as u64 + 8, "every pedestrian forecast counted once");
    }

    #[test]
    fn at_the_scene_end_a_pedestrian_unseen_for_longer_than_the_gap_is_vanished_and_only_the_rest_scene_ended() {
        // Scene a ends 1.9 s after pedestrian 2 was last seen, scene b 2.1 s after: 2 is scene_ended in a, vanished
        // in b; pedestrian 1, seen to the end in both, is scene_ended in both (its 4.8 s were not covered).
        let mut o = OnlineScores::new(2.0);
        for (scene, end) in [("a", 2.4), ("b", 2.6)] {
            o.asked(scene, &frame(0.0, &[(1, 0.0), (2, 0.0)]), None, None, usize::MAX);
            o.answered(scene, 0.0, predicted(&[1, 2]), usize::MAX);
            for k in 1..=(end * 10.0_f64).round() as usize {
                let t = 0.1 * k as f64;
                let peds: &[(i64, f64)] = if t <= 0.5 + 1e-9 { &[(1, t), (2, t)] } else { &[(1, t)] };
                o.observe(scene, &frame(t, peds));
            }
            o.end_scene(scene, Unscored::SceneEnded);
        }
        let m = &o.models()["m"];
        assert_eq!((m.unscored.get("vanished"), m.unscored.get("scene_ended"), o.pending()), (Some(&1), Some(&3), 0), "{m:?}");
    }

    #[test]
    fn the_reasons_registered_at_start_are_the_codes() {
        let codes = [Unscored::Vanished, Unscored::SceneEnded, Unscored::SessionBytes, Unscored::SessionEnded].map(Unscored::code);
        assert_eq!(codes, m::UNSCORED_REASONS);
    }
}
