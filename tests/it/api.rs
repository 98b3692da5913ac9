//! The REST API against the real server, real models and real ONNX Runtime.

use crate::common;

use common::*;
use serde_json::{json, Value};

fn last_position(scene: &Value, id: &Value) -> [f64; 2] {
    let last = scene["frames"].as_array().unwrap().last().unwrap();
    let a = last["agents"].as_array().unwrap().iter().find(|a| &a["id"] == id).expect("pedestrian in the last frame");
    [a["x"].as_f64().unwrap(), a["y"].as_f64().unwrap()]
}

/// A pedestrian walking a straight line at 1.25 m/s, sampled at `hz`, ending at t = 50.
fn straight_walk(hz: f64, frames: usize) -> Value {
    let frames: Vec<Value> = (0..frames)
        .map(|i| {
            let t = 50.0 - (frames - 1 - i) as f64 / hz;
            let s = t - 50.0;
            json!({"t": t, "agents": [
                {"id": 1, "type": "pedestrian", "x": 10.0 + 1.0 * s, "y": -4.0 + 0.75 * s},
                {"id": "car", "type": "vehicle", "x": 30.0, "y": 8.0 * s},
            ]})
        })
        .collect();
    json!({"model": "linear", "seed": 1, "num_samples": 1, "frames": frames})
}

fn scene_with(f: impl FnOnce(&mut Value)) -> Value {
    let mut s = straight_walk(2.5, 8);
    f(&mut s);
    s
}

#[test]
fn operations_endpoints_request_ids_metrics_and_panics() {
    let server = Server::start(&["--debug-routes"]);
    let (s, body, _) = get(&server.url("/healthz"));
    assert_eq!((s, body.as_str()), (200, r#"{"status":"ok"}"#));
    let (s, body, _) = get(&server.url("/readyz"));
    assert_eq!(s, 200, "{body}");
    let (s, yaml, headers) = get(&server.url("/openapi.yaml"));
    assert_eq!(s, 200);
    assert_eq!(headers["content-type"], "application/yaml");
    assert_eq!(yaml, std::fs::read_to_string(root().join("openapi.yaml")).unwrap());

    // request ids: echoed when sent, made when not
    let resp = client().post(server.url("/v1/predict")).header("x-request-id", "test-42").body(straight_walk(2.5, 8).to_string()).send().unwrap();
    assert_eq!(resp.headers()["x-request-id"], "test-42");
    let resp = client().get(server.url("/healthz")).send().unwrap();
    assert!(!resp.headers()["x-request-id"].is_empty());

    // a panic in a handler is a 500 in the usual format, and the server carries on
    let (s, v, _) = post(&server.url("/v1/debug/panic"), "{}");
    assert_error(s, &v, 500, "internal");
    assert_eq!(get(&server.url("/healthz")).0, 200);
    assert_eq!(post(&server.url("/v1/predict"), straight_walk(2.5, 8).to_string()).0, 200);

    let (s, text, _) = get(&server.url("/metrics"));
    assert_eq!(s, 200);
    for needle in [
        r#"pedcast_requests_total{route="/v1/predict",model="linear",status="200",transport="http"}"#,
        r#"pedcast_requests_total{route="/v1/debug/panic",model="none",status="500",transport="http"}"#,
        "pedcast_inference_seconds_bucket{model=\"linear\"",
        "pedcast_validation_seconds_count",
        "pedcast_queue_wait_seconds_count",
        "pedcast_serialization_seconds_count",
        "pedcast_scene_pedestrians_count",
        "pedcast_requests_in_flight",
        "pedcast_queue_depth",
    ] {
        assert!(text.contains(needle), "/metrics lacks {needle}:\n{text}");
    }
    std::thread::sleep(std::time::Duration::from_millis(100));
    let logs = server.log_lines().join("\n");
    assert!(logs.contains("request_id=test-42"), "logs lack the request id:\n{logs}");
    assert!(logs.contains("handler panicked"), "the panic is not logged:\n{logs}");
}

#[test]
fn json_logs_are_one_object_per_line() {
    let server = Server::start(&["--log-format", "json"]);
    let resp = client().get(server.url("/healthz")).header("x-request-id", "json-7").send().unwrap();
    assert_eq!(resp.status(), 200);
    std::thread::sleep(std::time::Duration::from_millis(100));
    let lines = server.log_lines();
    assert!(!lines.is_empty());
    for l in &lines {
        let v: Value = serde_json::from_str(l).unwrap_or_else(|e| panic!("not JSON ({e}): {l}"));
        assert!(v.get("level").is_some(), "{l}");
    }
    assert!(lines.iter().any(|l| l.contains("json-7")), "{lines:?}");
}

/// The tests that need no process boundary: `make check` runs these (`cargo test ... in_process::`).
mod in_process {
    use super::*;

    #[test]
    fn every_shipped_model_forecasts_a_typical_scene() {
        let server = shared_shipped();
        let (status, list, _) = get(&server.url("/v1/models"));
        assert_eq!(status, 200);
        let list: Value = serde_json::from_str(&list).unwrap();
        assert_schema(&list, "ModelList");
        let served: Vec<&str> = list["models"].as_array().unwrap().iter().map(|m| m["name"].as_str().unwrap()).collect();
        let shipped = shipped_models();
        assert_eq!(served, shipped.iter().map(String::as_str).collect::<Vec<_>>());
        // Every shipped file says what it is for (`pedcast.use_for`), and the default's says that it is the default.
        for m in list["models"].as_array().unwrap() {
            assert!(m["use_for"].as_str().is_some_and(|u| !u.is_empty()), "{}: no use_for", m["name"]);
        }
        let default = list["models"].as_array().unwrap().iter().find(|m| m["name"] == list["default"]).unwrap();
        assert!(default["use_for"].as_str().unwrap().starts_with("the default"), "{default}");

        let scene = synth(12, 6, 11, 2.5);
        for model in &shipped {
            let mut req = scene.clone();
            req["model"] = json!(model);
            let (status, body) = post_json(&server.url("/v1/predict"), &req);
            assert_eq!(status, 200, "{model}: {body}");
            assert_schema(&body, "Forecast");
            assert_eq!(body["model"], json!(model));
            assert_eq!(body["num_samples"], 20);
            assert_eq!(body["t0"], 1000.0);
            assert_eq!(body["horizon"][0], 1000.4);
            assert_eq!(body["horizon"][11], 1004.8);
            let peds = body["pedestrians"].as_array().unwrap();
            assert_eq!(peds.len(), 12, "{model}");
            let (_, info, _) = get(&server.url(&format!("/v1/models/{model}")));
            let info: Value = serde_json::from_str(&info).unwrap();
            assert_schema(&info, "ModelInfo");
            for p in peds {
                assert_eq!(p["observed_steps"], 8);
                let samples = p["samples"].as_array().unwrap();
                assert_eq!(samples.len(), 20);
                let [x0, y0] = last_position(&scene, &p["id"]);
                for s in samples {
                    let s = s.as_array().unwrap();
                    assert_eq!(s.len(), 12);
                    for (k, pt) in s.iter().enumerate() {
                        let (x, y) = (pt[0].as_f64().unwrap(), pt[1].as_f64().unwrap());
                        assert!(x.is_finite() && y.is_finite());
                        // A walker covers ~1.3 m/s; 4 m/s plus 2 m is generous for any sane model.
                        let d = ((x - x0).powi(2) + (y - y0).powi(2)).sqrt();
                        assert!(d < 2.0 + 4.0 * 0.4 * (k + 1) as f64, "{model}: {} step {k} is {d:.1} m from its last position", p["id"]);
                    }
                }
                if info["stochastic"] == false {
                    assert!(samples.iter().all(|s| s == &samples[0]), "{model} is deterministic, its samples must agree");
                }
            }
            if info["stochastic"] == true {
                let s = peds[0]["samples"].as_array().unwrap();
                assert!(s.iter().any(|x| x != &s[0]), "{model} is stochastic, its samples must differ");
            }
        }
    }

    #[test]
    fn same_seed_gives_the_same_bytes_whatever_the_batch_or_concurrency() {
        let server = shared();
        let mut scene = synth(12, 6, 5, 2.5);
        scene["seed"] = json!(1234);
        let body = scene.to_string();
        let url = server.url("/v1/predict");
        let one = || client().post(&url).body(body.clone()).send().unwrap().text().unwrap();
        let first = one();
        let parallel: Vec<String> = std::thread::scope(|s| {
            let hs: Vec<_> = (0..8).map(|_| s.spawn(one)).collect();
            hs.into_iter().map(|h| h.join().unwrap()).collect()
        });
        assert!(parallel.iter().all(|b| b == &first), "concurrent answers differ");

        // Inside a batch, next to other scenes, the same scene serializes to the same JSON.
        let batch = json!({"scenes": [synth(30, 3, 1, 2.5), scene.clone(), synth(3, 0, 2, 10.0)]});
        let (status, out) = post_json(&server.url("/v1/predict/batch"), &batch);
        assert_eq!(status, 200);
        assert_eq!(out["results"][1], serde_json::from_str::<Value>(&first).unwrap());

        // Another seed changes stochastic models' samples; a request without a seed gets one back that
        // reproduces it.
        scene.as_object_mut().unwrap().remove("seed");
        let (_, drawn) = post_json(&server.url("/v1/predict"), &scene);
        let seed = drawn["seed"].as_u64().expect("seed echoed");
        assert!(seed < 1 << 53);
        scene["seed"] = json!(seed);
        let (_, again) = post_json(&server.url("/v1/predict"), &scene);
        assert_eq!(again, drawn);
    }

    #[test]
    fn ten_hertz_and_jittered_scenes_are_resampled_onto_the_model_grid() {
        let server = shared();
        let (s, grid) = post_json(&server.url("/v1/predict"), &straight_walk(2.5, 8));
        assert_eq!(s, 200, "{grid}");
        let (s, ten) = post_json(&server.url("/v1/predict"), &straight_walk(10.0, 29));
        assert_eq!(s, 200, "{ten}");
        assert_eq!(ten["pedestrians"][0]["observed_steps"], 8);
        assert_eq!(ten["pedestrians"][0]["mean"], grid["pedestrians"][0]["mean"]);
        // linear extrapolation of a straight walk: step k is (10 + 0.4 k, -4 + 0.3 k)
        for k in 0..12 {
            let p = &grid["pedestrians"][0]["mean"][k];
            let t = 0.4 * (k + 1) as f64;
            assert!((p[0].as_f64().unwrap() - (10.0 + t)).abs() < 1e-3 && (p[1].as_f64().unwrap() - (-4.0 + 0.75 * t)).abs() < 1e-3, "{p}");
        }
        // 30 Hz with dropped frames and jitter of a few ms
        let mut jittered = straight_walk(30.0, 85);
        let frames = jittered["frames"].as_array_mut().unwrap();
        let mut kept: Vec<Value> = frames.iter().enumerate().filter(|(i, _)| i % 7 != 3).map(|(_, f)| f.clone()).collect();
        let n = kept.len();
        for (i, f) in kept.iter_mut().enumerate().take(n - 1) {
            let t = f["t"].as_f64().unwrap() + 0.004 * ((i % 3) as f64 - 1.0);
            let s = t - 50.0;
            f["t"] = json!(t);
            f["agents"][0]["x"] = json!(10.0 + s);
            f["agents"][0]["y"] = json!(-4.0 + 0.75 * s);
        }
        jittered["frames"] = json!(kept);
        let (s, jit) = post_json(&server.url("/v1/predict"), &jittered);
        assert_eq!(s, 200, "{jit}");
        for k in 0..12 {
            for c in 0..2 {
                let a = jit["pedestrians"][0]["mean"][k][c].as_f64().unwrap();
                let b = grid["pedestrians"][0]["mean"][k][c].as_f64().unwrap();
                assert!((a - b).abs() < 2e-3, "step {k}: {a} vs {b}");
            }
        }
    }

    #[test]
    fn partial_tracks_and_other_agents_are_reported() {
        let server = shared();
        let mut scene = straight_walk(2.5, 8);
        let frames = scene["frames"].as_array_mut().unwrap();
        frames[5]["agents"].as_array_mut().unwrap().push(json!({"id": 2, "type": "pedestrian", "x": 0, "y": 0}));
        frames[6]["agents"].as_array_mut().unwrap().push(json!({"id": 2, "type": "pedestrian", "x": 0.5, "y": 0}));
        frames[7]["agents"].as_array_mut().unwrap().push(json!({"id": 2, "type": "pedestrian", "x": 1.0, "y": 0}));
        frames[7]["agents"].as_array_mut().unwrap().push(json!({"id": 3, "type": "pedestrian", "x": 5, "y": 5}));
        frames[7]["agents"].as_array_mut().unwrap().push(json!({"id": "bike", "type": "cyclist", "x": 5, "y": 6}));
        frames[2]["agents"].as_array_mut().unwrap().push(json!({"id": 4, "type": "pedestrian", "x": 5, "y": 6}));
        let (s, body) = post_json(&server.url("/v1/predict"), &scene);
        assert_eq!(s, 200, "{body}");
        assert_schema(&body, "Forecast");
        let peds = body["pedestrians"].as_array().unwrap();
        assert_eq!(peds.len(), 2);
        assert_eq!(peds[1]["id"], 2);
        assert_eq!(peds[1]["observed_steps"], 3);
        // constant velocity 0.5 m per step continues
        assert!((peds[1]["mean"][0][0].as_f64().unwrap() - 1.5).abs() < 1e-3, "{}", peds[1]["mean"]);
        let skipped: Vec<(Value, Value)> = body["skipped"].as_array().unwrap().iter().map(|s| (s["id"].clone(), s["reason"].clone())).collect();
        assert_eq!(
            skipped,
            vec![(json!(4), json!("not_observed_at_t0")), (json!(3), json!("too_few_observed_steps")), (json!("bike"), json!("unsupported_type")),]
        );
    }

    #[test]
    fn every_broken_rule_gets_its_status_and_code() {
        let server = shared();
        let url = server.url("/v1/predict");
        let raw = |body: &str| {
            let (s, v, _) = post(&url, body.to_string());
            (s, v)
        };
        // 400: not JSON, or not the schema
        let (s, v) = raw("{\"frames\": [");
        assert_error(s, &v, 400, "malformed_json");
        let (s, v) = raw("[1, 2]");
        assert_error(s, &v, 400, "invalid_request");
        let (s, v) = raw("{}");
        assert_error(s, &v, 400, "invalid_request");
        let (s, v) = raw(r#"{"frames": [], "samples": 3}"#);
        assert_error(s, &v, 400, "invalid_request");
        let (s, v) = raw(r#"{"frames": [{"t": 0, "agents": [{"id": 1, "type": "pedestrian", "x": "1", "y": 0}]}]}"#);
        assert_error(s, &v, 400, "invalid_request");
        assert_eq!(v["error"]["details"][0]["path"], "frames[0].agents[0].x");
        let (s, v) = raw(r#"{"frames": [{"t": 0, "agents": [{"id": 1.5, "type": "pedestrian", "x": 1, "y": 0}]}]}"#);
        assert_error(s, &v, 400, "invalid_request");
        let (s, v) = raw(r#"{"frames": [{"t": 1e400, "agents": []}]}"#);
        assert_eq!(s, 400, "{v}");
        assert_schema(&v, "Error");
        let (s, v) = raw(r#"{"seed": -1, "frames": []}"#);
        assert_error(s, &v, 400, "invalid_request");

        // 422: a well-formed scene that breaks a rule
        let cases: Vec<(Value, &str, Option<&str>)> = vec![
            (scene_with(|s| s["num_samples"] = json!(0)), "num_samples_out_of_range", Some("num_samples")),
            (scene_with(|s| s["num_samples"] = json!(101)), "num_samples_out_of_range", Some("num_samples")),
            (scene_with(|s| s["frames"] = json!([])), "no_frames", Some("frames")),
            (scene_with(|s| s["frames"][4]["t"] = s["frames"][3]["t"].clone()), "timestamps_not_increasing", Some("frames[4].t")),
            (scene_with(|s| s["frames"][3]["agents"][1]["x"] = json!(2.5e5)), "coordinate_out_of_range", Some("frames[3].agents[1].x")),
            (scene_with(|s| s["frames"][3]["agents"][1]["y"] = json!(-1e6)), "coordinate_out_of_range", Some("frames[3].agents[1].y")),
            (scene_with(|s| s["frames"][2]["agents"][1]["id"] = json!(1)), "duplicate_agent_id", Some("frames[2].agents[1].id")),
            (scene_with(|s| s["frames"][6]["agents"][0]["type"] = json!("car")), "unknown_agent_type", Some("frames[6].agents[0].type")),
            (scene_with(|s| s["frames"] = json!(s["frames"].as_array().unwrap()[3..].to_vec())), "insufficient_history", None),
            (scene_with(|s| s["model"] = json!("no-such-model")), "unknown_model", Some("model")),
        ];
        for (body, code, path) in cases {
            let (s, v) = post_json(&url, &body);
            let want = if code == "unknown_model" { 404 } else { 422 };
            assert_error(s, &v, want, code);
            if let Some(path) = path {
                assert_eq!(v["error"]["details"][0]["path"], path, "{v}");
            }
        }
        let (_, v) = post_json(&url, &scene_with(|s| s["frames"] = json!(s["frames"].as_array().unwrap()[3..].to_vec())));
        let msg = v["error"]["message"].as_str().unwrap();
        assert!(msg.contains("1.600 s") && msg.contains("2.8 s"), "{msg}");

        // limits
        let many_frames: Vec<Value> = (0..601).map(|i| json!({"t": i as f64 * 0.1, "agents": [{"id": 1, "type": "pedestrian", "x": 0, "y": 0}]})).collect();
        let (s, v) = post_json(&url, &json!({"frames": many_frames}));
        assert_error(s, &v, 422, "too_many_frames");
        let crowd = |n: usize, kind: &str| -> Value {
            let frames: Vec<Value> = (0..8)
                .map(|k| {
                    let mut agents: Vec<Value> = (0..n).map(|i| json!({"id": i, "type": kind, "x": i as f64, "y": 0.1 * k as f64})).collect();
                    agents.push(json!({"id": "p", "type": "pedestrian", "x": 0, "y": 0.1 * k as f64}));
                    json!({"t": 0.4 * k as f64, "agents": agents})
                })
                .collect();
            json!({"model": "linear", "frames": frames})
        };
        let limits = pedcast::validate::Limits::DEFAULT;
        let (s, v) = post_json(&url, &crowd(limits.max_agents_per_frame, "other"));
        assert_error(s, &v, 422, "too_many_agents");
        let (s, v) = post_json(&url, &crowd(limits.max_pedestrians, "pedestrian"));
        assert_error(s, &v, 422, "too_many_pedestrians");
        let (s, v) = post_json(&url, &crowd(limits.max_vehicles + 1, "vehicle"));
        assert_error(s, &v, 422, "too_many_vehicles");
        let (s, v) = post_json(&url, &crowd(limits.max_pedestrians - 1, "pedestrian"));
        assert_eq!(s, 200, "{} pedestrians are within the limit: {}", limits.max_pedestrians, v["error"]);
        let (s, v) = post_json(&server.url("/v1/predict/batch"), &json!({"scenes": vec![straight_walk(2.5, 8); 65]}));
        assert_error(s, &v, 422, "too_many_scenes");

        // routes and methods
        let (s, v, _) = post(&server.url("/v2/predict"), "{}");
        assert_error(s, &v, 404, "route_not_found");
        let (s, body, _) = get(&url);
        assert_error(s, &serde_json::from_str(&body).unwrap(), 405, "method_not_allowed");
        let (s, body, _) = get(&server.url("/v1/models/nope"));
        assert_error(s, &serde_json::from_str(&body).unwrap(), 404, "unknown_model");

        // still up
        assert_eq!(get(&server.url("/healthz")).0, 200);
    }

    #[test]
    fn bodies_over_the_limit_get_413() {
        let server = Local::start(&["--max-body-bytes", "20000"]);
        let big = synth(40, 10, 1, 2.5).to_string();
        assert!(big.len() > 20000 && big.len() < 200_000, "{}", big.len());
        let (s, v, _) = post(&server.url("/v1/predict"), big);
        assert_error(s, &v, 413, "body_too_large");
        let small = synth(3, 1, 1, 2.5).to_string();
        assert_eq!(post(&server.url("/v1/predict"), small).0, 200);
    }

    #[test]
    fn a_bad_scene_fails_only_itself_in_a_batch() {
        let server = shared();
        let good = synth(5, 2, 9, 2.5);
        let batch = json!({"scenes": [
            good,
            {"frames": 3},
            scene_with(|s| s["frames"] = json!(s["frames"].as_array().unwrap()[5..].to_vec())),
            scene_with(|s| s["model"] = json!("nope")),
            straight_walk(10.0, 29),
        ]});
        let (s, v) = post_json(&server.url("/v1/predict/batch"), &batch);
        assert_eq!(s, 200, "{v}");
        assert_schema(&v, "BatchResponse");
        let r = v["results"].as_array().unwrap();
        assert_eq!(r.len(), 5);
        assert_eq!(r[0]["pedestrians"].as_array().unwrap().len(), 5);
        assert_eq!(r[1]["error"]["code"], "invalid_request");
        assert_eq!(r[2]["error"]["code"], "insufficient_history");
        assert_eq!(r[3]["error"]["code"], "unknown_model");
        assert_eq!(r[4]["model"], "linear");
        let (s, v) = post_json(&server.url("/v1/predict/batch"), &json!({"scenes": []}));
        assert_eq!((s, v), (200, json!({"results": []})));
        let (s, v, _) = post(&server.url("/v1/predict/batch"), r#"{"scenes": {}}"#);
        assert_error(s, &v, 400, "invalid_request");
    }
}
