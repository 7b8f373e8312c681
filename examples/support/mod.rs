//! What the examples share (not an example itself: cargo builds only `examples/*.rs`).
// each example uses the part it needs
#![allow(dead_code)]

/// The environment variable `k` parsed as `T`, or `d` when it is unset or does not parse.
pub fn env<T: std::str::FromStr>(k: &str, d: T) -> T {
    std::env::var(k)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(d)
}

/// The flow policy (BC or ForesightFlow) in checkpoint `dir`, shared so that rollouts load the
/// weights once; `example` names the caller in the error.
pub fn load_flow_policy(
    dir: &str,
    example: &str,
) -> anyhow::Result<std::sync::Arc<foresight_policy::Policy>> {
    match foresight_policy::load_any_policy(dir.as_ref())? {
        foresight_policy::AnyPolicy::ForesightFlow(p) => Ok(std::sync::Arc::new(p)),
        _ => {
            anyhow::bail!("{dir}: {example} reads a flow policy's checkpoint (BC or ForesightFlow)")
        }
    }
}

/// One rollout of `policy` on `task`, trial `seed`, in the embedded simulator: best-of-`k`,
/// `execute_steps` of each chunk executed.
pub fn rollout(
    policy: &std::sync::Arc<foresight_policy::Policy>,
    task: &str,
    seed: u64,
    k: usize,
    execute_steps: usize,
    example: &str,
    rng: &mut impl rand::Rng,
) -> anyhow::Result<foresight_common::Episode> {
    let mut sim = foresight_sim::Sim::new();
    foresight_actor::rollout::run_episode_with(
        &mut sim,
        &mut || Ok((policy.clone(), 0)),
        task,
        seed,
        format!("{example}-{seed}"),
        example,
        foresight_actor::rollout::RolloutSettings { k, execute_steps },
        rng,
        &mut |_, _| {},
    )
}
