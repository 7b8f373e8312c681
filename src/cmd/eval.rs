//! `foresight eval`: success rate and stage score per task of a checkpoint, best-of-K.

use foresight_actor::eval::{evaluate, markdown};
use foresight_actor::rollout::RolloutSettings;
use indicatif::{ProgressBar, ProgressStyle};
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct EvalArgs {
    /// Checkpoint directory (e.g. runs/learner/checkpoints/latest).
    #[arg(long)]
    pub checkpoint: PathBuf,
    /// Trials per task.
    #[arg(long, default_value_t = 100)]
    pub trials: usize,
    /// Best-of-K candidates per decision.
    #[arg(long, default_value_t = 5)]
    pub k: usize,
    /// Steps of each chunk executed before deciding again.
    #[arg(long, default_value_t = foresight_actor::rollout::DEFAULT_EXECUTE_STEPS)]
    pub execute_steps: usize,
    /// Tasks (default: all five).
    #[arg(long = "task")]
    pub tasks: Vec<String>,
    /// Parallel environments (default: one per core).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Write the results as JSON here.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Write the markdown table here too.
    #[arg(long)]
    pub markdown: Option<PathBuf>,
}

/// Evaluates `policy` with a progress bar; shared by `eval` and `up`.
pub fn run_eval<P: foresight_policy::ChunkPolicy + Clone + Send + Sync>(
    policy: &P,
    tasks: &[String],
    trials: usize,
    settings: RolloutSettings,
    threads: usize,
    label: &str,
) -> anyhow::Result<Vec<foresight_actor::eval::TaskResult>> {
    let bar = episode_bar(tasks.len() * trials, label);
    let results = evaluate(
        policy,
        tasks,
        trials,
        settings,
        threads,
        &foresight_sim::Sim::new,
        &|d, _| bar.set_position(d as u64),
    )?;
    bar.finish();
    Ok(results)
}

/// The progress bar of `total` simulated episodes.
pub fn episode_bar(total: usize, label: &str) -> ProgressBar {
    let bar = ProgressBar::new(total as u64).with_style(
        ProgressStyle::with_template(
            "{msg:>12} [{bar:40}] {pos}/{len} episodes ({elapsed}, eta {eta})",
        )
        .expect("valid template")
        .progress_chars("=> "),
    );
    bar.set_message(label.to_string());
    bar
}

pub fn default_threads() -> usize {
    std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1)
}

pub fn all_tasks() -> Vec<String> {
    foresight_sim::TASKS.iter().map(|t| t.to_string()).collect()
}

pub fn run(args: EvalArgs) -> anyhow::Result<()> {
    // ForesightFlow, IDQL or FQL: a method checkpoint says which.
    let policy = foresight_policy::load_any_policy(&args.checkpoint).map_err(|e| {
        anyhow::anyhow!(
            "cannot load checkpoint {}: {e:#}\npass a checkpoint directory written by the learner \
             (runs/<run>/learner/checkpoints/latest) or by `foresight reproduce` \
             (reports/<name>/checkpoints/<method>)",
            args.checkpoint.display()
        )
    })?;
    let tasks = if args.tasks.is_empty() {
        all_tasks()
    } else {
        args.tasks.clone()
    };
    let settings = RolloutSettings {
        k: args.k,
        execute_steps: args.execute_steps,
    };
    let results = run_eval(
        &policy,
        &tasks,
        args.trials,
        settings,
        args.threads.unwrap_or_else(default_threads),
        "eval",
    )?;
    println!(
        "\n{} (K = {}, {} trials per task)\n",
        args.checkpoint.display(),
        args.k,
        args.trials
    );
    let table = markdown(&results);
    print!("{table}");
    if let Some(path) = args.markdown {
        std::fs::write(
            &path,
            format!(
                "{} (K = {}, {} trials per task)\n\n{table}",
                args.checkpoint.display(),
                args.k,
                args.trials
            ),
        )?;
        println!("\nwrote {}", path.display());
    }
    if let Some(path) = args.json {
        std::fs::write(&path, serde_json::to_vec_pretty(&results)?)?;
        println!("\nwrote {}", path.display());
    }
    Ok(())
}
