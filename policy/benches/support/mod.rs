//! What both benchmarks share: the benchmarked model's shape.

use foresight_policy::PolicyConfig;

pub const OBS_DIM: usize = 64;
pub const ACTION_DIM: usize = 10;

/// A `usize` from the environment.
pub fn env(k: &str) -> Option<usize> {
    std::env::var(k).ok().and_then(|v| v.parse().ok())
}

/// The default model over 5 tasks, or another width/depth from FORESIGHT_BENCH_D_MODEL / _DEPTH.
pub fn bench_config() -> PolicyConfig {
    let mut c = PolicyConfig::new(
        ACTION_DIM,
        OBS_DIM,
        (0..5).map(|i| format!("task{i}")).collect(),
    );
    if let Some(d) = env("FORESIGHT_BENCH_D_MODEL") {
        c.d_model = d;
    }
    if let Some(d) = env("FORESIGHT_BENCH_DEPTH") {
        c.depth = d;
    }
    c
}
