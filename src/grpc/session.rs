//! The `Session` RPC: messages in, the core's `Session` (`predict::session`) holding each scene's history, and its
//! answers out. Like `PredictStream`, up to `--grpc-stream-window` forecasts run at once, each its own task, the
//! session reads no further tick while as many answers are pending, and answers leave in the order of the updates
//! through a channel as deep as the window: a client that stops reading stops the session from reading its ticks,
//! and after `stream_send_timeout` the session ends (DEADLINE_EXCEEDED). A client that goes away drops the session, and with it every scene and forecast at once.

use std::future::Future;
use std::pin::Pin;
use std::sync::Arc;
use std::time::{Duration, Instant};

use futures_util::stream::FuturesOrdered;
use futures_util::{Stream, StreamExt};
use metrics::counter;
use tokio::sync::{mpsc, Semaphore};
use tonic::{Status, Streaming};
use tracing::Instrument;

use super::calls::{predict_prepared, AbortOnDrop, Prepared};
use super::convert::{pb, rpc_status, status_of, CANCELLED};
use crate::error::PredictError;
use crate::metrics as m;
use crate::predict::online::{OnlineScores, Predicted};
use crate::predict::session::{EndReason, SceneStep};
use crate::predict::{Predictor, SeedPolicy, Session, SessionOptions};
use crate::serve::request::InFlight;
use crate::wire::protobuf::{alternatives_to_core, compact_to_core, frames_to_core, output_to_core, plans_to_core};
use pb::scene_answer::Answer;
use pb::session_request::Kind;
use pb::session_response::Kind as Reply;

pub(super) const SESSION: &str = "/pedcast.v1.Predictor/Session";

pub(super) type SessionStream = Pin<Box<dyn Stream<Item = Result<pb::SessionResponse, Status>> + Send + 'static>>;

/// Agents in a scene's held frames above which its validation leaves the runtime's worker to others.
const LARGE_HISTORY_AGENTS: usize = 4096;

/// How often idle scenes, the session's lifetime and its idleness are checked.
const UPKEEP: Duration = Duration::from_millis(500);

type Pending = FuturesOrdered<Answering>;

/// An answer in line: known at once (warming up, an error, an ended scene, the stats) or a forecast's task.
enum Answering {
    Ready(Option<Box<Answered>>),
    Running(AbortOnDrop<Answered>),
}

/// An answer, and what the session learns from it as it leaves, in order.
type Answered = (pb::SessionResponse, Learned);

enum Learned {
    Nothing,
    /// A forecast of `scene_id` at `t0`: what scoring needs of it (None when it failed or nothing is scored).
    Forecast {
        scene_id: String,
        t0: f64,
        predicted: Option<Predicted>,
    },
    /// The stats asked: the answer is the scores as they are when its turn comes, after every answer before it.
    Stats,
}

impl Future for Answering {
    type Output = Result<Answered, Status>;

    fn poll(mut self: Pin<&mut Self>, cx: &mut std::task::Context<'_>) -> std::task::Poll<Self::Output> {
        match &mut *self {
            Answering::Ready(answer) => std::task::Poll::Ready(Ok(*answer.take().expect("an answer is taken once"))),
            Answering::Running(task) => Pin::new(task).poll(cx),
        }
    }
}

/// How a session's answers flow: `--grpc-stream-window` and the send timeout, as for `PredictStream`, and the
/// signal that the listener has closed in a drain.
struct Flow {
    window: usize,
    send_timeout: Duration,
    closing: tokio::sync::watch::Receiver<bool>,
}

pub(super) fn serve(
    predictor: Predictor,
    inbound: Streaming<pb::SessionRequest>,
    window: usize,
    send_timeout: Duration,
    closing: tokio::sync::watch::Receiver<bool>,
) -> SessionStream {
    // One more slot than the window, for the status that ends the session.
    let (tx, rx) = mpsc::channel(window + 1);
    let call = tracing::Span::current();
    tokio::spawn(async move { drive(predictor, inbound, tx, Flow { window, send_timeout, closing }).await }.instrument(call));
    Box::pin(tokio_stream::wrappers::ReceiverStream::new(rx))
}

async fn drive(predictor: Predictor, mut inbound: Streaming<pb::SessionRequest>, tx: mpsc::Sender<Result<pb::SessionResponse, Status>>, flow: Flow) {
    let _in_flight = InFlight::new("grpc");
    let Flow { window, send_timeout, mut closing } = flow;
    let mut session = match open(&predictor, inbound.next().await) {
        Ok(session) => session,
        Err(status) => {
            let _ = tx.send(Err(status)).await;
            return;
        }
    };
    let limits = session.limits().clone();
    let opened = pb::SessionOpened {
        model: session.options().model.clone().unwrap_or_default(),
        seed: session.base_seed(),
        max_scenes: u32::try_from(limits.max_scenes).unwrap_or(u32::MAX),
        max_bytes: limits.max_bytes as u64,
        idle_timeout_s: limits.idle_timeout.as_secs_f64(),
        max_lifetime_s: limits.max_lifetime.as_secs_f64(),
    };
    if tx.send(Ok(pb::SessionResponse { kind: Some(Reply::Opened(opened)) })).await.is_err() {
        return;
    }
    let mut upkeep = tokio::time::interval(UPKEEP);
    let mut pending = Pending::new();
    let running = Arc::new(Semaphore::new(window));
    let mut reading = true;
    let mut end: Option<Status> = None;
    while reading || !pending.is_empty() {
        tokio::select! {
            biased;
            () = tx.closed() => return,
            Some(answer) = pending.next(), if !pending.is_empty() => {
                let answer = answer.map(|(response, learned)| learn(&mut session, response, learned));
                match tx.send_timeout(answer, send_timeout).await {
                    Ok(()) => {}
                    Err(mpsc::error::SendTimeoutError::Closed(_)) => return,
                    Err(mpsc::error::SendTimeoutError::Timeout(_)) => {
                        counter!(m::REJECTED, "reason" => "stream_not_read").increment(1);
                        end = Some(Status::deadline_exceeded(format!("the client did not read its answers for {} s; the session was ended", send_timeout.as_secs())));
                        break;
                    }
                }
            }
            () = async { let _ = closing.wait_for(|closing| *closing).await; }, if reading => {
                reading = false;
                end = Some(Status::unavailable("the server is shutting down: open a new session elsewhere and send again each scene's retained frames and the forecasts that got no answer"));
            }
            msg = inbound.next(), if reading && pending.len() < window => match msg {
                // The client closed its side: answer what it asked, then end OK.
                None => reading = false,
                Some(Err(status)) => {
                    end = Some(status);
                    break;
                }
                Some(Ok(req)) => {
                    session.touch(Instant::now());
                    if let Err(e) = take(&predictor, &mut session, req, &mut pending, &running) {
                        // Out of order: what was asked before is still answered, then the session ends.
                        reading = false;
                        end = Some(status_of(&e));
                    }
                }
            },
            _ = upkeep.tick() => {
                let now = Instant::now();
                for (id, t) in session.end_idle_scenes(now) {
                    pending.push_back(ready(ended(id, t, EndReason::Idle)));
                }
                if let Some(e) = session.over(now).filter(|_| reading) {
                    reading = false;
                    end = Some(status_of(&e));
                }
            }
        }
    }
    if let Some(status) = end {
        let _ = tx.send(Err(status)).await;
    }
}

/// What the session takes from an answer as it leaves: a forecast's samples for scoring, or the stats it asked.
fn learn(session: &mut Session, response: pb::SessionResponse, learned: Learned) -> pb::SessionResponse {
    match learned {
        Learned::Nothing => response,
        Learned::Forecast { scene_id, t0, predicted: Some(predicted) } => {
            session.answered(&scene_id, t0, predicted);
            response
        }
        Learned::Forecast { scene_id, t0, predicted: None } => {
            session.forecast_failed(&scene_id, t0);
            response
        }
        Learned::Stats => pb::SessionResponse { kind: Some(Reply::Stats(stats(session.scores()))) },
    }
}

/// The session's scores as SessionStats; empty with online scoring off.
fn stats(scores: Option<&OnlineScores>) -> pb::SessionStats {
    let Some(scores) = scores else { return pb::SessionStats::default() };
    let models = scores
        .models()
        .iter()
        .map(|(model, s)| {
            let (min_ade, min_fde, mean_ade, miss_rate, coverage_90) = s.means();
            let modes = s.modes.as_ref().map(|t| {
                let (min_ade, min_fde, miss_rate, brier_min_fde) = t.means();
                pb::OnlineModeScores { scored: t.scored, min_ade, min_fde, miss_rate, brier_min_fde }
            });
            let conflicts = s.conflicts.as_ref().map(|t| {
                let (brier, observed_rate, mean_predicted) = t.means();
                pb::OnlineConflictScores { scored: t.scored, brier, observed_rate, mean_predicted }
            });
            let unscored = s.unscored.iter().map(|(reason, n)| (reason.to_string(), *n)).collect();
            pb::OnlineScores { model: model.clone(), scored: s.scored, unscored, min_ade, min_fde, mean_ade, miss_rate, coverage_90, modes, conflicts }
        })
        .collect();
    pb::SessionStats { models, pending: scores.pending() as u64, pending_bytes: scores.bytes() as u64 }
}

/// The session the first message opens, or the status that refuses it.
fn open(predictor: &Predictor, first: Option<Result<pb::SessionRequest, Status>>) -> Result<Session, Status> {
    let open = match first {
        None => return Err(status_of(&protocol("the stream ended before its first message, `open`"))),
        Some(Err(status)) => return Err(status),
        Some(Ok(pb::SessionRequest { kind: Some(Kind::Open(open)) })) => open,
        Some(Ok(_)) => return Err(status_of(&protocol("the first message of a session must be `open`"))),
    };
    let seed_policy = match pb::SeedPolicy::try_from(open.seed_policy) {
        Ok(pb::SeedPolicy::Unspecified | pb::SeedPolicy::PerForecast) => SeedPolicy::PerForecast,
        Ok(pb::SeedPolicy::Fixed) => SeedPolicy::Fixed,
        Err(_) => return Err(status_of(&protocol(format!("seed_policy {} is not a SeedPolicy", open.seed_policy)))),
    };
    let options = SessionOptions {
        model: (!open.model.is_empty()).then_some(open.model),
        num_samples: open.num_samples.map(i64::from),
        seed: open.seed,
        seed_policy,
        output: open.output.map(output_to_core),
        online_scoring: open.online_scoring,
    };
    predictor.open_session(options).map_err(|e| status_of(&e))
}

fn protocol(reason: impl Into<String>) -> PredictError {
    PredictError::SessionProtocol { reason: reason.into() }
}

/// One message after `open`: each scene's update, in order, then the scenes it ends. A second `open` ends the
/// session (the error returned).
fn take(predictor: &Predictor, session: &mut Session, req: pb::SessionRequest, pending: &mut Pending, running: &Arc<Semaphore>) -> Result<(), PredictError> {
    let tick = match req.kind {
        Some(Kind::Tick(tick)) => tick,
        Some(Kind::Stats(pb::StatsRequest {})) => {
            pending.push_back(Answering::Ready(Some(Box::new((pb::SessionResponse::default(), Learned::Stats)))));
            return Ok(());
        }
        Some(Kind::Open(_)) => return Err(protocol("a session is opened once; `open` came again")),
        None => return Err(protocol("a message without `open` or `tick`")),
    };
    let now = Instant::now();
    for update in tick.scenes {
        let t = update.compact.as_ref().map(|c| c.t).or(update.frames.last().map(|f| f.t)).or_else(|| session.last_t(&update.scene_id)).unwrap_or(0.0);
        // The plans' own rules first: an update they refuse is not kept, so that the client can send it again with
        // the plans fixed (the rules that need the frames, a plan id that is a pedestrian's, come with the forecast).
        let plans = plans_to_core(update.plans).and_then(|plans| crate::validate::plans_alone(&plans).map(|()| plans));
        let alternatives = update.alternatives.map(alternatives_to_core).transpose();
        let (step, plans, alternatives) = match (plans, alternatives) {
            (Ok(plans), Ok(alternatives)) => {
                let step = session.update(&update.scene_id, frames_to_core(update.frames), update.compact.map(compact_to_core), update.forecast, now);
                (step, plans, alternatives)
            }
            (Err(e), _) | (_, Err(e)) => (SceneStep::Failed(e), Vec::new(), None),
        };
        let scene_id = update.scene_id;
        match step {
            SceneStep::Held => {}
            // Validated here, on the frames the session lends: only the tensors go to the forecast's task. Where
            // the held frames as a whole break a rule, the update is not kept (`with_request`).
            SceneStep::Forecast { .. } => match session.with_request(&scene_id, plans, alternatives, |req| {
                let prepare = || match req.alternatives {
                    None => predictor.prepare_scene(req).map(|scene| Prepared::Scene(Box::new(scene))),
                    Some(_) => predictor.prepare_scene_alternatives(req).map(Prepared::Alternatives),
                };
                // A large history (thousands of agents) is validated off the runtime's turn, as Predict does.
                let agents: usize = req.frames.iter().map(|f| f.agents.len()).sum();
                let multi_thread = tokio::runtime::Handle::current().runtime_flavor() == tokio::runtime::RuntimeFlavor::MultiThread;
                if agents > LARGE_HISTORY_AGENTS && multi_thread {
                    tokio::task::block_in_place(prepare)
                } else {
                    prepare()
                }
            }) {
                Ok(prepared) => pending.push_back(forecast(predictor, session, running, scene_id, t, prepared)),
                Err(e) => pending.push_back(refused(scene_id, t, &e)),
            },
            SceneStep::WarmingUp { history_s, needed_s } => {
                counter!(m::SESSION_FORECASTS, "outcome" => "warming_up").increment(1);
                pending.push_back(ready(response(scene_id, t, Answer::WarmingUp(pb::WarmingUp { history_s, needed_s }))));
            }
            SceneStep::Failed(e) => pending.push_back(refused(scene_id, t, &e)),
        }
    }
    for scene_id in tick.end_scenes {
        // The scene's last frame time (0 for a scene not held), as every answer of the scene carries its time.
        let t = session.last_t(&scene_id).unwrap_or(0.0);
        session.end(&scene_id);
        pending.push_back(ready(ended(scene_id, t, EndReason::Asked)));
    }
    Ok(())
}

/// The task of a prepared forecast of `scene_id` at `t`.
fn forecast(predictor: &Predictor, session: &Session, running: &Arc<Semaphore>, scene_id: String, t: f64, prepared: Prepared) -> Answering {
    counter!(m::SESSION_FORECASTS, "outcome" => "forecast").increment(1);
    let (predictor, running) = (predictor.clone(), running.clone());
    let (scores, keep_samples) = (session.scores_online(), session.keeps_samples());
    Answering::Running(AbortOnDrop(tokio::spawn(
        async move {
            // At most the window's forecasts run at once, whatever a tick asks: the others wait here, not in the
            // core's queue, which would refuse a large tick for being large.
            let _running = running.acquire_owned().await.map_err(|_| Status::internal("the session's window closed"))?;
            let keep = |f: &mut crate::scene::Forecast| {
                scores.then(|| Predicted::take(f, keep_samples, predictor.registry().get(&f.model).and_then(|m| m.info().gaussian_scale)))
            };
            let (answer, predicted) = match predict_prepared(&predictor, SESSION, prepared, keep).await {
                Ok((forecast, predicted)) => (Answer::Forecast(forecast), predicted),
                Err(status) => (Answer::Error(rpc_status(&status)), None),
            };
            let learned = Learned::Forecast { scene_id: scene_id.clone(), t0: t, predicted };
            Ok((response(scene_id, t, answer), learned))
        }
        .in_current_span(),
    )))
}

/// The answer to an update that broke a rule (it was not kept).
fn refused(scene_id: String, t: f64, e: &PredictError) -> Answering {
    counter!(m::SESSION_FORECASTS, "outcome" => "error").increment(1);
    let status = status_of(e);
    crate::serve::request::Recorded::start("grpc", SESSION, CANCELLED).answer("none", format!("{:?}", status.code()));
    ready(response(scene_id, t, Answer::Error(rpc_status(&status))))
}

fn response(scene_id: String, t: f64, answer: Answer) -> pb::SessionResponse {
    pb::SessionResponse { kind: Some(Reply::Answer(pb::SceneAnswer { scene_id, t, answer: Some(answer) })) }
}

fn ended(scene_id: String, t: f64, reason: EndReason) -> pb::SessionResponse {
    response(scene_id, t, Answer::Ended(reason.as_str().to_string()))
}

/// An answer known now, in line with the forecasts before it.
fn ready(answer: pb::SessionResponse) -> Answering {
    Answering::Ready(Some(Box::new((answer, Learned::Nothing))))
}
