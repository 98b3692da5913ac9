//! The frames as tracks on the model's 8 observation steps (t0 − 0.4·k, k = 7…0): each agent's observations,
//! resampled by linear interpolation whatever the caller's frame rate, and who is predicted, who enters as a
//! vehicle and who is skipped, with the reason.

use std::collections::{HashMap, HashSet};

use super::rules::{agent_kind, TIME_EPS};
use crate::contract::{observation_times, DT, OBS_LEN};
use crate::scene::{AgentId, AgentKind, Frame, SkipReason, Skipped};

/// Steps within this of one of an agent's own observations count as observed (`observed_steps`).
pub const OBSERVED_WITHIN_S: f64 = DT / 2.0;
/// A pedestrian needs this many real (observed or interpolated) steps; the rest are extrapolated.
pub const MIN_OBSERVED_STEPS: usize = 2;

/// An agent's observations from the frames that can shape the 8 steps.
struct Track<'a> {
    kind: AgentKind,
    /// The kind as the caller wrote it (an answer's `skipped` repeats it).
    kind_text: &'a str,
    id: &'a AgentId,
    /// (t, x, y) in frame order, hence in time order.
    obs: Vec<(f64, f64, f64)>,
}

/// An agent's position at each step, and which steps are real (observed or interpolated).
pub(super) type Steps = ([[f64; 2]; OBS_LEN], [bool; OBS_LEN]);

/// Who gets a forecast and what the model sees of everyone, in the caller's frame.
pub(super) struct Selection<'a> {
    /// id, position at each step (the missing early steps extrapolated), steps backed by the caller's frames;
    /// in the order the client listed them (first appearance)
    pub pedestrians: Vec<(&'a AgentId, [[f64; 2]; OBS_LEN], u8)>,
    /// `pedestrians`' indices in canonical order (`canonical`): the model's rows
    pub rows: Vec<usize>,
    /// id, position and mask at each step, in canonical order
    pub vehicles: Vec<(&'a AgentId, Steps)>,
    pub skipped: Vec<Skipped>,
    /// With `texts`: each vehicle's id as text (a plan names it so), in `vehicles`' order, and the ids of every
    /// other agent of the frames that shape the steps (which no plan may take)
    pub vehicle_texts: Vec<String>,
    pub others: HashSet<String>,
}

/// The frames that end at t0 as a selection: tracks on the observation steps (`tracks`), who is predicted
/// (`choose`), everyone in canonical order; with `texts`, the ids as the plans' rules and futures need them.
pub(super) fn select(frames: &[Frame], t0: f64, max_gap_s: f64, texts: bool) -> Selection<'_> {
    let times = observation_times(t0);
    let tracks = tracks(frames, &times);
    let mut sel = choose(&tracks, &times, max_gap_s);
    let peds = &sel.pedestrians;
    sel.rows = (0..peds.len()).collect();
    sel.rows.sort_by(|&a, &b| canonical(peds[a].0).cmp(&canonical(peds[b].0)));
    sel.vehicles.sort_by(|a, b| canonical(a.0).cmp(&canonical(b.0)));
    if texts {
        let text = |id: &AgentId| canonical(id).0.into_owned();
        sel.vehicle_texts = sel.vehicles.iter().map(|(id, _)| text(id)).collect();
        sel.others = tracks.iter().filter(|t| t.kind != AgentKind::Vehicle).map(|t| text(t.id)).collect();
    }
    sel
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
            let kind = agent_kind(&a.kind).expect("checked by check_rules");
            let k = *index.entry((kind, &a.id)).or_insert_with(|| {
                tracks.push(Track { kind, kind_text: &a.kind, id: &a.id, obs: Vec::new() });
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
fn choose<'a>(tracks: &[Track<'a>], times: &[f64; OBS_LEN], max_gap_s: f64) -> Selection<'a> {
    let mut sel =
        Selection { pedestrians: Vec::new(), rows: Vec::new(), vehicles: Vec::new(), skipped: Vec::new(), vehicle_texts: Vec::new(), others: HashSet::new() };
    let skip = |t: &Track, reason: SkipReason| Skipped { id: t.id.clone(), kind: t.kind_text.to_string(), reason };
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
    (id.text(), matches!(id, AgentId::Str(_)))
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
