//! How a request's body must arrive before the core sees the request, the same for REST and gRPC: at a minimum
//! rate, within a memory budget shared by every body being received (`ReceivingBody`). Only then does the
//! transport admit the request (`Predictor::admit`, a request place). A client that uploads slowly therefore
//! holds a little of the receive budget for a bounded time, never a place that a complete request could use.

use std::future::Future;
use std::pin::Pin;
use std::sync::Arc;
use std::task::{Context, Poll};
use std::time::Duration;

use bytes::Bytes;
use http_body::{Body, Frame, SizeHint};
use metrics::counter;
use tokio::sync::{OwnedSemaphorePermit, Semaphore};
use tokio::time::{Instant, Sleep};

use crate::error::PredictError;
use crate::metrics as m;

/// How request bodies must arrive.
#[derive(Debug, Clone, Copy)]
pub struct ReceiveRules {
    /// Slowest accepted upload, after `grace`: a body must have `min_rate × (elapsed − grace)` bytes at any time.
    pub min_rate: u64,
    pub grace: Duration,
    /// Longest time for a whole body, whatever its rate.
    pub timeout: Duration,
}

impl ReceiveRules {
    pub const DEFAULT_MIN_RATE: u64 = 16 * 1024;
    pub const DEFAULT_GRACE: Duration = Duration::from_secs(2);
}

/// Bytes of request bodies being received at once, over both transports.
#[derive(Clone)]
pub struct ReceiveBudget {
    bytes: Arc<Semaphore>,
    rules: ReceiveRules,
}

impl ReceiveBudget {
    pub fn new(max_bytes: usize, rules: ReceiveRules) -> Self {
        ReceiveBudget { bytes: Arc::new(Semaphore::new(max_bytes.clamp(1, Semaphore::MAX_PERMITS))), rules }
    }

    /// `body`, receiving under the budget and the rules from now on.
    pub fn receive<B>(&self, body: B) -> ReceivingBody<B> {
        let started = Instant::now();
        ReceivingBody {
            inner: body,
            bytes: self.bytes.clone(),
            held: None,
            rules: self.rules,
            started,
            received: 0,
            deadline: Box::pin(tokio::time::sleep_until(started + self.rules.grace.min(self.rules.timeout))),
        }
    }
}

/// Why a body stopped being received.
#[derive(Debug, Clone, thiserror::Error)]
pub enum ReceiveError {
    #[error("the request body arrived slower than {min_rate} bytes/s")]
    TooSlow { min_rate: u64 },
    #[error("the request body did not arrive within {seconds} s")]
    Timeout { seconds: u64 },
    #[error("the server is receiving too many request bodies at once")]
    BudgetFull,
}

impl ReceiveError {
    /// The core error for `BudgetFull`, the one case that is the server's load rather than the client's upload
    /// (the others each transport answers in its own words: 408 `body_timeout`, DEADLINE_EXCEEDED).
    pub fn overloaded() -> PredictError {
        PredictError::Overloaded { reason: "too many request bodies being received", retry_after_s: 1 }
    }
}

/// A request body that holds its bytes' share of the receive budget until dropped, and fails once it falls
/// behind the minimum rate or past the timeout.
pub struct ReceivingBody<B> {
    inner: B,
    bytes: Arc<Semaphore>,
    held: Option<OwnedSemaphorePermit>,
    rules: ReceiveRules,
    started: Instant,
    received: u64,
    deadline: Pin<Box<Sleep>>,
}

impl<B> ReceivingBody<B> {
    /// When the bytes received so far stop being enough.
    fn next_deadline(&self) -> Instant {
        let owed = Duration::from_secs_f64(self.received as f64 / self.rules.min_rate.max(1) as f64);
        (self.started + self.rules.grace + owed).min(self.started + self.rules.timeout)
    }

    fn late(&self) -> ReceiveError {
        if self.started.elapsed() >= self.rules.timeout {
            ReceiveError::Timeout { seconds: self.rules.timeout.as_secs() }
        } else {
            ReceiveError::TooSlow { min_rate: self.rules.min_rate }
        }
    }
}

impl<B> Body for ReceivingBody<B>
where
    B: Body<Data = Bytes> + Unpin,
    B::Error: Into<Box<dyn std::error::Error + Send + Sync>>,
{
    type Data = Bytes;
    type Error = Box<dyn std::error::Error + Send + Sync>;

    fn poll_frame(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<Option<Result<Frame<Bytes>, Self::Error>>> {
        let this = &mut *self;
        match Pin::new(&mut this.inner).poll_frame(cx) {
            Poll::Ready(Some(Ok(frame))) => {
                if let Some(data) = frame.data_ref() {
                    let n = u32::try_from(data.len()).unwrap_or(u32::MAX);
                    match this.bytes.clone().try_acquire_many_owned(n) {
                        Ok(permit) => match &mut this.held {
                            Some(held) => held.merge(permit),
                            None => this.held = Some(permit),
                        },
                        Err(_) => {
                            counter!(m::REJECTED, "reason" => "receive_budget").increment(1);
                            return Poll::Ready(Some(Err(ReceiveError::BudgetFull.into())));
                        }
                    }
                    this.received += data.len() as u64;
                    let next = this.next_deadline();
                    this.deadline.as_mut().reset(next);
                }
                Poll::Ready(Some(Ok(frame)))
            }
            Poll::Ready(Some(Err(e))) => Poll::Ready(Some(Err(e.into()))),
            Poll::Ready(None) => Poll::Ready(None),
            Poll::Pending => match this.deadline.as_mut().poll(cx) {
                Poll::Ready(()) => {
                    counter!(m::REJECTED, "reason" => "slow_body").increment(1);
                    Poll::Ready(Some(Err(this.late().into())))
                }
                Poll::Pending => Poll::Pending,
            },
        }
    }

    fn is_end_stream(&self) -> bool {
        self.inner.is_end_stream()
    }

    fn size_hint(&self) -> SizeHint {
        self.inner.size_hint()
    }
}

/// The `ReceiveError` behind a body error, if that is what it was.
pub fn receive_error<'a>(e: &'a (dyn std::error::Error + 'static)) -> Option<&'a ReceiveError> {
    let mut cur = Some(e);
    while let Some(err) = cur {
        if let Some(r) = err.downcast_ref::<ReceiveError>() {
            return Some(r);
        }
        cur = err.source();
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;
    use http_body_util::{BodyExt, StreamBody};

    fn rules(min_rate: u64, grace_ms: u64, timeout_ms: u64) -> ReceiveRules {
        ReceiveRules { min_rate, grace: Duration::from_millis(grace_ms), timeout: Duration::from_millis(timeout_ms) }
    }

    type Chunks = StreamBody<futures_util::stream::BoxStream<'static, Result<Frame<Bytes>, std::convert::Infallible>>>;

    /// A body of `chunks` bytes each, one every `every`.
    fn trickle(chunks: usize, size: usize, every: Duration) -> Chunks {
        let s = futures_util::stream::unfold(0, move |i| async move {
            if i == chunks {
                return None;
            }
            tokio::time::sleep(every).await;
            Some((Ok(Frame::data(Bytes::from(vec![b'x'; size]))), i + 1))
        });
        StreamBody::new(Box::pin(s) as futures_util::stream::BoxStream<'static, _>)
    }

    #[tokio::test(start_paused = true)]
    async fn a_body_at_the_minimum_rate_arrives() {
        let budget = ReceiveBudget::new(1 << 20, rules(1000, 1000, 60_000));
        // 1000 bytes/s exactly, after the grace: 10 chunks of 500 bytes every 0.5 s.
        let body = budget.receive(trickle(10, 500, Duration::from_millis(500)));
        assert_eq!(body.collect().await.unwrap().to_bytes().len(), 5000);
    }

    #[tokio::test(start_paused = true)]
    async fn a_body_behind_the_minimum_rate_fails_and_says_so() {
        let budget = ReceiveBudget::new(1 << 20, rules(1000, 1000, 60_000));
        // One byte every 5 s: past the grace with 1 byte, owing 1 ms; fails at the first wait.
        let err = budget.receive(trickle(10, 1, Duration::from_secs(5))).collect().await.unwrap_err();
        assert!(matches!(receive_error(err.as_ref()), Some(ReceiveError::TooSlow { min_rate: 1000 })), "{err}");
    }

    #[tokio::test(start_paused = true)]
    async fn a_fast_body_still_ends_at_the_timeout() {
        let budget = ReceiveBudget::new(1 << 30, rules(1, 1000, 3000));
        let err = budget.receive(trickle(100, 10_000, Duration::from_millis(100))).collect().await.unwrap_err();
        assert!(matches!(receive_error(err.as_ref()), Some(ReceiveError::Timeout { seconds: 3 })), "{err}");
    }

    #[tokio::test(start_paused = true)]
    async fn bodies_share_the_budget_until_dropped() {
        let budget = ReceiveBudget::new(1500, rules(1, 60_000, 60_000));
        let first = budget.receive(trickle(1, 1000, Duration::ZERO)).collect().await.unwrap();
        // `collect` dropped the first body: its 1000 bytes are back.
        assert_eq!(first.to_bytes().len(), 1000);
        let mut held = budget.receive(trickle(2, 1000, Duration::ZERO));
        assert!(held.frame().await.unwrap().is_ok());
        let err = budget.receive(trickle(1, 1000, Duration::ZERO)).collect().await.unwrap_err();
        assert!(matches!(receive_error(err.as_ref()), Some(ReceiveError::BudgetFull)), "{err}");
        drop(held);
        assert!(budget.receive(trickle(1, 1000, Duration::ZERO)).collect().await.is_ok());
    }
}
