//! The Session RPC against the real server: forecasts byte-identical to `Predict` on the frames the session holds
//! for every shipped model, warming up, a scene's errors in its answer while the session goes on, every bound with
//! its error and metric, a vanished client freeing everything, API keys, and (examples/fleet_session.rs) a replica
//! SIGKILLed or drained under a multi-scene session, resumed on its replacement with no forecast lost and the
//! answers of an undisturbed run.

use crate::common;

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use common::*;
use pedcast::grpc::pb::{self, predictor_client::PredictorClient, scene_answer::Answer, session_request::Kind, session_response::Kind as Reply};
use pedcast::predict::session::seed_for;
use prost::Message;
use tokio::sync::mpsc;
use tonic::transport::Channel;
use tonic::{Code, Streaming};
use tonic_types::StatusExt;

fn rt() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().unwrap()
}

async fn connect(addr: &str) -> PredictorClient<Channel> {
    PredictorClient::connect(addr.to_string()).await.expect("connect").max_decoding_message_size(64 << 20)
}

/// A synthetic scene at `hz` over `seconds`, as gRPC frames (ids as text).
fn frames(peds: usize, vehs: usize, seed: u64, hz: f64, seconds: f64) -> Vec<pb::Frame> {
    let scene =
        pedcast::synth::scene(&pedcast::synth::SynthOptions { pedestrians: peds, vehicles: vehs, seed, hz, history_s: seconds, t0: 100.0, num_samples: 20 });
    pedcast::grpc::from_core(&scene, "").frames
}

/// An open session: its request sender and its answers (after `opened`, which is returned).
struct Open {
    tx: mpsc::Sender<pb::SessionRequest>,
    answers: Streaming<pb::SessionResponse>,
    opened: pb::SessionOpened,
}

async fn open(client: &mut PredictorClient<Channel>, open: pb::SessionOpen) -> Result<Open, tonic::Status> {
    let (tx, rx) = mpsc::channel(64);
    tx.send(pb::SessionRequest { kind: Some(Kind::Open(open)) }).await.unwrap();
    let mut answers = client.session(tokio_stream::wrappers::ReceiverStream::new(rx)).await?.into_inner();
    match answers.message().await? {
        Some(pb::SessionResponse { kind: Some(Reply::Opened(opened)) }) => Ok(Open { tx, answers, opened }),
        other => panic!("expected opened, got {other:?}"),
    }
}

fn update(scene_id: &str, frames: Vec<pb::Frame>, forecast: bool) -> pb::SceneUpdate {
    pb::SceneUpdate { scene_id: scene_id.into(), frames, forecast, compact: None, plans: Vec::new(), alternatives: None }
}

fn tick(scenes: Vec<pb::SceneUpdate>) -> pb::SessionRequest {
    pb::SessionRequest { kind: Some(Kind::Tick(pb::SessionTick { scenes, end_scenes: vec![] })) }
}

impl Open {
    async fn send(&self, scenes: Vec<pb::SceneUpdate>) {
        self.tx.send(tick(scenes)).await.expect("session open");
    }

    async fn answer(&mut self) -> pb::SceneAnswer {
        match tokio::time::timeout(Duration::from_secs(60), self.answers.message()).await.expect("an answer within 60 s") {
            Ok(Some(pb::SessionResponse { kind: Some(Reply::Answer(a)) })) => a,
            other => panic!("expected an answer, got {other:?}"),
        }
    }

    /// The status the session ends with.
    async fn end(&mut self) -> tonic::Status {
        loop {
            match tokio::time::timeout(Duration::from_secs(60), self.answers.message()).await.expect("the end within 60 s") {
                Err(status) => return status,
                Ok(Some(_)) => continue,
                Ok(None) => panic!("the session ended OK"),
            }
        }
    }
}

/// The frames a session holds for a forecast at the last of `sent`: from the last one at or before t0 − 2.8 s.
fn held(sent: &[pb::Frame]) -> Vec<pb::Frame> {
    let t0 = sent.last().unwrap().t;
    let first = sent.iter().rposition(|f| f.t <= t0 - 2.8 + 1e-4).unwrap_or(0);
    sent[first..].to_vec()
}

fn reason(status: &tonic::Status) -> String {
    status.get_error_details().error_info().map(|i| i.reason.clone()).unwrap_or_default()
}

/// The field the BadRequest of a status a session answer carries names (its first violation).
fn rpc_field(status: &tonic_types::pb::Status) -> String {
    let info = status.details.iter().find(|any| any.type_url.ends_with("google.rpc.BadRequest"));
    info.and_then(|any| tonic_types::pb::BadRequest::decode(&any.value[..]).expect("BadRequest").field_violations.first().map(|v| v.field.clone()))
        .unwrap_or_default()
}

/// The ErrorInfo reason of a status a session answer carries.
fn rpc_reason(status: &tonic_types::pb::Status) -> String {
    let info = status.details.iter().find(|any| any.type_url.ends_with("google.rpc.ErrorInfo"));
    info.map(|any| tonic_types::pb::ErrorInfo::decode(&any.value[..]).expect("ErrorInfo").reason).unwrap_or_default()
}

mod in_process {
    use super::*;

    #[test]
    fn session_forecasts_are_the_bytes_of_predict_on_the_held_frames_for_every_shipped_model() {
        let server = shared_shipped();
        rt().block_on(async {
            let mut client = connect(&server.grpc).await;
            let sent = frames(12, 6, 3, 10.0, 4.0);
            for model in shipped_models() {
                let options = pb::SessionOpen { model: model.clone(), seed: Some(11), ..Default::default() };
                let mut s = open(&mut client, options).await.unwrap();
                assert_eq!((s.opened.model.as_str(), s.opened.seed), (model.as_str(), 11));
                // Frame by frame, every second one compact; forecasts asked at 3.0 s and 4.0 s of history.
                let mut roster: std::collections::HashMap<String, u32> = Default::default();
                for (k, frame) in sent.iter().enumerate() {
                    let forecast = k == 30 || k == sent.len() - 1;
                    let mut u = update("a", vec![], forecast);
                    if k % 2 == 0 {
                        u.frames.push(frame.clone());
                    } else {
                        let mut c = pb::CompactFrame { t: frame.t, ..Default::default() };
                        for a in &frame.agents {
                            let next = roster.len() as u32;
                            let i = *roster.entry(a.id.clone()).or_insert_with(|| {
                                c.roster_add.push(a.clone());
                                next
                            });
                            c.agents.push(i);
                            c.xy.extend([a.x, a.y]);
                        }
                        u.compact = Some(c);
                    }
                    s.send(vec![u]).await;
                    if !forecast {
                        continue;
                    }
                    let a = s.answer().await;
                    let Some(Answer::Forecast(f)) = a.answer else { panic!("{model} at {k}: {a:?}") };
                    assert_eq!((a.scene_id.as_str(), a.t, f.t0), ("a", frame.t, frame.t));
                    assert_eq!(f.seed, seed_for(11, "a", frame.t));
                    let req = pb::PredictRequest { model: model.clone(), seed: Some(f.seed), frames: held(&sent[..=k]), ..Default::default() };
                    let want = client.predict(req).await.unwrap().into_inner();
                    assert_eq!(f.encode_to_vec(), want.encode_to_vec(), "{model} at tick {k}: the session's forecast is not Predict's");
                }
            }
        });
    }

    /// A forecast's own plans (issue 27): its conflicts are those `Predict` answers for the held frames and plans.
    #[test]
    fn a_forecasts_plans_give_the_conflicts_of_predict_on_the_held_frames() {
        let server = shared();
        rt().block_on(async {
            let mut client = connect(&server.grpc).await;
            let output = pb::OutputOptions { samples: Some(false), conflicts: Some(pb::ConflictOptions::default()), ..Default::default() };
            let options = pb::SessionOpen { model: "si-pvi-conv".into(), seed: Some(4), output: Some(output), ..Default::default() };
            let mut s = open(&mut client, options).await.unwrap();
            let sent = frames(5, 2, 6, 10.0, 3.0);
            let plan = pb::Plan { id: "ego".into(), path: (1..=12).flat_map(|k| [-12.0 + 2.0 * k as f64, 2.0]).collect(), footprint: None };
            let mut u = update("a", sent.clone(), true);
            u.plans = vec![plan.clone()];
            s.send(vec![u]).await;
            let a = s.answer().await;
            let Some(Answer::Forecast(f)) = a.answer else { panic!("{a:?}") };
            assert!(f.pedestrians.iter().all(|p| p.conflicts.len() == 3), "2 vehicles and the plan: {f:?}");
            let req = pb::PredictRequest {
                model: "si-pvi-conv".into(),
                seed: Some(f.seed),
                frames: held(&sent),
                output: Some(output),
                plans: vec![plan.clone()],
                ..Default::default()
            };
            let want = client.predict(req).await.unwrap().into_inner();
            assert_eq!(f.encode_to_vec(), want.encode_to_vec());
            // plans are the forecast's own: the next forecast without them has the vehicles only
            s.send(vec![update("a", vec![], true)]).await;
            let Some(Answer::Forecast(g)) = s.answer().await.answer else { panic!() };
            assert!(g.pedestrians.iter().all(|p| p.conflicts.len() == 2));
            // An update refused for its plan is not kept: sent again with the plan fixed, its frame is taken.
            let next = pb::Frame { t: sent.last().unwrap().t + 0.1, ..sent.last().unwrap().clone() };
            let mut bad = update("a", vec![next.clone()], true);
            bad.plans = vec![pb::Plan { path: vec![0.0; 22], ..plan.clone() }];
            s.send(vec![bad]).await;
            let Some(Answer::Error(e)) = s.answer().await.answer else { panic!() };
            assert_eq!((rpc_reason(&e).as_str(), rpc_field(&e).as_str()), ("invalid_plan", "plans[0].path"));
            let mut fixed = update("a", vec![next], true);
            fixed.plans = vec![plan.clone()];
            s.send(vec![fixed]).await;
            let a = s.answer().await;
            assert!(matches!(a.answer, Some(Answer::Forecast(_))), "the fixed update is taken: {a:?}");
            // So is one refused by a rule on the held frames as a whole: here a plan whose id is a pedestrian's.
            let last = pb::Frame { t: a.t + 0.1, ..sent.last().unwrap().clone() };
            let pedestrian = last.agents.iter().find(|a| a.r#type == pb::AgentType::Pedestrian as i32).unwrap().id.clone();
            let mut bad = update("a", vec![last.clone()], true);
            bad.plans = vec![pb::Plan { id: pedestrian, ..plan.clone() }];
            s.send(vec![bad]).await;
            let Some(Answer::Error(e)) = s.answer().await.answer else { panic!() };
            assert_eq!(rpc_reason(&e), "invalid_plan", "{e:?}");
            let mut fixed = update("a", vec![last], true);
            fixed.plans = vec![plan.clone()];
            s.send(vec![fixed]).await;
            let a = s.answer().await;
            assert!(matches!(a.answer, Some(Answer::Forecast(_))), "the fixed update is taken: {a:?}");
            // A bad plan on an update that asks no forecast is refused too, not ignored.
            let mut idle = update("a", vec![], false);
            idle.plans = vec![pb::Plan { path: vec![f64::NAN; 24], ..plan.clone() }];
            s.send(vec![idle]).await;
            let Some(Answer::Error(e)) = s.answer().await.answer else { panic!() };
            assert_eq!(rpc_reason(&e), "invalid_plan");
        });
    }

    /// A simulation reads sample s of every pedestrian as one world: a session that names no model gets the joint
    /// default of `GET /v1/models` (else the default), and its forecasts are that model's.
    #[test]
    fn a_session_that_names_no_model_opens_with_the_joint_default() {
        let server = shared();
        let catalog: serde_json::Value = serde_json::from_str(&get(&server.url("/v1/models")).1).unwrap();
        let want = catalog["default_joint"].as_str().or(catalog["default"].as_str()).unwrap().to_string();
        rt().block_on(async {
            let mut client = connect(&server.grpc).await;
            let listed = client.list_models(pb::ListModelsRequest {}).await.unwrap().into_inner();
            assert_eq!(listed.default_joint_model, catalog["default_joint"].as_str().unwrap_or_default());
            let mut s = open(&mut client, pb::SessionOpen { seed: Some(2), ..Default::default() }).await.unwrap();
            assert_eq!(s.opened.model, want);
            let sent = frames(4, 1, 2, 10.0, 3.0);
            s.send(vec![update("a", sent.clone(), true)]).await;
            let a = s.answer().await;
            let Some(Answer::Forecast(f)) = a.answer else { panic!("{a:?}") };
            assert_eq!(f.model, want);
            if catalog["default_joint"].is_string() {
                assert_ne!(want, catalog["default"].as_str().unwrap(), "the joint default is not the default model");
            }
        });
    }

    #[test]
    fn a_scene_warms_up_and_its_errors_are_its_own_while_the_session_goes_on() {
        let server = shared();
        rt().block_on(async {
            let mut client = connect(&server.grpc).await;
            let mut s = open(&mut client, pb::SessionOpen { model: "linear".into(), ..Default::default() }).await.unwrap();
            let sent = frames(3, 1, 1, 10.0, 3.0);
            s.send(vec![update("a", sent[..10].to_vec(), true)]).await;
            let a = s.answer().await;
            let Some(Answer::WarmingUp(w)) = a.answer else { panic!("{a:?}") };
            assert!((w.history_s - 0.9).abs() < 1e-9 && w.needed_s == 2.8, "{w:?}");
            // A bad frame in scene b: b's answer is the error Predict gives, with its path; a is not affected.
            let mut bad = sent[10].clone();
            bad.agents[1].x = f64::NAN;
            s.send(vec![update("b", vec![bad], true), update("a", sent[10..].to_vec(), true)]).await;
            let b = s.answer().await;
            let Some(Answer::Error(e)) = &b.answer else { panic!("{b:?}") };
            assert_eq!((b.scene_id.as_str(), Code::from(e.code), rpc_reason(e).as_str()), ("b", Code::InvalidArgument, "non_finite_number"));
            assert!(e.message.contains("frames[0].agents[1].x"), "{}", e.message);
            let a = s.answer().await;
            assert!(matches!(a.answer, Some(Answer::Forecast(_))), "{a:?}");
            // A frame at or before the last one held is refused, and the scene keeps what it held.
            s.send(vec![update("a", vec![sent[5].clone()], true)]).await;
            let Some(Answer::Error(e)) = s.answer().await.answer else { panic!() };
            assert_eq!(rpc_reason(&e), "timestamps_not_increasing");
            s.send(vec![update("a", vec![], true)]).await;
            assert!(matches!(s.answer().await.answer, Some(Answer::Forecast(_))));
            s.tx.send(pb::SessionRequest { kind: Some(Kind::Tick(pb::SessionTick { scenes: vec![], end_scenes: vec!["a".into()] })) }).await.unwrap();
            let ended = s.answer().await;
            assert_eq!((ended.answer, ended.t), (Some(Answer::Ended("ended".into())), sent.last().unwrap().t), "ended carries the last frame's time");
            s.send(vec![update("a", vec![], true)]).await;
            assert!(matches!(s.answer().await.answer, Some(Answer::WarmingUp(_))), "an ended scene holds nothing");
            // A scene id that is empty or too long: that scene's answer names the field; the session goes on.
            for id in [String::new(), "x".repeat(129)] {
                s.send(vec![update(&id, sent[..1].to_vec(), true)]).await;
                let a = s.answer().await;
                let Some(Answer::Error(e)) = &a.answer else { panic!("{a:?}") };
                assert_eq!((Code::from(e.code), rpc_reason(e).as_str(), rpc_field(e).as_str()), (Code::InvalidArgument, "invalid_scene_id", "scene_id"));
            }
            s.send(vec![update("a", vec![], true)]).await;
            assert!(matches!(s.answer().await.answer, Some(Answer::WarmingUp(_))), "the session went on");
            // A second open ends the session.
            s.tx.send(pb::SessionRequest { kind: Some(Kind::Open(Default::default())) }).await.unwrap();
            let end = s.end().await;
            assert_eq!((end.code(), reason(&end).as_str()), (Code::InvalidArgument, "session_protocol"));
        });
    }

    #[test]
    fn bad_options_and_a_missing_open_are_refused_with_the_codes_of_predict() {
        let server = shared();
        rt().block_on(async {
            let mut client = connect(&server.grpc).await;
            let refused = |o: pb::SessionOpen| {
                let mut client = client.clone();
                async move {
                    match open(&mut client, o).await {
                        Ok(_) => panic!("opened"),
                        Err(status) => (status.code(), reason(&status)),
                    }
                }
            };
            assert_eq!(refused(pb::SessionOpen { model: "nope".into(), ..Default::default() }).await, (Code::NotFound, "unknown_model".into()));
            assert_eq!(
                refused(pb::SessionOpen { num_samples: Some(0), ..Default::default() }).await,
                (Code::InvalidArgument, "num_samples_out_of_range".into())
            );
            let modes = pb::OutputOptions { modes: Some(7), ..Default::default() };
            assert_eq!(refused(pb::SessionOpen { output: Some(modes), ..Default::default() }).await, (Code::InvalidArgument, "invalid_output".into()));
            assert_eq!(refused(pb::SessionOpen { seed_policy: 9, ..Default::default() }).await, (Code::InvalidArgument, "session_protocol".into()));
            let (tx, rx) = mpsc::channel(1);
            tx.send(tick(vec![])).await.unwrap();
            let mut answers = client.session(tokio_stream::wrappers::ReceiverStream::new(rx)).await.unwrap().into_inner();
            let status = answers.message().await.unwrap_err();
            assert_eq!((status.code(), reason(&status).as_str()), (Code::InvalidArgument, "session_protocol"));
            // A fixed seed policy: every forecast the base seed.
            let mut s =
                open(&mut client, pb::SessionOpen { model: "linear".into(), seed: Some(5), seed_policy: pb::SeedPolicy::Fixed.into(), ..Default::default() })
                    .await
                    .unwrap();
            s.send(vec![update("a", frames(2, 0, 1, 2.5, 2.8), true)]).await;
            let Some(Answer::Forecast(f)) = s.answer().await.answer else { panic!() };
            assert_eq!(f.seed, 5);
        });
    }

    #[test]
    fn a_forecast_refused_for_capacity_is_answered_with_the_refusal() {
        let server = Local::start_shipped(&["--max-in-flight", "1"]);
        rt().block_on(async {
            let mut client = connect(&server.grpc).await;
            let mut s = open(&mut client, pb::SessionOpen { model: "social-lstm".into(), ..Default::default() }).await.unwrap();
            let scenes: Vec<pb::SceneUpdate> = (0..16).map(|i| update(&format!("s{i}"), frames(30, 10, i, 2.5, 2.8), true)).collect();
            s.send(scenes).await;
            let (mut forecasts, mut refused) = (0, 0);
            for i in 0..16 {
                let a = s.answer().await;
                assert_eq!(a.scene_id, format!("s{i}"), "answers keep the order of the updates");
                match a.answer {
                    Some(Answer::Forecast(_)) => forecasts += 1,
                    Some(Answer::Error(e)) => {
                        assert_eq!((Code::from(e.code), rpc_reason(&e).as_str()), (Code::ResourceExhausted, "overloaded"));
                        assert!(e.details.iter().any(|d| d.type_url.ends_with("google.rpc.RetryInfo")), "{e:?}");
                        refused += 1;
                    }
                    other => panic!("{other:?}"),
                }
            }
            assert!(forecasts >= 1 && refused >= 1, "{forecasts} forecasts, {refused} refused");
        });
    }

    #[test]
    fn a_session_ends_at_its_lifetime_after_answering_what_it_read() {
        let server = Local::start(&["--session-max-lifetime-s", "1"]);
        rt().block_on(async {
            let mut client = connect(&server.grpc).await;
            let mut s = open(&mut client, pb::SessionOpen { model: "linear".into(), ..Default::default() }).await.unwrap();
            assert_eq!(s.opened.max_lifetime_s, 1.0);
            let sent = frames(2, 0, 1, 10.0, 3.0);
            s.send(vec![update("a", sent, true)]).await;
            assert!(matches!(s.answer().await.answer, Some(Answer::Forecast(_))));
            let end = s.end().await;
            assert_eq!((end.code(), reason(&end).as_str()), (Code::DeadlineExceeded, "session_expired"));
        });
    }

    #[test]
    fn every_bound_has_its_error() {
        let server = Local::start(&["--max-sessions", "1", "--session-max-scenes", "2", "--session-max-bytes", "20000", "--session-idle-timeout-s", "1"]);
        rt().block_on(async {
            let mut client = connect(&server.grpc).await;
            let mut s = open(&mut client, pb::SessionOpen { model: "linear".into(), ..Default::default() }).await.unwrap();
            assert_eq!((s.opened.max_scenes, s.opened.max_bytes, s.opened.idle_timeout_s), (2, 20000, 1.0));
            let second = open(&mut client, Default::default()).await.err().expect("a second session is refused");
            assert_eq!((second.code(), reason(&second).as_str()), (Code::ResourceExhausted, "overloaded"));
            assert!(second.get_error_details().retry_info().is_some());
            let sent = frames(20, 0, 1, 10.0, 3.0);
            s.send(vec![update("a", sent[..2].to_vec(), false), update("b", vec![], false), update("c", vec![], true)]).await;
            let c = s.answer().await;
            let Some(Answer::Error(e)) = c.answer else { panic!("{c:?}") };
            assert_eq!((c.scene_id.as_str(), rpc_reason(&e).as_str()), ("c", "too_many_session_scenes"));
            s.send(vec![update("a", sent[2..].to_vec(), false)]).await;
            let Some(Answer::Error(e)) = s.answer().await.answer else { panic!() };
            assert_eq!(rpc_reason(&e), "session_memory_exceeded");
            // Idle: scenes without frames end (a and b), then the session.
            let mut ended = vec![];
            for _ in 0..2 {
                let a = s.answer().await;
                assert_eq!(a.answer, Some(Answer::Ended("idle".into())));
                ended.push(a.scene_id);
            }
            ended.sort();
            assert_eq!(ended, ["a", "b"]);
            let end = s.end().await;
            assert_eq!((end.code(), reason(&end).as_str()), (Code::DeadlineExceeded, "session_idle"));
            // Its place under --max-sessions is free again.
            assert!(open(&mut client, Default::default()).await.is_ok());
        });
    }

    #[test]
    fn api_keys_guard_sessions() {
        let dir = tempfile::tempdir().unwrap();
        let keys = dir.path().join("keys");
        std::fs::write(&keys, "session-key\n").unwrap();
        let server = Local::start(&["--api-keys-file", keys.to_str().unwrap()]);
        rt().block_on(async {
            let mut client = connect(&server.grpc).await;
            let refused = open(&mut client, Default::default()).await.err().expect("no key");
            assert_eq!(refused.code(), Code::Unauthenticated);
            let (tx, rx) = mpsc::channel(1);
            tx.send(pb::SessionRequest { kind: Some(Kind::Open(Default::default())) }).await.unwrap();
            let mut req = tonic::Request::new(tokio_stream::wrappers::ReceiverStream::new(rx));
            req.metadata_mut().insert("authorization", "Bearer session-key".parse().unwrap());
            let mut answers = client.session(req).await.expect("with the key").into_inner();
            assert!(matches!(answers.message().await.unwrap(), Some(pb::SessionResponse { kind: Some(Reply::Opened(_)) })));
        });
    }
}

#[test]
fn the_session_gauges_count_what_is_held_and_a_vanished_client_frees_it_all() {
    let server = Server::start(&[]);
    rt().block_on(async {
        let mut client = connect(&server.grpc).await;
        let s = open(&mut client, pb::SessionOpen { model: "linear".into(), ..Default::default() }).await.unwrap();
        s.send(vec![update("a", frames(12, 6, 1, 10.0, 2.0), false), update("b", frames(12, 6, 2, 10.0, 2.0), false)]).await;
        let wait = |what: &str, ok: &dyn Fn() -> bool| tokio::task::block_in_place(|| wait_for(what, Duration::from_secs(10), ok));
        wait("two scenes held", &|| metric(&server, "pedcast_session_scenes_held") == 2.0);
        let (open_now, bytes) = tokio::task::block_in_place(|| (metric(&server, "pedcast_sessions_open"), metric(&server, "pedcast_session_bytes_held")));
        assert_eq!(open_now, 1.0);
        // 2 scenes × 21 frames × 18 agents, each agent at least its struct (56 bytes) and its type's text.
        assert!(bytes > (2 * 21 * 18 * 60) as f64 && bytes < 200_000.0, "{bytes}");
        drop(s);
        drop(client);
        wait("the session freed", &|| metric(&server, "pedcast_sessions_open") == 0.0);
        let held = tokio::task::block_in_place(|| (metric(&server, "pedcast_session_scenes_held"), metric(&server, "pedcast_session_bytes_held")));
        assert_eq!(held, (0.0, 0.0));
    });
}

/// fleet_session's JSON line and digests, after it exited 0.
fn fleet(addr: &str, digests: &std::path::Path, extra: &[&str]) -> Command {
    let mut c = Command::new(example("fleet_session"));
    c.args(["--addr", addr, "--scenes", "16", "--pedestrians", "6", "--vehicles", "3", "--ticks", "120", "--model", "linear", "--seed", "3"])
        .arg("--digests")
        .arg(digests)
        .args(extra)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    c
}

fn finished(child: std::process::Child) -> serde_json::Value {
    let out = child.wait_with_output().expect("fleet_session");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&out.stderr));
    serde_json::from_str(stdout.trim()).unwrap_or_else(|e| panic!("{e}: {stdout}"))
}

/// The undisturbed run both disturbed ones are held to, made once: fleet_session against a server of its own,
/// unpaced (the answers are the seeds' and the frames', not the clock's). Its JSON line and digests.
fn calm() -> &'static (serde_json::Value, String) {
    static CALM: std::sync::OnceLock<(serde_json::Value, String)> = std::sync::OnceLock::new();
    CALM.get_or_init(|| {
        let models = linear_only_models();
        let server = Server::start_with_models(models.path(), &[]);
        let dir = tempfile::tempdir().unwrap();
        let calm = finished(fleet(&server.grpc, &dir.path().join("calm"), &[]).spawn().unwrap());
        assert_eq!((calm["lost"].as_u64(), calm["resumes"].as_u64(), calm["errors"].as_u64()), (Some(0), Some(0), Some(0)), "{calm}");
        let digests = std::fs::read_to_string(dir.path().join("calm")).unwrap();
        assert_eq!(digests.lines().count(), 16 * (120 / 4 - 7), "every forecast after the 2.8 s of warming up");
        (calm, digests)
    })
}

/// A session of 16 scenes at 10 Hz (a forecast every 0.4 s), paced at the simulation's rate, against a server on a
/// fixed port, which is `disturb`ed (SIGKILLed, or drained) after 3 s and replaced on the same port: the client
/// resumes on the replacement with no forecast lost, and every answer is the one of an undisturbed run.
fn across(disturb: impl FnOnce(&mut Server)) {
    let models = linear_only_models();
    let dir = tempfile::tempdir().unwrap();
    let addr = format!("127.0.0.1:{}", free_port());
    let url = format!("http://{addr}");
    let mut first = Server::start_at(&addr, models.path(), &["--drain-delay-s", "0"]);
    let child = fleet(&url, &dir.path().join("disturbed"), &["--pace"]).spawn().unwrap();
    let started = Instant::now();
    std::thread::sleep(Duration::from_secs(3));
    disturb(&mut first);
    let _second = Server::start_at(&addr, models.path(), &[]);
    let disturbed = finished(child);
    assert!(started.elapsed() < Duration::from_secs(60));
    assert_eq!((disturbed["lost"].as_u64(), disturbed["errors"].as_u64(), disturbed["duplicates"].as_u64()), (Some(0), Some(0), Some(0)), "{disturbed}");
    assert!(disturbed["resumes"].as_u64() >= Some(1), "{disturbed}");
    let (calm, calm_digests) = calm();
    assert_eq!(disturbed["forecasts"], calm["forecasts"], "{disturbed}\n{calm}");
    let disturbed = std::fs::read_to_string(dir.path().join("disturbed")).unwrap();
    assert!(*calm_digests == disturbed, "the resumed session's answers differ from the undisturbed run's");
}

#[test]
fn a_sigkilled_replica_is_resumed_on_its_replacement_with_no_forecast_lost_and_the_same_answers() {
    across(|server| server.kill());
}

#[test]
fn a_drained_replica_is_resumed_on_its_replacement_with_no_forecast_lost_and_the_same_answers() {
    across(|server| {
        server.terminate();
        assert!(server.wait_exit(Duration::from_secs(30)).is_some(), "the drain ended");
    });
}
