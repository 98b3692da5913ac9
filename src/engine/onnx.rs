//! Models on ONNX Runtime: every `*.onnx` of the models folder, checked against the contract (models/README.md,
//! `contract_check`), each an `Engine` with a pool of sessions. These two are the only modules that touch `ort`.
//!
//! `Session::run` takes `&mut self`, so concurrency comes from several sessions per model, each running one
//! graph on one thread (intra-op threads 1, no spinning): the caller bounds how many run at once, and a spinning
//! thread pool per session would only steal the cores the other sessions need. One more session per model runs
//! on all cores (`parallel_threads`), for a large scene that arrives while the cores are idle; it is built when
//! the model first gets such a scene, so that models that never do cost no memory for it, and that first scene
//! is timed on both: the model keeps using the parallel session only if it was faster (`OrtModel::time_both`).

use std::path::{Path, PathBuf};
use std::sync::{Arc, Condvar, Mutex, OnceLock};
use std::time::Instant;

use anyhow::Context;
use ort::environment::{Environment, GlobalThreadPoolOptions};
use ort::session::builder::GraphOptimizationLevel;
use ort::session::{RunOptions, Session};
use ort::value::TensorRef;
use sha2::{Digest, Sha256};

use super::deadline;
use crate::contract::{self, OBS_LEN, PRED_LEN};
use crate::engine::{Engine, EngineError, ModelInfo, ModelInput, OwnedPlans};

pub const ORT_VERSION: &str = env!("PEDCAST_ORT_VERSION");
pub const DEFAULT_ORT_LIB: &str = concat!(".ort/libonnxruntime.so.", env!("PEDCAST_ORT_VERSION"));
pub const INSTALL_HINT: &str = "scripts/fetch-ort.sh";

/// A model file run by ONNX Runtime, with a pool of sessions.
pub struct OrtModel {
    info: ModelInfo,
    sessions: Mutex<Vec<Session>>,
    returned: Condvar,
    /// Threads of the parallel session (1: none), and the session once built.
    parallel_threads: usize,
    parallel: OnceLock<Result<Mutex<Session>, String>>,
    /// Whether large scenes run on the parallel session, once the first one has been timed on both.
    use_parallel: OnceLock<bool>,
    runtime: &'static Runtime,
    /// The file's bytes, kept while a parallel session may still be built from them.
    bytes: Vec<u8>,
}

impl Engine for OrtModel {
    fn info(&self) -> &ModelInfo {
        &self.info
    }

    /// Runs the graph on one pooled session. Blocks further only when more callers than sessions run at once.
    fn run_until(&self, x: &ModelInput, deadline: Option<Instant>) -> Result<Vec<f32>, EngineError> {
        x.check(self.info.noise_dim)?;
        let mut session = {
            let mut pool = self.sessions.lock().unwrap_or_else(|p| p.into_inner());
            loop {
                if let Some(s) = pool.pop() {
                    break s;
                }
                pool = self.returned.wait(pool).unwrap_or_else(|p| p.into_inner());
            }
        };
        let result = run_session(&mut session, x, &self.info, deadline);
        self.sessions.lock().unwrap_or_else(|p| p.into_inner()).push(session);
        self.returned.notify_one();
        result
    }

    fn parallelism(&self) -> usize {
        self.parallel_threads
    }

    fn run_parallel_until(&self, x: &ModelInput, deadline: Option<Instant>) -> Result<Vec<f32>, EngineError> {
        if self.parallel_threads < 2 {
            return self.run_until(x, deadline);
        }
        let session = self.parallel.get_or_init(|| {
            let started = Instant::now();
            let built = build_session(self.runtime, &self.bytes, self.parallel_threads).map(Mutex::new).map_err(|e| e.to_string());
            match &built {
                Ok(_) => tracing::info!(model = %self.info.name, threads = self.parallel_threads, ms = started.elapsed().as_millis() as u64, "built the parallel session"),
                Err(e) => tracing::warn!(model = %self.info.name, error = %e, "cannot build the parallel session; large scenes run on one thread"),
            }
            built
        });
        let Ok(session) = session else {
            return self.run_until(x, deadline);
        };
        x.check(self.info.noise_dim)?;
        let mut parallel = session.lock().unwrap_or_else(|p| p.into_inner());
        match self.use_parallel.get() {
            Some(true) => run_session(&mut parallel, x, &self.info, deadline),
            Some(false) => {
                drop(parallel);
                self.run_until(x, deadline)
            }
            None => {
                let (out, use_parallel) = self.time_both(&mut parallel, x, deadline)?;
                if let Some(use_parallel) = use_parallel {
                    let _ = self.use_parallel.set(use_parallel);
                }
                Ok(out)
            }
        }
    }
}

/// The parallel session is kept only where it saves at least this share of a one-thread run: threads help the
/// LSTM family's many small nodes (0.67× on 2 cores), not the conv family's cache-sized GEMM blocks (0.99–1.13×),
/// by `python -m pedcast_train.threads FILE --scene crowded` (training/pedcast_train/threads.py).
const PARALLEL_MUST_SAVE: f64 = 0.1;

impl OrtModel {
    /// The model with `batch_exact` set, as the models folder's batching table says (`batching`).
    pub fn with_batch_exact(mut self, exact: bool) -> OrtModel {
        self.info.batch_exact = exact;
        self
    }

    /// The model with the checks of its calibrations, as the models folder's checks say (`checks`).
    pub fn with_checks(mut self, checks: &super::checks::Checks) -> OrtModel {
        self.info.checked_on_val = checks.of(&self.info.name, &self.info.version);
        self
    }

    /// Answers `x` on the parallel session, then times it once more there and twice on one thread, alternating
    /// (the first run of a fresh session is its slowest), and says whether the parallel session is the faster (by
    /// the faster run of each), and the two answers must be the same bits (else one thread is chosen, so that a
    /// model's answers never depend on which session ran them). Only the answer's run can fail the request: if a
    /// timing run does (its deadline), the answer goes back undecided, and the next large scene times again.
    fn time_both(&self, parallel: &mut Session, x: &ModelInput, deadline: Option<Instant>) -> Result<(Vec<f32>, Option<bool>), EngineError> {
        let started = Instant::now();
        let out = run_session(parallel, x, &self.info, deadline)?;
        let mut best_parallel = started.elapsed().as_secs_f64();
        let mut best_one = f64::INFINITY;
        let mut same = true;
        for round in 0..2 {
            let started = Instant::now();
            let Ok(one) = self.run_until(x, deadline) else { return Ok((out, None)) };
            best_one = best_one.min(started.elapsed().as_secs_f64());
            same &= out.iter().zip(&one).all(|(a, b)| a.to_bits() == b.to_bits());
            if round == 0 {
                let started = Instant::now();
                let Ok(again) = run_session(parallel, x, &self.info, deadline) else { return Ok((out, None)) };
                best_parallel = best_parallel.min(started.elapsed().as_secs_f64());
                same &= again.iter().zip(&out).all(|(a, b)| a.to_bits() == b.to_bits());
            }
        }
        let use_parallel = same && best_parallel < (1.0 - PARALLEL_MUST_SAVE) * best_one;
        tracing::info!(model = %self.info.name, threads = self.parallel_threads, parallel_ms = best_parallel * 1e3, one_thread_ms = best_one * 1e3, same_answer = same, use_parallel, "timed a large scene on the parallel session and on one thread");
        Ok((out, Some(use_parallel)))
    }
}

fn run_session(session: &mut Session, x: &ModelInput, info: &ModelInfo, deadline: Option<Instant>) -> Result<Vec<f32>, EngineError> {
    let _running = crate::engine::heap::Running::start();
    run_session_counted(session, x, info, deadline)
}

fn run_session_counted(session: &mut Session, x: &ModelInput, info: &ModelInfo, deadline: Option<Instant>) -> Result<Vec<f32>, EngineError> {
    let runtime = |e: ort::Error| EngineError::Runtime(e.to_string());
    let k = info.noise_dim;
    let mut inputs = ort::inputs![
        "ped_obs" => TensorRef::from_array_view(([x.b, x.n, OBS_LEN, 2], x.ped_obs)).map_err(runtime)?,
        "ped_mask" => TensorRef::from_array_view(([x.b, x.n], x.ped_mask)).map_err(runtime)?,
        "veh_obs" => TensorRef::from_array_view(([x.b, x.m, OBS_LEN, 2], x.veh_obs)).map_err(runtime)?,
        "veh_mask" => TensorRef::from_array_view(([x.b, x.m, OBS_LEN], x.veh_mask)).map_err(runtime)?,
        "noise" => TensorRef::from_array_view(([x.b, x.s, x.n, k], x.noise)).map_err(runtime)?,
    ];
    // A model that reads plans gets them, or masks of 0 where no vehicle has one (no plan = no information); a
    // plan-blind one never sees them.
    let no_plans;
    if info.uses_plans {
        let plans = match x.plans {
            Some(plans) => plans,
            None => {
                no_plans = OwnedPlans::none(x.b * x.m);
                no_plans.as_input()
            }
        };
        inputs.push(("veh_future".into(), TensorRef::from_array_view(([x.b, x.m, PRED_LEN, 2], plans.veh_future)).map_err(runtime)?.into()));
        inputs.push(("veh_future_mask".into(), TensorRef::from_array_view(([x.b, x.m, PRED_LEN], plans.veh_future_mask)).map_err(runtime)?.into()));
    }
    // A file given its neighbours gets them from the scene, chosen by the rule its in-graph selection had.
    if info.neighbour_input {
        let given = super::neighbours::given(x, info.neighbours, info.vehicle_neighbours);
        let ped = ort::value::Tensor::from_array(([x.b, x.n, given.pedestrian_width], given.pedestrians)).map_err(runtime)?;
        let veh = ort::value::Tensor::from_array(([x.b, x.n, given.vehicle_width], given.vehicles)).map_err(runtime)?;
        inputs.push(("ped_neighbours".into(), ped.into()));
        inputs.push(("veh_neighbours".into(), veh.into()));
    }
    let started = Instant::now();
    // Run options only where a run needs them: a deadline to stop at, or the arena to shrink.
    let options = match (deadline, use_arena()) {
        (None, false) => None,
        (deadline, arena) => {
            let mut options = RunOptions::new().map_err(runtime)?;
            if arena {
                // With the arena (`PEDCAST_ARENA=1`), it hands back what this run took once it ends (see build_session).
                options.set("memory.enable_memory_arena_shrinkage", "cpu:0").map_err(runtime)?;
            }
            let options = Arc::new(options);
            // In force until the run ends, whichever way: then the watchdog forgets it.
            let armed = deadline.map(|deadline| deadline::stop_at(deadline, &options));
            Some((options, armed))
        }
    };
    let outputs = match &options {
        None => session.run(inputs),
        Some((options, _armed)) => session.run_with_options(inputs, &**options),
    };
    let outputs = outputs.map_err(|e| match deadline.is_some_and(|d| Instant::now() >= d) {
        true => EngineError::DeadlineExceeded { seconds: (started.elapsed().as_secs_f64() * 1000.0).round() / 1000.0 },
        false => runtime(e),
    })?;
    let (shape, data) = outputs[contract::OUTPUT].try_extract_tensor::<f32>().map_err(runtime)?;
    let expected = x.pred_shape();
    if shape.len() != expected.len() || !shape.iter().zip(expected).all(|(&got, want)| got == want as i64) {
        return Err(EngineError::OutputShape { got: shape.to_vec(), expected });
    }
    Ok(data.to_vec())
}

/// A model file's version: the first 12 hex digits of its sha256.
pub(super) fn version_of(bytes: &[u8]) -> String {
    Sha256::digest(bytes).iter().take(6).map(|b| format!("{b:02x}")).collect()
}

/// Where the ONNX Runtime library is: `--ort-lib`, else `ORT_DYLIB_PATH`, else `.ort/` of the working
/// directory, else `.ort/` of the checkout the binary was built in (so `target/release/pedcast` runs anywhere).
pub fn find_ort_lib(explicit: Option<&Path>) -> anyhow::Result<PathBuf> {
    let missing = |p: &Path| {
        anyhow::anyhow!(
            "ONNX Runtime {ORT_VERSION} not found at {}; install it with `{INSTALL_HINT}` (or `make ort`), \
             or point --ort-lib / ORT_DYLIB_PATH at libonnxruntime.so.{ORT_VERSION}",
            p.display()
        )
    };
    if let Some(p) = explicit {
        return if p.is_file() { Ok(p.to_path_buf()) } else { Err(missing(p)) };
    }
    if let Some(p) = std::env::var_os("ORT_DYLIB_PATH").filter(|p| !p.is_empty()).map(PathBuf::from) {
        return if p.is_file() { Ok(p) } else { Err(missing(&p)) };
    }
    let mut candidates = vec![PathBuf::from(DEFAULT_ORT_LIB)];
    if let Ok(exe) = std::env::current_exe() {
        candidates.extend(exe.ancestors().skip(1).take(4).map(|d| d.join(DEFAULT_ORT_LIB)));
    }
    candidates.into_iter().find(|p| p.is_file()).ok_or_else(|| missing(Path::new(DEFAULT_ORT_LIB)))
}

/// ONNX Runtime is loaded once per process; every registry shares the one environment. The first load decides
/// whether it has a global intra-op thread pool of `parallel_threads` (more than 1): every model's parallel
/// session runs on that one pool, instead of a pool of its own per model (17 models: 17 idle threads and ~40 MB).
fn environment(lib: Option<&Path>, parallel_threads: usize) -> anyhow::Result<&'static Runtime> {
    static ENV: OnceLock<Runtime> = OnceLock::new();
    if let Some(env) = ENV.get() {
        return Ok(env);
    }
    crate::engine::heap::return_large_blocks_to_the_system();
    let path = find_ort_lib(lib)?;
    let path = path.canonicalize().unwrap_or(path);
    let cannot_create = |e: ort::Error| anyhow::anyhow!("cannot create the ONNX Runtime environment: {e}");
    let mut builder = ort::init_from(&path)
        .with_context(|| format!("cannot load ONNX Runtime from {}; reinstall it with `{INSTALL_HINT}`", path.display()))?
        .with_name("pedcast");
    if parallel_threads > 1 {
        let pool = GlobalThreadPoolOptions::default()
            .with_intra_threads(parallel_threads)
            .and_then(|p| p.with_inter_threads(1))
            .and_then(|p| p.with_spin_control(false))
            .map_err(cannot_create)?;
        builder = builder.with_global_thread_pool(pool);
    }
    let env = builder.build().map_err(cannot_create)?;
    Ok(ENV.get_or_init(|| Runtime { env, global_pool: parallel_threads > 1 }))
}

/// The process's ONNX Runtime environment, and whether it has the global thread pool.
struct Runtime {
    env: Environment,
    global_pool: bool,
}

/// ONNX Runtime ready to load model files: the process's one environment.
pub(super) struct Loader(&'static Runtime);

impl Loader {
    pub fn new(lib: Option<&Path>, parallel_threads: usize) -> anyhow::Result<Loader> {
        environment(lib, parallel_threads).map(Loader)
    }

    /// Model files, each with `pool_size` sessions, checked against the contract, and its file's bytes kept for a
    /// parallel session of `parallel_threads` when that is more than 1; one result per path, in order.
    ///
    /// A session takes ONNX Runtime a while to initialise (about 0.4 ms a node here, 3.9 s for one session of each
    /// shipped model; for `social-lstm` 0.79 s of its 0.85 s in the allocation planner, by ONNX Runtime's verbose
    /// log), and every session is built from the file alone, so
    /// they are built side by side on every core: with a session per core and per model, built one after another,
    /// start-up would grow with the cores.
    pub fn load_all(&self, paths: &[PathBuf], pool_size: usize, parallel_threads: usize) -> Vec<anyhow::Result<OrtModel>> {
        let files: Vec<anyhow::Result<Vec<u8>>> = paths.iter().map(|p| std::fs::read(p).with_context(|| format!("cannot read {}", p.display()))).collect();
        let per_file = pool_size.max(1);
        // Every readable file's sessions, file after file: taken back `per_file` at a time in the same order below.
        let jobs: Vec<&[u8]> = files.iter().flatten().flat_map(|bytes| std::iter::repeat_n(bytes.as_slice(), per_file)).collect();
        let mut built = side_by_side(&jobs, |&bytes| build_session(self.0, bytes, 1).map_err(|e| e.to_string())).into_iter();
        files
            .into_iter()
            .zip(paths)
            .map(|(bytes, path)| {
                let bytes = bytes?;
                let sessions: Result<Vec<Session>, String> = built.by_ref().take(per_file).collect();
                let sessions = sessions.map_err(|e| anyhow::anyhow!("{}: ONNX Runtime cannot load it: {e}", path.display()))?;
                model_of(self.0, path, bytes, sessions, parallel_threads)
            })
            .collect()
    }
}

/// `f` of every job, in order, run on as many threads as there are cores (at most one a job).
fn side_by_side<J: Sync, R: Send>(jobs: &[J], f: impl Fn(&J) -> R + Sync) -> Vec<R> {
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get()).min(jobs.len());
    if threads <= 1 {
        return jobs.iter().map(f).collect();
    }
    let next = std::sync::atomic::AtomicUsize::new(0);
    let results: Vec<Mutex<Option<R>>> = jobs.iter().map(|_| Mutex::new(None)).collect();
    std::thread::scope(|scope| {
        for _ in 0..threads {
            scope.spawn(|| loop {
                let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                let Some(job) = jobs.get(i) else { break };
                *results[i].lock().unwrap_or_else(|e| e.into_inner()) = Some(f(job));
            });
        }
    });
    results.into_iter().map(|r| r.into_inner().unwrap_or_else(|e| e.into_inner()).expect("every job ran")).collect()
}

fn model_of(env: &'static Runtime, path: &Path, bytes: Vec<u8>, sessions: Vec<Session>, parallel_threads: usize) -> anyhow::Result<OrtModel> {
    let version = version_of(&bytes);
    let stem = path.file_stem().and_then(|s| s.to_str()).unwrap_or_default().to_string();
    let info = super::contract_check::check_contract(&sessions[0], &stem, version)
        .map_err(|e| anyhow::anyhow!("{}: breaks the pedcast contract (models/README.md): {e}", path.display()))?;
    let (parallel_threads, bytes) = match parallel_threads {
        0 | 1 => (1, Vec::new()),
        threads => (threads, bytes),
    };
    Ok(OrtModel {
        info,
        sessions: Mutex::new(sessions),
        returned: Condvar::new(),
        parallel_threads,
        parallel: OnceLock::new(),
        use_parallel: OnceLock::new(),
        runtime: env,
        bytes,
    })
}

/// Environment variable that turns ONNX Runtime's arena and memory pattern on (bench/arena.md).
pub const ARENA_ENV: &str = "PEDCAST_ARENA";

fn use_arena() -> bool {
    static ON: OnceLock<bool> = OnceLock::new();
    *ON.get_or_init(|| std::env::var_os(ARENA_ENV).is_some_and(|v| v == "1"))
}

// The builder's error type carries the builder and is neither Send nor Sync: it stays in here as ort::Error.
/// A session on one thread of its own, or on `threads` of them: the environment's global pool when it has one
/// (a session with a thread count of its own would not use it), else a pool of its own.
fn build_session(runtime: &Runtime, bytes: &[u8], threads: usize) -> ort::Result<Session> {
    // No arena and no memory pattern by default. Both reuse a run's buffers from layer to layer (crowded scenes
    // 0.95× the CPU, typical ones 0.96×: bench/arena.md), but even with the arena shrunk after every run
    // (`run_session`) a session kept about 10 MB after a large scene (all 17 models after a 512 × 512 scene: RSS
    // 219 MB against 142 MB), and without the shrink every pooled session keeps the peak of the largest scene it
    // ever ran (4.8 GB after one 512 × 512 scene per model). `PEDCAST_ARENA=1` chooses the CPU over the memory.
    let builder = Session::builder(&runtime.env)?
        .with_execution_providers([ort::ep::CPU::default().with_arena_allocator(use_arena()).build()])?
        .with_memory_pattern(use_arena())?
        .with_optimization_level(GraphOptimizationLevel::All)?;
    let mut builder = match threads > 1 && runtime.global_pool {
        true => builder,
        false => builder
            .with_independent_thread_pool()?
            .with_intra_threads(threads)?
            .with_inter_threads(1)?
            .with_intra_op_spinning(false)?
            .with_inter_op_spinning(false)?,
    };
    builder.commit_from_memory(bytes)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_onnx_runtime_version_is_the_one_training_pins() {
        let pins = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/training/requirements.txt")).unwrap();
        let want = format!("onnxruntime=={ORT_VERSION}");
        assert!(pins.lines().any(|l| l.trim() == want), "training/requirements.txt does not pin {want}");
        assert!(DEFAULT_ORT_LIB.ends_with(ORT_VERSION));
    }

    #[test]
    fn jobs_side_by_side_come_back_in_their_order() {
        let jobs: Vec<u64> = (0..37).collect();
        let threads = std::sync::Mutex::new(std::collections::HashSet::new());
        let out = side_by_side(&jobs, |&j| {
            threads.lock().unwrap().insert(std::thread::current().id());
            std::thread::sleep(std::time::Duration::from_millis(37 - j));
            j * j
        });
        assert_eq!(out, jobs.iter().map(|j| j * j).collect::<Vec<_>>());
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        assert_eq!(threads.lock().unwrap().len(), cores.min(jobs.len()));
        assert!(side_by_side(&[] as &[u64], |&j| j).is_empty());
    }
}
