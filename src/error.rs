//! The one error type of the core. Every failure a client can cause, and the few it cannot, is a case here with
//! a stable snake_case `code`; each transport maps a case to its own status in exactly one place
//! (`http::status_of` for REST), so a code never means two things on two transports.

use serde::Serialize;

/// Where in the request a problem sits (`frames[3].agents[2].x`) and what is wrong there.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Detail {
    pub path: String,
    pub reason: String,
}

impl Detail {
    pub fn new(path: impl Into<String>, reason: impl Into<String>) -> Self {
        Self { path: path.into(), reason: reason.into() }
    }
}

/// What a transport shows a client: the code, one sentence, and where.
#[derive(Debug, Clone, Serialize)]
pub struct ErrorBody {
    pub code: &'static str,
    pub message: String,
    pub details: Vec<Detail>,
}

#[derive(Debug, Clone, thiserror::Error)]
pub enum PredictError {
    // ------------------------------------------------------------------ the request is not a request
    #[error("the request body is not valid JSON ({reason}); send one JSON object")]
    MalformedJson { reason: String },
    #[error("the request does not match the API schema at {path}: {reason}")]
    InvalidRequest { path: String, reason: String },
    #[error("the request body is larger than the limit of {limit} bytes; split the scene or the batch")]
    BodyTooLarge { limit: usize },
    #[error("the request body did not arrive within {seconds} s")]
    BodyTimeout { seconds: u64 },
    #[error("no route {method} {path}; see GET /openapi.yaml for the API")]
    RouteNotFound { method: String, path: String },
    #[error("method {method} is not allowed on {path}")]
    MethodNotAllowed { method: String, path: String },

    // ------------------------------------------------------------------ the request names what is not here
    #[error("unknown model {name:?}; loaded models: {available}")]
    UnknownModel { name: String, available: String },

    // ------------------------------------------------------------------ a scene that breaks a rule
    #[error("num_samples must be between 1 and {max}, got {value}")]
    NumSamplesOutOfRange { value: i64, max: u32 },
    #[error("the scene has no frames; send at least the frames covering the last 2.8 s")]
    NoFrames,
    #[error("the scene has {count} frames, more than the limit of {limit}; send only the recent history")]
    TooManyFrames { count: usize, limit: usize },
    #[error("frame {frame} has {count} agents, more than the limit of {limit}")]
    TooManyAgents { frame: usize, count: usize, limit: usize },
    #[error("the scene has {count} pedestrians to predict, more than the limit of {limit}")]
    TooManyPedestrians { count: usize, limit: usize },
    #[error("the scene has {count} vehicles, more than the limit of {limit}")]
    TooManyVehicles { count: usize, limit: usize },
    #[error("the batch has {count} scenes, more than the limit of {limit}; split it")]
    TooManyScenes { count: usize, limit: usize },
    #[error("{path} is not a finite number")]
    NonFiniteNumber { path: String },
    #[error("timestamps must increase strictly: {path} is {t} but the frame before is at {prev}")]
    TimestampsNotIncreasing { path: String, t: f64, prev: f64 },
    #[error("{path} is {value} m, outside the supported range of ±{limit} m")]
    CoordinateOutOfRange { path: String, value: f64, limit: f64 },
    #[error("agent id {id} appears twice in frame {frame} ({path})")]
    DuplicateAgentId { path: String, id: String, frame: usize },
    #[error("{path} is {value:?}; the agent type must be one of pedestrian, vehicle, cyclist, other")]
    UnknownAgentType { path: String, value: String },
    #[error("the frames cover {given:.3} s of history before t0, the model needs {needed:.1} s (8 steps at 0.4 s); send older frames")]
    InsufficientHistory { given: f64, needed: f64 },
    #[error("{name} is {value}, outside the accepted range {allowed}")]
    ParameterOutOfRange { name: &'static str, value: String, allowed: String },

    // ------------------------------------------------------------------ the server cannot take it now
    #[error("the server is at capacity ({reason}); retry after {retry_after_s} s")]
    Overloaded { reason: &'static str, retry_after_s: u64 },
    #[error("the server is shutting down; retry on another instance")]
    ShuttingDown,

    // ------------------------------------------------------------------ bugs
    #[error("inference failed in model {model}: {message}")]
    Inference { model: String, message: String },
    #[error("internal error: {message}")]
    Internal { message: String },
}

/// What sort of failure a case is: the one thing a transport needs to pick its status, so that each
/// transport maps these few kinds, not every case, and a new scene rule needs no transport change.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ErrorKind {
    Malformed,
    BodyTooLarge,
    BodyTimeout,
    RouteNotFound,
    MethodNotAllowed,
    UnknownModel,
    /// The request is well formed but the scene breaks a validation rule or a limit.
    SceneRule,
    Overloaded,
    ShuttingDown,
    Bug,
}

impl PredictError {
    pub fn kind(&self) -> ErrorKind {
        use PredictError::*;
        match self {
            MalformedJson { .. } | InvalidRequest { .. } => ErrorKind::Malformed,
            BodyTooLarge { .. } => ErrorKind::BodyTooLarge,
            BodyTimeout { .. } => ErrorKind::BodyTimeout,
            RouteNotFound { .. } => ErrorKind::RouteNotFound,
            MethodNotAllowed { .. } => ErrorKind::MethodNotAllowed,
            UnknownModel { .. } => ErrorKind::UnknownModel,
            NumSamplesOutOfRange { .. }
            | NoFrames
            | TooManyFrames { .. }
            | TooManyAgents { .. }
            | TooManyPedestrians { .. }
            | TooManyVehicles { .. }
            | TooManyScenes { .. }
            | NonFiniteNumber { .. }
            | TimestampsNotIncreasing { .. }
            | CoordinateOutOfRange { .. }
            | DuplicateAgentId { .. }
            | UnknownAgentType { .. }
            | InsufficientHistory { .. }
            | ParameterOutOfRange { .. } => ErrorKind::SceneRule,
            Overloaded { .. } => ErrorKind::Overloaded,
            ShuttingDown => ErrorKind::ShuttingDown,
            Inference { .. } | Internal { .. } => ErrorKind::Bug,
        }
    }

    /// Stable, documented in openapi.yaml; clients branch on it, so a code is never renamed.
    pub fn code(&self) -> &'static str {
        use PredictError::*;
        match self {
            MalformedJson { .. } => "malformed_json",
            InvalidRequest { .. } => "invalid_request",
            BodyTooLarge { .. } => "body_too_large",
            BodyTimeout { .. } => "body_timeout",
            RouteNotFound { .. } => "route_not_found",
            MethodNotAllowed { .. } => "method_not_allowed",
            UnknownModel { .. } => "unknown_model",
            NumSamplesOutOfRange { .. } => "num_samples_out_of_range",
            NoFrames => "no_frames",
            TooManyFrames { .. } => "too_many_frames",
            TooManyAgents { .. } => "too_many_agents",
            TooManyPedestrians { .. } => "too_many_pedestrians",
            TooManyVehicles { .. } => "too_many_vehicles",
            TooManyScenes { .. } => "too_many_scenes",
            NonFiniteNumber { .. } => "non_finite_number",
            TimestampsNotIncreasing { .. } => "timestamps_not_increasing",
            CoordinateOutOfRange { .. } => "coordinate_out_of_range",
            DuplicateAgentId { .. } => "duplicate_agent_id",
            UnknownAgentType { .. } => "unknown_agent_type",
            InsufficientHistory { .. } => "insufficient_history",
            ParameterOutOfRange { .. } => "parameter_out_of_range",
            Overloaded { .. } => "overloaded",
            ShuttingDown => "shutting_down",
            Inference { .. } => "inference_failed",
            Internal { .. } => "internal",
        }
    }

    pub fn details(&self) -> Vec<Detail> {
        use PredictError::*;
        let one = |path: &str, reason: String| vec![Detail::new(path, reason)];
        match self {
            InvalidRequest { path, reason } => one(path, reason.clone()),
            NumSamplesOutOfRange { max, .. } => one("num_samples", format!("must be in 1..={max}")),
            NoFrames => one("frames", "must not be empty".into()),
            TooManyFrames { limit, .. } => one("frames", format!("at most {limit} frames")),
            TooManyAgents { frame, limit, .. } => one(&format!("frames[{frame}].agents"), format!("at most {limit} agents")),
            TooManyScenes { limit, .. } => one("scenes", format!("at most {limit} scenes")),
            NonFiniteNumber { path } => one(path, "must be finite".into()),
            TimestampsNotIncreasing { path, prev, .. } => one(path, format!("must be greater than {prev}")),
            CoordinateOutOfRange { path, limit, .. } => one(path, format!("must be within ±{limit} m")),
            DuplicateAgentId { path, .. } => one(path, "ids must be unique within a frame".into()),
            UnknownAgentType { path, .. } => one(path, "must be pedestrian, vehicle, cyclist or other".into()),
            InsufficientHistory { needed, .. } => one("frames[0].t", format!("must be at most t0 - {needed} s")),
            ParameterOutOfRange { name, allowed, .. } => one(name, format!("must be in {allowed}")),
            UnknownModel { .. } => one("model", "not a loaded model; GET /v1/models lists them".into()),
            _ => Vec::new(),
        }
    }

    pub fn body(&self) -> ErrorBody {
        ErrorBody { code: self.code(), message: self.to_string(), details: self.details() }
    }

    /// Seconds a client should wait before retrying, where waiting helps.
    pub fn retry_after(&self) -> Option<u64> {
        match self {
            PredictError::Overloaded { retry_after_s, .. } => Some(*retry_after_s),
            PredictError::ShuttingDown => Some(1),
            _ => None,
        }
    }
}

/// The JSON envelope every failure answers with: `{"error": {...}}`.
#[derive(Debug, Serialize)]
pub struct ErrorEnvelope {
    pub error: ErrorBody,
}

impl From<&PredictError> for ErrorEnvelope {
    fn from(e: &PredictError) -> Self {
        ErrorEnvelope { error: e.body() }
    }
}
