//! The JSON readers of a scene, lenient exactly where openapi.yaml is: integers as JSON Schema's (`7.0` is 7),
//! agent ids as integers or strings, `output`, `footprint` and plans as objects only, unknown fields refused by
//! name. Written by hand where serde's derive would be slower (`AgentId`) or laxer (a struct from an array).

use std::fmt;

use serde::{Deserialize, Deserializer};

use crate::conflicts::{ConflictRequest, Plan};
use crate::scene::{AgentId, Alternatives, OutputRequest, PredictRequest};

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

/// The scene as derived, with the readers above for its integers and plans; moved into the core's type as read.
impl<'de> Deserialize<'de> for PredictRequest {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        as_sent::PredictRequest::deserialize(d).map(|r| PredictRequest {
            model: r.model,
            num_samples: r.num_samples,
            seed: r.seed,
            frames: r.frames,
            output: r.output,
            plans: r.plans,
            alternatives: r.alternatives.map(|a| Alternatives { vehicle: a.vehicle, paths: a.paths.into_iter().map(|p| p.0).collect() }),
        })
    }
}

impl<'de> Deserialize<'de> for Plan {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        as_sent::Plan::deserialize(d).map(|p| Plan { id: p.id, path: p.path, footprint: p.footprint })
    }
}

/// The core's request types as derived readers see them; the names are the core's, so that serde's messages
/// ("expected struct PredictRequest") stay what they were.
mod as_sent {
    use serde::Deserialize;

    use crate::conflicts::Footprint;
    use crate::scene::{Frame, OutputRequest};
    use crate::wire::scene_json::{optional_object, plans, points, whole};

    #[derive(Deserialize)]
    #[serde(deny_unknown_fields)]
    pub struct PredictRequest {
        #[serde(default)]
        pub model: Option<String>,
        /// Signed so that 0 or -3 is a range error (422) with its own code rather than a type error.
        #[serde(default, deserialize_with = "whole::option_i64")]
        pub num_samples: Option<i64>,
        #[serde(default, deserialize_with = "whole::option_u64")]
        pub seed: Option<u64>,
        pub frames: Vec<Frame>,
        #[serde(default)]
        pub output: Option<OutputRequest>,
        #[serde(default, deserialize_with = "plans")]
        pub plans: Vec<crate::conflicts::Plan>,
        #[serde(default, deserialize_with = "optional_object")]
        pub alternatives: Option<Alternatives>,
    }

    #[derive(Deserialize)]
    #[serde(deny_unknown_fields)]
    pub struct Alternatives {
        pub vehicle: String,
        pub paths: Vec<Path>,
    }

    /// One alternative's path: positions, each exactly `[x, y]`, as a plan's.
    pub struct Path(pub Vec<[f64; 2]>);

    impl<'de> Deserialize<'de> for Path {
        fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
            points(d).map(Path)
        }
    }

    #[derive(Deserialize)]
    #[serde(deny_unknown_fields)]
    pub struct Plan {
        pub id: String,
        #[serde(deserialize_with = "points")]
        pub path: Vec<[f64; 2]>,
        #[serde(default, deserialize_with = "optional_object")]
        pub footprint: Option<Footprint>,
    }
}

/// An object only: serde's derive would also take `[true, 3]` for a struct, which the schema does not allow.
/// Errors name their field (`output.modes`), as the derive's do.
impl<'de> Deserialize<'de> for OutputRequest {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct Fields;
        struct Conflicts(Option<ConflictRequest>);
        impl<'de> Deserialize<'de> for Conflicts {
            fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
                optional_object(d).map(Conflicts)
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

/// `T` from an object only: serde's derive would also take `[4.5, 1.8]` for a struct, which the schema does not
/// allow (as `OutputRequest`'s reader below refuses for `output`).
struct Object<T>(T);

impl<'de, T: Deserialize<'de>> Deserialize<'de> for Object<T> {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct Fields<T>(std::marker::PhantomData<T>);
        impl<'de, T: Deserialize<'de>> serde::de::Visitor<'de> for Fields<T> {
            type Value = T;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("an object")
            }
            fn visit_map<A: serde::de::MapAccess<'de>>(self, map: A) -> Result<T, A::Error> {
                T::deserialize(serde::de::value::MapAccessDeserializer::new(map))
            }
        }
        d.deserialize_map(Fields(std::marker::PhantomData)).map(Object)
    }
}

/// An object, or null for none.
pub fn optional_object<'de, D: Deserializer<'de>, T: Deserialize<'de>>(d: D) -> Result<Option<T>, D::Error> {
    Ok(Option::<Object<T>>::deserialize(d)?.map(|o| o.0))
}

/// A position `[x, y]`: exactly two numbers. serde's `[f64; 2]` takes the first two of a longer array and then fails
/// on the rest as a syntax error, with no path; this names the point and says what it holds.
struct Point([f64; 2]);

impl<'de> Deserialize<'de> for Point {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct Numbers;
        impl<'de> serde::de::Visitor<'de> for Numbers {
            type Value = Point;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("a position [x, y]: two numbers")
            }
            fn visit_seq<A: serde::de::SeqAccess<'de>>(self, mut seq: A) -> Result<Point, A::Error> {
                let mut xy = [0.0; 2];
                for (i, v) in xy.iter_mut().enumerate() {
                    *v = seq.next_element()?.ok_or_else(|| serde::de::Error::invalid_length(i, &self))?;
                }
                let mut count = 2;
                while seq.next_element::<serde::de::IgnoredAny>()?.is_some() {
                    count += 1;
                }
                if count > 2 {
                    return Err(serde::de::Error::invalid_length(count, &self));
                }
                Ok(Point(xy))
            }
        }
        d.deserialize_seq(Numbers)
    }
}

/// A plan's `path`: an array of positions, each exactly `[x, y]`.
pub fn points<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<[f64; 2]>, D::Error> {
    Ok(Vec::<Point>::deserialize(d)?.into_iter().map(|p| p.0).collect())
}

/// `plans`: an array of objects.
pub fn plans<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<Plan>, D::Error> {
    Ok(Vec::<Object<Plan>>::deserialize(d)?.into_iter().map(|o| o.0).collect())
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::{Agent, AgentId, SkipReason};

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
