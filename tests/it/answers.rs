//! Answers a planner can use (issue 26): modes and Gaussians asked for with `output`, on REST and gRPC.

use crate::common;

use common::*;
use pedcast::grpc::pb::{self, predictor_client::PredictorClient};
use prost::Message;
use serde_json::{json, Value};
use tonic_types::StatusExt;

fn rt() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().unwrap()
}

fn with_output(mut scene: Value, model: &str, output: Value) -> Value {
    scene["model"] = json!(model);
    scene["seed"] = json!(7);
    scene["output"] = output;
    scene
}

/// The model whose samples are joint worlds that the worlds tests ask (models/MODELS.md, "Joint futures").
const JOINT_MODEL: &str = "si-pvi-conv-vel-joint";

fn points(v: &Value) -> Vec<[f64; 2]> {
    v.as_array().unwrap().iter().map(|p| [p[0].as_f64().unwrap(), p[1].as_f64().unwrap()]).collect()
}

/// The tests that need no process boundary: `make check` runs these (`cargo test ... in_process::`).
mod in_process {
    use super::*;

    #[test]
    fn modes_and_gaussians_are_what_was_asked_for_and_add_up() {
        let server = shared();
        let url = server.url("/v1/predict");
        let scene = synth(12, 6, 3, 2.5);
        // The samples beside the modes, to check the modes against them.
        let (status, full) = post_json(&url, &with_output(scene.clone(), "si-pvi-conv-vel-latent", json!({"modes": 6, "gaussian": true})));
        assert_eq!(status, 200, "{full}");
        assert_schema(&full, "Forecast");
        assert_eq!(full["stochastic"], true);
        // The probabilities: the modes' shares of the samples, calibrated as the model says (the documented softmax).
        let (_, info, _) = get(&server.url("/v1/models/si-pvi-conv-vel-latent"));
        let info: Value = serde_json::from_str(&info).unwrap();
        let (temperature, weight) = (info["mode_temperature"].as_f64().unwrap(), info["mode_distance_weight"].as_f64().unwrap());
        assert!(weight < 0.0, "the default model's fit discounts far modes: {info}");
        for p in full["pedestrians"].as_array().unwrap() {
            let samples: Vec<Vec<[f64; 2]>> = p["samples"].as_array().unwrap().iter().map(points).collect();
            let modes = p["modes"].as_array().unwrap();
            assert!((1..=6).contains(&modes.len()), "{} modes", modes.len());
            let total: f64 = modes.iter().map(|m| m["probability"].as_f64().unwrap()).sum();
            assert!((total - 1.0).abs() < 1e-6, "probabilities sum to {total}");
            // Every sample stands in exactly one mode, whose probability is its share at the temperature.
            let shares: Vec<f64> = modes.iter().map(|m| m["samples"].as_array().unwrap().len() as f64 / 20.0).collect();
            // d: from the endpoint of the mode of the largest share (of equals, the one holding the lowest sample).
            let first_sample = |m: &Value| m["samples"][0].as_u64().unwrap();
            let top = (0..modes.len()).min_by_key(|&i| ((-(shares[i] * 20.0)) as i64, first_sample(&modes[i]))).unwrap();
            let end = |m: &Value| points(&m["trajectory"])[11];
            let logit = |i: usize| {
                let (a, b) = (end(&modes[i]), end(&modes[top]));
                shares[i].ln() / temperature + weight * ((a[0] - b[0]).hypot(a[1] - b[1])).ln_1p()
            };
            let total: f64 = (0..modes.len()).map(|i| logit(i).exp()).sum();
            let mut members: Vec<u64> = Vec::new();
            for (i, m) in modes.iter().enumerate() {
                let idx: Vec<u64> = m["samples"].as_array().unwrap().iter().map(|v| v.as_u64().unwrap()).collect();
                let want = logit(i).exp() / total;
                assert!((m["probability"].as_f64().unwrap() - want).abs() < 1e-6, "{} vs {want} at T {temperature}, w {weight}", m["probability"]);
                if i > 0 {
                    assert!(m["probability"].as_f64() <= modes[i - 1]["probability"].as_f64(), "most probable first");
                }
                // A mode is one of the samples it stands for (non-maximum suppression keeps a sample).
                let trajectory = points(&m["trajectory"]);
                assert!(idx.iter().any(|&s| samples[s as usize] == trajectory), "a mode's trajectory is one of its samples");
                members.extend(idx);
            }
            members.sort();
            assert_eq!(members, (0..20).collect::<Vec<u64>>());
            let gaussian = p["gaussian"].as_array().unwrap();
            assert_eq!(gaussian.len(), 12);
            for (k, g) in gaussian.iter().enumerate() {
                let mean = points(&json!([g["mean"]]))[0];
                let at_k: Vec<[f64; 2]> = samples.iter().map(|s| s[k]).collect();
                let want = [at_k.iter().map(|p| p[0]).sum::<f64>() / 20.0, at_k.iter().map(|p| p[1]).sum::<f64>() / 20.0];
                assert!((mean[0] - want[0]).abs() < 2e-4 && (mean[1] - want[1]).abs() < 2e-4, "step {k}: {mean:?} vs {want:?}");
                // The samples' covariance times the model's variance scale at the step (fitted so that the 90%
                // ellipse holds 90%: issue 44), which the answer says it carries.
                let scale = info["gaussian_scale"][k].as_f64().expect("the default model's ellipses are scaled");
                assert_eq!(g["scale"].as_f64(), Some(scale), "step {k}");
                let cov = points(&g["cov"]);
                let var_x = scale * at_k.iter().map(|p| (p[0] - want[0]).powi(2)).sum::<f64>() / 19.0;
                assert!((cov[0][0] - var_x).abs() < 1e-6 + 1e-3 * var_x, "step {k}: var x {} vs {var_x}", cov[0][0]);
                let (half_trace, root) = ((cov[0][0] + cov[1][1]) / 2.0, (((cov[0][0] - cov[1][1]) / 2.0).powi(2) + cov[0][1].powi(2)).sqrt());
                let semi_major = (-2.0 * 0.1f64.ln() * (half_trace + root)).sqrt();
                assert!((g["ellipse_90"]["semi_major"].as_f64().unwrap() - semi_major).abs() < 2e-4, "step {k}: the ellipse of the scaled covariance");
                assert_eq!(cov[0][1], cov[1][0], "symmetric");
                assert!(cov[0][0] >= 0.0 && cov[1][1] >= 0.0 && cov[0][0] * cov[1][1] - cov[0][1] * cov[1][0] >= -1e-12, "positive semi-definite");
                let e = &g["ellipse_90"];
                assert!(e["semi_major"].as_f64() >= e["semi_minor"].as_f64());
            }
        }
        // Samples off: only what was asked for; the same modes, the same means.
        let (status, lean) = post_json(&url, &with_output(scene.clone(), "si-pvi-conv-vel-latent", json!({"samples": false, "modes": 6})));
        assert_eq!(status, 200, "{lean}");
        assert_schema(&lean, "Forecast");
        assert!(lean.get("stochastic").is_none());
        for (a, b) in lean["pedestrians"].as_array().unwrap().iter().zip(full["pedestrians"].as_array().unwrap()) {
            assert!(a.get("samples").is_none() && a.get("gaussian").is_none(), "{a}");
            assert_eq!((&a["modes"], &a["mean"]), (&b["modes"], &b["mean"]));
        }
        // Absent output: the answer of before, byte for byte.
        let plain = with_output(scene.clone(), "si-pvi-conv-vel-latent", Value::Null);
        let (_, before, _) = post(&url, plain.to_string());
        let mut no_key = plain.clone();
        no_key.as_object_mut().unwrap().remove("output");
        assert_eq!(post(&url, no_key.to_string()).1, before);
        assert!(before["pedestrians"][0].get("modes").is_none());
    }

    #[test]
    fn a_deterministic_model_has_one_mode_and_zero_covariances() {
        let server = shared();
        let (status, v) = post_json(&server.url("/v1/predict"), &with_output(synth(3, 1, 4, 2.5), "linear", json!({"modes": 6, "gaussian": true})));
        assert_eq!(status, 200, "{v}");
        assert_eq!(v["stochastic"], false);
        for p in v["pedestrians"].as_array().unwrap() {
            let modes = p["modes"].as_array().unwrap();
            assert_eq!(modes.len(), 1);
            assert_eq!(modes[0]["probability"], 1.0);
            assert_eq!(modes[0]["trajectory"], p["mean"]);
            for g in p["gaussian"].as_array().unwrap() {
                assert_eq!(g["cov"], json!([[0.0, 0.0], [0.0, 0.0]]));
                assert_eq!(g["ellipse_90"]["semi_major"], 0.0);
            }
        }
    }

    /// Scene-level modes (issue 30, part 3): each world is sample `sample` of every pedestrian, the worlds split
    /// the samples by their pedestrians' endpoints together, and gRPC answers the same.
    #[test]
    fn worlds_are_one_sample_of_every_pedestrian_and_grpc_answers_the_same() {
        let server = shared();
        let model = JOINT_MODEL;
        let scene = with_output(synth(8, 3, 11, 2.5), model, json!({"worlds": 6}));
        let (status, full) = post_json(&server.url("/v1/predict"), &scene);
        assert_eq!(status, 200, "{full}");
        assert_schema(&full, "Forecast");
        let worlds = full["worlds"].as_array().unwrap();
        assert!((1..=6).contains(&worlds.len()), "{} worlds", worlds.len());
        let total: f64 = worlds.iter().map(|w| w["probability"].as_f64().unwrap()).sum();
        assert!((total - 1.0).abs() < 1e-6, "probabilities sum to {total}");
        let members: Vec<Vec<usize>> = worlds.iter().map(|w| w["samples"].as_array().unwrap().iter().map(|i| i.as_u64().unwrap() as usize).collect()).collect();
        let mut all: Vec<usize> = members.concat();
        all.sort();
        assert_eq!(all, (0..20).collect::<Vec<_>>(), "every sample in exactly one world");
        let peds = full["pedestrians"].as_array().unwrap();
        let samples: Vec<Vec<Vec<[f64; 2]>>> = peds.iter().map(|p| p["samples"].as_array().unwrap().iter().map(points).collect()).collect();
        let end = |s: usize| samples.iter().map(|p| p[s][11]).collect::<Vec<_>>();
        let apart = |a: usize, b: usize| end(a).iter().zip(end(b)).map(|(p, q)| (p[0] - q[0]).hypot(p[1] - q[1])).sum::<f64>() / peds.len() as f64;
        let made_of: Vec<usize> = worlds.iter().map(|w| w["sample"].as_u64().unwrap() as usize).collect();
        for (j, w) in worlds.iter().enumerate() {
            assert!(members[j].contains(&made_of[j]), "{w}");
            assert_eq!(w["probability"].as_f64().unwrap(), members[j].len() as f64 / 20.0);
            // each pedestrian's trajectory in world j is its sample `sample`
            for (p, own) in peds.iter().zip(&samples) {
                assert_eq!(points(&p["worlds"][j]), own[made_of[j]]);
            }
            // a world's samples lie nearest its own (ties to the earlier world), and the worlds 1.5 m apart
            for &s in &members[j] {
                assert!(made_of.iter().all(|&o| apart(s, made_of[j]) <= apart(s, o)), "sample {s} of world {j}");
            }
            assert!(made_of.iter().filter(|&&o| o != made_of[j]).all(|&o| apart(o, made_of[j]) > 1.5));
        }
        // without the samples, over gRPC: the same worlds, each pedestrian's trajectories flattened
        let lean = with_output(synth(8, 3, 11, 2.5), model, json!({"worlds": 6, "samples": false}));
        let req: pedcast::scene::PredictRequest = pedcast::wire::json::parse(lean.to_string().as_bytes()).unwrap();
        let answer = rt().block_on(async {
            let mut client = PredictorClient::connect(server.grpc.clone()).await.unwrap();
            client.predict(pedcast::grpc::from_core(&req, "w")).await.expect("answered").into_inner()
        });
        assert_eq!(answer.worlds.len(), worlds.len());
        for (w, rw) in answer.worlds.iter().zip(worlds) {
            assert_eq!((w.probability, w.sample as u64), (rw["probability"].as_f64().unwrap(), rw["sample"].as_u64().unwrap()));
        }
        for (p, r) in answer.pedestrians.iter().zip(peds) {
            let flat: Vec<f32> = r["worlds"].as_array().unwrap().iter().flat_map(points).flat_map(|q| [q[0] as f32, q[1] as f32]).collect();
            assert!(p.samples.is_empty());
            assert_eq!(p.worlds, flat);
        }
        // The joint model's worlds say they are joint; a model whose samples are drawn per pedestrian says they
        // are not (the answer is the same shape: only the flag tells a planner it is no coherent scene).
        assert_eq!((full["worlds_joint"].clone(), answer.worlds_joint), (json!(true), Some(true)));
        let (status, other) = post_json(&server.url("/v1/predict"), &with_output(synth(8, 3, 11, 2.5), "si-pvi-conv", json!({"worlds": 6})));
        assert_eq!(status, 200, "{other}");
        assert_schema(&other, "Forecast");
        assert_eq!(other["worlds_joint"], json!(false), "{other}");
        let (_, plain) = post_json(&server.url("/v1/predict"), &with_output(synth(8, 3, 11, 2.5), model, json!({"samples": true})));
        assert!(plain.get("worlds_joint").is_none(), "only with output.worlds: {plain}");
    }

    #[test]
    fn bad_output_options_are_422_invalid_output_naming_the_field() {
        let server = shared();
        let url = server.url("/v1/predict");
        let cases = [
            (json!({"modes": 0}), 20, "output.modes"),
            (json!({"modes": 7}), 20, "output.modes"),
            (json!({"modes": 4}), 3, "output.modes"),
            (json!({"modes": 2.5}), 20, "output.modes"),
            (json!({"worlds": 0}), 20, "output.worlds"),
            (json!({"worlds": 7}), 20, "output.worlds"),
            (json!({"worlds": 4}), 3, "output.worlds"),
            (json!({"mode": 2}), 20, "output.mode"),
            (json!({"gaussian": "yes"}), 20, "output.gaussian"),
            (json!(3), 20, "output"),
            (json!([null, null]), 20, "output"),
        ];
        for (output, samples, field) in cases {
            let mut scene = with_output(synth(3, 1, 4, 2.5), "linear", output.clone());
            scene["num_samples"] = json!(samples);
            let (status, body) = post_json(&url, &scene);
            assert_error(status, &body, 422, "invalid_output");
            assert_eq!(body["error"]["details"][0]["path"], field, "{output}: {body}");
        }
        let mut scene = with_output(synth(3, 1, 4, 2.5), "linear", json!({"modes": 7}));
        scene["num_samples"] = json!(3);
        let (_, body) = post_json(&url, &scene);
        assert!(body["error"]["message"].as_str().unwrap().contains("between 1 and 3"), "{body}");
    }

    #[test]
    fn grpc_answers_the_same_modes_and_gaussians() {
        let server = shared();
        let scene = with_output(synth(6, 3, 5, 2.5), "si-pvi-conv", json!({"samples": false, "modes": 3, "gaussian": true}));
        let (status, rest) = post_json(&server.url("/v1/predict"), &scene);
        assert_eq!(status, 200, "{rest}");
        let req: pedcast::scene::PredictRequest = pedcast::wire::json::parse(scene.to_string().as_bytes()).unwrap();
        let answer = rt().block_on(async {
            let mut client = PredictorClient::connect(server.grpc.clone()).await.unwrap();
            client.predict(pedcast::grpc::from_core(&req, "g")).await.expect("answered").into_inner()
        });
        assert_eq!(answer.stochastic, Some(true));
        for (p, r) in answer.pedestrians.iter().zip(rest["pedestrians"].as_array().unwrap()) {
            assert!(p.samples.is_empty());
            let modes = r["modes"].as_array().unwrap();
            assert_eq!(p.modes.len(), modes.len());
            for (m, rm) in p.modes.iter().zip(modes) {
                assert_eq!(m.probability, rm["probability"].as_f64().unwrap());
                let flat: Vec<f32> = points(&rm["trajectory"]).iter().flat_map(|q| [q[0] as f32, q[1] as f32]).collect();
                assert_eq!(m.trajectory, flat);
                assert_eq!(m.samples, rm["samples"].as_array().unwrap().iter().map(|v| v.as_u64().unwrap() as u32).collect::<Vec<_>>());
            }
            for (g, rg) in p.gaussian.iter().zip(r["gaussian"].as_array().unwrap()) {
                let cov = points(&rg["cov"]);
                assert_eq!(g.cov, vec![cov[0][0], cov[0][1], cov[1][1]]);
                assert_eq!((g.semi_major, g.angle), (rg["ellipse_90"]["semi_major"].as_f64().unwrap(), rg["ellipse_90"]["angle"].as_f64().unwrap()));
                assert_eq!(g.scale, rg["scale"].as_f64().unwrap());
            }
        }
        // Out of range over gRPC: INVALID_ARGUMENT with the REST code and field.
        let mut bad = pedcast::grpc::from_core(&req, "bad");
        bad.output = Some(pb::OutputOptions { samples: None, modes: Some(9), gaussian: None, ..Default::default() });
        let status = rt().block_on(async { PredictorClient::connect(server.grpc.clone()).await.unwrap().predict(bad).await.expect_err("9 modes") });
        assert_eq!(status.code(), tonic::Code::InvalidArgument, "{status:?}");
        assert!(status.message().starts_with("output.modes:"), "{status:?}");
    }

    const PROTOBUF: &str = "application/x-protobuf";

    fn send(url: &str, body: Vec<u8>, content_type: &str, accept: Option<&str>) -> (u16, String, Vec<u8>) {
        let mut req = client().post(url).header("content-type", content_type).body(body);
        if let Some(accept) = accept {
            req = req.header("accept", accept);
        }
        let resp = req.send().expect("answered");
        let status = resp.status().as_u16();
        let content_type = resp.headers().get("content-type").map(|v| v.to_str().unwrap().to_string()).unwrap_or_default();
        (status, content_type, resp.bytes().unwrap().to_vec())
    }

    #[test]
    fn rest_speaks_protobuf_when_asked_and_answers_what_grpc_does() {
        let server = shared();
        let url = server.url("/v1/predict");
        let scene = with_output(synth(12, 6, 8, 2.5), "si-pvi-conv-vel-latent", json!({"modes": 3}));
        let req: pedcast::scene::PredictRequest = pedcast::wire::json::parse(scene.to_string().as_bytes()).unwrap();
        let message = pedcast::grpc::from_core(&req, "pb-1");
        let grpc = rt().block_on(async { PredictorClient::connect(server.grpc.clone()).await.unwrap().predict(message.clone()).await.unwrap().into_inner() });
        // protobuf in, protobuf out: gRPC's bytes exactly
        let (status, content_type, bytes) = send(&url, message.encode_to_vec(), PROTOBUF, Some(PROTOBUF));
        assert_eq!((status, content_type.as_str()), (200, PROTOBUF));
        assert_eq!(bytes, grpc.encode_to_vec(), "the REST protobuf answer is gRPC's message");
        // JSON in, protobuf out (the request id is gRPC's field, so empty here)
        let (status, _, bytes) = send(&url, scene.to_string().into_bytes(), "application/json", Some("application/json;q=0.5, application/x-protobuf"));
        assert_eq!(status, 200);
        let answer = pb::PredictResponse::decode(bytes.as_slice()).unwrap();
        assert_eq!((answer.request_id.as_str(), answer.pedestrians.len()), ("", 12));
        assert_eq!(answer.pedestrians, grpc.pedestrians);
        // protobuf in, JSON out when Accept does not prefer protobuf: the JSON body's answer
        let (_, content_type, from_pb) = send(&url, message.encode_to_vec(), PROTOBUF, Some("*/*"));
        let (_, _, from_json) = send(&url, scene.to_string().into_bytes(), "application/json", None);
        assert_eq!((content_type.as_str(), from_pb), ("application/json", from_json));
        // an error in protobuf: gRPC's Status, under the HTTP status JSON gets
        let mut bad = message.clone();
        bad.num_samples = Some(0);
        let (status, content_type, bytes) = send(&url, bad.encode_to_vec(), PROTOBUF, Some(PROTOBUF));
        assert_eq!((status, content_type.as_str()), (422, PROTOBUF));
        let rpc = tonic_types::pb::Status::decode(bytes.as_slice()).unwrap();
        assert_eq!(rpc.code, tonic::Code::InvalidArgument as i32);
        let status = tonic::Status::with_details(tonic::Code::InvalidArgument, rpc.message.clone(), bytes.clone().into());
        let details = status.get_error_details();
        assert_eq!(details.error_info().map(|i| i.reason.as_str()), Some("num_samples_out_of_range"));
        assert_eq!(details.bad_request().map(|b| b.field_violations[0].field.as_str()), Some("num_samples"));
        // bytes that are not a PredictRequest
        let (status, _, bytes) = send(&url, vec![0xff, 0xff, 0xff], PROTOBUF, None);
        let body: Value = serde_json::from_slice(&bytes).unwrap();
        assert_error(status, &body, 400, "invalid_request");
    }

    #[test]
    fn accept_without_json_or_protobuf_is_406_and_the_batch_route_is_json_only() {
        let server = shared();
        let scene = synth(3, 1, 2, 2.5).to_string().into_bytes();
        let (status, _, bytes) = send(&server.url("/v1/predict"), scene.clone(), "application/json", Some("text/html"));
        assert_error(status, &serde_json::from_slice(&bytes).unwrap(), 406, "not_acceptable");
        // a browser's Accept ends in */*: JSON
        let (status, content_type, _) = send(&server.url("/v1/predict"), scene.clone(), "application/json", Some("text/html,application/xhtml+xml,*/*;q=0.8"));
        assert_eq!((status, content_type.as_str()), (200, "application/json"));
        let batch = format!("{{\"scenes\":[{}]}}", String::from_utf8(scene).unwrap()).into_bytes();
        let (status, _, bytes) = send(&server.url("/v1/predict/batch"), batch.clone(), PROTOBUF, None);
        let body: Value = serde_json::from_slice(&bytes).unwrap();
        assert_error(status, &body, 415, "unsupported_media_type");
        assert!(body["error"]["message"].as_str().unwrap().contains("JSON only"), "{body}");
        let (status, _, bytes) = send(&server.url("/v1/predict/batch"), batch, "application/json", Some(PROTOBUF));
        assert_error(status, &serde_json::from_slice(&bytes).unwrap(), 406, "not_acceptable");
    }
}
