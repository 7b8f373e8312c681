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
    let (results, env_line) = match parse_env(&args.env)? {
        None => {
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
        }
        Some(names) => {
            let line = format!(", {}", remote_label(&names));
            (eval_remote(&args, names, &policy, settings)?, line)
        }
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

/// `--env`: `None` for `sim`, the environment names of `remote:NAME[,NAME...]`, and an error
/// that names both forms for anything else.
pub fn parse_env(env: &str) -> anyhow::Result<Option<Vec<String>>> {
    if env == "sim" {
        return Ok(None);
    }
    let names: Option<Vec<String>> = env
        .strip_prefix("remote:")
        .map(|list| list.split(',').map(|n| n.trim().to_string()).collect());
    match names {
        Some(names) if !names.iter().any(|n| n.is_empty()) => Ok(Some(names)),
        _ => anyhow::bail!(
            "--env is `{env}`; use `sim` or `remote:NAME` (several servers: `remote:NAME,NAME2`; \
             docs/env-bridge.md)"
        ),
    }
}

/// "remote environment `a`", or "remote environments `a`, `b`".
pub fn remote_label(names: &[String]) -> String {
    format!(
        "remote environment{} {}",
        if names.len() > 1 { "s" } else { "" },
        names
            .iter()
            .map(|n| format!("`{n}`"))
            .collect::<Vec<_>>()
            .join(", ")
    )
}

/// Environment servers over the bridge, one episode at a time each: the trials of a task run
/// on the servers that serve it, one worker per server.
pub struct RemoteEnvs {
    pub session: zenoh::Session,
    pub namespace: String,
    pub names: Vec<String>,
    pub timeout: std::time::Duration,
}

/// Tasks and the servers that serve exactly those tasks.
pub type RemotePlan = Vec<(Vec<String>, Vec<String>)>;

impl RemoteEnvs {
    /// Opens a session with `z` (its namespace is the bridge's) for the servers `names`, each
    /// query answered within `timeout_s`.
    pub fn connect(
        z: &foresight_common::config::ZenohConfig,
        names: Vec<String>,
        timeout_s: f64,
    ) -> anyhow::Result<Self> {
        Ok(RemoteEnvs {
            session: z.open()?,
            namespace: z.namespace.clone(),
            names,
            timeout: std::time::Duration::from_secs_f64(timeout_s),
        })
    }

    pub fn env(&self, name: &str) -> RemoteEnv {
        RemoteEnv::new(self.session.clone(), &self.namespace, name, self.timeout)
    }

    /// Which tasks run on which servers: servers grouped by the tasks they serve (restricted
    /// to `asked` when given), every task checked against each server's spec and the policy
    /// before any trial, each task on one group only.
    pub fn plan(
        &self,
        policy: &foresight_policy::PolicyConfig,
        asked: &[String],
    ) -> anyhow::Result<RemotePlan> {
        let mut plan: RemotePlan = Vec::new();
        let mut all_served: Vec<String> = Vec::new();
        for name in &self.names {
            let env = self.env(name);
            let served = env.tasks();
            for t in &served {
                if !all_served.contains(t) {
                    all_served.push(t.clone());
                }
            }
            anyhow::ensure!(
                !served.is_empty(),
                "remote environment `{name}` lists no tasks (or did not answer its `tasks` query); \
                 is its server running in namespace `{}`?",
                self.namespace
            );
            let tasks: Vec<String> = if asked.is_empty() {
                served.clone()
            } else {
                asked
                    .iter()
                    .filter(|t| served.contains(t))
                    .cloned()
                    .collect()
            };
            if tasks.is_empty() {
                continue;
            }
            check_remote_tasks(&env, policy, &tasks, name)?;
            match plan.iter_mut().find(|(t, _)| *t == tasks) {
                Some((_, names)) => names.push(name.clone()),
                None => {
                    for (other, names) in &plan {
                        if let Some(t) = tasks.iter().find(|t| other.contains(t)) {
                            anyhow::bail!(
                                "task `{t}` is served by `{name}` (tasks {tasks:?}) and by `{}` \
                                 (tasks {other:?}); servers that share a task must serve the \
                                 same tasks",
                                names[0]
                            );
                        }
                    }
                    plan.push((tasks, vec![name.clone()]));
                }
            }
        }
        for t in asked {
            anyhow::ensure!(
                plan.iter().any(|(tasks, _)| tasks.contains(t)),
                "{} does not serve task `{t}`; {} {all_served:?}",
                match self.names.as_slice() {
                    [one] => format!("remote environment `{one}`"),
                    many => format!("none of the remote environments {many:?}"),
                },
                if self.names.len() == 1 {
                    "it serves"
                } else {
                    "they serve"
                }
            );
        }
        anyhow::ensure!(
            !plan.is_empty(),
            "the remote environments {:?} serve none of the tasks asked for",
            self.names
        );
        Ok(plan)
    }

    /// The suite's evaluation over the bridge: [`evaluate`]'s trials and report, each group's
    /// tasks spread over its servers, the groups at the same time.
    pub fn evaluate<P: ChunkPolicy + Clone + Send + Sync>(
        &self,
        policy: &P,
        plan: &RemotePlan,
        trials: usize,
        settings: RolloutSettings,
        label: &str,
    ) -> anyhow::Result<Vec<foresight_actor::eval::TaskResult>> {
        use std::sync::atomic::{AtomicUsize, Ordering};
        let total = plan.iter().map(|(t, _)| t.len()).sum::<usize>() * trials;
        let bar = episode_bar(total, label);
        let done: Vec<AtomicUsize> = plan.iter().map(|_| AtomicUsize::new(0)).collect();
        let per_group = std::thread::scope(|s| {
            let handles: Vec<_> = plan
                .iter()
                .enumerate()
                .map(|(g, (tasks, names))| {
                    let (bar, done) = (&bar, &done);
                    s.spawn(move || {
                        let next = AtomicUsize::new(0);
                        let make_env = || {
                            let i = next.fetch_add(1, Ordering::Relaxed);
                            self.env(&names[i % names.len()])
                        };
                        evaluate(
                            policy,
                            tasks,
                            trials,
                            settings,
                            names.len(),
                            &make_env,
                            &|d, _| {
                                done[g].store(d, Ordering::Relaxed);
                                let all: usize =
                                    done.iter().map(|d| d.load(Ordering::Relaxed)).sum();
                                bar.set_position(all as u64);
                            },
                        )
                    })
                })
                .collect();
            handles
                .into_iter()
                .map(|h| h.join().expect("an evaluation worker panicked"))
                .collect::<Vec<_>>()
        });
        bar.finish();
        let mut results = Vec::new();
        for group in per_group {
            results.extend(group?);
        }
        Ok(results)
    }
}

/// Checks `tasks` of the remote environment `name` against its specs and the policy.
fn check_remote_tasks(
    env: &impl Environment,
    c: &foresight_policy::PolicyConfig,
    tasks: &[String],
    name: &str,
) -> anyhow::Result<()> {
    for t in tasks {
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
    Ok(())
}

/// The zenoh settings of a bridge client: a `[zenoh]` table from `file` (TLS included), its
/// endpoints overridden by `routers` (client mode) or `peers` (peer mode).
pub fn bridge_zenoh(
    file: Option<&std::path::Path>,
    routers: &[String],
    peers: &[String],
    namespace: &str,
) -> anyhow::Result<foresight_common::config::ZenohConfig> {
    use foresight_common::config::{ZenohConfig, ZenohMode};
    let mut z = match file {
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
    if !routers.is_empty() {
        z.mode = ZenohMode::Client;
        z.connect = routers.to_vec();
    } else if !peers.is_empty() {
        z.mode = ZenohMode::Peer;
        z.connect = peers.to_vec();
    }
    z.namespace = namespace.to_string();
    Ok(z)
}

/// `eval --env remote:NAME[,NAME...]`: the same trials and report as on the embedded suite,
/// over the bridge; one episode at a time per server, the servers in parallel.
fn eval_remote(
    args: &EvalArgs,
    names: Vec<String>,
    policy: &foresight_policy::AnyPolicy,
    settings: RolloutSettings,
) -> anyhow::Result<Vec<foresight_actor::eval::TaskResult>> {
    let z = bridge_zenoh(
        args.zenoh_config.as_deref(),
        &args.router,
        &args.peers,
        &args.namespace,
    )?;
    let envs = RemoteEnvs::connect(&z, names, args.remote_timeout_s)?;
    let plan = envs.plan(policy.config(), &args.tasks)?;
    if args.threads.is_some_and(|t| t > 1) {
        println!(
            "--threads ignored: a remote environment serves one episode at a time, so trials run \
             one after another on each server"
        );
    }
    for (tasks, names) in &plan {
        println!(
            "evaluating on remote environment{} {}: tasks {tasks:?}",
            if names.len() > 1 { "s" } else { "" },
            names
                .iter()
                .map(|n| format!("`{n}` ({}/env/{n})", args.namespace))
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    let results = envs.evaluate(policy, &plan, args.trials, settings, "eval")?;
    use zenoh::Wait;
    let _ = envs.session.close().wait();
    Ok(results)
}
