//! `foresight dataset generate|inspect`.

use anyhow::Context;
use clap::Subcommand;
use foresight_common::mcap_episode::{list_episode_files, read_episode};
use foresight_common::{Episode, EpisodeSource, StageEventKind};
use foresight_sim::{Composition, DatasetConfig, TASKS, generate_dataset};
use indicatif::{ProgressBar, ProgressStyle};
use std::path::{Path, PathBuf};
use std::time::Instant;

#[derive(Subcommand)]
pub enum DatasetCommand {
    /// Generate expert and autonomous episodes per task as MCAP files, then print the composition.
    Generate {
        /// Output directory (one sub-directory per task).
        #[arg(long, default_value = "data/dataset")]
        out: PathBuf,
        /// Expert episodes per task.
        #[arg(long, default_value_t = 200)]
        expert: usize,
        /// Autonomous episodes per task.
        #[arg(long, default_value_t = 100)]
        autonomous: usize,
        /// Tasks to generate (default: all five).
        #[arg(long, num_args = 1.., value_delimiter = ',')]
        tasks: Vec<String>,
        /// Worker threads (0 = one per CPU core).
        #[arg(long, default_value_t = 0)]
        threads: usize,
        /// Regenerate files that already exist.
        #[arg(long)]
        force: bool,
    },
    /// Roll a policy out in the embedded simulator and add its episodes to a dataset: the
    /// robot's own mixed-quality experience (the paper's fine-tuning data), next to the
    /// scripted ones. Ids are `rollout-<task>-<i>`, seeds 8,000,000 + i (apart from the
    /// dataset's, the base's and the evaluation's).
    Rollouts {
        /// Policy checkpoint (e.g. the base, data/base-v4).
        #[arg(long)]
        checkpoint: PathBuf,
        /// Dataset directory the episodes are added to.
        #[arg(long, default_value = "data/dataset")]
        out: PathBuf,
        /// Rollouts per task.
        #[arg(long, default_value_t = DEFAULT_ROLLOUTS)]
        episodes: usize,
        /// Best-of-K candidates per decision.
        #[arg(long, default_value_t = 1)]
        k: usize,
        /// Tasks (default: all five).
        #[arg(long, num_args = 1.., value_delimiter = ',')]
        tasks: Vec<String>,
        /// Parallel environments (0 = one per CPU core).
        #[arg(long, default_value_t = 0)]
        threads: usize,
    },
    /// Summarize one episode file or every episode file under a directory.
    Inspect {
        path: PathBuf,
        /// Print every stage event of a single episode.
        #[arg(long)]
        events: bool,
    },
}

pub fn run(command: DatasetCommand) -> anyhow::Result<()> {
    match command {
        DatasetCommand::Generate {
            out,
            expert,
            autonomous,
            tasks,
            threads,
            force,
        } => {
            let tasks = if tasks.is_empty() {
                TASKS.iter().map(|s| s.to_string()).collect()
            } else {
                tasks
            };
            let cfg = DatasetConfig {
                expert,
                autonomous,
                tasks,
                threads,
                resume: !force,
            };
            generate(&out, &cfg)
        }
        DatasetCommand::Rollouts {
            checkpoint,
            out,
            episodes,
            k,
            tasks,
            threads,
        } => rollouts(&checkpoint, &out, episodes, k, tasks, threads),
        DatasetCommand::Inspect { path, events } => inspect(&path, events),
    }
}

/// Generates `cfg` into `out` with a progress bar and prints the composition table.
pub fn generate(out: &Path, cfg: &DatasetConfig) -> anyhow::Result<()> {
    let total = (cfg.expert + cfg.autonomous) * cfg.tasks.len();
    let bar = ProgressBar::new(total as u64);
    bar.set_style(
        ProgressStyle::with_template(
            "{spinner} [{elapsed_precise}] {bar:40} {pos}/{len} episodes ({per_sec}, eta {eta})",
        )
        .expect("valid template"),
    );
    let t0 = Instant::now();
    let comp = generate_dataset(out, cfg, |done, _| bar.set_position(done as u64))?;
    bar.finish();
    println!(
        "wrote {} of {} episodes to {} in {:.1} s",
        comp.written,
        total,
        out.display(),
        t0.elapsed().as_secs_f64()
    );
    print!("{}", comp.table());
    Ok(())
}

/// Rollouts per task of `dataset rollouts` and of the base in the default dataset.
pub const DEFAULT_ROLLOUTS: usize = 100;

/// The default dataset of `up` and `reproduce`: 200 expert demonstrations per task and, given
/// the base policy, 100 of its own rollouts per task at K = 1: the robot's own mixed-quality
/// experience, the paper's fine-tuning data (the scripted failures of the generator taught BC
/// behaviours the base never had, docs/results.md). Without a base (`--no-base`), 100
/// scripted autonomous episodes per task instead.
pub fn generate_default(out: &Path, base: Option<&Path>) -> anyhow::Result<()> {
    let Some(base) = base else {
        return generate(out, &DatasetConfig::default());
    };
    let experts = DatasetConfig {
        autonomous: 0,
        ..DatasetConfig::default()
    };
    generate(out, &experts)?;
    rollouts(base, out, DEFAULT_ROLLOUTS, 1, Vec::new(), 0)
}

/// Seeds of `dataset rollouts` start here.
pub const ROLLOUT_SEED_BASE: u64 = 8_000_000;

fn rollouts(
    checkpoint: &Path,
    out: &Path,
    episodes: usize,
    k: usize,
    tasks: Vec<String>,
    threads: usize,
) -> anyhow::Result<()> {
    anyhow::ensure!(episodes >= 1 && k >= 1, "--episodes and --k must be >= 1");
    let policy = foresight_policy::load_any_policy(checkpoint)
        .with_context(|| format!("loading the policy checkpoint {}", checkpoint.display()))?;
    let tasks = if tasks.is_empty() {
        super::eval::all_tasks()
    } else {
        tasks
    };
    foresight_sim::dataset::prepare_dataset_dir(out)?;
    let t0 = Instant::now();
    let bar = super::eval::episode_bar(tasks.len() * episodes, "rollouts");
    let trials = foresight_actor::eval::Trials {
        per_task: episodes,
        seed_base: ROLLOUT_SEED_BASE,
        kind: "rollout",
    };
    let settings = foresight_actor::rollout::RolloutSettings {
        k,
        execute_steps: foresight_actor::rollout::DEFAULT_EXECUTE_STEPS,
    };
    let threads = if threads == 0 {
        super::eval::default_threads()
    } else {
        threads
    };
    let per_task = foresight_actor::eval::roll_out(
        &policy,
        &tasks,
        trials,
        settings,
        threads,
        &foresight_sim::Sim::new,
        &|d, _| bar.set_position(d as u64),
    )?;
    bar.finish();
    for (task, eps) in tasks.iter().zip(&per_task) {
        for ep in eps {
            let path = foresight_sim::dataset::episode_path(out, task, &ep.id);
            foresight_common::mcap_episode::write_episode(&path, ep)?;
        }
        let result = foresight_actor::eval::score(task, eps);
        println!(
            "{task}: {} rollouts, success rate {:.1} %, stage score {:.3}",
            result.trials,
            100.0 * result.success_rate,
            result.stage_score
        );
    }
    println!(
        "wrote {} rollouts of {} to {} in {:.0} s",
        tasks.len() * episodes,
        checkpoint.display(),
        out.display(),
        t0.elapsed().as_secs_f64()
    );
    Ok(())
}

fn source_str(s: &EpisodeSource) -> String {
    match s {
        EpisodeSource::Expert => "expert".into(),
        EpisodeSource::Autonomous { failure_mode } => format!(
            "autonomous ({})",
            failure_mode.as_deref().unwrap_or("no injected failure")
        ),
        EpisodeSource::Policy {
            actor_id,
            policy_version,
            k,
        } => format!("policy {actor_id} v{policy_version} K={k}"),
    }
}

fn inspect(path: &Path, events: bool) -> anyhow::Result<()> {
    if path.is_file() {
        let ep: Episode = read_episode(path)?;
        println!("file         {}", path.display());
        println!("id           {}", ep.id);
        println!("task         {} (seed {})", ep.task, ep.seed);
        println!("instruction  {}", ep.instruction);
        println!("source       {}", source_str(&ep.source));
        println!(
            "steps        {} at {} Hz ({:.1} s)",
            ep.len(),
            ep.control_hz,
            ep.len() as f32 / ep.control_hz
        );
        if let Some(s) = ep.steps.first() {
            println!(
                "dims         obs {}, action {}, privileged {}",
                s.obs.len(),
                s.action.len(),
                s.privileged.len()
            );
        }
        println!("stage points {:?}", ep.stage_points());
        println!("stage score  {:.3}", ep.stage_score());
        println!("outcome      {}", ep.outcome().as_str());
        println!("decisions    {}", ep.decisions.len());
        println!(
            "labels       {}",
            ep.labels
                .as_ref()
                .map_or("none".to_string(), |l| l.source.clone())
        );
        let n = |k| ep.stage_events.iter().filter(|e| e.kind == k).count();
        println!(
            "events       {} (entered {}, partial {}, completed {}, failed {})",
            ep.stage_events.len(),
            n(StageEventKind::Entered),
            n(StageEventKind::Partial),
            n(StageEventKind::Completed),
            n(StageEventKind::Failed)
        );
        if events {
            for e in &ep.stage_events {
                println!("  step {:>4} stage {} {:?}", e.step, e.stage, e.kind);
            }
        }
        return Ok(());
    }
    let files =
        list_episode_files(path).with_context(|| format!("cannot list {}", path.display()))?;
    let mut comp = Composition::default();
    let mut bad = Vec::new();
    for f in &files {
        match read_episode(f) {
            Ok(ep) => comp.add(&ep),
            Err(e) => bad.push(e.to_string()),
        }
    }
    println!(
        "{}: {} episode files, {} unreadable",
        path.display(),
        files.len(),
        bad.len()
    );
    print!("{}", comp.table());
    for b in &bad {
        println!("unreadable: {b}");
    }
    Ok(())
}
