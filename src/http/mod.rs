//! The REST adapter: JSON in, the core's answer out. No prediction logic lives here; errors become HTTP
//! statuses in exactly one place, `ApiError::status` (core errors by their kind, `status_of`).

mod api;
mod formats;
mod v1;
mod v2;
mod viewer;

pub use api::{status_of, ApiError, AppState, REQUEST_ENCODINGS};
pub use v1::{OPENAPI_YAML, ROUTES};

use std::any::Any;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;

use axum::body::Body;
use axum::extract::{MatchedPath, Request, State};
use axum::http::{header, HeaderValue, Method};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::Router;
use metrics::counter;
use metrics_exporter_prometheus::PrometheusHandle;
use tower::ServiceBuilder;
use tower_http::catch_panic::CatchPanicLayer;
use tower_http::compression::CompressionLayer;
use tower_http::decompression::RequestDecompressionLayer;
use tower_http::request_id::{MakeRequestId, PropagateRequestIdLayer, RequestId, SetRequestIdLayer};
use tower_http::trace::{DefaultOnResponse, TraceLayer};
use tower_http::LatencyUnit;
use tracing::Level;

use crate::error::{panic_message, PredictError};
use crate::metrics as m;
use crate::serve::conn::{self, ConnConfig};
use crate::serve::request::{InFlight, Recorded};
use crate::serve::shutdown::{self, Drain, Shutdown};
use crate::serve::telemetry;
use crate::serve::Draining;
use crate::validate::MAX_REQUEST_ID_LEN;
use api::ModelLabel;

/// Request counts and latency by route template (not the raw path: ids would explode the label set), with 499
/// (nginx's "client closed request") for a request whose client went away and whose handler was dropped before it
/// answered.
async fn track(req: Request, next: Next) -> Response {
    let route = req.extensions().get::<MatchedPath>().map_or_else(|| "unmatched".to_string(), |p| p.as_str().to_string());
    let _in_flight = InFlight::new("http");
    let mut recorded = Recorded::start("http", route, CLIENT_CLOSED);
    let resp = next.run(req).await;
    let model = resp.extensions().get::<ModelLabel>().map_or_else(|| "none".to_string(), |l| l.0.clone());
    // On the request span (the trace layer's, outside this one): its log line and exported attributes.
    let span = tracing::Span::current();
    span.record("model", model.as_str()).record("status", resp.status().as_u16());
    if resp.status().is_server_error() {
        span.record("otel.status_code", "error");
    }
    recorded.answer(model, resp.status().as_u16());
    resp
}

/// The status of a request whose client closed the connection before the answer.
pub const CLIENT_CLOSED: &str = "499";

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

/// An `x-request-id` longer than `MAX_REQUEST_ID_LEN` (or with other than visible ASCII) is replaced by one of ours,
/// and the answer says so in `x-request-id-replaced`: proxies set this header, so a bad one is not the client's
/// error (gRPC's `request_id`, a field of the client's message, is refused instead).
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
    if st.shared.draining.is_announced() {
        resp.headers_mut().insert(header::CONNECTION, HeaderValue::from_static("close"));
    }
    resp
}

/// A prediction place for a request without a body (`/v1/synth`), refused at once when all are taken.
async fn take_place(State(st): State<AppState>, req: Request, next: Next) -> Response {
    match st.predictor.admit() {
        Ok(_admitted) => next.run(req).await,
        Err(e) => ApiError::Core(e).into_response(),
    }
}

/// With `--api-keys-file`, every route but the probes, the viewer page and the spec needs a key.
async fn require_key(State(st): State<AppState>, req: Request, next: Next) -> Response {
    match st.shared.keys.check(req.headers().get(header::AUTHORIZATION).map(HeaderValue::as_bytes)) {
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
        .route("/v1/predict", post(v1::predict))
        .route("/v1/predict/batch", post(v1::predict_batch))
        .route("/v1/synth", get(crate::http::viewer::synth).route_layer(middleware::from_fn_with_state(st.clone(), take_place)))
        .route("/v1/models", get(v1::list_models))
        .route("/v1/models/{name}", get(v1::get_model))
        // The Open Inference Protocol (KServe V2) beside the native API: src/http/v2.rs.
        .merge(crate::http::v2::keyed_routes());
    if !st.metrics_elsewhere {
        keyed = keyed.route("/metrics", get(v1::metrics_text));
    }
    if debug_routes {
        keyed = keyed.route("/v1/debug/panic", post(v1::debug_panic));
    }
    if st.admin_reload.is_some() {
        keyed = keyed.route("/v1/admin/reload", post(v1::admin_reload));
    }
    if st.shared.keys.enabled() {
        keyed = keyed.route_layer(middleware::from_fn_with_state(st.clone(), require_key));
    }
    let api = keyed
        .merge(crate::http::v2::open_routes())
        .route("/healthz", get(v1::healthz))
        .route("/readyz", get(v1::readyz))
        .route("/openapi.yaml", get(v1::openapi))
        .route("/", get(crate::http::viewer::index));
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
        .fallback(v1::not_found)
        .method_not_allowed_fallback(v1::method_not_allowed)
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
    draining: Draining,
    shutdown: Shutdown,
    drain: Drain,
) -> anyhow::Result<()> {
    let serve = |close: tokio::sync::oneshot::Receiver<()>| conn::serve(listener, app, conns, close);
    let announce = async move { draining.announce() };
    shutdown::serve_and_drain("http", serve, shutdown, announce, drain).await
}
