//! A selection of tracks as the contract's tensors (B = 1): centred on the mean pedestrian position at t0 (models
//! see only relative quantities; f32 keeps millimetres only near zero), agents in canonical order.

use super::limits::{Interactions, Work};
use super::tracks::Selection;
use crate::conflicts::{Plan, VehicleFuture};
use crate::contract::{OBS_LEN, PRED_LEN};
use crate::scene::{AgentId, Output, Skipped};

/// A plan as a model that reads plans takes it (contract v1.3): on the row of the vehicle whose id it names, or
/// on a row of its own after the observed vehicles (a vehicle the frames do not show: the planner's own).
#[derive(Debug, Clone, PartialEq)]
pub struct PlannedRow {
    /// The vehicle's row in `veh_obs`; None for a vehicle the frames do not show.
    pub row: Option<usize>,
    /// Its 12 positions, relative to the scene's origin.
    pub path: [[f32; 2]; PRED_LEN],
}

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
    /// The request's plans on the vehicle rows, for a model that reads them: those of observed vehicles in row
    /// order, then the others by id (so that the order of the plans in the request does not matter).
    pub planned: Vec<PlannedRow>,
}

impl SceneTensors {
    /// What the scene costs a model that pairs each pedestrian `with` those agents (`Work`).
    pub fn work(&self, with: Interactions) -> Work {
        let unseen = if with.plans { self.planned.iter().filter(|p| p.row.is_none()).count() } else { 0 };
        Work::of_scene(self.n(), self.num_vehicles + unseen, self.num_samples, with).with_conflicts(self.futures.len(), self.num_samples)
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
pub(super) fn tensors(sel: Selection, t0: f64, num_samples: u32, output: Output, futures: Vec<VehicleFuture>, plans: &[Plan]) -> SceneTensors {
    let Selection { pedestrians: peds, rows, vehicles, skipped, vehicle_texts, .. } = sel;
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
    let planned = planned_rows(plans, &vehicle_texts, origin);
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
        planned,
    }
}

/// `plans` (checked) on the rows of the vehicles of `texts` (their ids, in row order; the selection has them
/// whenever there are plans), the others after them by id.
fn planned_rows(plans: &[Plan], texts: &[String], origin: [f64; 2]) -> Vec<PlannedRow> {
    let path = |plan: &Plan| std::array::from_fn(|k| [(plan.path[k][0] - origin[0]) as f32, (plan.path[k][1] - origin[1]) as f32]);
    let mut rows: Vec<PlannedRow> = Vec::with_capacity(plans.len());
    for (row, text) in texts.iter().enumerate() {
        if let Some(plan) = plans.iter().find(|p| &p.id == text) {
            rows.push(PlannedRow { row: Some(row), path: path(plan) });
        }
    }
    let mut unseen: Vec<&Plan> = plans.iter().filter(|p| !texts.contains(&p.id)).collect();
    unseen.sort_by(|a, b| a.id.cmp(&b.id));
    rows.extend(unseen.into_iter().map(|plan| PlannedRow { row: None, path: path(plan) }));
    rows
}
