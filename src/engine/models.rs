//! The models folder: every `*.onnx` in it loaded and checked against the contract into a registry, at start and
//! again on a reload (where files whose contents did not change keep their loaded model).

use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{bail, Context};

use super::batching::BatchingTable;
use super::checks::Checks;
use super::onnx::{version_of, Loader, OrtModel};
use super::registry::Registry;
use super::Engine;

#[derive(Debug, Clone)]
pub struct RuntimeOptions {
    pub models_dir: PathBuf,
    pub ort_lib: Option<PathBuf>,
    pub pool_size: usize,
    /// Intra-op threads of each model's parallel session (for large scenes while the cores are idle); 1 = none.
    pub parallel_threads: usize,
    pub default_model: Option<String>,
    /// For sessions that name no model: a joint one (`Registry::with_joint_default`).
    pub default_joint_model: Option<String>,
    /// Where crowds that name no model go (`Registry::with_crowd`): that model, or the default's neighbourhood
    /// variant; and the pedestrians a scene must have more than (0: nowhere).
    pub crowd_model: Option<String>,
    pub crowd_above: usize,
    /// Log and leave out a file that breaks the contract instead of refusing to start.
    pub skip_invalid_models: bool,
}

impl RuntimeOptions {
    /// The registry of `models`, with its defaults and crowd route as these options say.
    fn registry(&self, models: Vec<Arc<dyn Engine>>) -> anyhow::Result<Registry> {
        Registry::new(models, self.default_model.as_deref())?
            .with_joint_default(self.default_joint_model.as_deref())?
            .with_crowd(self.crowd_model.as_deref(), self.crowd_above)
    }
}

/// Loads every `*.onnx` directly in `models_dir` (not its subfolders: benchmarks/ holds per-split models that are
/// not served), each checked against the contract, each with `pool_size` sessions.
pub fn load(opts: &RuntimeOptions) -> anyhow::Result<Registry> {
    load_files(opts, model_files(&opts.models_dir)?)
}

/// Loads only the model `name` names, else the one `load` would make the default, so that an offline command
/// answering with one model does not pay for loading them all. A name that is not a file of the folder loads
/// every model, so that the answer is the API's `unknown_model` with the list of the others.
pub fn load_one(opts: &RuntimeOptions, name: Option<&str>) -> anyhow::Result<Registry> {
    let files = model_files(&opts.models_dir)?;
    let stem = |p: &PathBuf| p.file_stem().and_then(|s| s.to_str()).map(str::to_string);
    let stems: Vec<String> = files.iter().filter_map(stem).collect();
    // The registry's own choice of default (registry::Registry::new), made from the file names before loading.
    // A pinned `name@version` is the file `name` (the registry checks the version).
    let wanted = name
        .map(|n| n.split_once('@').map_or(n, |(n, _)| n))
        .or(opts.default_model.as_deref())
        .map(str::to_string)
        .or_else(|| stems.iter().find(|s| *s == crate::engine::registry::PREFERRED_DEFAULT).or(stems.first()).cloned());
    match wanted {
        Some(wanted) if stems.contains(&wanted) => {
            // One model: a session default of another (a joint model) is not loaded, and an offline command opens
            // none; but a scene that names no model may be a crowd, which the server answers with the crowd model.
            let crowd = match name {
                None => opts.crowd_model.clone().unwrap_or_else(|| format!("{wanted}{}", crate::engine::registry::CROWD_SIBLING_SUFFIX)),
                Some(_) => String::new(),
            };
            let opts = RuntimeOptions { default_model: Some(wanted.clone()), default_joint_model: None, ..opts.clone() };
            load_files(&opts, files.into_iter().filter(|p| stem(p).is_some_and(|s| s == wanted || s == crowd)).collect())
        }
        _ => load_files(opts, files),
    }
}

/// The model with `batch_exact` as the folder's batching table says (false without one).
fn batching(model: OrtModel, table: Option<&BatchingTable>) -> OrtModel {
    let exact = table.is_some_and(|t| t.exact(model.info()));
    model.with_batch_exact(exact)
}

/// Every `*.onnx` directly in `dir`, by name.
fn model_files(dir: &Path) -> anyhow::Result<Vec<PathBuf>> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("cannot read the models folder {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_file() && p.extension().is_some_and(|e| e == "onnx"))
        .collect();
    files.sort();
    Ok(files)
}

fn load_files(opts: &RuntimeOptions, files: Vec<PathBuf>) -> anyhow::Result<Registry> {
    let loader = Loader::new(opts.ort_lib.as_deref(), opts.parallel_threads)?;
    let (table, checks) = (BatchingTable::read(&opts.models_dir), Checks::read(&opts.models_dir));
    let mut models: Vec<Arc<dyn Engine>> = Vec::new();
    for (path, loaded) in files.iter().zip(loader.load_all(&files, opts.pool_size, opts.parallel_threads)) {
        match loaded.map(|m| batching(m, table.as_ref()).with_checks(&checks)) {
            Ok(model) => {
                tracing::info!(model = %model.info().name, version = %model.info().version, sessions = opts.pool_size, batch_exact = model.info().batch_exact, "loaded model");
                models.push(Arc::new(model));
            }
            Err(e) if opts.skip_invalid_models => tracing::error!("skipping {}: {e:#}", path.display()),
            Err(e) => return Err(e),
        }
    }
    if models.is_empty() {
        bail!("no usable *.onnx model in {}", opts.models_dir.display());
    }
    opts.registry(models)
}

/// What a reload changed.
pub struct Reloaded {
    pub registry: Registry,
    /// Models loaded from new or changed files, as `name@version`.
    pub loaded: Vec<String>,
    /// Models kept as they were (same file contents).
    pub kept: usize,
    /// Models whose file is gone.
    pub removed: Vec<String>,
}

/// The models folder again, next to the registry in service: files whose contents did not change keep their
/// loaded model (its sessions, and its `batch_exact`: the batching table is read for the others), new and changed
/// ones are loaded and checked against the contract. Any file that fails fails the whole reload (unless
/// `skip_invalid_models`), so that the caller keeps the old set.
pub fn reload(opts: &RuntimeOptions, current: &Registry) -> anyhow::Result<Reloaded> {
    let loader = Loader::new(opts.ort_lib.as_deref(), opts.parallel_threads)?;
    let (table, checks) = (BatchingTable::read(&opts.models_dir), Checks::read(&opts.models_dir));
    let (mut models, mut loaded, mut kept): (Vec<Arc<dyn Engine>>, Vec<String>, usize) = (Vec::new(), Vec::new(), 0);
    let mut changed = Vec::new();
    for path in model_files(&opts.models_dir)? {
        let stem = path.file_stem().and_then(|s| s.to_str()).unwrap_or_default();
        let bytes = std::fs::read(&path).with_context(|| format!("cannot read {}", path.display()))?;
        match current.get(stem).filter(|m| m.info().version == version_of(&bytes)) {
            Some(same) => {
                models.push(same.clone());
                kept += 1;
            }
            None => changed.push(path),
        }
    }
    for (path, model) in changed.iter().zip(loader.load_all(&changed, opts.pool_size, opts.parallel_threads)) {
        match model.map(|m| batching(m, table.as_ref()).with_checks(&checks)) {
            Ok(model) => {
                loaded.push(format!("{}@{}", model.info().name, model.info().version));
                models.push(Arc::new(model));
            }
            Err(e) if opts.skip_invalid_models => tracing::error!("skipping {}: {e:#}", path.display()),
            Err(e) => return Err(e),
        }
    }
    if models.is_empty() {
        bail!("no usable *.onnx model in {}", opts.models_dir.display());
    }
    let removed = current.names().into_iter().filter(|n| !models.iter().any(|m| m.info().name == *n)).map(str::to_string).collect();
    let registry = opts.registry(models)?;
    Ok(Reloaded { registry, loaded, kept, removed })
}
