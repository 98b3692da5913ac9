//! The native API's routes (`/v1/...`, the probes, the spec): JSON in, the core's answer out.

use std::time::Instant;

use axum::extract::{Path, State};
use axum::http::{header, HeaderValue, Method, StatusCode, Uri};
use axum::response::{IntoResponse, Response};
use metrics::histogram;
use prost::Message;

use super::api::{json_response, ApiError, AppState, JsonBody, ModelLabel};
use super::formats::{Format, Negotiated, SceneBody, PROTOBUF};
use crate::error::PredictError;
use crate::metrics as m;
use crate::scene::PredictRequest;
use crate::wire::json;
use crate::wire::json::ErrorEnvelope;
use crate::wire::protobuf;
use crate::wire::BatchRequest;

/// Every route of the native API, as openapi.yaml must list it (a test holds the two together); the Open Inference
/// Protocol's routes (`v2.rs`) are specified by that protocol.
pub const ROUTES: &[(&str, &str)] = &[
    ("POST", "/v1/predict"),
    ("POST", "/v1/predict/batch"),
    ("GET", "/v1/models"),
    ("GET", "/v1/models/{name}"),
    ("GET", "/healthz"),
    ("GET", "/readyz"),
    ("GET", "/metrics"),
    ("GET", "/openapi.yaml"),
    ("GET", "/"),
    ("GET", "/v1/synth"),
    ("POST", "/v1/admin/reload"),
];

pub const OPENAPI_YAML: &str = include_str!("../../openapi.yaml");

fn forecast_response(body: Vec<u8>, content_type: &'static str, model: String, serialize_started: Instant) -> Response {
    histogram!(m::SERIALIZATION_SECONDS).record(serialize_started.elapsed().as_secs_f64());
    let mut resp = (StatusCode::OK, [(header::CONTENT_TYPE, content_type)], body).into_response();
    resp.extensions_mut().insert(ModelLabel(model));
    resp
}

pub(super) async fn predict(body: SceneBody) -> Result<Response, Negotiated> {
    let SceneBody { request, admitted, answer, request_id } = body;
    let forecast = admitted.predict(request).await.map_err(|e| Negotiated(e.into(), answer))?;
    let started = Instant::now();
    let model = forecast.model.clone();
    let (bytes, content_type) = match answer {
        Format::Json => (tracing::debug_span!("serialize", format = "json").in_scope(|| json::forecast(&forecast)), "application/json"),
        Format::Protobuf => {
            let message = tracing::debug_span!("serialize", format = "protobuf").in_scope(|| protobuf::to_pb(request_id, forecast).encode_to_vec());
            (message, PROTOBUF)
        }
    };
    let mut resp = forecast_response(bytes, content_type, model, started);
    // The answer depends on Accept: caches must keep the two apart.
    resp.headers_mut().insert(header::VARY, HeaderValue::from_static("accept"));
    Ok(resp)
}

pub(super) async fn predict_batch(JsonBody(batch, admitted): JsonBody<BatchRequest>) -> Result<Response, ApiError> {
    let scenes = batch.scenes.iter().map(|raw| json::parse::<PredictRequest>(raw.get().as_bytes())).collect();
    let results = admitted.predict_batch(scenes).await?;
    let mut models: Vec<&str> = results.iter().filter_map(|r| r.as_ref().ok().map(|f| f.model.as_str())).collect();
    models.dedup();
    let label = match models.as_slice() {
        [one] => one.to_string(),
        [] => "none".to_string(),
        _ => "mixed".to_string(),
    };
    let started = Instant::now();
    let _serialize = tracing::debug_span!("serialize", format = "json", scenes = results.len()).entered();
    let mut json = b"{\"results\":[".to_vec();
    for (i, r) in results.iter().enumerate() {
        if i > 0 {
            json.push(b',');
        }
        match r {
            Ok(f) => json::write_forecast(&mut json, f),
            Err(e) => serde_json::to_writer(&mut json, &ErrorEnvelope::from(e)).expect("writing to a Vec cannot fail"),
        }
    }
    json.extend_from_slice(b"]}");
    Ok(forecast_response(json, "application/json", label, started))
}

pub(super) async fn list_models(State(st): State<AppState>) -> Response {
    let (registry, last_reload) = (st.predictor.registry(), st.predictor.last_reload());
    let mut catalog = registry.catalog();
    catalog.last_reload = last_reload.as_ref();
    json_response(StatusCode::OK, &catalog)
}

pub(super) async fn get_model(State(st): State<AppState>, Path(name): Path<String>) -> Result<Response, ApiError> {
    let registry = st.predictor.registry();
    Ok(json_response(StatusCode::OK, registry.resolve(Some(&name))?.info()))
}

/// Reloads the models folder as SIGHUP does and answers with the outcome (the `last_reload` of `GET /v1/models`).
pub(super) async fn admin_reload(State(st): State<AppState>) -> Result<Response, ApiError> {
    let reload = st.admin_reload.as_ref().expect("the route exists only with a Reload");
    Ok(json_response(StatusCode::OK, &reload.models("POST /v1/admin/reload").await?))
}

pub(super) async fn healthz() -> Response {
    json_response(StatusCode::OK, &serde_json::json!({"status": "ok"}))
}

pub(super) async fn readyz(State(st): State<AppState>) -> Result<Response, ApiError> {
    if st.shared.draining.is_announced() {
        return Err(PredictError::ShuttingDown.into());
    }
    let models = st.predictor.registry().models().count();
    Ok(json_response(StatusCode::OK, &serde_json::json!({"status": "ready", "models": models})))
}

pub(super) async fn metrics_text(State(st): State<AppState>) -> Response {
    ([(header::CONTENT_TYPE, "text/plain; version=0.0.4")], st.metrics.render()).into_response()
}

pub(super) async fn openapi() -> Response {
    ([(header::CONTENT_TYPE, "application/yaml")], OPENAPI_YAML).into_response()
}

pub(super) async fn not_found(method: Method, uri: Uri) -> ApiError {
    ApiError::RouteNotFound { method: method.to_string(), path: uri.path().to_string() }
}

pub(super) async fn method_not_allowed(method: Method, uri: Uri) -> ApiError {
    ApiError::MethodNotAllowed { method: method.to_string(), path: uri.path().to_string() }
}

pub(super) async fn debug_panic() -> Response {
    panic!("panic requested through the debug route");
}
