//! Connections, for both listeners: our own accept loop in place of `axum::serve` / tonic's server, so that one
//! set of rules holds for REST and gRPC, with or without TLS.
//!
//! - At most `max_connections` at once; beyond that, new ones wait in the kernel's accept backlog.
//! - A connection must bring a request head within `header_timeout` of being accepted (TLS handshake included),
//!   and, over HTTP/1, within `header_timeout` of the first byte of every later head: sockets that send nothing,
//!   or headers a byte at a time, are closed.
//! - One with no request for `idle_timeout` is closed gracefully (HTTP/2: GOAWAY).
//! - One whose client stops reading (a write blocked for `send_timeout`) is closed.
//! - On drain, the listener closes once its accept queue is empty (`take_the_backlog`): a connection the kernel
//!   has completed may carry a request already, and closing the listener would reset it.
//! - On drain (the listener has closed): HTTP/2 connections get GOAWAY at once; HTTP/1 ones are closed after the
//!   answer in progress, or once idle for `DRAIN_IDLE_GRACE`, so that a request the client sent just before it saw
//!   the close is still answered (closing an idle HTTP/1 connection always races the client's next request).
//! - An HTTP/2 connection older than `http2_max_age` (±10%) gets GOAWAY, so that clients reconnect.
//! - A graceful close lingers: after our FIN, what the client still sends is read and dropped until it closes too
//!   (at most `LINGER`), so that the kernel never resets a connection whose last answer is still on its way.

use std::convert::Infallible;
use std::sync::Arc;
use std::time::Duration;

use axum::body::Body;
use axum::Router;
use hyper::body::Incoming;
use hyper_util::rt::{TokioExecutor, TokioIo, TokioTimer};
use hyper_util::server::conn::auto;
use metrics::{counter, gauge};
use tokio::io::{AsyncRead, AsyncWrite};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::{oneshot, watch, Semaphore};
use tower::ServiceExt;

use super::rules::{jittered, Activity, GuardedBody, RequestGuard, Verdict, Watched};
pub use super::rules::{ConnConfig, DRAIN_IDLE_GRACE};
use crate::metrics as m;

/// Serves `app` on `listener` until `close` resolves, then drains the connections (see the module comment) and
/// returns once all are closed.
pub async fn serve(listener: TcpListener, app: Router, config: ConnConfig, close: oneshot::Receiver<()>) -> anyhow::Result<()> {
    let mut builder = auto::Builder::new(TokioExecutor::new());
    builder
        .http1()
        // Our own header timeout below: hyper's would also close idle keep-alive connections.
        .header_read_timeout(None)
        .timer(TokioTimer::new())
        .http2()
        .timer(TokioTimer::new())
        .max_concurrent_streams(config.http2_max_concurrent_streams)
        .keep_alive_interval(config.http2_keepalive_interval)
        .keep_alive_timeout(config.http2_keepalive_timeout);
    if config.http2_only {
        builder = builder.http2_only();
    }
    let builder = Arc::new(builder);
    // Bound of everything a connection holds (its task, its `Activity`, hyper's buffers): `max_connections` of them.
    let slots = Arc::new(Semaphore::new(config.max_connections.max(1)));
    let (drain_tx, drain_rx) = watch::channel(false);
    let mut close = std::pin::pin!(close);
    let transport = config.transport;
    let spawn_connection = |tcp: TcpStream, slot: tokio::sync::OwnedSemaphorePermit| {
        let _ = tcp.set_nodelay(true);
        let (builder, app, config, drain) = (builder.clone(), app.clone(), config.clone(), drain_rx.clone());
        tokio::spawn(async move {
            gauge!(m::CONNECTIONS, "transport" => config.transport).increment(1.0);
            serve_connection(tcp, &builder, app, &config, drain).await;
            gauge!(m::CONNECTIONS, "transport" => config.transport).decrement(1.0);
            drop(slot);
        });
    };
    loop {
        let slot = tokio::select! {
            _ = &mut close => break,
            slot = slots.clone().acquire_owned() => slot.expect("the semaphore is never closed"),
        };
        let (tcp, _peer) = tokio::select! {
            _ = &mut close => break,
            accepted = listener.accept() => match accepted {
                Ok(a) => a,
                Err(e) => {
                    // Out of file descriptors, or a connection reset before accept: wait a little, keep serving.
                    tracing::warn!(transport, error = %e, "accept failed");
                    counter!(m::ACCEPT_ERRORS, "transport" => transport).increment(1);
                    tokio::time::sleep(Duration::from_millis(50)).await;
                    continue;
                }
            },
        };
        spawn_connection(tcp, slot);
    }
    // Before the backlog: a connection waiting for a slot gets one only once a connection in service has gone.
    let _ = drain_tx.send(true);
    take_the_backlog(listener, &slots, &spawn_connection, transport).await;
    // Every connection holds a slot: all are back once the last connection has closed.
    let _ = slots.acquire_many(config.max_connections.max(1) as u32).await;
    Ok(())
}

/// How long, once new SYNs are dropped, the handshakes already under way get to complete into the accept queue:
/// a round trip, with a wide margin for a loaded machine.
const HANDSHAKE_GRACE: Duration = Duration::from_millis(20);

/// Closing a listener resets the connections in its accept queue, which the kernel has completed and whose
/// clients may have sent a request: a balancer with a connection per call (nginx) sends it at once, and cannot
/// retry a call once sent. So every one is taken first, waiting for a free slot where all are in use.
///
/// Where the kernel lets this process filter its socket (root or CAP_NET_ADMIN on kernels that restrict classic
/// BPF), new SYNs are dropped meanwhile: the queue empties and stays empty, the handshakes under way complete into
/// it (their ACKs pass), and a client whose SYN was dropped retries it a second later, finds the listener closed
/// and goes elsewhere (a refusal, which clients and balancers retry). Elsewhere, such as a container with every
/// capability dropped, connections keep coming, so the listener closes in the same step as the kernel's answer
/// that its queue is empty: only a handshake caught in the microseconds between can still be reset.
async fn take_the_backlog(
    listener: TcpListener,
    slots: &Arc<Semaphore>,
    spawn_connection: &impl Fn(TcpStream, tokio::sync::OwnedSemaphorePermit),
    transport: &'static str,
) {
    let filtered = drop_new_syns(&listener);
    // The kernel's own answer: tokio's readiness can lag behind a connection that has just arrived.
    let Ok(listener) = listener.into_std() else { return };
    let mut last_arrival = tokio::time::Instant::now();
    let mut taken = 0u64;
    loop {
        let slot = slots.clone().acquire_owned().await.expect("the semaphore is never closed");
        match listener.accept() {
            Ok((tcp, _)) => {
                last_arrival = tokio::time::Instant::now();
                taken += 1;
                match tcp.set_nonblocking(true).and_then(|()| TcpStream::from_std(tcp)) {
                    Ok(tcp) => spawn_connection(tcp, slot),
                    Err(e) => tracing::warn!(transport, error = %e, "cannot serve a connection from the accept queue"),
                }
            }
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                if filtered && last_arrival.elapsed() < HANDSHAKE_GRACE {
                    drop(slot);
                    tokio::time::sleep(Duration::from_millis(1)).await;
                    continue;
                }
                break;
            }
            // A connection reset before it was taken, or out of file descriptors: the drain timeout bounds this.
            Err(_) => {
                drop(slot);
                tokio::time::sleep(Duration::from_millis(1)).await;
            }
        }
    }
    drop(listener);
    tracing::info!(transport, taken, new_syns_dropped = filtered, "listener closed");
}

/// A classic BPF program on the listening socket that drops SYNs opening a connection (SYN without ACK) and lets
/// every other packet through. A socket filter sees a TCP segment from its TCP header, whose byte 13 holds the
/// flags. The connections already in the queue are sockets of their own, unaffected. False where the kernel
/// refuses it.
fn drop_new_syns(listener: &TcpListener) -> bool {
    use std::os::fd::AsRawFd;
    const SYN: u32 = 0x02;
    const ACK: u32 = 0x10;
    let op = |code: u32| code as u16;
    let mut program = [
        libc::sock_filter { code: op(libc::BPF_LD | libc::BPF_B | libc::BPF_ABS), jt: 0, jf: 0, k: 13 },
        libc::sock_filter { code: op(libc::BPF_ALU | libc::BPF_AND | libc::BPF_K), jt: 0, jf: 0, k: SYN | ACK },
        libc::sock_filter { code: op(libc::BPF_JMP | libc::BPF_JEQ | libc::BPF_K), jt: 0, jf: 1, k: SYN },
        libc::sock_filter { code: op(libc::BPF_RET | libc::BPF_K), jt: 0, jf: 0, k: 0 },
        libc::sock_filter { code: op(libc::BPF_RET | libc::BPF_K), jt: 0, jf: 0, k: u32::MAX },
    ];
    let fprog = libc::sock_fprog { len: program.len() as u16, filter: program.as_mut_ptr() };
    // SAFETY: the program outlives the call, which copies it into the kernel.
    let rc = unsafe {
        libc::setsockopt(
            listener.as_raw_fd(),
            libc::SOL_SOCKET,
            libc::SO_ATTACH_FILTER,
            &fprog as *const libc::sock_fprog as *const libc::c_void,
            std::mem::size_of::<libc::sock_fprog>() as libc::socklen_t,
        )
    };
    if rc != 0 {
        tracing::debug!(error = %std::io::Error::last_os_error(), "cannot filter the listener: it closes when its accept queue is empty");
    }
    rc == 0
}

async fn serve_connection(tcp: TcpStream, builder: &auto::Builder<TokioExecutor>, app: Router, config: &ConnConfig, drain: watch::Receiver<bool>) {
    let activity = Arc::new(Activity::new(config.http2_max_age.map(jittered)));
    match &config.tls {
        None => run(Watched::new(tcp, activity.clone()), builder, app, config, activity, drain).await,
        Some(acceptor) => match tokio::time::timeout(config.header_timeout, acceptor.accept(tcp)).await {
            Ok(Ok(tls)) => {
                if tls.get_ref().1.alpn_protocol() == Some(b"h2") {
                    activity.speaks_http2();
                }
                run(Watched::new(tls, activity.clone()), builder, app, config, activity, drain).await
            }
            Ok(Err(e)) => {
                tracing::debug!(transport = config.transport, error = %e, "TLS handshake failed");
                counter!(m::CONNECTIONS_CLOSED, "transport" => config.transport, "reason" => "tls_handshake").increment(1);
            }
            Err(_) => counter!(m::CONNECTIONS_CLOSED, "transport" => config.transport, "reason" => "header_timeout").increment(1),
        },
    }
}

async fn run<I>(
    io: Watched<I>,
    builder: &auto::Builder<TokioExecutor>,
    app: Router,
    config: &ConnConfig,
    activity: Arc<Activity>,
    mut drain: watch::Receiver<bool>,
) where
    I: AsyncRead + AsyncWrite + Unpin + Send + 'static,
{
    let service_activity = activity.clone();
    let service = hyper::service::service_fn(move |req: hyper::Request<Incoming>| {
        let guard = RequestGuard::new(service_activity.clone());
        let app = app.clone();
        async move {
            let resp = app.oneshot(req.map(Body::new)).await.unwrap_or_else(|e: Infallible| match e {});
            Ok::<_, Infallible>(resp.map(|body| Body::new(GuardedBody { inner: body, _guard: guard })))
        }
    });
    let conn = builder.serve_connection_with_upgrades(TokioIo::new(io), service);
    let mut conn = std::pin::pin!(conn);
    let mut shutting_down = false;
    let mut draining = *drain.borrow();
    loop {
        let verdict = activity.verdict(config, draining);
        let wake_at = match verdict {
            Verdict::Close(reason) => {
                counter!(m::CONNECTIONS_CLOSED, "transport" => config.transport, "reason" => reason).increment(1);
                tracing::debug!(transport = config.transport, reason, "closing the connection");
                return;
            }
            Verdict::Shutdown(reason) => {
                if !shutting_down {
                    counter!(m::CONNECTIONS_CLOSED, "transport" => config.transport, "reason" => reason).increment(1);
                    conn.as_mut().graceful_shutdown();
                    shutting_down = true;
                }
                // A client that neither finishes nor reads is still bounded by the send timeout.
                activity.next_check(config, draining)
            }
            Verdict::Wait(at) => at,
        };
        tokio::select! {
            done = conn.as_mut() => {
                if let Err(e) = done {
                    tracing::debug!(transport = config.transport, error = %e, "connection ended with an error");
                }
                return;
            }
            () = tokio::time::sleep_until(wake_at) => {}
            () = activity.changed.notified() => {}
            changed = drain.changed(), if !draining => draining = changed.is_err() || *drain.borrow(),
        }
    }
}

/// Raises this process's open-file limit to its hard limit (as Go's runtime does): every connection is a file,
/// and a soft limit of 1024 would otherwise end accepting long before `--max-connections`. Returns the limit.
pub fn raise_file_limit() -> u64 {
    // SAFETY: getrlimit/setrlimit only read and write the struct passed.
    unsafe {
        let mut lim = libc::rlimit { rlim_cur: 0, rlim_max: 0 };
        if libc::getrlimit(libc::RLIMIT_NOFILE, &mut lim) != 0 {
            return 1024;
        }
        if lim.rlim_cur < lim.rlim_max {
            let raised = libc::rlimit { rlim_cur: lim.rlim_max, rlim_max: lim.rlim_max };
            if libc::setrlimit(libc::RLIMIT_NOFILE, &raised) == 0 {
                return lim.rlim_max;
            }
        }
        lim.rlim_cur
    }
}

/// A TLS acceptor from PEM files (a certificate chain, leaf first, and its private key), offering `alpn`.
pub fn tls_acceptor(cert: &std::path::Path, key: &std::path::Path, alpn: &[&[u8]]) -> anyhow::Result<tokio_rustls::TlsAcceptor> {
    use anyhow::Context;
    use rustls::pki_types::pem::PemObject;
    use rustls::pki_types::{CertificateDer, PrivateKeyDer};
    let chain = CertificateDer::pem_file_iter(cert)
        .and_then(|certs| certs.collect::<Result<Vec<_>, _>>())
        .with_context(|| format!("cannot read the certificate chain {}", cert.display()))?;
    anyhow::ensure!(!chain.is_empty(), "{} holds no PEM certificate", cert.display());
    let key = PrivateKeyDer::from_pem_file(key).with_context(|| format!("cannot read the private key {}", key.display()))?;
    // ring, not aws-lc-rs: it builds with a C compiler alone (aws-lc-rs needs cmake), at the cost of the
    // post-quantum key exchange that rustls deprecates it for.
    #[allow(deprecated)]
    let provider = rustls::crypto::ring::default_provider();
    let mut config = rustls::ServerConfig::builder_with_provider(Arc::new(provider))
        .with_safe_default_protocol_versions()?
        .with_no_client_auth()
        .with_single_cert(chain, key)
        .context("the certificate and the private key do not make a TLS configuration")?;
    config.alpn_protocols = alpn.iter().map(|p| p.to_vec()).collect();
    Ok(tokio_rustls::TlsAcceptor::from(Arc::new(config)))
}
