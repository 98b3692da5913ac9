//! Test support: the real `pedcast` binary on an ephemeral port, with the real models and ONNX Runtime.
#![allow(dead_code)]

pub mod attack;

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use serde_json::Value;
use sha2::Digest;

pub fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

pub fn bin() -> &'static str {
    env!("CARGO_BIN_EXE_pedcast")
}

/// The ONNX Runtime library the tests use; `make test` installs it (scripts/fetch-ort.sh).
pub fn ort_lib() -> PathBuf {
    let p = std::env::var_os("ORT_DYLIB_PATH").map(PathBuf::from).unwrap_or_else(|| root().join(pedcast::engine::onnx::DEFAULT_ORT_LIB));
    assert!(p.is_file(), "ONNX Runtime missing at {}: run scripts/fetch-ort.sh (make test does)", p.display());
    p
}

/// Every shipped model on the tests' ONNX Runtime, one session each, with a parallel session of
/// `parallel_threads` (1: none).
pub fn load_shipped(parallel_threads: usize) -> pedcast::engine::registry::Registry {
    load_models(&root().join("models"), parallel_threads)
}

/// `load_shipped` from the models folder `dir`.
pub fn load_models(dir: &Path, parallel_threads: usize) -> pedcast::engine::registry::Registry {
    let opts = pedcast::engine::models::RuntimeOptions {
        models_dir: dir.to_path_buf(),
        ort_lib: Some(ort_lib()),
        pool_size: 1,
        parallel_threads,
        default_model: None,
        default_joint_model: None,
        crowd_model: None,
        crowd_above: pedcast::engine::registry::CROWD_ABOVE_PEDESTRIANS,
        skip_invalid_models: false,
    };
    pedcast::engine::models::load(&opts).unwrap_or_else(|e| panic!("the models of {} load: {e}", dir.display()))
}

/// Names of the shipped models: every models/*.onnx.
pub fn shipped_models() -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(root().join("models"))
        .expect("models/ exists")
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_file() && p.extension().is_some_and(|e| e == "onnx"))
        .filter_map(|p| p.file_stem().and_then(|s| s.to_str()).map(str::to_string))
        .collect();
    names.sort();
    assert!(!names.is_empty(), "no models/*.onnx");
    names
}

/// The shipped models most test servers serve (`Server::start`, `Local::start`): the default and the joint default,
/// the baselines and the neighbourhood model the tests name, and none of the recurrent ones. ONNX Runtime takes
/// about 0.4 ms a node to initialise a session, and the models left out (the LSTMs' unrolled graphs have 1,000 to
/// 2,000 nodes) take 3.1 s of the 3.9 s one session of every shipped model takes here (a test server builds one a
/// model, `serve_flags`), and the tests start servers in some 130 places (docs/development.md, "Tests"). Tests about every model, or about a recurrent
/// one, serve all of models/ (`Server::start_shipped`, `Local::start_shipped`).
pub const TEST_MODELS: &[&str] = &[
    "conv",
    "linear",
    "si-pvi-conv",
    "si-pvi-conv-vel",
    "si-pvi-conv-vel-joint",
    "si-pvi-conv-vel-latent",
    "si-pvi-conv-vel-latent-k8",
    "social-iwstcnn",
    "social-stgcnn",
];

/// A folder of links to `TEST_MODELS`, models/batching.json and models/checks.json, made once (target/tmp, under a name of its contents).
pub fn test_models() -> &'static Path {
    static DIR: std::sync::OnceLock<PathBuf> = std::sync::OnceLock::new();
    DIR.get_or_init(|| {
        let models = root().join("models");
        let files: Vec<String> = TEST_MODELS.iter().map(|m| format!("{m}.onnx")).chain(["batching.json".to_string(), "checks.json".to_string()]).collect();
        let digest: String = sha2::Sha256::digest(files.join(",")).iter().take(8).map(|b| format!("{b:02x}")).collect();
        let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("test-models-{digest}"));
        if files.iter().all(|f| dir.join(f).is_file()) {
            return dir;
        }
        // Made aside and renamed into place, so that test processes side by side never see half a folder.
        let aside = dir.with_extension(std::process::id().to_string());
        std::fs::create_dir_all(&aside).expect("make the test models' folder");
        for f in &files {
            std::os::unix::fs::symlink(models.join(f), aside.join(f)).unwrap_or_else(|e| panic!("link models/{f}: {e}"));
        }
        if std::fs::rename(&aside, &dir).is_err() {
            let _ = std::fs::remove_dir_all(&aside);
        }
        assert!(files.iter().all(|f| dir.join(f).is_file()), "{} lacks some of {files:?}", dir.display());
        dir
    })
}

/// The flags of a test server: `extra`, with `--pool-size 1` unless `extra` names a pool size. One ONNX Runtime
/// session a model instead of one a core: the sessions are most of a start's CPU (0.8 s against 1.8 s for
/// `TEST_MODELS`, 3.1 s against 6.2 s for every shipped model, on the 2-core machine), and the tests start servers in
/// some 130 places. A test about inferences running side by side names its `--pool-size`.
pub fn serve_flags<'a>(extra: &[&'a str]) -> Vec<&'a str> {
    let named = extra.iter().any(|f| *f == "--pool-size" || f.starts_with("--pool-size="));
    let pool: &[&str] = if named { &[] } else { &["--pool-size", "1"] };
    pool.iter().copied().chain(extra.iter().copied()).collect()
}

pub struct Server {
    child: Child,
    pub base: String,
    /// `http://127.0.0.1:PORT` of the gRPC listener (tests/grpc*.rs).
    pub grpc: String,
    pub logs: mpsc::Receiver<String>,
}

impl Server {
    /// `pedcast serve` on 127.0.0.1:0 with `TEST_MODELS` and the given extra flags; returns once it listens.
    pub fn start(extra: &[&str]) -> Server {
        Self::start_with_models(test_models(), extra)
    }

    /// `start` with every shipped model (models/).
    pub fn start_shipped(extra: &[&str]) -> Server {
        Self::start_with_models(&root().join("models"), extra)
    }

    pub fn start_with_models(models: &Path, extra: &[&str]) -> Server {
        Self::spawn("127.0.0.1:0", models, extra, &[])
    }

    /// `start` with these environment variables set for the server.
    pub fn start_with_env(extra: &[&str], envs: &[(&str, &str)]) -> Server {
        Self::spawn("127.0.0.1:0", test_models(), extra, envs)
    }

    /// `pedcast serve` with its gRPC listener on `grpc_addr` (host:port, or 127.0.0.1:0), REST on 127.0.0.1:0;
    /// returns once it listens, which is once its models are loaded.
    fn spawn(grpc_addr: &str, models: &Path, extra: &[&str], envs: &[(&str, &str)]) -> Server {
        Self::try_spawn(grpc_addr, models, extra, envs).unwrap_or_else(|log| panic!("pedcast did not start listening:\n{log}"))
    }

    /// `spawn`, or the server's log lines if it exited (or did not listen within 120 s) instead.
    fn try_spawn(grpc_addr: &str, models: &Path, extra: &[&str], envs: &[(&str, &str)]) -> Result<Server, String> {
        let mut child = Command::new(bin())
            .envs(envs.iter().copied())
            .arg("serve")
            .args(["--http-addr", "127.0.0.1:0", "--grpc-addr", grpc_addr, "--models-dir"])
            .arg(models)
            .arg("--ort-lib")
            .arg(ort_lib())
            .args(serve_flags(extra))
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .expect("spawn pedcast");
        let stderr = child.stderr.take().expect("piped");
        let (addr_tx, addr_rx) = mpsc::channel();
        let (grpc_tx, grpc_rx) = mpsc::channel();
        let (log_tx, logs) = mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                let url_after = |marker: &str| {
                    line.find(marker).map(|i| line[i + "listening on ".len()..].chars().take_while(|c| !c.is_whitespace() && *c != '"').collect::<String>())
                };
                // grpc://host:port or, with TLS, grpcs://host:port, as the URL a client dials.
                if let Some(url) = url_after("listening on grpc") {
                    let _ = grpc_tx.send(url.replacen("grpcs://", "https://", 1).replacen("grpc://", "http://", 1));
                }
                if let Some(url) = url_after("listening on http") {
                    let _ = addr_tx.send(url);
                }
                let _ = log_tx.send(line);
            }
        });
        let base = match addr_rx.recv_timeout(Duration::from_secs(120)) {
            Ok(base) => base,
            Err(_) => {
                let _ = child.kill();
                let _ = child.wait();
                let lines: Vec<String> = logs.try_iter().collect();
                return Err(lines.join("\n"));
            }
        };
        // The gRPC listener starts listening just before the REST one, so its line came first.
        let grpc = grpc_rx.try_recv().unwrap_or_default();
        Ok(Server { child, base, grpc, logs })
    }

    pub fn url(&self, path: &str) -> String {
        format!("{}{}", self.base, path)
    }

    pub fn pid(&self) -> i32 {
        self.child.id() as i32
    }

    pub fn terminate(&self) {
        unsafe { libc::kill(self.pid(), libc::SIGTERM) };
    }

    pub fn wait_exit(&mut self, limit: Duration) -> Option<ExitStatus> {
        let start = Instant::now();
        while start.elapsed() < limit {
            if let Some(status) = self.child.try_wait().expect("try_wait") {
                return Some(status);
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        None
    }

    pub fn log_lines(&self) -> Vec<String> {
        self.logs.try_iter().collect()
    }
}

/// A port that nothing listens on right now (bound on 127.0.0.1:0 and let go), for a server that a second one
/// replaces on the same port.
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").expect("bind 127.0.0.1:0").local_addr().expect("local_addr").port()
}

/// A models folder with only models/linear.onnx: a server on it is ready in well under a second, so that one
/// started in place of a killed one answers soon.
pub fn linear_only_models() -> tempfile::TempDir {
    let dir = tempfile::tempdir().expect("tempdir");
    std::fs::copy(root().join("models/linear.onnx"), dir.path().join("linear.onnx")).expect("copy models/linear.onnx");
    dir
}

/// How long `Server::start_at` tries a port that is in use.
pub const START_AT_RETRY: Duration = Duration::from_secs(10);

impl Server {
    /// `pedcast serve` as `start_with_models` starts it, but with its gRPC listener on the fixed `grpc_addr`
    /// (host:port), where a client keeps dialling after this server is gone; returns once it listens. The port was
    /// let go by `free_port` or by a server just killed, and another process may hold it for a moment (a socket
    /// not yet closed, or a test elsewhere that bound :0 and got it): a start that finds it in use is tried again
    /// for up to `START_AT_RETRY`. `pedcast serve` itself fails at once on a port in use (tests/it/cli.rs).
    pub fn start_at(grpc_addr: &str, models: &Path, extra: &[&str]) -> Server {
        let started = Instant::now();
        loop {
            match Self::try_spawn(grpc_addr, models, extra, &[]) {
                Ok(server) => return server,
                Err(log) if log.contains(&format!("cannot listen on {grpc_addr}")) && started.elapsed() < START_AT_RETRY => {
                    std::thread::sleep(Duration::from_millis(100))
                }
                Err(log) => panic!("pedcast did not start listening on {grpc_addr} (tried for {:?}):\n{log}", started.elapsed()),
            }
        }
    }

    /// SIGKILL, as a replica is lost: no drain, its connections reset. Returns once it has exited.
    pub fn kill(&mut self) {
        unsafe { libc::kill(self.pid(), libc::SIGKILL) };
        assert!(self.wait_exit(Duration::from_secs(10)).is_some(), "pedcast outlived SIGKILL");
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// target/<profile>/examples/<name>, next to this test's own target/<profile>/deps/.
pub fn example(name: &str) -> PathBuf {
    let exe = std::env::current_exe().unwrap();
    let p = exe.parent().and_then(|d| d.parent()).unwrap().join("examples").join(name);
    assert!(p.is_file(), "{} is missing: `cargo test` builds the examples (run it without --test filters once)", p.display());
    p
}

pub fn client() -> reqwest::blocking::Client {
    reqwest::blocking::Client::builder().timeout(Duration::from_secs(120)).build().expect("client")
}

/// POSTs a JSON body; returns (status, parsed body, headers).
pub fn post(url: &str, body: impl Into<reqwest::blocking::Body>) -> (u16, Value, reqwest::header::HeaderMap) {
    let resp = client().post(url).header("content-type", "application/json").body(body).send().expect("request");
    let status = resp.status().as_u16();
    let headers = resp.headers().clone();
    let text = resp.text().expect("body");
    let value = serde_json::from_str(&text).unwrap_or_else(|e| panic!("not JSON ({e}): {text}"));
    (status, value, headers)
}

pub fn post_json(url: &str, body: &Value) -> (u16, Value) {
    let (s, v, _) = post(url, body.to_string());
    (s, v)
}

pub fn get(url: &str) -> (u16, String, reqwest::header::HeaderMap) {
    let resp = client().get(url).send().expect("request");
    let status = resp.status().as_u16();
    let headers = resp.headers().clone();
    (status, resp.text().expect("body"), headers)
}

/// A synthetic scene from the library's generator (the same one `pedcast synth` runs).
pub fn synth(peds: usize, vehs: usize, seed: u64, hz: f64) -> Value {
    let s = pedcast::synth::scene(&pedcast::synth::SynthOptions { pedestrians: peds, vehicles: vehs, seed, hz, history_s: 2.8, t0: 1000.0, num_samples: 20 });
    serde_json::to_value(s).expect("serialize")
}

/// The openapi.yaml document as JSON, for schema checks.
pub fn openapi() -> Value {
    let text = std::fs::read_to_string(root().join("openapi.yaml")).expect("openapi.yaml");
    serde_yaml::from_str(&text).expect("openapi.yaml parses")
}

pub fn rss_mb(pid: i32) -> f64 {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).expect("proc status");
    let kb: f64 = status.lines().find_map(|l| l.strip_prefix("VmRSS:")).and_then(|v| v.split_whitespace().next()).and_then(|v| v.parse().ok()).expect("VmRSS");
    kb / 1024.0
}

/// The value of the metric lines of `/metrics` that start with `prefix` (name and labels), summed over them. A
/// metric no line matches fails the test that reads it: absent is not 0, or a wait for a gauge back to 0 would pass
/// at once for a metric renamed or never emitted.
pub fn metric(server: &impl Serves, prefix: &str) -> f64 {
    let (_, text, _) = get(&server.url("/metrics"));
    metric_in(&text, prefix).unwrap_or_else(|| panic!("no line of /metrics starts with `{prefix}`:\n{text}"))
}

/// `metric`, or none while no line matches: for a wait on a counter, whose series appears with its first count (the
/// gauges are there from the start, at 0), and for a count of something that may not have happened at all.
pub fn metric_if_any(server: &impl Serves, prefix: &str) -> Option<f64> {
    let (_, text, _) = get(&server.url("/metrics"));
    metric_in(&text, prefix)
}

/// The sum over the sample lines of `text` (the Prometheus text format) that start with `prefix`; none when no line
/// does.
pub fn metric_in(text: &str, prefix: &str) -> Option<f64> {
    let values: Vec<f64> = text
        .lines()
        .filter(|l| l.starts_with(prefix))
        .map(|l| l.rsplit(' ').next().and_then(|v| v.parse().ok()).unwrap_or_else(|| panic!("not a sample line: {l}")))
        .collect();
    (!values.is_empty()).then(|| values.iter().sum())
}

/// The file each skipped check adds a line to (target/tmp/skipped.txt): `make test` empties it before the run and
/// prints it after, with the count, so that a check that did not run is in the summary and not only on a captured
/// stream.
pub fn skipped_file() -> PathBuf {
    Path::new(env!("CARGO_TARGET_TMPDIR")).join("skipped.txt")
}

/// A check of `test` that cannot run on this machine, and why: said on stderr (which libtest shows even for a
/// passing test only with --nocapture, hence the file) and counted in `skipped_file`.
pub fn skip(test: &str, why: &str) {
    skip_into(&skipped_file(), test, why)
}

/// `skip`, counted in the file `path`.
pub fn skip_into(path: &Path, test: &str, why: &str) {
    use std::io::Write;
    let line = format!("SKIPPED {test}: {why}");
    eprintln!("{line}");
    let mut file = std::fs::OpenOptions::new().create(true).append(true).open(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    // One write of one line: lines of tests side by side do not interleave (O_APPEND).
    file.write_all(format!("{line}\n").as_bytes()).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
}

pub fn wait_for(what: &str, limit: Duration, mut ok: impl FnMut() -> bool) {
    let start = Instant::now();
    while !ok() {
        assert!(start.elapsed() < limit, "{what}: not within {limit:?}");
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// A client that announces a body and sends only part of it: it holds some of the receive budget (never a
/// prediction place) until dropped or cut off by the minimum body rate.
pub fn slow_body(server: &impl Serves) -> std::net::TcpStream {
    use std::io::Write;
    let addr = server.base().trim_start_matches("http://").to_string();
    let mut slow = std::net::TcpStream::connect(&addr).expect("connect");
    write!(slow, "POST /v1/predict HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\nContent-Length: 1000\r\n\r\n{{\"frames\"").unwrap();
    slow.flush().unwrap();
    std::thread::sleep(Duration::from_millis(300));
    slow
}

/// A complete, heavy request (16 crowded scenes × 100 samples with `linear`) sent on a raw connection whose answer
/// is never read: with `--pool-size 1` it holds its prediction place for seconds. Returns once it is running.
pub fn hold_a_place(server: &impl Serves) -> std::net::TcpStream {
    use std::io::Write;
    let mut scene = synth(150, 40, 4, 2.5);
    scene["num_samples"] = serde_json::json!(100);
    scene["model"] = serde_json::json!("linear");
    let body = serde_json::json!({"scenes": vec![scene; 16]}).to_string();
    let addr = server.base().trim_start_matches("http://").to_string();
    let mut s = std::net::TcpStream::connect(addr).expect("connect");
    write!(s, "POST /v1/predict/batch HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\nContent-Length: {}\r\n\r\n{body}", body.len()).unwrap();
    s.flush().unwrap();
    wait_for("the heavy batch running", Duration::from_secs(20), || metric(server, "pedcast_inferences_running") >= 1.0);
    s
}

/// Fails unless `value` matches `#/components/schemas/<name>` of openapi.yaml.
pub fn assert_schema(value: &Value, name: &str) {
    let mut doc = openapi();
    doc.as_object_mut().expect("object").insert("$ref".into(), Value::String(format!("#/components/schemas/{name}")));
    let validator = jsonschema::validator_for(&doc).expect("openapi.yaml schemas compile");
    let errors: Vec<String> = validator.iter_errors(value).map(|e| format!("{} at {}", e, e.instance_path)).take(5).collect();
    assert!(errors.is_empty(), "response does not match schema {name}: {errors:?}\n{}", truncate(&value.to_string()));
}

fn truncate(s: &str) -> String {
    s.chars().take(600).collect()
}

/// Asserts an error envelope with this code, matching the Error schema and listed among the codes openapi.yaml
/// documents for its status.
pub fn assert_error(status: u16, body: &Value, want_status: u16, want_code: &str) {
    assert_eq!(status, want_status, "{body}");
    assert_eq!(body["error"]["code"], want_code, "{body}");
    assert!(!body["error"]["message"].as_str().unwrap_or_default().is_empty());
    assert_schema(body, "Error");
    if let Some(codes) = documented_codes(status) {
        assert!(codes.iter().any(|c| c == want_code), "openapi.yaml does not list {want_code} for status {status}: {codes:?}");
    }
}

/// The codes openapi.yaml lists for an error status (the `components/responses` entries the operations refer to
/// for it, together), or None for a status no operation documents (405 is schemathesis's own check).
pub fn documented_codes(status: u16) -> Option<Vec<String>> {
    let doc = openapi();
    let status = status.to_string();
    let mut references: Vec<String> = doc["paths"]
        .as_object()?
        .values()
        .flat_map(|ops| ops.as_object().into_iter().flat_map(|o| o.values()))
        .filter_map(|op| op["responses"][&status]["$ref"].as_str().map(str::to_string))
        .collect();
    references.sort();
    references.dedup();
    let mut codes = Vec::new();
    for reference in references {
        let name = reference.rsplit('/').next()?;
        let schema = &doc["components"]["responses"][name]["content"]["application/json"]["schema"];
        let listed = schema["allOf"].as_array()?.iter().find_map(|part| part["properties"]["error"]["properties"]["code"]["enum"].as_array())?;
        codes.extend(listed.iter().filter_map(|c| c.as_str().map(str::to_string)).filter(|c| !codes.contains(c)).collect::<Vec<_>>());
    }
    (!codes.is_empty()).then_some(codes)
}

/// `pedcast serve` in this test's own process (`pedcast::app::InProcess`, the seam `main` also goes through), on
/// 127.0.0.1:0 with the same flags as `Server::start`: for tests that need no process boundary (no signal, no
/// log line, no RSS of its own, no exit status). What a process has once is shared by every `Local` of one test
/// binary: the metrics recorder (counts add up across them) and ONNX Runtime's environment (the first server's
/// parallel pool), so tests of those start a `Server`.
pub struct Local {
    pub base: String,
    /// `http://127.0.0.1:PORT` of the gRPC listener.
    pub grpc: String,
    _server: pedcast::app::InProcess,
}

impl Local {
    /// In-process `pedcast serve` with `TEST_MODELS`.
    pub fn start(extra: &[&str]) -> Local {
        Self::start_with_models(test_models(), extra)
    }

    /// `start` with every shipped model (models/).
    pub fn start_shipped(extra: &[&str]) -> Local {
        Self::start_with_models(&root().join("models"), extra)
    }

    pub fn start_with_models(models: &Path, extra: &[&str]) -> Local {
        use clap::Parser;
        let (models, ort) = (models.to_string_lossy().into_owned(), ort_lib().to_string_lossy().into_owned());
        let argv = ["pedcast", "serve", "--http-addr", "127.0.0.1:0", "--grpc-addr", "127.0.0.1:0", "--models-dir", &models, "--ort-lib", &ort];
        let cli = pedcast::config::Cli::try_parse_from(argv.iter().copied().chain(serve_flags(extra))).unwrap_or_else(|e| panic!("flags {extra:?}: {e}"));
        let pedcast::config::Command::Serve(args) = cli.command else { unreachable!("serve") };
        let server = pedcast::app::InProcess::start(*args).expect("pedcast serve in-process");
        Local { base: server.base(), grpc: format!("http://{}", server.grpc), _server: server }
    }

    pub fn url(&self, path: &str) -> String {
        format!("{}{}", self.base, path)
    }
}

/// The in-process server with `TEST_MODELS` and default flags (but a pool of two) that every test without flags of its own shares (a
/// start is seconds of ONNX Runtime's session set-up; docs/development.md, "Tests"). Shared, so a test must not count on what
/// others do meanwhile: counts in `/metrics` only grow (`>=`), and nothing that holds places or changes the models
/// belongs here.
pub fn shared() -> &'static Local {
    static SERVER: std::sync::OnceLock<Local> = std::sync::OnceLock::new();
    SERVER.get_or_init(|| Local::start(&SHARED_POOL))
}

/// `shared` with every shipped model (models/), for the tests about every model or a recurrent one.
pub fn shared_shipped() -> &'static Local {
    static SERVER: std::sync::OnceLock<Local> = std::sync::OnceLock::new();
    SERVER.get_or_init(|| Local::start_shipped(&SHARED_POOL))
}

/// The shared servers' pool: two sessions a model, for the tests that use them side by side (one start each).
const SHARED_POOL: [&str; 2] = ["--pool-size", "2"];

/// What the helpers need of a server, in a process of its own or in-process.
pub trait Serves {
    fn base(&self) -> &str;
    fn url(&self, path: &str) -> String {
        format!("{}{}", self.base(), path)
    }
}

impl Serves for Server {
    fn base(&self) -> &str {
        &self.base
    }
}

impl Serves for Local {
    fn base(&self) -> &str {
        &self.base
    }
}

impl<T: Serves> Serves for &T {
    fn base(&self) -> &str {
        (*self).base()
    }
}
