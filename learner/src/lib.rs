//! Learner-side plumbing that does not need the model: the durable replay store of labeled
//! episodes ([`replay`]), online ingest with acks ([`ingest`]) and the weights publisher
//! ([`weights`]), and the base policy every method fine-tunes from ([`pretrain`]).

pub mod baselines;
pub mod config;
pub mod ingest;
pub mod offline;
pub mod pretrain;
pub mod replay;
pub mod service;
pub mod weights;

pub use ingest::{Ingest, IngestMetrics};
pub use replay::{Appended, OpenReport, ReplayError, ReplayMetrics, ReplayPosition, ReplayStore};
pub use weights::WeightsPublisher;
