//! The labeler: attaches per-step stage ids and chunk targets y to raw episodes, from the
//! simulator's stage events or from annotation files (docs/labeling.md).
//!
//! - [`label`]: the pure labeling functions, also used offline by the learner on a dataset.
//! - [`annotation`]: the annotation file format for robot data.
//! - [`service`]: the Zenoh service (`foresight labeler`), configured by [`config`].

pub mod annotation;
pub mod config;
pub mod label;
pub mod service;

pub use annotation::{Annotation, AnnotationDir, Segment};
pub use label::{
    LabelError, LabelOutcome, SOURCE_ANNOTATION, SOURCE_SIM_EVENTS, label_episode, label_in_place,
    labels_from_annotation, labels_from_events,
};
pub use service::{Handled, LabelerCore, LabelerMetrics, Publish};
