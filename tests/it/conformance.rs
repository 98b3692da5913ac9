//! The server against the openapi.yaml it serves, by schemathesis (`--checks all`, plus the check of
//! tests/conformance/hooks.py): generated requests, valid and invalid, for every operation, starting from the spec's
//! request examples, with every answer held to the documented statuses, schemas, headers and content types.
//! schemathesis runs from `.venv-conformance` (make test creates it from tests/conformance/requirements.txt).
//! `PEDCAST_SCHEMATHESIS_EXAMPLES` and `PEDCAST_SCHEMATHESIS_SEED` run it longer or on other cases.

use crate::common;

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use base64::Engine as _;
use serde_json::Value;

use common::{root, shared, Local};

/// Cases per operation and phase: the whole test binary stays within about a minute on the 2-core machine
/// (docs/development.md, "Fuzzing and conformance", has the measured time).
const MAX_EXAMPLES: u32 = 150;
/// Fixed, so that a failure in CI is the same failure on a laptop; PEDCAST_SCHEMATHESIS_SEED explores others.
const SEED: u64 = 1;
/// Far above a normal run: only a hung server or a runaway schemathesis gets here.
const WALL_LIMIT: Duration = Duration::from_secs(300);

fn schemathesis_bin() -> PathBuf {
    let bin = root().join(".venv-conformance/bin/schemathesis");
    assert!(bin.is_file(), "{} is missing: run `make test` (it creates .venv-conformance from tests/conformance/requirements.txt)", bin.display());
    bin
}

fn env_or<T: std::str::FromStr>(name: &str, default: T) -> T {
    std::env::var(name).ok().and_then(|v| v.parse().ok()).unwrap_or(default)
}

struct Run {
    success: bool,
    output: String,
    /// The HAR log of every request and answer.
    har: Value,
}

/// `schemathesis run LOCATION` with the project's configuration and hooks, in a scratch folder (it may write a
/// report and caches into the current directory), with `extra` arguments.
fn schemathesis(location: &str, extra: &[&str]) -> Run {
    let dir = tempfile::tempdir().expect("tempdir");
    let conf = root().join("tests/conformance");
    let mut child = Command::new(schemathesis_bin())
        .arg("--config-file")
        .arg(conf.join("schemathesis.toml"))
        .args(["run", location, "--checks", "all", "--no-color", "--generation-database", "none", "--report", "har", "--report-har-path"])
        .arg(dir.path().join("run.har"))
        .args(extra)
        .env("SCHEMATHESIS_HOOKS", conf.join("hooks.py"))
        .current_dir(dir.path())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn schemathesis");
    let started = Instant::now();
    let status = loop {
        if let Some(status) = child.try_wait().expect("try_wait") {
            break status;
        }
        if started.elapsed() > WALL_LIMIT {
            let _ = child.kill();
            panic!("schemathesis ran past {WALL_LIMIT:?}");
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    let out = child.wait_with_output().expect("schemathesis output");
    let output = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    let har = std::fs::read(dir.path().join("run.har")).ok().and_then(|b| serde_json::from_slice(&b).ok()).unwrap_or(Value::Null);
    Run { success: status.success(), output, har }
}

/// The answers of the HAR log to `POST path` with status 200, parsed.
fn ok_answers(har: &Value, path: &str) -> Vec<Value> {
    let entries = har["log"]["entries"].as_array().map(Vec::as_slice).unwrap_or_default();
    entries
        .iter()
        .filter(|e| e["request"]["method"] == "POST" && e["request"]["url"].as_str().is_some_and(|u| u.ends_with(path)) && e["response"]["status"] == 200)
        .filter_map(|e| {
            let content = &e["response"]["content"];
            let text = content["text"].as_str()?;
            let bytes = if content["encoding"] == "base64" { base64::engine::general_purpose::STANDARD.decode(text).ok()? } else { text.as_bytes().to_vec() };
            serde_json::from_slice(&bytes).ok()
        })
        .collect()
}

/// `openapi.yaml` with `from` replaced by `to` (once, and it must be there), written to `dir`.
fn altered_spec(dir: &Path, from: &str, to: &str) -> String {
    let spec = std::fs::read_to_string(root().join("openapi.yaml")).expect("openapi.yaml");
    assert_eq!(spec.matches(from).count(), 1, "{from:?} is not in openapi.yaml once");
    let path = dir.join("openapi.yaml");
    std::fs::write(&path, spec.replacen(from, to, 1)).expect("write");
    path.to_str().expect("utf-8 path").to_string()
}

// In-process, yet outside an `in_process` module: the first run takes about 80 s here beside the other tests (`cargo
// test`'s --report-time), most of the 2 minutes `make check` has (docs/development.md, "Tests"). `make test` runs both.

#[test]
fn the_server_conforms_to_the_spec_it_serves() {
    let server = Local::start(&["--admin-routes"]);
    let examples = env_or("PEDCAST_SCHEMATHESIS_EXAMPLES", MAX_EXAMPLES).to_string();
    let seed = env_or("PEDCAST_SCHEMATHESIS_SEED", SEED).to_string();
    let started = Instant::now();
    let run = schemathesis(&server.url("/openapi.yaml"), &["--max-examples", &examples, "--seed", &seed]);
    eprintln!("schemathesis: {} cases per operation, seed {seed}, {:.1} s", examples, started.elapsed().as_secs_f64());
    assert!(run.success, "schemathesis found disagreements between the server and openapi.yaml:\n{}", run.output);
    assert!(run.output.contains("No issues found"), "{}", run.output);

    // The success path was explored, not only refusals: forecasts with pedestrians, alone and in batches.
    let forecasts = ok_answers(&run.har, "/v1/predict").into_iter().filter(|f| f["pedestrians"].as_array().is_some_and(|p| !p.is_empty())).count();
    let in_batches: usize = ok_answers(&run.har, "/v1/predict/batch")
        .iter()
        .flat_map(|b| b["results"].as_array().cloned().unwrap_or_default())
        .filter(|r| r["pedestrians"].as_array().is_some_and(|p| !p.is_empty()))
        .count();
    eprintln!("schemathesis: {forecasts} single forecasts and {in_batches} forecasts in batches with pedestrians");
    assert!(forecasts >= 10 && in_batches >= 5, "too few forecasts: {forecasts} single, {in_batches} in batches\n{}", run.output);
}

/// The run above can fail: a spec that promises what the server does not do fails it, both through schemathesis's
/// own checks and through hooks.py's.
#[test]
fn a_spec_that_disagrees_with_the_server_fails_the_run() {
    let server = shared();
    let dir = tempfile::tempdir().expect("tempdir");

    // A response schema the forecasts break: at most 1 sample, while the examples ask for 2 and 4.
    let lying = altered_spec(
        dir.path(),
        "        num_samples: { type: integer, minimum: 1, maximum: 100 }\n",
        "        num_samples: { type: integer, minimum: 1, maximum: 1 }\n",
    );
    let run = schemathesis(&lying, &["--url", &server.base, "--phases", "examples", "--include-path", "/v1/predict"]);
    assert!(!run.success, "a Forecast schema the answers break passed:\n{}", run.output);
    assert!(run.output.contains("Response violates schema"), "{}", run.output);

    // A request schema that no longer states the coordinate range: a valid request is then refused with a rule the
    // schema should state, which only hooks.py tells from the scene rules it cannot state.
    let unbounded = altered_spec(dir.path(), "x: { type: number, minimum: -100000, maximum: 100000,", "x: { type: number,");
    let run = schemathesis(
        &unbounded,
        &["--url", &server.base, "--phases", "coverage,fuzzing", "--include-path", "/v1/predict", "--max-examples", "100", "--seed", "1"],
    );
    assert!(!run.success, "a request schema without the coordinate range passed:\n{}", run.output);
    assert!(run.output.contains("coordinate_out_of_range, a rule the schema states"), "{}", run.output);
}
