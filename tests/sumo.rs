//! SUMO as a pedcast client (issue 29): `clients/sumo/bridge.py` simulates the four-arm crossing of `clients/sumo/`
//! through libsumo at 0.1 s steps and streams every step's pedestrians and vehicles into one Session, a forecast
//! every 0.4 s, against a server started here; then it asks the session's online scores. Needs Debian's `sumo`
//! and `.venv-sumo` (`make test` installs the one and creates the other: `make venv-sumo`).

mod common;

use std::path::PathBuf;
use std::process::Command;
use std::time::Instant;

use common::*;
use serde_json::Value;

fn python() -> PathBuf {
    let py = root().join(".venv-sumo/bin/python");
    assert!(py.is_file(), "{} is missing: run `make venv-sumo` (make test does; it needs Debian's sumo and python3-venv)", py.display());
    py
}

#[test]
fn sumo_crossing_streams_60_simulated_seconds_and_gets_online_scores() {
    // In this test's process: the bridge is a process of its own, the server needs none (README, "Tests").
    let server = Local::start(&[]);
    let target = server.grpc.trim_start_matches("http://").to_string();
    let started = Instant::now();
    let out = Command::new(python())
        .arg(root().join("clients/sumo/bridge.py"))
        .args(["--target", &target, "--seconds", "60", "--seed", "1", "--json"])
        .output()
        .expect("run clients/sumo/bridge.py");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&out.stderr));
    let s: Value = serde_json::from_str(stdout.trim()).unwrap_or_else(|e| panic!("{e}: {stdout}"));
    eprintln!("bridge: {:.1} s wall: {s}", started.elapsed().as_secs_f64());

    // 60 simulated seconds at 0.1 s, a forecast every 4th step
    assert!((s["simulated_s"].as_f64().unwrap() - 60.0).abs() < 1e-6, "{s}");
    assert_eq!(s["ticks"].as_u64(), Some(600), "{s}");
    assert_eq!(s["forecasts_asked"].as_u64(), Some(150), "{s}");
    // the scene's first frame is at 0.1 s: the 7 forecasts at 0.4 .. 2.8 s hold less than 2.8 s and warm up, every
    // other one is answered
    assert_eq!(s["errors"].as_u64(), Some(0), "{s}");
    assert_eq!((s["forecasts"].as_u64(), s["warming_up"].as_u64()), (Some(143), Some(7)), "{s}");
    assert_eq!(s["resumes"].as_u64(), Some(0), "{s}");
    for k in ["ticks_per_s", "latency_ms_p50", "latency_ms_p99"] {
        assert!(s[k].as_f64().is_some_and(|v| v > 0.0 && v.is_finite()), "{k}: {s}");
    }
    assert!(s["latency_ms_p50"].as_f64() <= s["latency_ms_p99"].as_f64(), "{s}");
    // the crossing is busy: the warm-up filled it
    assert!(s["pedestrians_mean"].as_f64().unwrap() >= 30.0 && s["pedestrians_max"].as_u64().unwrap() >= 40, "{s}");
    assert!(s["vehicles_max"].as_u64().unwrap() >= 5, "{s}");

    // online scores of the session's one model: 60 s leave 55.2 s of forecasts whose horizon SUMO covered
    let scores = s["scores"].as_array().expect("scores");
    assert_eq!(scores.len(), 1, "{s}");
    let m = &scores[0];
    assert_eq!(m["model"], s["model"], "{s}");
    assert!(m["scored"].as_u64().unwrap() > 1000, "{s}");
    for k in ["min_ade", "min_fde", "mean_ade"] {
        let v = m[k].as_f64().unwrap();
        assert!(v.is_finite() && v > 0.0 && v < 10.0, "{k}: {s}");
    }
    assert!(m["min_ade"].as_f64() <= m["mean_ade"].as_f64(), "{s}");
    assert!(m["min_ade"].as_f64() <= m["min_fde"].as_f64(), "{s}");
    for k in ["miss_rate", "coverage_90"] {
        assert!(m[k].as_f64().is_some_and(|v| (0.0..=1.0).contains(&v)), "{k}: {s}");
    }
    // walkers leave the crossing at the arms' ends: their last forecasts cannot be scored
    let unscored = m["unscored"].as_object().expect("unscored by reason");
    assert!(unscored.get("vanished").and_then(Value::as_u64).is_some_and(|n| n > 0), "{s}");
    // the forecasts of the last 4.8 s wait for frames that never come
    assert!(s["pending"].as_u64().unwrap() > 0, "{s}");
}
