//! For fixed tensors and noise (and plans, for a model that reads them), `ort` in Rust and onnxruntime in Python
//! give the same `pred` (≤ 1e-5 m), for every shipped model. Python runs from `.venv` (make test creates it from
//! training/requirements.txt). A file given its neighbours (contract v1.3) gets them from the engine's grid search
//! in Rust and from the reference rule in Python (`pedcast_train.neighbour_input`), so the two are held to each
//! other too.

use crate::common;

use std::process::Command;

use common::*;
use pedcast::engine::{ModelInput, OwnedPlans};
use pedcast::validate::{validate, Limits};

/// One Python process for every case (a process is half a second of numpy's and onnxruntime's imports): each
/// folder named on the command line holds a case's tensors and meta.json, and gets its pred.f32.
const PY: &str = r#"
import json, sys
import numpy as np, onnxruntime as ort
sys.path.insert(0, sys.argv[1])
from pedcast_train.neighbour_input import feeds_with_neighbours
opts = ort.SessionOptions()
opts.intra_op_num_threads = 1
sessions = {}
for d in sys.argv[2:]:
    meta = json.load(open(f"{d}/meta.json"))
    feeds = {k: np.fromfile(f"{d}/{k}.f32", dtype="<f4").reshape(v) for k, v in meta["shapes"].items()}
    if meta["model"] not in sessions:
        sessions[meta["model"]] = ort.InferenceSession(meta["model"], opts, providers=["CPUExecutionProvider"])
    sess = sessions[meta["model"]]
    sess.run(["pred"], feeds_with_neighbours(sess, feeds))[0].astype("<f4").tofile(f"{d}/pred.f32")
"#;

fn python() -> std::path::PathBuf {
    let py = root().join(".venv/bin/python");
    assert!(py.is_file(), "{} is missing: run `make test` (it creates .venv from training/requirements.txt)", py.display());
    py
}

fn write_f32(path: &std::path::Path, v: &[f32]) {
    std::fs::write(path, v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>()).unwrap();
}

#[test]
fn rust_ort_and_python_onnxruntime_agree_on_every_model() {
    let registry = load_shipped(1);
    // One realistic scene from the validation layer (B = 1) and one padded two-scene batch (B = 2).
    let scene: pedcast::scene::PredictRequest = serde_json::from_value(synth(9, 4, 21, 10.0)).unwrap();
    let t = validate(&scene, &Limits::default()).unwrap();
    // Every case's tensors in a folder of its own, and the Rust answer to compare with Python's.
    let cases = tempfile::tempdir().unwrap();
    let mut want = Vec::new();
    for model in registry.models() {
        let k = model.info().noise_dim;
        let (n, m) = (t.n(), t.m());
        let b1 = (1, n, m, 7, t.ped_obs.clone(), vec![1.0; n], t.veh_obs.clone(), t.veh_mask.clone(), pedcast::sampling::noise(3, 7, n, k, 0));
        let (b, n2, m2, s2) = (2, 4, 2, 3);
        let pos = pedcast::sampling::noise(5, b, n2, 8 * 2, 0);
        let ped_obs: Vec<f32> = pos.iter().enumerate().map(|(i, v)| v * 0.05 + ((i / 2) % 8) as f32 * 0.5).collect();
        let mut ped_mask = vec![1.0; b * n2];
        ped_mask[7] = 0.0; // one padded pedestrian in the second scene
        let veh_obs: Vec<f32> = pedcast::sampling::noise(6, b, m2, 16, 0).iter().map(|v| v * 5.0).collect();
        let mut veh_mask = vec![1.0; b * m2 * 8];
        veh_mask[..3].fill(0.0);
        let b2 = (b, n2, m2, s2, ped_obs, ped_mask, veh_obs, veh_mask, pedcast::sampling::noise(8, b * s2, n2, k, 0));
        for (b, n, m, s, ped_obs, ped_mask, veh_obs, veh_mask, noise) in [b1, b2] {
            // A model that reads plans gets every vehicle's plan but the last one's, the first with a gap.
            let plans = model.info().uses_plans.then(|| {
                let veh_future: Vec<f32> = pedcast::sampling::noise(9, b, m, 24, 0).iter().map(|v| v * 5.0).collect();
                let mut veh_future_mask = vec![1.0; b * m * 12];
                veh_future_mask[5..8].fill(0.0);
                veh_future_mask[(b * m - 1) * 12..].fill(0.0);
                OwnedPlans { veh_future, veh_future_mask }
            });
            let input = ModelInput {
                b,
                n,
                m,
                s,
                ped_obs: &ped_obs,
                ped_mask: &ped_mask,
                veh_obs: &veh_obs,
                veh_mask: &veh_mask,
                noise: &noise,
                plans: plans.as_ref().map(OwnedPlans::as_input),
            };
            let rust = model.run(&input).expect("rust inference");
            let dir = cases.path().join(format!("{}-b{b}", model.info().name));
            std::fs::create_dir(&dir).unwrap();
            for (name, v) in [("ped_obs", &ped_obs), ("ped_mask", &ped_mask), ("veh_obs", &veh_obs), ("veh_mask", &veh_mask), ("noise", &noise)] {
                write_f32(&dir.join(format!("{name}.f32")), v);
            }
            let mut shapes =
                serde_json::json!({"ped_obs": [b, n, 8, 2], "ped_mask": [b, n], "veh_obs": [b, m, 8, 2], "veh_mask": [b, m, 8], "noise": [b, s, n, k]});
            if let Some(plans) = &plans {
                write_f32(&dir.join("veh_future.f32"), &plans.veh_future);
                write_f32(&dir.join("veh_future_mask.f32"), &plans.veh_future_mask);
                shapes["veh_future"] = serde_json::json!([b, m, 12, 2]);
                shapes["veh_future_mask"] = serde_json::json!([b, m, 12]);
            }
            let meta = serde_json::json!({"model": root().join("models").join(format!("{}.onnx", model.info().name)), "shapes": shapes});
            std::fs::write(dir.join("meta.json"), meta.to_string()).unwrap();
            want.push((model.info().name.clone(), dir, rust));
        }
    }
    let out = Command::new(python()).args(["-c", PY]).arg(root().join("training")).args(want.iter().map(|(_, dir, _)| dir)).output().expect("python runs");
    assert!(out.status.success(), "python failed: {}", String::from_utf8_lossy(&out.stderr));
    let mut checked = 0;
    for (name, dir, rust) in &want {
        let bytes = std::fs::read(dir.join("pred.f32")).unwrap();
        let py: Vec<f32> = bytes.chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().unwrap())).collect();
        assert_eq!(py.len(), rust.len(), "{name}");
        let worst = rust.iter().zip(&py).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
        assert!(worst <= 1e-5, "{name}: Rust and Python differ by {worst} m");
        checked += 1;
    }
    assert_eq!(checked, 2 * shipped_models().len());
}
