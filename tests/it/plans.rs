//! Forecasts that read the vehicles' plans (issue 43, contract v1.3): a model with `uses_plans` answers a plan with
//! another forecast, the planner's own vehicle (one the frames do not show) included, and the same forecast
//! whatever the order of the plans; a plan-blind model's forecast is the same with and without them. Sessions feed
//! a forecast's plans as Predict does, and the Open Inference Protocol takes the plan tensors of such a model only.
//! Alternatives in one call: each path's forecast is the request with that plan, byte for byte, over REST and gRPC.

use crate::common;

use common::*;
use pedcast::grpc::pb::{self, predictor_client::PredictorClient};
use serde_json::{json, Value};

/// The shipped model that reads plans (models/MODELS.md, "Plans").
const PLANNED: &str = "si-pvi-conv-vel-latent-plan";

/// A pedestrian walking +y at 1.3 m/s towards a lane along y = 0, 3.6 m from it at t0 = 2.8 s, and a car along the
/// lane at 5 m/s that reaches the crossing point at t0 + 2.8 s (training/tests/test_plans.py, `test_go_and_stop`).
fn crossing() -> Value {
    let frames: Vec<Value> = (0..8)
        .map(|k| {
            let s = k as f64 - 7.0;
            json!({"t": 0.4 * k as f64, "agents": [
                {"id": "walker", "type": "pedestrian", "x": 0.0, "y": -3.6 + 0.52 * s},
                {"id": "car", "type": "vehicle", "x": -14.0 + 2.0 * s, "y": 0.0},
            ]})
        })
        .collect();
    json!({"frames": frames, "seed": 3, "num_samples": 20})
}

/// The car's plan that drives through, and one that brakes to a stop 4 m short of the crossing point.
fn go_and_stop() -> (Vec<[f64; 2]>, Vec<[f64; 2]>) {
    let go = (1..=12).map(|k| [-14.0 + 2.0 * k as f64, 0.0]).collect();
    let mut x = -14.0;
    let stop = (1..=12)
        .map(|k| {
            x += 2.0 * (1.0 - k as f64 / 5.0).max(0.0);
            [x, 0.0]
        })
        .collect();
    (go, stop)
}

fn with(mut scene: Value, model: &str, plans: Value) -> Value {
    scene["model"] = json!(model);
    scene["plans"] = plans;
    scene
}

fn samples(answer: &Value) -> Vec<Vec<[f64; 2]>> {
    answer["pedestrians"][0]["samples"]
        .as_array()
        .expect("samples")
        .iter()
        .map(|s| s.as_array().unwrap().iter().map(|p| [p[0].as_f64().unwrap(), p[1].as_f64().unwrap()]).collect())
        .collect()
}

mod in_process {
    use super::*;

    #[test]
    fn the_catalog_says_which_models_read_plans() {
        let server = shared_shipped();
        let (status, body, _) = get(&server.url("/v1/models"));
        assert_eq!(status, 200);
        let catalog: Value = serde_json::from_str(&body).unwrap();
        let reads: Vec<&str> = catalog["models"].as_array().unwrap().iter().filter(|m| m["uses_plans"] == true).map(|m| m["name"].as_str().unwrap()).collect();
        assert_eq!(reads, [PLANNED], "{catalog}");
    }

    /// The go/stop check of issue 43, through the service: the forecasts differ, and under the plan that drives
    /// through, the samples keep further from that car's path.
    #[test]
    fn a_car_that_drives_through_is_kept_further_from_than_one_that_stops() {
        let server = shared_shipped();
        let url = server.url("/v1/predict");
        let (go, stop) = go_and_stop();
        let answer = |path: &Vec<[f64; 2]>| {
            let (status, body) = post_json(&url, &with(crossing(), PLANNED, json!([{"id": "car", "path": path}])));
            assert_eq!(status, 200, "{body}");
            samples(&body)
        };
        let (under_go, under_stop) = (answer(&go), answer(&stop));
        let moved = under_go.iter().flatten().zip(under_stop.iter().flatten()).map(|(a, b)| (a[0] - b[0]).hypot(a[1] - b[1])).fold(0.0, f64::max);
        assert!(moved > 0.05, "the plans moved no sample by more than {moved} m");
        let closest = |samples: &[Vec<[f64; 2]>]| {
            samples.iter().map(|s| s.iter().zip(&go).map(|(p, q)| (p[0] - q[0]).hypot(p[1] - q[1])).fold(f64::INFINITY, f64::min)).sum::<f64>()
                / samples.len() as f64
        };
        let (go_m, stop_m) = (closest(&under_go), closest(&under_stop));
        assert!(go_m > stop_m, "closest to the car that drives through: {go_m} m under its plan, {stop_m} m under the stop");
    }

    /// A plan of a vehicle the frames do not show (the planner's own) is a vehicle too for a model that reads plans;
    /// the order of the plans does not matter; a plan-blind model answers the same samples whatever the plans.
    #[test]
    fn plans_move_a_planned_models_forecast_in_any_order_and_leave_a_plan_blind_ones() {
        let server = shared_shipped();
        let url = server.url("/v1/predict");
        let (go, _) = go_and_stop();
        let ego: Vec<[f64; 2]> = (1..=12).map(|k| [3.0, 6.0 - 0.8 * k as f64]).collect();
        let ask = |model: &str, plans: Value| {
            let (status, body) = post_json(&url, &with(crossing(), model, plans));
            assert_eq!(status, 200, "{body}");
            body["pedestrians"].clone()
        };
        let none = ask(PLANNED, json!([]));
        let own = ask(PLANNED, json!([{"id": "ego", "path": ego}]));
        assert_ne!(none, own, "the planner's own vehicle, unseen in the frames, moves the forecast");
        let both = ask(PLANNED, json!([{"id": "car", "path": go}, {"id": "ego", "path": ego}]));
        assert_eq!(both, ask(PLANNED, json!([{"id": "ego", "path": ego}, {"id": "car", "path": go}])));
        assert_ne!(both, own);
        let default = pedcast::engine::registry::PREFERRED_DEFAULT;
        assert_eq!(
            samples(&json!({"pedestrians": ask(default, json!([]))})),
            samples(&json!({"pedestrians": ask(default, json!([{"id": "car", "path": go}, {"id": "ego", "path": ego}]))}))
        );
    }

    /// A session forecast's plans reach the model as Predict's do: the same bytes.
    #[test]
    fn a_session_forecast_reads_its_plans_as_predict_does() {
        let server = shared_shipped();
        let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().unwrap();
        rt.block_on(async {
            let mut client = PredictorClient::connect(server.grpc.clone()).await.unwrap();
            let scene: pedcast::scene::PredictRequest = serde_json::from_value(crossing()).unwrap();
            let frames = pedcast::grpc::from_core(&scene, "").frames;
            let (go, _) = go_and_stop();
            let plan = pb::Plan { id: "car".into(), path: go.iter().flatten().copied().collect(), footprint: None };
            let (tx, rx) = tokio::sync::mpsc::channel(4);
            let open = pb::SessionOpen { model: PLANNED.into(), seed: Some(9), num_samples: Some(20), ..Default::default() };
            tx.send(pb::SessionRequest { kind: Some(pb::session_request::Kind::Open(open)) }).await.unwrap();
            let update =
                pb::SceneUpdate { scene_id: "x".into(), frames: frames.clone(), forecast: true, compact: None, plans: vec![plan.clone()], alternatives: None };
            let tick = pb::SessionTick { scenes: vec![update], end_scenes: vec![] };
            tx.send(pb::SessionRequest { kind: Some(pb::session_request::Kind::Tick(tick)) }).await.unwrap();
            let mut answers = client.session(tokio_stream::wrappers::ReceiverStream::new(rx)).await.unwrap().into_inner();
            answers.message().await.unwrap().expect("opened");
            let Some(pb::SessionResponse { kind: Some(pb::session_response::Kind::Answer(a)) }) = answers.message().await.unwrap() else { panic!() };
            let Some(pb::scene_answer::Answer::Forecast(f)) = a.answer else { panic!("{a:?}") };
            let req = pb::PredictRequest {
                model: PLANNED.into(),
                seed: Some(f.seed),
                num_samples: Some(20),
                frames,
                plans: vec![plan.clone()],
                ..Default::default()
            };
            let want = client.predict(req.clone()).await.unwrap().into_inner();
            use prost::Message;
            assert_eq!(f.encode_to_vec(), want.encode_to_vec());
            let blind = client.predict(pb::PredictRequest { plans: vec![], ..req.clone() }).await.unwrap().into_inner();
            assert_ne!(blind.encode_to_vec(), want.encode_to_vec(), "the plan moved the forecast");
            // A forecast's alternatives, as Predict's
            let (_, stop) = go_and_stop();
            let alternatives = pb::Alternatives {
                vehicle: "ego".into(),
                paths: vec![pb::Path { xy: plan.path.clone() }, pb::Path { xy: stop.iter().flatten().copied().collect() }],
            };
            let update = pb::SceneUpdate {
                scene_id: "x".into(),
                forecast: true,
                plans: vec![plan.clone()],
                alternatives: Some(alternatives.clone()),
                ..Default::default()
            };
            let tick = pb::SessionTick { scenes: vec![update], end_scenes: vec![] };
            tx.send(pb::SessionRequest { kind: Some(pb::session_request::Kind::Tick(tick)) }).await.unwrap();
            let Some(pb::SessionResponse { kind: Some(pb::session_response::Kind::Answer(a)) }) = answers.message().await.unwrap() else { panic!() };
            let Some(pb::scene_answer::Answer::Forecast(f)) = a.answer else { panic!("{a:?}") };
            let want = client.predict(pb::PredictRequest { alternatives: Some(alternatives), seed: Some(f.seed), ..req }).await.unwrap().into_inner();
            assert_eq!((f.alternatives.len(), f.encode_to_vec()), (2, want.encode_to_vec()));
        });
    }

    /// V2: a model that reads plans lists the two plan tensors and takes them (both or neither, each of its shape);
    /// a plan-blind model has no such input.
    #[test]
    fn the_open_inference_protocol_takes_plan_tensors_of_a_model_that_reads_plans_only() {
        let server = shared_shipped();
        let (status, meta, _) = get(&server.url(&format!("/v2/models/{PLANNED}")));
        assert_eq!(status, 200, "{meta}");
        let meta: Value = serde_json::from_str(&meta).unwrap();
        let names: Vec<&str> = meta["inputs"].as_array().unwrap().iter().map(|t| t["name"].as_str().unwrap()).collect();
        assert_eq!(names, ["ped_obs", "ped_mask", "veh_obs", "veh_mask", "noise", "veh_future", "veh_future_mask"]);
        let k = meta["inputs"][4]["shape"][3].as_u64().unwrap() as usize;
        let tensor =
            |name: &str, shape: Vec<usize>, value: f32| json!({"name": name, "shape": shape, "datatype": "FP32", "data": vec![value; shape.iter().product()]});
        let five = |k: usize| {
            vec![
                tensor("ped_obs", vec![1, 2, 8, 2], 0.5),
                tensor("ped_mask", vec![1, 2], 1.0),
                tensor("veh_obs", vec![1, 1, 8, 2], 3.0),
                tensor("veh_mask", vec![1, 1, 8], 1.0),
                tensor("noise", vec![1, 4, 2, k], 0.1),
            ]
        };
        let infer = |model: &str, inputs: Vec<Value>| post_json(&server.url(&format!("/v2/models/{model}/infer")), &json!({ "inputs": inputs }));
        let (status, plain) = infer(PLANNED, five(k));
        assert_eq!(status, 200, "{plain}");
        let planned = [five(k), vec![tensor("veh_future", vec![1, 1, 12, 2], 1.0), tensor("veh_future_mask", vec![1, 1, 12], 1.0)]].concat();
        let (status, body) = infer(PLANNED, planned.clone());
        assert_eq!(status, 200, "{body}");
        assert_ne!(body["outputs"], plain["outputs"], "the plan tensors reach the model");
        let unmasked = [five(k), vec![tensor("veh_future", vec![1, 1, 12, 2], 1.0), tensor("veh_future_mask", vec![1, 1, 12], 0.0)]].concat();
        let (_, body) = infer(PLANNED, unmasked);
        assert_eq!(body["outputs"], plain["outputs"], "a mask of 0 is no plan");
        let refusals = [
            (PLANNED, [five(k), vec![tensor("veh_future", vec![1, 1, 12, 2], 1.0)]].concat(), "veh_future_mask"),
            (PLANNED, [five(k), vec![tensor("veh_future", vec![1, 1, 8, 2], 1.0), tensor("veh_future_mask", vec![1, 1, 12], 1.0)]].concat(), "veh_future"),
            ("linear", [five(24), vec![tensor("veh_future", vec![1, 1, 12, 2], 1.0), tensor("veh_future_mask", vec![1, 1, 12], 1.0)]].concat(), "veh_future"),
        ];
        for (model, inputs, named) in refusals {
            let (status, body) = infer(model, inputs);
            assert_eq!(status, 400, "{model}: {body}");
            let error = body["error"].as_str().unwrap_or_default();
            assert!(error.contains(named), "{model}: the error names {named}: {error}");
        }
    }

    /// `alternatives` over REST: the answer's alternative k is the request with path k as the vehicle's plan and
    /// the same seed, byte for byte (an observed vehicle's, and the planner's own); a plan-blind model answers the
    /// same forecast for every path, with other conflicts, and says it does not read plans.
    #[test]
    fn each_alternative_is_the_request_with_its_path_as_the_plan() {
        let server = shared_shipped();
        let url = server.url("/v1/predict");
        let (go, stop) = go_and_stop();
        let ego: Vec<[f64; 2]> = (1..=12).map(|k| [3.0, 6.0 - 0.8 * k as f64]).collect();
        for (model, vehicle, base_plans) in [
            (PLANNED, "car", json!([{"id": "car", "path": go, "footprint": {"length": 5.0, "width": 2.0}}])),
            (PLANNED, "ego", json!([])),
            ("si-pvi-conv-vel-latent", "car", json!([])),
        ] {
            let mut scene = with(crossing(), model, base_plans.clone());
            scene["output"] = json!({"conflicts": {}});
            scene["alternatives"] = json!({"vehicle": vehicle, "paths": [go, stop, ego]});
            let (status, answer) = post_json(&url, &scene);
            assert_eq!(status, 200, "{answer}");
            assert_schema(&answer, "Forecast");
            assert_eq!(answer["uses_plans"], json!(model == PLANNED), "{model}");
            let alternatives = answer["alternatives"].as_array().unwrap();
            assert_eq!(alternatives.len(), 3);
            for (k, path) in [&go, &stop, &ego].into_iter().enumerate() {
                let mut alone = scene.clone();
                alone.as_object_mut().unwrap().remove("alternatives");
                let mut plans = base_plans.as_array().unwrap().clone();
                match plans.iter_mut().find(|p| p["id"] == vehicle) {
                    Some(plan) => plan["path"] = json!(path),
                    None => plans.push(json!({"id": vehicle, "path": path})),
                }
                alone["plans"] = json!(plans);
                alone["seed"] = answer["seed"].clone();
                let (status, want) = post_json(&url, &alone);
                assert_eq!(status, 200, "{want}");
                assert_eq!(
                    (alternatives[k]["index"].as_u64(), &alternatives[k]["pedestrians"]),
                    (Some(k as u64), &want["pedestrians"]),
                    "{model} {vehicle} #{k}"
                );
            }
            let conflicts = |a: &Value| a["pedestrians"][0]["conflicts"].clone();
            assert_ne!(conflicts(&alternatives[0]), conflicts(&alternatives[1]), "each path scores its own conflicts");
            if model != PLANNED {
                let samples: Vec<Value> = alternatives.iter().map(|a| a["pedestrians"][0]["samples"].clone()).collect();
                assert!(samples.iter().all(|s| *s == answer["pedestrians"][0]["samples"]), "a plan-blind model: the same forecast for every path");
            } else {
                assert_ne!(alternatives[0]["pedestrians"][0]["samples"], alternatives[1]["pedestrians"][0]["samples"]);
            }
        }
    }

    /// gRPC's `alternatives`: the same identity, on protobuf bytes.
    #[test]
    fn each_grpc_alternative_is_the_request_with_its_path_as_the_plan() {
        let server = shared_shipped();
        let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().unwrap();
        rt.block_on(async {
            use prost::Message;
            let mut client = PredictorClient::connect(server.grpc.clone()).await.unwrap();
            let scene: pedcast::scene::PredictRequest = serde_json::from_value(with(crossing(), PLANNED, json!([]))).unwrap();
            let req = pedcast::grpc::from_core(&scene, "");
            let (go, stop) = go_and_stop();
            let flat = |p: &Vec<[f64; 2]>| p.iter().flatten().copied().collect::<Vec<f64>>();
            let alternatives = pb::Alternatives { vehicle: "car".into(), paths: vec![pb::Path { xy: flat(&go) }, pb::Path { xy: flat(&stop) }] };
            let answer = client.predict(pb::PredictRequest { alternatives: Some(alternatives), ..req.clone() }).await.unwrap().into_inner();
            assert_eq!((answer.alternatives.len(), answer.uses_plans), (2, Some(true)));
            for (k, path) in [&go, &stop].into_iter().enumerate() {
                let plan = pb::Plan { id: "car".into(), path: flat(path), footprint: None };
                let alone = client.predict(pb::PredictRequest { plans: vec![plan], seed: Some(answer.seed), ..req.clone() }).await.unwrap().into_inner();
                let bytes = |p: &[pb::PedestrianForecast]| p.iter().map(|p| p.encode_to_vec()).collect::<Vec<_>>();
                assert_eq!((answer.alternatives[k].index, bytes(&answer.alternatives[k].pedestrians)), (k as u32, bytes(&alone.pedestrians)));
            }
            // A NaN, and an odd count of numbers, named at the path
            let bad = |paths: Vec<pb::Path>| pb::PredictRequest { alternatives: Some(pb::Alternatives { vehicle: "car".into(), paths }), ..req.clone() };
            let mut nan = flat(&go);
            nan[7] = f64::NAN;
            for (paths, field) in [(vec![pb::Path { xy: nan }], "alternatives.paths[0][3][1]"), (vec![pb::Path { xy: vec![0.0; 23] }], "alternatives.paths[0]")]
            {
                let status = client.predict(bad(paths)).await.unwrap_err();
                assert_eq!(status.code(), tonic::Code::InvalidArgument, "{status:?}");
                use tonic_types::StatusExt;
                let fields: Vec<String> =
                    status.get_details_bad_request().map(|b| b.field_violations.into_iter().map(|v| v.field).collect()).unwrap_or_default();
                assert_eq!(fields, [field], "{status:?}");
            }
        });
    }

    /// Every broken rule of `alternatives` is a 422 naming its path.
    #[test]
    fn bad_alternatives_are_refused_at_their_paths() {
        let server = shared_shipped();
        let url = server.url("/v1/predict");
        let (go, _) = go_and_stop();
        let ask = |alternatives: Value| {
            let mut scene = with(crossing(), PLANNED, json!([]));
            scene["alternatives"] = alternatives;
            post_json(&url, &scene)
        };
        let far: Vec<[f64; 2]> = go.iter().enumerate().map(|(k, p)| if k == 4 { [2e5, p[1]] } else { *p }).collect();
        let cases = [
            (json!({"vehicle": "walker", "paths": [go]}), "alternatives.vehicle"),
            (json!({"vehicle": "", "paths": [go]}), "alternatives.vehicle"),
            (json!({"vehicle": "car", "paths": vec![go.clone(); 9]}), "alternatives.paths"),
            (json!({"vehicle": "car", "paths": []}), "alternatives.paths"),
            (json!({"vehicle": "car", "paths": [go[..11].to_vec()]}), "alternatives.paths[0]"),
            (json!({"vehicle": "car", "paths": [go, far]}), "alternatives.paths[1][4][0]"),
        ];
        for (alternatives, path) in cases {
            let (status, body) = ask(alternatives.clone());
            assert_eq!((status, body["error"]["code"].as_str()), (422, Some("invalid_plan")), "{alternatives}: {body}");
            assert_eq!(body["error"]["details"][0]["path"], json!(path), "{body}");
        }
        let (status, body) = ask(json!({"vehicle": "car", "paths": [[[1.0, 2.0, 3.0]]]}));
        assert_eq!((status, body["error"]["details"][0]["path"].as_str()), (400, Some("alternatives.paths[0][0]")), "{body}");
    }
}
