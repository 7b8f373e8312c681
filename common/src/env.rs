//! The environment contract: what an actor drives, whether the embedded simulator, a remote
//! simulator, or a robot driver behind the Zenoh bridge.

use crate::episode::StageEvent;
use serde::{Deserialize, Serialize};

/// Static description of one task of an environment.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EnvSpec {
    /// Task name, e.g. `cube_stack`.
    pub task: String,
    /// The language instruction given to the policy.
    pub instruction: String,
    /// Length of the policy observation vector (proprioception + object state).
    pub obs_dim: usize,
    /// Length of one primitive action.
    pub action_dim: usize,
    /// Length of the privileged state vector recorded for labeling (never a policy input).
    pub privileged_dim: usize,
    /// Control frequency in Hz.
    pub control_hz: f32,
    /// Maximum number of control steps before the episode times out.
    pub max_steps: usize,
    /// Human-readable stage names, in order.
    pub stage_names: Vec<String>,
    /// `[action index, observation index]` pairs: those action dimensions are absolute targets
    /// of the observed quantity (a TCP coordinate, a joint angle), which the policy learns and
    /// predicts relative to its value at the start of the chunk (openpi's delta actions).
    /// Empty: every action dimension is learned as it is.
    #[serde(default)]
    pub action_anchors: Vec<[usize; 2]>,
    /// Action dimensions the environment reads by their sign alone (a gripper: > 0 closes,
    /// otherwise opens). The actor executes and records them as +1 / -1, the command as it
    /// acts, so a policy's hedged 0.3 is stored as the close it was, as a demonstration's is.
    #[serde(default)]
    pub binary_actions: Vec<usize>,
}

/// What the policy sees, plus the privileged state that only the labeler may use.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Observation {
    pub state: Vec<f32>,
    pub privileged: Vec<f32>,
}

/// The result of one control step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StepResult {
    pub observation: Observation,
    /// Stage events that happened during this step; their `step` field is the index of this step.
    pub events: Vec<StageEvent>,
    /// True when the episode ended (all stages done, an unrecoverable failure, or the horizon).
    pub done: bool,
}

/// An environment the actor can roll a policy out in.
pub trait Environment {
    /// Names of the tasks this environment serves.
    fn tasks(&self) -> Vec<String>;
    /// The spec of one task.
    fn spec(&self, task: &str) -> anyhow::Result<EnvSpec>;
    /// Start a new trial of `task`, randomized by `seed`; returns the first observation.
    fn reset(&mut self, task: &str, seed: u64) -> anyhow::Result<Observation>;
    /// Apply one primitive action (length `action_dim`).
    fn step(&mut self, action: &[f32]) -> anyhow::Result<StepResult>;
}
