//! The contract check of a loaded graph (models/README.md): its inputs and output, and the metadata every
//! version declares, read into the `ModelInfo` the registry serves.

use ort::session::Session;
use ort::value::TensorElementType;

use crate::conflicts::{ConflictCalibration, CALIBRATION_KEY};
use crate::contract::{self, DT, OBS_LEN, PRED_LEN};
use crate::engine::ModelInfo;

pub(super) fn check_contract(session: &Session, stem: &str, version: String) -> Result<ModelInfo, String> {
    let names: Vec<&str> = session.inputs().iter().map(|i| i.name()).collect();
    let meta = session.metadata().map_err(|e| format!("cannot read metadata: {e}"))?;
    let declared = meta.custom("pedcast.contract").unwrap_or_default();
    let uses_plans = optional_flag(&meta, "pedcast.uses_plans", declared == contract::VERSION_OPTIONAL)?;
    let neighbour_input = optional_flag(&meta, "pedcast.neighbour_input", declared == contract::VERSION_OPTIONAL)?;
    let plan_inputs: &[(&str, usize)] = if uses_plans { &contract::PLAN_INPUTS } else { &[] };
    let neighbour_inputs: &[(&str, usize)] = if neighbour_input { &contract::NEIGHBOUR_INPUTS } else { &[] };
    let expected = || contract::INPUTS.iter().chain(plan_inputs).chain(neighbour_inputs);
    for &(name, rank) in expected() {
        let input = session.inputs().iter().find(|i| i.name() == name).ok_or_else(|| format!("input {name} is missing (inputs: {names:?})"))?;
        let (dtype, dtype_name) = match neighbour_inputs.iter().any(|(n, _)| *n == name) {
            true => (TensorElementType::Int64, "int64"),
            false => (TensorElementType::Float32, "float32"),
        };
        if input.dtype().tensor_type() != Some(dtype) {
            return Err(format!("input {name} is {:?}, not {dtype_name}", input.dtype()));
        }
        let shape = input.dtype().tensor_shape().map(|s| s.to_vec()).unwrap_or_default();
        if shape.len() != rank {
            return Err(format!("input {name} has rank {}, the contract says {rank}", shape.len()));
        }
        let fixed: &[(usize, i64)] = match name {
            "ped_obs" | "veh_obs" => &[(2, OBS_LEN as i64), (3, 2)],
            "veh_mask" => &[(2, OBS_LEN as i64)],
            "veh_future" => &[(2, PRED_LEN as i64), (3, 2)],
            "veh_future_mask" => &[(2, PRED_LEN as i64)],
            _ => &[],
        };
        for &(axis, size) in fixed {
            if shape[axis] != size && shape[axis] != -1 {
                return Err(format!("input {name} has size {} on axis {axis}, the contract says {size}", shape[axis]));
            }
        }
    }
    if let Some(extra) = names.iter().find(|n| !expected().any(|(i, _)| i == *n)) {
        let declare = match () {
            _ if contract::PLAN_INPUTS.iter().any(|(i, _)| i == extra) => " (a plan input needs pedcast.uses_plans \"true\", contract 1.3)",
            _ if contract::NEIGHBOUR_INPUTS.iter().any(|(i, _)| i == extra) => " (a neighbour input needs pedcast.neighbour_input \"true\", contract 1.3)",
            _ => "",
        };
        return Err(format!("input {extra} is not in the contract{declare}"));
    }
    let noise = session.inputs().iter().find(|i| i.name() == "noise").expect("checked");
    let k = noise.dtype().tensor_shape().map(|s| s[3]).unwrap_or(-1);
    if k <= 0 {
        return Err("the last axis of noise (K) must be static".into());
    }
    let pred = session.outputs().iter().find(|o| o.name() == contract::OUTPUT).ok_or("output pred is missing")?;
    let shape = pred.dtype().tensor_shape().map(|s| s.to_vec()).unwrap_or_default();
    if shape.len() != 5 || (shape[3] != PRED_LEN as i64 && shape[3] != -1) || (shape[4] != 2 && shape[4] != -1) {
        return Err(format!("output pred has shape {shape:?}, the contract says [B, S, N, {PRED_LEN}, 2]"));
    }

    let get = |key: &str| meta.custom(key).ok_or_else(|| format!("metadata {key} is missing"));
    let flag = |key: &str| match get(key)?.as_str() {
        "true" => Ok(true),
        "false" => Ok(false),
        other => Err(format!("metadata {key} is {other:?}, not true or false")),
    };
    let expect = |key: &str, want: &str| match get(key)? {
        v if v == want => Ok(()),
        v => Err(format!("metadata {key} is {v:?}, the contract says {want:?}")),
    };
    let version_declared = get("pedcast.contract")?;
    if !contract::VERSIONS.contains(&version_declared.as_str()) {
        return Err(format!("metadata pedcast.contract is {version_declared:?}, the contract says one of {:?}", contract::VERSIONS));
    }
    let v13 = version_declared == contract::VERSION_OPTIONAL;
    let v12 = version_declared == contract::VERSION_NEIGHBOURS;
    let (scene_noise_dim, joint) = scene_noise(&meta, v13 || v12 || version_declared == contract::VERSION_SCENE_NOISE, k as usize)?;
    let neighbours = neighbour_count(&meta, "pedcast.neighbours", v12, v13)?;
    let vehicle_neighbours = neighbour_count(&meta, "pedcast.vehicle_neighbours", v12, v13)?;
    if neighbour_input && neighbours == 0 && vehicle_neighbours == 0 {
        return Err("metadata pedcast.neighbour_input needs pedcast.neighbours or pedcast.vehicle_neighbours above 0 (the neighbours it is given)".into());
    }
    expect("pedcast.model", stem)?;
    expect("pedcast.obs_len", &OBS_LEN.to_string())?;
    expect("pedcast.pred_len", &PRED_LEN.to_string())?;
    let dt = get("pedcast.dt")?;
    if dt.parse::<f64>().map_or(true, |v| (v - DT).abs() > 1e-9) {
        return Err(format!("metadata pedcast.dt is {dt:?}, the contract says \"{DT}\""));
    }
    Ok(ModelInfo {
        name: stem.to_string(),
        version,
        description: get("pedcast.description")?,
        uses_vehicles: flag("pedcast.uses_vehicles")?,
        uses_social: flag("pedcast.uses_social")?,
        stochastic: flag("pedcast.stochastic")?,
        obs_len: OBS_LEN,
        pred_len: PRED_LEN,
        dt: DT,
        trained_on: get("pedcast.trained_on")?,
        noise_dim: k as usize,
        use_for: meta.custom("pedcast.use_for").filter(|v| !v.is_empty()),
        mode_temperature: match meta.custom("pedcast.mode_temperature") {
            None => 1.0,
            Some(t) => match t.parse::<f64>() {
                Ok(t) if t.is_finite() && t > 0.0 => t,
                _ => return Err(format!("metadata pedcast.mode_temperature is {t:?}, not a positive number")),
            },
        },
        mode_distance_weight: match meta.custom("pedcast.mode_distance_weight") {
            None => 0.0,
            Some(w) => match w.parse::<f64>() {
                Ok(w) if w.is_finite() && w.abs() <= 10.0 => w,
                _ => return Err(format!("metadata pedcast.mode_distance_weight is {w:?}, not a number within ±10")),
            },
        },
        conflict_calibration: meta.custom(CALIBRATION_KEY).map(|v| conflict_calibration(&v)).transpose()?,
        gaussian_scale: meta.custom(GAUSSIAN_SCALE_KEY).map(|v| gaussian_scale(&v)).transpose()?,
        checked_on_val: None, // the models folder's checks say (engine::checks)
        scene_noise_dim,
        joint,
        neighbours,
        vehicle_neighbours,
        uses_plans,
        neighbour_input,
        batch_exact: false, // the models folder's batching table says (engine::batching)
    })
}

const GAUSSIAN_SCALE_KEY: &str = "pedcast.gaussian_scale";

/// `pedcast.gaussian_scale`: a JSON array of 12 positive variance scales, one a step.
fn gaussian_scale(value: &str) -> Result<[f64; PRED_LEN], String> {
    let bad = || format!("metadata {GAUSSIAN_SCALE_KEY} is {value:?}, not a JSON array of {PRED_LEN} positive numbers");
    let scales: Vec<f64> = serde_json::from_str(value).map_err(|_| bad())?;
    let scales: [f64; PRED_LEN] = scales.try_into().map_err(|_| bad())?;
    scales.iter().all(|c| c.is_finite() && (1e-3..=1e3).contains(c)).then_some(scales).ok_or_else(bad)
}

/// `pedcast.conflict_calibration`: its JSON object, checked.
fn conflict_calibration(value: &str) -> Result<ConflictCalibration, String> {
    serde_json::from_str::<ConflictCalibration>(value).map_err(|e| format!("metadata {CALIBRATION_KEY} is not its JSON object: {e}"))?.checked()
}

/// Contract v1.2's `pedcast.neighbours` or `pedcast.vehicle_neighbours`: a whole number, 0 meaning every agent,
/// required there and optional in v1.3 (absent: 0); an earlier file has neither, and one that declares it is told
/// to say 1.2.
fn neighbour_count(meta: &ort::session::ModelMetadata<'_>, key: &str, v12: bool, v13: bool) -> Result<usize, String> {
    match (meta.custom(key), v12 || v13) {
        (None, false) => Ok(0),
        (Some(_), false) => Err(format!("metadata {key} needs pedcast.contract \"{}\"", contract::VERSION_NEIGHBOURS)),
        (None, true) if v13 => Ok(0),
        (None, true) => Err(format!("metadata {key} is missing (contract 1.2)")),
        (Some(v), true) => {
            v.parse::<usize>().ok().filter(|&k| k <= 1 << 20).ok_or_else(|| format!("metadata {key} is {v:?}, not a whole number (0: all agents)"))
        }
    }
}

/// A v1.3 optional part's key, "true" or "false" (absent: false); an earlier file that declares it is told to say
/// 1.3.
fn optional_flag(meta: &ort::session::ModelMetadata<'_>, key: &str, v13: bool) -> Result<bool, String> {
    match (meta.custom(key).as_deref(), v13) {
        (None, _) => Ok(false),
        (Some(_), false) => Err(format!("metadata {key} needs pedcast.contract \"{}\"", contract::VERSION_OPTIONAL)),
        (Some("true"), true) => Ok(true),
        (Some("false"), true) => Ok(false),
        (Some(other), true) => Err(format!("metadata {key} is {other:?}, not true or false")),
    }
}

/// Contract v1.1's `pedcast.scene_noise_dim` (0 ≤ it ≤ K) and `pedcast.joint`, both required there; a v1 file
/// has neither, and one that declares them is told to say 1.1.
fn scene_noise(meta: &ort::session::ModelMetadata<'_>, v11: bool, k: usize) -> Result<(usize, bool), String> {
    let (dim, joint) = (meta.custom("pedcast.scene_noise_dim"), meta.custom("pedcast.joint"));
    if !v11 {
        return match dim.is_some() || joint.is_some() {
            true => Err(format!("metadata pedcast.scene_noise_dim and pedcast.joint need pedcast.contract \"{}\"", contract::VERSION_SCENE_NOISE)),
            false => Ok((0, false)),
        };
    }
    let dim = dim.ok_or("metadata pedcast.scene_noise_dim is missing (contract 1.1)")?;
    let dim = dim
        .parse::<usize>()
        .ok()
        .filter(|&d| d <= k)
        .ok_or_else(|| format!("metadata pedcast.scene_noise_dim is {dim:?}, not a whole number from 0 to K = {k}"))?;
    let joint = match joint.as_deref() {
        Some("true") => true,
        Some("false") => false,
        other => return Err(format!("metadata pedcast.joint is {other:?}, not true or false (contract 1.1)")),
    };
    Ok((dim, joint))
}
