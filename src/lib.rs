//! pedcast: pedestrian trajectory forecasts from ONNX models (contract v1, models/README.md).
//!
//! The layers, top to bottom (docs/architecture.md, "Layers"; `scripts/layers.py` fails on an import that runs up
//! or in a circle): the commands (`cli`, `config`, `app`, `eval`, `probe`); the adapters, `http` and `grpc`, each
//! with its Open Inference Protocol routes, which translate and nothing more; `serve`, what both transports share
//! (connections, API keys, admission of requests, the drain, reload, telemetry); `wire`, the core's types as each
//! transport spells them (JSON, protobuf, the Open Inference Protocol's bodies and metadata), the lowest layer that
//! knows serde_json, tonic or prost; `predict`, the transport-independent core (the Predictor API, scheduling,
//! batching, inference, assembly, raw tensors); `engine`, the Engine trait, the model registry and ONNX Runtime (the
//! only module that touches `ort`); and the vocabulary beneath them all: `scene` (the request and answer types),
//! `validate` (every rule on a request), `error`, `contract`, `sampling`, `modes` (modes and Gaussians of samples,
//! and their scores), `joint`, `conflicts`, `synth` and `metrics` (the metric names and the recorder).

pub mod app;
pub mod cli;
pub mod config;
pub mod conflicts;
pub mod contract;
pub mod engine;
pub mod error;
mod eval;
pub mod grpc;
pub mod http;
pub mod joint;
mod metrics;
pub mod modes;
pub mod predict;
mod probe;
pub mod sampling;
pub mod scene;
pub mod serve;
pub mod synth;
pub mod validate;
pub mod wire;
