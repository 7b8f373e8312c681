//! The methods of the comparison: how each trains and how it is deployed.

use foresight_policy::LossMode;
use serde::{Deserialize, Serialize};

/// A method of the comparison. IDQL and FQL are built and selectable with `--method`, outside
/// the default set [`Method::ALL`]: each variant says how it trains (`reproduce::train_method`) and how it
/// is deployed ([`Method::deployed_k`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Method {
    /// Plain CFM on actions over all data.
    Bc,
    /// Plain CFM on actions over successful episodes only.
    FilteredBc,
    /// ForesightFlow with the AWR weight on both terms (the ablation of Table 5 / Figure 5).
    Coupled,
    /// ForesightFlow, decoupled AWR (Eq. 16).
    Decoupled,
    /// IDQL (appendix B.4): the BC flow and a separate IQL critic (twin Q + V) that picks the
    /// max-Q candidate (`foresight_learner::baselines`).
    Idql,
    /// FQL (appendix B.5): a frozen BC teacher distilled into a one-step student with Q
    /// maximization and a BC anchor, twin Q.
    Fql,
}

impl Method {
    pub const ALL: [Method; 4] = [
        Method::Bc,
        Method::FilteredBc,
        Method::Coupled,
        Method::Decoupled,
    ];

    /// The separate-critic baselines; selectable with `--method`, not in the default set
    /// [`Method::ALL`] (FQL's training costs about 10x ForesightFlow's, docs/benchmarks.md).
    pub const SEPARATE_CRITIC: [Method; 2] = [Method::Idql, Method::Fql];

    pub fn name(self) -> &'static str {
        match self {
            Method::Bc => "BC",
            Method::FilteredBc => "Filtered BC",
            Method::Coupled => "FF-coupled",
            Method::Decoupled => "FF-decoupled",
            Method::Idql => "IDQL",
            Method::Fql => "FQL",
        }
    }

    /// The learner's method for the separate-critic baselines; `None` for the flow-only ones.
    pub fn separate_critic(self) -> Option<foresight_policy::Method> {
        match self {
            Method::Idql => Some(foresight_policy::Method::Idql),
            Method::Fql => Some(foresight_policy::Method::Fql),
            _ => None,
        }
    }

    pub fn slug(self) -> &'static str {
        match self {
            Method::Bc => "bc",
            Method::FilteredBc => "filtered_bc",
            Method::Coupled => "coupled",
            Method::Decoupled => "decoupled",
            Method::Idql => "idql",
            Method::Fql => "fql",
        }
    }

    /// The policy objective of the method.
    pub fn loss_mode(self) -> LossMode {
        match self {
            Method::Bc => LossMode::Bc,
            Method::FilteredBc => LossMode::FilteredBc,
            Method::Coupled => LossMode::Coupled,
            Method::Decoupled => LossMode::Decoupled,
            // Their flows are BC flows; the critics train separately.
            Method::Idql | Method::Fql => LossMode::Bc,
        }
    }

    /// Whether the method generates a potential (and so can rank candidates itself).
    pub fn is_foresight(self) -> bool {
        matches!(self, Method::Coupled | Method::Decoupled)
    }

    /// The candidates per decision of the paper's deployment protocol (Table 1): ForesightFlow
    /// self-guided with `k`, the imitation baselines single-sample.
    pub fn deployed_k(self, k: usize) -> usize {
        if self.is_foresight() { k } else { 1 }
    }

    /// A stable color index for plots.
    pub fn color(self) -> usize {
        match self {
            Method::Bc => 0,
            Method::FilteredBc => 1,
            Method::Coupled => 3,
            Method::Decoupled => 2,
            Method::Idql => 5,
            Method::Fql => 6,
        }
    }
}

impl std::str::FromStr for Method {
    type Err = anyhow::Error;
    fn from_str(s: &str) -> anyhow::Result<Self> {
        Method::ALL
            .into_iter()
            .chain(Method::SEPARATE_CRITIC)
            .find(|m| m.slug() == s)
            .ok_or_else(|| {
                anyhow::anyhow!(
                    "unknown method `{s}`; expected one of bc, filtered_bc, coupled, decoupled, \
                     idql, fql"
                )
            })
    }
}
