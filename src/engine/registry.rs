//! The models a server has loaded, by name, and which one answers requests that name none. The registry does
//! not know how a model runs: it holds engines (`engine::Engine`), so the core resolves names and lists models
//! the same way whether they run on ONNX Runtime (`models::load`) or on a test's own engine.

use std::collections::BTreeMap;
use std::sync::Arc;

use anyhow::bail;
use serde::Serialize;

use crate::engine::{Engine, ModelInfo};
use crate::error::PredictError;

/// The model a deployment serves when a request names none, when it is there: the one the rule in
/// models/MODELS.md ("The default model") picks, which a test applies to that file's table.
pub const PREFERRED_DEFAULT: &str = "si-pvi-conv-vel-latent";

pub struct Registry {
    models: BTreeMap<String, Arc<dyn Engine>>,
    default: String,
}

/// The model list as clients see it (`GET /v1/models`, `pedcast models`).
#[derive(Debug, Serialize)]
pub struct Catalog<'a> {
    pub default: &'a str,
    pub models: Vec<&'a ModelInfo>,
    /// The outcome of the last reload (SIGHUP), if there was one.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub last_reload: Option<&'a ReloadStatus>,
}

/// What the last reload of the models folder did; on failure the models in service are the ones before it.
#[derive(Debug, Clone, Serialize)]
pub struct ReloadStatus {
    pub ok: bool,
    /// When it finished, Unix seconds.
    pub at: f64,
    /// New or changed files loaded, as `name@version`.
    pub loaded: Vec<String>,
    /// Models kept as they were.
    pub kept: usize,
    pub removed: Vec<String>,
    /// Why it failed, naming the file.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
}

impl Registry {
    /// `default`: the model for requests that name none; it must be among `models`. Without one,
    /// `PREFERRED_DEFAULT` where loaded, else the first model by name.
    pub fn new(models: Vec<Arc<dyn Engine>>, default: Option<&str>) -> anyhow::Result<Registry> {
        let models: BTreeMap<String, Arc<dyn Engine>> = models.into_iter().map(|m| (m.info().name.clone(), m)).collect();
        let Some(first) = models.keys().next().cloned() else {
            bail!("no models to serve");
        };
        let default = match default {
            Some(name) if models.contains_key(name) => name.to_string(),
            Some(name) => bail!("the default model {name:?} is not among the loaded models ({})", models.keys().cloned().collect::<Vec<_>>().join(", ")),
            None if models.contains_key(PREFERRED_DEFAULT) => PREFERRED_DEFAULT.to_string(),
            None => {
                tracing::warn!("model {PREFERRED_DEFAULT} is not loaded; the default model is {first}");
                first
            }
        };
        Ok(Registry { models, default })
    }

    pub fn get(&self, name: &str) -> Option<&Arc<dyn Engine>> {
        self.models.get(name)
    }

    /// A model by name, or by `name@version` to be sure which file answers (any prefix of at least 4 of the
    /// version's hex digits, as `GET /v1/models` reports it); the default without a name.
    pub fn resolve(&self, name: Option<&str>) -> Result<&Arc<dyn Engine>, PredictError> {
        let Some(name) = name else { return Ok(self.default_model()) };
        let (name, wanted) = match name.split_once('@') {
            Some((name, version)) => (name, Some(version)),
            None => (name, None),
        };
        let model = self.get(name).ok_or_else(|| PredictError::UnknownModel { name: name.to_string(), available: self.names().join(", ") })?;
        match wanted {
            Some(v) if v.len() < 4 || !model.info().version.starts_with(v) => {
                Err(PredictError::ModelVersionNotLoaded { name: name.to_string(), wanted: v.to_string(), loaded: model.info().version.clone() })
            }
            _ => Ok(model),
        }
    }

    pub fn default_model(&self) -> &Arc<dyn Engine> {
        &self.models[&self.default]
    }

    pub fn default_name(&self) -> &str {
        &self.default
    }

    /// By name.
    pub fn models(&self) -> impl Iterator<Item = &Arc<dyn Engine>> {
        self.models.values()
    }

    /// By name.
    pub fn names(&self) -> Vec<&str> {
        self.models.keys().map(String::as_str).collect()
    }

    pub fn catalog(&self) -> Catalog<'_> {
        Catalog { default: &self.default, models: self.models().map(|m| m.info()).collect(), last_reload: None }
    }
}
