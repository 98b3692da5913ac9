//! Sessions: a simulation sends one frame per scene per tick, and the core keeps each scene's history, so that a
//! forecast costs the client one frame, not the whole window.
//!
//! A scene's history is exactly what `validate` reads of a scene: the frames from the last one at or before the
//! first observation step (t0 − 2.8 s) on; older frames cannot shape a forecast and are dropped as frames arrive.
//! Every frame is checked as it arrives (`validate::check_frame`, the rules `Predict` applies), so a kept frame
//! never fails a later forecast. A forecast is then a `Predict` of the held frames, with the session's options and
//! the seed `seed_for` derives: the same bytes as `Predict` on those frames with that seed, by construction.
//!
//! The seed depends on the session's base seed, the scene's id and the forecast's t0 only, not on how many ticks
//! came before: a client that resumes on another replica, resending the retained frames, gets the answers it
//! would have had.

use std::collections::{HashMap, HashSet, VecDeque};
use std::sync::Arc;
use std::time::Instant;

use metrics::{counter, gauge};
use tokio::sync::{OwnedSemaphorePermit, Semaphore};

use super::online::{Asked, OnlineScores, Unscored};
use crate::contract::HISTORY_S;
use crate::error::PredictError;
use crate::metrics as m;
use crate::scene::{Alternatives, CompactFrame, Frame, OutputRequest, Plan, PredictRequest};
use crate::validate::{self, Limits, TIME_EPS};

mod history;
mod options;
use history::{expand, held_bytes, last_two, roster_bytes, Roster, SceneHistory};
pub use options::{seed_for, SeedPolicy, SessionLimits, SessionOptions};

/// What a scene's update comes to.
#[derive(Debug)]
pub enum SceneStep {
    /// The frames were kept; no forecast was asked.
    Held,
    /// A forecast to run: `Predict` of the held frames (`with_request`) at t0, their last frame's time.
    Forecast { t0: f64 },
    /// A forecast was asked, but the scene holds less history than the models need.
    WarmingUp { history_s: f64, needed_s: f64 },
    /// The update broke a rule; nothing of it was kept.
    Failed(PredictError),
}

/// Why a scene stopped being held.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EndReason {
    Asked,
    Idle,
}

impl EndReason {
    pub fn as_str(self) -> &'static str {
        match self {
            EndReason::Asked => "ended",
            EndReason::Idle => "idle",
        }
    }
}

/// The sessions-per-process cap, shared by every session of a `Predictor`.
#[derive(Clone)]
pub(crate) struct SessionCap(Arc<Semaphore>);

impl SessionCap {
    pub(crate) fn new(limit: usize) -> Self {
        SessionCap(Arc::new(Semaphore::new(limit)))
    }
}

/// One client's scenes and their history. Dropping it (the client's stream ended or vanished) frees everything
/// at once, and its place under the cap.
pub struct Session {
    options: SessionOptions,
    base_seed: u64,
    limits: SessionLimits,
    frame_limits: Limits,
    scenes: HashMap<String, SceneHistory>,
    /// Of the scenes' history; `scores` holds its own, and both count toward `limits.max_bytes`.
    bytes: usize,
    /// None with online scoring off.
    scores: Option<OnlineScores>,
    /// The update whose forecast `with_request` is yet to prepare: kept only if the forecast's rules pass.
    unsettled: Option<Unsettled>,
    /// `scores`' bytes as the bytes gauge last counted them.
    scoring_bytes: usize,
    opened: Instant,
    last_message: Instant,
    _place: OwnedSemaphorePermit,
}

/// An update taken into its scene whose forecast's rules on the held frames as a whole are still to pass: what
/// puts the scene back as it was if they do not (`undo`), and what online scoring is still to see if they do
/// (`settle`).
struct Unsettled {
    scene_id: String,
    new_scene: bool,
    /// Frames held before the update, and the update's frames after them.
    held_before: usize,
    added: usize,
    /// The frames the update pushed out of the window, oldest first (some of its own, if it sent many).
    dropped: Vec<Frame>,
    /// The roster before, where the update changed it.
    roster: Option<Roster>,
    bytes: usize,
    last_frame: Instant,
}

impl Session {
    /// A session under `cap`, or `Overloaded` when the process holds as many as it may.
    pub(crate) fn open(cap: &SessionCap, options: SessionOptions, limits: SessionLimits, frame_limits: Limits, now: Instant) -> Result<Session, PredictError> {
        let place = cap.0.clone().try_acquire_owned().map_err(|_| {
            counter!(m::REJECTED, "reason" => "sessions").increment(1);
            PredictError::Overloaded { reason: "as many sessions open as --max-sessions allows", retry_after_s: 1 }
        })?;
        let num_samples = validate::num_samples(&PredictRequest { num_samples: options.num_samples, ..Default::default() })?;
        validate::output(options.output.as_ref(), num_samples)?;
        gauge!(m::SESSIONS_OPEN).increment(1.0);
        let base_seed = options.seed.unwrap_or_else(rand::random);
        let scores = options.online_scoring.unwrap_or(true).then(|| OnlineScores::new(frame_limits.max_gap_s));
        Ok(Session {
            options,
            base_seed,
            limits,
            frame_limits,
            scenes: HashMap::new(),
            bytes: 0,
            scores,
            unsettled: None,
            scoring_bytes: 0,
            opened: now,
            last_message: now,
            _place: place,
        })
    }

    /// The seed forecasts derive theirs from: the client's, or the one drawn at `open`.
    pub fn base_seed(&self) -> u64 {
        self.base_seed
    }

    pub fn options(&self) -> &SessionOptions {
        &self.options
    }

    pub fn limits(&self) -> &SessionLimits {
        &self.limits
    }

    /// A message arrived: the session is not idle.
    pub fn touch(&mut self, now: Instant) {
        self.last_message = now;
    }

    /// `frames`, then `compact`, for scene `scene_id` (a new scene if it is not held), then, if `forecast`, what
    /// the forecast is. A `Forecast` keeps the update only once `with_request` has found that the forecast's rules
    /// pass: it is to be called next.
    pub fn update(&mut self, scene_id: &str, frames: Vec<Frame>, compact: Option<CompactFrame>, forecast: bool, now: Instant) -> SceneStep {
        if let Some(unsettled) = self.unsettled.take() {
            self.settle(unsettled);
        }
        let unsettled = match self.take_frames(scene_id, frames, compact, now) {
            Err(e) => return SceneStep::Failed(e),
            Ok(unsettled) => unsettled,
        };
        let step = if forecast { self.forecast(scene_id) } else { SceneStep::Held };
        match step {
            SceneStep::Forecast { .. } => self.unsettled = Some(unsettled),
            _ => self.settle(unsettled),
        }
        step
    }

    fn take_frames(&mut self, scene_id: &str, mut frames: Vec<Frame>, compact: Option<CompactFrame>, now: Instant) -> Result<Unsettled, PredictError> {
        validate::scene_id(scene_id)?;
        let known = self.scenes.get(scene_id);
        if known.is_none() && self.scenes.len() >= self.limits.max_scenes {
            counter!(m::SESSION_BOUNDS, "bound" => "scenes").increment(1);
            return Err(PredictError::TooManySessionScenes { limit: self.limits.max_scenes });
        }
        let empty = Roster::default();
        let roster = match compact {
            Some(c) => {
                let (frame, roster) = expand(known.map_or(&empty, |s| &s.roster), c, frames.len())?;
                frames.push(frame);
                roster
            }
            None => None,
        };
        let mut prev_t = known.and_then(|s| s.frames.back()).map(|f| f.t);
        let mut seen = HashSet::new();
        for (i, frame) in frames.iter().enumerate() {
            validate::check_frame(i, frame, prev_t, &self.frame_limits, &mut seen)?;
            prev_t = Some(frame.t);
        }
        let (old_bytes, old_roster) = known.map_or((0, 0), |s| (s.bytes, roster_bytes(&s.roster.agents)));
        let new_roster = roster.as_ref().map_or(old_roster, |r| roster_bytes(&r.agents));
        let added: usize = frames.iter().map(held_bytes).sum();
        // The window as it will be: the frames the new ones push out of it leave as they come in, so that a steady
        // scene whose window fits is never refused for the frame that replaces its oldest.
        let leaving = known.map_or(0, |s| s.leaving(&frames));
        let would_hold = self.bytes - old_roster + new_roster + added - leaving + self.scoring_bytes;
        if would_hold > self.limits.max_bytes {
            counter!(m::SESSION_BOUNDS, "bound" => "bytes").increment(1);
            return Err(PredictError::SessionMemoryExceeded { would_hold, limit: self.limits.max_bytes });
        }
        let new_scene = known.is_none();
        let scene = match self.scenes.get_mut(scene_id) {
            Some(scene) => scene,
            None => {
                gauge!(m::SESSION_SCENES).increment(1.0);
                self.scenes.entry(scene_id.to_string()).or_insert(SceneHistory {
                    frames: VecDeque::new(),
                    roster: Roster::default(),
                    bytes: 0,
                    last_frame: now,
                })
            }
        };
        let last_frame = scene.last_frame;
        if !frames.is_empty() {
            scene.last_frame = now;
        }
        let (held_before, count) = (scene.frames.len(), frames.len());
        scene.frames.extend(frames);
        let roster = roster.map(|roster| std::mem::replace(&mut scene.roster, roster));
        let dropped = scene.drop_unused();
        scene.bytes = old_bytes - old_roster + added - dropped.iter().map(held_bytes).sum::<usize>() + new_roster;
        self.bytes = self.bytes - old_bytes + scene.bytes;
        gauge!(m::SESSION_BYTES).increment(scene.bytes as f64 - old_bytes as f64);
        Ok(Unsettled { scene_id: scene_id.to_string(), new_scene, held_before, added: count, dropped, roster, bytes: old_bytes, last_frame })
    }

    /// Keeps an update for good: online scoring sees its frames.
    fn settle(&mut self, u: Unsettled) {
        let (Some(scores), Some(scene)) = (self.scores.as_mut(), self.scenes.get(&u.scene_id)) else { return };
        // The update's frames in order: those pushed out already, then those still held, at the end.
        let dropped_own = u.dropped.len().saturating_sub(u.held_before);
        let own_dropped = &u.dropped[u.dropped.len() - dropped_own..];
        let own_held = scene.frames.range(scene.frames.len() - (u.added - dropped_own)..);
        for frame in own_dropped.iter().chain(own_held) {
            scores.observe(&u.scene_id, frame);
        }
        self.count_scoring_bytes();
    }

    /// Puts the scene back as it was before the update `u`.
    fn undo(&mut self, u: Unsettled) {
        if u.new_scene {
            if let Some(scene) = self.scenes.remove(&u.scene_id) {
                self.forget(&scene);
            }
            return;
        }
        let Some(scene) = self.scenes.get_mut(&u.scene_id) else { return };
        let mut frames = VecDeque::from(u.dropped);
        frames.append(&mut scene.frames);
        frames.truncate(u.held_before);
        scene.frames = frames;
        if let Some(roster) = u.roster {
            scene.roster = roster;
        }
        scene.last_frame = u.last_frame;
        gauge!(m::SESSION_BYTES).increment(u.bytes as f64 - scene.bytes as f64);
        self.bytes = self.bytes - scene.bytes + u.bytes;
        scene.bytes = u.bytes;
    }

    fn forecast(&self, scene_id: &str) -> SceneStep {
        // 2.8, not 0.4 × 7 = 2.8000000000000003: what a client reads.
        let needed_s = (HISTORY_S * 1e9).round() / 1e9;
        let frames = self.scenes.get(scene_id).map(|s| &s.frames);
        let (Some(first), Some(last)) = (frames.and_then(|f| f.front()), frames.and_then(|f| f.back())) else {
            return SceneStep::WarmingUp { history_s: 0.0, needed_s };
        };
        let history_s = last.t - first.t;
        if history_s < HISTORY_S - TIME_EPS {
            return SceneStep::WarmingUp { history_s, needed_s };
        }
        SceneStep::Forecast { t0: last.t }
    }

    /// `f` of the `Predict` request a forecast of `scene_id` is now: the held frames (lent, not copied), the
    /// session's options, the seed of the forecast (`seed_for`, or the base seed) and the forecast's own `plans`.
    /// `f` checks the rules on the frames as a whole: where it refuses, the update that asked the forecast is not
    /// kept. With online scoring, a forecast `f` takes is expected (`answered` or `forecast_failed` with its t0),
    /// and asks for samples whatever the client asked: scoring reads them, and `online::Predicted::take` removes
    /// them again where the client did not ask for them (`keeps_samples`).
    pub fn with_request<T>(
        &mut self,
        scene_id: &str,
        plans: Vec<Plan>,
        alternatives: Option<Alternatives>,
        f: impl FnOnce(&PredictRequest) -> Result<T, PredictError>,
    ) -> Result<T, PredictError> {
        // The update of this forecast (`update` just answered `Forecast` for it); another scene's is kept as is.
        let unsettled = match self.unsettled.take() {
            Some(u) if u.scene_id != scene_id => {
                self.settle(u);
                None
            }
            u => u,
        };
        let held = self.scenes.get_mut(scene_id).map(|s| std::mem::take(&mut s.frames)).unwrap_or_default();
        let t0 = held.back().map_or(0.0, |f| f.t);
        let mut output = self.options.output;
        if self.scores.is_some() && !held.is_empty() {
            output.get_or_insert_with(OutputRequest::default).samples = Some(true);
        }
        let seed = match self.options.seed_policy {
            SeedPolicy::PerForecast => seed_for(self.base_seed, scene_id, t0),
            SeedPolicy::Fixed => self.base_seed,
        };
        let request = PredictRequest {
            model: self.options.model.clone(),
            num_samples: self.options.num_samples,
            seed: Some(seed),
            frames: Vec::from(held),
            output,
            plans,
            alternatives,
        };
        let answer = f(&request);
        if let Some(scene) = self.scenes.get_mut(scene_id) {
            scene.frames = VecDeque::from(request.frames);
        }
        match (answer.is_ok(), unsettled) {
            (true, Some(u)) => self.settle(u),
            (false, Some(u)) => self.undo(u),
            (_, None) => {}
        }
        if answer.is_ok() {
            let room = self.limits.max_bytes.saturating_sub(self.bytes + self.scoring_bytes);
            if let (Some(scores), Some((last, before))) = (self.scores.as_mut(), self.scenes.get(scene_id).and_then(|s| last_two(&s.frames))) {
                let asked = output.and_then(|o| o.conflicts).map(|c| Asked::new(c.margin, &request.plans));
                scores.asked(scene_id, last, before, asked.as_ref(), room);
            }
            self.count_scoring_bytes();
        }
        answer
    }

    /// Whether an answer carries the samples (the client's `output.samples`, on by default).
    pub fn keeps_samples(&self) -> bool {
        self.options.output.and_then(|o| o.samples).unwrap_or(true)
    }

    /// Whether forecasts are scored online (`with_request`).
    pub fn scores_online(&self) -> bool {
        self.scores.is_some()
    }

    /// The forecast of `scene_id` at `t0` was answered: `predicted` waits for the frames of its horizon.
    pub fn answered(&mut self, scene_id: &str, t0: f64, predicted: super::online::Predicted) {
        let room = self.limits.max_bytes.saturating_sub(self.bytes + self.scoring_bytes);
        if let Some(scores) = self.scores.as_mut() {
            scores.answered(scene_id, t0, predicted, room);
        }
        self.count_scoring_bytes();
    }

    /// The forecast of `scene_id` at `t0` failed: there is nothing to score.
    pub fn forecast_failed(&mut self, scene_id: &str, t0: f64) {
        if let Some(scores) = self.scores.as_mut() {
            scores.failed(scene_id, t0);
        }
        self.count_scoring_bytes();
    }

    /// The online scores so far; None with online scoring off.
    pub fn scores(&self) -> Option<&OnlineScores> {
        self.scores.as_ref()
    }

    /// Moves the bytes gauge by what scoring holds now, against what it last counted.
    fn count_scoring_bytes(&mut self) {
        let now = self.scores.as_ref().map_or(0, OnlineScores::bytes);
        gauge!(m::SESSION_BYTES).increment(now as f64 - self.scoring_bytes as f64);
        self.scoring_bytes = now;
    }

    /// Stops holding `scene_id`; false if it was not held.
    pub fn end(&mut self, scene_id: &str) -> bool {
        if let Some(scores) = self.scores.as_mut() {
            scores.end_scene(scene_id, Unscored::SceneEnded);
        }
        self.count_scoring_bytes();
        self.scenes.remove(scene_id).map(|scene| self.forget(&scene)).is_some()
    }

    /// The scenes that have had no frame for the idle timeout, ended, with the time of their last frame.
    pub fn end_idle_scenes(&mut self, now: Instant) -> Vec<(String, f64)> {
        let idle = self.limits.idle_timeout;
        let ended: Vec<(String, f64)> = self
            .scenes
            .iter()
            .filter(|(_, s)| now.duration_since(s.last_frame) >= idle)
            .map(|(id, s)| (id.clone(), s.frames.back().map_or(0.0, |f| f.t)))
            .collect();
        for (id, _) in &ended {
            self.end(id);
            counter!(m::SESSION_BOUNDS, "bound" => "scene_idle").increment(1);
        }
        ended
    }

    /// Why the session must end now, if it must: its lifetime is over, or nothing arrived for the idle timeout.
    pub fn over(&self, now: Instant) -> Option<PredictError> {
        if now.duration_since(self.opened) >= self.limits.max_lifetime {
            counter!(m::SESSION_BOUNDS, "bound" => "lifetime").increment(1);
            return Some(PredictError::SessionExpired { seconds: self.limits.max_lifetime.as_secs() });
        }
        if now.duration_since(self.last_message) >= self.limits.idle_timeout {
            counter!(m::SESSION_BOUNDS, "bound" => "session_idle").increment(1);
            return Some(PredictError::SessionIdle { seconds: self.limits.idle_timeout.as_secs() });
        }
        None
    }

    /// The time of the last frame held for `scene_id`.
    pub fn last_t(&self, scene_id: &str) -> Option<f64> {
        self.scenes.get(scene_id).and_then(|s| s.frames.back()).map(|f| f.t)
    }

    pub fn scenes_held(&self) -> usize {
        self.scenes.len()
    }

    /// History and scoring buffers.
    pub fn bytes_held(&self) -> usize {
        self.bytes + self.scoring_bytes
    }

    fn forget(&mut self, scene: &SceneHistory) {
        self.bytes -= scene.bytes;
        gauge!(m::SESSION_SCENES).decrement(1.0);
        gauge!(m::SESSION_BYTES).decrement(scene.bytes as f64);
    }
}

impl Drop for Session {
    fn drop(&mut self) {
        gauge!(m::SESSIONS_OPEN).decrement(1.0);
        gauge!(m::SESSION_SCENES).decrement(self.scenes.len() as f64);
        gauge!(m::SESSION_BYTES).decrement((self.bytes + self.scoring_bytes) as f64);
    }
}

#[cfg(test)]
mod tests {
    use std::time::Duration;

    use super::options::splitmix64;
    use super::*;
    use crate::scene::{Agent, AgentId};

    fn frame(t: f64, x: f64) -> Frame {
        Frame { t, agents: vec![Agent { id: AgentId::Int(1), kind: "pedestrian".into(), x, y: 0.0 }] }
    }

    fn session(limits: SessionLimits) -> Session {
        let cap = SessionCap::new(limits.max_sessions);
        Session::open(&cap, SessionOptions { seed: Some(7), ..Default::default() }, limits, Limits::DEFAULT, Instant::now()).unwrap()
    }

    #[test]
    fn a_scene_warms_up_then_forecasts_on_the_frames_it_holds() {
        let mut s = session(SessionLimits::DEFAULT);
        let now = Instant::now();
        for i in 0..28 {
            let step = s.update("a", vec![frame(i as f64 * 0.1, i as f64 * 0.1)], None, true, now);
            assert!(matches!(step, SceneStep::WarmingUp { needed_s, .. } if needed_s == 2.8), "{i}: {step:?}");
        }
        let SceneStep::Forecast { t0 } = s.update("a", vec![frame(2.8, 2.8)], None, true, now) else { panic!() };
        let (frames, seed) = s.with_request("a", Vec::new(), None, |r| Ok((r.frames.len(), r.seed))).unwrap();
        assert_eq!((t0, frames, seed), (2.8, 29, Some(seed_for(7, "a", 2.8))));
        // At 10 Hz a scene holds 29 frames: t0 − 2.8 s … t0.
        for i in 29..100 {
            s.update("a", vec![frame(i as f64 * 0.1, 0.0)], None, false, now);
        }
        assert!(matches!(s.update("a", vec![], None, true, now), SceneStep::Forecast { .. }));
        let request = s.with_request("a", Vec::new(), None, |r| Ok(r.clone())).unwrap();
        assert_eq!(request.frames.len(), 29);
        assert!((request.frames[0].t - 7.1).abs() < 1e-9, "{}", request.frames[0].t);
        let scoring = s.scores().map_or(0, |o| o.bytes());
        assert_eq!(s.bytes_held(), request.frames.iter().map(held_bytes).sum::<usize>() + scoring);
    }

    #[test]
    fn a_bad_frame_is_refused_and_not_kept() {
        let mut s = session(SessionLimits::DEFAULT);
        let now = Instant::now();
        s.update("a", vec![frame(1.0, 0.0)], None, false, now);
        let SceneStep::Failed(e) = s.update("a", vec![frame(0.5, 0.0)], None, false, now) else { panic!() };
        assert_eq!((e.code(), e.details()[0].path.as_str()), ("timestamps_not_increasing", "frames[0].t"));
        let SceneStep::Failed(e) = s.update("a", vec![frame(2.0, f64::NAN)], None, true, now) else { panic!() };
        assert_eq!(e.code(), "non_finite_number");
        let SceneStep::WarmingUp { history_s, .. } = s.update("a", vec![], None, true, now) else { panic!() };
        assert_eq!(history_s, 0.0);
    }

    #[test]
    fn a_compact_frame_is_the_frame_it_names_by_roster_index() {
        let mut s = session(SessionLimits::DEFAULT);
        let now = Instant::now();
        let add = vec![(AgentId::Str("v".into()), "vehicle".into()), (AgentId::Int(1), "pedestrian".into())];
        let compact = CompactFrame { t: 0.0, roster_reset: false, roster_add: add, agents: vec![1], xy: vec![0.5, 0.0], roster_version: 0 };
        assert!(matches!(s.update("a", vec![], Some(compact), false, now), SceneStep::Held));
        let bad = CompactFrame { t: 0.1, agents: vec![2], xy: vec![0.0, 0.0], ..Default::default() };
        let SceneStep::Failed(e) = s.update("a", vec![], Some(bad), false, now) else { panic!() };
        assert_eq!((e.code(), e.details()[0].path.as_str()), ("invalid_request", "compact.agents[0]"));
        for i in 1..=28 {
            let c = CompactFrame { t: i as f64 * 0.1, agents: vec![1, 0], xy: vec![0.5 + i as f64 * 0.1, 0.0, 9.0, 9.0], ..Default::default() };
            s.update("a", vec![], Some(c), false, now);
        }
        assert!(matches!(s.update("a", vec![], None, true, now), SceneStep::Forecast { .. }));
        let request = s.with_request("a", Vec::new(), None, |r| Ok(r.clone())).unwrap();
        let last = request.frames.last().unwrap();
        assert_eq!((last.agents[0].id.clone(), last.agents[1].kind.as_str(), last.agents[1].x), (AgentId::Int(1), "vehicle", 9.0));
        let SceneStep::Failed(e) = s.update("a", vec![], Some(CompactFrame { t: 3.0, agents: vec![0], xy: vec![1.0], ..Default::default() }), false, now)
        else {
            panic!()
        };
        assert_eq!(e.details()[0].path, "compact.xy");
    }

    /// A forecast whose rules on the held frames refuse it (`with_request`'s Err) leaves the scene as it was
    /// before its update: the same update, fixed, can be sent again, and online scoring never saw it.
    #[test]
    fn an_update_whose_forecast_is_refused_is_not_kept() {
        let mut s = session(SessionLimits::DEFAULT);
        let now = Instant::now();
        for i in 0..29 {
            s.update("a", vec![frame(i as f64 * 0.1, i as f64 * 0.1)], None, false, now);
        }
        let before = (s.bytes_held(), s.last_t("a"));
        let add = vec![(AgentId::Int(2), "pedestrian".into())];
        let compact = |t: f64| CompactFrame { t, roster_reset: true, roster_add: add.clone(), agents: vec![0], xy: vec![1.0, 1.0], roster_version: 1 };
        // Enough frames in one update that some of its own leave the window at once.
        let many: Vec<Frame> = (0..40).map(|k| frame(3.0 + k as f64 * 0.1, 0.0)).collect();
        assert!(matches!(s.update("a", many.clone(), Some(compact(7.0)), true, now), SceneStep::Forecast { t0 } if t0 == 7.0));
        let refused: Result<(), _> = s.with_request("a", Vec::new(), None, |_| Err(PredictError::TooManyPedestrians { limit: 1, count: 2 }));
        assert_eq!(refused.unwrap_err().code(), "too_many_pedestrians");
        assert_eq!((s.bytes_held(), s.last_t("a")), before);
        assert_eq!(s.scenes["a"].roster.version, 0);
        assert_eq!(s.scores().unwrap().pending(), 0);
        // Sent again: taken, with its roster, and its forecast expected by online scoring.
        assert!(matches!(s.update("a", many, Some(compact(7.0)), true, now), SceneStep::Forecast { .. }));
        let frames = s.with_request("a", Vec::new(), None, |r| Ok(r.frames.len())).unwrap();
        assert_eq!((frames, s.last_t("a"), s.scenes["a"].roster.version), (29, Some(7.0), 1));
        assert_eq!(s.scores().unwrap().pending(), 1);
        // A new scene whose first forecast is refused is not held at all.
        s.update("b", vec![frame(0.0, 0.0)], None, false, now);
        s.end("b");
        let old: Vec<Frame> = (0..29).map(|k| frame(k as f64 * 0.1, 0.0)).collect();
        assert!(matches!(s.update("b", old, None, true, now), SceneStep::Forecast { .. }));
        assert!(s.with_request("b", Vec::new(), None, |_| Err::<(), _>(PredictError::NoFrames)).is_err());
        assert_eq!((s.scenes_held(), s.last_t("b")), (1, None));
    }

    /// A compact frame that names a roster version the scene's roster is not at is refused: a client that
    /// pipelines finds out that an update which changed the roster was refused, instead of being read against it.
    #[test]
    fn a_compact_frame_must_follow_the_roster_version_held() {
        let mut s = session(SessionLimits::DEFAULT);
        let now = Instant::now();
        let agent = |id: i64| (AgentId::Int(id), "pedestrian".to_string());
        let c = |t: f64, reset: bool, add: Vec<(AgentId, String)>, agents: Vec<u32>, version: u64| {
            let xy = agents.iter().flat_map(|_| [0.0, 0.0]).collect();
            CompactFrame { t, roster_reset: reset, roster_add: add, agents, xy, roster_version: version }
        };
        assert!(matches!(s.update("a", vec![], Some(c(0.0, false, vec![agent(1)], vec![0], 1)), false, now), SceneStep::Held));
        assert!(matches!(s.update("a", vec![], Some(c(0.1, false, vec![], vec![0], 1)), false, now), SceneStep::Held));
        // Version 2 was refused (here: its frame goes back in time), so version 3 does not follow the roster held.
        let SceneStep::Failed(e) = s.update("a", vec![], Some(c(0.0, true, vec![agent(5), agent(6)], vec![0, 1], 2)), false, now) else { panic!() };
        assert_eq!(e.code(), "timestamps_not_increasing");
        for next in [c(0.2, false, vec![], vec![1], 2), c(0.2, false, vec![agent(7)], vec![0], 3)] {
            let SceneStep::Failed(e) = s.update("a", vec![], Some(next), false, now) else { panic!() };
            assert_eq!((e.code(), e.details()[0].path.as_str()), ("roster_mismatch", "compact.roster_version"));
        }
        // A reset may carry any version; unversioned frames are not checked.
        assert!(matches!(s.update("a", vec![], Some(c(0.2, true, vec![agent(5)], vec![0], 9)), false, now), SceneStep::Held));
        assert!(matches!(s.update("a", vec![], Some(c(0.3, false, vec![], vec![0], 0)), false, now), SceneStep::Held));
        assert!(matches!(s.update("a", vec![], Some(c(0.4, false, vec![agent(6)], vec![0, 1], 10)), false, now), SceneStep::Held));
        let SceneStep::Failed(e) = s.update("a", vec![], Some(c(0.5, false, vec![], vec![0], u64::MAX)), false, now) else { panic!() };
        assert_eq!(e.code(), "roster_mismatch");
    }

    #[test]
    fn bounds_refuse_with_their_codes() {
        let mut s = session(SessionLimits { max_scenes: 2, max_bytes: 2_000, ..SessionLimits::DEFAULT });
        let now = Instant::now();
        assert!(matches!(s.update("a", vec![frame(0.0, 0.0)], None, false, now), SceneStep::Held));
        assert!(matches!(s.update("b", vec![], None, false, now), SceneStep::Held));
        let SceneStep::Failed(e) = s.update("c", vec![], None, false, now) else { panic!() };
        assert_eq!(e.code(), "too_many_session_scenes");
        let many: Vec<Frame> = (1..40).map(|i| frame(i as f64 * 0.01, 0.0)).collect();
        let SceneStep::Failed(e) = s.update("a", many, None, false, now) else { panic!() };
        assert_eq!(e.code(), "session_memory_exceeded");
        assert!(s.end("b") && !s.end("b"));
        assert_eq!(s.scenes_held(), 1);
        let later = now + Duration::from_secs(31);
        assert_eq!(s.end_idle_scenes(later).into_iter().map(|(id, _)| id).collect::<Vec<_>>(), vec!["a".to_string()]);
        assert_eq!((s.scenes_held(), s.bytes_held()), (0, 0));
        assert_eq!(s.over(later).map(|e| e.code()), Some("session_idle"));
    }

    #[test]
    fn the_cap_counts_open_sessions() {
        let cap = SessionCap::new(1);
        let open = || Session::open(&cap, SessionOptions::default(), SessionLimits::DEFAULT, Limits::DEFAULT, Instant::now());
        let first = open().unwrap();
        assert_eq!(open().err().map(|e| e.code()), Some("overloaded"));
        drop(first);
        assert!(open().is_ok());
    }

    #[test]
    fn seeds_depend_on_base_scene_and_time_only() {
        assert_eq!(seed_for(1, "a", 2.8), seed_for(1, "a", 2.8));
        assert_ne!(seed_for(1, "a", 2.8), seed_for(1, "b", 2.8));
        assert_ne!(seed_for(1, "a", 2.8), seed_for(1, "a", 3.2));
        assert_ne!(seed_for(1, "a", 2.8), seed_for(2, "a", 2.8));
        // The documented derivation, spelled out for one case (FNV-1a of "a" is 0xaf63dc4c8601ec8c).
        assert_eq!(seed_for(0, "a", 0.0), splitmix64(0xaf63_dc4c_8601_ec8c));
    }

    /// A steady scene whose window fits the byte bound exactly is never refused: the frame that replaces the oldest
    /// is counted with the oldest gone (it was counted before it left, and a full window was refused for ever).
    #[test]
    fn a_steady_window_that_fits_the_bytes_is_never_refused_for_its_next_frame() {
        let crowd = |t: f64| Frame { t, agents: (0..564).map(|j| Agent { id: AgentId::Int(j), kind: "pedestrian".into(), x: t, y: j as f64 }).collect() };
        let hz = 8.0;
        // The steady window at 8 Hz: the frame at or before t0 − 2.8 s and every frame after it, 24 frames.
        let window: usize = (0..24).map(|k| held_bytes(&crowd(k as f64 / hz))).sum();
        let limits = SessionLimits { max_bytes: window, ..SessionLimits::DEFAULT };
        let cap = SessionCap::new(1);
        let options = SessionOptions { seed: Some(7), online_scoring: Some(false), ..Default::default() };
        let mut s = Session::open(&cap, options, limits, Limits::DEFAULT, Instant::now()).unwrap();
        let now = Instant::now();
        for k in 0..80 {
            let step = s.update("a", vec![crowd(k as f64 / hz)], None, false, now);
            assert!(matches!(step, SceneStep::Held), "frame {k}: {step:?}");
        }
        assert_eq!(s.bytes_held(), window);
        // One frame more than the window holds is still refused, and the scene goes on with a smaller frame.
        let mut bigger = crowd(80.0 / hz);
        bigger.agents.push(Agent { id: AgentId::Int(9999), kind: "pedestrian".into(), x: 0.0, y: 0.0 });
        let SceneStep::Failed(e) = s.update("a", vec![bigger], None, false, now) else { panic!() };
        assert_eq!(e.code(), "session_memory_exceeded");
        assert!(matches!(s.update("a", vec![crowd(81.0 / hz)], None, false, now), SceneStep::Held));
    }
}
