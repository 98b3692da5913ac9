//! What both fuzz targets check once bytes have become a scene request: the validation the predictor runs before
//! admitting a scene (`Predictor::prepare`: `validate::validate`, then the cost check of each kind of model) never
//! panics, and what it returns is consistent: tensors of the contract's shapes with finite values, or an error
//! with a known code that serializes.

use pedcast::contract::OBS_LEN;
use pedcast::error::PredictError;
use pedcast::scene::PredictRequest;
use pedcast::validate::{self, Interactions, Limits, Partners, MAX_SAMPLES};
use pedcast::wire::json::ErrorEnvelope;

/// The kinds of model a scene is costed for (`uses_social`, `uses_vehicles`): the shipped models have all four.
const MODEL_KINDS: [(&str, Interactions); 5] = [
    ("linear", Interactions::all(false, false)),
    ("social", Interactions::all(true, false)),
    ("vehicles", Interactions::all(false, true)),
    ("social-vehicles", Interactions::all(true, true)),
    ("neighbourhood", Interactions { pedestrians: Partners::Nearest(2), vehicles: Partners::Nearest(2), plans: false }),
];

pub fn check_request(req: &PredictRequest) {
    // The server's defaults, and small limits so that short inputs reach the limit checks too.
    let small =
        Limits { max_frames: 16, max_agents_per_frame: 8, max_pedestrians: 4, max_vehicles: 4, max_scene_pairs: 8, max_scene_cost: 64, ..Limits::DEFAULT };
    for limits in [&Limits::DEFAULT, &small] {
        match validate::validate(req, limits) {
            Ok(t) => {
                let (n, m) = (t.n(), t.m());
                assert!(m >= 1, "the contract asks for at least one (dummy) vehicle");
                assert_eq!(t.ped_obs.len(), n * OBS_LEN * 2);
                assert_eq!(t.veh_obs.len(), m * OBS_LEN * 2);
                assert_eq!(t.veh_mask.len(), m * OBS_LEN);
                assert!(t.num_vehicles <= m && m <= t.num_vehicles.max(1));
                assert_eq!(t.observed_steps.len(), n);
                assert!(t.observed_steps.iter().all(|&s| (1..=OBS_LEN as u8).contains(&s)), "{:?}", t.observed_steps);
                let mut listed = t.listed.clone();
                listed.sort_unstable();
                assert_eq!(listed, (0..n).collect::<Vec<_>>(), "listed is not a permutation");
                assert!((1..=MAX_SAMPLES).contains(&t.num_samples));
                assert!(t.t0.is_finite() && t.origin.iter().all(|v| v.is_finite()));
                assert!(t.ped_obs.iter().chain(&t.veh_obs).all(|v| v.is_finite()), "non-finite tensor value");
                assert!(t.veh_mask.iter().all(|&v| v == 0.0 || v == 1.0));
                assert!(n <= limits.max_pedestrians && t.num_vehicles <= limits.max_vehicles);
                for (name, with) in MODEL_KINDS {
                    let work = t.work(with);
                    if let Err(e) = work.check(name, limits, || vec!["neighbourhood".into()]) {
                        check_error(&e);
                    }
                }
            }
            Err(e) => check_error(&e),
        }
    }
}

pub fn check_error(e: &PredictError) {
    assert!(PredictError::CODES.contains(&e.code()), "unknown code {}", e.code());
    let _ = e.kind();
    let json = serde_json::to_vec(&ErrorEnvelope::from(e)).expect("an error serializes");
    assert!(!e.to_string().is_empty());
    serde_json::from_slice::<serde_json::Value>(&json).expect("an error serializes to JSON");
}
