//! Annotation files for robot episodes (format in docs/labeling.md): one JSON file per episode,
//! `<annotation_dir>/<file stem of the episode id>.json`, with the stage segments covering every
//! step and the stages completed in the episode.

use foresight_common::episode::Episode;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The `format` field of every annotation file.
pub const FORMAT: &str = "foresight.annotation";
/// The `version` field this build reads.
pub const VERSION: u32 = 1;

/// Steps `start..end` (end exclusive) attempt stage `stage`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Segment {
    pub stage: u32,
    pub start: u32,
    pub end: u32,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Annotation {
    /// Always [`FORMAT`].
    pub format: String,
    /// Always [`VERSION`] for this build.
    pub version: u32,
    /// Must equal the episode's id.
    pub episode_id: String,
    /// When present, must equal the episode's `num_stages`.
    #[serde(default)]
    pub num_stages: Option<u32>,
    /// Contiguous, in step order, covering steps `0..len` exactly.
    pub segments: Vec<Segment>,
    /// The stages completed in this episode (y = 1 for their steps).
    #[serde(default)]
    pub completed_stages: Vec<u32>,
}

impl Annotation {
    /// Parses an annotation from JSON text; the error names the problem (serde's line/column).
    pub fn from_json(text: &str) -> Result<Self, String> {
        let a: Annotation = serde_json::from_str(text).map_err(|e| {
            format!("not a valid annotation ({e}); see docs/labeling.md for the format")
        })?;
        if a.format != FORMAT {
            return Err(format!(
                "`format` is `{}`, expected `{FORMAT}`; see docs/labeling.md",
                a.format
            ));
        }
        if a.version != VERSION {
            return Err(format!(
                "`version` is {}, this build reads version {VERSION}; convert the file or \
                 upgrade foresight",
                a.version
            ));
        }
        Ok(a)
    }

    /// Checks this annotation against `ep`; the error says which field is wrong and how.
    pub fn validate_for(&self, ep: &Episode) -> Result<(), String> {
        if self.episode_id != ep.id {
            return Err(format!(
                "`episode_id` is `{}` but the episode is `{}`; the file belongs to another episode",
                self.episode_id, ep.id
            ));
        }
        if let Some(n) = self.num_stages
            && n != ep.num_stages
        {
            return Err(format!(
                "`num_stages` is {n} but task `{}` has {} stages",
                ep.task, ep.num_stages
            ));
        }
        if ep.num_stages == 0 {
            return Err(format!("episode `{}` has num_stages = 0", ep.id));
        }
        let len = ep.steps.len() as u32;
        let mut expected_start = 0u32;
        for (i, seg) in self.segments.iter().enumerate() {
            if seg.end <= seg.start {
                return Err(format!(
                    "segment {i} (steps {}..{}) is empty or reversed; `end` is exclusive and \
                     must be greater than `start`",
                    seg.start, seg.end
                ));
            }
            if seg.start > expected_start {
                return Err(format!(
                    "gap before segment {i}: steps {expected_start}..{} belong to no stage; \
                     segments must be contiguous",
                    seg.start
                ));
            }
            if seg.start < expected_start {
                return Err(format!(
                    "segment {i} starts at step {} and overlaps the previous one (which ends \
                     at {expected_start}); segments must not overlap",
                    seg.start
                ));
            }
            if seg.stage >= ep.num_stages {
                return Err(format!(
                    "segment {i} names stage {} but task `{}` has {} stages (0-based)",
                    seg.stage, ep.task, ep.num_stages
                ));
            }
            expected_start = seg.end;
        }
        if expected_start != len {
            return Err(format!(
                "segments cover steps 0..{expected_start} but the episode has {len} steps; the \
                 last segment's `end` must be {len}"
            ));
        }
        if let Some(s) = self.completed_stages.iter().find(|&&s| s >= ep.num_stages) {
            return Err(format!(
                "completed_stages names stage {s} but task `{}` has {} stages (0-based)",
                ep.task, ep.num_stages
            ));
        }
        Ok(())
    }
}

/// The file stem of an episode's annotation: its id with every character outside ASCII
/// letters, digits, `-`, `_` and `.` replaced by `_`.
pub fn file_stem(episode_id: &str) -> String {
    episode_id
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.') {
                c
            } else {
                '_'
            }
        })
        .collect()
}

/// A directory of annotation files.
#[derive(Debug, Clone)]
pub struct AnnotationDir {
    pub dir: PathBuf,
}

impl AnnotationDir {
    pub fn new(dir: impl Into<PathBuf>) -> Self {
        AnnotationDir { dir: dir.into() }
    }

    /// Where the annotation of `episode_id` lives.
    pub fn path_for(&self, episode_id: &str) -> PathBuf {
        self.dir.join(format!("{}.json", file_stem(episode_id)))
    }

    /// The annotation of `episode_id`: `Ok(None)` when there is no file, an error naming the
    /// file when it exists but cannot be read or parsed.
    pub fn find(&self, episode_id: &str) -> Result<Option<(Annotation, PathBuf)>, String> {
        let path = self.path_for(episode_id);
        read_annotation(&path).map(|a| a.map(|a| (a, path)))
    }
}

/// Reads one annotation file; `Ok(None)` when it does not exist.
pub fn read_annotation(path: &Path) -> Result<Option<Annotation>, String> {
    let text = match std::fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(format!("annotation {}: {e}", path.display())),
    };
    Annotation::from_json(&text)
        .map(Some)
        .map_err(|e| format!("annotation {}: {e}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_the_documented_example() {
        let text = r#"{
  "format": "foresight.annotation",
  "version": 1,
  "episode_id": "robot-2025-03-01/take-17",
  "num_stages": 3,
  "segments": [
    {"stage": 0, "start": 0, "end": 120},
    {"stage": 1, "start": 120, "end": 310},
    {"stage": 2, "start": 310, "end": 400}
  ],
  "completed_stages": [0, 1]
}"#;
        let a = Annotation::from_json(text).unwrap();
        assert_eq!(a.segments.len(), 3);
        assert_eq!(a.completed_stages, vec![0, 1]);
        assert_eq!(file_stem(&a.episode_id), "robot-2025-03-01_take-17");
    }

    #[test]
    fn format_errors_are_clear() {
        let e = Annotation::from_json("{").unwrap_err();
        assert!(e.contains("docs/labeling.md"), "{e}");
        let e =
            Annotation::from_json(r#"{"format":"x","version":1,"episode_id":"a","segments":[]}"#)
                .unwrap_err();
        assert!(e.contains("format"), "{e}");
        let e = Annotation::from_json(
            r#"{"format":"foresight.annotation","version":2,"episode_id":"a","segments":[]}"#,
        )
        .unwrap_err();
        assert!(e.contains("version"), "{e}");
        let e = Annotation::from_json(
            r#"{"format":"foresight.annotation","version":1,"episode_id":"a","segments":[],"extra":1}"#,
        )
        .unwrap_err();
        assert!(e.contains("extra"), "{e}");
    }

    #[test]
    fn dir_lookup() {
        let dir = tempfile::tempdir().unwrap();
        let d = AnnotationDir::new(dir.path());
        assert_eq!(d.find("e/1").unwrap(), None);
        std::fs::write(d.path_for("e/1"), "not json").unwrap();
        let e = d.find("e/1").unwrap_err();
        assert!(e.contains("e_1.json"), "{e}");
    }
}
