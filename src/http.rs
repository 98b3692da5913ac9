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
use tower_http::compression::CompressionLayer;
use tower_http::decompression::RequestDecompressionLayer;
use tower_http::request_id::{MakeRequestId, PropagateRequestIdLayer, RequestId, SetRequestIdLayer};
use tower_http::trace::{DefaultOnResponse, TraceLayer};
use tower_http::LatencyUnit;
use tracing::Level;

use crate::admission::{receive_error, Place, Places, ReceiveBudget, ReceiveError};
use crate::auth::{ApiKeys, AuthError};
use crate::conn::{self, ConnConfig};
use crate::error::{panic_message, Detail, ErrorBody, ErrorEnvelope, ErrorKind, PredictError};
use crate::json;
use crate::metrics as m;
use crate::predict::Predictor;
use crate::reload::Reload;
use crate::scene::{BatchRequest, PredictRequest};
use crate::shutdown::{self, Drain, Shutdown};
use crate::telemetry;

/// Every route of the native API, as openapi.yaml must list it (a test holds the two together); the Open Inference
/// Protocol's are `v2::http::ROUTES`, specified by that protocol.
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

pub const OPENAPI_YAML: &str = include_str!("../openapi.yaml");

#[derive(Clone)]
pub struct AppState {
    pub predictor: Predictor,
    pub metrics: PrometheusHandle,
    /// Set on SIGTERM: /readyz answers 503 so that load balancers stop sending before the listener closes.
    pub draining: Arc<AtomicBool>,
    pub max_body_bytes: usize,
    /// Bodies being received: their bytes, their rate (shared with gRPC).
    pub receive: ReceiveBudget,
    /// Requests whose body has arrived, until answered (shared with gRPC).
    pub places: Places,
    pub keys: ApiKeys,
    /// Origins allowed to call from a browser page hosted elsewhere (CORS); empty: none.
    pub cors_origins: Vec<HeaderValue>,
    /// `/metrics` is served on its own listener (`--metrics-addr`), not on this one.
    pub metrics_elsewhere: bool,
    /// `--admin-routes`: POST /v1/admin/reload asks this for a reload.
    pub admin_reload: Option<Reload>,
}

/// The statuses of core errors, by kind.
pub fn status_of(e: &PredictError) -> StatusCode {
    match e.kind() {
        ErrorKind::Malformed => StatusCode::BAD_REQUEST,
        ErrorKind::UnknownModel => StatusCode::NOT_FOUND,
        ErrorKind::SceneRule => StatusCode::UNPROCESSABLE_ENTITY,
        ErrorKind::Conflict => StatusCode::CONFLICT,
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
    #[error("{reason}; send the body in one go, or faster")]
    BodyTimeout { reason: String },
    #[error(transparent)]
    Auth(#[from] AuthError),
    #[error("no route {method} {path}; see GET /openapi.yaml for the API")]
    RouteNotFound { method: String, path: String },
    #[error("method {method} is not allowed on {path}")]
    MethodNotAllowed { method: String, path: String },
    #[error("the request body is encoded as {encoding:?}; send it as is, or as gzip or zstd (Content-Encoding)")]
    UnsupportedEncoding { encoding: String },
}

impl ApiError {
    /// The codes of the HTTP-only cases; the core's are `PredictError::CODES`.
    pub const CODES: &'static [&'static str] =
        &["body_too_large", "body_timeout", "route_not_found", "method_not_allowed", "api_key_missing", "api_key_unknown", "unsupported_content_encoding"];

    pub fn code(&self) -> &'static str {
        match self {
            ApiError::Core(e) => e.code(),
            ApiError::BodyTooLarge { .. } => Self::CODES[0],
            ApiError::BodyTimeout { .. } => Self::CODES[1],
            ApiError::RouteNotFound { .. } => Self::CODES[2],
            ApiError::MethodNotAllowed { .. } => Self::CODES[3],
            ApiError::Auth(e) => e.code(),
            ApiError::UnsupportedEncoding { .. } => Self::CODES[6],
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
            ApiError::Auth(_) => StatusCode::UNAUTHORIZED,
            ApiError::UnsupportedEncoding { .. } => StatusCode::UNSUPPORTED_MEDIA_TYPE,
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
        match &self {
            ApiError::Core(e) => {
                if let Some(s) = e.retry_after() {
                    resp.headers_mut().insert(header::RETRY_AFTER, HeaderValue::from(s));
                }
            }
            ApiError::Auth(_) => {
                resp.headers_mut().insert(header::WWW_AUTHENTICATE, HeaderValue::from_static("Bearer realm=\"pedcast\""));
            }
            // RFC 9110 §15.5.16: a 415 for a content coding lists the codings the server takes.
            ApiError::UnsupportedEncoding { .. } => {
                resp.headers_mut().insert(header::ACCEPT_ENCODING, HeaderValue::from_static(REQUEST_ENCODINGS));
            }
            _ => {}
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
/// (axum's own `Json` answers plain text and insists on a content type; curl's `-d` sends a form type), and the
/// prediction place it took once it had arrived.
pub struct JsonBody<T>(pub T, Place);

/// Bodies above this are parsed on the blocking pool: a 4 MiB scene takes tens of milliseconds to parse, which
/// would stall every other connection served by the same async worker.
const PARSE_INLINE_MAX: usize = 64 * 1024;

impl<T: DeserializeOwned + Send + 'static> FromRequest<AppState> for JsonBody<T> {
    type Rejection = ApiError;

    async fn from_request(req: Request, st: &AppState) -> Result<Self, ApiError> {
        // `decompress` (RequestDecompressionLayer) has decoded gzip and zstd bodies and removed their header; any
        // other coding is still named here.
        if let Some(encoding) = req.headers().get(header::CONTENT_ENCODING).filter(|v| !v.as_bytes().eq_ignore_ascii_case(b"identity")) {
            return Err(ApiError::UnsupportedEncoding { encoding: String::from_utf8_lossy(encoding.as_bytes()).into_owned() });
        }
        let bytes = read_body(req.into_body(), st).await?;
        let place = st.places.take()?;
        let parsed = if bytes.len() <= PARSE_INLINE_MAX {
            json::parse(&bytes)
        } else {
            tokio::task::spawn_blocking(move || json::parse(&bytes))
                .await
                .unwrap_or_else(|e| Err(PredictError::Internal { message: format!("parse task failed: {e}") }))
        };
        Ok(JsonBody(parsed?, place))
    }
}

/// The content codings a request body may come in (`Content-Encoding`), besides none.
pub const REQUEST_ENCODINGS: &str = "gzip, zstd";

/// A body as it arrives, or decoded from gzip or zstd as it arrives: the size limit, the receive budget and the
/// rate apply to the decoded bytes, so that a small compressed body that inflates past `--max-body-bytes` is
/// refused with 413 once the limit's worth has been decoded, never decoded whole.
pub(crate) async fn read_body(body: Body, st: &AppState) -> Result<bytes::Bytes, ApiError> {
    let limit = st.max_body_bytes;
    match axum::body::to_bytes(Body::new(st.receive.receive(body)), limit).await {
        Ok(bytes) => Ok(bytes),
        Err(e) => {
            let source = std::error::Error::source(&e);
            if source.is_some_and(|s| s.is::<http_body_util::LengthLimitError>()) {
                return Err(ApiError::BodyTooLarge { limit });
            }
            Err(match source.and_then(receive_error) {
                Some(ReceiveError::BudgetFull) => ApiError::Core(ReceiveError::overloaded()),
                Some(late) => ApiError::BodyTimeout { reason: late.to_string() },
                None => ApiError::Core(PredictError::MalformedJson { reason: format!("the body could not be read: {e}") }),
            })
        }
    }
}

/// The model a response was computed with, for the request metrics.
#[derive(Clone)]
pub(crate) struct ModelLabel(pub(crate) String);

fn forecast_response(json: Vec<u8>, model: String, serialize_started: Instant) -> Response {
    histogram!(m::SERIALIZATION_SECONDS).record(serialize_started.elapsed().as_secs_f64());
    let mut resp = (StatusCode::OK, [(header::CONTENT_TYPE, "application/json")], json).into_response();
    resp.extensions_mut().insert(ModelLabel(model));
    resp
}

async fn predict(State(st): State<AppState>, JsonBody(req, _place): JsonBody<PredictRequest>) -> Result<Response, ApiError> {
    let forecast = st.predictor.predict(req).await?;
    let started = Instant::now();
    let json = tracing::debug_span!("serialize", format = "json").in_scope(|| json::forecast(&forecast));
    Ok(forecast_response(json, forecast.model, started))
}

async fn predict_batch(State(st): State<AppState>, JsonBody(batch, _place): JsonBody<BatchRequest>) -> Result<Response, ApiError> {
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
    Ok(forecast_response(json, label, started))
}

async fn list_models(State(st): State<AppState>) -> Response {
    let (registry, last_reload) = (st.predictor.registry(), st.predictor.last_reload());
    let mut catalog = registry.catalog();
    catalog.last_reload = last_reload.as_ref();
    json_response(StatusCode::OK, &catalog)
}

async fn get_model(State(st): State<AppState>, Path(name): Path<String>) -> Result<Response, ApiError> {
    let registry = st.predictor.registry();
    Ok(json_response(StatusCode::OK, registry.resolve(Some(&name))?.info()))
}

/// Reloads the models folder as SIGHUP does and answers with the outcome (the `last_reload` of `GET /v1/models`).
async fn admin_reload(State(st): State<AppState>) -> Result<Response, ApiError> {
    let reload = st.admin_reload.as_ref().expect("the route exists only with a Reload");
    Ok(json_response(StatusCode::OK, &reload.models("POST /v1/admin/reload").await?))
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
    // On the request span (the trace layer's, outside this one): its log line and exported attributes.
    let span = tracing::Span::current();
    span.record("model", model.as_str()).record("status", resp.status().as_u16());
    if resp.status().is_server_error() {
        span.record("otel.status_code", "error");
    }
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

/// A prediction place for a request without a body (`/v1/synth`), refused at once when all are taken.
async fn take_place(State(st): State<AppState>, req: Request, next: Next) -> Response {
    match st.places.take() {
        Ok(_place) => next.run(req).await,
        Err(e) => ApiError::Core(e).into_response(),
    }
}

/// With `--api-keys-file`, every route but the probes, the viewer page and the spec needs a key.
async fn require_key(State(st): State<AppState>, req: Request, next: Next) -> Response {
    match st.keys.check(req.headers().get(header::AUTHORIZATION).map(HeaderValue::as_bytes)) {
        Ok(()) => next.run(req).await,
        Err(e) => {
            counter!(m::AUTH_FAILURES, "transport" => "http").increment(1);
            ApiError::Auth(e).into_response()
        }
    }
}

pub fn router(st: AppState, debug_routes: bool) -> Router {
    // Probes and metrics stay outside the prediction places: an overloaded server must still say so.
    let mut keyed = Router::new()
        .route("/v1/predict", post(predict))
        .route("/v1/predict/batch", post(predict_batch))
        .route("/v1/synth", get(crate::viewer::synth).route_layer(middleware::from_fn_with_state(st.clone(), take_place)))
        .route("/v1/models", get(list_models))
        .route("/v1/models/{name}", get(get_model))
        // The Open Inference Protocol (KServe V2) beside the native API: src/v2/http.rs.
        .merge(crate::v2::http::keyed_routes());
    if !st.metrics_elsewhere {
        keyed = keyed.route("/metrics", get(metrics_text));
    }
    if debug_routes {
        keyed = keyed.route("/v1/debug/panic", post(debug_panic));
    }
    if st.admin_reload.is_some() {
        keyed = keyed.route("/v1/admin/reload", post(admin_reload));
    }
    if st.keys.enabled() {
        keyed = keyed.route_layer(middleware::from_fn_with_state(st.clone(), require_key));
    }
    let api = keyed
        .merge(crate::v2::http::open_routes())
        .route("/healthz", get(healthz))
        .route("/readyz", get(readyz))
        .route("/openapi.yaml", get(openapi))
        .route("/", get(crate::viewer::index));
    let make_id = MakeId { prefix: rand::random(), next: Arc::new(AtomicU64::new(1)) };
    let trace = TraceLayer::new_for_http()
        .make_span_with(|req: &axum::http::Request<Body>| {
            let id = req.headers().get("x-request-id").and_then(|v| v.to_str().ok()).unwrap_or("-");
            macro_rules! request_span {
                ($target:expr) => {
                    tracing::info_span!(
                        target: $target,
                        "request",
                        method = %req.method(),
                        path = %req.uri().path(),
                        request_id = %id,
                        trace_id = tracing::field::Empty,
                        model = tracing::field::Empty,
                        status = tracing::field::Empty,
                        otel.name = tracing::field::Empty,
                        otel.kind = tracing::field::Empty,
                        otel.status_code = tracing::field::Empty,
                    )
                };
            }
            // The API's routes are exported; probes, metrics, the spec and the viewer page are logged only (a load
            // balancer's checks would otherwise fill the traces).
            let span = if req.uri().path().starts_with("/v1/") { request_span!("pedcast::http") } else { request_span!(telemetry::LOGGED_ONLY) };
            let route = || format!("{} {}", req.method(), req.extensions().get::<MatchedPath>().map_or("unmatched", |p| p.as_str()));
            telemetry::continue_trace(&span, route, req.headers());
            span
        })
        .on_request(())
        .on_response(DefaultOnResponse::new().level(Level::INFO).latency_unit(LatencyUnit::Micros));
    let api = api
        .fallback(not_found)
        .method_not_allowed_fallback(method_not_allowed)
        // Panics are caught inside the metrics layer, so that they are counted as the 500s they become.
        .layer(CatchPanicLayer::custom(panic_response))
        .layer(middleware::from_fn(track))
        .layer(middleware::from_fn_with_state(st.clone(), close_when_draining))
        .layer(ServiceBuilder::new().layer(SetRequestIdLayer::x_request_id(make_id)).layer(trace).layer(PropagateRequestIdLayer::x_request_id()))
        // Answers in gzip or zstd when the client accepts one (Accept-Encoding), bodies decoded from them
        // (Content-Encoding; `JsonBody` refuses other codings with 415 and reads the decoded bytes under the limit).
        .layer(compression())
        .layer(RequestDecompressionLayer::new().gzip(true).zstd(true).pass_through_unaccepted(true))
        // Outermost: an oversized or garbled id never reaches the logs or the answer.
        .layer(middleware::from_fn(sanitize_request_id));
    let api = match cors(&st.cors_origins) {
        // Outside the key check: a browser's preflight carries no credentials.
        Some(cors) => api.layer(cors),
        None => api,
    };
    api.with_state(st)
}

/// gzip or zstd answers for clients that accept them (tower-http's default predicate: not for bodies under 32
/// bytes, images, gRPC or event streams), at the fastest levels (gzip 1, zstd 1): a typical answer is 55 kB of
/// numbers, which gzip 6 shrinks to 38% instead of 46% but at several times the CPU of gzip 1, and that CPU is
/// the inference's (bench/compression.md).
fn compression() -> CompressionLayer {
    CompressionLayer::new().gzip(true).zstd(true).quality(tower_http::CompressionLevel::Fastest)
}

/// Answers preflights and adds the CORS headers for the allowed origins, nothing for others.
fn cors(origins: &[HeaderValue]) -> Option<tower_http::cors::CorsLayer> {
    use tower_http::cors::{AllowOrigin, CorsLayer};
    if origins.is_empty() {
        return None;
    }
    Some(
        CorsLayer::new()
            .allow_origin(AllowOrigin::list(origins.iter().cloned()))
            .allow_methods([Method::GET, Method::POST])
            .allow_headers([
                header::CONTENT_TYPE,
                header::CONTENT_ENCODING,
                header::AUTHORIZATION,
                header::HeaderName::from_static("x-request-id"),
                header::HeaderName::from_static("traceparent"),
                header::HeaderName::from_static("tracestate"),
            ])
            .expose_headers([header::RETRY_AFTER, header::HeaderName::from_static("x-request-id")])
            .max_age(Duration::from_secs(600)),
    )
}

/// The router of `--metrics-addr`: `/metrics` alone, without keys (keep that address off the public network).
pub fn metrics_router(handle: PrometheusHandle) -> Router {
    Router::new()
        .route("/metrics", get(move || async move { ([(header::CONTENT_TYPE, "text/plain; version=0.0.4")], handle.render()).into_response() }))
        .layer(compression())
}

/// Serves until `shutdown`, then drains (`shutdown::serve_and_drain`): `/readyz` answers 503 from the start of
/// the drain delay.
pub async fn serve(
    listener: tokio::net::TcpListener,
    app: Router,
    conns: ConnConfig,
    draining: Arc<AtomicBool>,
    shutdown: Shutdown,
    drain: Drain,
) -> anyhow::Result<()> {
    let serve = |close: tokio::sync::oneshot::Receiver<()>| conn::serve(listener, app, conns, close);
    let announce = async move { draining.store(true, Ordering::SeqCst) };
    shutdown::serve_and_drain("http", serve, shutdown, announce, drain).await
}
