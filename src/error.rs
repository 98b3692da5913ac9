//! The one error type of the core. Every failure a client can cause through the core, and the few it cannot, is a
//! case here with a stable snake_case `code`. Each case has a kind (`ErrorKind`), and each transport maps kinds to
//! its own statuses in exactly one place (`http::status_of`, `grpc::code_of`), so a code never means two things on
//! two transports. Failures that only one transport can have (an HTTP body that never arrives) are that
//! transport's own.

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

/// What a model run can fail with (the `Engine` trait's error), carried by `PredictError::Inference`.
#[derive(Debug, Clone, thiserror::Error)]
pub enum EngineError {
    #[error("{input} has {got} values, the shape needs {expected}")]
    InputSize { input: &'static str, got: usize, expected: usize },
    #[error("pred has shape {got:?}, expected {expected:?}")]
    OutputShape { got: Vec<i64>, expected: [usize; 5] },
    /// A model must answer finite positions; the first offending value, as a flat index into `pred`.
    #[error("non-finite output at flat index {index}")]
    NonFiniteOutput { index: usize },
    /// The run was stopped at its deadline.
    #[error("stopped after {seconds} s, the inference deadline")]
    DeadlineExceeded { seconds: f64 },
    /// The runtime itself failed; its own words.
    #[error("{0}")]
    Runtime(String),
}

#[derive(Debug, Clone, thiserror::Error)]
pub enum PredictError {
    // ------------------------------------------------------------------ the request is not a request
    /// A session's messages out of order: a tick before `open`, a second `open`, a scene without an id.
    #[error("{reason}")]
    SessionProtocol { reason: String },
    /// A session update's `scene_id`: empty, or longer than an id may be. That scene's answer; the session goes on.
    #[error("scene_id {reason}")]
    InvalidSceneId { reason: String },
    /// A session's compact frame names a roster version the scene's roster is not at: an update before it that
    /// changed the roster was refused. That scene's answer; the session goes on.
    #[error("compact.roster_version {sent} does not follow the scene's roster, at version {held}: an update that changed it was refused; reset the roster (roster_reset)")]
    RosterMismatch { held: u64, sent: u64 },
    #[error("the request body is not valid JSON ({reason}); send one JSON object")]
    MalformedJson { reason: String },
    #[error("the request does not match the API schema at {path}: {reason}")]
    InvalidRequest { path: String, reason: String },

    // ------------------------------------------------------------------ the request names what is not here
    /// `available`: the loaded models' names, comma-separated.
    #[error("unknown model {name:?}; loaded models: {available}")]
    UnknownModel { name: String, available: String },
    /// A request pinned `name@version` and the loaded file of that name has another version.
    #[error("model {name} is loaded at version {loaded}, not {wanted}; send \"{name}@{loaded}\", or \"{name}\" for whatever is loaded")]
    ModelVersionNotLoaded { name: String, wanted: String, loaded: String },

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
    /// `instead`: empty, or ", or use a neighbourhood model … (its names)" (`Work::check`).
    #[error("for model {model} the scene has {pairs} pairs ({pedestrians} pedestrians × {partners} agents each looks at), more than the limit of {limit}; send fewer agents (those far from the pedestrians matter least), pick a model without interactions{instead}")]
    TooManyPairs { model: String, pairs: u64, limit: u64, pedestrians: u64, partners: u64, instead: String },
    #[error("for model {model} the scene asks for {cost} pair-samples ({} samples × {units} pairs), more than the limit of {limit}; send fewer samples or agents{instead}", cost / units.max(&1))]
    SceneTooCostly { model: String, cost: u64, limit: u64, units: u64, instead: String },
    #[error("the batch has {count} scenes, more than the limit of {limit}; split it")]
    TooManyScenes { count: usize, limit: usize },
    /// A session (gRPC `Session`) holds as many scenes as it may; a scene it does not know yet is refused.
    #[error("the session holds {limit} scenes, its limit (--session-max-scenes); end scenes it no longer needs, or open another session")]
    TooManySessionScenes { limit: usize },
    /// A session's frames (with its online-scoring buffers) would hold more bytes than it may.
    #[error("the session would hold {would_hold} bytes of history and online-scoring buffers, more than its limit of {limit} (--session-max-bytes); send fewer agents or scenes, open the session with online_scoring off, or open another session")]
    SessionMemoryExceeded { would_hold: usize, limit: usize },
    #[error("{path} is not a finite number")]
    NonFiniteNumber { path: String },
    #[error("timestamps must increase strictly: {path} is {} but the frame before is at {}", Secs(*t), Secs(*prev))]
    TimestampsNotIncreasing { path: String, t: f64, prev: f64 },
    #[error("{path} is {}, outside ±{} s; timestamps are seconds{}", Secs(*value), Secs(*limit), unit_hint(*value))]
    TimestampOutOfRange { path: String, value: f64, limit: f64 },
    #[error("the frames are a median of {} s apart, outside the plausible {} s to {} s; timestamps must be seconds{}", Secs(*median_interval), Secs(range.0), Secs(range.1), interval_hint(*median_interval))]
    TimeUnitSuspect { median_interval: f64, range: (f64, f64) },
    #[error("{path} is {value} m, outside the supported range of ±{limit} m")]
    CoordinateOutOfRange { path: String, value: f64, limit: f64 },
    #[error("agent id {id} appears twice in frame {frame} ({path})")]
    DuplicateAgentId { path: String, id: String, frame: usize },
    #[error("{path} is {value:?}; the agent type must be one of pedestrian, vehicle, cyclist, other")]
    UnknownAgentType { path: String, value: String },
    #[error("the frames cover {given:.3} s of history before t0, the model needs {needed:.1} s (8 steps at 0.4 s); send older frames")]
    InsufficientHistory { given: f64, needed: f64 },
    /// `output` asks for what no answer can carry: an unknown option, or modes out of range.
    #[error("{path}: {reason}")]
    InvalidOutput { path: String, reason: String },
    /// A vehicle plan (`plans`) that breaks a rule: too many, a repeated or a pedestrian's id, not 12 finite
    /// positions in range, a footprint out of range.
    #[error("{path}: {reason}")]
    InvalidPlan { path: String, reason: String },
    #[error("{name} is {value}, outside the accepted range {allowed}")]
    ParameterOutOfRange { name: &'static str, value: String, allowed: String },
    /// Raw tensors (the Open Inference Protocol, `v2`) that are not the contract's: a missing or unknown input, a
    /// wrong datatype or shape, contents of the wrong size, a non-finite value.
    #[error("input {input}: {reason}")]
    InvalidTensor { input: String, reason: String },

    // ------------------------------------------------------------------ the server cannot take it now
    #[error("the server is at capacity ({reason}); retry after {retry_after_s} s")]
    Overloaded { reason: &'static str, retry_after_s: u64 },
    #[error("the server is shutting down; retry on another instance")]
    ShuttingDown,
    /// A reload of the models folder (the admin route) that failed: the models in service stay.
    #[error("the models folder was not reloaded, the models in service stay: {reason}; fix or remove the file and reload again")]
    ModelsNotReloaded { reason: String },
    /// A session is ended at its lifetime (`--session-max-lifetime-s`), as a connection is at its maximum age: the
    /// client opens another and sends again each scene's retained frames.
    #[error("the session reached its lifetime of {seconds} s and was ended; open a new session and send again each scene's retained frames")]
    SessionExpired { seconds: u64 },
    #[error(
        "the session received nothing for {seconds} s (--session-idle-timeout-s) and was ended; open a new session and send again each scene's retained frames"
    )]
    SessionIdle { seconds: u64 },
    #[error("model {model} was stopped after {seconds} s, the inference deadline; the server is busy or the scene too large for this model (send fewer samples or agents, or pick a cheaper model)")]
    InferenceTimeout { model: String, seconds: f64 },

    // ------------------------------------------------------------------ bugs
    #[error("inference failed in model {model}: {source}")]
    Inference { model: String, source: EngineError },
    #[error("internal error: {message}")]
    Internal { message: String },
}

/// What sort of failure a case is: the one thing a transport needs to pick its status, so that each
/// transport maps these few kinds, not every case, and a new scene rule needs no transport change.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ErrorKind {
    /// The request is not a well-formed request (JSON syntax, types).
    Malformed,
    UnknownModel,
    /// The request is well formed but the scene breaks a validation rule or a limit.
    SceneRule,
    Overloaded,
    ShuttingDown,
    /// The work was stopped at its deadline.
    DeadlineExceeded,
    /// What the server holds (its models folder) does not allow the operation.
    Conflict,
    Bug,
}

impl PredictError {
    pub fn kind(&self) -> ErrorKind {
        use PredictError::*;
        match self {
            MalformedJson { .. } | InvalidRequest { .. } | InvalidTensor { .. } | SessionProtocol { .. } | InvalidSceneId { .. } | RosterMismatch { .. } => {
                ErrorKind::Malformed
            }
            UnknownModel { .. } | ModelVersionNotLoaded { .. } => ErrorKind::UnknownModel,
            NumSamplesOutOfRange { .. }
            | NoFrames
            | TooManyFrames { .. }
            | TooManyAgents { .. }
            | TooManyPedestrians { .. }
            | TooManyVehicles { .. }
            | TooManyScenes { .. }
            | SceneTooCostly { .. }
            | TooManyPairs { .. }
            | NonFiniteNumber { .. }
            | TimestampsNotIncreasing { .. }
            | TimestampOutOfRange { .. }
            | TimeUnitSuspect { .. }
            | CoordinateOutOfRange { .. }
            | DuplicateAgentId { .. }
            | UnknownAgentType { .. }
            | InsufficientHistory { .. }
            | ParameterOutOfRange { .. }
            | TooManySessionScenes { .. }
            | SessionMemoryExceeded { .. }
            | InvalidOutput { .. }
            | InvalidPlan { .. } => ErrorKind::SceneRule,
            Overloaded { .. } => ErrorKind::Overloaded,
            ShuttingDown => ErrorKind::ShuttingDown,
            InferenceTimeout { .. } | SessionExpired { .. } | SessionIdle { .. } => ErrorKind::DeadlineExceeded,
            ModelsNotReloaded { .. } => ErrorKind::Conflict,
            Inference { .. } | Internal { .. } => ErrorKind::Bug,
        }
    }

    /// Stable, documented in openapi.yaml; clients branch on it, so a code is never renamed.
    pub fn code(&self) -> &'static str {
        codes::code(self)
    }

    pub fn details(&self) -> Vec<Detail> {
        use PredictError::*;
        let one = |path: &str, reason: String| vec![Detail::new(path, reason)];
        match self {
            InvalidRequest { path, reason } | InvalidOutput { path, reason } | InvalidPlan { path, reason } => one(path, reason.clone()),
            InvalidTensor { input, reason } => one(input, reason.clone()),
            NumSamplesOutOfRange { max, .. } => one("num_samples", format!("must be in 1..={max}")),
            NoFrames => one("frames", "must not be empty".into()),
            TooManyFrames { limit, .. } => one("frames", format!("at most {limit} frames")),
            TooManyAgents { frame, limit, .. } => one(&format!("frames[{frame}].agents"), format!("at most {limit} agents")),
            TooManyScenes { limit, .. } => one("scenes", format!("at most {limit} scenes")),
            TooManySessionScenes { limit } => one("scene_id", format!("at most {limit} scenes held at once")),
            SessionMemoryExceeded { limit, .. } => one("frames", format!("the session's history must be at most {limit} bytes")),
            SessionProtocol { reason } => one("session", reason.clone()),
            InvalidSceneId { reason } => one("scene_id", reason.clone()),
            RosterMismatch { held, .. } => {
                one("compact.roster_version", format!("must be {held}, or {} with roster_add, or any with roster_reset", held.saturating_add(1)))
            }
            TooManyPairs { limit, .. } => one("frames", format!("the pairs of agents the model looks at must be at most {limit}")),
            SceneTooCostly { limit, .. } => one("num_samples", format!("num_samples × the pairs the model looks at must be at most {limit}")),
            NonFiniteNumber { path } => one(path, "must be finite".into()),
            TimestampsNotIncreasing { path, prev, .. } => one(path, format!("must be greater than {}", Secs(*prev))),
            TimestampOutOfRange { path, limit, .. } => one(path, format!("must be seconds within ±{}", Secs(*limit))),
            TimeUnitSuspect { range, .. } => one("frames", format!("consecutive frames must be {} s to {} s apart", Secs(range.0), Secs(range.1))),
            CoordinateOutOfRange { path, limit, .. } => one(path, format!("must be within ±{limit} m")),
            DuplicateAgentId { path, .. } => one(path, "ids must be unique within a frame".into()),
            UnknownAgentType { path, .. } => one(path, "must be pedestrian, vehicle, cyclist or other".into()),
            InsufficientHistory { needed, .. } => one("frames[0].t", format!("must be at most t0 - {} s", Secs(*needed))),
            ParameterOutOfRange { name, allowed, .. } => one(name, format!("must be in {allowed}")),
            UnknownModel { .. } => one("model", "must name a loaded model".into()),
            ModelVersionNotLoaded { loaded, .. } => one("model", format!("the version after @ must be a prefix of {loaded}")),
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
            PredictError::ShuttingDown | PredictError::InferenceTimeout { .. } => Some(1),
            _ => None,
        }
    }
}

/// `code()` and `CODES` from one table, so that the list the API documents cannot miss a case (the match is
/// exhaustive) and a test can compare it with openapi.yaml.
macro_rules! code_table {
    ($($case:ident => $code:literal),* $(,)?) => {
        mod codes {
            use super::PredictError;

            pub const CODES: &[&str] = &[$($code),*];

            pub fn code(e: &PredictError) -> &'static str {
                match e {
                    $(PredictError::$case { .. } => $code),*
                }
            }
        }

        impl PredictError {
            /// Every code a case of the core can have.
            pub const CODES: &'static [&'static str] = codes::CODES;
        }
    };
}

code_table! {
    MalformedJson => "malformed_json",
    SessionProtocol => "session_protocol",
    InvalidSceneId => "invalid_scene_id",
    RosterMismatch => "roster_mismatch",
    InvalidRequest => "invalid_request",
    UnknownModel => "unknown_model",
    ModelVersionNotLoaded => "model_version_not_loaded",
    NumSamplesOutOfRange => "num_samples_out_of_range",
    NoFrames => "no_frames",
    TooManyFrames => "too_many_frames",
    TooManyAgents => "too_many_agents",
    TooManyPedestrians => "too_many_pedestrians",
    TooManyVehicles => "too_many_vehicles",
    TooManyScenes => "too_many_scenes",
    TooManySessionScenes => "too_many_session_scenes",
    SessionMemoryExceeded => "session_memory_exceeded",
    SceneTooCostly => "scene_too_costly",
    TooManyPairs => "too_many_pairs",
    NonFiniteNumber => "non_finite_number",
    TimestampsNotIncreasing => "timestamps_not_increasing",
    TimestampOutOfRange => "timestamp_out_of_range",
    TimeUnitSuspect => "time_unit_suspect",
    CoordinateOutOfRange => "coordinate_out_of_range",
    DuplicateAgentId => "duplicate_agent_id",
    UnknownAgentType => "unknown_agent_type",
    InsufficientHistory => "insufficient_history",
    Overloaded => "overloaded",
    ShuttingDown => "shutting_down",
    InferenceTimeout => "inference_timeout",
    SessionExpired => "session_expired",
    SessionIdle => "session_idle",
    ModelsNotReloaded => "models_not_reloaded",
    ParameterOutOfRange => "parameter_out_of_range",
    InvalidOutput => "invalid_output",
    InvalidPlan => "invalid_plan",
    InvalidTensor => "invalid_tensor",
    Inference => "inference_failed",
    Internal => "internal",
}

/// Seconds as people write them in an error text: at most 6 decimals, no float noise (`2.8`, not
/// `2.8000000000000003`), exponent notation for magnitudes no clock has.
pub struct Secs(pub f64);

impl std::fmt::Display for Secs {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if !self.0.is_finite() || self.0.abs() >= 1e15 {
            return write!(f, "{:e}", self.0);
        }
        let text = format!("{:.6}", self.0);
        let text = text.trim_end_matches('0').trim_end_matches('.');
        f.write_str(if text == "-0" { "0" } else { text })
    }
}

/// What a timestamp beyond the limit probably is.
fn unit_hint(t: f64) -> &'static str {
    match t.abs() {
        v if v >= 1e16 => " (this looks like nanoseconds: divide by 1e9)",
        v if v >= 1e13 => " (this looks like microseconds: divide by 1e6)",
        v if v >= 1e10 => " (this looks like milliseconds: divide by 1000)",
        _ => "",
    }
}

/// What a scene whose frames are implausibly far apart or close together is probably sent in.
fn interval_hint(median: f64) -> &'static str {
    if median > 10.0 {
        " (milliseconds? divide by 1000)"
    } else {
        " (a frame rate above 1 kHz is not a tracker's; check the unit)"
    }
}

/// The text of a caught panic's payload, for the log line that reports it.
pub fn panic_message(payload: &(dyn std::any::Any + Send)) -> String {
    payload.downcast_ref::<&str>().map(|s| s.to_string()).or_else(|| payload.downcast_ref::<String>().cloned()).unwrap_or_else(|| "unknown panic".to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn codes_are_unique_snake_case() {
        let mut seen = std::collections::HashSet::new();
        for c in PredictError::CODES {
            assert!(seen.insert(c), "{c} twice");
            assert!(c.chars().all(|ch| ch.is_ascii_lowercase() || ch == '_'), "{c}");
        }
        assert_eq!(PredictError::NoFrames.code(), "no_frames");
        assert!(PredictError::CODES.contains(&PredictError::ShuttingDown.code()));
    }

    #[test]
    fn seconds_print_without_float_noise() {
        let s = |v: f64| Secs(v).to_string();
        assert_eq!(s(0.4 * 7.0), "2.8");
        assert_eq!(s(1.7e9 + 0.25), "1700000000.25");
        assert_eq!(s(-0.0), "0");
        assert_eq!(s(3.0), "3");
        assert_eq!(s(1e303), "1e303");
        assert_eq!(s(1e-9), "0");
    }

    #[test]
    fn panic_payloads_read_as_text() {
        let caught = std::panic::catch_unwind(|| panic!("at {}", 3)).unwrap_err();
        assert_eq!(panic_message(caught.as_ref()), "at 3");
        let caught = std::panic::catch_unwind(|| std::panic::panic_any(7u8)).unwrap_err();
        assert_eq!(panic_message(caught.as_ref()), "unknown panic");
    }
}
