//! Online scoring in sessions against the real server: forecasts scored against the frames that follow them,
//! with `pedcast eval`'s definitions, asked as SessionStats and read in `/metrics`; a pedestrian that leaves and a
//! scene that ends counted as unscored; modes scored where asked, with the answer still Predict's bytes; conflicts
//! scored against the vehicles' true paths where asked; nothing held with scoring off.

use crate::common;

use std::time::Duration;

use common::*;
use pedcast::grpc::pb::{self, predictor_client::PredictorClient, scene_answer::Answer, session_request::Kind, session_response::Kind as Reply};
use prost::Message;
use tokio::sync::mpsc;
use tonic::Streaming;

fn rt() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().unwrap()
}

/// Pedestrian "walker" at 1.25 m/s along +x from (0, 0) and, where `leaver_until` is given, pedestrian "leaver"
/// walking +y until then; a parked vehicle. Frame k at t = k / 10.
fn frame(k: usize, leaver_until: Option<f64>) -> pb::Frame {
    let t = k as f64 / 10.0;
    let agent = |id: &str, kind: pb::AgentType, x: f64, y: f64| pb::Agent { id: id.into(), r#type: kind as i32, x, y };
    let mut agents = vec![agent("walker", pb::AgentType::Pedestrian, 1.25 * t, 0.0), agent("car", pb::AgentType::Vehicle, 10.0, 10.0)];
    if leaver_until.is_some_and(|until| t <= until + 1e-9) {
        agents.push(agent("leaver", pb::AgentType::Pedestrian, -5.0, 1.0 * t));
    }
    pb::Frame { t, agents }
}

struct Open {
    tx: mpsc::Sender<pb::SessionRequest>,
    answers: Streaming<pb::SessionResponse>,
}

impl Open {
    async fn start(addr: &str, open: pb::SessionOpen) -> Open {
        let mut client = PredictorClient::connect(addr.to_string()).await.unwrap();
        let (tx, rx) = mpsc::channel(64);
        tx.send(pb::SessionRequest { kind: Some(Kind::Open(open)) }).await.unwrap();
        let mut answers = client.session(tokio_stream::wrappers::ReceiverStream::new(rx)).await.unwrap().into_inner();
        assert!(matches!(answers.message().await.unwrap(), Some(pb::SessionResponse { kind: Some(Reply::Opened(_)) })));
        Open { tx, answers }
    }

    async fn next(&mut self) -> pb::SessionResponse {
        tokio::time::timeout(Duration::from_secs(60), self.answers.message()).await.expect("an answer within 60 s").unwrap().expect("the session goes on")
    }

    /// Frames 0..=last of one scene, a forecast asked every 0.4 s from 2.8 s on: the forecasts' answers.
    async fn run(&mut self, scene: &str, frames: impl Iterator<Item = pb::Frame>) -> Vec<pb::PredictResponse> {
        let mut forecasts = Vec::new();
        for (k, f) in frames.enumerate() {
            let forecast = k >= 28 && k % 4 == 0;
            let update = pb::SceneUpdate { scene_id: scene.into(), frames: vec![f], forecast, ..Default::default() };
            self.tx.send(pb::SessionRequest { kind: Some(Kind::Tick(pb::SessionTick { scenes: vec![update], end_scenes: vec![] })) }).await.unwrap();
            if forecast {
                match self.next().await.kind {
                    Some(Reply::Answer(pb::SceneAnswer { answer: Some(Answer::Forecast(f)), .. })) => forecasts.push(f),
                    other => panic!("frame {k}: {other:?}"),
                }
            }
        }
        forecasts
    }

    async fn stats(&mut self) -> pb::SessionStats {
        self.tx.send(pb::SessionRequest { kind: Some(Kind::Stats(pb::StatsRequest {})) }).await.unwrap();
        match self.next().await.kind {
            Some(Reply::Stats(s)) => s,
            other => panic!("expected stats, got {other:?}"),
        }
    }

    async fn end_scene(&mut self, scene: &str) {
        let end = pb::SessionTick { scenes: vec![], end_scenes: vec![scene.into()] };
        self.tx.send(pb::SessionRequest { kind: Some(Kind::Tick(end)) }).await.unwrap();
        assert!(matches!(self.next().await.kind, Some(Reply::Answer(pb::SceneAnswer { answer: Some(Answer::Ended(_)), .. }))));
    }
}

fn scores<'a>(stats: &'a pb::SessionStats, model: &str) -> &'a pb::OnlineScores {
    stats.models.iter().find(|m| m.model == model).unwrap_or_else(|| panic!("no scores of {model}: {stats:?}"))
}

mod in_process {
    use super::*;

    /// 12 s at 10 Hz: forecasts at t0 = 2.8, 3.2, …, 12.0; those up to 7.2 have frames to t0 + 4.8 s (12), the
    /// 12 after it wait. Constant velocity on a straight walk is exact: the linear model's errors are rounding, and
    /// every true position is its deterministic "ellipse" (its mean, within 0.1 mm).
    #[test]
    fn a_straight_walk_scores_the_linear_model_exact_and_the_rest_waits() {
        let models = linear_only_models();
        let server = Local::start_with_models(models.path(), &[]);
        rt().block_on(async {
            let mut s = Open::start(&server.grpc, pb::SessionOpen { model: "linear".into(), seed: Some(3), ..Default::default() }).await;
            let forecasts = s.run("a", (0..=120).map(|k| frame(k, None))).await;
            assert_eq!(forecasts.len(), 24);
            let stats = s.stats().await;
            let linear = scores(&stats, "linear");
            assert_eq!((linear.scored, linear.unscored.len(), stats.pending), (12, 0, 12), "{stats:?}");
            assert!(linear.min_ade < 1e-3 && linear.min_fde < 1e-3 && linear.mean_ade < 1e-3, "{linear:?}");
            assert_eq!((linear.miss_rate, linear.coverage_90), (0.0, 1.0), "{linear:?}");
            assert!(linear.modes.is_none());
            assert!(stats.pending_bytes > 0);
            // The scene ends: its 12 waiting forecasts are counted, not dropped.
            s.end_scene("a").await;
            let stats = s.stats().await;
            assert_eq!((scores(&stats, "linear").unscored.get("scene_ended"), stats.pending, stats.pending_bytes), (Some(&12), 0, 0), "{stats:?}");
        });
        let m = |name: &str| metric(&server, &format!("{name}{{model=\"linear\""));
        assert!(m("pedcast_online_scored_total") >= 12.0);
        assert!(m("pedcast_online_min_ade_meters_count") >= 12.0 && m("pedcast_online_coverage_90_ratio_count") >= 12.0);
        assert!(metric(&server, "pedcast_online_unscored_total{model=\"linear\",reason=\"scene_ended\"}") >= 12.0);
    }

    /// The default model on the same walk, with a pedestrian who leaves at 5 s: its forecasts from t0 = 2.8 on
    /// lack true positions and are "vanished"; the walker's are scored, modes too, and the answers, samples off,
    /// are Predict's bytes.
    #[test]
    fn a_pedestrian_who_leaves_is_unscored_and_modes_are_scored_where_asked() {
        let server = shared();
        rt().block_on(async {
            let output = pb::OutputOptions { samples: Some(false), modes: Some(3), ..Default::default() };
            let open = pb::SessionOpen { model: "si-pvi-conv".into(), seed: Some(5), output: Some(output), ..Default::default() };
            let mut s = Open::start(&server.grpc, open).await;
            let forecasts = s.run("b", (0..=100).map(|k| frame(k, Some(5.0)))).await;
            let first = &forecasts[0];
            assert!(first.pedestrians.iter().all(|p| p.samples.is_empty() && p.modes.len() <= 3 && !p.modes.is_empty()), "{first:?}");
            // The answer is Predict's, samples off, though scoring read the samples.
            let mut client = PredictorClient::connect(server.grpc.clone()).await.unwrap();
            let window: Vec<pb::Frame> = (0..=28).map(|k| frame(k, Some(5.0))).collect();
            let req = pb::PredictRequest { model: "si-pvi-conv".into(), seed: Some(first.seed), frames: window, output: Some(output), ..Default::default() };
            assert_eq!(client.predict(req).await.unwrap().into_inner().encode_to_vec(), first.encode_to_vec());
            let stats = s.stats().await;
            let conv = scores(&stats, "si-pvi-conv");
            // Forecasts at t0 = 2.8 … 5.2 have frames to t0 + 4.8 s (7); the leaver is in those of t0 ≤ 5.0 (6).
            assert_eq!((conv.scored, conv.unscored.get("vanished")), (7, Some(&6)), "{stats:?}");
            assert!(conv.min_ade > 0.0 && conv.min_ade < conv.mean_ade + 1e-9 && conv.min_fde < 3.0, "{conv:?}");
            assert!((0.0..=1.0).contains(&conv.coverage_90) && (0.0..=1.0).contains(&conv.miss_rate), "{conv:?}");
            let modes = conv.modes.as_ref().expect("modes were asked");
            assert_eq!(modes.scored, 7);
            assert!(modes.min_fde >= conv.min_fde - 1e-9 && modes.brier_min_fde >= modes.min_fde, "{modes:?}");
        });
    }

    /// Conflicts asked (issue 43): the walker with a car 1.5 m behind it at its speed (inside its footprint at
    /// every step) and the parked car 10 m aside (never near). Each scored forecast scores both of the walker's
    /// conflicts against what happened, the answered (calibrated) probabilities as the Brier score says.
    #[test]
    fn conflicts_are_scored_against_the_vehicles_true_paths_with_the_answered_probabilities() {
        let server = shared();
        let model = "si-pvi-conv-vel-latent";
        let followed = |k: usize| {
            let mut f = frame(k, None);
            let t = f.t;
            f.agents.push(pb::Agent { id: "follower".into(), r#type: pb::AgentType::Vehicle as i32, x: 1.25 * t - 1.5, y: 0.0 });
            f
        };
        rt().block_on(async {
            let output = pb::OutputOptions { samples: Some(false), conflicts: Some(pb::ConflictOptions::default()), ..Default::default() };
            let open = pb::SessionOpen { model: model.into(), seed: Some(9), output: Some(output), ..Default::default() };
            let mut s = Open::start(&server.grpc, open).await;
            let forecasts = s.run("d", (0..=120).map(followed)).await;
            let stats = s.stats().await;
            let scored = scores(&stats, model);
            assert_eq!(scored.scored, 12, "{stats:?}");
            let conflicts = scored.conflicts.as_ref().expect("conflicts were asked");
            // the 12 forecasts whose horizon the frames cover, in order: the follower happened, the parked car not
            let (mut squared, mut predicted) = (0.0, 0.0);
            for f in &forecasts[..12] {
                for c in &f.pedestrians[0].conflicts {
                    assert!(c.calibrated, "{c:?}");
                    let happened = if c.vehicle == "follower" { 1.0 } else { 0.0 };
                    squared += (c.probability - happened).powi(2);
                    predicted += c.probability;
                }
            }
            assert_eq!((conflicts.scored, conflicts.observed_rate), (24, 0.5), "{conflicts:?}");
            assert!((conflicts.brier - squared / 24.0).abs() < 1e-9 && (conflicts.mean_predicted - predicted / 24.0).abs() < 1e-9, "{conflicts:?}");
        });
        let m = |name: &str| metric(&server, &format!("{name}{{model=\"{model}\""));
        assert!(m("pedcast_online_conflicts_scored_total") >= 24.0 && m("pedcast_online_conflicts_happened_total") >= 12.0);
        assert!(m("pedcast_online_conflict_squared_error_count") >= 24.0);
    }

    #[test]
    fn with_scoring_off_nothing_is_held_or_scored() {
        let models = linear_only_models();
        let server = Local::start_with_models(models.path(), &[]);
        rt().block_on(async {
            let open = pb::SessionOpen { model: "linear".into(), online_scoring: Some(false), ..Default::default() };
            let mut s = Open::start(&server.grpc, open).await;
            s.run("c", (0..=80).map(|k| frame(k, None))).await;
            assert_eq!(s.stats().await, pb::SessionStats::default());
        });
    }
}
