//! `foresight dataset generate|rollouts|inspect|import|export`.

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
        /// Expert episodes per task (the default dataset's: suite v6 has 50).
        #[arg(long, default_value_t = foresight_sim::dataset::DatasetConfig::default().expert)]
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
        /// Policy checkpoint (e.g. the base, data/base-v12).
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
        /// The sampler's noise scale (temperature) while collecting; default: the checkpoint's.
        #[arg(long)]
        noise_scale: Option<f64>,
        /// Tasks (default: all five).
        #[arg(long, num_args = 1.., value_delimiter = ',')]
        tasks: Vec<String>,
        /// Parallel environments (0 = one per CPU core).
        #[arg(long, default_value_t = 0)]
        threads: usize,
    },
    /// Import a LeRobotDataset v3.0 (a directory with meta/info.json and data/) as MCAP episodes
    /// in OUT/<task>/<id>.mcap: the state and action vectors, one task per episode, stage events
    /// from the `stage.points` or `next.success` column if present (else the episodes are
    /// unlabeled, docs/labeling.md). Image and video features are reported and skipped.
    Import {
        /// Source format.
        #[arg(long = "from", value_enum)]
        from: DatasetFormat,
        /// The dataset's root directory.
        path: PathBuf,
        /// Output directory of the MCAP episodes.
        #[arg(long)]
        out: PathBuf,
        /// Features concatenated into the observation, in order.
        #[arg(long, value_delimiter = ',', default_value = "observation.state")]
        obs: Vec<String>,
        /// The action feature.
        #[arg(long, default_value = "action")]
        action: String,
        /// Stages per episode when the data has no stage column (default 1).
        #[arg(long)]
        num_stages: Option<u32>,
        /// Episode ids are <prefix>-<episode_index> (default lerobot-<directory name>).
        #[arg(long)]
        id_prefix: Option<String>,
    },
    /// Export a dataset of MCAP episodes as a LeRobotDataset v3.0 that lerobot's
    /// `LeRobotDataset` opens: `observation.state`, `action`, one task per episode, the stage
    /// columns, meta/stats.json (docs/lerobot.md).
    Export {
        /// Target format.
        #[arg(long = "to", value_enum)]
        to: DatasetFormat,
        /// The new dataset's root directory (must not exist or be empty).
        path: PathBuf,
        /// The MCAP dataset to export.
        #[arg(long, default_value = "data/dataset")]
        dataset: PathBuf,
        /// Only these tasks (default: all).
        #[arg(long, num_args = 1.., value_delimiter = ',')]
        tasks: Vec<String>,
        /// `robot_type` in meta/info.json.
        #[arg(long)]
        robot_type: Option<String>,
        /// A data file is closed after the episode that brings it to this many frames.
        #[arg(long, default_value_t = 200_000)]
        frames_per_file: usize,
    },
    /// Summarize one episode file or every episode file under a directory.
    Inspect {
        path: PathBuf,
        /// Print every stage event of a single episode.
        #[arg(long)]
        events: bool,
    },
}

/// Dataset formats of `dataset import` and `dataset export`.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum DatasetFormat {
    /// LeRobotDataset v3.0 (the `lerobot` Python package's format).
    Lerobot,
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
                draw: 0,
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
            noise_scale,
        } => rollouts(
            &checkpoint,
            &out,
            episodes,
            k,
            noise_scale,
            tasks,
            threads,
            ROLLOUT_SEED_BASE,
        ),
        DatasetCommand::Inspect { path, events } => inspect(&path, events),
        DatasetCommand::Import {
            from: DatasetFormat::Lerobot,
            path,
            out,
            obs,
            action,
            num_stages,
            id_prefix,
        } => {
            let opts = foresight_lerobot::ImportOptions {
                obs_features: obs,
                action_feature: action,
                num_stages,
                id_prefix,
            };
            import_lerobot(&path, &out, &opts)
        }
        DatasetCommand::Export {
            to: DatasetFormat::Lerobot,
            path,
            dataset,
            tasks,
            robot_type,
            frames_per_file,
        } => {
            let opts = foresight_lerobot::ExportOptions {
                robot_type,
                frames_per_file,
                ..Default::default()
            };
            export_lerobot(&dataset, &path, &tasks, &opts)
        }
    }
}

/// The file `dataset import` leaves beside the episodes: where they came from and what was
/// skipped (it also marks the dataset as one with its own tasks for the learner).
pub use foresight_learner::offline::IMPORT_FILE;

fn import_lerobot(
    path: &Path,
    out: &Path,
    opts: &foresight_lerobot::ImportOptions,
) -> anyhow::Result<()> {
    anyhow::ensure!(
        !out.join(foresight_sim::dataset::SUITE_FILE).exists(),
        "{} is a dataset of the embedded suite ({} is there); import into a new directory",
        out.display(),
        foresight_sim::dataset::SUITE_FILE
    );
    let t0 = Instant::now();
    let imported = foresight_lerobot::import(path, opts)?;
    for s in &imported.skipped {
        println!(
            "skipped feature `{}` ({} {:?}): {}",
            s.name, s.dtype, s.shape, s.reason
        );
    }
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    for ep in &imported.episodes {
        let file = out.join(&ep.task).join(format!("{}.mcap", ep.id));
        std::fs::create_dir_all(file.parent().expect("task dir"))
            .with_context(|| format!("creating {}", out.join(&ep.task).display()))?;
        foresight_common::mcap_episode::write_episode(&file, ep)?;
    }
    let frames: usize = imported.episodes.iter().map(|e| e.len()).sum();
    let summary = serde_json::json!({
        "from": "lerobot",
        "codebase_version": foresight_lerobot::CODEBASE_VERSION,
        "path": path.display().to_string(),
        "episodes": imported.episodes.len(),
        "frames": frames,
        "fps": imported.fps,
        "robot_type": imported.robot_type,
        "obs_features": opts.obs_features,
        "obs_dim": imported.obs_dim,
        "action_feature": opts.action_feature,
        "action_dim": imported.action_dim,
        "num_stages": imported.num_stages,
        "stage_source": imported.stage_source,
        "tasks": imported.tasks.iter().map(|(text, name)| serde_json::json!({"task": name, "lerobot_task": text})).collect::<Vec<_>>(),
        "skipped": imported.skipped.iter().map(|s| serde_json::json!({"feature": s.name, "dtype": s.dtype, "shape": s.shape, "reason": s.reason})).collect::<Vec<_>>(),
    });
    std::fs::write(
        out.join(IMPORT_FILE),
        serde_json::to_string_pretty(&summary)? + "\n",
    )
    .with_context(|| format!("writing {}", out.join(IMPORT_FILE).display()))?;
    println!(
        "imported {} episodes ({frames} frames at {} fps, obs {}, action {}) from {} into {} in {:.1} s",
        imported.episodes.len(),
        imported.fps,
        imported.obs_dim,
        imported.action_dim,
        path.display(),
        out.display(),
        t0.elapsed().as_secs_f64()
    );
    for (text, name) in &imported.tasks {
        let n = imported.episodes.iter().filter(|e| e.task == *name).count();
        println!("  task {name}: {n} episodes (\"{text}\")");
    }
    match &imported.stage_source {
        Some(col) => println!(
            "stage events from `{col}` ({} stage(s) per episode)",
            imported.num_stages
        ),
        None => println!(
            "no stage column: the episodes are unlabeled ({} stage(s) each); label them with \
             annotation files (docs/labeling.md), keyed by these episode ids",
            imported.num_stages
        ),
    }
    Ok(())
}

fn export_lerobot(
    dataset: &Path,
    path: &Path,
    tasks: &[String],
    opts: &foresight_lerobot::ExportOptions,
) -> anyhow::Result<()> {
    let t0 = Instant::now();
    let mut episodes = foresight_common::mcap_episode::read_episode_dir(dataset)
        .with_context(|| format!("reading the episodes of {}", dataset.display()))?;
    if !tasks.is_empty() {
        episodes.retain(|e| tasks.contains(&e.task));
    }
    anyhow::ensure!(
        !episodes.is_empty(),
        "no episodes in {}{}",
        dataset.display(),
        if tasks.is_empty() {
            String::new()
        } else {
            format!(" of tasks {tasks:?}")
        }
    );
    let exported = foresight_lerobot::export(&episodes, path, opts)?;
    println!(
        "exported {} episodes ({} frames, {} data files, {} tasks) to {} in {:.1} s",
        exported.episodes,
        exported.frames,
        exported.data_files.len(),
        exported.tasks.len(),
        path.display(),
        t0.elapsed().as_secs_f64()
    );
    for t in &exported.tasks {
        println!("  task \"{t}\"");
    }
    println!(
        "{}",
        if exported.stage_columns {
            "stage columns: stage.points, stage.index, next.success"
        } else {
            "no stage events in these episodes: no stage columns"
        }
    );
    for n in &exported.not_exported {
        println!("not exported: {n}");
    }
    Ok(())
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

/// The default dataset of `up` and `reproduce`: 50 expert demonstrations per task (suite v6) and, given
/// the base policy, 100 of its own rollouts per task at K = 1: the robot's own mixed-quality
/// experience, the paper's fine-tuning data (the scripted failures of the generator taught BC
/// behaviours the base never had, docs/results.md). Without a base (`--no-base`), 100
/// scripted autonomous episodes per task instead.
pub fn generate_default(out: &Path, base: Option<&Path>, draw: u64) -> anyhow::Result<()> {
    let Some(base) = base else {
        return generate(
            out,
            &DatasetConfig {
                draw,
                ..DatasetConfig::default()
            },
        );
    };
    let experts = DatasetConfig {
        autonomous: 0,
        draw,
        ..DatasetConfig::default()
    };
    generate(out, &experts)?;
    // `generate` has checked the draw.
    let seed_base = ROLLOUT_SEED_BASE + foresight_sim::dataset::draw_offset(draw);
    rollouts(
        base,
        out,
        DEFAULT_ROLLOUTS,
        1,
        None,
        Vec::new(),
        0,
        seed_base,
    )
}

/// Seeds of `dataset rollouts` start here.
pub const ROLLOUT_SEED_BASE: u64 = 8_000_000;

#[allow(clippy::too_many_arguments)]
fn rollouts(
    checkpoint: &Path,
    out: &Path,
    episodes: usize,
    k: usize,
    noise_scale: Option<f64>,
    tasks: Vec<String>,
    threads: usize,
    seed_base: u64,
) -> anyhow::Result<()> {
    anyhow::ensure!(episodes >= 1 && k >= 1, "--episodes and --k must be >= 1");
    let mut policy = foresight_policy::load_any_policy(checkpoint)
        .with_context(|| format!("loading the policy checkpoint {}", checkpoint.display()))?;
    if let Some(scale) = noise_scale {
        policy.set_noise_scale(scale)?;
    }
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
        seed_base,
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
