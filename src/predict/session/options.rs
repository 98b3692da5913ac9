//! What a session is opened with: its bounds, its options, and how its forecasts are seeded.

use std::time::Duration;

use crate::scene::OutputRequest;

/// The bounds of every session (`pedcast serve --session-*`, `--max-sessions`).
#[derive(Debug, Clone)]
pub struct SessionLimits {
    /// Sessions open at once in the process; counted apart from `--max-in-flight`, which counts forecasts.
    pub max_sessions: usize,
    pub max_scenes: usize,
    /// History (as `held_bytes` counts it) and online-scoring buffers held by one session.
    pub max_bytes: usize,
    /// A scene without a frame for this long is ended; a session that receives nothing for this long ends.
    pub idle_timeout: Duration,
    /// A session ends at this age, as a connection does at its maximum age, so that long runs rebalance.
    pub max_lifetime: Duration,
}

impl SessionLimits {
    pub const DEFAULT: SessionLimits = SessionLimits {
        max_sessions: 64,
        max_scenes: 256,
        max_bytes: 64 << 20,
        idle_timeout: Duration::from_secs(30),
        max_lifetime: Duration::from_secs(3600),
    };
}

impl Default for SessionLimits {
    fn default() -> Self {
        Self::DEFAULT
    }
}

/// How a session seeds its forecasts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum SeedPolicy {
    /// Each forecast its own seed, `seed_for(base, scene_id, t0)`.
    #[default]
    PerForecast,
    /// Every forecast the base seed.
    Fixed,
}

/// What a client opens a session with: the options of every forecast it will ask.
#[derive(Debug, Clone, Default)]
pub struct SessionOptions {
    pub model: Option<String>,
    pub num_samples: Option<i64>,
    /// Drawn by the server when absent.
    pub seed: Option<u64>,
    pub seed_policy: SeedPolicy,
    pub output: Option<OutputRequest>,
    /// Score each forecast against the frames that follow it (`online`); absent = on.
    pub online_scoring: Option<bool>,
}

/// The seed of the forecast of scene `scene_id` at t0 (the time of its last frame) under base seed `base`:
/// SplitMix64 of `base` XOR the FNV-1a 64 hash of the id's UTF-8 bytes XOR the bits of t0 as an IEEE 754 double.
/// Clients can compute it; every answer also carries it.
pub fn seed_for(base: u64, scene_id: &str, t0: f64) -> u64 {
    let mut hash: u64 = 0xcbf2_9ce4_8422_2325;
    for byte in scene_id.bytes() {
        hash = (hash ^ u64::from(byte)).wrapping_mul(0x0000_0100_0000_01b3);
    }
    splitmix64(base ^ hash ^ t0.to_bits())
}

pub(super) fn splitmix64(x: u64) -> u64 {
    let mut z = x.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}
