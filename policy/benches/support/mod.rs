//! What both benchmarks share: the benchmarked model's shape.

use foresight_policy::{Backbone, PolicyConfig};

pub const OBS_DIM: usize = 64;
pub const ACTION_DIM: usize = 10;

/// A `usize` from the environment.
pub fn env(k: &str) -> Option<usize> {
    std::env::var(k).ok().and_then(|v| v.parse().ok())
}

/// The default model over 5 tasks, or another width/depth from FORESIGHT_BENCH_D_MODEL / _DEPTH.
/// FORESIGHT_BENCH_BACKBONE=residual_mlp benchmarks the learner's default network instead
/// (`foresight_learner::config::default_model`: a residual MLP 512 wide, 3 blocks of ratio 1),
/// unless D_MODEL / DEPTH say otherwise.
pub fn bench_config() -> PolicyConfig {
    let mut c = PolicyConfig::new(
        ACTION_DIM,
        OBS_DIM,
        (0..5).map(|i| format!("task{i}")).collect(),
    );
    match std::env::var("FORESIGHT_BENCH_BACKBONE").as_deref() {
        Ok("residual_mlp") => {
            c = c
                .with_backbone(Backbone::ResidualMlp)
                .with_d_model(512)
                .with_depth(3)
                .with_mlp_ratio(1);
        }
        Ok("transformer") | Err(_) => {}
        Ok(other) => panic!(
            "FORESIGHT_BENCH_BACKBONE={other}: give transformer (the default) or residual_mlp"
        ),
    }
    if let Some(d) = env("FORESIGHT_BENCH_D_MODEL") {
        c.d_model = d;
    }
    if let Some(d) = env("FORESIGHT_BENCH_DEPTH") {
        c.depth = d;
    }
    c
}
