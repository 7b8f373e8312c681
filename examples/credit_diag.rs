//! Where a stage-level label credits a failed episode: for each task and stage of a dataset's
//! non-expert episodes, the steps spent in the stage when it was completed in a successful
//! episode against when it was completed in a failed one (y = 1 either way, so FF-decoupled
//! imitates both, filtered BC only the first), and how the failed episodes ended (at the
//! horizon or before it).
//!
//! ```sh
//! DATASET=data/dataset cargo run --release --example credit_diag
//! ```
use foresight_common::EpisodeSource;
use foresight_common::mcap_episode::read_episode_dir;

#[path = "support/mod.rs"]
mod support;
use support::env;

fn main() -> anyhow::Result<()> {
    let dir: String = env("DATASET", "data/dataset".to_string());
    for task in foresight_sim::TASKS {
        let path = std::path::Path::new(&dir).join(task);
        if !path.exists() {
            continue;
        }
        let max_steps = foresight_sim::tasks::info(task)
            .map(|i| i.max_steps)
            .unwrap_or(0);
        let mut eps = read_episode_dir(&path)?;
        eps.retain(|e| !matches!(e.source, EpisodeSource::Expert));
        let n = eps.len();
        let stages = eps.first().map(|e| e.num_stages as usize).unwrap_or(0);
        // per stage: (durations when completed in a success, durations when completed in a failure)
        let mut dur = vec![(Vec::new(), Vec::new()); stages];
        let (mut succ, mut at_horizon) = (0usize, 0usize);
        let (mut y1_succ, mut y1_fail, mut y0) = (0usize, 0usize, 0usize);
        for e in eps.iter_mut() {
            foresight_labeler::label::label_in_place(e, None)?;
            let labels = e.labels.as_ref().ok_or_else(|| {
                anyhow::anyhow!("episode {} has no stage events to label it from", e.id)
            })?;
            let points = e.stage_points();
            let success = e.is_success();
            succ += success as usize;
            if !success && e.len() >= max_steps as usize {
                at_horizon += 1;
            }
            for (s, d) in dur.iter_mut().enumerate() {
                let steps = labels
                    .stage_of_step
                    .iter()
                    .filter(|&&x| x as usize == s)
                    .count();
                if points[s] >= 1.0 && steps > 0 {
                    if success {
                        d.0.push(steps)
                    } else {
                        d.1.push(steps)
                    }
                }
            }
            for &y in &labels.y {
                match (y >= 0.5, success) {
                    (true, true) => y1_succ += 1,
                    (true, false) => y1_fail += 1,
                    (false, _) => y0 += 1,
                }
            }
        }
        let fail = n - succ;
        println!(
            "{task}: {n} rollouts, {succ} succeed; of {fail} failures {at_horizon} end at the horizon ({max_steps}); \
             steps with y = 1: {y1_succ} in successes, {y1_fail} in failures; y = 0: {y0}"
        );
        let median = |v: &mut Vec<usize>| {
            v.sort();
            v.get(v.len() / 2).copied().unwrap_or(0)
        };
        for (s, (a, b)) in dur.iter_mut().enumerate() {
            println!(
                "  stage {s}: completed in {} successes (median {} steps), in {} failures (median {} steps)",
                a.len(),
                median(a),
                b.len(),
                median(b)
            );
        }
    }
    Ok(())
}
