//! Actor-side plumbing that does not need the model: the durable episode spool ([`spool`])
//! and validated weight swaps ([`weights`]).

pub mod config;
pub mod eval;
pub mod policy_weights;
pub mod remote_env;
pub mod rollout;
pub mod serve;
pub mod service;
pub mod spool;
pub mod weights;

pub use spool::{Backoff, Spool, SpoolError, SpoolMetrics, SpoolSender};
pub use weights::{
    Current, Offer, WeightsDecoder, WeightsListener, WeightsMetrics, WeightsReceiver,
};
