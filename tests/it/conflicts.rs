//! Conflict probabilities against vehicles' plans (issue 27): `plans` in the request, `output.conflicts` in the
//! answer, on REST and gRPC, and every bad plan refused with its path.

use crate::common;

use common::*;
use pedcast::grpc::pb::{self, predictor_client::PredictorClient};
use serde_json::{json, Value};
use tonic_types::StatusExt;

fn rt() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().unwrap()
}

fn points(v: &Value) -> Vec<[f64; 2]> {
    v.as_array().unwrap().iter().map(|p| [p[0].as_f64().unwrap(), p[1].as_f64().unwrap()]).collect()
}

fn asking(mut scene: Value, model: &str, plans: Value, conflicts: Value) -> Value {
    scene["model"] = json!(model);
    scene["seed"] = json!(5);
    scene["plans"] = plans;
    scene["output"] = json!({ "conflicts": conflicts });
    scene
}

mod in_process {
    use super::*;

    /// With `linear` every sample is the pedestrian's mean: a plan driving along that mean is a conflict at every
    /// step, one 50 m to the side none, and each observed vehicle is there at constant velocity.
    #[test]
    fn a_plan_on_a_pedestrians_path_conflicts_at_every_step_and_one_far_away_at_none() {
        let server = shared();
        let url = server.url("/v1/predict");
        let scene = synth(3, 2, 7, 2.5);
        let (status, plain) = post_json(&url, &asking(scene.clone(), "linear", json!([]), json!({})));
        assert_eq!(status, 200, "{plain}");
        let first = &plain["pedestrians"][0];
        let vehicles = first["conflicts"].as_array().unwrap();
        assert_eq!(vehicles.len(), 2, "one per observed vehicle: {first}");
        assert!(vehicles.iter().all(|c| c["source"] == "constant_velocity"));
        let mean = points(&first["mean"]);
        let aside: Vec<[f64; 2]> = mean.iter().map(|p| [p[0], p[1] + 50.0]).collect();
        let plans = json!([{"id": "ego", "path": mean}, {"id": "far", "path": aside, "footprint": {"length": 4.0, "width": 2.0}}]);
        let (status, body) = post_json(&url, &asking(scene, "linear", plans, json!({"threshold": 0.5})));
        assert_eq!(status, 200, "{body}");
        assert_schema(&body, "Forecast");
        let conflicts = body["pedestrians"][0]["conflicts"].as_array().unwrap();
        assert_eq!(conflicts.iter().map(|c| c["vehicle"].as_str().unwrap()).collect::<Vec<_>>()[2..], ["ego", "far"]);
        let (ego, far) = (&conflicts[2], &conflicts[3]);
        assert_eq!(
            (ego["source"].as_str(), ego["sample_share"].as_f64(), ego["first_step"].as_u64(), ego["min_distance"].as_f64()),
            (Some("plan"), Some(1.0), Some(1), Some(0.0))
        );
        assert!(ego["sample_share_per_step"].as_array().unwrap().iter().all(|p| p == 1.0));
        // every share is 1, so every probability is the calibration's at share 1, as /v1/models lists it
        let models: Value = serde_json::from_str(&get(&server.url("/v1/models")).1).unwrap();
        let linear = models["models"].as_array().unwrap().iter().find(|m| m["name"] == "linear").unwrap();
        let calibration = &linear["conflict_calibration"];
        // and how well it held on DUT val, for this very file (models/checks.json, the report's figures)
        let checks: Value = serde_json::from_str(&std::fs::read_to_string(root().join("models/checks.json")).unwrap()).unwrap();
        let checked = &checks["models"]["linear"];
        assert_eq!((&checked["version"], &linear["checked_on_val"]["conflicts"]), (&linear["version"], &checked["conflicts"]), "{linear}");
        assert!(linear["checked_on_val"]["conflicts"]["brier_skill"].is_f64());
        let at_one = |map: &str| calibration[map].as_array().unwrap().last().unwrap().clone();
        let (any, step) = (at_one("at_some_step").as_f64().unwrap(), at_one("per_step").as_f64().unwrap());
        assert_eq!((ego["calibrated"].as_bool(), ego["probability"].as_f64()), (Some(true), Some(any.max(step))), "{calibration}");
        assert!(ego["per_step"].as_array().unwrap().iter().all(|p| *p == at_one("per_step")), "{ego}");
        // 50 m beside the path: less the outline's reach towards the pedestrian, at most its half-diagonal (its
        // own footprint is not the one the calibration was fitted at: the raw shares)
        assert_eq!((far["probability"].as_f64(), far["sample_share"].as_f64(), far.get("first_step")), (Some(0.0), Some(0.0), None));
        assert_eq!(far["calibrated"], false);
        let d = far["min_distance"].as_f64().unwrap();
        assert!((50.0 - 5f64.sqrt() - 2e-4..=50.0 - 1.0).contains(&d), "{d}");
    }

    /// A stochastic model: the per-step shares are multiples of 1/S, the overall one at least the largest of
    /// them, the same for a seed, and gRPC answers the same numbers. At a margin other than the one the model's
    /// calibration was fitted at, the probabilities are the shares.
    #[test]
    fn conflicts_are_shares_of_the_samples_the_same_for_a_seed_and_over_grpc() {
        let server = shared();
        let url = server.url("/v1/predict");
        let scene = synth(8, 3, 4, 2.5);
        // the planner's car crosses the scene's centre at 3 m per step
        let path: Vec<[f64; 2]> = (1..=12).map(|k| [-18.0 + 3.0 * k as f64, 0.0]).collect();
        let req = asking(scene, "si-pvi-conv-vel-latent", json!([{"id": "ego", "path": path}]), json!({"margin": 1.0}));
        let (status, body) = post_json(&url, &req);
        assert_eq!(status, 200, "{body}");
        assert_eq!(post_json(&url, &req).1, body, "the same seed, the same conflicts");
        for p in body["pedestrians"].as_array().unwrap() {
            for c in p["conflicts"].as_array().unwrap() {
                assert_eq!((&c["calibrated"], &c["per_step"], &c["probability"]), (&json!(false), &c["sample_share_per_step"], &c["sample_share"]));
                let steps: Vec<f64> = c["per_step"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
                let overall = c["probability"].as_f64().unwrap();
                assert!(steps.iter().all(|s| (s * 20.0 - (s * 20.0).round()).abs() < 1e-9), "{c}");
                assert!(steps.iter().all(|&s| s <= overall) && overall <= 1.0, "{c}");
                let first = steps.iter().position(|&s| s > 0.05).map(|k| k as u64 + 1);
                assert_eq!(c["first_step"].as_u64(), first, "{c}");
                // a sample inside the footprint grown by 1 m is at most 1 m (√2 m at a corner) from its outline
                assert!(overall == 0.0 || c["min_distance"].as_f64().unwrap() <= 2f64.sqrt() + 1e-9, "{c}");
            }
        }
        let core: pedcast::scene::PredictRequest = pedcast::wire::json::parse(req.to_string().as_bytes()).unwrap();
        let answer = rt().block_on(async {
            let mut client = PredictorClient::connect(server.grpc.clone()).await.unwrap();
            client.predict(pedcast::grpc::from_core(&core, "c")).await.expect("answered").into_inner()
        });
        for (p, r) in answer.pedestrians.iter().zip(body["pedestrians"].as_array().unwrap()) {
            let rest = r["conflicts"].as_array().unwrap();
            assert_eq!(p.conflicts.len(), rest.len());
            for (c, rc) in p.conflicts.iter().zip(rest) {
                assert_eq!(
                    (c.vehicle.as_str(), c.probability, c.min_distance),
                    (rc["vehicle"].as_str().unwrap(), rc["probability"].as_f64().unwrap(), rc["min_distance"].as_f64().unwrap())
                );
                assert_eq!(c.per_step, rc["per_step"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect::<Vec<_>>());
                assert_eq!(c.first_step.map(u64::from), rc["first_step"].as_u64());
                assert_eq!((c.sample_share, c.calibrated), (rc["sample_share"].as_f64().unwrap(), rc["calibrated"].as_bool().unwrap()));
                assert_eq!(c.sample_share_per_step, rc["sample_share_per_step"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect::<Vec<_>>());
                let source = if rc["source"] == "plan" { pb::FutureSource::Plan } else { pb::FutureSource::ConstantVelocity };
                assert_eq!(c.source(), source);
            }
        }
    }

    #[test]
    fn bad_plans_and_conflict_options_are_422_naming_the_field_and_invalid_argument_over_grpc() {
        let server = shared();
        let url = server.url("/v1/predict");
        let line: Vec<[f64; 2]> = (1..=12).map(|k| [k as f64, 0.0]).collect();
        let mut far = line.clone();
        far[4][0] = 2e5;
        let seventeen: Vec<Value> = (0..17).map(|i| json!({"id": format!("v{i}"), "path": line})).collect();
        let cases = [
            (json!([{"id": "a", "path": line}, {"id": "a", "path": line}]), json!({}), "invalid_plan", "plans[1].id"),
            (json!([{"id": "ped-0", "path": line}]), json!({}), "invalid_plan", "plans[0].id"),
            (json!([{"id": "a", "path": line[..11]}]), json!({}), "invalid_plan", "plans[0].path"),
            (json!([{"id": "a", "path": far}]), json!({}), "invalid_plan", "plans[0].path[4][0]"),
            (json!([{"id": "a", "path": line, "footprint": {"length": -1, "width": 2}}]), json!({}), "invalid_plan", "plans[0].footprint.length"),
            (json!(seventeen), json!({}), "invalid_plan", "plans"),
            (json!([]), json!({"margin": 11}), "invalid_output", "output.conflicts.margin"),
            (json!([]), json!({"threshold": 1}), "invalid_output", "output.conflicts.threshold"),
            (json!([]), json!({"radius": 1}), "invalid_output", "output.conflicts.radius"),
        ];
        for (plans, conflicts, code, path) in cases {
            let req = asking(synth(3, 1, 2, 2.5), "linear", plans.clone(), conflicts);
            let (status, body) = post_json(&url, &req);
            assert_error(status, &body, 422, code);
            assert_eq!(body["error"]["details"][0]["path"], path, "{plans}: {body}");
            // the same over gRPC, where the request decodes as a message
            if code == "invalid_plan" {
                let core: pedcast::scene::PredictRequest = pedcast::wire::json::parse(req.to_string().as_bytes()).unwrap();
                let status = rt().block_on(async {
                    PredictorClient::connect(server.grpc.clone()).await.unwrap().predict(pedcast::grpc::from_core(&core, "x")).await.expect_err("a bad plan")
                });
                assert_eq!(status.code(), tonic::Code::InvalidArgument, "{status:?}");
                assert_eq!(status.get_error_details().error_info().map(|i| i.reason.clone()), Some("invalid_plan".into()));
                assert!(status.message().starts_with(path), "{status:?}");
            }
        }
    }

    /// A plan that is not of the schema's shape (wrong types, a point that is not two numbers) is the request's schema
    /// error, 400 `invalid_request` at its path, on REST; gRPC names an odd count of numbers at the plan's path.
    #[test]
    fn a_plan_of_the_wrong_shape_is_400_naming_the_point_and_an_odd_grpc_path_is_named_too() {
        let server = shared();
        let url = server.url("/v1/predict");
        let line: Vec<Value> = (1..=12).map(|k| json!([k as f64, 0.0])).collect();
        let mut three = line.clone();
        three[3] = json!([1.0, 2.0, 3.0]);
        let mut one = line.clone();
        one[0] = json!([1.0]);
        for (path, at, says) in [
            (json!(three), "plans[0].path[3]", "invalid length 3"),
            (json!(one), "plans[0].path[0]", "invalid length 1"),
            (json!("x"), "plans[0].path", "expected a sequence"),
        ] {
            let req = asking(synth(3, 1, 2, 2.5), "linear", json!([{"id": "a", "path": path}]), json!({}));
            let (status, body) = post_json(&url, &req);
            assert_error(status, &body, 400, "invalid_request");
            assert_eq!(body["error"]["details"][0]["path"], at, "{body}");
            assert!(body["error"]["message"].as_str().unwrap().contains(says), "{body}");
        }
        let core: pedcast::scene::PredictRequest =
            pedcast::wire::json::parse(asking(synth(3, 1, 2, 2.5), "linear", json!([{"id": "a", "path": line}]), json!({})).to_string().as_bytes()).unwrap();
        let mut message = pedcast::grpc::from_core(&core, "x");
        message.plans[0].path.pop();
        let status = rt().block_on(async { PredictorClient::connect(server.grpc.clone()).await.unwrap().predict(message).await.expect_err("23 numbers") });
        assert_eq!(status.code(), tonic::Code::InvalidArgument, "{status:?}");
        assert!(status.message().contains("plans[0].path") && status.message().contains("got 23, an odd count"), "{status:?}");
    }
}
