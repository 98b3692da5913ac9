//! The Open Inference Protocol's REST routes (`/v2/...`), served by the REST router beside the native API, through
//! its connection handling, keys, body limits and prediction places. JSON `data` and the binary tensor extension
//! (`Inference-Header-Content-Length`) in, either out. Errors are the protocol's `{"error": "<message>"}` with the
//! status of `http::ApiError::status`.

use axum::extract::{Path, Request, State};
use axum::http::{header, HeaderMap, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::Router;
use serde::Serialize;
use serde_json::Value;

use super::api::{read_body, ApiError, AppState, ModelLabel};
use crate::error::PredictError;
use crate::predict::tensors::{model_input, pred_shape};
use crate::wire::v2::{infer_response, model_metadata, model_ready, model_ref, parse_infer, EXTENSIONS, SERVER_NAME};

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

/// Bodies above this are parsed on the blocking pool, as the native routes do.
const PARSE_INLINE_MAX: usize = 64 * 1024;

async fn infer_model(st: AppState, name: String, version: String, req: Request) -> Result<Response, V2Error> {
    let json_length = header_length(req.headers())?;
    let body = read_body(req.into_body(), &st).await?;
    let admitted = st.predictor.admit()?;
    let parsed = if body.len() <= PARSE_INLINE_MAX {
        parse_infer(body, json_length)
    } else {
        tokio::task::spawn_blocking(move || parse_infer(body, json_length))
            .await
            .unwrap_or_else(|e| Err(PredictError::Internal { message: format!("parse task failed: {e}") }))
    }?;
    let model = model_ref(&name, &version);
    let (noise_dim, reads_plans) = st.predictor.registry().resolve(Some(&model)).map(|m| (m.info().noise_dim, m.info().uses_plans))?;
    let input = model_input(parsed.tensors, noise_dim, reads_plans, st.predictor.limits())?;
    let shape = pred_shape(input.b, input.s, input.n);
    let (info, pred) = admitted.infer_tensors(Some(&model), input).await?;
    let answer = infer_response(&info.name, &info.version, parsed.id.as_deref(), shape, &pred, parsed.binary_output);
    let mut resp = match answer.json_length {
        Some(header) => {
            let mut resp = (StatusCode::OK, [(header::CONTENT_TYPE, "application/octet-stream")], answer.body).into_response();
            resp.headers_mut().insert(HEADER_LENGTH, HeaderValue::from(header));
            resp
        }
        None => (StatusCode::OK, [(header::CONTENT_TYPE, "application/json")], answer.body).into_response(),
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
