//! The `pedcast` commands: wiring of the modules, nothing else.

use std::io::Read;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::Context;
use axum::http::HeaderValue;

use crate::admission::{Places, ReceiveBudget};
use crate::auth::ApiKeys;
use crate::config::{Cli, Command, EvalArgs, LogFormat, PredictArgs, ProbeArgs, RuntimeArgs, ServeArgs, SynthArgs};
use crate::conn::{self, ConnConfig};
use crate::error::ErrorEnvelope;
use crate::http::{self, AppState};
use crate::predict::{Predictor, PredictorConfig};
use crate::reload::Reload;
use crate::scene::PredictRequest;
use crate::shutdown::{Drain, Shutdown};
use crate::{eval, grpc, json, model, synth, telemetry};

/// Executes a command; `Ok(code)` is the process exit status.
pub fn execute(cli: Cli) -> anyhow::Result<u8> {
    // `serve` installs its own, in its runtime (the OTLP exporter's client lives there).
    if !matches!(cli.command, Command::Serve(_)) {
        telemetry::init(cli.log_format, &cli.log, None)?;
    }
    match cli.command {
        Command::Serve(args) => serve(*args, cli.log_format, &cli.log),
        Command::Predict(args) => predict(args),
        Command::Models(args) => models(args),
        Command::Synth(args) => synth_cmd(args),
        Command::Eval(args) => eval_cmd(args),
        Command::Probe(args) => probe_cmd(args),
    }
}

fn probe_cmd(args: ProbeArgs) -> anyhow::Result<u8> {
    let addr = crate::probe::loopback_for(args.http_addr);
    match crate::probe::get(addr, &args.path, Duration::from_secs_f64(args.timeout_s.max(0.001))) {
        Ok(answer) => {
            println!("http://{addr}{}: {} {}", args.path, answer.status, answer.body);
            Ok(if answer.status == 200 { 0 } else { 1 })
        }
        Err(e) => {
            println!("http://{addr}{}: no answer ({e})", args.path);
            Ok(1)
        }
    }
}

fn serve(args: ServeArgs, log_format: LogFormat, log: &str) -> anyhow::Result<u8> {
    let runtime = tokio::runtime::Builder::new_multi_thread().enable_all().build().context("cannot start the async runtime")?;
    let telemetry = {
        let _in_runtime = runtime.enter();
        telemetry::init(log_format, log, args.otlp_endpoint.as_deref())?
    };
    let stop = runtime.block_on(async move {
        let metrics = crate::metrics::install();
        let _upkeep = crate::metrics::Upkeep::start(metrics.clone());
        let files = conn::raise_file_limit();
        let drain = Drain { delay: Duration::from_secs_f64(args.drain_delay_s.max(0.0)), timeout: Duration::from_secs_f64(args.drain_timeout_s.max(0.0)) };
        // One signal, two servers: each drains on its own (health / readiness off, delay, close, wait).
        let shutdown = Shutdown::on_signals();
        let reload = Reload::on_sighup();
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
        let shared =
            grpc::Shared { places: Places::new(args.max_in_flight), receive: ReceiveBudget::new(args.max_receiving_bytes, args.receive_rules()), keys };
        let scheme = |tls: bool, plain: &'static str, secure: &'static str| if tls { secure } else { plain };

        // Both ports are bound now, so that a port in use stops the start at once rather than after the models
        // load, but listen only once the models are loaded: until then a connection is refused, which a client or
        // a load balancer retries elsewhere at once, rather than left waiting in a backlog or answered 503 or
        // UNAVAILABLE (which a load balancer without active health checks would pass on as answers).
        let grpc_port = reserve(args.grpc_addr, "--grpc-addr")?;
        let http_port = reserve(args.http_addr, "--http-addr")?;
        // Tests and scripts read this line to find the ports when binding :0 (start-up tests, before "listening").
        tracing::info!(http = %http_port.local_addr()?, grpc = %grpc_port.local_addr()?, "ports reserved; listening once the models are loaded");

        if let Some(addr) = args.metrics_addr {
            let listener = tokio::net::TcpListener::bind(addr).await.with_context(|| format!("cannot listen on {addr} (--metrics-addr)"))?;
            tracing::info!("metrics on http://{}/metrics", listener.local_addr()?);
            let (metrics_conns, router) = (args.conn_config("metrics", false), http::metrics_router(metrics.clone()));
            // Never closed: it ends with the process, so that a scrape during the drain still sees the drain.
            tokio::spawn(async move {
                let (_never_closed, close) = tokio::sync::oneshot::channel();
                conn::serve(listener, router, metrics_conns, close).await
            });
        }

        let options = args.runtime_options();
        let load_delay = Duration::from_millis(args.debug_load_delay_ms);
        let loading = async move {
            tokio::time::sleep(load_delay).await;
            tokio::task::spawn_blocking(move || model::load(&options)).await.context("model loading failed")?
        };
        // A stop asked for while the models load ends the start there: there is nothing to drain yet.
        let registry = tokio::select! {
            registry = loading => registry?,
            () = shutdown.wait() => {
                tracing::info!("stopped before the models were loaded");
                return anyhow::Ok(Stop::BeforeLoaded);
            }
        };
        let predictor = Predictor::new(registry, args.predictor_config());
        tracing::info!(models = %predictor.registry().names().join(", "), default = %predictor.registry().default_name(), "models ready");
        let grpc_config = grpc::GrpcConfig { debug_panic: args.debug_routes, stream_send_timeout: grpc_conns.send_timeout, ..args.grpc.config() };
        let grpc_state = grpc::GrpcState::new(predictor.clone(), grpc_config, shared.clone()).await;
        let grpc_listener = listen(grpc_port, "--grpc-addr")?;
        tracing::info!("listening on {}://{}", scheme(grpc_conns.tls.is_some(), "grpc", "grpcs"), grpc_listener.local_addr()?);
        let grpc_server = tokio::spawn(grpc::serve(grpc_listener, grpc_state, grpc_conns, shutdown.clone(), drain));
        reload.serve_models(predictor.clone(), args.runtime_options());
        if args.watch_models_s > 0.0 {
            reload.watch_folder(args.runtime.models_dir.clone(), Duration::from_secs_f64(args.watch_models_s));
        }
        if args.security.admin_routes && !shared.keys.enabled() {
            tracing::warn!("POST /v1/admin/reload is on without API keys: anyone who reaches the REST port can reload the models");
        }

        let draining = Arc::new(AtomicBool::new(false));
        let cors_origins = args
            .security
            .cors_origin
            .iter()
            .map(|o| HeaderValue::from_str(o.trim()).with_context(|| format!("--cors-origin {o:?} is not a valid origin")))
            .collect::<anyhow::Result<Vec<_>>>()?;
        let state = AppState {
            predictor,
            metrics,
            draining: draining.clone(),
            max_body_bytes: args.limits.max_body_bytes,
            receive: shared.receive,
            places: shared.places,
            keys: shared.keys,
            cors_origins,
            metrics_elsewhere: args.metrics_addr.is_some(),
            admin_reload: args.security.admin_routes.then_some(reload),
        };
        let app = http::router(state, args.debug_routes);
        let listener = listen(http_port, "--http-addr")?;
        let addr = listener.local_addr()?;
        // Tests and scripts read this line to find the port when binding :0, and take it as "ready".
        tracing::info!("listening on {}://{addr}", scheme(http_conns.tls.is_some(), "http", "https"));
        let (http_result, grpc_result) = tokio::join!(http::serve(listener, app, http_conns, draining, shutdown, drain), grpc_server);
        http_result?;
        grpc_result.context("the gRPC server task failed")??;
        tracing::info!("stopped");
        Ok(Stop::Drained)
    });
    // After the drain, while the runtime still runs: the spans of the last requests are exported.
    telemetry.shutdown();
    let stop = stop?;
    if stop == Stop::BeforeLoaded {
        // The model load still running in the blocking pool is not waited for (dropping the runtime would).
        runtime.shutdown_background();
    }
    Ok(0)
}

/// How `serve` ended (both are exit status 0).
#[derive(PartialEq)]
enum Stop {
    Drained,
    BeforeLoaded,
}

/// The listen backlog of both ports (tokio's own default for `TcpListener::bind`).
const LISTEN_BACKLOG: u32 = 1024;

/// Binds `addr` without listening: the port is ours, connections to it are refused until `listen`.
fn reserve(addr: std::net::SocketAddr, flag: &str) -> anyhow::Result<tokio::net::TcpSocket> {
    let bind = || -> std::io::Result<tokio::net::TcpSocket> {
        let socket = if addr.is_ipv4() { tokio::net::TcpSocket::new_v4()? } else { tokio::net::TcpSocket::new_v6()? };
        // As TcpListener::bind does: a restart need not wait for the old process's connections in TIME_WAIT.
        socket.set_reuseaddr(true)?;
        socket.bind(addr)?;
        Ok(socket)
    };
    bind().with_context(|| format!("cannot listen on {addr} ({flag})"))
}

fn listen(socket: tokio::net::TcpSocket, flag: &str) -> anyhow::Result<tokio::net::TcpListener> {
    socket.listen(LISTEN_BACKLOG).with_context(|| format!("cannot listen on the address of {flag}"))
}

/// The predictor of an offline command that answers with one model: `model`, else the default.
fn offline_predictor(runtime: &RuntimeArgs, model: Option<&str>) -> anyhow::Result<Predictor> {
    let registry = model::load_one(&runtime.runtime_options(), model)?;
    let config = PredictorConfig { concurrency: runtime.pool_size(), ..PredictorConfig::default() };
    Ok(Predictor::new(registry, config))
}

fn predict(mut args: PredictArgs) -> anyhow::Result<u8> {
    args.runtime.pool_size = Some(args.runtime.pool_size.unwrap_or(1));
    let bytes = if args.scene.as_os_str() == "-" {
        let mut buf = Vec::new();
        std::io::stdin().read_to_end(&mut buf)?;
        buf
    } else {
        std::fs::read(&args.scene).with_context(|| format!("cannot read {}", args.scene.display()))?
    };
    let result = match json::parse::<PredictRequest>(&bytes) {
        Ok(mut req) => {
            req.model = args.model.clone().or(req.model);
            req.seed = args.seed.or(req.seed);
            req.num_samples = args.num_samples.or(req.num_samples);
            // One answer needs one model: loading all of them took most of the command's time.
            offline_predictor(&args.runtime, req.model.as_deref())?.predict_blocking(&req)
        }
        Err(e) => Err(e),
    };
    let print = |v: &dyn erased::Json| if args.pretty { v.pretty() } else { v.compact() };
    match result {
        Ok(forecast) => {
            // The API's own bytes and a newline; --pretty prints the same value indented.
            let json = json::forecast(&forecast);
            match args.pretty {
                true => emit(&serde_json::from_slice::<serde_json::Value>(&json).ok().and_then(|v| serde_json::to_string_pretty(&v).ok()).unwrap_or_default()),
                false => emit(&String::from_utf8_lossy(&json)),
            }
            Ok(0)
        }
        Err(e) => {
            eprintln!("{}", print(&ErrorEnvelope::from(&e)));
            Ok(1)
        }
    }
}

/// One line to stdout; a closed pipe (`pedcast models | head`) is the reader's choice, not an error.
fn emit(text: &str) {
    use std::io::Write;
    let mut out = std::io::stdout().lock();
    let _ = writeln!(out, "{text}").and_then(|_| out.flush());
}

/// Printing either a forecast or an error with one closure.
mod erased {
    pub trait Json {
        fn compact(&self) -> String;
        fn pretty(&self) -> String;
    }
    impl<T: serde::Serialize> Json for T {
        fn compact(&self) -> String {
            serde_json::to_string(self).unwrap_or_default()
        }
        fn pretty(&self) -> String {
            serde_json::to_string_pretty(self).unwrap_or_default()
        }
    }
}

fn models(mut args: RuntimeArgs) -> anyhow::Result<u8> {
    args.pool_size = Some(1);
    let registry = model::load(&args.runtime_options())?;
    emit(&serde_json::to_string_pretty(&registry.catalog())?);
    Ok(0)
}

fn synth_cmd(args: SynthArgs) -> anyhow::Result<u8> {
    let scene = synth::scene(&synth::SynthOptions {
        pedestrians: args.pedestrians,
        vehicles: args.vehicles,
        seed: args.seed,
        hz: args.hz,
        history_s: args.history_s,
        t0: args.t0,
        num_samples: args.num_samples,
    });
    let json = serde_json::to_string(&scene)?;
    match args.out {
        Some(path) => std::fs::write(&path, json + "\n").with_context(|| format!("cannot write {}", path.display()))?,
        None => emit(&json),
    }
    Ok(0)
}

fn eval_cmd(args: EvalArgs) -> anyhow::Result<u8> {
    let started = Instant::now();
    let files = eval::data_files(&args.data, &args.files)?;
    let windows = eval::load(args.format.into(), &files)?;
    let predictor = offline_predictor(&args.runtime, args.model.as_deref())?;
    let model = predictor.registry().resolve(args.model.as_deref())?.info().name.clone();
    let totals = eval::evaluate(&predictor, &windows, Some(&model), args.samples, args.seed, args.runtime.pool_size())?;
    let report = eval::EvalReport {
        model,
        format: format!("{:?}", args.format).to_lowercase(),
        files: files.iter().filter_map(|f| f.file_stem().and_then(|s| s.to_str()).map(str::to_string)).collect(),
        windows: windows.len(),
        pedestrians: totals.pedestrians,
        ade: totals.ade / totals.pedestrians as f64,
        fde: totals.fde / totals.pedestrians as f64,
        miss_rate: totals.miss_rate(),
        kde_nll: totals.kde_nll(),
        kde_degenerate_rate: totals.kde_degenerate_rate(),
        vehicle_proximity_rate: totals.vehicle_proximity_rates().0,
        vehicle_proximity_rate_05: totals.vehicle_proximity_rates().1,
        samples: args.samples,
        seed: args.seed,
        seconds: (started.elapsed().as_secs_f64() * 100.0).round() / 100.0,
    };
    emit(&serde_json::to_string(&report)?);
    Ok(0)
}
