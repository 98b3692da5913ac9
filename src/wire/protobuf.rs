//! The protobuf spelling of the core's types (`pedcast.v1`): the generated messages, requests and forecasts to
//! and from the core's, and the one mapping from core errors to gRPC statuses (`code_of` by kind; `status`
//! with the REST code and details). gRPC speaks it, and so does REST for a client that asks for protobuf.

use std::collections::HashMap;
use std::time::Duration;

use prost::Message;
use tonic::{Code, Status};
use tonic_types::{ErrorDetails, FieldViolation, StatusExt};

use crate::error::{ErrorKind, PredictError};
use crate::scene::{self, AgentId, AgentKind, Forecast};

/// The generated messages, client and server of `pedcast.v1` (from build.rs, into OUT_DIR).
pub mod pb {
    tonic::include_proto!("pedcast.v1");
    /// The proto and its imports, with comments, for the reflection service.
    pub const FILE_DESCRIPTOR_SET: &[u8] = tonic::include_file_descriptor_set!("pedcast_descriptor");
}

use pb::AgentType;

pub const ERROR_DOMAIN: &str = "pedcast";

// ---------------------------------------------------------------------------------------------- errors

/// The one mapping from core errors to gRPC codes.
pub fn code_of(e: &PredictError) -> Code {
    match e.kind() {
        ErrorKind::Malformed | ErrorKind::SceneRule => Code::InvalidArgument,
        ErrorKind::Overloaded => Code::ResourceExhausted,
        ErrorKind::UnknownModel => Code::NotFound,
        ErrorKind::ShuttingDown => Code::Unavailable,
        ErrorKind::DeadlineExceeded => Code::DeadlineExceeded,
        ErrorKind::Conflict => Code::FailedPrecondition,
        ErrorKind::Bug => Code::Internal,
    }
}

/// The status a client gets for a core error: its code, the same sentence as REST, and as details an ErrorInfo
/// (reason = the REST code), a BadRequest with the REST details (field = path, description = reason) and, where
/// waiting helps, a RetryInfo. Not logged here: each transport logs its answers once (`grpc::status_of`,
/// `ApiError`'s response).
pub fn status(e: &PredictError) -> Status {
    let code = code_of(e);
    let mut details = ErrorDetails::new();
    details.set_error_info(e.code(), ERROR_DOMAIN, HashMap::new());
    let violations: Vec<FieldViolation> = e.details().into_iter().map(|d| FieldViolation::new(d.path, d.reason)).collect();
    if !violations.is_empty() {
        details.set_bad_request(violations);
    }
    if let Some(s) = e.retry_after() {
        details.set_retry_info(Some(Duration::from_secs(s)));
    }
    Status::with_error_details(code, e.to_string(), details)
}

/// A status as the `google.rpc.Status` message a stream response carries (the same bytes tonic sends in the
/// `grpc-status-details-bin` trailer of a unary call).
pub fn rpc_status(status: &Status) -> tonic_types::pb::Status {
    tonic_types::pb::Status::decode(status.details()).unwrap_or_else(|_| tonic_types::pb::Status {
        code: status.code() as i32,
        message: status.message().to_string(),
        details: Vec::new(),
    })
}

// ---------------------------------------------------------------------------------------------- conversions

fn agent_kind(t: i32) -> String {
    match AgentType::try_from(t) {
        Ok(AgentType::Pedestrian) => AgentKind::Pedestrian.as_str().to_string(),
        Ok(AgentType::Vehicle) => AgentKind::Vehicle.as_str().to_string(),
        Ok(AgentType::Cyclist) => AgentKind::Cyclist.as_str().to_string(),
        Ok(AgentType::Other) => AgentKind::Other.as_str().to_string(),
        // Not a kind the core knows: validation rejects it with unknown_agent_type at its path.
        Ok(AgentType::Unspecified) => AgentType::Unspecified.as_str_name().to_string(),
        Err(_) => t.to_string(),
    }
}

fn agent_type(kind: &str) -> AgentType {
    match crate::validate::agent_kind(kind) {
        Some(AgentKind::Pedestrian) => AgentType::Pedestrian,
        Some(AgentKind::Vehicle) => AgentType::Vehicle,
        Some(AgentKind::Cyclist) => AgentType::Cyclist,
        Some(AgentKind::Other) => AgentType::Other,
        None => AgentType::Unspecified,
    }
}

fn id_text(id: &AgentId) -> String {
    match id {
        AgentId::Int(i) => i.to_string(),
        AgentId::Str(s) => s.clone(),
    }
}

/// A request as the core's scene request; every rule is checked by the core, as for REST, but for what only the
/// wire can see: a plan's path of an odd count of numbers (`plans_to_core`).
pub fn to_core(req: pb::PredictRequest) -> Result<scene::PredictRequest, PredictError> {
    Ok(scene::PredictRequest {
        model: (!req.model.is_empty()).then_some(req.model),
        num_samples: req.num_samples.map(i64::from),
        seed: req.seed,
        frames: frames_to_core(req.frames),
        output: req.output.map(output_to_core),
        plans: plans_to_core(req.plans)?,
        alternatives: req.alternatives.map(alternatives_to_core).transpose()?,
    })
}

/// Alternatives as the core's; an odd count of numbers in a path is named at `alternatives.paths[k]`.
pub fn alternatives_to_core(a: pb::Alternatives) -> Result<scene::Alternatives, PredictError> {
    let paths = a.paths.into_iter().enumerate().map(|(k, p)| positions(&p.xy, || format!("alternatives.paths[{k}]"))).collect::<Result<_, _>>()?;
    Ok(scene::Alternatives { vehicle: a.vehicle, paths })
}

/// Plans as the core's: a path is x and y of each position, so an odd count of numbers is no path of positions
/// (the request's schema error, as a REST point of 3 numbers is), named at `plans[i].path`.
pub fn plans_to_core(plans: Vec<pb::Plan>) -> Result<Vec<scene::Plan>, PredictError> {
    plans
        .into_iter()
        .enumerate()
        .map(|(i, p)| {
            let path = positions(&p.path, || format!("plans[{i}].path"))?;
            Ok(scene::Plan { id: p.id, path, footprint: p.footprint.map(|f| scene::Footprint { length: f.length, width: f.width }) })
        })
        .collect()
}

/// x0, y0, x1, y1, … as positions; an odd count is no path of positions, refused at `at`.
fn positions(xy: &[f64], at: impl FnOnce() -> String) -> Result<Vec<[f64; 2]>, PredictError> {
    if xy.len() % 2 == 1 {
        let reason = format!("must be x, y of each position, 24 numbers for the 12 positions; got {}, an odd count", xy.len());
        return Err(PredictError::InvalidRequest { path: at(), reason });
    }
    Ok(xy.chunks(2).map(|c| [c[0], c[1]]).collect())
}

/// Frames as the core's; ids are text.
pub fn frames_to_core(frames: Vec<pb::Frame>) -> Vec<scene::Frame> {
    frames
        .into_iter()
        .map(|f| scene::Frame {
            t: f.t,
            agents: f.agents.into_iter().map(|a| scene::Agent { id: AgentId::Str(a.id), kind: agent_kind(a.r#type), x: a.x, y: a.y }).collect(),
        })
        .collect()
}

pub fn compact_to_core(c: pb::CompactFrame) -> scene::CompactFrame {
    scene::CompactFrame {
        t: c.t,
        roster_reset: c.roster_reset,
        roster_add: c.roster_add.into_iter().map(|a| (AgentId::Str(a.id), agent_kind(a.r#type))).collect(),
        agents: c.agents,
        xy: c.xy,
        roster_version: c.roster_version,
    }
}

pub fn output_to_core(o: pb::OutputOptions) -> scene::OutputRequest {
    scene::OutputRequest {
        samples: o.samples,
        modes: o.modes.map(i64::from),
        gaussian: o.gaussian,
        worlds: o.worlds.map(i64::from),
        conflicts: o.conflicts.map(|c| scene::ConflictRequest { margin: c.margin, threshold: c.threshold }),
    }
}

/// A scene request (e.g. a REST body read with `json::parse`) as a gRPC request; for clients (the examples,
/// the load generator, the tests). Integer ids become their decimal text.
pub fn from_core(req: &scene::PredictRequest, request_id: impl Into<String>) -> pb::PredictRequest {
    pb::PredictRequest {
        request_id: request_id.into(),
        model: req.model.clone().unwrap_or_default(),
        num_samples: req.num_samples.map(|n| n.clamp(0, u32::MAX as i64) as u32),
        seed: req.seed,
        frames: req
            .frames
            .iter()
            .map(|f| pb::Frame {
                t: f.t,
                agents: f.agents.iter().map(|a| pb::Agent { id: id_text(&a.id), r#type: agent_type(&a.kind).into(), x: a.x, y: a.y }).collect(),
            })
            .collect(),
        output: req.output.map(|o| {
            let count = |k: Option<i64>| k.map(|k| k.clamp(0, u32::MAX as i64) as u32);
            let conflicts = o.conflicts.map(|c| pb::ConflictOptions { margin: c.margin, threshold: c.threshold });
            pb::OutputOptions { samples: o.samples, modes: count(o.modes), gaussian: o.gaussian, worlds: count(o.worlds), conflicts }
        }),
        plans: req
            .plans
            .iter()
            .map(|p| pb::Plan {
                id: p.id.clone(),
                path: p.path.iter().flatten().copied().collect(),
                footprint: p.footprint.map(|f| pb::Footprint { length: f.length, width: f.width }),
            })
            .collect(),
        alternatives: req.alternatives.as_ref().map(|a| pb::Alternatives {
            vehicle: a.vehicle.clone(),
            paths: a.paths.iter().map(|p| pb::Path { xy: p.iter().flatten().copied().collect() }).collect(),
        }),
    }
}

/// A forecast as a response; positions are the REST response's numbers, each as the nearest f32.
pub fn to_pb(request_id: String, f: Forecast) -> pb::PredictResponse {
    pb::PredictResponse {
        request_id,
        model: f.model,
        model_version: f.model_version,
        dt: f.dt,
        t0: f.t0,
        horizon: f.horizon,
        num_samples: f.num_samples,
        seed: f.seed,
        pedestrians: f.pedestrians.iter().map(pedestrian_to_pb).collect(),
        worlds: f.worlds.iter().map(|w| pb::World { probability: w.probability, sample: w.sample, samples: w.samples.clone() }).collect(),
        skipped: f
            .skipped
            .iter()
            .map(|s| pb::Skipped { id: id_text(&s.id), r#type: agent_type(&s.kind).into(), reason: s.reason.code().to_string() })
            .collect(),
        error: None,
        stochastic: f.stochastic,
        worlds_joint: f.worlds_joint,
        alternatives: f
            .alternatives
            .iter()
            .map(|a| pb::AlternativeForecast { index: a.index as u32, pedestrians: a.pedestrians.iter().map(pedestrian_to_pb).collect() })
            .collect(),
        uses_plans: f.uses_plans,
        routed_from: f.routed_from.clone().unwrap_or_default(),
    }
}

fn pedestrian_to_pb(p: &scene::PedestrianForecast) -> pb::PedestrianForecast {
    let flat = |pts: &mut dyn Iterator<Item = &[f64; 2]>| pts.flat_map(|p| [p[0] as f32, p[1] as f32]).collect::<Vec<f32>>();
    pb::PedestrianForecast {
        id: id_text(&p.id),
        observed_steps: p.observed_steps.into(),
        mean: flat(&mut p.mean.iter()),
        samples: flat(&mut p.samples.iter().flatten()),
        modes: p
            .modes
            .iter()
            .map(|m| pb::Mode { probability: m.probability, trajectory: flat(&mut m.trajectory.iter()), samples: m.samples.clone() })
            .collect(),
        gaussian: p
            .gaussian
            .iter()
            .map(|g| pb::StepGaussian {
                mean: g.mean.to_vec(),
                cov: vec![g.cov[0][0], g.cov[0][1], g.cov[1][1]],
                semi_major: g.ellipse.semi_major,
                semi_minor: g.ellipse.semi_minor,
                angle: g.ellipse.angle,
                scale: g.scale,
            })
            .collect(),
        worlds: flat(&mut p.worlds.iter().flatten()),
        conflicts: p
            .conflicts
            .iter()
            .map(|c| pb::Conflict {
                vehicle: c.vehicle.clone(),
                source: match c.source {
                    scene::FutureSource::Plan => pb::FutureSource::Plan,
                    scene::FutureSource::ConstantVelocity => pb::FutureSource::ConstantVelocity,
                }
                .into(),
                probability: c.probability,
                per_step: c.per_step.to_vec(),
                first_step: c.first_step.map(u32::from),
                min_distance: c.min_distance,
                sample_share: c.sample_share,
                sample_share_per_step: c.sample_share_per_step.to_vec(),
                calibrated: c.calibrated,
            })
            .collect(),
    }
}
#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::{Agent, Frame, PedestrianForecast, SkipReason, Skipped};

    fn pb_agent(id: &str, t: AgentType, x: f64) -> pb::Agent {
        pb::Agent { id: id.into(), r#type: t.into(), x, y: -x }
    }

    #[test]
    fn requests_become_core_scenes_field_by_field() {
        let req = pb::PredictRequest {
            request_id: "r1".into(),
            model: String::new(),
            num_samples: Some(7),
            seed: Some(42),
            output: Some(pb::OutputOptions { samples: Some(false), modes: Some(3), gaussian: None, worlds: None, conflicts: None }),
            plans: vec![pb::Plan { id: "ego".into(), path: (0..23).map(f64::from).collect(), footprint: None }],
            alternatives: None,
            frames: vec![pb::Frame {
                t: 1.5,
                agents: vec![
                    pb_agent("a", AgentType::Pedestrian, 1.0),
                    pb_agent("7", AgentType::Vehicle, 2.0),
                    pb_agent("c", AgentType::Cyclist, 3.0),
                    pb_agent("o", AgentType::Other, 4.0),
                ],
            }],
        };
        // 23 numbers are no path of positions: refused at the plan's path, saying so
        let e = to_core(req.clone()).unwrap_err();
        assert_eq!((e.code(), e.details()[0].path.as_str()), ("invalid_request", "plans[0].path"));
        assert!(e.to_string().contains("got 23, an odd count"), "{e}");
        let mut req = req;
        req.plans[0].path.push(23.0);
        let core = to_core(req.clone()).unwrap();
        assert_eq!((core.model.clone(), core.num_samples, core.seed), (None, Some(7), Some(42)));
        assert_eq!(core.output, Some(scene::OutputRequest { samples: Some(false), modes: Some(3), gaussian: None, worlds: None, conflicts: None }));
        let path = &core.plans[0].path;
        assert_eq!((path.len(), path[0], path[11]), (12, [0.0, 1.0], [22.0, 23.0]));
        let agents = &core.frames[0].agents;
        assert_eq!(core.frames[0].t, 1.5);
        assert_eq!(agents.iter().map(|a| a.kind.as_str()).collect::<Vec<_>>(), ["pedestrian", "vehicle", "cyclist", "other"]);
        // gRPC ids are text: "7" stays the string "7"
        assert_eq!(agents[1].id, AgentId::Str("7".into()));
        assert_eq!((agents[2].x, agents[2].y), (3.0, -3.0));
        assert_eq!(to_core(pb::PredictRequest { model: "linear".into(), ..req }).unwrap().model.as_deref(), Some("linear"));
    }

    #[test]
    fn unknown_agent_types_reach_validation_as_text_it_rejects() {
        let frame = |t: i32| pb::Frame { t: 0.0, agents: vec![pb::Agent { id: "a".into(), r#type: t, x: 0.0, y: 0.0 }] };
        let kind = |t: i32| to_core(pb::PredictRequest { frames: vec![frame(t)], ..Default::default() }).unwrap().frames[0].agents[0].kind.clone();
        assert_eq!(kind(AgentType::Unspecified as i32), "AGENT_TYPE_UNSPECIFIED");
        assert_eq!(kind(99), "99");
        assert!(crate::validate::agent_kind(&kind(0)).is_none() && crate::validate::agent_kind(&kind(99)).is_none());
    }

    #[test]
    fn a_core_scene_round_trips_through_the_message() {
        let scene = scene::PredictRequest {
            model: Some("linear".into()),
            num_samples: Some(3),
            seed: Some(9),
            frames: vec![Frame {
                t: 2.0,
                agents: vec![
                    Agent { id: AgentId::Int(5), kind: "pedestrian".into(), x: 1.25, y: 2.5 },
                    Agent { id: AgentId::Str("v".into()), kind: "vehicle".into(), x: 0.0, y: 0.0 },
                ],
            }],
            output: Some(scene::OutputRequest {
                samples: None,
                modes: Some(6),
                gaussian: Some(true),
                worlds: Some(2),
                conflicts: Some(scene::ConflictRequest { margin: Some(0.25), threshold: None }),
            }),
            plans: vec![scene::Plan { id: "ego".into(), path: vec![[1.0, 2.0]; 12], footprint: Some(scene::Footprint { length: 5.0, width: 2.0 }) }],
            alternatives: Some(scene::Alternatives { vehicle: "ego".into(), paths: vec![vec![[3.0, 4.0]; 12], vec![[5.0, 6.0]; 12]] }),
        };
        let back = to_core(from_core(&scene, "id")).unwrap();
        assert_eq!((back.model, back.num_samples, back.seed, back.output), (scene.model.clone(), scene.num_samples, scene.seed, scene.output));
        assert_eq!((back.plans, back.alternatives), (scene.plans, scene.alternatives));
        let ids: Vec<AgentId> = back.frames[0].agents.iter().map(|a| a.id.clone()).collect();
        assert_eq!(ids, [AgentId::Str("5".into()), AgentId::Str("v".into())]);
        assert_eq!(back.frames[0].agents[0].x, 1.25);
    }

    #[test]
    fn forecasts_become_flat_row_major_floats() {
        let track = |base: f64| std::array::from_fn(|k| [base + k as f64 * 0.1, -base]);
        let f = Forecast {
            model: "m".into(),
            model_version: "v".into(),
            dt: 0.4,
            t0: 10.0,
            horizon: (1..=12).map(|k| 10.0 + 0.4 * k as f64).collect(),
            num_samples: 2,
            seed: 3,
            pedestrians: vec![PedestrianForecast {
                id: AgentId::Int(4),
                observed_steps: 6,
                mean: track(1.0),
                samples: vec![track(2.0), track(3.0)],
                modes: vec![scene::Mode { probability: 1.0, trajectory: track(2.5), samples: vec![0, 1] }],
                gaussian: Vec::new(),
                worlds: vec![track(3.0)],
                conflicts: vec![scene::Conflict {
                    vehicle: "7".into(),
                    source: scene::FutureSource::ConstantVelocity,
                    probability: 0.5,
                    per_step: [0.5; 12],
                    first_step: Some(1),
                    min_distance: 0.0,
                    sample_share: 0.5,
                    sample_share_per_step: [0.5; 12],
                    calibrated: false,
                }],
            }],
            skipped: vec![Skipped { id: AgentId::Str("c".into()), kind: "cyclist".into(), reason: SkipReason::UnsupportedType }],
            worlds: vec![scene::World { probability: 1.0, sample: 1, samples: vec![0, 1] }],
            stochastic: None,
            worlds_joint: Some(true),
            alternatives: Vec::new(),
            uses_plans: None,
            routed_from: None,
        };
        let pb = to_pb("r".into(), f.clone());
        assert_eq!((pb.request_id.as_str(), pb.model.as_str(), pb.num_samples, pb.seed, pb.t0), ("r", "m", 2, 3, 10.0));
        assert_eq!(pb.horizon, f.horizon);
        let p = &pb.pedestrians[0];
        assert_eq!((p.id.as_str(), p.observed_steps, p.mean.len(), p.samples.len()), ("4", 6, 24, 48));
        // sample 1, step 2, y — then x of step 0 of sample 0
        assert_eq!(p.samples[(12 + 2) * 2 + 1], -3.0f32);
        assert_eq!(p.samples[0], 2.0f32);
        assert_eq!(p.mean[2 * 2], (1.0 + 0.2f64) as f32);
        let s = &pb.skipped[0];
        assert_eq!((s.id.as_str(), s.r#type, s.reason.as_str()), ("c", AgentType::Cyclist as i32, "unsupported_type"));
        assert!(pb.error.is_none());
        let m = &p.modes[0];
        assert_eq!((m.probability, m.trajectory.len(), m.trajectory[0], m.samples.as_slice()), (1.0, 24, 2.5f32, &[0u32, 1][..]));
        assert!(p.gaussian.is_empty() && pb.stochastic.is_none());
        assert_eq!((p.worlds.len(), p.worlds[0], pb.worlds[0].sample, pb.worlds[0].samples.as_slice()), (24, 3.0f32, 1, &[0u32, 1][..]));
        let c = &p.conflicts[0];
        assert_eq!((c.vehicle.as_str(), c.source(), c.per_step.len(), c.first_step), ("7", pb::FutureSource::ConstantVelocity, 12, Some(1)));
    }

    #[test]
    fn core_errors_map_to_codes_by_kind_with_their_details() {
        let e = PredictError::CoordinateOutOfRange { path: "frames[0].agents[1].x".into(), value: 2e5, limit: 1e5 };
        let status = status(&e);
        assert_eq!(status.code(), Code::InvalidArgument);
        let details = status.get_error_details();
        assert_eq!(details.error_info().map(|i| i.reason.as_str()), Some("coordinate_out_of_range"));
        assert_eq!(details.bad_request().map(|b| b.field_violations[0].field.as_str()), Some("frames[0].agents[1].x"));
        assert_eq!(code_of(&PredictError::Overloaded { reason: "queue full", retry_after_s: 1 }), Code::ResourceExhausted);
        assert!(super::status(&PredictError::ShuttingDown).get_error_details().retry_info().is_some());
        assert_eq!(code_of(&PredictError::UnknownModel { name: "x".into(), available: "a".into() }), Code::NotFound);
    }
}
