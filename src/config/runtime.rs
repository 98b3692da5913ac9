//! Where the models and ONNX Runtime come from, and how many sessions run: the flags every command that loads
//! models shares.

use std::path::PathBuf;

use clap::Args;

use crate::engine::models::RuntimeOptions;
use crate::predict::PredictorConfig;

#[derive(Debug, Clone, Args)]
pub struct RuntimeArgs {
    /// Folder whose `*.onnx` files are the models (not its subfolders).
    #[arg(long, env = "PEDCAST_MODELS_DIR", default_value = "models")]
    pub models_dir: PathBuf,
    /// The ONNX Runtime library (libonnxruntime.so of the version in scripts/ort-version); else ORT_DYLIB_PATH,
    /// else .ort/ (see scripts/fetch-ort.sh).
    #[arg(long, env = "PEDCAST_ORT_LIB")]
    pub ort_lib: Option<PathBuf>,
    /// Model for requests that name none [default: si-pvi-conv-vel-latent (the rule of models/MODELS.md), else the
    /// first model by name].
    #[arg(long, env = "PEDCAST_DEFAULT_MODEL")]
    pub default_model: Option<String>,
    /// Model for sessions that name none; it must draw joint worlds [default: si-pvi-conv-vel-joint (the rule of
    /// models/MODELS.md), else the first joint model by name, else the default model].
    #[arg(long, env = "PEDCAST_DEFAULT_JOINT_MODEL")]
    pub default_joint_model: Option<String>,
    /// Model that answers, in the default's place, scenes that name no model and have more than --crowd-above
    /// pedestrians, or more than the default may take (it must be a neighbourhood model) [default: the default's
    /// neighbourhood variant, si-pvi-conv-vel-latent-k8 for the default of models/MODELS.md, where loaded].
    #[arg(long, env = "PEDCAST_CROWD_MODEL")]
    pub crowd_model: Option<String>,
    /// Scenes that name no model go to the crowd model above this many pedestrians; 0: never (a crowd too large
    /// for the default is then refused, naming the neighbourhood models).
    #[arg(long, env = "PEDCAST_CROWD_ABOVE", default_value_t = crate::engine::registry::CROWD_ABOVE_PEDESTRIANS)]
    pub crowd_above: usize,
    /// ONNX Runtime sessions per model, which is also how many inferences run at once [default: cores].
    #[arg(long, env = "PEDCAST_POOL_SIZE")]
    pub pool_size: Option<usize>,
    /// Log and leave out model files that break the contract instead of refusing to start.
    #[arg(long, env = "PEDCAST_SKIP_INVALID_MODELS")]
    pub skip_invalid_models: bool,
}

impl RuntimeArgs {
    pub fn pool_size(&self) -> usize {
        self.pool_size.unwrap_or_else(PredictorConfig::default_concurrency).max(1)
    }

    pub fn runtime_options(&self) -> RuntimeOptions {
        RuntimeOptions {
            models_dir: self.models_dir.clone(),
            ort_lib: self.ort_lib.clone(),
            pool_size: self.pool_size(),
            parallel_threads: 1,
            default_model: self.default_model.clone(),
            default_joint_model: self.default_joint_model.clone(),
            crowd_model: self.crowd_model.clone(),
            crowd_above: self.crowd_above,
            skip_invalid_models: self.skip_invalid_models,
        }
    }
}
