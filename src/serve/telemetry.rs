//! Logs and tracing export: the `tracing` subscriber of every command, and for `serve --otlp-endpoint` the
//! OpenTelemetry layer that exports spans over OTLP/gRPC, with the W3C trace context of each request.
//!
//! Off by default, and then nothing of OpenTelemetry is installed: no exporter, no layer, and the spans below
//! INFO (the core's `queue_wait` and `inference`, the adapters' `predict` and `serialize`) are disabled at their
//! call sites. A request's `traceparent` then only names its trace id in the request's log lines.
//!
//! With an endpoint, every span of target `pedcast` at DEBUG or above is exported in batches (the SDK's batch
//! processor: a thread of its own, a batch every 5 s or 512 spans, `OTEL_BSP_*` variables; bound: its queue of
//! 2,048 spans, beyond which spans are dropped, not kept, when the collector is slow or gone), with WARN and
//! ERROR events as span events; a request's span is the child of the caller's `traceparent` (W3C TraceContext),
//! else the root of a new trace, and its trace id is in the request's log lines either way. `shutdown`, at the
//! end of the drain, exports what is left.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use anyhow::Context as _;
use axum::http::HeaderMap;
use opentelemetry::propagation::{Extractor, TextMapPropagator};
use opentelemetry::trace::{TraceContextExt, TracerProvider as _};
use opentelemetry_otlp::WithExportConfig;
use opentelemetry_sdk::propagation::TraceContextPropagator;
use opentelemetry_sdk::trace::SdkTracerProvider;
use opentelemetry_sdk::Resource;
use tracing::{Level, Metadata, Span};
use tracing_opentelemetry::OpenTelemetrySpanExt;
use tracing_subscriber::layer::SubscriberExt;
use tracing_subscriber::util::SubscriberInitExt;
use tracing_subscriber::{EnvFilter, Layer};

/// How log lines are written to stderr (`--log-format`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum LogFormat {
    Human,
    Json,
}

/// The service name spans carry, unless `OTEL_SERVICE_NAME` says otherwise.
pub const SERVICE_NAME: &str = "pedcast";
/// Longest wait for one export call to the collector.
const EXPORT_TIMEOUT: Duration = Duration::from_secs(5);
/// Longest wait at shutdown for the last spans to be exported.
const SHUTDOWN_TIMEOUT: Duration = Duration::from_secs(5);

static EXPORTING: AtomicBool = AtomicBool::new(false);

/// Whether spans are exported (`--otlp-endpoint`).
pub fn exporting() -> bool {
    EXPORTING.load(Ordering::Relaxed)
}

/// The installed exporter, if any; `shutdown` flushes it.
pub struct Telemetry {
    provider: Option<SdkTracerProvider>,
}

impl Telemetry {
    /// Exports the spans not yet sent and stops the exporter (at most `SHUTDOWN_TIMEOUT`); a no-op when off.
    pub fn shutdown(&self) {
        if let Some(provider) = &self.provider {
            match provider.shutdown_with_timeout(SHUTDOWN_TIMEOUT) {
                Ok(()) => tracing::info!("spans exported; exporter stopped"),
                Err(e) => tracing::warn!(error = %e, "the last spans may not have been exported"),
            }
        }
    }
}

/// Installs the subscriber: log lines to stderr in `format`, filtered by `filter` (EnvFilter syntax), and, with
/// `otlp_endpoint` (e.g. `http://collector:4317`), the exporting layer. With an endpoint it must run inside a
/// Tokio runtime, which must outlive `Telemetry::shutdown` (the gRPC client lives on it).
pub fn init(format: LogFormat, filter: &str, otlp_endpoint: Option<&str>) -> anyhow::Result<Telemetry> {
    let filter = EnvFilter::try_new(filter).unwrap_or_else(|_| EnvFilter::new("info"));
    let ansi = std::io::IsTerminal::is_terminal(&std::io::stderr());
    let logs = tracing_subscriber::fmt::layer().with_writer(std::io::stderr).with_ansi(ansi);
    let logs = match format {
        LogFormat::Human => logs.boxed(),
        LogFormat::Json => logs.json().flatten_event(true).with_current_span(true).boxed(),
    };
    let registry = tracing_subscriber::registry().with(logs.with_filter(filter));
    let Some(endpoint) = otlp_endpoint else {
        let _ = registry.try_init();
        return Ok(Telemetry { provider: None });
    };
    let exporter = opentelemetry_otlp::SpanExporter::builder()
        .with_tonic()
        .with_endpoint(endpoint)
        .with_timeout(EXPORT_TIMEOUT)
        .build()
        .with_context(|| format!("cannot set up the OTLP exporter for {endpoint} (--otlp-endpoint)"))?;
    let mut resource = Resource::builder().with_attribute(opentelemetry::KeyValue::new("service.version", env!("CARGO_PKG_VERSION")));
    if std::env::var_os("OTEL_SERVICE_NAME").is_none() {
        resource = resource.with_service_name(SERVICE_NAME);
    }
    let provider = SdkTracerProvider::builder().with_batch_exporter(exporter).with_resource(resource.build()).build();
    let spans = tracing_opentelemetry::layer().with_tracer(provider.tracer(SERVICE_NAME)).with_filter(tracing_subscriber::filter::filter_fn(exported));
    let _ = registry.with(spans).try_init();
    EXPORTING.store(true, Ordering::Relaxed);
    tracing::info!(endpoint, "exporting spans over OTLP");
    Ok(Telemetry { provider: Some(provider) })
}

/// The target of spans that are logged but never exported (the REST probes' request spans).
pub const LOGGED_ONLY: &str = "pedcast_logged_only";

/// What the exporting layer sees: pedcast's spans at DEBUG or above, its WARN and ERROR events (span events).
fn exported(meta: &Metadata<'_>) -> bool {
    let level = if meta.is_span() { Level::DEBUG } else { Level::WARN };
    let target = meta.target();
    (target == "pedcast" || target.starts_with("pedcast::")) && *meta.level() <= level
}

/// Makes `span`, the server span of one request (declared with the fields `otel.name`, `otel.kind` and
/// `trace_id`, left empty), the continuation of the caller's trace: its parent is the `traceparent` of `headers`
/// (HTTP headers or gRPC metadata) and `trace_id` names the trace in the request's log lines; `name` (the span's
/// name in the export) is called only when exporting. Call it before the span is entered.
pub fn continue_trace(span: &Span, name: impl FnOnce() -> String, headers: &HeaderMap) {
    if exporting() {
        span.record("otel.name", name());
        span.record("otel.kind", "server");
        let parent = TraceContextPropagator::new().extract(&Headers(headers));
        let _ = span.set_parent(parent);
        let trace_id = span.context().span().span_context().trace_id();
        // Invalid for a span the exporter does not see (`LOGGED_ONLY`): it is logged like one without export.
        if trace_id != opentelemetry::trace::TraceId::INVALID {
            span.record("trace_id", tracing::field::display(trace_id));
            return;
        }
    }
    if let Some(trace_id) = headers.get("traceparent").and_then(|v| v.to_str().ok()).and_then(traceparent_trace_id) {
        span.record("trace_id", tracing::field::display(trace_id));
    }
}

/// The trace id of a W3C `traceparent` (`00-<32 hex>-<16 hex>-<2 hex>`), if it is one.
fn traceparent_trace_id(value: &str) -> Option<&str> {
    let mut parts = value.trim().split('-');
    let (version, trace_id, parent_id, flags) = (parts.next()?, parts.next()?, parts.next()?, parts.next()?);
    let hex = |s: &str, n: usize| s.len() == n && s.bytes().all(|b| b.is_ascii_digit() || (b'a'..=b'f').contains(&b));
    let valid = hex(version, 2) && version != "ff" && hex(trace_id, 32) && hex(parent_id, 16) && hex(flags, 2);
    let zero = |s: &str| s.bytes().all(|b| b == b'0');
    (valid && !zero(trace_id) && !zero(parent_id) && (version != "00" || parts.next().is_none())).then_some(trace_id)
}

/// Headers (or gRPC metadata, which is HTTP/2 headers) as the propagator reads them.
struct Headers<'a>(&'a HeaderMap);

impl Extractor for Headers<'_> {
    fn get(&self, key: &str) -> Option<&str> {
        self.0.get(key).and_then(|v| v.to_str().ok())
    }

    fn keys(&self) -> Vec<&str> {
        self.0.keys().map(|k| k.as_str()).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn traceparents_give_their_trace_id_and_others_none() {
        let id = "4bf92f3577b34da6a3ce929d0e0e4736";
        assert_eq!(traceparent_trace_id(&format!("00-{id}-00f067aa0ba902b7-01")), Some(id));
        // A later version may add fields.
        assert_eq!(traceparent_trace_id(&format!("01-{id}-00f067aa0ba902b7-00-more")), Some(id));
        for bad in [
            String::new(),
            format!("00-{id}-00f067aa0ba902b7"),
            format!("00-{id}-00f067aa0ba902b7-01-more"),
            format!("ff-{id}-00f067aa0ba902b7-01"),
            format!("00-{}-00f067aa0ba902b7-01", id.to_uppercase()),
            "00-00000000000000000000000000000000-00f067aa0ba902b7-01".to_string(),
            format!("00-{id}-0000000000000000-01"),
            format!("00-{id}x-00f067aa0ba902b7-01"),
        ] {
            assert_eq!(traceparent_trace_id(&bad), None, "{bad}");
        }
    }

    #[test]
    fn the_exporter_sees_pedcast_spans_and_warnings_only() {
        use tracing::callsite::Identifier;
        use tracing::field::FieldSet;
        use tracing::metadata::Kind;
        struct Cs;
        impl tracing::Callsite for Cs {
            fn set_interest(&self, _: tracing::subscriber::Interest) {}
            fn metadata(&self) -> &Metadata<'_> {
                unimplemented!()
            }
        }
        static CS: Cs = Cs;
        let meta =
            |target: &'static str, level: Level, kind: Kind| Metadata::new("m", target, level, None, None, None, FieldSet::new(&[], Identifier(&CS)), kind);
        assert!(exported(&meta("pedcast::predict", Level::DEBUG, Kind::SPAN)));
        assert!(!exported(&meta("pedcast::predict", Level::TRACE, Kind::SPAN)));
        assert!(!exported(&meta("h2::proto", Level::INFO, Kind::SPAN)));
        assert!(!exported(&meta(LOGGED_ONLY, Level::INFO, Kind::SPAN)));
        assert!(exported(&meta("pedcast::http", Level::ERROR, Kind::EVENT)));
        assert!(!exported(&meta("pedcast::http", Level::INFO, Kind::EVENT)));
    }
}
