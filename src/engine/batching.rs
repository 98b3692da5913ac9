//! Which models answer a scene batched with others with the bits they answer it alone: the table
//! `models/batching.json`, read with the models folder. `pedcast batching --write` makes it, by running every
//! model on the grid of `predict::exactness`; `tests/execution.rs` runs that grid again on the shipped files and
//! holds the table to it. An entry counts only for the file version it was measured on and for the ONNX Runtime
//! it was measured with: a changed file, a file not in the table, or another ONNX Runtime is not batched by
//! default (README, "Batching").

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
    /// The table of the models folder `dir`; none (nothing is batched by default) when the file is absent, and
    /// an error when it is there but unreadable, so that a broken table is not taken silently for "no batching".
    pub fn read(dir: &Path) -> anyhow::Result<Option<BatchingTable>> {
        let path = dir.join(FILE);
        match std::fs::read(&path) {
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
            Err(e) => Err(anyhow::anyhow!("cannot read {}: {e}", path.display())),
            Ok(bytes) => serde_json::from_slice(&bytes).map(Some).map_err(|e| anyhow::anyhow!("{} is not a batching table: {e}", path.display())),
        }
    }

    /// Whether the table says `info`'s file, as loaded here, is exact.
    pub fn exact(&self, info: &ModelInfo) -> bool {
        self.onnxruntime == ORT_VERSION && self.models.get(&info.name).is_some_and(|e| e.version == info.version && e.exact)
    }
}
