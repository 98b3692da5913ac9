//! The models a server has loaded, by name, and which one answers requests that name none. The registry does
//! not know how a model runs: it holds engines (`engine::Engine`), so the core resolves names and lists models
//! the same way whether they run on ONNX Runtime (`model::load`) or on a test's own engine.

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

    /// The model a request names, or the default when it names none.
    pub fn resolve(&self, name: Option<&str>) -> Result<&Arc<dyn Engine>, PredictError> {
        match name {
            None => Ok(self.default_model()),
            Some(name) => self.get(name).ok_or_else(|| PredictError::UnknownModel { name: name.to_string(), available: self.names().join(", ") }),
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
        Catalog { default: &self.default, models: self.models().map(|m| m.info()).collect() }
    }
}
