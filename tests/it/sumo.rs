//! SUMO as a pedcast client (issue 29): `clients/sumo/bridge.py` simulates the four-arm crossing of `clients/sumo/`
//! through libsumo at 0.1 s steps and streams every step's pedestrians and vehicles into one Session, a forecast
//! every 0.4 s, against a server started here; then it asks the session's online scores. Needs Debian's `sumo`
//! and `.venv-sumo` (`make test` installs the one and creates the other: `make venv-sumo`).

use crate::common;

use std::ops::RangeInclusive;
use std::path::PathBuf;
use std::process::Command;
use std::time::Instant;

use common::*;
use serde_json::Value;

/// The bridge's flags (TARGET: the server's gRPC address): the command of clients/sumo/README.md, with a seed and JSON
/// output to read (tests/it/readme.rs holds that page to them).
pub const BRIDGE_FLAGS: &[&str] = &["--target", "TARGET", "--seconds", "60", "--seed", "1", "--json"];

fn python() -> PathBuf {
    let py = root().join(".venv-sumo/bin/python");
    assert!(py.is_file(), "{} is missing: run `make venv-sumo` (make test does; it needs Debian's sumo and python3-venv)", py.display());
    py
}

#[test]
fn sumo_crossing_streams_60_simulated_seconds_and_gets_online_scores() {
    // In this test's process: the bridge is a process of its own, the server needs none (docs/development.md, "Tests").
    let server = shared();
    let target = server.grpc.trim_start_matches("http://").to_string();
    let started = Instant::now();
    let out = Command::new(python())
        .arg(root().join("clients/sumo/bridge.py"))
        .args(BRIDGE_FLAGS.iter().map(|f| if *f == "TARGET" { target.as_str() } else { f }))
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
    // the crossing is as busy as its flows make it (`Expected`, from clients/sumo's files)
    let want = Expected::of(&Scenario::read(), s["warmup_s"].as_f64().expect("warmup_s"), s["simulated_s"].as_f64().unwrap());
    eprintln!("expected from the scenario: {want:?}");
    let (peds_mean, peds_max) = (s["pedestrians_mean"].as_f64().unwrap(), s["pedestrians_max"].as_f64().unwrap());
    assert!(want.pedestrians.contains(&peds_mean) && want.pedestrians.contains(&peds_max) && peds_mean <= peds_max, "{want:?}: {s}");
    let (vehs_mean, vehs_max) = (s["vehicles_mean"].as_f64().unwrap(), s["vehicles_max"].as_f64().unwrap());
    assert!(want.vehicles.contains(&vehs_mean) && want.vehicles.contains(&vehs_max) && vehs_mean <= vehs_max, "{want:?}: {s}");

    // online scores of the session's one model: 60 s leave 55.2 s of forecasts whose horizon SUMO covered
    let scores = s["scores"].as_array().expect("scores");
    assert_eq!(scores.len(), 1, "{s}");
    let m = &scores[0];
    assert_eq!(m["model"], s["model"], "{s}");
    let scored = m["scored"].as_f64().unwrap();
    assert!(scored >= want.scored_at_least, "{scored} scored, {want:?}: {s}");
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

/// What clients/sumo's files say of the crossing: the flows' arrival rates (`period="exp(rate)"`: Poisson arrivals,
/// `rate` a second), the arms' length (crossing.nod.xml) and the cars' top speed (crossing.rou.xml).
#[derive(Debug, Clone)]
struct Scenario {
    /// Pedestrians a second over every personFlow.
    walkers_per_s: f64,
    /// Cars a second over every flow.
    cars_per_s: f64,
    arm_m: f64,
    car_max_speed: f64,
}

/// SUMO's default pedestrian walks at 1.39 m/s times a speed factor of mean 1 and deviation 0.1; 1.3 times it is
/// above all but a few in a million.
const FASTEST_WALK_M_S: f64 = 1.39 * 1.3;
/// The centre junction and its crossings take at most this much of each arm's length from a route.
const JUNCTION_M: f64 = 15.0;
/// The bridge's forecasts, their horizon and the history a forecast needs (2.8 s: the first ones warm up).
const FORECAST_EVERY_S: f64 = 0.4;
const HORIZON_S: f64 = 4.8;
const HISTORY_S: f64 = 2.8;

impl Scenario {
    fn read() -> Scenario {
        let text = |f: &str| std::fs::read_to_string(root().join("clients/sumo").join(f)).unwrap_or_else(|e| panic!("clients/sumo/{f}: {e}"));
        Scenario::parse(&text("crossing.rou.xml"), &text("crossing.nod.xml"))
    }

    fn parse(routes: &str, nodes: &str) -> Scenario {
        let attr = |line: &str, name: &str| -> Option<String> {
            let from = line.find(&format!(" {name}=\""))? + name.len() + 3;
            Some(line[from..from + line[from..].find('"')?].to_string())
        };
        let rate = |line: &str| -> f64 {
            let period = attr(line, "period").unwrap_or_else(|| panic!("no period: {line}"));
            let rate = period.strip_prefix("exp(").and_then(|p| p.strip_suffix(')')).unwrap_or_else(|| panic!("not Poisson arrivals: {line}"));
            rate.parse().unwrap_or_else(|e| panic!("{e}: {line}"))
        };
        let lines: Vec<&str> = routes.lines().map(str::trim).collect();
        let walkers_per_s = lines.iter().filter(|l| l.starts_with("<personFlow ")).map(|l| rate(l)).sum();
        let cars_per_s = lines.iter().filter(|l| l.starts_with("<flow ")).map(|l| rate(l)).sum();
        let car_max_speed =
            lines.iter().find(|l| l.starts_with("<vType ")).and_then(|l| attr(l, "maxSpeed")).expect("the cars' vType and maxSpeed").parse().unwrap();
        let node = |id: &str| -> (f64, f64) {
            let line = nodes.lines().map(str::trim).find(|l| l.starts_with(&format!("<node id=\"{id}\""))).unwrap_or_else(|| panic!("node {id}"));
            (attr(line, "x").unwrap().parse().unwrap(), attr(line, "y").unwrap().parse().unwrap())
        };
        let centre = node("C");
        let arm_m = ["N", "E", "S", "W"].iter().map(|a| node(a)).map(|(x, y)| (x - centre.0).hypot(y - centre.1)).fold(f64::INFINITY, f64::min);
        Scenario { walkers_per_s, cars_per_s, arm_m, car_max_speed }
    }
}

/// What a run of the bridge must show on `Scenario`, by Little's law (agents present = arrival rate × time each
/// stays): every route is an arm in and another out, so a pedestrian stays at least `2 (arm − JUNCTION_M)` at
/// `FASTEST_WALK_M_S` and a car as long at its top speed (waits at the lights only add), and after `warmup_s`
/// every pedestrian who left within `min(warmup_s, shortest stay)` is still there. Bounds are half and twice the
/// expectation (a Poisson count of ~70 is within a few of it), and the upper one is the departures of the whole run.
#[derive(Debug)]
struct Expected {
    pedestrians: RangeInclusive<f64>,
    vehicles: RangeInclusive<f64>,
    scored_at_least: f64,
}

impl Expected {
    fn of(scenario: &Scenario, warmup_s: f64, streamed_s: f64) -> Expected {
        let route_m = 2.0 * (scenario.arm_m - JUNCTION_M);
        let walk_s = route_m / FASTEST_WALK_M_S;
        let pedestrians_at_least = scenario.walkers_per_s * walk_s.min(warmup_s);
        let vehicles_at_least = scenario.cars_per_s * (route_m / scenario.car_max_speed).min(warmup_s);
        let total_s = warmup_s + streamed_s;
        // a forecast is scored once the 4.8 s after it are streamed, unless its pedestrian left meanwhile
        let covered_forecasts = ((streamed_s - HISTORY_S - HORIZON_S) / FORECAST_EVERY_S).floor();
        let stay_share = 1.0 - HORIZON_S / walk_s;
        Expected {
            pedestrians: 0.5 * pedestrians_at_least..=2.0 * scenario.walkers_per_s * total_s,
            vehicles: 0.5 * vehicles_at_least..=2.0 * scenario.cars_per_s * total_s,
            scored_at_least: 0.5 * covered_forecasts * pedestrians_at_least * stay_share,
        }
    }
}

#[test]
fn the_expected_counts_follow_the_scenario_files() {
    let shipped = Scenario::read();
    assert!((shipped.walkers_per_s - 12.0 * 0.062).abs() < 1e-9 && (shipped.cars_per_s - 12.0 * 0.038).abs() < 1e-9, "{shipped:?}");
    assert_eq!((shipped.arm_m, shipped.car_max_speed), (100.0, 13.89));
    let busy = Expected::of(&shipped, 120.0, 60.0);
    // 0.744 walkers a second, staying at least 170 m / 1.81 m/s = 94 s: at least 70 at once, half of it is the bound
    assert!((busy.pedestrians.start() - 0.5 * 0.744 * 170.0 / FASTEST_WALK_M_S).abs() < 1e-9, "{busy:?}");
    // a quarter of the walkers, a quarter of the bound; no warm-up, no one there yet
    let quiet = Scenario { walkers_per_s: shipped.walkers_per_s / 4.0, ..shipped.clone() };
    assert!((Expected::of(&quiet, 120.0, 60.0).pedestrians.start() * 4.0 - busy.pedestrians.start()).abs() < 1e-9);
    assert_eq!(*Expected::of(&shipped, 0.0, 60.0).pedestrians.start(), 0.0);
}
