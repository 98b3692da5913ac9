//! One prediction through the core as every pedcast.v1 RPC makes it (Predict, each PredictStream message, each
//! session forecast), and the spawned task a streamed one runs in.

use std::future::Future;
use std::pin::Pin;

use tonic::Status;
use tracing::Instrument;

use super::convert::{pb, status_of, to_core, to_pb, CANCELLED};
use crate::error::PredictError;
use crate::predict::{Predictor, PreparedAlternatives, PreparedScene};
use crate::scene::{Forecast, PredictRequest as Scene};
use crate::serve::request::Recorded;
use crate::validate;

/// One request through the core, in one of the prediction places shared with REST, answered as a response or as
/// the status `Predict` would fail with.
pub(super) async fn predict_one(predictor: &Predictor, route: &'static str, req: pb::PredictRequest) -> Result<pb::PredictResponse, (String, Status)> {
    let request_id = req.request_id.clone();
    // An over-long id is refused, not replaced: in a stream it is what pairs the answer with its request.
    match validate::request_id(&request_id).and_then(|()| to_core(req)) {
        Ok(scene) => predict_scene(predictor, route, request_id, scene).await,
        Err(e) => {
            let status = status_of(&e);
            Recorded::start("grpc", route, CANCELLED).answer("none", format!("{:?}", status.code()));
            Err((request_id, status))
        }
    }
}

/// A scene in the core's terms through admission and the core.
async fn predict_scene(predictor: &Predictor, route: &'static str, request_id: String, req: Scene) -> Result<pb::PredictResponse, (String, Status)> {
    answered(route, request_id, async move { predictor.admit()?.predict(req).await }, |_| ()).await.map(|(response, ())| response)
}

/// A session's forecast, validated on the frames it holds (`Predictor::prepare_scene`, or with alternatives
/// `prepare_scene_alternatives`), through admission and the rest of the core, with what `keep` takes of the
/// forecast before it becomes the answer (online scoring).
pub(super) async fn predict_prepared<K>(
    predictor: &Predictor,
    route: &'static str,
    prepared: Prepared,
    keep: impl FnOnce(&mut Forecast) -> K,
) -> Result<(pb::PredictResponse, K), Status> {
    let forecast = async move {
        let admitted = predictor.admit()?;
        match prepared {
            Prepared::Scene(scene) => admitted.predict_prepared(*scene).await,
            Prepared::Alternatives(scenes) => admitted.predict_prepared_alternatives(scenes).await,
        }
    };
    answered(route, String::new(), forecast, keep).await.map_err(|(_, status)| status)
}

/// A session forecast, validated: one scene, or a scene with its alternatives.
pub(super) enum Prepared {
    Scene(Box<PreparedScene>),
    Alternatives(PreparedAlternatives),
}

/// A forecast as its answer or its status, recorded in the request metrics and under a span of its own.
async fn answered<K>(
    route: &'static str,
    request_id: String,
    forecast: impl Future<Output = Result<Forecast, PredictError>>,
    keep: impl FnOnce(&mut Forecast) -> K,
) -> Result<(pb::PredictResponse, K), (String, Status)> {
    let mut recorded = Recorded::start("grpc", route, CANCELLED);
    // One per message, under the call's span (`call_span`): a stream's messages are siblings.
    let span = tracing::debug_span!("predict", method = route, request_id = %request_id, model = tracing::field::Empty, code = tracing::field::Empty);
    match forecast.instrument(span.clone()).await {
        Ok(mut forecast) => {
            span.record("model", forecast.model.as_str()).record("code", "Ok");
            recorded.answer(forecast.model.as_str(), "Ok");
            let kept = keep(&mut forecast);
            // The message the handler returns; tonic encodes it (protobuf, compression) as the answer is sent.
            Ok((tracing::debug_span!(parent: &span, "serialize", format = "protobuf").in_scope(|| to_pb(request_id, forecast)), kept))
        }
        Err(e) => {
            let status = status_of(&e);
            span.record("code", tracing::field::debug(status.code()));
            recorded.answer("none", format!("{:?}", status.code()));
            Err((request_id, status))
        }
    }
}

/// A spawned request of a stream, aborted when the stream is dropped before its answer is taken.
pub(super) struct AbortOnDrop<T>(pub(super) tokio::task::JoinHandle<Result<T, Status>>);

impl<T> Future for AbortOnDrop<T> {
    type Output = Result<T, Status>;

    fn poll(mut self: Pin<&mut Self>, cx: &mut std::task::Context<'_>) -> std::task::Poll<Self::Output> {
        Pin::new(&mut self.0)
            .poll(cx)
            .map(|joined| joined.unwrap_or_else(|e| Err(status_of(&PredictError::Internal { message: format!("stream task failed: {e}") }))))
    }
}

impl<T> Drop for AbortOnDrop<T> {
    fn drop(&mut self) {
        self.0.abort();
    }
}
