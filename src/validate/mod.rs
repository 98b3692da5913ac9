//! Scene → tensors of the ONNX contract: checks every rule, resamples whatever frame rate the caller has onto
//! the model's 8 observation steps (t0 − 0.4·k, k = 7…0), decides which pedestrians can be predicted, and centres
//! everything on a scene origin (models see only relative quantities; f32 keeps millimetres only near zero).

use std::collections::{HashMap, HashSet};

use crate::contract::{observation_times, DT, HISTORY_S, OBS_LEN};
use crate::error::PredictError;
mod limits;
mod plans;
pub use limits::{Interactions, Limits, Partners, Work};

use crate::conflicts::VehicleFuture;

use crate::scene::{AgentId, AgentKind, Frame, Output, OutputRequest, PredictRequest, SkipReason, Skipped};

pub use limits::COORD_LIMIT_M;
/// |t| beyond this is not seconds: Unix time in seconds is 1.8e9 now, in milliseconds 1.8e12.
pub const TIME_LIMIT_S: f64 = 1e10;
/// Frame intervals a tracker can plausibly have; a scene whose median interval is outside is in another unit.
pub const FRAME_INTERVAL_S: (f64, f64) = (1e-3, 10.0);
/// Steps within this of one of an agent's own observations count as observed (`observed_steps`).
pub const OBSERVED_WITHIN_S: f64 = DT / 2.0;
pub const DEFAULT_SAMPLES: u32 = 20;
pub const MAX_SAMPLES: u32 = 100;
/// Longest request id a client may send (REST's `x-request-id`, gRPC's `request_id`): an id pairs answers with
/// requests and names them in logs, and every answer and log line copies it.
pub const MAX_REQUEST_ID_LEN: usize = 128;

/// A request id sent in a message (gRPC's `request_id`; empty is none): at most `MAX_REQUEST_ID_LEN` bytes.
pub fn request_id(id: &str) -> Result<(), PredictError> {
    if id.len() <= MAX_REQUEST_ID_LEN {
        return Ok(());
    }
    Err(PredictError::InvalidRequest {
        path: "request_id".into(),
        reason: format!("it is {} bytes, more than the limit of {MAX_REQUEST_ID_LEN}; send a shorter id", id.len()),
    })
}
/// A pedestrian needs this many real (observed or interpolated) steps; the rest are extrapolated.
pub const MIN_OBSERVED_STEPS: usize = 2;
/// Two times closer than this are the same instant: callers' clocks are rounded, 0.4·k is not exact in binary,
/// and 0.1 ms still resolves f64 unix-epoch seconds (ulp ≈ 2.4e-7 s).
pub const TIME_EPS: f64 = 1e-4;

/// One scene ready for the model (B = 1). Positions are relative to `origin`.
#[derive(Debug, Clone, PartialEq)]
pub struct SceneTensors {
    pub t0: f64,
    pub origin: [f64; 2],
    pub num_samples: u32,
    pub ped_ids: Vec<AgentId>,
    pub observed_steps: Vec<u8>,
    /// For each pedestrian in the order the client listed them (first appearance), its row in the tensors, which
    /// are in canonical order.
    pub listed: Vec<usize>,
    /// [N, 8, 2]
    pub ped_obs: Vec<f32>,
    /// [M, 8, 2], M ≥ 1: a scene without vehicles carries one masked dummy, as the contract asks.
    pub veh_obs: Vec<f32>,
    /// [M, 8]
    pub veh_mask: Vec<f32>,
    /// Real vehicles (M minus the dummy, if any).
    pub num_vehicles: usize,
    pub skipped: Vec<Skipped>,
    /// What the answer carries besides the means.
    pub output: Output,
    /// With `output.conflicts`: the vehicle futures each pedestrian's samples are scored against, in the caller's
    /// frame (`plans::futures`).
    pub futures: Vec<VehicleFuture>,
}

impl SceneTensors {
    /// What the scene costs a model that pairs each pedestrian `with` those agents (`Work`).
    pub fn work(&self, with: Interactions) -> Work {
        Work::of_scene(self.n(), self.num_vehicles, self.num_samples, with).with_conflicts(self.futures.len(), self.num_samples)
    }

    pub fn n(&self) -> usize {
        self.ped_ids.len()
    }
    pub fn m(&self) -> usize {
        self.veh_mask.len() / OBS_LEN
    }
}

pub fn num_samples(req: &PredictRequest) -> Result<u32, PredictError> {
    match req.num_samples {
        None => Ok(DEFAULT_SAMPLES),
        Some(v) if (1..=MAX_SAMPLES as i64).contains(&v) => Ok(v as u32),
        Some(v) => Err(PredictError::NumSamplesOutOfRange { value: v, max: MAX_SAMPLES }),
    }
}

/// An agent's observations from the frames that can shape the 8 steps.
struct Track<'a> {
    kind: AgentKind,
    id: &'a AgentId,
    /// (t, x, y) in frame order, hence in time order.
    obs: Vec<(f64, f64, f64)>,
}

/// An agent's position at each step, and which steps are real (observed or interpolated).
type Steps = ([[f64; 2]; OBS_LEN], [bool; OBS_LEN]);

/// Who gets a forecast and what the model sees of everyone, in the caller's frame.
struct Selection<'a> {
    /// id, position at each step (the missing early steps extrapolated), steps backed by the caller's frames
    pedestrians: Vec<(&'a AgentId, [[f64; 2]; OBS_LEN], u8)>,
    /// id, position and mask at each step
    vehicles: Vec<(&'a AgentId, Steps)>,
    skipped: Vec<Skipped>,
}

/// A scene as the model's tensors: rules → tracks → who is predicted → tensors.
pub fn validate(req: &PredictRequest, limits: &Limits) -> Result<SceneTensors, PredictError> {
    validate_frames(req, limits, Checked::No)
}

/// Whether each frame has passed `check_frame` in order already (a session's): then only the rules on the frames
/// as a whole are checked again. The tensors are the same either way.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Checked {
    No,
    EachFrame,
}

pub fn validate_frames(req: &PredictRequest, limits: &Limits, checked: Checked) -> Result<SceneTensors, PredictError> {
    let num_samples = check_rules(req, limits, checked)?;
    let output = OutputRequest::checked(req.output.as_ref(), num_samples)?;
    let t0 = req.frames[req.frames.len() - 1].t;
    let times = observation_times(t0);
    let tracks = tracks(&req.frames, &times);
    let selection = select(&tracks, &times, limits.max_gap_s);
    if selection.pedestrians.len() > limits.max_pedestrians {
        return Err(PredictError::TooManyPedestrians { count: selection.pedestrians.len(), limit: limits.max_pedestrians });
    }
    if selection.vehicles.len() > limits.max_vehicles {
        return Err(PredictError::TooManyVehicles { count: selection.vehicles.len(), limit: limits.max_vehicles });
    }
    let text = |id: &AgentId| canonical(id).0.into_owned();
    if !req.plans.is_empty() {
        plans::check(&req.plans, &tracks.iter().filter(|t| t.kind != AgentKind::Vehicle).map(|t| text(t.id)).collect())?;
    }
    let futures = if output.conflicts.is_some() {
        let mut vehicles: Vec<_> = selection.vehicles.iter().collect();
        vehicles.sort_by(|a, b| canonical(a.0).cmp(&canonical(b.0)));
        let observed: Vec<plans::Observed> = vehicles.into_iter().map(|(id, (pos, mask))| (text(id), *pos, *mask)).collect();
        plans::futures(&req.plans, &observed)
    } else {
        Vec::new()
    };
    Ok(SceneTensors { output, futures, ..tensors(selection, t0, num_samples) })
}

/// Every rule on every frame, before any work: a client learns about the first broken rule, wherever it is.
/// Returns the number of samples asked for.
fn check_rules(req: &PredictRequest, limits: &Limits, checked: Checked) -> Result<u32, PredictError> {
    let num_samples = num_samples(req)?;
    let frames = &req.frames;
    if frames.is_empty() {
        return Err(PredictError::NoFrames);
    }
    if frames.len() > limits.max_frames {
        return Err(PredictError::TooManyFrames { count: frames.len(), limit: limits.max_frames });
    }
    let mut seen: HashSet<&AgentId> = HashSet::new();
    for (i, frame) in frames.iter().enumerate().filter(|_| checked == Checked::No) {
        check_frame(i, frame, i.checked_sub(1).map(|p| frames[p].t), limits, &mut seen)?;
    }
    if let Some(median) = median_interval(frames) {
        if !(FRAME_INTERVAL_S.0..=FRAME_INTERVAL_S.1).contains(&median) {
            return Err(PredictError::TimeUnitSuspect { median_interval: median, range: FRAME_INTERVAL_S });
        }
    }
    let given = frames[frames.len() - 1].t - frames[0].t;
    if given < HISTORY_S - TIME_EPS {
        return Err(PredictError::InsufficientHistory { given, needed: HISTORY_S });
    }
    Ok(num_samples)
}

/// The rules on one frame, `frames[i]` of its request, after a frame at `prev_t`: what a session checks of each
/// frame as it arrives (`predict::session`), so that a frame it keeps can never fail the scene later.
pub fn check_frame<'a>(i: usize, frame: &'a Frame, prev_t: Option<f64>, limits: &Limits, seen: &mut HashSet<&'a AgentId>) -> Result<(), PredictError> {
    if !frame.t.is_finite() {
        return Err(PredictError::NonFiniteNumber { path: format!("frames[{i}].t") });
    }
    if frame.t.abs() > TIME_LIMIT_S {
        return Err(PredictError::TimestampOutOfRange { path: format!("frames[{i}].t"), value: frame.t, limit: TIME_LIMIT_S });
    }
    if let Some(prev) = prev_t.filter(|&prev| frame.t <= prev) {
        return Err(PredictError::TimestampsNotIncreasing { path: format!("frames[{i}].t"), t: frame.t, prev });
    }
    if frame.agents.len() > limits.max_agents_per_frame {
        return Err(PredictError::TooManyAgents { frame: i, count: frame.agents.len(), limit: limits.max_agents_per_frame });
    }
    seen.clear();
    for (j, a) in frame.agents.iter().enumerate() {
        for (axis, v) in [("x", a.x), ("y", a.y)] {
            if !v.is_finite() {
                return Err(PredictError::NonFiniteNumber { path: format!("frames[{i}].agents[{j}].{axis}") });
            }
            if v.abs() > COORD_LIMIT_M {
                return Err(PredictError::CoordinateOutOfRange { path: format!("frames[{i}].agents[{j}].{axis}"), value: v, limit: COORD_LIMIT_M });
            }
        }
        if AgentKind::parse(&a.kind).is_none() {
            return Err(PredictError::UnknownAgentType { path: format!("frames[{i}].agents[{j}].type"), value: a.kind.clone() });
        }
        if !seen.insert(&a.id) {
            return Err(PredictError::DuplicateAgentId { path: format!("frames[{i}].agents[{j}].id"), id: a.id.to_string(), frame: i });
        }
    }
    Ok(())
}

/// Each agent's observations, in order of first appearance. Only the frames from the last one at or before the
/// first step can shape the 8 steps; agents seen only earlier have left the scene and are neither predicted nor
/// reported.
fn tracks<'a>(frames: &'a [Frame], times: &[f64; OBS_LEN]) -> Vec<Track<'a>> {
    let first = frames.iter().rposition(|f| f.t <= times[0] + TIME_EPS).unwrap_or(0);
    let mut tracks: Vec<Track> = Vec::new();
    let mut index: HashMap<(AgentKind, &AgentId), usize> = HashMap::new();
    for frame in &frames[first..] {
        for a in &frame.agents {
            let kind = AgentKind::parse(&a.kind).expect("checked by check_rules");
            let k = *index.entry((kind, &a.id)).or_insert_with(|| {
                tracks.push(Track { kind, id: &a.id, obs: Vec::new() });
                tracks.len() - 1
            });
            tracks[k].obs.push((frame.t, a.x, a.y));
        }
    }
    tracks
}

/// Pedestrians observed at t0 whose track, unbroken by a gap longer than `max_gap_s`, covers ≥
/// `MIN_OBSERVED_STEPS` steps are predicted (their earlier steps extrapolated at constant velocity); vehicles enter
/// at the steps their observations bracket; everyone else is skipped with a reason.
fn select<'a>(tracks: &[Track<'a>], times: &[f64; OBS_LEN], max_gap_s: f64) -> Selection<'a> {
    let mut sel = Selection { pedestrians: Vec::new(), vehicles: Vec::new(), skipped: Vec::new() };
    let skip = |t: &Track, reason: SkipReason| Skipped { id: t.id.clone(), kind: t.kind.as_str().to_string(), reason };
    for track in tracks {
        match track.kind {
            AgentKind::Pedestrian => {
                let Resampled { mut pos, mask, observed } = resample(&track.obs, times, max_gap_s);
                if !mask[OBS_LEN - 1] {
                    sel.skipped.push(skip(track, SkipReason::NotObservedAtT0));
                    continue;
                }
                // The unbroken part of the track that reaches t0: steps f..8.
                let f = mask.iter().rposition(|&m| !m).map_or(0, |k| k + 1);
                if OBS_LEN - f < MIN_OBSERVED_STEPS {
                    sel.skipped.push(skip(track, SkipReason::TooFewObservedSteps));
                    continue;
                }
                let v = [pos[f + 1][0] - pos[f][0], pos[f + 1][1] - pos[f][1]];
                for k in 0..f {
                    let back = (f - k) as f64;
                    pos[k] = [pos[f][0] - back * v[0], pos[f][1] - back * v[1]];
                }
                let observed_steps = observed[f..].iter().filter(|&&o| o).count() as u8;
                sel.pedestrians.push((track.id, pos, observed_steps));
            }
            AgentKind::Vehicle => {
                let Resampled { pos, mask, .. } = resample(&track.obs, times, max_gap_s);
                if mask.iter().any(|&m| m) {
                    sel.vehicles.push((track.id, (pos, mask)));
                }
            }
            AgentKind::Cyclist | AgentKind::Other => sel.skipped.push(skip(track, SkipReason::UnsupportedType)),
        }
    }
    sel
}

/// The order in which agents enter the model: by the text of their id (a REST `7` and a gRPC `"7"` sort alike),
/// so that the answer does not depend on the order in which a client lists them, whose models are
/// permutation-equivariant only up to rounding and whose noise rows follow this order.
fn canonical(id: &AgentId) -> (std::borrow::Cow<'_, str>, bool) {
    match id {
        AgentId::Int(i) => (i.to_string().into(), false),
        AgentId::Str(s) => (s.as_str().into(), true),
    }
}

/// The contract's tensors, centred on the mean pedestrian position at t0, agents in canonical order.
fn tensors(mut sel: Selection, t0: f64, num_samples: u32) -> SceneTensors {
    let peds = &sel.pedestrians;
    let mut rows: Vec<usize> = (0..peds.len()).collect();
    rows.sort_by(|&a, &b| canonical(peds[a].0).cmp(&canonical(peds[b].0)));
    // Answers list pedestrians as the client did: response position r is model row `listed[r]`.
    let mut listed = vec![0; rows.len()];
    for (row, &p) in rows.iter().enumerate() {
        listed[p] = row;
    }
    sel.vehicles.sort_by(|a, b| canonical(a.0).cmp(&canonical(b.0)));
    let origin = if peds.is_empty() {
        [0.0, 0.0]
    } else {
        let n = peds.len() as f64;
        let sx: f64 = rows.iter().map(|&p| peds[p].1[OBS_LEN - 1][0]).sum();
        let sy: f64 = rows.iter().map(|&p| peds[p].1[OBS_LEN - 1][1]).sum();
        [sx / n, sy / n]
    };
    let mut ped_obs = Vec::with_capacity(peds.len() * OBS_LEN * 2);
    for &p in &rows {
        for q in &peds[p].1 {
            ped_obs.push((q[0] - origin[0]) as f32);
            ped_obs.push((q[1] - origin[1]) as f32);
        }
    }
    let m = sel.vehicles.len().max(1);
    let mut veh_obs = vec![0f32; m * OBS_LEN * 2];
    let mut veh_mask = vec![0f32; m * OBS_LEN];
    for (j, (_, (pos, mask))) in sel.vehicles.iter().enumerate() {
        for k in 0..OBS_LEN {
            if mask[k] {
                veh_obs[(j * OBS_LEN + k) * 2] = (pos[k][0] - origin[0]) as f32;
                veh_obs[(j * OBS_LEN + k) * 2 + 1] = (pos[k][1] - origin[1]) as f32;
                veh_mask[j * OBS_LEN + k] = 1.0;
            }
        }
    }
    SceneTensors {
        t0,
        origin,
        num_samples,
        ped_ids: rows.iter().map(|&p| peds[p].0.clone()).collect(),
        observed_steps: rows.iter().map(|&p| peds[p].2).collect(),
        listed,
        ped_obs,
        veh_obs,
        veh_mask,
        num_vehicles: sel.vehicles.len(),
        skipped: sel.skipped,
        output: Output::default(),
        futures: Vec::new(),
    }
}

/// The median interval between consecutive frames, where there are two or more.
fn median_interval(frames: &[Frame]) -> Option<f64> {
    let mut gaps: Vec<f64> = frames.windows(2).map(|w| w[1].t - w[0].t).collect();
    if gaps.is_empty() {
        return None;
    }
    let mid = gaps.len() / 2;
    Some(*gaps.select_nth_unstable_by(mid, |a, b| a.total_cmp(b)).1)
}

/// One agent at the observation times.
struct Resampled {
    pos: [[f64; 2]; OBS_LEN],
    /// The agent's observations bracket the step, across no gap longer than the limit.
    mask: [bool; OBS_LEN],
    /// The step is within `OBSERVED_WITHIN_S` of one of the agent's own observations.
    observed: [bool; OBS_LEN],
}

/// Positions of one agent at the observation times by linear interpolation between its own observations, where
/// they are at most `max_gap_s` apart (a time within TIME_EPS of an observation counts as that observation).
fn resample(obs: &[(f64, f64, f64)], times: &[f64; OBS_LEN], max_gap_s: f64) -> Resampled {
    let mut r = Resampled { pos: [[0.0; 2]; OBS_LEN], mask: [false; OBS_LEN], observed: [false; OBS_LEN] };
    let mut i = 0; // first observation not before the current time
    for (k, &tau) in times.iter().enumerate() {
        while i < obs.len() && obs[i].0 < tau - TIME_EPS {
            i += 1;
        }
        if i == obs.len() {
            break;
        }
        let (tb, xb, yb) = obs[i];
        if (tb - tau).abs() <= TIME_EPS {
            r.pos[k] = [xb, yb];
            r.mask[k] = true;
            r.observed[k] = true;
        } else if i > 0 && tb - obs[i - 1].0 <= max_gap_s + TIME_EPS {
            let (ta, xa, ya) = obs[i - 1];
            let w = (tau - ta) / (tb - ta);
            r.pos[k] = [xa + w * (xb - xa), ya + w * (yb - ya)];
            r.mask[k] = true;
            r.observed[k] = (tau - ta).min(tb - tau) <= OBSERVED_WITHIN_S + TIME_EPS;
        }
    }
    r
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::{Agent, Frame};

    fn agent(id: i64, kind: &str, x: f64, y: f64) -> Agent {
        Agent { id: AgentId::Int(id), kind: kind.into(), x, y }
    }

    fn request(frames: Vec<Frame>) -> PredictRequest {
        PredictRequest { frames, ..Default::default() }
    }

    /// `n` frames at `hz`, ending at t = 10; pedestrian 1 walks +x at 1 m/s from (2, 3), vehicle 9 drives +y
    /// at 5 m/s from (-4, 0), both observed in every frame.
    fn walking(n: usize, hz: f64) -> PredictRequest {
        let frames = (0..n)
            .map(|i| {
                let t = 10.0 - (n - 1 - i) as f64 / hz;
                let s = t - 10.0;
                Frame { t, agents: vec![agent(1, "pedestrian", 2.0 + s, 3.0), agent(9, "vehicle", -4.0, 5.0 * s)] }
            })
            .collect();
        request(frames)
    }

    fn close(a: &[f32], b: &[f32]) {
        assert_eq!(a.len(), b.len());
        for (x, y) in a.iter().zip(b) {
            assert!((x - y).abs() < 1e-5, "{a:?} != {b:?}");
        }
    }

    #[test]
    fn grid_scene_gives_exact_centred_tensors() {
        let s = validate(&walking(8, 2.5), &Limits::default()).unwrap();
        assert_eq!(s.t0, 10.0);
        assert_eq!(s.origin, [2.0, 3.0]);
        assert_eq!(s.ped_ids, vec![AgentId::Int(1)]);
        assert_eq!(s.observed_steps, vec![8]);
        let want: Vec<f32> = (0..8).flat_map(|k| [-0.4 * (7 - k) as f32, 0.0]).collect();
        close(&s.ped_obs, &want);
        let veh: Vec<f32> = (0..8).flat_map(|k| [-6.0, -3.0 - 2.0 * (7 - k) as f32]).collect();
        close(&s.veh_obs, &veh);
        assert_eq!(s.veh_mask, vec![1.0; 8]);
        assert_eq!(s.num_vehicles, 1);
        assert!(s.skipped.is_empty());
    }

    #[test]
    fn ten_and_thirty_hz_resample_to_the_same_tensors() {
        let grid = validate(&walking(8, 2.5), &Limits::default()).unwrap();
        for (n, hz) in [(29, 10.0), (85, 30.0), (40, 10.0)] {
            let s = validate(&walking(n, hz), &Limits::default()).unwrap();
            close(&s.ped_obs, &grid.ped_obs);
            close(&s.veh_obs, &grid.veh_obs);
            assert_eq!(s.veh_mask, grid.veh_mask);
        }
    }

    #[test]
    fn jittered_frames_interpolate_linearly() {
        // frames at 0, 1.3, 2.9 s (t0 = 2.9): steps at 0.1 … 2.9 fall between them
        let frames = [(0.0, 0.0), (1.3, 1.3), (2.9, 4.5)].iter().map(|&(t, x)| Frame { t, agents: vec![agent(1, "pedestrian", x, 0.0)] }).collect();
        let s = validate(&request(frames), &Limits::default()).unwrap();
        let truth = |t: f64| if t <= 1.3 { t } else { 1.3 + (t - 1.3) * 2.0 };
        let want: Vec<f32> = observation_times(2.9).iter().flat_map(|&t| [(truth(t) - 4.5) as f32, 0.0]).collect();
        close(&s.ped_obs, &want);
    }

    #[test]
    fn late_pedestrian_is_extrapolated_at_constant_velocity() {
        let mut req = walking(8, 2.5);
        // pedestrian 2 appears at the last 3 steps, moving +y 0.5 m per step from (0, 0)
        for (k, f) in req.frames.iter_mut().enumerate().skip(5) {
            f.agents.push(agent(2, "pedestrian", 0.0, 0.5 * (k - 5) as f64));
        }
        let s = validate(&req, &Limits::default()).unwrap();
        assert_eq!(s.observed_steps, vec![8, 3]);
        assert_eq!(s.origin, [1.0, 2.0]); // mean of (2, 3) and (0, 1)
        let want: Vec<f32> = (0..8).flat_map(|k| [-1.0, 0.5 * (k as f32 - 5.0) - 2.0]).collect();
        close(&s.ped_obs[16..], &want);
    }

    #[test]
    fn pedestrians_that_cannot_be_predicted_are_skipped_with_reasons() {
        let mut req = walking(8, 2.5);
        req.frames[7].agents.push(agent(3, "pedestrian", 1.0, 1.0)); // only at t0
        req.frames[3].agents.push(agent(4, "pedestrian", 1.0, 1.0)); // gone before t0
        req.frames[7].agents.push(agent(5, "cyclist", 1.0, 1.0));
        req.frames[7].agents.push(agent(6, "other", 1.0, 1.0));
        let s = validate(&req, &Limits::default()).unwrap();
        assert_eq!(s.ped_ids, vec![AgentId::Int(1)]);
        let reasons: Vec<(String, &str)> = s.skipped.iter().map(|k| (k.id.to_string(), k.reason.code())).collect();
        assert_eq!(
            reasons,
            vec![
                ("4".into(), "not_observed_at_t0"),
                ("3".into(), "too_few_observed_steps"),
                ("5".into(), "unsupported_type"),
                ("6".into(), "unsupported_type"),
            ]
        );
    }

    #[test]
    fn vehicles_are_masked_where_they_cannot_be_interpolated() {
        let mut req = walking(8, 2.5);
        for f in req.frames.iter_mut() {
            f.agents.retain(|a| a.kind != "vehicle");
        }
        let s = validate(&req, &Limits::default()).unwrap();
        assert_eq!((s.m(), s.num_vehicles), (1, 0));
        assert_eq!(s.veh_mask, vec![0.0; 8]);
        // a vehicle seen at steps 2 and 4 only is real at 2, 3 (interpolated) and 4
        req.frames[2].agents.push(agent(8, "vehicle", 0.0, 0.0));
        req.frames[4].agents.push(agent(8, "vehicle", 2.0, 0.0));
        let s = validate(&req, &Limits::default()).unwrap();
        assert_eq!(s.veh_mask, vec![0., 0., 1., 1., 1., 0., 0., 0.]);
        close(&s.veh_obs[4..10], &[-2.0, -3.0, -1.0, -3.0, 0.0, -3.0]);
        assert_eq!(s.veh_obs[10..], [0.0; 6]);
    }

    #[test]
    fn older_frames_than_the_history_are_ignored() {
        let long = validate(&walking(20, 2.5), &Limits::default()).unwrap();
        let short = validate(&walking(8, 2.5), &Limits::default()).unwrap();
        assert_eq!(long, short);
    }

    fn code(req: &PredictRequest, limits: &Limits) -> &'static str {
        validate(req, limits).unwrap_err().code()
    }

    #[test]
    fn every_rule_has_its_own_error() {
        let l = Limits::default();
        assert_eq!(code(&request(vec![]), &l), "no_frames");
        let mut r = walking(8, 2.5);
        r.num_samples = Some(0);
        assert_eq!(code(&r, &l), "num_samples_out_of_range");
        r.num_samples = Some(101);
        assert_eq!(code(&r, &l), "num_samples_out_of_range");
        assert_eq!(code(&walking(7, 2.5), &l), "insufficient_history");
        let mut r = walking(8, 2.5);
        r.frames[3].t = r.frames[2].t;
        assert_eq!(code(&r, &l), "timestamps_not_increasing");
        let mut r = walking(8, 2.5);
        r.frames[3].t = f64::NAN;
        assert_eq!(code(&r, &l), "non_finite_number");
        let mut r = walking(8, 2.5);
        r.frames[3].agents[0].y = f64::INFINITY;
        assert_eq!(code(&r, &l), "non_finite_number");
        let mut r = walking(8, 2.5);
        r.frames[3].agents[0].x = 1.5e5;
        assert_eq!(code(&r, &l), "coordinate_out_of_range");
        let mut r = walking(8, 2.5);
        r.frames[3].agents[1].id = AgentId::Int(1);
        assert_eq!(code(&r, &l), "duplicate_agent_id");
        let mut r = walking(8, 2.5);
        r.frames[3].agents[1].kind = "car".into();
        assert_eq!(code(&r, &l), "unknown_agent_type");
        let small = Limits {
            max_frames: 7,
            max_agents_per_frame: 1,
            max_pedestrians: 0,
            max_vehicles: 0,
            max_batch_scenes: 1,
            max_gap_s: 2.0,
            max_scene_pairs: u64::MAX,
            max_scene_cost: u64::MAX,
        };
        assert_eq!(code(&walking(8, 2.5), &small), "too_many_frames");
        assert_eq!(code(&walking(8, 2.5), &Limits { max_frames: 8, ..small.clone() }), "too_many_agents");
        let big = Limits { max_frames: 8, max_agents_per_frame: 2, ..small };
        assert_eq!(code(&walking(8, 2.5), &big), "too_many_pedestrians");
        assert_eq!(code(&walking(8, 2.5), &Limits { max_pedestrians: 1, ..big }), "too_many_vehicles");
    }

    #[test]
    fn errors_point_at_the_offending_field() {
        let mut r = walking(8, 2.5);
        r.frames[3].agents[1].x = -2e5;
        let e = validate(&r, &Limits::default()).unwrap_err();
        assert_eq!(e.details()[0].path, "frames[3].agents[1].x");
        let e = validate(&walking(5, 2.5), &Limits::default()).unwrap_err();
        assert!(e.to_string().contains("1.600 s"), "{e}");
    }

    #[test]
    fn timestamps_in_another_unit_are_refused_with_a_hint() {
        let mut ns = walking(8, 2.5);
        for f in ns.frames.iter_mut() {
            f.t = (1.7e9 + f.t) * 1e9;
        }
        let e = validate(&ns, &Limits::default()).unwrap_err();
        assert_eq!(e.code(), "timestamp_out_of_range");
        assert!(e.to_string().contains("nanoseconds"), "{e}");
        let mut ms = walking(8, 2.5);
        for f in ms.frames.iter_mut() {
            f.t *= 1000.0;
        }
        let e = validate(&ms, &Limits::default()).unwrap_err();
        assert_eq!(e.code(), "time_unit_suspect");
        assert!(e.to_string().contains("median of 400 s") && e.to_string().contains("milliseconds"), "{e}");
        let mut fast = walking(8, 2.5);
        for (k, f) in fast.frames.iter_mut().enumerate() {
            f.t = 1e-4 * k as f64;
        }
        assert_eq!(validate(&fast, &Limits::default()).unwrap_err().code(), "time_unit_suspect");
    }

    #[test]
    fn frames_checked_one_by_one_give_the_same_tensors_and_the_same_scene_rules() {
        let scene =
            crate::synth::scene(&crate::synth::SynthOptions { pedestrians: 5, vehicles: 2, seed: 3, hz: 10.0, history_s: 3.0, t0: 50.0, num_samples: 20 });
        assert_eq!(validate(&scene, &Limits::DEFAULT).unwrap(), validate_frames(&scene, &Limits::DEFAULT, Checked::EachFrame).unwrap());
        // The rules on the frames as a whole still hold.
        let short = PredictRequest { frames: scene.frames[20..].to_vec(), ..scene.clone() };
        assert_eq!(validate_frames(&short, &Limits::DEFAULT, Checked::EachFrame).unwrap_err().code(), "insufficient_history");
        let many = Limits { max_frames: 10, ..Limits::DEFAULT };
        assert_eq!(validate_frames(&scene, &many, Checked::EachFrame).unwrap_err().code(), "too_many_frames");
    }

    #[test]
    fn long_gaps_break_tracks_instead_of_being_bridged() {
        // pedestrian 5 at t0 − 2.8 and t0 only: one gap of 2.8 s
        let mut req = walking(8, 2.5);
        req.frames[0].agents.push(agent(5, "pedestrian", 0.0, 0.0));
        req.frames[7].agents.push(agent(5, "pedestrian", 2.8, 0.0));
        let s = validate(&req, &Limits::default()).unwrap();
        assert_eq!(s.skipped.iter().map(|k| (k.id.to_string(), k.reason.code())).collect::<Vec<_>>(), vec![("5".into(), "too_few_observed_steps")]);
        let bridged = validate(&req, &Limits { max_gap_s: 3.0, ..Limits::default() }).unwrap();
        // bridged, it is predicted, but only the two steps it was seen at count as observed
        assert_eq!(bridged.observed_steps, vec![8, 2]);
        // a vehicle with the same gap is masked between its observations
        let mut req = walking(8, 2.5);
        req.frames[0].agents.push(agent(8, "vehicle", 0.0, 0.0));
        req.frames[7].agents.push(agent(8, "vehicle", 2.8, 0.0));
        let s = validate(&req, &Limits::default()).unwrap();
        // vehicle 8 sorts before vehicle 9
        assert_eq!(s.veh_mask[..8], [1., 0., 0., 0., 0., 0., 0., 1.]);
    }

    #[test]
    fn observed_steps_count_steps_near_a_real_observation() {
        // a 1 Hz tracker: frames at t0 − 3 … t0; steps within 0.2 s of a frame: 0, −0.8, −1.2, −2.0, −2.8
        let frames = (0..4).map(|k| Frame { t: 10.0 - (3 - k) as f64, agents: vec![agent(1, "pedestrian", k as f64, 0.0)] }).collect();
        let s = validate(&request(frames), &Limits::default()).unwrap();
        assert_eq!(s.observed_steps, vec![5]);
        assert_eq!(validate(&walking(29, 10.0), &Limits::default()).unwrap().observed_steps, vec![8]);
    }

    #[test]
    fn the_order_agents_are_listed_in_does_not_change_the_tensors() {
        let mut req = walking(8, 2.5);
        for (k, f) in req.frames.iter_mut().enumerate() {
            f.agents.push(agent(2, "pedestrian", -1.0, 0.1 * k as f64));
            f.agents.push(Agent { id: AgentId::Str("b".into()), kind: "vehicle".into(), x: 3.0, y: k as f64 });
            f.agents.push(agent(10, "pedestrian", 5.0, 0.2 * k as f64));
        }
        let s = validate(&req, &Limits::default()).unwrap();
        let mut shuffled = req.clone();
        for (k, f) in shuffled.frames.iter_mut().enumerate() {
            f.agents.rotate_left(k % 5);
            if k % 2 == 1 {
                f.agents.reverse();
            }
        }
        let t = validate(&shuffled, &Limits::default()).unwrap();
        assert_eq!((&s.ped_obs, &s.veh_obs, &s.veh_mask, &s.ped_ids), (&t.ped_obs, &t.veh_obs, &t.veh_mask, &t.ped_ids));
        // canonical rows by the id's text: "1" < "10" < "2"; answers keep the client's order 1, 2, 10
        assert_eq!(s.ped_ids, vec![AgentId::Int(1), AgentId::Int(10), AgentId::Int(2)]);
        assert_eq!(s.listed, vec![0, 2, 1]);
    }

    #[test]
    fn times_in_error_texts_are_rounded() {
        let e = validate(&walking(5, 2.5), &Limits::default()).unwrap_err();
        assert_eq!(e.details()[0].reason, "must be at most t0 - 2.8 s");
    }

    #[test]
    fn a_scene_costs_a_model_the_pairs_it_looks_at() {
        let mut req = walking(8, 2.5);
        for f in req.frames.iter_mut() {
            f.agents.push(agent(2, "pedestrian", 0.0, f.t));
        }
        let t = validate(&req, &Limits::default()).unwrap();
        // 2 pedestrians, 1 vehicle, 20 samples
        assert_eq!(t.work(Interactions::all(true, true)), Work { pedestrians: 2, partners: 3, pairs: 6, pair_samples: 120 });
        assert_eq!(t.work(Interactions::all(false, true)).pairs, 2);
        assert_eq!(t.work(Interactions::all(false, false)), Work { pedestrians: 2, partners: 0, pairs: 0, pair_samples: 40 });
        let l = |max_scene_pairs, max_scene_cost| Limits { max_scene_pairs, max_scene_cost, ..Limits::default() };
        let w = t.work(Interactions::all(true, true));
        let none = Vec::new;
        assert!(w.check("m", &l(6, 120), none).is_ok());
        let e = w.check("m", &l(6, 119), none).unwrap_err();
        assert_eq!(e.code(), "scene_too_costly");
        assert!(e.to_string().contains("120 pair-samples (20 samples × 6 pairs)"), "{e}");
        assert!(!e.to_string().contains("neighbourhood"), "{e}");
        let e = w.check("m", &l(5, 120), none).unwrap_err();
        assert_eq!(e.code(), "too_many_pairs");
        assert!(e.to_string().contains("6 pairs (2 pedestrians × 3 agents each looks at)"), "{e}");
        // the errors name the loaded neighbourhood models other than the one refused
        let e = w.check("m", &l(5, 120), || vec!["m".into(), "m-k8".into()]).unwrap_err();
        assert!(e.to_string().ends_with("or use a neighbourhood model, which pairs each pedestrian with its nearest agents only (m-k8)"), "{e}");
        // a neighbourhood model pairs each pedestrian with at most k of each kind
        let nearest = |k| Interactions { pedestrians: Partners::Nearest(k), vehicles: Partners::Nearest(k) };
        assert_eq!(t.work(nearest(1)), Work { pedestrians: 2, partners: 2, pairs: 4, pair_samples: 80 });
        assert_eq!(t.work(nearest(8)), t.work(Interactions::all(true, true)));
        assert_eq!(Work::of_sizes(1, 2000, 400, 20, nearest(8)).pairs, 2000 * 16);
        // raw tensors of the same sizes cost the same; B scenes cost B times one
        assert_eq!(Work::of_sizes(1, 2, 1, 20, Interactions::all(true, true)), w);
        assert_eq!(Work::of_sizes(1, 2, 1, 20, Interactions::all(false, false)), t.work(Interactions::all(false, false)));
        assert_eq!(Work::of_sizes(3, 2, 1, 20, Interactions::all(true, true)), Work { pedestrians: 6, partners: 3, pairs: 18, pair_samples: 360 });
    }
}
