//! Reloading what the server read at start: the API keys (`auth`) and the models folder (`models::reload`). A
//! reload is asked for by SIGHUP (which would otherwise end the process), by the admin route
//! (`POST /v1/admin/reload`, which waits for the models' outcome) or by a change in the watched models folder;
//! a part that re-reads its files subscribes with `Reload::subscribe`. Asks that arrive while the models reload
//! are served by one more reload after it, never by two at once.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, SystemTime};

use metrics::{counter, gauge};
use tokio::sync::watch;

use crate::engine::models;
use crate::engine::registry::ReloadStatus;
use crate::error::PredictError;
use crate::predict::Predictor;

/// Counts the reloads asked for; a subscriber sees each change. Cloned handles share the count.
#[derive(Clone)]
pub struct Reload {
    asked: Arc<watch::Sender<u64>>,
    /// The last ask the models' reload has served, with its outcome.
    models_done: Arc<watch::Sender<(u64, Option<ReloadStatus>)>>,
}

impl Reload {
    /// A trigger that only `ask` fires (embedders, tests).
    pub fn manual() -> Reload {
        Reload { asked: Arc::new(watch::channel(0).0), models_done: Arc::new(watch::channel((0, None)).0) }
    }

    /// A trigger fired by SIGHUP from now on (never on other platforms), and by `ask`.
    pub fn on_sighup() -> Reload {
        let reload = Reload::manual();
        #[cfg(unix)]
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::hangup()) {
            Ok(mut hup) => {
                let reload = reload.clone();
                tokio::spawn(async move {
                    while hup.recv().await.is_some() {
                        reload.ask("SIGHUP");
                    }
                });
            }
            Err(e) => tracing::warn!(error = %e, "cannot listen for SIGHUP; reloads only through the admin route or the folder watch"),
        }
        reload
    }

    pub fn subscribe(&self) -> watch::Receiver<u64> {
        self.asked.subscribe()
    }

    /// Asks every subscriber to reload; returns the ask's number.
    pub fn ask(&self, why: &str) -> u64 {
        tracing::info!(by = why, "reloading");
        let mut number = 0;
        self.asked.send_modify(|g| {
            *g += 1;
            number = *g;
        });
        number
    }

    /// Asks for a reload and waits for the models' outcome: `Ok` with what changed, or why nothing did. Needs
    /// `serve_models` to run.
    pub async fn models(&self, why: &str) -> Result<ReloadStatus, PredictError> {
        let mut done = self.models_done.subscribe();
        let number = self.ask(why);
        let served =
            done.wait_for(|(served, _)| *served >= number).await.map_err(|_| PredictError::Internal { message: "the model reloads have stopped".into() })?;
        match served.1.clone() {
            Some(status) if status.ok => Ok(status),
            Some(status) => Err(PredictError::ModelsNotReloaded { reason: status.error.unwrap_or_default().trim_end_matches('.').to_string() }),
            None => Err(PredictError::Internal { message: "a model reload ended without an outcome".into() }),
        }
    }

    /// Reloads the models folder on every ask from now on: the new set goes into service whole, or, if any file
    /// fails, the old one stays and `GET /v1/models` says why (`last_reload`).
    pub fn serve_models(&self, predictor: Predictor, options: models::RuntimeOptions) {
        let (mut asked, done) = (self.asked.subscribe(), self.models_done.clone());
        tokio::spawn(async move {
            while asked.changed().await.is_ok() {
                // Every ask up to this number is served by the reload that starts now.
                let number = *asked.borrow_and_update();
                let status = reload_models(&predictor, options.clone()).await;
                predictor.record_reload(status.clone());
                done.send_replace((number, Some(status)));
            }
        });
    }

    /// Asks for a reload when the `*.onnx` files of `dir` change (name, size or modification time), once they
    /// have stayed the same for one more `every` (so that a file being copied in is not read half-written).
    pub fn watch_folder(&self, dir: PathBuf, every: Duration) {
        let reload = self.clone();
        tokio::spawn(async move {
            let mut served = snapshot(&dir);
            loop {
                tokio::time::sleep(every).await;
                let now = snapshot(&dir);
                if now == served {
                    continue;
                }
                tokio::time::sleep(every).await;
                if snapshot(&dir) == now {
                    reload.ask("a change in the models folder");
                    served = now;
                }
            }
        });
    }
}

async fn reload_models(predictor: &Predictor, options: models::RuntimeOptions) -> ReloadStatus {
    let current = predictor.registry();
    let outcome =
        tokio::task::spawn_blocking(move || models::reload(&options, &current)).await.unwrap_or_else(|e| Err(anyhow::anyhow!("the reload task failed: {e}")));
    let at = SystemTime::now().duration_since(SystemTime::UNIX_EPOCH).map_or(0.0, |d| d.as_secs_f64());
    let status = match outcome {
        Ok(r) => {
            tracing::info!(loaded = %r.loaded.join(", "), kept = r.kept, removed = %r.removed.join(", "), "models reloaded");
            // `loaded` names the models new to the service (added or changed), `name@version`: their series at 0.
            crate::metrics::register_models(r.loaded.iter().map(|m| m.split('@').next().unwrap_or(m)));
            predictor.replace_registry(r.registry);
            ReloadStatus { ok: true, at, loaded: r.loaded, kept: r.kept, removed: r.removed, error: None }
        }
        Err(e) => {
            tracing::error!(error = %format!("{e:#}"), "models not reloaded; the models in service stay");
            ReloadStatus { ok: false, at, loaded: Vec::new(), kept: 0, removed: Vec::new(), error: Some(format!("{e:#}")) }
        }
    };
    counter!(crate::metrics::MODEL_RELOADS, "result" => if status.ok { "ok" } else { "failed" }).increment(1);
    gauge!(crate::metrics::MODEL_RELOAD_FAILED).set(if status.ok { 0.0 } else { 1.0 });
    status
}

/// What the folder watch compares: the model files' names, sizes and modification times, sorted.
fn snapshot(dir: &Path) -> Vec<(std::ffi::OsString, u64, Option<SystemTime>)> {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Vec::new();
    };
    let mut files: Vec<_> = entries
        .flatten()
        .filter(|e| e.path().extension().is_some_and(|x| x == "onnx"))
        .filter_map(|e| e.metadata().ok().map(|m| (e.file_name(), m.len(), m.modified().ok())))
        .collect();
    files.sort();
    files
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_snapshot_sees_model_files_only_and_their_changes() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("notes.txt"), "x").unwrap();
        let empty = snapshot(dir.path());
        assert!(empty.is_empty());
        std::fs::write(dir.path().join("a.onnx"), "1").unwrap();
        let one = snapshot(dir.path());
        assert_eq!(one.len(), 1);
        std::fs::write(dir.path().join("a.onnx"), "12").unwrap();
        assert_ne!(snapshot(dir.path()), one, "a size change is a change");
        assert!(snapshot(&dir.path().join("missing")).is_empty());
    }

    #[tokio::test]
    async fn asks_while_a_reload_runs_are_served_by_the_next_one() {
        let reload = Reload::manual();
        let mut asked = reload.subscribe();
        assert_eq!(reload.ask("test"), 1);
        assert_eq!(reload.ask("test"), 2);
        asked.changed().await.unwrap();
        assert_eq!(*asked.borrow_and_update(), 2, "two asks before the reload started: one reload");
        assert!(!asked.has_changed().unwrap());
    }
}
