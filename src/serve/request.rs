//! The request metrics, the same for both transports: a call counts in the in-flight gauge while it is handled
//! (`InFlight`; an open gRPC stream counts once), and each request is counted with its route, model and status and
//! timed when it ends (`Recorded`), also when its client went away first.

use std::borrow::Cow;
use std::time::Instant;

use metrics::{counter, gauge, histogram};

use crate::metrics as m;

/// `pedcast_requests_in_flight{transport}` while alive.
pub struct InFlight(&'static str);

impl InFlight {
    pub fn new(transport: &'static str) -> Self {
        gauge!(m::IN_FLIGHT, "transport" => transport).increment(1.0);
        InFlight(transport)
    }
}

impl Drop for InFlight {
    fn drop(&mut self) {
        gauge!(m::IN_FLIGHT, "transport" => self.0).decrement(1.0);
    }
}

/// One request in `pedcast_requests_total` and `pedcast_request_duration_seconds` when dropped: with the status
/// it was answered with, or `unanswered` (HTTP's 499, gRPC's `Cancelled`) when it was dropped before an answer.
/// Bound: the recorder keeps one series per label set, and every label comes from a closed set: routes by their
/// template (`unmatched` for any other path), models by the registry's names (or `none`, `mixed`), statuses by the
/// transport's codes. A client's own strings never become a label.
pub struct Recorded {
    transport: &'static str,
    route: Cow<'static, str>,
    started: Instant,
    answered: Option<(String, String)>,
    unanswered: &'static str,
}

impl Recorded {
    pub fn start(transport: &'static str, route: impl Into<Cow<'static, str>>, unanswered: &'static str) -> Self {
        Recorded { transport, route: route.into(), started: Instant::now(), answered: None, unanswered }
    }

    /// The model that answered ("none" when none did) and the transport's status.
    pub fn answer(&mut self, model: impl Into<String>, status: impl ToString) {
        self.answered = Some((model.into(), status.to_string()));
    }
}

impl Drop for Recorded {
    fn drop(&mut self) {
        let (model, status) = self.answered.take().unwrap_or_else(|| ("none".to_string(), self.unanswered.to_string()));
        let (transport, route) = (self.transport, std::mem::take(&mut self.route));
        counter!(m::REQUESTS, "route" => route.clone(), "model" => model, "status" => status, "transport" => transport).increment(1);
        histogram!(m::REQUEST_SECONDS, "route" => route, "transport" => transport).record(self.started.elapsed().as_secs_f64());
    }
}
