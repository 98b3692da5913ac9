//! The Open Inference Protocol's REST routes (`/v2/...`), served by the REST router beside the native API, through
//! its connection handling, keys, body limits and prediction places. JSON `data` and the binary tensor extension
//! (`Inference-Header-Content-Length`) in, either out. Errors are the protocol's `{"error": "<message>"}` with the
//! status of `http::ApiError::status`.

use axum::extract::{Path, Request, State};
use axum::http::{header, HeaderMap, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::Router;
use bytes::Bytes;
use serde::de::{self, DeserializeSeed, Deserializer, SeqAccess, Visitor};
use serde::{Deserialize, Serialize};
use serde_json::value::RawValue;
use serde_json::{Map, Value};

use super::api::{read_body, ApiError, AppState, ModelLabel};
use crate::error::PredictError;
use crate::predict::tensors::{model_input, model_metadata, model_ready, model_ref, pred_shape, Data, InputTensor, EXTENSIONS, FP32, OUTPUT, SERVER_NAME};

/// The header of the binary tensor extension: the length of the JSON part of a body, binary tensors after it.
pub const HEADER_LENGTH: &str = "inference-header-content-length";

/// A failure in the protocol's words.
pub struct V2Error(ApiError);

impl<E: Into<ApiError>> From<E> for V2Error {
    fn from(e: E) -> Self {
        V2Error(e.into())
    }
}

impl IntoResponse for V2Error {
    fn into_response(self) -> Response {
        let status = self.0.status();
        if status == StatusCode::INTERNAL_SERVER_ERROR {
            tracing::error!(code = self.0.code(), "{}", self.0);
        } else {
            tracing::debug!(code = self.0.code(), "{}", self.0);
        }
        let mut resp = json(status, &serde_json::json!({ "error": self.0.to_string() }));
        if let ApiError::Core(e) = &self.0 {
            if let Some(s) = e.retry_after() {
                resp.headers_mut().insert(header::RETRY_AFTER, HeaderValue::from(s));
            }
        }
        resp
    }
}

fn json<T: Serialize>(status: StatusCode, body: &T) -> Response {
    let bytes = serde_json::to_vec(body).expect("V2 answers serialize");
    (status, [(header::CONTENT_TYPE, "application/json")], bytes).into_response()
}

/// The routes that need a key when the server has keys (all but the two health probes).
pub fn keyed_routes() -> Router<AppState> {
    Router::new()
        .route("/v2", get(server_metadata))
        .route("/v2/models/{name}", get(metadata))
        .route("/v2/models/{name}/versions/{version}", get(metadata_version))
        .route("/v2/models/{name}/ready", get(ready))
        .route("/v2/models/{name}/versions/{version}/ready", get(ready_version))
        .route("/v2/models/{name}/infer", post(infer))
        .route("/v2/models/{name}/versions/{version}/infer", post(infer_version))
        .route("/v2/repository/index", post(repository_index))
}

/// The health probes, open like `/healthz` and `/readyz`.
pub fn open_routes() -> Router<AppState> {
    Router::new().route("/v2/health/live", get(live)).route("/v2/health/ready", get(server_ready))
}

async fn live() -> Response {
    json(StatusCode::OK, &serde_json::json!({ "live": true }))
}

async fn server_ready(State(st): State<AppState>) -> Result<Response, V2Error> {
    if st.shared.draining.is_announced() {
        return Err(PredictError::ShuttingDown.into());
    }
    Ok(json(StatusCode::OK, &serde_json::json!({ "ready": true })))
}

async fn server_metadata() -> Response {
    json(StatusCode::OK, &serde_json::json!({ "name": SERVER_NAME, "version": env!("CARGO_PKG_VERSION"), "extensions": EXTENSIONS }))
}

fn metadata_of(st: &AppState, name: &str, version: &str) -> Result<Response, V2Error> {
    let registry = st.predictor.registry();
    let model = registry.resolve(Some(&model_ref(name, version)))?;
    Ok(json(StatusCode::OK, &model_metadata(model.info())))
}

async fn metadata(State(st): State<AppState>, Path(name): Path<String>) -> Result<Response, V2Error> {
    metadata_of(&st, &name, "")
}

async fn metadata_version(State(st): State<AppState>, Path((name, version)): Path<(String, String)>) -> Result<Response, V2Error> {
    metadata_of(&st, &name, &version)
}

fn ready_of(st: &AppState, name: &str, version: &str) -> Result<Response, V2Error> {
    let registry = st.predictor.registry();
    if !model_ready(&registry, name, version) {
        // The core's words for why (unknown model, other version).
        registry.resolve(Some(&model_ref(name, version)))?;
    }
    Ok(json(StatusCode::OK, &serde_json::json!({ "name": name, "ready": true })))
}

async fn ready(State(st): State<AppState>, Path(name): Path<String>) -> Result<Response, V2Error> {
    ready_of(&st, &name, "")
}

async fn ready_version(State(st): State<AppState>, Path((name, version)): Path<(String, String)>) -> Result<Response, V2Error> {
    ready_of(&st, &name, &version)
}

async fn repository_index(State(st): State<AppState>) -> Response {
    let registry = st.predictor.registry();
    let index: Vec<Value> = registry.models().map(|m| serde_json::json!({ "name": m.info().name, "version": m.info().version, "state": "READY" })).collect();
    json(StatusCode::OK, &index)
}

async fn infer(State(st): State<AppState>, Path(name): Path<String>, req: Request) -> Result<Response, V2Error> {
    infer_model(st, name, String::new(), req).await
}

async fn infer_version(State(st): State<AppState>, Path((name, version)): Path<(String, String)>, req: Request) -> Result<Response, V2Error> {
    infer_model(st, name, version, req).await
}

// ---------------------------------------------------------------------------------------------- infer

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
struct Parsed {
    tensors: Vec<InputTensor>,
    id: Option<String>,
    binary_output: bool,
}

/// Bodies above this are parsed on the blocking pool, as the native routes do.
const PARSE_INLINE_MAX: usize = 64 * 1024;

async fn infer_model(st: AppState, name: String, version: String, req: Request) -> Result<Response, V2Error> {
    let json_length = header_length(req.headers())?;
    let body = read_body(req.into_body(), &st).await?;
    let admitted = st.predictor.admit()?;
    let parsed = if body.len() <= PARSE_INLINE_MAX {
        parse(body, json_length)
    } else {
        tokio::task::spawn_blocking(move || parse(body, json_length))
            .await
            .unwrap_or_else(|e| Err(PredictError::Internal { message: format!("parse task failed: {e}") }))
    }?;
    let model = model_ref(&name, &version);
    let noise_dim = st.predictor.registry().resolve(Some(&model))?.info().noise_dim;
    let input = model_input(parsed.tensors, noise_dim, st.predictor.limits())?;
    let shape = pred_shape(input.b, input.s, input.n);
    let (info, pred) = admitted.infer_tensors(Some(&model), input).await?;
    let mut out = InferResponse {
        model_name: &info.name,
        model_version: &info.version,
        id: parsed.id.as_deref(),
        outputs: [OutputTensor { name: OUTPUT, datatype: FP32, shape, parameters: None, data: None }],
    };
    let mut resp = if parsed.binary_output {
        out.outputs[0].parameters = Some(serde_json::json!({ "binary_data_size": pred.len() * 4 }));
        let mut bytes = serde_json::to_vec(&out).expect("V2 answers serialize");
        let header = bytes.len();
        bytes.reserve(pred.len() * 4);
        for v in &pred {
            bytes.extend_from_slice(&v.to_le_bytes());
        }
        let mut resp = (StatusCode::OK, [(header::CONTENT_TYPE, "application/octet-stream")], bytes).into_response();
        resp.headers_mut().insert(HEADER_LENGTH, HeaderValue::from(header));
        resp
    } else {
        out.outputs[0].data = Some(&pred);
        json(StatusCode::OK, &out)
    };
    resp.extensions_mut().insert(ModelLabel(info.name.clone()));
    Ok(resp)
}

fn header_length(headers: &HeaderMap) -> Result<Option<usize>, PredictError> {
    let Some(v) = headers.get(HEADER_LENGTH) else { return Ok(None) };
    v.to_str().ok().and_then(|s| s.trim().parse::<usize>().ok()).map(Some).ok_or_else(|| PredictError::InvalidRequest {
        path: "Inference-Header-Content-Length".into(),
        reason: "must be the byte length of the JSON part of the body".into(),
    })
}

/// The JSON part of the body (all of it, or its first `json_length` bytes with binary tensors after them).
fn parse(body: Bytes, json_length: Option<usize>) -> Result<Parsed, PredictError> {
    let split = json_length.unwrap_or(body.len());
    if split > body.len() {
        return Err(PredictError::InvalidRequest {
            path: "Inference-Header-Content-Length".into(),
            reason: format!("is {split}, more than the {} bytes of the body", body.len()),
        });
    }
    let req: InferRequest = crate::json::parse(&body[..split])?;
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

#[cfg(test)]
mod tests {
    use super::*;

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
        let parsed = parse(Bytes::from(body.clone()), Some(header.len())).unwrap();
        assert!(parsed.binary_output);
        assert!(matches!(&parsed.tensors[0].data, Data::Raw(b) if b.len() == 8));
        assert!(matches!(&parsed.tensors[1].data, Data::Floats(v) if v == &[3.0]));
        body.push(0);
        assert!(parse(Bytes::from(body), Some(header.len())).is_err(), "a stray byte is refused");
        assert!(parse(Bytes::from(header.to_vec()), Some(header.len())).is_err(), "missing binary bytes are refused");
        let e = parse(Bytes::from_static(br#"{"inputs":[],"outputs":[{"name":"x"}]}"#), None).err().unwrap();
        assert!(e.to_string().contains("no output \"x\""), "{e}");
    }
}
