//! The actor: the durable episode spool ([`spool`]), validated weight swaps ([`weights`]), and
//! the parts that run the policy (`foresight-policy`): rollouts, evaluation and the policy server.

pub mod config;
pub mod eval;
pub mod policy_weights;
pub mod remote_env;
pub mod rollout;
pub mod serve;
pub mod service;
pub mod slot;
pub mod spool;
pub mod weights;

pub use spool::{Backoff, Spool, SpoolError, SpoolMetrics, SpoolSender};
pub use weights::{
    Current, Offer, WeightsDecoder, WeightsListener, WeightsMetrics, WeightsReceiver,
};
