//! The gRPC adapter (`proto/pedcast/v1/predictor.proto`): protobuf in, the core's answer out. Like `http`, it
//! holds no prediction logic: it converts messages to and from the core's types, calls the `Predictor`, and maps
//! errors to gRPC statuses in exactly one place, `status_of`. Beside the `pedcast.v1.Predictor` service it serves
//! `grpc.health.v1.Health` and server reflection (v1 and v1alpha).

use std::collections::HashMap;
use std::future::Future;
use std::pin::Pin;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use futures_util::{Stream, StreamExt};
use metrics::{counter, gauge, histogram};
use prost::Message;
use tonic::codec::CompressionEncoding;
use tonic::{Code, Request, Response, Status, Streaming};
use tonic_health::pb::health_server::HealthServer;
use tonic_health::server::{HealthReporter, HealthService};
use tonic_health::ServingStatus;
use tonic_types::{ErrorDetails, FieldViolation, StatusExt};
use tracing::Instrument;

use crate::admission::{receive_error, Places, ReceiveBudget, ReceiveError};
use crate::auth::{ApiKeys, AuthError};
use crate::conn::{self, ConnConfig};
use crate::engine::ModelInfo;
use crate::error::{panic_message, ErrorKind, PredictError};
use crate::metrics as m;
use crate::predict::Predictor;
use crate::scene::{self, AgentId, AgentKind, Forecast};
use crate::shutdown::{self, Drain, Shutdown};
use crate::telemetry;

/// The generated messages, client and server of `pedcast.v1` (from build.rs, into OUT_DIR).
pub mod pb {
    tonic::include_proto!("pedcast.v1");
    /// The proto and its imports, with comments, for the reflection service.
    pub const FILE_DESCRIPTOR_SET: &[u8] = tonic::include_file_descriptor_set!("pedcast_descriptor");
}

use pb::predictor_server::{Predictor as PredictorRpc, PredictorServer};
use pb::AgentType;

/// The health service name of the prediction service (besides "", the server as a whole).
pub const SERVICE_NAME: &str = "pedcast.v1.Predictor";
/// The domain of every `google.rpc.ErrorInfo` the server sends; its `reason` is the REST error code.
pub const ERROR_DOMAIN: &str = "pedcast";

// ---------------------------------------------------------------------------------------------- errors

/// The one mapping from core errors to gRPC codes.
pub fn code_of(e: &PredictError) -> Code {
    match e.kind() {
        ErrorKind::Malformed | ErrorKind::SceneRule => Code::InvalidArgument,
        ErrorKind::Overloaded => Code::ResourceExhausted,
        ErrorKind::UnknownModel => Code::NotFound,
        ErrorKind::ShuttingDown => Code::Unavailable,
        ErrorKind::DeadlineExceeded => Code::DeadlineExceeded,
        ErrorKind::Conflict => Code::FailedPrecondition,
        ErrorKind::Bug => Code::Internal,
    }
}

/// The status a client gets for a core error: its code, the same sentence as REST, and as details an ErrorInfo
/// (reason = the REST code), a BadRequest with the REST details (field = path, description = reason) and, where
/// waiting helps, a RetryInfo.
pub fn status_of(e: &PredictError) -> Status {
    let code = code_of(e);
    if code == Code::Internal {
        tracing::error!(code = e.code(), "{e}");
    } else {
        tracing::debug!(code = e.code(), "{e}");
    }
    let mut details = ErrorDetails::new();
    details.set_error_info(e.code(), ERROR_DOMAIN, HashMap::new());
    let violations: Vec<FieldViolation> = e.details().into_iter().map(|d| FieldViolation::new(d.path, d.reason)).collect();
    if !violations.is_empty() {
        details.set_bad_request(violations);
    }
    if let Some(s) = e.retry_after() {
        details.set_retry_info(Some(Duration::from_secs(s)));
    }
    Status::with_error_details(code, e.to_string(), details)
}

/// A status as the `google.rpc.Status` message a stream response carries (the same bytes tonic sends in the
/// `grpc-status-details-bin` trailer of a unary call).
fn rpc_status(status: &Status) -> tonic_types::pb::Status {
    tonic_types::pb::Status::decode(status.details()).unwrap_or_else(|_| tonic_types::pb::Status {
        code: status.code() as i32,
        message: status.message().to_string(),
        details: Vec::new(),
    })
}

// ---------------------------------------------------------------------------------------------- conversions

fn agent_kind(t: i32) -> String {
    match AgentType::try_from(t) {
        Ok(AgentType::Pedestrian) => AgentKind::Pedestrian.as_str().to_string(),
        Ok(AgentType::Vehicle) => AgentKind::Vehicle.as_str().to_string(),
        Ok(AgentType::Cyclist) => AgentKind::Cyclist.as_str().to_string(),
        Ok(AgentType::Other) => AgentKind::Other.as_str().to_string(),
        // Not a kind the core knows: validation rejects it with unknown_agent_type at its path.
        Ok(AgentType::Unspecified) => AgentType::Unspecified.as_str_name().to_string(),
        Err(_) => t.to_string(),
    }
}

fn agent_type(kind: &str) -> AgentType {
    match AgentKind::parse(kind) {
        Some(AgentKind::Pedestrian) => AgentType::Pedestrian,
        Some(AgentKind::Vehicle) => AgentType::Vehicle,
        Some(AgentKind::Cyclist) => AgentType::Cyclist,
        Some(AgentKind::Other) => AgentType::Other,
        None => AgentType::Unspecified,
    }
}

fn id_text(id: &AgentId) -> String {
    match id {
        AgentId::Int(i) => i.to_string(),
        AgentId::Str(s) => s.clone(),
    }
}

/// A request as the core's scene request; every rule is checked by the core, as for REST.
pub fn to_core(req: pb::PredictRequest) -> scene::PredictRequest {
    scene::PredictRequest {
        model: (!req.model.is_empty()).then_some(req.model),
        num_samples: req.num_samples.map(i64::from),
        seed: req.seed,
        frames: req
            .frames
            .into_iter()
            .map(|f| scene::Frame {
                t: f.t,
                agents: f.agents.into_iter().map(|a| scene::Agent { id: AgentId::Str(a.id), kind: agent_kind(a.r#type), x: a.x, y: a.y }).collect(),
            })
            .collect(),
    }
}

/// A scene request (e.g. a REST body read with `json::parse`) as a gRPC request; for clients (the examples,
/// the load generator, the tests). Integer ids become their decimal text.
pub fn from_core(req: &scene::PredictRequest, request_id: impl Into<String>) -> pb::PredictRequest {
    pb::PredictRequest {
        request_id: request_id.into(),
        model: req.model.clone().unwrap_or_default(),
        num_samples: req.num_samples.map(|n| n.clamp(0, u32::MAX as i64) as u32),
        seed: req.seed,
        frames: req
            .frames
            .iter()
            .map(|f| pb::Frame {
                t: f.t,
                agents: f.agents.iter().map(|a| pb::Agent { id: id_text(&a.id), r#type: agent_type(&a.kind).into(), x: a.x, y: a.y }).collect(),
            })
            .collect(),
    }
}

/// A forecast as a response; positions are the REST response's numbers, each as the nearest f32.
pub fn to_pb(request_id: String, f: Forecast) -> pb::PredictResponse {
    let flat = |pts: &mut dyn Iterator<Item = &[f64; 2]>| pts.flat_map(|p| [p[0] as f32, p[1] as f32]).collect::<Vec<f32>>();
    pb::PredictResponse {
        request_id,
        model: f.model,
        model_version: f.model_version,
        dt: f.dt,
        t0: f.t0,
        horizon: f.horizon,
        num_samples: f.num_samples,
        seed: f.seed,
        pedestrians: f
            .pedestrians
            .iter()
            .map(|p| pb::PedestrianForecast {
                id: id_text(&p.id),
                observed_steps: p.observed_steps.into(),
                mean: flat(&mut p.mean.iter()),
                samples: flat(&mut p.samples.iter().flatten()),
            })
            .collect(),
        skipped: f
            .skipped
            .iter()
            .map(|s| pb::Skipped { id: id_text(&s.id), r#type: agent_type(&s.kind).into(), reason: s.reason.code().to_string() })
            .collect(),
        error: None,
    }
}

fn model_info(m: &ModelInfo) -> pb::ModelInfo {
    pb::ModelInfo {
        name: m.name.clone(),
        version: m.version.clone(),
        description: m.description.clone(),
        uses_vehicles: m.uses_vehicles,
        uses_social: m.uses_social,
        stochastic: m.stochastic,
        obs_len: m.obs_len as u32,
        pred_len: m.pred_len as u32,
        dt: m.dt,
        trained_on: m.trained_on.clone(),
        noise_dim: m.noise_dim as u32,
        use_for: m.use_for.clone().unwrap_or_default(),
    }
}

// ---------------------------------------------------------------------------------------------- the service

#[derive(Debug, Clone)]
pub struct GrpcConfig {
    /// Largest request message the server decodes; larger ones are refused with OUT_OF_RANGE.
    pub max_recv_bytes: usize,
    /// Largest response message the server encodes.
    pub max_send_bytes: usize,
    /// Requests of one PredictStream in flight at once (answers still go out in request order).
    pub stream_window: usize,
    /// Longest a PredictStream answer may wait for the client to read it; then the stream ends (DEADLINE_EXCEEDED)
    /// and what it held is freed.
    pub stream_send_timeout: Duration,
    /// Test hook (`--debug-routes`): a Predict with request_id "debug-panic" panics in its handler.
    pub debug_panic: bool,
}

/// What the gRPC server shares with REST: the same prediction places, receive budget and keys.
#[derive(Clone)]
pub struct Shared {
    pub places: Places,
    pub receive: ReceiveBudget,
    pub keys: ApiKeys,
}

/// The state the gRPC server shares with the rest of the process: the predictor and the health statuses. It is
/// made once the models are loaded (the gRPC port accepts only then), so every call finds a predictor.
#[derive(Clone)]
pub struct GrpcState {
    predictor: Predictor,
    health: HealthReporter,
    config: GrpcConfig,
    shared: Shared,
    /// Set when the listener closes in a drain: open PredictStreams stop reading, answer what they have read and
    /// end UNAVAILABLE, so that their clients move to another replica instead of holding this one until the drain
    /// timeout.
    streams_closing: tokio::sync::watch::Sender<bool>,
    /// Set with health NOT_SERVING: the Open Inference Protocol's ServerReady answers false.
    draining: Arc<AtomicBool>,
}

impl GrpcState {
    /// SERVING, for "" and the prediction service, until `draining`.
    pub async fn new(predictor: Predictor, config: GrpcConfig, shared: Shared) -> Self {
        let st = GrpcState {
            predictor,
            health: HealthReporter::new(),
            config,
            shared,
            streams_closing: tokio::sync::watch::Sender::new(false),
            draining: Arc::new(AtomicBool::new(false)),
        };
        st.set_health(ServingStatus::Serving).await;
        st
    }

    /// Draining: health NOT_SERVING (calls are still answered until the listener closes).
    pub async fn draining(&self) {
        self.draining.store(true, Ordering::SeqCst);
        self.set_health(ServingStatus::NotServing).await;
    }

    async fn set_health(&self, status: ServingStatus) {
        for name in ["", SERVICE_NAME] {
            self.health.set_service_status(name, status).await;
        }
    }
}

/// The gRPC calls being handled (an open stream counts once), as `pedcast_requests_in_flight{transport="grpc"}`;
/// dropped with the call, also when the client cancels it.
pub(crate) struct InFlight;

impl InFlight {
    pub(crate) fn new() -> Self {
        gauge!(m::IN_FLIGHT, "transport" => "grpc").increment(1.0);
        InFlight
    }
}

impl Drop for InFlight {
    fn drop(&mut self) {
        gauge!(m::IN_FLIGHT, "transport" => "grpc").decrement(1.0);
    }
}

/// One request in the request metrics, with its code, or `Cancelled` when the call (or the stream it came on)
/// was dropped before the answer.
pub(crate) struct Recorded {
    pub(crate) route: &'static str,
    pub(crate) started: Instant,
    pub(crate) answered: Option<(String, Code)>,
}

impl Drop for Recorded {
    fn drop(&mut self) {
        let (model, code) = self.answered.take().unwrap_or_else(|| ("none".to_string(), Code::Cancelled));
        counter!(m::REQUESTS, "route" => self.route, "model" => model, "status" => format!("{code:?}"), "transport" => "grpc").increment(1);
        histogram!(m::REQUEST_SECONDS, "route" => self.route, "transport" => "grpc").record(self.started.elapsed().as_secs_f64());
    }
}

/// One request through the core, in one of the prediction places shared with REST, answered as a response or as
/// the status `Predict` would fail with.
async fn predict_one(predictor: &Predictor, places: &Places, route: &'static str, req: pb::PredictRequest) -> Result<pb::PredictResponse, (String, Status)> {
    let mut recorded = Recorded { route, started: Instant::now(), answered: None };
    let request_id = req.request_id.clone();
    // One per message, under the call's span (`call_span`): a stream's messages are siblings.
    let span = tracing::debug_span!("predict", method = route, request_id = %request_id, model = tracing::field::Empty, code = tracing::field::Empty);
    let answer = match places.take() {
        Ok(_place) => predictor.predict(to_core(req)).instrument(span.clone()).await,
        Err(e) => Err(e),
    };
    match answer {
        Ok(forecast) => {
            span.record("model", forecast.model.as_str()).record("code", "Ok");
            recorded.answered = Some((forecast.model.clone(), Code::Ok));
            // The message the handler returns; tonic encodes it (protobuf, compression) as the answer is sent.
            Ok(tracing::debug_span!(parent: &span, "serialize", format = "protobuf").in_scope(|| to_pb(request_id, forecast)))
        }
        Err(e) => {
            let status = status_of(&e);
            span.record("code", tracing::field::debug(status.code()));
            recorded.answered = Some(("none".to_string(), status.code()));
            Err((request_id, status))
        }
    }
}

/// A spawned request of a stream, aborted when the stream is dropped before its answer is taken.
struct AbortOnDrop(tokio::task::JoinHandle<Result<pb::PredictResponse, Status>>);

impl Future for AbortOnDrop {
    type Output = Result<pb::PredictResponse, Status>;

    fn poll(mut self: Pin<&mut Self>, cx: &mut std::task::Context<'_>) -> std::task::Poll<Self::Output> {
        Pin::new(&mut self.0)
            .poll(cx)
            .map(|joined| joined.unwrap_or_else(|e| Err(status_of(&PredictError::Internal { message: format!("stream task failed: {e}") }))))
    }
}

impl Drop for AbortOnDrop {
    fn drop(&mut self) {
        self.0.abort();
    }
}

const PREDICT: &str = "/pedcast.v1.Predictor/Predict";
const PREDICT_STREAM: &str = "/pedcast.v1.Predictor/PredictStream";

type ResponseStream = Pin<Box<dyn Stream<Item = Result<pb::PredictResponse, Status>> + Send + 'static>>;

#[tonic::async_trait]
impl PredictorRpc for GrpcState {
    async fn predict(&self, request: Request<pb::PredictRequest>) -> Result<Response<pb::PredictResponse>, Status> {
        let _in_flight = InFlight::new();
        let predictor = &self.predictor;
        if self.config.debug_panic && request.get_ref().request_id == "debug-panic" {
            panic!("panic requested through the debug hook");
        }
        predict_one(predictor, &self.shared.places, PREDICT, request.into_inner()).await.map(Response::new).map_err(|(_, status)| status)
    }

    type PredictStreamStream = ResponseStream;

    /// Up to `stream_window` requests run at once, each as its own task (so that they progress while the client
    /// is slow to read), and answers leave in request order (`buffered`) through a channel of `stream_window`
    /// answers. A client that stops reading therefore stops the stream from taking more requests, and once an
    /// answer has waited `stream_send_timeout` for it, the stream ends with DEADLINE_EXCEEDED: its requests are
    /// dropped and what it held is freed. When the client cancels, tonic drops the stream, and with it every
    /// request not yet answered: their tasks are aborted, their places released at once (an inference already
    /// running finishes, unseen).
    async fn predict_stream(&self, request: Request<Streaming<pb::PredictRequest>>) -> Result<Response<ResponseStream>, Status> {
        let in_flight = InFlight::new();
        let predictor = self.predictor.clone();
        let places = self.shared.places.clone();
        let window = self.config.stream_window.max(1);
        let send_timeout = self.config.stream_send_timeout;
        let mut closing = self.streams_closing.subscribe();
        let closing_now = closing.clone();
        // The call's span, for the requests' tasks (spawned, so not under it by themselves).
        let call = tracing::Span::current();
        let mut answers = request
            .into_inner()
            .take_until(Box::pin(async move {
                let _ = closing.wait_for(|closing| *closing).await;
            }))
            .map(move |msg| {
                let (predictor, places, call) = (predictor.clone(), places.clone(), call.clone());
                AbortOnDrop(tokio::spawn(
                    async move {
                        match msg {
                            Ok(req) => Ok(predict_one(&predictor, &places, PREDICT_STREAM, req).await.unwrap_or_else(|(request_id, status)| {
                                pb::PredictResponse { request_id, error: Some(rpc_status(&status)), ..Default::default() }
                            })),
                            // The stream itself broke (e.g. a message over the size limit): it ends with that status.
                            Err(status) => Err(status),
                        }
                    }
                    .instrument(call),
                ))
            })
            .buffered(window);
        // One more slot than the window, kept for the status that ends a stream its client stopped reading.
        let (tx, rx) = tokio::sync::mpsc::channel(window + 1);
        tokio::spawn(async move {
            let _held = in_flight;
            let Ok(last) = tx.clone().reserve_owned().await else { return };
            loop {
                // Stop at once when the client has gone, without waiting for the next request.
                let next = tokio::select! {
                    next = answers.next() => next,
                    () = tx.closed() => return,
                };
                let Some(answer) = next else {
                    if *closing_now.borrow() {
                        // Every request read has been answered above; the client resends the rest elsewhere.
                        let _ = last
                            .send(Err(Status::unavailable("the server is shutting down: open a new stream and send again the requests that got no answer")));
                    }
                    return;
                };
                let failed = answer.is_err();
                match tx.send_timeout(answer, send_timeout).await {
                    Ok(()) if !failed => {}
                    Ok(()) => return,
                    Err(tokio::sync::mpsc::error::SendTimeoutError::Closed(_)) => return,
                    Err(tokio::sync::mpsc::error::SendTimeoutError::Timeout(_)) => {
                        counter!(m::REJECTED, "reason" => "stream_not_read").increment(1);
                        // The client gets this after the answers before it, if it ever reads again.
                        last.send(Err(Status::deadline_exceeded(format!(
                            "the client did not read its answers for {} s; the stream was ended",
                            send_timeout.as_secs()
                        ))));
                        return;
                    }
                }
            }
        });
        Ok(Response::new(Box::pin(tokio_stream::wrappers::ReceiverStream::new(rx))))
    }

    async fn list_models(&self, _request: Request<pb::ListModelsRequest>) -> Result<Response<pb::ListModelsResponse>, Status> {
        let reg = self.predictor.registry();
        let last_reload = self.predictor.last_reload().map(|r| pb::ReloadStatus {
            ok: r.ok,
            at: r.at,
            loaded: r.loaded,
            kept: u32::try_from(r.kept).unwrap_or(u32::MAX),
            removed: r.removed,
            error: r.error.unwrap_or_default(),
        });
        Ok(Response::new(pb::ListModelsResponse {
            default_model: reg.default_name().to_string(),
            models: reg.models().map(|m| model_info(m.info())).collect(),
            last_reload,
        }))
    }
}

/// A panicking handler is a bug: logged, answered INTERNAL, and the connection and the server stay up.
fn panic_status(err: Box<dyn std::any::Any + Send + 'static>) -> tonic::codegen::http::Response<String> {
    tracing::error!(panic = %panic_message(err.as_ref()), "gRPC handler panicked");
    status_of(&PredictError::Internal { message: "the server hit a bug; it has been logged".into() }).into_http()
}

/// Serves Predictor, Health and reflection until `shutdown`, then drains (`shutdown::serve_and_drain`): health
/// NOT_SERVING from the start of the drain delay.
pub async fn serve(listener: tokio::net::TcpListener, state: GrpcState, conns: ConnConfig, shutdown: Shutdown, drain: Drain) -> anyhow::Result<()> {
    let reflection = || {
        tonic_reflection::server::Builder::configure()
            .register_encoded_file_descriptor_set(pb::FILE_DESCRIPTOR_SET)
            .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
            .register_encoded_file_descriptor_set(crate::v2::grpc::pb::FILE_DESCRIPTOR_SET)
    };
    let reflection_v1 = reflection().build_v1()?;
    let reflection_v1alpha = reflection().build_v1alpha()?;
    let health = HealthServer::new(HealthService::from_health_reporter(state.health.clone()));
    let keys = state.shared.keys.clone();
    let predictor = tonic::service::interceptor::InterceptedService::new(
        // gzip and zstd both ways, per call: a request message may come compressed (its decoded size is held to
        // --grpc-max-recv-bytes as it is decoded: RESOURCE_EXHAUSTED beyond), and an answer is compressed when the
        // client's grpc-accept-encoding names one of them.
        PredictorServer::new(state.clone())
            .max_decoding_message_size(state.config.max_recv_bytes)
            .max_encoding_message_size(state.config.max_send_bytes)
            .accept_compressed(CompressionEncoding::Gzip)
            .accept_compressed(CompressionEncoding::Zstd)
            .send_compressed(CompressionEncoding::Gzip)
            .send_compressed(CompressionEncoding::Zstd),
        move |req: Request<()>| check_key(&keys, &req).map(|()| req),
    );
    // The Open Inference Protocol (KServe V2) beside pedcast.v1, under the same keys and limits: src/v2/grpc.rs.
    let keys = state.shared.keys.clone();
    let v2 = tonic::service::interceptor::InterceptedService::new(
        crate::v2::grpc::GrpcInferenceServiceServer::new(crate::v2::grpc::V2Service::new(
            state.predictor.clone(),
            state.shared.places.clone(),
            state.draining.clone(),
        ))
        .max_decoding_message_size(state.config.max_recv_bytes)
        .max_encoding_message_size(state.config.max_send_bytes),
        move |req: Request<()>| check_key(&keys, &req).map(|()| req),
    );
    let receive = state.shared.receive.clone();
    let app = tonic::service::Routes::new(health)
        .add_service(predictor)
        .add_service(v2)
        .add_service(reflection_v1)
        .add_service(reflection_v1alpha)
        .prepare()
        .into_axum_router()
        .layer(axum::middleware::map_request(move |req: axum::extract::Request| std::future::ready(receiving(&receive, req))))
        .layer(axum::middleware::from_fn(client_deadline))
        .layer(axum::middleware::from_fn(call_span))
        .layer(tower_http::catch_panic::CatchPanicLayer::custom(panic_status));
    let streams_closing = state.streams_closing.clone();
    let serve = |close: tokio::sync::oneshot::Receiver<()>| {
        let (closed_tx, closed) = tokio::sync::oneshot::channel();
        tokio::spawn(async move {
            if close.await.is_ok() {
                streams_closing.send_replace(true);
                let _ = closed_tx.send(());
            }
        });
        conn::serve(listener, app, conns, closed)
    };
    let announce = async move { state.draining().await };
    shutdown::serve_and_drain("grpc", serve, shutdown, announce, drain).await
}

/// A span for each call of the prediction service (health and reflection calls have none), the continuation of the
/// caller's `traceparent` metadata (`telemetry::continue_trace`); for a stream it lasts until its last request is
/// answered.
async fn call_span(req: axum::extract::Request, next: axum::middleware::Next) -> axum::response::Response {
    let Some(method) = req.uri().path().strip_prefix("/pedcast.v1.Predictor/").map(str::to_string) else {
        return next.run(req).await;
    };
    let span = tracing::info_span!(
        "grpc",
        rpc.method = %method,
        trace_id = tracing::field::Empty,
        otel.name = tracing::field::Empty,
        otel.kind = tracing::field::Empty,
        rpc.system = "grpc",
        rpc.service = SERVICE_NAME,
    );
    telemetry::continue_trace(&span, || format!("{SERVICE_NAME}/{method}"), req.headers());
    next.run(req).instrument(span).await
}

/// The client's deadline (`grpc-timeout`, as the gRPC over HTTP/2 spec writes it): a call not answered by then is
/// dropped, its work with it, and answered DEADLINE_EXCEEDED.
async fn client_deadline(req: axum::extract::Request, next: axum::middleware::Next) -> axum::response::Response {
    let Some(limit) = req.headers().get("grpc-timeout").and_then(|v| v.to_str().ok()).and_then(parse_grpc_timeout) else {
        return next.run(req).await;
    };
    match tokio::time::timeout(limit, next.run(req)).await {
        Ok(resp) => resp,
        Err(_) => {
            let status = Status::deadline_exceeded(format!("the call's deadline (grpc-timeout, {} ms) passed before its answer", limit.as_millis()));
            axum::response::IntoResponse::into_response(status.into_http::<axum::body::Body>())
        }
    }
}

/// `grpc-timeout`: at most 8 digits and a unit (H, M, S, m, u, n); `None` for anything else.
fn parse_grpc_timeout(value: &str) -> Option<Duration> {
    let (digits, unit) = value.split_at_checked(value.len().checked_sub(1)?)?;
    if digits.is_empty() || digits.len() > 8 || !digits.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    let n: u64 = digits.parse().ok()?;
    Some(match unit {
        "H" => Duration::from_secs(n * 3600),
        "M" => Duration::from_secs(n * 60),
        "S" => Duration::from_secs(n),
        "m" => Duration::from_millis(n),
        "u" => Duration::from_micros(n),
        "n" => Duration::from_nanos(n),
        _ => return None,
    })
}

/// With API keys, the prediction service needs one (`authorization: Bearer <key>` metadata); health and
/// reflection stay open.
fn check_key(keys: &ApiKeys, req: &Request<()>) -> Result<(), Status> {
    keys.check(req.metadata().get("authorization").map(|v| v.as_bytes())).map_err(|e: AuthError| {
        counter!(m::AUTH_FAILURES, "transport" => "grpc").increment(1);
        let mut details = ErrorDetails::new();
        details.set_error_info(e.code(), ERROR_DOMAIN, HashMap::new());
        Status::with_error_details(Code::Unauthenticated, e.to_string(), details)
    })
}

/// A unary Predict's (or V2 ModelInfer's) message is received under the receive budget and the minimum rate it shares with REST
/// bodies (a stream's messages are bounded by its window and HTTP/2 flow control instead).
fn receiving(receive: &ReceiveBudget, req: axum::extract::Request) -> axum::extract::Request {
    if req.uri().path() != PREDICT && req.uri().path() != crate::v2::grpc::MODEL_INFER {
        return req;
    }
    req.map(|body| {
        let body = http_body_util::BodyExt::map_err(receive.receive(body), |e| {
            let status = match receive_error(e.as_ref()) {
                Some(ReceiveError::BudgetFull) => status_of(&ReceiveError::overloaded()),
                Some(late) => Status::deadline_exceeded(late.to_string()),
                None => return e,
            };
            Box::new(status) as Box<dyn std::error::Error + Send + Sync>
        });
        axum::body::Body::new(body)
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::{Agent, Frame, PedestrianForecast, SkipReason, Skipped};

    fn pb_agent(id: &str, t: AgentType, x: f64) -> pb::Agent {
        pb::Agent { id: id.into(), r#type: t.into(), x, y: -x }
    }

    #[test]
    fn grpc_timeouts_parse_as_the_spec_writes_them() {
        assert_eq!(parse_grpc_timeout("250m"), Some(Duration::from_millis(250)));
        assert_eq!(parse_grpc_timeout("3S"), Some(Duration::from_secs(3)));
        assert_eq!(parse_grpc_timeout("1H"), Some(Duration::from_secs(3600)));
        assert_eq!(parse_grpc_timeout("99999999n"), Some(Duration::from_nanos(99_999_999)));
        for bad in ["", "m", "123456789m", "12x", "-1S", "1.5S", "١S"] {
            assert_eq!(parse_grpc_timeout(bad), None, "{bad:?}");
        }
    }

    #[test]
    fn requests_become_core_scenes_field_by_field() {
        let req = pb::PredictRequest {
            request_id: "r1".into(),
            model: String::new(),
            num_samples: Some(7),
            seed: Some(42),
            frames: vec![pb::Frame {
                t: 1.5,
                agents: vec![
                    pb_agent("a", AgentType::Pedestrian, 1.0),
                    pb_agent("7", AgentType::Vehicle, 2.0),
                    pb_agent("c", AgentType::Cyclist, 3.0),
                    pb_agent("o", AgentType::Other, 4.0),
                ],
            }],
        };
        let core = to_core(req.clone());
        assert_eq!((core.model.clone(), core.num_samples, core.seed), (None, Some(7), Some(42)));
        let agents = &core.frames[0].agents;
        assert_eq!(core.frames[0].t, 1.5);
        assert_eq!(agents.iter().map(|a| a.kind.as_str()).collect::<Vec<_>>(), ["pedestrian", "vehicle", "cyclist", "other"]);
        // gRPC ids are text: "7" stays the string "7"
        assert_eq!(agents[1].id, AgentId::Str("7".into()));
        assert_eq!((agents[2].x, agents[2].y), (3.0, -3.0));
        assert_eq!(to_core(pb::PredictRequest { model: "linear".into(), ..req }).model.as_deref(), Some("linear"));
    }

    #[test]
    fn unknown_agent_types_reach_validation_as_text_it_rejects() {
        let frame = |t: i32| pb::Frame { t: 0.0, agents: vec![pb::Agent { id: "a".into(), r#type: t, x: 0.0, y: 0.0 }] };
        let kind = |t: i32| to_core(pb::PredictRequest { frames: vec![frame(t)], ..Default::default() }).frames[0].agents[0].kind.clone();
        assert_eq!(kind(AgentType::Unspecified as i32), "AGENT_TYPE_UNSPECIFIED");
        assert_eq!(kind(99), "99");
        assert!(AgentKind::parse(&kind(0)).is_none() && AgentKind::parse(&kind(99)).is_none());
    }

    #[test]
    fn a_core_scene_round_trips_through_the_message() {
        let scene = scene::PredictRequest {
            model: Some("linear".into()),
            num_samples: Some(3),
            seed: Some(9),
            frames: vec![Frame {
                t: 2.0,
                agents: vec![
                    Agent { id: AgentId::Int(5), kind: "pedestrian".into(), x: 1.25, y: 2.5 },
                    Agent { id: AgentId::Str("v".into()), kind: "vehicle".into(), x: 0.0, y: 0.0 },
                ],
            }],
        };
        let back = to_core(from_core(&scene, "id"));
        assert_eq!((back.model, back.num_samples, back.seed), (scene.model.clone(), scene.num_samples, scene.seed));
        let ids: Vec<AgentId> = back.frames[0].agents.iter().map(|a| a.id.clone()).collect();
        assert_eq!(ids, [AgentId::Str("5".into()), AgentId::Str("v".into())]);
        assert_eq!(back.frames[0].agents[0].x, 1.25);
    }

    #[test]
    fn forecasts_become_flat_row_major_floats() {
        let track = |base: f64| std::array::from_fn(|k| [base + k as f64 * 0.1, -base]);
        let f = Forecast {
            model: "m".into(),
            model_version: "v".into(),
            dt: 0.4,
            t0: 10.0,
            horizon: (1..=12).map(|k| 10.0 + 0.4 * k as f64).collect(),
            num_samples: 2,
            seed: 3,
            pedestrians: vec![PedestrianForecast { id: AgentId::Int(4), observed_steps: 6, mean: track(1.0), samples: vec![track(2.0), track(3.0)] }],
            skipped: vec![Skipped { id: AgentId::Str("c".into()), kind: "cyclist".into(), reason: SkipReason::UnsupportedType }],
        };
        let pb = to_pb("r".into(), f.clone());
        assert_eq!((pb.request_id.as_str(), pb.model.as_str(), pb.num_samples, pb.seed, pb.t0), ("r", "m", 2, 3, 10.0));
        assert_eq!(pb.horizon, f.horizon);
        let p = &pb.pedestrians[0];
        assert_eq!((p.id.as_str(), p.observed_steps, p.mean.len(), p.samples.len()), ("4", 6, 24, 48));
        // sample 1, step 2, y — then x of step 0 of sample 0
        assert_eq!(p.samples[(12 + 2) * 2 + 1], -3.0f32);
        assert_eq!(p.samples[0], 2.0f32);
        assert_eq!(p.mean[2 * 2], (1.0 + 0.2f64) as f32);
        let s = &pb.skipped[0];
        assert_eq!((s.id.as_str(), s.r#type, s.reason.as_str()), ("c", AgentType::Cyclist as i32, "unsupported_type"));
        assert!(pb.error.is_none());
    }

    #[test]
    fn core_errors_map_to_codes_by_kind_with_their_details() {
        let e = PredictError::CoordinateOutOfRange { path: "frames[0].agents[1].x".into(), value: 2e5, limit: 1e5 };
        let status = status_of(&e);
        assert_eq!(status.code(), Code::InvalidArgument);
        let details = status.get_error_details();
        assert_eq!(details.error_info().map(|i| i.reason.as_str()), Some("coordinate_out_of_range"));
        assert_eq!(details.bad_request().map(|b| b.field_violations[0].field.as_str()), Some("frames[0].agents[1].x"));
        assert_eq!(code_of(&PredictError::Overloaded { reason: "queue full", retry_after_s: 1 }), Code::ResourceExhausted);
        assert!(status_of(&PredictError::ShuttingDown).get_error_details().retry_info().is_some());
        assert_eq!(code_of(&PredictError::UnknownModel { name: "x".into(), available: "a".into() }), Code::NotFound);
    }
}
