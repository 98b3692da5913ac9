//! The Open Inference Protocol's gRPC service (`inference.GRPCInferenceService`, proto/inference/v2/), served by
//! the gRPC server beside `pedcast.v1.Predictor`, with its keys, message limits, receive budget, prediction places
//! and request metrics. Tensors arrive as `raw_input_contents` or `fp32_contents`; `pred` goes back as
//! `raw_output_contents`. Errors are `grpc::status_of`'s (INVALID_ARGUMENT, NOT_FOUND, RESOURCE_EXHAUSTED, …).
//! The protocol's RPCs not declared in the proto answer UNIMPLEMENTED.

use bytes::Bytes;
use tonic::{Request, Response, Status};

use super::convert::{status_of, CANCELLED};
use crate::error::PredictError;
use crate::predict::tensors::{model_input, pred_shape, Data, InputTensor, FP32, OUTPUT};
use crate::predict::{Admitted, Predictor};
use crate::serve::request::{InFlight, Recorded};
use crate::serve::Draining;
use crate::wire::v2::{model_metadata, model_ready, model_ref, EXTENSIONS, SERVER_NAME};

/// The generated messages and service of `inference` (from build.rs, into OUT_DIR).
pub mod pb {
    tonic::include_proto!("inference");
    /// The proto, with comments, for the reflection service.
    pub const FILE_DESCRIPTOR_SET: &[u8] = tonic::include_file_descriptor_set!("inference_descriptor");
}

use pb::grpc_inference_service_server::GrpcInferenceService;
pub use pb::grpc_inference_service_server::GrpcInferenceServiceServer;

/// The path of ModelInfer, whose message is received under the receive budget like a Predict.
pub const MODEL_INFER: &str = "/inference.GRPCInferenceService/ModelInfer";

/// The service's state: what it shares with the rest of the gRPC server.
#[derive(Clone)]
pub struct V2Service {
    predictor: Predictor,
    /// Announced on SIGTERM: ServerReady answers false from then on.
    draining: Draining,
}

impl V2Service {
    pub fn new(predictor: Predictor, draining: Draining) -> Self {
        V2Service { predictor, draining }
    }

    async fn infer(&self, admitted: &Admitted, req: pb::ModelInferRequest) -> Result<pb::ModelInferResponse, PredictError> {
        crate::validate::message_id("id", &req.id)?;
        let model = model_ref(&req.model_name, &req.model_version);
        let (noise_dim, reads_plans) = self.predictor.registry().resolve(Some(&model)).map(|m| (m.info().noise_dim, m.info().uses_plans))?;
        if let Some(o) = req.outputs.iter().find(|o| o.name != OUTPUT) {
            return Err(PredictError::InvalidRequest {
                path: "outputs".into(),
                reason: format!("the model has no output {:?}; its output is {OUTPUT}", o.name),
            });
        }
        let raw = !req.raw_input_contents.is_empty();
        if raw && req.raw_input_contents.len() != req.inputs.len() {
            let reason = format!("{} raw_input_contents for {} inputs; send one per input, in their order", req.raw_input_contents.len(), req.inputs.len());
            return Err(PredictError::InvalidRequest { path: "raw_input_contents".into(), reason });
        }
        let mut contents = req.raw_input_contents.into_iter();
        let mut tensors = Vec::with_capacity(req.inputs.len());
        for input in req.inputs {
            let data = if raw {
                if input.contents.is_some() {
                    return Err(PredictError::InvalidTensor { input: input.name, reason: "has contents and raw_input_contents; send one".into() });
                }
                Data::Raw(contents.next().unwrap_or_default())
            } else {
                Data::Floats(input.contents.map(|c| c.fp32_contents).unwrap_or_default())
            };
            tensors.push(InputTensor { name: input.name, datatype: input.datatype, shape: input.shape, data });
        }
        let input = model_input(tensors, noise_dim, reads_plans, self.predictor.limits())?;
        let shape = pred_shape(input.b, input.s, input.n);
        let (info, pred) = admitted.infer_tensors(Some(&model), input).await?;
        let mut bytes = Vec::with_capacity(pred.len() * 4);
        for v in &pred {
            bytes.extend_from_slice(&v.to_le_bytes());
        }
        Ok(pb::ModelInferResponse {
            model_name: info.name,
            model_version: info.version,
            id: req.id,
            parameters: Default::default(),
            outputs: vec![pb::model_infer_response::InferOutputTensor {
                name: OUTPUT.into(),
                datatype: FP32.into(),
                shape,
                parameters: Default::default(),
                contents: None,
            }],
            raw_output_contents: vec![Bytes::from(bytes)],
        })
    }
}

#[tonic::async_trait]
impl GrpcInferenceService for V2Service {
    async fn server_live(&self, _: Request<pb::ServerLiveRequest>) -> Result<Response<pb::ServerLiveResponse>, Status> {
        Ok(Response::new(pb::ServerLiveResponse { live: true }))
    }

    async fn server_ready(&self, _: Request<pb::ServerReadyRequest>) -> Result<Response<pb::ServerReadyResponse>, Status> {
        Ok(Response::new(pb::ServerReadyResponse { ready: !self.draining.is_announced() }))
    }

    /// False, not NOT_FOUND, for a model that is not loaded (REST answers 404): tritonclient's `is_model_ready`
    /// raises on an error status, so a client asking "is it ready yet?" would get an exception instead of false.
    async fn model_ready(&self, req: Request<pb::ModelReadyRequest>) -> Result<Response<pb::ModelReadyResponse>, Status> {
        let req = req.into_inner();
        Ok(Response::new(pb::ModelReadyResponse { ready: model_ready(&self.predictor.registry(), &req.name, &req.version) }))
    }

    async fn server_metadata(&self, _: Request<pb::ServerMetadataRequest>) -> Result<Response<pb::ServerMetadataResponse>, Status> {
        Ok(Response::new(pb::ServerMetadataResponse {
            name: SERVER_NAME.into(),
            version: env!("CARGO_PKG_VERSION").into(),
            extensions: EXTENSIONS.iter().map(|e| e.to_string()).collect(),
        }))
    }

    async fn model_metadata(&self, req: Request<pb::ModelMetadataRequest>) -> Result<Response<pb::ModelMetadataResponse>, Status> {
        let req = req.into_inner();
        let registry = self.predictor.registry();
        let model = registry.resolve(Some(&model_ref(&req.name, &req.version))).map_err(|e| status_of(&e))?;
        let meta = model_metadata(model.info());
        let tensor =
            |t: crate::wire::v2::TensorMeta| pb::model_metadata_response::TensorMetadata { name: t.name.into(), datatype: t.datatype.into(), shape: t.shape };
        Ok(Response::new(pb::ModelMetadataResponse {
            name: meta.name,
            versions: meta.versions,
            platform: meta.platform.into(),
            inputs: meta.inputs.into_iter().map(tensor).collect(),
            outputs: meta.outputs.into_iter().map(tensor).collect(),
        }))
    }

    async fn model_infer(&self, req: Request<pb::ModelInferRequest>) -> Result<Response<pb::ModelInferResponse>, Status> {
        let _in_flight = InFlight::new("grpc");
        let mut recorded = Recorded::start("grpc", MODEL_INFER, CANCELLED);
        let answer = match self.predictor.admit() {
            Ok(admitted) => self.infer(&admitted, req.into_inner()).await,
            Err(e) => Err(e),
        };
        match answer {
            Ok(resp) => {
                recorded.answer(resp.model_name.as_str(), "Ok");
                Ok(Response::new(resp))
            }
            Err(e) => {
                let status = status_of(&e);
                recorded.answer("none", format!("{:?}", status.code()));
                Err(status)
            }
        }
    }

    async fn repository_index(&self, _: Request<pb::RepositoryIndexRequest>) -> Result<Response<pb::RepositoryIndexResponse>, Status> {
        let registry = self.predictor.registry();
        let models = registry
            .models()
            .map(|m| pb::repository_index_response::ModelIndex {
                name: m.info().name.clone(),
                version: m.info().version.clone(),
                state: "READY".into(),
                reason: String::new(),
            })
            .collect();
        Ok(Response::new(pb::RepositoryIndexResponse { models }))
    }
}
