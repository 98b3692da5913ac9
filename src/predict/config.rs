//! What the core is configured with: the scene limits, every gate of `schedule`, and batching (`batch`).

use std::time::Duration;

use crate::engine::ModelInfo;
use crate::validate::Limits;

#[derive(Debug, Clone)]
pub struct PredictorConfig {
    pub limits: Limits,
    /// Requests between their parsed body and their answer, over both transports (`--max-in-flight`).
    pub max_in_flight: usize,
    /// Inferences at once; one per core keeps every core busy without oversubscribing.
    pub concurrency: usize,
    /// Requests admitted beyond those running.
    pub queue_capacity: usize,
    pub queue_timeout: Duration,
    /// Longest inference; a run still going is stopped and answered `inference_timeout`.
    pub inference_timeout: Option<Duration>,
    /// Most pair-samples (`SceneTensors::cost`) running at once: what bounds the memory of inference whatever
    /// the core count, while cheap scenes still run side by side.
    pub max_running_cost: u64,
    /// A scene of at least this many pair-samples runs on the engine's parallel runner when every inference slot
    /// is free and nothing waits; 0 = never.
    pub parallel_min_cost: u64,
    pub batching: BatchConfig,
    pub sessions: super::session::SessionLimits,
}

impl PredictorConfig {
    pub const DEFAULT_MAX_IN_FLIGHT: usize = 256;
    pub const DEFAULT_QUEUE_CAPACITY: usize = 64;
    pub const DEFAULT_QUEUE_TIMEOUT: Duration = Duration::from_secs(2);
    /// One costliest legal scene (`Limits::DEFAULT.max_scene_cost`) at a time.
    pub const DEFAULT_MAX_RUNNING_COST: u64 = Limits::DEFAULT.max_scene_cost;
    /// A safety net, not a budget: the scene limits keep the costliest legal scene of the slowest model
    /// (social-lstm) well under it.
    pub const DEFAULT_INFERENCE_TIMEOUT: Duration = Duration::from_secs(30);
    /// About 5 ms of the pairwise models on one thread (si-pvi-conv: the crowded scene, 570,000, takes ~39 ms):
    /// below it, waking a second thread costs more than it saves.
    pub const DEFAULT_PARALLEL_MIN_COST: u64 = 100_000;

    /// One inference per core.
    pub fn default_concurrency() -> usize {
        std::thread::available_parallelism().map_or(1, |n| n.get())
    }
}

impl Default for PredictorConfig {
    fn default() -> Self {
        Self {
            limits: Limits::DEFAULT,
            max_in_flight: Self::DEFAULT_MAX_IN_FLIGHT,
            concurrency: Self::default_concurrency(),
            queue_capacity: Self::DEFAULT_QUEUE_CAPACITY,
            queue_timeout: Self::DEFAULT_QUEUE_TIMEOUT,
            inference_timeout: Some(Self::DEFAULT_INFERENCE_TIMEOUT),
            max_running_cost: Self::DEFAULT_MAX_RUNNING_COST,
            parallel_min_cost: 0,
            batching: BatchConfig::OFF,
            sessions: super::session::SessionLimits::DEFAULT,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BatchConfig {
    /// Most scenes in one run; 1 turns batching off.
    pub max_scenes: usize,
    /// `max_scenes` applies only to the models whose batched answers are the bits of their answers alone
    /// (`ModelInfo::batch_exact`, models/batching.json); the others run each scene alone. The server's default;
    /// an explicit `--batch-max-scenes` applies to every model.
    pub exact_only: bool,
    /// Most padded pedestrian rows (scenes × the batch's largest N) in one run: bounds what padding wastes.
    pub max_pedestrians: usize,
    /// How long a leader whose batch is not full waits for more scenes before it runs; zero runs at once with
    /// whatever is waiting.
    pub max_wait: Duration,
}

impl BatchConfig {
    pub const OFF: BatchConfig = BatchConfig { max_scenes: 1, exact_only: false, ..Self::DEFAULT };
    /// The server's default (`--batch-max-scenes` absent, and friends): batches of up to 8 scenes for the models
    /// whose batched answers are exact, none for the others.
    pub const DEFAULT: BatchConfig = BatchConfig { max_scenes: 8, exact_only: true, max_pedestrians: 256, max_wait: Duration::ZERO };

    /// Most scenes in one run of `model`: 1 (each scene alone) for a model not batched.
    pub fn max_scenes_for(&self, model: &ModelInfo) -> usize {
        match self.exact_only && !model.batch_exact {
            true => 1,
            false => self.max_scenes,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::engine::ModelInfo;

    fn info(batch_exact: bool) -> ModelInfo {
        let mut m: ModelInfo = serde_json::from_value(serde_json::json!({
            "name": "m", "version": "v", "description": "", "uses_vehicles": true, "uses_social": true, "stochastic": true,
            "obs_len": 8, "pred_len": 12, "dt": 0.4, "trained_on": "none", "noise_dim": 24, "mode_temperature": 1.0,
            "mode_distance_weight": 0.0, "scene_noise_dim": 0, "joint": false, "neighbours": 0, "vehicle_neighbours": 0
        }))
        .unwrap();
        m.batch_exact = batch_exact;
        m
    }

    #[test]
    fn by_default_only_exact_models_are_batched_and_an_explicit_size_is_for_every_model() {
        assert_eq!(BatchConfig::DEFAULT.max_scenes_for(&info(true)), 8);
        assert_eq!(BatchConfig::DEFAULT.max_scenes_for(&info(false)), 1);
        let explicit = BatchConfig { max_scenes: 4, exact_only: false, ..BatchConfig::DEFAULT };
        assert_eq!((explicit.max_scenes_for(&info(true)), explicit.max_scenes_for(&info(false))), (4, 4));
        assert_eq!(BatchConfig::OFF.max_scenes_for(&info(true)), 1);
    }
}
