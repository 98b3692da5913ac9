//! Connections, for both listeners: our own accept loop in place of `axum::serve` / tonic's server, so that one
//! set of rules holds for REST and gRPC, with or without TLS.
//!
//! - At most `max_connections` at once; beyond that, new ones wait in the kernel's accept backlog.
//! - A connection must bring a request head within `header_timeout` of being accepted (TLS handshake included),
//!   and, over HTTP/1, within `header_timeout` of the first byte of every later head: sockets that send nothing,
//!   or headers a byte at a time, are closed.
//! - One with no request for `idle_timeout` is closed gracefully (HTTP/2: GOAWAY).
//! - One whose client stops reading (a write blocked for `send_timeout`) is closed.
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
    take_the_backlog(listener, &slots, &spawn_connection).await;
    let _ = drain_tx.send(true);
    // Every connection holds a slot: all are back once the last connection has closed.
    let _ = slots.acquire_many(config.max_connections.max(1) as u32).await;
    Ok(())
}

/// Closing a listener resets the connections in its accept backlog, which the kernel has already completed and
/// whose clients may have sent a request: take them first. Meanwhile a socket filter drops new SYNs, so that the
/// backlog can be emptied; a client whose SYN was dropped retries it a second later and finds the listener closed
/// (a refusal, which clients handle, not a request sent and lost).
async fn take_the_backlog(listener: TcpListener, slots: &Arc<Semaphore>, spawn_connection: &impl Fn(TcpStream, tokio::sync::OwnedSemaphorePermit)) {
    drop_new_connections(&listener);
    let mut quiet = 0;
    while quiet < 3 {
        let Ok(slot) = slots.clone().try_acquire_owned() else { break };
        match futures_util::FutureExt::now_or_never(listener.accept()) {
            Some(Ok((tcp, _))) => {
                quiet = 0;
                spawn_connection(tcp, slot);
            }
            Some(Err(_)) | None => {
                quiet += 1;
                tokio::time::sleep(Duration::from_millis(5)).await;
            }
        }
    }
}

/// A classic BPF program that drops every packet, on the listening socket: SYNs stop reaching it, while the
/// connections already in its backlog, which are sockets of their own, are not affected.
fn drop_new_connections(listener: &TcpListener) {
    use std::os::fd::AsRawFd;
    let mut drop_all = [libc::sock_filter { code: (libc::BPF_RET | libc::BPF_K) as u16, jt: 0, jf: 0, k: 0 }];
    let program = libc::sock_fprog { len: 1, filter: drop_all.as_mut_ptr() };
    // SAFETY: the program outlives the call, which copies it into the kernel.
    let rc = unsafe {
        libc::setsockopt(
            listener.as_raw_fd(),
            libc::SOL_SOCKET,
            libc::SO_ATTACH_FILTER,
            &program as *const libc::sock_fprog as *const libc::c_void,
            std::mem::size_of::<libc::sock_fprog>() as libc::socklen_t,
        )
    };
    if rc != 0 {
        tracing::debug!(error = %std::io::Error::last_os_error(), "cannot filter the listener; closing it may reset connections in its backlog");
    }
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
