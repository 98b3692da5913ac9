//! pedcast: pedestrian trajectory forecasts from ONNX models (contract v1, models/README.md).
//!
//! Imports run one way: `cli` → `http` / `eval` → `predict` → `model`, `validate`, `sampling` → `scene`, `error`.
//! `predict` is the transport-independent core; `http` is a thin adapter over it.

pub mod cli;
pub mod config;
pub mod error;
pub mod eval;
pub mod http;
pub mod metrics;
pub mod model;
pub mod predict;
pub mod sampling;
pub mod scene;
pub mod synth;
pub mod validate;
