//! How likely each pedestrian is to be where a vehicle will be, and when: the vehicles' plans a request may carry
//! (`plans`), the answer option that asks for conflicts (`output.conflicts`), and the conflicts of one pedestrian's
//! samples with a vehicle's future footprints.
//!
//! A vehicle's footprint at a step is a rectangle centred on its position there, its long side along its heading
//! (the direction of its path), grown by a margin on every side. A sample is in conflict at a step when the
//! pedestrian's position is inside it.

use serde::{Deserialize, Serialize};

use crate::contract::{Track, PRED_LEN};

mod calibration;
pub use calibration::{ConflictCalibration, KEY as CALIBRATION_KEY};

/// A passenger car (EU segment C, about 4.4 m × 1.8 m): DUT's vehicles are campus cars, and the data gives their
/// centres only.
pub const DEFAULT_FOOTPRINT: Footprint = Footprint { length: 4.5, width: 1.8 };
/// Half a shoulder width (a pedestrian's position is the centre of a body about 0.45 m wide) plus 0.25 m for the
/// error of a tracked centre: a pedestrian this close to the car's outline touches it.
pub const DEFAULT_MARGIN_M: f64 = 0.5;
/// A first step "over the threshold" is one whose probability is over 5%. Uncalibrated, with the default 20
/// samples, that is at least two samples there, so that one stray sample does not raise it.
pub const DEFAULT_THRESHOLD: f64 = 0.05;
/// Most plans one request may carry: a planner's own vehicle and the few it negotiates with, not the scene's
/// traffic (observed vehicles are extrapolated without plans).
pub const MAX_PLANS: usize = 16;
/// Most alternative paths of one vehicle a request may ask forecasts for (`scene::Alternatives`).
pub const MAX_ALTERNATIVES: usize = 8;
/// Footprints and margins beyond these are not vehicles: a bus is about 18 m long and 2.6 m wide.
pub const MAX_FOOTPRINT_M: f64 = 30.0;
pub const MAX_MARGIN_M: f64 = 10.0;
/// A path that moves less than this between steps keeps the heading it had (a stopped car still points its way).
const STILL_M: f64 = 1e-3;

/// A vehicle's outline: length along its heading, width across, metres.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Footprint {
    pub length: f64,
    pub width: f64,
}

/// Where a vehicle will be, as the caller plans it: 12 positions at the forecast's horizon times, in the caller's
/// frame. An `id` that is an observed vehicle's is that vehicle's plan (instead of its constant-velocity
/// extrapolation); any other id is a vehicle of its own (the planner's, not in the frames).
/// Its JSON reader (objects only) is `wire::scene_json`'s.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Plan {
    pub id: String,
    pub path: Vec<[f64; 2]>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub footprint: Option<Footprint>,
}

/// `output.conflicts` as sent: absent fields take the defaults above.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ConflictRequest {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub margin: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub threshold: Option<f64>,
}

/// `output.conflicts`, checked.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ConflictSettings {
    pub margin: f64,
    pub threshold: f64,
}

/// Where a conflict's vehicle future comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FutureSource {
    /// The request's plan of that id.
    Plan,
    /// An observed vehicle without a plan: its last observed velocity held for 4.8 s.
    ConstantVelocity,
}

/// A vehicle's future as conflicts read it: its id (text), where it is at each of the 12 steps, its outline and
/// where that future comes from.
#[derive(Debug, Clone, PartialEq)]
pub struct VehicleFuture {
    pub id: String,
    pub path: Track,
    /// The direction it points at each step (unit vectors).
    pub heading: [[f64; 2]; PRED_LEN],
    pub footprint: Footprint,
    pub source: FutureSource,
}

impl VehicleFuture {
    /// `path` after `last` (its position at t0, when observed): the heading at a step is the direction of travel
    /// around it, kept through stops, the first one taken back to the start; with no movement at all, the
    /// direction `at_rest` (its observed heading), else +x.
    pub fn new(id: String, path: Track, last: Option<[f64; 2]>, at_rest: Option<[f64; 2]>, footprint: Footprint, source: FutureSource) -> VehicleFuture {
        let points: Vec<[f64; 2]> = last.into_iter().chain(path.iter().copied()).collect();
        let offset = points.len() - PRED_LEN;
        let mut heading: [Option<[f64; 2]>; PRED_LEN] = [None; PRED_LEN];
        for (k, h) in heading.iter_mut().enumerate() {
            let i = k + offset;
            let (a, b) = (points[i.saturating_sub(1)], points[(i + 1).min(points.len() - 1)]);
            *h = unit([b[0] - a[0], b[1] - a[1]]);
        }
        // kept through stops, then the first known taken back to the start
        for k in 1..PRED_LEN {
            if heading[k].is_none() {
                heading[k] = heading[k - 1];
            }
        }
        let first = heading.iter().flatten().next().copied().or(at_rest.and_then(unit)).unwrap_or([1.0, 0.0]);
        let heading = heading.map(|h| h.unwrap_or(first));
        VehicleFuture { id, path, heading, footprint, source }
    }

    /// `path` of a vehicle seen at `last` at t0 and at `before` a step earlier (where it was): its heading at rest
    /// is the direction of that last step. What the service builds for an observed vehicle's future, and what
    /// `pedcast eval` builds of a vehicle's true one.
    pub fn observed(id: String, path: Track, last: [f64; 2], before: Option<[f64; 2]>, footprint: Footprint, source: FutureSource) -> VehicleFuture {
        let seen_heading = before.map(|b| [last[0] - b[0], last[1] - b[1]]);
        VehicleFuture::new(id, path, Some(last), seen_heading, footprint, source)
    }
}

fn unit(v: [f64; 2]) -> Option<[f64; 2]> {
    let n = v[0].hypot(v[1]);
    (n > STILL_M).then(|| [v[0] / n, v[1] / n])
}

/// One pedestrian against one vehicle's future.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Conflict {
    pub vehicle: String,
    pub source: FutureSource,
    /// The probability that the pedestrian is inside the grown footprint at some step: the model's calibration
    /// of `sample_share` where it has one that holds (`calibrated`), else `sample_share` itself.
    pub probability: f64,
    /// The same at each of the 12 steps, of `sample_share_per_step`.
    pub per_step: [f64; PRED_LEN],
    /// The first step (1 = t0 + 0.4 s … 12) whose probability (`per_step`) exceeds the threshold; none when no
    /// step does.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub first_step: Option<u8>,
    /// The smallest distance over samples and steps from the pedestrian to the footprint (not grown), metres; 0
    /// where a sample is inside it.
    pub min_distance: f64,
    /// The share of the samples in which the pedestrian is inside the grown footprint at some step.
    pub sample_share: f64,
    /// The share of the samples in which it is inside at each of the 12 steps.
    pub sample_share_per_step: [f64; PRED_LEN],
    /// Whether `probability` and `per_step` are calibrated: the model has a calibration, and the conflict is at
    /// the footprint and margin it was fitted at.
    pub calibrated: bool,
}

/// The position `p` in the frame of a footprint centred at `c` pointing along `h`: (along, across).
fn local(p: [f64; 2], c: [f64; 2], h: [f64; 2]) -> [f64; 2] {
    let d = [p[0] - c[0], p[1] - c[1]];
    [d[0] * h[0] + d[1] * h[1], -d[0] * h[1] + d[1] * h[0]]
}

/// The conflicts of a pedestrian's `samples` with `vehicle`, as `settings` say, the shares calibrated by
/// `calibration` where it holds.
pub fn conflict(samples: &[Track], vehicle: &VehicleFuture, settings: &ConflictSettings, calibration: Option<&ConflictCalibration>) -> Conflict {
    let (half_l, half_w) = (vehicle.footprint.length / 2.0, vehicle.footprint.width / 2.0);
    // The squared distance is compared, and its root taken once: a root (or libm's hypot) per point would cost
    // more than the rest of the test.
    let (mut inside_at, mut inside_any, mut min_sq) = ([0usize; PRED_LEN], 0usize, f64::INFINITY);
    for sample in samples {
        let mut any = false;
        for k in 0..PRED_LEN {
            let [a, c] = local(sample[k], vehicle.path[k], vehicle.heading[k]);
            let (out_a, out_c) = ((a.abs() - half_l).max(0.0), (c.abs() - half_w).max(0.0));
            min_sq = min_sq.min(out_a * out_a + out_c * out_c);
            if a.abs() <= half_l + settings.margin && c.abs() <= half_w + settings.margin {
                inside_at[k] += 1;
                any = true;
            }
        }
        inside_any += any as usize;
    }
    let s = samples.len().max(1) as f64;
    let (sample_share, sample_share_per_step) = (inside_any as f64 / s, inside_at.map(|c| c as f64 / s));
    // The maps were fitted at the default footprint and margin: elsewhere the shares are answered as they are.
    let calibration = calibration.filter(|_| vehicle.footprint == DEFAULT_FOOTPRINT && settings.margin == DEFAULT_MARGIN_M);
    let (probability, per_step) = calibration.map_or((sample_share, sample_share_per_step), |c| c.apply(sample_share, &sample_share_per_step));
    let first_step = per_step.iter().position(|&p| p > settings.threshold).map(|k| k as u8 + 1);
    Conflict {
        vehicle: vehicle.id.clone(),
        source: vehicle.source,
        probability,
        per_step,
        first_step,
        min_distance: min_sq.sqrt(),
        sample_share,
        sample_share_per_step,
        calibrated: calibration.is_some(),
    }
}

/// A vehicle observed at its last two steps (`positions` at steps 7 and 8 of the observation, `None` where
/// unobserved) held at its velocity for the 12 future steps; `None` when it is not observed at t0. Observed at
/// t0 alone, it stands still.
pub fn constant_velocity(last_two: [Option<[f64; 2]>; 2]) -> Option<Track> {
    let now = last_two[1]?;
    let v = last_two[0].map_or([0.0, 0.0], |before| [now[0] - before[0], now[1] - before[1]]);
    Some(std::array::from_fn(|k| [now[0] + v[0] * (k + 1) as f64, now[1] + v[1] * (k + 1) as f64]))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn line(x0: f64, dx: f64, y: f64) -> Track {
        std::array::from_fn(|k| [x0 + dx * (k + 1) as f64, y])
    }

    fn settings() -> ConflictSettings {
        ConflictSettings { margin: DEFAULT_MARGIN_M, threshold: DEFAULT_THRESHOLD }
    }

    #[test]
    fn a_pedestrian_in_the_grown_footprint_is_in_conflict_and_its_distance_is_to_the_outline() {
        // A car driving +x at 2 m per step from x = 0, its outline 4.5 × 1.8 m; the pedestrian stands at x = 10.
        let car = VehicleFuture::new("car".into(), line(0.0, 2.0, 0.0), Some([0.0, 0.0]), None, DEFAULT_FOOTPRINT, FutureSource::Plan);
        assert!(car.heading.iter().all(|h| *h == [1.0, 0.0]));
        // on the car's line (y = 0), 1.2 m beside it (inside the 0.9 + 0.5 m grown half-width), 2 m beside it
        let (on, beside, clear) = ([[10.0, 0.0]; PRED_LEN], [[10.0, 1.2]; PRED_LEN], [[10.0, 2.0]; PRED_LEN]);
        let c = conflict(&[on, beside, clear, clear], &car, &settings(), None);
        // at step 5 the car's centre is at x = 10; steps 4..6 put x = 10 within 2.25 + 0.5 m of it
        assert_eq!(c.per_step.map(|p| (p * 4.0) as u8), [0, 0, 0, 2, 2, 2, 0, 0, 0, 0, 0, 0]);
        assert_eq!((c.probability, c.first_step, c.min_distance), (0.5, Some(4), 0.0));
        // one sample in twenty stays under the default threshold; two exceed it
        let mut twenty = vec![clear; 20];
        twenty[0] = on;
        assert_eq!(conflict(&twenty, &car, &settings(), None).first_step, None);
        twenty[1] = on;
        assert_eq!(conflict(&twenty, &car, &settings(), None).first_step, Some(4));
        // nobody near: the distance is to the outline, 2.0 - 0.9 m at best
        let far = conflict(&[clear], &car, &settings(), None);
        assert_eq!((far.probability, far.first_step), (0.0, None));
        assert!((far.min_distance - 1.1).abs() < 1e-12, "{}", far.min_distance);
    }

    #[test]
    fn a_calibration_maps_the_shares_at_its_own_geometry_only_and_the_first_step_reads_the_calibrated_value() {
        let car = VehicleFuture::new("car".into(), line(0.0, 2.0, 0.0), Some([0.0, 0.0]), None, DEFAULT_FOOTPRINT, FutureSource::Plan);
        let (on, clear) = ([[10.0, 0.0]; PRED_LEN], [[10.0, 2.0]; PRED_LEN]);
        let mut twenty = vec![clear; 20];
        // one sample in twenty: a raw share of 0.05, under the threshold; a model that is right one time in five
        // when one sample in twenty is in the footprint
        twenty[0] = on;
        let (share, at_some_step, per_step) = (vec![0.0, 0.05, 1.0], vec![0.0, 0.2, 0.9], vec![0.0, 0.1, 0.8]);
        let calibration =
            ConflictCalibration { method: "isotonic".into(), fitted_on: "dut select".into(), cases: 1, share, at_some_step, per_step }.checked().unwrap();
        let c = conflict(&twenty, &car, &settings(), Some(&calibration));
        assert!(c.calibrated);
        assert_eq!((c.sample_share, c.sample_share_per_step[3], c.sample_share_per_step[0]), (0.05, 0.05, 0.0));
        assert!((c.probability - 0.2).abs() < 1e-12 && (c.per_step[3] - 0.1).abs() < 1e-12 && c.per_step[0] == 0.0, "{c:?}");
        assert_eq!(c.first_step, Some(4), "0.1 at step 4 is over the 0.05 threshold");
        // another margin, or another footprint, is not what the map was fitted at: the raw shares
        let wide = conflict(&twenty, &car, &ConflictSettings { margin: 1.0, ..settings() }, Some(&calibration));
        assert!(!wide.calibrated && wide.probability == wide.sample_share && wide.per_step == wide.sample_share_per_step);
        let bus = VehicleFuture { footprint: Footprint { length: 12.0, width: 2.5 }, ..car.clone() };
        assert!(!conflict(&twenty, &bus, &settings(), Some(&calibration)).calibrated);
        assert_eq!(conflict(&twenty, &car, &settings(), None).first_step, None);
    }

    #[test]
    fn the_footprint_turns_with_the_path_and_keeps_its_heading_through_stops() {
        // North (+y) for 6 steps, then stopped: the heading stays north.
        let path: Track = std::array::from_fn(|k| [0.0, (k.min(5) + 1) as f64]);
        let car = VehicleFuture::new("c".into(), path, Some([0.0, 0.0]), None, DEFAULT_FOOTPRINT, FutureSource::ConstantVelocity);
        assert!(car.heading.iter().all(|h| (h[0].abs() < 1e-12) && (h[1] - 1.0).abs() < 1e-12), "{:?}", car.heading);
        // 2 m east of the stopped car: outside a north-pointing car (half-width 0.9 + 0.5), inside an east one
        let east = [[2.0, 6.0]; PRED_LEN];
        assert_eq!(conflict(&[east], &car, &settings(), None).probability, 0.0);
        // a plan that never moves points the way the vehicle was seen pointing, else +x
        let parked = VehicleFuture::new("p".into(), [[0.0, 6.0]; PRED_LEN], None, Some([1.0, 0.0]), DEFAULT_FOOTPRINT, FutureSource::Plan);
        assert_eq!(conflict(&[east], &parked, &settings(), None).probability, 1.0);
        let unknown = VehicleFuture::new("u".into(), [[0.0, 6.0]; PRED_LEN], None, None, DEFAULT_FOOTPRINT, FutureSource::Plan);
        assert_eq!(unknown.heading[0], [1.0, 0.0]);
    }

    #[test]
    fn plans_footprints_and_options_are_objects_only() {
        let parse = |body: &str| crate::wire::json::parse::<crate::scene::PredictRequest>(body.as_bytes());
        let ok = parse(r#"{"frames": [], "plans": [{"id": "a", "path": [], "footprint": null}], "output": {"conflicts": null}}"#).unwrap();
        assert_eq!((ok.plans[0].footprint, ok.output.unwrap().conflicts), (None, None));
        let parsed = parse(r#"{"frames": [], "plans": [{"id": "a", "path": [], "footprint": {"length": 4, "width": 2}}]}"#).unwrap();
        assert_eq!(parsed.plans[0].footprint, Some(Footprint { length: 4.0, width: 2.0 }));
        for body in [
            r#"{"frames": [], "plans": [["a", []]]}"#,
            r#"{"frames": [], "plans": [{"id": "a", "path": [], "footprint": [4, 2]}]}"#,
            r#"{"frames": [], "output": {"conflicts": [null, null]}}"#,
            r#"{"frames": [], "output": {"conflicts": {"radius": 1}}}"#,
        ] {
            assert!(parse(body).is_err(), "{body}");
        }
    }

    #[test]
    fn constant_velocity_holds_the_last_step_and_settings_are_checked() {
        assert_eq!(constant_velocity([Some([0.0, 0.0]), Some([1.0, 2.0])]).unwrap()[11], [13.0, 26.0]);
        assert_eq!(constant_velocity([None, Some([1.0, 2.0])]).unwrap()[11], [1.0, 2.0]);
        assert_eq!(constant_velocity([Some([0.0, 0.0]), None]), None);
        assert_eq!(crate::validate::conflict_settings(&ConflictRequest::default()), Ok(settings()));
        let bad = crate::validate::conflict_settings(&ConflictRequest { margin: Some(-1.0), threshold: None }).unwrap_err();
        assert_eq!(bad.0, "output.conflicts.margin");
        let bad = crate::validate::conflict_settings(&ConflictRequest { margin: None, threshold: Some(1.0) }).unwrap_err();
        assert_eq!(bad.0, "output.conflicts.threshold");
    }
}
