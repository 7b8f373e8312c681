//! Episode MCAP files: encode and decode time per episode and file size, for the same expert
//! episodes with the Foxglove 3D topics (the simulator's privileged layout) and without them
//! (privileged vectors one float longer, so no scene / tf channel is written).
//!
//! `cargo bench --workspace --bench episode_files` (FORESIGHT_BENCH_ROUNDS, default 5:
//! rounds over the episodes; each figure is the median over rounds).

use foresight_common::mcap_episode::{decode_episode, encode_episode};
use foresight_sim::{TASKS, expert_episode};
use std::path::Path;
use std::time::Instant;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    let rounds: usize = std::env::var("FORESIGHT_BENCH_ROUNDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(5);
    let with: Vec<_> = TASKS
        .iter()
        .flat_map(|t| (0..4).map(move |s| expert_episode(t, 7_000 + s)))
        .collect();
    let without: Vec<_> = with
        .iter()
        .cloned()
        .map(|mut ep| {
            for s in &mut ep.steps {
                s.privileged.push(0.0);
            }
            ep
        })
        .collect();
    let steps: usize = with.iter().map(|e| e.len()).sum();
    println!(
        "## episode files: {} expert episodes ({} per task), {steps} steps, {rounds} rounds, medians",
        with.len(),
        with.len() / TASKS.len()
    );
    println!(
        "{:<16} {:>12} {:>12} {:>12} {:>14}",
        "3D topics", "encode ms/ep", "decode ms/ep", "KiB/ep", "bytes/step"
    );
    for (name, eps) in [("with", &with), ("without", &without)] {
        let (mut enc, mut dec) = (Vec::new(), Vec::new());
        let mut bytes = 0usize;
        for _ in 0..rounds {
            let t0 = Instant::now();
            let files: Vec<Vec<u8>> = eps.iter().map(|e| encode_episode(e).unwrap()).collect();
            enc.push(t0.elapsed().as_secs_f64() * 1e3 / eps.len() as f64);
            bytes = files.iter().map(Vec::len).sum();
            let t0 = Instant::now();
            for (f, e) in files.iter().zip(eps.iter()) {
                let d = decode_episode(Path::new("bench.mcap"), f).unwrap();
                assert_eq!(d.steps.len(), e.steps.len());
                std::hint::black_box(d);
            }
            dec.push(t0.elapsed().as_secs_f64() * 1e3 / eps.len() as f64);
        }
        println!(
            "{:<16} {:>12.2} {:>12.2} {:>12.1} {:>14.1}",
            name,
            median(enc),
            median(dec),
            bytes as f64 / 1024.0 / eps.len() as f64,
            bytes as f64 / steps as f64
        );
    }
}
