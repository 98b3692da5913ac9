//! The request's `plans` checked, and the vehicle futures that `output.conflicts` reads: every vehicle observed at
//! t0 (its plan where the request has one of its id, else its last velocity held), then the plans of vehicles the
//! frames do not show (the planner's own).

use std::collections::HashSet;

use super::limits::COORD_LIMIT_M;
use super::tracks::Selection;
use crate::conflicts::{constant_velocity, FutureSource, Plan, VehicleFuture, DEFAULT_FOOTPRINT, MAX_ALTERNATIVES, MAX_FOOTPRINT_M, MAX_PLANS};
use crate::contract::{OBS_LEN, PRED_LEN};
use crate::error::PredictError;
use crate::scene::Alternatives;

/// A vehicle as conflicts read it: its id's text, its position and mask at each observation step.
type Observed = (String, [[f64; 2]; OBS_LEN], [bool; OBS_LEN]);

fn invalid(path: String, reason: String) -> PredictError {
    PredictError::InvalidPlan { path, reason }
}

/// The plans' rules against the selection's agents (`check`), then, when the answer asks for conflicts, the
/// vehicle futures they are scored against (`futures`).
pub(super) fn checked_futures(plans: &[Plan], sel: &Selection, conflicts: bool) -> Result<Vec<VehicleFuture>, PredictError> {
    if !plans.is_empty() {
        check(plans, &sel.others)?;
    }
    if !conflicts {
        return Ok(Vec::new());
    }
    let observed: Vec<Observed> = sel.vehicles.iter().zip(&sel.vehicle_texts).map(|((_, (pos, mask)), text)| (text.clone(), *pos, *mask)).collect();
    Ok(futures(plans, &observed))
}

/// The rules on `alternatives` (the plans already checked): a vehicle's id, not that of an agent of the frames that
/// is not a vehicle (`others`), with room for one more plan when it has none; 1 to `MAX_ALTERNATIVES` paths, each
/// a plan's path.
pub(super) fn check_alternatives(a: &Alternatives, plans: &[Plan], others: &HashSet<String>) -> Result<(), PredictError> {
    if a.vehicle.is_empty() {
        return Err(invalid("alternatives.vehicle".into(), "must name the vehicle whose paths these are".into()));
    }
    if others.contains(&a.vehicle) {
        let reason = format!("{:?} is the id of an agent in the frames that is not a vehicle; alternatives are a vehicle's paths", a.vehicle);
        return Err(invalid("alternatives.vehicle".into(), reason));
    }
    if plans.len() >= MAX_PLANS && !plans.iter().any(|p| p.id == a.vehicle) {
        return Err(invalid("alternatives.vehicle".into(), format!("a vehicle without a plan among {MAX_PLANS} plans: at most {MAX_PLANS} plans with it")));
    }
    if a.paths.is_empty() || a.paths.len() > MAX_ALTERNATIVES {
        return Err(invalid("alternatives.paths".into(), format!("1 to {MAX_ALTERNATIVES} paths; got {}", a.paths.len())));
    }
    for (k, path) in a.paths.iter().enumerate() {
        check_path(&format!("alternatives.paths[{k}]"), path)?;
    }
    Ok(())
}

/// The rules on the plans alone, before any frame is read: all of `check` but the ids of the frames' other agents
/// (a session checks them as an update arrives, so that an update they refuse is not kept).
pub fn plans_alone(plans: &[Plan]) -> Result<(), PredictError> {
    check(plans, &HashSet::new())
}

/// Every rule on the plans: at most `MAX_PLANS`, ids unique and none of an agent that is not a vehicle (a plan is a
/// vehicle's; `others` are the ids of the frames' pedestrians, cyclists and others), 12 finite positions within
/// the coordinate range, a footprint of positive size up to `MAX_FOOTPRINT_M`.
fn check(plans: &[Plan], others: &HashSet<String>) -> Result<(), PredictError> {
    if plans.len() > MAX_PLANS {
        return Err(invalid("plans".into(), format!("at most {MAX_PLANS} plans; got {}", plans.len())));
    }
    let mut ids: HashSet<&str> = HashSet::new();
    for (i, plan) in plans.iter().enumerate() {
        if plan.id.is_empty() {
            return Err(invalid(format!("plans[{i}].id"), "must not be empty".into()));
        }
        if !ids.insert(&plan.id) {
            return Err(invalid(format!("plans[{i}].id"), format!("{:?} names two plans; give each vehicle one", plan.id)));
        }
        if others.contains(&plan.id) {
            return Err(invalid(
                format!("plans[{i}].id"),
                format!("{:?} is the id of an agent in the frames that is not a vehicle; a plan is a vehicle's (an observed vehicle's id makes it that vehicle's plan)", plan.id),
            ));
        }
        check_path(&format!("plans[{i}].path"), &plan.path)?;
        if let Some(f) = plan.footprint {
            for (name, v) in [("length", f.length), ("width", f.width)] {
                if !(v.is_finite() && v > 0.0 && v <= MAX_FOOTPRINT_M) {
                    return Err(invalid(format!("plans[{i}].footprint.{name}"), format!("must be metres above 0 and at most {MAX_FOOTPRINT_M}; got {v}")));
                }
            }
        }
    }
    Ok(())
}

/// A vehicle's path at `at`: 12 finite positions within the coordinate range.
fn check_path(at: &str, path: &[[f64; 2]]) -> Result<(), PredictError> {
    if path.len() != PRED_LEN {
        return Err(invalid(at.to_string(), format!("must be {PRED_LEN} positions, at the forecast's horizon times; got {}", path.len())));
    }
    for (k, p) in path.iter().enumerate() {
        for (axis, v) in [(0, p[0]), (1, p[1])] {
            if !v.is_finite() || v.abs() > COORD_LIMIT_M {
                return Err(invalid(format!("{at}[{k}][{axis}]"), format!("must be finite metres within ±{COORD_LIMIT_M}; got {v}")));
            }
        }
    }
    Ok(())
}

/// The vehicle futures conflicts are scored against (the plans already checked): the `vehicles` (in id order)
/// observed at t0, each by its plan or at constant velocity; then the plans of unobserved ids, in request order.
fn futures(plans: &[Plan], vehicles: &[Observed]) -> Vec<VehicleFuture> {
    let observed: Vec<&Observed> = vehicles.iter().filter(|(_, _, mask)| mask[OBS_LEN - 1]).collect();
    let plan_of = |id: &str| plans.iter().find(|p| p.id == id);
    let mut out = Vec::new();
    for (id, pos, mask) in &observed {
        let id = id.clone();
        let last = pos[OBS_LEN - 1];
        let before = mask[OBS_LEN - 2].then_some(pos[OBS_LEN - 2]);
        out.push(match plan_of(&id) {
            Some(plan) => {
                let path = std::array::from_fn(|k| plan.path[k]);
                VehicleFuture::observed(id, path, last, before, plan.footprint.unwrap_or(DEFAULT_FOOTPRINT), FutureSource::Plan)
            }
            None => {
                let path = constant_velocity([before, Some(last)]).expect("observed at t0");
                VehicleFuture::observed(id, path, last, before, DEFAULT_FOOTPRINT, FutureSource::ConstantVelocity)
            }
        });
    }
    let shown: HashSet<&String> = observed.iter().map(|(id, _, _)| id).collect();
    for plan in plans.iter().filter(|p| !shown.contains(&p.id)) {
        let path = std::array::from_fn(|k| plan.path[k]);
        out.push(VehicleFuture::new(plan.id.clone(), path, None, None, plan.footprint.unwrap_or(DEFAULT_FOOTPRINT), FutureSource::Plan));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::super::{validate, Limits};
    use crate::conflicts::{ConflictRequest, Footprint, FutureSource, Plan};
    use crate::scene::{Agent, AgentId, Frame, OutputRequest, PredictRequest};

    /// Pedestrian 1 at rest at (0, 0); vehicle 9 driving +x at 5 m/s, at (-20, 3) at t0; vehicle 8 seen only early.
    fn scene(plans: Vec<Plan>) -> PredictRequest {
        let frames = (0..8)
            .map(|k| {
                let t = 0.4 * k as f64;
                let mut agents = vec![
                    Agent { id: AgentId::Int(1), kind: "pedestrian".into(), x: 0.0, y: 0.0 },
                    Agent { id: AgentId::Int(9), kind: "vehicle".into(), x: -20.0 - 2.0 * (7 - k) as f64, y: 3.0 },
                ];
                if k < 3 {
                    agents.push(Agent { id: AgentId::Int(8), kind: "vehicle".into(), x: 50.0, y: 0.0 });
                }
                Frame { t, agents }
            })
            .collect();
        let output = Some(OutputRequest { conflicts: Some(ConflictRequest::default()), ..Default::default() });
        PredictRequest { frames, output, plans, ..Default::default() }
    }

    fn plan(id: &str) -> Plan {
        Plan { id: id.into(), path: (1..=12).map(|k| [k as f64, -5.0]).collect(), footprint: None }
    }

    fn error_path(plans: Vec<Plan>) -> String {
        let e = validate(&scene(plans), &Limits::default()).unwrap_err();
        assert_eq!(e.code(), "invalid_plan", "{e}");
        e.details()[0].path.clone()
    }

    #[test]
    fn observed_vehicles_then_other_plans_each_by_its_source() {
        let t = validate(&scene(vec![plan("ego")]), &Limits::default()).unwrap();
        let got: Vec<(&str, FutureSource)> = t.futures.iter().map(|f| (f.id.as_str(), f.source)).collect();
        // vehicle 8 is not observed at t0: no future
        assert_eq!(got, [("9", FutureSource::ConstantVelocity), ("ego", FutureSource::Plan)]);
        assert_eq!((t.futures[0].path[0], t.futures[0].path[11]), ([-18.0, 3.0], [4.0, 3.0]));
        // a plan with an observed vehicle's id is that vehicle's, and it costs the scene one pair per pedestrian
        let t = validate(&scene(vec![plan("9")]), &Limits::default()).unwrap();
        assert_eq!((t.futures.len(), t.futures[0].source, t.futures[0].path[0]), (1, FutureSource::Plan, [1.0, -5.0]));
        assert_eq!(t.work(crate::validate::Interactions::all(false, false)).pairs, 1);
        // without output.conflicts the plans are checked but no future is built
        let mut plain = scene(vec![plan("ego")]);
        plain.output = None;
        assert!(validate(&plain, &Limits::default()).unwrap().futures.is_empty());
    }

    #[test]
    fn every_plan_rule_names_its_path() {
        assert_eq!(error_path(vec![plan("a"); 17]), "plans");
        assert_eq!(error_path(vec![plan("a"), plan("a")]), "plans[1].id");
        assert_eq!(error_path(vec![plan("1")]), "plans[0].id");
        assert_eq!(error_path(vec![Plan { id: String::new(), ..plan("x") }]), "plans[0].id");
        assert_eq!(error_path(vec![Plan { path: vec![[0.0, 0.0]; 11], ..plan("x") }]), "plans[0].path");
        let mut far = plan("x");
        far.path[3][1] = 2e5;
        assert_eq!(error_path(vec![plan("y"), far]), "plans[1].path[3][1]");
        let mut nan = plan("x");
        nan.path[0][0] = f64::NAN;
        assert_eq!(error_path(vec![nan]), "plans[0].path[0][0]");
        assert_eq!(error_path(vec![Plan { footprint: Some(Footprint { length: 0.0, width: 2.0 }), ..plan("x") }]), "plans[0].footprint.length");
        assert_eq!(error_path(vec![Plan { footprint: Some(Footprint { length: 4.0, width: 31.0 }), ..plan("x") }]), "plans[0].footprint.width");
    }
}
