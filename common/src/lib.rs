//! Types that every foresight service shares: episodes and their stage events, the environment
//! trait the actor drives, and the MCAP file layout episodes live in on disk.

pub mod config;
pub mod durable;
pub mod env;
pub mod episode;
pub mod foxglove_scene;
pub mod mcap_episode;
pub mod metrics;
pub mod protocol;
pub mod quarantine;
pub mod signing;
pub mod tls;
pub mod validate;

pub use env::{EnvSpec, Environment, Observation, StepResult};
pub use episode::{
    ChunkDecision, EPISODE_SCHEMA_VERSION, Episode, EpisodeSource, EpisodeStep, Outcome,
    StageEvent, StageEventKind, StageLabels,
};
