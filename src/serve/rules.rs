//! The rules of a listener's connections (`ConnConfig`), and what holds each connection to them: what is known of
//! it (`Activity`: requests in service, idle time, a head on its way, a blocked write, its age), its socket watched
//! as it reads and writes (`Watched`, which also lingers on a graceful close), and its requests guarded until their
//! answers are written (`RequestGuard`, `GuardedBody`). `conn` accepts and serves connections under them.

use std::pin::Pin;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::Arc;
use std::task::{Context, Poll};
use std::time::Duration;

use axum::body::Body;
use bytes::Bytes;
use http_body::Frame;
use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};
use tokio::sync::Notify;
use tokio::time::Instant;

/// The rules of one listener.
#[derive(Clone)]
pub struct ConnConfig {
    /// "http" or "grpc", for logs and metrics.
    pub transport: &'static str,
    pub max_connections: usize,
    pub header_timeout: Duration,
    pub idle_timeout: Duration,
    pub send_timeout: Duration,
    /// HTTP/2 only (gRPC), else HTTP/1.1 and HTTP/2 (by prior knowledge or ALPN).
    pub http2_only: bool,
    pub http2_max_concurrent_streams: u32,
    /// HTTP/2 PING every this long on a connection, closed when unanswered within `http2_keepalive_timeout`.
    pub http2_keepalive_interval: Option<Duration>,
    pub http2_keepalive_timeout: Duration,
    /// An HTTP/2 connection older than this (±10%) gets GOAWAY, so that clients reconnect through the balancer.
    pub http2_max_age: Option<Duration>,
    pub tls: Option<tokio_rustls::TlsAcceptor>,
}

impl ConnConfig {
    pub const DEFAULT_MAX_CONNECTIONS: usize = 4096;
    pub const DEFAULT_HEADER_TIMEOUT: Duration = Duration::from_secs(10);
    /// Longer than the usual load balancer's idle timeout (60 s on AWS ALB, 50 s by default in HAProxy's examples),
    /// so that a balancer never reuses a connection that pedcast has just closed.
    pub const DEFAULT_IDLE_TIMEOUT: Duration = Duration::from_secs(75);
    pub const DEFAULT_SEND_TIMEOUT: Duration = Duration::from_secs(30);
    pub const DEFAULT_HTTP2_MAX_CONCURRENT_STREAMS: u32 = 64;
    pub const DEFAULT_HTTP2_KEEPALIVE_INTERVAL: Duration = Duration::from_secs(30);
    pub const DEFAULT_HTTP2_KEEPALIVE_TIMEOUT: Duration = Duration::from_secs(20);
}

/// `age` ±10%, so that connections opened together (a client fleet restarted at once) do not all go at once.
pub(super) fn jittered(age: Duration) -> Duration {
    age.mul_f64(0.9 + 0.2 * rand::random::<f64>())
}

/// How long an idle HTTP/1 connection stays open once the listener has closed.
pub const DRAIN_IDLE_GRACE: Duration = Duration::from_secs(1);

/// What is known of a connection, updated by its socket (`Watched`) and its requests (`RequestGuard`).
pub(super) struct Activity {
    epoch: Instant,
    /// Requests being served (their answer not yet fully written).
    active: AtomicUsize,
    /// When the connection last became idle, in ms since `epoch`.
    idle_since: AtomicU64,
    /// When a request head began to arrive and has not yet become a request, in ms since `epoch`; NONE if not.
    head_since: AtomicU64,
    /// When a write started waiting for the client to read, in ms since `epoch`; NONE if none is waiting.
    write_blocked_since: AtomicU64,
    /// The connection speaks HTTP/2: its bytes between requests are pings and settings, not a request head.
    http2: AtomicBool,
    /// When an HTTP/2 connection is asked to go (`ConnConfig::http2_max_age`), since `epoch`.
    max_age: Option<Duration>,
    first_read: AtomicBool,
    pub(super) changed: Notify,
}

pub(super) const NONE: u64 = u64::MAX;

pub(super) enum Verdict {
    /// Close the socket now.
    Close(&'static str),
    /// Ask the connection to close after the request in progress (HTTP/2: GOAWAY).
    Shutdown(&'static str),
    /// Nothing to do before then.
    Wait(Instant),
}

impl Activity {
    pub(super) fn new(max_age: Option<Duration>) -> Self {
        Activity {
            max_age,
            epoch: Instant::now(),
            active: AtomicUsize::new(0),
            idle_since: AtomicU64::new(0),
            // A fresh connection owes its first request head from the start.
            head_since: AtomicU64::new(0),
            write_blocked_since: AtomicU64::new(NONE),
            http2: AtomicBool::new(false),
            first_read: AtomicBool::new(true),
            changed: Notify::new(),
        }
    }

    pub(super) fn now_ms(&self) -> u64 {
        self.epoch.elapsed().as_millis() as u64
    }

    pub(super) fn at(&self, ms: u64, plus: Duration) -> Instant {
        self.epoch + Duration::from_millis(ms) + plus
    }

    pub(super) fn verdict(&self, config: &ConnConfig, draining: bool) -> Verdict {
        let now = Instant::now();
        let blocked = self.write_blocked_since.load(Ordering::Acquire);
        if blocked != NONE && now >= self.at(blocked, config.send_timeout) {
            return Verdict::Close("send_timeout");
        }
        let head = self.head_since.load(Ordering::Acquire);
        if head != NONE && now >= self.at(head, config.header_timeout) {
            return Verdict::Close("header_timeout");
        }
        let active = self.active.load(Ordering::Acquire) > 0;
        // A head on its way is bounded by the header timeout, not the idle one.
        let idle = !active && head == NONE;
        // Draining HTTP/1 is shut down only with a request in service: hyper then finishes its answer and closes.
        // Without one, hyper would close at once, resetting a request the client has just sent.
        if draining && (self.http2.load(Ordering::Relaxed) || active) {
            return Verdict::Shutdown("drain");
        }
        if self.http2_age_limit().is_some_and(|age| now >= age) {
            return Verdict::Shutdown("max_age");
        }
        let silent = self.first_read.load(Ordering::Relaxed);
        if draining && silent && now >= self.at(0, DRAIN_IDLE_GRACE) {
            return Verdict::Shutdown("drain");
        }
        if idle {
            let since = self.idle_since.load(Ordering::Acquire);
            if draining && now >= self.at(since, DRAIN_IDLE_GRACE.min(config.idle_timeout)) {
                return Verdict::Shutdown("drain");
            }
            if now >= self.at(since, config.idle_timeout) {
                return Verdict::Shutdown("idle_timeout");
            }
        }
        Verdict::Wait(self.next_check(config, draining))
    }

    /// The earliest time at which `verdict` could change without a notification.
    pub(super) fn next_check(&self, config: &ConnConfig, draining: bool) -> Instant {
        let far = Instant::now() + Duration::from_secs(3600);
        let mut at = far;
        let blocked = self.write_blocked_since.load(Ordering::Acquire);
        if blocked != NONE {
            at = at.min(self.at(blocked, config.send_timeout));
        }
        let head = self.head_since.load(Ordering::Acquire);
        if head != NONE {
            at = at.min(self.at(head, config.header_timeout));
        }
        if draining && self.first_read.load(Ordering::Relaxed) {
            at = at.min(self.at(0, DRAIN_IDLE_GRACE));
        }
        // Once past, the GOAWAY has been sent: nothing more to wake for.
        if let Some(age) = self.http2_age_limit().filter(|age| *age > Instant::now()) {
            at = at.min(age);
        }
        if self.active.load(Ordering::Acquire) == 0 && head == NONE {
            let since = self.idle_since.load(Ordering::Acquire);
            let idle_for = if draining { DRAIN_IDLE_GRACE.min(config.idle_timeout) } else { config.idle_timeout };
            at = at.min(self.at(since, idle_for));
        }
        at
    }

    pub(super) fn on_read(&self, bytes: &[u8]) {
        if self.first_read.swap(false, Ordering::Relaxed) && bytes.starts_with(b"PRI * HTTP/2.0") {
            self.speaks_http2();
        }
        // Over HTTP/1 a byte on an idle connection starts the next request head.
        if !self.http2.load(Ordering::Relaxed) && self.active.load(Ordering::Acquire) == 0 {
            let now = self.now_ms();
            if self.head_since.compare_exchange(NONE, now, Ordering::AcqRel, Ordering::Acquire).is_ok() {
                self.changed.notify_one();
            }
        }
    }

    /// When this connection is too old, if it speaks HTTP/2 and there is an age limit. HTTP/1 has no need: its
    /// clients and balancers open connections per request in flight, and closing an idle one races the next request.
    pub(super) fn http2_age_limit(&self) -> Option<Instant> {
        self.max_age.filter(|_| self.http2.load(Ordering::Relaxed)).map(|age| self.epoch + age)
    }

    /// HTTP/2 clients may open a connection well before their first call (gRPC channels do): once the preface
    /// has arrived, only the idle timeout applies between requests.
    pub(super) fn speaks_http2(&self) {
        self.http2.store(true, Ordering::Relaxed);
        self.head_since.store(NONE, Ordering::Release);
    }

    pub(super) fn on_write(&self, blocked: bool) {
        let since = self.write_blocked_since.load(Ordering::Acquire);
        if blocked && since == NONE {
            self.write_blocked_since.store(self.now_ms(), Ordering::Release);
            self.changed.notify_one();
        } else if !blocked && since != NONE {
            self.write_blocked_since.store(NONE, Ordering::Release);
        }
    }
}

/// A request in service on its connection, from its head to the end of its answer.
pub(super) struct RequestGuard(Arc<Activity>);

impl RequestGuard {
    pub(super) fn new(activity: Arc<Activity>) -> Self {
        activity.active.fetch_add(1, Ordering::AcqRel);
        activity.head_since.store(NONE, Ordering::Release);
        RequestGuard(activity)
    }
}

impl Drop for RequestGuard {
    fn drop(&mut self) {
        let a = &self.0;
        a.idle_since.store(a.now_ms(), Ordering::Release);
        if a.active.fetch_sub(1, Ordering::AcqRel) == 1 {
            a.changed.notify_one();
        }
    }
}

/// An answer's body, holding its request's guard until it has been written (or dropped).
pub(super) struct GuardedBody {
    pub(super) inner: Body,
    pub(super) _guard: RequestGuard,
}

impl http_body::Body for GuardedBody {
    type Data = Bytes;
    type Error = axum::Error;

    fn poll_frame(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<Option<Result<Frame<Bytes>, axum::Error>>> {
        Pin::new(&mut self.inner).poll_frame(cx)
    }

    fn is_end_stream(&self) -> bool {
        self.inner.is_end_stream()
    }

    fn size_hint(&self) -> http_body::SizeHint {
        self.inner.size_hint()
    }
}

/// A socket that reports what it reads and whether its writes are blocked.
pub(super) struct Watched<I> {
    io: I,
    activity: Arc<Activity>,
    /// Set once our side is shut down: until then, see `poll_shutdown`.
    linger: Option<Pin<Box<tokio::time::Sleep>>>,
}

/// How long a closing connection keeps reading (and dropping) what its client still sends.
pub(super) const LINGER: Duration = Duration::from_secs(2);

impl<I> Watched<I> {
    pub(super) fn new(io: I, activity: Arc<Activity>) -> Self {
        Watched { io, activity, linger: None }
    }
}

impl<I: AsyncRead + Unpin> AsyncRead for Watched<I> {
    fn poll_read(mut self: Pin<&mut Self>, cx: &mut Context<'_>, buf: &mut ReadBuf<'_>) -> Poll<std::io::Result<()>> {
        let before = buf.filled().len();
        let this = &mut *self;
        let polled = Pin::new(&mut this.io).poll_read(cx, buf);
        if polled.is_ready() && buf.filled().len() > before {
            this.activity.on_read(&buf.filled()[before..]);
        }
        polled
    }
}

impl<I: AsyncRead + AsyncWrite + Unpin> AsyncWrite for Watched<I> {
    fn poll_write(mut self: Pin<&mut Self>, cx: &mut Context<'_>, buf: &[u8]) -> Poll<std::io::Result<usize>> {
        let polled = Pin::new(&mut self.io).poll_write(cx, buf);
        self.activity.on_write(polled.is_pending());
        polled
    }

    fn poll_write_vectored(mut self: Pin<&mut Self>, cx: &mut Context<'_>, bufs: &[std::io::IoSlice<'_>]) -> Poll<std::io::Result<usize>> {
        let polled = Pin::new(&mut self.io).poll_write_vectored(cx, bufs);
        self.activity.on_write(polled.is_pending());
        polled
    }

    fn is_write_vectored(&self) -> bool {
        self.io.is_write_vectored()
    }

    fn poll_flush(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<std::io::Result<()>> {
        let polled = Pin::new(&mut self.io).poll_flush(cx);
        self.activity.on_write(polled.is_pending());
        polled
    }

    /// A lingering close: our FIN goes after the answers still queued, then we read and drop what the client sends
    /// until it closes too (or `LINGER` passes). Closing a socket with unread bytes in it (a client's last HTTP/2
    /// WINDOW_UPDATE or PING) makes the kernel send RST and drop the answers not yet sent: a client reading slowly
    /// would lose the end of its last answer, during a drain above all.
    fn poll_shutdown(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<std::io::Result<()>> {
        let this = &mut *self;
        if this.linger.is_none() {
            std::task::ready!(Pin::new(&mut this.io).poll_shutdown(cx))?;
            this.linger = Some(Box::pin(tokio::time::sleep(LINGER)));
        }
        let mut scratch = [0u8; 4096];
        loop {
            if this.linger.as_mut().is_some_and(|t| std::future::Future::poll(t.as_mut(), cx).is_ready()) {
                return Poll::Ready(Ok(()));
            }
            let mut buf = ReadBuf::new(&mut scratch);
            match Pin::new(&mut this.io).poll_read(cx, &mut buf) {
                Poll::Ready(Ok(())) if buf.filled().is_empty() => return Poll::Ready(Ok(())),
                Poll::Ready(Ok(())) => continue,
                // The client has gone: nothing left to protect.
                Poll::Ready(Err(_)) => return Poll::Ready(Ok(())),
                Poll::Pending => return Poll::Pending,
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config(max_age: Option<Duration>) -> ConnConfig {
        ConnConfig {
            transport: "grpc",
            max_connections: 1,
            header_timeout: Duration::from_secs(3600),
            idle_timeout: Duration::from_secs(3600),
            send_timeout: Duration::from_secs(3600),
            http2_only: true,
            http2_max_concurrent_streams: 1,
            http2_keepalive_interval: None,
            http2_keepalive_timeout: Duration::from_secs(1),
            http2_max_age: max_age,
            tls: None,
        }
    }

    #[tokio::test(start_paused = true)]
    async fn an_http2_connection_past_its_age_is_asked_to_go_and_an_http1_one_is_not() {
        let age = Duration::from_secs(60);
        let (http2, http1) = (Activity::new(Some(age)), Activity::new(Some(age)));
        http2.on_read(b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n");
        http1.on_read(b"GET / HTTP/1.1\r\n");
        let cfg = config(Some(age));
        assert!(matches!(http2.verdict(&cfg, false), Verdict::Wait(at) if at == http2.epoch + age));
        tokio::time::advance(age + Duration::from_millis(1)).await;
        assert!(matches!(http2.verdict(&cfg, false), Verdict::Shutdown("max_age")));
        // once asked, nothing more to wake for: no busy loop until the calls in progress finish
        assert!(http2.next_check(&cfg, false) > Instant::now() + Duration::from_secs(60));
        assert!(matches!(http1.verdict(&cfg, false), Verdict::Wait(_)));
    }

    /// The client's last bytes sit unread in our socket while our answer is still queued behind a slow reader:
    /// a plain close would reset the connection and drop the rest of the answer. The lingering close delivers it.
    #[tokio::test]
    async fn a_lingering_close_delivers_the_whole_answer_to_a_slow_reader_that_sent_more() {
        use tokio::io::{AsyncReadExt, AsyncWriteExt};
        // Small buffers, so that the answer fits only partly into the client's socket and the rest waits in ours.
        let listen = tokio::net::TcpSocket::new_v4().unwrap();
        listen.set_send_buffer_size(256 << 10).unwrap();
        listen.bind("127.0.0.1:0".parse().unwrap()).unwrap();
        let listener = listen.listen(8).unwrap();
        let dial = tokio::net::TcpSocket::new_v4().unwrap();
        dial.set_recv_buffer_size(32 << 10).unwrap();
        let mut client = dial.connect(listener.local_addr().unwrap()).await.unwrap();
        let (server, _) = listener.accept().await.unwrap();
        client.write_all(b"late WINDOW_UPDATE").await.unwrap();
        let answer = vec![7u8; 200 << 10];
        let sent = answer.len();
        let serving = tokio::spawn(async move {
            let mut io = Watched::new(server, Arc::new(Activity::new(None)));
            io.write_all(&answer).await.unwrap();
            io.shutdown().await.unwrap();
        });
        // The client reads only once the server has written everything and closed its side.
        tokio::time::sleep(Duration::from_millis(300)).await;
        let mut got = Vec::new();
        let read = client.read_to_end(&mut got).await;
        assert!(read.is_ok() && got.len() == sent, "read {} of {sent} bytes, then {read:?}", got.len());
        drop(client);
        serving.await.unwrap();
    }

    #[test]
    fn ages_are_spread_by_ten_percent() {
        let ages: Vec<Duration> = (0..200).map(|_| jittered(Duration::from_secs(100))).collect();
        assert!(ages.iter().all(|a| (90.0..=110.0).contains(&a.as_secs_f64())));
        let spread = ages.iter().max().unwrap().as_secs_f64() - ages.iter().min().unwrap().as_secs_f64();
        assert!(spread > 10.0, "{spread}");
    }
}
