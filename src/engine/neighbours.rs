//! The neighbours a file with `pedcast.neighbour_input` is given (contract v1.3, models/README.md): for each
//! pedestrian, what the in-graph selection of v1.2 keeps (`nearest` in training/pedcast_train/interactions.py,
//! whose `neighbour_indices` is the reference), found on a grid instead of from every pair's distance, so that a
//! crowd costs N·k, not N² (issue 45).
//!
//! The rule, per pedestrian i of a scene: the key of a candidate is its squared float32 distance from i's last
//! observed position (pedestrians: the other's last observed position, i itself among them at 0; vehicles: where
//! the vehicle was last observed, vehicles never observed being no candidates). Kept: every candidate whose key is
//! at most the `want`-th smallest (`want` = k + 1 for pedestrians, i included, and k_v for vehicles; all of them
//! where there are no more than `want`), smaller key first and lower index first among equal keys, at most
//! `want` + `TIE_MARGIN` of them. A padded pedestrian keeps none.

use crate::contract::OBS_LEN;
use crate::engine::ModelInput;

/// Agents tied with the k-th nearest that are kept beyond k (interactions.TIE_MARGIN).
pub const TIE_MARGIN: usize = 4;
/// Up to this many candidates a query reads every one: a grid costs more than it saves.
const BRUTE_FORCE_UP_TO: usize = 48;

/// The two neighbour inputs, `[B, N, width]` each, -1 where a row has fewer than `width`: the most the rule can
/// keep, `want` + `TIE_MARGIN` (1 where none is wanted), whatever the scene, so that a scene's inputs have the same
/// shape alone and batched with others, and so its answer the same bits.
#[derive(Debug, Clone, PartialEq)]
pub struct Given {
    pub pedestrians: Vec<i64>,
    pub pedestrian_width: usize,
    pub vehicles: Vec<i64>,
    pub vehicle_width: usize,
}

/// The neighbours of every pedestrian of `x`'s scenes: its k nearest pedestrians (itself among them) and its
/// k_v nearest vehicles, by the rule above; k or k_v 0 (the model sees every agent) gives empty rows.
pub fn given(x: &ModelInput, k: usize, k_v: usize) -> Given {
    let mut pedestrians = Vec::with_capacity(x.b);
    let mut vehicles = Vec::with_capacity(x.b);
    for b in 0..x.b {
        let real: Vec<bool> = (0..x.n).map(|i| x.ped_mask[b * x.n + i] > 0.5).collect();
        let last: Vec<[f32; 2]> = (0..x.n).map(|i| at(x.ped_obs, (b * x.n + i) * OBS_LEN + OBS_LEN - 1)).collect();
        let queries: Vec<Option<[f32; 2]>> = (0..x.n).map(|i| real[i].then_some(last[i])).collect();
        let people: Vec<(u32, [f32; 2])> = (0..x.n).filter(|&i| real[i]).map(|i| (i as u32, last[i])).collect();
        let cars: Vec<(u32, [f32; 2])> = (0..x.m)
            .filter_map(|j| {
                let seen = (0..OBS_LEN).rev().find(|&t| x.veh_mask[(b * x.m + j) * OBS_LEN + t] > 0.5)?;
                Some((j as u32, at(x.veh_obs, (b * x.m + j) * OBS_LEN + seen)))
            })
            .collect();
        pedestrians.push(nearest_of_each(&queries, &people, wanted(k + 1, k)));
        vehicles.push(nearest_of_each(&queries, &cars, wanted(k_v, k_v)));
    }
    let (pedestrian_width, vehicle_width) = (width(wanted(k + 1, k)), width(wanted(k_v, k_v)));
    Given { pedestrians: padded(pedestrians, pedestrian_width), pedestrian_width, vehicles: padded(vehicles, vehicle_width), vehicle_width }
}

/// How many the rule wants: none when the model sees every agent (k = 0).
fn wanted(want: usize, k: usize) -> Option<usize> {
    (k > 0).then_some(want)
}

fn width(want: Option<usize>) -> usize {
    want.map_or(1, |want| want + TIE_MARGIN)
}

fn at(positions: &[f32], step: usize) -> [f32; 2] {
    [positions[step * 2], positions[step * 2 + 1]]
}

/// The kept candidates of each query (none for a missing query, or when `want` is None).
fn nearest_of_each(queries: &[Option<[f32; 2]>], candidates: &[(u32, [f32; 2])], want: Option<usize>) -> Vec<Vec<u32>> {
    let Some(want) = want else { return vec![Vec::new(); queries.len()] };
    let grid = (candidates.len() > BRUTE_FORCE_UP_TO).then(|| Grid::new(candidates, queries, want));
    let mut found = Vec::new();
    queries
        .iter()
        .map(|q| match q {
            None => Vec::new(),
            Some(q) => {
                found.clear();
                match &grid {
                    Some(grid) => grid.search(candidates, *q, want, &mut found),
                    None => found.extend(candidates.iter().map(|&(i, p)| (key(*q, p), i))),
                }
                kept(&mut found, want)
            }
        })
        .collect()
}

/// The squared float32 distance, computed as the graph computes it (x then y, no fused multiply-add).
fn key(q: [f32; 2], p: [f32; 2]) -> f32 {
    let (dx, dy) = (p[0] - q[0], p[1] - q[1]);
    dx * dx + dy * dy
}

/// From (key, index) of every candidate that may be kept: those the rule keeps, in its order. The `want`-th key
/// is selected first, so that only the few at most that far are sorted (a crowd's query reads ~80 candidates).
fn kept(found: &mut Vec<(f32, u32)>, want: usize) -> Vec<u32> {
    let order = |a: &(f32, u32), b: &(f32, u32)| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1));
    if found.len() > want {
        let cut = found.select_nth_unstable_by(want - 1, order).1 .0;
        found.retain(|(key, _)| *key <= cut);
    }
    found.sort_unstable_by(order);
    found.iter().take(want + TIE_MARGIN).map(|&(_, i)| i).collect()
}

/// Candidates bucketed by square cells over a box that holds every candidate and query, for ring-by-ring search
/// around a query.
struct Grid {
    origin: [f64; 2],
    cell: f64,
    cols: i64,
    rows: i64,
    /// Candidates (positions in the slice searched) of cell c at `members[starts[c]..starts[c + 1]]`.
    starts: Vec<u32>,
    members: Vec<u32>,
    /// Coordinates' rounding at this box's size: how far a cell's edge may be from where it is reckoned.
    slack: f64,
}

impl Grid {
    fn new(candidates: &[(u32, [f32; 2])], queries: &[Option<[f32; 2]>], want: usize) -> Grid {
        let points = candidates.iter().map(|c| c.1).chain(queries.iter().flatten().copied());
        let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
        for p in points {
            for a in 0..2 {
                lo[a] = lo[a].min(p[a] as f64);
                hi[a] = hi[a].max(p[a] as f64);
            }
        }
        let (w, h) = (hi[0] - lo[0], hi[1] - lo[1]);
        // about want / 2 a cell: the ring around a query's cell then holds the `want` nearest more often than not
        let cells = (2 * candidates.len() / want).max(1) as f64;
        let cell = match w * h > 0.0 {
            true => (w * h / cells).sqrt(),
            false => w.max(h) / cells,
        }
        .max(w.max(h) / 1024.0)
        .max(1e-3);
        let (cols, rows) = ((w / cell) as i64 + 1, (h / cell) as i64 + 1);
        let origin = lo;
        let cell_of = |p: [f32; 2]| -> usize {
            let (x, y) = (((p[0] as f64 - origin[0]) / cell) as i64, ((p[1] as f64 - origin[1]) / cell) as i64);
            (y.clamp(0, rows - 1) * cols + x.clamp(0, cols - 1)) as usize
        };
        let mut starts = vec![0u32; (cols * rows) as usize + 1];
        for c in candidates {
            starts[cell_of(c.1) + 1] += 1;
        }
        for c in 1..starts.len() {
            starts[c] += starts[c - 1];
        }
        let mut next = starts.clone();
        let mut members = vec![0u32; candidates.len()];
        for (at, c) in candidates.iter().enumerate() {
            let slot = &mut next[cell_of(c.1)];
            members[*slot as usize] = at as u32;
            *slot += 1;
        }
        let slack = 1e-6 * (lo[0].abs().max(lo[1].abs()).max(hi[0].abs()).max(hi[1].abs()) + 1.0);
        Grid { origin, cell, cols, rows, starts, members, slack }
    }

    /// Into `found`, (key, index) of the candidates in rings of cells around `q` until every candidate that the
    /// rule can keep is among them: once `want` are found and the `want`-th smallest key is nearer than any cell
    /// not yet read can be.
    fn search(&self, candidates: &[(u32, [f32; 2])], q: [f32; 2], want: usize, found: &mut Vec<(f32, u32)>) {
        let cx = ((q[0] as f64 - self.origin[0]) / self.cell) as i64;
        let cy = ((q[1] as f64 - self.origin[1]) / self.cell) as i64;
        let (cx, cy) = (cx.clamp(0, self.cols - 1), cy.clamp(0, self.rows - 1));
        let last_ring = cx.max(self.cols - 1 - cx).max(cy).max(self.rows - 1 - cy);
        for r in 0..=last_ring {
            for y in (cy - r).max(0)..=(cy + r).min(self.rows - 1) {
                let edge = y == cy - r || y == cy + r;
                let xs = (cx - r).max(0)..=(cx + r).min(self.cols - 1);
                for x in xs.filter(|&x| edge || x == cx - r || x == cx + r) {
                    let c = (y * self.cols + x) as usize;
                    for &at in &self.members[self.starts[c] as usize..self.starts[c + 1] as usize] {
                        let (index, p) = candidates[at as usize];
                        found.push((key(q, p), index));
                    }
                }
            }
            // Every candidate outside the rings read is at least r cells from q's cell, so at least this far;
            // float32 keys are within a few parts in 10^7 of the true squared distances.
            let beyond = (r as f64 * self.cell - self.slack).max(0.0);
            if found.len() >= want && beyond > 0.0 {
                let kth = found.select_nth_unstable_by(want - 1, |a, b| a.0.total_cmp(&b.0)).1 .0;
                if (kth as f64) < beyond * beyond * (1.0 - 1e-6) {
                    return;
                }
            }
        }
    }
}

fn padded(scenes: Vec<Vec<Vec<u32>>>, width: usize) -> Vec<i64> {
    let mut out = Vec::with_capacity(scenes.iter().map(Vec::len).sum::<usize>() * width);
    for row in scenes.iter().flatten() {
        out.extend(row.iter().map(|&i| i as i64));
        out.extend(std::iter::repeat_n(-1, width - row.len()));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// The rule read off every candidate, for the grid to be held to.
    fn brute(queries: &[Option<[f32; 2]>], candidates: &[(u32, [f32; 2])], want: usize) -> Vec<Vec<u32>> {
        queries
            .iter()
            .map(|q| {
                let Some(q) = q else { return Vec::new() };
                let mut all: Vec<(f32, u32)> = candidates.iter().map(|&(i, p)| (key(*q, p), i)).collect();
                kept(&mut all, want)
            })
            .collect()
    }

    fn crowd(rng: &mut rand::rngs::StdRng, n: usize, spread: f32, clustered: bool) -> Vec<(u32, [f32; 2])> {
        (0..n as u32)
            .map(|i| {
                let p = [(rng.random::<f32>() * 2.0 - 1.0) * spread, (rng.random::<f32>() * 2.0 - 1.0) * spread];
                // clusters of coincident agents: ties at every distance
                let p = if clustered && i % 3 != 0 { [(p[0] / 4.0).round() * 4.0, (p[1] / 4.0).round() * 4.0] } else { p };
                (i, p)
            })
            .collect()
    }

    #[test]
    fn the_grid_keeps_what_every_pair_would() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(7);
        for (n, spread, clustered, want) in [(300, 60.0, false, 9), (500, 40.0, true, 9), (120, 1e4, false, 3), (200, 0.0, false, 9), (800, 200.0, true, 13)] {
            let people = crowd(&mut rng, n, spread, clustered);
            let queries: Vec<Option<[f32; 2]>> = people.iter().map(|p| Some(p.1)).collect();
            assert_eq!(nearest_of_each(&queries, &people, Some(want)), brute(&queries, &people, want), "{n} at {spread}");
            // vehicles: fewer, elsewhere, asked from pedestrians outside their box
            let cars: Vec<(u32, [f32; 2])> =
                crowd(&mut rng, n / 5 + 50, spread / 2.0 + 1.0, clustered).into_iter().map(|(i, p)| (i, [p[0] + spread, p[1]])).collect();
            assert_eq!(nearest_of_each(&queries, &cars, Some(want)), brute(&queries, &cars, want));
        }
    }

    #[test]
    fn on_a_line_and_far_from_the_origin_too() {
        let people: Vec<(u32, [f32; 2])> = (0..400).map(|i| (i, [30_000.0 + (i % 97) as f32 * 0.37, -20_000.0])).collect();
        let queries: Vec<Option<[f32; 2]>> = people.iter().map(|p| Some(p.1)).collect();
        assert_eq!(nearest_of_each(&queries, &people, Some(9)), brute(&queries, &people, 9));
    }

    #[test]
    fn ties_at_the_kth_are_kept_up_to_the_margin_lowest_index_first() {
        let mut found = vec![(4.0, 0), (1.0, 3), (1.0, 1), (1.0, 2), (9.0, 4)];
        assert_eq!(kept(&mut found, 2), vec![1, 2, 3]);
        let mut found: Vec<(f32, u32)> = (0..10).rev().map(|i| (0.0, i)).collect();
        assert_eq!(kept(&mut found, 2), vec![0, 1, 2, 3, 4, 5]);
        let mut few = vec![(5.0, 1), (2.0, 0)];
        assert_eq!(kept(&mut few, 4), vec![0, 1]);
    }

    #[test]
    fn the_inputs_hold_each_scene_padded_and_unseen_vehicles_are_no_candidates() {
        // two scenes of 3 pedestrians (the second's last padded) and 2 vehicles (one never seen in scene 0)
        let mut ped_obs = vec![0.0f32; 2 * 3 * OBS_LEN * 2];
        for (row, x) in [0.0, 1.0, 5.0, 0.0, 2.0, 9.0].into_iter().enumerate() {
            ped_obs[(row * OBS_LEN + OBS_LEN - 1) * 2] = x;
        }
        let ped_mask = [1.0, 1.0, 1.0, 1.0, 1.0, 0.0];
        let mut veh_obs = vec![0.0f32; 2 * 2 * OBS_LEN * 2];
        let mut veh_mask = vec![1.0f32; 2 * 2 * OBS_LEN];
        veh_mask[OBS_LEN..2 * OBS_LEN].fill(0.0); // scene 0, vehicle 1
        veh_obs[(2 * OBS_LEN + 3) * 2] = 3.0; // scene 1, vehicle 0 last seen at x = 3 (step 3) ...
        veh_mask[2 * OBS_LEN + 4..3 * OBS_LEN].fill(0.0);
        let noise = vec![0.0; 2 * 3];
        let x =
            ModelInput { b: 2, n: 3, m: 2, s: 1, ped_obs: &ped_obs, ped_mask: &ped_mask, veh_obs: &veh_obs, veh_mask: &veh_mask, noise: &noise, plans: None };
        let g = given(&x, 1, 1);
        let rows = |v: &[i64], width: usize| v.chunks(width).map(|r| r.iter().copied().filter(|&i| i >= 0).collect::<Vec<_>>()).collect::<Vec<_>>();
        assert_eq!((g.pedestrian_width, g.vehicle_width), (2 + TIE_MARGIN, 1 + TIE_MARGIN));
        assert_eq!(rows(&g.pedestrians, g.pedestrian_width), [vec![0, 1], vec![1, 0], vec![2, 1], vec![0, 1], vec![1, 0], vec![]]);
        // scene 1: vehicle 1 (at 0) for x = 0, vehicle 0 (last seen at 3) for x = 2
        assert_eq!(rows(&g.vehicles, g.vehicle_width), [vec![0], vec![0], vec![0], vec![1], vec![0], vec![]]);
        let none = given(&x, 0, 0);
        assert_eq!((none.pedestrian_width, none.pedestrians), (1, vec![-1; 6]));
    }
}
