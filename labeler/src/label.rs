//! The pure labeling functions: per-step stage ids and chunk targets y (DESIGN.md, paper eq. 3):
//! each step t belongs to the stage being attempted at t, and `y_t = 1` when that stage is
//! completed in the episode (its final points are 1 under [`Episode::stage_points`]), else 0.
//!
//! Two sources of stage information:
//! - the simulator's [`StageEvent`]s ([`labels_from_events`]);
//! - an annotation file for robot data ([`labels_from_annotation`], format in docs/labeling.md).

use crate::annotation::Annotation;
use foresight_common::episode::{Episode, StageEvent, StageEventKind, StageLabels};

/// `StageLabels::source` of labels derived from simulator events.
pub const SOURCE_SIM_EVENTS: &str = "sim_events";
/// `StageLabels::source` of labels taken from an annotation file.
pub const SOURCE_ANNOTATION: &str = "annotation";

/// Why an episode could not be labeled from a given source. The text names the episode and
/// what to fix.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LabelError {
    #[error("episode `{id}` has num_stages = 0; a task has at least one stage")]
    NoStages { id: String },
    #[error(
        "episode `{id}`: stage event {index} ({kind:?} at step {step}) names stage {stage}, but the \
         task has {num_stages} stages; the simulator emitted a bad event"
    )]
    EventStageOutOfRange {
        id: String,
        index: usize,
        step: u32,
        stage: u32,
        kind: StageEventKind,
        num_stages: u32,
    },
    #[error(
        "episode `{id}`: stage event {index} is at step {step}, but the episode has {len} steps; \
         the simulator emitted a bad event"
    )]
    EventStepOutOfRange {
        id: String,
        index: usize,
        step: u32,
        len: usize,
    },
    #[error("annotation {file}: {problem}")]
    BadAnnotation { file: String, problem: String },
}

/// Labels from the simulator's stage events.
///
/// The stage attempted at step t follows the events of the steps before t (an event's `step`
/// is the step during which it happened, so that step still belongs to the earlier stage):
/// it starts at stage 0; an `Entered` event moves it to the entered stage; a `Completed` or
/// `Failed` event moves it to the lowest stage not completed at that point (the last stage
/// once all are completed); `Partial` changes nothing.
pub fn labels_from_events(ep: &Episode) -> Result<StageLabels, LabelError> {
    check_events(ep)?;
    let n = ep.steps.len();
    let num_stages = ep.num_stages as usize;
    let mut events: Vec<(usize, &StageEvent)> = ep.stage_events.iter().enumerate().collect();
    // Stable by step: events of one step keep their order.
    events.sort_by_key(|(i, e)| (e.step, *i));

    let mut completed_now = vec![false; num_stages];
    let mut current = 0usize;
    let mut stage_of_step = Vec::with_capacity(n);
    let mut next = events.iter().peekable();
    for t in 0..n {
        // Apply the events of steps < t.
        while let Some((_, ev)) = next.peek() {
            if (ev.step as usize) >= t {
                break;
            }
            let s = ev.stage as usize;
            match ev.kind {
                StageEventKind::Entered => current = s,
                StageEventKind::Completed => {
                    completed_now[s] = true;
                    current = lowest_open(&completed_now);
                }
                StageEventKind::Failed => {
                    completed_now[s] = false;
                    current = lowest_open(&completed_now);
                }
                StageEventKind::Partial => {}
            }
            next.next();
        }
        stage_of_step.push(current as u32);
    }
    Ok(targets(ep, stage_of_step, SOURCE_SIM_EVENTS))
}

fn lowest_open(completed: &[bool]) -> usize {
    completed
        .iter()
        .position(|c| !c)
        .unwrap_or(completed.len().saturating_sub(1))
}

fn check_events(ep: &Episode) -> Result<(), LabelError> {
    if ep.num_stages == 0 {
        return Err(LabelError::NoStages { id: ep.id.clone() });
    }
    for (index, ev) in ep.stage_events.iter().enumerate() {
        if ev.stage >= ep.num_stages {
            return Err(LabelError::EventStageOutOfRange {
                id: ep.id.clone(),
                index,
                step: ev.step,
                stage: ev.stage,
                kind: ev.kind,
                num_stages: ep.num_stages,
            });
        }
        if ev.step as usize >= ep.steps.len() {
            return Err(LabelError::EventStepOutOfRange {
                id: ep.id.clone(),
                index,
                step: ev.step,
                len: ep.steps.len(),
            });
        }
    }
    Ok(())
}

/// y from the episode's final stage points: 1 where the attempted stage ends completed.
fn targets(ep: &Episode, stage_of_step: Vec<u32>, source: &str) -> StageLabels {
    let points = ep.stage_points();
    let y = stage_of_step
        .iter()
        .map(|&s| {
            if points.get(s as usize).copied().unwrap_or(0.0) >= 1.0 {
                1.0
            } else {
                0.0
            }
        })
        .collect();
    StageLabels {
        stage_of_step,
        y,
        source: source.to_string(),
    }
}

/// Labels from an annotation: its segments give the stage of every step, its completed
/// stages give y. `file` names the annotation in errors. The annotation's completion is
/// authoritative (robot data has no stage events to score).
pub fn labels_from_annotation(
    ep: &Episode,
    ann: &Annotation,
    file: &str,
) -> Result<StageLabels, LabelError> {
    ann.validate_for(ep)
        .map_err(|problem| LabelError::BadAnnotation {
            file: file.to_string(),
            problem,
        })?;
    let mut stage_of_step = Vec::with_capacity(ep.steps.len());
    for seg in &ann.segments {
        stage_of_step.extend(std::iter::repeat_n(
            seg.stage,
            (seg.end - seg.start) as usize,
        ));
    }
    let y = stage_of_step
        .iter()
        .map(|s| {
            if ann.completed_stages.contains(s) {
                1.0
            } else {
                0.0
            }
        })
        .collect();
    Ok(StageLabels {
        stage_of_step,
        y,
        source: SOURCE_ANNOTATION.to_string(),
    })
}

/// What [`label_in_place`] did.
#[derive(Debug, Clone, PartialEq)]
pub enum LabelOutcome {
    /// Labels were attached from this source ([`SOURCE_SIM_EVENTS`] or [`SOURCE_ANNOTATION`]).
    Labeled(&'static str),
    /// The episode has no stage events and no annotation: nothing to label from (yet).
    NoSource,
}

/// Labels `ep` in place. An annotation, when given, wins over stage events (it is an explicit
/// human override); otherwise stage events are used when the episode has any. An episode with
/// neither is left unlabeled and [`LabelOutcome::NoSource`] is returned; it must be kept, not
/// dropped. Used by the labeler service and the learner's offline phase.
pub fn label_in_place(
    ep: &mut Episode,
    annotation: Option<(&Annotation, &str)>,
) -> Result<LabelOutcome, LabelError> {
    if let Some((ann, file)) = annotation {
        ep.labels = Some(labels_from_annotation(ep, ann, file)?);
        return Ok(LabelOutcome::Labeled(SOURCE_ANNOTATION));
    }
    if !ep.stage_events.is_empty() {
        ep.labels = Some(labels_from_events(ep)?);
        return Ok(LabelOutcome::Labeled(SOURCE_SIM_EVENTS));
    }
    Ok(LabelOutcome::NoSource)
}

/// Labels `ep` in place, looking its annotation up in `annotations` when given: the one call
/// the learner's offline phase makes per dataset episode. A file that exists but is invalid is
/// an error naming it; an episode with no source is left unlabeled ([`LabelOutcome::NoSource`]).
pub fn label_episode(
    ep: &mut Episode,
    annotations: Option<&crate::annotation::AnnotationDir>,
) -> Result<LabelOutcome, LabelError> {
    let found = match annotations {
        Some(dir) => dir
            .find(&ep.id)
            .map_err(|problem| LabelError::BadAnnotation {
                file: dir.path_for(&ep.id).display().to_string(),
                problem,
            })?,
        None => None,
    };
    let file = found
        .as_ref()
        .map(|(_, p)| p.display().to_string())
        .unwrap_or_default();
    label_in_place(ep, found.as_ref().map(|(a, _)| (a, file.as_str())))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::annotation::Segment;
    use StageEventKind::*;
    use foresight_common::episode::{EPISODE_SCHEMA_VERSION, EpisodeSource, EpisodeStep};

    fn ep(len: usize, num_stages: u32, events: &[(u32, u32, StageEventKind)]) -> Episode {
        Episode {
            schema_version: EPISODE_SCHEMA_VERSION,
            id: "ep-1".into(),
            task: "cube_stack".into(),
            instruction: "stack".into(),
            seed: 1,
            source: EpisodeSource::Expert,
            control_hz: 10.0,
            num_stages,
            steps: vec![
                EpisodeStep {
                    obs: vec![0.0],
                    action: vec![0.0],
                    privileged: vec![],
                };
                len
            ],
            stage_events: events
                .iter()
                .map(|&(step, stage, kind)| StageEvent { step, stage, kind })
                .collect(),
            decisions: vec![],
            labels: None,
        }
    }

    #[test]
    fn full_success_all_ones() {
        let e = ep(
            8,
            2,
            &[
                (0, 0, Entered),
                (3, 0, Completed),
                (3, 1, Entered),
                (7, 1, Completed),
            ],
        );
        let l = labels_from_events(&e).unwrap();
        // Step 3 completed stage 0 and still belongs to it; stage 1 from step 4 on.
        assert_eq!(l.stage_of_step, vec![0, 0, 0, 0, 1, 1, 1, 1]);
        assert_eq!(l.y, vec![1.0; 8]);
        assert_eq!(l.source, SOURCE_SIM_EVENTS);
    }

    #[test]
    fn partial_episode_completed_stage_one_failed_stage_two() {
        let e = ep(
            6,
            3,
            &[
                (0, 0, Entered),
                (1, 0, Completed),
                (2, 1, Entered),
                (4, 1, Partial),
            ],
        );
        let l = labels_from_events(&e).unwrap();
        // After the completion at step 1, step 2 attempts stage 1 (lowest open); Entered at
        // step 2 keeps it at 1 from step 3.
        assert_eq!(l.stage_of_step, vec![0, 0, 1, 1, 1, 1]);
        // Partial credit is not completion: y = 0.
        assert_eq!(l.y, vec![1.0, 1.0, 0.0, 0.0, 0.0, 0.0]);
    }

    #[test]
    fn completion_undone_later_gives_zero() {
        // Stage 1 is completed at step 2 then fails at step 4 (cube fell): its final points
        // are 0, so every step attempting it has y = 0; after the failure the robot is back
        // on stage 1.
        let e = ep(
            7,
            2,
            &[(0, 0, Completed), (2, 1, Completed), (4, 1, Failed)],
        );
        let l = labels_from_events(&e).unwrap();
        assert_eq!(l.stage_of_step, vec![0, 1, 1, 1, 1, 1, 1]);
        assert_eq!(l.y, vec![1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
    }

    #[test]
    fn no_entered_events_use_progress() {
        let e = ep(5, 3, &[(1, 0, Completed), (2, 1, Completed)]);
        let l = labels_from_events(&e).unwrap();
        assert_eq!(l.stage_of_step, vec![0, 0, 1, 2, 2]);
        assert_eq!(l.y, vec![1.0, 1.0, 1.0, 0.0, 0.0]);
    }

    #[test]
    fn all_completed_stays_on_last_stage() {
        let e = ep(4, 2, &[(0, 0, Completed), (1, 1, Completed)]);
        let l = labels_from_events(&e).unwrap();
        assert_eq!(l.stage_of_step, vec![0, 1, 1, 1]);
        assert_eq!(l.y, vec![1.0; 4]);
    }

    #[test]
    fn entered_out_of_order_and_unsorted_events() {
        // Events listed out of step order are applied by step; a re-entry of stage 0 after
        // working on stage 1 is followed.
        let e = ep(6, 2, &[(3, 0, Entered), (0, 1, Entered), (4, 0, Completed)]);
        let l = labels_from_events(&e).unwrap();
        assert_eq!(l.stage_of_step, vec![0, 1, 1, 1, 0, 1]);
        assert_eq!(l.y, vec![1.0, 0.0, 0.0, 0.0, 1.0, 0.0]);
    }

    #[test]
    fn failure_episode_all_zero() {
        let e = ep(4, 2, &[(0, 0, Entered), (2, 0, Failed)]);
        let l = labels_from_events(&e).unwrap();
        assert_eq!(l.stage_of_step, vec![0, 0, 0, 0]);
        assert_eq!(l.y, vec![0.0; 4]);
    }

    #[test]
    fn bad_events_are_errors_naming_the_episode() {
        let e = ep(4, 2, &[(0, 5, Entered)]);
        let err = labels_from_events(&e).unwrap_err();
        assert!(matches!(
            err,
            LabelError::EventStageOutOfRange { stage: 5, .. }
        ));
        assert!(err.to_string().contains("ep-1"));
        let e = ep(4, 2, &[(4, 0, Completed)]);
        assert!(matches!(
            labels_from_events(&e).unwrap_err(),
            LabelError::EventStepOutOfRange {
                step: 4,
                len: 4,
                ..
            }
        ));
        let e = ep(4, 0, &[]);
        assert!(matches!(
            labels_from_events(&e).unwrap_err(),
            LabelError::NoStages { .. }
        ));
    }

    #[test]
    fn empty_episode_has_empty_labels() {
        let e = ep(0, 2, &[]);
        let l = labels_from_events(&e).unwrap();
        assert!(l.stage_of_step.is_empty() && l.y.is_empty());
    }

    fn ann(segments: &[(u32, u32, u32)], completed: &[u32]) -> Annotation {
        Annotation {
            format: crate::annotation::FORMAT.into(),
            version: crate::annotation::VERSION,
            episode_id: "ep-1".into(),
            num_stages: Some(3),
            segments: segments
                .iter()
                .map(|&(stage, start, end)| Segment { stage, start, end })
                .collect(),
            completed_stages: completed.to_vec(),
        }
    }

    #[test]
    fn annotation_labels() {
        let e = ep(6, 3, &[]);
        let a = ann(&[(0, 0, 2), (1, 2, 5), (2, 5, 6)], &[0, 2]);
        let l = labels_from_annotation(&e, &a, "a.json").unwrap();
        assert_eq!(l.stage_of_step, vec![0, 0, 1, 1, 1, 2]);
        assert_eq!(l.y, vec![1.0, 1.0, 0.0, 0.0, 0.0, 1.0]);
        assert_eq!(l.source, SOURCE_ANNOTATION);
    }

    #[test]
    fn bad_annotations_name_the_file_and_problem() {
        let e = ep(6, 3, &[]);
        let cases = [
            (ann(&[(0, 0, 2), (1, 3, 6)], &[]), "gap"),
            (ann(&[(0, 0, 2), (1, 1, 6)], &[]), "overlap"),
            (ann(&[(0, 0, 5)], &[]), "cover steps 0..5"),
            (ann(&[(0, 0, 7)], &[]), "cover steps 0..7"),
            (ann(&[(0, 0, 2), (3, 2, 6)], &[]), "stage 3"),
            (ann(&[(0, 0, 6)], &[4]), "completed_stages"),
            (ann(&[(0, 0, 0), (0, 0, 6)], &[]), "empty"),
        ];
        for (a, want) in cases {
            let err = labels_from_annotation(&e, &a, "robot/ep-1.json").unwrap_err();
            let s = err.to_string();
            assert!(s.contains("robot/ep-1.json"), "{s}");
            assert!(s.contains(want), "expected `{want}` in: {s}");
        }
        let mut wrong_id = ann(&[(0, 0, 6)], &[]);
        wrong_id.episode_id = "other".into();
        assert!(
            labels_from_annotation(&e, &wrong_id, "f")
                .unwrap_err()
                .to_string()
                .contains("other")
        );
        let mut wrong_n = ann(&[(0, 0, 6)], &[]);
        wrong_n.num_stages = Some(2);
        assert!(
            labels_from_annotation(&e, &wrong_n, "f")
                .unwrap_err()
                .to_string()
                .contains("num_stages")
        );
    }

    #[test]
    fn label_in_place_prefers_annotation_then_events_else_none() {
        let mut e = ep(3, 3, &[(0, 0, Completed)]);
        let a = ann(&[(2, 0, 3)], &[]);
        assert_eq!(
            label_in_place(&mut e, Some((&a, "f"))).unwrap(),
            LabelOutcome::Labeled(SOURCE_ANNOTATION)
        );
        assert_eq!(e.labels.as_ref().unwrap().stage_of_step, vec![2, 2, 2]);

        let mut e = ep(3, 3, &[(0, 0, Completed)]);
        assert_eq!(
            label_in_place(&mut e, None).unwrap(),
            LabelOutcome::Labeled(SOURCE_SIM_EVENTS)
        );
        assert_eq!(e.labels.as_ref().unwrap().y, vec![1.0, 0.0, 0.0]);

        let mut e = ep(3, 3, &[]);
        assert_eq!(
            label_in_place(&mut e, None).unwrap(),
            LabelOutcome::NoSource
        );
        assert!(e.labels.is_none());
    }

    #[test]
    fn label_episode_looks_up_the_annotation_dir() {
        let dir = tempfile::tempdir().unwrap();
        let d = crate::annotation::AnnotationDir::new(dir.path());
        let mut e = ep(3, 3, &[]);
        assert_eq!(
            label_episode(&mut e, Some(&d)).unwrap(),
            LabelOutcome::NoSource
        );
        std::fs::write(
            d.path_for("ep-1"),
            r#"{"format":"foresight.annotation","version":1,"episode_id":"ep-1",
                "segments":[{"stage":1,"start":0,"end":3}],"completed_stages":[1]}"#,
        )
        .unwrap();
        assert_eq!(
            label_episode(&mut e, Some(&d)).unwrap(),
            LabelOutcome::Labeled(SOURCE_ANNOTATION)
        );
        assert_eq!(e.labels.unwrap().y, vec![1.0; 3]);
        std::fs::write(d.path_for("ep-1"), "{").unwrap();
        let err = label_episode(&mut ep(3, 3, &[]), Some(&d)).unwrap_err();
        assert!(err.to_string().contains("ep-1.json"), "{err}");
    }
}
