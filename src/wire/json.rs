//! The REST API's JSON: parsing request bodies with the path of whatever is wrong, and writing forecasts fast.
//! The types are the core's (`scene`); this is only their spelling on the wire. gRPC has its own (`grpc`).

use serde::{Deserialize, Serialize};

use crate::contract::tenth_mm;
use crate::error::{ErrorBody, PredictError};
use crate::scene::{AgentId, Forecast, FutureSource, PedestrianForecast};

/// A forecast as the JSON the REST API answers.
pub fn forecast(f: &Forecast) -> Vec<u8> {
    let per_ped = f.num_samples as usize * 12 * 24 + 400;
    let mut out = Vec::with_capacity(256 + f.pedestrians.len() * per_ped);
    write_forecast(&mut out, f);
    out
}

/// Appends a forecast's JSON, written by hand: it is most of what the service sends, and formatting its
/// coordinates (already rounded to 0.1 mm) as fixed-point decimals is several times faster than shortest-roundtrip
/// float formatting. The JSON is the one `serde_json::to_vec` writes for the same forecast, up to the spelling of
/// the numbers.
pub fn write_forecast(out: &mut Vec<u8>, f: &Forecast) {
    out.extend_from_slice(b"{\"model\":");
    write_str(out, &f.model);
    out.extend_from_slice(b",\"model_version\":");
    write_str(out, &f.model_version);
    out.extend_from_slice(b",\"dt\":");
    write_f64(out, f.dt);
    out.extend_from_slice(b",\"t0\":");
    write_f64(out, f.t0);
    out.extend_from_slice(b",\"horizon\":");
    write_array(out, &f.horizon, |out, t| write_f64(out, *t));
    out.extend_from_slice(b",\"num_samples\":");
    out.extend_from_slice(itoa::Buffer::new().format(f.num_samples).as_bytes());
    out.extend_from_slice(b",\"seed\":");
    out.extend_from_slice(itoa::Buffer::new().format(f.seed).as_bytes());
    out.extend_from_slice(b",\"pedestrians\":");
    write_array(out, &f.pedestrians, write_pedestrian);
    out.extend_from_slice(b",\"skipped\":");
    write_array(out, &f.skipped, |out, k| {
        out.extend_from_slice(b"{\"id\":");
        write_id(out, &k.id);
        out.extend_from_slice(b",\"type\":");
        write_str(out, &k.kind);
        out.extend_from_slice(b",\"reason\":");
        write_str(out, k.reason.code());
        out.push(b'}');
    });
    if !f.worlds.is_empty() {
        out.extend_from_slice(b",\"worlds\":");
        write_array(out, &f.worlds, |out, w| {
            out.extend_from_slice(b"{\"probability\":");
            write_f64(out, w.probability);
            out.extend_from_slice(b",\"sample\":");
            out.extend_from_slice(itoa::Buffer::new().format(w.sample).as_bytes());
            out.extend_from_slice(b",\"samples\":");
            write_array(out, &w.samples, |out, i| out.extend_from_slice(itoa::Buffer::new().format(*i).as_bytes()));
            out.push(b'}');
        });
    }
    if let Some(stochastic) = f.stochastic {
        out.extend_from_slice(if stochastic { b",\"stochastic\":true" } else { b",\"stochastic\":false" });
    }
    if let Some(joint) = f.worlds_joint {
        out.extend_from_slice(if joint { b",\"worlds_joint\":true" } else { b",\"worlds_joint\":false" });
    }
    if !f.alternatives.is_empty() {
        out.extend_from_slice(b",\"alternatives\":");
        write_array(out, &f.alternatives, |out, a| {
            out.extend_from_slice(b"{\"index\":");
            out.extend_from_slice(itoa::Buffer::new().format(a.index).as_bytes());
            out.extend_from_slice(b",\"pedestrians\":");
            write_array(out, &a.pedestrians, write_pedestrian);
            out.push(b'}');
        });
    }
    if let Some(uses) = f.uses_plans {
        out.extend_from_slice(if uses { b",\"uses_plans\":true" } else { b",\"uses_plans\":false" });
    }
    if let Some(from) = &f.routed_from {
        out.extend_from_slice(b",\"routed_from\":");
        write_str(out, from);
    }
    out.push(b'}');
}

/// One pedestrian's forecast (`pedestrians[i]`, and each alternative's).
fn write_pedestrian(out: &mut Vec<u8>, p: &PedestrianForecast) {
    out.extend_from_slice(b"{\"id\":");
    write_id(out, &p.id);
    out.extend_from_slice(b",\"observed_steps\":");
    out.extend_from_slice(itoa::Buffer::new().format(p.observed_steps).as_bytes());
    out.extend_from_slice(b",\"mean\":");
    write_track(out, &p.mean);
    if !p.samples.is_empty() {
        out.extend_from_slice(b",\"samples\":");
        write_array(out, &p.samples, |out, s| write_track(out, s));
    }
    if !p.modes.is_empty() {
        out.extend_from_slice(b",\"modes\":");
        write_array(out, &p.modes, |out, m| {
            out.extend_from_slice(b"{\"probability\":");
            write_f64(out, m.probability);
            out.extend_from_slice(b",\"trajectory\":");
            write_track(out, &m.trajectory);
            out.extend_from_slice(b",\"samples\":");
            write_array(out, &m.samples, |out, i| out.extend_from_slice(itoa::Buffer::new().format(*i).as_bytes()));
            out.push(b'}');
        });
    }
    if !p.gaussian.is_empty() {
        out.extend_from_slice(b",\"gaussian\":");
        write_array(out, &p.gaussian, |out, g| {
            out.extend_from_slice(b"{\"mean\":");
            write_array(out, &g.mean, |out, v| write_coord(out, *v));
            out.extend_from_slice(b",\"cov\":[");
            write_array(out, &g.cov[0], |out, v| write_f64(out, *v));
            out.push(b',');
            write_array(out, &g.cov[1], |out, v| write_f64(out, *v));
            out.extend_from_slice(b"],\"ellipse_90\":{\"semi_major\":");
            write_f64(out, g.ellipse.semi_major);
            out.extend_from_slice(b",\"semi_minor\":");
            write_f64(out, g.ellipse.semi_minor);
            out.extend_from_slice(b",\"angle\":");
            write_f64(out, g.ellipse.angle);
            out.extend_from_slice(b"},\"scale\":");
            write_f64(out, g.scale);
            out.push(b'}');
        });
    }
    if !p.worlds.is_empty() {
        out.extend_from_slice(b",\"worlds\":");
        write_array(out, &p.worlds, |out, t| write_track(out, t));
    }
    if !p.conflicts.is_empty() {
        out.extend_from_slice(b",\"conflicts\":");
        write_array(out, &p.conflicts, |out, c| {
            out.extend_from_slice(b"{\"vehicle\":");
            write_str(out, &c.vehicle);
            out.extend_from_slice(match c.source {
                FutureSource::Plan => b",\"source\":\"plan\"",
                FutureSource::ConstantVelocity => b",\"source\":\"constant_velocity\"",
            });
            out.extend_from_slice(b",\"probability\":");
            write_f64(out, c.probability);
            out.extend_from_slice(b",\"per_step\":");
            write_array(out, &c.per_step, |out, p| write_f64(out, *p));
            if let Some(k) = c.first_step {
                out.extend_from_slice(b",\"first_step\":");
                out.extend_from_slice(itoa::Buffer::new().format(k).as_bytes());
            }
            out.extend_from_slice(b",\"min_distance\":");
            write_f64(out, c.min_distance);
            out.extend_from_slice(b",\"sample_share\":");
            write_f64(out, c.sample_share);
            out.extend_from_slice(b",\"sample_share_per_step\":");
            write_array(out, &c.sample_share_per_step, |out, p| write_f64(out, *p));
            out.extend_from_slice(if c.calibrated { b",\"calibrated\":true" } else { b",\"calibrated\":false" });
            out.push(b'}');
        });
    }
    out.push(b'}');
}

/// `[a,b,…]`, each item written by `item`.
#[inline]
fn write_array<T>(out: &mut Vec<u8>, items: &[T], mut item: impl FnMut(&mut Vec<u8>, &T)) {
    out.push(b'[');
    for (i, x) in items.iter().enumerate() {
        if i > 0 {
            out.push(b',');
        }
        item(out, x);
    }
    out.push(b']');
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
    write_array(out, points, |out, [x, y]| {
        out.push(b'[');
        write_coord(out, *x);
        out.push(b',');
        write_coord(out, *y);
        out.push(b']');
    });
}

/// Two decimal digits per entry: one table load writes two digits.
const DIGIT_PAIRS: &[u8; 200] = b"0001020304050607080910111213141516171819202122232425262728293031323334353637383940414243444546474849\
5051525354555657585960616263646566676869707172737475767778798081828384858687888990919293949596979899";

/// `v` to 4 decimals, always with a decimal point (so it reads back as a float): 12.5 → "12.5", 3 → "3.0".
/// The digits go into a fixed 32-byte buffer that is appended whole and then cut to length: a copy of a constant
/// size compiles to a few vector moves, where one of the number's own length was a call to memcpy per coordinate.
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
    // Integer digits, last first, into the end of a small buffer (|v| < 1e11 m after the 0.1 mm scaling check).
    let mut int = a / 10_000;
    let mut digits = [0u8; 20];
    let mut at = digits.len();
    loop {
        at -= 1;
        digits[at] = b'0' + (int % 10) as u8;
        int /= 10;
        if int == 0 {
            break;
        }
    }
    let int_len = digits.len() - at;
    buf[len..len + int_len].copy_from_slice(&digits[at..]);
    len += int_len;
    buf[len] = b'.';
    len += 1;
    let frac = (a % 10_000) as usize;
    let (hi, lo) = (frac / 100 * 2, frac % 100 * 2);
    buf[len..len + 2].copy_from_slice(&DIGIT_PAIRS[hi..hi + 2]);
    buf[len + 2..len + 4].copy_from_slice(&DIGIT_PAIRS[lo..lo + 2]);
    let mut decimals = 4;
    while decimals > 1 && buf[len + decimals - 1] == b'0' {
        decimals -= 1;
    }
    let start = out.len();
    out.extend_from_slice(&buf);
    out.truncate(start + len + decimals);
}

/// Parses a JSON body, telling a syntax error (400 malformed_json) from a well-formed body of the wrong shape
/// (400 invalid_request, with the path of the offending field).
pub fn parse<'a, T: Deserialize<'a>>(bytes: &'a [u8]) -> Result<T, PredictError> {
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
            Category::Data => {
                let reason = plain_types(&strip_position(&inner.to_string()));
                // The answer options are a scene rule's business (422), as modes out of range are.
                if path == "output" || path.starts_with("output.") {
                    return PredictError::InvalidOutput { path, reason };
                }
                PredictError::InvalidRequest { path: if path == "." { String::new() } else { path }, reason }
            }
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

/// serde names the Rust type it wanted (`expected f64`, `expected u64`); a client knows JSON, not Rust.
fn plain_types(msg: &str) -> String {
    let Some(at) = msg.rfind("expected ") else {
        return msg.to_string();
    };
    let (head, wanted) = msg.split_at(at + "expected ".len());
    let plain = match wanted {
        "f64" | "f32" => "a number",
        "u64" | "u32" | "u16" | "u8" | "usize" | "a non-negative integer" => "a whole number ≥ 0",
        "i64" | "i32" | "i16" | "i8" | "isize" | "an integer" => "a whole number",
        "a boolean" | "bool" => "true or false",
        "a string" | "a borrowed string" | "char" => "a string",
        _ => return msg.to_string(),
    };
    format!("{head}{plain}")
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::{AlternativeForecast, Conflict, Ellipse, Mode, PedestrianForecast, PredictRequest, SkipReason, Skipped, StepGaussian, World};

    #[test]
    fn wrong_type_names_the_path() {
        let body = br#"{"frames":[{"t":0,"agents":[{"id":1,"type":"pedestrian","x":"a","y":0}]}]}"#;
        match parse::<PredictRequest>(body) {
            Err(PredictError::InvalidRequest { path, .. }) => assert_eq!(path, "frames[0].agents[0].x"),
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn wrong_types_are_named_in_json_words() {
        let reason = |body: &[u8]| match parse::<PredictRequest>(body) {
            Err(PredictError::InvalidRequest { reason, .. }) => reason,
            other => panic!("{other:?}"),
        };
        let frame = |agent: &str| format!(r#"{{"frames":[{{"t":0,"agents":[{agent}]}}]}}"#);
        assert_eq!(reason(frame(r#"{"id":1,"type":"pedestrian","x":"a","y":0}"#).as_bytes()), r#"invalid type: string "a", expected a number"#);
        assert_eq!(reason(br#"{"seed":-1,"frames":[]}"#), "invalid value: integer `-1`, expected a whole number ≥ 0");
        assert_eq!(reason(br#"{"seed":"7","frames":[]}"#), r#"invalid type: string "7", expected a whole number ≥ 0"#);
        assert_eq!(reason(frame(r#"{"id":1,"type":3,"x":0,"y":0}"#).as_bytes()), "invalid type: integer `3`, expected a string");
    }

    #[test]
    fn coordinates_are_written_as_their_shortest_four_decimal_spelling() {
        let spelled = |v: f64| {
            let mut out = b"x".to_vec();
            write_coord(&mut out, v);
            String::from_utf8(out[1..].to_vec()).unwrap()
        };
        for (v, want) in [(0.0, "0.0"), (-0.00004, "0.0"), (12.5, "12.5"), (3.0, "3.0"), (-7.00005, "-7.0001"), (123456789.98765, "123456789.9877")] {
            assert_eq!(spelled(v), want, "{v}");
        }
        let mut rng = 0x2545f4914f6cdd1du64;
        for _ in 0..100_000 {
            rng ^= rng << 13;
            rng ^= rng >> 7;
            rng ^= rng << 17;
            let v = (rng as i64 as f64) / 9.2e13;
            let text = spelled(v);
            assert_eq!(text.parse::<f64>().unwrap(), crate::contract::round_tenth_mm(v), "{v} → {text}");
            let decimals = text.split('.').nth(1).unwrap();
            assert!(decimals.len() <= 4 && (decimals == "0" || !decimals.ends_with('0')), "{v} → {text}");
        }
    }

    #[test]
    fn syntax_error_is_malformed() {
        assert!(matches!(parse::<PredictRequest>(b"{\"frames\": ["), Err(PredictError::MalformedJson { .. })));
        assert!(matches!(parse::<PredictRequest>(br#"{"frames": []} x"#), Err(PredictError::MalformedJson { .. })));
    }

    #[test]
    fn numbers_parse_to_the_nearest_f64() {
        // serde_json's default parser read this as 2251799813685247.25, a fractional id (schemathesis, seed 4).
        let body = br#"{"frames":[{"t":1e9,"agents":[{"id":2251799813685247.0,"type":"pedestrian","x":0.1,"y":2251799813685247.0}]}]}"#;
        let req = parse::<PredictRequest>(body).unwrap();
        let a = &req.frames[0].agents[0];
        assert_eq!(a.id, AgentId::Int(2_251_799_813_685_247));
        assert_eq!((a.x, a.y), ("0.1".parse().unwrap(), 2_251_799_813_685_247.0));
    }

    #[test]
    fn hand_written_json_reads_back_as_the_serde_json() {
        let id = |i: i64| if i % 2 == 0 { AgentId::Int(i) } else { AgentId::Str(format!("p\"{i}\\")) };
        let coords = [0.0, -0.0, 1.0, -1.5, 12.3456, -0.0001, 0.0004, 99999.9999, -100004.25, 3.1e20, 7.0e-3];
        let track: crate::scene::Track = std::array::from_fn(|k| [coords[k % coords.len()], coords[(k * 7 + 3) % coords.len()]]);
        let f = Forecast {
            model: "m".into(),
            model_version: "0123456789ab".into(),
            dt: 0.4,
            t0: 1.7e9 + 0.25,
            horizon: (1..=12).map(|k| 0.4 * k as f64).collect(),
            num_samples: 2,
            seed: (1 << 53) - 1,
            pedestrians: (0..3)
                .map(|i| PedestrianForecast {
                    id: id(i),
                    observed_steps: 8,
                    mean: track,
                    // the second one with samples off
                    samples: if i == 1 { Vec::new() } else { vec![track; 2] },
                    modes: if i == 2 { Vec::new() } else { vec![Mode { probability: 0.55, trajectory: track, samples: vec![0, 1] }] },
                    gaussian: if i == 0 {
                        let ellipse = Ellipse { semi_major: 1.25, semi_minor: 0.0, angle: -0.25 };
                        vec![StepGaussian { mean: [12.3456, -0.0001], cov: [[0.5, -1.0e-8], [-1.0e-8, 2.0]], ellipse, scale: 1.5 }; 12]
                    } else {
                        Vec::new()
                    },
                    worlds: vec![track; 2],
                    conflicts: (0..i)
                        .map(|k| Conflict {
                            vehicle: format!("v\"{k}"),
                            source: if k == 0 { FutureSource::Plan } else { FutureSource::ConstantVelocity },
                            probability: 0.35,
                            per_step: std::array::from_fn(|s| s as f64 * 0.05),
                            first_step: (k == 1).then_some(3),
                            min_distance: 0.1234,
                            sample_share: 0.3,
                            sample_share_per_step: std::array::from_fn(|s| s as f64 * 0.04),
                            calibrated: k == 0,
                        })
                        .collect(),
                })
                .collect(),
            skipped: vec![Skipped { id: id(5), kind: "cyclist".into(), reason: SkipReason::UnsupportedType }],
            worlds: vec![World { probability: 0.5, sample: 1, samples: vec![1] }, World { probability: 0.5, sample: 0, samples: vec![0] }],
            stochastic: Some(true),
            worlds_joint: Some(false),
            alternatives: Vec::new(),
            uses_plans: Some(false),
            routed_from: Some("full".into()),
        };
        let f = Forecast { alternatives: vec![AlternativeForecast { index: 0, pedestrians: f.pedestrians[1..].to_vec() }], ..f };
        let ours: serde_json::Value = serde_json::from_slice(&forecast(&f)).unwrap();
        let theirs = serde_json::to_value(&f).unwrap();
        assert_eq!(ours, theirs);
        let text = String::from_utf8(forecast(&f)).unwrap();
        assert!(text.contains("[0.0,") && text.contains("-0.0001") && text.contains("99999.9999"), "{text}");
        // round trip through the response type
        assert_eq!(serde_json::from_slice::<Forecast>(&forecast(&f)).unwrap(), f);
    }
}
