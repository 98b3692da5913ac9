//! What only gRPC needs of `pedcast.v1` beside the protobuf spelling of the core's types (`crate::wire::protobuf`, which
//! REST's protobuf answers share): the service's names, and the registry's models and reloads as messages.

use crate::engine::registry::ReloadStatus;
use crate::engine::ModelInfo;
use crate::error::PredictError;
pub use crate::wire::protobuf::{code_of, from_core, pb, rpc_status, to_core, to_pb, ERROR_DOMAIN};

/// `protobuf::status`, logged: at error level for a bug, else at debug (REST logs its own answers).
pub fn status_of(e: &PredictError) -> tonic::Status {
    if code_of(e) == tonic::Code::Internal {
        tracing::error!(code = e.code(), "{e}");
    } else {
        tracing::debug!(code = e.code(), "{e}");
    }
    crate::wire::protobuf::status(e)
}

/// The health service name of the prediction service (besides "", the server as a whole).
pub const SERVICE_NAME: &str = "pedcast.v1.Predictor";
pub(super) const PREDICT: &str = "/pedcast.v1.Predictor/Predict";
/// The status of a request whose client cancelled the call (or the stream it came on) before the answer.
pub(super) const CANCELLED: &str = "Cancelled";
pub(super) const PREDICT_STREAM: &str = "/pedcast.v1.Predictor/PredictStream";

pub(super) fn model_info(m: &ModelInfo) -> pb::ModelInfo {
    pb::ModelInfo {
        name: m.name.clone(),
        version: m.version.clone(),
        description: m.description.clone(),
        uses_vehicles: m.uses_vehicles,
        uses_social: m.uses_social,
        stochastic: m.stochastic,
        obs_len: m.obs_len as u32,
        pred_len: m.pred_len as u32,
        dt: m.dt,
        trained_on: m.trained_on.clone(),
        noise_dim: m.noise_dim as u32,
        use_for: m.use_for.clone().unwrap_or_default(),
        mode_temperature: m.mode_temperature,
        mode_distance_weight: m.mode_distance_weight,
        scene_noise_dim: m.scene_noise_dim as u32,
        joint: m.joint,
        neighbours: m.neighbours as u32,
        vehicle_neighbours: m.vehicle_neighbours as u32,
        batch_exact: m.batch_exact,
        uses_plans: m.uses_plans,
        conflict_calibration: m.conflict_calibration.as_ref().map(|c| pb::ConflictCalibration {
            method: c.method.clone(),
            fitted_on: c.fitted_on.clone(),
            cases: c.cases,
            share: c.share.clone(),
            at_some_step: c.at_some_step.clone(),
            per_step: c.per_step.clone(),
        }),
        gaussian_scale: m.gaussian_scale.map_or_else(Vec::new, |c| c.to_vec()),
        checked_on_val: m.checked_on_val.as_ref().map(|c| pb::ValChecks {
            checked_on: c.checked_on.clone(),
            conflicts: c.conflicts.as_ref().map(|k| pb::ConflictCheck {
                cases: k.cases,
                brier_skill: k.brier_skill,
                brier_skill_raw: k.brier_skill_raw,
                auc: k.auc,
            }),
            ellipses: c.ellipses.as_ref().map(|e| pb::EllipseCheck {
                coverage_90: e.coverage_90,
                coverage_90_unscaled: e.coverage_90_unscaled,
                worst_step: e.worst_step,
            }),
        }),
    }
}

pub(super) fn reload_status(r: ReloadStatus) -> pb::ReloadStatus {
    pb::ReloadStatus {
        ok: r.ok,
        at: r.at,
        loaded: r.loaded,
        kept: u32::try_from(r.kept).unwrap_or(u32::MAX),
        removed: r.removed,
        error: r.error.unwrap_or_default(),
    }
}
