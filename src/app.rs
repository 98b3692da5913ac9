//! The composition seam: what `pedcast serve` builds from its flags, in one function (`serve`), which `main` runs
//! on signals and tests run in-process (`InProcess`) on ports of their own. Nothing here decides anything a
//! module below owns: it reads the flags, makes each part, and hands them to each other.

use std::net::SocketAddr;
use std::time::Duration;

use anyhow::Context;
use axum::http::HeaderValue;
use tokio::net::{TcpListener, TcpSocket};

use crate::config::ServeArgs;
use crate::engine::models::{self, RuntimeOptions};
use crate::grpc::{self, GrpcState};
use crate::http::{self, AppState};
use crate::predict::batch::BatchConfig;
use crate::predict::{Predictor, PredictorConfig};
use crate::serve::admission::{ReceiveBudget, ReceiveRules};
use crate::serve::auth::ApiKeys;
use crate::serve::conn::{self, ConnConfig};
use crate::serve::reload::Reload;
use crate::serve::shutdown::{Drain, Shutdown, Trigger};
use crate::serve::{Draining, Shared};

/// How `serve` ended (both are exit status 0).
#[derive(Debug, PartialEq)]
pub enum Stop {
    Drained,
    BeforeLoaded,
}

/// The listen backlog of both ports (tokio's own default for `TcpListener::bind`).
const LISTEN_BACKLOG: u32 = 1024;

/// Both ports, bound but not listening: the ports are ours (one in use stops the start at once, not after the
/// models load), and a connection is refused until the models are loaded, which a client or a load balancer
/// retries elsewhere at once, rather than left waiting in a backlog or answered 503 or UNAVAILABLE (which a load
/// balancer without active health checks would pass on as answers).
pub struct Ports {
    http: TcpSocket,
    grpc: TcpSocket,
}

impl Ports {
    pub fn reserve(http: SocketAddr, grpc: SocketAddr) -> anyhow::Result<Ports> {
        Ok(Ports { grpc: reserve(grpc, "--grpc-addr")?, http: reserve(http, "--http-addr")? })
    }

    pub fn http_addr(&self) -> std::io::Result<SocketAddr> {
        self.http.local_addr()
    }

    pub fn grpc_addr(&self) -> std::io::Result<SocketAddr> {
        self.grpc.local_addr()
    }
}

fn reserve(addr: SocketAddr, flag: &str) -> anyhow::Result<TcpSocket> {
    let bind = || -> std::io::Result<TcpSocket> {
        let socket = if addr.is_ipv4() { TcpSocket::new_v4()? } else { TcpSocket::new_v6()? };
        // As TcpListener::bind does: a restart need not wait for the old process's connections in TIME_WAIT.
        socket.set_reuseaddr(true)?;
        socket.bind(addr)?;
        Ok(socket)
    };
    bind().with_context(|| format!("cannot listen on {addr} ({flag})"))
}

fn listen(socket: TcpSocket, flag: &str) -> anyhow::Result<TcpListener> {
    socket.listen(LISTEN_BACKLOG).with_context(|| format!("cannot listen on the address of {flag}"))
}

/// Where a started server listens.
#[derive(Debug, Clone, Copy)]
pub struct Listening {
    pub http: SocketAddr,
    pub grpc: SocketAddr,
}

/// Serves both transports on `ports` until `shutdown`, then drains them; `reload` re-reads the models folder
/// and the API keys. `listening` hears where, once both listen (the models are loaded then). A stop asked for
/// while the models load ends the start there: there is nothing to drain yet.
pub async fn serve(
    args: ServeArgs,
    ports: Ports,
    shutdown: Shutdown,
    reload: Reload,
    listening: Option<tokio::sync::oneshot::Sender<Listening>>,
) -> anyhow::Result<Stop> {
    let metrics = crate::metrics::install();
    let _upkeep = crate::metrics::Upkeep::start(metrics.clone());
    let files = conn::raise_file_limit();
    let drain = Drain { delay: Duration::from_secs_f64(args.drain_delay_s.max(0.0)), timeout: Duration::from_secs_f64(args.drain_timeout_s.max(0.0)) };
    let keys = match &args.security.api_keys_file {
        Some(path) => ApiKeys::from_file(path, &reload)?,
        None => ApiKeys::none(),
    };
    let tls = |alpn: &[&[u8]]| match (&args.security.tls_cert, &args.security.tls_key) {
        (Some(cert), Some(key)) => conn::tls_acceptor(cert, key, alpn).map(Some),
        _ => Ok(None),
    };
    let http_conns = ConnConfig { tls: tls(&[b"h2", b"http/1.1"])?, ..args.conn_config("http", false) };
    let grpc_conns = ConnConfig { tls: tls(&[b"h2"])?, ..args.conn_config("grpc", true) };
    let wanted = 2 * http_conns.max_connections as u64 + 256;
    if files < wanted {
        tracing::warn!(open_files = files, wanted, "the open-file limit is below 2 × --max-connections + 256: accepting may fail before the limit");
    }
    let shared = Shared { receive: ReceiveBudget::new(args.max_receiving_bytes, args.receive_rules()), keys, draining: Draining::default() };
    let cors_origins = args
        .security
        .cors_origin
        .iter()
        .map(|o| HeaderValue::from_str(o.trim()).with_context(|| format!("--cors-origin {o:?} is not a valid origin")))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let scheme = |tls: bool, plain: &'static str, secure: &'static str| if tls { secure } else { plain };
    // Tests and scripts read this line to find the ports when binding :0 (start-up tests, before "listening").
    tracing::info!(http = %ports.http_addr()?, grpc = %ports.grpc_addr()?, "ports reserved; listening once the models are loaded");

    if let Some(addr) = args.metrics_addr {
        let listener = TcpListener::bind(addr).await.with_context(|| format!("cannot listen on {addr} (--metrics-addr)"))?;
        tracing::info!("metrics on http://{}/metrics", listener.local_addr()?);
        let (metrics_conns, router) = (args.conn_config("metrics", false), http::metrics_router(metrics.clone()));
        // Never closed: it ends with the runtime, so that a scrape during the drain still sees the drain.
        tokio::spawn(async move {
            let (_never_closed, close) = tokio::sync::oneshot::channel();
            conn::serve(listener, router, metrics_conns, close).await
        });
    }

    let options = args.runtime_options();
    let load_delay = Duration::from_millis(args.debug_load_delay_ms);
    let loading = async move {
        tokio::time::sleep(load_delay).await;
        tokio::task::spawn_blocking(move || models::load(&options)).await.context("model loading failed")?
    };
    let registry = tokio::select! {
        registry = loading => registry?,
        () = shutdown.wait() => {
            tracing::info!("stopped before the models were loaded");
            return Ok(Stop::BeforeLoaded);
        }
    };
    let predictor = Predictor::new(registry, args.predictor_config());
    crate::metrics::register_models(predictor.registry().names());
    tracing::info!(models = %predictor.registry().names().join(", "), default = %predictor.registry().default_name(), "models ready");

    let grpc_config = grpc::GrpcConfig { debug_panic: args.debug_routes, stream_send_timeout: grpc_conns.send_timeout, ..args.grpc.config() };
    let grpc_state = GrpcState::new(predictor.clone(), grpc_config, shared.clone()).await;
    let grpc_listener = listen(ports.grpc, "--grpc-addr")?;
    let grpc_addr = grpc_listener.local_addr()?;
    tracing::info!("listening on {}://{grpc_addr}", scheme(grpc_conns.tls.is_some(), "grpc", "grpcs"));
    let grpc_server = tokio::spawn(grpc::serve(grpc_listener, grpc_state, grpc_conns, shutdown.clone(), drain));

    reload.serve_models(predictor.clone(), args.runtime_options());
    if args.watch_models_s > 0.0 {
        reload.watch_folder(args.runtime.models_dir.clone(), Duration::from_secs_f64(args.watch_models_s));
    }
    if args.security.admin_routes && !shared.keys.enabled() {
        tracing::warn!("POST /v1/admin/reload is on without API keys: anyone who reaches the REST port can reload the models");
    }
    let state = AppState {
        predictor,
        shared: shared.clone(),
        metrics,
        max_body_bytes: args.limits.max_body_bytes,
        cors_origins,
        metrics_elsewhere: args.metrics_addr.is_some(),
        admin_reload: args.security.admin_routes.then_some(reload),
    };
    let app = http::router(state, args.debug_routes);
    let listener = listen(ports.http, "--http-addr")?;
    let http_addr = listener.local_addr()?;
    // Tests and scripts read this line to find the port when binding :0, and take it as "ready".
    tracing::info!("listening on {}://{http_addr}", scheme(http_conns.tls.is_some(), "http", "https"));
    if let Some(listening) = listening {
        let _ = listening.send(Listening { http: http_addr, grpc: grpc_addr });
    }
    let (http_result, grpc_result) = tokio::join!(http::serve(listener, app, http_conns, shared.draining, shutdown, drain), grpc_server);
    http_result?;
    grpc_result.context("the gRPC server task failed")??;
    tracing::info!("stopped");
    Ok(Stop::Drained)
}

/// A server in this process, on a runtime of its own (its own thread), for tests and embedders: the same `serve`
/// as `pedcast serve`, shut down (drain included) when dropped instead of on a signal; it has no SIGHUP reload.
/// The process-wide parts are shared by every such server of a process: the metrics recorder (so counts
/// add up across them) and the log subscriber (none unless the embedder installs one).
pub struct InProcess {
    pub http: SocketAddr,
    pub grpc: SocketAddr,
    stop: Trigger,
    thread: Option<std::thread::JoinHandle<anyhow::Result<Stop>>>,
}

impl InProcess {
    /// Starts `args` and returns once both transports listen, or with the error that stopped the start.
    pub fn start(args: ServeArgs) -> anyhow::Result<InProcess> {
        let runtime = tokio::runtime::Builder::new_multi_thread().enable_all().build().context("cannot start the async runtime")?;
        let ports = Ports::reserve(args.http_addr, args.grpc_addr)?;
        let (stop, shutdown) = Shutdown::manual();
        let (listening_tx, listening) = tokio::sync::oneshot::channel();
        let thread = std::thread::Builder::new()
            .name("pedcast-in-process".into())
            .spawn(move || runtime.block_on(serve(args, ports, shutdown, Reload::manual(), Some(listening_tx))))
            .context("cannot start the server thread")?;
        match listening.blocking_recv() {
            Ok(at) => Ok(InProcess { http: at.http, grpc: at.grpc, stop, thread: Some(thread) }),
            Err(_) => Err(thread
                .join()
                .map_err(|_| anyhow::anyhow!("the server thread panicked"))?
                .err()
                .unwrap_or_else(|| anyhow::anyhow!("stopped before it listened"))),
        }
    }

    /// `http://host:port` of the REST listener.
    pub fn base(&self) -> String {
        format!("http://{}", self.http)
    }
}

impl Drop for InProcess {
    /// Shuts down as SIGTERM does and waits for the end of the drain.
    fn drop(&mut self) {
        self.stop.stop();
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

/// What the flags make of each part.
impl ServeArgs {
    /// The rules of a listener, without TLS.
    pub fn conn_config(&self, transport: &'static str, http2_only: bool) -> ConnConfig {
        let secs = |s: f64| Duration::from_secs_f64(s.max(0.001));
        let c = &self.conns;
        ConnConfig {
            transport,
            max_connections: c.max_connections.max(1),
            header_timeout: secs(c.header_timeout_s),
            idle_timeout: secs(c.idle_timeout_s),
            send_timeout: secs(c.send_timeout_s),
            http2_only,
            http2_max_concurrent_streams: c.http2_max_concurrent_streams.max(1),
            http2_keepalive_interval: (c.http2_keepalive_s > 0.0).then(|| secs(c.http2_keepalive_s)),
            http2_keepalive_timeout: ConnConfig::DEFAULT_HTTP2_KEEPALIVE_TIMEOUT,
            http2_max_age: (c.http2_max_connection_age_s > 0.0).then(|| secs(c.http2_max_connection_age_s)),
            tls: None,
        }
    }

    pub fn receive_rules(&self) -> ReceiveRules {
        ReceiveRules { min_rate: self.min_body_rate.max(1), grace: ReceiveRules::DEFAULT_GRACE, timeout: Duration::from_secs(self.body_timeout_s.max(1)) }
    }

    /// The models as `serve` loads them: with a parallel session each when large scenes may use one.
    pub fn runtime_options(&self) -> RuntimeOptions {
        let threads = if self.parallel_min_cost > 0 { self.runtime.pool_size() } else { 1 };
        RuntimeOptions { parallel_threads: threads, ..self.runtime.runtime_options() }
    }

    pub fn predictor_config(&self) -> PredictorConfig {
        PredictorConfig {
            limits: self.limits.limits(),
            max_in_flight: self.max_in_flight,
            concurrency: self.runtime.pool_size(),
            queue_capacity: self.queue_capacity,
            queue_timeout: Duration::from_millis(self.queue_timeout_ms),
            inference_timeout: (self.inference_timeout_ms > 0).then(|| Duration::from_millis(self.inference_timeout_ms)),
            max_running_cost: self.max_running_cost,
            parallel_min_cost: self.parallel_min_cost,
            batching: BatchConfig {
                max_scenes: self.batch_max_scenes.map_or(BatchConfig::DEFAULT.max_scenes, usize::from),
                exact_only: self.batch_max_scenes.is_none(),
                max_pedestrians: self.batch_max_pedestrians.max(1),
                max_wait: Duration::from_micros(self.batch_max_wait_us),
            },
            sessions: self.sessions.limits(),
        }
    }
}
