//! JSON or protobuf on `/v1/predict`, as OTLP/HTTP does it: a `Content-Type: application/x-protobuf` body is a
//! `pedcast.v1.PredictRequest`, and `Accept: application/x-protobuf` gets the `PredictResponse` bytes gRPC would
//! send, or, for an error, the `google.rpc.Status` gRPC would send (same ErrorInfo and BadRequest), under the HTTP
//! status a JSON client gets. Anything else stays JSON, as before.

use axum::extract::{FromRequest, Request};
use axum::http::{header, HeaderMap, HeaderValue};
use axum::response::{IntoResponse, Response};
use prost::Message;

use super::api::{admitted_body, ApiError, AppState, JsonBody};
use crate::error::PredictError;
use crate::predict::Admitted;
use crate::scene::PredictRequest;
use crate::validate;
use crate::wire::protobuf::{self, pb};

pub const PROTOBUF: &str = "application/x-protobuf";

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    Json,
    Protobuf,
}

fn is_protobuf(media: &str) -> bool {
    media.eq_ignore_ascii_case(PROTOBUF) || media.eq_ignore_ascii_case("application/protobuf")
}

/// The body's format: protobuf for `application/x-protobuf` (or `application/protobuf`), JSON otherwise, a
/// missing type included (curl's `-d` sends a form type).
pub fn body_format(headers: &HeaderMap) -> Format {
    let media = headers.get(header::CONTENT_TYPE).and_then(|v| v.to_str().ok()).and_then(|v| v.split(';').next()).unwrap_or("").trim();
    if is_protobuf(media) {
        Format::Protobuf
    } else {
        Format::Json
    }
}

/// The answer's format from `Accept`: whichever of JSON and protobuf has the higher q (`*/*` and `application/*`
/// count for JSON, which wins a tie); JSON without the header; None when it accepts neither (406).
pub fn answer_format(headers: &HeaderMap) -> Option<Format> {
    let Some(accept) = headers.get(header::ACCEPT).and_then(|v| v.to_str().ok()) else {
        return Some(Format::Json);
    };
    let (mut json, mut proto) = (0.0f64, 0.0f64);
    for range in accept.split(',') {
        let mut parts = range.split(';');
        let media = parts.next().unwrap_or("").trim();
        let q = parts.filter_map(|p| p.trim().strip_prefix("q=")).filter_map(|q| q.trim().parse::<f64>().ok()).next().unwrap_or(1.0).clamp(0.0, 1.0);
        if is_protobuf(media) {
            proto = proto.max(q);
        } else if media.eq_ignore_ascii_case("application/json") || media == "*/*" || media.eq_ignore_ascii_case("application/*") {
            json = json.max(q);
        }
    }
    match (json, proto) {
        (0.0, 0.0) => None,
        (json, proto) if proto > json => Some(Format::Protobuf),
        _ => Some(Format::Json),
    }
}

/// A `/v1/predict` body in either format, the format its answer goes out in, and the `request_id` of a protobuf
/// request (echoed in its answer, as gRPC does).
pub struct SceneBody {
    pub request: PredictRequest,
    pub admitted: Admitted,
    pub answer: Format,
    pub request_id: String,
}

/// A rejection in the format the client asked for.
pub struct Negotiated(pub ApiError, pub Format);

impl IntoResponse for Negotiated {
    fn into_response(self) -> Response {
        let Negotiated(error, format) = self;
        let status = match (&error, format) {
            (_, Format::Json) => return error.into_response(),
            (ApiError::Core(e), Format::Protobuf) => protobuf::rpc_status(&protobuf::status(e)),
            // What only HTTP has: its code as the ErrorInfo reason, under UNKNOWN.
            (other, Format::Protobuf) => pb_status_of_http(other),
        };
        // The JSON answer's status and headers (Retry-After, WWW-Authenticate, Accept-Encoding), with the Status.
        let mut resp = error.into_response();
        resp.headers_mut().insert(header::CONTENT_TYPE, HeaderValue::from_static(PROTOBUF));
        let (parts, _) = resp.into_parts();
        Response::from_parts(parts, axum::body::Body::from(status.encode_to_vec()))
    }
}

fn pb_status_of_http(e: &ApiError) -> tonic_types::pb::Status {
    use tonic_types::{ErrorDetails, StatusExt};
    let mut details = ErrorDetails::new();
    details.set_error_info(e.code(), protobuf::ERROR_DOMAIN, std::collections::HashMap::new());
    protobuf::rpc_status(&tonic::Status::with_error_details(tonic::Code::Unknown, e.to_string(), details))
}

impl FromRequest<AppState> for SceneBody {
    type Rejection = Negotiated;

    async fn from_request(req: Request, st: &AppState) -> Result<Self, Negotiated> {
        let Some(answer) = answer_format(req.headers()) else {
            let accept = req.headers().get(header::ACCEPT).map(|v| String::from_utf8_lossy(v.as_bytes()).into_owned()).unwrap_or_default();
            return Err(Negotiated(ApiError::NotAcceptable { path: "/v1/predict", accept, also: ", or application/x-protobuf" }, Format::Json));
        };
        let fail = |e: ApiError| Negotiated(e, answer);
        if body_format(req.headers()) == Format::Json {
            let JsonBody(request, admitted) = JsonBody::<PredictRequest>::read(req, st).await.map_err(fail)?;
            return Ok(SceneBody { request, admitted, answer, request_id: String::new() });
        }
        let (bytes, admitted) = admitted_body(req, st).await.map_err(fail)?;
        let message = pb::PredictRequest::decode(bytes).map_err(|e| {
            fail(PredictError::InvalidRequest { path: String::new(), reason: format!("the body is not a pedcast.v1.PredictRequest ({e})") }.into())
        })?;
        validate::request_id(&message.request_id).map_err(|e| fail(e.into()))?;
        let request_id = message.request_id.clone();
        let request = protobuf::to_core(message).map_err(|e| fail(e.into()))?;
        Ok(SceneBody { request, admitted, answer, request_id })
    }
}

/// The routes that take a `JsonBody` (the batch) speak JSON only, and say so: 415 for a protobuf body, 406 for an
/// `Accept` without JSON.
impl<T: serde::de::DeserializeOwned + Send + 'static> FromRequest<AppState> for JsonBody<T> {
    type Rejection = ApiError;

    async fn from_request(req: Request, st: &AppState) -> Result<Self, ApiError> {
        let path = if req.uri().path() == "/v1/predict/batch" { "/v1/predict/batch" } else { "this route" };
        if body_format(req.headers()) == Format::Protobuf {
            let content_type = req.headers().get(header::CONTENT_TYPE).map(|v| String::from_utf8_lossy(v.as_bytes()).into_owned()).unwrap_or_default();
            return Err(ApiError::UnsupportedMediaType {
                path,
                content_type,
                takes: "JSON only (application/json); protobuf scenes go to /v1/predict one by one",
            });
        }
        if answer_format(req.headers()) != Some(Format::Json) {
            let accept = req.headers().get(header::ACCEPT).map(|v| String::from_utf8_lossy(v.as_bytes()).into_owned()).unwrap_or_default();
            return Err(ApiError::NotAcceptable { path, accept, also: "; this route answers JSON only" });
        }
        JsonBody::read(req, st).await
    }
}
