//! The one content check of an episode from the network, run before it is labeled, stored or
//! acked (the labeler on raw episodes, the learner's ingest on labeled ones, the actor before
//! it spools its own): every size capped, every value finite and bounded, labels consistent.
//!
//! Bounds come from [`EpisodeLimits`] (the `[limits]` table of the labeler's and the learner's
//! config) and, where the receiver knows the environment, from its [`EpisodeShape`]
//! (observation and action lengths, task names). An episode that fails is quarantined by the
//! caller ([`crate::quarantine`]), counted by [`Invalid::reason`], and never acked.

use crate::episode::{Episode, EpisodeSource};
use serde::{Deserialize, Serialize};

/// Caps on what one episode may hold. The defaults are far above what the embedded suite
/// produces (obs 40 wide, actions 7, 400 steps, 4 stages) and far below what could hurt a
/// service (a worst-case default episode is a few tens of MB).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EpisodeLimits {
    /// Largest |x| of any observation, action, privileged value or score. The suite's values
    /// are metres, radians and normalized gripper states (well under 100); 1e4 leaves room for
    /// other units while keeping every square and sum of a batch far from f32 overflow.
    pub max_abs_value: f32,
    /// Most control steps per episode.
    pub max_steps: usize,
    /// Longest observation, action or privileged vector.
    pub max_dim: usize,
    /// Most stages of a task (allocation per stage happens while labeling).
    pub max_stages: u32,
    /// Most stage events and best-of-K decisions per episode.
    pub max_events: usize,
    /// Most candidates scored in one decision (K).
    pub max_candidates: usize,
    /// Longest id, task name, instruction, label source or failure mode, in bytes.
    pub max_text_len: usize,
    /// Lowest and highest control rate in Hz.
    pub min_control_hz: f32,
    pub max_control_hz: f32,
}

impl Default for EpisodeLimits {
    fn default() -> Self {
        EpisodeLimits {
            max_abs_value: 1e4,
            max_steps: 20_000,
            max_dim: 1024,
            max_stages: 64,
            max_events: 100_000,
            max_candidates: 256,
            max_text_len: 4096,
            min_control_hz: 0.1,
            max_control_hz: 10_000.0,
        }
    }
}

impl EpisodeLimits {
    /// Checks the limits themselves (a config error names the key).
    pub fn validate(&self) -> Result<(), String> {
        if !(self.max_abs_value.is_finite() && self.max_abs_value > 0.0) {
            return Err(format!(
                "limits.max_abs_value is {}; it must be finite and > 0 (default 1e4)",
                self.max_abs_value
            ));
        }
        if self.max_abs_value > 1e15 {
            return Err(format!(
                "limits.max_abs_value is {}; above 1e15 squares overflow f32 in training",
                self.max_abs_value
            ));
        }
        for (k, v) in [
            ("limits.max_steps", self.max_steps),
            ("limits.max_dim", self.max_dim),
            ("limits.max_events", self.max_events),
            ("limits.max_candidates", self.max_candidates),
            ("limits.max_text_len", self.max_text_len),
            ("limits.max_stages", self.max_stages as usize),
        ] {
            if v == 0 {
                return Err(format!("{k} is 0; it must be >= 1"));
            }
        }
        if self.max_stages > 1 << 16 {
            return Err(format!(
                "limits.max_stages is {}; at most 65536",
                self.max_stages
            ));
        }
        if !(self.min_control_hz > 0.0 && self.min_control_hz <= self.max_control_hz) {
            return Err(format!(
                "limits.min_control_hz ({}) must be > 0 and <= limits.max_control_hz ({})",
                self.min_control_hz, self.max_control_hz
            ));
        }
        Ok(())
    }
}

/// What the receiver knows of the environment's episodes.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct EpisodeShape {
    pub obs_dim: usize,
    pub action_dim: usize,
    /// Known task names; empty: any task.
    pub tasks: Vec<String>,
}

/// Why an episode was refused: [`Invalid::reason`] is the metric label, the detail names the
/// episode, the field and the bound.
#[derive(Debug, Clone, PartialEq)]
pub struct Invalid {
    pub reason: &'static str,
    pub detail: String,
}

impl std::fmt::Display for Invalid {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.detail)
    }
}

impl std::error::Error for Invalid {}

fn invalid(reason: &'static str, detail: String) -> Invalid {
    Invalid { reason, detail }
}

/// Checks `ep` against `limits` and `shape`; `labeled` requires labels (a labeled episode),
/// otherwise labels must be absent or consistent.
pub fn check_episode(
    ep: &Episode,
    limits: &EpisodeLimits,
    shape: Option<&EpisodeShape>,
    labeled: bool,
) -> Result<(), Invalid> {
    let id = &ep.id;
    let text = |what: &str, s: &str| -> Result<(), Invalid> {
        if s.len() > limits.max_text_len {
            return Err(invalid(
                "too_large",
                format!(
                    "episode `{}`: {what} is {} bytes, the limit is {} (limits.max_text_len)",
                    id.chars().take(64).collect::<String>(),
                    s.len(),
                    limits.max_text_len
                ),
            ));
        }
        Ok(())
    };
    text("the id", id)?;
    if id.is_empty() {
        return Err(invalid("bad_field", "episode id is empty".into()));
    }
    text("the task name", &ep.task)?;
    text("the instruction", &ep.instruction)?;
    match &ep.source {
        EpisodeSource::Autonomous {
            failure_mode: Some(m),
        } => text("the failure mode", m)?,
        EpisodeSource::Policy { actor_id, .. } => text("the actor id", actor_id)?,
        _ => {}
    }
    if let Some(s) = shape
        && !s.tasks.is_empty()
        && !s.tasks.contains(&ep.task)
    {
        return Err(invalid(
            "unknown_task",
            format!(
                "episode `{id}` is of task `{}`, which this environment does not have ({:?})",
                ep.task, s.tasks
            ),
        ));
    }
    if !(ep.control_hz.is_finite()
        && ep.control_hz >= limits.min_control_hz
        && ep.control_hz <= limits.max_control_hz)
    {
        return Err(invalid(
            "out_of_range",
            format!(
                "episode `{id}`: control_hz {} is outside [{}, {}] (limits.min/max_control_hz)",
                ep.control_hz, limits.min_control_hz, limits.max_control_hz
            ),
        ));
    }
    if ep.num_stages == 0 || ep.num_stages > limits.max_stages {
        return Err(invalid(
            "too_large",
            format!(
                "episode `{id}`: num_stages {} is outside [1, {}] (limits.max_stages)",
                ep.num_stages, limits.max_stages
            ),
        ));
    }
    let n = ep.steps.len();
    if n == 0 || n > limits.max_steps {
        return Err(invalid(
            "too_large",
            format!(
                "episode `{id}` has {n} steps; it must have between 1 and {} (limits.max_steps)",
                limits.max_steps
            ),
        ));
    }
    if ep.stage_events.len() > limits.max_events || ep.decisions.len() > limits.max_events {
        return Err(invalid(
            "too_large",
            format!(
                "episode `{id}` has {} stage events and {} decisions; the limit is {} each \
                 (limits.max_events)",
                ep.stage_events.len(),
                ep.decisions.len(),
                limits.max_events
            ),
        ));
    }
    let first = &ep.steps[0];
    let (obs_dim, action_dim, priv_dim) =
        (first.obs.len(), first.action.len(), first.privileged.len());
    if obs_dim == 0 || action_dim == 0 {
        return Err(invalid(
            "shape",
            format!("episode `{id}`: empty observation or action at step 0"),
        ));
    }
    if obs_dim.max(action_dim).max(priv_dim) > limits.max_dim {
        return Err(invalid(
            "too_large",
            format!(
                "episode `{id}`: vectors of {obs_dim}/{action_dim}/{priv_dim} values \
                 (obs/action/privileged); the limit is {} (limits.max_dim)",
                limits.max_dim
            ),
        ));
    }
    if let Some(s) = shape
        && (s.obs_dim != obs_dim || s.action_dim != action_dim)
    {
        return Err(invalid(
            "shape",
            format!(
                "episode `{id}` has observations of {obs_dim} and actions of {action_dim} \
                 values; this environment's are {} and {}",
                s.obs_dim, s.action_dim
            ),
        ));
    }
    let bound = limits.max_abs_value;
    let check_values = |what: &str, t: usize, v: &[f32]| -> Result<(), Invalid> {
        if let Some((i, x)) = v
            .iter()
            .enumerate()
            .find(|(_, x)| !(x.is_finite() && x.abs() <= bound))
        {
            let reason = if x.is_finite() {
                "out_of_range"
            } else {
                "non_finite"
            };
            return Err(invalid(
                reason,
                format!(
                    "episode `{id}`: {what}[{i}] at step {t} is {x}; values must be finite with \
                     |x| <= {bound} (limits.max_abs_value)"
                ),
            ));
        }
        Ok(())
    };
    for (t, s) in ep.steps.iter().enumerate() {
        if s.obs.len() != obs_dim || s.action.len() != action_dim || s.privileged.len() != priv_dim
        {
            return Err(invalid(
                "shape",
                format!(
                    "episode `{id}`: step {t} has {}/{}/{} values (obs/action/privileged), step \
                     0 has {obs_dim}/{action_dim}/{priv_dim}",
                    s.obs.len(),
                    s.action.len(),
                    s.privileged.len()
                ),
            ));
        }
        check_values("obs", t, &s.obs)?;
        check_values("action", t, &s.action)?;
        check_values("privileged", t, &s.privileged)?;
    }
    for (i, e) in ep.stage_events.iter().enumerate() {
        if e.stage >= ep.num_stages || e.step as usize >= n {
            return Err(invalid(
                "bad_field",
                format!(
                    "episode `{id}`: stage event {i} names stage {} at step {}; the episode has \
                     {} stages and {n} steps",
                    e.stage, e.step, ep.num_stages
                ),
            ));
        }
    }
    for (i, d) in ep.decisions.iter().enumerate() {
        if d.scores.len() > limits.max_candidates {
            return Err(invalid(
                "too_large",
                format!(
                    "episode `{id}`: decision {i} scores {} candidates; the limit is {} \
                     (limits.max_candidates)",
                    d.scores.len(),
                    limits.max_candidates
                ),
            ));
        }
        if d.step as usize >= n || (!d.scores.is_empty() && d.chosen as usize >= d.scores.len()) {
            return Err(invalid(
                "bad_field",
                format!(
                    "episode `{id}`: decision {i} at step {} chose candidate {} of {}",
                    d.step,
                    d.chosen,
                    d.scores.len()
                ),
            ));
        }
        check_values("decision scores", d.step as usize, &d.scores)?;
    }
    match (&ep.labels, labeled) {
        (None, true) => {
            return Err(invalid(
                "bad_labels",
                format!("episode `{id}` carries no labels"),
            ));
        }
        (None, false) => {}
        (Some(l), _) => {
            text("the label source", &l.source)?;
            if l.stage_of_step.len() != n || l.y.len() != n {
                return Err(invalid(
                    "bad_labels",
                    format!(
                        "episode `{id}` has {n} steps but {} stage ids and {} targets",
                        l.stage_of_step.len(),
                        l.y.len()
                    ),
                ));
            }
            if let Some((t, y)) =
                l.y.iter()
                    .enumerate()
                    .find(|(_, y)| **y != 0.0 && **y != 1.0)
            {
                return Err(invalid(
                    "bad_labels",
                    format!("episode `{id}`: y at step {t} is {y}; targets are 0 or 1"),
                ));
            }
            if let Some((t, s)) = l
                .stage_of_step
                .iter()
                .enumerate()
                .find(|(_, s)| **s >= ep.num_stages)
            {
                return Err(invalid(
                    "bad_labels",
                    format!(
                        "episode `{id}`: stage id {s} at step {t}, but the episode has {} stages",
                        ep.num_stages
                    ),
                ));
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::episode::{
        ChunkDecision, EPISODE_SCHEMA_VERSION, EpisodeStep, StageEvent, StageEventKind, StageLabels,
    };

    fn ep() -> Episode {
        Episode {
            schema_version: EPISODE_SCHEMA_VERSION,
            id: "e".into(),
            task: "cube_stack".into(),
            instruction: "stack".into(),
            seed: 1,
            source: EpisodeSource::Expert,
            control_hz: 10.0,
            num_stages: 2,
            steps: vec![
                EpisodeStep {
                    obs: vec![0.5; 4],
                    action: vec![0.1; 2],
                    privileged: vec![1.0],
                };
                3
            ],
            stage_events: vec![StageEvent {
                step: 1,
                stage: 1,
                kind: StageEventKind::Completed,
            }],
            decisions: vec![ChunkDecision {
                step: 0,
                chosen: 1,
                scores: vec![0.1, 0.9],
            }],
            labels: Some(StageLabels {
                stage_of_step: vec![0, 1, 1],
                y: vec![0.0, 1.0, 1.0],
                source: "sim_events".into(),
            }),
        }
    }

    fn reason(e: &Episode, shape: Option<&EpisodeShape>, labeled: bool) -> &'static str {
        check_episode(e, &EpisodeLimits::default(), shape, labeled)
            .unwrap_err()
            .reason
    }

    #[test]
    fn good_episode_passes_and_each_bad_field_is_named() {
        let l = EpisodeLimits::default();
        l.validate().unwrap();
        check_episode(&ep(), &l, None, true).unwrap();
        let shape = EpisodeShape {
            obs_dim: 4,
            action_dim: 2,
            tasks: vec!["cube_stack".into()],
        };
        check_episode(&ep(), &l, Some(&shape), true).unwrap();

        let mut e = ep();
        e.steps[2].obs[1] = 3e38;
        assert_eq!(reason(&e, None, true), "out_of_range");
        let err = check_episode(&e, &l, None, true).unwrap_err();
        assert!(err.detail.contains("obs[1] at step 2"), "{err}");
        assert!(err.detail.contains("limits.max_abs_value"), "{err}");
        e.steps[2].obs[1] = f32::NAN;
        assert_eq!(reason(&e, None, true), "non_finite");

        let mut e = ep();
        e.labels.as_mut().unwrap().y[0] = f32::NAN;
        assert_eq!(reason(&e, None, true), "bad_labels");
        e.labels.as_mut().unwrap().y[0] = 0.5;
        assert_eq!(reason(&e, None, true), "bad_labels");

        let mut e = ep();
        e.num_stages = 1 << 28;
        assert_eq!(reason(&e, None, false), "too_large");
        e.num_stages = 0;
        assert_eq!(reason(&e, None, false), "too_large");

        let mut e = ep();
        e.labels = None;
        assert_eq!(reason(&e, None, true), "bad_labels");
        check_episode(&e, &l, None, false).unwrap();

        let mut e = ep();
        e.steps[1].action.push(0.0);
        assert_eq!(reason(&e, None, true), "shape");
        let mut e = ep();
        e.task = "other".into();
        assert_eq!(reason(&e, Some(&shape), true), "unknown_task");
        let wide = EpisodeShape {
            obs_dim: 5,
            ..shape.clone()
        };
        assert_eq!(reason(&ep(), Some(&wide), true), "shape");

        let mut e = ep();
        e.stage_events[0].stage = 2;
        assert_eq!(reason(&e, None, true), "bad_field");
        let mut e = ep();
        e.decisions[0].chosen = 2;
        assert_eq!(reason(&e, None, true), "bad_field");
        let mut e = ep();
        e.decisions[0].scores = vec![0.0; 1000];
        assert_eq!(reason(&e, None, true), "too_large");
        let mut e = ep();
        e.control_hz = f32::INFINITY;
        assert_eq!(reason(&e, None, true), "out_of_range");
        let mut e = ep();
        e.instruction = "x".repeat(5000);
        assert_eq!(reason(&e, None, true), "too_large");
        let mut e = ep();
        e.steps.clear();
        e.labels = None;
        e.stage_events.clear();
        e.decisions.clear();
        assert_eq!(reason(&e, None, false), "too_large");
        let mut e = ep();
        e.labels.as_mut().unwrap().stage_of_step[0] = 7;
        assert_eq!(reason(&e, None, true), "bad_labels");
    }

    #[test]
    fn bad_limits_are_named() {
        let l = EpisodeLimits {
            max_abs_value: f32::NAN,
            ..Default::default()
        };
        assert!(l.validate().unwrap_err().contains("limits.max_abs_value"));
        let l = EpisodeLimits {
            max_steps: 0,
            ..Default::default()
        };
        assert!(l.validate().unwrap_err().contains("limits.max_steps"));
    }
}
