//! A scene's contract tensors as an Open Inference Protocol (KServe V2) JSON infer body, for the V2 benchmark
//! (scripts/bench/v2.sh): the tensors pedcast's own validation makes of the scene (resampled, centred; B = 1,
//! M ≥ 1) and the noise its seed gives, as `POST /v2/models/<model>/infer` takes them.
//!
//!     cargo run --example v2_body -- ../shared/bench/scenes/typical.json 24 > body.json
//!
//! The second argument is K, the model's noise dimension (24 for si-pvi-conv; `GET /v2/models/<model>`).

use pedcast::validate::{self, Limits};
use serde::Serialize;

#[derive(Serialize)]
struct Tensor {
    name: &'static str,
    shape: Vec<usize>,
    datatype: &'static str,
    data: Vec<f32>,
}

#[derive(Serialize)]
struct Body {
    inputs: Vec<Tensor>,
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let path = args.next().ok_or("usage: v2_body SCENE.json [K [SCENE_NOISE_DIM]]")?;
    let k: usize = args.next().map_or(Ok(24), |k| k.parse())?;
    let shared: usize = args.next().map_or(Ok(0), |k| k.parse())?;
    let scene: pedcast::scene::PredictRequest = pedcast::wire::json::parse(&std::fs::read(&path)?).map_err(|e| e.to_string())?;
    let t = validate::validate(&scene, &Limits::DEFAULT).map_err(|e| e.to_string())?;
    let (n, m, s) = (t.n(), t.m(), t.num_samples as usize);
    let noise = pedcast::sampling::noise(scene.seed.unwrap_or(0), s, n, k, shared);
    let tensor = |name: &'static str, shape: Vec<usize>, data: Vec<f32>| Tensor { name, shape, datatype: "FP32", data };
    let body = Body {
        inputs: vec![
            tensor("ped_obs", vec![1, n, 8, 2], t.ped_obs.clone()),
            tensor("ped_mask", vec![1, n], vec![1.0; n]),
            tensor("veh_obs", vec![1, m, 8, 2], t.veh_obs.clone()),
            tensor("veh_mask", vec![1, m, 8], t.veh_mask.clone()),
            tensor("noise", vec![1, s, n, k], noise),
        ],
    };
    // f32 as f32 (the shortest text that reads back as the same f32), not widened to f64 as a serde_json::Value would
    let body = serde_json::to_string(&body)?;
    println!("{body}");
    Ok(())
}
