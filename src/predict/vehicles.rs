//! The vehicle rows a model is fed. A plan-blind model gets the scene's rows as validation made them. One that
//! reads plans (contract v1.3, `ModelInfo::uses_plans`) also gets a row for each planned vehicle the frames do not
//! show (its past masked, its plan given: the planner's own) and the plans on the rows (models/README.md, "v1.3").

use std::borrow::Cow;

use crate::contract::{OBS_LEN, PRED_LEN};
use crate::engine::OwnedPlans;
use crate::validate::SceneTensors;

pub(super) struct Vehicles<'a> {
    pub m: usize,
    pub veh_obs: Cow<'a, [f32]>,
    pub veh_mask: Cow<'a, [f32]>,
    /// None: the model reads no plans, or the scene has none (the engine feeds masks of 0).
    pub plans: Option<OwnedPlans>,
}

pub(super) fn vehicles(t: &SceneTensors, reads_plans: bool) -> Vehicles<'_> {
    if !reads_plans || t.planned.is_empty() {
        return Vehicles { m: t.m(), veh_obs: Cow::Borrowed(&t.veh_obs), veh_mask: Cow::Borrowed(&t.veh_mask), plans: None };
    }
    let observed = t.num_vehicles;
    let unseen = t.planned.iter().filter(|p| p.row.is_none()).count();
    // The masked dummy of a scene without vehicles is not needed once a plan has a row.
    let m = (observed + unseen).max(1);
    let (mut veh_obs, mut veh_mask) = (t.veh_obs[..observed * OBS_LEN * 2].to_vec(), t.veh_mask[..observed * OBS_LEN].to_vec());
    veh_obs.resize(m * OBS_LEN * 2, 0.0);
    veh_mask.resize(m * OBS_LEN, 0.0);
    let mut plans = OwnedPlans::none(m);
    let mut next_unseen = observed;
    for planned in &t.planned {
        let row = planned.row.unwrap_or_else(|| {
            next_unseen += 1;
            next_unseen - 1
        });
        for (k, p) in planned.path.iter().enumerate() {
            plans.veh_future[(row * PRED_LEN + k) * 2..][..2].copy_from_slice(p);
            plans.veh_future_mask[row * PRED_LEN + k] = 1.0;
        }
    }
    Vehicles { m, veh_obs: Cow::Owned(veh_obs), veh_mask: Cow::Owned(veh_mask), plans: Some(plans) }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::conflicts::Plan;
    use crate::scene::{Agent, AgentId, Frame, PredictRequest};
    use crate::validate::{validate, Interactions, Limits};

    /// Pedestrian 1 at rest at (1, 1) (the origin); vehicle 9 driving +x at y = 3.
    fn scene(plans: Vec<Plan>, vehicle: bool) -> PredictRequest {
        let frames = (0..8)
            .map(|k| {
                let mut agents = vec![Agent { id: AgentId::Int(1), kind: "pedestrian".into(), x: 1.0, y: 1.0 }];
                if vehicle {
                    agents.push(Agent { id: AgentId::Int(9), kind: "vehicle".into(), x: k as f64, y: 3.0 });
                }
                Frame { t: 0.4 * k as f64, agents }
            })
            .collect();
        PredictRequest { frames, plans, ..Default::default() }
    }

    fn plan(id: &str, y: f64) -> Plan {
        Plan { id: id.into(), path: (1..=12).map(|k| [k as f64, y]).collect(), footprint: None }
    }

    #[test]
    fn a_plan_blind_model_or_a_scene_without_plans_gets_the_rows_as_they_are() {
        let t = validate(&scene(vec![plan("9", 3.0)], true), &Limits::default()).unwrap();
        let v = vehicles(&t, false);
        assert!(matches!(v.veh_obs, Cow::Borrowed(_)) && v.plans.is_none() && v.m == 1);
        let t = validate(&scene(vec![], true), &Limits::default()).unwrap();
        assert!(vehicles(&t, true).plans.is_none());
    }

    #[test]
    fn plans_go_on_their_vehicles_rows_and_unseen_vehicles_get_rows_of_their_own_by_id() {
        let t = validate(&scene(vec![plan("zeta", -5.0), plan("9", 3.0), plan("ego", 0.0)], true), &Limits::default()).unwrap();
        let v = vehicles(&t, true);
        assert_eq!(v.m, 3);
        assert_eq!(v.veh_mask[..OBS_LEN], [1.0; OBS_LEN]);
        assert_eq!(v.veh_mask[OBS_LEN..], [0.0; 2 * OBS_LEN], "the unseen vehicles have no past");
        let plans = v.plans.unwrap();
        assert_eq!(plans.veh_future_mask, vec![1.0; 3 * PRED_LEN]);
        // rows: vehicle 9, then "ego" and "zeta" by id; positions relative to the origin (1, 1)
        let at = |row: usize, k: usize| [plans.veh_future[(row * PRED_LEN + k) * 2], plans.veh_future[(row * PRED_LEN + k) * 2 + 1]];
        assert_eq!((at(0, 0), at(1, 0), at(2, 11)), ([0.0, 2.0], [0.0, -1.0], [11.0, -6.0]));
        // the two unseen vehicles cost a model that reads plans what two observed ones do, and nothing else
        let with = |plans| Interactions { plans, ..Interactions::all(true, true) };
        assert_eq!((t.work(with(true)).pairs, t.work(with(false)).pairs), (4, 2));
    }

    #[test]
    fn a_scene_without_vehicles_gives_the_planners_row_in_place_of_the_dummy() {
        let t = validate(&scene(vec![plan("ego", 0.0)], false), &Limits::default()).unwrap();
        assert_eq!((t.num_vehicles, t.m()), (0, 1));
        let v = vehicles(&t, true);
        assert_eq!((v.m, v.veh_mask.iter().sum::<f32>()), (1, 0.0));
        assert_eq!(v.plans.unwrap().veh_future_mask, vec![1.0; PRED_LEN]);
    }
}
