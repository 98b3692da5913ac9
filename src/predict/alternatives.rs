//! Alternatives in one call ("what if I go, what if I yield"): a request with `alternatives` is its own scene plus
//! one scene per path, the path as the vehicle's plan, all with the same seed, run like a batch (each takes its
//! place in the queue and its share of the running budget); the answer is the first's, with the others' pedestrians
//! under `alternatives`. So alternative k is, byte for byte, the request with that plan (tests/it/plans.rs).

use super::infer::Prepared;
use crate::error::PredictError;
use crate::scene::{AlternativeForecast, Forecast, Plan, PredictRequest};

/// A request with alternatives, validated: its own scene, then one per path (`Predictor::prepare_alternatives`).
pub struct PreparedAlternatives {
    pub(super) scenes: Vec<Prepared>,
    pub(super) uses_plans: bool,
}

/// The answer to a request with alternatives, from its scenes' answers in order: the first's, with each other's
/// pedestrians under `alternatives`.
pub(super) fn answer(answers: Vec<Result<Forecast, PredictError>>, uses_plans: bool) -> Result<Forecast, PredictError> {
    let mut answers = answers.into_iter();
    let mut forecast = answers.next().expect("the request's own scene")?;
    forecast.alternatives =
        answers.enumerate().map(|(index, answer)| answer.map(|f| AlternativeForecast { index, pedestrians: f.pedestrians })).collect::<Result<_, _>>()?;
    forecast.uses_plans = Some(uses_plans);
    Ok(forecast)
}

/// For each path of the request's alternatives (checked with it), the request's plans with that path as the
/// vehicle's plan: in place of the vehicle's plan, whose footprint it keeps, or after the other plans.
pub(super) fn plans_per_path(req: &PredictRequest) -> Vec<Vec<Plan>> {
    let Some(alternatives) = &req.alternatives else { return Vec::new() };
    let vehicle = &alternatives.vehicle;
    alternatives
        .paths
        .iter()
        .map(|path| {
            let mut plans = req.plans.clone();
            match plans.iter_mut().find(|p| &p.id == vehicle) {
                Some(plan) => plan.path = path.clone(),
                None => plans.push(Plan { id: vehicle.clone(), path: path.clone(), footprint: None }),
            }
            plans
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::conflicts::Footprint;
    use crate::scene::Alternatives;

    #[test]
    fn each_path_replaces_the_vehicles_plan_keeping_its_footprint_or_joins_the_plans() {
        let path = |y: f64| (1..=12).map(|k| [k as f64, y]).collect::<Vec<_>>();
        let footprint = Some(Footprint { length: 5.0, width: 2.0 });
        let other = Plan { id: "bus".into(), path: path(9.0), footprint: None };
        let ego = Plan { id: "ego".into(), path: path(0.0), footprint };
        let alternatives = Some(Alternatives { vehicle: "ego".into(), paths: vec![path(1.0), path(2.0)] });
        let req = PredictRequest { plans: vec![other.clone(), ego], alternatives: alternatives.clone(), ..Default::default() };
        let v = plans_per_path(&req);
        assert_eq!(v.len(), 2);
        assert_eq!(v[1], vec![other.clone(), Plan { id: "ego".into(), path: path(2.0), footprint }]);
        let req = PredictRequest { plans: vec![other.clone()], alternatives, ..Default::default() };
        assert_eq!(plans_per_path(&req)[0], vec![other, Plan { id: "ego".into(), path: path(1.0), footprint: None }]);
    }
}
