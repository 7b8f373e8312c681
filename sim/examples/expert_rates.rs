//! Prints expert and autonomous outcome rates per task (a development aid):
//! `expert_rates [TRIALS] [TASK]`; DART=x sets the experts' executed noise, DART_HOLD=n the steps
//! each draw of it is held. The longest stall is
//! the most steps an expert went without completing a stage (`stall_limit` ends an episode).
use foresight_sim::{Dart, TASKS, autonomous_episode, expert_episode_with_dart, longest_stall};

fn main() {
    let n: u64 = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(40);
    let only: Option<String> = std::env::args().nth(2);
    let var = |k: &str| std::env::var(k).ok();
    let dart = Dart {
        amplitude: var("DART")
            .and_then(|v| v.parse().ok())
            .unwrap_or(foresight_sim::EXPERT_DART.amplitude),
        hold: var("DART_HOLD")
            .and_then(|v| v.parse().ok())
            .unwrap_or(foresight_sim::EXPERT_DART.hold),
    };
    for task in TASKS {
        if only.as_deref().is_some_and(|o| o != task) {
            continue;
        }
        let mut ok = 0;
        let mut len = 0;
        let mut fails = Vec::new();
        let mut stall = 0;
        for s in 0..n {
            let e = expert_episode_with_dart(task, s, dart);
            len += e.len();
            stall = stall.max(longest_stall(&e));
            if e.is_success() {
                ok += 1;
            } else {
                fails.push((s, e.stage_points()));
            }
        }
        println!(
            "{task}: expert {ok}/{n} mean_len {} longest stall {stall} (limit {}) fails {:?}",
            len / n as usize,
            foresight_sim::stall_limit(foresight_sim::spec(task).expect("known task").max_steps),
            &fails[..fails.len().min(6)]
        );
        let mut counts = std::collections::BTreeMap::new();
        for s in 0..n {
            let e = autonomous_episode(task, foresight_sim::dataset::AUTONOMOUS_SEED_BASE + s);
            let mode = match &e.source {
                foresight_common::EpisodeSource::Autonomous { failure_mode } => {
                    failure_mode.clone().unwrap_or_else(|| "none".into())
                }
                _ => unreachable!(),
            };
            *counts.entry((mode, e.outcome().as_str())).or_insert(0) += 1;
        }
        println!("  autonomous {:?}", counts);
    }
}
