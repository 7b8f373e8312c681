//! `foresight reproduce [--quick]`: the paper's tables and figures regenerated on the embedded
//! suite (report/ has the pipeline); writes `reports/<name>/report.md`.

use foresight_policy::Method;
use foresight_report::{Hooks, Provenance, ReproduceConfig};
use indicatif::{MultiProgress, ProgressBar, ProgressStyle};
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

/// Where `reproduce` reads (and first makes) its dataset by default.
const DEFAULT_DATASET: &str = "data/dataset";

#[derive(clap::Args)]
pub struct ReproduceArgs {
    /// The reduced run: fewer steps, trials and analysed observations (under 20 min on 2 cores).
    #[arg(long)]
    pub quick: bool,
    /// Dataset directory (generated with the default composition if absent).
    #[arg(long, default_value = DEFAULT_DATASET)]
    pub dataset: PathBuf,
    /// Report name: output goes to `reports/<name>/` (default: `quick` or `full`).
    #[arg(long)]
    pub name: Option<String>,
    /// Gradient steps per method (default: 2000 quick, 6000 full).
    #[arg(long)]
    pub steps: Option<u64>,
    /// Gradient steps of IDQL's critic and of FQL's student + critic (default: half of
    /// `--steps`).
    #[arg(long)]
    pub critic_steps: Option<u64>,
    /// Training seeds per method (default: 3): each trains from its own init and sampling seed
    /// on the same data and is evaluated on the same trial seeds; SR is the mean over seeds with
    /// a 95 % Wilson interval over trials x seeds.
    #[arg(long)]
    pub seeds: Option<usize>,
    /// Chunks per gradient step (default: the learner's `batch_size`).
    #[arg(long)]
    pub batch_size: Option<usize>,
    /// Evaluation trials per task and setting (default: 10 quick, 100 full).
    #[arg(long)]
    pub trials: Option<usize>,
    /// Candidates of the self-guided protocol.
    #[arg(long, default_value_t = 5)]
    pub k: usize,
    /// Tasks to evaluate (repeatable; default: all five).
    #[arg(long = "task")]
    pub tasks: Vec<String>,
    /// Methods (repeatable: bc, filtered_bc, coupled, decoupled, idql, fql; default: the first
    /// four; the separate-critic baselines idql and fql on request).
    #[arg(long = "method")]
    pub methods: Vec<Method>,
    /// Task of the stage-wise ablation (default: the first evaluated task).
    #[arg(long)]
    pub stage_task: Option<String>,
    /// Trunk width of the backbone (default: the learner's).
    #[arg(long)]
    pub d_model: Option<usize>,
    /// Peak learning rate of every method fine-tuning from the base (default: the learner's
    /// `fine_tune_learning_rate`).
    #[arg(long)]
    pub fine_tune_lr: Option<f64>,
    /// AWR temperature of the ForesightFlow methods (Eq. 15; default: the learner's `model.tau`).
    #[arg(long)]
    pub tau: Option<f64>,
    /// Factor in [0, 1] on the action term of the rollouts' chunks (default: the learner's
    /// `model.rollout_action_weight`, 1; 0 trains the actions on the demonstrations alone).
    #[arg(long)]
    pub rollout_action_weight: Option<f64>,
    /// Factor in [0, 1] on the potential term of the demonstrations' chunks (default: the
    /// learner's `model.demonstration_potential_weight`, 1; 0 trains the potential on the
    /// rollouts alone).
    #[arg(long)]
    pub demonstration_potential_weight: Option<f64>,
    /// Keep the potential's loss off the shared trunk (it trains the potential head only).
    #[arg(long)]
    pub potential_head_only: bool,
    /// The read-out potential: the trunk never reads the potential coordinate, so the actions
    /// are generated as a BC flow's and the potential is read out along their path.
    #[arg(long)]
    pub potential_readout: bool,
    /// The read-out potential on its own trunk (`PotentialCoupling::Separate`), so its
    /// regression never moves the features the actions use.
    #[arg(long, conflicts_with = "potential_readout")]
    pub potential_trunk: bool,
    /// FQL's distillation weight alpha (default: Table 13's 10; FQL's paper tunes it per task).
    #[arg(long)]
    pub fql_alpha_distill: Option<f64>,
    /// Euler steps of FQL's student (default 1, FQL's paper).
    #[arg(long)]
    pub fql_student_steps: Option<usize>,
    /// Read the one-step baseline of the ForesightFlow methods where each chunk's stage attempt
    /// began instead of at the chunk (`model.baseline_state = "stage_entry"`).
    #[arg(long)]
    pub baseline_at_stage_entry: bool,
    /// How the AWR weights are normalized (`model.weight_normalization`): `none` (Eq. 15 as
    /// the paper), `context` (divided by Z(c), Eq. 7), `success` (times V_hat / Z(c)).
    #[arg(long, value_parser = ["none", "context", "success"])]
    pub weight_normalization: Option<String>,
    /// The potential's targets (`model.targets`): `stage` (Eq. 11, the paper) or `episode`
    /// (every chunk gets its episode's outcome: the ablation of the stage credit).
    #[arg(long, value_parser = ["stage", "episode"])]
    pub targets: Option<String>,
    /// Transformer blocks of the backbone (default: the learner's).
    #[arg(long)]
    pub depth: Option<usize>,
    /// Held-out observations per task for the ranking fidelity.
    #[arg(long)]
    pub ranking_observations: Option<usize>,
    /// Worker threads (default: one per core).
    #[arg(long)]
    pub threads: Option<usize>,
    /// The base policy every flow method fine-tunes from (weights and normalizer), as
    /// `foresight pretrain` makes it; pretrained first when absent or made with other settings
    /// (steps, experts, batch, model), reused otherwise.
    #[arg(long, default_value = foresight_learner::pretrain::DEFAULT_BASE_DIR)]
    pub base: PathBuf,
    /// Train every method from scratch instead of fine-tuning from the base.
    #[arg(long, conflicts_with = "base")]
    pub no_base: bool,
    /// Gradient steps of the base (default: `foresight pretrain`'s, 8000).
    #[arg(long)]
    pub base_steps: Option<u64>,
    /// Expert demonstrations per task of the base (default: `foresight pretrain`'s, 50).
    #[arg(long)]
    pub base_expert: Option<usize>,
    /// Another draw of base and data (0..10): its seeds shift the base's demonstrations and
    /// init and the dataset's episodes; the default paths become `data/dataset-draw<D>` and
    /// `<base>-draw<D>`. The evaluation's trial seeds stay the same.
    #[arg(long, default_value_t = 0)]
    pub draw: u64,
}

fn git(args: &[&str]) -> Option<String> {
    let out = std::process::Command::new("git").args(args).output().ok()?;
    out.status
        .success()
        .then(|| String::from_utf8_lossy(&out.stdout).trim().to_string())
}

fn commit() -> String {
    match git(&["rev-parse", "HEAD"]) {
        Some(head) => {
            let dirty = git(&["status", "--porcelain", "--untracked-files=no"])
                .is_some_and(|s| !s.is_empty());
            if dirty {
                format!("{head} (with uncommitted changes)")
            } else {
                head
            }
        }
        None => "unknown (not a git checkout)".into(),
    }
}

pub fn run(args: ReproduceArgs) -> anyhow::Result<()> {
    let mut cfg = if args.quick {
        ReproduceConfig::quick(args.dataset.clone())
    } else {
        ReproduceConfig::full(args.dataset.clone())
    };
    if let Some(n) = &args.name {
        anyhow::ensure!(
            !n.is_empty() && !n.contains(['/', '\\']) && n != "." && n != "..",
            "--name `{n}` must be a plain directory name"
        );
        cfg.name = n.clone();
    }
    cfg.out_dir = PathBuf::from("reports").join(&cfg.name);
    if let Some(v) = args.steps {
        cfg.steps = v;
    }
    if let Some(v) = args.critic_steps {
        cfg.critic_steps = Some(v);
    }
    if let Some(v) = args.trials {
        cfg.trials = v;
    }
    if let Some(v) = args.seeds {
        cfg.seeds = v;
    }
    if let Some(v) = args.batch_size {
        cfg.batch_size = v;
    }
    cfg.k = args.k;
    if !args.tasks.is_empty() {
        cfg.eval_tasks = args.tasks.clone();
        cfg.stage_task = args.tasks[0].clone();
    }
    if let Some(t) = &args.stage_task {
        cfg.stage_task = t.clone();
    }
    if !args.methods.is_empty() {
        cfg.methods = args.methods.clone();
    }
    if let Some(v) = args.d_model {
        cfg.model.d_model = v;
    }
    if let Some(v) = args.fine_tune_lr {
        cfg.fine_tune_learning_rate = v;
    }
    if let Some(v) = args.rollout_action_weight {
        cfg.model.rollout_action_weight = v;
    }
    if let Some(v) = args.demonstration_potential_weight {
        cfg.model.demonstration_potential_weight = v;
    }
    if args.potential_head_only {
        cfg.model.potential_trains_trunk = false;
    }
    if args.potential_readout {
        cfg.model.potential_coupling = foresight_policy::PotentialCoupling::Readout;
    }
    if args.potential_trunk {
        cfg.model.potential_coupling = foresight_policy::PotentialCoupling::Separate;
    }
    if let Some(v) = args.fql_alpha_distill {
        cfg.baselines.fql.alpha_distill = v;
    }
    if let Some(v) = args.fql_student_steps {
        cfg.baselines.fql.student_steps = v;
    }
    if args.baseline_at_stage_entry {
        cfg.model.baseline_state = foresight_policy::BaselineState::StageEntry;
    }
    if let Some(v) = &args.weight_normalization {
        cfg.model.weight_normalization =
            serde_json::from_value(serde_json::Value::String(v.clone()))?;
    }
    if let Some(v) = &args.targets {
        cfg.model.targets = serde_json::from_value(serde_json::Value::String(v.clone()))?;
    }
    if let Some(v) = args.depth {
        cfg.model.depth = v;
    }
    if let Some(v) = args.tau {
        cfg.model.tau = v;
    }
    if let Some(v) = args.ranking_observations {
        cfg.ranking_observations = v;
    }
    if let Some(v) = args.threads {
        cfg.threads = v.max(1);
    }
    cfg.draw = args.draw;
    // Another draw's base and data live beside the default ones, unless paths were given.
    let mut base_dir = args.base.clone();
    if args.draw > 0 {
        if base_dir == Path::new(foresight_learner::pretrain::DEFAULT_BASE_DIR) {
            base_dir = PathBuf::from(format!("{}-draw{}", base_dir.display(), args.draw));
        }
        if cfg.dataset == Path::new(DEFAULT_DATASET) {
            cfg.dataset = PathBuf::from(format!("{DEFAULT_DATASET}-draw{}", args.draw));
        }
    }
    cfg.base = (!args.no_base).then_some(base_dir);
    if let Some(v) = args.base_steps {
        cfg.base_steps = v;
    }
    if let Some(v) = args.base_expert {
        cfg.base_experts = v;
    }
    cfg.validate()?;

    if !cfg.dataset.exists() {
        // The default dataset holds the base's own rollouts: the base comes first (cached).
        if let Some(base) = &cfg.base {
            super::pretrain::with_bars(base, &cfg.base_settings(), false)?;
        }
        println!(
            "dataset {} absent: generating the default composition",
            cfg.dataset.display()
        );
        super::dataset::generate_default(&cfg.dataset, cfg.base.as_deref(), cfg.draw)?;
    }
    // Before any training: a dataset of another suite version is refused.
    foresight_sim::dataset::check_suite_version(&cfg.dataset)?;

    println!(
        "foresight reproduce{}: {}; {} methods ({}) x {} seeds x {} steps, batch {}; eval {} trials x \
         {} tasks per seed (FF at K = {} and K = 1, baselines at K = 1); stage ablation on {}; \
         calibration on {} held-out frames; ranking {} obs/task, K = {}, NFE 1 vs {}; timing {} \
         steps per variant; output {}",
        if cfg.quick { " --quick" } else { "" },
        match &cfg.base {
            Some(b) => format!(
                "fine-tuning from the base {} ({} steps, {} experts per task)",
                b.display(),
                cfg.base_steps,
                cfg.base_experts
            ),
            None => "from scratch (no base)".to_string(),
        },
        cfg.methods.len(),
        cfg.methods
            .iter()
            .map(|m| m.slug())
            .collect::<Vec<_>>()
            .join(", "),
        cfg.seeds,
        cfg.steps,
        cfg.batch_size,
        cfg.trials,
        cfg.eval_tasks.len(),
        cfg.k,
        cfg.stage_task,
        cfg.calibration_frames,
        cfg.ranking_observations,
        cfg.ranking_k,
        cfg.ranking_reference_nfe,
        cfg.timing_steps,
        cfg.out_dir.display()
    );

    let multi = MultiProgress::new();
    let bars: Mutex<HashMap<String, ProgressBar>> = Mutex::new(HashMap::new());
    let style =
        ProgressStyle::with_template("{msg:>28} [{bar:36}] {pos}/{len} ({elapsed}, eta {eta})")
            .expect("valid template")
            .progress_chars("=> ");
    // Without a terminal the bars are hidden: each phase then prints one line when it ends.
    let hidden = multi.is_hidden();
    let progress = |label: &str, done: u64, total: u64| {
        let mut bars = bars.lock().unwrap();
        let bar = bars.entry(label.to_string()).or_insert_with(|| {
            let b = multi.add(ProgressBar::new(total).with_style(style.clone()));
            b.set_message(label.to_string());
            b
        });
        bar.set_length(total);
        bar.set_position(done);
        if done >= total && !bar.is_finished() {
            bar.finish();
            if hidden {
                println!(
                    "{label}: {done}/{total} in {:.0} s",
                    bar.elapsed().as_secs_f64()
                );
            }
        }
    };
    let log = |msg: &str| {
        if hidden {
            println!("{msg}");
        } else {
            let _ = multi.println(msg);
        }
    };
    let hooks = Hooks {
        progress: &progress,
        log: &log,
    };
    let provenance = Provenance {
        command: std::env::args()
            .enumerate()
            .map(|(i, a)| if i == 0 { "foresight".to_string() } else { a })
            .collect::<Vec<_>>()
            .join(" "),
        commit: commit(),
    };
    let results = foresight_report::run(&cfg, provenance, &hooks)?;
    for b in bars.lock().unwrap().values() {
        b.finish();
    }
    let path = foresight_report::write_report(&results, &cfg.out_dir)?;
    println!(
        "\nwall time {:.1} min; wrote {} (figures and results.json beside it)",
        results.wall_s / 60.0,
        path.display()
    );
    Ok(())
}
