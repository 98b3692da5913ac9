//! Model contract v1 (models/README.md) in one place: the time grid every model sees and answers on, and the
//! names and ranks of the graph's inputs and output. Validation builds tensors to it, the registry checks files
//! against it, the evaluator windows datasets by it; training mirrors it in `training/pedcast_train/contract.py`.

/// The contract versions a model file may declare in its `pedcast.contract` metadata: v1, and v1.1, which adds
/// `pedcast.scene_noise_dim` (the last components of each noise row drawn once per sample of the scene) and
/// `pedcast.joint` (sample s of every pedestrian is one world), and v1.2, which adds `pedcast.neighbours` and
/// `pedcast.vehicle_neighbours` (how many nearest agents each pedestrian's interactions see), and v1.3: v1.2 (its
/// neighbour keys optional) plus optional parts, each declared by its own key, the first the vehicles' plans.
pub const VERSIONS: [&str; 4] = ["1", VERSION_SCENE_NOISE, VERSION_NEIGHBOURS, VERSION_OPTIONAL];
pub const VERSION_SCENE_NOISE: &str = "1.1";
pub const VERSION_NEIGHBOURS: &str = "1.2";
pub const VERSION_OPTIONAL: &str = "1.3";
/// Observed steps a model sees: t0 − 0.4·k s, k = 7…0.
pub const OBS_LEN: usize = 8;
/// Predicted steps: t0 + 0.4·k s, k = 1…12.
pub const PRED_LEN: usize = 12;
/// The 12 forecast positions of one pedestrian, [12][2]; fixed-size, so that a forecast of S samples takes one
/// allocation per pedestrian, not S + 1.
pub type Track = [[f64; 2]; PRED_LEN];
/// Seconds between steps (2.5 Hz).
pub const DT: f64 = 0.4;
/// History the observed steps span: t0 − 2.8 s … t0.
pub const HISTORY_S: f64 = DT * (OBS_LEN - 1) as f64;

/// The graph's inputs, by name, with their rank: `ped_obs [B, N, 8, 2]`, `ped_mask [B, N]`,
/// `veh_obs [B, M, 8, 2]`, `veh_mask [B, M, 8]`, `noise [B, S, N, K]`.
pub const INPUTS: [(&str, usize); 5] = [("ped_obs", 4), ("ped_mask", 2), ("veh_obs", 4), ("veh_mask", 3), ("noise", 4)];
/// v1.3's plan inputs, declared by `pedcast.uses_plans`: `veh_future [B, M, 12, 2]`, each vehicle's planned
/// positions at the steps of `pred`, and `veh_future_mask [B, M, 12]`, 1 where a plan gives that step.
pub const PLAN_INPUTS: [(&str, usize); 2] = [("veh_future", 4), ("veh_future_mask", 3)];
/// v1.3's neighbour inputs, declared by `pedcast.neighbour_input`: `ped_neighbours [B, N, W]` and
/// `veh_neighbours [B, N, W_v]`, int64, the agents each pedestrian's interactions see, which the engine fills
/// (`engine::neighbours`), -1 where a row has fewer.
pub const NEIGHBOUR_INPUTS: [(&str, usize); 2] = [("ped_neighbours", 3), ("veh_neighbours", 3)];
/// The graph's one output, `pred [B, S, N, 12, 2]`.
pub const OUTPUT: &str = "pred";

/// The observation times for a scene whose last frame is at `t0`, oldest first.
pub fn observation_times(t0: f64) -> [f64; OBS_LEN] {
    std::array::from_fn(|k| t0 - DT * (OBS_LEN - 1 - k) as f64)
}

/// The forecast times, t0 + 0.4·k for k = 1…12, rounded to the microsecond so that they print short.
pub fn horizon(t0: f64) -> Vec<f64> {
    (1..=PRED_LEN).map(|k| ((t0 + DT * k as f64) * 1e6).round() / 1e6).collect()
}

/// `v` in units of 0.1 mm (the precision of every coordinate pedcast answers with), rounded half away from zero,
/// or None far beyond any scene. A truncating cast of v·1e4 ± 0.5 is one instruction; `f64::round` is a libm call
/// on baseline x86-64, three per coordinate.
#[inline]
pub fn tenth_mm(v: f64) -> Option<i64> {
    let scaled = v * 1e4;
    (scaled.abs() < 1e15).then(|| (scaled + if scaled < 0.0 { -0.5 } else { 0.5 }) as i64)
}

/// `v` rounded to 0.1 mm.
#[inline]
pub fn round_tenth_mm(v: f64) -> f64 {
    tenth_mm(v).map_or(v, |i| i as f64 / 1e4)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_grid_ends_at_t0_and_spans_the_history() {
        let times = observation_times(10.0);
        assert_eq!(times[OBS_LEN - 1], 10.0);
        assert!((times[0] - (10.0 - HISTORY_S)).abs() < 1e-12);
        assert_eq!(horizon(10.0).first(), Some(&10.4));
        assert_eq!(horizon(10.0).last(), Some(&14.8));
    }

    #[test]
    fn rounding_is_to_a_tenth_of_a_millimetre_half_away_from_zero() {
        assert_eq!(round_tenth_mm(1.23456), 1.2346);
        assert_eq!(round_tenth_mm(-1.23455), -1.2346);
        assert_eq!(round_tenth_mm(0.00004), 0.0);
        assert_eq!(tenth_mm(-0.00005), Some(-1));
        assert_eq!(round_tenth_mm(3.1e20), 3.1e20);
    }
}
