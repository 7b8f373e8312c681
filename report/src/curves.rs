//! Appendix E: the potential along held-out episodes, beside their stage targets and stage
//! completions.

use crate::config::ReproduceConfig;
use crate::potential::{Frame, frame_scores, label_of};
use foresight_common::{Episode, Outcome, StageEventKind};
use foresight_policy::Policy;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// Appendix E: the potential along one held-out episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Curve {
    pub task: String,
    pub episode: String,
    pub outcome: Outcome,
    pub steps: Vec<u32>,
    pub potential: Vec<f64>,
    /// The stage target y at the same steps.
    pub y: Vec<f64>,
    /// Steps at which a stage was completed.
    pub completions: Vec<u32>,
}

/// The potential of `ep` every `cfg.curve_stride` steps.
pub(crate) fn curve(
    policy: &Policy,
    ep: &Episode,
    cfg: &ReproduceConfig,
    rng: &mut ChaCha8Rng,
) -> anyhow::Result<Curve> {
    let task = policy.config.task_index(&ep.task)?;
    let steps: Vec<usize> = (0..ep.steps.len()).step_by(cfg.curve_stride).collect();
    let frames: Vec<Frame> = steps
        .iter()
        .map(|&t| Frame {
            obs: &ep.steps[t].obs,
            task,
        })
        .collect();
    let potential = frame_scores(
        policy,
        &frames,
        cfg.potential_samples,
        policy.config.nfe,
        rng,
        &mut |_| {},
    )?;
    Ok(Curve {
        task: ep.task.clone(),
        episode: ep.id.clone(),
        outcome: ep.outcome(),
        y: steps.iter().map(|&t| label_of(ep, t)).collect(),
        steps: steps.iter().map(|&t| t as u32).collect(),
        potential,
        completions: ep
            .stage_events
            .iter()
            .filter(|e| e.kind == StageEventKind::Completed)
            .map(|e| e.step)
            .collect(),
    })
}
