//! Which models answer a scene batched with others with the bits they answer it alone: the table
//! `models/batching.json`, read with the models folder. `pedcast batching --write` makes it, by running every
//! model on the grid of `predict::exactness`; `tests/execution.rs` runs that grid again on the shipped files and
//! holds the table to it. An entry counts only for the file version it was measured on, the ONNX Runtime it was
//! measured with and the instruction sets of the CPU it ran on (ONNX Runtime picks its kernels by them, and other
//! kernels may round otherwise): a changed file, a file not in the table, another ONNX Runtime or another kind of
//! CPU is not batched by default (README, "Batching").

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};

use super::onnx::ORT_VERSION;
use super::ModelInfo;

pub const FILE: &str = "batching.json";

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct BatchingTable {
    /// The ONNX Runtime version the entries were measured with.
    pub onnxruntime: String,
    /// The instruction sets of the CPU they were measured on (`cpu_features`).
    pub cpu: String,
    /// What the grid is (`predict::exactness::GRID`).
    pub grid: String,
    pub models: BTreeMap<String, BatchingEntry>,
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct BatchingEntry {
    /// The file version (`ModelInfo::version`) measured.
    pub version: String,
    /// Every scene of every composition got the bits it gets alone.
    pub exact: bool,
    /// The largest difference between a batched and a lone answer, metres (0 when exact).
    pub largest_difference_m: f64,
}

impl BatchingTable {
    /// The table of the models folder `dir`; none (nothing is batched by default) when the file is absent or
    /// unreadable, which is logged as an error: the server still serves, each scene alone, and `pedcast batching
    /// --write` can write a new one.
    pub fn read(dir: &Path) -> Option<BatchingTable> {
        let path = dir.join(FILE);
        let table = match std::fs::read(&path) {
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return None,
            Err(e) => Err(format!("cannot read it: {e}")),
            Ok(bytes) => serde_json::from_slice::<BatchingTable>(&bytes).map_err(|e| format!("not a batching table: {e}")),
        };
        match table {
            Ok(t) if !t.measured_here() => {
                tracing::warn!(table = %path.display(), onnxruntime = %t.onnxruntime, cpu = %t.cpu, "the batching table was measured with another ONNX Runtime or CPU: no model is batched by default");
                Some(t)
            }
            Ok(t) => Some(t),
            Err(e) => {
                tracing::error!(table = %path.display(), "{e}; no model is batched by default");
                None
            }
        }
    }

    /// Whether the table says `info`'s file, as loaded here, is exact.
    pub fn exact(&self, info: &ModelInfo) -> bool {
        self.measured_here() && self.models.get(&info.name).is_some_and(|e| e.version == info.version && e.exact)
    }

    /// Measured with this ONNX Runtime on a CPU with these instruction sets.
    pub fn measured_here(&self) -> bool {
        self.onnxruntime == ORT_VERSION && self.cpu == cpu_features()
    }
}

/// The instruction sets ONNX Runtime's CPU kernels are chosen by, as one string: the architecture and, on x86-64,
/// which of AVX, AVX2, FMA and the AVX-512 sets the CPU has.
pub fn cpu_features() -> String {
    #[allow(unused_mut)]
    let mut features = vec![std::env::consts::ARCH];
    #[cfg(target_arch = "x86_64")]
    {
        let detected = [
            ("avx", std::arch::is_x86_feature_detected!("avx")),
            ("avx2", std::arch::is_x86_feature_detected!("avx2")),
            ("fma", std::arch::is_x86_feature_detected!("fma")),
            ("avx512f", std::arch::is_x86_feature_detected!("avx512f")),
            ("avx512bw", std::arch::is_x86_feature_detected!("avx512bw")),
            ("avx512dq", std::arch::is_x86_feature_detected!("avx512dq")),
            ("avx512vl", std::arch::is_x86_feature_detected!("avx512vl")),
        ];
        features.extend(detected.iter().filter(|(_, on)| *on).map(|(name, _)| *name));
    }
    features.join(" ")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn info(name: &str, version: &str) -> ModelInfo {
        serde_json::from_value(serde_json::json!({
            "name": name, "version": version, "description": "", "uses_vehicles": true, "uses_social": true,
            "stochastic": true, "obs_len": 8, "pred_len": 12, "dt": 0.4, "trained_on": "none", "noise_dim": 24,
            "mode_temperature": 1.0, "mode_distance_weight": 0.0, "scene_noise_dim": 0, "joint": false,
            "neighbours": 0, "vehicle_neighbours": 0
        }))
        .unwrap()
    }

    #[test]
    fn an_entry_holds_only_for_its_file_version_onnx_runtime_and_cpu() {
        let entry = |exact| BatchingEntry { version: "v1".into(), exact, largest_difference_m: 0.0 };
        let here = BatchingTable {
            onnxruntime: ORT_VERSION.into(),
            cpu: cpu_features(),
            grid: String::new(),
            models: [("a".to_string(), entry(true)), ("b".to_string(), entry(false))].into(),
        };
        assert!(here.exact(&info("a", "v1")));
        assert!(!here.exact(&info("b", "v1")), "measured inexact");
        assert!(!here.exact(&info("a", "v2")), "another file version");
        assert!(!here.exact(&info("c", "v1")), "not in the table");
        let elsewhere = BatchingTable { cpu: "riscv64".into(), ..here.clone() };
        assert!(!elsewhere.exact(&info("a", "v1")), "another CPU");
        let other_ort = BatchingTable { onnxruntime: "0.0.0".into(), ..here };
        assert!(!other_ort.exact(&info("a", "v1")), "another ONNX Runtime");
    }

    #[test]
    fn a_missing_or_broken_table_batches_nothing() {
        let dir = tempfile::tempdir().unwrap();
        assert!(BatchingTable::read(dir.path()).is_none());
        std::fs::write(dir.path().join(FILE), b"{not json").unwrap();
        assert!(BatchingTable::read(dir.path()).is_none());
    }
}
