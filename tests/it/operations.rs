//! Overload, shutdown and start-up behaviour of the real binary.

use crate::common;

use std::process::Command;
use std::time::{Duration, Instant};

use common::*;
use serde_json::{json, Value};

/// A batch that keeps an inference slot busy for a while: crowded scenes with 100 samples each.
fn heavy_batch(scenes: usize) -> String {
    let mut scene = synth(150, 40, 4, 2.5);
    scene["num_samples"] = json!(100);
    scene["model"] = json!("linear");
    json!({"scenes": vec![scene; scenes]}).to_string()
}

#[test]
fn overload_is_answered_503_with_retry_after_not_a_hang() {
    // Every scene of a batch takes a place in the queue: 1 running + 15 queued is one batch of 16.
    let server = Server::start(&["--pool-size", "1", "--queue-capacity", "15", "--queue-timeout-ms", "200"]);
    let body = heavy_batch(16);
    let url = server.url("/v1/predict/batch");
    let started = Instant::now();
    let barrier = std::sync::Barrier::new(10);
    let results: Vec<(u16, Option<String>, Value)> = std::thread::scope(|s| {
        let hs: Vec<_> = (0..10)
            .map(|_| {
                s.spawn(|| {
                    barrier.wait();
                    let resp = client().post(&url).body(body.clone()).send().expect("answered");
                    let status = resp.status().as_u16();
                    let retry = resp.headers().get("retry-after").map(|v| v.to_str().unwrap().to_string());
                    (status, retry, resp.json::<Value>().expect("JSON"))
                })
            })
            .collect();
        hs.into_iter().map(|h| h.join().unwrap()).collect()
    });
    assert!(started.elapsed() < Duration::from_secs(100), "took {:?}", started.elapsed());
    let ok = results.iter().filter(|r| r.0 == 200).count();
    let rejected: Vec<_> = results.iter().filter(|r| r.0 == 503).collect();
    assert!(ok >= 1, "nothing served: {:?}", results.iter().map(|r| r.0).collect::<Vec<_>>());
    assert!(!rejected.is_empty(), "no request was refused under overload");
    assert_eq!(ok + rejected.len(), results.len(), "only 200 and 503 expected");
    for (_, retry, body) in rejected {
        assert_eq!(retry.as_deref(), Some("1"));
        assert_error(503, body, 503, "overloaded");
    }
    // and it recovers
    assert_eq!(post(&server.url("/v1/predict"), synth(3, 1, 1, 2.5).to_string()).0, 200);
    let (_, metrics, _) = get(&server.url("/metrics"));
    assert!(metrics.contains("pedcast_rejected_total{reason=\"queue_full\"}"), "{metrics}");
}

#[test]
fn sigterm_turns_readiness_off_then_drains_and_exits_zero() {
    let mut server = Server::start(&["--drain-delay-s", "1.5"]);
    assert_eq!(get(&server.url("/readyz")).0, 200);
    server.terminate();
    let deadline = Instant::now() + Duration::from_secs(1);
    let mut ready = 200;
    while Instant::now() < deadline {
        let (s, body, headers) = get(&server.url("/readyz"));
        ready = s;
        if s == 503 {
            assert_error(503, &serde_json::from_str(&body).unwrap(), 503, "shutting_down");
            assert!(headers.contains_key("retry-after"));
            break;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    assert_eq!(ready, 503, "readiness stayed up after SIGTERM");
    // still serving during the drain delay
    assert_eq!(get(&server.url("/healthz")).0, 200);
    assert_eq!(post(&server.url("/v1/predict"), synth(3, 1, 1, 2.5).to_string()).0, 200);
    let status = server.wait_exit(Duration::from_secs(30)).expect("exited");
    assert!(status.success(), "{status:?}");
}

#[test]
fn in_flight_requests_finish_after_sigterm() {
    let mut server = Server::start(&["--pool-size", "1"]);
    let url = server.url("/v1/predict/batch");
    let body = heavy_batch(48);
    let inflight = std::thread::spawn(move || {
        let resp = client().post(&url).body(body).send().expect("answered");
        (resp.status().as_u16(), resp.json::<Value>().expect("JSON")["results"].as_array().map(Vec::len))
    });
    std::thread::sleep(Duration::from_millis(400));
    server.terminate();
    let (status, n) = inflight.join().unwrap();
    assert_eq!((status, n), (200, Some(48)));
    let exit = server.wait_exit(Duration::from_secs(30)).expect("exited");
    assert!(exit.success(), "{exit:?}");
    // the listener is closed
    assert!(client().get(server.url("/healthz")).send().is_err());
}

fn run_bin(args: &[&str]) -> (i32, String, String) {
    let out = Command::new(bin()).args(args).output().expect("run pedcast");
    (out.status.code().unwrap_or(-1), String::from_utf8_lossy(&out.stdout).into(), String::from_utf8_lossy(&out.stderr).into())
}

#[test]
fn missing_onnx_runtime_is_a_clear_error_not_a_panic() {
    let (code, _, err) = run_bin(&["models", "--ort-lib", "/nonexistent/libonnxruntime.so.1.31.1"]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("scripts/fetch-ort.sh") && err.contains("/nonexistent"), "{err}");
    assert!(!err.contains("panicked"), "{err}");
    let out =
        Command::new(bin()).args(["serve", "--http-addr", "127.0.0.1:0", "--grpc-addr", "127.0.0.1:0"]).env("ORT_DYLIB_PATH", "/nope.so").output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("scripts/fetch-ort.sh"), "{err}");
}

#[test]
fn the_registry_loads_only_the_folders_own_onnx_files_and_names_bad_ones() {
    let ort = ort_lib();
    let ort = ort.to_str().unwrap();
    let dir = tempfile::tempdir().unwrap();
    let linear = root().join("models/linear.onnx");
    std::fs::copy(&linear, dir.path().join("linear.onnx")).unwrap();
    std::fs::write(dir.path().join("linear.run.json"), "{}").unwrap();
    std::fs::create_dir_all(dir.path().join("benchmarks/eth-ucy/eth")).unwrap();
    std::fs::copy(&linear, dir.path().join("benchmarks/eth-ucy/eth/linear.onnx")).unwrap();
    let models = dir.path().to_str().unwrap();
    let (code, out, err) = run_bin(&["models", "--models-dir", models, "--ort-lib", ort]);
    assert_eq!(code, 0, "{err}");
    let list: Value = serde_json::from_str(&out).unwrap();
    assert_eq!(list["default"], "linear");
    assert_eq!(list["models"].as_array().unwrap().len(), 1);
    assert_schema(&list, "ModelList");

    // a model whose file name disagrees with its metadata breaks the contract
    std::fs::copy(&linear, dir.path().join("renamed.onnx")).unwrap();
    let (code, _, err) = run_bin(&["models", "--models-dir", models, "--ort-lib", ort]);
    assert_eq!(code, 2);
    assert!(err.contains("renamed.onnx") && err.contains("pedcast.model"), "{err}");
    std::fs::remove_file(dir.path().join("renamed.onnx")).unwrap();
    // contract v1.1's keys: required with 1.1, refused with 1, and D at most K
    let scene_noise = dir.path().join("linear.onnx");
    let refused: &[(&[(&str, &str)], &str)] = &[
        (&[("pedcast.contract", "1.1")][..], "pedcast.scene_noise_dim is missing"),
        (&[("pedcast.contract", "1.1"), ("pedcast.scene_noise_dim", "99"), ("pedcast.joint", "true")][..], "not a whole number from 0 to K"),
        (&[("pedcast.contract", "1.1"), ("pedcast.scene_noise_dim", "1")][..], "pedcast.joint is None"),
        (&[("pedcast.joint", "true")][..], "need pedcast.contract \"1.1\""),
        (&[("pedcast.contract", "2")][..], "pedcast.contract is \"2\""),
        // v1.2's neighbour counts: required with 1.2 (beside v1.1's keys), refused before
        (&[("pedcast.contract", "1.2"), ("pedcast.scene_noise_dim", "0"), ("pedcast.joint", "false")][..], "pedcast.neighbours is missing"),
        (
            &[("pedcast.contract", "1.2"), ("pedcast.scene_noise_dim", "0"), ("pedcast.joint", "false"), ("pedcast.neighbours", "8")][..],
            "pedcast.vehicle_neighbours is missing",
        ),
        (
            &[
                ("pedcast.contract", "1.2"),
                ("pedcast.scene_noise_dim", "0"),
                ("pedcast.joint", "false"),
                ("pedcast.neighbours", "-1"),
                ("pedcast.vehicle_neighbours", "8"),
            ][..],
            "not a whole number",
        ),
        (
            &[("pedcast.contract", "1.1"), ("pedcast.scene_noise_dim", "0"), ("pedcast.joint", "false"), ("pedcast.neighbours", "8")][..],
            "needs pedcast.contract \"1.2\"",
        ),
        // v1.3's plans: the key refused before 1.3, its inputs required with it
        (&[("pedcast.uses_plans", "true")][..], "needs pedcast.contract \"1.3\""),
        (
            &[("pedcast.contract", "1.3"), ("pedcast.scene_noise_dim", "0"), ("pedcast.joint", "false"), ("pedcast.uses_plans", "true")][..],
            "input veh_future is missing",
        ),
        (&[("pedcast.contract", "1.3"), ("pedcast.scene_noise_dim", "0"), ("pedcast.joint", "false"), ("pedcast.uses_plans", "yes")][..], "not true or false"),
        // v1.3's given neighbours: the key refused before 1.3, and it needs neighbour counts and its inputs
        (&[("pedcast.neighbour_input", "true")][..], "needs pedcast.contract \"1.3\""),
        (
            &[("pedcast.contract", "1.3"), ("pedcast.scene_noise_dim", "0"), ("pedcast.joint", "false"), ("pedcast.neighbour_input", "true")][..],
            "input ped_neighbours is missing",
        ),
        // a conflict calibration that is not its object, or not monotone probabilities, would serve what it does not mean
        (&[("pedcast.conflict_calibration", r#"{"method":"isotonic"}"#)][..], "pedcast.conflict_calibration is not its JSON object"),
        (
            &[("pedcast.conflict_calibration", r#"{"method":"isotonic","fitted_on":"x","cases":1,"share":[0,1],"at_some_step":[0.5,0.1],"per_step":[0,1]}"#)][..],
            "at_some_step must be probabilities that never fall",
        ),
        // the ellipses' scales: 12 positive numbers
        (&[("pedcast.gaussian_scale", "[1, 2]")][..], "pedcast.gaussian_scale is \"[1, 2]\", not a JSON array of 12 positive numbers"),
        (&[("pedcast.gaussian_scale", "[1,1,1,1,1,1,1,1,1,1,1,-1]")][..], "not a JSON array of 12 positive numbers"),
    ];
    let accepted_v11 = [("pedcast.contract", "1.1"), ("pedcast.scene_noise_dim", "1"), ("pedcast.joint", "false")];
    let v12 = [
        ("pedcast.contract", "1.2"),
        ("pedcast.scene_noise_dim", "0"),
        ("pedcast.joint", "false"),
        ("pedcast.neighbours", "8"),
        ("pedcast.vehicle_neighbours", "4"),
    ];
    let variants_dir = tempfile::tempdir().unwrap();
    // v1.3 without an optional part: v1.2's neighbour keys optional
    let v13 = [("pedcast.contract", "1.3"), ("pedcast.scene_noise_dim", "0"), ("pedcast.joint", "false")];
    let metas: Vec<&[(&str, &str)]> = refused.iter().map(|(meta, _)| *meta).chain([&accepted_v11[..], &v12[..], &v13[..]]).collect();
    let variants = with_metadata(&linear, variants_dir.path(), &metas);
    for ((meta, says), variant) in refused.iter().zip(&variants) {
        std::fs::copy(variant, &scene_noise).unwrap();
        let (code, _, err) = run_bin(&["models", "--models-dir", models, "--ort-lib", ort]);
        assert_eq!(code, 2, "{meta:?}");
        assert!(err.contains("linear.onnx") && err.contains(says), "{meta:?}: {err}");
    }
    std::fs::copy(&variants[refused.len()], &scene_noise).unwrap();
    let (code, out, err) = run_bin(&["models", "--models-dir", models, "--ort-lib", ort]);
    assert_eq!(code, 0, "{err}");
    let listed: Value = serde_json::from_str(&out).unwrap();
    assert_eq!((listed["models"][0]["scene_noise_dim"].clone(), listed["models"][0]["joint"].clone()), (json!(1), json!(false)));
    assert_eq!((listed["models"][0]["neighbours"].clone(), listed["models"][0]["vehicle_neighbours"].clone()), (json!(0), json!(0)));
    std::fs::copy(&variants[refused.len() + 1], &scene_noise).unwrap();
    let (code, out, err) = run_bin(&["models", "--models-dir", models, "--ort-lib", ort]);
    assert_eq!(code, 0, "{err}");
    let listed: Value = serde_json::from_str(&out).unwrap();
    assert_eq!((listed["models"][0]["neighbours"].clone(), listed["models"][0]["vehicle_neighbours"].clone()), (json!(8), json!(4)));
    std::fs::copy(&variants[refused.len() + 2], &scene_noise).unwrap();
    let (code, out, err) = run_bin(&["models", "--models-dir", models, "--ort-lib", ort]);
    assert_eq!(code, 0, "{err}");
    let listed: Value = serde_json::from_str(&out).unwrap();
    assert_eq!((listed["models"][0]["neighbours"].clone(), listed["models"][0]["uses_plans"].clone()), (json!(0), json!(false)));
    std::fs::copy(&linear, &scene_noise).unwrap();
    // and a file that is not ONNX at all
    std::fs::write(dir.path().join("broken.onnx"), b"not a model").unwrap();
    let (code, _, err) = run_bin(&["models", "--models-dir", models, "--ort-lib", ort]);
    assert_eq!(code, 2);
    assert!(err.contains("broken.onnx"), "{err}");
    // unless asked to skip them
    let (code, out, err) = run_bin(&["models", "--models-dir", models, "--ort-lib", ort, "--skip-invalid-models"]);
    assert_eq!(code, 0, "{err}");
    assert!(err.contains("broken.onnx"), "{err}");
    assert_eq!(serde_json::from_str::<Value>(&out).unwrap()["models"].as_array().unwrap().len(), 1);
    // an explicit default must exist
    let (code, _, err) = run_bin(&["models", "--models-dir", models, "--ort-lib", ort, "--skip-invalid-models", "--default-model", "nope"]);
    assert_eq!(code, 2);
    assert!(err.contains("nope"), "{err}");
}

/// `src` with each set of metadata keys set (added where absent), one file a set in `dir`, in order. One Python
/// process writes them all: its `import onnx` takes about a second.
fn with_metadata(src: &std::path::Path, dir: &std::path::Path, variants: &[&[(&str, &str)]]) -> Vec<std::path::PathBuf> {
    let script = "import copy, onnx, sys\n\
                  source = onnx.load(sys.argv[1])\n\
                  for spec in sys.argv[2:]:\n    \
                      out, *pairs = spec.split('\\t')\n    \
                      m = copy.deepcopy(source)\n    \
                      props = {p.key: p for p in m.metadata_props}\n    \
                      for kv in pairs:\n        \
                          k, v = kv.split('=', 1)\n        \
                          (props[k] if k in props else m.metadata_props.add(key=k)).value = v\n    \
                      onnx.save(m, out)\n";
    let paths: Vec<std::path::PathBuf> = (0..variants.len()).map(|i| dir.join(format!("variant-{i}.onnx"))).collect();
    let specs = variants.iter().zip(&paths).map(|(keys, path)| {
        std::iter::once(path.to_str().expect("utf-8 path").to_string()).chain(keys.iter().map(|(k, v)| format!("{k}={v}"))).collect::<Vec<_>>().join("\t")
    });
    let out = Command::new(root().join(".venv/bin/python")).args(["-c", script]).arg(src).args(specs).output().expect("python runs");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    paths
}

/// A rule of models/MODELS.md applied to its first table: among the models that `eligible` admits whose time per
/// typical scene is at most `MAX_US` µs, the lowest pair of numbers in the column `ranked_by` ("ADE / FDE").
fn picked_by_rule(eligible: impl Fn(&str) -> bool, ranked_by: &str) -> Option<String> {
    const MAX_US: f64 = 1000.0;
    let text = std::fs::read_to_string(root().join("models/MODELS.md")).expect("models/MODELS.md");
    let mut lines = text.lines().skip_while(|l| !l.starts_with("| model | params |"));
    let header: Vec<String> = lines.next().expect("the first table").split('|').map(|c| c.trim().to_string()).collect();
    let col = |name: &str| header.iter().position(|c| c == name).unwrap_or_else(|| panic!("no column {name:?} in {header:?}"));
    let (ranked, us) = (col(ranked_by), col("µs / scene"));
    let mut best: Option<(f64, f64, String)> = None;
    for row in lines.skip(1).take_while(|l| l.starts_with('|')) {
        let cells: Vec<&str> = row.split('|').map(str::trim).collect();
        let Some(name) = cells[1].strip_prefix('`').and_then(|c| c.strip_suffix('`')) else { continue };
        let Ok(cost) = cells[us].parse::<f64>() else { continue };
        let mut errs = cells[ranked].split('/').map(|v| v.trim().parse::<f64>().expect("ADE / FDE numbers"));
        let (ade, fde) = (errs.next().unwrap(), errs.next().unwrap());
        if eligible(name) && cost <= MAX_US && best.as_ref().is_none_or(|b| (ade, fde) < (b.0, b.1)) {
            best = Some((ade, fde, name.to_string()));
        }
    }
    best.map(|b| b.2)
}

/// The rule of models/MODELS.md ("The default model"): among the PVI models within the budget, the lowest
/// best-of-20 ADE on DUT val (then FDE); a neighbourhood variant (`-k8`) only where its brier-minFDE_6 on DUT val
/// (the "Modes" table) is no worse than its full-pair twin's, else it is its twin's crowd model (issue 45).
fn default_by_the_rule() -> String {
    let brier = brier_min_fde6();
    let eligible = |name: &str| match name.strip_suffix(pedcast::engine::registry::CROWD_SIBLING_SUFFIX) {
        Some(twin) => brier.get(name).zip(brier.get(twin)).is_some_and(|(variant, twin)| variant <= twin),
        None => name.contains("pvi"),
    };
    picked_by_rule(eligible, "ADE / FDE").expect("a PVI model within the budget")
}

/// brier-minFDE_6 on DUT val by model, from models/MODELS.md's "Modes" table.
fn brier_min_fde6() -> std::collections::BTreeMap<String, f64> {
    let text = std::fs::read_to_string(root().join("models/MODELS.md")).expect("models/MODELS.md");
    let mut lines = text.lines().skip_while(|l| !(l.starts_with("| model | best-of-20 ADE / FDE |") && l.contains("| brier-minFDE_6 |")));
    let header: Vec<&str> = lines.next().expect("the Modes table").split('|').map(str::trim).collect();
    let col = header.iter().position(|c| *c == "brier-minFDE_6").expect("its brier-minFDE_6 column");
    lines
        .skip(1)
        .take_while(|l| l.starts_with('|'))
        .filter_map(|row| {
            let cells: Vec<&str> = row.split('|').map(str::trim).collect();
            let name = cells[1].strip_prefix('`')?.strip_suffix('`')?;
            Some((name.to_string(), cells[col].parse().ok()?))
        })
        .collect()
}

/// The shipped models as `pedcast models` lists them (the loaded files' metadata).
fn shipped_catalog() -> Value {
    let (code, out, err) = run_bin(&["models", "--ort-lib", ort_lib().to_str().unwrap(), "--models-dir", root().join("models").to_str().unwrap()]);
    assert_eq!(code, 0, "{err}");
    serde_json::from_str(&out).unwrap()
}

/// The rule of models/MODELS.md ("The default for joint use"): among the models whose samples are joint worlds
/// (`joint` in their files) within the budget, the lowest per-scene minADE on DUT val (then minFDE).
#[test]
fn the_default_for_joint_use_is_the_one_the_written_rule_picks() {
    let catalog = shipped_catalog();
    let joint: Vec<String> =
        catalog["models"].as_array().unwrap().iter().filter(|m| m["joint"] == true).map(|m| m["name"].as_str().unwrap().to_string()).collect();
    let preferred = pedcast::engine::registry::PREFERRED_JOINT_DEFAULT;
    match picked_by_rule(|name| joint.iter().any(|j| j == name), "per-scene min ADE / FDE") {
        Some(picked) => {
            assert_eq!(picked, preferred, "models/MODELS.md's rule picks {picked}: update registry::PREFERRED_JOINT_DEFAULT");
            assert_eq!(catalog["default_joint"], json!(picked));
        }
        // no joint model in the table within the budget: none is preferred among those shipped
        None => assert!(!joint.iter().any(|j| j == preferred) && catalog["default_joint"].is_null(), "{catalog}"),
    }
}

#[test]
fn the_default_model_is_the_one_the_written_rule_picks() {
    let picked = default_by_the_rule();
    assert_eq!(picked, pedcast::engine::registry::PREFERRED_DEFAULT, "models/MODELS.md's rule picks {picked}: update registry::PREFERRED_DEFAULT");
    let list = shipped_catalog();
    let want = if shipped_models().contains(&picked) { picked } else { shipped_models()[0].clone() };
    assert_eq!(list["default"], json!(want));
}

/// Changed on purpose (issue 14): a place is taken once the body has arrived, so a slow upload holds none, and
/// a request beyond the limit is refused at once.
#[test]
fn slow_uploads_hold_no_place_and_requests_beyond_the_in_flight_limit_are_refused_at_once() {
    let server = Server::start(&["--max-in-flight", "1", "--pool-size", "1"]);
    let slow = slow_body(&server);
    assert_eq!(post(&server.url("/v1/predict"), synth(3, 1, 1, 2.5).to_string()).0, 200, "a slow upload held the only place");
    let busy = hold_a_place(&server);
    let started = Instant::now();
    let (s, v, headers) = post(&server.url("/v1/predict"), synth(3, 1, 1, 2.5).to_string());
    assert!(started.elapsed() < Duration::from_secs(5));
    assert_error(s, &v, 503, "overloaded");
    assert_eq!(headers["retry-after"], "1");
    // probes are not limited
    assert_eq!(get(&server.url("/readyz")).0, 200);
    // once the heavy request is done, predictions are served again
    drop((slow, busy));
    let mut ok = false;
    for _ in 0..600 {
        if post(&server.url("/v1/predict"), synth(3, 1, 1, 2.5).to_string()).0 == 200 {
            ok = true;
            break;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    assert!(ok, "the place was not given back");
}

/// While draining, answers tell keep-alive clients to close the connection, so that they open a fresh one for
/// their next request instead of reusing one the server is about to close.
#[test]
fn answers_during_the_drain_delay_close_their_connection() {
    let mut server = Server::start(&["--drain-delay-s", "2"]);
    let url = server.url("/v1/predict");
    let body = synth(3, 1, 1, 2.5).to_string();
    let http = client();
    let before = http.post(&url).header("content-type", "application/json").body(body.clone()).send().expect("answered");
    assert_eq!(before.status(), 200);
    assert!(before.headers().get("connection").is_none_or(|v| v != "close"));
    server.terminate();
    wait_until_not_ready(&server);
    let during = http.post(&url).header("content-type", "application/json").body(body).send().expect("answered while draining");
    assert_eq!(during.status(), 200);
    assert_eq!(during.headers().get("connection").map(|v| v.to_str().unwrap()), Some("close"));
    let status = server.wait_exit(Duration::from_secs(30)).expect("exited");
    assert!(status.success(), "{status:?}");
}

/// REST's side of `a_call_in_the_accept_queue_when_the_listener_closes_is_answered_not_reset` (tests/it/grpc.rs): a
/// request sent on a connection still in the accept queue as the listener closes is answered, not reset.
#[test]
fn a_request_in_the_accept_queue_when_the_listener_closes_is_answered_not_reset() {
    use std::io::{Read, Write};
    let mut server = Server::start(&["--max-connections", "1", "--drain-delay-s", "0.3", "--drain-timeout-s", "20"]);
    let addr = server.base.trim_start_matches("http://").to_string();
    let mut holder = std::net::TcpStream::connect(&addr).expect("connect");
    write!(holder, "GET /healthz HTTP/1.1\r\nHost: x\r\n\r\n").unwrap();
    let mut head = [0u8; 12];
    holder.read_exact(&mut head).expect("the first connection is served");
    assert_eq!(&head, b"HTTP/1.1 200");
    let body = synth(3, 1, 2, 2.5).to_string();
    let mut queued = std::net::TcpStream::connect(&addr).expect("the kernel completes the handshake");
    write!(queued, "POST /v1/predict HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\nContent-Length: {}\r\n\r\n{body}", body.len()).unwrap();
    queued.set_read_timeout(Some(Duration::from_millis(300))).unwrap();
    assert!(queued.read(&mut [0u8; 1]).is_err(), "a second connection was served with --max-connections 1");
    server.terminate();
    queued.set_read_timeout(Some(Duration::from_secs(20))).unwrap();
    let mut answer = Vec::new();
    queued.read_to_end(&mut answer).expect("the queued request is answered, not reset");
    let answer = String::from_utf8_lossy(&answer);
    assert!(answer.starts_with("HTTP/1.1 200"), "{answer}");
    drop(holder);
    let exit = server.wait_exit(Duration::from_secs(20)).expect("exited");
    assert!(exit.success(), "{exit:?}");
}

fn wait_until_not_ready(server: &Server) {
    let deadline = Instant::now() + Duration::from_secs(5);
    while get(&server.url("/readyz")).0 != 503 {
        assert!(Instant::now() < deadline, "readiness stayed up after SIGTERM");
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// `--crowd-model` must be a loaded neighbourhood model; the route it makes is listed, and `--crowd-above 0` makes
/// none (the route itself: tests/it/hardening.rs).
#[test]
fn the_crowd_model_is_checked_at_start_and_listed() {
    let dir = tempfile::tempdir().unwrap();
    for model in ["linear", "si-pvi-conv", "si-pvi-conv-vel-latent-k8"] {
        std::os::unix::fs::symlink(root().join(format!("models/{model}.onnx")), dir.path().join(format!("{model}.onnx"))).unwrap();
    }
    let ort = ort_lib();
    let models = |flags: &[&str]| {
        let mut args = vec!["models", "--models-dir", dir.path().to_str().unwrap(), "--ort-lib", ort.to_str().unwrap()];
        args.extend_from_slice(flags);
        run_bin(&args)
    };
    for (flags, says) in [
        (&["--crowd-model", "si-pvi-conv"][..], "the crowd model \"si-pvi-conv\" pairs each pedestrian with every agent"),
        (&["--crowd-model", "nope"][..], "the crowd model \"nope\" is not among the loaded models"),
    ] {
        let (code, _, err) = models(flags);
        assert_eq!(code, 2, "{flags:?}");
        assert!(err.contains(says), "{flags:?}: {err}");
    }
    let (code, out, err) = models(&["--crowd-model", "si-pvi-conv-vel-latent-k8", "--crowd-above", "100"]);
    assert_eq!(code, 0, "{err}");
    let listed: Value = serde_json::from_str(&out).unwrap();
    assert_eq!(listed["crowd"], json!({"model": "si-pvi-conv-vel-latent-k8", "above_pedestrians": 100}));
    assert_schema(&listed, "ModelList");
    // the default here is linear, which has no neighbourhood variant: no route unless named
    let (_, out, _) = models(&[]);
    assert!(serde_json::from_str::<Value>(&out).unwrap().get("crowd").is_none(), "{out}");
    let (_, out, _) = models(&["--crowd-model", "si-pvi-conv-vel-latent-k8", "--crowd-above", "0"]);
    assert!(serde_json::from_str::<Value>(&out).unwrap().get("crowd").is_none(), "{out}");
}
