//! Hot reload of the models folder (issue 15 part 1) on SIGHUP, through the admin route and by the folder watch: a
//! changed file goes into service without a failed request, a broken one leaves the old set in service and says
//! why (REST and gRPC), the admin route is off unless enabled and behind the keys, and `name@version` pins a file.

use crate::common;

use std::path::Path;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::time::Duration;

use common::*;
use serde_json::{json, Value};

/// A models folder of our own: `linear` and `conv` from models/.
fn models_dir() -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    for m in ["linear", "conv"] {
        std::fs::copy(root().join(format!("models/{m}.onnx")), dir.path().join(format!("{m}.onnx"))).unwrap();
    }
    dir
}

/// Rewrites `file` with another description (so other bytes, another version, the same contract), the way a
/// deployment replaces a file: written beside it, then renamed over it.
fn change_description(file: &Path, description: &str) {
    let script = "import onnx, os, sys\n\
                  m = onnx.load(sys.argv[1])\n\
                  for p in m.metadata_props:\n    \
                      if p.key == 'pedcast.description': p.value = sys.argv[2]\n\
                  onnx.save(m, sys.argv[1] + '.tmp')\n\
                  os.replace(sys.argv[1] + '.tmp', sys.argv[1])\n";
    let out = std::process::Command::new(root().join(".venv/bin/python")).args(["-c", script]).arg(file).arg(description).output().expect("python runs");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
}

fn catalog(server: &impl Serves) -> Value {
    serde_json::from_str(&get(&server.url("/v1/models")).1).unwrap()
}

fn version(catalog: &Value, model: &str) -> String {
    catalog["models"].as_array().unwrap().iter().find(|m| m["name"] == model).unwrap()["version"].as_str().unwrap().to_string()
}

fn sighup(server: &Server) {
    unsafe { libc::kill(server.pid(), libc::SIGHUP) };
}

fn admin_reload(server: &impl Serves, key: Option<&str>) -> (u16, Value) {
    let mut req = client().post(server.url("/v1/admin/reload"));
    if let Some(key) = key {
        req = req.bearer_auth(key);
    }
    let resp = req.send().unwrap();
    (resp.status().as_u16(), resp.json().unwrap())
}

#[test]
fn a_changed_file_goes_into_service_on_sighup_without_a_failed_request() {
    reload_under_load(&[], sighup);
}

#[test]
fn a_changed_file_goes_into_service_through_the_admin_route_without_a_failed_request() {
    reload_under_load(&["--admin-routes"], |server| {
        let (status, body) = admin_reload(server, None);
        assert_eq!(status, 200, "{body}");
        assert_schema(&body, "ReloadStatus");
        // The route answers once the new set is in service.
        assert_eq!(body["loaded"].as_array().map(Vec::len), Some(1), "{body}");
    });
}

/// 4 clients send scenes to `linear` while its file is replaced and `trigger` reloads: none fails, and the
/// answers come from the old and then the new version.
fn reload_under_load(flags: &[&str], trigger: impl Fn(&Server)) {
    let dir = models_dir();
    let server = Server::start_with_models(dir.path(), flags);
    let before = version(&catalog(&server), "linear");
    let conv_before = version(&catalog(&server), "conv");
    let mut scene = synth(12, 6, 1, 2.5);
    scene["model"] = json!("linear");
    let (stop, sent, failed) = (AtomicBool::new(false), AtomicUsize::new(0), AtomicUsize::new(0));
    let versions_seen = std::sync::Mutex::new(std::collections::BTreeSet::new());
    let url = server.url("/v1/predict");
    std::thread::scope(|s| {
        for _ in 0..4 {
            s.spawn(|| {
                let http = client();
                while !stop.load(Ordering::Relaxed) {
                    let resp = http.post(&url).body(scene.to_string()).send();
                    sent.fetch_add(1, Ordering::Relaxed);
                    match resp {
                        Ok(r) if r.status() == 200 => {
                            let v: Value = r.json().unwrap();
                            versions_seen.lock().unwrap().insert(v["model_version"].as_str().unwrap().to_string());
                        }
                        _ => {
                            failed.fetch_add(1, Ordering::Relaxed);
                        }
                    }
                }
            });
        }
        std::thread::sleep(Duration::from_millis(500));
        change_description(&dir.path().join("linear.onnx"), "linear, re-exported");
        trigger(&server);
        wait_for("the new linear in service", Duration::from_secs(30), || version(&catalog(&server), "linear") != before);
        std::thread::sleep(Duration::from_millis(500));
        stop.store(true, Ordering::Relaxed);
    });
    let after = catalog(&server);
    let now = version(&after, "linear");
    eprintln!(
        "{} requests across the reload, {} failed; versions answered: {:?}",
        sent.load(Ordering::Relaxed),
        failed.load(Ordering::Relaxed),
        versions_seen.lock().unwrap()
    );
    assert_eq!(failed.load(Ordering::Relaxed), 0);
    assert_eq!(*versions_seen.lock().unwrap(), [before.clone(), now.clone()].into_iter().collect());
    assert_eq!(after["last_reload"]["ok"], json!(true), "{after}");
    assert_eq!(after["last_reload"]["loaded"], json!([format!("linear@{now}")]));
    assert_eq!(after["last_reload"]["kept"], json!(1));
    // The unchanged file kept its loaded model; the process survived SIGHUP.
    assert_eq!(version(&after, "conv"), conv_before);
    assert_schema(&after, "ModelList");
}

/// The metric families `src/metrics.rs` names (its `pub const … = "pedcast_…"`).
fn metric_families() -> Vec<String> {
    let source = std::fs::read_to_string(root().join("src/metrics.rs")).unwrap();
    let families: Vec<String> = source
        .lines()
        .filter(|l| l.starts_with("pub const ") && l.contains(": &str = \"pedcast_"))
        .map(|l| l.split('"').nth(1).expect("a quoted name").to_string())
        .collect();
    assert!(families.len() > 30, "the families of src/metrics.rs: {families:?}");
    families
}

/// A fresh replica's /metrics has a series of every family, and one per loaded model of every per-model family
/// (a dashboard or an alert on a rate sees them from the start, at 0); a model a reload adds gets its own at once.
#[test]
fn every_metric_family_has_a_series_from_the_start_and_a_model_a_reload_adds_has_its_own() {
    let dir = models_dir();
    let server = Server::start_with_models(dir.path(), &[]);
    let (_, text, _) = get(&server.url("/metrics"));
    let samples: Vec<&str> = text.lines().filter(|l| !l.starts_with('#')).collect();
    let per_model = ["pedcast_requests_total", "pedcast_inference_seconds", "pedcast_online_"];
    for family in metric_families() {
        assert!(samples.iter().any(|l| l.starts_with(family.as_str())), "no series of {family} on a fresh server:\n{text}");
        if per_model.iter().any(|p| family.starts_with(p)) {
            for model in ["linear", "conv"] {
                let label = format!("model=\"{model}\"");
                assert!(samples.iter().any(|l| l.starts_with(family.as_str()) && l.contains(&label)), "no series of {family} for {model}:\n{text}");
            }
        }
    }
    std::fs::copy(root().join("models/lstm.onnx"), dir.path().join("lstm.onnx")).unwrap();
    sighup(&server);
    wait_for("the reload", Duration::from_secs(30), || catalog(&server)["last_reload"]["ok"] == json!(true));
    assert_eq!(metric(&server, "pedcast_online_scored_total{model=\"lstm\"}"), 0.0);
    assert_eq!(metric(&server, "pedcast_online_unscored_total{model=\"lstm\",reason=\"vanished\"}"), 0.0);
}

#[test]
fn a_broken_file_leaves_the_models_in_service_and_says_why() {
    let dir = models_dir();
    let server = Server::start_with_models(dir.path(), &[]);
    std::fs::write(dir.path().join("broken.onnx"), b"not a model").unwrap();
    sighup(&server);
    wait_for("the failed reload reported", Duration::from_secs(30), || catalog(&server)["last_reload"]["ok"] == json!(false));
    let after = catalog(&server);
    assert!(after["last_reload"]["error"].as_str().unwrap().contains("broken.onnx"), "{after}");
    assert_eq!(after["models"].as_array().unwrap().len(), 2);
    assert_schema(&after, "ModelList");
    let mut scene = synth(3, 1, 1, 2.5);
    scene["model"] = json!("linear");
    assert_eq!(post_json(&server.url("/v1/predict"), &scene).0, 200);
    assert_eq!(metric(&server, "pedcast_model_reload_failed"), 1.0);
    // Fixed: the next reload goes through.
    std::fs::remove_file(dir.path().join("broken.onnx")).unwrap();
    sighup(&server);
    wait_for("the next reload through", Duration::from_secs(30), || catalog(&server)["last_reload"]["ok"] == json!(true));
    assert_eq!(metric(&server, "pedcast_model_reload_failed"), 0.0);
    assert_eq!(metric(&server, "pedcast_model_reloads_total{result=\"failed\"}"), 1.0);
}

#[test]
fn a_failed_admin_reload_answers_409_naming_the_file_and_grpc_lists_it() {
    let dir = models_dir();
    let server = Server::start_with_models(dir.path(), &["--admin-routes"]);
    std::fs::write(dir.path().join("broken.onnx"), b"not a model").unwrap();
    let (status, body) = admin_reload(&server, None);
    assert_error(status, &body, 409, "models_not_reloaded");
    assert!(body["error"]["message"].as_str().unwrap().contains("broken.onnx"), "{body}");
    assert_eq!(catalog(&server)["models"].as_array().unwrap().len(), 2);
    assert_eq!(metric(&server, "pedcast_model_reload_failed"), 1.0);

    let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
    let listed = rt.block_on(async {
        let mut grpc = pedcast::grpc::pb::predictor_client::PredictorClient::connect(server.grpc.clone()).await.unwrap();
        grpc.list_models(pedcast::grpc::pb::ListModelsRequest {}).await.unwrap().into_inner()
    });
    let last = listed.last_reload.expect("ListModels carries last_reload");
    assert!(!last.ok && last.error.contains("broken.onnx"), "{last:?}");
    assert_eq!(listed.models.len(), 2);

    std::fs::remove_file(dir.path().join("broken.onnx")).unwrap();
    let (status, body) = admin_reload(&server, None);
    assert_eq!((status, body["ok"].clone()), (200, json!(true)), "{body}");
    assert_eq!(metric(&server, "pedcast_model_reload_failed"), 0.0);
}

#[test]
fn a_watched_folder_reloads_when_a_file_changes() {
    let dir = models_dir();
    let server = Server::start_with_models(dir.path(), &["--watch-models-s", "0.2"]);
    let before = version(&catalog(&server), "linear");
    change_description(&dir.path().join("linear.onnx"), "linear, watched");
    wait_for("the watched change in service", Duration::from_secs(30), || version(&catalog(&server), "linear") != before);
    let after = catalog(&server);
    assert_eq!(after["last_reload"]["ok"], json!(true), "{after}");
    assert_eq!(after["last_reload"]["kept"], json!(1));
    // A new file is picked up too, and one that goes away is removed.
    std::fs::copy(root().join("models/si-pvi-conv.onnx"), dir.path().join("si-pvi-conv.onnx")).unwrap();
    wait_for("the new file in service", Duration::from_secs(30), || catalog(&server)["models"].as_array().unwrap().len() == 3);
    std::fs::remove_file(dir.path().join("conv.onnx")).unwrap();
    wait_for("the removed file out of service", Duration::from_secs(30), || catalog(&server)["last_reload"]["removed"] == json!(["conv"]));
    assert_eq!(catalog(&server)["models"].as_array().unwrap().len(), 2);
}

/// The tests that need no process boundary: `make check` runs these (`cargo test ... in_process::`).
mod in_process {
    use super::*;

    #[test]
    fn name_at_version_pins_the_file_that_answers() {
        let dir = models_dir();
        let server = Local::start_with_models(dir.path(), &[]);
        let v = version(&catalog(&server), "linear");
        let mut scene = synth(3, 1, 1, 2.5);
        scene["model"] = json!(format!("linear@{}", &v[..6]));
        let (status, body) = post_json(&server.url("/v1/predict"), &scene);
        assert_eq!(status, 200, "{body}");
        assert_eq!((body["model"].as_str(), body["model_version"].as_str()), (Some("linear"), Some(v.as_str())));
        scene["model"] = json!("linear@0000");
        let (status, body) = post_json(&server.url("/v1/predict"), &scene);
        assert_error(status, &body, 404, "model_version_not_loaded");
        assert!(body["error"]["message"].as_str().unwrap().contains(&format!("linear@{v}")), "{body}");
        scene["model"] = json!("linear@ab");
        assert_error(post_json(&server.url("/v1/predict"), &scene).0, &post_json(&server.url("/v1/predict"), &scene).1, 404, "model_version_not_loaded");
    }

    #[test]
    fn the_admin_route_is_off_unless_enabled_and_behind_the_api_keys() {
        let dir = models_dir();
        let server = Local::start_with_models(dir.path(), &[]);
        let (status, body) = admin_reload(&server, None);
        assert_error(status, &body, 404, "route_not_found");
        drop(server);

        let keys = dir.path().join("keys");
        std::fs::write(&keys, "k-admin\n").unwrap();
        let server = Local::start_with_models(dir.path(), &["--admin-routes", "--api-keys-file", keys.to_str().unwrap()]);
        let (status, body) = admin_reload(&server, None);
        assert_error(status, &body, 401, "api_key_missing");
        let (status, body) = admin_reload(&server, Some("k-other"));
        assert_error(status, &body, 401, "api_key_unknown");
        let (status, body) = admin_reload(&server, Some("k-admin"));
        assert_eq!(status, 200, "{body}");
        assert_eq!((body["ok"].clone(), body["kept"].clone(), body["loaded"].clone()), (json!(true), json!(2), json!([])));
    }
}
