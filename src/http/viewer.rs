//! The scene viewer (`GET /`): one page compiled into the binary that draws scenes and forecasts through the
//! public API only, and `GET /v1/synth`, the synthetic scenes of `pedcast synth` for it (and for curl).
//! Part of the REST adapter: `http::router` mounts these handlers, which use its state and error type; the
//! parameter rules live in `synth::check`, the page's source in `viewer/`.

use std::sync::OnceLock;

use axum::extract::{RawQuery, State};
use axum::http::{header, StatusCode};
use axum::response::{IntoResponse, Response};

use super::api::{ApiError, AppState};
use crate::error::PredictError;
use crate::synth::{self, SynthOptions};

const INDEX_HTML: &str = include_str!("../../viewer/index.html");
const VIEWER_CSS: &str = include_str!("../../viewer/viewer.css");
const VIEWER_JS: &str = include_str!("../../viewer/viewer.js");

/// The built-in examples: the files of examples/, so that the page shows exactly what the README's curl sends.
const EXAMPLES: &[(&str, &str)] = &[
    ("typical", include_str!("../../examples/typical.json")),
    ("typical-10hz", include_str!("../../examples/typical-10hz.json")),
    ("crowded", include_str!("../../examples/crowded.json")),
];

/// Scripts and styles are inline and nothing else may load: the page must work where there is no internet, and
/// this makes a stray CDN reference fail in the browser test instead of on a user's offline machine.
const CSP: &str =
    "default-src 'none'; script-src 'unsafe-inline'; style-src 'unsafe-inline'; connect-src 'self'; img-src 'self' data:; base-uri 'none'; form-action 'none'";

fn page() -> &'static str {
    static PAGE: OnceLock<String> = OnceLock::new();
    PAGE.get_or_init(|| {
        let mut examples = String::from("{");
        for (i, (name, json)) in EXAMPLES.iter().enumerate() {
            if i > 0 {
                examples.push(',');
            }
            examples.push_str(&format!("\"{name}\":{}", json.trim()));
        }
        examples.push('}');
        // Inside <script>, only "</" can end the element early; JSON allows "<\/" for it.
        let examples = examples.replace("</", "<\\/");
        INDEX_HTML.replacen("/*VIEWER_CSS*/", VIEWER_CSS, 1).replacen("/*VIEWER_JS*/", VIEWER_JS, 1).replacen("/*VIEWER_EXAMPLES*/", &examples, 1).replacen(
            "/*VIEWER_VERSION*/",
            env!("CARGO_PKG_VERSION"),
            1,
        )
    })
}

pub async fn index() -> Response {
    (StatusCode::OK, [(header::CONTENT_TYPE, "text/html; charset=utf-8"), (header::CONTENT_SECURITY_POLICY, CSP), (header::CACHE_CONTROL, "no-cache")], page())
        .into_response()
}

/// `GET /v1/synth?pedestrians=12&vehicles=6&seed=1[&hz=&history_s=&t0=&num_samples=]`: the scene
/// `pedcast synth` writes for the same options, byte for byte.
pub async fn synth(State(st): State<AppState>, RawQuery(query): RawQuery) -> Result<Response, ApiError> {
    let options = parse_query(query.as_deref().unwrap_or("")).map_err(ApiError::Core)?;
    synth::check(&options, st.predictor.limits()).map_err(ApiError::Core)?;
    // Up to max_frames × max_agents_per_frame agents: too much work for an async worker.
    let json = tokio::task::spawn_blocking(move || serde_json::to_vec(&synth::scene(&options)))
        .await
        .map_err(|e| ApiError::Core(PredictError::Internal { message: format!("synth task failed: {e}") }))?
        .map_err(|e| ApiError::Core(PredictError::Internal { message: format!("cannot serialize the scene: {e}") }))?;
    // A scene the server would refuse as a body is no use to the client that asked for it.
    if json.len() > st.max_body_bytes {
        return Err(ApiError::Core(PredictError::ParameterOutOfRange {
            name: "scene",
            value: format!("{} bytes", json.len()),
            allowed: format!("[0, {}] bytes (the body limit; ask for fewer agents or frames)", st.max_body_bytes),
        }));
    }
    Ok((StatusCode::OK, [(header::CONTENT_TYPE, "application/json")], json).into_response())
}

/// The query as `pedcast synth`'s options, with its defaults. Every parameter is a plain number, so there is no
/// percent-decoding to do: anything encoded is not a number and is refused with its name.
/// `%XX` escapes decoded: URL encoders write `1e+3` as `1e%2B3` (schemathesis's conformance run of openapi.yaml
/// expects it read as the number). `+` stays itself, not a space: these are numbers, not form text. A value that
/// is not UTF-8 once decoded is left as sent, and fails as the number it is not.
fn percent_decoded(value: &str) -> std::borrow::Cow<'_, str> {
    if !value.contains('%') {
        return value.into();
    }
    let bytes = value.as_bytes();
    let mut out = Vec::with_capacity(bytes.len());
    let mut i = 0;
    while i < bytes.len() {
        let hex = |b: u8| (b as char).to_digit(16);
        match (bytes[i], bytes.get(i + 1).copied().and_then(hex), bytes.get(i + 2).copied().and_then(hex)) {
            (b'%', Some(hi), Some(lo)) => {
                out.push((hi * 16 + lo) as u8);
                i += 3;
            }
            (b, _, _) => {
                out.push(b);
                i += 1;
            }
        }
    }
    String::from_utf8(out).map_or(value.into(), Into::into)
}

fn parse_query(query: &str) -> Result<SynthOptions, PredictError> {
    let mut o = SynthOptions { pedestrians: 12, vehicles: 6, seed: 0, hz: 2.5, history_s: 2.8, t0: 1000.0, num_samples: 20 };
    let mut seen: Vec<&str> = Vec::new();
    for pair in query.split('&').filter(|p| !p.is_empty()) {
        let (key, value) = pair.split_once('=').unwrap_or((pair, ""));
        let value = &percent_decoded(value);
        let invalid = |reason: String| PredictError::InvalidRequest { path: key.to_string(), reason };
        if seen.contains(&key) {
            return Err(invalid("given twice".into()));
        }
        seen.push(key);
        fn num<T: std::str::FromStr>(value: &str, what: &str, err: impl Fn(String) -> PredictError) -> Result<T, PredictError> {
            value.parse().map_err(|_| err(format!("{value:?} is not {what}")))
        }
        match key {
            "pedestrians" => o.pedestrians = num(value, "a whole number ≥ 0", invalid)?,
            "vehicles" => o.vehicles = num(value, "a whole number ≥ 0", invalid)?,
            "seed" => o.seed = num(value, "a whole number in 0..2^64", invalid)?,
            "hz" => o.hz = num(value, "a number", invalid)?,
            "history_s" => o.history_s = num(value, "a number", invalid)?,
            "t0" => o.t0 = num(value, "a number", invalid)?,
            "num_samples" => o.num_samples = num(value, "a whole number", invalid)?,
            _ => return Err(invalid("unknown parameter; known: pedestrians, vehicles, seed, hz, history_s, t0, num_samples".into())),
        }
    }
    Ok(o)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_query_fills_the_options_and_names_what_is_wrong() {
        let o = parse_query("pedestrians=3&vehicles=0&seed=9&hz=10&history_s=7.6&t0=-5&num_samples=4").unwrap();
        assert_eq!((o.pedestrians, o.vehicles, o.seed, o.hz, o.history_s, o.t0, o.num_samples), (3, 0, 9, 10.0, 7.6, -5.0, 4));
        let e = parse_query("t0=1e%2B3&hz=%31%30&history_s=1e+1").unwrap();
        assert_eq!((e.t0, e.hz, e.history_s), (1000.0, 10.0, 10.0));
        let d = parse_query("").unwrap();
        assert_eq!((d.pedestrians, d.vehicles, d.seed, d.hz), (12, 6, 0, 2.5));
        for (q, path) in [
            ("pedestrians=-1", "pedestrians"),
            ("seed=x", "seed"),
            ("hz=", "hz"),
            ("colour=red", "colour"),
            ("seed=1&seed=2", "seed"),
            ("vehicles", "vehicles"),
            ("t0=1e%zz3", "t0"),
        ] {
            let e = parse_query(q).unwrap_err();
            assert_eq!((e.code(), e.details()[0].path.as_str()), ("invalid_request", path), "{q}");
        }
    }

    #[test]
    fn the_page_is_one_document_with_everything_inlined() {
        let p = page();
        assert!(!p.contains("/*VIEWER_"), "a placeholder was not filled");
        assert!(p.contains("\"typical-10hz\":{"));
        for external in ["src=\"http", "href=\"http", "@import", "url(http"] {
            assert!(!p.contains(external), "the page loads {external}…");
        }
    }
}
