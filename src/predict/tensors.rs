//! The Open Inference Protocol (KServe V2) beside the native API, as the core takes it: raw input
//! tensors checked against the contract (names, datatype, shapes, sizes within the limits, byte lengths, values)
//! into the core's `OwnedModelInput`; every refusal is a `PredictError` (`invalid_tensor` for the tensors), mapped
//! by each transport's one mapping. `http` and `grpc` are thin adapters; inference goes through
//! `Predictor::infer_tensors`, so raw tensors share admission, limits and metrics with scenes.

use bytes::Bytes;

use crate::contract::{OBS_LEN, PRED_LEN};
use crate::engine::{OwnedModelInput, OwnedPlans};
use crate::error::PredictError;
use crate::validate::{Limits, COORD_LIMIT_M, MAX_SAMPLES};

/// The only datatype the contract has.
pub const FP32: &str = "FP32";
/// The contract's inputs, in its order.
pub const INPUTS: [&str; 5] = ["ped_obs", "ped_mask", "veh_obs", "veh_mask", "noise"];
/// Contract v1.3's optional plan inputs, of a model that reads plans.
pub const PLAN_INPUTS: [&str; 2] = ["veh_future", "veh_future_mask"];
pub const OUTPUT: &str = "pred";
/// Largest |value| of a noise draw: standard normal draws are within ±10 in practice; far larger ones are not noise.
pub const NOISE_LIMIT: f32 = 100.0;

/// A tensor's data as it arrived: numbers (JSON `data`, gRPC `fp32_contents`) or raw little-endian bytes (the
/// binary extension, gRPC `raw_input_contents`).
#[derive(Debug, Clone)]
pub enum Data {
    Floats(Vec<f32>),
    Raw(Bytes),
}

/// An input tensor of a request, before any check.
#[derive(Debug, Clone)]
pub struct InputTensor {
    pub name: String,
    pub datatype: String,
    pub shape: Vec<i64>,
    pub data: Data,
}

fn bad(input: &str, reason: impl Into<String>) -> PredictError {
    PredictError::InvalidTensor { input: input.to_string(), reason: reason.into() }
}

fn shape_text(shape: &[i64]) -> String {
    format!("[{}]", shape.iter().map(i64::to_string).collect::<Vec<_>>().join(", "))
}

/// The index of a flat position in a row-major tensor of `shape`, as `[i, j, k]`.
fn index_text(mut flat: usize, shape: &[usize]) -> String {
    let mut idx = vec![0; shape.len()];
    for (i, &d) in shape.iter().enumerate().rev() {
        idx[i] = flat % d.max(1);
        flat /= d.max(1);
    }
    format!("[{}]", idx.iter().map(usize::to_string).collect::<Vec<_>>().join(", "))
}

/// The five tensors (and, for a model that reads plans, `reads_plans`, the two optional plan inputs of contract
/// v1.3, both or neither) as the core's input for a model whose noise has `noise_dim` (K) values per sample, or the
/// first thing that is wrong with them, in words that say what to send instead.
pub fn model_input(tensors: Vec<InputTensor>, noise_dim: usize, reads_plans: bool, limits: &Limits) -> Result<OwnedModelInput, PredictError> {
    let all: Vec<&str> = INPUTS.iter().chain(&PLAN_INPUTS).copied().collect();
    let names: &[&str] = if reads_plans { &all } else { &INPUTS };
    let listed = names.join(", ");
    let mut by_name: [Option<InputTensor>; 7] = Default::default();
    for t in tensors {
        let Some(i) = names.iter().position(|n| *n == t.name) else {
            return Err(bad(&t.name, format!("not an input of the model; its inputs are {listed}")));
        };
        if by_name[i].is_some() {
            return Err(bad(&t.name, "sent twice; send each input once"));
        }
        by_name[i] = Some(t);
    }
    let [ped_obs, ped_mask, veh_obs, veh_mask, noise, veh_future, veh_future_mask] = by_name;
    let plans = match (veh_future, veh_future_mask) {
        (Some(future), Some(mask)) => Some((future, mask)),
        (None, None) => None,
        (Some(_), None) => return Err(bad("veh_future_mask", "missing; veh_future needs it (send both plan inputs, or neither)")),
        (None, Some(_)) => return Err(bad("veh_future", "missing; veh_future_mask needs it (send both plan inputs, or neither)")),
    };
    let mut tensors = Vec::with_capacity(5);
    for (i, t) in [ped_obs, ped_mask, veh_obs, veh_mask, noise].into_iter().enumerate() {
        tensors.push(t.ok_or_else(|| bad(INPUTS[i], format!("missing; the model needs all of {}", INPUTS.join(", "))))?);
    }
    for t in tensors.iter().chain(plans.iter().flat_map(|(f, m)| [f, m])) {
        if t.datatype != FP32 {
            return Err(bad(&t.name, format!("datatype is {:?}; the model takes FP32", t.datatype)));
        }
        if let Some(d) = t.shape.iter().find(|d| **d < 0) {
            return Err(bad(&t.name, format!("shape {} has the negative dimension {d}", shape_text(&t.shape))));
        }
    }
    let [ped_obs, ped_mask, veh_obs, veh_mask, noise]: [InputTensor; 5] = tensors.try_into().expect("five inputs");
    let obs = OBS_LEN as i64;
    let rank = |t: &InputTensor, want: &str, len: usize| {
        if t.shape.len() == len {
            Ok(())
        } else {
            Err(bad(&t.name, format!("shape is {}; it must be {want}", shape_text(&t.shape))))
        }
    };
    rank(&ped_obs, "[B, N, 8, 2]", 4)?;
    rank(&veh_obs, "[B, M, 8, 2]", 4)?;
    rank(&noise, &format!("[B, S, N, {noise_dim}]"), 4)?;
    let (b, n, m, s) = (ped_obs.shape[0], ped_obs.shape[1], veh_obs.shape[1], noise.shape[1]);
    let expect = |t: &InputTensor, want: Vec<i64>, pattern: &str| {
        if t.shape == want {
            Ok(())
        } else {
            let reason = format!(
                "shape is {}; it must be {pattern} = {} (B = {b} and N = {n} from ped_obs, M = {m} from veh_obs, S = {s} from noise, K = {noise_dim} for this model)",
                shape_text(&t.shape),
                shape_text(&want)
            );
            Err(bad(&t.name, reason))
        }
    };
    expect(&ped_obs, vec![b, n, obs, 2], "[B, N, 8, 2]")?;
    expect(&ped_mask, vec![b, n], "[B, N]")?;
    expect(&veh_obs, vec![b, m, obs, 2], "[B, M, 8, 2]")?;
    expect(&veh_mask, vec![b, m, obs], "[B, M, 8]")?;
    expect(&noise, vec![b, s, n, noise_dim as i64], "[B, S, N, K]")?;
    if let Some((future, mask)) = &plans {
        expect(future, vec![b, m, PRED_LEN as i64, 2], "[B, M, 12, 2]")?;
        expect(mask, vec![b, m, PRED_LEN as i64], "[B, M, 12]")?;
    }
    let within = |input: &str, axis: &str, value: i64, max: usize, what: &str| {
        if (1..=max as i64).contains(&value) {
            Ok(())
        } else {
            Err(bad(input, format!("{axis} is {value}; it must be 1 to {max} ({what})")))
        }
    };
    within("ped_obs", "B", b, limits.max_batch_scenes, "scenes per request, --max-batch-scenes")?;
    within("ped_obs", "N", n, limits.max_pedestrians, "pedestrians per scene, --max-pedestrians")?;
    within("veh_obs", "M", m, limits.max_vehicles.max(1), "vehicles per scene, --max-vehicles; a scene without vehicles sends one masked")?;
    within("noise", "S", s, MAX_SAMPLES as usize, "samples")?;
    let values = |t: InputTensor, limit: f32, what: &str| -> Result<Vec<f32>, PredictError> {
        let dims: Vec<usize> = t.shape.iter().map(|&d| d as usize).collect();
        let count: usize = dims.iter().product();
        let v = match t.data {
            Data::Floats(v) if v.len() == count => v,
            Data::Floats(v) => return Err(bad(&t.name, format!("has {} values; its shape {} needs {count}", v.len(), shape_text(&t.shape)))),
            Data::Raw(bytes) if bytes.len() == count * 4 => bytes.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect(),
            Data::Raw(bytes) => {
                let reason = format!("has {} bytes; its shape {} needs {} (FP32, 4 bytes each, little-endian)", bytes.len(), shape_text(&t.shape), count * 4);
                return Err(bad(&t.name, reason));
            }
        };
        if let Some(i) = v.iter().position(|x| !x.is_finite()) {
            return Err(bad(&t.name, format!("{}{} is {}; every value must be finite", t.name, index_text(i, &dims), v[i])));
        }
        if let Some(i) = v.iter().position(|x| x.abs() > limit) {
            return Err(bad(&t.name, format!("{}{} is {}; {what}", t.name, index_text(i, &dims), v[i])));
        }
        Ok(v)
    };
    let masks = |t: InputTensor| -> Result<Vec<f32>, PredictError> {
        let (name, dims): (String, Vec<usize>) = (t.name.clone(), t.shape.iter().map(|&d| d as usize).collect());
        let v = values(t, 1.0, "masks are 0 or 1")?;
        if let Some(i) = v.iter().position(|x| *x != 0.0 && *x != 1.0) {
            return Err(bad(&name, format!("{name}{} is {}; masks are 0 or 1", index_text(i, &dims), v[i])));
        }
        Ok(v)
    };
    let position_rule = format!("positions must be within ±{COORD_LIMIT_M} m");
    let noise_rule = format!("noise must be standard normal draws, within ±{NOISE_LIMIT}");
    let plans = match plans {
        Some((future, mask)) => Some(OwnedPlans { veh_future: values(future, COORD_LIMIT_M as f32, &position_rule)?, veh_future_mask: masks(mask)? }),
        None => None,
    };
    Ok(OwnedModelInput {
        b: b as usize,
        n: n as usize,
        m: m as usize,
        s: s as usize,
        ped_obs: values(ped_obs, COORD_LIMIT_M as f32, &position_rule)?,
        ped_mask: masks(ped_mask)?,
        veh_obs: values(veh_obs, COORD_LIMIT_M as f32, &position_rule)?,
        veh_mask: masks(veh_mask)?,
        noise: values(noise, NOISE_LIMIT, &noise_rule)?,
        plans,
    })
}

/// The shape of `pred` for an input, as the protocol writes shapes.
pub fn pred_shape(b: usize, s: usize, n: usize) -> Vec<i64> {
    vec![b as i64, s as i64, n as i64, PRED_LEN as i64, 2]
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tensor(name: &str, shape: &[i64]) -> InputTensor {
        let count = shape.iter().product::<i64>().max(0) as usize;
        let fill = if name.ends_with("mask") { 1.0 } else { 0.5 };
        InputTensor { name: name.into(), datatype: FP32.into(), shape: shape.to_vec(), data: Data::Floats(vec![fill; count]) }
    }

    fn good(b: i64, n: i64, m: i64, s: i64, k: i64) -> Vec<InputTensor> {
        vec![
            tensor("ped_obs", &[b, n, 8, 2]),
            tensor("ped_mask", &[b, n]),
            tensor("veh_obs", &[b, m, 8, 2]),
            tensor("veh_mask", &[b, m, 8]),
            tensor("noise", &[b, s, n, k]),
        ]
    }

    fn reason(tensors: Vec<InputTensor>) -> String {
        match model_input(tensors, 24, false, &Limits::DEFAULT).unwrap_err() {
            PredictError::InvalidTensor { input, reason } => format!("{input}: {reason}"),
            other => panic!("{other}"),
        }
    }

    #[test]
    fn contract_tensors_become_the_core_input() {
        let mut t = good(2, 3, 1, 4, 24);
        t.reverse();
        let x = model_input(t, 24, false, &Limits::DEFAULT).unwrap();
        assert_eq!((x.b, x.n, x.m, x.s), (2, 3, 1, 4));
        assert_eq!(x.noise.len(), 2 * 4 * 3 * 24);
        assert!(x.as_input().check(24).is_ok());
        // raw little-endian bytes are the same numbers
        let mut t = good(1, 1, 1, 1, 24);
        t[0].data = Data::Raw(Bytes::from((0..16).flat_map(|i| (i as f32).to_le_bytes()).collect::<Vec<u8>>()));
        assert_eq!(model_input(t, 24, false, &Limits::DEFAULT).unwrap().ped_obs, (0..16).map(|i| i as f32).collect::<Vec<_>>());
    }

    #[test]
    fn wrong_tensors_are_refused_with_what_to_send() {
        let mut t = good(1, 3, 2, 4, 24);
        t[0] = tensor("ped_obs", &[1, 3, 7, 2]);
        assert_eq!(
            reason(t),
            "ped_obs: shape is [1, 3, 7, 2]; it must be [B, N, 8, 2] = [1, 3, 8, 2] (B = 1 and N = 3 from ped_obs, M = 2 from veh_obs, S = 4 from noise, K = 24 for this model)"
        );
        let mut t = good(1, 3, 2, 4, 24);
        t[1] = tensor("ped_mask", &[1, 4]);
        assert!(reason(t).starts_with("ped_mask: shape is [1, 4]; it must be [B, N] = [1, 3]"));
        assert!(reason(good(1, 3, 2, 4, 16)).starts_with("noise: shape is [1, 4, 3, 16]; it must be [B, S, N, K] = [1, 4, 3, 24]"));
        let mut t = good(1, 1, 1, 1, 24);
        t[4].datatype = "FP64".into();
        assert_eq!(reason(t), "noise: datatype is \"FP64\"; the model takes FP32");
        let mut t = good(1, 1, 1, 1, 24);
        t.pop();
        assert!(reason(t).starts_with("noise: missing"));
        let mut t = good(1, 1, 1, 1, 24);
        t.push(tensor("extra", &[1]));
        assert!(reason(t).starts_with("extra: not an input of the model"));
        let mut t = good(1, 2, 1, 1, 24);
        if let Data::Floats(v) = &mut t[0].data {
            v[19] = f32::NAN;
        }
        assert_eq!(reason(t), "ped_obs: ped_obs[0, 1, 1, 1] is NaN; every value must be finite");
        let mut t = good(1, 1, 1, 1, 24);
        t[3].data = Data::Floats(vec![0.5; 8]);
        assert!(reason(t).contains("masks are 0 or 1"));
        let mut t = good(1, 1, 1, 1, 24);
        t[2].data = Data::Raw(Bytes::from(vec![0u8; 63]));
        assert_eq!(reason(t), "veh_obs: has 63 bytes; its shape [1, 1, 8, 2] needs 64 (FP32, 4 bytes each, little-endian)");
        let mut t = good(1, 1, 1, 1, 24);
        t[0].data = Data::Floats(vec![0.0; 15]);
        assert_eq!(reason(t), "ped_obs: has 15 values; its shape [1, 1, 8, 2] needs 16");
        assert!(reason(good(1, 2049, 1, 1, 24)).starts_with("ped_obs: N is 2049; it must be 1 to 2048"));
        assert!(reason(good(1, 1, 1, 101, 24)).starts_with("noise: S is 101"));
        assert!(reason(good(0, 1, 1, 1, 24)).starts_with("ped_obs: B is 0"));
    }
}
