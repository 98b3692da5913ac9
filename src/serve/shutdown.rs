//! One shutdown for the whole process. SIGTERM or SIGINT fans out to both transports, and each drains by the
//! same sequence: announce it (REST `/readyz` 503, gRPC health NOT_SERVING), keep serving for the drain delay so
//! that load balancers notice, close the listener, then give the requests in flight up to the drain timeout.

use std::future::Future;
use std::time::Duration;

use tokio::sync::{oneshot, watch};

/// Resolves, in every clone, once the process is told to stop.
#[derive(Clone)]
pub struct Shutdown {
    stop: watch::Receiver<bool>,
}

impl Shutdown {
    /// A shutdown on SIGTERM or SIGINT from now on: the handlers are in place when this returns (a signal
    /// right after, e.g. once the "ports reserved" line is logged, is a shutdown, not the default action's kill).
    pub fn on_signals() -> Shutdown {
        let (trigger, shutdown) = Shutdown::manual();
        let signals = signals();
        tokio::spawn(async move {
            signals.await;
            trigger.stop();
        });
        shutdown
    }

    /// A shutdown triggered by hand (embedders, tests).
    pub fn manual() -> (Trigger, Shutdown) {
        let (tx, rx) = watch::channel(false);
        (Trigger(tx), Shutdown { stop: rx })
    }

    pub async fn wait(&self) {
        let mut rx = self.stop.clone();
        // A dropped trigger never fires: wait forever rather than stop.
        if rx.wait_for(|stop| *stop).await.is_err() {
            std::future::pending::<()>().await;
        }
    }
}

pub struct Trigger(watch::Sender<bool>);

impl Trigger {
    pub fn stop(&self) {
        let _ = self.0.send(true);
    }
}

/// How a transport stops: `delay` of serving on after the announcement, then at most `timeout` for what is in
/// flight once the listener has closed.
#[derive(Debug, Clone, Copy)]
pub struct Drain {
    pub delay: Duration,
    pub timeout: Duration,
}

/// Runs a server until `shutdown`, then drains it. `serve` gets the future on which the server must stop
/// accepting and finish its connections; `announce` tells clients and load balancers that it is going away.
pub async fn serve_and_drain<S, A>(
    transport: &'static str,
    serve: impl FnOnce(oneshot::Receiver<()>) -> S,
    shutdown: Shutdown,
    announce: A,
    drain: Drain,
) -> anyhow::Result<()>
where
    S: Future<Output = anyhow::Result<()>> + Send + 'static,
    A: Future<Output = ()>,
{
    let (close_tx, close_rx) = oneshot::channel::<()>();
    let mut server = tokio::spawn(serve(close_rx));
    let failed = |e: tokio::task::JoinError| anyhow::anyhow!("the {transport} server task failed: {e}");
    tokio::select! {
        // A server that ends on its own, before any shutdown, ends the process with its result.
        joined = &mut server => return joined.map_err(failed)?,
        () = shutdown.wait() => {}
    }
    announce.await;
    tracing::info!(transport, delay_s = drain.delay.as_secs_f64(), "shutting down: announced, still serving for the drain delay");
    tokio::time::sleep(drain.delay).await;
    tracing::info!(transport, "closing the listener; draining requests in flight");
    let _ = close_tx.send(());
    match tokio::time::timeout(drain.timeout, server).await {
        Ok(joined) => joined.map_err(failed)?,
        Err(_) => {
            tracing::warn!(transport, "requests in flight did not finish within {:?}; exiting anyway", drain.timeout);
            Ok(())
        }
    }
}

/// Registers for SIGTERM and SIGINT at once; the future resolves on the first of them.
fn signals() -> impl std::future::Future<Output = ()> {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{signal, SignalKind};
        let (term, int) = (signal(SignalKind::terminate()), signal(SignalKind::interrupt()));
        async move {
            let wait = |s: std::io::Result<tokio::signal::unix::Signal>| async move {
                match s {
                    Ok(mut s) => drop(s.recv().await),
                    Err(_) => std::future::pending::<()>().await,
                }
            };
            tokio::select! {
                () = wait(term) => {},
                () = wait(int) => {},
            }
        }
    }
    #[cfg(not(unix))]
    async {
        let _ = tokio::signal::ctrl_c().await;
    }
}
