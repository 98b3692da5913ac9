//! What a client sends and what it gets back, independent of the transport: a scene is a list of timestamped
//! frames of agents; a forecast is S sampled futures per predictable pedestrian, in the caller's frame.

use std::fmt;

use serde::{Deserialize, Serialize};

use crate::error::PredictError;

/// An agent's id as the caller spells it. `1` and `"1"` are different ids, as they are in JSON.
#[derive(Debug, Clone, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(untagged)]
pub enum AgentId {
    Int(i64),
    Str(String),
}

impl fmt::Display for AgentId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            AgentId::Int(i) => write!(f, "{i}"),
            AgentId::Str(s) => write!(f, "{s:?}"),
        }
    }
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Agent {
    pub id: AgentId,
    /// Kept as text so that an unknown type is a rule violation with its own code and path, not a parse error.
    #[serde(rename = "type")]
    pub kind: String,
    pub x: f64,
    pub y: f64,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Frame {
    pub t: f64,
    pub agents: Vec<Agent>,
}

#[derive(Debug, Clone, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PredictRequest {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub model: Option<String>,
    /// Signed so that 0 or -3 is a range error (422) with its own code rather than a type error.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub num_samples: Option<i64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seed: Option<u64>,
    pub frames: Vec<Frame>,
}

/// Batch scenes stay raw until each is parsed on its own, so that one malformed scene fails only itself.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BatchRequest {
    pub scenes: Vec<Box<serde_json::value::RawValue>>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum AgentKind {
    Pedestrian,
    Vehicle,
    Cyclist,
    Other,
}

impl AgentKind {
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "pedestrian" => Some(Self::Pedestrian),
            "vehicle" => Some(Self::Vehicle),
            "cyclist" => Some(Self::Cyclist),
            "other" => Some(Self::Other),
            _ => None,
        }
    }

    pub fn as_str(self) -> &'static str {
        match self {
            Self::Pedestrian => "pedestrian",
            Self::Vehicle => "vehicle",
            Self::Cyclist => "cyclist",
            Self::Other => "other",
        }
    }
}

// ---------------------------------------------------------------------------------------------- responses

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PedestrianForecast {
    pub id: AgentId,
    /// How many of the 8 observation steps came from the caller's frames; the rest were extrapolated.
    pub observed_steps: u8,
    /// Per-step mean over the samples, [12][2].
    pub mean: Vec<[f64; 2]>,
    /// [S][12][2].
    pub samples: Vec<Vec<[f64; 2]>>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Skipped {
    pub id: AgentId,
    #[serde(rename = "type")]
    pub kind: String,
    /// Stable snake_case: `not_observed_at_t0`, `too_few_observed_steps`, `unsupported_type`.
    pub reason: String,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Forecast {
    pub model: String,
    pub model_version: String,
    pub dt: f64,
    pub t0: f64,
    pub horizon: Vec<f64>,
    pub num_samples: u32,
    pub seed: u64,
    pub pedestrians: Vec<PedestrianForecast>,
    pub skipped: Vec<Skipped>,
}

// ---------------------------------------------------------------------------------------------- parsing

/// Parses a JSON body, telling a syntax error (400 malformed_json) from a well-formed body of the wrong shape
/// (400 invalid_request, with the path of the offending field).
pub fn from_json<'a, T: Deserialize<'a>>(bytes: &'a [u8]) -> Result<T, PredictError> {
    let mut de = serde_json::Deserializer::from_slice(bytes);
    let value: Result<T, serde_path_to_error::Error<serde_json::Error>> = serde_path_to_error::deserialize(&mut de);
    // Trailing bytes after the object are a syntax error of the body as a whole.
    if value.is_ok() {
        if let Err(e) = de.end() {
            return Err(PredictError::MalformedJson { reason: e.to_string() });
        }
    }
    value.map_err(|err| {
        let path = err.path().to_string();
        let inner = err.into_inner();
        use serde_json::error::Category;
        match inner.classify() {
            Category::Data => PredictError::InvalidRequest {
                path: if path == "." { String::new() } else { path },
                reason: strip_position(&inner.to_string()),
            },
            Category::Syntax | Category::Eof | Category::Io => PredictError::MalformedJson { reason: inner.to_string() },
        }
    })
}

/// serde's data errors end in " at line 1 column 57", which means nothing once a path is given.
fn strip_position(msg: &str) -> String {
    match msg.rfind(" at line ") {
        Some(i) => msg[..i].to_string(),
        None => msg.to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wrong_type_names_the_path() {
        let body = br#"{"frames":[{"t":0,"agents":[{"id":1,"type":"pedestrian","x":"a","y":0}]}]}"#;
        match from_json::<PredictRequest>(body) {
            Err(PredictError::InvalidRequest { path, .. }) => assert_eq!(path, "frames[0].agents[0].x"),
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn syntax_error_is_malformed() {
        assert!(matches!(from_json::<PredictRequest>(b"{\"frames\": ["), Err(PredictError::MalformedJson { .. })));
        assert!(matches!(from_json::<PredictRequest>(br#"{"frames": []} x"#), Err(PredictError::MalformedJson { .. })));
    }

    #[test]
    fn ids_keep_their_json_type() {
        let a: Agent = serde_json::from_str(r#"{"id":"7","type":"other","x":0,"y":0}"#).unwrap();
        let b: Agent = serde_json::from_str(r#"{"id":7,"type":"other","x":0,"y":0}"#).unwrap();
        assert_ne!(a.id, b.id);
    }
}
