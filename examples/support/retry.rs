//! What the Rust gRPC examples share to survive the loss of a server replica (behind a load balancer, or a server
//! restarted on the same port): which failures are worth a retry, a fresh connection with a short backoff, and the
//! counters the examples report. Included with `#[path]` (cargo does not build examples/support/ as an example).
//!
//! A resent request must get the same answer as the first try, so every request the examples send carries an
//! explicit seed: the server's forecast is a function of the scene, model, seed and num_samples.

use std::future::Future;
use std::time::{Duration, Instant};

use pedcast::grpc::pb::predictor_client::PredictorClient;
use tonic::transport::{Channel, Endpoint};
use tonic::{Code, Status};

pub type Client = PredictorClient<Channel>;

/// The first wait before a reconnect, doubled after each failed try up to `MAX_BACKOFF`.
const FIRST_BACKOFF: Duration = Duration::from_millis(50);
const MAX_BACKOFF: Duration = Duration::from_secs(1);

/// What a client went through to get its answers.
#[derive(Clone, Copy, Debug, Default)]
pub struct Counts {
    /// Requests sent again after a failure (each resend counts, so a request resent twice counts 2).
    pub retries: u64,
    /// Fresh connections opened after a failure.
    pub reconnects: u64,
    /// Requests given up on: their retry deadline passed without an answer.
    pub lost: u64,
    /// Answers for a request that had already been answered (ignored; streams only).
    pub duplicates: u64,
    /// The most unary calls one connection carried (a balancer's keep-alive limit shows as a GOAWAY near one).
    pub most_calls_on_one_connection: u64,
}

impl Counts {
    pub fn add(&mut self, other: Counts) {
        self.retries += other.retries;
        self.reconnects += other.reconnects;
        self.lost += other.lost;
        self.duplicates += other.duplicates;
        self.most_calls_on_one_connection = self.most_calls_on_one_connection.max(other.most_calls_on_one_connection);
    }
}

/// Whether a failed call may be retried on a fresh connection. UNAVAILABLE is the server (or the load balancer)
/// saying so: models still loading, draining, no replica. A status that carries a source error was made here, by
/// the client's own transport (connection refused or reset, h2 GOAWAY or RST_STREAM, a keep-alive timeout), not
/// sent by a server: the request may never have reached one. Every other status is the server's answer
/// (INVALID_ARGUMENT, NOT_FOUND, RESOURCE_EXHAUSTED, ...) and is final.
pub fn retryable(status: &Status) -> bool {
    status.code() == Code::Unavailable || std::error::Error::source(status).is_some()
}

/// Doubling waits between reconnect tries: 50 ms, 100 ms, ... 1 s, 1 s, ...
pub struct Backoff {
    next: Duration,
}

impl Default for Backoff {
    fn default() -> Self {
        Backoff { next: FIRST_BACKOFF }
    }
}

impl Backoff {
    /// Sleeps the next wait, cut short at `give_up`; false when `give_up` has passed.
    pub async fn wait(&mut self, give_up: Instant) -> bool {
        let now = Instant::now();
        if now >= give_up {
            return false;
        }
        tokio::time::sleep(self.next.min(give_up - now)).await;
        self.next = (self.next * 2).min(MAX_BACKOFF);
        Instant::now() < give_up
    }
}

/// One new HTTP/2 connection. The keep-alive pings end a connection whose peer vanished without a reset (a
/// replica gone behind a load balancer that keeps the TCP connection), so that a call on it fails and is retried
/// instead of waiting forever.
pub async fn connect(addr: &str) -> Result<Client, tonic::transport::Error> {
    let channel = Endpoint::from_shared(addr.to_string())?
        .connect_timeout(Duration::from_secs(1))
        .http2_keep_alive_interval(Duration::from_secs(10))
        .keep_alive_timeout(Duration::from_secs(5))
        .connect()
        .await?;
    Ok(PredictorClient::new(channel).max_decoding_message_size(256 << 20).max_encoding_message_size(256 << 20))
}

/// Why a call has no answer.
#[derive(Debug)]
pub enum Failure {
    /// The server's final answer: not retried.
    Refused(Status),
    /// Retried until its deadline without an answer.
    Lost(Status),
}

/// A client with the address it reconnects to and what its retries cost.
pub struct Conn {
    pub addr: String,
    pub client: Client,
    /// How long a request is retried, from its first send, before it is lost.
    pub retry_for: Duration,
    pub counts: Counts,
    /// Unary calls sent on the current connection.
    calls_on_connection: u64,
}

impl Conn {
    /// The first connection: not retried, so that a wrong address fails at once.
    pub async fn open(addr: &str, retry_for: Duration) -> Result<Conn, String> {
        let client = connect(addr).await.map_err(|e| format!("cannot connect to {addr}: {e}"))?;
        Ok(Conn { addr: addr.to_string(), client, retry_for, counts: Counts::default(), calls_on_connection: 0 })
    }

    /// Replaces the connection after a failure: waits the backoff, then tries a new connection, until one opens
    /// (true) or `give_up` passes (false). The old connection is dropped: a broken one would fail again.
    pub async fn reconnect(&mut self, backoff: &mut Backoff, give_up: Instant) -> bool {
        while backoff.wait(give_up).await {
            if let Ok(client) = connect(&self.addr).await {
                self.client = client;
                self.counts.reconnects += 1;
                self.calls_on_connection = 0;
                return true;
            }
        }
        false
    }

    /// A unary call, sent again on a fresh connection after each retryable failure until it is answered or
    /// `retry_for` has passed since the first try. `call` gets a clone of the client (a cheap handle).
    pub async fn call<T, F, Fut>(&mut self, mut call: F) -> Result<T, Failure>
    where
        F: FnMut(Client) -> Fut,
        Fut: Future<Output = Result<tonic::Response<T>, Status>>,
    {
        let give_up = Instant::now() + self.retry_for;
        let mut backoff = Backoff::default();
        loop {
            self.calls_on_connection += 1;
            self.counts.most_calls_on_one_connection = self.counts.most_calls_on_one_connection.max(self.calls_on_connection);
            let status = match call(self.client.clone()).await {
                Ok(answer) => return Ok(answer.into_inner()),
                Err(status) if !retryable(&status) => return Err(Failure::Refused(status)),
                Err(status) => status,
            };
            if !self.reconnect(&mut backoff, give_up).await {
                self.counts.lost += 1;
                return Err(Failure::Lost(status));
            }
            self.counts.retries += 1;
        }
    }
}
