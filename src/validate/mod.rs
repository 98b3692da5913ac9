//! Scene → tensors of the ONNX contract, in four rooms visited in order: `rules` (every rule on the request, the
//! answer options included), `tracks` (the frames resampled onto the model's 8 observation steps, t0 − 0.4·k,
//! k = 7…0, whatever the caller's frame rate, and who can be predicted), `plans` (the plans' rules and the vehicle
//! futures conflicts read) and `tensors` (everything centred on a scene origin: models see only relative
//! quantities; f32 keeps millimetres only near zero). `limits` holds the server's limits and what a scene costs.

use crate::error::PredictError;
use crate::scene::PredictRequest;

mod limits;
mod plans;
mod rules;
mod tensors;
mod tracks;

pub use limits::{Costing, Interactions, Limits, Partners, Work, COORD_LIMIT_M};
pub use plans::plans_alone;
pub use rules::{
    agent_kind, check_frame, conflict_settings, message_id, num_samples, output, request_id, scene_id, Checked, DEFAULT_SAMPLES, FRAME_INTERVAL_S,
    MAX_REQUEST_ID_LEN, MAX_SAMPLES, TIME_EPS, TIME_LIMIT_S,
};
pub use tensors::{PlannedRow, SceneTensors};
pub use tracks::{MIN_OBSERVED_STEPS, OBSERVED_WITHIN_S};

/// A scene as the model's tensors: rules → tracks → who is predicted → tensors, within the limits.
pub fn validate(req: &PredictRequest, limits: &Limits) -> Result<SceneTensors, PredictError> {
    validate_frames(req, limits, Checked::No, None).map(|(t, _)| t)
}

/// `validate`, for frames that may each have passed `check_frame` already (`checked`), and with `costing` what the
/// scene costs its model, checked against the limits too. Each room once, in order.
pub fn validate_frames(
    req: &PredictRequest,
    limits: &Limits,
    checked: Checked,
    costing: Option<&Costing>,
) -> Result<(SceneTensors, Option<Work>), PredictError> {
    let tensors = scene_tensors(req, limits, checked)?;
    let work = cost(&tensors, limits, costing)?;
    Ok((tensors, work))
}

/// `validate_frames` before the scene is costed: the tensors of any model (the core chooses between models by
/// them, `Predictor::prepare_checked`).
pub fn scene_tensors(req: &PredictRequest, limits: &Limits, checked: Checked) -> Result<SceneTensors, PredictError> {
    let (num_samples, output) = rules::check(req, limits, checked)?;
    let t0 = req.frames[req.frames.len() - 1].t;
    let conflicts = output.conflicts.is_some();
    let selection = tracks::select(&req.frames, t0, limits.max_gap_s, conflicts || !req.plans.is_empty() || req.alternatives.is_some());
    let futures = plans::checked_futures(&req.plans, &selection, conflicts)?;
    if let Some(alternatives) = &req.alternatives {
        plans::check_alternatives(alternatives, &req.plans, &selection.others)?;
    }
    Ok(tensors::tensors(selection, t0, num_samples, output, futures, &req.plans))
}

/// The scene's size within `limits`, and with `costing` its work for that model, within them too.
pub fn cost(tensors: &SceneTensors, limits: &Limits, costing: Option<&Costing>) -> Result<Option<Work>, PredictError> {
    let work = costing.map(|c| tensors.work(c.with));
    limits.check_scene(tensors.n(), tensors.num_vehicles, work, costing)?;
    Ok(work)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::contract::observation_times;
    use crate::scene::{Agent, AgentId, Frame};

    fn agent(id: i64, kind: &str, x: f64, y: f64) -> Agent {
        Agent { id: AgentId::Int(id), kind: kind.into(), x, y }
    }

    fn request(frames: Vec<Frame>) -> PredictRequest {
        PredictRequest { frames, ..Default::default() }
    }

    /// `n` frames at `hz`, ending at t = 10; pedestrian 1 walks +x at 1 m/s from (2, 3), vehicle 9 drives +y
    /// at 5 m/s from (-4, 0), both observed in every frame.
    fn walking(n: usize, hz: f64) -> PredictRequest {
        let frames = (0..n)
            .map(|i| {
                let t = 10.0 - (n - 1 - i) as f64 / hz;
                let s = t - 10.0;
                Frame { t, agents: vec![agent(1, "pedestrian", 2.0 + s, 3.0), agent(9, "vehicle", -4.0, 5.0 * s)] }
            })
            .collect();
        request(frames)
    }

    fn close(a: &[f32], b: &[f32]) {
        assert_eq!(a.len(), b.len());
        for (x, y) in a.iter().zip(b) {
            assert!((x - y).abs() < 1e-5, "{a:?} != {b:?}");
        }
    }

    #[test]
    fn grid_scene_gives_exact_centred_tensors() {
        let s = validate(&walking(8, 2.5), &Limits::default()).unwrap();
        assert_eq!(s.t0, 10.0);
        assert_eq!(s.origin, [2.0, 3.0]);
        assert_eq!(s.ped_ids, vec![AgentId::Int(1)]);
        assert_eq!(s.observed_steps, vec![8]);
        let want: Vec<f32> = (0..8).flat_map(|k| [-0.4 * (7 - k) as f32, 0.0]).collect();
        close(&s.ped_obs, &want);
        let veh: Vec<f32> = (0..8).flat_map(|k| [-6.0, -3.0 - 2.0 * (7 - k) as f32]).collect();
        close(&s.veh_obs, &veh);
        assert_eq!(s.veh_mask, vec![1.0; 8]);
        assert_eq!(s.num_vehicles, 1);
        assert!(s.skipped.is_empty());
    }

    #[test]
    fn ten_and_thirty_hz_resample_to_the_same_tensors() {
        let grid = validate(&walking(8, 2.5), &Limits::default()).unwrap();
        for (n, hz) in [(29, 10.0), (85, 30.0), (40, 10.0)] {
            let s = validate(&walking(n, hz), &Limits::default()).unwrap();
            close(&s.ped_obs, &grid.ped_obs);
            close(&s.veh_obs, &grid.veh_obs);
            assert_eq!(s.veh_mask, grid.veh_mask);
        }
    }

    #[test]
    fn jittered_frames_interpolate_linearly() {
        // frames at 0, 1.3, 2.9 s (t0 = 2.9): steps at 0.1 … 2.9 fall between them
        let frames = [(0.0, 0.0), (1.3, 1.3), (2.9, 4.5)].iter().map(|&(t, x)| Frame { t, agents: vec![agent(1, "pedestrian", x, 0.0)] }).collect();
        let s = validate(&request(frames), &Limits::default()).unwrap();
        let truth = |t: f64| if t <= 1.3 { t } else { 1.3 + (t - 1.3) * 2.0 };
        let want: Vec<f32> = observation_times(2.9).iter().flat_map(|&t| [(truth(t) - 4.5) as f32, 0.0]).collect();
        close(&s.ped_obs, &want);
    }

    #[test]
    fn late_pedestrian_is_extrapolated_at_constant_velocity() {
        let mut req = walking(8, 2.5);
        // pedestrian 2 appears at the last 3 steps, moving +y 0.5 m per step from (0, 0)
        for (k, f) in req.frames.iter_mut().enumerate().skip(5) {
            f.agents.push(agent(2, "pedestrian", 0.0, 0.5 * (k - 5) as f64));
        }
        let s = validate(&req, &Limits::default()).unwrap();
        assert_eq!(s.observed_steps, vec![8, 3]);
        assert_eq!(s.origin, [1.0, 2.0]); // mean of (2, 3) and (0, 1)
        let want: Vec<f32> = (0..8).flat_map(|k| [-1.0, 0.5 * (k as f32 - 5.0) - 2.0]).collect();
        close(&s.ped_obs[16..], &want);
    }

    #[test]
    fn pedestrians_that_cannot_be_predicted_are_skipped_with_reasons() {
        let mut req = walking(8, 2.5);
        req.frames[7].agents.push(agent(3, "pedestrian", 1.0, 1.0)); // only at t0
        req.frames[3].agents.push(agent(4, "pedestrian", 1.0, 1.0)); // gone before t0
        req.frames[7].agents.push(agent(5, "cyclist", 1.0, 1.0));
        req.frames[7].agents.push(agent(6, "other", 1.0, 1.0));
        let s = validate(&req, &Limits::default()).unwrap();
        assert_eq!(s.ped_ids, vec![AgentId::Int(1)]);
        let reasons: Vec<(String, &str)> = s.skipped.iter().map(|k| (k.id.to_string(), k.reason.code())).collect();
        assert_eq!(
            reasons,
            vec![
                ("4".into(), "not_observed_at_t0"),
                ("3".into(), "too_few_observed_steps"),
                ("5".into(), "unsupported_type"),
                ("6".into(), "unsupported_type"),
            ]
        );
    }

    #[test]
    fn vehicles_are_masked_where_they_cannot_be_interpolated() {
        let mut req = walking(8, 2.5);
        for f in req.frames.iter_mut() {
            f.agents.retain(|a| a.kind != "vehicle");
        }
        let s = validate(&req, &Limits::default()).unwrap();
        assert_eq!((s.m(), s.num_vehicles), (1, 0));
        assert_eq!(s.veh_mask, vec![0.0; 8]);
        // a vehicle seen at steps 2 and 4 only is real at 2, 3 (interpolated) and 4
        req.frames[2].agents.push(agent(8, "vehicle", 0.0, 0.0));
        req.frames[4].agents.push(agent(8, "vehicle", 2.0, 0.0));
        let s = validate(&req, &Limits::default()).unwrap();
        assert_eq!(s.veh_mask, vec![0., 0., 1., 1., 1., 0., 0., 0.]);
        close(&s.veh_obs[4..10], &[-2.0, -3.0, -1.0, -3.0, 0.0, -3.0]);
        assert_eq!(s.veh_obs[10..], [0.0; 6]);
    }

    #[test]
    fn older_frames_than_the_history_are_ignored() {
        let long = validate(&walking(20, 2.5), &Limits::default()).unwrap();
        let short = validate(&walking(8, 2.5), &Limits::default()).unwrap();
        assert_eq!(long, short);
    }

    fn code(req: &PredictRequest, limits: &Limits) -> &'static str {
        validate(req, limits).unwrap_err().code()
    }

    #[test]
    fn every_rule_has_its_own_error() {
        let l = Limits::default();
        assert_eq!(code(&request(vec![]), &l), "no_frames");
        let mut r = walking(8, 2.5);
        r.num_samples = Some(0);
        assert_eq!(code(&r, &l), "num_samples_out_of_range");
        r.num_samples = Some(101);
        assert_eq!(code(&r, &l), "num_samples_out_of_range");
        assert_eq!(code(&walking(7, 2.5), &l), "insufficient_history");
        let mut r = walking(8, 2.5);
        r.frames[3].t = r.frames[2].t;
        assert_eq!(code(&r, &l), "timestamps_not_increasing");
        let mut r = walking(8, 2.5);
        r.frames[3].t = f64::NAN;
        assert_eq!(code(&r, &l), "non_finite_number");
        let mut r = walking(8, 2.5);
        r.frames[3].agents[0].y = f64::INFINITY;
        assert_eq!(code(&r, &l), "non_finite_number");
        let mut r = walking(8, 2.5);
        r.frames[3].agents[0].x = 1.5e5;
        assert_eq!(code(&r, &l), "coordinate_out_of_range");
        let mut r = walking(8, 2.5);
        r.frames[3].agents[1].id = AgentId::Int(1);
        assert_eq!(code(&r, &l), "duplicate_agent_id");
        let mut r = walking(8, 2.5);
        r.frames[3].agents[1].kind = "car".into();
        assert_eq!(code(&r, &l), "unknown_agent_type");
        let small = Limits {
            max_frames: 7,
            max_agents_per_frame: 1,
            max_pedestrians: 0,
            max_vehicles: 0,
            max_batch_scenes: 1,
            max_gap_s: 2.0,
            max_scene_pairs: u64::MAX,
            max_scene_cost: u64::MAX,
        };
        assert_eq!(code(&walking(8, 2.5), &small), "too_many_frames");
        assert_eq!(code(&walking(8, 2.5), &Limits { max_frames: 8, ..small.clone() }), "too_many_agents");
        let big = Limits { max_frames: 8, max_agents_per_frame: 2, ..small };
        assert_eq!(code(&walking(8, 2.5), &big), "too_many_pedestrians");
        assert_eq!(code(&walking(8, 2.5), &Limits { max_pedestrians: 1, ..big }), "too_many_vehicles");
    }

    #[test]
    fn errors_point_at_the_offending_field() {
        let mut r = walking(8, 2.5);
        r.frames[3].agents[1].x = -2e5;
        let e = validate(&r, &Limits::default()).unwrap_err();
        assert_eq!(e.details()[0].path, "frames[3].agents[1].x");
        let e = validate(&walking(5, 2.5), &Limits::default()).unwrap_err();
        assert!(e.to_string().contains("1.600 s"), "{e}");
    }

    #[test]
    fn timestamps_in_another_unit_are_refused_with_a_hint() {
        let mut ns = walking(8, 2.5);
        for f in ns.frames.iter_mut() {
            f.t = (1.7e9 + f.t) * 1e9;
        }
        let e = validate(&ns, &Limits::default()).unwrap_err();
        assert_eq!(e.code(), "timestamp_out_of_range");
        assert!(e.to_string().contains("nanoseconds"), "{e}");
        let mut ms = walking(8, 2.5);
        for f in ms.frames.iter_mut() {
            f.t *= 1000.0;
        }
        let e = validate(&ms, &Limits::default()).unwrap_err();
        assert_eq!(e.code(), "time_unit_suspect");
        assert!(e.to_string().contains("median of 400 s") && e.to_string().contains("milliseconds"), "{e}");
        let mut fast = walking(8, 2.5);
        for (k, f) in fast.frames.iter_mut().enumerate() {
            f.t = 1e-4 * k as f64;
        }
        assert_eq!(validate(&fast, &Limits::default()).unwrap_err().code(), "time_unit_suspect");
    }

    #[test]
    fn frames_checked_one_by_one_give_the_same_tensors_and_the_same_scene_rules() {
        let scene =
            crate::synth::scene(&crate::synth::SynthOptions { pedestrians: 5, vehicles: 2, seed: 3, hz: 10.0, history_s: 3.0, t0: 50.0, num_samples: 20 });
        assert_eq!(validate(&scene, &Limits::DEFAULT).unwrap(), validate_frames(&scene, &Limits::DEFAULT, Checked::EachFrame, None).unwrap().0);
        // The rules on the frames as a whole still hold.
        let short = PredictRequest { frames: scene.frames[20..].to_vec(), ..scene.clone() };
        assert_eq!(validate_frames(&short, &Limits::DEFAULT, Checked::EachFrame, None).unwrap_err().code(), "insufficient_history");
        let many = Limits { max_frames: 10, ..Limits::DEFAULT };
        assert_eq!(validate_frames(&scene, &many, Checked::EachFrame, None).unwrap_err().code(), "too_many_frames");
    }

    #[test]
    fn long_gaps_break_tracks_instead_of_being_bridged() {
        // pedestrian 5 at t0 − 2.8 and t0 only: one gap of 2.8 s
        let mut req = walking(8, 2.5);
        req.frames[0].agents.push(agent(5, "pedestrian", 0.0, 0.0));
        req.frames[7].agents.push(agent(5, "pedestrian", 2.8, 0.0));
        let s = validate(&req, &Limits::default()).unwrap();
        assert_eq!(s.skipped.iter().map(|k| (k.id.to_string(), k.reason.code())).collect::<Vec<_>>(), vec![("5".into(), "too_few_observed_steps")]);
        let bridged = validate(&req, &Limits { max_gap_s: 3.0, ..Limits::default() }).unwrap();
        // bridged, it is predicted, but only the two steps it was seen at count as observed
        assert_eq!(bridged.observed_steps, vec![8, 2]);
        // a vehicle with the same gap is masked between its observations
        let mut req = walking(8, 2.5);
        req.frames[0].agents.push(agent(8, "vehicle", 0.0, 0.0));
        req.frames[7].agents.push(agent(8, "vehicle", 2.8, 0.0));
        let s = validate(&req, &Limits::default()).unwrap();
        // vehicle 8 sorts before vehicle 9
        assert_eq!(s.veh_mask[..8], [1., 0., 0., 0., 0., 0., 0., 1.]);
    }

    #[test]
    fn observed_steps_count_steps_near_a_real_observation() {
        // a 1 Hz tracker: frames at t0 − 3 … t0; steps within 0.2 s of a frame: 0, −0.8, −1.2, −2.0, −2.8
        let frames = (0..4).map(|k| Frame { t: 10.0 - (3 - k) as f64, agents: vec![agent(1, "pedestrian", k as f64, 0.0)] }).collect();
        let s = validate(&request(frames), &Limits::default()).unwrap();
        assert_eq!(s.observed_steps, vec![5]);
        assert_eq!(validate(&walking(29, 10.0), &Limits::default()).unwrap().observed_steps, vec![8]);
    }

    #[test]
    fn the_order_agents_are_listed_in_does_not_change_the_tensors() {
        let mut req = walking(8, 2.5);
        for (k, f) in req.frames.iter_mut().enumerate() {
            f.agents.push(agent(2, "pedestrian", -1.0, 0.1 * k as f64));
            f.agents.push(Agent { id: AgentId::Str("b".into()), kind: "vehicle".into(), x: 3.0, y: k as f64 });
            f.agents.push(agent(10, "pedestrian", 5.0, 0.2 * k as f64));
        }
        let s = validate(&req, &Limits::default()).unwrap();
        let mut shuffled = req.clone();
        for (k, f) in shuffled.frames.iter_mut().enumerate() {
            f.agents.rotate_left(k % 5);
            if k % 2 == 1 {
                f.agents.reverse();
            }
        }
        let t = validate(&shuffled, &Limits::default()).unwrap();
        assert_eq!((&s.ped_obs, &s.veh_obs, &s.veh_mask, &s.ped_ids), (&t.ped_obs, &t.veh_obs, &t.veh_mask, &t.ped_ids));
        // canonical rows by the id's text: "1" < "10" < "2"; answers keep the client's order 1, 2, 10
        assert_eq!(s.ped_ids, vec![AgentId::Int(1), AgentId::Int(10), AgentId::Int(2)]);
        assert_eq!(s.listed, vec![0, 2, 1]);
    }

    #[test]
    fn times_in_error_texts_are_rounded() {
        let e = validate(&walking(5, 2.5), &Limits::default()).unwrap_err();
        assert_eq!(e.details()[0].reason, "must be at most t0 - 2.8 s");
    }

    #[test]
    fn a_scene_costs_a_model_the_pairs_it_looks_at() {
        let mut req = walking(8, 2.5);
        for f in req.frames.iter_mut() {
            f.agents.push(agent(2, "pedestrian", 0.0, f.t));
        }
        let t = validate(&req, &Limits::default()).unwrap();
        // 2 pedestrians, 1 vehicle, 20 samples
        assert_eq!(t.work(Interactions::all(true, true)), Work { pedestrians: 2, partners: 3, pairs: 6, pair_samples: 120 });
        assert_eq!(t.work(Interactions::all(false, true)).pairs, 2);
        assert_eq!(t.work(Interactions::all(false, false)), Work { pedestrians: 2, partners: 0, pairs: 0, pair_samples: 40 });
        let l = |max_scene_pairs, max_scene_cost| Limits { max_scene_pairs, max_scene_cost, ..Limits::default() };
        let w = t.work(Interactions::all(true, true));
        let none = Vec::new;
        assert!(w.check("m", &l(6, 120), none).is_ok());
        let e = w.check("m", &l(6, 119), none).unwrap_err();
        assert_eq!(e.code(), "scene_too_costly");
        assert!(e.to_string().contains("120 pair-samples (20 samples × 6 pairs)"), "{e}");
        assert!(!e.to_string().contains("neighbourhood"), "{e}");
        let e = w.check("m", &l(5, 120), none).unwrap_err();
        assert_eq!(e.code(), "too_many_pairs");
        assert!(e.to_string().contains("6 pairs (2 pedestrians × 3 agents each looks at)"), "{e}");
        // the errors name the loaded neighbourhood models other than the one refused
        let e = w.check("m", &l(5, 120), || vec!["m".into(), "m-k8".into()]).unwrap_err();
        assert!(e.to_string().ends_with("or use a neighbourhood model, which pairs each pedestrian with its nearest agents only (m-k8)"), "{e}");
        // a neighbourhood model pairs each pedestrian with at most k of each kind
        let nearest = |k| Interactions { pedestrians: Partners::Nearest(k), vehicles: Partners::Nearest(k), plans: false };
        assert_eq!(t.work(nearest(1)), Work { pedestrians: 2, partners: 2, pairs: 4, pair_samples: 80 });
        assert_eq!(t.work(nearest(8)), t.work(Interactions::all(true, true)));
        assert_eq!(Work::of_sizes(1, 2000, 400, 20, nearest(8)).pairs, 2000 * 16);
        // raw tensors of the same sizes cost the same; B scenes cost B times one
        assert_eq!(Work::of_sizes(1, 2, 1, 20, Interactions::all(true, true)), w);
        assert_eq!(Work::of_sizes(1, 2, 1, 20, Interactions::all(false, false)), t.work(Interactions::all(false, false)));
        assert_eq!(Work::of_sizes(3, 2, 1, 20, Interactions::all(true, true)), Work { pedestrians: 6, partners: 3, pairs: 18, pair_samples: 360 });
    }
}
