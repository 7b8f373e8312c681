//! An episode: the unit that actors produce, the labeler labels and the learner stores.

use serde::{Deserialize, Serialize};

/// Bumped whenever a field of [`Episode`] changes meaning or layout.
pub const EPISODE_SCHEMA_VERSION: u32 = 1;

/// Where an episode came from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum EpisodeSource {
    /// A scripted expert demonstration.
    Expert,
    /// An autonomous rollout of the generator, with the failure mode it injected, if any.
    Autonomous { failure_mode: Option<String> },
    /// A rollout of a learned policy by an actor.
    Policy {
        actor_id: String,
        policy_version: u64,
        k: u32,
    },
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StageEventKind {
    /// The robot started attempting this stage.
    Entered,
    /// The stage reached partial credit (0.5 points) without being completed.
    Partial,
    /// The stage was completed (1 point).
    Completed,
    /// The stage was undone or made impossible (e.g. a cube fell off the stack).
    Failed,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct StageEvent {
    /// Control step index at which the event happened.
    pub step: u32,
    /// Stage index, 0-based.
    pub stage: u32,
    pub kind: StageEventKind,
}

/// One control step: what was observed and what was done.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeStep {
    pub obs: Vec<f32>,
    pub action: Vec<f32>,
    /// Simulator or robot state for labeling and analysis; never a policy input.
    pub privileged: Vec<f32>,
}

/// A best-of-K decision made by the policy at `step`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ChunkDecision {
    pub step: u32,
    pub chosen: u32,
    pub scores: Vec<f32>,
}

/// Labels attached by the labeler: per step, the stage being attempted and the chunk target y
/// (DESIGN.md: y = 1 when that stage is completed in this episode, else 0).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StageLabels {
    pub stage_of_step: Vec<u32>,
    pub y: Vec<f32>,
    /// Where the labels came from: `sim_events` or `annotation`.
    pub source: String,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Episode {
    pub schema_version: u32,
    /// Globally unique; ingest is idempotent by this id.
    pub id: String,
    pub task: String,
    pub instruction: String,
    pub seed: u64,
    pub source: EpisodeSource,
    pub control_hz: f32,
    pub num_stages: u32,
    pub steps: Vec<EpisodeStep>,
    pub stage_events: Vec<StageEvent>,
    pub decisions: Vec<ChunkDecision>,
    pub labels: Option<StageLabels>,
}

/// The paper's outcome classes (figure 4).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Outcome {
    /// Every stage completed.
    Success,
    /// At least one stage completed, not all.
    Partial,
    /// No stage completed.
    Failure,
}

impl Outcome {
    pub fn as_str(self) -> &'static str {
        match self {
            Outcome::Success => "success",
            Outcome::Partial => "partial",
            Outcome::Failure => "failure",
        }
    }
}

impl Episode {
    pub fn len(&self) -> usize {
        self.steps.len()
    }

    pub fn is_empty(&self) -> bool {
        self.steps.is_empty()
    }

    /// Points per stage at the end of the episode: 1 when its last completion is not followed by
    /// a failure, 0.5 when it only reached partial credit, else 0 (the paper's appendix D.2 rule).
    pub fn stage_points(&self) -> Vec<f32> {
        let mut points = vec![0.0f32; self.num_stages as usize];
        for ev in &self.stage_events {
            let Some(p) = points.get_mut(ev.stage as usize) else {
                continue;
            };
            match ev.kind {
                StageEventKind::Completed => *p = 1.0,
                StageEventKind::Partial => *p = p.max(0.5),
                StageEventKind::Failed => *p = 0.0,
                StageEventKind::Entered => {}
            }
        }
        points
    }

    /// Normalized stage score in [0, 1]: the mean of [`Episode::stage_points`].
    pub fn stage_score(&self) -> f32 {
        let points = self.stage_points();
        if points.is_empty() {
            return 0.0;
        }
        points.iter().sum::<f32>() / points.len() as f32
    }

    pub fn outcome(&self) -> Outcome {
        let points = self.stage_points();
        let completed = points.iter().filter(|&&p| p >= 1.0).count();
        if !points.is_empty() && completed == points.len() {
            Outcome::Success
        } else if completed > 0 {
            Outcome::Partial
        } else {
            Outcome::Failure
        }
    }

    pub fn is_success(&self) -> bool {
        self.outcome() == Outcome::Success
    }
}
