//! The Open Inference Protocol (KServe V2) on the wire: the metadata both of its transports serve (the server's,
//! and a model's from its `ModelInfo`: the contract's five inputs and `pred`, FP32, -1 for dynamic axes), the names
//! a V2 request gives a model, and its REST bodies: JSON `data` (flat or nested) and the binary tensor extension
//! (`Inference-Header-Content-Length`) in, either out. The tensors are checked by the core (`predict::tensors`).

use bytes::Bytes;
use serde::de::{self, DeserializeSeed, Deserializer, SeqAccess, Visitor};
use serde::{Deserialize, Serialize};
use serde_json::value::RawValue;
use serde_json::{Map, Value};

use crate::contract::{OBS_LEN, PRED_LEN};
use crate::engine::registry::Registry;
use crate::engine::ModelInfo;
use crate::error::PredictError;
use crate::predict::tensors::{Data, InputTensor, FP32, OUTPUT};

/// The server's name in the server metadata.
pub const SERVER_NAME: &str = "pedcast";
/// The V2 platform name of ONNX models (Triton's).
pub const PLATFORM: &str = "onnxruntime_onnx";
/// The protocol extensions served: binary tensors in REST bodies.
pub const EXTENSIONS: &[&str] = &["binary_tensor_data"];

/// A tensor's name, datatype and shape (-1 for a dynamic axis).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TensorMeta {
    pub name: &'static str,
    pub datatype: &'static str,
    pub shape: Vec<i64>,
}

/// The model metadata of the protocol.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ModelMeta {
    pub name: String,
    pub versions: Vec<String>,
    pub platform: &'static str,
    pub inputs: Vec<TensorMeta>,
    pub outputs: Vec<TensorMeta>,
}

pub fn model_metadata(info: &ModelInfo) -> ModelMeta {
    let t = |name, shape: &[i64]| TensorMeta { name, datatype: FP32, shape: shape.to_vec() };
    let (obs, pred) = (OBS_LEN as i64, PRED_LEN as i64);
    let mut inputs = vec![
        t("ped_obs", &[-1, -1, obs, 2]),
        t("ped_mask", &[-1, -1]),
        t("veh_obs", &[-1, -1, obs, 2]),
        t("veh_mask", &[-1, -1, obs]),
        t("noise", &[-1, -1, -1, info.noise_dim as i64]),
    ];
    if info.uses_plans {
        // Optional (contract v1.3): a request without them has no plan.
        inputs.extend([t("veh_future", &[-1, -1, pred, 2]), t("veh_future_mask", &[-1, -1, pred])]);
    }
    ModelMeta { name: info.name.clone(), versions: vec![info.version.clone()], platform: PLATFORM, inputs, outputs: vec![t(OUTPUT, &[-1, -1, -1, pred, 2])] }
}

/// The name the core resolves for a V2 model name and version (`name@version`, the native API's pin; an empty
/// version is whatever is loaded).
pub fn model_ref(name: &str, version: &str) -> String {
    if version.is_empty() {
        name.to_string()
    } else {
        format!("{name}@{version}")
    }
}

/// Whether a model of that name (and version, if given) is in service.
pub fn model_ready(registry: &Registry, name: &str, version: &str) -> bool {
    !name.is_empty() && registry.resolve(Some(&model_ref(name, version))).is_ok()
}

#[derive(Deserialize)]
struct InferRequest<'a> {
    #[serde(default)]
    id: Option<String>,
    #[serde(default)]
    parameters: Option<Map<String, Value>>,
    #[serde(borrow)]
    inputs: Vec<InputJson<'a>>,
    #[serde(default)]
    outputs: Option<Vec<OutputJson>>,
}

#[derive(Deserialize)]
struct InputJson<'a> {
    name: String,
    shape: Vec<i64>,
    datatype: String,
    #[serde(default)]
    parameters: Option<Map<String, Value>>,
    #[serde(borrow, default)]
    data: Option<&'a RawValue>,
}

#[derive(Deserialize)]
struct OutputJson {
    name: String,
    #[serde(default)]
    parameters: Option<Map<String, Value>>,
}

#[derive(Serialize)]
struct InferResponse<'a> {
    model_name: &'a str,
    model_version: &'a str,
    #[serde(skip_serializing_if = "Option::is_none")]
    id: Option<&'a str>,
    outputs: [OutputTensor<'a>; 1],
}

#[derive(Serialize)]
struct OutputTensor<'a> {
    name: &'static str,
    datatype: &'static str,
    shape: Vec<i64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    parameters: Option<Value>,
    #[serde(skip_serializing_if = "Option::is_none")]
    data: Option<&'a [f32]>,
}

fn flag(parameters: &Option<Map<String, Value>>, name: &str) -> bool {
    parameters.as_ref().and_then(|p| p.get(name)).and_then(Value::as_bool).unwrap_or(false)
}

/// A parsed request: the tensors, the id, and whether `pred` goes back as binary.
pub struct Parsed {
    pub tensors: Vec<InputTensor>,
    pub id: Option<String>,
    pub binary_output: bool,
}

/// The JSON part of the body (all of it, or its first `json_length` bytes with binary tensors after them).
pub fn parse_infer(body: Bytes, json_length: Option<usize>) -> Result<Parsed, PredictError> {
    let split = json_length.unwrap_or(body.len());
    if split > body.len() {
        return Err(PredictError::InvalidRequest {
            path: "Inference-Header-Content-Length".into(),
            reason: format!("is {split}, more than the {} bytes of the body", body.len()),
        });
    }
    let req: InferRequest = crate::wire::json::parse(&body[..split])?;
    let mut binary = body.slice(split..);
    let mut tensors = Vec::with_capacity(req.inputs.len());
    for input in req.inputs {
        let size = input.parameters.as_ref().and_then(|p| p.get("binary_data_size"));
        let data = match (size, input.data) {
            (Some(_), Some(_)) => return Err(invalid(&input.name, "has both data and binary_data_size; send one")),
            (Some(size), None) => {
                let size = size.as_u64().ok_or_else(|| invalid(&input.name, "binary_data_size must be a byte count"))? as usize;
                if json_length.is_none() {
                    return Err(invalid(&input.name, "has binary_data_size but the request has no Inference-Header-Content-Length header"));
                }
                if size > binary.len() {
                    return Err(invalid(&input.name, &format!("binary_data_size is {size}, more than the {} binary bytes left in the body", binary.len())));
                }
                Data::Raw(binary.split_to(size))
            }
            (None, Some(raw)) if input.datatype == FP32 => Data::Floats(floats(raw).map_err(|e| invalid(&input.name, &format!("data: {e}")))?),
            // Another datatype: refused by `model_input` for its datatype, before its data matters.
            (None, Some(_)) => Data::Floats(Vec::new()),
            (None, None) => return Err(invalid(&input.name, "has no data; send data, or binary_data_size with the binary tensor extension")),
        };
        tensors.push(InputTensor { name: input.name, datatype: input.datatype, shape: input.shape, data });
    }
    if !binary.is_empty() {
        return Err(PredictError::InvalidRequest {
            path: "body".into(),
            reason: format!("{} binary bytes after the tensors that binary_data_size accounts for", binary.len()),
        });
    }
    let mut binary_output = flag(&req.parameters, "binary_data_output");
    if let Some(outputs) = &req.outputs {
        if let Some(o) = outputs.iter().find(|o| o.name != OUTPUT) {
            return Err(PredictError::InvalidRequest {
                path: "outputs".into(),
                reason: format!("the model has no output {:?}; its output is {OUTPUT}", o.name),
            });
        }
        if !outputs.is_empty() {
            binary_output = outputs.iter().any(|o| flag(&o.parameters, "binary_data"));
        }
    }
    if let Some(id) = &req.id {
        crate::validate::message_id("id", id)?;
    }
    Ok(Parsed { tensors, id: req.id, binary_output })
}

fn invalid(input: &str, reason: &str) -> PredictError {
    PredictError::InvalidTensor { input: input.to_string(), reason: reason.to_string() }
}

/// JSON `data`, flat or nested row-major, as f32 (the nearest to each number).
fn floats(raw: &RawValue) -> Result<Vec<f32>, serde_json::Error> {
    let mut out = Vec::new();
    let mut de = serde_json::Deserializer::from_str(raw.get());
    Flatten(&mut out).deserialize(&mut de)?;
    Ok(out)
}

struct Flatten<'a>(&'a mut Vec<f32>);

impl<'de> DeserializeSeed<'de> for Flatten<'_> {
    type Value = ();

    fn deserialize<D: Deserializer<'de>>(self, d: D) -> Result<(), D::Error> {
        d.deserialize_any(self)
    }
}

impl<'de> Visitor<'de> for Flatten<'_> {
    type Value = ();

    fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        f.write_str("numbers, in a flat or nested array")
    }

    fn visit_f64<E: de::Error>(self, v: f64) -> Result<(), E> {
        self.0.push(v as f32);
        Ok(())
    }

    fn visit_i64<E: de::Error>(self, v: i64) -> Result<(), E> {
        self.0.push(v as f32);
        Ok(())
    }

    fn visit_u64<E: de::Error>(self, v: u64) -> Result<(), E> {
        self.0.push(v as f32);
        Ok(())
    }

    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<(), A::Error> {
        while seq.next_element_seed(Flatten(&mut *self.0))?.is_some() {}
        Ok(())
    }
}

/// A V2 answer's body: JSON with `pred`'s data, or (`binary`) a JSON header of `json_length` bytes with `pred`'s
/// little-endian bytes after it.
pub struct InferAnswer {
    pub body: Vec<u8>,
    pub json_length: Option<usize>,
}

pub fn infer_response(model_name: &str, model_version: &str, id: Option<&str>, shape: Vec<i64>, pred: &[f32], binary: bool) -> InferAnswer {
    let mut out =
        InferResponse { model_name, model_version, id, outputs: [OutputTensor { name: OUTPUT, datatype: FP32, shape, parameters: None, data: None }] };
    if binary {
        out.outputs[0].parameters = Some(serde_json::json!({ "binary_data_size": pred.len() * 4 }));
        let mut body = serde_json::to_vec(&out).expect("V2 answers serialize");
        let json_length = body.len();
        body.reserve(pred.len() * 4);
        for v in pred {
            body.extend_from_slice(&v.to_le_bytes());
        }
        InferAnswer { body, json_length: Some(json_length) }
    } else {
        out.outputs[0].data = Some(pred);
        InferAnswer { body: serde_json::to_vec(&out).expect("V2 answers serialize"), json_length: None }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::predict::tensors::INPUTS;

    #[test]
    fn metadata_lists_the_contract_with_dynamic_axes() {
        let info = ModelInfo {
            name: "m".into(),
            version: "0123456789ab".into(),
            description: String::new(),
            uses_vehicles: true,
            uses_social: true,
            stochastic: true,
            obs_len: 8,
            pred_len: 12,
            dt: 0.4,
            trained_on: String::new(),
            noise_dim: 16,
            use_for: None,
            mode_temperature: 1.0,
            mode_distance_weight: 0.0,
            conflict_calibration: None,
            gaussian_scale: None,
            checked_on_val: None,
            scene_noise_dim: 0,
            neighbours: 0,
            vehicle_neighbours: 0,
            uses_plans: false,
            neighbour_input: false,
            batch_exact: false,
            joint: false,
        };
        let meta = model_metadata(&info);
        assert_eq!(meta.inputs.iter().map(|t| t.name).collect::<Vec<_>>(), INPUTS);
        assert_eq!(meta.inputs[4].shape, [-1, -1, -1, 16]);
        assert_eq!(meta.outputs[0].shape, [-1, -1, -1, 12, 2]);
        assert_eq!(meta.versions, ["0123456789ab"]);
        assert_eq!(model_ref("m", ""), "m");
        assert_eq!(model_ref("m", "0123"), "m@0123");
    }

    #[test]
    fn data_flat_or_nested_is_row_major_f32() {
        let raw: &RawValue = serde_json::from_str("[[1, 2.5], [-3e0, 0.1]]").unwrap();
        assert_eq!(floats(raw).unwrap(), [1.0, 2.5, -3.0, 0.1f32]);
        let raw: &RawValue = serde_json::from_str("[1, \"a\"]").unwrap();
        assert!(floats(raw).is_err());
    }

    #[test]
    fn binary_tensors_follow_the_json_header() {
        let header = br#"{"inputs":[{"name":"a","shape":[2],"datatype":"FP32","parameters":{"binary_data_size":8}},{"name":"b","shape":[1],"datatype":"FP32","data":[3]}],"outputs":[{"name":"pred","parameters":{"binary_data":true}}]}"#;
        let mut body = header.to_vec();
        body.extend(1.0f32.to_le_bytes());
        body.extend(2.0f32.to_le_bytes());
        let parsed = parse_infer(Bytes::from(body.clone()), Some(header.len())).unwrap();
        assert!(parsed.binary_output);
        assert!(matches!(&parsed.tensors[0].data, Data::Raw(b) if b.len() == 8));
        assert!(matches!(&parsed.tensors[1].data, Data::Floats(v) if v == &[3.0]));
        body.push(0);
        assert!(parse_infer(Bytes::from(body), Some(header.len())).is_err(), "a stray byte is refused");
        assert!(parse_infer(Bytes::from(header.to_vec()), Some(header.len())).is_err(), "missing binary bytes are refused");
        let e = parse_infer(Bytes::from_static(br#"{"inputs":[],"outputs":[{"name":"x"}]}"#), None).err().unwrap();
        assert!(e.to_string().contains("no output \"x\""), "{e}");
    }
}
