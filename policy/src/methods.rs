//! The methods of the comparison, one enum for the learner, the report and the command line:
//! how each trains (its flow objective, whether a separate critic trains beside the flow) and
//! how it is deployed (self-guided best-of-K or single-sample).
//!
//! A flow's training objective ([`crate::PolicyConfig::objective`]) is named by the method whose
//! flow loss it is: `bc`, `filtered_bc`, `coupled`, `decoupled`, or `cfm`. IDQL's and FQL's
//! flows are BC flows ([`Method::flow_objective`]); their critics train separately
//! (`idql.rs`, `fql.rs`), and their checkpoints say so in `method.json` (`any_policy.rs`).

use serde::{Deserialize, Serialize};

/// A method of the comparison, by the slug the command line, the configs and the checkpoints
/// use (`bc`, `filtered_bc`, `coupled`, `decoupled`, `idql`, `fql`, `cfm`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Method {
    /// Plain CFM on actions over all data.
    Bc,
    /// Plain CFM on actions over successful episodes only.
    FilteredBc,
    /// ForesightFlow with the AWR weight on both the action and the potential terms (the
    /// ablation of Table 5 / Figure 5).
    Coupled,
    /// ForesightFlow, decoupled AWR (Eq. 16): the weight on the action term only; the
    /// potential stays uniformly supervised.
    Decoupled,
    /// IDQL (appendix B.4): the BC flow and a separate IQL critic (twin Q + V) that picks among
    /// the flow's candidates.
    Idql,
    /// FQL (appendix B.5): a frozen BC teacher distilled into a one-step student with Q
    /// maximization and a BC anchor, twin Q.
    Fql,
    /// Plain CFM on the whole endpoint [a; s], unweighted: the generative model of Thm A.1.
    /// Not a method of the comparison: the objective of the tests of Thm A.1 (and of the
    /// learning-curve example's `LOSS=cfm`).
    Cfm,
}

impl Method {
    /// The default comparison set (`foresight reproduce` without `--method`).
    pub const ALL: [Method; 4] = [
        Method::Bc,
        Method::FilteredBc,
        Method::Coupled,
        Method::Decoupled,
    ];

    /// The separate-critic baselines; selectable with `--method`, not in the default set
    /// [`Method::ALL`] (FQL's training costs about 10x ForesightFlow's, docs/benchmarks.md).
    pub const SEPARATE_CRITIC: [Method; 2] = [Method::Idql, Method::Fql];

    /// Every variant, in the order error messages list them.
    pub const EVERY: [Method; 7] = [
        Method::Bc,
        Method::FilteredBc,
        Method::Coupled,
        Method::Decoupled,
        Method::Idql,
        Method::Fql,
        Method::Cfm,
    ];

    /// The name the paper's tables and the report use.
    pub fn name(self) -> &'static str {
        match self {
            Method::Bc => "BC",
            Method::FilteredBc => "Filtered BC",
            Method::Coupled => "FF-coupled",
            Method::Decoupled => "FF-decoupled",
            Method::Idql => "IDQL",
            Method::Fql => "FQL",
            Method::Cfm => "CFM",
        }
    }

    /// The name in configs, checkpoints, file names and on the command line.
    pub fn slug(self) -> &'static str {
        match self {
            Method::Bc => "bc",
            Method::FilteredBc => "filtered_bc",
            Method::Coupled => "coupled",
            Method::Decoupled => "decoupled",
            Method::Idql => "idql",
            Method::Fql => "fql",
            Method::Cfm => "cfm",
        }
    }

    /// The objective its flow trains with: the method itself, or BC for IDQL's and FQL's flows.
    pub fn flow_objective(self) -> Method {
        match self {
            Method::Idql | Method::Fql => Method::Bc,
            m => m,
        }
    }

    /// Whether a critic trains beside the flow (IDQL, FQL).
    pub fn has_separate_critic(self) -> bool {
        matches!(self, Method::Idql | Method::Fql)
    }

    /// Whether the method is ForesightFlow (coupled or decoupled AWR): it generates a potential
    /// and ranks its own candidates.
    pub fn is_foresight(self) -> bool {
        matches!(self, Method::Coupled | Method::Decoupled)
    }

    /// Whether its flow has a potential coordinate. The BC-style flows (BC, filtered BC, and
    /// so the flows inside IDQL and FQL) have none: its slot of the network input is held at 0
    /// in training and inference alike, so nothing of `y` reaches them (DESIGN.md).
    pub fn has_potential(self) -> bool {
        !matches!(self.flow_objective(), Method::Bc | Method::FilteredBc)
    }

    /// Whether its flow objective needs the one-step baseline (and so the extra boundary pass).
    pub fn uses_baseline(self) -> bool {
        matches!(self.flow_objective(), Method::Coupled | Method::Decoupled)
    }

    /// The candidates per decision of the paper's deployment protocol (Table 1): ForesightFlow
    /// self-guided with `k`, the other methods single-sample.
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
            Method::Cfm => 4,
            Method::Idql => 5,
            Method::Fql => 6,
        }
    }

    /// The slugs of every method, comma-separated, for messages.
    pub fn slugs() -> String {
        Method::EVERY.map(Method::slug).join(", ")
    }
}

impl std::fmt::Display for Method {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.slug())
    }
}

impl std::str::FromStr for Method {
    type Err = anyhow::Error;
    /// A slug, in any case (`FQL` is `fql`).
    fn from_str(s: &str) -> anyhow::Result<Self> {
        let slug = s.to_ascii_lowercase();
        Method::EVERY
            .into_iter()
            .find(|m| m.slug() == slug)
            .ok_or_else(|| {
                anyhow::anyhow!("unknown method `{s}`; expected one of {}", Method::slugs())
            })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_slug_parses_back_to_its_method() {
        for m in Method::EVERY {
            assert_eq!(m.slug().parse::<Method>().unwrap(), m);
            assert_eq!(m.to_string().parse::<Method>().unwrap(), m);
            assert_eq!(m.slug().to_uppercase().parse::<Method>().unwrap(), m);
            // The serde name is the slug: configs, `method.json` and `results.json` agree.
            let json = serde_json::to_string(&m).unwrap();
            assert_eq!(json, format!("\"{}\"", m.slug()));
            assert_eq!(serde_json::from_str::<Method>(&json).unwrap(), m);
        }
        let every: std::collections::HashSet<_> = Method::EVERY.into_iter().collect();
        assert_eq!(every.len(), Method::EVERY.len());
        for m in Method::ALL.into_iter().chain(Method::SEPARATE_CRITIC) {
            assert!(every.contains(&m));
        }
    }

    #[test]
    fn an_unknown_name_lists_the_valid_ones() {
        let e = "sac".parse::<Method>().unwrap_err().to_string();
        assert!(e.contains("unknown method `sac`"), "{e}");
        for m in Method::EVERY {
            assert!(e.contains(m.slug()), "{e} lacks {m}");
        }
        assert!(serde_json::from_str::<Method>("\"foresightflow\"").is_err());
    }

    #[test]
    fn the_methods_train_and_deploy_as_the_comparison_says() {
        assert_eq!(
            Method::ALL,
            [
                Method::Bc,
                Method::FilteredBc,
                Method::Coupled,
                Method::Decoupled
            ]
        );
        assert_eq!(Method::SEPARATE_CRITIC, [Method::Idql, Method::Fql]);
        for m in Method::EVERY {
            assert_eq!(
                m.has_separate_critic(),
                Method::SEPARATE_CRITIC.contains(&m)
            );
            let flow = m.flow_objective();
            assert!(!flow.has_separate_critic() && flow.flow_objective() == flow);
            assert_eq!(m.deployed_k(5), if m.is_foresight() { 5 } else { 1 });
            assert!(!m.uses_baseline() || m.has_potential());
        }
        assert_eq!(Method::Idql.flow_objective(), Method::Bc);
        assert!(!Method::Fql.has_potential() && !Method::Bc.has_potential());
        assert!(Method::Cfm.has_potential() && !Method::Cfm.uses_baseline());
        assert!(!Method::Cfm.is_foresight());
        let colors: std::collections::HashSet<_> = Method::EVERY.map(Method::color).into();
        assert_eq!(colors.len(), Method::EVERY.len());
    }
}
