//! gRPC load generator (there is no ghz here): C concurrent clients, each on its own HTTP/2 connection, call
//! `Predict` (unary) or keep one `PredictStream` open (stream) for D seconds with the same scene, and it prints
//! the throughput and the latency percentiles of the answers. Used by scripts/bench/grpc.sh.
//!
//! ```sh
//! cargo run --release --example grpc_load -- --addr http://127.0.0.1:50051 --scene examples/typical.json \
//!     --mode unary --concurrency 32 --duration 10
//! ```
//!
//! `--addr` is the server's gRPC URL; when pedcast is deployed behind its load balancer, it is the load
//! balancer's address.
//!
//! Latency is from the first send of a request to receiving its answer. In stream mode each client keeps
//! `--depth` requests outstanding on its stream (1: send, wait for the answer, send the next). Answers carrying an
//! error (or failed calls) are counted as errors and left out of the latency figures.
//!
//! Surviving a replica loss: on UNAVAILABLE or a transport failure (connection refused or reset, GOAWAY, a stream
//! that ends with requests unanswered) a client opens a fresh connection (after 50 ms, doubling to 1 s) and sends
//! again every request that had no answer; in stream mode on a new stream. Other error codes are final. Every
//! request carries its own request_id (`c<client>-r<n>`) and an explicit seed (client << 32 | n), so a resent
//! request gets the answer its first send would have had; answers are matched by request_id and a duplicate is
//! counted and ignored. A request without an answer `--retry-for` seconds (default 30) after its first send is
//! lost. The output adds `sent` (requests first sent in the window: each is answered, an error, or lost),
//! `retries` (resends), `reconnects`, `lost` and `duplicates`.
//!
//! Exit status: 0 after a run, errors or not, unless a request was lost (1); 2 for bad arguments; 1 when the scene is
//! refused or nothing listens at `--addr` at the start.

// Shared with grpc_client.
#[path = "support/retry.rs"]
mod retry;

use std::time::{Duration, Instant};

use pedcast::grpc::pb::{PredictRequest, PredictResponse};
use retry::{Backoff, Conn, Counts, Failure};
use tokio::sync::mpsc;
use tonic::{Code, Status, Streaming};

#[derive(Clone)]
struct Opts {
    addr: String,
    scene: String,
    mode: String,
    concurrency: usize,
    duration: f64,
    warmup: f64,
    depth: usize,
    model: Option<String>,
    samples: Option<i64>,
    retry_for: f64,
    json: bool,
}

fn usage() -> ! {
    eprintln!(
        "usage: grpc_load --scene SCENE.json [--addr http://127.0.0.1:50051] [--mode unary|stream] [--concurrency C] \
         [--duration D_SECONDS] [--warmup SECONDS] [--depth N] [--model NAME] [--samples S] [--retry-for SECONDS] [--json]"
    );
    std::process::exit(2)
}

fn parse() -> Opts {
    let mut o = Opts {
        addr: "http://127.0.0.1:50051".into(),
        scene: String::new(),
        mode: "unary".into(),
        concurrency: 16,
        duration: 10.0,
        warmup: 1.0,
        depth: 1,
        model: None,
        samples: None,
        retry_for: 30.0,
        json: false,
    };
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        let mut val = || args.next().unwrap_or_else(|| usage());
        match a.as_str() {
            "--addr" => o.addr = val(),
            "--scene" => o.scene = val(),
            "--mode" => o.mode = val(),
            "--concurrency" | "-c" => o.concurrency = val().parse().unwrap_or_else(|_| usage()),
            "--duration" | "-d" => o.duration = val().parse().unwrap_or_else(|_| usage()),
            "--warmup" => o.warmup = val().parse().unwrap_or_else(|_| usage()),
            "--depth" => o.depth = val().parse().unwrap_or_else(|_| usage()),
            "--model" => o.model = Some(val()),
            "--samples" => o.samples = Some(val().parse().unwrap_or_else(|_| usage())),
            "--retry-for" => o.retry_for = val().parse().unwrap_or_else(|_| usage()),
            "--json" => o.json = true,
            _ => usage(),
        }
    }
    let bad_retry = !(o.retry_for.is_finite() && o.retry_for >= 0.0);
    if o.scene.is_empty() || !["unary", "stream"].contains(&o.mode.as_str()) || o.concurrency == 0 || o.depth == 0 || bad_retry {
        usage();
    }
    o
}

/// What one client saw: requests first sent inside the measured window, latencies (s) of their good answers, and
/// errors; and, over the whole run, what its retries cost.
#[derive(Default)]
struct Tally {
    sent: u64,
    latencies: Vec<f64>,
    errors: u64,
    counts: Counts,
}

/// The measured window, and the scene every request of a client is made from.
#[derive(Clone)]
struct Plan {
    scene: PredictRequest,
    start: Instant,
    end: Instant,
}

impl Plan {
    /// Request `n` of client `client`: its own id and seed, so that a resent copy is recognised by its answer and
    /// answered the same.
    fn request(&self, client: usize, n: u64) -> PredictRequest {
        let mut req = self.scene.clone();
        req.request_id = format!("c{client}-r{n}");
        req.seed = Some(((client as u64) << 32) | n);
        req
    }

    fn in_window(&self, at: Instant) -> bool {
        at >= self.start && at < self.end
    }

    /// Counts a first send (not a resend) at `at`, if inside the window.
    fn count_sent(&self, t: &mut Tally, at: Instant) {
        if self.in_window(at) {
            t.sent += 1;
        }
    }

    /// Counts an answer (or a final failure) of a request first sent at `sent`, if that was inside the window.
    fn record(&self, t: &mut Tally, sent: Instant, ok: bool) {
        if !self.in_window(sent) {
            return;
        }
        if ok {
            t.latencies.push(sent.elapsed().as_secs_f64());
        } else {
            t.errors += 1;
        }
    }
}

/// One Predict after another until the end of the window, each retried (`Conn::call`) until answered or lost.
async fn unary(mut conn: Conn, id: usize, plan: Plan) -> Tally {
    let mut t = Tally::default();
    for n in 0.. {
        let sent = Instant::now();
        if sent >= plan.end {
            break;
        }
        let req = plan.request(id, n);
        plan.count_sent(&mut t, sent);
        let call = |mut c: retry::Client| {
            let req = req.clone();
            async move { c.predict(req).await }
        };
        match conn.call(call).await {
            Ok(_) => plan.record(&mut t, sent, true),
            Err(Failure::Refused(_)) => plan.record(&mut t, sent, false),
            // Counted in conn.counts.lost; its status says where it was lost.
            Err(Failure::Lost(s)) => eprintln!("lost: client {id}, request {n}: {:?}: {}", s.code(), s.message()),
        }
    }
    t.counts = conn.counts;
    t
}

/// A request sent on a stream and not answered yet.
struct Pending {
    req: PredictRequest,
    first_sent: Instant,
}

/// One open PredictStream: where its requests go and where its answers come from.
struct Stream {
    tx: mpsc::Sender<PredictRequest>,
    answers: Streaming<PredictResponse>,
}

/// Opens a PredictStream on the connection. `depth` is the most requests ever outstanding, so the channel never
/// makes a send wait.
async fn open_stream(conn: &mut Conn, depth: usize) -> Result<Stream, Status> {
    let (tx, rx) = mpsc::channel::<PredictRequest>(depth);
    let answers = conn.client.predict_stream(tokio_stream::wrappers::ReceiverStream::new(rx)).await?.into_inner();
    Ok(Stream { tx, answers })
}

/// What the stream loop does next.
enum Next {
    Go,
    /// The stream is broken: open another and resend what is outstanding.
    Reopen,
    /// A final failure: the client stops.
    Stop,
}

/// A stream-mode client: its connection, and the requests it sent that have no answer yet, in send order (at most
/// `depth`, so a linear search by request_id is cheap).
struct StreamClient {
    conn: Conn,
    id: usize,
    depth: usize,
    plan: Plan,
    outstanding: Vec<Pending>,
    next_n: u64,
    t: Tally,
}

impl StreamClient {
    /// Sends new requests until `depth` are outstanding, while the window lasts.
    async fn top_up(&mut self, stream: &Stream) -> Next {
        while self.outstanding.len() < self.depth && Instant::now() < self.plan.end {
            let req = self.plan.request(self.id, self.next_n);
            self.next_n += 1;
            let first_sent = Instant::now();
            self.plan.count_sent(&mut self.t, first_sent);
            self.outstanding.push(Pending { req: req.clone(), first_sent });
            if stream.tx.send(req).await.is_err() {
                return Next::Reopen;
            }
        }
        Next::Go
    }

    /// Waits for the stream's next answer and handles it.
    async fn take_answer(&mut self, stream: &mut Stream) -> Next {
        match stream.answers.message().await {
            Ok(Some(answer)) => self.on_answer(answer),
            // ended, or broken by the transport, with requests unanswered
            Ok(None) => Next::Reopen,
            Err(e) if retry::retryable(&e) => Next::Reopen,
            Err(_) => Next::Stop,
        }
    }

    /// The request an answer names is done, or, answered UNAVAILABLE in the stream (a draining server), left
    /// outstanding to resend elsewhere; an answer for a request no longer outstanding is a duplicate.
    fn on_answer(&mut self, answer: PredictResponse) -> Next {
        let Some(i) = self.outstanding.iter().position(|p| p.req.request_id == answer.request_id) else {
            self.conn.counts.duplicates += 1;
            return Next::Go;
        };
        match answer.error {
            Some(e) if e.code == Code::Unavailable as i32 => Next::Reopen,
            error => {
                let p = self.outstanding.remove(i);
                self.plan.record(&mut self.t, p.first_sent, error.is_none());
                Next::Go
            }
        }
    }

    /// Counts as lost the outstanding requests whose retry deadline has passed; returns the last deadline of the
    /// others, or with none, the end of the window.
    fn expire(&mut self) -> Instant {
        let retry_for = self.conn.retry_for;
        let before = self.outstanding.len();
        self.outstanding.retain(|p| p.first_sent.elapsed() < retry_for);
        self.conn.counts.lost += (before - self.outstanding.len()) as u64;
        self.outstanding.iter().map(|p| p.first_sent + retry_for).max().unwrap_or(self.plan.end)
    }

    /// After a broken stream: a fresh connection and stream, with every outstanding request sent again in order.
    /// None when there is nothing left to do (the window is over and nothing is outstanding) or the server refused
    /// the stream for good (its requests count as errors).
    async fn reopen(&mut self) -> Option<Stream> {
        let mut backoff = Backoff::default();
        loop {
            let give_up = self.expire();
            if !self.conn.reconnect(&mut backoff, give_up).await {
                if self.outstanding.is_empty() {
                    return None;
                }
                continue; // the next pass counts them lost
            }
            let stream = match open_stream(&mut self.conn, self.depth).await {
                Ok(s) => s,
                Err(s) if retry::retryable(&s) => continue,
                Err(_) => {
                    self.t.errors += self.outstanding.len() as u64;
                    return None;
                }
            };
            if self.resend(&stream).await {
                return Some(stream);
            }
        }
    }

    /// Sends the outstanding requests again on a new stream; false if it broke already.
    async fn resend(&mut self, stream: &Stream) -> bool {
        for p in &self.outstanding {
            if stream.tx.send(p.req.clone()).await.is_err() {
                return false;
            }
            self.conn.counts.retries += 1;
        }
        true
    }

    /// Keeps `depth` requests outstanding until the end of the window, then only collects; a broken stream is
    /// replaced (`reopen`) and its outstanding requests sent again.
    async fn run(mut self) -> Tally {
        let mut stream = match open_stream(&mut self.conn, self.depth).await {
            Ok(s) => Some(s),
            Err(e) if retry::retryable(&e) => None,
            Err(_) => {
                self.t.errors += 1;
                return self.t;
            }
        };
        loop {
            let Some(live) = stream.as_mut() else {
                stream = self.reopen().await;
                if stream.is_none() {
                    break;
                }
                continue;
            };
            let mut next = self.top_up(live).await;
            if self.outstanding.is_empty() {
                break;
            }
            if let Next::Go = next {
                next = self.take_answer(live).await;
            }
            match next {
                Next::Go => {}
                Next::Reopen => stream = None,
                Next::Stop => {
                    self.t.errors += self.outstanding.len() as u64;
                    break;
                }
            }
        }
        self.t.counts = self.conn.counts;
        self.t
    }
}

/// One stream-mode client: `StreamClient::run`.
async fn stream(conn: Conn, id: usize, depth: usize, plan: Plan) -> Tally {
    StreamClient { conn, id, depth, plan, outstanding: Vec::with_capacity(depth), next_n: 0, t: Tally::default() }.run().await
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let i = ((p / 100.0) * sorted.len() as f64).ceil() as usize;
    sorted[i.clamp(1, sorted.len()) - 1]
}

/// One connection per client, as wrk and oha open one per connection; each checked once before timing, with one
/// Predict retried as any other: a scene the server refuses, or no server at all, ends the run before it starts.
async fn connect_all(o: &Opts, scene: &PredictRequest) -> Result<Vec<Conn>, String> {
    let mut conns = Vec::with_capacity(o.concurrency);
    for i in 0..o.concurrency {
        let mut conn = Conn::open(&o.addr, Duration::from_secs_f64(o.retry_for)).await?;
        let mut check = scene.clone();
        check.request_id = format!("c{i}-check");
        check.seed = Some(u64::MAX - i as u64);
        let call = |mut c: retry::Client| {
            let check = check.clone();
            async move { c.predict(check).await }
        };
        match conn.call(call).await {
            Ok(_) => conns.push(conn),
            Err(Failure::Refused(s)) => return Err(format!("the scene is refused: {:?}: {}", s.code(), s.message())),
            Err(Failure::Lost(s)) => return Err(format!("no answer within --retry-for {} s: {:?}: {}", o.retry_for, s.code(), s.message())),
        }
    }
    Ok(conns)
}

#[tokio::main]
async fn main() -> Result<(), Box<dyn std::error::Error>> {
    let o = parse();
    let bytes = std::fs::read(&o.scene).map_err(|e| format!("cannot read {}: {e}", o.scene))?;
    let mut scene = pedcast::wire::json::parse::<pedcast::scene::PredictRequest>(&bytes).map_err(|e| format!("{}: {e}", o.scene))?;
    scene.model = o.model.clone().or(scene.model);
    scene.num_samples = o.samples.or(scene.num_samples);
    let req = pedcast::grpc::from_core(&scene, "load");

    let conns = connect_all(&o, &req).await?;
    let start = Instant::now() + Duration::from_secs_f64(o.warmup);
    let plan = Plan { scene: req.clone(), start, end: start + Duration::from_secs_f64(o.duration) };
    let tasks: Vec<_> = conns
        .into_iter()
        .enumerate()
        .map(|(id, conn)| {
            let (plan, mode, depth) = (plan.clone(), o.mode.clone(), o.depth);
            tokio::spawn(async move {
                if mode == "unary" {
                    unary(conn, id, plan).await
                } else {
                    stream(conn, id, depth, plan).await
                }
            })
        })
        .collect();
    let mut all = Tally::default();
    for t in tasks {
        let t = t.await?;
        all.sent += t.sent;
        all.latencies.extend(t.latencies);
        all.errors += t.errors;
        all.counts.add(t.counts);
    }
    report(&o, &req, &mut all);
    if all.counts.lost > 0 {
        std::process::exit(1);
    }
    Ok(())
}

fn report(o: &Opts, req: &PredictRequest, all: &mut Tally) {
    all.latencies.sort_by(|a, b| a.total_cmp(b));
    let ms = |p: f64| (percentile(&all.latencies, p) * 1e5).round() / 1e2;
    let n = all.latencies.len();
    let rps = n as f64 / o.duration;
    let c = all.counts;
    let peds = req.frames.last().map_or(0, |f| f.agents.iter().filter(|a| a.r#type == pedcast::grpc::pb::AgentType::Pedestrian as i32).count());
    if o.json {
        let v = serde_json::json!({
            "mode": o.mode, "concurrency": o.concurrency, "depth": o.depth, "duration_s": o.duration, "scene": o.scene,
            "sent": all.sent, "requests": n, "errors": all.errors, "requests_per_s": (rps * 10.0).round() / 10.0,
            "p50_ms": ms(50.0), "p90_ms": ms(90.0), "p99_ms": ms(99.0), "max_ms": ms(100.0),
            "retries": c.retries, "reconnects": c.reconnects, "lost": c.lost, "duplicates": c.duplicates,
            "most_calls_on_one_connection": c.most_calls_on_one_connection,
        });
        println!("{v}");
    } else {
        println!(
            "grpc_load {} against {}: {} ({} pedestrians in the last frame), {} clients{} for {:.1} s",
            o.mode,
            o.addr,
            o.scene,
            peds,
            o.concurrency,
            if o.mode == "stream" { format!(" × depth {}", o.depth) } else { String::new() },
            o.duration
        );
        println!("  {} requests sent, {n} answers, {} errors, {rps:.1} requests/s", all.sent, all.errors);
        println!("  latency p50 {:.2} ms, p90 {:.2} ms, p99 {:.2} ms, max {:.2} ms", ms(50.0), ms(90.0), ms(99.0), ms(100.0));
        println!("  {} retries, {} reconnects, {} lost, {} duplicate answers", c.retries, c.reconnects, c.lost, c.duplicates);
    }
}
