//! The rules on a request, each with its own error and the path of what broke it: the numbers asked for, the
//! request id, every frame (time, size, coordinates, agent types, duplicate ids), the frames as a whole (median
//! interval, history), and the answer options. A session checks each frame with the same `check_frame` as it
//! arrives. The plans' rules are in `plans`, the limits in `limits`.

use std::collections::HashSet;

use super::limits::{Limits, COORD_LIMIT_M};
use crate::conflicts::{ConflictRequest, ConflictSettings, DEFAULT_MARGIN_M, DEFAULT_THRESHOLD, MAX_MARGIN_M};
use crate::contract::HISTORY_S;
use crate::error::PredictError;
use crate::modes::MAX_MODES;
use crate::scene::{AgentId, AgentKind, Frame, Output, OutputRequest, PredictRequest};

/// |t| beyond this is not seconds: Unix time in seconds is 1.8e9 now, in milliseconds 1.8e12.
pub const TIME_LIMIT_S: f64 = 1e10;
/// Frame intervals a tracker can plausibly have; a scene whose median interval is outside is in another unit.
pub const FRAME_INTERVAL_S: (f64, f64) = (1e-3, 10.0);
pub const DEFAULT_SAMPLES: u32 = 20;
pub const MAX_SAMPLES: u32 = 100;
/// Longest request id a client may send (REST's `x-request-id`, gRPC's `request_id`): an id pairs answers with
/// requests and names them in logs, and every answer and log line copies it.
pub const MAX_REQUEST_ID_LEN: usize = 128;

/// A request id sent in a message (gRPC's `request_id`; empty is none): at most `MAX_REQUEST_ID_LEN` bytes.
pub fn request_id(id: &str) -> Result<(), PredictError> {
    message_id("request_id", id)
}

/// An id a message carries at `field` to pair its answer with it (the Open Inference Protocol's `id`, which every
/// answer copies): at most `MAX_REQUEST_ID_LEN` bytes, as a request id.
pub fn message_id(field: &str, id: &str) -> Result<(), PredictError> {
    if id.len() <= MAX_REQUEST_ID_LEN {
        return Ok(());
    }
    Err(PredictError::InvalidRequest {
        path: field.into(),
        reason: format!("it is {} bytes, more than the limit of {MAX_REQUEST_ID_LEN}; send a shorter id", id.len()),
    })
}

/// A session scene's id: not empty, and at most `MAX_REQUEST_ID_LEN` bytes (it names the scene in every answer).
pub fn scene_id(id: &str) -> Result<(), PredictError> {
    if id.is_empty() {
        return Err(PredictError::InvalidSceneId { reason: "must not be empty; name each scene of a session".into() });
    }
    if id.len() > MAX_REQUEST_ID_LEN {
        return Err(PredictError::InvalidSceneId { reason: format!("is {} bytes, more than the limit of {MAX_REQUEST_ID_LEN}; send a shorter id", id.len()) });
    }
    Ok(())
}

/// Two times closer than this are the same instant: callers' clocks are rounded, 0.4·k is not exact in binary,
/// and 0.1 ms still resolves f64 unix-epoch seconds (ulp ≈ 2.4e-7 s).
pub const TIME_EPS: f64 = 1e-4;

pub fn num_samples(req: &PredictRequest) -> Result<u32, PredictError> {
    match req.num_samples {
        None => Ok(DEFAULT_SAMPLES),
        Some(v) if (1..=MAX_SAMPLES as i64).contains(&v) => Ok(v as u32),
        Some(v) => Err(PredictError::NumSamplesOutOfRange { value: v, max: MAX_SAMPLES }),
    }
}

/// Whether each frame has passed `check_frame` in order already (a session's): then only the rules on the frames
/// as a whole are checked again. The tensors are the same either way.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Checked {
    No,
    EachFrame,
}

/// Every rule on the request, before any work: a client learns about the first broken rule, wherever it is.
/// Returns the number of samples asked for and the answer's options.
pub(super) fn check(req: &PredictRequest, limits: &Limits, checked: Checked) -> Result<(u32, Output), PredictError> {
    let num_samples = check_rules(req, limits, checked)?;
    Ok((num_samples, output(req.output.as_ref(), num_samples)?))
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
        if agent_kind(&a.kind).is_none() {
            return Err(PredictError::UnknownAgentType { path: format!("frames[{i}].agents[{j}].type"), value: a.kind.clone() });
        }
        if !seen.insert(&a.id) {
            return Err(PredictError::DuplicateAgentId { path: format!("frames[{i}].agents[{j}].id"), id: a.id.to_string(), frame: i });
        }
    }
    Ok(())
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

/// The answer options of a request, checked: modes and worlds within 1..=`MAX_MODES` and at most
/// `num_samples`.
pub fn output(req: Option<&OutputRequest>, num_samples: u32) -> Result<Output, PredictError> {
    let Some(req) = req else { return Ok(Output::default()) };
    let count = |k: Option<i64>, field: &str| match k {
        None => Ok(None),
        Some(k) if (1..=MAX_MODES as i64).contains(&k) && k <= num_samples as i64 => Ok(Some(k as usize)),
        Some(k) => {
            let most = MAX_MODES.min(num_samples as usize);
            Err(PredictError::InvalidOutput {
                path: format!("output.{field}"),
                reason: format!("must be between 1 and {most} (at most {MAX_MODES}, and at most num_samples, {num_samples}); got {k}"),
            })
        }
    };
    let (modes, worlds) = (count(req.modes, "modes")?, count(req.worlds, "worlds")?);
    let conflicts = req.conflicts.map(|c| conflict_settings(&c).map_err(|(path, reason)| PredictError::InvalidOutput { path, reason })).transpose()?;
    Ok(Output { samples: req.samples.unwrap_or(true), modes, gaussian: req.gaussian.unwrap_or(false), worlds, conflicts })
}

/// `output.conflicts` within range (absent fields take the defaults), or the path and reason of what is not.
pub fn conflict_settings(c: &ConflictRequest) -> Result<ConflictSettings, (String, String)> {
    let margin = c.margin.unwrap_or(DEFAULT_MARGIN_M);
    if !(margin.is_finite() && (0.0..=MAX_MARGIN_M).contains(&margin)) {
        return Err(("output.conflicts.margin".into(), format!("must be metres from 0 to {MAX_MARGIN_M}; got {margin}")));
    }
    let threshold = c.threshold.unwrap_or(DEFAULT_THRESHOLD);
    if !(threshold.is_finite() && (0.0..1.0).contains(&threshold)) {
        return Err(("output.conflicts.threshold".into(), format!("must be a probability from 0 to below 1; got {threshold}")));
    }
    Ok(ConflictSettings { margin, threshold })
}

/// An agent's `type` as the core's kind; None for a type the API does not know.
pub fn agent_kind(s: &str) -> Option<AgentKind> {
    match s {
        "pedestrian" => Some(AgentKind::Pedestrian),
        "vehicle" => Some(AgentKind::Vehicle),
        "cyclist" => Some(AgentKind::Cyclist),
        "other" => Some(AgentKind::Other),
        _ => None,
    }
}
