//! LeRobotDataset v3.0 in and out of foresight episodes (docs/lerobot.md).
//!
//! [`import`] reads a dataset written by the `lerobot` Python package (`meta/info.json`,
//! `meta/tasks.parquet`, `meta/episodes/chunk-*/file-*.parquet`,
//! `data/chunk-*/file-*.parquet` with many episodes per file) into [`Episode`]s: the state and
//! action vectors, the task of each episode, stage events from the named stage columns when
//! the data has them. Image and video features are reported in [`Imported::skipped`], never
//! dropped silently. [`export`] writes episodes as a dataset that `LeRobotDataset` opens.
//!
//! Its own crate because parquet and arrow are heavy and only the binary needs them.

mod arrays;
mod read;
mod write;

pub use read::{ImportOptions, Imported, Skipped, import};
pub use write::{ExportOptions, Exported, export};

use foresight_common::{StageEvent, StageEventKind};
use std::path::{Path, PathBuf};

/// The `codebase_version` of the datasets this crate reads and writes.
pub const CODEBASE_VERSION: &str = "v3.0";

/// `meta/info.json`, relative to the dataset root.
pub const INFO_PATH: &str = "meta/info.json";
/// `meta/tasks.parquet`: the task strings and their `task_index`.
pub const TASKS_PATH: &str = "meta/tasks.parquet";
/// `meta/stats.json`: per feature min, max, mean, std, count and quantiles.
pub const STATS_PATH: &str = "meta/stats.json";
/// The directory of the episode metadata files (`chunk-*/file-*.parquet`).
pub const EPISODES_DIR: &str = "meta/episodes";
/// Written by [`export`], read by [`import`] when present: the foresight task names, episode
/// ids, seeds and sources that LeRobot's format has no place for. LeRobot ignores it.
pub const SIDECAR_PATH: &str = "meta/foresight.json";
/// The default `data_path` template of v3.0.
pub const DEFAULT_DATA_PATH: &str = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet";

/// Per frame, the points of each stage after this frame's action: 0, 0.5 (partial credit) or 1
/// (completed), float32[num_stages]. foresight's own stage column (docs/lerobot.md).
pub const STAGE_POINTS: &str = "stage.points";
/// Per frame, the stage being attempted (0-based), int64[1]; -1 on every frame of an episode
/// without stage information (unlabeled). foresight's own stage column.
pub const STAGE_INDEX: &str = "stage.index";
/// LeRobot's success flag after this frame's action, bool[1] (e.g. in `lerobot/pusht`): read as
/// one stage when the data has no `stage.points`; written as "every stage completed".
pub const NEXT_SUCCESS: &str = "next.success";

/// Every failure names the file (or directory) and says what is wrong and how to fix it.
#[derive(Debug, thiserror::Error)]
#[error("{}: {problem}", file.display())]
pub struct Error {
    pub file: PathBuf,
    pub problem: String,
}

pub(crate) fn err(file: impl AsRef<Path>, problem: impl Into<String>) -> Error {
    Error {
        file: file.as_ref().to_path_buf(),
        problem: problem.into(),
    }
}

pub type Result<T> = std::result::Result<T, Error>;

/// A task name usable as a directory name and a Prometheus label: lowercase ASCII letters,
/// digits and `_`, at most 64 characters (`"Pick up the red cube."` → `pick_up_the_red_cube`).
pub fn task_slug(task: &str) -> String {
    let mut s = String::new();
    for c in task.chars() {
        if c.is_ascii_alphanumeric() {
            s.push(c.to_ascii_lowercase());
        } else if !s.ends_with('_') && !s.is_empty() {
            s.push('_');
        }
    }
    while s.ends_with('_') {
        s.pop();
    }
    s.truncate(64);
    while s.ends_with('_') {
        s.pop();
    }
    if s.is_empty() { "task".into() } else { s }
}

/// The stage pointer of the labeler (docs/labeling.md): it starts at stage 0; `Entered` moves it
/// to the entered stage; `Completed` and `Failed` move it to the lowest stage not completed (the
/// last once all are); `Partial` changes nothing.
#[derive(Debug, Clone)]
pub(crate) struct StagePointer {
    completed: Vec<bool>,
    pub current: u32,
}

impl StagePointer {
    pub fn new(num_stages: u32) -> Self {
        StagePointer {
            completed: vec![false; num_stages as usize],
            current: 0,
        }
    }

    pub fn apply(&mut self, ev: &StageEvent) {
        let s = ev.stage as usize;
        match ev.kind {
            StageEventKind::Entered => self.current = ev.stage,
            StageEventKind::Completed | StageEventKind::Failed => {
                if let Some(c) = self.completed.get_mut(s) {
                    *c = ev.kind == StageEventKind::Completed;
                }
                self.current = self
                    .completed
                    .iter()
                    .position(|c| !c)
                    .unwrap_or(self.completed.len().saturating_sub(1))
                    as u32;
            }
            StageEventKind::Partial => {}
        }
    }
}

/// Per step, the points of each stage after the step's events (the rule of
/// `Episode::stage_points`, applied step by step), and the stage attempted at each step.
pub(crate) fn stage_columns(
    len: usize,
    num_stages: u32,
    events: &[StageEvent],
) -> (Vec<Vec<f32>>, Vec<u32>) {
    let mut order: Vec<usize> = (0..events.len()).collect();
    order.sort_by_key(|&i| (events[i].step, i));
    let mut points = vec![0.0f32; num_stages as usize];
    let mut pointer = StagePointer::new(num_stages);
    let mut next = order.into_iter().peekable();
    let mut points_after = Vec::with_capacity(len);
    let mut stage_of_step = Vec::with_capacity(len);
    for t in 0..len {
        stage_of_step.push(pointer.current);
        while let Some(&i) = next.peek() {
            let ev = &events[i];
            if ev.step as usize != t {
                break;
            }
            if let Some(p) = points.get_mut(ev.stage as usize) {
                match ev.kind {
                    StageEventKind::Completed => *p = 1.0,
                    StageEventKind::Partial => *p = p.max(0.5),
                    StageEventKind::Failed => *p = 0.0,
                    StageEventKind::Entered => {}
                }
            }
            pointer.apply(ev);
            next.next();
        }
        points_after.push(points.clone());
    }
    (points_after, stage_of_step)
}

/// The inverse of [`stage_columns`]: stage events from the points after each step and,
/// when given, the stage attempted at each step. The first event is `Entered` of the first
/// step's stage at step 0 (as the simulator emits it), so an episode read from stage columns
/// always has an event and is labeled even when nothing was completed. A change of points gives
/// `Completed` (to 1), `Partial` (to 0.5 from 0) or `Failed` (down; followed by `Partial` when it
/// falls to 0.5, a completed stage undone to partial credit); a further `Entered` event
/// is added only where the labeler's pointer would otherwise disagree with the attempted stage,
/// so events that the labels do not depend on are not invented.
pub(crate) fn events_from_columns(
    points: &[Vec<f32>],
    stage_index: Option<&[u32]>,
) -> Vec<StageEvent> {
    let num_stages = points.first().map_or(0, |p| p.len()) as u32;
    let mut pointer = StagePointer::new(num_stages);
    let first = stage_index.and_then(|i| i.first().copied()).unwrap_or(0);
    let start = StageEvent {
        step: 0,
        stage: first,
        kind: StageEventKind::Entered,
    };
    pointer.apply(&start);
    let mut events = vec![start];
    let mut before = vec![0.0f32; num_stages as usize];
    for (t, now) in points.iter().enumerate() {
        for (s, (&a, &b)) in before.iter().zip(now).enumerate() {
            let kinds: &[StageEventKind] = if b > a {
                if b >= 1.0 {
                    &[StageEventKind::Completed]
                } else {
                    &[StageEventKind::Partial]
                }
            } else if b < a && b > 0.0 {
                // undone to partial credit: the simulator emits Failed, then Partial
                &[StageEventKind::Failed, StageEventKind::Partial]
            } else if b < a {
                &[StageEventKind::Failed]
            } else {
                continue;
            };
            for &kind in kinds {
                let ev = StageEvent {
                    step: t as u32,
                    stage: s as u32,
                    kind,
                };
                pointer.apply(&ev);
                events.push(ev);
            }
        }
        before.clone_from(now);
        if let Some(idx) = stage_index
            && let Some(&want) = idx.get(t + 1)
            && want != pointer.current
        {
            let ev = StageEvent {
                step: t as u32,
                stage: want,
                kind: StageEventKind::Entered,
            };
            pointer.apply(&ev);
            events.push(ev);
        }
    }
    events
}

#[cfg(test)]
mod tests {
    use super::*;
    use StageEventKind::*;

    fn ev(step: u32, stage: u32, kind: StageEventKind) -> StageEvent {
        StageEvent { step, stage, kind }
    }

    #[test]
    fn slugs() {
        assert_eq!(task_slug("Pick up the red cube."), "pick_up_the_red_cube");
        assert_eq!(task_slug("  open -- the drawer "), "open_the_drawer");
        assert_eq!(task_slug("日本"), "task");
        assert_eq!(task_slug(&"a b ".repeat(40)).len(), 63);
    }

    #[test]
    fn columns_round_trip_to_the_same_points_and_stages() {
        // 3 stages: enter 0, complete 0 at 2 (moves to 1), partial 1 at 3, fail 0 at 4 (moves
        // back to 0), complete 0 and enter 2 at 5 (skipping 1), complete 2 at 7 (back to the
        // lowest open stage, 1).
        let events = vec![
            ev(0, 0, Entered),
            ev(2, 0, Completed),
            ev(3, 1, Partial),
            ev(4, 0, Failed),
            ev(5, 0, Completed),
            ev(5, 2, Entered),
            ev(7, 2, Completed),
        ];
        let (points, stages) = stage_columns(9, 3, &events);
        assert_eq!(stages, vec![0, 0, 0, 1, 1, 0, 2, 2, 1]);
        assert_eq!(points[3], vec![1.0, 0.5, 0.0]);
        assert_eq!(points[8], vec![1.0, 0.5, 1.0]);
        let back = events_from_columns(&points, Some(&stages));
        let (points2, stages2) = stage_columns(9, 3, &back);
        assert_eq!(points2, points);
        assert_eq!(stages2, stages);
        // Entered(0)@0 starts the events; the Entered(2)@5 the labels need is kept.
        assert_eq!(back[0], ev(0, 0, Entered));
        assert!(back.contains(&ev(5, 2, Entered)));
        // Without the stage index, only the points: the pointer alone decides the stages.
        let plain = events_from_columns(&points, None);
        assert!(!plain.contains(&ev(5, 2, Entered)));
        assert_eq!(stage_columns(9, 3, &plain).0, points);
        // A second pass changes nothing.
        assert_eq!(events_from_columns(&points2, Some(&stages2)), back);
    }

    #[test]
    fn a_completed_stage_undone_to_partial_credit_keeps_its_half_point() {
        // as the simulator emits it: completed, then undone to partial credit in one step
        let events = vec![
            ev(0, 0, Entered),
            ev(1, 0, Partial),
            ev(2, 0, Completed),
            ev(4, 0, Failed),
            ev(4, 0, Partial),
        ];
        let (points, _) = stage_columns(6, 2, &events);
        assert_eq!(points[5], vec![0.5, 0.0]);
        let back = events_from_columns(&points, None);
        assert!(
            back.ends_with(&[ev(4, 0, Failed), ev(4, 0, Partial)]),
            "{back:?}"
        );
        assert_eq!(stage_columns(6, 2, &back).0, points);
    }
}
