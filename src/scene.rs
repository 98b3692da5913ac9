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

// By hand rather than `#[serde(untagged)]`: untagged buffers every id before trying each variant, which made
// parsing a scene several times slower.
impl<'de> Deserialize<'de> for AgentId {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct Visitor;
        impl serde::de::Visitor<'_> for Visitor {
            type Value = AgentId;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("an integer or a string")
            }
            fn visit_i64<E: serde::de::Error>(self, v: i64) -> Result<AgentId, E> {
                Ok(AgentId::Int(v))
            }
            fn visit_u64<E: serde::de::Error>(self, v: u64) -> Result<AgentId, E> {
                i64::try_from(v).map(AgentId::Int).map_err(|_| E::custom("integer id out of range"))
            }
            fn visit_f64<E: serde::de::Error>(self, v: f64) -> Result<AgentId, E> {
                whole::i64_of(v).map(AgentId::Int).ok_or_else(|| E::invalid_type(serde::de::Unexpected::Float(v), &self))
            }
            fn visit_str<E: serde::de::Error>(self, v: &str) -> Result<AgentId, E> {
                Ok(AgentId::Str(v.to_string()))
            }
            fn visit_string<E: serde::de::Error>(self, v: String) -> Result<AgentId, E> {
                Ok(AgentId::Str(v))
            }
        }
        d.deserialize_any(Visitor)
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
}

#[derive(Debug, Clone, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PredictRequest {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub model: Option<String>,
    /// Signed so that 0 or -3 is a range error (422) with its own code rather than a type error.
    #[serde(default, skip_serializing_if = "Option::is_none", deserialize_with = "whole::option_i64")]
    pub num_samples: Option<i64>,
    #[serde(default, skip_serializing_if = "Option::is_none", deserialize_with = "whole::option_u64")]
    pub seed: Option<u64>,
    pub frames: Vec<Frame>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub output: Option<OutputRequest>,
    /// Vehicles' planned futures, for `output.conflicts` (`conflicts::Plan`).
    #[serde(default, skip_serializing_if = "Vec::is_empty", deserialize_with = "crate::conflicts::plans")]
    pub plans: Vec<Plan>,
}

/// What a client asks an answer to carry besides each pedestrian's `mean` (REST and gRPC `output`), as sent;
/// `OutputRequest::checked` checks it into an `Output`.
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

/// An object only: serde's derive would also take `[true, 3]` for a struct, which the schema does not allow.
/// Errors name their field (`output.modes`), as the derive's do.
impl<'de> Deserialize<'de> for OutputRequest {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct Fields;
        struct Conflicts(Option<ConflictRequest>);
        impl<'de> Deserialize<'de> for Conflicts {
            fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
                crate::conflicts::optional_object(d).map(Conflicts)
            }
        }
        struct Whole(Option<i64>);
        impl<'de> Deserialize<'de> for Whole {
            fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
                whole::option_i64(d).map(Whole)
            }
        }
        const NAMES: &[&str] = &["samples", "modes", "gaussian", "worlds", "conflicts"];
        /// A known option's name; an unknown one fails as its key is read, so that the error's path names it.
        enum Name {
            Samples,
            Modes,
            Gaussian,
            Worlds,
            Conflicts,
        }
        impl<'de> Deserialize<'de> for Name {
            fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
                struct Names;
                impl serde::de::Visitor<'_> for Names {
                    type Value = Name;
                    fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                        f.write_str("samples, modes, gaussian, worlds or conflicts")
                    }
                    fn visit_str<E: serde::de::Error>(self, v: &str) -> Result<Name, E> {
                        match v {
                            "samples" => Ok(Name::Samples),
                            "modes" => Ok(Name::Modes),
                            "gaussian" => Ok(Name::Gaussian),
                            "worlds" => Ok(Name::Worlds),
                            "conflicts" => Ok(Name::Conflicts),
                            other => Err(E::unknown_field(other, NAMES)),
                        }
                    }
                }
                d.deserialize_identifier(Names)
            }
        }
        impl<'de> serde::de::Visitor<'de> for Fields {
            type Value = OutputRequest;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("an object with samples, modes, gaussian, worlds or conflicts")
            }
            fn visit_map<A: serde::de::MapAccess<'de>>(self, mut map: A) -> Result<OutputRequest, A::Error> {
                let mut out = OutputRequest::default();
                while let Some(name) = map.next_key::<Name>()? {
                    match name {
                        Name::Samples => out.samples = map.next_value()?,
                        Name::Modes => out.modes = map.next_value::<Whole>()?.0,
                        Name::Gaussian => out.gaussian = map.next_value()?,
                        Name::Worlds => out.worlds = map.next_value::<Whole>()?.0,
                        Name::Conflicts => out.conflicts = map.next_value::<Conflicts>()?.0,
                    }
                }
                Ok(out)
            }
        }
        d.deserialize_map(Fields)
    }
}

impl OutputRequest {
    /// The answer options of a request, checked: modes and worlds within 1..=`MAX_MODES` and at most
    /// `num_samples`.
    pub fn checked(req: Option<&OutputRequest>, num_samples: u32) -> Result<Output, PredictError> {
        let Some(req) = req else { return Ok(Output::default()) };
        let count = |k: Option<i64>, field: &str| match k {
            None => Ok(None),
            Some(k) if (1..=MAX_MODES as i64).contains(&k) && k <= num_samples as i64 => Ok(Some(k as usize)),
            Some(k) => {
                let most = MAX_MODES.min(num_samples as usize);
                Err(PredictError::InvalidOutput {
                    path: format!("output.{field}"),
                    reason: format!("must be between 1 and {most} (at most {MAX_MODES}, and at most num_samples, {num_samples}); got {k}"),
                })
            }
        };
        let (modes, worlds) = (count(req.modes, "modes")?, count(req.worlds, "worlds")?);
        let conflicts = req.conflicts.map(|c| c.checked().map_err(|(path, reason)| PredictError::InvalidOutput { path, reason })).transpose()?;
        Ok(Output { samples: req.samples.unwrap_or(true), modes, gaussian: req.gaussian.unwrap_or(false), worlds, conflicts })
    }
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

/// The integers of the REST API are JSON Schema's (openapi.yaml): any number without a fractional part, `7.0` as
/// well as `7`, since some clients' JSON libraries write whole floats so (Python's `json` for a float, and with it
/// ids out of a pandas column). serde_json alone refuses `7.0` where it reads an integer.
mod whole {
    use std::fmt;

    use serde::de::{Error, Unexpected, Visitor};
    use serde::Deserializer;

    /// `v` as an i64 when it is a whole number in range; 2^63 is exactly representable, so the bounds are exact.
    pub fn i64_of(v: f64) -> Option<i64> {
        (v.fract() == 0.0 && (-9_223_372_036_854_775_808.0..9_223_372_036_854_775_808.0).contains(&v)).then_some(v as i64)
    }

    pub fn u64_of(v: f64) -> Option<u64> {
        (v.fract() == 0.0 && (0.0..18_446_744_073_709_551_616.0).contains(&v)).then_some(v as u64)
    }

    struct Whole<T>(std::marker::PhantomData<T>);

    trait FromWhole: Sized + TryFrom<i64> + TryFrom<u64> {
        const WHAT: &'static str;
        fn from_f64(v: f64) -> Option<Self>;
    }

    impl FromWhole for i64 {
        const WHAT: &'static str = "an integer";
        fn from_f64(v: f64) -> Option<Self> {
            i64_of(v)
        }
    }

    impl FromWhole for u64 {
        const WHAT: &'static str = "a non-negative integer";
        fn from_f64(v: f64) -> Option<Self> {
            u64_of(v)
        }
    }

    impl<'de, T: FromWhole> Visitor<'de> for Whole<T> {
        type Value = Option<T>;
        fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
            f.write_str(T::WHAT)
        }
        fn visit_none<E: Error>(self) -> Result<Self::Value, E> {
            Ok(None)
        }
        fn visit_unit<E: Error>(self) -> Result<Self::Value, E> {
            Ok(None)
        }
        fn visit_some<D: Deserializer<'de>>(self, d: D) -> Result<Self::Value, D::Error> {
            d.deserialize_any(self)
        }
        fn visit_i64<E: Error>(self, v: i64) -> Result<Self::Value, E> {
            T::try_from(v).map(Some).map_err(|_| E::invalid_value(Unexpected::Signed(v), &self))
        }
        fn visit_u64<E: Error>(self, v: u64) -> Result<Self::Value, E> {
            T::try_from(v).map(Some).map_err(|_| E::invalid_value(Unexpected::Unsigned(v), &self))
        }
        fn visit_f64<E: Error>(self, v: f64) -> Result<Self::Value, E> {
            T::from_f64(v).map(Some).ok_or_else(|| E::invalid_type(Unexpected::Float(v), &self))
        }
    }

    pub fn option_i64<'de, D: Deserializer<'de>>(d: D) -> Result<Option<i64>, D::Error> {
        d.deserialize_option(Whole(std::marker::PhantomData))
    }

    pub fn option_u64<'de, D: Deserializer<'de>>(d: D) -> Result<Option<u64>, D::Error> {
        d.deserialize_option(Whole(std::marker::PhantomData))
    }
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
use crate::error::PredictError;
pub use crate::joint::World;
use crate::modes::MAX_MODES;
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
}

/// `v` in units of 0.1 mm (the precision of every coordinate pedcast answers with), rounded half away from zero,
/// or None far beyond any scene. A truncating cast of v·1e4 ± 0.5 is one instruction; `f64::round` is a libm call
/// on baseline x86-64, three per coordinate.
#[inline]
pub fn tenth_mm(v: f64) -> Option<i64> {
    let scaled = v * 1e4;
    (scaled.abs() < 1e15).then(|| (scaled + if scaled < 0.0 { -0.5 } else { 0.5 }) as i64)
}

/// `v` rounded to 0.1 mm.
#[inline]
pub fn round_tenth_mm(v: f64) -> f64 {
    tenth_mm(v).map_or(v, |i| i as f64 / 1e4)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rounding_is_to_a_tenth_of_a_millimetre_half_away_from_zero() {
        assert_eq!(round_tenth_mm(1.23456), 1.2346);
        assert_eq!(round_tenth_mm(-1.23455), -1.2346);
        assert_eq!(round_tenth_mm(0.00004), 0.0);
        assert_eq!(tenth_mm(-0.00005), Some(-1));
        assert_eq!(round_tenth_mm(3.1e20), 3.1e20);
    }

    #[test]
    fn ids_keep_their_json_type() {
        let a: Agent = serde_json::from_str(r#"{"id":"7","type":"other","x":0,"y":0}"#).unwrap();
        let b: Agent = serde_json::from_str(r#"{"id":7,"type":"other","x":0,"y":0}"#).unwrap();
        assert_ne!(a.id, b.id);
        assert_eq!(b.id, AgentId::Int(7));
        assert!(serde_json::from_str::<Agent>(r#"{"id":1.5,"type":"other","x":0,"y":0}"#).is_err());
        assert!(serde_json::from_str::<Agent>(r#"{"id":null,"type":"other","x":0,"y":0}"#).is_err());
        // JSON Schema's integers: a whole float is the integer, a fractional one or one beyond i64 is not an id
        let whole: Agent = serde_json::from_str(r#"{"id":-14951.0,"type":"other","x":0,"y":0}"#).unwrap();
        assert_eq!(whole.id, AgentId::Int(-14951));
        assert!(serde_json::from_str::<Agent>(r#"{"id":9.3e18,"type":"other","x":0,"y":0}"#).is_err());
    }

    #[test]
    fn whole_floats_are_integers_and_null_is_absent() {
        let r: PredictRequest = serde_json::from_str(r#"{"num_samples":20.0,"seed":1e19,"frames":[]}"#).unwrap();
        assert_eq!((r.num_samples, r.seed), (Some(20), Some(10_000_000_000_000_000_000)));
        let r: PredictRequest = serde_json::from_str(r#"{"model":null,"num_samples":null,"seed":null,"frames":[]}"#).unwrap();
        assert_eq!((r.model, r.num_samples, r.seed), (None, None, None));
        let r: PredictRequest = serde_json::from_str(r#"{"frames":[]}"#).unwrap();
        assert_eq!((r.num_samples, r.seed), (None, None));
        for bad in [r#"{"num_samples":2.5,"frames":[]}"#, r#"{"seed":-1,"frames":[]}"#, r#"{"seed":1.9e19,"frames":[]}"#, r#"{"seed":"7","frames":[]}"#] {
            assert!(serde_json::from_str::<PredictRequest>(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn skip_reasons_serialize_as_their_codes() {
        for r in SkipReason::ALL {
            assert_eq!(serde_json::to_value(r).unwrap(), r.code());
        }
    }
}
