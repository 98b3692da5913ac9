//! The scene viewer (`GET /`) in a real Chromium, driven over WebDriver (Debian's chromium and chromium-driver;
//! `.ci/run` installs them), against the real server; and `GET /v1/synth`, the scenes it asks for.

use crate::common;

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use common::{assert_error, assert_schema, get, hold_a_place, post, shared, Local, Server};
use serde_json::{json, Value};

// ------------------------------------------------------------------------------------------------ /v1/synth

#[test]
fn synth_is_admitted_like_the_prediction_routes() {
    let server = Server::start(&["--max-in-flight", "1", "--pool-size", "1"]);
    let _busy = hold_a_place(&server);
    let (status, text, headers) = get(&server.url("/v1/synth"));
    assert_error(status, &serde_json::from_str(&text).unwrap(), 503, "overloaded");
    assert_eq!(headers["retry-after"], "1");
    // the page itself is not a prediction route
    assert_eq!(get(&server.url("/")).0, 200);
}

// ------------------------------------------------------------------------------------------------ WebDriver

const ELEMENT: &str = "element-6066-11e4-a52e-4f735466cecf";

fn chromium() -> PathBuf {
    let p = std::env::var_os("PEDCAST_CHROMIUM").map_or_else(|| PathBuf::from("/usr/bin/chromium"), PathBuf::from);
    assert!(p.is_file(), "no Chromium at {}: apt-get install chromium chromium-driver (.ci/run does), or set PEDCAST_CHROMIUM", p.display());
    p
}

fn chromedriver() -> PathBuf {
    let p = std::env::var_os("PEDCAST_CHROMEDRIVER").map_or_else(|| PathBuf::from("/usr/bin/chromedriver"), PathBuf::from);
    assert!(p.is_file(), "no chromedriver at {}: apt-get install chromium chromium-driver (.ci/run does), or set PEDCAST_CHROMEDRIVER", p.display());
    p
}

/// chromedriver on an ephemeral port, and that port. With `--port=0` it binds IPv4 first and then IPv6 on the same
/// port, and exits when the IPv6 one is taken (by another test's socket), so a start that fails is tried again, and
/// the last failure says what chromedriver wrote.
fn spawn_driver() -> (Child, String) {
    let mut said = Vec::new();
    for _ in 0..3 {
        let mut driver = Command::new(chromedriver()).arg("--port=0").stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().expect("spawn chromedriver");
        let (tx, rx) = std::sync::mpsc::channel::<String>();
        let stdout = driver.stdout.take().unwrap();
        let stderr = driver.stderr.take().unwrap();
        let err_tx = tx.clone();
        std::thread::spawn(move || BufReader::new(stderr).lines().map_while(Result::ok).for_each(|l| drop(err_tx.send(l))));
        std::thread::spawn(move || BufReader::new(stdout).lines().map_while(Result::ok).for_each(|l| drop(tx.send(l))));
        said.clear();
        let deadline = std::time::Instant::now() + Duration::from_secs(30);
        // Both readers end when chromedriver exits, which closes the channel: a failed start is known at once.
        while let Ok(line) = rx.recv_timeout(deadline.saturating_duration_since(std::time::Instant::now())) {
            if let Some(port) = line.split("started successfully on port ").nth(1) {
                return (driver, port.trim_end_matches('.').trim().to_string());
            }
            said.push(line);
        }
        let _ = driver.kill();
        let _ = driver.wait();
    }
    panic!("chromedriver did not start in 3 tries; the last said:\n{}", said.join("\n"));
}

/// One Chromium session over chromedriver on an ephemeral port; both go away on drop, a failing test included.
struct Browser {
    driver: Child,
    session: String,
    url: String,
    http: reqwest::blocking::Client,
    _profile: tempfile::TempDir,
}

impl Browser {
    fn start() -> Browser {
        let (mut driver, port) = spawn_driver();
        let url = format!("http://127.0.0.1:{port}");
        let http = reqwest::blocking::Client::builder().timeout(Duration::from_secs(30)).build().unwrap();
        let profile = tempfile::tempdir().unwrap();
        let args = [
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-quic",
            "--no-first-run",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            "--disable-dev-shm-usage",
            "--hide-scrollbars",
            "--window-size=1400,1000",
        ]
        .iter()
        .map(|s| s.to_string())
        .chain([format!("--user-data-dir={}", profile.path().display())])
        .collect::<Vec<_>>();
        let caps = json!({"capabilities": {"alwaysMatch": {
            "browserName": "chrome",
            "goog:chromeOptions": {"binary": chromium(), "args": args},
            "timeouts": {"script": 20000, "pageLoad": 20000, "implicit": 0},
        }}});
        let resp: Value = http.post(format!("{url}/session")).json(&caps).send().and_then(|r| r.json()).unwrap_or_else(|e| {
            let _ = driver.kill();
            panic!("no WebDriver session: {e}")
        });
        let Some(session) = resp["value"]["sessionId"].as_str().map(str::to_string) else {
            let _ = driver.kill();
            panic!("no WebDriver session: {resp}");
        };
        Browser { driver, session, url, http, _profile: profile }
    }

    fn cmd(&self, method: reqwest::Method, path: &str, body: Option<Value>) -> Value {
        let url = format!("{}/session/{}{}", self.url, self.session, path);
        let mut req = self.http.request(method, url);
        if let Some(b) = body {
            req = req.json(&b);
        }
        let resp: Value = req.send().and_then(|r| r.json()).unwrap_or_else(|e| panic!("WebDriver {path}: {e}"));
        if let Some(err) = resp["value"]["error"].as_str() {
            panic!("WebDriver {path}: {err}: {}", resp["value"]["message"]);
        }
        resp["value"].clone()
    }

    fn post(&self, path: &str, body: Value) -> Value {
        self.cmd(reqwest::Method::POST, path, Some(body))
    }

    fn goto(&self, url: &str) {
        self.post("/url", json!({ "url": url }));
    }

    fn js(&self, script: &str, args: Value) -> Value {
        self.post("/execute/sync", json!({ "script": script, "args": args }))
    }

    fn find(&self, css: &str) -> String {
        let v = self.post("/element", json!({"using": "css selector", "value": css}));
        v[ELEMENT].as_str().unwrap_or_else(|| panic!("no element {css}")).to_string()
    }

    fn count(&self, css: &str) -> usize {
        self.post("/elements", json!({"using": "css selector", "value": css})).as_array().unwrap().len()
    }

    fn click(&self, css: &str) {
        let e = self.find(css);
        self.post(&format!("/element/{e}/click"), json!({}));
    }

    /// Clicks the checkbox `css` until it is `checked`: a click that lands while the page lays itself out again
    /// (a forecast just drawn) can miss the box, and a test would then read the old state.
    fn set_checkbox(&self, css: &str, checked: bool) {
        let state = || self.js(&format!("return document.querySelector('{css}').checked"), json!([])) == json!(checked);
        for _ in 0..3 {
            if state() {
                return;
            }
            self.click(css);
        }
        assert!(state(), "{css} is not {checked} after 3 clicks");
    }

    fn text(&self, css: &str) -> String {
        let e = self.find(css);
        self.cmd(reqwest::Method::GET, &format!("/element/{e}/text"), None).as_str().unwrap_or_default().to_string()
    }

    fn type_into(&self, css: &str, text: &str) {
        let e = self.find(css);
        self.post(&format!("/element/{e}/clear"), json!({}));
        self.post(&format!("/element/{e}/value"), json!({ "text": text }));
    }

    fn hover(&self, css: &str) {
        let e = self.find(css);
        let origin = json!({ ELEMENT: e });
        self.post(
            "/actions",
            json!({"actions": [{"type": "pointer", "id": "mouse", "parameters": {"pointerType": "mouse"},
                "actions": [{"type": "pointerMove", "duration": 0, "origin": origin, "x": 0, "y": 0}]}]}),
        );
    }

    fn actions(&self, source: Value) {
        self.post("/actions", json!({ "actions": [source] }));
        self.cmd(reqwest::Method::DELETE, "/actions", None);
    }

    /// [scale, a, d, tx]: the world transform `matrix(s 0 0 -s tx ty)`.
    fn view(&self) -> Vec<f64> {
        let v = self.js("const m = document.getElementById('world').transform.baseVal.consolidate().matrix; return [m.a, m.d, m.e, m.f]", json!([]));
        v.as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect()
    }

    fn screenshot(&self) -> Vec<u8> {
        use base64::Engine;
        let b64 = self.cmd(reqwest::Method::GET, "/screenshot", None);
        base64::engine::general_purpose::STANDARD.decode(b64.as_str().unwrap()).unwrap()
    }

    /// Waits until the page has finished `after` + 1 predictions or more, with nothing in flight.
    fn wait_predicted(&self, after: u64) -> u64 {
        let deadline = Instant::now() + Duration::from_secs(20);
        loop {
            let v = self.js("return [document.body.dataset.state, Number(document.body.dataset.predictions)]", json!([]));
            let n = v[1].as_u64().unwrap_or(0);
            if n > after && v[0] != "busy" {
                return n;
            }
            assert!(
                Instant::now() < deadline,
                "the page did not finish predicting (state {v}); status: {}; error: {}",
                self.text("#status"),
                self.js("return document.getElementById('error').textContent", json!([]))
            );
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    fn wait_for(&self, what: &str, script: &str) {
        let deadline = Instant::now() + Duration::from_secs(20);
        while self.js(script, json!([])) != json!(true) {
            assert!(Instant::now() < deadline, "timed out waiting for {what}");
            std::thread::sleep(Duration::from_millis(50));
        }
    }
}

impl Drop for Browser {
    fn drop(&mut self) {
        // Ends Chromium before its driver, so that no browser outlives the test.
        let _ = self.http.delete(format!("{}/session/{}", self.url, self.session)).send();
        let _ = self.driver.kill();
        let _ = self.driver.wait();
    }
}

/// Pixels of a PNG screenshot (RGBA8 or RGB8), with its width.
fn decode_png(bytes: &[u8]) -> (Vec<[u8; 3]>, u32) {
    let decoder = png::Decoder::new(std::io::Cursor::new(bytes));
    let mut reader = decoder.read_info().expect("a PNG");
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).expect("PNG frame");
    let channels = info.color_type.samples();
    assert!(info.bit_depth == png::BitDepth::Eight && channels >= 3, "{:?} {:?}", info.color_type, info.bit_depth);
    let px = buf[..info.buffer_size()].chunks(channels).map(|c| [c[0], c[1], c[2]]).collect();
    (px, info.width)
}

fn near(p: [u8; 3], hex: u32, tol: i32) -> bool {
    let want = [(hex >> 16) as u8, (hex >> 8) as u8, hex as u8];
    p.iter().zip(want).all(|(a, b)| (*a as i32 - b as i32).abs() <= tol)
}

fn artifacts() -> PathBuf {
    let dir = common::root().join("target/viewer-test");
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// The last point of an SVG path `M x y L x y …` as the page drew it.
fn points_of(v: &Value) -> [f64; 2] {
    [v[0].as_f64().unwrap(), v[1].as_f64().unwrap()]
}

fn last_point(d: &str) -> [f64; 2] {
    let tail = d.rsplit(['L', 'M']).next().unwrap();
    let mut it = tail.split_whitespace().map(|v| v.parse::<f64>().unwrap());
    [it.next().unwrap(), it.next().unwrap()]
}

/// The tests that need no process boundary: `make check` runs these (`cargo test ... in_process::`).
mod in_process {
    use super::*;

    #[test]
    fn synth_serves_the_scene_pedcast_synth_writes() {
        let server = shared();
        let (status, body, headers) = get(&server.url("/v1/synth?pedestrians=12&vehicles=6&seed=1"));
        assert_eq!(status, 200, "{body}");
        assert_eq!(headers["content-type"], "application/json");
        // examples/typical.json is `pedcast synth --pedestrians 12 --vehicles 6 --seed 1`
        let typical = std::fs::read_to_string(common::root().join("examples/typical.json")).unwrap();
        assert_eq!(body, typical.trim_end());
        assert_schema(&serde_json::from_str(&body).unwrap(), "PredictRequest");

        let query = "pedestrians=3&vehicles=2&seed=5&hz=10&history_s=7.6&t0=50&num_samples=4";
        let out = Command::new(common::bin())
            .args(["synth", "--pedestrians", "3", "--vehicles", "2", "--seed", "5", "--hz", "10", "--history-s", "7.6", "--t0", "50", "--num-samples", "4"])
            .output()
            .unwrap();
        assert!(out.status.success());
        let (status, body, _) = get(&server.url(&format!("/v1/synth?{query}")));
        assert_eq!(status, 200, "{body}");
        assert_eq!(body, String::from_utf8(out.stdout).unwrap().trim_end());
        let scene: Value = serde_json::from_str(&body).unwrap();
        assert_eq!(scene["frames"].as_array().unwrap().len(), 77);
        let (status, forecast, _) = post(&server.url("/v1/predict"), body);
        assert_eq!(status, 200, "{forecast}");
        assert_eq!(forecast["pedestrians"].as_array().unwrap().len(), 3);
    }

    #[test]
    fn synth_refuses_what_the_server_would_refuse_with_the_api_errors() {
        let server = Local::start(&["--max-pedestrians", "5", "--max-vehicles", "4", "--max-frames", "50", "--max-body-bytes", "20000"]);
        let check = |query: &str, want_status: u16, want_code: &str, want_path: &str| {
            let (status, text, _) = get(&server.url(&format!("/v1/synth?{query}")));
            let body: Value = serde_json::from_str(&text).unwrap_or_else(|e| panic!("{query}: not JSON ({e}): {text}"));
            assert_error(status, &body, want_status, want_code);
            if !want_path.is_empty() {
                assert_eq!(body["error"]["details"][0]["path"], want_path, "{query}: {body}");
            }
        };
        // the server's own limits, not the defaults
        check("pedestrians=6", 422, "too_many_pedestrians", "");
        check("pedestrians=5&vehicles=5", 422, "too_many_vehicles", "");
        check("pedestrians=2&vehicles=1&hz=10&history_s=5", 422, "too_many_frames", "frames");
        check("pedestrians=5&vehicles=4&hz=10&history_s=4.8", 422, "parameter_out_of_range", "scene");
        check("pedestrians=2&hz=0", 422, "parameter_out_of_range", "hz");
        check("pedestrians=2&hz=NaN", 422, "parameter_out_of_range", "hz");
        check("pedestrians=2&history_s=1e9", 422, "parameter_out_of_range", "history_s");
        check("pedestrians=2&num_samples=0", 422, "num_samples_out_of_range", "num_samples");
        check("pedestrians=many", 400, "invalid_request", "pedestrians");
        check("seed=-1", 400, "invalid_request", "seed");
        check("colour=red", 400, "invalid_request", "colour");
        let (status, _, _) = get(&server.url("/v1/synth?pedestrians=5&vehicles=4"));
        assert_eq!(status, 200);
    }

    #[test]
    fn the_page_is_self_contained() {
        let server = shared();
        let (status, page, headers) = get(&server.url("/"));
        assert_eq!(status, 200);
        assert_eq!(headers["content-type"], "text/html; charset=utf-8");
        let csp = headers["content-security-policy"].to_str().unwrap();
        assert!(csp.starts_with("default-src 'none'") && csp.contains("connect-src 'self'"), "{csp}");
        // The only absolute URL is the SVG namespace, which is a name, not a fetch.
        assert_eq!(page.matches("://").count(), page.matches("http://www.w3.org/2000/svg").count());
        assert!(page.contains("\"crowded\":{\"num_samples\""));
    }

    #[test]
    fn the_viewer_predicts_and_draws_scenes_in_chromium() {
        let server = shared();
        let browser = Browser::start();
        let started = Instant::now();
        browser.goto(&server.url("/"));

        // The page opens on examples/typical.json and predicts it with the default model.
        let mut n = browser.wait_predicted(0);
        let models: Value = serde_json::from_str(&get(&server.url("/v1/models")).1).unwrap();
        let names: Vec<&str> = models["models"].as_array().unwrap().iter().map(|m| m["name"].as_str().unwrap()).collect();
        let options = browser.js("return [...document.querySelectorAll('#model-a option')].map(o => o.value)", json!([]));
        assert_eq!(options, json!(names));
        assert_eq!(browser.js("return document.getElementById('model-a').value", json!([])), models["default"]);
        let description =
            models["models"].as_array().unwrap().iter().find(|m| m["name"] == models["default"]).unwrap()["description"].as_str().unwrap().to_string();
        assert!(browser.text("#model-a-desc").contains(&description));
        let typical = std::fs::read_to_string(common::root().join("examples/typical.json")).unwrap();
        let (_, want, _) = post(&server.url("/v1/predict"), typical.clone());
        let peds = want["pedestrians"].as_array().unwrap();
        assert_eq!(browser.count("#layer-samples path.sample"), peds.len() * 20);
        assert_eq!(browser.count("#layer-means path.mean"), peds.len());
        assert_eq!(browser.count("#layer-vehicles .veh-box"), 6);
        assert_eq!(browser.count("#layer-agents circle.ped"), 12);
        // what is drawn is what the API answered: the mean of the first pedestrian ends where the API says
        let d = browser.js("return document.querySelector('#layer-means path.mean').getAttribute('d')", json!([]));
        let end = last_point(d.as_str().unwrap());
        let api_end = &peds[0]["mean"][11];
        assert!((end[0] - api_end[0].as_f64().unwrap()).abs() < 1e-9 && (end[1] - api_end[1].as_f64().unwrap()).abs() < 1e-9, "{end:?} vs {api_end}");
        let px_per_m = || {
            let b = browser.js("const b = document.getElementById('scalebar').dataset; return [Number(b.metres), Number(b.pixels)]", json!([]));
            let (m, px) = (b[0].as_f64().unwrap(), b[1].as_f64().unwrap());
            assert!(m > 0.0 && px > 20.0, "{b}");
            px / m
        };
        // Equal axes, y up, and the scale bar says the scale.
        let v = browser.view();
        assert!(v[0] > 0.0 && (v[0] + v[1]).abs() < 1e-9, "{v:?}");
        assert!((px_per_m() - v[0]).abs() < 1e-6 * v[0], "{} vs {v:?}", px_per_m());
        // Zoom with the wheel, pan by dragging, fit again with the button.
        let view = browser.find("#view");
        browser.actions(json!({"type": "wheel", "id": "wheel", "actions": [{"type": "scroll", "origin": { ELEMENT: view }, "x": 0, "y": 0, "deltaX": 0, "deltaY": -300, "duration": 0}]}));
        let zoomed = browser.view();
        assert!(zoomed[0] > 1.2 * v[0], "{zoomed:?} vs {v:?}");
        assert!((px_per_m() - zoomed[0]).abs() < 1e-6 * zoomed[0]);
        browser.actions(json!({"type": "pointer", "id": "mouse", "parameters": {"pointerType": "mouse"}, "actions": [
            {"type": "pointerMove", "origin": { ELEMENT: view }, "x": 0, "y": 0, "duration": 0},
            {"type": "pointerDown", "button": 0},
            {"type": "pointerMove", "origin": "pointer", "x": 120, "y": 40, "duration": 100},
            {"type": "pointerUp", "button": 0}]}));
        let panned = browser.view();
        assert!((panned[2] - zoomed[2] - 120.0).abs() < 2.0 && (panned[3] - zoomed[3] - 40.0).abs() < 2.0, "{panned:?} vs {zoomed:?}");
        browser.click("#fit");
        assert!((browser.view()[0] - v[0]).abs() < 1e-6 * v[0]);

        // From here on every prediction is the click's own.
        browser.click("#auto");
        browser.click("#example option[value='typical-10hz']");
        browser.type_into("#num-samples", "5");
        browser.click("#predict");
        n = browser.wait_predicted(n);
        assert_eq!(browser.count("#layer-samples path.sample"), 12 * 5);

        // A synthetic recording of 7.6 s: the page sends the first 2.8 s and draws the rest as the true future;
        // two models overlaid.
        browser.click("#synth");
        browser.wait_for("the synthetic scene", "return document.getElementById('scene-info').textContent.includes('over 7.6 s')");
        browser.click("#model-b option[value='linear']");
        browser.click("#predict");
        n = browser.wait_predicted(n);
        assert!(browser.text("#status").contains("t0 995.2"), "{}", browser.text("#status"));
        assert_eq!(browser.count("#layer-samples path.sample.m-a"), 12 * 20);
        assert_eq!(browser.count("#layer-samples path.sample.m-b[data-model='linear']"), 12 * 20);
        assert_eq!(browser.count("#layer-truth path.truth"), 12);
        assert_eq!(browser.count("#results td.ade"), 2);
        let (_, synth, _) = get(&server.url("/v1/synth?pedestrians=12&vehicles=6&seed=1&hz=2.5&history_s=7.6"));
        let mut sent: Value = serde_json::from_str(&synth).unwrap();
        sent["frames"].as_array_mut().unwrap().truncate(8);
        let (_, api, _) = post(&server.url("/v1/predict"), sent.to_string());
        assert_eq!(api["t0"], json!(995.2));

        // Hovering a pedestrian highlights its samples of both models, and only those.
        browser.hover("#layer-agents circle.ped[data-ped='3']");
        assert_eq!(browser.count("#layer-samples path.sample.hl"), 2 * 20);
        assert_eq!(browser.count("#layer-samples path.sample.hl[data-ped='3']"), 2 * 20);
        assert!(browser.text("#tooltip").contains("ped-3"), "{}", browser.text("#tooltip"));
        std::fs::write(artifacts().join("viewer-hover.png"), browser.screenshot()).unwrap();
        browser.hover("#toolbar");
        assert_eq!(browser.count("#layer-samples path.sample.hl"), 0);

        // The horizon slider cuts every sample at its step (t0 point + k steps).
        browser.js("const h = document.getElementById('horizon'); h.value = 3; h.dispatchEvent(new Event('input'))", json!([]));
        let d = browser.js("return document.querySelector('#layer-samples path.sample').getAttribute('d')", json!([]));
        assert_eq!(d.as_str().unwrap().matches('L').count(), 3, "{d}");
        browser.js("const h = document.getElementById('horizon'); h.value = 12; h.dispatchEvent(new Event('input'))", json!([]));
        // Play animates the horizon from t0 on, a step per 0.4 s; vehicles of the recording move along.
        browser.click("#play");
        browser.wait_for("the animation", "return ['2', '3'].includes(document.getElementById('horizon').value)");
        assert!(browser.count("#layer-vehicles .veh-ghost") > 0);
        browser.click("#play");
        let k = browser.js("return Number(document.getElementById('horizon').value)", json!([])).as_u64().unwrap();
        let d = browser.js("return document.querySelector('#layer-means path.mean').getAttribute('d')", json!([]));
        assert_eq!(d.as_str().unwrap().matches('L').count() as u64, k, "{d}");
        browser.js("const h = document.getElementById('horizon'); h.value = 12; h.dispatchEvent(new Event('input'))", json!([]));

        // The screenshot shows the scene, with both models' colours in it.
        browser.js("document.getElementById('panel').scrollTop = 0", json!([]));
        let png = browser.screenshot();
        let shot = artifacts().join("viewer.png");
        std::fs::write(&shot, &png).unwrap();
        if let Some(copy) = std::env::var_os("PEDCAST_VIEWER_SCREENSHOT") {
            std::fs::write(Path::new(&copy), &png).unwrap();
        }
        let (px, width) = decode_png(&png);
        assert!(width >= 1000, "{width}");
        let mut colours: Vec<[u8; 3]> = px.clone();
        colours.sort();
        colours.dedup();
        assert!(colours.len() > 200, "{} colours: blank? {}", colours.len(), shot.display());
        let blue = px.iter().filter(|p| near(**p, 0x1c64c8, 40)).count();
        let orange = px.iter().filter(|p| near(**p, 0xe8590c, 40)).count();
        assert!(blue > 200 && orange > 200, "model colours: {blue} blue, {orange} orange pixels in {}", shot.display());

        // The crowded example: 150 pedestrians, 40 vehicles, 2 models.
        browser.click("#example option[value='crowded']");
        let drawing = Instant::now();
        browser.click("#predict");
        n = browser.wait_predicted(n);
        eprintln!("crowded scene, 2 models: predicted and drawn in {:?}; the page says: {}", drawing.elapsed(), browser.text("#status"));
        let crowded: Value = serde_json::from_str(&std::fs::read_to_string(common::root().join("examples/crowded.json")).unwrap()).unwrap();
        let (_, want, _) = post(&server.url("/v1/predict"), crowded.to_string());
        assert_eq!(browser.count("#layer-samples path.sample"), 2 * 20 * want["pedestrians"].as_array().unwrap().len());
        assert_eq!(browser.count("#skipped li"), want["skipped"].as_array().unwrap().len());
        std::fs::write(artifacts().join("viewer-crowded.png"), browser.screenshot()).unwrap();

        // A synthetic scene the server's limits refuse: the error beside the synth form's input.
        browser.type_into("#synth-pedestrians", "100000");
        browser.click("#synth");
        browser.wait_for("the synth error", "return document.getElementById('error').dataset.code === 'too_many_pedestrians'");
        assert_eq!(browser.js("return document.getElementById('synth-pedestrians').classList.contains('offending')", json!([])), true);
        assert_eq!(browser.js("return document.getElementById('error').closest('fieldset, section').id", json!([])), "scene-section");
        browser.type_into("#synth-pedestrians", "12");

        // A scene with a coordinate out of range, uploaded as a file: the API's message and path, beside the input,
        // and the offending value selected in the text.
        let mut bad: Value = serde_json::from_str(&typical).unwrap();
        bad["frames"][3]["agents"][2]["x"] = json!(250000.0);
        let file = artifacts().join("bad-scene.json");
        std::fs::write(&file, bad.to_string()).unwrap();
        let input = browser.find("#file");
        browser.post(&format!("/element/{input}/value"), json!({ "text": file.to_str().unwrap() }));
        browser.wait_for("the uploaded scene", "return document.getElementById('status').textContent.includes('bad-scene.json')");
        browser.click("#predict");
        n = browser.wait_predicted(n);
        let (status, api_err, _) = post(&server.url("/v1/predict"), bad.to_string());
        assert_eq!(status, 422);
        let error_text = browser.text("#error");
        assert!(error_text.contains(api_err["error"]["message"].as_str().unwrap()), "{error_text} vs {api_err}");
        assert!(error_text.contains("frames[3].agents[2].x") && error_text.contains("coordinate_out_of_range"), "{error_text}");
        assert_eq!(browser.js("return document.getElementById('error').closest('section').id", json!([])), "scene-section");
        assert_eq!(browser.js("return document.getElementById('scene-text').dataset.selected", json!([])), "250000");
        assert_eq!(browser.js("return document.body.dataset.state", json!([])), "error");
        assert_eq!(browser.count("#layer-samples path.sample"), 0);
        assert_eq!(browser.count("#layer-marks circle.error-mark"), 1);
        std::fs::write(artifacts().join("viewer-error.png"), browser.screenshot()).unwrap();

        // Text that is not JSON goes to the server as it is; its syntax error is shown.
        browser.type_into("#scene-text", "{\"frames\": [");
        browser.click("#predict");
        n = browser.wait_predicted(n);
        assert_eq!(browser.js("return document.getElementById('error').dataset.code", json!([])), "malformed_json");

        // Pasted text; agents the API skips are listed with their reason and marked on the map.
        let small = json!({"frames": [
            {"t": 0.0, "agents": [{"id": "a", "type": "pedestrian", "x": 0.0, "y": 0.0}, {"id": 9, "type": "vehicle", "x": -20.0, "y": 3.0}, {"id": "c", "type": "cyclist", "x": 5.0, "y": -5.0}]},
            {"t": 1.4, "agents": [{"id": "a", "type": "pedestrian", "x": 1.8, "y": 0.1}, {"id": 9, "type": "vehicle", "x": -6.0, "y": 3.0}, {"id": "c", "type": "cyclist", "x": 7.0, "y": -5.0}]},
            {"t": 2.8, "agents": [{"id": "a", "type": "pedestrian", "x": 3.6, "y": 0.2}, {"id": 9, "type": "vehicle", "x": 8.0, "y": 3.0}, {"id": "c", "type": "cyclist", "x": 9.0, "y": -5.0}]}]});
        browser.type_into("#scene-text", &small.to_string());
        browser.click("#predict");
        n = browser.wait_predicted(n);
        assert_eq!(browser.count("#skipped li[data-reason='unsupported_type']"), 1);
        assert!(browser.text("#skipped").contains("c (cyclist)"), "{}", browser.text("#skipped"));
        assert_eq!(browser.count("#layer-agents .skipped-mark"), 1);
        assert_eq!(browser.count("#layer-samples path.sample"), 2 * 20);

        // A file dropped on the page is loaded like an upload.
        browser.js(
            "const dt = new DataTransfer(); dt.items.add(new File([arguments[0]], 'dropped.json', {type: 'application/json'}));
             document.getElementById('stage').dispatchEvent(new DragEvent('drop', {dataTransfer: dt, bubbles: true, cancelable: true}))",
            json!([typical]),
        );
        browser.wait_for("the dropped scene", "return document.getElementById('status').textContent.includes('dropped.json')");
        browser.click("#predict");
        n = browser.wait_predicted(n);
        assert_eq!(browser.count("#layer-samples path.sample"), 2 * 12 * 20);

        // Seeds are u64: the page sends the digits as typed, beyond JavaScript's 2^53.
        browser.click("#model-b option[value='']");
        browser.type_into("#seed", "18446744073709551615");
        browser.click("#predict");
        n = browser.wait_predicted(n);
        assert!(browser.text("#status").contains("seed 18446744073709551615"), "{}", browser.text("#status"));
        let mut seeded: Value = serde_json::from_str(&typical).unwrap();
        seeded["seed"] = json!(u64::MAX);
        let (_, want, _) = post(&server.url("/v1/predict"), seeded.to_string());
        let d = browser.js("return document.querySelector('#layer-means path.mean').getAttribute('d')", json!([]));
        let end = last_point(d.as_str().unwrap());
        assert!((end[0] - want["pedestrians"][0]["mean"][11][0].as_f64().unwrap()).abs() < 1e-9, "{end:?} vs {}", want["pedestrians"][0]["mean"][11]);
        assert_eq!(browser.count("#layer-samples path.sample"), 12 * 20);

        // An error in a control is shown beside that control.
        browser.click("#example option[value='typical']");
        browser.type_into("#num-samples", "500");
        browser.click("#predict");
        browser.wait_predicted(n);
        assert_eq!(browser.js("return document.getElementById('error').dataset.code", json!([])), "num_samples_out_of_range");
        assert_eq!(browser.js("return document.getElementById('num-samples').classList.contains('offending')", json!([])), true);
        assert!(browser.text("#error").contains("num_samples"));
        assert_eq!(
            browser.js("return document.getElementById('error').previousElementSibling.contains(document.getElementById('num-samples'))", json!([])),
            true
        );

        assert_eq!(browser.js("return document.body.dataset.bugs || '0'", json!([])), "0", "script errors in the page");
        eprintln!("the browser steps took {:?}", started.elapsed());
        // About 15 s on an idle machine; the bound keeps a hang from running for the 20 s of every wait in turn.
        assert!(started.elapsed() < Duration::from_secs(90), "took {:?}", started.elapsed());
    }

    #[test]
    fn the_viewer_draws_modes_and_ellipses_as_the_api_answers_them() {
        let server = shared();
        let browser = Browser::start();
        browser.goto(&server.url("/"));
        let n = browser.wait_predicted(0);
        // The API's own answer to what the page sent (the page's request body, from the page).
        let body = browser.js("return requestBody(document.getElementById('model-a').value, document.getElementById('seed').value.trim())", json!([]));
        let (status, want, _) = post(&server.url("/v1/predict"), body.as_str().unwrap().to_string());
        assert_eq!(status, 200, "{want}");
        let peds = want["pedestrians"].as_array().unwrap();
        let modes: Vec<&Value> = peds.iter().flat_map(|p| p["modes"].as_array().unwrap()).collect();
        assert!(modes.len() > peds.len(), "the default model has pedestrians with several modes: {} for {}", modes.len(), peds.len());
        let drawn = browser.js(
            "return [...document.querySelectorAll('#layer-modes path.mode')].map(e => [Number(e.dataset.probability), Number(e.getAttribute('stroke-width')), e.getAttribute('d')])",
            json!([]),
        );
        let labels = browser.js("return [...document.querySelectorAll('#layer-modes text.mode-label')].map(e => e.textContent)", json!([]));
        assert_eq!((drawn.as_array().unwrap().len(), labels.as_array().unwrap().len()), (modes.len(), modes.len()));
        for (i, m) in modes.iter().enumerate() {
            let probability = m["probability"].as_f64().unwrap();
            assert_eq!(drawn[i][0].as_f64().unwrap(), probability);
            assert!((drawn[i][1].as_f64().unwrap() - (1.5 + 5.0 * probability)).abs() < 1e-9, "wider the likelier: {}", drawn[i]);
            assert_eq!(labels[i], json!(format!("{}%", (probability * 100.0).round() as i64)));
            let end = last_point(drawn[i][2].as_str().unwrap());
            let want_end = &m["trajectory"][11];
            assert!((end[0] - want_end[0].as_f64().unwrap()).abs() < 1e-9 && (end[1] - want_end[1].as_f64().unwrap()).abs() < 1e-9, "{end:?} vs {want_end}");
        }
        // The 90% ellipses at the horizon slider's step: the last one, then step 3.
        let ellipse = |k: usize| {
            assert_eq!(browser.count("#layer-ellipses ellipse"), peds.len());
            let e = browser.js(
                "const e = document.querySelector('#layer-ellipses ellipse'); return ['cx', 'cy', 'rx', 'ry'].map(a => Number(e.getAttribute(a)))",
                json!([]),
            );
            let g = &peds[0]["gaussian"][k - 1];
            let want = [&g["mean"][0], &g["mean"][1], &g["ellipse_90"]["semi_major"], &g["ellipse_90"]["semi_minor"]];
            for (a, b) in e.as_array().unwrap().iter().zip(want) {
                assert!((a.as_f64().unwrap() - b.as_f64().unwrap()).abs() < 1e-9, "step {k}: {e} vs {want:?}");
            }
        };
        ellipse(12);
        browser.js("const h = document.getElementById('horizon'); h.value = 3; h.dispatchEvent(new Event('input'))", json!([]));
        ellipse(3);
        std::fs::write(artifacts().join("viewer-modes.png"), browser.screenshot()).unwrap();
        // Unticked: the page asks for no modes and draws none.
        browser.set_checkbox("#show-modes", false);
        browser.wait_predicted(n);
        assert_eq!((browser.count("#layer-modes path.mode"), browser.count("#layer-ellipses ellipse")), (0, 0));
        // (the conflicts the page lists by default are asked for beside)
        assert_eq!(browser.js("return JSON.parse(requestBody('linear', '1')).output", json!([])), json!({"conflicts": {}}));
    }

    /// A plan pasted and a plan drawn (issue 27): the page sends them, lists each pedestrian–vehicle conflict the
    /// API answers, likeliest first, and rings the pedestrians at risk.
    #[test]
    fn the_viewer_takes_drawn_and_pasted_plans_and_lists_the_apis_conflicts() {
        let server = shared();
        let browser = Browser::start();
        browser.goto(&server.url("/"));
        let mut n = browser.wait_predicted(0);
        // Pasted: a car along the first pedestrian's mean.
        browser.js(
            "const t = document.getElementById('plans-text'); \
             t.value = JSON.stringify([{id: 'ego', path: state.results[0].forecast.pedestrians[0].mean}]); t.dispatchEvent(new Event('input'))",
            json!([]),
        );
        n = browser.wait_predicted(n);
        assert_eq!(browser.text("#plans-info"), "1 plan");
        assert_eq!(browser.count("#layer-plans path.plan"), 1);
        let check = |browser: &Browser| {
            let body = browser.js("return requestBody(document.getElementById('model-a').value, document.getElementById('seed').value.trim())", json!([]));
            let (status, want, _) = post(&server.url("/v1/predict"), body.as_str().unwrap().to_string());
            assert_eq!(status, 200, "{want}");
            let mut expected: Vec<(String, f64)> = Vec::new();
            let mut at_risk = 0;
            for p in want["pedestrians"].as_array().unwrap() {
                let hits: Vec<&Value> = p["conflicts"].as_array().unwrap().iter().filter(|c| c["sample_share"].as_f64().unwrap() > 0.0).collect();
                at_risk += !hits.is_empty() as usize;
                expected.extend(hits.iter().map(|c| (c["vehicle"].as_str().unwrap().to_string(), c["probability"].as_f64().unwrap())));
            }
            expected.sort_by(|a, b| b.1.total_cmp(&a.1));
            let rows = browser
                .js("return [...document.querySelectorAll('#conflicts tr[data-ped]')].map(r => [r.dataset.vehicle, Number(r.dataset.probability)])", json!([]));
            let mut listed: Vec<(String, f64)> =
                rows.as_array().unwrap().iter().map(|r| (r[0].as_str().unwrap().to_string(), r[1].as_f64().unwrap())).collect();
            assert!(listed.windows(2).all(|w| w[0].1 >= w[1].1), "likeliest first: {listed:?}");
            listed.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
            expected.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
            assert_eq!(listed, expected);
            assert_eq!(browser.count("#layer-conflicts circle.conflict-ring"), at_risk);
            want
        };
        let want = check(&browser);
        let ego = &want["pedestrians"][0]["conflicts"].as_array().unwrap().iter().find(|c| c["vehicle"] == "ego").unwrap()["probability"];
        assert!(ego.as_f64().unwrap() > 0.5, "a car along the pedestrian's mean meets most of its samples: {ego}");
        // Drawn: two clicks on the drawing, then Done: a plan of 12 positions from 1/12 of the way to the second.
        let view = browser.find("#view");
        browser.type_into("#plan-id", "drawn");
        browser.click("#draw-plan");
        browser.actions(json!({"type": "pointer", "id": "mouse", "parameters": {"pointerType": "mouse"}, "actions": [
            {"type": "pointerMove", "origin": { ELEMENT: view }, "x": -120, "y": 0, "duration": 0},
            {"type": "pointerDown", "button": 0}, {"type": "pointerUp", "button": 0},
            {"type": "pointerMove", "origin": { ELEMENT: view }, "x": 120, "y": 0, "duration": 0},
            {"type": "pointerDown", "button": 0}, {"type": "pointerUp", "button": 0}]}));
        assert_eq!(browser.text("#draw-plan"), "Done (2)");
        browser.click("#draw-plan");
        n = browser.wait_predicted(n);
        let plans = browser.js("return state.plans", json!([]));
        assert_eq!(plans.as_array().unwrap().iter().map(|p| p["id"].as_str().unwrap()).collect::<Vec<_>>(), ["ego", "drawn"]);
        let path = plans[1]["path"].as_array().unwrap();
        assert_eq!(path.len(), 12);
        let (first, last) = (points_of(&path[0]), points_of(&path[11]));
        // evenly spaced along a horizontal line 240 px long
        let step = (last[0] - first[0]) / 11.0;
        assert!(step > 0.0 && (first[1] - last[1]).abs() < 1e-2, "{path:?}");
        for (k, p) in path.iter().enumerate() {
            let p = points_of(p);
            assert!((p[0] - (first[0] + step * k as f64)).abs() < 2e-3 && (p[1] - first[1]).abs() < 1e-2, "{k}: {p:?}");
        }
        check(&browser);
        std::fs::write(artifacts().join("viewer-conflicts.png"), browser.screenshot()).unwrap();
        // Cleared and unticked: no plans, no conflicts asked.
        browser.click("#clear-plans");
        browser.set_checkbox("#show-conflicts", false);
        browser.wait_predicted(n);
        assert_eq!((browser.count("#layer-plans path.plan"), browser.count("#conflicts tr[data-ped]")), (0, 0));
        let body = browser.js("return JSON.parse(requestBody('linear', '1'))", json!([]));
        assert!(body.get("plans").is_none() && body["output"].get("conflicts").is_none(), "{}", body["output"]);
        assert_eq!(browser.js("return Number(document.body.dataset.bugs || 0)", json!([])), json!(0));
    }

    /// Alternatives (issue 43): pasted, the page sends them, draws each path, and its selector shows each path's
    /// forecast and conflicts as the API answers them, from the model that reads plans.
    #[test]
    fn the_viewer_asks_alternatives_and_shows_each_paths_forecast_and_conflicts() {
        let server = common::shared_shipped();
        let browser = Browser::start();
        browser.goto(&server.url("/"));
        let mut n = browser.wait_predicted(0);
        browser.js("const s = document.getElementById('model-a'); s.value = 'si-pvi-conv-vel-latent-plan'; s.dispatchEvent(new Event('change'))", json!([]));
        n = browser.wait_predicted(n);
        // Two paths of the planner's car: along the first pedestrian's mean, and 30 m aside.
        browser.js(
            "const mean = state.results[0].forecast.pedestrians[0].mean; \
             const t = document.getElementById('alternatives-text'); \
             t.value = JSON.stringify({vehicle: 'ego', paths: [mean, mean.map(([x, y]) => [x, y + 30])]}); t.dispatchEvent(new Event('input'))",
            json!([]),
        );
        n = browser.wait_predicted(n);
        assert_eq!(browser.count("#alternative option"), 3);
        assert_eq!(browser.count("#layer-plans path.alternative"), 2);
        assert_eq!(browser.text("#alternatives-info"), "2 alternatives");
        let body = browser.js("return requestBody(document.getElementById('model-a').value, document.getElementById('seed').value.trim())", json!([]));
        let (status, want, _) = post(&server.url("/v1/predict"), body.as_str().unwrap().to_string());
        assert_eq!(status, 200, "{want}");
        let listed = |browser: &Browser| {
            let rows = browser.js(
                "return [...document.querySelectorAll('#conflicts tr[data-ped]')].filter(r => r.dataset.vehicle === 'ego').map(r => Number(r.dataset.probability)).sort((a, b) => a - b)",
                json!([]),
            );
            rows.as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect::<Vec<f64>>()
        };
        let ego = |pedestrians: &Value| {
            let mut p: Vec<f64> = pedestrians
                .as_array()
                .unwrap()
                .iter()
                .flat_map(|p| {
                    p["conflicts"]
                        .as_array()
                        .unwrap()
                        .iter()
                        .filter(|c| c["vehicle"] == "ego" && c["sample_share"].as_f64() > Some(0.0))
                        .map(|c| c["probability"].as_f64().unwrap())
                })
                .collect();
            p.sort_by(f64::total_cmp);
            p
        };
        for k in [0usize, 1] {
            browser.js(&format!("const s = document.getElementById('alternative'); s.value = '{k}'; s.dispatchEvent(new Event('change'))"), json!([]));
            assert_eq!(listed(&browser), ego(&want["alternatives"][k]["pedestrians"]), "path {k}");
            let drawn = browser.js("return state.results[0].forecast.pedestrians[0].samples", json!([]));
            assert_eq!(drawn, want["alternatives"][k]["pedestrians"][0]["samples"], "path {k}'s samples are drawn");
            assert_eq!(
                browser.js("return document.querySelector('#layer-plans path.alternative.chosen').dataset.alternative", json!([])),
                json!(k.to_string())
            );
        }
        assert!(
            ego(&want["alternatives"][0]["pedestrians"]).len() > ego(&want["alternatives"][1]["pedestrians"]).len(),
            "the path along a pedestrian meets it"
        );
        browser.js("const s = document.getElementById('alternative'); s.value = '0'; s.dispatchEvent(new Event('change'))", json!([]));
        std::fs::write(artifacts().join("viewer-alternatives.png"), browser.screenshot()).unwrap();
        // Cleared: none asked, the selector back to the plans as given.
        browser.js("const t = document.getElementById('alternatives-text'); t.value = ''; t.dispatchEvent(new Event('input'))", json!([]));
        browser.wait_predicted(n);
        assert_eq!((browser.count("#alternative option"), browser.count("#layer-plans path.alternative")), (1, 0));
        assert!(browser.js("return JSON.parse(requestBody('linear', '1'))", json!([])).get("alternatives").is_none());
        assert_eq!(browser.js("return Number(document.body.dataset.bugs || 0)", json!([])), json!(0));
    }

    #[test]
    fn behind_api_keys_the_page_takes_a_key_for_its_calls_and_keeps_it_for_the_tab() {
        let dir = tempfile::tempdir().unwrap();
        let keys = dir.path().join("keys");
        std::fs::write(&keys, "viewer-key-1\n").unwrap();
        let server = Local::start(&["--api-keys-file", keys.to_str().unwrap()]);
        let browser = Browser::start();
        browser.goto(&server.url("/"));
        // The page is served; its own calls are refused until it has a key.
        browser.wait_for("the refusal", "return document.getElementById('error').textContent.includes('401')");
        assert_eq!(browser.count("#model-a option"), 0);
        browser.type_into("#api-key", "viewer-key-1");
        browser.js("document.getElementById('api-key').dispatchEvent(new Event('change'))", json!([]));
        browser.wait_predicted(0);
        assert!(browser.count("#layer-samples path.sample") > 0);
        // Kept for the tab: a reload predicts at once, with the key in its field.
        browser.goto(&server.url("/"));
        browser.wait_predicted(0);
        assert_eq!(browser.js("return document.getElementById('api-key').value", json!([])), json!("viewer-key-1"));
    }
}
