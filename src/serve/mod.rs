//! What both transports share: connections (`conn`), API keys (`auth`), the admission of requests (`admission`),
//! the drain (`shutdown`), the reload of models and keys (`reload`), logs and trace export (`telemetry`).

pub(crate) mod admission;
pub(crate) mod auth;
pub mod conn;
pub(crate) mod reload;
pub(crate) mod request;
mod rules;
pub(crate) mod shutdown;
pub(crate) mod telemetry;

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use crate::serve::admission::ReceiveBudget;
use crate::serve::auth::ApiKeys;

/// What the REST and gRPC servers share beside the predictor: the receive budget of bodies, the API keys, and the
/// drain's announcement.
#[derive(Clone)]
pub struct Shared {
    pub receive: ReceiveBudget,
    pub keys: ApiKeys,
    pub draining: Draining,
}

/// Set once the drain is announced (REST `/readyz` 503, gRPC health NOT_SERVING, V2 readiness false), for both
/// transports at once.
#[derive(Clone, Default)]
pub struct Draining(Arc<AtomicBool>);

impl Draining {
    pub fn announce(&self) {
        self.0.store(true, Ordering::SeqCst);
    }

    pub fn is_announced(&self) -> bool {
        self.0.load(Ordering::SeqCst)
    }
}
