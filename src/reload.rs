//! The reload trigger: SIGHUP (which would otherwise end the process) asks every part that reads files at start
//! to read them again: the API keys (`auth`) and the models folder (`cli`, `model::reload`); a part subscribes with
//! `Reload::subscribe`.

use tokio::sync::watch;

/// Counts the reloads asked for; a subscriber sees each change.
#[derive(Clone)]
pub struct Reload {
    generation: watch::Receiver<u64>,
}

impl Reload {
    /// A trigger fired by SIGHUP from now on (never on other platforms).
    pub fn on_sighup() -> Reload {
        let (tx, rx) = watch::channel(0u64);
        #[cfg(unix)]
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::hangup()) {
            Ok(mut hup) => {
                tokio::spawn(async move {
                    while hup.recv().await.is_some() {
                        tracing::info!("SIGHUP: reloading");
                        tx.send_modify(|g| *g += 1);
                    }
                });
            }
            Err(e) => tracing::warn!(error = %e, "cannot listen for SIGHUP; reloads are off"),
        }
        #[cfg(not(unix))]
        drop(tx);
        Reload { generation: rx }
    }

    pub fn subscribe(&self) -> watch::Receiver<u64> {
        self.generation.clone()
    }
}
