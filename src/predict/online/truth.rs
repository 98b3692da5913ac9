//! A true path after t0, filled in as the frames come: a pedestrian's (to score its forecast) or a vehicle's (to
//! score conflicts with it).

use crate::contract::{DT, PRED_LEN};
use crate::scene::AgentId;
use crate::validate::TIME_EPS;

#[derive(Debug)]
pub(super) struct Truth {
    pub id: AgentId,
    /// The pedestrian's last position seen, and when.
    pub last: (f64, [f64; 2]),
    pub steps: [[f64; 2]; PRED_LEN],
    pub known: usize,
    pub vanished: bool,
}

impl Truth {
    /// A path seen at `p` at `t0`, nothing after it known yet.
    pub fn at(id: AgentId, t0: f64, p: [f64; 2]) -> Truth {
        Truth { id, last: (t0, p), steps: [[0.0; 2]; PRED_LEN], known: 0, vanished: false }
    }

    pub fn bytes(&self) -> usize {
        std::mem::size_of::<Truth>() + if let AgentId::Str(s) = &self.id { s.len() } else { 0 }
    }

    /// The pedestrian seen at `p` at time `t`: every step up to `t` it leaves unknown is interpolated from its last
    /// position, or, across a longer gap than `max_gap_s`, the pedestrian has vanished.
    pub fn see(&mut self, t0: f64, t: f64, p: [f64; 2], max_gap_s: f64) {
        while self.known < PRED_LEN {
            let tau = t0 + DT * (self.known + 1) as f64;
            if tau > t + TIME_EPS {
                break;
            }
            let (tl, pl) = self.last;
            self.steps[self.known] = if (t - tau).abs() <= TIME_EPS {
                p
            } else if t - tl <= max_gap_s + TIME_EPS && t > tl {
                let w = (tau - tl) / (t - tl);
                [pl[0] + w * (p[0] - pl[0]), pl[1] + w * (p[1] - pl[1])]
            } else {
                self.vanished = true;
                return;
            };
            self.known += 1;
        }
        self.last = (t, p);
    }
}
