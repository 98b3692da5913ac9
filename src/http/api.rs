//! What the REST routes share: the state, the one error type with its one mapping to HTTP statuses
//! (`ApiError::status`; core errors by their kind, `status_of`), and bodies read under the server's limits.

use axum::body::Body;
use axum::extract::Request;
use axum::http::{header, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use metrics_exporter_prometheus::PrometheusHandle;
use serde::de::DeserializeOwned;
use serde::Serialize;

use crate::error::{Detail, ErrorBody, ErrorKind, PredictError};
use crate::predict::{Admitted, Predictor};
use crate::serve::admission::{receive_error, ReceiveError};
use crate::serve::auth::AuthError;
use crate::serve::reload::Reload;
use crate::serve::Shared;
use crate::wire::json;
use crate::wire::json::ErrorEnvelope;

#[derive(Clone)]
pub struct AppState {
    pub predictor: Predictor,
    /// The receive budget, the keys and the drain's announcement (`/readyz` 503 from then on), shared with gRPC.
    pub shared: Shared,
    pub metrics: PrometheusHandle,
    pub max_body_bytes: usize,
    /// Origins allowed to call from a browser page hosted elsewhere (CORS); empty: none.
    pub cors_origins: Vec<HeaderValue>,
    /// `/metrics` is served on its own listener (`--metrics-addr`), not on this one.
    pub metrics_elsewhere: bool,
    /// `--admin-routes`: POST /v1/admin/reload asks this for a reload.
    pub admin_reload: Option<Reload>,
}

/// The statuses of core errors, by kind.
pub fn status_of(e: &PredictError) -> StatusCode {
    match e.kind() {
        ErrorKind::Malformed => StatusCode::BAD_REQUEST,
        ErrorKind::UnknownModel => StatusCode::NOT_FOUND,
        ErrorKind::SceneRule => StatusCode::UNPROCESSABLE_ENTITY,
        ErrorKind::Conflict => StatusCode::CONFLICT,
        ErrorKind::Overloaded | ErrorKind::ShuttingDown | ErrorKind::DeadlineExceeded => StatusCode::SERVICE_UNAVAILABLE,
        ErrorKind::Bug => StatusCode::INTERNAL_SERVER_ERROR,
    }
}

/// What a REST client can get wrong: anything the core rejects, and what only HTTP has (bodies, routes).
#[derive(Debug, thiserror::Error)]
pub enum ApiError {
    #[error(transparent)]
    Core(#[from] PredictError),
    #[error("the request body is larger than the limit of {limit} bytes; split the scene or the batch")]
    BodyTooLarge { limit: usize },
    #[error("{reason}; send the body in one go, or faster")]
    BodyTimeout { reason: String },
    #[error(transparent)]
    Auth(#[from] AuthError),
    #[error("no route {method} {path}; see GET /openapi.yaml for the API")]
    RouteNotFound { method: String, path: String },
    #[error("method {method} is not allowed on {path}")]
    MethodNotAllowed { method: String, path: String },
    #[error("the request body is encoded as {encoding:?}; send it as is, or as gzip or zstd (Content-Encoding)")]
    UnsupportedEncoding { encoding: String },
    #[error("no answer of {path} is {accept:?}; accept application/json (or */*){also}")]
    NotAcceptable { path: &'static str, accept: String, also: &'static str },
    #[error("{path} takes {takes}, not {content_type:?}")]
    UnsupportedMediaType { path: &'static str, content_type: String, takes: &'static str },
}

impl ApiError {
    /// The codes of the HTTP-only cases; the core's are `PredictError::CODES`.
    pub const CODES: &'static [&'static str] = &[
        "body_too_large",
        "body_timeout",
        "route_not_found",
        "method_not_allowed",
        "api_key_missing",
        "api_key_unknown",
        "unsupported_content_encoding",
        "not_acceptable",
        "unsupported_media_type",
    ];

    pub fn code(&self) -> &'static str {
        match self {
            ApiError::Core(e) => e.code(),
            ApiError::BodyTooLarge { .. } => Self::CODES[0],
            ApiError::BodyTimeout { .. } => Self::CODES[1],
            ApiError::RouteNotFound { .. } => Self::CODES[2],
            ApiError::MethodNotAllowed { .. } => Self::CODES[3],
            ApiError::Auth(e) => e.code(),
            ApiError::UnsupportedEncoding { .. } => Self::CODES[6],
            ApiError::NotAcceptable { .. } => Self::CODES[7],
            ApiError::UnsupportedMediaType { .. } => Self::CODES[8],
        }
    }

    /// The one mapping from errors to HTTP statuses.
    pub fn status(&self) -> StatusCode {
        match self {
            ApiError::Core(e) => status_of(e),
            ApiError::BodyTooLarge { .. } => StatusCode::PAYLOAD_TOO_LARGE,
            ApiError::BodyTimeout { .. } => StatusCode::REQUEST_TIMEOUT,
            ApiError::RouteNotFound { .. } => StatusCode::NOT_FOUND,
            ApiError::MethodNotAllowed { .. } => StatusCode::METHOD_NOT_ALLOWED,
            ApiError::Auth(_) => StatusCode::UNAUTHORIZED,
            ApiError::UnsupportedEncoding { .. } | ApiError::UnsupportedMediaType { .. } => StatusCode::UNSUPPORTED_MEDIA_TYPE,
            ApiError::NotAcceptable { .. } => StatusCode::NOT_ACCEPTABLE,
        }
    }

    fn envelope(&self) -> ErrorEnvelope {
        match self {
            ApiError::Core(e) => ErrorEnvelope::from(e),
            other => ErrorEnvelope { error: ErrorBody { code: other.code(), message: other.to_string(), details: Vec::<Detail>::new() } },
        }
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let status = self.status();
        if status.is_server_error() && status != StatusCode::SERVICE_UNAVAILABLE {
            tracing::error!(code = self.code(), "{self}");
        } else {
            tracing::debug!(code = self.code(), "{self}");
        }
        let mut resp = json_response(status, &self.envelope());
        match &self {
            ApiError::Core(e) => {
                if let Some(s) = e.retry_after() {
                    resp.headers_mut().insert(header::RETRY_AFTER, HeaderValue::from(s));
                }
            }
            ApiError::Auth(_) => {
                resp.headers_mut().insert(header::WWW_AUTHENTICATE, HeaderValue::from_static("Bearer realm=\"pedcast\""));
            }
            // RFC 9110 §15.5.16: a 415 for a content coding lists the codings the server takes.
            ApiError::UnsupportedEncoding { .. } => {
                resp.headers_mut().insert(header::ACCEPT_ENCODING, HeaderValue::from_static(REQUEST_ENCODINGS));
            }
            _ => {}
        }
        resp
    }
}

pub(crate) fn json_response<T: Serialize>(status: StatusCode, body: &T) -> Response {
    match serde_json::to_vec(body) {
        Ok(bytes) => (status, [(header::CONTENT_TYPE, "application/json")], bytes).into_response(),
        Err(e) => (StatusCode::INTERNAL_SERVER_ERROR, format!("cannot serialize the response: {e}")).into_response(),
    }
}

/// A JSON body under the server's size and time limits, whose every rejection is an API error
/// (axum's own `Json` answers plain text and insists on a content type; curl's `-d` sends a form type), and the
/// prediction place it took once it had arrived.
pub struct JsonBody<T>(pub T, pub Admitted);

/// Bodies above this are parsed on the blocking pool: a 4 MiB scene takes tens of milliseconds to parse, which
/// would stall every other connection served by the same async worker.
const PARSE_INLINE_MAX: usize = 64 * 1024;

impl<T: DeserializeOwned + Send + 'static> JsonBody<T> {
    /// The body parsed as JSON, and its prediction place. The routes' extractor (`formats`) checks the media types
    /// first.
    pub(crate) async fn read(req: Request, st: &AppState) -> Result<Self, ApiError> {
        let (bytes, admitted) = admitted_body(req, st).await?;
        let parsed = if bytes.len() <= PARSE_INLINE_MAX {
            json::parse(&bytes)
        } else {
            tokio::task::spawn_blocking(move || json::parse(&bytes))
                .await
                .unwrap_or_else(|e| Err(PredictError::Internal { message: format!("parse task failed: {e}") }))
        };
        Ok(JsonBody(parsed?, admitted))
    }
}

/// A prediction body (in a content coding taken, under the limits), then its prediction place.
pub(crate) async fn admitted_body(req: Request, st: &AppState) -> Result<(bytes::Bytes, Admitted), ApiError> {
    // `decompress` (RequestDecompressionLayer) has decoded gzip and zstd bodies and removed their header; any
    // other coding is still named here.
    if let Some(encoding) = req.headers().get(header::CONTENT_ENCODING).filter(|v| !v.as_bytes().eq_ignore_ascii_case(b"identity")) {
        return Err(ApiError::UnsupportedEncoding { encoding: String::from_utf8_lossy(encoding.as_bytes()).into_owned() });
    }
    let bytes = read_body(req.into_body(), st).await?;
    Ok((bytes, st.predictor.admit()?))
}

/// The content codings a request body may come in (`Content-Encoding`), besides none.
pub const REQUEST_ENCODINGS: &str = "gzip, zstd";

/// A body as it arrives, or decoded from gzip or zstd as it arrives: the size limit, the receive budget and the
/// rate apply to the decoded bytes, so that a small compressed body that inflates past `--max-body-bytes` is
/// refused with 413 once the limit's worth has been decoded, never decoded whole.
pub(crate) async fn read_body(body: Body, st: &AppState) -> Result<bytes::Bytes, ApiError> {
    let limit = st.max_body_bytes;
    match axum::body::to_bytes(Body::new(st.shared.receive.receive(body)), limit).await {
        Ok(bytes) => Ok(bytes),
        Err(e) => {
            let source = std::error::Error::source(&e);
            if source.is_some_and(|s| s.is::<http_body_util::LengthLimitError>()) {
                return Err(ApiError::BodyTooLarge { limit });
            }
            Err(match source.and_then(receive_error) {
                Some(ReceiveError::BudgetFull) => ApiError::Core(ReceiveError::overloaded()),
                Some(late) => ApiError::BodyTimeout { reason: late.to_string() },
                None => ApiError::Core(PredictError::MalformedJson { reason: format!("the body could not be read: {e}") }),
            })
        }
    }
}

/// The model a response was computed with, for the request metrics.
#[derive(Clone)]
pub(crate) struct ModelLabel(pub(crate) String);
