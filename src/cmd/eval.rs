//! `foresight eval`: success rate and stage score per task of a checkpoint, best-of-K.

use foresight_actor::eval::{evaluate, markdown};
use foresight_actor::remote_env::RemoteEnv;
use foresight_actor::rollout::RolloutSettings;
use foresight_common::Environment;
use foresight_policy::ChunkPolicy;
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
    /// The sampler's noise scale (temperature); default: the checkpoint's.
    #[arg(long)]
    pub noise_scale: Option<f64>,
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
    /// The environment: `sim` (the embedded simulator) or `remote:NAME`, an environment served
    /// over the Zenoh bridge (docs/env-bridge.md); its tasks are the default `--task`s.
    #[arg(long, default_value = "sim")]
    pub env: String,
    /// With `--env remote:NAME`: be a client of these Zenoh routers, e.g. `tcp/10.0.0.5:7447`.
    #[arg(long, value_name = "ENDPOINT", value_delimiter = ',')]
    pub router: Vec<String>,
    /// With `--env remote:NAME`: connect as a peer to these endpoints instead.
    #[arg(long = "peer", value_name = "ENDPOINT", value_delimiter = ',')]
    pub peers: Vec<String>,
    /// With `--env remote:NAME`: the key-expression namespace of the bridge.
    #[arg(long, default_value = "foresight")]
    pub namespace: String,
    /// With `--env remote:NAME`: the actor's zenoh settings (TLS included) from this TOML file,
    /// its `[zenoh]` table (docs/security.md); `--router`/`--peer` override its endpoints.
    #[arg(long, value_name = "PATH")]
    pub zenoh_config: Option<PathBuf>,
    /// With `--env remote:NAME`: seconds the environment may take to answer one query.
    #[arg(long, default_value_t = 10.0)]
    pub remote_timeout_s: f64,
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
    let mut policy = foresight_policy::load_any_policy(&args.checkpoint).map_err(|e| {
        anyhow::anyhow!(
            "cannot load checkpoint {}: {e:#}\npass a checkpoint directory written by the learner \
             (runs/<run>/learner/checkpoints/latest) or by `foresight reproduce` \
             (reports/<name>/checkpoints/<method>)",
            args.checkpoint.display()
        )
    })?;
    if let Some(scale) = args.noise_scale {
        policy.set_noise_scale(scale)?;
    }
    let settings = RolloutSettings {
        k: args.k,
        execute_steps: args.execute_steps,
    };
    let sampling = match args.noise_scale {
        Some(scale) => format!("K = {}, noise scale {scale}", args.k),
        None => format!("K = {}", args.k),
    };
    let (results, env_line) = if args.env == "sim" {
        let tasks = if args.tasks.is_empty() {
            all_tasks()
        } else {
            args.tasks.clone()
        };
        let results = run_eval(
            &policy,
            &tasks,
            args.trials,
            settings,
            args.threads.unwrap_or_else(default_threads),
            "eval",
        )?;
        (results, String::new())
    } else if let Some(name) = args.env.strip_prefix("remote:").filter(|n| !n.is_empty()) {
        let results = eval_remote(&args, name, &policy, settings)?;
        (results, format!(", remote environment `{name}`"))
    } else {
        anyhow::bail!(
            "--env is `{}`; use `sim` or `remote:NAME` (docs/env-bridge.md)",
            args.env
        );
    };
    println!(
        "\n{} ({sampling}, {} trials per task{env_line})\n",
        args.checkpoint.display(),
        args.trials
    );
    let table = markdown(&results);
    print!("{table}");
    if let Some(path) = args.markdown {
        std::fs::write(
            &path,
            format!(
                "{} ({sampling}, {} trials per task{env_line})\n\n{table}",
                args.checkpoint.display(),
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

/// The policy's task index per task of a remote environment and its dimensions, checked
/// against the environment's specs; the tasks are `--task` or every task the environment serves.
fn remote_tasks(
    env: &impl Environment,
    policy: &foresight_policy::AnyPolicy,
    asked: &[String],
    name: &str,
) -> anyhow::Result<Vec<String>> {
    let served = env.tasks();
    anyhow::ensure!(
        !served.is_empty(),
        "remote environment `{name}` lists no tasks (or did not answer its `tasks` query); is \
         its server running in this namespace?"
    );
    let tasks = if asked.is_empty() {
        served.clone()
    } else {
        asked.to_vec()
    };
    let c = policy.config();
    for t in &tasks {
        anyhow::ensure!(
            served.contains(t),
            "remote environment `{name}` does not serve task `{t}`; it serves {served:?}"
        );
        anyhow::ensure!(
            c.tasks.contains(t),
            "the policy has no task `{t}` (its tasks: {:?}); evaluate it on its own tasks with \
             --task, or train one on this environment's data",
            c.tasks
        );
        let spec = env.spec(t)?;
        anyhow::ensure!(
            spec.obs_dim == c.obs_dim && spec.action_dim == c.action_dim,
            "remote environment `{name}` task `{t}` has obs {} / action {}, the policy takes obs \
             {} / action {}; it was trained for another robot or observation layout",
            spec.obs_dim,
            spec.action_dim,
            c.obs_dim,
            c.action_dim
        );
    }
    Ok(tasks)
}

/// `eval --env remote:NAME`: the same trials and report as on the embedded suite, over the
/// bridge; one episode at a time (one environment server serves one episode).
fn eval_remote(
    args: &EvalArgs,
    name: &str,
    policy: &foresight_policy::AnyPolicy,
    settings: RolloutSettings,
) -> anyhow::Result<Vec<foresight_actor::eval::TaskResult>> {
    use foresight_common::config::{ZenohConfig, ZenohMode};
    let mut z = match &args.zenoh_config {
        Some(path) => {
            #[derive(serde::Deserialize)]
            struct File {
                #[serde(default)]
                zenoh: ZenohConfig,
            }
            let text = std::fs::read_to_string(path)
                .map_err(|e| anyhow::anyhow!("cannot read {}: {e}", path.display()))?;
            let f: File = toml::from_str(&text).map_err(|e| {
                anyhow::anyhow!(
                    "{} is not a TOML file with a [zenoh] table: {e}",
                    path.display()
                )
            })?;
            f.zenoh
        }
        None => ZenohConfig::default(),
    };
    if !args.router.is_empty() {
        z.mode = ZenohMode::Client;
        z.connect = args.router.clone();
    } else if !args.peers.is_empty() {
        z.mode = ZenohMode::Peer;
        z.connect = args.peers.clone();
    }
    z.namespace = args.namespace.clone();
    let session = z.open()?;
    let timeout = std::time::Duration::from_secs_f64(args.remote_timeout_s);
    let make_env = || RemoteEnv::new(session.clone(), &args.namespace, name, timeout);
    let tasks = remote_tasks(&make_env(), policy, &args.tasks, name)?;
    if args.threads.is_some_and(|t| t > 1) {
        println!(
            "--threads ignored: a remote environment serves one episode at a time, so trials run \
             one after another"
        );
    }
    println!(
        "evaluating on remote environment `{name}` ({}/env/{name}): tasks {tasks:?}",
        args.namespace
    );
    let bar = episode_bar(tasks.len() * args.trials, "eval");
    let results = evaluate(
        policy,
        &tasks,
        args.trials,
        settings,
        1,
        &make_env,
        &|d, _| bar.set_position(d as u64),
    )?;
    bar.finish();
    use zenoh::Wait;
    let _ = session.close().wait();
    Ok(results)
}
