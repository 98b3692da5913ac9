//! The model registry: every `*.onnx` of the models folder, checked against contract v1 (models/README.md), each
//! with a pool of ONNX Runtime sessions. This is the only module that touches `ort`.
//!
//! `Session::run` takes `&mut self`, so concurrency comes from several sessions per model, each running one
//! graph on one thread (intra-op threads 1, no spinning): the caller bounds how many run at once, and a spinning
//! thread pool per session would only steal the cores the other sessions need.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Condvar, Mutex, OnceLock};

use anyhow::{bail, Context};
use ort::environment::Environment;
use ort::session::builder::GraphOptimizationLevel;
use ort::session::Session;
use ort::value::{TensorElementType, TensorRef};
use serde::Serialize;
use sha2::{Digest, Sha256};

use crate::validate::{DT, OBS_LEN, PRED_LEN};

pub const ORT_VERSION: &str = "1.31.1";
pub const DEFAULT_ORT_LIB: &str = ".ort/libonnxruntime.so.1.31.1";
pub const INSTALL_HINT: &str = "scripts/fetch-ort.sh";
pub const CONTRACT_VERSION: &str = "1";
const INPUTS: [(&str, usize); 5] = [("ped_obs", 4), ("ped_mask", 2), ("veh_obs", 4), ("veh_mask", 3), ("noise", 4)];

/// What a client may know about a model.
#[derive(Debug, Clone, Serialize, serde::Deserialize, PartialEq)]
pub struct ModelInfo {
    pub name: String,
    /// First 12 hex digits of the file's sha256: changes whenever the weights do.
    pub version: String,
    pub description: String,
    pub uses_vehicles: bool,
    pub uses_social: bool,
    pub stochastic: bool,
    pub obs_len: usize,
    pub pred_len: usize,
    pub dt: f64,
    pub trained_on: String,
    /// K, the static last dimension of `noise`.
    pub noise_dim: usize,
}

/// Contract inputs for B scenes of N pedestrians, M vehicles and S samples, row-major.
pub struct ModelInput<'a> {
    pub b: usize,
    pub n: usize,
    pub m: usize,
    pub s: usize,
    pub ped_obs: &'a [f32],
    pub ped_mask: &'a [f32],
    pub veh_obs: &'a [f32],
    pub veh_mask: &'a [f32],
    pub noise: &'a [f32],
}

pub struct Model {
    pub info: ModelInfo,
    pub path: PathBuf,
    sessions: Mutex<Vec<Session>>,
    returned: Condvar,
}

impl Model {
    /// Runs the graph on one pooled session and returns `pred` [B, S, N, 12, 2]. Blocking: call it from a
    /// blocking thread. Blocks further only when more callers than sessions run at once.
    pub fn run(&self, x: &ModelInput) -> Result<Vec<f32>, String> {
        let k = self.info.noise_dim;
        let want = [
            ("ped_obs", x.ped_obs.len(), x.b * x.n * OBS_LEN * 2),
            ("ped_mask", x.ped_mask.len(), x.b * x.n),
            ("veh_obs", x.veh_obs.len(), x.b * x.m * OBS_LEN * 2),
            ("veh_mask", x.veh_mask.len(), x.b * x.m * OBS_LEN),
            ("noise", x.noise.len(), x.b * x.s * x.n * k),
        ];
        for (name, got, expected) in want {
            if got != expected {
                return Err(format!("{name} has {got} values, the shape needs {expected}"));
            }
        }
        let mut session = {
            let mut pool = self.sessions.lock().unwrap_or_else(|p| p.into_inner());
            loop {
                if let Some(s) = pool.pop() {
                    break s;
                }
                pool = self.returned.wait(pool).unwrap_or_else(|p| p.into_inner());
            }
        };
        let result = run_session(&mut session, x, k).map_err(|e| e.to_string());
        self.sessions.lock().unwrap_or_else(|p| p.into_inner()).push(session);
        self.returned.notify_one();
        result
    }
}

fn run_session(session: &mut Session, x: &ModelInput, k: usize) -> ort::Result<Vec<f32>> {
    let inputs = ort::inputs![
        "ped_obs" => TensorRef::from_array_view(([x.b, x.n, OBS_LEN, 2], x.ped_obs))?,
        "ped_mask" => TensorRef::from_array_view(([x.b, x.n], x.ped_mask))?,
        "veh_obs" => TensorRef::from_array_view(([x.b, x.m, OBS_LEN, 2], x.veh_obs))?,
        "veh_mask" => TensorRef::from_array_view(([x.b, x.m, OBS_LEN], x.veh_mask))?,
        "noise" => TensorRef::from_array_view(([x.b, x.s, x.n, k], x.noise))?,
    ];
    let outputs = session.run(inputs)?;
    let (shape, data) = outputs["pred"].try_extract_tensor::<f32>()?;
    let want = [x.b as i64, x.s as i64, x.n as i64, PRED_LEN as i64, 2];
    if shape[..] != want[..] {
        return Err(ort::Error::new(format!("pred has shape {:?}, expected {want:?}", &shape[..])));
    }
    Ok(data.to_vec())
}

#[derive(Debug, Clone)]
pub struct RuntimeOptions {
    pub models_dir: PathBuf,
    pub ort_lib: Option<PathBuf>,
    pub pool_size: usize,
    pub default_model: Option<String>,
    /// Log and leave out a file that breaks the contract instead of refusing to start.
    pub skip_invalid_models: bool,
}

pub struct Registry {
    models: BTreeMap<String, Arc<Model>>,
    default: String,
}

impl Registry {
    pub fn load(opts: &RuntimeOptions) -> anyhow::Result<Registry> {
        let env = environment(opts.ort_lib.as_deref())?;
        let mut files: Vec<PathBuf> = std::fs::read_dir(&opts.models_dir)
            .with_context(|| format!("cannot read the models folder {}", opts.models_dir.display()))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            // Only the folder's own files: benchmarks/ holds per-split models that are not served.
            .filter(|p| p.is_file() && p.extension().is_some_and(|e| e == "onnx"))
            .collect();
        files.sort();
        let mut models = BTreeMap::new();
        for path in files {
            match load_model(env, &path, opts.pool_size.max(1)) {
                Ok(model) => {
                    tracing::info!(model = %model.info.name, version = %model.info.version, sessions = opts.pool_size, "loaded model");
                    models.insert(model.info.name.clone(), Arc::new(model));
                }
                Err(e) if opts.skip_invalid_models => tracing::error!("skipping {}: {e:#}", path.display()),
                Err(e) => return Err(e),
            }
        }
        if models.is_empty() {
            bail!("no usable *.onnx model in {}", opts.models_dir.display());
        }
        let default = match &opts.default_model {
            Some(name) if models.contains_key(name) => name.clone(),
            Some(name) => bail!("the default model {name:?} is not among the loaded models ({})", names(&models)),
            None if models.contains_key(PREFERRED_DEFAULT) => PREFERRED_DEFAULT.to_string(),
            None => {
                let first = models.keys().next().expect("not empty").clone();
                tracing::warn!("model {PREFERRED_DEFAULT} is not in {}; the default model is {first}", opts.models_dir.display());
                first
            }
        };
        Ok(Registry { models, default })
    }

    pub fn get(&self, name: &str) -> Option<&Arc<Model>> {
        self.models.get(name)
    }

    pub fn default_model(&self) -> &Arc<Model> {
        &self.models[&self.default]
    }

    pub fn default_name(&self) -> &str {
        &self.default
    }

    pub fn models(&self) -> impl Iterator<Item = &Arc<Model>> {
        self.models.values()
    }

    pub fn names(&self) -> String {
        names(&self.models)
    }
}

/// The model a deployment serves when a request names none, when it is there.
pub const PREFERRED_DEFAULT: &str = "si-pvi-conv";

fn names(models: &BTreeMap<String, Arc<Model>>) -> String {
    models.keys().cloned().collect::<Vec<_>>().join(", ")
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

/// ONNX Runtime is loaded once per process; every registry shares the one environment.
fn environment(lib: Option<&Path>) -> anyhow::Result<&'static Environment> {
    static ENV: OnceLock<Environment> = OnceLock::new();
    if let Some(env) = ENV.get() {
        return Ok(env);
    }
    let path = find_ort_lib(lib)?;
    let path = path.canonicalize().unwrap_or(path);
    let env = ort::init_from(&path)
        .with_context(|| format!("cannot load ONNX Runtime from {}; reinstall it with `{INSTALL_HINT}`", path.display()))?
        .with_name("pedcast")
        .build()
        .map_err(|e| anyhow::anyhow!("cannot create the ONNX Runtime environment: {e}"))?;
    Ok(ENV.get_or_init(|| env))
}

fn load_model(env: &Environment, path: &Path, pool_size: usize) -> anyhow::Result<Model> {
    let bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    let version: String = Sha256::digest(&bytes).iter().take(6).map(|b| format!("{b:02x}")).collect();
    let stem = path.file_stem().and_then(|s| s.to_str()).unwrap_or_default().to_string();
    let mut sessions = Vec::with_capacity(pool_size);
    for _ in 0..pool_size {
        sessions.push(build_session(env, &bytes).map_err(|e| anyhow::anyhow!("{}: ONNX Runtime cannot load it: {e}", path.display()))?);
    }
    let info = check_contract(&sessions[0], &stem, version).map_err(|e| anyhow::anyhow!("{}: breaks the pedcast contract v1: {e}", path.display()))?;
    Ok(Model { info, path: path.to_path_buf(), sessions: Mutex::new(sessions), returned: Condvar::new() })
}

// The builder's error type carries the builder and is neither Send nor Sync: it stays in here as ort::Error.
fn build_session(env: &Environment, bytes: &[u8]) -> ort::Result<Session> {
    Session::builder(env)?
        .with_optimization_level(GraphOptimizationLevel::All)?
        .with_intra_threads(1)?
        .with_inter_threads(1)?
        .with_intra_op_spinning(false)?
        .with_inter_op_spinning(false)?
        .commit_from_memory(bytes)
}

fn check_contract(session: &Session, stem: &str, version: String) -> Result<ModelInfo, String> {
    let names: Vec<&str> = session.inputs().iter().map(|i| i.name()).collect();
    for (name, rank) in INPUTS {
        let input = session.inputs().iter().find(|i| i.name() == name).ok_or_else(|| format!("input {name} is missing (inputs: {names:?})"))?;
        if input.dtype().tensor_type() != Some(TensorElementType::Float32) {
            return Err(format!("input {name} is {:?}, not float32", input.dtype()));
        }
        let shape = input.dtype().tensor_shape().map(|s| s.to_vec()).unwrap_or_default();
        if shape.len() != rank {
            return Err(format!("input {name} has rank {}, the contract says {rank}", shape.len()));
        }
        let fixed: &[(usize, i64)] = match name {
            "ped_obs" | "veh_obs" => &[(2, OBS_LEN as i64), (3, 2)],
            "veh_mask" => &[(2, OBS_LEN as i64)],
            _ => &[],
        };
        for &(axis, size) in fixed {
            if shape[axis] != size && shape[axis] != -1 {
                return Err(format!("input {name} has size {} on axis {axis}, the contract says {size}", shape[axis]));
            }
        }
    }
    if let Some(extra) = names.iter().find(|n| !INPUTS.iter().any(|(i, _)| i == *n)) {
        return Err(format!("input {extra} is not in the contract"));
    }
    let noise = session.inputs().iter().find(|i| i.name() == "noise").expect("checked");
    let k = noise.dtype().tensor_shape().map(|s| s[3]).unwrap_or(-1);
    if k <= 0 {
        return Err("the last axis of noise (K) must be static".into());
    }
    let pred = session.outputs().iter().find(|o| o.name() == "pred").ok_or("output pred is missing")?;
    let shape = pred.dtype().tensor_shape().map(|s| s.to_vec()).unwrap_or_default();
    if shape.len() != 5 || (shape[3] != PRED_LEN as i64 && shape[3] != -1) || (shape[4] != 2 && shape[4] != -1) {
        return Err(format!("output pred has shape {shape:?}, the contract says [B, S, N, {PRED_LEN}, 2]"));
    }

    let meta = session.metadata().map_err(|e| format!("cannot read metadata: {e}"))?;
    let get = |key: &str| meta.custom(key).ok_or_else(|| format!("metadata {key} is missing"));
    let flag = |key: &str| match get(key)?.as_str() {
        "true" => Ok(true),
        "false" => Ok(false),
        other => Err(format!("metadata {key} is {other:?}, not true or false")),
    };
    let expect = |key: &str, want: &str| match get(key)? {
        v if v == want => Ok(()),
        v => Err(format!("metadata {key} is {v:?}, the contract says {want:?}")),
    };
    expect("pedcast.contract", CONTRACT_VERSION)?;
    expect("pedcast.model", stem)?;
    expect("pedcast.obs_len", &OBS_LEN.to_string())?;
    expect("pedcast.pred_len", &PRED_LEN.to_string())?;
    let dt = get("pedcast.dt")?;
    if dt.parse::<f64>().map_or(true, |v| (v - DT).abs() > 1e-9) {
        return Err(format!("metadata pedcast.dt is {dt:?}, the contract says \"{DT}\""));
    }
    Ok(ModelInfo {
        name: stem.to_string(),
        version,
        description: get("pedcast.description")?,
        uses_vehicles: flag("pedcast.uses_vehicles")?,
        uses_social: flag("pedcast.uses_social")?,
        stochastic: flag("pedcast.stochastic")?,
        obs_len: OBS_LEN,
        pred_len: PRED_LEN,
        dt: DT,
        trained_on: get("pedcast.trained_on")?,
        noise_dim: k as usize,
    })
}
