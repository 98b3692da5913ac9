//! The REST adapter: JSON in, the core's answer out. No prediction logic lives here; errors become HTTP
//! statuses in exactly one place, `ApiError::status` (core errors by their kind, `status_of`).

use std::any::Any;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use axum::body::Body;
use axum::extract::{FromRequest, MatchedPath, Path, Request, State};
use axum::http::{header, HeaderValue, Method, StatusCode, Uri};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::Router;
use metrics::{counter, gauge, histogram};
use metrics_exporter_prometheus::PrometheusHandle;
use serde::de::DeserializeOwned;
use serde::Serialize;
use tower::ServiceBuilder;
use tower_http::catch_panic::CatchPanicLayer;
use tower_http::request_id::{MakeRequestId, PropagateRequestIdLayer, RequestId, SetRequestIdLayer};
use tower_http::trace::{DefaultOnResponse, TraceLayer};
use tower_http::LatencyUnit;
use tracing::Level;

use crate::error::{panic_message, Detail, ErrorBody, ErrorEnvelope, ErrorKind, PredictError};
use crate::json;
use crate::metrics as m;
use crate::predict::Predictor;
use crate::scene::{BatchRequest, PredictRequest};
use crate::shutdown::{self, Drain, Shutdown};

/// Every route of the API, as openapi.yaml must list it (a test holds the two together).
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
];

pub const OPENAPI_YAML: &str = include_str!("../openapi.yaml");

#[derive(Clone)]
pub struct AppState {
    pub predictor: Predictor,
    pub metrics: PrometheusHandle,
    /// Set on SIGTERM: /readyz answers 503 so that load balancers stop sending before the listener closes.
    pub draining: Arc<AtomicBool>,
    pub max_body_bytes: usize,
    pub body_timeout: Duration,
    /// Prediction requests being received or answered. Bounds memory (each may hold a body of up to
    /// `max_body_bytes`) where the predictor's queue only bounds parsed scenes.
    pub in_flight: Arc<tokio::sync::Semaphore>,
}

/// The statuses of core errors, by kind.
pub fn status_of(e: &PredictError) -> StatusCode {
    match e.kind() {
        ErrorKind::Malformed => StatusCode::BAD_REQUEST,
        ErrorKind::UnknownModel => StatusCode::NOT_FOUND,
        ErrorKind::SceneRule => StatusCode::UNPROCESSABLE_ENTITY,
        ErrorKind::Overloaded | ErrorKind::ShuttingDown | ErrorKind::DeadlineExceeded => StatusCode::SERVICE_UNAVAILABLE,
        ErrorKind::Bug => StatusCode::INTERNAL_SERVER_ERROR,
    }
}

/// What a REST client can get wrong: anything the core rejects, and what only HTTP has (bodies, routes).
#[derive(Debug, thiserror::Error)]
pub enum ApiError {
    #[error(transparent)]
    Core(#[from] PredictError),
    #[error("the request body is larger than the limit of {limit} bytes; split the scene or the batch")]
    BodyTooLarge { limit: usize },
    #[error("the request body did not arrive within {seconds} s")]
    BodyTimeout { seconds: u64 },
    #[error("no route {method} {path}; see GET /openapi.yaml for the API")]
    RouteNotFound { method: String, path: String },
    #[error("method {method} is not allowed on {path}")]
    MethodNotAllowed { method: String, path: String },
}

impl ApiError {
    /// The codes of the HTTP-only cases; the core's are `PredictError::CODES`.
    pub const CODES: &'static [&'static str] = &["body_too_large", "body_timeout", "route_not_found", "method_not_allowed"];

    pub fn code(&self) -> &'static str {
        match self {
            ApiError::Core(e) => e.code(),
            ApiError::BodyTooLarge { .. } => Self::CODES[0],
            ApiError::BodyTimeout { .. } => Self::CODES[1],
            ApiError::RouteNotFound { .. } => Self::CODES[2],
            ApiError::MethodNotAllowed { .. } => Self::CODES[3],
        }
    }

    /// The one mapping from errors to HTTP statuses.
    pub fn status(&self) -> StatusCode {
        match self {
            ApiError::Core(e) => status_of(e),
            ApiError::BodyTooLarge { .. } => StatusCode::PAYLOAD_TOO_LARGE,
            ApiError::BodyTimeout { .. } => StatusCode::REQUEST_TIMEOUT,
            ApiError::RouteNotFound { .. } => StatusCode::NOT_FOUND,
            ApiError::MethodNotAllowed { .. } => StatusCode::METHOD_NOT_ALLOWED,
        }
    }

    fn envelope(&self) -> ErrorEnvelope {
        match self {
            ApiError::Core(e) => ErrorEnvelope::from(e),
            other => ErrorEnvelope { error: ErrorBody { code: other.code(), message: other.to_string(), details: Vec::<Detail>::new() } },
        }
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let status = self.status();
        if status.is_server_error() && status != StatusCode::SERVICE_UNAVAILABLE {
            tracing::error!(code = self.code(), "{self}");
        } else {
            tracing::debug!(code = self.code(), "{self}");
        }
        let mut resp = json_response(status, &self.envelope());
        if let ApiError::Core(e) = &self {
            if let Some(s) = e.retry_after() {
                resp.headers_mut().insert(header::RETRY_AFTER, HeaderValue::from(s));
            }
        }
        resp
    }
}

fn json_response<T: Serialize>(status: StatusCode, body: &T) -> Response {
    match serde_json::to_vec(body) {
        Ok(bytes) => (status, [(header::CONTENT_TYPE, "application/json")], bytes).into_response(),
        Err(e) => (StatusCode::INTERNAL_SERVER_ERROR, format!("cannot serialize the response: {e}")).into_response(),
    }
}

/// A JSON body under the server's size and time limits, whose every rejection is an API error
/// (axum's own `Json` answers plain text and insists on a content type; curl's `-d` sends a form type).
pub struct JsonBody<T>(pub T);

/// Bodies above this are parsed on the blocking pool: a 4 MiB scene takes tens of milliseconds to parse, which
/// would stall every other connection served by the same async worker.
const PARSE_INLINE_MAX: usize = 64 * 1024;

impl<T: DeserializeOwned + Send + 'static> FromRequest<AppState> for JsonBody<T> {
    type Rejection = ApiError;

    async fn from_request(req: Request, st: &AppState) -> Result<Self, ApiError> {
        let bytes = read_body(req.into_body(), st).await?;
        let parsed = if bytes.len() <= PARSE_INLINE_MAX {
            json::parse(&bytes)
        } else {
            tokio::task::spawn_blocking(move || json::parse(&bytes))
                .await
                .unwrap_or_else(|e| Err(PredictError::Internal { message: format!("parse task failed: {e}") }))
        };
        Ok(JsonBody(parsed?))
    }
}

async fn read_body(body: Body, st: &AppState) -> Result<bytes::Bytes, ApiError> {
    let limit = st.max_body_bytes;
    match tokio::time::timeout(st.body_timeout, axum::body::to_bytes(body, limit)).await {
        Err(_) => Err(ApiError::BodyTimeout { seconds: st.body_timeout.as_secs() }),
        Ok(Ok(bytes)) => Ok(bytes),
        Ok(Err(e)) => {
            let too_large = std::error::Error::source(&e).is_some_and(|s| s.is::<http_body_util::LengthLimitError>());
            Err(if too_large {
                ApiError::BodyTooLarge { limit }
            } else {
                ApiError::Core(PredictError::MalformedJson { reason: format!("the body could not be read: {e}") })
            })
        }
    }
}

/// The model a response was computed with, for the request metrics.
#[derive(Clone)]
struct ModelLabel(String);

fn forecast_response(json: Vec<u8>, model: String, serialize_started: Instant) -> Response {
    histogram!(m::SERIALIZATION_SECONDS).record(serialize_started.elapsed().as_secs_f64());
    let mut resp = (StatusCode::OK, [(header::CONTENT_TYPE, "application/json")], json).into_response();
    resp.extensions_mut().insert(ModelLabel(model));
    resp
}

async fn predict(State(st): State<AppState>, JsonBody(req): JsonBody<PredictRequest>) -> Result<Response, ApiError> {
    let forecast = st.predictor.predict(req).await?;
    let started = Instant::now();
    let json = json::forecast(&forecast);
    Ok(forecast_response(json, forecast.model, started))
}

async fn predict_batch(State(st): State<AppState>, JsonBody(batch): JsonBody<BatchRequest>) -> Result<Response, ApiError> {
    let scenes = batch.scenes.iter().map(|raw| json::parse::<PredictRequest>(raw.get().as_bytes())).collect();
    let results = st.predictor.predict_batch(scenes).await?;
    let mut models: Vec<&str> = results.iter().filter_map(|r| r.as_ref().ok().map(|f| f.model.as_str())).collect();
    models.dedup();
    let label = match models.as_slice() {
        [one] => one.to_string(),
        [] => "none".to_string(),
        _ => "mixed".to_string(),
    };
    let started = Instant::now();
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
    Ok(forecast_response(json, label, started))
}

async fn list_models(State(st): State<AppState>) -> Response {
    json_response(StatusCode::OK, &st.predictor.registry().catalog())
}

async fn get_model(State(st): State<AppState>, Path(name): Path<String>) -> Result<Response, ApiError> {
    let model = st.predictor.registry().resolve(Some(&name))?;
    Ok(json_response(StatusCode::OK, model.info()))
}

async fn healthz() -> Response {
    json_response(StatusCode::OK, &serde_json::json!({"status": "ok"}))
}

async fn readyz(State(st): State<AppState>) -> Result<Response, ApiError> {
    if st.draining.load(Ordering::SeqCst) {
        return Err(PredictError::ShuttingDown.into());
    }
    let models = st.predictor.registry().models().count();
    Ok(json_response(StatusCode::OK, &serde_json::json!({"status": "ready", "models": models})))
}

async fn metrics_text(State(st): State<AppState>) -> Response {
    ([(header::CONTENT_TYPE, "text/plain; version=0.0.4")], st.metrics.render()).into_response()
}

async fn openapi() -> Response {
    ([(header::CONTENT_TYPE, "application/yaml")], OPENAPI_YAML).into_response()
}

async fn not_found(method: Method, uri: Uri) -> ApiError {
    ApiError::RouteNotFound { method: method.to_string(), path: uri.path().to_string() }
}

async fn method_not_allowed(method: Method, uri: Uri) -> ApiError {
    ApiError::MethodNotAllowed { method: method.to_string(), path: uri.path().to_string() }
}

async fn debug_panic() -> Response {
    panic!("panic requested through the debug route");
}

/// Request counts and latency by route template (not the raw path: ids would explode the label set).
async fn track(req: Request, next: Next) -> Response {
    let route = req.extensions().get::<MatchedPath>().map_or_else(|| "unmatched".to_string(), |p| p.as_str().to_string());
    let mut tracked = Tracked::new(route);
    let resp = next.run(req).await;
    let model = resp.extensions().get::<ModelLabel>().map_or_else(|| "none".to_string(), |l| l.0.clone());
    tracked.finish(model, resp.status().as_u16());
    resp
}

/// A request in the metrics from its start: counted in the in-flight gauge until dropped, and in the request
/// count with its status, or with 499 (nginx's "client closed request") when the client went away first and the
/// handler was dropped before it answered.
struct Tracked {
    route: String,
    started: Instant,
    answered: Option<(String, u16)>,
}

impl Tracked {
    fn new(route: String) -> Self {
        gauge!(m::IN_FLIGHT, "transport" => "http").increment(1.0);
        Tracked { route, started: Instant::now(), answered: None }
    }

    fn finish(&mut self, model: String, status: u16) {
        self.answered = Some((model, status));
    }
}

/// The status of a request whose client closed the connection before the answer.
pub const CLIENT_CLOSED: u16 = 499;

impl Drop for Tracked {
    fn drop(&mut self) {
        gauge!(m::IN_FLIGHT, "transport" => "http").decrement(1.0);
        let (model, status) = self.answered.take().unwrap_or_else(|| ("none".to_string(), CLIENT_CLOSED));
        let route = std::mem::take(&mut self.route);
        counter!(m::REQUESTS, "route" => route.clone(), "model" => model, "status" => status.to_string(), "transport" => "http").increment(1);
        histogram!(m::REQUEST_SECONDS, "route" => route, "transport" => "http").record(self.started.elapsed().as_secs_f64());
    }
}

fn panic_response(err: Box<dyn Any + Send + 'static>) -> Response {
    tracing::error!(panic = %panic_message(err.as_ref()), "handler panicked");
    ApiError::Core(PredictError::Internal { message: "the server hit a bug; it has been logged".to_string() }).into_response()
}

/// Request ids for requests that bring none: a per-process random prefix and a counter, unique enough to grep.
#[derive(Clone)]
struct MakeId {
    prefix: u32,
    next: Arc<AtomicU64>,
}

impl MakeRequestId for MakeId {
    fn make_request_id<B>(&mut self, _: &axum::http::Request<B>) -> Option<RequestId> {
        let n = self.next.fetch_add(1, Ordering::Relaxed);
        HeaderValue::from_str(&format!("{:08x}-{n:08}", self.prefix)).ok().map(RequestId::new)
    }
}

/// Longest `x-request-id` accepted from a client; longer ones (or ones with other than visible ASCII) are
/// replaced by one of ours, and the answer says so in `x-request-id-replaced`.
pub const MAX_REQUEST_ID_LEN: usize = 128;

async fn sanitize_request_id(mut req: Request, next: Next) -> Response {
    let bad = req.headers().get("x-request-id").map(|v| v.is_empty() || v.len() > MAX_REQUEST_ID_LEN || !v.as_bytes().iter().all(|b| b.is_ascii_graphic()));
    if bad != Some(true) {
        return next.run(req).await;
    }
    req.headers_mut().remove("x-request-id");
    let mut resp = next.run(req).await;
    let note = format!("the x-request-id sent was not 1 to {MAX_REQUEST_ID_LEN} visible ASCII characters; this answer's x-request-id is the server's");
    resp.headers_mut().insert("x-request-id-replaced", HeaderValue::from_str(&note).expect("ASCII"));
    resp
}

/// While draining, every answer carries `Connection: close`: a keep-alive client then opens a fresh connection for
/// its next request (which the listener still accepts during the drain delay) instead of reusing one that the
/// server is about to close, which would race the close and lose the request.
async fn close_when_draining(State(st): State<AppState>, req: Request, next: Next) -> Response {
    let mut resp = next.run(req).await;
    if st.draining.load(Ordering::SeqCst) {
        resp.headers_mut().insert(header::CONNECTION, HeaderValue::from_static("close"));
    }
    resp
}

/// Refuses a prediction request at once when `in_flight` are already being handled, before its body is read.
async fn limit_in_flight(State(st): State<AppState>, req: Request, next: Next) -> Response {
    match st.in_flight.clone().try_acquire_owned() {
        Ok(_permit) => next.run(req).await,
        Err(_) => {
            counter!(m::REJECTED, "reason" => "in_flight_limit").increment(1);
            ApiError::Core(PredictError::Overloaded { reason: "too many requests in flight", retry_after_s: 1 }).into_response()
        }
    }
}

pub fn router(st: AppState, debug_routes: bool) -> Router {
    // Probes and metrics stay outside the in-flight limit: an overloaded server must still say so.
    let predictions = Router::new()
        .route("/v1/predict", post(predict))
        .route("/v1/predict/batch", post(predict_batch))
        .route("/v1/synth", get(crate::viewer::synth))
        .route_layer(middleware::from_fn_with_state(st.clone(), limit_in_flight));
    let mut api = predictions
        .route("/v1/models", get(list_models))
        .route("/v1/models/{name}", get(get_model))
        .route("/healthz", get(healthz))
        .route("/readyz", get(readyz))
        .route("/metrics", get(metrics_text))
        .route("/openapi.yaml", get(openapi))
        .route("/", get(crate::viewer::index));
    if debug_routes {
        api = api.route("/v1/debug/panic", post(debug_panic));
    }
    let make_id = MakeId { prefix: rand::random(), next: Arc::new(AtomicU64::new(1)) };
    let trace = TraceLayer::new_for_http()
        .make_span_with(|req: &axum::http::Request<Body>| {
            let id = req.headers().get("x-request-id").and_then(|v| v.to_str().ok()).unwrap_or("-");
            tracing::info_span!("request", method = %req.method(), path = %req.uri().path(), request_id = %id)
        })
        .on_request(())
        .on_response(DefaultOnResponse::new().level(Level::INFO).latency_unit(LatencyUnit::Micros));
    api.fallback(not_found)
        .method_not_allowed_fallback(method_not_allowed)
        // Panics are caught inside the metrics layer, so that they are counted as the 500s they become.
        .layer(CatchPanicLayer::custom(panic_response))
        .layer(middleware::from_fn(track))
        .layer(middleware::from_fn_with_state(st.clone(), close_when_draining))
        .layer(ServiceBuilder::new().layer(SetRequestIdLayer::x_request_id(make_id)).layer(trace).layer(PropagateRequestIdLayer::x_request_id()))
        // Outermost: an oversized or garbled id never reaches the logs or the answer.
        .layer(middleware::from_fn(sanitize_request_id))
        .with_state(st)
}

/// Serves until `shutdown`, then drains (`shutdown::serve_and_drain`): `/readyz` answers 503 from the start of
/// the drain delay.
pub async fn serve(listener: tokio::net::TcpListener, app: Router, draining: Arc<AtomicBool>, shutdown: Shutdown, drain: Drain) -> anyhow::Result<()> {
    let serve = |close: tokio::sync::oneshot::Receiver<()>| async move {
        axum::serve(listener, app)
            .with_graceful_shutdown(async {
                let _ = close.await;
            })
            .await?;
        Ok(())
    };
    let announce = async move { draining.store(true, Ordering::SeqCst) };
    shutdown::serve_and_drain("http", serve, shutdown, announce, drain).await
}
