//! What a scene may hold (`Limits`, the server's `--max-*` flags) and what it costs a model (`Work`).

use crate::error::PredictError;

/// What the model a scene goes to makes of it, for the scene's cost: the model's name, whom it pairs each
/// pedestrian with, and (called only when the scene costs too much) the loaded models that would cost less.
pub struct Costing<'a> {
    pub model: &'a str,
    pub with: Interactions,
    pub neighbourhood_models: &'a dyn Fn() -> Vec<String>,
}

/// Coordinates beyond ±this many metres are not a street scene (and f64 keeps 0.1 mm far beyond it).
pub const COORD_LIMIT_M: f64 = 1e5;

#[derive(Debug, Clone)]
pub struct Limits {
    pub max_frames: usize,
    pub max_agents_per_frame: usize,
    pub max_pedestrians: usize,
    pub max_vehicles: usize,
    pub max_batch_scenes: usize,
    /// Longest interval between two observations of an agent that is bridged by interpolation; at a longer gap
    /// the track breaks (a pedestrian's earlier observations are not used, a vehicle is masked in the gap).
    pub max_gap_s: f64,
    /// Most pairs of agents a model may look at in one scene (`Work::pairs`): what the pairwise models' memory
    /// grows with (docs/operations.md, "Memory").
    pub max_scene_pairs: u64,
    /// Most pair-samples one scene may ask for (`Work::pair_samples`): what the per-sample social models' time and
    /// memory grow with (social-lstm).
    pub max_scene_cost: u64,
}

impl Limits {
    /// A scene of `pedestrians` predicted and `vehicles` seen within the limits, and with `costing` its `work`
    /// for that model too (`Work::check`).
    pub(super) fn check_scene(&self, pedestrians: usize, vehicles: usize, work: Option<Work>, costing: Option<&Costing>) -> Result<(), PredictError> {
        if pedestrians > self.max_pedestrians {
            return Err(PredictError::TooManyPedestrians { count: pedestrians, limit: self.max_pedestrians });
        }
        if vehicles > self.max_vehicles {
            return Err(PredictError::TooManyVehicles { count: vehicles, limit: self.max_vehicles });
        }
        match (work, costing) {
            (Some(work), Some(costing)) => work.check(costing.model, self, costing.neighbourhood_models),
            _ => Ok(()),
        }
    }

    /// The server's defaults (`pedcast serve --help` shows the same numbers, taken from here).
    pub const DEFAULT: Limits = Limits {
        max_frames: 600,
        max_agents_per_frame: 4096,
        max_pedestrians: 2048,
        max_vehicles: 512,
        max_batch_scenes: 64,
        max_gap_s: 2.0,
        max_scene_pairs: 262_144,
        max_scene_cost: 3_000_000,
    };
}

impl Default for Limits {
    fn default() -> Self {
        Self::DEFAULT
    }
}

/// Which agents of a kind a model pairs each pedestrian with: none, every one, or its k nearest (contract v1.2,
/// a neighbourhood model: N·k pairs instead of N²).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Partners {
    None,
    All,
    Nearest(usize),
}

impl Partners {
    /// From a model's `uses_*` flag and its neighbour count (0: all).
    pub const fn of(used: bool, neighbours: usize) -> Partners {
        match (used, neighbours) {
            (false, _) => Partners::None,
            (true, 0) => Partners::All,
            (true, k) => Partners::Nearest(k),
        }
    }

    fn count(self, agents: u64) -> u64 {
        match self {
            Partners::None => 0,
            Partners::All => agents,
            Partners::Nearest(k) => agents.min(k as u64),
        }
    }
}

/// The agents a model pairs each pedestrian with (`ModelInfo::interactions`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Interactions {
    pub pedestrians: Partners,
    pub vehicles: Partners,
    /// Whether the model reads plans: a planned vehicle the frames do not show is then one more vehicle.
    pub plans: bool,
}

impl Interactions {
    /// A full-pair model's: every pedestrian (if social) and every vehicle (if it uses them).
    pub const fn all(social: bool, vehicles: bool) -> Interactions {
        Interactions { pedestrians: Partners::of(social, 0), vehicles: Partners::of(vehicles, 0), plans: false }
    }
}

/// What a scene costs a model: the agent pairs it looks at (each pedestrian with every pedestrian, or its k
/// nearest, if it is social; likewise with the vehicles if it uses them) and those times the samples. Time and
/// memory of the interaction models grow with these; a model without interactions costs one unit per
/// pedestrian and sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Work {
    pub pedestrians: u64,
    /// Agents each pedestrian is paired with.
    pub partners: u64,
    pub pairs: u64,
    pub pair_samples: u64,
}

impl Work {
    pub fn of_scene(pedestrians: usize, vehicles: usize, num_samples: u32, with: Interactions) -> Work {
        let n = pedestrians as u64;
        let partners = with.pedestrians.count(n) + with.vehicles.count(vehicles as u64);
        let pairs = n * partners;
        Work { pedestrians: n, partners, pairs, pair_samples: num_samples as u64 * pairs.max(n) }
    }

    /// What raw tensors of B scenes with N pedestrians, M vehicles and S samples each cost (the Open Inference
    /// Protocol's `infer`, `v2`): B scenes' pairs, times the samples, as `of` counts them for one scene (every
    /// vehicle counts, masked or not: the model looks at all M).
    pub fn of_sizes(b: usize, n: usize, m: usize, s: usize, with: Interactions) -> Work {
        let (b, n, m, s) = (b as u64, n as u64, m as u64, s as u64);
        let partners = with.pedestrians.count(n) + with.vehicles.count(m);
        let pedestrians = b.saturating_mul(n);
        let pairs = pedestrians.saturating_mul(partners);
        Work { pedestrians, partners, pairs, pair_samples: s.saturating_mul(pairs.max(pedestrians)) }
    }

    /// The scene's work with its pedestrians also scored against `futures` vehicle futures (`output.conflicts`):
    /// each pedestrian × future is one more pair, and costs its samples.
    pub fn with_conflicts(self, futures: usize, num_samples: u32) -> Work {
        let pairs = self.pairs + self.pedestrians * futures as u64;
        Work { partners: self.partners + futures as u64, pairs, pair_samples: num_samples as u64 * pairs.max(self.pedestrians), ..self }
    }

    /// Within `max_scene_pairs` and `max_scene_cost`, or the error that says which, by how much, and what to do
    /// instead: `neighbourhood_models` (called only then) names the loaded models that pair each pedestrian with
    /// its nearest agents only, which a crowd costs far less.
    pub fn check(&self, model: &str, limits: &Limits, neighbourhood_models: impl FnOnce() -> Vec<String>) -> Result<(), PredictError> {
        let too_many_pairs = self.pairs > limits.max_scene_pairs;
        if !too_many_pairs && self.pair_samples <= limits.max_scene_cost {
            return Ok(());
        }
        let others: Vec<String> = neighbourhood_models().into_iter().filter(|m| m != model).collect();
        let instead = match others.is_empty() {
            true => String::new(),
            false => format!(", or use a neighbourhood model, which pairs each pedestrian with its nearest agents only ({})", others.join(", ")),
        };
        Err(match too_many_pairs {
            true => PredictError::TooManyPairs {
                model: model.to_string(),
                pairs: self.pairs,
                limit: limits.max_scene_pairs,
                pedestrians: self.pedestrians,
                partners: self.partners,
                instead,
            },
            false => PredictError::SceneTooCostly {
                model: model.to_string(),
                cost: self.pair_samples,
                limit: limits.max_scene_cost,
                units: self.pairs.max(self.pedestrians),
                instead,
            },
        })
    }
}
