//! A scene's history as a session holds it: its frames, the roster its compact frames name agents by, and what
//! both cost in the session's bytes.

use std::collections::VecDeque;
use std::time::Instant;

use crate::contract::observation_times;
use crate::error::PredictError;
use crate::scene::{Agent, AgentId, CompactFrame, Frame};
use crate::validate::TIME_EPS;

pub(super) struct SceneHistory {
    pub(super) frames: VecDeque<Frame>,
    pub(super) roster: Roster,
    /// Of the frames and the roster.
    pub(super) bytes: usize,
    pub(super) last_frame: Instant,
}

/// The agents `CompactFrame`s name by index (id and type), and the version the client gave it last.
#[derive(Clone, Default)]
pub(super) struct Roster {
    pub(super) agents: Vec<(AgentId, String)>,
    pub(super) version: u64,
}

impl SceneHistory {
    /// The bytes of the held frames that `drop_unused` drops once `new` frames are added after them.
    pub(super) fn leaving(&self, new: &[Frame]) -> usize {
        let Some(last) = new.last() else { return 0 };
        let first_step = observation_times(last.t)[0];
        let next_t = |i: usize| self.frames.get(i + 1).map_or_else(|| new[i + 1 - self.frames.len()].t, |f| f.t);
        // A held frame leaves when the frame after it (held or new) is at or before the first observation step.
        (0..self.frames.len()).take_while(|&i| next_t(i) <= first_step + TIME_EPS).map(|i| held_bytes(&self.frames[i])).sum()
    }

    /// Drops the frames no forecast can read any more: those before the last one at or before t0 − 2.8 s, as
    /// `validate` reads a scene. Returns them, oldest first.
    pub(super) fn drop_unused(&mut self) -> Vec<Frame> {
        let Some(last) = self.frames.back() else { return Vec::new() };
        let first_step = observation_times(last.t)[0];
        let mut dropped = Vec::new();
        while self.frames.len() > 1 && self.frames[1].t <= first_step + TIME_EPS {
            dropped.extend(self.frames.pop_front());
        }
        dropped
    }
}

/// What a frame costs to hold: the structures and the text of its ids and types.
pub(super) fn held_bytes(frame: &Frame) -> usize {
    std::mem::size_of::<Frame>() + frame.agents.iter().map(|a| std::mem::size_of::<Agent>() + text_bytes(&a.id, &a.kind)).sum::<usize>()
}

pub(super) fn roster_bytes(roster: &[(AgentId, String)]) -> usize {
    roster.iter().map(|(id, kind)| std::mem::size_of::<(AgentId, String)>() + text_bytes(id, kind)).sum()
}

fn text_bytes(id: &AgentId, kind: &str) -> usize {
    kind.len() + if let AgentId::Str(s) = id { s.len() } else { 0 }
}

/// A compact frame, `frames[i]` of its update, as a frame, with the roster it leaves where it changes it (`held`
/// is the scene's now): the caller keeps both only if the whole update passes.
pub(super) fn expand(held: &Roster, c: CompactFrame, i: usize) -> Result<(Frame, Option<Roster>), PredictError> {
    let changes = c.roster_reset || !c.roster_add.is_empty();
    let follows = c.roster_reset || held.version.checked_add(u64::from(changes)) == Some(c.roster_version);
    if c.roster_version != 0 && !follows {
        return Err(PredictError::RosterMismatch { held: held.version, sent: c.roster_version });
    }
    let version = if c.roster_version == 0 { held.version } else { c.roster_version };
    let roster = changes.then(|| {
        let mut agents = if c.roster_reset { Vec::new() } else { held.agents.clone() };
        agents.extend(c.roster_add);
        Roster { agents, version }
    });
    let names = roster.as_ref().unwrap_or(held);
    if c.xy.len() != 2 * c.agents.len() {
        let reason = format!("must hold x and y of each of the {} agents: {} numbers, not {}", c.agents.len(), 2 * c.agents.len(), c.xy.len());
        return Err(PredictError::InvalidRequest { path: "compact.xy".into(), reason });
    }
    let mut agents = Vec::with_capacity(c.agents.len());
    for (j, (&index, xy)) in c.agents.iter().zip(c.xy.chunks_exact(2)).enumerate() {
        let Some((id, kind)) = names.agents.get(index as usize) else {
            let reason = format!("{index} is not an index of the scene's roster of {} agents (frames[{i}])", names.agents.len());
            return Err(PredictError::InvalidRequest { path: format!("compact.agents[{j}]"), reason });
        };
        agents.push(Agent { id: id.clone(), kind: kind.clone(), x: xy[0], y: xy[1] });
    }
    Ok((Frame { t: c.t, agents }, roster))
}
/// The last frame held and the one before it, if any.
pub(super) fn last_two(frames: &VecDeque<Frame>) -> Option<(&Frame, Option<&Frame>)> {
    let mut back = frames.iter().rev();
    back.next().map(|last| (last, back.next()))
}
