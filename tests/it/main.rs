//! The integration tests, one binary: one link of the crate and its dependencies instead of one a file, and one
//! pool of test threads kept busy by every file's tests instead of one file's at a time (docs/development.md, "Tests"). Each
//! module is one subject; a module's tests that run the server in this process sit in its `in_process` module,
//! which is what `make check` runs (`cargo test --test it in_process::`). The tests that must have the machine to
//! themselves are in tests/alone.

mod common;
#[path = "../../fuzz/src/lib.rs"]
mod fuzz_checks;

mod answers;
mod api;
mod attacks;
mod av2;
mod cli;
mod compression;
mod conflicts;
mod conformance;
mod docs;
mod execution;
mod fuzz_corpus;
mod grpc;
mod grpc_clients;
mod hardening;
mod helpers;
mod layers;
mod online;
mod openapi;
mod operations;
mod parity;
mod plans;
mod python_client;
mod readme;
mod reload;
mod security;
mod session;
mod soak;
mod sumo;
mod telemetry;
mod v2;
mod viewer;
