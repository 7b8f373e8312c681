//! `foresight up`: the whole loop on one machine. Generates the default dataset if absent,
//! pretrains, evaluates, then runs a labeler, a learner and N actors as separate processes,
//! Zenoh peers on loopback (a cluster puts a router between the same services), improves
//! online for a bounded time, evaluates again and prints success rates before and after.
//! With `--env remote:NAME[,NAME...]` the same loop runs on environments served over the bridge
//! (docs/env-bridge.md): the first policy is trained on `--dataset` (an imported LeRobotDataset),
//! every service is a client of `--router`, and each server gets an actor of its own.

use super::eval::{
    RemoteEnvs, all_tasks, bridge_zenoh, default_threads, parse_env, remote_label, run_eval,
};
use anyhow::Context;
use foresight_actor::eval::{TaskResult, markdown, pooled_success};
use foresight_actor::rollout::RolloutSettings;
use foresight_common::metrics::sample_value;
use foresight_learner::config::LearnerConfig;
use indicatif::{ProgressBar, ProgressStyle};
use std::net::TcpListener;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

#[derive(clap::Args)]
pub struct UpArgs {
    /// Number of actor processes. 1 on this 2-core default, so the learner has about a
    /// core: 5,375-6,750 filtered-BC steps in 8 minutes beside one actor (1,752 on a day the
    /// VM ran 3x slower), 3,075 beside two, 1,170 beside four (docs/results.md). With `--env remote:...`, one actor per environment
    /// server instead.
    #[arg(long, default_value_t = 1)]
    pub actors: usize,
    /// The environment: `sim` (the embedded suite) or `remote:NAME[,NAME...]`, environment
    /// servers over the Zenoh bridge (docs/env-bridge.md; examples/python/gym_env.py serves a
    /// gymnasium environment), reached through `--router`. Servers that serve the same tasks
    /// share the evaluation trials; each gets one actor.
    #[arg(long, default_value = "sim")]
    pub env: String,
    /// With `--env remote:...`: the Zenoh router the environment servers are clients of; every
    /// service of the loop becomes a client of it too.
    #[arg(long, value_name = "ENDPOINT", value_delimiter = ',')]
    pub router: Vec<String>,
    /// With `--env remote:...`: the key-expression namespace of the bridge and the services.
    #[arg(long, default_value = "foresight")]
    pub namespace: String,
    /// With `--env remote:...`: seconds an environment may take to answer one query.
    #[arg(long, default_value_t = 10.0)]
    pub remote_timeout_s: f64,
    /// Minutes of online improvement.
    #[arg(long, default_value_t = 8.0)]
    pub minutes: f64,
    /// Offline fine-tuning steps before going online. 0 (the default): none, so "before" is
    /// the base policy itself, the one the actors start from, and the learner trains at its
    /// online rate; only for a policy whose actions do not read the potential
    /// (`model.potential_coupling` = `readout` or `separate`, as in [`FINE_TUNE_RECIPE`]): the
    /// paper's joint flow reads it and must learn to first.
    #[arg(long, default_value_t = 0)]
    pub offline_steps: u64,
    /// Restrict to these tasks (repeatable; default: all five, or every task the remote
    /// environments serve).
    #[arg(long = "task")]
    pub tasks: Vec<String>,
    /// Evaluation trials per task, before and after (SR is shown with its 95 % Wilson interval;
    /// at 50 trials it is about +-14 pp wide at 50 %).
    #[arg(long, default_value_t = 50)]
    pub eval_trials: usize,
    /// Best-of-K for actors and evaluation. With up's recipe the potential is not trained, so
    /// the pick among K is a sample of the flow like any other; but at K = 1 the actor stores
    /// about five times the episodes, and imitating the base's own successes lowers SR the more
    /// of each batch they fill (measured: 48.4 -> 40.8 % at K = 1 with 1,968 online episodes;
    /// docs/results.md, "Batches of the chunks that train"). An evaluation takes 3.9x as long at
    /// K = 5 as at K = 1 (docs/benchmarks.md, "Closed loop").
    #[arg(long, default_value_t = 5)]
    pub k: usize,
    /// Steps of each chosen chunk executed before the next decision (actors and evaluation).
    #[arg(long, default_value_t = foresight_actor::rollout::DEFAULT_EXECUTE_STEPS)]
    pub execute_steps: usize,
    /// Dataset directory (generated with the default composition if absent; with `--env
    /// remote:...` it must exist: `foresight dataset import --from lerobot`).
    #[arg(long, default_value = "data/dataset")]
    pub dataset: PathBuf,
    /// Run directory (default: runs/up-<unix time>).
    #[arg(long)]
    pub run_dir: Option<PathBuf>,
    /// The base policy the offline phase fine-tunes from (default data/base-v<suite>,
    /// `foresight pretrain`'s: pretrained first when absent or made with other settings, reused
    /// otherwise). With `--env remote:...` a checkpoint of your own, used as it is; without
    /// one the offline phase trains from scratch on the dataset.
    #[arg(long)]
    pub base: Option<PathBuf>,
    /// Train the offline policy from scratch instead of fine-tuning from the base.
    #[arg(long, conflicts_with = "base")]
    pub no_base: bool,
    /// Gradient steps of the base.
    #[arg(long, default_value_t = foresight_learner::pretrain::DEFAULT_BASE_STEPS)]
    pub base_steps: u64,
    /// Expert demonstrations per task of the base.
    #[arg(long, default_value_t = foresight_learner::pretrain::DEFAULT_BASE_EXPERTS)]
    pub base_expert: usize,
    /// A learner TOML file used instead of [`FINE_TUNE_RECIPE`] for the online learner (and
    /// the offline phase) alone: unlike `FORESIGHT_CONFIG` and `FORESIGHT_LEARNER__*`, which
    /// shape the base too, it leaves the cached base as it is, so a schedule key
    /// (`model.decay_steps`) does not pretrain a new base.
    #[arg(long, value_name = "PATH", conflicts_with = "no_base")]
    pub recipe: Option<PathBuf>,
}

/// The learner settings `up` fine-tunes the base with, the only one of seven recipes measured
/// on v12 whose "after" rose above its "before" (docs/results.md, "`up`'s online recipe on
/// v12"): filtered BC (the actions learn from the successful episodes' chunks and the
/// demonstrations', every chunk drawn and the failures' rows masked; the potential, on its own
/// trunk, is not trained, so best-of-K picks among K samples of the flow), from 1e-3 down a
/// cosine to 1e-4 over the online minutes
/// (`schedule_seconds`, which `up` sets to `--minutes`), the online chunks drawn in proportion
/// to their count (`online_mixing = "proportional"`: the first online episodes are not half of
/// every batch). Written to `<run>/learner.toml` and given to the learner as its config file,
/// so `FORESIGHT_LEARNER__*` variables still override each key; with `FORESIGHT_CONFIG` set,
/// that file is used instead; `--recipe` runs another. The base itself is pretrained with the
/// learner's defaults either way.
pub const FINE_TUNE_RECIPE: &str = "\
# foresight up's fine-tuning recipe (FORESIGHT_LEARNER__* variables override it)
fine_tune_learning_rate = 1e-3
online_mixing = \"proportional\"

[model]
objective = \"filtered_bc\"
potential_coupling = \"separate\"
min_lr_ratio = 0.1
# every chunk drawn, the failures' rows masked: measured on v12, batches of the successful
# chunks alone (true, the default elsewhere) let the actor's own successes take more of each
# batch, and imitating them lowered SR further (docs/results.md, \"Batches of the chunks that train\")
sample_trained_chunks = false
";

fn free_port() -> anyhow::Result<u16> {
    Ok(TcpListener::bind("127.0.0.1:0")?.local_addr()?.port())
}

struct Service {
    name: String,
    child: Child,
    metrics: String,
}

/// This binary; when it was rebuilt while `up` runs, Linux reports the old file as
/// "<path> (deleted)", and the new file at <path> serves as well.
fn this_binary() -> anyhow::Result<PathBuf> {
    let exe = std::env::current_exe()?;
    if exe.exists() {
        return Ok(exe);
    }
    let text = exe.display().to_string();
    let path = PathBuf::from(text.trim_end_matches(" (deleted)"));
    anyhow::ensure!(
        path.exists(),
        "cannot find the foresight binary to start the services ({text})"
    );
    Ok(path)
}

fn spawn(name: &str, args: &[String], logs: &Path, metrics_port: u16) -> anyhow::Result<Service> {
    let log = std::fs::File::create(logs.join(format!("{name}.log")))?;
    let child = Command::new(this_binary()?)
        .args(args)
        .args(["--metrics".to_string(), format!("127.0.0.1:{metrics_port}")])
        .env(
            "RUST_LOG",
            std::env::var("RUST_LOG").unwrap_or_else(|_| "info".into()),
        )
        .stdout(log.try_clone()?)
        .stderr(log)
        .stdin(Stdio::null())
        .spawn()?;
    Ok(Service {
        name: name.to_string(),
        child,
        metrics: format!("127.0.0.1:{metrics_port}"),
    })
}

fn scrape(addr: &str) -> Option<String> {
    foresight_common::metrics::scrape(addr.parse().ok()?).ok()
}

/// Sum of every sample of `name` in an exposition whose line contains `containing`.
fn sum_of(text: &str, name: &str, containing: &str) -> f64 {
    text.lines()
        .filter(|l| l.starts_with(name) && l[name.len()..].starts_with(['{', ' ']))
        .filter(|l| l.contains(containing))
        .filter_map(|l| l.rsplit(' ').next()?.parse::<f64>().ok())
        .sum()
}

fn stop_gracefully(services: &mut [Service]) {
    for s in services.iter() {
        let _ = Command::new("kill")
            .arg("-TERM")
            .arg(s.child.id().to_string())
            .status();
    }
    let deadline = Instant::now() + Duration::from_secs(30);
    for s in services.iter_mut() {
        while Instant::now() < deadline {
            if let Ok(Some(_)) = s.child.try_wait() {
                break;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        if !matches!(s.child.try_wait(), Ok(Some(_))) {
            eprintln!("{} did not stop in time; killing it", s.name);
            let _ = s.child.kill();
            let _ = s.child.wait();
        }
    }
}

/// Before vs after per task: SR with its 95 % Wilson interval, the change in SR (pp) and in
/// stage score; the average row pools every trial of every task.
pub(crate) fn comparison(before: &[TaskResult], after: &[TaskResult]) -> String {
    let mut s = String::from(
        "| task | trials | SR before [95% CI] | SR after [95% CI] | SR change | score before | score after | score change |\n\
         |---|---|---|---|---|---|---|---|\n",
    );
    let row = |task: &str,
               trials: String,
               b: foresight_actor::eval::Proportion,
               a: foresight_actor::eval::Proportion,
               bs: f64,
               as_: f64| {
        format!(
            "| {task} | {trials} | {} | {} | {:+.1} pp | {bs:.3} | {as_:.3} | {:+.3} |\n",
            b.percent(1),
            a.percent(1),
            (a.rate - b.rate) * 100.0,
            as_ - bs
        )
    };
    for (b, a) in before.iter().zip(after) {
        s += &row(
            &b.task,
            format!("{} / {}", b.trials, a.trials),
            b.success(),
            a.success(),
            b.stage_score,
            a.stage_score,
        );
    }
    let mean_score =
        |r: &[TaskResult]| r.iter().map(|x| x.stage_score).sum::<f64>() / r.len().max(1) as f64;
    let (pb, pa) = (pooled_success(before), pooled_success(after));
    s += &row(
        "**average**",
        format!("{} / {}", pb.trials, pa.trials),
        pb,
        pa,
        mean_score(before),
        mean_score(after),
    );
    let rose = before
        .iter()
        .zip(after)
        .filter(|(b, a)| a.success_rate > b.success_rate)
        .count();
    let clear = before
        .iter()
        .zip(after)
        .filter(|(b, a)| a.success().lo > b.success().hi)
        .count();
    s += &format!(
        "\nSR rose on {rose} of {} tasks; on {clear} the intervals do not overlap (after's lower \
         bound above before's upper bound). Intervals: 95 % Wilson score, binomial over the \
         task's trials.\n",
        before.len().min(after.len())
    );
    s
}

/// Wall time of each phase, for the report: where a run's minutes go.
struct Phases {
    last: Instant,
    done: Vec<(&'static str, f64)>,
}

impl Phases {
    fn start() -> Self {
        Phases {
            last: Instant::now(),
            done: Vec::new(),
        }
    }
    /// Ends the phase called `name` now.
    fn end(&mut self, name: &'static str) {
        let now = Instant::now();
        self.done.push((name, (now - self.last).as_secs_f64()));
        self.last = now;
    }
    fn total_s(&self) -> f64 {
        self.done.iter().map(|(_, s)| s).sum()
    }
    fn markdown(&self) -> String {
        let mut t = String::from("| phase | wall time |\n|---|---|\n");
        for (name, s) in &self.done {
            t.push_str(&format!("| {name} | {:.0} s |\n", s));
        }
        t.push_str(&format!("| total | {:.1} min |\n", self.total_s() / 60.0));
        t
    }
}

/// The online learner's config file text: `--recipe`'s file, else [`FINE_TUNE_RECIPE`].
fn recipe_text(recipe: Option<&Path>) -> anyhow::Result<String> {
    let Some(file) = recipe else {
        return Ok(FINE_TUNE_RECIPE.to_string());
    };
    let text = std::fs::read_to_string(file).with_context(|| {
        format!(
            "reading --recipe {}: give a learner TOML file (`foresight learner --print-config` \
             prints every key)",
            file.display()
        )
    })?;
    text.parse::<toml::Table>()
        .with_context(|| format!("--recipe {} is not valid TOML", file.display()))?;
    Ok(text)
}

pub fn run(args: UpArgs) -> anyhow::Result<()> {
    anyhow::ensure!(
        !(args.no_base && args.offline_steps == 0),
        "--no-base trains the first policy from scratch: give it --offline-steps N (say 3000)"
    );
    let remote = parse_env(&args.env)?;
    if remote.is_some() {
        anyhow::ensure!(
            !args.router.is_empty(),
            "--env {} needs --router ENDPOINT: the Zenoh router its environment servers are \
             clients of (`foresight router --listen tcp/127.0.0.1:7447`)",
            args.env
        );
        anyhow::ensure!(
            args.dataset.is_dir(),
            "--env {} trains its first policy on --dataset, and there is none at {}: import \
             one with `foresight dataset import --from lerobot PATH --out {}`",
            args.env,
            args.dataset.display(),
            args.dataset.display()
        );
        anyhow::ensure!(
            args.offline_steps > 0 || args.base.is_some(),
            "--env {} has no embedded experts to pretrain a base from: give the offline phase \
             steps on the dataset (--offline-steps 2000) or a checkpoint (--base DIR)",
            args.env
        );
    }
    let no_base = args.no_base || (remote.is_some() && args.base.is_none());
    let base_dir = args
        .base
        .clone()
        .unwrap_or_else(|| PathBuf::from(foresight_learner::pretrain::DEFAULT_BASE_DIR));
    let mut phases = Phases::start();
    let run_dir = args.run_dir.clone().unwrap_or_else(|| {
        PathBuf::from(format!(
            "runs/up-{}",
            foresight_common::protocol::unix_ms() / 1000
        ))
    });
    let logs = run_dir.join("logs");
    std::fs::create_dir_all(&logs)?;
    println!("foresight up: run directory {}", run_dir.display());

    // 1. The base policy (`foresight pretrain`, cached), then the offline dataset, which holds
    // the base's own rollouts. The same loader as the learner service's, so FORESIGHT_LEARNER__*
    // variables (say, FORESIGHT_LEARNER__MODEL__BACKBONE=mlp) shape the base, the offline
    // policy and the learner alike.
    let base_cfg: LearnerConfig =
        foresight_common::config::load(&foresight_common::config::ServiceArgs::default())?;
    let recipe = if args.recipe.is_none() && std::env::var_os("FORESIGHT_CONFIG").is_some() {
        None
    } else {
        let path = run_dir.join("learner.toml");
        std::fs::write(&path, recipe_text(args.recipe.as_deref())?)?;
        Some(path)
    };
    let mut learner_cfg: LearnerConfig =
        foresight_common::config::load(&foresight_common::config::ServiceArgs {
            config: recipe.clone(),
            ..Default::default()
        })?;
    learner_cfg.dataset_dir = args.dataset.clone();
    learner_cfg.run_dir = run_dir.join("learner");
    learner_cfg.offline_steps = args.offline_steps;
    learner_cfg.metrics.listen = String::new();
    // Measured: the v6 base acted through the joint flow's potential input it never learned
    // scored 16 / 0 / 2 / 6 / 0 % at K = 5 (56 / 86 / 0 / 82 / 8 % as the base).
    anyhow::ensure!(
        args.offline_steps > 0
            || learner_cfg.model.potential_coupling != foresight_policy::PotentialCoupling::Joint,
        "--offline-steps 0 (the default) starts the actors from the base itself, but the joint \
         flow (model.potential_coupling = joint) reads a potential input the base never learned; \
         give it an offline phase (--offline-steps 3000) or a coupling that leaves the base's \
         actions as they are (FORESIGHT_LEARNER__MODEL__POTENTIAL_COUPLING=separate, up's recipe)"
    );
    let base_line = if no_base {
        "none (trained from scratch)".to_string()
    } else if remote.is_some() {
        println!("\n[1/6] base policy {} (used as it is)", base_dir.display());
        learner_cfg.init_checkpoint = Some(base_dir.clone());
        format!("`{}`", base_dir.display())
    } else {
        println!("\n[1/6] base policy {}", base_dir.display());
        let settings = foresight_learner::pretrain::PretrainSettings {
            steps: args.base_steps,
            experts_per_task: args.base_expert,
            batch_size: base_cfg.batch_size,
            model: base_cfg.model.clone(),
            ..Default::default()
        };
        let base = super::pretrain::with_bars(&base_dir, &settings, false)?;
        println!("base: {}", base.summary());
        learner_cfg.init_checkpoint = Some(base_dir.clone());
        format!("`{}`, {}", base_dir.display(), base.summary())
    };
    phases.end("base policy (cached or pretrained)");
    if remote.is_some() {
        println!("\n[2/6] dataset {} present", args.dataset.display());
    } else if !args.dataset.exists() {
        println!(
            "\n[2/6] generating the default dataset in {}",
            args.dataset.display()
        );
        let base = (!no_base).then_some(base_dir.as_path());
        super::dataset::generate_default(&args.dataset, base, 0)?;
    } else {
        // A dataset of another suite version has other actions and observations: refuse it.
        foresight_sim::dataset::check_suite_version(&args.dataset)?;
        println!("\n[2/6] dataset {} present", args.dataset.display());
    }
    phases.end("dataset (cached or generated)");

    if args.offline_steps == 0 {
        println!("\n[3/6] no offline phase: the actors start from the base");
    } else {
        println!(
            "\n[3/6] offline {} ({} steps, batch {})",
            if no_base {
                "pretraining"
            } else {
                "fine-tuning from the base"
            },
            args.offline_steps,
            learner_cfg.batch_size
        );
    }
    let bar = ProgressBar::new(args.offline_steps).with_style(
        ProgressStyle::with_template(
            "{msg:>12} [{bar:40}] {pos}/{len} steps ({per_sec}, eta {eta})",
        )
        .expect("valid template")
        .progress_chars("=> "),
    );
    bar.set_message("pretrain");
    let (trainer, _) = foresight_learner::service::prepare(
        &learner_cfg,
        &super::learner_interface(&args.dataset)?,
        None,
        &mut |s| {
            bar.set_position(s.step);
            if s.step % 50 == 0 {
                bar.set_message(format!("loss {:.3}", s.loss));
            }
        },
    )?;
    bar.finish();
    let (params, head) = foresight_policy::parameter_counts(&trainer.model);
    println!(
        "policy {}: {params} parameters, potential head {head}",
        trainer.config.shape_signature()
    );
    let offline_policy = trainer.policy();
    drop(trainer);
    phases.end("offline fine-tuning");

    // 3. Success rate of the policy the actors start from (the base itself without an offline
    // phase).
    let settings = RolloutSettings {
        k: args.k,
        execute_steps: args.execute_steps,
    };
    // The environment servers, and which of them serve which tasks, checked before any trial.
    let bridge = match &remote {
        Some(names) => {
            let z = bridge_zenoh(None, &args.router, &[], &args.namespace)?;
            let envs = RemoteEnvs::connect(&z, names.clone(), args.remote_timeout_s)?;
            let plan = envs.plan(&offline_policy.config, &args.tasks)?;
            for (tasks, names) in &plan {
                println!("remote environments {names:?} serve tasks {tasks:?}");
            }
            Some((envs, plan))
        }
        None => None,
    };
    let sim_tasks = if args.tasks.is_empty() {
        all_tasks()
    } else {
        args.tasks.clone()
    };
    let evaluate = |policy: &foresight_policy::Policy, label: &str| match &bridge {
        Some((envs, plan)) => envs.evaluate(policy, plan, args.eval_trials, settings, label),
        None => run_eval(
            policy,
            &sim_tasks,
            args.eval_trials,
            settings,
            default_threads(),
            label,
        ),
    };
    println!(
        "\n[4/6] evaluating the policy the actors start from ({} trials per task, K = {})",
        args.eval_trials, args.k
    );
    let before = evaluate(&offline_policy, "before")?;
    std::fs::write(
        run_dir.join("eval-before.json"),
        serde_json::to_vec_pretty(&before)?,
    )?;
    phases.end("evaluation before");

    // 4. The services, as processes over Zenoh on loopback: peers in a full mesh, with no
    // router. Each listens on its own port and connects to every service started before it
    // (a peer retries in the background, so the order of start-up does not matter).
    let actor_envs: Vec<Option<(String, Vec<String>)>> = match &bridge {
        Some((_, plan)) => plan
            .iter()
            .flat_map(|(tasks, names)| names.iter().map(|n| Some((n.clone(), tasks.clone()))))
            .collect(),
        None => vec![None; args.actors],
    };
    println!(
        "\n[5/6] online improvement: labeler, learner, {} actors as Zenoh {} for {} min",
        actor_envs.len(),
        if bridge.is_some() {
            format!("clients of {}", args.router.join(","))
        } else {
            "peers".to_string()
        },
        args.minutes
    );
    let s = |v: &str| v.to_string();
    // Fresh signing keys for this run: weights, acks and labeled episodes are signed end to end
    // (docs/security.md). The loopback transport itself stays plain TCP without TLS.
    let key_dir = run_dir.join("keys");
    if !key_dir.join("learner.key").exists() {
        foresight_common::signing::init_keys(&key_dir, false).map_err(anyhow::Error::msg)?;
    }
    println!(
        "signing keys in {}; {}",
        key_dir.display(),
        if bridge.is_some() {
            "the transport is the router's (plain unless its endpoints are tls/)"
        } else {
            "the loopback transport is plain TCP (no TLS, no ACL)"
        }
    );
    let mut endpoints: Vec<String> = Vec::new();
    let mut services: Vec<Service> = Vec::new();
    let via_router = bridge.is_some();
    let mut start_peer = |name: &str, role: &str, extra: Vec<String>| -> anyhow::Result<()> {
        let mut v = vec![s(role)];
        if via_router {
            v.extend([
                s("--router"),
                args.router.join(","),
                s("--namespace"),
                args.namespace.clone(),
            ]);
        } else {
            let endpoint = format!("tcp/127.0.0.1:{}", free_port()?);
            v.extend([s("--listen"), endpoint.clone()]);
            if !endpoints.is_empty() {
                v.extend([s("--peer"), endpoints.join(",")]);
            }
            endpoints.push(endpoint);
        }
        v.extend(super::keys::set_flags(role, &key_dir));
        v.extend(extra);
        services.push(spawn(name, &v, &logs, free_port()?)?);
        Ok(())
    };
    start_peer(
        "labeler",
        "labeler",
        vec![
            s("--hold-dir"),
            run_dir.join("labeler-hold").display().to_string(),
        ],
    )?;
    let mut learner_args = recipe
        .iter()
        .flat_map(|p| [s("--config"), p.display().to_string()])
        .collect::<Vec<_>>();
    learner_args.extend([
        s("--dataset-dir"),
        args.dataset.display().to_string(),
        s("--run-dir"),
        learner_cfg.run_dir.display().to_string(),
        s("--offline-steps"),
        args.offline_steps.to_string(),
        // The recipe's cosine (`model.min_lr_ratio`) spans the online minutes, however many
        // steps this machine makes in them.
        s("--set"),
        format!("schedule_seconds={:.1}", args.minutes * 60.0),
    ]);
    if let Some(init) = &learner_cfg.init_checkpoint {
        // It resumes from the checkpoint just written; the base only matters without one.
        learner_args.extend([
            s("--set"),
            format!(
                "init_checkpoint={}",
                super::toml_string(&init.display().to_string())
            ),
        ]);
    }
    start_peer("learner", "learner", learner_args)?;
    let list = |tasks: &[String]| {
        let quoted: Vec<String> = tasks.iter().map(|t| super::toml_string(t)).collect();
        format!("[{}]", quoted.join(","))
    };
    for (i, remote_env) in actor_envs.iter().enumerate() {
        let mut extra = vec![
            s("--instance"),
            format!("actor-{i}"),
            s("--k"),
            args.k.to_string(),
            s("--set"),
            format!("execute_steps={}", args.execute_steps),
            s("--spool-dir"),
            run_dir
                .join(format!("actor-{i}/spool"))
                .display()
                .to_string(),
        ];
        match remote_env {
            Some((name, served)) => extra.extend([
                s("--set"),
                format!("env={}", super::toml_string(&format!("remote:{name}"))),
                s("--set"),
                format!("tasks={}", list(served)),
                s("--set"),
                format!("policy_tasks={}", list(&offline_policy.config.tasks)),
                s("--set"),
                format!("remote_timeout_s={}", args.remote_timeout_s),
            ]),
            None if !args.tasks.is_empty() => {
                extra.extend([s("--set"), format!("tasks={}", list(&args.tasks))])
            }
            None => {}
        }
        start_peer(&format!("actor-{i}"), "actor", extra)?;
    }
    let learner_metrics = services[1].metrics.clone();
    let budget = Duration::from_secs_f64(args.minutes * 60.0);
    let bar = ProgressBar::new(budget.as_secs()).with_style(
        ProgressStyle::with_template("{msg} [{bar:30}] {elapsed}/{duration}")
            .expect("valid template")
            .progress_chars("=> "),
    );
    let start = Instant::now();
    let mut crashed = None;
    while start.elapsed() < budget {
        std::thread::sleep(Duration::from_secs(2));
        bar.set_position(start.elapsed().as_secs());
        if let Some(text) = scrape(&learner_metrics) {
            let step = sample_value(&text, "foresight_learner_train_step", &[]).unwrap_or(0.0);
            let version =
                sample_value(&text, "foresight_learner_weights_version", &[]).unwrap_or(0.0);
            let stored = sample_value(&text, "foresight_replay_episodes", &[]).unwrap_or(0.0);
            let successes = sum_of(
                &text,
                "foresight_learner_episodes_total",
                "outcome=\"success\"",
            );
            let total = sum_of(&text, "foresight_learner_episodes_total", "");
            bar.set_message(format!(
                "step {step:.0} | weights v{version:.0} | {stored:.0} online episodes ({:.0}% success)",
                if total > 0.0 { successes / total * 100.0 } else { 0.0 }
            ));
        }
        for s in services.iter_mut() {
            if let Ok(Some(status)) = s.child.try_wait() {
                crashed = Some(format!(
                    "{} exited with {status}; see {}",
                    s.name,
                    logs.join(format!("{}.log", s.name)).display()
                ));
            }
        }
        if crashed.is_some() {
            break;
        }
    }
    bar.finish();
    // A metrics snapshot of every service, then a graceful stop (the learner checkpoints).
    let snapshot = run_dir.join("metrics");
    std::fs::create_dir_all(&snapshot)?;
    for s in &services {
        if let Some(text) = scrape(&s.metrics) {
            std::fs::write(snapshot.join(format!("{}.prom", s.name)), text)?;
        }
    }
    stop_gracefully(&mut services);
    if let Some(why) = crashed {
        anyhow::bail!("a service stopped early: {why}");
    }

    phases.end("online improvement (services up to stopped)");

    // 5. Success rate after online improvement.
    let ckpt = learner_cfg.checkpoint_dir();
    let improved = foresight_policy::load_policy(&ckpt, None)?;
    println!(
        "\n[6/6] evaluating the improved policy ({})",
        ckpt.display()
    );
    let after = evaluate(&improved, "after")?;
    std::fs::write(
        run_dir.join("eval-after.json"),
        serde_json::to_vec_pretty(&after)?,
    )?;
    phases.end("evaluation after");

    let table = comparison(&before, &after);
    let env_line = match &bridge {
        Some((envs, _)) => format!(
            "On the {} (namespace `{}`, through {}), dataset {}",
            remote_label(&envs.names),
            args.namespace,
            args.router.join(","),
            args.dataset.display()
        ),
        None => format!(
            "Embedded suite v{}, dataset {} suite {}",
            foresight_sim::SUITE_VERSION,
            args.dataset.display(),
            foresight_sim::dataset::dataset_suite_version(&args.dataset)?
                .map_or("unknown".to_string(), |v| format!("v{v}"))
        ),
    };
    let report = format!(
        "# foresight up\n\n{env_line}; base policy \
         {base_line}; offline phase {} steps{}; learner settings {}; {} evaluation trials per \
         task before and after, K = {}, {} steps of each chunk executed, the same trial seeds \
         before and after.\n\n\
         before (the policy the actors start from):\n\n{}\nafter {} min online with {} actors:\n\n{}\nchange:\n\n{}\n\
         wall time:\n\n{}",
        args.offline_steps,
        if no_base {
            " from scratch"
        } else {
            " fine-tuned from the base (its weights and normalizer)"
        },
        recipe
            .as_ref()
            .map_or("from FORESIGHT_CONFIG".to_string(), |p| format!(
                "`{}` ({})",
                p.display(),
                match &args.recipe {
                    Some(file) => format!("from --recipe {}", file.display()),
                    None => "up's fine-tuning recipe".to_string(),
                }
            )),
        args.eval_trials,
        args.k,
        args.execute_steps,
        markdown(&before),
        args.minutes,
        actor_envs.len(),
        markdown(&after),
        table,
        phases.markdown()
    );
    std::fs::write(run_dir.join("report.md"), &report)?;
    println!("\n{table}");
    println!("{}", phases.markdown());
    println!(
        "run directory: {} (checkpoints, episodes in the replay store, logs, metrics snapshot, report.md)",
        run_dir.display()
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn result(task: &str, sr: f64, score: f64) -> TaskResult {
        TaskResult {
            task: task.into(),
            trials: 50,
            success_rate: sr,
            stage_score: score,
            stage_completion: vec![],
        }
    }

    #[test]
    fn the_fine_tune_recipe_loads_as_the_learner_config_it_was_measured_as() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("learner.toml");
        std::fs::write(&path, FINE_TUNE_RECIPE).unwrap();
        let args = foresight_common::config::ServiceArgs {
            config: Some(path),
            ..Default::default()
        };
        let cfg: foresight_learner::config::LearnerConfig =
            foresight_common::config::load_from(&args, &[]).unwrap();
        let m = &cfg.model;
        assert_eq!(
            m.potential_coupling,
            foresight_policy::PotentialCoupling::Separate
        );
        assert_eq!(m.objective, foresight_policy::Method::FilteredBc);
        assert_eq!(m.min_lr_ratio, 0.1);
        assert_eq!(cfg.fine_tune_learning_rate, 1e-3);
        assert_eq!(
            cfg.online_mixing,
            foresight_learner::config::OnlineMixing::Proportional
        );
    }

    #[test]
    fn a_recipe_file_replaces_the_fine_tune_recipe_and_bad_ones_are_named() {
        assert_eq!(recipe_text(None).unwrap(), FINE_TUNE_RECIPE);
        let dir = std::env::temp_dir().join(format!("up-recipe-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let good = dir.join("good.toml");
        std::fs::write(&good, "[model]\ntau = 0.1\n").unwrap();
        assert_eq!(recipe_text(Some(&good)).unwrap(), "[model]\ntau = 0.1\n");
        let bad = dir.join("bad.toml");
        std::fs::write(&bad, "[model\ntau = ").unwrap();
        let e = format!("{:#}", recipe_text(Some(&bad)).unwrap_err());
        assert!(
            e.contains("bad.toml") && e.contains("not valid TOML"),
            "{e}"
        );
        let e = format!(
            "{:#}",
            recipe_text(Some(&dir.join("none.toml"))).unwrap_err()
        );
        assert!(
            e.contains("none.toml") && e.contains("--print-config"),
            "{e}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn phases_table_lists_each_phase_and_the_total() {
        let mut p = Phases::start();
        p.done = vec![("offline fine-tuning", 120.0), ("evaluation before", 60.4)];
        let t = p.markdown();
        assert!(t.contains("| offline fine-tuning | 120 s |"), "{t}");
        assert!(t.contains("| evaluation before | 60 s |"), "{t}");
        assert!(t.contains("| total | 3.0 min |"), "{t}");
        p.end("next");
        assert_eq!(p.done.len(), 3);
        assert!(p.done[2].1 >= 0.0 && p.done[2].1 < 60.0);
    }

    #[test]
    fn comparison_shows_intervals_and_the_change() {
        let before = [result("a", 0.0, 0.2), result("b", 0.5, 0.6)];
        let after = [result("a", 0.5, 0.5), result("b", 0.5, 0.6)];
        let t = comparison(&before, &after);
        assert!(
            t.contains("| a | 50 / 50 | 0.0% [0.0, 7.1] | 50.0% [36.6, 63.4] | +50.0 pp | 0.200 | 0.500 | +0.300 |"),
            "{t}"
        );
        assert!(
            t.contains("| b | 50 / 50 | 50.0% [36.6, 63.4] | 50.0% [36.6, 63.4] | +0.0 pp |"),
            "{t}"
        );
        // Average: 25 of 100 before, 50 of 100 after.
        assert!(t.contains("| **average** | 100 / 100 | 25.0% ["), "{t}");
        assert!(
            t.contains("SR rose on 1 of 2 tasks; on 1 the intervals do not overlap"),
            "{t}"
        );
    }
}
