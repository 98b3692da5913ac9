//! What a client sends and what it gets back, independent of the transport: a scene is a list of timestamped
//! frames of agents; a forecast is S sampled futures per predictable pedestrian, in the caller's frame.

use std::fmt;

use serde::{Deserialize, Serialize};

/// An agent's id as the caller spells it. `1` and `"1"` are different ids, as they are in JSON.
#[derive(Debug, Clone, PartialEq, Eq, Hash, Serialize)]
#[serde(untagged)]
pub enum AgentId {
    Int(i64),
    Str(String),
}

impl AgentId {
    /// The id as text, unquoted: what plans and conflicts name a vehicle by (a REST `7` and a gRPC `"7"` alike).
    pub fn text(&self) -> std::borrow::Cow<'_, str> {
        match self {
            AgentId::Int(i) => i.to_string().into(),
            AgentId::Str(s) => s.as_str().into(),
        }
    }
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

/// A session's frame as indices into its scene's roster of agents (gRPC `CompactFrame`).
#[derive(Debug, Clone, Default)]
pub struct CompactFrame {
    pub t: f64,
    pub roster_reset: bool,
    /// Agents appended to the roster: id and type.
    pub roster_add: Vec<(AgentId, String)>,
    pub agents: Vec<u32>,
    /// x, y per agent.
    pub xy: Vec<f64>,
    /// The roster version the indices name after this frame's changes; 0: not checked (proto, `CompactFrame`).
    pub roster_version: u64,
}

/// A scene as a client sends it (its JSON reader, lenient as openapi.yaml allows, is `wire::scene_json`).
#[derive(Debug, Clone, Default, Serialize)]
pub struct PredictRequest {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub model: Option<String>,
    /// Signed so that 0 or -3 is a range error (422) with its own code rather than a type error.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub num_samples: Option<i64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seed: Option<u64>,
    pub frames: Vec<Frame>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub output: Option<OutputRequest>,
    /// Vehicles' planned futures, for `output.conflicts` (`conflicts::Plan`).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub plans: Vec<Plan>,
    /// Other paths of one vehicle, each answered with a forecast of its own ("what if I go, what if I yield").
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub alternatives: Option<Alternatives>,
}

/// Up to `conflicts::MAX_ALTERNATIVES` paths of the vehicle `vehicle` (an observed vehicle's id, or the planner's
/// own): the answer has one forecast per path, as if the request's plans gave that vehicle that path.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Alternatives {
    pub vehicle: String,
    pub paths: Vec<Vec<[f64; 2]>>,
}

/// The forecast of one alternative: its index in `alternatives.paths`, and the pedestrians' forecasts (with their
/// conflicts) as conditioned on it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AlternativeForecast {
    pub index: usize,
    pub pedestrians: Vec<PedestrianForecast>,
}

/// What a client asks an answer to carry besides each pedestrian's `mean` (REST and gRPC `output`), as sent;
/// `validate::output` checks it into an `Output`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct OutputRequest {
    /// The raw samples; absent = true.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub samples: Option<bool>,
    /// At most this many modes per pedestrian (1..=6, at most num_samples); absent = none.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub modes: Option<i64>,
    /// A Gaussian per step; absent = false.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub gaussian: Option<bool>,
    /// At most this many scene-level modes (joint worlds, 1..=6, at most num_samples); absent = none.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub worlds: Option<i64>,
    /// Each pedestrian's conflicts with every vehicle's future (its plan, else constant velocity); absent = none.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub conflicts: Option<ConflictRequest>,
}

/// What an answer carries, checked.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Output {
    pub samples: bool,
    pub modes: Option<usize>,
    pub gaussian: bool,
    pub worlds: Option<usize>,
    pub conflicts: Option<ConflictSettings>,
}

impl Default for Output {
    fn default() -> Self {
        Output { samples: true, modes: None, gaussian: false, worlds: None, conflicts: None }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum AgentKind {
    Pedestrian,
    Vehicle,
    Cyclist,
    Other,
}

impl AgentKind {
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
    /// Per-step mean over the samples.
    pub mean: Track,
    /// [S] tracks; none when the request turned them off.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub samples: Vec<Track>,
    /// The samples as at most k weighted modes, most probable first, when asked for.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub modes: Vec<Mode>,
    /// A Gaussian per future step, when asked for.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub gaussian: Vec<StepGaussian>,
    /// With `output.worlds`: the pedestrian's trajectory in each of the forecast's `worlds`, in their order.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub worlds: Vec<Track>,
    /// With `output.conflicts`: one per vehicle future (observed vehicles in id order, then the plans of vehicles
    /// not observed, in request order).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub conflicts: Vec<Conflict>,
}

pub use crate::conflicts::{Conflict, ConflictRequest, ConflictSettings, Footprint, FutureSource, Plan};
pub use crate::contract::Track;
pub use crate::joint::World;
pub use crate::modes::{Ellipse, Mode, StepGaussian};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Skipped {
    pub id: AgentId,
    #[serde(rename = "type")]
    pub kind: String,
    pub reason: SkipReason,
}

/// Why an agent of the scene gets no forecast. The codes are stable: clients branch on them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SkipReason {
    /// A pedestrian absent from the last frame (t0).
    NotObservedAtT0,
    /// A pedestrian present at t0 whose track covers fewer than 2 of the 8 steps.
    TooFewObservedSteps,
    /// A cyclist or other agent: no shipped model predicts them.
    UnsupportedType,
}

impl SkipReason {
    pub const ALL: [SkipReason; 3] = [SkipReason::NotObservedAtT0, SkipReason::TooFewObservedSteps, SkipReason::UnsupportedType];

    pub fn code(self) -> &'static str {
        match self {
            SkipReason::NotObservedAtT0 => "not_observed_at_t0",
            SkipReason::TooFewObservedSteps => "too_few_observed_steps",
            SkipReason::UnsupportedType => "unsupported_type",
        }
    }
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
    /// With `output.worlds`: at most that many scene-level modes, most probable first (`joint::reduce_worlds`).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub worlds: Vec<World>,
    /// With Gaussians: whether the model draws different samples at all (false: every covariance is zero).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stochastic: Option<bool>,
    /// With `output.worlds`: whether the model is joint (its sample s of every pedestrian is one future of the
    /// scene). False: its pedestrians' samples are drawn each on its own, so a world pairs futures that were never
    /// drawn together; each pedestrian's trajectory in it is one of its samples, the world is no coherent scene.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub worlds_joint: Option<bool>,
    /// With `alternatives`: one forecast per path, in their order.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub alternatives: Vec<AlternativeForecast>,
    /// With `alternatives`: whether the model reads plans. False: the alternatives' forecasts are the same, and
    /// only their conflicts differ; no reaction to a path is to be read into them.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub uses_plans: Option<bool>,
    /// Where a scene that named no model was a crowd: the default, which it would have gone to; `model` is the
    /// crowd model that answered instead (docs/configuration.md, "Crowds").
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub routed_from: Option<String>,
}
