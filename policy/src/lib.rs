//! The ForesightFlow policy (paper sections 2-3, appendices A-B), file by file:
//!
//! | paper | file |
//! |---|---|
//! | endpoint x = [a; s], config (H, tau, M, NFE, ...) | `config.rs` |
//! | velocity field v_theta with action and potential heads (B.2) | `model/` |
//! | path x_sigma, CFM target u, Euler integration (Eq. 3) | `flow.rs` |
//! | boundary estimate, baseline V_hat, advantage (Eq. 11, 13, 14) | `baseline.rs` |
//! | AWR weight, decoupled / coupled / BC losses (Eq. 15, 16) | `loss.rs` |
//! | one training step (Algorithm 1) | `trainer.rs` |
//! | best-of-K self-guided inference (Eq. 9, 17; Algorithm 2) | `sampler.rs` |
//! | chunks (i, t) and stage targets y (Eq. 10) | `batch.rs` |
//! | chunk-relative action targets (openpi's delta actions) | `anchors.rs` |
//! | normalization, checkpoints | `normalize.rs`, `checkpoint.rs` |
//! | weights messages' payload: encode, decode, interface hash | `wire.rs` |
//! | separate critics: twin Q, V, expectile, TD (B.4, B.5) | `critic.rs`, `transitions.rs` |
//! | the methods of the comparison: objectives, critics, deployment | `methods.rs` |
//! | IDQL and FQL baselines; one interface over the three | `idql.rs`, `fql.rs`, `any_policy.rs` |

pub mod anchors;
pub mod any_policy;
pub mod baseline;
pub mod batch;
pub mod checkpoint;
pub mod config;
pub mod critic;
pub mod device;
pub mod flow;
pub mod fql;
pub mod idql;
pub mod loss;
pub mod methods;
pub mod model;
pub mod normalize;
pub mod sampler;
pub mod trainer;
pub mod transitions;
pub mod wire;

pub use any_policy::{AnyPolicy, ChunkPolicy, ParamCounts, load_any_policy};
pub use batch::{Batch, ChunkDataset};
pub use checkpoint::{WeightsBlob, fine_tune_trainer, load_policy, load_trainer, save_checkpoint};
pub use config::{
    Backbone, BaselineSource, BaselineState, NormalizationMode, PolicyConfig, PotentialCoupling,
    RolloutChunks, TargetLevel, TimeSampling, WeightNormalization,
};
pub use methods::Method;
pub use normalize::Normalizer;
pub use sampler::{Decision, Policy};
pub use trainer::{StepStats, Trainer};

/// Parameter counts of a network: the whole, and the potential's own parts (its head, and its
/// trunk where it has one).
pub fn parameter_counts(model: &model::VelocityField) -> (usize, usize) {
    use burn::module::Module;
    (model.num_params(), model.potential_params())
}
