//! The datasets `pedcast eval` reads, as windows: ETH/UCY and DUT files on the 0.4 s grid, slid 20 steps at a time
//! (the training evaluator's protocol, training/pedcast_train/data.py), and a window's first 8 steps as a request.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context};

use crate::contract::{DT, OBS_LEN, PRED_LEN};
use crate::scene::{Agent, AgentId, Frame, PredictRequest};

pub(super) const SEQ_LEN: usize = OBS_LEN + PRED_LEN;

/// Rows of one sequence on the 0.4 s grid: (grid frame, agent id, x, y, is_vehicle).
pub(super) type Table = Vec<(i64, i64, f64, f64, bool)>;

/// How a dataset's files are written.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DataFormat {
    /// Tab-separated `frame ped_id x y`, frames stepping by 10 = 0.4 s.
    EthUcy,
    /// CSV `frame_id,agent_id,x,y,type_id` at 10 Hz (type 0 pedestrian, 1 vehicle).
    Dut,
}

#[derive(Debug, Clone)]
pub struct Window {
    pub source: String,
    /// [N][20] positions
    pub peds: Vec<(i64, Vec<[f64; 2]>)>,
    /// Vehicles observed at any of the first 8 steps: id, position at each of the 20 steps where observed (the
    /// first 8 are sent, the next 12 are the truth that the proximity rates compare with).
    pub vehs: Vec<(i64, Vec<Option<[f64; 2]>>)>,
}

/// The data files of DIR (or DIR itself when it is a file), sorted, optionally only the named stems.
pub fn data_files(path: &Path, only: &[String]) -> anyhow::Result<Vec<PathBuf>> {
    let mut files: Vec<PathBuf> = if path.is_file() {
        vec![path.to_path_buf()]
    } else {
        std::fs::read_dir(path)
            .with_context(|| format!("cannot read {}", path.display()))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.is_file() && p.extension().is_some_and(|e| e == "txt" || e == "csv"))
            .collect()
    };
    if !only.is_empty() {
        files.retain(|f| f.file_stem().and_then(|s| s.to_str()).is_some_and(|s| only.iter().any(|o| o == s)));
    }
    files.sort();
    if files.is_empty() {
        bail!("no data files in {}", path.display());
    }
    Ok(files)
}

/// ETH/UCY: tab-separated `frame ped_id x y`; 10 file frames are one 0.4 s step.
pub fn read_eth_ucy(text: &str) -> anyhow::Result<Table> {
    let mut rows = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let f: Vec<&str> = line.split_whitespace().collect();
        if f.is_empty() {
            continue;
        }
        if f.len() < 4 {
            bail!("line {}: expected `frame ped_id x y`", i + 1);
        }
        let num = |s: &str| s.parse::<f64>().with_context(|| format!("line {}: {s:?} is not a number", i + 1));
        rows.push(((num(f[0])? / 10.0).round() as i64, num(f[1])? as i64, num(f[2])?, num(f[3])?, false));
    }
    Ok(rows)
}

/// DUT: CSV `frame_id,agent_id,x,y,type_id` at 10 Hz, as its four 2.5 Hz phases (frame_id % 4 == phase).
pub fn read_dut(text: &str) -> anyhow::Result<Vec<Table>> {
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap_or_default().split(',').map(str::trim).collect();
    let col = |name: &str| header.iter().position(|h| *h == name).with_context(|| format!("no column {name} in the header {header:?}"));
    let (cf, ca, cx, cy, ct) = (col("frame_id")?, col("agent_id")?, col("x")?, col("y")?, col("type_id")?);
    let mut phases: Vec<Table> = vec![Vec::new(); 4];
    for (i, line) in lines.enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let f: Vec<&str> = line.split(',').map(str::trim).collect();
        let num = |c: usize| f.get(c).and_then(|s| s.parse::<f64>().ok()).with_context(|| format!("line {}: column {c} is not a number", i + 2));
        let frame = num(cf)? as i64;
        let phase = frame.rem_euclid(4);
        phases[phase as usize].push(((frame - phase) / 4, num(ca)? as i64, num(cx)?, num(cy)?, num(ct)? > 0.5));
    }
    Ok(phases)
}

/// Slides a 20-step window by one step over a sequence.
pub fn windows(table: &Table, source: &str, min_peds: usize) -> Vec<Window> {
    if table.is_empty() {
        return Vec::new();
    }
    // Tracks in first-appearance order, as the Python evaluator builds them.
    let mut peds: Vec<(i64, HashMap<i64, [f64; 2]>)> = Vec::new();
    let mut vehs: Vec<(i64, HashMap<i64, [f64; 2]>)> = Vec::new();
    let (mut pidx, mut vidx) = (HashMap::new(), HashMap::new());
    for &(f, id, x, y, is_veh) in table {
        let (tracks, index) = if is_veh { (&mut vehs, &mut vidx) } else { (&mut peds, &mut pidx) };
        let k = *index.entry(id).or_insert_with(|| {
            tracks.push((id, HashMap::new()));
            tracks.len() - 1
        });
        tracks[k].1.insert(f, [x, y]);
    }
    let lo = table.iter().map(|r| r.0).min().expect("not empty");
    let hi = table.iter().map(|r| r.0).max().expect("not empty");
    let mut out = Vec::new();
    for start in lo..=(hi - SEQ_LEN as i64 + 1) {
        let steps: Vec<i64> = (start..start + SEQ_LEN as i64).collect();
        let full: Vec<(i64, Vec<[f64; 2]>)> =
            peds.iter().filter_map(|(id, tr)| steps.iter().map(|f| tr.get(f).copied()).collect::<Option<Vec<_>>>().map(|p| (*id, p))).collect();
        if full.len() < min_peds || full.is_empty() {
            continue;
        }
        let seen: Vec<(i64, Vec<Option<[f64; 2]>>)> = vehs
            .iter()
            .map(|(id, tr)| (*id, steps.iter().map(|f| tr.get(f).copied()).collect::<Vec<_>>()))
            .filter(|(_, seen)| seen[..OBS_LEN].iter().any(Option::is_some))
            .collect();
        out.push(Window { source: source.to_string(), peds: full, vehs: seen });
    }
    out
}

/// A window's vehicle as the requests name it.
fn vehicle_id(id: i64) -> AgentId {
    AgentId::Str(format!("v{id}"))
}

/// The window's first 8 steps as a request, t0 = 2.8 s.
pub fn window_request(w: &Window, model: Option<&str>, samples: i64, seed: u64) -> PredictRequest {
    let frames = (0..OBS_LEN)
        .map(|k| {
            let mut agents: Vec<Agent> =
                w.peds.iter().map(|(id, p)| Agent { id: AgentId::Str(format!("p{id}")), kind: "pedestrian".into(), x: p[k][0], y: p[k][1] }).collect();
            agents.extend(w.vehs.iter().filter_map(|(id, obs)| obs[k].map(|[x, y]| Agent { id: vehicle_id(*id), kind: "vehicle".into(), x, y })));
            Frame { t: DT * k as f64, agents }
        })
        .collect();
    PredictRequest {
        model: model.map(str::to_string),
        num_samples: Some(samples),
        seed: Some(seed),
        frames,
        output: None,
        plans: Vec::new(),
        alternatives: None,
    }
}

pub fn load(format: DataFormat, files: &[PathBuf]) -> anyhow::Result<Vec<Window>> {
    let mut out = Vec::new();
    for f in files {
        let text = std::fs::read_to_string(f).with_context(|| format!("cannot read {}", f.display()))?;
        let stem = f.file_stem().and_then(|s| s.to_str()).unwrap_or_default();
        match format {
            DataFormat::EthUcy => out.extend(windows(&read_eth_ucy(&text).with_context(|| f.display().to_string())?, stem, 2)),
            DataFormat::Dut => {
                for phase in read_dut(&text).with_context(|| f.display().to_string())? {
                    out.extend(windows(&phase, stem, 1));
                }
            }
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn windows_follow_the_protocol() {
        // pedestrian 1 in grid frames 0..25, pedestrian 2 in 3..25, vehicle 7 in frames 5..9 only, vehicle 8 in 20..25
        let mut t: Table = Vec::new();
        for f in 0..25 {
            t.push((f, 1, f as f64, 0.0, false));
            if f >= 3 {
                t.push((f, 2, 0.0, f as f64, false));
            }
            if (5..9).contains(&f) {
                t.push((f, 7, 1.0, 1.0, true));
            }
            // vehicle 8: only ever in a window's future steps (frames 20..25 are steps 15..19 at start 5)
            if f >= 20 {
                t.push((f, 8, 2.0, 2.0, true));
            }
        }
        let one = windows(&t, "x", 1);
        assert_eq!(one.len(), 25 - 20 + 1);
        let two = windows(&t, "x", 2);
        assert_eq!(two.len(), 25 - 3 - 20 + 1);
        // window at start 0: vehicle observed at steps 5, 6, 7, and seen at 8 (a future step)
        assert_eq!(one[0].vehs.len(), 1);
        let seen = |w: &Window, steps: std::ops::Range<usize>| w.vehs[0].1[steps].iter().filter(|o| o.is_some()).count();
        assert_eq!((seen(&one[0], 0..OBS_LEN), seen(&one[0], OBS_LEN..SEQ_LEN)), (3, 1));
        // window at start 2: vehicle at steps 3..7
        assert_eq!(seen(&one[2], 0..OBS_LEN), 4);
        // vehicle 8, never observed among a window's first 8 steps, enters none
        assert!(one.iter().all(|w| w.vehs.iter().all(|v| v.0 == 7)));
        assert!(one.iter().all(|w| w.vehs.iter().all(|v| v.1.len() == SEQ_LEN && v.1[..OBS_LEN].iter().any(Option::is_some))));
    }

    #[test]
    fn dut_phases_and_eth_frames_map_to_the_grid() {
        let dut = "frame_id,agent_id,x,y,type_id\n0,1,0,0,0\n1,1,0.1,0,0\n4,1,0.4,0,0\n5,2,9,9,1\n";
        let phases = read_dut(dut).unwrap();
        assert_eq!(phases[0], vec![(0, 1, 0.0, 0.0, false), (1, 1, 0.4, 0.0, false)]);
        assert_eq!(phases[1], vec![(0, 1, 0.1, 0.0, false), (1, 2, 9.0, 9.0, true)]);
        let eth = read_eth_ucy("780\t1.0\t8.46\t3.59\n790\t1.0\t9.57\t3.79\n").unwrap();
        assert_eq!(eth, vec![(78, 1, 8.46, 3.59, false), (79, 1, 9.57, 3.79, false)]);
    }
}
