//! How long the episodes of a dataset directory went without completing a stage (a development
//! aid for `stall_limit`): `episode_stalls DIR [LIMIT...]`. Per task and source, the successes an
//! end at each LIMIT would have cut, and the share of the failed episodes' frames after it.
use foresight_common::mcap_episode::read_episode_dir;
use foresight_common::{Episode, EpisodeSource, StageEventKind};
use foresight_sim::longest_stall;
use std::collections::BTreeMap;

#[derive(Default)]
struct Row {
    episodes: usize,
    successes: usize,
    /// The longest stall of a successful episode.
    longest_success_stall: u32,
    frames: usize,
    failed_frames: usize,
    /// Per limit: frames of failed episodes after the stall, successes the limit would cut.
    cut_frames: Vec<usize>,
    cut_successes: Vec<usize>,
}

fn main() -> anyhow::Result<()> {
    let mut args = std::env::args().skip(1);
    let dir = args
        .next()
        .ok_or_else(|| anyhow::anyhow!("usage: episode_stalls DIR [LIMIT...]"))?;
    let limits: Vec<u32> = args.map(|a| a.parse()).collect::<Result<_, _>>()?;
    let limits = if limits.is_empty() {
        vec![100, 150, 200]
    } else {
        limits
    };
    let mut rows: BTreeMap<(String, &str), Row> = BTreeMap::new();
    for ep in read_episode_dir(&dir)? {
        let source = match ep.source {
            EpisodeSource::Expert => "expert",
            EpisodeSource::Autonomous { .. } => "autonomous",
            EpisodeSource::Policy { .. } => "policy",
        };
        let r = rows
            .entry((ep.task.clone(), source))
            .or_insert_with(|| Row {
                cut_frames: vec![0; limits.len()],
                cut_successes: vec![0; limits.len()],
                ..Row::default()
            });
        let stall = longest_stall(&ep);
        r.episodes += 1;
        r.frames += ep.len();
        if ep.is_success() {
            r.successes += 1;
            r.longest_success_stall = r.longest_success_stall.max(stall);
            for (i, &l) in limits.iter().enumerate() {
                // a stage completed `stall` steps after the last one (counting its own step)
                // is cut only when the `stall - 1` steps before it reach the limit
                r.cut_successes[i] += (stall > l) as usize;
            }
        } else {
            r.failed_frames += ep.len();
            for (i, &l) in limits.iter().enumerate() {
                r.cut_frames[i] += frames_after_stall(&ep, l);
            }
        }
    }
    for ((task, source), r) in rows {
        let per: Vec<String> = limits
            .iter()
            .enumerate()
            .map(|(i, l)| {
                format!(
                    "{l}: {} successes cut, {:.0} % of failed frames",
                    r.cut_successes[i],
                    100.0 * r.cut_frames[i] as f64 / r.failed_frames.max(1) as f64
                )
            })
            .collect();
        println!(
            "{task} {source}: {} episodes, {} successful (longest stall {}), failed frames {}/{}; {}",
            r.episodes,
            r.successes,
            r.longest_success_stall,
            r.failed_frames,
            r.frames,
            per.join("; ")
        );
    }
    Ok(())
}

/// Frames of `ep` after its first run of `limit` steps without a completed stage.
fn frames_after_stall(ep: &Episode, limit: u32) -> usize {
    let mut last = 0u32;
    let mut completions = ep
        .stage_events
        .iter()
        .filter(|e| e.kind == StageEventKind::Completed)
        .map(|e| e.step + 1)
        .peekable();
    for t in 0..ep.len() as u32 {
        while let Some(c) = completions.next_if(|&c| c <= t) {
            last = c;
        }
        if t - last >= limit {
            return ep.len() - t as usize;
        }
    }
    0
}
