//! Hot reload of the models folder on SIGHUP (issue 15 part 1): a changed file goes into service without a failed
//! request, a broken one leaves the old set in service and says why, and `name@version` pins a file.

mod common;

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

fn catalog(server: &Server) -> Value {
    serde_json::from_str(&get(&server.url("/v1/models")).1).unwrap()
}

fn version(catalog: &Value, model: &str) -> String {
    catalog["models"].as_array().unwrap().iter().find(|m| m["name"] == model).unwrap()["version"].as_str().unwrap().to_string()
}

fn sighup(server: &Server) {
    unsafe { libc::kill(server.pid(), libc::SIGHUP) };
}

#[test]
fn a_changed_file_goes_into_service_on_sighup_without_a_failed_request() {
    let dir = models_dir();
    let server = Server::start_with_models(dir.path(), &[]);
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
        sighup(&server);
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
fn name_at_version_pins_the_file_that_answers() {
    let dir = models_dir();
    let server = Server::start_with_models(dir.path(), &[]);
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
