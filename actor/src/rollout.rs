//! Rolling the policy out: best-of-K chunks executed in receding-horizon fashion, the first
//! `execute_steps` of each chosen chunk, with weights swapped only between chunks.

use foresight_common::{
    ChunkDecision, EPISODE_SCHEMA_VERSION, Environment, Episode, EpisodeSource, EpisodeStep,
};
use foresight_policy::{ChunkPolicy, Policy};
use rand::Rng;
use std::sync::Arc;
use std::time::Instant;

/// Steps of each chosen chunk executed before the next decision, by default: 4 of H = 16
/// (measured against 8 on suite v2's learning curves, docs/benchmarks.md).
pub const DEFAULT_EXECUTE_STEPS: usize = 4;

/// How the actor samples and executes chunks.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RolloutSettings {
    /// Candidates per decision (best-of-K).
    pub k: usize,
    /// Steps of each chosen chunk executed before deciding again (1..=H).
    pub execute_steps: usize,
}

/// Where the policy for the next chunk comes from: the weights in use and their version.
pub trait PolicySource {
    fn current(&mut self) -> anyhow::Result<(Arc<Policy>, u64)>;
}

/// How the actor executes (and records) one action dimension.
#[derive(Clone, Copy, PartialEq, Debug)]
enum ActionKind {
    /// A normalized command, clamped to [-1, 1].
    Bounded,
    /// An absolute target of an observed quantity (`EnvSpec::action_anchors`), as it is.
    Target,
    /// Read by its sign (`EnvSpec::binary_actions`): +1 when > 0, otherwise (NaN too) -1.
    Binary,
}

impl ActionKind {
    fn executed(self, a: f32) -> f32 {
        match self {
            ActionKind::Bounded => a.clamp(-1.0, 1.0),
            ActionKind::Target => a,
            ActionKind::Binary if a > 0.0 => 1.0,
            ActionKind::Binary => -1.0,
        }
    }
}

/// A fixed policy (evaluation).
pub struct Fixed(pub Arc<Policy>, pub u64);

impl PolicySource for Fixed {
    fn current(&mut self) -> anyhow::Result<(Arc<Policy>, u64)> {
        Ok((self.0.clone(), self.1))
    }
}

/// One episode of `task` from `seed`. `on_decision(k, seconds)` sees every decision's latency.
#[allow(clippy::too_many_arguments)]
pub fn run_episode(
    env: &mut dyn Environment,
    source: &mut dyn PolicySource,
    task: &str,
    seed: u64,
    id: String,
    actor_id: &str,
    settings: RolloutSettings,
    rng: &mut impl Rng,
    on_decision: &mut dyn FnMut(usize, f64),
) -> anyhow::Result<Episode> {
    run_episode_with(
        env,
        &mut || source.current(),
        task,
        seed,
        id,
        actor_id,
        settings,
        rng,
        on_decision,
    )
}

/// [`run_episode`] for any kind of policy (ForesightFlow, IDQL, FQL: [`ChunkPolicy`]);
/// `source()` gives the policy for the next chunk and its version.
#[allow(clippy::too_many_arguments)]
pub fn run_episode_with<P: ChunkPolicy>(
    env: &mut dyn Environment,
    source: &mut dyn FnMut() -> anyhow::Result<(Arc<P>, u64)>,
    task: &str,
    seed: u64,
    id: String,
    actor_id: &str,
    settings: RolloutSettings,
    rng: &mut impl Rng,
    on_decision: &mut dyn FnMut(usize, f64),
) -> anyhow::Result<Episode> {
    let spec = env.spec(task)?;
    let mut obs = env.reset(task, seed)?;
    let (mut policy, first_version) = source()?;
    let task_index = policy.config().task_index(task)?;
    let da = policy.config().action_dim;
    anyhow::ensure!(
        da == spec.action_dim && policy.config().obs_dim == spec.obs_dim,
        "policy expects obs/action dims {}/{}, the environment's task `{task}` has {}/{}",
        policy.config().obs_dim,
        da,
        spec.obs_dim,
        spec.action_dim
    );
    anyhow::ensure!(
        policy.config().action_anchors == spec.action_anchors,
        "policy learns actions relative to the anchors {:?}, the environment's task `{task}` reports {:?}",
        policy.config().action_anchors,
        spec.action_anchors
    );
    // Unanchored dimensions are commands in [-1, 1]; anchored ones are absolute targets in the
    // environment's units (a TCP position, a wrist angle), which the environment bounds itself.
    let mut kind = vec![ActionKind::Bounded; da];
    for &[d, _] in &spec.action_anchors {
        kind[d] = ActionKind::Target;
    }
    for &d in &spec.binary_actions {
        anyhow::ensure!(
            d < da,
            "the environment's task `{task}` names binary action {d}, past its action_dim {da}"
        );
        kind[d] = ActionKind::Binary;
    }
    let execute = settings.execute_steps.clamp(1, policy.config().horizon);
    let mut steps = Vec::new();
    let mut events = Vec::new();
    let mut decisions = Vec::new();
    let mut chunk: Vec<f32> = Vec::new();
    let mut cursor = execute;
    for t in 0..spec.max_steps {
        if cursor >= execute {
            if t > 0 {
                policy = source()?.0;
            }
            let start = Instant::now();
            let d = policy.decide_chunk(&obs.state, task_index, settings.k, rng)?;
            on_decision(settings.k, start.elapsed().as_secs_f64());
            decisions.push(ChunkDecision {
                step: t as u32,
                chosen: d.chosen as u32,
                scores: d.scores,
            });
            chunk = d.chunk;
            cursor = 0;
        }
        let action: Vec<f32> = chunk[cursor * da..(cursor + 1) * da]
            .iter()
            .zip(&kind)
            .map(|(&a, k)| k.executed(a))
            .collect();
        cursor += 1;
        let result = env.step(&action)?;
        steps.push(EpisodeStep {
            obs: obs.state,
            action,
            privileged: obs.privileged,
        });
        events.extend(result.events);
        obs = result.observation;
        if result.done {
            break;
        }
    }
    Ok(Episode {
        schema_version: EPISODE_SCHEMA_VERSION,
        id,
        task: task.to_string(),
        instruction: spec.instruction,
        seed,
        source: EpisodeSource::Policy {
            actor_id: actor_id.to_string(),
            policy_version: first_version,
            k: settings.k as u32,
        },
        control_hz: spec.control_hz,
        num_stages: spec.stage_names.len() as u32,
        steps,
        stage_events: events,
        decisions,
        labels: None,
    })
}
