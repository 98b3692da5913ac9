//! pedcast: pedestrian trajectory forecasts from ONNX models (contract v1, models/README.md).
//!
//! Imports run one way: `cli` → `http` / `grpc` / `eval` → `predict` → `registry` / `engine`, `validate`,
//! `sampling` → `contract`, `scene`, `error`. `predict` is the transport-independent core; `http` and `grpc` are
//! thin adapters over it, started and stopped together by `shutdown`; `model` is the ONNX Runtime engine that
//! `cli` loads into the registry (the only module that touches `ort`); `json` is the REST spelling of the core's
//! types. Both transports serve through `conn` (connections) and `admission` (bodies, places), and check `auth`;
//! `telemetry` installs the logs and, with `--otlp-endpoint`, the span export, and gives both adapters the caller's
//! trace context (`predict` only opens `tracing` spans). `v2` is the Open Inference Protocol (KServe V2) on raw
//! tensors, served by both transports beside the native API (`v2::http`, `v2::grpc`) over `predict`'s
//! `infer_tensors`; `batch` packs the scenes of concurrent requests into one run; `heap` is how malloc serves ONNX Runtime's
//! tensors; `reload` re-reads the models folder and the API keys (SIGHUP, the admin route, the folder watch).

pub mod admission;
pub mod auth;
pub mod batch;
pub mod cli;
pub mod config;
pub mod conn;
pub mod contract;
pub mod engine;
pub mod error;
pub mod eval;
pub mod grpc;
pub mod heap;
pub mod http;
pub mod json;
pub mod metrics;
pub mod model;
pub mod predict;
pub mod probe;
pub mod registry;
pub mod reload;
pub mod sampling;
pub mod scene;
pub mod shutdown;
pub mod synth;
pub mod telemetry;
pub mod v2;
pub mod validate;
pub mod viewer;
