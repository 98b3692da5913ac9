//! Which models answer a scene batched with others with the bits they answer it alone: the table
//! `models/batching.json`, read with the models folder. `pedcast batching --write` makes it, by running every
//! model on the grid of `predict::exactness`; `tests/it/execution.rs` runs that grid again on the shipped files and
//! holds the table to it. An entry counts only for the file version it was measured on, the ONNX Runtime it was
//! measured with and the instruction sets of the CPU it ran on (ONNX Runtime picks its kernels by them, and other
//! kernels may round otherwise): a changed file, a file not in the table, another ONNX Runtime or another kind of
//! CPU is not batched by default (docs/configuration.md, "Batching"). The file holds one table per kind of CPU measured (the
//! first format, a single table, still reads); `pedcast batching --write` replaces this kind's and keeps the others.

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

/// `models/batching.json`: a table per kind of CPU (and ONNX Runtime) measured.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(untagged)]
pub enum BatchingFile {
    Tables {
        tables: Vec<BatchingTable>,
    },
    /// The first format: one table.
    One(BatchingTable),
}

impl BatchingFile {
    /// What `path` holds; none when it does not exist.
    pub fn load(path: &Path) -> Result<Option<BatchingFile>, String> {
        match std::fs::read(path) {
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
            Err(e) => Err(format!("cannot read it: {e}")),
            Ok(bytes) => serde_json::from_slice(&bytes).map(Some).map_err(|e| format!("not a batching table: {e}")),
        }
    }

    pub fn tables(self) -> Vec<BatchingTable> {
        match self {
            BatchingFile::Tables { tables } => tables,
            BatchingFile::One(table) => vec![table],
        }
    }

    /// The file with `table` in place of any measured with its ONNX Runtime on its kind of CPU, the others kept.
    pub fn with(self, table: BatchingTable) -> BatchingFile {
        let mut tables: Vec<BatchingTable> = self.tables().into_iter().filter(|t| (&t.onnxruntime, &t.cpu) != (&table.onnxruntime, &table.cpu)).collect();
        tables.push(table);
        tables.sort_by(|a, b| (&a.cpu, &a.onnxruntime).cmp(&(&b.cpu, &b.onnxruntime)));
        BatchingFile::Tables { tables }
    }
}

impl BatchingTable {
    /// The table of the models folder `dir` for this ONNX Runtime and kind of CPU; where the file has none for
    /// them, its first (whose entries then count for nothing: nothing is batched by default), logged as a warning;
    /// none when the file is absent or unreadable, which is logged as an error: the server still serves, each scene
    /// alone, and `pedcast batching --write` can write a new one.
    pub fn read(dir: &Path) -> Option<BatchingTable> {
        let path = dir.join(FILE);
        let tables = match BatchingFile::load(&path) {
            Ok(file) => file?.tables(),
            Err(e) => {
                tracing::error!(table = %path.display(), "{e}; no model is batched by default");
                return None;
            }
        };
        if let Some(here) = tables.iter().find(|t| t.measured_here()) {
            return Some(here.clone());
        }
        let measured: Vec<String> = tables.iter().map(|t| format!("{} on {}", t.onnxruntime, t.cpu)).collect();
        tracing::warn!(table = %path.display(), onnxruntime = ORT_VERSION, cpu = %cpu_features(), measured = ?measured, "the batching table was measured with other ONNX Runtimes or CPUs only: no model is batched by default");
        tables.into_iter().next()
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
    fn the_table_for_this_cpu_is_read_among_others_and_the_first_format_still_reads() {
        let entry = BatchingEntry { version: "v1".into(), exact: true, largest_difference_m: 0.0 };
        let here = BatchingTable { onnxruntime: ORT_VERSION.into(), cpu: cpu_features(), grid: "g".into(), models: [("a".to_string(), entry)].into() };
        let elsewhere = BatchingTable { cpu: "riscv64".into(), models: Default::default(), ..here.clone() };
        let dir = tempfile::tempdir().unwrap();
        let write = |file: &BatchingFile| std::fs::write(dir.path().join(FILE), serde_json::to_vec(file).unwrap()).unwrap();
        write(&BatchingFile::One(elsewhere.clone()).with(here.clone()));
        assert_eq!(BatchingTable::read(dir.path()), Some(here.clone()));
        write(&BatchingFile::One(elsewhere.clone()));
        let read = BatchingTable::read(dir.path()).unwrap();
        assert!(!read.exact(&info("a", "v1")) && read == elsewhere, "another CPU's table batches nothing");
        // Measuring again replaces this kind's table and keeps the others'.
        let again = BatchingTable { grid: "g2".into(), ..here.clone() };
        let tables = BatchingFile::One(elsewhere.clone()).with(here).with(again.clone()).tables();
        assert_eq!(tables.len(), 2);
        assert!(tables.contains(&again) && tables.contains(&elsewhere));
    }

    #[test]
    fn a_missing_or_broken_table_batches_nothing() {
        let dir = tempfile::tempdir().unwrap();
        assert!(BatchingTable::read(dir.path()).is_none());
        std::fs::write(dir.path().join(FILE), b"{not json").unwrap();
        assert!(BatchingTable::read(dir.path()).is_none());
    }
}
