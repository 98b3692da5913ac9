//! The ways a scene can run, on the real models and ONNX Runtime: in one padded batch with others, its answer is
//! what it is alone within the contract's tolerance (1e-4 m, models/README.md) plus the 0.1 mm rounding of
//! answers, for every shipped model, and a server with batching on batches concurrent requests and answers each as
//! a server with batching off does; on a model's parallel session (all cores, for a large scene), it is the same
//! bits as on one thread.

use crate::common;

use std::time::Duration;

use common::*;
use pedcast::engine::batching::{cpu_features, BatchingTable};
use pedcast::engine::onnx::ORT_VERSION;
use pedcast::engine::ModelInput;
use pedcast::predict::exactness;
use pedcast::predict::{Predictor, PredictorConfig};
use pedcast::scene::{Forecast, PredictRequest};
use pedcast::validate::{validate, Limits};
use serde_json::Value;

/// The contract's 1e-4 m for padding and extra scenes, plus one 0.1 mm rounding step of the answer.
const TOLERANCE_M: f64 = 2e-4;

fn largest_difference(a: &Forecast, b: &Forecast) -> f64 {
    assert_eq!(a.pedestrians.len(), b.pedestrians.len());
    let mut worst = 0.0f64;
    for (pa, pb) in a.pedestrians.iter().zip(&b.pedestrians) {
        assert_eq!(pa.id, pb.id);
        let tracks = pa.samples.iter().zip(&pb.samples).chain([(&pa.mean, &pb.mean)]);
        for (sa, sb) in tracks {
            for (xa, xb) in sa.iter().zip(sb) {
                worst = worst.max((xa[0] - xb[0]).abs()).max((xa[1] - xb[1]).abs());
            }
        }
    }
    worst
}

fn request(peds: usize, vehicles: usize, seed: u64, model: &str) -> PredictRequest {
    let mut req: PredictRequest = serde_json::from_value(synth(peds, vehicles, seed, 2.5)).expect("a scene");
    req.model = Some(model.to_string());
    req.seed = Some(seed);
    req
}

#[test]
fn every_model_answers_a_padded_batch_as_it_answers_each_scene_alone() {
    let registry = load_shipped(1);
    let predictor = Predictor::new(registry, PredictorConfig::default());
    for name in shipped_models() {
        // scenes of different sizes, one without vehicles: every kind of padding
        let reqs = [request(12, 6, 1, &name), request(3, 0, 2, &name), request(20, 2, 3, &name), request(1, 1, 4, &name)];
        let batched = predictor.predict_blocking_batched(&reqs);
        let mut worst = 0.0f64;
        for (got, req) in batched.iter().zip(&reqs) {
            let got = got.as_ref().unwrap_or_else(|e| panic!("{name}: {e}"));
            let alone = predictor.predict_blocking(req).unwrap();
            assert_eq!((got.seed, got.pedestrians.len()), (alone.seed, alone.pedestrians.len()));
            worst = worst.max(largest_difference(got, &alone));
        }
        println!("{name}: largest difference batched vs alone {worst:.2e} m");
        assert!(worst <= TOLERANCE_M, "{name}: batched answers differ by {worst} m");
    }
}

/// models/batching.json, which the server's default batching follows, says for every shipped file what the grid
/// measures on it (`pedcast batching --write models/batching.json` rewrites it), and the registry reads it. On a CPU
/// the file has no table for, the grid's bits are the measuring CPU's to vouch for: what this machine checks then
/// is that nothing is batched by default, and the comparison is a counted skip (`common::skip`). The next test runs
/// the same check on a table this machine writes itself, so that it runs everywhere.
#[test]
fn the_batching_table_is_what_the_grid_measures_on_the_shipped_files() {
    if let Err(why) = check_batching_table(&root().join("models")) {
        skip("execution::the_batching_table_is_what_the_grid_measures_on_the_shipped_files", &why);
    }
}

/// `pedcast batching --write` on a folder of two models writes a table the registry then follows, entry for entry;
/// the same table said to be of another CPU batches nothing, and the check reports that it could not compare.
#[test]
fn a_batching_table_written_here_is_what_the_grid_measures_and_one_of_another_cpu_is_a_skip() {
    let dir = tempfile::tempdir().expect("tempdir");
    for model in ["linear", "si-pvi-conv"] {
        std::os::unix::fs::symlink(root().join(format!("models/{model}.onnx")), dir.path().join(format!("{model}.onnx"))).expect("link a model");
    }
    let table_path = dir.path().join(pedcast::engine::batching::FILE);
    let out = std::process::Command::new(bin())
        .args(["batching", "--models-dir"])
        .arg(dir.path())
        .arg("--ort-lib")
        .arg(ort_lib())
        .arg("--write")
        .arg(&table_path)
        .output()
        .expect("run pedcast batching");
    assert!(out.status.success(), "pedcast batching: {}", String::from_utf8_lossy(&out.stderr));
    check_batching_table(dir.path()).expect("a table measured here is compared entry for entry");

    let mut foreign = BatchingTable::read(dir.path()).expect("the table just written");
    foreign.cpu = format!("{} (another kind)", foreign.cpu);
    foreign.models.values_mut().for_each(|entry| entry.exact = true);
    std::fs::write(&table_path, serde_json::to_string(&foreign).unwrap()).expect("rewrite the table");
    let why = check_batching_table(dir.path()).expect_err("a table of another CPU cannot be compared here");
    assert!(why.contains("(another kind)") && why.contains(&cpu_features()), "{why}");
}

/// Holds the table of the models folder `dir` to the grid run again on its files; `Err(why)` where the table is of
/// another kind of CPU, after checking that the registry then batches nothing by default.
fn check_batching_table(dir: &std::path::Path) -> Result<(), String> {
    let table = BatchingTable::read(dir).unwrap_or_else(|| panic!("{}/batching.json", dir.display()));
    assert_eq!(table.onnxruntime, ORT_VERSION, "measured with another ONNX Runtime: rerun pedcast batching --write models/batching.json");
    assert_eq!(table.grid, exactness::GRID);
    let registry = load_models(dir, 1);
    let infos: Vec<_> = registry.models().map(|m| m.info().clone()).collect();
    if table.cpu != cpu_features() {
        for info in &infos {
            assert!(!info.batch_exact, "{}: batched by default on a CPU the table was not measured on", info.name);
        }
        return Err(format!(
            "{}/batching.json is for `{}`, this CPU is `{}`: no model is batched by default here, and the grid is not compared",
            dir.display(),
            table.cpu,
            cpu_features()
        ));
    }
    let predictor = Predictor::new(registry, PredictorConfig::default());
    assert_eq!(table.models.keys().collect::<Vec<_>>(), {
        let mut n: Vec<_> = infos.iter().map(|i| &i.name).collect();
        n.sort();
        n
    });
    for info in &infos {
        let entry = &table.models[&info.name];
        assert_eq!(entry.version, info.version, "{}: the table is for another file", info.name);
        let measured = predictor.batching_exactness(&info.name).unwrap();
        println!("{}: exact {} (largest difference {:.2e} m)", info.name, measured.exact, measured.largest_difference_m);
        assert_eq!((measured.exact, measured.largest_difference_m), (entry.exact, entry.largest_difference_m), "{}", info.name);
        assert_eq!(info.batch_exact, entry.exact, "{}: the registry did not take the table's word", info.name);
    }
    Ok(())
}

/// Forecasts of `reqs` sent all at once from as many threads.
fn concurrently(server: &Server, reqs: &[Value]) -> Vec<Value> {
    let url = server.url("/v1/predict");
    std::thread::scope(|s| {
        let handles: Vec<_> = reqs
            .iter()
            .map(|req| {
                let url = &url;
                s.spawn(move || {
                    let (status, body) = post_json(url, req);
                    assert_eq!(status, 200, "{body}");
                    body
                })
            })
            .collect();
        handles.into_iter().map(|h| h.join().expect("a client thread")).collect()
    })
}

#[test]
fn a_server_with_batching_on_batches_concurrent_requests_and_answers_as_without() {
    // One inference slot and the slowest model, so that requests wait while one runs and are batched.
    let batched = Server::start_shipped(&["--pool-size", "1", "--batch-max-scenes", "8"]);
    let alone = Server::start_shipped(&["--pool-size", "1"]);
    let reqs: Vec<Value> = (0..24)
        .map(|i| {
            let mut scene = synth(4 + i % 9, i % 4, 100 + i as u64, 2.5);
            scene["model"] = "social-lstm".into();
            scene["seed"] = (100 + i).into();
            scene
        })
        .collect();
    let got = concurrently(&batched, &reqs);
    let runs = metric(&batched, "pedcast_batch_scenes_count");
    let scenes = metric(&batched, "pedcast_batch_scenes_sum");
    println!("{scenes} scenes in {runs} runs");
    assert_eq!(scenes, 24.0);
    assert!(runs < scenes, "no two requests ran in one batch: {runs} runs for {scenes} scenes");
    // the unbatched server, one request at a time: every run has one scene
    let want: Vec<Value> = reqs.iter().map(|r| post_json(&alone.url("/v1/predict"), r).1).collect();
    assert_eq!(metric(&alone, "pedcast_batch_scenes_count"), 24.0);
    for (g, w) in got.iter().zip(&want) {
        let (g, w): (Forecast, Forecast) = (serde_json::from_value(g.clone()).unwrap(), serde_json::from_value(w.clone()).unwrap());
        let d = largest_difference(&g, &w);
        assert!(d <= TOLERANCE_M, "seed {}: {d} m apart", g.seed);
    }
    wait_for("the queue to empty", Duration::from_secs(5), || metric(&batched, "pedcast_queue_depth") == 0.0);
}

#[test]
fn every_model_answers_the_same_bits_on_its_parallel_session_as_on_one_thread() {
    let registry = load_shipped(2);
    let req = request(60, 12, 9, "linear");
    let t = validate(&req, &Limits::default()).unwrap();
    for m in registry.models() {
        assert_eq!(m.parallelism(), 2);
        let noise = pedcast::sampling::noise(9, 20, t.n(), m.info().noise_dim, m.info().scene_noise_dim);
        let mask = vec![1.0f32; t.n()];
        let x = ModelInput {
            b: 1,
            n: t.n(),
            m: t.m(),
            s: 20,
            ped_obs: &t.ped_obs,
            ped_mask: &mask,
            veh_obs: &t.veh_obs,
            veh_mask: &t.veh_mask,
            noise: &noise,
            plans: None,
        };
        // The first large scene is timed on both sessions (and answered by the parallel one); the next runs on the
        // faster: the same bits either way.
        let one = m.run(&x).unwrap();
        for _ in 0..2 {
            let parallel = m.run_parallel_until(&x, None).unwrap();
            assert!(one.iter().zip(&parallel).all(|(a, b)| a.to_bits() == b.to_bits()), "{}: parallel run differs", m.info().name);
        }
    }
}

/// A large scene on an idle real server: the first is timed on the parallel session and on one thread (the choice
/// is logged), later ones run on the faster; every answer is the same bytes. A pool of two: the parallel session has
/// as many threads as the pool has sessions, and a pool of one has none.
#[test]
fn a_server_times_its_first_large_scene_on_both_sessions_and_answers_the_same() {
    let server = Server::start_shipped(&["--pool-size", "2", "--parallel-min-cost", "1000", "--default-model", "si-pvi-lstm-vel"]);
    let mut scene = synth(40, 8, 5, 2.5);
    scene["seed"] = serde_json::json!(5);
    let answers: Vec<Value> = (0..3)
        .map(|_| post_json(&server.url("/v1/predict"), &scene))
        .map(|(status, body)| {
            assert_eq!(status, 200, "{body}");
            body
        })
        .collect();
    assert!(answers.iter().all(|a| a == &answers[0]), "answers differ between the sessions");
    let mut timed = Vec::new();
    wait_for("the timing log line", Duration::from_secs(5), || {
        timed.extend(server.log_lines().into_iter().filter(|l| l.contains("timed a large scene")));
        !timed.is_empty()
    });
    assert_eq!(timed.len(), 1, "timed more than once: {timed:?}");
    let line = &timed[0];
    assert!(line.contains("si-pvi-lstm-vel") && line.contains("same_answer=true") && line.contains("use_parallel="), "{line}");
}
