//! A selection of tracks as the contract's tensors (B = 1): centred on the mean pedestrian position at t0 (models
//! see only relative quantities; f32 keeps millimetres only near zero), agents in canonical order.

use super::limits::{Interactions, Work};
use super::tracks::Selection;
use crate::conflicts::VehicleFuture;
use crate::contract::OBS_LEN;
use crate::scene::{AgentId, Output, Skipped};

/// One scene ready for the model (B = 1). Positions are relative to `origin`.
#[derive(Debug, Clone, PartialEq)]
pub struct SceneTensors {
    pub t0: f64,
    pub origin: [f64; 2],
    pub num_samples: u32,
    pub ped_ids: Vec<AgentId>,
    pub observed_steps: Vec<u8>,
    /// For each pedestrian in the order the client listed them (first appearance), its row in the tensors, which
    /// are in canonical order.
    pub listed: Vec<usize>,
    /// [N, 8, 2]
    pub ped_obs: Vec<f32>,
    /// [M, 8, 2], M ≥ 1: a scene without vehicles carries one masked dummy, as the contract asks.
    pub veh_obs: Vec<f32>,
    /// [M, 8]
    pub veh_mask: Vec<f32>,
    /// Real vehicles (M minus the dummy, if any).
    pub num_vehicles: usize,
    pub skipped: Vec<Skipped>,
    /// What the answer carries besides the means.
    pub output: Output,
    /// With `output.conflicts`: the vehicle futures each pedestrian's samples are scored against, in the caller's
    /// frame (`plans::futures`).
    pub futures: Vec<VehicleFuture>,
}

impl SceneTensors {
    /// What the scene costs a model that pairs each pedestrian `with` those agents (`Work`).
    pub fn work(&self, with: Interactions) -> Work {
        Work::of_scene(self.n(), self.num_vehicles, self.num_samples, with).with_conflicts(self.futures.len(), self.num_samples)
    }

    pub fn n(&self) -> usize {
        self.ped_ids.len()
    }
    pub fn m(&self) -> usize {
        self.veh_mask.len() / OBS_LEN
    }
}

/// The contract's tensors, centred on the mean pedestrian position at t0, agents in canonical order, with what
/// the answer carries and the futures its conflicts are scored against.
pub(super) fn tensors(sel: Selection, t0: f64, num_samples: u32, output: Output, futures: Vec<VehicleFuture>) -> SceneTensors {
    let Selection { pedestrians: peds, rows, vehicles, skipped, .. } = sel;
    // Answers list pedestrians as the client did: response position r is model row `listed[r]`.
    let mut listed = vec![0; rows.len()];
    for (row, &p) in rows.iter().enumerate() {
        listed[p] = row;
    }
    let origin = if peds.is_empty() {
        [0.0, 0.0]
    } else {
        let n = peds.len() as f64;
        let sx: f64 = rows.iter().map(|&p| peds[p].1[OBS_LEN - 1][0]).sum();
        let sy: f64 = rows.iter().map(|&p| peds[p].1[OBS_LEN - 1][1]).sum();
        [sx / n, sy / n]
    };
    let mut ped_obs = Vec::with_capacity(peds.len() * OBS_LEN * 2);
    for &p in &rows {
        for q in &peds[p].1 {
            ped_obs.push((q[0] - origin[0]) as f32);
            ped_obs.push((q[1] - origin[1]) as f32);
        }
    }
    let m = vehicles.len().max(1);
    let mut veh_obs = vec![0f32; m * OBS_LEN * 2];
    let mut veh_mask = vec![0f32; m * OBS_LEN];
    for (j, (_, (pos, mask))) in vehicles.iter().enumerate() {
        for k in 0..OBS_LEN {
            if mask[k] {
                veh_obs[(j * OBS_LEN + k) * 2] = (pos[k][0] - origin[0]) as f32;
                veh_obs[(j * OBS_LEN + k) * 2 + 1] = (pos[k][1] - origin[1]) as f32;
                veh_mask[j * OBS_LEN + k] = 1.0;
            }
        }
    }
    SceneTensors {
        t0,
        origin,
        num_samples,
        ped_ids: rows.iter().map(|&p| peds[p].0.clone()).collect(),
        observed_steps: rows.iter().map(|&p| peds[p].2).collect(),
        listed,
        ped_obs,
        veh_obs,
        veh_mask,
        num_vehicles: vehicles.len(),
        skipped,
        output,
        futures,
    }
}
