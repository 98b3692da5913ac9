//! Does a model answer a scene batched with others with the bits it answers it alone? Measured on one fixed grid
//! of batch compositions, which `pedcast batching --write` runs on every model to make models/batching.json (the
//! table the server's default batching follows, `engine::batching`), and `tests/it/execution.rs` runs again on the
//! shipped files to hold the table to it.

use super::Predictor;
use crate::error::PredictError;
use crate::scene::{Forecast, PredictRequest};
use crate::synth::{self, SynthOptions};

/// What `grid` is, written into the table.
pub const GRID: &str = "11 scenes of 20 samples (8 synthetic of 1 to 30 pedestrians and 0 to 10 vehicles; coincident \
pedestrians; a crowd standing still; a pedestrian 1 km from the others), each alone and in batches of the first k and \
of the last k in reverse order, k = 2 to 8";

/// How a model's batched answers compare with its answers alone on the grid.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Exactness {
    /// Every scene of every composition got the bits it gets alone.
    pub exact: bool,
    /// The largest difference of a coordinate, metres (0 when exact).
    pub largest_difference_m: f64,
}

/// The grid's scenes for `model`, with their seeds.
pub fn grid(model: &str) -> Vec<PredictRequest> {
    let sizes = [(12, 6), (3, 0), (20, 2), (1, 1), (7, 3), (30, 10), (2, 1), (5, 4)];
    let mut scenes: Vec<PredictRequest> = sizes.iter().zip(1..).map(|(&(peds, vehs), seed)| scene(peds, vehs, seed)).collect();
    let mut coincident = scene(6, 2, 11);
    let mut standing = scene(9, 3, 12);
    let mut far = scene(4, 2, 13);
    let first_pedestrian = |f: &crate::scene::Frame| f.agents.iter().find(|a| a.kind == "pedestrian").map(|a| (a.x, a.y));
    for f in &mut coincident.frames {
        let Some((x, y)) = first_pedestrian(f) else { continue };
        for a in f.agents.iter_mut().filter(|a| a.kind == "pedestrian").take(4) {
            (a.x, a.y) = (x, y);
        }
    }
    let last = standing.frames.last().cloned().expect("frames");
    for f in &mut standing.frames {
        f.agents.clone_from(&last.agents);
    }
    for f in &mut far.frames {
        if let Some(a) = f.agents.iter_mut().find(|a| a.kind == "pedestrian") {
            a.x += 1000.0;
        }
    }
    scenes.extend([coincident, standing, far]);
    for s in &mut scenes {
        s.model = Some(model.to_string());
    }
    scenes
}

fn scene(pedestrians: usize, vehicles: usize, seed: u64) -> PredictRequest {
    let mut req = synth::scene(&SynthOptions { pedestrians, vehicles, seed, hz: 2.5, history_s: 2.8, t0: 1000.0, num_samples: 20 });
    req.seed = Some(seed);
    req
}

impl Predictor {
    /// `model` on the grid (`grid`): every scene alone, then every composition as one batched run.
    pub fn batching_exactness(&self, model: &str) -> Result<Exactness, PredictError> {
        let scenes = grid(model);
        let alone: Vec<Forecast> = scenes.iter().map(|s| self.predict_blocking(s)).collect::<Result<_, _>>()?;
        let mut largest = 0.0f64;
        let mut exact = true;
        for k in 2..=8 {
            let first: Vec<usize> = (0..k).collect();
            let last_reversed: Vec<usize> = (scenes.len() - k..scenes.len()).rev().collect();
            for members in [first, last_reversed] {
                let batch: Vec<PredictRequest> = members.iter().map(|&i| scenes[i].clone()).collect();
                for (got, &i) in self.predict_blocking_batched(&batch).into_iter().zip(&members) {
                    let (same, difference) = compare(&got?, &alone[i]);
                    exact &= same;
                    largest = largest.max(difference);
                }
            }
        }
        Ok(Exactness { exact, largest_difference_m: largest })
    }
}

/// (the same bits, the largest coordinate difference) of two forecasts of one scene.
fn compare(a: &Forecast, b: &Forecast) -> (bool, f64) {
    let mut same = a.pedestrians.len() == b.pedestrians.len();
    let mut largest = 0.0f64;
    for (pa, pb) in a.pedestrians.iter().zip(&b.pedestrians) {
        same &= pa.id == pb.id && pa.samples.len() == pb.samples.len();
        for (ta, tb) in pa.samples.iter().zip(&pb.samples).chain([(&pa.mean, &pb.mean)]) {
            for (xa, xb) in ta.iter().flatten().zip(tb.iter().flatten()) {
                same &= xa.to_bits() == xb.to_bits();
                largest = largest.max((xa - xb).abs());
            }
        }
    }
    (same, largest)
}
