//! Control steps per second per core for each task, and the wall time to generate the default
//! scripted dataset of suites v1-v5 (200 expert + 100 autonomous episodes per task, both cores).
//!
//! `cargo bench -p foresight-sim` (set FORESIGHT_BENCH_SKIP_DATASET=1 to skip the dataset part).

use foresight_common::Environment;
use foresight_sim::{DatasetConfig, Sim, TASKS, expert_episode, generate_dataset};
use std::time::Instant;

fn main() {
    println!("## control steps per second, one core (replaying expert actions, 10 seeds per task)");
    println!(
        "{:<16} {:>8} {:>10} {:>12}",
        "task", "steps", "seconds", "steps/s"
    );
    let mut all_steps = 0usize;
    let mut all_secs = 0.0f64;
    for task in TASKS {
        // record actions first so only simulation (physics, predicates, observation) is timed
        let eps: Vec<_> = (0..10).map(|s| expert_episode(task, 5_000 + s)).collect();
        let mut sim = Sim::new();
        let t0 = Instant::now();
        let mut steps = 0usize;
        for _ in 0..3 {
            for ep in &eps {
                sim.reset(task, ep.seed).expect("reset");
                for s in &ep.steps {
                    let r = sim.step(&s.action).expect("step");
                    std::hint::black_box(&r);
                    steps += 1;
                }
            }
        }
        let secs = t0.elapsed().as_secs_f64();
        all_steps += steps;
        all_secs += secs;
        println!(
            "{:<16} {:>8} {:>10.3} {:>12.0}",
            task,
            steps,
            secs,
            steps as f64 / secs
        );
    }
    println!(
        "{:<16} {:>8} {:>10.3} {:>12.0}",
        "all",
        all_steps,
        all_secs,
        all_steps as f64 / all_secs
    );

    println!(
        "\n## episode generation, one core (scripted controller + simulation), 10 seeds per task"
    );
    for task in TASKS {
        let t0 = Instant::now();
        let mut steps = 0;
        for s in 0..10 {
            steps += expert_episode(task, 6_000 + s).len();
        }
        let secs = t0.elapsed().as_secs_f64();
        println!(
            "{:<16} {:>8} steps {:>8.3} s {:>10.0} steps/s",
            task,
            steps,
            secs,
            steps as f64 / secs
        );
    }

    if std::env::var_os("FORESIGHT_BENCH_SKIP_DATASET").is_some() {
        return;
    }
    let dir = tempfile::tempdir().expect("tempdir");
    let cfg = DatasetConfig {
        expert: 200,
        autonomous: 100,
        resume: false,
        ..DatasetConfig::default()
    };
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    let t0 = Instant::now();
    let comp = generate_dataset(dir.path(), &cfg, |_, _| {}).expect("dataset");
    let secs = t0.elapsed().as_secs_f64();
    let bytes: u64 = foresight_common::mcap_episode::list_episode_files(dir.path())
        .expect("list")
        .iter()
        .map(|p| std::fs::metadata(p).map_or(0, |m| m.len()))
        .sum();
    println!(
        "\n## default dataset: {} episodes, {} threads, {:.1} s wall, {:.1} MiB of MCAP",
        comp.written,
        threads,
        secs,
        bytes as f64 / (1 << 20) as f64
    );
    print!("{}", comp.table());
}
