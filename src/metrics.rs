//! Prometheus metrics: the names in one place, and the recorder the `/metrics` route renders.

use std::sync::OnceLock;
use std::time::Duration;

use metrics_exporter_prometheus::{Matcher, PrometheusBuilder, PrometheusHandle};

pub const REQUESTS: &str = "pedcast_requests_total";
pub const REQUEST_SECONDS: &str = "pedcast_request_duration_seconds";
pub const IN_FLIGHT: &str = "pedcast_requests_in_flight";
pub const VALIDATION_SECONDS: &str = "pedcast_validation_seconds";
pub const QUEUE_WAIT_SECONDS: &str = "pedcast_queue_wait_seconds";
pub const QUEUE_DEPTH: &str = "pedcast_queue_depth";
pub const INFERENCE_SECONDS: &str = "pedcast_inference_seconds";
pub const INFERENCES_RUNNING: &str = "pedcast_inferences_running";
pub const SERIALIZATION_SECONDS: &str = "pedcast_serialization_seconds";
pub const SCENE_PEDESTRIANS: &str = "pedcast_scene_pedestrians";
pub const BATCH_SCENES: &str = "pedcast_batch_scenes";
pub const REJECTED: &str = "pedcast_rejected_total";
pub const CONNECTIONS: &str = "pedcast_connections_open";
pub const CONNECTIONS_CLOSED: &str = "pedcast_connections_closed_total";
pub const ACCEPT_ERRORS: &str = "pedcast_accept_errors_total";
pub const AUTH_FAILURES: &str = "pedcast_auth_failures_total";
pub const MODEL_RELOADS: &str = "pedcast_model_reloads_total";
pub const MODEL_RELOAD_FAILED: &str = "pedcast_model_reload_failed";
pub const SESSIONS_OPEN: &str = "pedcast_sessions_open";
pub const SESSION_SCENES: &str = "pedcast_session_scenes_held";
pub const SESSION_BYTES: &str = "pedcast_session_bytes_held";
pub const SESSION_BOUNDS: &str = "pedcast_session_bounds_total";
pub const SESSION_FORECASTS: &str = "pedcast_session_forecasts_total";
pub const ONLINE_SCORED: &str = "pedcast_online_scored_total";
pub const ONLINE_MISSED: &str = "pedcast_online_missed_total";
pub const ONLINE_UNSCORED: &str = "pedcast_online_unscored_total";
pub const ONLINE_MIN_ADE: &str = "pedcast_online_min_ade_meters";
pub const ONLINE_MIN_FDE: &str = "pedcast_online_min_fde_meters";
pub const ONLINE_MEAN_ADE: &str = "pedcast_online_mean_ade_meters";
pub const ONLINE_COVERAGE: &str = "pedcast_online_coverage_90_ratio";
pub const ONLINE_MODES_MIN_FDE: &str = "pedcast_online_modes_min_fde_meters";
pub const ONLINE_MODES_BRIER_MIN_FDE: &str = "pedcast_online_modes_brier_min_fde_meters";
pub const ONLINE_CONFLICTS_SCORED: &str = "pedcast_online_conflicts_scored_total";
pub const ONLINE_CONFLICTS_HAPPENED: &str = "pedcast_online_conflicts_happened_total";
pub const ONLINE_CONFLICT_SQUARED_ERROR: &str = "pedcast_online_conflict_squared_error";

/// Installs the process-wide recorder once; later calls get the same handle (tests and benches build several
/// servers in one process).
pub fn install() -> PrometheusHandle {
    static HANDLE: OnceLock<PrometheusHandle> = OnceLock::new();
    HANDLE
        .get_or_init(|| {
            let seconds = [0.0001, 0.00025, 0.0005, 0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0];
            let counts = [0.0, 1.0, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0, 200.0, 512.0];
            // Errors of pedestrian forecasts at 4.8 s: DUT's are tenths of a metre, a miss is above 2 m.
            let meters = [0.05, 0.1, 0.2, 0.3, 0.5, 0.75, 1.0, 1.5, 2.0, 3.0, 5.0, 10.0];
            let builder = PrometheusBuilder::new()
                .set_buckets_for_metric(Matcher::Suffix("_seconds".into()), &seconds)
                .and_then(|b| b.set_buckets_for_metric(Matcher::Full(SCENE_PEDESTRIANS.into()), &counts))
                .and_then(|b| b.set_buckets_for_metric(Matcher::Full(BATCH_SCENES.into()), &[1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 64.0]))
                .and_then(|b| b.set_buckets_for_metric(Matcher::Suffix("_meters".into()), &meters))
                .and_then(|b| b.set_buckets_for_metric(Matcher::Full(ONLINE_COVERAGE.into()), &[0.0, 0.25, 0.5, 0.75, 0.9, 1.0]))
                .and_then(|b| b.set_buckets_for_metric(Matcher::Full(ONLINE_CONFLICT_SQUARED_ERROR.into()), &[0.001, 0.01, 0.05, 0.1, 0.25, 0.5, 1.0]))
                .expect("static, non-empty buckets");
            let handle = match builder.install_recorder() {
                Ok(h) => h,
                // Someone else's recorder is installed (an embedding program): ours still renders, unused.
                Err(_) => PrometheusBuilder::new().build_recorder().handle(),
            };
            describe();
            register_families();
            handle
        })
        .clone()
}

/// How often the recorder folds its histograms' samples into their buckets. The recorder keeps every sample
/// until then (`install_recorder` starts no upkeep of its own, unlike the exporter's `install`), so without this
/// each request's histogram samples stayed in memory until a scrape of `/metrics`: about 150 bytes per request
/// where nothing scrapes. Bound: the samples of one interval.
pub const UPKEEP_INTERVAL: Duration = Duration::from_secs(1);

/// The recorder's upkeep, run every `UPKEEP_INTERVAL` on the runtime it was started on, until dropped.
pub struct Upkeep(tokio::task::JoinHandle<()>);

impl Upkeep {
    pub fn start(handle: PrometheusHandle) -> Upkeep {
        Upkeep(tokio::spawn(async move {
            let mut every = tokio::time::interval(UPKEEP_INTERVAL);
            every.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
            loop {
                every.tick().await;
                handle.run_upkeep();
            }
        }))
    }
}

impl Drop for Upkeep {
    fn drop(&mut self) {
        self.0.abort();
    }
}

/// Every family at 0 from the start, not absent until it first moves: a query, an alert on `rate(...)` or a test
/// waiting for a gauge back to 0 cannot tell a series never emitted from one at 0, and a renamed metric would read
/// as an idle one. Each label set registered is one the server emits (`increment(0)` registers without moving a
/// value; a histogram handle, without a sample). The per-model families follow the models (`register_models`).
fn register_families() {
    use metrics::{counter, gauge, histogram};
    for name in [QUEUE_DEPTH, INFERENCES_RUNNING, SESSIONS_OPEN, SESSION_SCENES, SESSION_BYTES, MODEL_RELOAD_FAILED] {
        gauge!(name).increment(0.0);
    }
    for name in [VALIDATION_SECONDS, QUEUE_WAIT_SECONDS, SERIALIZATION_SECONDS, SCENE_PEDESTRIANS, BATCH_SCENES] {
        let _ = histogram!(name);
    }
    for transport in ["http", "grpc"] {
        gauge!(IN_FLIGHT, "transport" => transport).increment(0.0);
        gauge!(CONNECTIONS, "transport" => transport).increment(0.0);
        counter!(ACCEPT_ERRORS, "transport" => transport).increment(0);
        counter!(AUTH_FAILURES, "transport" => transport).increment(0);
        for reason in ["idle_timeout", "header_timeout", "send_timeout", "tls_handshake", "drain"] {
            counter!(CONNECTIONS_CLOSED, "transport" => transport, "reason" => reason).increment(0);
        }
    }
    for reason in ["in_flight_limit", "queue_full", "queue_timeout", "sessions", "receive_budget", "slow_body", "stream_not_read"] {
        counter!(REJECTED, "reason" => reason).increment(0);
    }
    for result in ["ok", "failed"] {
        counter!(MODEL_RELOADS, "result" => result).increment(0);
    }
    for bound in ["scenes", "bytes", "scene_idle", "session_idle", "lifetime"] {
        counter!(SESSION_BOUNDS, "bound" => bound).increment(0);
    }
    for outcome in ["forecast", "warming_up", "error"] {
        counter!(SESSION_FORECASTS, "outcome" => outcome).increment(0);
    }
    let _ = histogram!(REQUEST_SECONDS, "route" => "/v1/predict", "transport" => "http");
    let _ = histogram!(REQUEST_SECONDS, "route" => "/pedcast.v1.Predictor/Predict", "transport" => "grpc");
}

/// The reasons a session pedestrian forecast goes unscored (`predict::online::Unscored`'s codes).
pub const UNSCORED_REASONS: [&str; 4] = ["vanished", "scene_ended", "session_bytes", "session_ended"];

/// The per-model families at 0 for each of `models` (at start-up, and for the models a reload adds): a dashboard
/// or an alert on a model's rate sees a series from a replica's start, not from its first forecast.
pub fn register_models<'a>(models: impl IntoIterator<Item = &'a str>) {
    use metrics::{counter, histogram};
    for model in models {
        let model = model.to_string();
        counter!(REQUESTS, "route" => "/v1/predict", "model" => model.clone(), "status" => "200", "transport" => "http").increment(0);
        counter!(REQUESTS, "route" => "/pedcast.v1.Predictor/Predict", "model" => model.clone(), "status" => "Ok", "transport" => "grpc").increment(0);
        counter!(ONLINE_SCORED, "model" => model.clone()).increment(0);
        counter!(ONLINE_MISSED, "model" => model.clone()).increment(0);
        counter!(ONLINE_CONFLICTS_SCORED, "model" => model.clone()).increment(0);
        counter!(ONLINE_CONFLICTS_HAPPENED, "model" => model.clone()).increment(0);
        for reason in UNSCORED_REASONS {
            counter!(ONLINE_UNSCORED, "model" => model.clone(), "reason" => reason).increment(0);
        }
        for name in [
            INFERENCE_SECONDS,
            ONLINE_MIN_ADE,
            ONLINE_MIN_FDE,
            ONLINE_MEAN_ADE,
            ONLINE_COVERAGE,
            ONLINE_MODES_MIN_FDE,
            ONLINE_MODES_BRIER_MIN_FDE,
            ONLINE_CONFLICT_SQUARED_ERROR,
        ] {
            let _ = histogram!(name, "model" => model.clone());
        }
    }
}

fn describe() {
    use metrics::{describe_counter, describe_gauge, describe_histogram, Unit};
    describe_counter!(REQUESTS, "requests by route, model, status and transport (http: HTTP status; grpc: gRPC code, one per stream message)");
    describe_histogram!(REQUEST_SECONDS, Unit::Seconds, "request latency by route and transport");
    describe_gauge!(IN_FLIGHT, "requests being handled, by transport (an open gRPC stream counts once)");
    describe_histogram!(VALIDATION_SECONDS, Unit::Seconds, "scene validation and tensor building");
    describe_histogram!(QUEUE_WAIT_SECONDS, Unit::Seconds, "wait for an inference slot");
    describe_gauge!(QUEUE_DEPTH, "scenes waiting for an inference slot");
    describe_histogram!(INFERENCE_SECONDS, Unit::Seconds, "ONNX Runtime run plus forecast assembly, by model");
    describe_gauge!(INFERENCES_RUNNING, "inferences running now");
    describe_histogram!(SERIALIZATION_SECONDS, Unit::Seconds, "response serialization");
    describe_histogram!(SCENE_PEDESTRIANS, "pedestrians predicted per scene");
    describe_histogram!(BATCH_SCENES, "scenes per model run (1 unless batching is on)");
    describe_counter!(REJECTED, "requests refused for overload, by reason");
    describe_gauge!(CONNECTIONS, "open connections, by transport");
    describe_counter!(
        CONNECTIONS_CLOSED,
        "connections closed by the server, by transport and reason (idle_timeout, header_timeout, send_timeout, tls_handshake, drain)"
    );
    describe_counter!(ACCEPT_ERRORS, "failed accepts (e.g. out of file descriptors), by transport");
    describe_counter!(MODEL_RELOADS, "reloads of the models folder (SIGHUP), by result (ok, failed)");
    describe_gauge!(MODEL_RELOAD_FAILED, "1 when the last reload failed and the models before it are still in service, else 0");
    describe_counter!(AUTH_FAILURES, "requests refused for a missing or unknown API key, by transport");
    describe_gauge!(SESSIONS_OPEN, "gRPC sessions open (the cap: --max-sessions)");
    describe_gauge!(SESSION_SCENES, "scenes held by open sessions (per session at most --session-max-scenes)");
    describe_gauge!(SESSION_BYTES, Unit::Bytes, "history held by open sessions (per session at most --session-max-bytes)");
    describe_counter!(SESSION_BOUNDS, "session bounds reached, by bound (scenes, bytes, scene_idle, session_idle, lifetime)");
    describe_counter!(SESSION_FORECASTS, "forecasts asked of sessions, by outcome (forecast, warming_up, error)");
    describe_counter!(ONLINE_SCORED, "session pedestrian forecasts scored against the frames that followed them, by model");
    describe_counter!(ONLINE_MISSED, "scored session pedestrian forecasts whose best-of-S FDE is above 2 m, by model");
    describe_counter!(ONLINE_UNSCORED, "session pedestrian forecasts not scored, by model and reason (vanished, scene_ended, session_bytes, session_ended)");
    describe_histogram!(ONLINE_MIN_ADE, "best-of-S ADE of scored session forecasts (m), by model");
    describe_histogram!(ONLINE_MIN_FDE, "best-of-S FDE of scored session forecasts (m), by model");
    describe_histogram!(ONLINE_MEAN_ADE, "ADE of the mean trajectory of scored session forecasts (m), by model");
    describe_histogram!(ONLINE_COVERAGE, "share of a scored forecast's 12 true positions inside the step's 90% ellipse, by model");
    describe_histogram!(ONLINE_MODES_MIN_FDE, "minFDE of the modes of scored session forecasts that asked modes (m), by model");
    describe_histogram!(ONLINE_MODES_BRIER_MIN_FDE, "AV2 brier-minFDE of the modes of scored session forecasts (m), by model");
    describe_counter!(
        ONLINE_CONFLICTS_SCORED,
        "session conflicts (pedestrian, vehicle seen at t0) scored against the vehicle's and the pedestrian's true paths, by model"
    );
    describe_counter!(ONLINE_CONFLICTS_HAPPENED, "scored session conflicts whose true paths did conflict, by model: over the scored ones, the observed rate");
    describe_histogram!(
        ONLINE_CONFLICT_SQUARED_ERROR,
        "(answered probability - what happened)^2 of scored session conflicts, by model: its mean is the Brier score"
    );
}
