//! The gRPC adapter (`proto/pedcast/v1/predictor.proto`): protobuf in, the core's answer out. Like `http`, it
//! holds no prediction logic: it converts messages to and from the core's types, calls the `Predictor`, and maps
//! errors to gRPC statuses in exactly one place, `status_of`. Beside the `pedcast.v1.Predictor` service it serves
//! `grpc.health.v1.Health` and server reflection (v1 and v1alpha).

mod calls;
mod convert;
mod layers;
mod session;
pub mod v2;

pub use convert::{code_of, from_core, pb, status_of, to_core, to_pb, ERROR_DOMAIN, SERVICE_NAME};

use std::pin::Pin;
use std::time::Duration;

use futures_util::{Stream, StreamExt};
use metrics::counter;
use tonic::codec::CompressionEncoding;
use tonic::{Request, Response, Status, Streaming};
use tonic_health::pb::health_server::HealthServer;
use tonic_health::server::{HealthReporter, HealthService};
use tonic_health::ServingStatus;
use tracing::Instrument;

use crate::metrics as m;
use crate::predict::Predictor;
use crate::serve::conn::{self, ConnConfig};
use crate::serve::request::InFlight;
use crate::serve::shutdown::{self, Drain, Shutdown};
use crate::serve::Shared;
use calls::{predict_one, AbortOnDrop};
use convert::{model_info, reload_status, rpc_status, PREDICT, PREDICT_STREAM};
use layers::{call_span, check_key, client_deadline, panic_status, receiving};
use pb::predictor_server::{Predictor as PredictorRpc, PredictorServer};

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
}

impl GrpcState {
    /// SERVING, for "" and the prediction service, until `draining`.
    pub async fn new(predictor: Predictor, config: GrpcConfig, shared: Shared) -> Self {
        let st = GrpcState { predictor, health: HealthReporter::new(), config, shared, streams_closing: tokio::sync::watch::Sender::new(false) };
        st.set_health(ServingStatus::Serving).await;
        st
    }

    /// Draining: health NOT_SERVING (calls are still answered until the listener closes).
    pub async fn draining(&self) {
        self.shared.draining.announce();
        self.set_health(ServingStatus::NotServing).await;
    }

    async fn set_health(&self, status: ServingStatus) {
        for name in ["", SERVICE_NAME] {
            self.health.set_service_status(name, status).await;
        }
    }
}

type ResponseStream = Pin<Box<dyn Stream<Item = Result<pb::PredictResponse, Status>> + Send + 'static>>;

#[tonic::async_trait]
impl PredictorRpc for GrpcState {
    async fn predict(&self, request: Request<pb::PredictRequest>) -> Result<Response<pb::PredictResponse>, Status> {
        let _in_flight = InFlight::new("grpc");
        let predictor = &self.predictor;
        if self.config.debug_panic && request.get_ref().request_id == "debug-panic" {
            panic!("panic requested through the debug hook");
        }
        predict_one(predictor, PREDICT, request.into_inner()).await.map(Response::new).map_err(|(_, status)| status)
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
        let in_flight = InFlight::new("grpc");
        let predictor = self.predictor.clone();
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
                let (predictor, call) = (predictor.clone(), call.clone());
                AbortOnDrop(tokio::spawn(
                    async move {
                        match msg {
                            Ok(req) => Ok(predict_one(&predictor, PREDICT_STREAM, req).await.unwrap_or_else(|(request_id, status)| pb::PredictResponse {
                                request_id,
                                error: Some(rpc_status(&status)),
                                ..Default::default()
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

    type SessionStream = session::SessionStream;

    /// The scenes of a simulation, one frame per tick (`session`).
    async fn session(&self, request: Request<Streaming<pb::SessionRequest>>) -> Result<Response<session::SessionStream>, Status> {
        let (window, send_timeout) = (self.config.stream_window.max(1), self.config.stream_send_timeout);
        Ok(Response::new(session::serve(self.predictor.clone(), request.into_inner(), window, send_timeout, self.streams_closing.subscribe())))
    }

    async fn list_models(&self, _request: Request<pb::ListModelsRequest>) -> Result<Response<pb::ListModelsResponse>, Status> {
        let reg = self.predictor.registry();
        let last_reload = self.predictor.last_reload().map(reload_status);
        Ok(Response::new(pb::ListModelsResponse {
            default_model: reg.default_name().to_string(),
            default_joint_model: reg.joint_default_name().unwrap_or_default().to_string(),
            crowd_model: reg.crowd_route().map(|c| c.model.clone()).unwrap_or_default(),
            crowd_above_pedestrians: reg.crowd_route().map_or(0, |c| c.above_pedestrians.min(u32::MAX as usize) as u32),
            models: reg.models().map(|m| model_info(m.info())).collect(),
            last_reload,
        }))
    }
}

/// Serves Predictor, Health and reflection until `shutdown`, then drains (`shutdown::serve_and_drain`): health
/// NOT_SERVING from the start of the drain delay.
pub async fn serve(listener: tokio::net::TcpListener, state: GrpcState, conns: ConnConfig, shutdown: Shutdown, drain: Drain) -> anyhow::Result<()> {
    let reflection = || {
        tonic_reflection::server::Builder::configure()
            .register_encoded_file_descriptor_set(pb::FILE_DESCRIPTOR_SET)
            .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
            .register_encoded_file_descriptor_set(crate::grpc::v2::pb::FILE_DESCRIPTOR_SET)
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
    // The Open Inference Protocol (KServe V2) beside pedcast.v1, under the same keys and limits: src/grpc/v2.rs.
    let keys = state.shared.keys.clone();
    let v2 = tonic::service::interceptor::InterceptedService::new(
        crate::grpc::v2::GrpcInferenceServiceServer::new(crate::grpc::v2::V2Service::new(state.predictor.clone(), state.shared.draining.clone()))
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
