//! The offline commands: `predict` answers what the API answers, `synth` writes valid scenes, and `eval`
//! agrees with the training evaluator (training/pedcast_train/evaluate.py) on data written here.

use crate::common;

use std::fmt::Write as _;
use std::path::Path;
use std::process::Command;

use common::*;
use serde_json::{json, Value};

fn pedcast(args: &[&str]) -> (i32, String, String) {
    let mut cmd = Command::new(bin());
    cmd.args(args).current_dir(root());
    if args[0] != "synth" {
        cmd.arg("--ort-lib").arg(ort_lib());
    }
    let out = cmd.output().expect("run pedcast");
    (out.status.code().unwrap_or(-1), String::from_utf8_lossy(&out.stdout).into(), String::from_utf8_lossy(&out.stderr).into())
}

#[test]
fn offline_predict_prints_what_the_api_answers() {
    // The commands are what is under test; the server they are held to needs no process of its own.
    let server = shared_shipped();
    for model in shipped_models() {
        let (code, out, err) = pedcast(&["predict", "examples/typical.json", "--seed", "9", "--model", &model]);
        assert_eq!(code, 0, "{err}");
        let mut scene: Value = serde_json::from_str(&std::fs::read_to_string(root().join("examples/typical.json")).unwrap()).unwrap();
        scene["seed"] = json!(9);
        scene["model"] = json!(model);
        let api = client().post(server.url("/v1/predict")).body(scene.to_string()).send().unwrap();
        assert_eq!(api.status(), 200);
        // the API's bytes and a newline (README, "Try it")
        assert_eq!(out, api.text().unwrap() + "\n", "{model}");
        // only the model asked for is loaded
        assert_eq!(err.matches("loaded model").count(), 1, "{model}: {err}");
    }
    // without --model, the one the server makes the default, and the crowd model crowds go to (and nothing else)
    let (code, out, err) = pedcast(&["predict", "examples/typical.json", "--seed", "9"]);
    assert_eq!(code, 0, "{err}");
    let (_, models, _) = get(&server.url("/v1/models"));
    let models = serde_json::from_str::<Value>(&models).unwrap();
    assert_eq!(serde_json::from_str::<Value>(&out).unwrap()["model"], models["default"]);
    assert_eq!(err.matches("loaded model").count(), 2, "{err}");
    let (code, crowd, err) = pedcast(&["predict", "examples/crowded.json", "--seed", "9"]);
    assert_eq!(code, 0, "{err}");
    let mut crowded: Value = serde_json::from_str(&std::fs::read_to_string(root().join("examples/crowded.json")).unwrap()).unwrap();
    crowded["seed"] = json!(9);
    let api = client().post(server.url("/v1/predict")).body(crowded.to_string()).send().unwrap();
    assert!(crowd == api.text().unwrap() + "\n", "the crowded example: offline and the API differ");
    assert_eq!(serde_json::from_str::<Value>(&crowd).unwrap()["model"], models["crowd"]["model"]);
    // --pretty: the same value, indented
    let (code, pretty, _) = pedcast(&["predict", "examples/typical.json", "--seed", "9", "--pretty"]);
    assert_eq!(code, 0);
    assert_eq!(serde_json::from_str::<Value>(&pretty).unwrap(), serde_json::from_str::<Value>(&out).unwrap());
    // an unknown model is the API's unknown_model, naming the loaded ones
    let (code, _, err) = pedcast(&["predict", "examples/typical.json", "--model", "nope"]);
    assert_eq!(code, 1);
    let last: Value = serde_json::from_str(err.lines().last().unwrap_or_default()).unwrap();
    assert_eq!(last["error"]["code"], "unknown_model", "{last}");
    // errors come out as the API's error JSON, on stderr, with a failing exit status
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("bad.json");
    std::fs::write(&bad, r#"{"frames": [{"t": 0, "agents": []}]}"#).unwrap();
    let (code, _, err) = pedcast(&["predict", bad.to_str().unwrap()]);
    assert_eq!(code, 1);
    // logs go to stderr too; the error is its last line
    let last = err.lines().last().unwrap_or_default();
    assert_error(422, &serde_json::from_str(last).unwrap(), 422, "insufficient_history");
}

#[test]
fn synth_writes_reproducible_scenes_at_any_rate() {
    let (code, a, _) = pedcast(&["synth", "--pedestrians", "7", "--vehicles", "2", "--seed", "4", "--hz", "10"]);
    assert_eq!(code, 0);
    let (_, b, _) = pedcast(&["synth", "--pedestrians", "7", "--vehicles", "2", "--seed", "4", "--hz", "10"]);
    assert_eq!(a, b);
    let scene: Value = serde_json::from_str(&a).unwrap();
    assert_schema(&scene, "PredictRequest");
    let frames = scene["frames"].as_array().unwrap();
    assert_eq!(frames.len(), 29);
    assert!(frames.iter().all(|f| f["agents"].as_array().unwrap().len() == 9));
}

/// Smooth walks at 10 Hz: pedestrian i enters at frame 15·i and walks 120 frames on a gentle curve; two vehicles
/// cross. Written as DUT CSV, and (every 4th frame, frame numbers ×10/4) as ETH/UCY text.
fn write_data(dir: &Path) {
    let mut dut = String::from("frame_id,agent_id,x,y,type_id\n");
    let mut eth = String::new();
    for f in 0..300i64 {
        for i in 0..8i64 {
            let start = 15 * i;
            if f < start || f >= start + 120 {
                continue;
            }
            let s = (f - start) as f64 * 0.1;
            let (x, y) = (i as f64 * 2.0 + 1.2 * s, (0.3 * s + i as f64).sin() * 1.5 + i as f64);
            writeln!(dut, "{f},{i},{x:.4},{y:.4},0").unwrap();
            if f % 4 == 0 {
                writeln!(eth, "{}\t{}.0\t{x:.4}\t{y:.4}", f / 4 * 10, i + 1).unwrap();
            }
        }
        for j in 0..2i64 {
            if (40 * j..40 * j + 90).contains(&f) {
                let s = (f - 40 * j) as f64 * 0.1;
                writeln!(dut, "{f},{},{:.4},{:.4},1", 100 + j, 5.0 + 3.0 * j as f64, -20.0 + 6.0 * s).unwrap();
            }
        }
    }
    std::fs::create_dir_all(dir.join("dut")).unwrap();
    std::fs::write(dir.join("dut/intersection_07.txt"), &dut).unwrap();
    std::fs::write(dir.join("dut/intersection_01.txt"), &dut).unwrap(); // a train clip, not scored
    std::fs::create_dir_all(dir.join("eth-ucy/eth/test")).unwrap();
    std::fs::write(dir.join("eth-ucy/eth/test/biwi_eth.txt"), &eth).unwrap();
}

fn python_eval(root_dir: &Path, model: &str, data: &str, part: &str) -> Value {
    let py = root().join(".venv/bin/python");
    assert!(py.is_file(), "{} is missing: run `make test`", py.display());
    let out = Command::new(py)
        .args(["-m", "pedcast_train.evaluate", "--modes", "6", "--onnx"])
        .arg(root().join(format!("models/{model}.onnx")))
        .args(["--data", data, "--part", part, "--root"])
        .arg(root_dir)
        .current_dir(root().join("training"))
        .output()
        .expect("python evaluator runs");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    serde_json::from_slice(out.stdout.rsplit(|&b| b == b'\n').find(|l| !l.is_empty()).unwrap()).unwrap()
}

#[test]
fn eval_agrees_with_the_training_evaluator() {
    let dir = tempfile::tempdir().unwrap();
    write_data(dir.path());
    let d = dir.path().to_str().unwrap();
    for (format, data, files, py_data, part) in [
        ("dut", format!("{d}/dut"), "intersection_07,intersection_10,roundabout_02", "dut", "val"),
        ("eth-ucy", format!("{d}/eth-ucy/eth/test"), "", "eth-ucy/eth", "test"),
    ] {
        let mut args = vec!["eval", "--format", format, "--data", &data, "--model", "linear", "--modes", "6"];
        if !files.is_empty() {
            args.extend(["--files", files]);
        }
        let (code, out, err) = pedcast(&args);
        assert_eq!(code, 0, "{err}");
        let rust: Value = serde_json::from_str(&out).unwrap();
        let py = python_eval(dir.path(), "linear", py_data, part);
        assert_eq!(rust["pedestrians"], py["pedestrians"], "{format}: rust {rust} python {py}");
        assert!(rust["pedestrians"].as_u64().unwrap() > 50, "{rust}");
        for key in ["ade", "fde"] {
            let (a, b) = (rust[key].as_f64().unwrap(), py[key].as_f64().unwrap());
            assert!(b > 0.01, "{format} {key}: the data must not be trivially linear ({b})");
            assert!((a - b).abs() <= 0.01 * b, "{format} {key}: rust {a} vs python {b}");
        }
        // a pedestrian on either side of the 2 m line by rounding at most
        let n = rust["pedestrians"].as_f64().unwrap();
        let (a, b) = (rust["miss_rate"].as_f64().unwrap(), py["miss_rate"].as_f64().unwrap());
        assert!((a - b).abs() * n <= 1.0, "{format} miss_rate: rust {a} vs python {b}");
        assert!(rust["kde_nll"].as_f64().is_some(), "{rust}");
        // linear is deterministic: every step is degenerate and scores the floor, in both
        assert_eq!((rust["kde_nll"].as_f64(), rust["kde_degenerate_rate"].as_f64()), (py["kde_nll"].as_f64(), py["kde_degenerate_rate"].as_f64()), "{format}");
        // the same points near the same vehicles, but for a point on a 1 m or 0.5 m line by rounding (answers are
        // rounded to 0.1 mm, Python's are float32); the DUT data must have some within 1 m, ETH/UCY has no vehicles
        for key in ["vehicle_proximity_rate", "vehicle_proximity_rate_05"] {
            let (a, b) = (rust[key].as_f64().unwrap(), py[key].as_f64().unwrap());
            // (the DUT data gives 0.0023, i.e. a point near is ~4% of the rate: one point may flip)
            assert!((a - b).abs() <= 0.05 * b, "{format} {key}: rust {a} vs python {b}");
        }
        assert_eq!(py["vehicle_proximity_rate"].as_f64().unwrap() > 0.0, format == "dut", "{format}: {py}");
        // The samples as joint worlds: the per-scene minimum, and pedestrians within 1 m of each other (the same
        // pairs but for one on the 1 m line by rounding; people walk side by side, so the truth has some).
        for key in ["ade_scene_min", "fde_scene_min"] {
            let (a, b) = (rust[key].as_f64().unwrap(), py[key].as_f64().unwrap());
            assert!((a - b).abs() <= 0.01 * b, "{format} {key}: rust {a} vs python {b}");
        }
        for key in ["collision_rate", "collision_rate_true", "overlap_rate", "overlap_rate_true"] {
            let (a, b) = (rust[key].as_f64().unwrap(), py[key].as_f64().unwrap());
            assert!((a - b).abs() <= 0.02 * b.max(0.01), "{format} {key}: rust {a} vs python {b}");
        }
        assert!(py["collision_rate_true"].as_f64().unwrap() > 0.0, "{format}: {py}");
        // Conflicts against the vehicles' true futures as plans: the same cases, outcomes and predictions (linear's
        // are 0 or 1), but for points on the footprint's edge by rounding: this data walks and drives on a 0.4 m
        // grid, and a pedestrian 1.4 m beside a car's centre line is exactly on its grown edge (0.9 + 0.5 m).
        if format == "dut" {
            let (ours, theirs) = (&rust["conflicts"], &py["conflicts"]);
            assert_eq!(ours["cases"], theirs["cases"], "rust {ours} python {theirs}");
            assert!(ours["cases"].as_u64().unwrap() > 50 && theirs["observed_rate"].as_f64().unwrap() > 0.0, "{theirs}");
            // the training evaluator scores the raw shares; the service's report, its answers and those shares
            let raw = &ours["raw"];
            for (a, key) in [(&ours["observed_rate"], "observed_rate"), (&raw["mean_predicted"], "mean_predicted"), (&raw["brier"], "brier")] {
                let (a, b) = (a.as_f64().unwrap(), theirs[key].as_f64().unwrap());
                assert!((a - b).abs() <= 0.05, "conflicts {key}: rust {a} vs python {b}");
            }
        }
        // The modes (one for a deterministic model: its sample, probability 1), scored alike.
        let modes = &rust["modes"];
        for (ours, theirs) in [("min_ade", "modes_min_ade"), ("min_fde", "modes_min_fde"), ("brier_min_fde", "modes_brier_min_fde")] {
            let (a, b) = (modes[ours].as_f64().unwrap(), py[theirs].as_f64().unwrap());
            assert!((a - b).abs() <= 0.01 * b, "{format} {ours}: rust {a} vs python {b}");
        }
        let (a, b) = (modes["miss_rate"].as_f64().unwrap(), py["modes_missed"].as_f64().unwrap());
        assert!((a - b).abs() * n <= 1.0, "{format} modes miss rate: rust {a} vs python {b}");
        assert_eq!(modes["modes_per_pedestrian"], json!(1.0), "{format}");
        // Its reliability diagram: every mode in the top bin, each the closest, nothing elsewhere.
        let bins = modes["calibration"][0]["bins"].as_array().unwrap();
        assert_eq!(bins.len(), 10, "{modes}");
        let count = rust["pedestrians"].as_u64().unwrap();
        assert_eq!(bins[9], json!({"modes": count, "probability_sum": count as f64, "closest": count}), "{format}");
        assert!(bins[..9].iter().all(|b| b["modes"] == json!(0)), "{format}: {bins:?}");
    }
}

#[test]
fn a_port_in_use_stops_the_start_before_the_models_load() {
    let taken = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = taken.local_addr().unwrap().to_string();
    for (flag, other) in [("--http-addr", "--grpc-addr"), ("--grpc-addr", "--http-addr")] {
        let started = std::time::Instant::now();
        // The models would load only after 60 s: an answer within seconds comes from before the loading.
        let (code, _, err) =
            pedcast(&["serve", flag, &addr, other, "127.0.0.1:0", "--debug-load-delay-ms", "60000", "--models-dir", root().join("models").to_str().unwrap()]);
        assert_eq!(code, 2, "{err}");
        assert!(started.elapsed() < std::time::Duration::from_secs(10), "{:?}", started.elapsed());
        assert!(err.contains(&format!("cannot listen on {addr} ({flag})")), "{err}");
        assert!(!err.contains("loaded model"), "{err}");
    }
}

/// The section of docs/configuration.md that holds the flags table (the README held it before issue 42).
fn configuration_table() -> String {
    let page = std::fs::read_to_string(root().join("docs/configuration.md")).expect("docs/configuration.md");
    let section = page.split("\n## Flags and environment variables\n").nth(1).and_then(|s| s.split("\n## ").next());
    section.expect("a section \"Flags and environment variables\" in docs/configuration.md").to_string()
}

/// The Configuration table (docs/configuration.md) gives each flag's default as the code has it: `pedcast serve`'s own
/// arguments (clap's), against the table's default cell, read as a number where it is one ("4 MiB" is 4194304,
/// "131,072" is 131072; a remark in parentheses is dropped) or as text. Rows naming several flags give one default
/// for all, or one each, comma-separated, in the same order.
#[test]
fn the_readme_configuration_table_gives_the_codes_defaults() {
    use clap::CommandFactory;
    let section = configuration_table();
    let mut documented = std::collections::HashMap::new();
    for row in section.lines().filter(|l| l.starts_with("| `--")) {
        let cells: Vec<&str> = row.split(" | ").collect();
        let flags: Vec<&str> = cells[0].split('`').filter(|f| f.starts_with("--")).collect();
        let mut defaults: Vec<&str> = if flags.len() > 1 { cells[1].split(", ").collect() } else { vec![cells[1]] };
        if defaults.len() == 1 {
            defaults = vec![defaults[0]; flags.len()];
        }
        assert_eq!(flags.len(), defaults.len(), "row {row}: one default for all its flags, or one per flag");
        for (flag, default) in flags.into_iter().zip(defaults) {
            documented.insert(flag.to_string(), default.to_string());
        }
    }
    let canonical = |text: &str| -> String {
        let text = text.split(" (").next().unwrap().replace('`', "");
        let text = text.trim();
        let (number, unit) = text.split_once(' ').unwrap_or((text, ""));
        let scale = match unit {
            "KiB" => 1024.0,
            "MiB" => 1024.0 * 1024.0,
            _ => 1.0,
        };
        match number.replace(',', "").parse::<f64>() {
            Ok(n) if unit.is_empty() || scale > 1.0 => format!("{}", n * scale),
            _ => text.to_string(),
        }
    };
    let cli = pedcast::config::Cli::command();
    let serve = cli.find_subcommand("serve").expect("a serve command");
    let mut compared = 0;
    let mut wrong = Vec::new();
    for arg in serve.get_arguments() {
        let (Some(long), [default]) = (arg.get_long(), arg.get_default_values()) else { continue };
        // A switch's default is off, which the table says in words; a hidden flag is for tests, not the table.
        if !arg.get_action().takes_values() || arg.is_hide_set() {
            continue;
        }
        let flag = format!("--{long}");
        let code = canonical(&default.to_string_lossy());
        match documented.get(&flag) {
            Some(doc) if canonical(doc) == code => compared += 1,
            Some(doc) => wrong.push(format!("{flag}: the code says {code}, docs/configuration.md {doc:?}")),
            None => wrong.push(format!("{flag}: not in the table")),
        }
    }
    assert!(compared > 30, "only {compared} defaults compared");
    assert!(wrong.is_empty(), "the defaults of docs/configuration.md disagree with the code:\n{}", wrong.join("\n"));
}

#[test]
fn every_serve_flag_is_in_the_readme_configuration_table() {
    let out = Command::new(bin()).args(["serve", "--help"]).output().expect("run pedcast");
    let help = String::from_utf8_lossy(&out.stdout);
    let section = configuration_table();
    let flags: Vec<&str> = help
        .split_whitespace()
        .filter(|w| w.starts_with("--") && w.len() > 2)
        .map(|w| w.trim_end_matches([',', '.', ')']).split('=').next().unwrap_or(w))
        .filter(|f| !["--help", "--version"].contains(f))
        .collect();
    assert!(flags.len() > 30, "too few flags found in the help: {flags:?}");
    let missing: Vec<&&str> = flags.iter().filter(|f| !section.contains(&format!("`{f}`"))).collect();
    assert!(missing.is_empty(), "flags of `pedcast serve --help` missing from the table of docs/configuration.md: {missing:?}");
}

/// src/engine/heap.rs: where the kernel gives transparent huge pages to memory that asks (`[madvise]`), the server
/// restarts itself once with glibc's huge-page tunable added; PEDCAST_NO_HUGE_PAGES, a huge-page tunable set by
/// the operator and other kernel modes leave the process as started. (Read from the server's own log line:
/// glibc rewrites the start-up copy of GLIBC_TUNABLES that /proc/PID/environ shows.)
#[test]
fn the_server_asks_for_huge_pages_unless_told_not_to() {
    let heap_line =
        |server: &Server| -> String { server.log_lines().into_iter().find(|l| l.contains("heap: blocks over 4 MiB")).expect("the heap policy is logged") };
    let mode = std::fs::read_to_string("/sys/kernel/mm/transparent_hugepage/enabled").unwrap_or_default();
    let asks = mode.contains("[madvise]") && cfg!(target_env = "gnu");
    let server = Server::start(&[]);
    let line = heap_line(&server);
    assert!(line.contains(&format!("huge_pages={asks}")), "THP mode {mode:?}: {line}");
    // The re-executed server is the process that was started (its PID) and it serves.
    assert_eq!(post_json(&server.url("/v1/predict"), &synth(3, 1, 1, 2.5)).0, 200);
    drop(server);
    let line = heap_line(&Server::start_with_env(&[], &[("PEDCAST_NO_HUGE_PAGES", "1")]));
    assert!(line.contains("huge_pages=false"), "{line}");
    let line = heap_line(&Server::start_with_env(&[], &[("GLIBC_TUNABLES", "glibc.malloc.arena_max=4")]));
    let want = if asks { "glibc.malloc.arena_max=4:glibc.malloc.hugetlb=1" } else { "glibc.malloc.arena_max=4" };
    assert!(line.contains(&format!("glibc_tunables={want}")), "{line}");
    let line = heap_line(&Server::start_with_env(&[], &[("GLIBC_TUNABLES", "glibc.malloc.hugetlb=0")]));
    assert!(line.contains("huge_pages=false") && line.contains("glibc_tunables=glibc.malloc.hugetlb=0"), "{line}");
}
