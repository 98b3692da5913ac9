//! A fleet simulation driving pedcast one frame per tick: S synthetic scenes (P pedestrians, V vehicles each) at
//! `--hz`, a forecast asked for every scene every `--every`th tick, for `--ticks` ticks. Used by the session tests,
//! the deploy test and scripts/bench/sessions.sh.
//!
//! ```sh
//! cargo run --release --example fleet_session -- --addr http://127.0.0.1:50051 --scenes 64 --ticks 400
//! ```
//!
//! `--mode session` (the default) keeps one `Session` open and sends each tick's frames. `--mode stream-full` and
//! `--mode stream-sparse` send the same forecasts as `PredictStream` requests instead, each with the whole window
//! (the frames from the last one at or before t0 − 2.8 s: 29 at 10 Hz) or with the 8 frames at the model's
//! steps (2.5 Hz), and the seed the session would derive (`predict::session::seed_for`): the comparison of the
//! benchmark. Ticks go out as fast as the answers allow (at most `--max-outstanding` forecasts unanswered), or at
//! the simulation's own rate with `--pace`.
//!
//! Surviving a replica loss (session mode): when the session's stream breaks (a transport failure, UNAVAILABLE
//! from a draining server, DEADLINE_EXCEEDED at the session's lifetime), the client opens a new session through
//! the same address (a load balancer's), with the same options and base seed, and sends for each scene its
//! retained frames, those from the last one at or before (its oldest unanswered forecast's t0 − 2.8 s) on, split
//! so that each unanswered forecast is asked again at its own t0. The seeds derive from the scene and t0, so the
//! answers are those the first session would have given. The client retains exactly those frames: a simulator
//! has them anyway. A forecast without an answer `--retry-for` seconds after the break is lost.
//!
//! It prints one JSON line: ticks, forecasts asked and answered (`forecasts`, `warming_up`, `errors`), `lost`,
//! `resumes`, `duplicates`, request bytes per tick (protobuf plus gRPC's 5-byte framing), forecasts/s, and the
//! latency from a forecast's tick being sent to its answer (p50, p99; warming-up answers excluded).
//! `--digests FILE` writes one line per forecast answered, `scene tick hash` (FNV-1a of the answer's bytes), so
//! that two runs' answers can be compared. Exit status: 1 when a forecast was lost or nothing listens, 2 for bad
//! arguments.

// Shared with grpc_load and grpc_client; this client reconnects by itself (a session is not a call to resend).
#[path = "support/retry.rs"]
#[allow(dead_code)]
mod retry;

use std::collections::{BTreeMap, VecDeque};
use std::time::{Duration, Instant};

use pedcast::grpc::pb;
use pedcast::predict::session::seed_for;
use prost::Message;
use retry::{connect, retryable, Backoff};
use tokio::sync::mpsc;
use tonic::Code;

#[derive(Clone)]
struct Opts {
    addr: String,
    mode: String,
    scenes: usize,
    pedestrians: usize,
    vehicles: usize,
    hz: f64,
    ticks: usize,
    every: usize,
    max_outstanding: usize,
    pace: bool,
    seed: u64,
    model: String,
    samples: Option<u32>,
    modes: Option<u32>,
    retry_for: Duration,
    digests: Option<String>,
}

fn usage() -> ! {
    eprintln!(
        "usage: fleet_session [--addr http://127.0.0.1:50051] [--mode session|stream-full|stream-sparse] [--scenes S] [--pedestrians P] \
         [--vehicles V] [--hz HZ] [--ticks N] [--every K] [--max-outstanding N] [--pace] [--seed SEED] [--model NAME] [--samples S] \
         [--modes K (modes only, no samples)] [--retry-for SECONDS] [--digests FILE]"
    );
    std::process::exit(2)
}

fn parse() -> Opts {
    let mut o = Opts {
        addr: "http://127.0.0.1:50051".into(),
        mode: "session".into(),
        scenes: 64,
        pedestrians: 12,
        vehicles: 6,
        hz: 10.0,
        ticks: 400,
        every: 4,
        max_outstanding: 128,
        pace: false,
        seed: 7,
        model: String::new(),
        samples: None,
        modes: None,
        retry_for: Duration::from_secs(30),
        digests: None,
    };
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        let mut val = || args.next().unwrap_or_else(|| usage());
        match a.as_str() {
            "--addr" => o.addr = val(),
            "--mode" => o.mode = val(),
            "--scenes" => o.scenes = val().parse().unwrap_or_else(|_| usage()),
            "--pedestrians" => o.pedestrians = val().parse().unwrap_or_else(|_| usage()),
            "--vehicles" => o.vehicles = val().parse().unwrap_or_else(|_| usage()),
            "--hz" => o.hz = val().parse().unwrap_or_else(|_| usage()),
            "--ticks" => o.ticks = val().parse().unwrap_or_else(|_| usage()),
            "--every" => o.every = val().parse().unwrap_or_else(|_| usage()),
            "--max-outstanding" => o.max_outstanding = val().parse().unwrap_or_else(|_| usage()),
            "--pace" => o.pace = true,
            "--seed" => o.seed = val().parse().unwrap_or_else(|_| usage()),
            "--model" => o.model = val(),
            "--samples" => o.samples = Some(val().parse().unwrap_or_else(|_| usage())),
            "--modes" => o.modes = Some(val().parse().unwrap_or_else(|_| usage())),
            "--retry-for" => o.retry_for = Duration::from_secs_f64(val().parse().unwrap_or_else(|_| usage())),
            "--digests" => o.digests = Some(val()),
            _ => usage(),
        }
    }
    if !["session", "stream-full", "stream-sparse"].contains(&o.mode.as_str()) || o.every == 0 || o.ticks == 0 || o.scenes == 0 || o.max_outstanding == 0 {
        usage();
    }
    o
}

/// Every scene's frames, one per tick, on one shared timeline `times`.
struct Sim {
    ids: Vec<String>,
    frames: Vec<Vec<pb::Frame>>,
    times: Vec<f64>,
}

impl Sim {
    fn new(o: &Opts) -> Sim {
        let history_s = (o.ticks - 1) as f64 / o.hz;
        let mut frames = Vec::new();
        for i in 0..o.scenes {
            let scene = pedcast::synth::scene(&pedcast::synth::SynthOptions {
                pedestrians: o.pedestrians,
                vehicles: o.vehicles,
                seed: o.seed.wrapping_add(i as u64),
                hz: o.hz,
                history_s,
                t0: 1000.0 + history_s,
                num_samples: 20,
            });
            frames.push(pedcast::grpc::from_core(&scene, "").frames);
        }
        let times = frames[0].iter().map(|f| f.t).collect();
        Sim { ids: (0..o.scenes).map(|i| format!("scene-{i}")).collect(), frames, times }
    }

    /// The first frame a forecast at tick `k` reads: the last one at or before t0 − 2.8 s (as the server holds).
    fn window_start(&self, k: usize) -> usize {
        let first_step = self.times[k] - 2.8;
        self.times[..=k].iter().rposition(|&t| t <= first_step + 1e-4).unwrap_or(0)
    }

    fn asks(&self, o: &Opts, k: usize) -> bool {
        k % o.every == o.every - 1
    }
}

#[derive(Default)]
struct Report {
    asked: u64,
    forecasts: u64,
    warming_up: u64,
    errors: u64,
    lost: u64,
    resumes: u64,
    duplicates: u64,
    request_bytes: u64,
    latencies: Vec<f64>,
    digests: BTreeMap<(usize, usize), u64>,
}

impl Report {
    fn record(&mut self, scene: usize, k: usize, asked_at: Instant, answer: Option<pb::scene_answer::Answer>) {
        use pb::scene_answer::Answer;
        match answer {
            Some(Answer::Forecast(f)) => {
                self.forecasts += 1;
                self.latencies.push(asked_at.elapsed().as_secs_f64());
                self.digests.insert((scene, k), fnv(&f.encode_to_vec()));
            }
            Some(Answer::WarmingUp(_)) => self.warming_up += 1,
            Some(Answer::Error(status)) => {
                self.errors += 1;
                eprintln!("scene-{scene} tick {k}: error {} {}", status.code, status.message);
            }
            Some(Answer::Ended(_)) | None => {}
        }
    }
}

fn fnv(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, &b| (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3))
}

fn output(o: &Opts) -> Option<pb::OutputOptions> {
    o.modes.map(|k| pb::OutputOptions { modes: Some(k), samples: Some(false), gaussian: None, ..Default::default() })
}

// ---------------------------------------------------------------------------------------------- session mode

/// One forecast asked and not answered yet: when it was first sent.
type Outstanding = BTreeMap<(usize, usize), Instant>;

async fn run_session(o: &Opts, sim: &Sim, report: &mut Report) -> Result<(), String> {
    let open = pb::SessionOpen { model: o.model.clone(), num_samples: o.samples, seed: Some(o.seed), seed_policy: 0, online_scoring: None, output: output(o) };
    let mut outstanding = Outstanding::new();
    let mut next = 0; // the next tick to send
    let mut broke_at: Option<Instant> = None;
    let mut backoff = Backoff::default();
    let frame_time = Duration::from_secs_f64(1.0 / o.hz);
    let started = Instant::now();
    loop {
        let client = match connect(&o.addr).await {
            Ok(c) => c,
            Err(e) if broke_at.is_none() && next == 0 => return Err(format!("cannot connect to {}: {e}", o.addr)),
            Err(_) => {
                if !backoff.wait(broke_at.unwrap_or_else(Instant::now) + o.retry_for).await {
                    break;
                }
                continue;
            }
        };
        let (tx, rx) = mpsc::channel::<pb::SessionRequest>(8);
        let mut first = vec![pb::SessionRequest { kind: Some(pb::session_request::Kind::Open(open.clone())) }];
        if next > 0 {
            report.resumes += 1;
            first.extend(resume(sim, next, &outstanding));
        }
        report.request_bytes += first.iter().map(|m| m.encoded_len() as u64 + 5).sum::<u64>();
        // Sent beside the call: tonic returns the call once the server's headers are in.
        let sending = tokio::spawn(async move {
            for msg in first {
                tx.send(msg).await.ok()?;
            }
            Some(tx)
        });
        let mut client = client;
        let call = client.session(tokio_stream::wrappers::ReceiverStream::new(rx)).await;
        let (mut inbound, tx) = match (call, sending.await.ok().flatten()) {
            (Ok(r), Some(tx)) => (r.into_inner(), tx),
            (Err(status), _) if !resumable(&status) => return Err(format!("Session refused: {status:?}")),
            _ => {
                if !backoff.wait(*broke_at.get_or_insert_with(Instant::now) + o.retry_for).await {
                    break;
                }
                continue;
            }
        };
        let mut tx = Some(tx);
        let mut rosters: Rosters = vec![Default::default(); sim.ids.len()];
        let mut next_at = Instant::now();
        let ended = loop {
            // A tick goes out when its forecasts fit under --max-outstanding (a tick always fits an empty window).
            let asking = if next < o.ticks && sim.asks(o, next) { o.scenes } else { 0 };
            let can_send = next < o.ticks && (outstanding.is_empty() || outstanding.len() + asking <= o.max_outstanding);
            let due = !o.pace || Instant::now() >= next_at;
            if next == o.ticks && outstanding.is_empty() {
                tx = None; // half-close: the server ends the session OK
            }
            tokio::select! {
                msg = inbound.message() => match msg {
                    Ok(Some(pb::SessionResponse { kind: Some(pb::session_response::Kind::Answer(a)) })) => {
                        let scene = a.scene_id.strip_prefix("scene-").and_then(|i| i.parse::<usize>().ok());
                        let k = sim.times.binary_search_by(|t| t.total_cmp(&a.t)).ok();
                        match (scene, k) {
                            (Some(scene), Some(k)) => match outstanding.remove(&(scene, k)) {
                                Some(at) => report.record(scene, k, at, a.answer),
                                None => report.duplicates += 1,
                            },
                            _ => return Err(format!("an answer for an update never sent: {} at {}", a.scene_id, a.t)),
                        }
                    }
                    Ok(Some(_)) => {}
                    Ok(None) => break None,
                    Err(status) => break Some(status),
                },
                permit = async { tx.as_ref().expect("guarded").reserve().await }, if tx.is_some() && can_send && due => {
                    let Ok(permit) = permit else { break None };
                    let msg = tick(sim, o, next, &mut outstanding, &mut rosters);
                    report.request_bytes += msg.encoded_len() as u64 + 5;
                    permit.send(msg);
                    next += 1;
                    next_at = started + frame_time * next as u32;
                    broke_at = None;
                    backoff = Backoff::default();
                }
                () = tokio::time::sleep_until(next_at.into()), if o.pace && can_send && !due => {}
            }
        };
        if next == o.ticks && outstanding.is_empty() {
            return Ok(());
        }
        match ended {
            Some(status) if !resumable(&status) => return Err(format!("the session ended: {status:?}")),
            _ => {}
        }
        broke_at.get_or_insert_with(Instant::now);
    }
    report.lost += outstanding.len() as u64;
    Ok(())
}

/// A session ends in a way a client resumes from: anything but the server refusing the session itself (bad
/// options, no such model, no key). A break is not always a clean status: a balancer whose upstream vanished can
/// end the stream without trailers (UNKNOWN, "missing grpc-status trailer"). Resuming never does harm: the answers
/// are the same, and one already had is counted as a duplicate and ignored.
fn resumable(status: &tonic::Status) -> bool {
    retryable(status)
        || !matches!(
            status.code(),
            Code::InvalidArgument
                | Code::NotFound
                | Code::Unauthenticated
                | Code::PermissionDenied
                | Code::Unimplemented
                | Code::OutOfRange
                | Code::FailedPrecondition
        )
}

/// Each scene's roster in the current session (`CompactFrame`): agent id → index. A new session starts empty.
type Rosters = Vec<std::collections::HashMap<String, u32>>;

/// Tick `k`: every scene's frame, as a compact frame, asking a forecast where it is due.
fn tick(sim: &Sim, o: &Opts, k: usize, outstanding: &mut Outstanding, rosters: &mut Rosters) -> pb::SessionRequest {
    let now = Instant::now();
    let forecast = sim.asks(o, k);
    let scenes = (0..sim.ids.len())
        .map(|i| {
            if forecast {
                outstanding.insert((i, k), now);
            }
            let frame = &sim.frames[i][k];
            let roster = &mut rosters[i];
            let mut compact = pb::CompactFrame { t: frame.t, ..Default::default() };
            for a in &frame.agents {
                let next = roster.len() as u32;
                let index = *roster.entry(a.id.clone()).or_insert_with(|| {
                    compact.roster_add.push(pb::Agent { id: a.id.clone(), r#type: a.r#type, x: 0.0, y: 0.0 });
                    next
                });
                compact.agents.push(index);
                compact.xy.extend([a.x, a.y]);
            }
            pb::SceneUpdate { scene_id: sim.ids[i].clone(), frames: vec![], forecast, compact: Some(compact), plans: Vec::new(), alternatives: None }
        })
        .collect();
    pb::SessionRequest { kind: Some(pb::session_request::Kind::Tick(pb::SessionTick { scenes, end_scenes: vec![] })) }
}

/// What a new session is sent after `open` to stand where the broken one stood before tick `next`: per scene,
/// its retained frames, in updates that end at each unanswered forecast's tick (asking it again there).
fn resume(sim: &Sim, next: usize, outstanding: &Outstanding) -> Vec<pb::SessionRequest> {
    let last = next - 1;
    (0..sim.ids.len())
        .map(|i| {
            let asks: Vec<usize> = outstanding.range((i, 0)..(i + 1, 0)).map(|(&(_, k), _)| k).collect();
            let mut start = sim.window_start(asks.first().copied().unwrap_or(last));
            let update = |frames: &[pb::Frame], forecast| pb::SceneUpdate {
                scene_id: sim.ids[i].clone(),
                frames: frames.to_vec(),
                forecast,
                compact: None,
                plans: Vec::new(),
                alternatives: None,
            };
            let mut updates = Vec::new();
            for &k in &asks {
                updates.push(update(&sim.frames[i][start..=k], true));
                start = k + 1;
            }
            if start <= last {
                updates.push(update(&sim.frames[i][start..=last], false));
            }
            pb::SessionRequest { kind: Some(pb::session_request::Kind::Tick(pb::SessionTick { scenes: updates, end_scenes: vec![] })) }
        })
        .collect()
}

// ---------------------------------------------------------------------------------------------- stream modes

async fn run_stream(o: &Opts, sim: &Sim, report: &mut Report) -> Result<(), String> {
    let mut client = connect(&o.addr).await.map_err(|e| format!("cannot connect to {}: {e}", o.addr))?;
    let (tx, rx) = mpsc::channel::<pb::PredictRequest>(o.max_outstanding);
    let mut inbound = client.predict_stream(tokio_stream::wrappers::ReceiverStream::new(rx)).await.map_err(|s| format!("PredictStream: {s:?}"))?.into_inner();
    let sparse = o.mode == "stream-sparse";
    let mut outstanding = Outstanding::new();
    let mut queue: VecDeque<(usize, usize)> = VecDeque::new();
    let frame_time = Duration::from_secs_f64(1.0 / o.hz);
    let started = Instant::now();
    // Only the ticks a Predict can answer: those with 2.8 s of history.
    let first = (0..o.ticks).find(|&k| sim.times[k] - sim.times[0] >= 2.8 - 1e-4).unwrap_or(o.ticks);
    for k in first..o.ticks {
        if sim.asks(o, k) {
            queue.extend((0..sim.ids.len()).map(|i| (i, k)));
        }
    }
    let mut tx = Some(tx);
    loop {
        if queue.is_empty() && outstanding.is_empty() {
            tx = None;
        }
        let can_send = !queue.is_empty() && outstanding.len() < o.max_outstanding;
        let next_at = queue.front().map(|&(_, k)| started + frame_time * k as u32).unwrap_or(started);
        let due = !o.pace || Instant::now() >= next_at;
        tokio::select! {
            msg = inbound.message() => match msg {
                Ok(Some(resp)) => {
                    let (scene, k) = parse_id(&resp.request_id).ok_or("an answer for a request never sent")?;
                    let at = outstanding.remove(&(scene, k)).ok_or("an answer twice")?;
                    let answer = match resp.error.clone() {
                        Some(e) => pb::scene_answer::Answer::Error(e),
                        None => pb::scene_answer::Answer::Forecast(pb::PredictResponse { request_id: String::new(), ..resp }),
                    };
                    report.record(scene, k, at, Some(answer));
                }
                Ok(None) => return Ok(()),
                Err(status) => return Err(format!("PredictStream ended: {status:?}")),
            },
            permit = async { tx.as_ref().expect("guarded").reserve().await }, if tx.is_some() && can_send && due => {
                let Ok(permit) = permit else { return Err("the stream closed".into()) };
                let (scene, k) = queue.pop_front().expect("can_send");
                let start = sim.window_start(k);
                let frames: Vec<pb::Frame> = if sparse {
                    // The frames at the model's 8 steps, t0 − 2.8 s … t0.
                    (0..8).map(|j| sim.frames[scene][k - (7 - j) * (k - start) / 7].clone()).collect()
                } else {
                    sim.frames[scene][start..=k].to_vec()
                };
                let req = pb::PredictRequest {
                    request_id: format!("{scene}@{k}"),
                    model: o.model.clone(),
                    num_samples: o.samples,
                    seed: Some(seed_for(o.seed, &sim.ids[scene], sim.times[k])),
                    frames,
                    output: output(o),
                    plans: Vec::new(),
                    alternatives: None,
                };
                report.asked += 1;
                report.request_bytes += req.encoded_len() as u64 + 5;
                outstanding.insert((scene, k), Instant::now());
                permit.send(req);
            }
            () = tokio::time::sleep_until(next_at.into()), if o.pace && can_send && !due => {}
        }
    }
}

fn parse_id(id: &str) -> Option<(usize, usize)> {
    let (scene, k) = id.split_once('@')?;
    Some((scene.parse().ok()?, k.parse().ok()?))
}

// ---------------------------------------------------------------------------------------------- main

fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    sorted[((sorted.len() as f64 * p).ceil() as usize).clamp(1, sorted.len()) - 1]
}

#[tokio::main]
async fn main() {
    let o = parse();
    let sim = Sim::new(&o);
    let mut report = Report::default();
    let started = Instant::now();
    let run = if o.mode == "session" { run_session(&o, &sim, &mut report).await } else { run_stream(&o, &sim, &mut report).await };
    let elapsed = started.elapsed().as_secs_f64();
    if let Err(e) = run {
        eprintln!("fleet_session: {e}");
        std::process::exit(1);
    }
    if o.mode == "session" {
        report.asked = (0..o.ticks).filter(|&k| sim.asks(&o, k)).count() as u64 * o.scenes as u64;
    }
    if let Some(path) = &o.digests {
        let lines: String = report.digests.iter().map(|((scene, k), h)| format!("{} {k} {h:016x}\n", sim.ids[*scene])).collect();
        std::fs::write(path, lines).unwrap_or_else(|e| panic!("{path}: {e}"));
    }
    report.latencies.sort_by(f64::total_cmp);
    println!(
        "{}",
        serde_json::json!({
            "mode": o.mode,
            "ticks": o.ticks,
            "scenes": o.scenes,
            "asked": report.asked,
            "forecasts": report.forecasts,
            "warming_up": report.warming_up,
            "errors": report.errors,
            "lost": report.lost,
            "resumes": report.resumes,
            "duplicates": report.duplicates,
            "request_bytes": report.request_bytes,
            "request_bytes_per_tick": report.request_bytes as f64 / o.ticks as f64,
            "forecasts_per_s": report.forecasts as f64 / elapsed,
            "p50_ms": percentile(&report.latencies, 0.5) * 1e3,
            "p99_ms": percentile(&report.latencies, 0.99) * 1e3,
            "elapsed_s": elapsed,
        })
    );
    if report.lost > 0 {
        std::process::exit(1);
    }
}
