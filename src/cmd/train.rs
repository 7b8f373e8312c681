//! `foresight train`: the learner's offline phase on its own, on any dataset directory (the
//! embedded suite's, or one imported with `dataset import --from lerobot`): tasks and
//! dimensions from the data, a checkpoint the learner resumes, `serve` serves and `eval` runs.
//! `--method idql|fql` trains a separate-critic baseline offline instead.

use foresight_common::config::{self, ServiceArgs};
use foresight_learner::config::LearnerConfig;
use foresight_policy::Method;
use indicatif::{ProgressBar, ProgressStyle};
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct TrainArgs {
    /// Dataset directory of MCAP episodes (`foresight dataset generate` or
    /// `foresight dataset import --from lerobot`).
    #[arg(long)]
    pub dataset: PathBuf,
    /// Run directory: the checkpoint goes to OUT/checkpoints/latest (where `foresight learner
    /// --run-dir OUT` resumes from).
    #[arg(long)]
    pub out: PathBuf,
    /// Gradient steps (the learner's offline_steps).
    #[arg(long)]
    pub steps: Option<u64>,
    /// Chunks per gradient step (the learner's batch_size).
    #[arg(long)]
    pub batch_size: Option<usize>,
    /// Fine-tune from this checkpoint (its weights and normalizer) instead of from scratch.
    #[arg(long)]
    pub init: Option<PathBuf>,
    /// The method: a flow objective (bc, filtered_bc, coupled, decoupled, cfm; sets
    /// `model.objective`, default the learner's, decoupled), or a separate-critic baseline
    /// trained offline (idql, fql; its settings under the learner's `[baselines]`).
    #[arg(long)]
    pub method: Option<Method>,
    /// The learner's TOML configuration file (its model and baselines settings apply).
    #[arg(long, value_name = "PATH")]
    pub config: Option<PathBuf>,
    /// Set any learner key, e.g. `--set model.horizon=8` (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Print the effective learner configuration as TOML and exit.
    #[arg(long)]
    pub print_config: bool,
}

pub fn run(args: TrainArgs) -> anyhow::Result<()> {
    let mut service = ServiceArgs {
        config: args.config.clone(),
        set: args.set.clone(),
        ..Default::default()
    };
    let path = |p: &std::path::Path| super::toml_string(&p.display().to_string());
    super::set_key(&mut service, "dataset_dir", Some(path(&args.dataset)));
    super::set_key(&mut service, "run_dir", Some(path(&args.out)));
    super::set_key(
        &mut service,
        "offline_steps",
        args.steps.map(|v| v.to_string()),
    );
    super::set_key(
        &mut service,
        "batch_size",
        args.batch_size.map(|v| v.to_string()),
    );
    super::set_key(
        &mut service,
        "init_checkpoint",
        args.init.as_deref().map(path),
    );
    // A flow method is the model's objective; a baseline trains its own flow (with BC).
    let baseline = args.method.filter(|m| m.has_separate_critic());
    super::set_key(
        &mut service,
        "model.objective",
        args.method
            .filter(|m| !m.has_separate_critic())
            .map(|m| super::toml_string(m.slug())),
    );
    let mut cfg: LearnerConfig = config::load(&service)?;
    let method = baseline.unwrap_or(cfg.model.objective);
    cfg.metrics.listen = String::new();
    if args.print_config {
        print!("{}", config::to_toml(&cfg));
        return Ok(());
    }
    anyhow::ensure!(
        cfg.dataset_dir.is_dir(),
        "no dataset at {}: import one with `foresight dataset import --from lerobot PATH --out {}` \
         or generate one with `foresight dataset generate --out {}`",
        cfg.dataset_dir.display(),
        cfg.dataset_dir.display(),
        cfg.dataset_dir.display()
    );
    let env = super::learner_interface(&cfg.dataset_dir)?;
    println!(
        "foresight train: {method} on {} ({}), {} steps, batch {}; run directory {}",
        cfg.dataset_dir.display(),
        if env.is_from_data() {
            "tasks and dimensions from its episodes".to_string()
        } else {
            format!("the embedded suite, {} tasks", env.tasks.len())
        },
        cfg.offline_steps,
        cfg.batch_size,
        cfg.run_dir.display()
    );
    let ckpt = cfg.checkpoint_dir();
    if let Some(method) = baseline {
        let report = foresight_learner::baselines::run_offline(method, &cfg, &env)?;
        println!(
            "{method}: {:.1} s; checkpoint {}",
            report.total_seconds(),
            ckpt.display()
        );
        return Ok(());
    }
    let bar = ProgressBar::new(cfg.offline_steps).with_style(
        ProgressStyle::with_template(
            "{msg:>12} [{bar:40}] {pos}/{len} steps ({per_sec}, eta {eta})",
        )
        .expect("valid template")
        .progress_chars("=> "),
    );
    bar.set_message("train");
    let t0 = std::time::Instant::now();
    let (trainer, offline) = foresight_learner::service::prepare(&cfg, &env, None, &mut |s| {
        bar.set_position(s.step);
        if s.step % 10 == 0 {
            bar.set_message(format!("loss {:.3}", s.loss));
        }
    })?;
    bar.finish_and_clear();
    let c = &trainer.config;
    anyhow::ensure!(
        !offline.is_empty(),
        "no training chunks in {}: no labeled episode in it holds a step (every step of one \
         starts a chunk); import or generate episodes there first",
        cfg.dataset_dir.display()
    );
    let skipped = match offline.skipped_episodes() {
        0 => String::new(),
        n => format!(" ({n} more, none of whose chunks trains under filtered BC, not drawn)"),
    };
    println!(
        "at step {} after {:.1} s on {} chunks of {} episodes{skipped}: tasks {:?}, obs {}, \
         action {}, horizon {}\ncheckpoint {} (step {}); next: `foresight serve --checkpoint {}`",
        trainer.step,
        t0.elapsed().as_secs_f64(),
        offline.len(),
        offline.num_episodes(),
        c.tasks,
        c.obs_dim,
        c.action_dim,
        c.horizon,
        ckpt.display(),
        trainer.step,
        ckpt.display()
    );
    Ok(())
}
