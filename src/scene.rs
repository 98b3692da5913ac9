//! What a client sends and what it gets back, independent of the transport: a scene is a list of timestamped
//! frames of agents; a forecast is S sampled futures per predictable pedestrian, in the caller's frame.

use std::fmt;

use serde::{Deserialize, Serialize};

use crate::error::PredictError;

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

// ---------------------------------------------------------------------------------------------- writing

/// Forecast JSON, written by hand: it is most of what the service sends, and formatting its coordinates (already
/// rounded to 0.1 mm) as fixed-point decimals is several times faster than shortest-roundtrip float formatting.
/// The JSON is the one `serde_json::to_vec` writes for the same forecast, up to the spelling of the numbers.
impl Forecast {
    pub fn to_json(&self) -> Vec<u8> {
        let per_ped = self.num_samples as usize * 12 * 24 + 400;
        let mut out = Vec::with_capacity(256 + self.pedestrians.len() * per_ped);
        self.write_json(&mut out);
        out
    }

    pub fn write_json(&self, out: &mut Vec<u8>) {
        out.extend_from_slice(b"{\"model\":");
        write_str(out, &self.model);
        out.extend_from_slice(b",\"model_version\":");
        write_str(out, &self.model_version);
        out.extend_from_slice(b",\"dt\":");
        write_f64(out, self.dt);
        out.extend_from_slice(b",\"t0\":");
        write_f64(out, self.t0);
        out.extend_from_slice(b",\"horizon\":[");
        for (i, t) in self.horizon.iter().enumerate() {
            if i > 0 {
                out.push(b',');
            }
            write_f64(out, *t);
        }
        out.extend_from_slice(b"],\"num_samples\":");
        out.extend_from_slice(itoa::Buffer::new().format(self.num_samples).as_bytes());
        out.extend_from_slice(b",\"seed\":");
        out.extend_from_slice(itoa::Buffer::new().format(self.seed).as_bytes());
        out.extend_from_slice(b",\"pedestrians\":[");
        for (i, p) in self.pedestrians.iter().enumerate() {
            if i > 0 {
                out.push(b',');
            }
            out.extend_from_slice(b"{\"id\":");
            write_id(out, &p.id);
            out.extend_from_slice(b",\"observed_steps\":");
            out.extend_from_slice(itoa::Buffer::new().format(p.observed_steps).as_bytes());
            out.extend_from_slice(b",\"mean\":");
            write_track(out, &p.mean);
            out.extend_from_slice(b",\"samples\":[");
            for (j, s) in p.samples.iter().enumerate() {
                if j > 0 {
                    out.push(b',');
                }
                write_track(out, s);
            }
            out.extend_from_slice(b"]}");
        }
        out.extend_from_slice(b"],\"skipped\":[");
        for (i, k) in self.skipped.iter().enumerate() {
            if i > 0 {
                out.push(b',');
            }
            out.extend_from_slice(b"{\"id\":");
            write_id(out, &k.id);
            out.extend_from_slice(b",\"type\":");
            write_str(out, &k.kind);
            out.extend_from_slice(b",\"reason\":");
            write_str(out, &k.reason);
            out.push(b'}');
        }
        out.extend_from_slice(b"]}");
    }
}

fn write_str(out: &mut Vec<u8>, s: &str) {
    serde_json::to_writer(&mut *out, s).expect("writing to a Vec cannot fail");
}

fn write_f64(out: &mut Vec<u8>, v: f64) {
    serde_json::to_writer(&mut *out, &v).expect("writing to a Vec cannot fail");
}

fn write_id(out: &mut Vec<u8>, id: &AgentId) {
    match id {
        AgentId::Int(i) => out.extend_from_slice(itoa::Buffer::new().format(*i).as_bytes()),
        AgentId::Str(s) => write_str(out, s),
    }
}

fn write_track(out: &mut Vec<u8>, points: &[[f64; 2]]) {
    out.push(b'[');
    for (k, [x, y]) in points.iter().enumerate() {
        if k > 0 {
            out.push(b',');
        }
        out.push(b'[');
        write_coord(out, *x);
        out.push(b',');
        write_coord(out, *y);
        out.push(b']');
    }
    out.push(b']');
}

/// `v` in units of 0.1 mm, rounded half away from zero, or None far beyond any scene. A truncating cast of
/// v·1e4 ± 0.5 is one instruction; `f64::round` is a libm call on baseline x86-64, three per coordinate.
#[inline]
pub fn tenth_mm(v: f64) -> Option<i64> {
    let scaled = v * 1e4;
    (scaled.abs() < 1e15).then(|| (scaled + if scaled < 0.0 { -0.5 } else { 0.5 }) as i64)
}

/// `v` rounded to 0.1 mm (the precision of every coordinate pedcast answers with).
#[inline]
pub fn round_tenth_mm(v: f64) -> f64 {
    tenth_mm(v).map_or(v, |i| i as f64 / 1e4)
}

/// Two decimal digits per entry: one table load writes two digits.
const DIGIT_PAIRS: &[u8; 200] = b"0001020304050607080910111213141516171819202122232425262728293031323334353637383940414243444546474849\
5051525354555657585960616263646566676869707172737475767778798081828384858687888990919293949596979899";

/// `v` to 4 decimals, always with a decimal point (so it reads back as a float): 12.5 → "12.5", 3 → "3.0".
fn write_coord(out: &mut Vec<u8>, v: f64) {
    let Some(scaled) = tenth_mm(v) else {
        return write_f64(out, v);
    };
    let mut buf = [0u8; 32];
    let mut len = 0;
    if scaled < 0 {
        buf[0] = b'-';
        len = 1;
    }
    let a = scaled.unsigned_abs();
    let mut ints = itoa::Buffer::new();
    let int = ints.format(a / 10_000).as_bytes();
    buf[len..len + int.len()].copy_from_slice(int);
    len += int.len();
    buf[len] = b'.';
    len += 1;
    let frac = (a % 10_000) as usize;
    let (hi, lo) = (frac / 100 * 2, frac % 100 * 2);
    buf[len..len + 2].copy_from_slice(&DIGIT_PAIRS[hi..hi + 2]);
    buf[len + 2..len + 4].copy_from_slice(&DIGIT_PAIRS[lo..lo + 2]);
    let mut digits = 4;
    while digits > 1 && buf[len + digits - 1] == b'0' {
        digits -= 1;
    }
    out.extend_from_slice(&buf[..len + digits]);
}

// ---------------------------------------------------------------------------------------------- parsing

/// Parses a JSON body, telling a syntax error (400 malformed_json) from a well-formed body of the wrong shape
/// (400 invalid_request, with the path of the offending field).
pub fn from_json<'a, T: Deserialize<'a>>(bytes: &'a [u8]) -> Result<T, PredictError> {
    // Tracking the path costs on every field; only a failed parse needs it, so that one is parsed again.
    if let Ok(v) = serde_json::from_slice(bytes) {
        return Ok(v);
    }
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
    fn hand_written_json_reads_back_as_the_serde_json() {
        let id = |i: i64| if i % 2 == 0 { AgentId::Int(i) } else { AgentId::Str(format!("p\"{i}\\")) };
        let coords = [0.0, -0.0, 1.0, -1.5, 12.3456, -0.0001, 0.0004, 99999.9999, -100004.25, 3.1e20, 7.0e-3];
        let track: Vec<[f64; 2]> = (0..12).map(|k| [coords[k % coords.len()], coords[(k * 7 + 3) % coords.len()]]).collect();
        let f = Forecast {
            model: "m".into(),
            model_version: "0123456789ab".into(),
            dt: 0.4,
            t0: 1.7e9 + 0.25,
            horizon: (1..=12).map(|k| 0.4 * k as f64).collect(),
            num_samples: 2,
            seed: (1 << 53) - 1,
            pedestrians: (0..3).map(|i| PedestrianForecast { id: id(i), observed_steps: 8, mean: track.clone(), samples: vec![track.clone(); 2] }).collect(),
            skipped: vec![Skipped { id: id(5), kind: "cyclist".into(), reason: "unsupported_type".into() }],
        };
        let ours: serde_json::Value = serde_json::from_slice(&f.to_json()).unwrap();
        let theirs = serde_json::to_value(&f).unwrap();
        assert_eq!(ours, theirs);
        let text = String::from_utf8(f.to_json()).unwrap();
        assert!(text.contains("[0.0,") && text.contains("-0.0001") && text.contains("99999.9999"), "{text}");
        // round trip through the response type
        assert_eq!(serde_json::from_slice::<Forecast>(&f.to_json()).unwrap(), f);
    }

    #[test]
    fn ids_keep_their_json_type() {
        let a: Agent = serde_json::from_str(r#"{"id":"7","type":"other","x":0,"y":0}"#).unwrap();
        let b: Agent = serde_json::from_str(r#"{"id":7,"type":"other","x":0,"y":0}"#).unwrap();
        assert_ne!(a.id, b.id);
        assert_eq!(b.id, AgentId::Int(7));
        assert!(serde_json::from_str::<Agent>(r#"{"id":1.5,"type":"other","x":0,"y":0}"#).is_err());
        assert!(serde_json::from_str::<Agent>(r#"{"id":null,"type":"other","x":0,"y":0}"#).is_err());
    }
}
