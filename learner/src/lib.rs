//! The learner, built on the model (`foresight-policy`): the durable replay store of labeled
//! episodes ([`replay`]), online ingest with acks ([`ingest`]), the weights publisher
//! ([`weights`]), what the environment fixes about the policy ([`interface`]), the base policy
//! every method fine-tunes from ([`pretrain`]), offline and
//! online training ([`offline`], [`service`]) and the separate-critic baselines ([`baselines`]).

pub mod baselines;
pub mod config;
pub mod ingest;
pub mod interface;
pub mod offline;
pub mod pretrain;
pub mod replay;
pub mod service;
pub mod weights;

pub use ingest::{Ingest, IngestMetrics};
pub use replay::{Appended, OpenReport, ReplayError, ReplayMetrics, ReplayPosition, ReplayStore};
pub use weights::WeightsPublisher;
