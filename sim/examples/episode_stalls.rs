//! How long the episodes of a dataset directory went without completing a stage (a development
//! aid for `stall_limit`): `episode_stalls DIR [LIMIT...]`. Per task and source, the successes an
//! end at each LIMIT would have cut, and the share of the failed episodes' frames after it.
use foresight_common::EpisodeSource;
use foresight_common::mcap_episode::read_episode_dir;
use foresight_sim::longest_stall;
use std::collections::BTreeMap;

fn main() -> anyhow::Result<()> {
    let mut args = std::env::args().skip(1);
    let dir = args.next().ok_or_else(|| anyhow::anyhow!("usage: episode_stalls DIR [LIMIT...]"))?;
    let limits: Vec<u32> = args.map(|a| a.parse()).collect::<Result<_, _>>()?;
    let limits = if limits.is_empty() { vec![100, 150, 200] } else { limits };
    // (task, source) -> [episodes, successes, longest stall of a success, frames, failed frames, cut frames per limit, cut successes per limit]
    let mut rows: BTreeMap<(String, &str), (usize, usize, u32, usize, usize, Vec<usize>, Vec<usize>)> =
        BTreeMap::new();
    for ep in read_episode_dir(&dir)? {
        let source = match ep.source {
            EpisodeSource::Expert => "expert",
            EpisodeSource::Autonomous { .. } => "autonomous",
            EpisodeSource::Policy { .. } => "policy",
        };
        let r = rows.entry((ep.task.clone(), source)).or_insert_with(|| {
            (0, 0, 0, 0, 0, vec![0; limits.len()], vec![0; limits.len()])
        });
        let stall = longest_stall(&ep);
        r.0 += 1;
        r.3 += ep.len();
        if ep.is_success() {
            r.1 += 1;
            r.2 = r.2.max(stall);
            for (i, &l) in limits.iter().enumerate() {
                r.6[i] += (stall >= l) as usize;
            }
        } else {
            r.4 += ep.len();
            // the frames after the first run of `l` steps without a completion
            for (i, &l) in limits.iter().enumerate() {
                r.5[i] += frames_after_stall(&ep, l);
            }
        }
    }
    println!("task source: episodes, successes (longest stall), failed frames / all; per limit: successes cut, failed frames cut");
    for ((task, source), r) in rows {
        let per: Vec<String> = limits
            .iter()
            .enumerate()
            .map(|(i, l)| {
                format!(
                    "{l}: {} cut, {:.0} % of failed frames",
                    r.6[i],
                    100.0 * r.5[i] as f64 / r.4.max(1) as f64
                )
            })
            .collect();
        println!(
            "{task} {source}: {} eps, {} ok (longest {}), failed frames {}/{}; {}",
            r.0,
            r.1,
            r.2,
            r.4,
            r.3,
            per.join("; ")
        );
    }
    Ok(())
}

fn frames_after_stall(ep: &foresight_common::Episode, limit: u32) -> usize {
    let mut last = 0u32;
    let mut completions = ep
        .stage_events
        .iter()
        .filter(|e| e.kind == foresight_common::StageEventKind::Completed)
        .map(|e| e.step + 1)
        .peekable();
    for t in 0..ep.len() as u32 {
        while completions.peek().is_some_and(|&c| c <= t) {
            last = completions.next().unwrap_or(last);
        }
        if t - last >= limit {
            return ep.len() - t as usize;
        }
    }
    0
}
