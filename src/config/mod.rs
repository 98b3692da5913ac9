//! Command line and environment: every flag can also be set as `PEDCAST_<FLAG>` (e.g. `PEDCAST_HTTP_ADDR`).

mod eval_args;
mod runtime;
mod sessions;
use std::net::SocketAddr;
use std::path::PathBuf;

use clap::{Args, Parser, Subcommand};

use crate::grpc::GrpcConfig;
use crate::predict::batch::BatchConfig;
use crate::predict::PredictorConfig;
use crate::serve::admission::ReceiveRules;
use crate::serve::conn::ConnConfig;
pub use crate::serve::telemetry::LogFormat;
use crate::validate::Limits;
pub use eval_args::{DataFormat, EvalArgs, ReductionArg};
pub use runtime::RuntimeArgs;

#[derive(Debug, Parser)]
#[command(name = "pedcast", version, about = "Pedestrian trajectory forecasts from ONNX models, over HTTP and gRPC or offline")]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
    /// Log format: human-readable lines or one JSON object per line (to stderr).
    // Global so that `pedcast serve --log-format json` works as well as before the command; under their own
    // heading so that a command's help shows its own flags first and these apart.
    #[arg(long, global = true, env = "PEDCAST_LOG_FORMAT", value_enum, default_value_t = LogFormat::Human, help_heading = GLOBAL)]
    pub log_format: LogFormat,
    /// Log filter (tracing-subscriber EnvFilter syntax), e.g. `info` or `pedcast=debug,tower_http=debug`.
    #[arg(long, global = true, env = "PEDCAST_LOG", default_value = "info", help_heading = GLOBAL)]
    pub log: String,
}

const GLOBAL: &str = "Global options (any command)";

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Serve the REST API and the gRPC API.
    Serve(Box<ServeArgs>),
    /// Forecast one scene file offline: prints the body POST /v1/predict answers, byte for byte, and a newline.
    Predict(PredictArgs),
    /// List the models of the models folder with their contract metadata.
    Models(RuntimeArgs),
    /// Write a synthetic scene: pedestrians walking with noise, vehicles driving through.
    Synth(SynthArgs),
    /// Best-of-N ADE/FDE over a dataset, through the service's own validation and inference.
    Eval(EvalArgs),
    /// Ask a running server whether it is ready (GET /readyz): exit status 0 if it answers 200, else 1. The
    /// container image's HEALTHCHECK.
    Probe(ProbeArgs),
    /// Measure which models answer a scene batched with others with the bits they answer it alone, on a fixed
    /// grid of batch compositions: prints the batching table (models/batching.json, which the server's default
    /// batching follows).
    Batching(BatchingArgs),
}

#[derive(Debug, Clone, Args)]
pub struct BatchingArgs {
    #[command(flatten)]
    pub runtime: RuntimeArgs,
    /// Write the table into this file (models/batching.json) in place of the one for this kind of CPU and ONNX
    /// Runtime, keeping the others, instead of printing it.
    #[arg(long)]
    pub write: Option<PathBuf>,
}

#[derive(Debug, Clone, Args)]
pub struct LimitArgs {
    /// Largest request body in bytes.
    #[arg(long, env = "PEDCAST_MAX_BODY_BYTES", default_value_t = 4 * 1024 * 1024)]
    pub max_body_bytes: usize,
    #[arg(long, env = "PEDCAST_MAX_FRAMES", default_value_t = Limits::DEFAULT.max_frames)]
    pub max_frames: usize,
    #[arg(long, env = "PEDCAST_MAX_AGENTS_PER_FRAME", default_value_t = Limits::DEFAULT.max_agents_per_frame)]
    pub max_agents_per_frame: usize,
    #[arg(long, env = "PEDCAST_MAX_PEDESTRIANS", default_value_t = Limits::DEFAULT.max_pedestrians)]
    pub max_pedestrians: usize,
    #[arg(long, env = "PEDCAST_MAX_VEHICLES", default_value_t = Limits::DEFAULT.max_vehicles)]
    pub max_vehicles: usize,
    #[arg(long, env = "PEDCAST_MAX_BATCH_SCENES", default_value_t = Limits::DEFAULT.max_batch_scenes)]
    pub max_batch_scenes: usize,
    /// Longest interval between two observations of an agent that is interpolated, in seconds; at a longer gap
    /// the track breaks: a pedestrian is predicted from the part after the gap, a vehicle is masked in it.
    #[arg(long, env = "PEDCAST_MAX_GAP_S", default_value_t = Limits::DEFAULT.max_gap_s)]
    pub max_gap_s: f64,
    /// Most pairs of agents the named model looks at in one scene (pedestrians × pedestrians if it is social, ×
    /// vehicles if it uses vehicles); 422 `too_many_pairs` beyond. Bounds each inference's memory (docs/operations.md, "Memory").
    #[arg(long, env = "PEDCAST_MAX_SCENE_PAIRS", default_value_t = Limits::DEFAULT.max_scene_pairs)]
    pub max_scene_pairs: u64,
    /// Most work one scene may ask for: num_samples × those pairs (× pedestrians for a model without
    /// interactions); 422 `scene_too_costly` beyond. Bounds each inference's time and memory (docs/operations.md, "Memory").
    #[arg(long, env = "PEDCAST_MAX_SCENE_COST", default_value_t = Limits::DEFAULT.max_scene_cost)]
    pub max_scene_cost: u64,
}

impl LimitArgs {
    pub fn limits(&self) -> Limits {
        Limits {
            max_frames: self.max_frames,
            max_agents_per_frame: self.max_agents_per_frame,
            max_pedestrians: self.max_pedestrians,
            max_vehicles: self.max_vehicles,
            max_batch_scenes: self.max_batch_scenes,
            max_gap_s: self.max_gap_s,
            max_scene_pairs: self.max_scene_pairs,
            max_scene_cost: self.max_scene_cost,
        }
    }
}

#[derive(Debug, Clone, Args)]
pub struct ServeArgs {
    /// REST listen address; bound before the models load (a port in use stops the start at once), it accepts
    /// connections once they are loaded.
    #[arg(long, env = "PEDCAST_HTTP_ADDR", default_value = "0.0.0.0:8080")]
    pub http_addr: SocketAddr,
    /// gRPC listen address (pedcast.v1.Predictor, grpc.health.v1, reflection); it listens before the models
    /// load, with health NOT_SERVING until they are.
    #[arg(long, env = "PEDCAST_GRPC_ADDR", default_value = "0.0.0.0:50051")]
    pub grpc_addr: SocketAddr,
    /// Serve `/metrics` on this address only (without API keys) instead of on the REST listener.
    #[arg(long, env = "PEDCAST_METRICS_ADDR")]
    pub metrics_addr: Option<SocketAddr>,
    /// Export OpenTelemetry spans of every request over OTLP/gRPC to this collector, e.g. `http://collector:4317`;
    /// a request's `traceparent` (W3C) is then its parent. Off by default: no exporter, nothing installed.
    #[arg(long, env = "PEDCAST_OTLP_ENDPOINT")]
    pub otlp_endpoint: Option<String>,
    #[command(flatten)]
    pub grpc: GrpcArgs,
    #[command(flatten)]
    pub conns: ConnArgs,
    #[command(flatten)]
    pub security: SecurityArgs,
    #[command(flatten)]
    pub runtime: RuntimeArgs,
    #[command(flatten)]
    pub limits: LimitArgs,
    #[command(flatten)]
    pub sessions: sessions::SessionArgs,
    /// Requests admitted beyond those running; more are answered 503 at once.
    #[arg(long, env = "PEDCAST_QUEUE_CAPACITY", default_value_t = PredictorConfig::DEFAULT_QUEUE_CAPACITY)]
    pub queue_capacity: usize,
    /// Prediction requests handled at once, REST and gRPC together, counted from when the body has arrived (slow
    /// uploads never hold one); more are answered 503 / RESOURCE_EXHAUSTED at once.
    #[arg(long, env = "PEDCAST_MAX_IN_FLIGHT", default_value_t = 256)]
    pub max_in_flight: usize,
    /// Longest wait for an inference slot before a 503, in milliseconds.
    #[arg(long, env = "PEDCAST_QUEUE_TIMEOUT_MS", default_value_t = PredictorConfig::DEFAULT_QUEUE_TIMEOUT.as_millis() as u64)]
    pub queue_timeout_ms: u64,
    /// Most pair-samples (as for --max-scene-cost) running at once, over all inferences; a scene waits in the
    /// queue until its cost fits (docs/operations.md, "Memory").
    #[arg(long, env = "PEDCAST_MAX_RUNNING_COST", default_value_t = PredictorConfig::DEFAULT_MAX_RUNNING_COST)]
    pub max_running_cost: u64,
    /// Longest inference, in milliseconds: a run still going is stopped (ONNX Runtime's terminate flag) and
    /// answered 503 `inference_timeout`; 0 = no deadline.
    #[arg(long, env = "PEDCAST_INFERENCE_TIMEOUT_MS", default_value_t = PredictorConfig::DEFAULT_INFERENCE_TIMEOUT.as_millis() as u64)]
    pub inference_timeout_ms: u64,
    /// A scene that costs at least this many pair-samples (as for --max-scene-cost) runs on all cores when they
    /// are all idle (each model gets one more session, with --pool-size threads); 0 = every scene on one thread.
    #[arg(long, env = "PEDCAST_PARALLEL_MIN_COST", default_value_t = PredictorConfig::DEFAULT_PARALLEL_MIN_COST)]
    pub parallel_min_cost: u64,
    /// Most scenes of concurrent requests run as one batch (same model and num_samples, padded with masks), for
    /// every model; 1 turns batching off, so that every scene runs alone. Absent: batches of up to 8 for the
    /// models whose batched answers are the bits of their answers alone (`batch_exact` in GET /v1/models), none
    /// for the others (docs/configuration.md, "Batching").
    #[arg(long, env = "PEDCAST_BATCH_MAX_SCENES", value_parser = clap::value_parser!(u16).range(1..=64))]
    pub batch_max_scenes: Option<u16>,
    /// Most padded pedestrian rows in a batch (scenes × the largest scene's pedestrians).
    #[arg(long, env = "PEDCAST_BATCH_MAX_PEDESTRIANS", default_value_t = BatchConfig::DEFAULT.max_pedestrians)]
    pub batch_max_pedestrians: usize,
    /// How long a scene that could run waits for more scenes to batch with, in microseconds (at most 2000);
    /// 0 runs at once with the scenes already waiting.
    #[arg(long, env = "PEDCAST_BATCH_MAX_WAIT_US", default_value_t = 0, value_parser = clap::value_parser!(u64).range(0..=2000))]
    pub batch_max_wait_us: u64,
    /// Longest time to receive a request body (REST) or a Predict message (gRPC), in seconds, whatever its rate.
    #[arg(long, env = "PEDCAST_BODY_TIMEOUT_S", default_value_t = 30)]
    pub body_timeout_s: u64,
    /// Slowest upload accepted, in bytes/s: after a 2 s grace, a body must have arrived at this rate on average,
    /// else 408 `body_timeout` (gRPC: DEADLINE_EXCEEDED).
    #[arg(long, env = "PEDCAST_MIN_BODY_RATE", default_value_t = ReceiveRules::DEFAULT_MIN_RATE)]
    pub min_body_rate: u64,
    /// Bytes of request bodies being received at once, both transports; a body that does not fit is refused
    /// 503 `overloaded` (gRPC: RESOURCE_EXHAUSTED).
    #[arg(long, env = "PEDCAST_MAX_RECEIVING_BYTES", default_value_t = 256 * 1024 * 1024)]
    pub max_receiving_bytes: usize,
    /// On SIGTERM/SIGINT, seconds to keep serving with /readyz at 503 (so load balancers stop sending)
    /// before the listener closes and in-flight requests drain.
    #[arg(long, env = "PEDCAST_DRAIN_DELAY_S", default_value_t = 0.0)]
    pub drain_delay_s: f64,
    /// Longest wait for in-flight requests after the listener closes, in seconds.
    #[arg(long, env = "PEDCAST_DRAIN_TIMEOUT_S", default_value_t = 30.0)]
    pub drain_timeout_s: f64,
    /// For tests only, never in production: adds POST /v1/debug/panic, which panics in its handler (and over gRPC,
    /// a Predict whose request_id is "debug-panic"), behind the API keys if there are any. Only this flag turns it
    /// on; the environment cannot.
    #[arg(long)]
    pub debug_routes: bool,
    /// Reload the models folder when its *.onnx files change (checked every this many seconds, and read once a
    /// change has stayed for one more); 0: off (SIGHUP and the admin route still reload).
    #[arg(long, env = "PEDCAST_WATCH_MODELS_S", default_value_t = 0.0)]
    pub watch_models_s: f64,
    /// Test hook: waits this long before loading the models (to observe the start-up health states).
    #[arg(long, env = "PEDCAST_DEBUG_LOAD_DELAY_MS", hide = true, default_value_t = 0)]
    pub debug_load_delay_ms: u64,
}

/// The rules of both listeners' connections (src/serve/conn.rs).
#[derive(Debug, Clone, Args)]
pub struct ConnArgs {
    /// Open connections per listener; more wait in the kernel's accept backlog.
    #[arg(long, env = "PEDCAST_MAX_CONNECTIONS", default_value_t = ConnConfig::DEFAULT_MAX_CONNECTIONS)]
    pub max_connections: usize,
    /// Longest wait for a request head: from accepting a connection (TLS handshake included) and, over HTTP/1,
    /// from the first byte of each later head, in seconds; then the connection is closed.
    #[arg(long, env = "PEDCAST_HEADER_TIMEOUT_S", default_value_t = ConnConfig::DEFAULT_HEADER_TIMEOUT.as_secs_f64())]
    pub header_timeout_s: f64,
    /// A connection without a request for this long is closed (HTTP/2: GOAWAY), in seconds. Keep it above the
    /// load balancer's own idle timeout.
    #[arg(long, env = "PEDCAST_IDLE_TIMEOUT_S", default_value_t = ConnConfig::DEFAULT_IDLE_TIMEOUT.as_secs_f64())]
    pub idle_timeout_s: f64,
    /// A connection whose client does not read what it is sent for this long is closed, in seconds (a
    /// PredictStream whose client does not read its answers ends with DEADLINE_EXCEEDED after as long).
    #[arg(long, env = "PEDCAST_SEND_TIMEOUT_S", default_value_t = ConnConfig::DEFAULT_SEND_TIMEOUT.as_secs_f64())]
    pub send_timeout_s: f64,
    /// Streams (calls) at once on one HTTP/2 connection.
    #[arg(long, env = "PEDCAST_HTTP2_MAX_CONCURRENT_STREAMS", default_value_t = ConnConfig::DEFAULT_HTTP2_MAX_CONCURRENT_STREAMS)]
    pub http2_max_concurrent_streams: u32,
    /// Seconds between HTTP/2 PINGs on a connection (0 = none); one unanswered within 20 s closes it.
    #[arg(long, env = "PEDCAST_HTTP2_KEEPALIVE_S", default_value_t = ConnConfig::DEFAULT_HTTP2_KEEPALIVE_INTERVAL.as_secs_f64())]
    pub http2_keepalive_s: f64,
    /// Seconds after which an HTTP/2 connection is asked to close (GOAWAY; calls in progress finish), ±10% so that
    /// clients do not all reconnect at once; 0 = never. Long-lived gRPC channels then spread over replicas added
    /// since they connected (a Kubernetes Service or any L4 balancer balances per connection).
    #[arg(long, env = "PEDCAST_HTTP2_MAX_CONNECTION_AGE_S", default_value_t = 0.0)]
    pub http2_max_connection_age_s: f64,
}

/// Who may call, and how the bytes travel.
#[derive(Debug, Clone, Args)]
pub struct SecurityArgs {
    /// API keys, one per line: every route but /healthz, /readyz, /openapi.yaml and the viewer page (gRPC: but
    /// health and reflection) then needs `Authorization: Bearer <key>`; re-read on SIGHUP.
    #[arg(long, env = "PEDCAST_API_KEYS_FILE")]
    pub api_keys_file: Option<PathBuf>,
    /// Adds POST /v1/admin/reload, which reloads the models folder (as SIGHUP does) and answers with the outcome;
    /// behind the API keys when there are any (without keys, anyone who reaches the port may reload).
    #[arg(long, env = "PEDCAST_ADMIN_ROUTES")]
    pub admin_routes: bool,
    /// TLS certificate chain (PEM) for both listeners; needs --tls-key.
    #[arg(long, env = "PEDCAST_TLS_CERT", requires = "tls_key")]
    pub tls_cert: Option<PathBuf>,
    /// TLS private key (PEM) for both listeners; needs --tls-cert.
    #[arg(long, env = "PEDCAST_TLS_KEY", requires = "tls_cert")]
    pub tls_key: Option<PathBuf>,
    /// Origins allowed to call the REST API from a browser page served elsewhere (CORS), e.g.
    /// `https://ops.example.com`; repeat or separate by commas. None by default.
    #[arg(long, env = "PEDCAST_CORS_ORIGIN", value_delimiter = ',')]
    pub cors_origin: Vec<String>,
}

#[derive(Debug, Clone, Args)]
pub struct GrpcArgs {
    /// Largest gRPC request message in bytes; larger ones are refused (OUT_OF_RANGE).
    #[arg(long, env = "PEDCAST_GRPC_MAX_RECV_BYTES", default_value_t = 4 * 1024 * 1024)]
    pub grpc_max_recv_bytes: usize,
    /// Largest gRPC response message in bytes (512 pedestrians × 100 samples need about 5 MB).
    #[arg(long, env = "PEDCAST_GRPC_MAX_SEND_BYTES", default_value_t = 16 * 1024 * 1024)]
    pub grpc_max_send_bytes: usize,
    /// Requests of one PredictStream call in flight at once; answers keep the request order.
    #[arg(long, env = "PEDCAST_GRPC_STREAM_WINDOW", default_value_t = 16)]
    pub grpc_stream_window: usize,
}

impl GrpcArgs {
    pub fn config(&self) -> GrpcConfig {
        GrpcConfig {
            max_recv_bytes: self.grpc_max_recv_bytes,
            max_send_bytes: self.grpc_max_send_bytes,
            stream_window: self.grpc_stream_window.max(1),
            stream_send_timeout: ConnConfig::DEFAULT_SEND_TIMEOUT,
            debug_panic: false,
        }
    }
}

#[derive(Debug, Clone, Args)]
pub struct PredictArgs {
    /// Scene JSON (the body of POST /v1/predict); `-` reads stdin.
    pub scene: PathBuf,
    /// Overrides the scene's `model`; only that model is loaded (without either, only the default one).
    #[arg(long)]
    pub model: Option<String>,
    /// Overrides the scene's `seed`.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Overrides the scene's `num_samples`.
    #[arg(long)]
    pub num_samples: Option<i64>,
    /// Pretty-print: the same JSON value, indented (so not the API's bytes).
    #[arg(long)]
    pub pretty: bool,
    #[command(flatten)]
    pub runtime: RuntimeArgs,
}

#[derive(Debug, Clone, Args)]
pub struct ProbeArgs {
    /// The server's REST listen address, as given to `serve` (a wildcard address is probed on loopback).
    #[arg(long, env = "PEDCAST_HTTP_ADDR", default_value = "0.0.0.0:8080")]
    pub http_addr: SocketAddr,
    /// Path to ask.
    #[arg(long, default_value = "/readyz")]
    pub path: String,
    /// Seconds for the whole exchange.
    #[arg(long, default_value_t = 2.0)]
    pub timeout_s: f64,
    /// The server's certificate chain, as given to `serve` (the same variable, so a container's HEALTHCHECK finds
    /// it): then the probe speaks TLS and trusts exactly this chain's first certificate, whatever names it holds.
    #[arg(long, env = "PEDCAST_TLS_CERT")]
    pub tls_cert: Option<PathBuf>,
}

#[derive(Debug, Clone, Args)]
pub struct SynthArgs {
    #[arg(long, default_value_t = 12)]
    pub pedestrians: usize,
    #[arg(long, default_value_t = 6)]
    pub vehicles: usize,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Frame rate in Hz: 2.5 is the model's own grid; 10 or 30 exercise resampling.
    #[arg(long, default_value_t = 2.5)]
    pub hz: f64,
    /// Seconds of history (the model needs 2.8).
    #[arg(long, default_value_t = 2.8)]
    pub history_s: f64,
    /// Timestamp of the last frame.
    #[arg(long, default_value_t = 1000.0)]
    pub t0: f64,
    #[arg(long, default_value_t = 20)]
    pub num_samples: i64,
    /// Write here instead of stdout.
    #[arg(long, short)]
    pub out: Option<PathBuf>,
}
