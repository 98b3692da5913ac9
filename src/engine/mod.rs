//! The seam between the core and whatever runs a model graph: the core hands an engine the contract's input
//! tensors and gets `pred` back. ONNX Runtime is one engine (`onnx::OrtModel`); the core's unit tests run on a
//! small engine of their own, so that admission, queueing and assembly are tested without model files.

pub mod batching;
pub mod checks;
mod contract_check;
mod deadline;
pub mod heap;
pub mod models;
pub mod neighbours;
pub mod onnx;
pub mod registry;

use std::time::Instant;

use serde::{Deserialize, Serialize};

use crate::contract::{OBS_LEN, PRED_LEN};

/// What a client may know about a model.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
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
    /// What to use the model for (`pedcast.use_for`, optional): models/MODELS.md's "Which model for what".
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub use_for: Option<String>,
    /// How its modes' probabilities are made (`modes::calibrated`, fitted on DUT select: models/MODELS.md,
    /// "Modes"): the temperature T of the shares (`pedcast.mode_temperature`, 1 when absent) and the weight w of
    /// each mode's distance from the likeliest (`pedcast.mode_distance_weight`, 0 when absent).
    pub mode_temperature: f64,
    pub mode_distance_weight: f64,
    /// How its conflicts' sample shares become probabilities (`pedcast.conflict_calibration`, fitted on DUT select:
    /// models/MODELS.md, "Conflicts"); none: the raw shares are answered as the probabilities.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub conflict_calibration: Option<crate::conflicts::ConflictCalibration>,
    /// Each step's variance scale of the `gaussian` answer (`pedcast.gaussian_scale`, fitted on DUT select so that
    /// its 90% ellipses hold 90% there: models/MODELS.md, "Ellipses"); none: the samples' own covariance.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gaussian_scale: Option<[f64; crate::contract::PRED_LEN]>,
    /// What those calibrations were checked against on DUT val, for this file version (`models/checks.json`);
    /// none: not checked.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub checked_on_val: Option<checks::ValChecks>,
    /// How many of the last components of each noise row are one draw per sample of the scene, the same for
    /// every pedestrian (contract v1.1, `pedcast.scene_noise_dim`; 0 for v1 files).
    pub scene_noise_dim: usize,
    /// Whether sample s of every pedestrian is one joint world of the scene (`pedcast.joint`; false for v1).
    pub joint: bool,
    /// How many nearest pedestrians and vehicles each pedestrian's interactions see (contract v1.2,
    /// `pedcast.neighbours` and `pedcast.vehicle_neighbours`); 0: all of them, as before v1.2.
    pub neighbours: usize,
    pub vehicle_neighbours: usize,
    /// Whether it reads the vehicles' plans (contract v1.3, `pedcast.uses_plans`: inputs `veh_future` and
    /// `veh_future_mask`); a plan-blind model's forecast is the same whatever the plans.
    #[serde(default)]
    pub uses_plans: bool,
    /// Whether its file is given each pedestrian's neighbours as inputs (contract v1.3, `pedcast.neighbour_input`:
    /// `ped_neighbours` and `veh_neighbours`), which the engine fills from the scene (`neighbours`); not served, as
    /// no client sends them.
    #[serde(skip)]
    pub neighbour_input: bool,
    /// Whether a scene batched with others gets the bits it gets alone, on every composition of the grid that
    /// models/batching.json records for this file's version and this ONNX Runtime (`batching`): the server
    /// batches only such models by default.
    #[serde(default)]
    pub batch_exact: bool,
}

impl ModelInfo {
    /// The agents it pairs each pedestrian with, which a scene's cost counts (`Work`).
    pub fn interactions(&self) -> crate::validate::Interactions {
        use crate::validate::Partners;
        crate::validate::Interactions {
            pedestrians: Partners::of(self.uses_social, self.neighbours),
            vehicles: Partners::of(self.uses_vehicles, self.vehicle_neighbours),
            plans: self.uses_plans,
        }
    }

    /// Whether it pairs each pedestrian with its nearest agents only (contract v1.2).
    pub fn is_neighbourhood(&self) -> bool {
        self.neighbours > 0 || self.vehicle_neighbours > 0
    }

    pub fn mode_calibration(&self) -> crate::modes::ModeCalibration {
        crate::modes::ModeCalibration { temperature: self.mode_temperature, distance_weight: self.mode_distance_weight }
    }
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
    /// v1.3's plan inputs, for a model that reads plans (`ModelInfo::uses_plans`); None: no vehicle has a plan
    /// (the engine feeds masks of 0).
    pub plans: Option<PlanInput<'a>>,
}

/// The vehicles' plans for the same B and M: `veh_future` [B, M, 12, 2], `veh_future_mask` [B, M, 12].
#[derive(Clone, Copy)]
pub struct PlanInput<'a> {
    pub veh_future: &'a [f32],
    pub veh_future_mask: &'a [f32],
}

/// `PlanInput` with its own buffers.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct OwnedPlans {
    pub veh_future: Vec<f32>,
    pub veh_future_mask: Vec<f32>,
}

impl OwnedPlans {
    /// Plans of `rows` vehicle rows, none given yet.
    pub fn none(rows: usize) -> OwnedPlans {
        OwnedPlans { veh_future: vec![0.0; rows * PRED_LEN * 2], veh_future_mask: vec![0.0; rows * PRED_LEN] }
    }

    pub fn as_input(&self) -> PlanInput<'_> {
        PlanInput { veh_future: &self.veh_future, veh_future_mask: &self.veh_future_mask }
    }
}

impl ModelInput<'_> {
    /// Every buffer has the length its shape needs (K = `noise_dim`); engines check this before they run.
    pub fn check(&self, noise_dim: usize) -> Result<(), EngineError> {
        let want = [
            ("ped_obs", self.ped_obs.len(), self.b * self.n * OBS_LEN * 2),
            ("ped_mask", self.ped_mask.len(), self.b * self.n),
            ("veh_obs", self.veh_obs.len(), self.b * self.m * OBS_LEN * 2),
            ("veh_mask", self.veh_mask.len(), self.b * self.m * OBS_LEN),
            ("noise", self.noise.len(), self.b * self.s * self.n * noise_dim),
        ];
        let plans = self.plans.map(|p| {
            [("veh_future", p.veh_future.len(), self.b * self.m * PRED_LEN * 2), ("veh_future_mask", p.veh_future_mask.len(), self.b * self.m * PRED_LEN)]
        });
        match want.into_iter().chain(plans.into_iter().flatten()).find(|(_, got, expected)| got != expected) {
            Some((input, got, expected)) => Err(EngineError::InputSize { input, got, expected }),
            None => Ok(()),
        }
    }

    /// The shape `pred` must have for these inputs.
    pub fn pred_shape(&self) -> [usize; 5] {
        [self.b, self.s, self.n, PRED_LEN, 2]
    }
}

/// `ModelInput` with its own buffers: raw tensors a client sent (the Open Inference Protocol, `v2`), on their way
/// to the blocking pool.
#[derive(Debug, Clone, PartialEq)]
pub struct OwnedModelInput {
    pub b: usize,
    pub n: usize,
    pub m: usize,
    pub s: usize,
    pub ped_obs: Vec<f32>,
    pub ped_mask: Vec<f32>,
    pub veh_obs: Vec<f32>,
    pub veh_mask: Vec<f32>,
    pub noise: Vec<f32>,
    pub plans: Option<OwnedPlans>,
}

impl OwnedModelInput {
    pub fn as_input(&self) -> ModelInput<'_> {
        ModelInput {
            b: self.b,
            n: self.n,
            m: self.m,
            s: self.s,
            ped_obs: &self.ped_obs,
            ped_mask: &self.ped_mask,
            veh_obs: &self.veh_obs,
            veh_mask: &self.veh_mask,
            noise: &self.noise,
            plans: self.plans.as_ref().map(OwnedPlans::as_input),
        }
    }
}

pub use crate::error::EngineError;

/// A loaded model. Implementations are shared across threads and may block: the core calls `run` on its
/// blocking pool and bounds how many run at once.
pub trait Engine: Send + Sync {
    fn info(&self) -> &ModelInfo;

    /// `pred` [B, S, N, 12, 2], row-major, for the inputs; a run still going at `deadline` is stopped and
    /// fails with `DeadlineExceeded`.
    fn run_until(&self, input: &ModelInput, deadline: Option<Instant>) -> Result<Vec<f32>, EngineError>;

    /// `run_until` without a deadline.
    fn run(&self, input: &ModelInput) -> Result<Vec<f32>, EngineError> {
        self.run_until(input, None)
    }

    /// Threads `run_parallel_until` runs a graph on; 1 when the engine has no parallel runner.
    fn parallelism(&self) -> usize {
        1
    }

    /// `run_until` on `parallelism()` threads, for a large scene while the other cores are idle: the caller
    /// holds that many inference slots.
    fn run_parallel_until(&self, input: &ModelInput, deadline: Option<Instant>) -> Result<Vec<f32>, EngineError> {
        self.run_until(input, deadline)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn inputs_are_checked_against_their_shapes() {
        let (ped, mask, veh, vmask, noise) = (vec![0.0; 2 * 16], vec![1.0; 2], vec![0.0; 16], vec![0.0; 8], vec![0.0; 3 * 2 * 5]);
        let x = ModelInput { b: 1, n: 2, m: 1, s: 3, ped_obs: &ped, ped_mask: &mask, veh_obs: &veh, veh_mask: &vmask, noise: &noise, plans: None };
        assert!(x.check(5).is_ok());
        assert_eq!(x.pred_shape(), [1, 3, 2, PRED_LEN, 2]);
        let e = x.check(4).unwrap_err();
        assert_eq!(e.to_string(), "noise has 30 values, the shape needs 24");
        let short = ModelInput { ped_mask: &mask[..1], ..x };
        assert!(matches!(short.check(5), Err(EngineError::InputSize { input: "ped_mask", got: 1, expected: 2 })));
    }
}
