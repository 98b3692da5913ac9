//! The flags of `pedcast eval`.

use std::path::PathBuf;

use clap::{Args, ValueEnum};

use super::runtime::RuntimeArgs;
use crate::eval;

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum DataFormat {
    /// Tab-separated `frame ped_id x y`, frames stepping by 10 = 0.4 s; every *.txt of DIR.
    EthUcy,
    /// CSV `frame_id,agent_id,x,y,type_id` at 10 Hz (type 0 pedestrian, 1 vehicle); every *.txt/*.csv of DIR.
    Dut,
}

impl From<DataFormat> for eval::DataFormat {
    fn from(f: DataFormat) -> Self {
        match f {
            DataFormat::EthUcy => eval::DataFormat::EthUcy,
            DataFormat::Dut => eval::DataFormat::Dut,
        }
    }
}

#[derive(Debug, Clone, Args)]
pub struct EvalArgs {
    /// How the data files are written.
    #[arg(long, value_enum)]
    pub format: DataFormat,
    /// A folder of data files, or one file.
    #[arg(long)]
    pub data: PathBuf,
    /// Only files whose stem is in this comma-separated list (e.g. the DUT val clips).
    #[arg(long, value_delimiter = ',')]
    pub files: Vec<String>,
    /// Model to evaluate (a file stem of --models-dir) [default: the one `serve` makes the default].
    #[arg(long)]
    pub model: Option<String>,
    /// Samples drawn per pedestrian, the N of best-of-N ADE/FDE (1..=100).
    #[arg(long, default_value_t = 20)]
    pub samples: i64,
    /// Seed of the noise: window i draws from seed + i, so the same flags give the same numbers.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Also reduce each pedestrian's samples to at most this many modes (1..=6) and score them: minADE_K,
    /// minFDE_K, miss rate and brier-minFDE_K, Argoverse 2's definitions.
    #[arg(long, value_parser = clap::value_parser!(u8).range(1..=crate::modes::MAX_MODES as i64))]
    pub modes: Option<u8>,
    /// How samples become modes: `nms:RADIUS_M` (endpoint non-maximum suppression) or `kmeans`; the default is
    /// what the service answers with.
    #[arg(long, default_value_t = ReductionArg(crate::modes::SERVED))]
    pub reduction: ReductionArg,
    /// With --modes, also score the modes' probabilities at these temperatures (comma-separated), each with each
    /// of --distance-weights (default 0; temperature 1 and weight 0 = the raw shares): their calibration error and
    /// log loss, for fitting `pedcast.mode_temperature` and `pedcast.mode_distance_weight`.
    #[arg(long, value_delimiter = ',')]
    pub temperatures: Vec<f64>,
    #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
    pub distance_weights: Vec<f64>,
    #[command(flatten)]
    pub runtime: RuntimeArgs,
}

/// `--reduction`, parsed.
#[derive(Debug, Clone, Copy)]
pub struct ReductionArg(pub crate::modes::Reduction);

impl std::fmt::Display for ReductionArg {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self.0 {
            crate::modes::Reduction::KMeans => f.write_str("kmeans"),
            crate::modes::Reduction::EndpointNms { radius_m } => write!(f, "nms:{radius_m}"),
        }
    }
}

impl std::str::FromStr for ReductionArg {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        use crate::modes::Reduction;
        match s.split_once(':') {
            None if s == "kmeans" => Ok(ReductionArg(Reduction::KMeans)),
            Some(("nms", r)) => match r.parse::<f64>() {
                Ok(radius_m) if radius_m > 0.0 && radius_m.is_finite() => Ok(ReductionArg(Reduction::EndpointNms { radius_m })),
                _ => Err(format!("nms:{r}: the radius must be a positive number of metres")),
            },
            _ => Err(format!("{s:?}: expected kmeans or nms:RADIUS_M")),
        }
    }
}
