//! Conflicts scored online (issue 43): where a forecast asked `output.conflicts`, each vehicle seen in the frame
//! at t0 has its true path after t0 filled in by the frames that follow, as a pedestrian's is (`Truth`). Once a
//! pedestrian is scored, each of its conflicts with such a vehicle whose path is known is set against what
//! happened, by `pedcast eval`'s geometry (`eval::conflicts`): whether the pedestrian's true positions came inside
//! the vehicle's footprint around its true positions, grown by the margin the conflict was asked at, at some step.
//! The answered `probability` is scored (calibrated where the model has a calibration), as a Brier score and
//! beside the observed rate.
//!
//! A planned vehicle that the frame at t0 does not show (the planner's own) has no truth to score against, and is
//! left out; so is a vehicle that vanishes within the horizon.

use std::collections::HashMap;

use metrics::{counter, histogram};

use super::truth::Truth;
use crate::conflicts::{conflict, ConflictSettings, Footprint, FutureSource, Plan, VehicleFuture, DEFAULT_FOOTPRINT, DEFAULT_MARGIN_M, DEFAULT_THRESHOLD};
use crate::contract::{Track, PRED_LEN};
use crate::metrics as m;
use crate::scene::Frame;

/// The geometry a forecast's conflicts were asked at: the margin (`output.conflicts.margin`) and each plan's own
/// footprint; none where the forecast asked no conflicts, so no vehicle is followed.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Asked {
    pub margin: f64,
    pub footprints: HashMap<String, Footprint>,
}

impl Asked {
    /// `margin` (absent: the default) and the footprints of `plans` that name one.
    pub fn new(margin: Option<f64>, plans: &[Plan]) -> Asked {
        Asked { margin: margin.unwrap_or(DEFAULT_MARGIN_M), footprints: plans.iter().filter_map(|p| p.footprint.map(|f| (p.id.clone(), f))).collect() }
    }
}

/// A vehicle of the frame at t0, its path after t0 filled in as the frames come.
#[derive(Debug)]
pub(super) struct VehicleTruth {
    /// Its id as text, as conflicts name it.
    id: String,
    pub path: Truth,
    /// Where it was a step before t0, when held: its heading where it stands still (`VehicleFuture::observed`).
    before: Option<[f64; 2]>,
    at_t0: [f64; 2],
    footprint: Footprint,
}

impl VehicleTruth {
    /// The vehicles of `at_t0` (the forecast's last frame), with the frame before it for their headings.
    pub fn of(at_t0: &Frame, before: Option<&Frame>, asked: &Asked) -> Vec<VehicleTruth> {
        at_t0
            .agents
            .iter()
            .filter(|a| a.kind == "vehicle")
            .map(|a| {
                let id = a.id.text().into_owned();
                let before = before.and_then(|f| f.agents.iter().find(|b| b.id == a.id)).map(|b| [b.x, b.y]);
                let footprint = asked.footprints.get(&id).copied().unwrap_or(DEFAULT_FOOTPRINT);
                VehicleTruth { id, path: Truth::at(a.id.clone(), at_t0.t, [a.x, a.y]), before, at_t0: [a.x, a.y], footprint }
            })
            .collect()
    }

    pub fn bytes(&self) -> usize {
        std::mem::size_of::<VehicleTruth>() - std::mem::size_of::<Truth>() + self.path.bytes() + self.id.len()
    }
}

/// One model's conflicts scored in a session.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ConflictTotals {
    pub scored: u64,
    pub happened: u64,
    pub sum_predicted: f64,
    pub sum_squared_error: f64,
}

impl ConflictTotals {
    /// (Brier score, observed rate, mean predicted) over the scored conflicts; zeros before any.
    pub fn means(&self) -> (f64, f64, f64) {
        let n = self.scored.max(1) as f64;
        (self.sum_squared_error / n, self.happened as f64 / n, self.sum_predicted / n)
    }
}

/// A pedestrian's answered conflicts (vehicle id as text, probability), each against its vehicle's truth where
/// that is known, into `totals` and `/metrics`.
pub(super) fn score(model: &str, totals: &mut ConflictTotals, answered: &[(String, f64)], pedestrian: &Track, vehicles: &[VehicleTruth], margin: f64) {
    let settings = ConflictSettings { margin, threshold: DEFAULT_THRESHOLD };
    for (vehicle, probability) in answered {
        let Some(v) = vehicles.iter().find(|v| v.path.known == PRED_LEN && !v.path.vanished && v.id == *vehicle) else { continue };
        let future = VehicleFuture::observed(vehicle.clone(), v.path.steps, v.at_t0, v.before, v.footprint, FutureSource::Plan);
        let happened = conflict(std::slice::from_ref(pedestrian), &future, &settings, None).sample_share > 0.5;
        let squared_error = (probability - f64::from(u8::from(happened))).powi(2);
        totals.scored += 1;
        totals.happened += u64::from(happened);
        totals.sum_predicted += probability;
        totals.sum_squared_error += squared_error;
        counter!(m::ONLINE_CONFLICTS_SCORED, "model" => model.to_string()).increment(1);
        counter!(m::ONLINE_CONFLICTS_HAPPENED, "model" => model.to_string()).increment(u64::from(happened));
        histogram!(m::ONLINE_CONFLICT_SQUARED_ERROR, "model" => model.to_string()).record(squared_error);
    }
}

#[cfg(test)]
mod tests {
    use super::super::{OnlineScores, Predicted, PredictedPedestrian};
    use super::*;
    use crate::contract::DT;
    use crate::scene::{Agent, AgentId};

    /// Pedestrian 1 stands at the origin; vehicle 7 drives +x along y = `lane` at 5 m/s from x = −12.
    fn frame(t: f64, lane: f64) -> Frame {
        let agent = |id, kind: &str, x, y| Agent { id: AgentId::Int(id), kind: kind.into(), x, y };
        Frame { t, agents: vec![agent(1, "pedestrian", 0.0, 0.0), agent(7, "vehicle", -12.0 + 5.0 * t, lane)] }
    }

    fn predicted(conflicts: Vec<(String, f64)>) -> Predicted {
        let still: Track = [[0.0; 2]; PRED_LEN];
        let pedestrian = PredictedPedestrian { id: AgentId::Int(1), mean: still, samples: vec![[[0.0f32; 2]; PRED_LEN]; 2], modes: vec![], conflicts };
        Predicted { model: "m".into(), pedestrians: vec![pedestrian], gaussian_scale: None }
    }

    fn run(lane: f64, probability: f64, asked: Option<&Asked>) -> Option<ConflictTotals> {
        let mut o = OnlineScores::new(2.0);
        o.asked("a", &frame(0.0, lane), Some(&frame(-DT, lane)), asked, usize::MAX);
        o.answered("a", 0.0, predicted(vec![("7".into(), probability), ("ego".into(), 0.5)]), usize::MAX);
        for k in 1..=12 {
            o.observe("a", &frame(DT * k as f64, lane));
        }
        assert_eq!(o.models()["m"].scored, 1);
        o.models()["m"].conflicts.clone()
    }

    #[test]
    fn a_vehicle_that_drives_through_the_pedestrian_happened_one_that_passes_wide_did_not() {
        let asked = Asked::new(None, &[]);
        // through the pedestrian: the answered 0.8 scores (0.8 − 1)²; the planner's "ego", never seen, is left out
        let through = run(0.0, 0.8, Some(&asked)).unwrap();
        assert_eq!((through.scored, through.happened), (1, 1));
        assert!((through.sum_squared_error - 0.04).abs() < 1e-12 && (through.means().2 - 0.8).abs() < 1e-12);
        // 3 m aside: outside 0.9 + 0.5 m of its centre line
        let wide = run(3.0, 0.8, Some(&asked)).unwrap();
        assert_eq!((wide.scored, wide.happened), (1, 0));
        assert!((wide.means().0 - 0.64).abs() < 1e-12);
        // grown by the margin it was asked at, 2.5 m: 3 m aside is inside 0.9 + 2.5 m
        assert_eq!(run(3.0, 0.8, Some(&Asked::new(Some(2.5), &[]))).unwrap().happened, 1);
        // or by its plan's own footprint: a vehicle 8 m wide reaches 4 + 0.5 m aside
        let wide_plan = Plan { id: "7".into(), path: vec![], footprint: Some(Footprint { length: 4.5, width: 8.0 }) };
        assert_eq!(run(3.0, 0.8, Some(&Asked::new(None, &[wide_plan]))).unwrap().happened, 1);
        // and with no conflicts asked, no vehicle is followed
        assert_eq!(run(0.0, 0.8, None), None);
    }
}
