//! The `pedcast` commands: wiring of the modules, nothing else.

use std::io::Read;
use std::time::{Duration, Instant};

use anyhow::Context;

use crate::config::{BatchingArgs, Cli, Command, EvalArgs, LogFormat, PredictArgs, ProbeArgs, RuntimeArgs, ServeArgs, SynthArgs};
use crate::engine::batching::{self, BatchingEntry, BatchingFile, BatchingTable};
use crate::engine::models;
use crate::engine::onnx::ORT_VERSION;
use crate::predict::exactness;
use crate::predict::{Predictor, PredictorConfig};
use crate::scene::PredictRequest;
use crate::serve::reload::Reload;
use crate::serve::shutdown::Shutdown;
use crate::serve::telemetry;
use crate::wire::json;
use crate::wire::json::ErrorEnvelope;
use crate::{app, eval, synth};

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
        Command::Batching(args) => batching_cmd(args),
    }
}

fn batching_cmd(mut args: BatchingArgs) -> anyhow::Result<u8> {
    args.runtime.pool_size = Some(1);
    let registry = models::load(&args.runtime.runtime_options())?;
    let infos: Vec<_> = registry.models().map(|m| m.info().clone()).collect();
    let predictor = Predictor::new(registry, PredictorConfig::default());
    let mut table =
        BatchingTable { onnxruntime: ORT_VERSION.to_string(), cpu: batching::cpu_features(), grid: exactness::GRID.to_string(), models: Default::default() };
    for info in infos {
        let measured = predictor.batching_exactness(&info.name).map_err(|e| anyhow::anyhow!("{}: {e}", info.name))?;
        tracing::info!(model = %info.name, exact = measured.exact, largest_difference_m = measured.largest_difference_m, "measured");
        let entry = BatchingEntry { version: info.version, exact: measured.exact, largest_difference_m: measured.largest_difference_m };
        table.models.insert(info.name, entry);
    }
    match args.write {
        Some(path) => {
            // the other kinds of CPU measured stay in the file
            let file = BatchingFile::load(&path).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
            let file = file.unwrap_or(BatchingFile::Tables { tables: Vec::new() }).with(table);
            let json = serde_json::to_string_pretty(&file)? + "\n";
            std::fs::write(&path, json).with_context(|| format!("cannot write {}", path.display()))?
        }
        None => print!("{}", serde_json::to_string_pretty(&table)? + "\n"),
    }
    Ok(0)
}

fn probe_cmd(args: ProbeArgs) -> anyhow::Result<u8> {
    let addr = crate::probe::loopback_for(args.http_addr);
    let scheme = if args.tls_cert.is_some() { "https" } else { "http" };
    match crate::probe::get(addr, &args.path, Duration::from_secs_f64(args.timeout_s.max(0.001)), args.tls_cert.as_deref()) {
        Ok(answer) => {
            println!("{scheme}://{addr}{}: {} {}", args.path, answer.status, answer.body);
            Ok(if answer.status == 200 { 0 } else { 1 })
        }
        Err(e) => {
            println!("{scheme}://{addr}{}: no answer ({e})", args.path);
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
        // One signal, two servers: each drains on its own (health / readiness off, delay, close, wait).
        let (shutdown, reload) = (Shutdown::on_signals(), Reload::on_sighup());
        let ports = app::Ports::reserve(args.http_addr, args.grpc_addr)?;
        app::serve(args, ports, shutdown, reload, None).await
    });
    // After the drain, while the runtime still runs: the spans of the last requests are exported.
    telemetry.shutdown();
    if stop? == app::Stop::BeforeLoaded {
        // The model load still running in the blocking pool is not waited for (dropping the runtime would).
        runtime.shutdown_background();
    }
    Ok(0)
}

/// The predictor of an offline command that answers with one model: `model`, else the default.
fn offline_predictor(runtime: &RuntimeArgs, model: Option<&str>) -> anyhow::Result<Predictor> {
    let registry = models::load_one(&runtime.runtime_options(), model)?;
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
    let registry = models::load(&args.runtime_options())?;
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
    let own = predictor.registry().resolve(Some(&model))?.info().mode_calibration();
    let weights = if args.distance_weights.is_empty() { vec![0.0] } else { args.distance_weights.clone() };
    let grid = args
        .temperatures
        .iter()
        .flat_map(|&temperature| weights.iter().map(move |&distance_weight| crate::modes::ModeCalibration { temperature, distance_weight }));
    let modes = args.modes.map(|k| eval::ModesScored { k: k as usize, how: args.reduction.0, calibrations: std::iter::once(own).chain(grid).collect() });
    let totals = eval::evaluate(&predictor, &windows, Some(&model), args.samples, args.seed, &modes, args.runtime.pool_size())?;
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
        worlds: eval::WorldReport::of(&totals.worlds, modes.as_ref().map(|m| m.k)),
        modes: eval::ModesReport::of(&totals.modes, &modes),
        conflicts: eval::ConflictReport::of(&totals.conflicts),
        ellipses: eval::EllipseReport::of(&totals.ellipses),
        samples: args.samples,
        seed: args.seed,
        seconds: (started.elapsed().as_secs_f64() * 100.0).round() / 100.0,
    };
    emit(&serde_json::to_string(&report)?);
    Ok(0)
}
