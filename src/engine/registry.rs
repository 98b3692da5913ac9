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
/// The model a session that names none is opened with, when it is there: the joint model (its samples are
/// worlds, `ModelInfo::joint`) that the rule in models/MODELS.md ("The default for joint use") picks.
pub const PREFERRED_JOINT_DEFAULT: &str = "si-pvi-conv-vel-joint";
/// The suffix of the default's neighbourhood variant (models/MODELS.md), which crowds go to unless told otherwise.
pub const CROWD_SIBLING_SUFFIX: &str = "-k8";
/// Scenes with more pedestrians than this that name no model go to the crowd model (`Registry::with_crowd`): more
/// than any DUT select or val window holds (their largest 28 and 35), so no figure measured there changes, and
/// where the full-pair default costs two to three times its sibling (bench/crowds.md; docs/configuration.md,
/// "Crowds", has what the route gives up on DUT's crowded windows).
pub const CROWD_ABOVE_PEDESTRIANS: usize = 64;

pub struct Registry {
    models: BTreeMap<String, Arc<dyn Engine>>,
    default: String,
    /// For uses that read sample s of every pedestrian together (sessions): a joint model, if one is loaded.
    joint_default: Option<String>,
    /// Where crowds that name no model go, if anywhere.
    crowd: Option<CrowdRoute>,
}

/// The model that answers, in the default's place, a scene that names no model and is a crowd: more pedestrians
/// than `above`, or more than the default may take at all (`too_many_pairs`, `scene_too_costly`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CrowdRoute {
    pub model: String,
    pub above_pedestrians: usize,
}

/// The model list as clients see it (`GET /v1/models`, `pedcast models`).
#[derive(Debug, Serialize)]
pub struct Catalog<'a> {
    pub default: &'a str,
    /// The model a session that names none gets (a joint one); absent when no joint model is loaded.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub default_joint: Option<&'a str>,
    /// Where crowds that name no model go instead of the default; absent when nowhere.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub crowd: Option<&'a CrowdRoute>,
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
        let joint = |name: &str| models.get(name).is_some_and(|m| m.info().joint);
        let joint_default = if joint(PREFERRED_JOINT_DEFAULT) { Some(PREFERRED_JOINT_DEFAULT.to_string()) } else { models.keys().find(|n| joint(n)).cloned() };
        Ok(Registry { models, default, joint_default, crowd: None })
    }

    /// Where crowds that name no model go: `name`, a neighbourhood model (`ModelInfo::is_neighbourhood`), else the
    /// default's neighbourhood variant (its name and `CROWD_SIBLING_SUFFIX`) where loaded; nowhere when `above` is
    /// 0, when it is the default itself, or, without a name, no such variant is loaded.
    pub fn with_crowd(mut self, name: Option<&str>, above: usize) -> anyhow::Result<Registry> {
        let sibling = format!("{}{CROWD_SIBLING_SUFFIX}", self.default);
        let neighbourhood = |name: &str| self.models.get(name).is_some_and(|m| m.info().is_neighbourhood());
        self.crowd = match (name, above) {
            (_, 0) => None,
            (Some(name), _) if name == self.default => None,
            (Some(name), _) if neighbourhood(name) => Some(CrowdRoute { model: name.to_string(), above_pedestrians: above }),
            (Some(name), _) if self.models.contains_key(name) => {
                bail!(
                    "the crowd model {name:?} pairs each pedestrian with every agent (neighbours 0); name a neighbourhood model ({})",
                    self.neighbourhood_models().join(", ")
                )
            }
            (Some(name), _) => bail!("the crowd model {name:?} is not among the loaded models ({})", self.names().join(", ")),
            (None, _) if neighbourhood(&sibling) => Some(CrowdRoute { model: sibling, above_pedestrians: above }),
            (None, _) => None,
        };
        Ok(self)
    }

    pub fn crowd_route(&self) -> Option<&CrowdRoute> {
        self.crowd.as_ref()
    }

    /// The crowd model and the pedestrians a scene needs more than to go to it (`with_crowd`).
    pub fn crowd(&self) -> Option<(&Arc<dyn Engine>, usize)> {
        self.crowd.as_ref().map(|c| (&self.models[&c.model], c.above_pedestrians))
    }

    /// `name` as the model that sessions naming none get; it must be loaded and joint.
    pub fn with_joint_default(mut self, name: Option<&str>) -> anyhow::Result<Registry> {
        match name {
            None => {}
            Some(name) if self.models.get(name).is_some_and(|m| m.info().joint) => self.joint_default = Some(name.to_string()),
            Some(name) if self.models.contains_key(name) => bail!("the default joint model {name:?} does not draw joint worlds (its joint is false)"),
            Some(name) => bail!("the default joint model {name:?} is not among the loaded models ({})", self.names().join(", ")),
        }
        Ok(self)
    }

    /// The model for a use that reads the samples as joint worlds: the one named, else the joint default, else
    /// the default.
    pub fn resolve_joint(&self, name: Option<&str>) -> Result<&Arc<dyn Engine>, PredictError> {
        match (name, &self.joint_default) {
            (None, Some(joint)) => Ok(&self.models[joint]),
            _ => self.resolve(name),
        }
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

    pub fn joint_default_name(&self) -> Option<&str> {
        self.joint_default.as_deref()
    }

    /// By name.
    pub fn models(&self) -> impl Iterator<Item = &Arc<dyn Engine>> {
        self.models.values()
    }

    /// The loaded models that pair each pedestrian with its nearest agents only (`ModelInfo::is_neighbourhood`),
    /// which the errors of a crowd too costly for a full-pair model name.
    pub fn neighbourhood_models(&self) -> Vec<String> {
        self.models().filter(|m| m.info().is_neighbourhood()).map(|m| m.info().name.clone()).collect()
    }

    /// By name.
    pub fn names(&self) -> Vec<&str> {
        self.models.keys().map(String::as_str).collect()
    }

    pub fn catalog(&self) -> Catalog<'_> {
        Catalog {
            default: &self.default,
            default_joint: self.joint_default.as_deref(),
            crowd: self.crowd.as_ref(),
            models: self.models().map(|m| m.info()).collect(),
            last_reload: None,
        }
    }
}
