//! How far from its goal a policy lets go and grasps (a development aid for calibrating the
//! suite's tolerances): `gate_errors DIR...`. For every release of a held object, the active
//! object's horizontal offset from its destination (observation 123..126) on the step before,
//! by task and the stage that was the frontier then; for every close of a gripper, its
//! horizontal offset from the active object (117..123). Per group: count, the share followed by
//! a completed stage within 20 steps, and the 25/50/75/90th percentiles (mm).
use foresight_common::mcap_episode::read_episode_dir;
use foresight_common::{Episode, StageEventKind};
use std::collections::BTreeMap;

/// Holding flags and grip states of the left and right gripper in the observation.
const HELD: [usize; 2] = [5, 11];
const GRIP: [usize; 2] = [4, 10];
/// The active object relative to each gripper's TCP, and its destination relative to it.
const ACTIVE_REL: [usize; 2] = [117, 120];
const DEST_REL: usize = 123;
const DONE: usize = 126;

#[derive(Default)]
struct Group {
    errors_mm: Vec<f32>,
    /// How far above its goal the object (release) or the TCP (close) was.
    heights_mm: Vec<f32>,
    completed: usize,
}

fn horiz(v: &[f32]) -> f32 {
    (v[0] * v[0] + v[1] * v[1]).sqrt() * 1000.0
}

/// The first stage not yet done in the observation's done flags.
fn frontier(obs: &[f32], stages: usize) -> usize {
    (0..stages).find(|&s| obs[DONE + s] < 0.5).unwrap_or(stages)
}

fn completes_soon(ep: &Episode, step: usize) -> bool {
    ep.stage_events.iter().any(|e| {
        e.kind == StageEventKind::Completed
            && (e.step as usize) >= step
            && (e.step as usize) < step + 20
    })
}

fn main() -> anyhow::Result<()> {
    let dirs: Vec<String> = std::env::args().skip(1).collect();
    if dirs.is_empty() {
        anyhow::bail!("usage: gate_errors DIR... (directories of episode MCAP files)");
    }
    let mut groups: BTreeMap<(String, usize, &str), Group> = BTreeMap::new();
    // per task: episodes, successes, and how many completed each stage
    let mut stages_done: BTreeMap<String, (usize, usize, Vec<usize>)> = BTreeMap::new();
    let mut wiped_fractions: Vec<f32> = Vec::new();
    for dir in &dirs {
        for ep in read_episode_dir(dir)? {
            let row = stages_done
                .entry(ep.task.clone())
                .or_insert_with(|| (0, 0, vec![0; ep.num_stages as usize]));
            row.0 += 1;
            if ep.task == "wipe_whiteboard" && !ep.steps.is_empty() {
                // slot 3's scalar is the marks' unwiped fraction
                let wiped = 1.0 - ep.steps.last().expect("steps").obs[17 + 3 * 4 + 3];
                wiped_fractions.push(wiped);
            }
            row.1 += ep.is_success() as usize;
            for (s, n) in row.2.iter_mut().enumerate() {
                *n += ep
                    .stage_events
                    .iter()
                    .any(|e| e.kind == StageEventKind::Completed && e.stage as usize == s)
                    as usize;
            }
            let stages = ep.num_stages as usize;
            for t in 1..ep.steps.len() {
                let (a, b) = (&ep.steps[t - 1].obs, &ep.steps[t].obs);
                for arm in 0..2 {
                    let other = ACTIVE_REL[1 - arm];
                    let (kind, err, dz) = if a[HELD[arm]] > 0.5 && b[HELD[arm]] < 0.5 {
                        let d = &a[DEST_REL..DEST_REL + 3];
                        ("release", horiz(d), -d[2] * 1000.0)
                    } else if b[GRIP[arm]] > a[GRIP[arm]]
                        && a[GRIP[arm]] <= 0.0
                        // the arm nearer the active object: the other one's closes are idle
                        && horiz(&a[ACTIVE_REL[arm]..ACTIVE_REL[arm] + 3])
                            <= horiz(&a[other..other + 3])
                    {
                        let r = &a[ACTIVE_REL[arm]..ACTIVE_REL[arm] + 3];
                        ("close", horiz(r), -r[2] * 1000.0)
                    } else {
                        continue;
                    };
                    let g = groups
                        .entry((ep.task.clone(), frontier(a, stages), kind))
                        .or_default();
                    g.errors_mm.push(err);
                    g.heights_mm.push(dz);
                    g.completed += completes_soon(&ep, t) as usize;
                }
            }
        }
    }
    wiped_fractions.sort_by(f32::total_cmp);
    if !wiped_fractions.is_empty() {
        let q = |p: f32| wiped_fractions[((wiped_fractions.len() - 1) as f32 * p).round() as usize];
        println!(
            "wipe_whiteboard: wiped fraction at the end p25 {:.2} p50 {:.2} p75 {:.2} p90 {:.2}",
            q(0.25),
            q(0.5),
            q(0.75),
            q(0.9)
        );
    }
    for (task, (n, ok, done)) in &stages_done {
        let pct: Vec<String> = done
            .iter()
            .map(|d| format!("{:.0}", 100.0 * *d as f32 / *n as f32))
            .collect();
        println!(
            "{task}: {n} episodes, SR {:.1} %, stages completed {} %",
            100.0 * *ok as f32 / *n as f32,
            pct.join(" / ")
        );
    }
    println!(
        "| task | frontier stage | event | n | stage completed within 20 steps | p25 | p50 | p75 | p90 (mm) | height above goal p50 (mm) |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|");
    for ((task, stage, kind), mut g) in groups {
        g.errors_mm.sort_by(f32::total_cmp);
        g.heights_mm.sort_by(f32::total_cmp);
        let height = g.heights_mm[g.heights_mm.len() / 2];
        let q = |p: f32| g.errors_mm[((g.errors_mm.len() - 1) as f32 * p).round() as usize];
        println!(
            "| {task} | {stage} | {kind} | {} | {:.0} % | {:.0} | {:.0} | {:.0} | {:.0} | {height:.0} |",
            g.errors_mm.len(),
            100.0 * g.completed as f32 / g.errors_mm.len() as f32,
            q(0.25),
            q(0.5),
            q(0.75),
            q(0.9)
        );
    }
    Ok(())
}
