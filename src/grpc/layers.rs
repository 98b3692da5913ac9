//! The layers around every gRPC call: its span, the client's deadline, the API key, the receive budget of a
//! unary message, and a panic answered INTERNAL.

use std::collections::HashMap;
use std::time::Duration;

use metrics::counter;
use tonic::{Code, Request, Status};
use tonic_types::{ErrorDetails, StatusExt};
use tracing::Instrument;

use super::convert::{status_of, ERROR_DOMAIN, PREDICT, SERVICE_NAME};
use crate::error::{panic_message, PredictError};
use crate::metrics as m;
use crate::serve::admission::{receive_error, ReceiveBudget, ReceiveError};
use crate::serve::auth::{ApiKeys, AuthError};
use crate::serve::telemetry;

/// A panicking handler is a bug: logged, answered INTERNAL, and the connection and the server stay up.
pub(super) fn panic_status(err: Box<dyn std::any::Any + Send + 'static>) -> tonic::codegen::http::Response<String> {
    tracing::error!(panic = %panic_message(err.as_ref()), "gRPC handler panicked");
    status_of(&PredictError::Internal { message: "the server hit a bug; it has been logged".into() }).into_http()
}

/// A span for each call of the prediction service (health and reflection calls have none), the continuation of the
/// caller's `traceparent` metadata (`telemetry::continue_trace`); for a stream it lasts until its last request is
/// answered.
pub(super) async fn call_span(req: axum::extract::Request, next: axum::middleware::Next) -> axum::response::Response {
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
pub(super) async fn client_deadline(req: axum::extract::Request, next: axum::middleware::Next) -> axum::response::Response {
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
pub(super) fn check_key(keys: &ApiKeys, req: &Request<()>) -> Result<(), Status> {
    keys.check(req.metadata().get("authorization").map(|v| v.as_bytes())).map_err(|e: AuthError| {
        counter!(m::AUTH_FAILURES, "transport" => "grpc").increment(1);
        let mut details = ErrorDetails::new();
        details.set_error_info(e.code(), ERROR_DOMAIN, HashMap::new());
        Status::with_error_details(Code::Unauthenticated, e.to_string(), details)
    })
}

/// A unary Predict's (or V2 ModelInfer's) message is received under the receive budget and the minimum rate it shares with REST
/// bodies (a stream's messages are bounded by its window and HTTP/2 flow control instead).
pub(super) fn receiving(receive: &ReceiveBudget, req: axum::extract::Request) -> axum::extract::Request {
    if req.uri().path() != PREDICT && req.uri().path() != crate::grpc::v2::MODEL_INFER {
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
}
