//! `foresight reproduce`: from one dataset, one backbone and one step budget, train every method,
//! evaluate it under the paper's protocol and run the analyses of Tables 1/2, 5, 6, 7, Figures 5
//! and 7-9 and appendix E. The numbers land in [`Results`]; `markdown.rs` and `figures.rs` turn
//! them into `report.md` and PNGs.

use crate::calibration::{Bin, LabelSplit, calibration_curve, ece, label_split};
use crate::curvature::{curvature, fraction_below};
use crate::potential::{Frame, draw_noise, frame_scores, potential_paths};
use crate::ranking::{
    ObservationRanking, RankingSummary, TauByOutcome, median, rank_observation, summarize,
};
use crate::seeds::{SeedAverage, SeedTask, pool, training_seed};
use anyhow::Context as _;
use foresight_actor::eval::{TaskResult, evaluate};
use foresight_actor::rollout::RolloutSettings;
use foresight_common::{Environment, Episode, Outcome, StageEventKind};
use foresight_learner::config::{LearnerConfig, ModelSettings};
use foresight_learner::offline::{chunk_dataset, fit_normalizer, load_labeled_dataset, pretrain};
use foresight_learner::pretrain::{BaseInfo, PretrainProgress, PretrainSettings, ensure_base};
use foresight_learner::service::{EnvInterface, policy_config};
use foresight_policy::{AnyPolicy, ChunkDataset, LossMode, Policy, PolicyConfig, Trainer};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

/// A method of the comparison. IDQL and FQL are built and selectable with `--method`, outside
/// the default set [`Method::ALL`]: each variant says how it trains ([`train_method`]) and how it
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
    /// Training seeds per method: run i trains from init and sampling seed `model.seed + i`
    /// (PolicyConfig.seed) on the same data, and every run is evaluated on the same fixed trial
    /// seeds. SR is reported as the mean over seeds with a Wilson interval over trials x seeds.
    #[serde(default = "one_seed")]
    pub seeds: usize,
    pub batch_size: usize,
    /// The backbone and objective settings (the learner's defaults unless overridden).
    pub model: ModelSettings,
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
            seeds: 3,
            batch_size: learner.batch_size,
            model: learner.model,
            base: Some(PathBuf::from(foresight_learner::pretrain::DEFAULT_BASE_DIR)),
            base_steps: default_base_steps(),
            base_experts: default_base_experts(),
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

    pub fn validate(&self) -> anyhow::Result<()> {
        anyhow::ensure!(!self.methods.is_empty(), "no methods to train");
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
        anyhow::ensure!(
            self.base.is_none() || (self.base_steps >= 1 && self.base_experts >= 1),
            "the base needs steps and experts >= 1 (or no base: --no-base)"
        );
        Ok(())
    }

    /// What the base of this run is trained from: the run's model settings (with BC) and batch,
    /// `base_steps` steps on `base_experts` demonstrations of every task.
    pub fn base_settings(&self) -> PretrainSettings {
        PretrainSettings {
            steps: self.base_steps,
            experts_per_task: self.base_experts,
            batch_size: self.batch_size,
            model: self.model.clone(),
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

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainRun {
    pub method: Method,
    /// Index of the training seed (0 .. seeds) and the PolicyConfig.seed it trained from.
    #[serde(default)]
    pub seed: usize,
    #[serde(default)]
    pub policy_seed: u64,
    pub steps: u64,
    pub wall_s: f64,
    pub steps_per_s: f64,
    /// Mean loss over the last 10 % of steps.
    pub final_loss: f64,
    pub checkpoint: PathBuf,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalRun {
    pub method: Method,
    pub k: usize,
    /// Wall time of all seeds' evaluations.
    pub wall_s: f64,
    /// Pooled over the training seeds: per task, trials x seeds trials (SR the mean over seeds,
    /// stage score and completion likewise).
    pub results: Vec<TaskResult>,
    /// Each training seed's results, in seed order, on the same trial seeds.
    #[serde(default)]
    pub per_seed: Vec<Vec<TaskResult>>,
    /// Per task over seeds: SR with its 95 % Wilson interval, stage score with its spread,
    /// stage completion with intervals.
    #[serde(default)]
    pub tasks: Vec<SeedTask>,
    /// The average over tasks, with the same intervals.
    #[serde(default)]
    pub average: SeedAverage,
}

impl EvalRun {
    /// Pools the per-seed evaluations of one method at one K.
    pub fn from_seeds(
        method: Method,
        k: usize,
        wall_s: f64,
        per_seed: Vec<Vec<TaskResult>>,
    ) -> anyhow::Result<EvalRun> {
        let (results, tasks, average) = pool(&per_seed)?;
        Ok(EvalRun {
            method,
            k,
            wall_s,
            results,
            per_seed,
            tasks,
            average,
        })
    }

    /// The per-task summary over seeds.
    pub fn seed_task(&self, task: &str) -> Option<&SeedTask> {
        self.tasks.iter().find(|r| r.task == task)
    }

    pub fn mean_success(&self) -> f64 {
        self.results.iter().map(|r| r.success_rate).sum::<f64>() / self.results.len().max(1) as f64
    }
    pub fn mean_score(&self) -> f64 {
        self.results.iter().map(|r| r.stage_score).sum::<f64>() / self.results.len().max(1) as f64
    }
    pub fn task(&self, task: &str) -> Option<&TaskResult> {
        self.results.iter().find(|r| r.task == task)
    }
}

/// Figure 5: one method's potential on held-out frames, at one NFE.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CalibrationRun {
    pub method: Method,
    pub nfe: usize,
    pub split: LabelSplit,
    pub ece: f64,
    pub curve: Vec<Bin>,
    /// Histogram of the prediction on failure-labelled frames (same bins as `curve`), as
    /// fractions of those frames; likewise on success-labelled frames.
    pub failure_histogram: Vec<f64>,
    pub success_histogram: Vec<f64>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TaskRanking {
    pub task: String,
    pub summary: RankingSummary,
    /// Kendall tau restricted to observations from successful / unsuccessful episodes.
    pub tau_success: Option<f64>,
    pub tau_failure: Option<f64>,
    pub kappa_median: Option<f64>,
    pub kappa_below_0_1: Option<f64>,
    /// (NFE = 1 score, reference score) of every candidate, for the scatter.
    pub points: Vec<(f64, f64)>,
    /// Per-observation tau and whether the observation's episode succeeded.
    pub taus: Vec<(f64, bool)>,
    pub kappas: Vec<f64>,
    /// Median tau on observations from successful / unsuccessful episodes.
    #[serde(default)]
    pub by_outcome: TauByOutcome,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Ranking {
    pub method: Method,
    pub k: usize,
    pub reference_nfe: usize,
    pub per_task: Vec<TaskRanking>,
    /// Pooled over every observation of every task.
    pub overall: RankingSummary,
    pub kappa_median: Option<f64>,
    pub kappa_below_0_1: Option<f64>,
    /// Median tau by episode outcome, pooled over every task.
    #[serde(default)]
    pub by_outcome: TauByOutcome,
}

/// Training cost of the baseline variants, measured back to back in this run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Timing {
    pub steps: u64,
    pub batch_size: usize,
    /// (label, seconds per 1k steps).
    pub rows: Vec<(String, f64)>,
    pub baseline_nfe: usize,
    /// Seconds per 1k steps, decoupled with the one-step baseline / with the NFE baseline.
    pub one_step_s_per_1k: f64,
    pub multi_step_s_per_1k: f64,
    pub bc_s_per_1k: f64,
}

/// Appendix E: the potential along one held-out episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Curve {
    pub task: String,
    pub episode: String,
    pub outcome: Outcome,
    pub steps: Vec<u32>,
    pub potential: Vec<f64>,
    /// The stage target y at the same steps.
    pub y: Vec<f64>,
    /// Steps at which a stage was completed.
    pub completions: Vec<u32>,
}

/// The base policy the flow methods fine-tuned from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BaseRun {
    pub dir: PathBuf,
    /// Whether this run pretrained it (false: the cached one).
    pub trained: bool,
    /// Seconds this run spent on it (pretraining, or checking the cache).
    pub seconds: f64,
    /// Its `base.json`.
    pub info: BaseInfo,
    /// "pretrained N steps in S s (...)" or "cached at DIR (...)".
    pub summary: String,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DatasetSummary {
    pub episodes: usize,
    pub train_episodes: usize,
    pub heldout_episodes: usize,
    pub train_chunks: usize,
    pub heldout_frames: usize,
    pub unlabeled_skipped: usize,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Results {
    pub config: ReproduceConfig,
    pub provenance: Provenance,
    /// The embedded suite this build simulates (`foresight_sim::SUITE_VERSION`).
    #[serde(default)]
    pub suite_version: u32,
    /// The suite version of the dataset (its `suite.json`; 1 for a dataset without one).
    #[serde(default)]
    pub dataset_suite_version: Option<u32>,
    /// The training seed whose policies the single-policy analyses use (calibration, ranking
    /// fidelity, curvature, potential curves, Table 4).
    #[serde(default)]
    pub analysis_seed: usize,
    pub policy: String,
    pub parameters: usize,
    pub potential_head_parameters: usize,
    pub dataset: DatasetSummary,
    pub stage_names: Vec<(String, Vec<String>)>,
    pub training: Vec<TrainRun>,
    pub evaluation: Vec<EvalRun>,
    pub calibration: Vec<CalibrationRun>,
    pub ranking: Option<Ranking>,
    pub timing: Timing,
    pub curves: Vec<Curve>,
    pub notes: Vec<String>,
    /// (phase, seconds).
    pub phases: Vec<(String, f64)>,
    pub wall_s: f64,
    /// The Table 4 analogue, when a separate-critic baseline ran.
    #[serde(default)]
    pub efficiency: Vec<Efficiency>,
    /// The base policy every flow method fine-tuned from; `None`: from scratch.
    #[serde(default)]
    pub base: Option<BaseRun>,
}

/// One row of the Table 4 analogue: size, training compute and decision latency of a method.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Efficiency {
    pub method: Method,
    /// Policy, critic (value-related only) and training-only parameters.
    pub params: foresight_policy::ParamCounts,
    /// Training wall time of all its stages (methods train concurrently).
    pub train_s: f64,
    /// (K, median ms, p90 ms), measured side by side with the other rows.
    pub latency: Vec<(usize, f64, f64)>,
}

impl Results {
    pub fn eval(&self, method: Method, k: usize) -> Option<&EvalRun> {
        self.evaluation
            .iter()
            .find(|e| e.method == method && e.k == k)
    }

    pub fn stage_names(&self, task: &str) -> Vec<String> {
        self.stage_names
            .iter()
            .find(|(t, _)| t == task)
            .map(|(_, s)| s.clone())
            .unwrap_or_default()
    }
}

/// Splits episodes per task, by id, into training and held-out (every n-th).
pub fn split_holdout(episodes: Vec<Episode>, every: usize) -> (Vec<Episode>, Vec<Episode>) {
    let mut eps = episodes;
    eps.sort_by(|a, b| (&a.task, &a.id).cmp(&(&b.task, &b.id)));
    let (mut train, mut held) = (Vec::new(), Vec::new());
    let mut index_in_task = 0usize;
    let mut last_task = String::new();
    for e in eps {
        if e.task != last_task {
            last_task = e.task.clone();
            index_in_task = 0;
        }
        if index_in_task % every == every - 1 {
            held.push(e);
        } else {
            train.push(e);
        }
        index_in_task += 1;
    }
    (train, held)
}

/// Serializes `Trainer::new`: the backend's parameter RNG is seeded per construction and is
/// global, so concurrent constructions would interleave their draws.
static INIT: Mutex<()> = Mutex::new(());

fn new_trainer(
    config: PolicyConfig,
    data_norm: &foresight_policy::Normalizer,
) -> anyhow::Result<Trainer> {
    let _guard = INIT.lock().unwrap_or_else(|e| e.into_inner());
    Trainer::new(config, data_norm.clone())
}

/// The base policy a run fine-tunes from, and where it came from (for error messages).
#[derive(Clone, Copy)]
pub struct Init<'a> {
    pub policy: &'a Policy,
    pub dir: &'a Path,
}

/// The trainer a flow method starts from: fresh (`init` = `None`), or on the base's weights and
/// normalizer with `config`'s loss mode, seed and schedule (`foresight_learner::pretrain::
/// fine_tune`).
pub fn method_trainer(
    config: PolicyConfig,
    normalizer: &foresight_policy::Normalizer,
    init: Option<Init>,
) -> anyhow::Result<Trainer> {
    match init {
        None => new_trainer(config, normalizer),
        Some(b) => {
            let _guard = INIT.lock().unwrap_or_else(|e| e.into_inner());
            foresight_learner::pretrain::fine_tune(config, b.policy, b.dir)
        }
    }
}

/// Where training run `seed` of `method` keeps its checkpoint: `checkpoints/<method>` for seed
/// 0 (the policy of the single-policy analyses), `checkpoints/<method>-seed<i>` for the others.
pub fn checkpoint_dir(cfg: &ReproduceConfig, method: Method, seed: usize) -> PathBuf {
    let name = if seed == 0 {
        method.slug().to_string()
    } else {
        format!("{}-seed{seed}", method.slug())
    };
    cfg.out_dir.join("checkpoints").join(name)
}

fn train_label(cfg: &ReproduceConfig, method: Method, seed: usize) -> String {
    if cfg.seeds > 1 {
        format!("train {} seed {seed}", method.slug())
    } else {
        format!("train {}", method.slug())
    }
}

/// The order training runs start in: the longest first (FQL trains about 10x, IDQL about 2x as
/// long as the flow-only methods, docs/benchmarks.md), so that the threads stay busy to the end.
fn training_jobs(cfg: &ReproduceConfig) -> Vec<(Method, usize)> {
    let mut jobs: Vec<(Method, usize)> = cfg
        .methods
        .iter()
        .flat_map(|m| (0..cfg.seeds).map(move |s| (*m, s)))
        .collect();
    jobs.sort_by_key(|(m, _)| match m {
        Method::Fql => 0,
        Method::Idql => 1,
        _ => 2,
    });
    jobs
}

/// Trains one method for `steps` steps (the learner's offline `pretrain` loop) from training
/// seed `seed`, fine-tuning from `init` when given; returns the policy and its run record. IDQL
/// and FQL plug in here.
#[allow(clippy::too_many_arguments)]
fn train_method(
    method: Method,
    seed: usize,
    base: &PolicyConfig,
    normalizer: &foresight_policy::Normalizer,
    data: &ChunkDataset,
    episodes: &[Episode],
    init: Option<Init>,
    cfg: &ReproduceConfig,
    hooks: &Hooks,
) -> anyhow::Result<(AnyPolicy, TrainRun)> {
    let policy_seed = training_seed(base.seed, seed);
    let base = &base.clone().with_seed(policy_seed);
    if let Some(learner_method) = method.separate_critic() {
        return train_separate_critic(
            method,
            seed,
            learner_method,
            base,
            normalizer,
            episodes,
            init,
            cfg,
            hooks,
        );
    }
    let config = base.clone().with_loss_mode(method.loss_mode());
    let mut trainer = method_trainer(config, normalizer, init)?;
    let label = train_label(cfg, method, seed);
    let tail = (cfg.steps / 10).max(1);
    let mut tail_loss = Vec::new();
    let t0 = Instant::now();
    pretrain(&mut trainer, data, cfg.steps, cfg.batch_size, &mut |s| {
        if s.step + tail > cfg.steps {
            tail_loss.push(s.loss as f64);
        }
        if s.step % 10 == 0 || s.step == cfg.steps {
            (hooks.progress)(&label, s.step, cfg.steps);
        }
    })
    .with_context(|| format!("training {} (seed {seed})", method.name()))?;
    let wall_s = t0.elapsed().as_secs_f64();
    let dir = checkpoint_dir(cfg, method, seed);
    foresight_policy::save_checkpoint(&trainer, &dir).with_context(|| {
        format!(
            "saving the {} checkpoint to {}",
            method.name(),
            dir.display()
        )
    })?;
    let run = TrainRun {
        method,
        seed,
        policy_seed,
        steps: cfg.steps,
        wall_s,
        steps_per_s: cfg.steps as f64 / wall_s.max(1e-9),
        final_loss: tail_loss.iter().sum::<f64>() / tail_loss.len().max(1) as f64,
        checkpoint: dir,
    };
    Ok((AnyPolicy::ForesightFlow(trainer.policy()), run))
}

/// IDQL and FQL through the learner's `baselines::train_method` on the same data and
/// backbone: the BC flow for `cfg.steps` (fine-tuned from the base when there is one), then the
/// critic (IDQL) or the student and critic (FQL) for as many steps. Their constructions seed the backend's RNG outside [`INIT`], so their initial
/// weights may interleave with a concurrent construction's.
#[allow(clippy::too_many_arguments)]
fn train_separate_critic(
    method: Method,
    seed: usize,
    learner_method: foresight_policy::Method,
    base: &PolicyConfig,
    normalizer: &foresight_policy::Normalizer,
    episodes: &[Episode],
    init: Option<Init>,
    cfg: &ReproduceConfig,
    hooks: &Hooks,
) -> anyhow::Result<(AnyPolicy, TrainRun)> {
    let label = train_label(cfg, method, seed);
    let total = 2 * cfg.steps;
    let mut done = 0u64;
    let trained = foresight_learner::baselines::train_method(
        learner_method,
        base,
        normalizer,
        episodes,
        &foresight_learner::baselines::BaselineSettings::default(),
        cfg.steps,
        cfg.steps,
        cfg.batch_size,
        init.map(|b| b.policy),
        &mut |_, _, _| {
            done += 1;
            if done.is_multiple_of(10) || done == total {
                (hooks.progress)(&label, done, total);
            }
        },
    )
    .with_context(|| format!("training {} (seed {seed})", method.name()))?;
    let dir = checkpoint_dir(cfg, method, seed);
    trained.save(&dir).with_context(|| {
        format!(
            "saving the {} checkpoint to {}",
            method.name(),
            dir.display()
        )
    })?;
    let wall_s = trained.report.total_seconds();
    let run = TrainRun {
        method,
        seed,
        policy_seed: base.seed,
        steps: cfg.steps,
        wall_s,
        steps_per_s: cfg.steps as f64 / wall_s.max(1e-9),
        final_loss: trained
            .report
            .phases
            .last()
            .map_or(f64::NAN, |p| p.final_loss as f64),
        checkpoint: dir,
    };
    Ok((trained.policy, run))
}

/// Every (episode, step) of `episodes`.
fn all_frames(episodes: &[Episode]) -> Vec<(usize, usize)> {
    episodes
        .iter()
        .enumerate()
        .flat_map(|(e, ep)| (0..ep.steps.len()).map(move |t| (e, t)))
        .collect()
}

fn sample_frames(frames: &[(usize, usize)], n: usize, rng: &mut ChaCha8Rng) -> Vec<(usize, usize)> {
    if frames.len() <= n {
        return frames.to_vec();
    }
    let mut idx = rand::seq::index::sample(rng, frames.len(), n).into_vec();
    idx.sort_unstable();
    idx.into_iter().map(|i| frames[i]).collect()
}

fn label_of(ep: &Episode, t: usize) -> f64 {
    ep.labels.as_ref().map_or(0.0, |l| l.y[t] as f64)
}

pub fn histogram(values: &[f64], bins: usize) -> Vec<f64> {
    let mut h = vec![0.0; bins];
    let finite: Vec<f64> = values.iter().copied().filter(|v| v.is_finite()).collect();
    for v in &finite {
        let b = ((v.clamp(0.0, 1.0) * bins as f64) as usize).min(bins - 1);
        h[b] += 1.0 / finite.len() as f64;
    }
    h
}

fn calibrate(
    method: Method,
    policy: &Policy,
    held: &[Episode],
    frames: &[(usize, usize)],
    nfe: usize,
    cfg: &ReproduceConfig,
    hooks: &Hooks,
) -> anyhow::Result<CalibrationRun> {
    let fr: Vec<Frame> = frames
        .iter()
        .map(|&(e, t)| {
            Ok(Frame {
                obs: &held[e].steps[t].obs,
                task: policy.config.task_index(&held[e].task)?,
            })
        })
        .collect::<anyhow::Result<_>>()?;
    let labels: Vec<f64> = frames.iter().map(|&(e, t)| label_of(&held[e], t)).collect();
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed ^ 0xca1b);
    let label = format!("value {} nfe {nfe}", method.slug());
    let pred = frame_scores(
        policy,
        &fr,
        cfg.potential_samples,
        nfe,
        &mut rng,
        &mut |d| (hooks.progress)(&label, d as u64, fr.len() as u64),
    )?;
    let curve = calibration_curve(&pred, &labels, cfg.calibration_bins);
    let fail: Vec<f64> = pred
        .iter()
        .zip(&labels)
        .filter(|(_, y)| **y < 0.5)
        .map(|(p, _)| *p)
        .collect();
    let succ: Vec<f64> = pred
        .iter()
        .zip(&labels)
        .filter(|(_, y)| **y >= 0.5)
        .map(|(p, _)| *p)
        .collect();
    Ok(CalibrationRun {
        method,
        nfe,
        split: label_split(&pred, &labels),
        ece: ece(&curve),
        failure_histogram: histogram(&fail, cfg.calibration_bins),
        success_histogram: histogram(&succ, cfg.calibration_bins),
        curve,
    })
}

fn rank(
    method: Method,
    policy: &Policy,
    held: &[Episode],
    cfg: &ReproduceConfig,
    hooks: &Hooks,
) -> anyhow::Result<Ranking> {
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed ^ 0x7a6b);
    let k = cfg.ranking_k;
    let mut per_task = Vec::new();
    let mut all_obs: Vec<ObservationRanking> = Vec::new();
    let mut all_kappa = Vec::new();
    let total = (cfg.ranking_observations * cfg.eval_tasks.len()) as u64;
    let mut done = 0u64;
    for task in &cfg.eval_tasks {
        let eps: Vec<usize> = (0..held.len()).filter(|&e| held[e].task == *task).collect();
        let frames: Vec<(usize, usize)> = eps
            .iter()
            .flat_map(|&e| (0..held[e].steps.len()).map(move |t| (e, t)))
            .collect();
        if frames.is_empty() {
            continue;
        }
        let chosen = sample_frames(&frames, cfg.ranking_observations, &mut rng);
        let ti = policy.config.task_index(task)?;
        let (mut obs_r, mut points, mut taus, mut kappas) =
            (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        for chunk in chosen.chunks(16) {
            let fr: Vec<Frame> = chunk
                .iter()
                .map(|&(e, t)| Frame {
                    obs: &held[e].steps[t].obs,
                    task: ti,
                })
                .collect();
            // The same K noise samples go through both scorers: candidate k is x0^(k).
            let noise = draw_noise(policy, &mut rng, fr.len() * k);
            let one = potential_paths(policy, &fr, &noise, 1, false)?;
            let reference = potential_paths(policy, &fr, &noise, cfg.ranking_reference_nfe, true)?;
            let paths = reference.path.as_ref().expect("recorded");
            for (b, &(e, _)) in chunk.iter().enumerate() {
                let s1: Vec<f64> = (0..k).map(|j| one.score(b * k + j)).collect();
                let sr: Vec<f64> = (0..k).map(|j| reference.score(b * k + j)).collect();
                let r = rank_observation(&s1, &sr);
                if let Some(t) = r.tau {
                    taus.push((t, held[e].is_success()));
                }
                obs_r.push(r);
                points.extend(s1.iter().copied().zip(sr.iter().copied()));
                for j in 0..k {
                    let states: Vec<Vec<f64>> = paths[b * k + j]
                        .iter()
                        .map(|s| s.iter().map(|&v| v as f64).collect())
                        .collect();
                    if let Some(c) = curvature(&states) {
                        kappas.push(c);
                    }
                }
            }
            done += chunk.len() as u64;
            (hooks.progress)("ranking nfe 1 vs ref", done, total);
        }
        let by_outcome = TauByOutcome::of(&taus);
        let strat = |want: bool| {
            let v: Vec<f64> = taus.iter().filter(|t| t.1 == want).map(|t| t.0).collect();
            crate::ranking::mean(&v)
        };
        all_obs.extend(obs_r.iter().copied());
        all_kappa.extend(kappas.iter().copied());
        per_task.push(TaskRanking {
            task: task.clone(),
            summary: summarize(&obs_r),
            tau_success: strat(true),
            tau_failure: strat(false),
            kappa_median: median(&kappas),
            kappa_below_0_1: fraction_below(&kappas, 0.1),
            points,
            taus,
            kappas,
            by_outcome,
        });
    }
    let all_taus: Vec<(f64, bool)> = per_task
        .iter()
        .flat_map(|t| t.taus.iter().copied())
        .collect();
    Ok(Ranking {
        method,
        k,
        reference_nfe: cfg.ranking_reference_nfe,
        overall: summarize(&all_obs),
        kappa_median: median(&all_kappa),
        kappa_below_0_1: fraction_below(&all_kappa, 0.1),
        by_outcome: TauByOutcome::of(&all_taus),
        per_task,
    })
}

/// Times decoupled training with the one-step and the multi-step baseline (and BC) on the
/// same data, in interleaved blocks so that machine load hits all alike.
fn time_baselines(
    base: &PolicyConfig,
    normalizer: &foresight_policy::Normalizer,
    data: &ChunkDataset,
    cfg: &ReproduceConfig,
    hooks: &Hooks,
) -> anyhow::Result<Timing> {
    let variants = [
        (
            "BC (no baseline)".to_string(),
            base.clone().with_loss_mode(LossMode::Bc),
        ),
        (
            "decoupled, one-step baseline (NFE = 1)".to_string(),
            base.clone()
                .with_loss_mode(LossMode::Decoupled)
                .with_baseline_nfe(1),
        ),
        (
            format!("decoupled, NFE = {} baseline", cfg.timing_baseline_nfe),
            base.clone()
                .with_loss_mode(LossMode::Decoupled)
                .with_baseline_nfe(cfg.timing_baseline_nfe),
        ),
    ];
    let mut trainers = variants
        .iter()
        .map(|(_, c)| new_trainer(c.clone(), normalizer))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let blocks = 4u64;
    let per_block = cfg.timing_steps.div_ceil(blocks).max(1);
    let mut secs = vec![0.0; trainers.len()];
    let total = per_block * blocks * trainers.len() as u64;
    let mut done = 0;
    // One warm-up step each, untimed.
    for t in trainers.iter_mut() {
        let b = data.sample(&mut t.rng, cfg.batch_size);
        t.train_step(&b)?;
    }
    for _ in 0..blocks {
        for (i, t) in trainers.iter_mut().enumerate() {
            for _ in 0..per_block {
                let b = data.sample(&mut t.rng, cfg.batch_size);
                let t0 = Instant::now();
                t.train_step(&b)?;
                secs[i] += t0.elapsed().as_secs_f64();
                done += 1;
            }
            (hooks.progress)("timing baselines", done, total);
        }
    }
    let steps = per_block * blocks;
    let per_1k: Vec<f64> = secs.iter().map(|s| s / steps as f64 * 1000.0).collect();
    Ok(Timing {
        steps,
        batch_size: cfg.batch_size,
        rows: variants
            .iter()
            .map(|(l, _)| l.clone())
            .zip(per_1k.iter().copied())
            .collect(),
        baseline_nfe: cfg.timing_baseline_nfe,
        bc_s_per_1k: per_1k[0],
        one_step_s_per_1k: per_1k[1],
        multi_step_s_per_1k: per_1k[2],
    })
}

fn curve(
    policy: &Policy,
    ep: &Episode,
    cfg: &ReproduceConfig,
    rng: &mut ChaCha8Rng,
) -> anyhow::Result<Curve> {
    let task = policy.config.task_index(&ep.task)?;
    let steps: Vec<usize> = (0..ep.steps.len()).step_by(cfg.curve_stride).collect();
    let frames: Vec<Frame> = steps
        .iter()
        .map(|&t| Frame {
            obs: &ep.steps[t].obs,
            task,
        })
        .collect();
    let potential = frame_scores(
        policy,
        &frames,
        cfg.potential_samples,
        policy.config.nfe,
        rng,
        &mut |_| {},
    )?;
    Ok(Curve {
        task: ep.task.clone(),
        episode: ep.id.clone(),
        outcome: ep.outcome(),
        y: steps.iter().map(|&t| label_of(ep, t)).collect(),
        steps: steps.iter().map(|&t| t as u32).collect(),
        potential,
        completions: ep
            .stage_events
            .iter()
            .filter(|e| e.kind == StageEventKind::Completed)
            .map(|e| e.step)
            .collect(),
    })
}

/// The whole reproduction. Writes checkpoints under `cfg.out_dir` and returns the numbers;
/// [`crate::write_report`] renders them.
pub fn run(
    cfg: &ReproduceConfig,
    provenance: Provenance,
    hooks: &Hooks,
) -> anyhow::Result<Results> {
    cfg.validate()?;
    let start = Instant::now();
    let mut phases = Vec::new();
    let mut notes = Vec::new();
    let mut phase_start = Instant::now();
    let mut mark = |name: &str, phases: &mut Vec<(String, f64)>| {
        phases.push((name.to_string(), phase_start.elapsed().as_secs_f64()));
        phase_start = Instant::now();
    };
    std::fs::create_dir_all(&cfg.out_dir)
        .with_context(|| format!("creating {}", cfg.out_dir.display()))?;

    // 1. One dataset, split into training and held-out episodes.
    anyhow::ensure!(
        cfg.dataset.is_dir(),
        "dataset {} does not exist; generate it with `foresight dataset generate --out {}`",
        cfg.dataset.display(),
        cfg.dataset.display()
    );
    // A dataset of another suite version has other actions and observations: refuse it.
    foresight_sim::dataset::check_suite_version(&cfg.dataset)?;
    let dataset_suite_version = foresight_sim::dataset::dataset_suite_version(&cfg.dataset)?;
    let specs = foresight_sim::TASKS
        .iter()
        .map(|t| foresight_sim::spec(t))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let env = EnvInterface::from_specs(&specs)?;

    // 0. The base policy every flow method fine-tunes from: reused when cached, else pretrained.
    let base_run = match &cfg.base {
        Some(dir) => {
            (hooks.log)(&format!("base policy {}", dir.display()));
            let b = ensure_base(dir, &cfg.base_settings(), &env, &|p| match p {
                PretrainProgress::Generate(d, t) => {
                    (hooks.progress)("base experts", d as u64, t as u64)
                }
                PretrainProgress::Train(s, t) => {
                    if s.step % 10 == 0 || s.step == t {
                        (hooks.progress)("pretrain base", s.step, t)
                    }
                }
            })?;
            let summary = b.summary();
            (hooks.log)(&format!("base: {summary}"));
            let policy = b.policy()?;
            Some((
                BaseRun {
                    dir: dir.clone(),
                    trained: b.trained,
                    seconds: b.seconds,
                    info: b.info,
                    summary,
                },
                policy,
            ))
        }
        None => None,
    };
    if base_run.is_some() {
        mark("base", &mut phases);
    }
    (hooks.log)(&format!("loading and labeling {}", cfg.dataset.display()));
    let (episodes, unlabeled) = load_labeled_dataset(&cfg.dataset, &|d, t| {
        (hooks.progress)("load dataset", d as u64, t as u64)
    })?;
    anyhow::ensure!(
        !episodes.is_empty(),
        "dataset {} has no labeled episodes; regenerate it with `foresight dataset generate --out {}`",
        cfg.dataset.display(),
        cfg.dataset.display()
    );
    let n_episodes = episodes.len();
    let (train, held) = split_holdout(episodes, cfg.holdout_every);
    anyhow::ensure!(
        !train.is_empty(),
        "no training episodes after holding out every {}-th",
        cfg.holdout_every
    );
    for task in &cfg.eval_tasks {
        if !train.iter().any(|e| &e.task == task) {
            notes.push(format!(
                "task `{task}` has no training episodes in {}; its policy is untrained on it",
                cfg.dataset.display()
            ));
        }
    }
    let first = &train[0].steps[0];
    // every method's schedule decays over its own step budget, at the fine-tuning rate when
    // there is a base
    let learner = LearnerConfig {
        model: cfg.model.clone(),
        offline_steps: cfg.steps,
        init_checkpoint: base_run.as_ref().map(|(b, _)| b.dir.clone()),
        ..LearnerConfig::default()
    };
    let base = policy_config(&learner, first.obs.len(), first.action.len(), &env);
    // With a base policy every method keeps its normalizer (its weights are tied to it).
    let init = base_run.as_ref().map(|(b, policy)| Init {
        policy,
        dir: b.dir.as_path(),
    });
    let normalizer = match init {
        Some(b) => {
            if let Some(why) =
                foresight_policy::checkpoint::fine_tune_mismatch(&b.policy.config, &base)
            {
                anyhow::bail!(
                    "the base policy {} does not fit this run: {why}; delete it (reproduce then \
                     pretrains a matching one), pretrain one with `foresight pretrain --out {}` \
                     and the same model settings, or run with --no-base",
                    b.dir.display(),
                    b.dir.display()
                );
            }
            b.policy.normalizer.clone()
        }
        None => fit_normalizer(&train, &base)?,
    };
    let data = chunk_dataset(&base, &normalizer, &train)?;
    anyhow::ensure!(
        !data.is_empty(),
        "no training chunks: episodes are shorter than the horizon H = {}",
        base.horizon
    );
    let held_frames = all_frames(&held);
    let dataset = DatasetSummary {
        episodes: n_episodes,
        train_episodes: train.len(),
        heldout_episodes: held.len(),
        train_chunks: data.len(),
        heldout_frames: held_frames.len(),
        unlabeled_skipped: unlabeled,
    };
    (hooks.log)(&format!(
        "{} episodes: {} for training ({} chunks), {} held out ({} frames)",
        n_episodes,
        train.len(),
        data.len(),
        held.len(),
        held_frames.len()
    ));
    mark("load dataset", &mut phases);

    // 2. Train every method from every training seed, one run per thread.
    let jobs = training_jobs(cfg);
    (hooks.log)(&format!(
        "training {} methods x {} seeds x {} steps (batch {}, {} threads)",
        cfg.methods.len(),
        cfg.seeds,
        cfg.steps,
        cfg.batch_size,
        cfg.threads.max(1)
    ));
    let next = AtomicUsize::new(0);
    let trained: Mutex<Vec<(AnyPolicy, TrainRun)>> = Mutex::new(Vec::new());
    let errors: Mutex<Vec<anyhow::Error>> = Mutex::new(Vec::new());
    std::thread::scope(|s| {
        for _ in 0..cfg.threads.clamp(1, jobs.len()) {
            s.spawn(|| {
                loop {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    let Some(&(m, seed)) = jobs.get(i) else { break };
                    match train_method(m, seed, &base, &normalizer, &data, &train, init, cfg, hooks)
                    {
                        Ok(r) => trained.lock().unwrap().push(r),
                        Err(e) => errors.lock().unwrap().push(e),
                    }
                }
            });
        }
    });
    if let Some(e) = errors.into_inner().unwrap().into_iter().next() {
        return Err(e);
    }
    let mut trained = trained.into_inner().unwrap();
    trained.sort_by_key(|(_, r)| (cfg.methods.iter().position(|m| *m == r.method), r.seed));
    // The single-policy analyses use each method's seed-0 policy.
    let analysis_seed = 0;
    let run_of = |m: Method, seed: usize| {
        trained
            .iter()
            .find(|(_, r)| r.method == m && r.seed == seed)
    };
    let policy_of = |m: Method| run_of(m, analysis_seed).map(|(p, _)| p);
    let flow_of = |m: Method| policy_of(m).and_then(AnyPolicy::as_foresight);
    let (parameters, head) = match trained.iter().find_map(|(p, _)| p.as_foresight()) {
        Some(p) => foresight_policy::parameter_counts(&p.model),
        None => {
            let c = trained[0].0.parameter_counts();
            (c.deployed(), c.critic)
        }
    };
    mark("train", &mut phases);

    // 2b. Table 4 analogue: size, training compute and decision latency of ForesightFlow and
    //     the separate critics, the latencies measured side by side.
    let mut efficiency = Vec::new();
    let rows: Vec<Method> = [Method::Decoupled, Method::Idql, Method::Fql]
        .into_iter()
        .filter(|m| cfg.methods.contains(m))
        .collect();
    if rows.iter().any(|m| m.separate_critic().is_some()) {
        let policies: Vec<&AnyPolicy> = rows
            .iter()
            .map(|m| policy_of(*m).expect("trained"))
            .collect();
        let mut ks = vec![1];
        if cfg.k != 1 {
            ks.push(cfg.k);
        }
        let frame = &train[0];
        let task = base.task_index(&frame.task)?;
        let rounds = if cfg.quick { 20 } else { 60 };
        let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed ^ 0x7ab4);
        let latency = foresight_policy::method::latency_side_by_side(
            &policies,
            &frame.steps[0].obs,
            task,
            &ks,
            3,
            rounds,
            &mut rng,
        )?;
        for ((m, p), l) in rows.iter().zip(&policies).zip(latency) {
            let run = run_of(*m, analysis_seed).map(|(_, r)| r).expect("trained");
            efficiency.push(Efficiency {
                method: *m,
                params: p.parameter_counts(),
                train_s: run.wall_s,
                latency: l.iter().map(|x| (x.k, x.median_ms, x.p90_ms)).collect(),
            });
        }
        mark("efficiency", &mut phases);
    }

    // 3. Evaluation: each method at its deployed K (Table 1/2), ForesightFlow also at K = 1
    //    (Table 7); every training seed on the same trial seeds, pooled over seeds.
    let mut plan: Vec<(Method, usize)> = cfg
        .methods
        .iter()
        .map(|m| (*m, m.deployed_k(cfg.k)))
        .collect();
    if cfg.methods.contains(&Method::Decoupled) && cfg.k != 1 {
        plan.push((Method::Decoupled, 1));
    }
    // IDQL at K as well (Table 7's IDQL rows).
    if cfg.methods.contains(&Method::Idql) && cfg.k != 1 {
        plan.push((Method::Idql, cfg.k));
    }
    let mut evaluation = Vec::new();
    for (m, k) in plan {
        let label = format!("eval {} K={k}", m.slug());
        let t0 = Instant::now();
        let per_seed_trials = (cfg.trials * cfg.eval_tasks.len()) as u64;
        let total = per_seed_trials * cfg.seeds as u64;
        let mut per_seed = Vec::new();
        for seed in 0..cfg.seeds {
            let (policy, _) = run_of(m, seed).expect("trained");
            let offset = per_seed_trials * seed as u64;
            per_seed.push(
                evaluate(
                    policy,
                    &cfg.eval_tasks,
                    cfg.trials,
                    RolloutSettings {
                        k,
                        execute_steps: cfg.execute_steps,
                    },
                    cfg.threads,
                    &foresight_sim::Sim::new,
                    &|d, _| (hooks.progress)(&label, offset + d as u64, total),
                )
                .with_context(|| format!("evaluating {} (seed {seed}) at K = {k}", m.name()))?,
            );
        }
        evaluation.push(EvalRun::from_seeds(
            m,
            k,
            t0.elapsed().as_secs_f64(),
            per_seed,
        )?);
    }
    mark("evaluate", &mut phases);

    // 4. Value calibration on held-out frames (Figure 5).
    let mut calibration = Vec::new();
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed ^ 0x5eed);
    if held_frames.is_empty() {
        notes.push("no held-out frames: calibration, ranking and curves skipped".into());
    } else {
        let frames = sample_frames(&held_frames, cfg.calibration_frames, &mut rng);
        for m in cfg.methods.iter().filter(|m| m.is_foresight()) {
            let policy = flow_of(*m).expect("trained");
            let mut nfes = vec![1];
            if policy.config.nfe != 1 {
                nfes.push(policy.config.nfe);
            }
            for nfe in nfes {
                calibration.push(calibrate(*m, policy, &held, &frames, nfe, cfg, hooks)?);
            }
        }
    }
    mark("calibration", &mut phases);

    // 5. Ranking fidelity of the final ForesightFlow model (Table 6, Figures 7-9).
    let ranking = match flow_of(Method::Decoupled) {
        Some(p) if !held_frames.is_empty() => Some(rank(Method::Decoupled, p, &held, cfg, hooks)?),
        _ => {
            notes.push("ranking fidelity needs the decoupled method and held-out frames".into());
            None
        }
    };
    mark("ranking", &mut phases);

    // 6. Compute: one-step vs multi-step baseline, same data, back to back.
    let timing = time_baselines(&base, &normalizer, &data, cfg, hooks)?;
    mark("timing", &mut phases);

    // 7. Potential over time on one held-out success and one failure per task (appendix E).
    let mut curves = Vec::new();
    if let Some(p) = flow_of(Method::Decoupled) {
        let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed ^ 0xe);
        for task in &cfg.eval_tasks {
            let of_task: Vec<&Episode> = held.iter().filter(|e| &e.task == task).collect();
            let success = of_task.iter().find(|e| e.is_success());
            let failure = of_task
                .iter()
                .find(|e| e.outcome() == Outcome::Failure)
                .or_else(|| of_task.iter().find(|e| e.outcome() == Outcome::Partial));
            for (want, ep) in [("success", success), ("failure", failure)] {
                match ep {
                    Some(ep) => curves.push(curve(p, ep, cfg, &mut rng)?),
                    None => notes.push(format!(
                        "no held-out {want} episode of `{task}` for the potential curve"
                    )),
                }
            }
            (hooks.progress)(
                "potential curves",
                curves.len() as u64,
                2 * cfg.eval_tasks.len() as u64,
            );
        }
    }
    mark("curves", &mut phases);

    let sim = foresight_sim::Sim::new();
    let stage_names = cfg
        .eval_tasks
        .iter()
        .map(|t| Ok((t.clone(), sim.spec(t)?.stage_names)))
        .collect::<anyhow::Result<Vec<_>>>()?;
    Ok(Results {
        config: cfg.clone(),
        provenance,
        suite_version: foresight_sim::SUITE_VERSION,
        dataset_suite_version,
        analysis_seed,
        policy: base.shape_signature(),
        parameters,
        potential_head_parameters: head,
        dataset,
        stage_names,
        training: trained.into_iter().map(|(_, r)| r).collect(),
        evaluation,
        calibration,
        ranking,
        timing,
        curves,
        notes,
        phases,
        wall_s: start.elapsed().as_secs_f64(),
        efficiency,
        base: base_run.map(|(b, _)| b),
    })
}
