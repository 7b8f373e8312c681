//! What a reproduction run depends on ([`ReproduceConfig`], recorded in `results.json`), who
//! ran it, and the hooks it reports progress through.

use foresight_learner::config::LearnerConfig;
use foresight_learner::pretrain::PretrainSettings;
use foresight_policy::Method;
use foresight_policy::PolicyConfig;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// Everything a reproduction run depends on, recorded in `results.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReproduceConfig {
    /// Report name: the run writes `reports/<name>/`.
    pub name: String,
    pub quick: bool,
    /// Dataset directory (MCAP episodes).
    pub dataset: PathBuf,
    /// Output directory (`reports/<name>`).
    pub out_dir: PathBuf,
    pub methods: Vec<Method>,
    /// Gradient steps per method.
    pub steps: u64,
    /// Gradient steps of IDQL's critic and of FQL's student + critic (their flows train for
    /// `steps`); `None`: half of `steps`. IDQL's critic step costs 2.8x a flow step and FQL's
    /// student step (the teacher's ODE inside) about 5x, so at half the steps six methods x 3
    /// seeds fit in 90 minutes on 2 cores (docs/benchmarks.md).
    #[serde(default)]
    pub critic_steps: Option<u64>,
    /// Training seeds per method: run i trains from init and sampling seed `model.seed + i`
    /// (PolicyConfig.seed) on the same data, and every run is evaluated on the same fixed trial
    /// seeds. SR is reported as the mean over seeds with a Wilson interval over trials x seeds.
    #[serde(default = "one_seed")]
    pub seeds: usize,
    pub batch_size: usize,
    /// The policy's hyperparameters (the learner's defaults unless overridden; a
    /// `results.json` of an older build names the objective `loss_mode`).
    #[serde(deserialize_with = "foresight_policy::config::deserialize_legacy")]
    pub model: PolicyConfig,
    /// The peak learning rate of every method fine-tuning from the base (the learner's
    /// `fine_tune_learning_rate` unless overridden).
    pub fine_tune_learning_rate: f64,
    /// IDQL's and FQL's settings (the learner's `[baselines]`; its `critic_steps` is not used
    /// here, `critic_steps` above is).
    #[serde(default)]
    pub baselines: foresight_learner::config::BaselineSettings,
    /// The base policy every flow method fine-tunes from (`foresight pretrain`; ensured first:
    /// reused when its `base.json` matches, trained otherwise); `None` trains from scratch.
    /// With a base, the methods keep its normalizer.
    #[serde(default)]
    pub base: Option<PathBuf>,
    /// Gradient steps and expert demonstrations per task of that base.
    #[serde(default = "default_base_steps")]
    pub base_steps: u64,
    #[serde(default = "default_base_experts")]
    pub base_experts: usize,
    /// Which draw of base and data (`foresight_sim::dataset::DatasetConfig::draw`): draw `d`
    /// shifts the seeds of the base's demonstrations, its init and the dataset's episodes, so
    /// the calibration can be judged over several draws (docs/results.md); 0 is the default.
    #[serde(default)]
    pub draw: u64,
    /// Tasks evaluated (and analysed).
    pub eval_tasks: Vec<String>,
    /// Evaluation trials per task and setting.
    pub trials: usize,
    /// K of the self-guided protocol (Table 1 runs ForesightFlow at this K, Table 7 adds K = 1).
    pub k: usize,
    /// Steps of each chunk executed before deciding again.
    pub execute_steps: usize,
    /// The task of the stage-wise ablation (Table 5).
    pub stage_task: String,
    /// Every n-th episode of each task (by id) is held out of training for the analyses.
    pub holdout_every: usize,
    /// Held-out frames for the value calibration (Figure 5).
    pub calibration_frames: usize,
    pub calibration_bins: usize,
    /// Noise samples averaged per frame for a potential read-out (calibration, curves).
    pub potential_samples: usize,
    /// Held-out observations per task for the ranking fidelity (Table 6).
    pub ranking_observations: usize,
    /// Candidates per observation (the paper: 8).
    pub ranking_k: usize,
    /// The high-NFE reference (the paper: 100).
    pub ranking_reference_nfe: usize,
    /// Steps timed per training variant (compute comparison).
    pub timing_steps: u64,
    /// NFE of the multi-step baseline in the compute comparison (the paper: 20).
    pub timing_baseline_nfe: usize,
    /// Frame stride of the potential-over-time curves (appendix E).
    pub curve_stride: usize,
    /// Worker threads for training (one method per thread) and evaluation (one env per thread).
    pub threads: usize,
    pub seed: u64,
}

fn one_seed() -> usize {
    1
}

fn default_base_steps() -> u64 {
    foresight_learner::pretrain::DEFAULT_BASE_STEPS
}

fn default_base_experts() -> usize {
    foresight_learner::pretrain::DEFAULT_BASE_EXPERTS
}

fn default_threads() -> usize {
    std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1)
}

impl ReproduceConfig {
    /// The full run: every task, 100 trials per task and setting, as the paper.
    pub fn full(dataset: PathBuf) -> Self {
        let learner = LearnerConfig::default();
        ReproduceConfig {
            name: "full".into(),
            quick: false,
            dataset,
            out_dir: PathBuf::from("reports/full"),
            methods: Method::ALL.to_vec(),
            steps: 6000,
            critic_steps: None,
            seeds: 3,
            batch_size: learner.batch_size,
            model: learner.model,
            fine_tune_learning_rate: learner.fine_tune_learning_rate,
            baselines: learner.baselines.clone(),
            base: Some(PathBuf::from(foresight_learner::pretrain::DEFAULT_BASE_DIR)),
            base_steps: default_base_steps(),
            base_experts: default_base_experts(),
            draw: 0,
            eval_tasks: foresight_sim::TASKS.iter().map(|t| t.to_string()).collect(),
            trials: 100,
            k: 5,
            execute_steps: foresight_actor::rollout::DEFAULT_EXECUTE_STEPS,
            stage_task: foresight_sim::TASKS[0].to_string(),
            holdout_every: 10,
            calibration_frames: 8000,
            calibration_bins: 10,
            potential_samples: 4,
            ranking_observations: 128,
            ranking_k: 8,
            ranking_reference_nfe: 100,
            timing_steps: 200,
            timing_baseline_nfe: 20,
            curve_stride: 2,
            threads: default_threads(),
            seed: 0,
        }
    }

    /// Under 20 minutes on a 2-core machine: fewer steps and trials, smaller analyses.
    pub fn quick(dataset: PathBuf) -> Self {
        ReproduceConfig {
            name: "quick".into(),
            quick: true,
            out_dir: PathBuf::from("reports/quick"),
            steps: 2000,
            trials: 10,
            calibration_frames: 2000,
            ranking_observations: 32,
            timing_steps: 60,
            curve_stride: 4,
            ..ReproduceConfig::full(dataset)
        }
    }

    /// Gradient steps of the separate critics (`critic_steps`, by default half of `steps`).
    pub fn separate_critic_steps(&self) -> u64 {
        self.critic_steps.unwrap_or(self.steps.div_ceil(2))
    }

    pub fn validate(&self) -> anyhow::Result<()> {
        anyhow::ensure!(!self.methods.is_empty(), "no methods to train");
        if let Some(m) = self.methods.iter().find(|m| **m == Method::Cfm) {
            anyhow::bail!(
                "method {m} is the unweighted generative model of Thm A.1, not a method of the \
                 comparison; choose from {}",
                Method::ALL
                    .into_iter()
                    .chain(Method::SEPARATE_CRITIC)
                    .map(Method::slug)
                    .collect::<Vec<_>>()
                    .join(", ")
            );
        }
        anyhow::ensure!(!self.eval_tasks.is_empty(), "no tasks to evaluate");
        for t in self.eval_tasks.iter().chain([&self.stage_task]) {
            anyhow::ensure!(
                foresight_sim::task_index(t).is_some(),
                "unknown task `{t}`; the suite has {:?}",
                foresight_sim::TASKS
            );
        }
        anyhow::ensure!(
            self.eval_tasks.contains(&self.stage_task),
            "the stage-ablation task `{}` is not among the evaluated tasks {:?}",
            self.stage_task,
            self.eval_tasks
        );
        anyhow::ensure!(
            self.steps > 0 && self.batch_size > 0,
            "steps and batch size must be >= 1"
        );
        anyhow::ensure!(
            self.critic_steps != Some(0),
            "critic_steps must be >= 1 (leave it out for half of `steps`)"
        );
        anyhow::ensure!(self.trials > 0 && self.k > 0, "trials and K must be >= 1");
        anyhow::ensure!(self.seeds >= 1, "seeds must be >= 1");
        anyhow::ensure!(
            self.holdout_every >= 2,
            "holdout_every must be >= 2 (every n-th episode is held out)"
        );
        anyhow::ensure!(
            self.ranking_k >= 2 && self.ranking_reference_nfe >= 1,
            "ranking needs K >= 2"
        );
        anyhow::ensure!(self.potential_samples >= 1 && self.curve_stride >= 1);
        foresight_sim::dataset::check_draw(self.draw)?;
        anyhow::ensure!(
            self.base.is_none() || (self.base_steps >= 1 && self.base_experts >= 1),
            "the base needs steps and experts >= 1 (or no base: --no-base)"
        );
        Ok(())
    }

    /// What the base of this run is trained from: the run's model settings (with BC) and batch,
    /// `base_steps` steps on `base_experts` demonstrations of every task.
    /// Draw `draw` shifts the demonstrations' seeds and the init seed.
    pub fn base_settings(&self) -> PretrainSettings {
        let offset = foresight_sim::dataset::draw_offset(self.draw);
        PretrainSettings {
            steps: self.base_steps,
            experts_per_task: self.base_experts,
            seed_base: foresight_learner::pretrain::BASE_SEED_BASE + offset,
            batch_size: self.batch_size,
            model: self.model.clone().with_seed(self.model.seed + self.draw),
            threads: self.threads,
            ..PretrainSettings::default()
        }
    }
}

/// Who ran it and from what.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Provenance {
    pub command: String,
    pub commit: String,
}

/// Progress and log hooks, so the CLI can draw bars and a test can stay quiet.
pub struct Hooks<'a> {
    /// (phase label, done, total).
    pub progress: &'a (dyn Fn(&str, u64, u64) + Sync),
    pub log: &'a (dyn Fn(&str) + Sync),
}

impl Hooks<'_> {
    pub fn quiet() -> Hooks<'static> {
        Hooks {
            progress: &|_, _, _| {},
            log: &|_| {},
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_draw_moves_every_seed_of_base_and_data_and_draw_0_is_the_default() {
        let mut cfg = ReproduceConfig::full(PathBuf::from("data/dataset"));
        let default = cfg.base_settings();
        assert_eq!(default.seed_base, PretrainSettings::default().seed_base);
        assert_eq!(default.model.seed, cfg.model.seed);
        cfg.draw = 2;
        cfg.validate().unwrap();
        let other = cfg.base_settings();
        assert_eq!(
            other.seed_base,
            default.seed_base + 2 * foresight_sim::dataset::DRAW_SEED_STRIDE
        );
        assert_eq!(other.model.seed, cfg.model.seed + 2);
        assert_ne!(
            other, default,
            "a base of another draw is another cache entry"
        );
        cfg.draw = foresight_sim::dataset::MAX_DRAWS;
        let err = cfg.validate().unwrap_err().to_string();
        assert!(err.contains("draw"), "{err}");
    }
}
