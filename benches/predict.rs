//! The in-process path against raw ONNX Runtime, per shipped model, for the typical (12 pedestrians, 6
//! vehicles) and crowded (150, 40) example scenes with 20 samples:
//!
//! - `raw_ort`: `Engine::run` on tensors prepared once (what ONNX Runtime alone costs for the scene);
//! - `raw_ort_b{B}`: the same scene B times in one run (B = 4 and 16 for the typical scene, 2 and 4 for the
//!   crowded one), per run: divided by B, what a scene costs when batched;
//! - `in_process`: JSON body → parse → validate → noise → `Model::run` → forecast → JSON bytes, as a request
//!   goes through the service minus the socket.
//!
//!     cargo bench --bench predict            (scripts/bench/results.sh runs it and tabulates the two)

use std::hint::black_box;
use std::time::Duration;

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};
use pedcast::engine::models::{self as model, RuntimeOptions};
use pedcast::engine::ModelInput;
use pedcast::predict::batch::{Packed, SceneInput};
use pedcast::predict::{Predictor, PredictorConfig};
use pedcast::scene::PredictRequest;
use pedcast::validate::{validate, Limits};
use pedcast::wire::json;

fn bench(c: &mut Criterion) {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let registry = model::load(&RuntimeOptions {
        models_dir: root.join("models"),
        ort_lib: None,
        pool_size: 1,
        parallel_threads: 1,
        default_model: None,
        default_joint_model: None,
        crowd_model: None,
        crowd_above: pedcast::engine::registry::CROWD_ABOVE_PEDESTRIANS,
        skip_invalid_models: false,
    })
    .expect("models load (run scripts/fetch-ort.sh first)");
    let models: Vec<String> = match std::env::var("PEDCAST_BENCH_MODELS") {
        Ok(list) => list.split(',').map(str::to_string).collect(),
        Err(_) => registry.models().map(|m| m.info().name.clone()).collect(),
    };
    let predictor = Predictor::new(registry, PredictorConfig { concurrency: 1, ..PredictorConfig::default() });
    for name in ["typical", "crowded"] {
        let body = std::fs::read(root.join(format!("examples/{name}.json"))).expect("example scene");
        let mut group = c.benchmark_group(name);
        group.measurement_time(Duration::from_secs(4)).sample_size(30).warm_up_time(Duration::from_secs(1));
        for model in &models {
            let m = predictor.registry().get(model).unwrap_or_else(|| panic!("no model {model}")).clone();
            let mut req: PredictRequest = json::parse(&body).unwrap();
            req.model = Some(model.clone());
            req.seed = Some(7);
            req.num_samples = Some(20);
            let body = serde_json::to_vec(&req).unwrap();
            let t = validate(&req, &Limits::default()).unwrap();
            let noise = pedcast::sampling::noise(7, 20, t.n(), m.info().noise_dim, m.info().scene_noise_dim);
            let mask = vec![1.0f32; t.n()];
            group.bench_function(BenchmarkId::new("raw_ort", model), |b| {
                b.iter(|| {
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
                    black_box(m.run(&x).unwrap())
                })
            });
            let batch_sizes: &[usize] = if name == "typical" { &[4, 16] } else { &[2, 4] };
            for &b in batch_sizes {
                let scene = SceneInput { n: t.n(), m: t.m(), ped_obs: &t.ped_obs, veh_obs: &t.veh_obs, veh_mask: &t.veh_mask, noise: &noise, plans: None };
                let packed = Packed::new(&vec![scene; b], 20, m.info().noise_dim);
                group.bench_function(BenchmarkId::new(format!("raw_ort_b{b}"), model), |bench| bench.iter(|| black_box(m.run(&packed.input()).unwrap())));
            }
            group.bench_function(BenchmarkId::new("in_process", model), |b| {
                b.iter(|| {
                    let req: PredictRequest = json::parse(black_box(&body)).unwrap();
                    let forecast = predictor.predict_blocking(&req).unwrap();
                    black_box(json::forecast(&forecast))
                })
            });
        }
        group.finish();
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
