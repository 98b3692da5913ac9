//! pedcast: pedestrian trajectory forecasts from ONNX models (contract v1, models/README.md).
//!
//! Imports run one way: `cli` → `http` / `grpc` / `eval` → `predict` → `model`, `validate`, `sampling` → `scene`, `error`.
//! `predict` is the transport-independent core; `http` and `grpc` are thin adapters over it.

pub mod cli;
pub mod config;
pub mod error;
pub mod eval;
pub mod grpc;
pub mod http;
pub mod metrics;
pub mod model;
pub mod predict;
pub mod sampling;
pub mod scene;
pub mod synth;
pub mod validate;
pub mod viewer;
