//! Helpers for the process-level tests: temp dirs, free ports, child processes that are killed
//! when the test ends, reading their announced metrics address.

#![allow(dead_code)]

use std::io::{BufRead, BufReader};
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, channel};
use std::time::{Duration, Instant};

use foresight_common::episode::{
    EPISODE_SCHEMA_VERSION, Episode, EpisodeSource, EpisodeStep, StageEvent, StageEventKind,
};
use foresight_common::signing::{Signer, Verifier};

/// The learner's signing key in tests (fixed, so that child processes agree on it).
pub fn learner_key() -> Signer {
    Signer::from_seed([0x4c; 32])
}

/// The labeler's signing key in tests: the key `foresight_learner`'s labeled fixtures are
/// signed with.
pub fn labeler_key() -> Signer {
    foresight_learner::replay::tests_support::labeler_key()
}

/// The learner's public key, as actors pin it.
pub fn learner_verifier() -> Verifier {
    Verifier::of(&learner_key())
}

/// A directory with `learner.key/.pub` and `labeler.key/.pub` of [`learner_key`] and
/// [`labeler_key`], written once per test process.
pub fn key_dir() -> &'static Path {
    static DIR: std::sync::OnceLock<PathBuf> = std::sync::OnceLock::new();
    DIR.get_or_init(|| {
        let dir = std::env::temp_dir().join(format!("foresight-test-keys-{}", std::process::id()));
        learner_key().save(&dir, "learner", true).unwrap();
        labeler_key().save(&dir, "labeler", true).unwrap();
        dir
    })
}

/// What an in-process learner ingest checks, with the test keys, quarantining into `dir`.
pub fn ingest_guard(
    dir: &Path,
    keys: &foresight_common::protocol::Keys,
    base: &foresight_common::metrics::ServiceMetrics,
) -> foresight_learner::ingest::IngestGuard {
    foresight_learner::ingest::IngestGuard {
        labeler: Verifier::of(&labeler_key()),
        signer: std::sync::Arc::new(learner_key()),
        limits: Default::default(),
        shape: None,
        quarantine: std::sync::Arc::new(
            foresight_common::quarantine::Quarantine::open(dir, 64 << 20, base).unwrap(),
        ),
        keys: keys.clone(),
    }
}

/// An in-process learner ingest on `session`: a replay store in `replay` (with its metrics),
/// quarantining into `quarantine` (returned too), acking with the test learner key. Keep the
/// returned [`foresight_learner::Ingest`] alive while it should run.
pub fn learner_ingest(
    session: &zenoh::Session,
    keys: &foresight_common::protocol::Keys,
    replay: &Path,
    quarantine: &Path,
    base: &foresight_common::metrics::ServiceMetrics,
) -> (
    std::sync::Arc<std::sync::Mutex<foresight_learner::ReplayStore>>,
    foresight_learner::Ingest,
    std::sync::Arc<foresight_common::quarantine::Quarantine>,
) {
    let metrics = foresight_learner::ReplayMetrics::new(base);
    let (store, _) = foresight_learner::ReplayStore::open(replay, Some(metrics)).unwrap();
    let store = std::sync::Arc::new(std::sync::Mutex::new(store));
    let guard = ingest_guard(quarantine, keys, base);
    let kept_aside = guard.quarantine.clone();
    let ingest = foresight_learner::Ingest::start(
        session,
        keys,
        store.clone(),
        "learner",
        foresight_learner::IngestMetrics::new(base),
        guard,
    )
    .unwrap();
    (store, ingest, kept_aside)
}

/// The variables that point every service at the [`key_dir`] keys.
pub fn key_env() -> Vec<(&'static str, String)> {
    let d = key_dir();
    let f = |name: &str| d.join(name).display().to_string();
    vec![
        ("FORESIGHT_LEARNER__SIGNING_KEY", f("learner.key")),
        ("FORESIGHT_LEARNER__LABELER_PUBLIC_KEY", f("labeler.pub")),
        ("FORESIGHT_LABELER__SIGNING_KEY", f("labeler.key")),
        ("FORESIGHT_ACTOR__LEARNER_PUBLIC_KEY", f("learner.pub")),
    ]
}

/// A directory removed when dropped.
pub struct TempDir(pub PathBuf);

impl TempDir {
    pub fn new(tag: &str) -> Self {
        static N: AtomicU64 = AtomicU64::new(0);
        let p = std::env::temp_dir().join(format!(
            "foresight-{tag}-{}-{}-{}",
            std::process::id(),
            N.fetch_add(1, Ordering::Relaxed),
            foresight_common::protocol::unix_ms()
        ));
        std::fs::create_dir_all(&p).unwrap();
        TempDir(p)
    }
    pub fn path(&self) -> &Path {
        &self.0
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// A free TCP port on loopback (bound, then released).
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// A unique namespace per test, so even a misrouted message can't cross tests.
pub fn namespace(tag: &str) -> String {
    format!("t{}{}", std::process::id(), tag)
}

/// A child process, SIGKILLed when dropped; its stdout lines arrive on `lines`.
pub struct Proc {
    pub child: Child,
    pub lines: Receiver<String>,
    pub name: String,
}

impl Proc {
    pub fn spawn(name: &str, mut cmd: Command) -> Proc {
        cmd.stdout(Stdio::piped()).stderr(Stdio::inherit());
        let mut child = cmd
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start {name}: {e}"));
        let out = child.stdout.take().unwrap();
        let (tx, rx) = channel();
        let tag = name.to_string();
        std::thread::spawn(move || {
            for line in BufReader::new(out).lines() {
                let Ok(line) = line else { break };
                eprintln!("[{tag}] {line}");
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        Proc {
            child,
            lines: rx,
            name: name.to_string(),
        }
    }

    /// The foresight binary with `args`, its keys from [`key_env`].
    pub fn foresight(name: &str, args: &[&str]) -> Proc {
        Proc::spawn(name, Proc::foresight_command(args))
    }

    /// `foresight labeler` on `endpoint` in namespace `ns`, holding in `hold`, with `extra`
    /// arguments, its metrics on a free port.
    pub fn labeler(endpoint: &str, ns: &str, hold: &Path, extra: &[&str]) -> Proc {
        Proc::spawn("labeler", Proc::labeler_command(endpoint, ns, hold, extra))
    }

    /// The command [`Proc::labeler`] runs, to add to it.
    pub fn labeler_command(endpoint: &str, ns: &str, hold: &Path, extra: &[&str]) -> Command {
        let hold = hold.to_str().expect("a UTF-8 hold path");
        let mut args = vec![
            "labeler",
            "--router",
            endpoint,
            "--metrics",
            "127.0.0.1:0",
            "--namespace",
            ns,
            "--hold-dir",
            hold,
        ];
        args.extend_from_slice(extra);
        Proc::foresight_command(&args)
    }

    /// The command [`Proc::foresight`] runs, to add to it.
    pub fn foresight_command(args: &[&str]) -> Command {
        let mut cmd = Command::new(env!("CARGO_BIN_EXE_foresight"));
        cmd.args(args).env("RUST_LOG", "warn");
        for (k, _) in std::env::vars() {
            if k.starts_with("FORESIGHT_") {
                cmd.env_remove(k);
            }
        }
        for (k, v) in key_env() {
            cmd.env(k, v);
        }
        cmd
    }

    /// A `foresight router` on a free loopback port in namespace `ns`, up and serving; returns
    /// it with its endpoint.
    pub fn router(ns: &str) -> (Proc, String) {
        Proc::router_with(None, ns, &[])
    }

    /// A router as [`Proc::router`], over `tls/` with the router's certificate from `certs`
    /// (made by `foresight certs init`) when given, plain `tcp/` otherwise; access control off,
    /// so only the transport differs.
    pub fn router_over(certs: Option<&Path>, ns: &str) -> (Proc, String) {
        Proc::router_with(certs, ns, &[])
    }

    /// [`Proc::router_over`] with these extra environment variables (say, the access control).
    pub fn router_with(certs: Option<&Path>, ns: &str, env: &[(&str, &str)]) -> (Proc, String) {
        let (router, endpoint, _) = Proc::router_metered(certs, ns, env);
        (router, endpoint)
    }

    /// [`Proc::router_with`], and the address of its metrics.
    pub fn router_metered(
        certs: Option<&Path>,
        ns: &str,
        env: &[(&str, &str)],
    ) -> (Proc, String, SocketAddr) {
        let scheme = if certs.is_some() { "tls" } else { "tcp" };
        let endpoint = format!("{scheme}/127.0.0.1:{}", free_port());
        let mut cmd = Proc::foresight_command(&[
            "router",
            "--listen",
            &endpoint,
            "--metrics",
            "127.0.0.1:0",
            "--namespace",
            ns,
        ]);
        tls_env(&mut cmd, certs, "router");
        cmd.envs(env.iter().copied());
        let router = Proc::spawn("router", cmd);
        let metrics = router.metrics_addr();
        (router, endpoint, metrics)
    }

    /// Waits for a stdout line containing `needle`; returns it.
    pub fn wait_line(&self, needle: &str, timeout: Duration) -> String {
        let end = Instant::now() + timeout;
        loop {
            let left = end.saturating_duration_since(Instant::now());
            match self.lines.recv_timeout(left) {
                Ok(l) if l.contains(needle) => return l,
                Ok(_) => {}
                Err(RecvTimeoutError::Timeout) => {
                    panic!("{}: no line with `{needle}` within {timeout:?}", self.name)
                }
                Err(RecvTimeoutError::Disconnected) => {
                    panic!("{}: exited before printing `{needle}`", self.name)
                }
            }
        }
    }

    /// Waits for the announced `metrics on http://ADDR/metrics` line.
    pub fn metrics_addr(&self) -> SocketAddr {
        let line = self.wait_line("metrics on http://", Duration::from_secs(60));
        let addr = line
            .split("metrics on http://")
            .nth(1)
            .and_then(|r| r.split('/').next())
            .unwrap_or_else(|| panic!("bad metrics line: {line}"));
        addr.parse().unwrap()
    }

    /// True while the process runs.
    pub fn alive(&mut self) -> bool {
        self.child.try_wait().unwrap().is_none()
    }

    /// SIGKILL and reap.
    pub fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        self.kill();
    }
}

/// Polls `f` every 50 ms until it returns `Some` or `timeout` passes.
pub fn wait_for<T>(timeout: Duration, mut f: impl FnMut() -> Option<T>) -> Option<T> {
    let end = Instant::now() + timeout;
    loop {
        if let Some(v) = f() {
            return Some(v);
        }
        if Instant::now() >= end {
            return None;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// A simulated-looking episode: `steps` steps, 2 stages, stage 0 completed at step 2.
pub fn sim_episode(id: &str, actor: &str, steps: usize, with_events: bool) -> Episode {
    Episode {
        schema_version: EPISODE_SCHEMA_VERSION,
        id: id.into(),
        task: "cube_stack".into(),
        instruction: "stack the red cube on the blue cube".into(),
        seed: 11,
        source: EpisodeSource::Policy {
            actor_id: actor.into(),
            policy_version: 0,
            k: 5,
        },
        control_hz: 10.0,
        num_stages: 2,
        steps: (0..steps)
            .map(|i| EpisodeStep {
                obs: vec![i as f32 * 0.01; 12],
                action: vec![0.1; 4],
                privileged: vec![0.0; 6],
            })
            .collect(),
        stage_events: if with_events {
            vec![
                StageEvent {
                    step: 0,
                    stage: 0,
                    kind: StageEventKind::Entered,
                },
                StageEvent {
                    step: 2,
                    stage: 0,
                    kind: StageEventKind::Completed,
                },
            ]
        } else {
            vec![]
        },
        decisions: vec![],
        labels: None,
    }
}

/// Runs the test binary itself as a child, executing only the ignored test `name` with `env`.
pub fn self_child(name: &str, test: &str, env: &[(&str, String)]) -> Proc {
    let mut cmd = Command::new(std::env::current_exe().unwrap());
    cmd.args([
        "--exact",
        test,
        "--ignored",
        "--nocapture",
        "--test-threads=1",
    ]);
    for (k, v) in env {
        cmd.env(k, v);
    }
    Proc::spawn(name, cmd)
}

/// A Python interpreter that can `import {modules}` (e.g. `"zenoh"` or `"zenoh, gymnasium"`):
/// `FORESIGHT_PYTHON` first (`.ci/run` sets it to its venv), then `python3`.
pub fn python_with(modules: &str) -> Option<String> {
    std::env::var("FORESIGHT_PYTHON")
        .into_iter()
        .chain(["python3".to_string()])
        .find(|p| {
            Command::new(p)
                .args(["-c", &format!("import {modules}")])
                .status()
                .is_ok_and(|s| s.success())
        })
}

/// A Python that imports `modules` ([`python_with`]); `None` after saying that `what` is
/// skipped, unless the variable `require` is set (CI sets it): then its absence fails the test.
pub fn python_for(modules: &str, require: &str, what: &str) -> Option<String> {
    let found = python_with(modules);
    if found.is_none() {
        eprintln!("SKIPPED {what}: no Python with {modules} (set FORESIGHT_PYTHON)");
        assert!(
            std::env::var(require).is_err(),
            "CI requires {what} to run ({require} is set)"
        );
    }
    found
}

/// Runs `examples/python/<script>` with `args` under `python`, asserts that it exits 0, and
/// returns its stdout and stderr.
pub fn run_python_example(python: &str, script: &str, args: &[&std::ffi::OsStr]) -> String {
    let out = Command::new(python)
        .arg(
            Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("examples/python")
                .join(script),
        )
        .args(args)
        .output()
        .unwrap();
    let text = output_text(&out);
    assert!(out.status.success(), "{script}: {text}");
    text
}

/// The value of the unlabeled metric `name` on the service at `addr`, -1 when it cannot be read.
pub fn metric(addr: SocketAddr, name: &str) -> f64 {
    foresight_common::metrics::scrape(addr)
        .ok()
        .and_then(|t| foresight_common::metrics::sample_value(&t, name, &[]))
        .unwrap_or(-1.0)
}

/// The training step of the checkpoint a run directory's `checkpoints/latest` points to.
pub fn checkpoint_step(run_dir: &Path) -> u64 {
    let dir = foresight_policy::checkpoint::resolve_checkpoint(&run_dir.join("checkpoints/latest"))
        .expect("a checkpoint");
    let m: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("manifest.json")).unwrap()).unwrap();
    m["step"].as_u64().unwrap()
}

/// `foresight dataset generate` of 3 expert and `autonomous` autonomous set_paper_roll episodes
/// into `out`.
pub fn small_dataset(out: &Path, autonomous: usize) {
    let status = Command::new(env!("CARGO_BIN_EXE_foresight"))
        .args(["dataset", "generate", "--out"])
        .arg(out)
        .args(["--expert", "3", "--autonomous"])
        .arg(autonomous.to_string())
        .args(["--tasks", "set_paper_roll"])
        .status()
        .unwrap();
    assert!(status.success(), "dataset generate into {}", out.display());
}

/// `foresight dataset import` then `foresight train` (20 steps, horizon 4, d_model 32) on the
/// two-task LeRobotDataset fixture tests/fixtures/lerobot-v3-success, as a user does; the
/// checkpoint it wrote.
pub fn trained_on_imported_fixture(dir: &Path) -> PathBuf {
    let data = imported_fixture(dir);
    let run = dir.join("run");
    let args = small_train_args(&data, &run, "20");
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let out = Proc::foresight_command(&args).output().unwrap();
    assert!(out.status.success(), "{args:?}: {}", output_text(&out));
    run.join("checkpoints/latest")
}

/// The `--set` flags of a learner small enough for a test: batch 8, weights every 5 steps, a
/// checkpoint every 10, a 16-wide one-block model with horizon 8 and 2 sampler steps.
pub fn tiny_learner_sets() -> Vec<String> {
    [
        "batch_size=8",
        "publish_every=5",
        "checkpoint_every=10",
        "model.d_model=16",
        "model.depth=1",
        "model.horizon=8",
        "model.nfe=2",
    ]
    .iter()
    .flat_map(|kv| ["--set".to_string(), kv.to_string()])
    .collect()
}

/// `foresight ROLE` on `endpoint` in namespace `ns`, its metrics on a free port.
pub fn service_args(role: &str, endpoint: &str, ns: &str) -> Vec<String> {
    [
        role,
        "--router",
        endpoint,
        "--namespace",
        ns,
        "--metrics",
        "127.0.0.1:0",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect()
}

/// `foresight learner` on `endpoint` in namespace `ns` with its dataset in `d/dataset` and its
/// run in `d/run`, 10 offline steps, the tiny test model ([`tiny_learner_sets`]), then `extra`.
pub fn learner_args(endpoint: &str, ns: &str, d: &std::path::Path, extra: &[&str]) -> Vec<String> {
    let mut v = service_args("learner", endpoint, ns);
    v.extend(
        [
            "--dataset-dir",
            d.join("dataset").to_str().unwrap(),
            "--run-dir",
            d.join("run").to_str().unwrap(),
            "--offline-steps",
            "10",
        ]
        .iter()
        .map(|s| s.to_string()),
    );
    v.extend(tiny_learner_sets());
    v.extend(extra.iter().map(|s| s.to_string()));
    v
}

/// A service command's `FORESIGHT_ZENOH__TLS__*` for `role`'s certificate in `certs`.
pub fn tls_env(cmd: &mut Command, certs: Option<&Path>, role: &str) {
    if let Some(dir) = certs {
        let f = |n: String| dir.join(n).display().to_string();
        cmd.env("FORESIGHT_ZENOH__TLS__CA", f("ca.pem".into()))
            .env("FORESIGHT_ZENOH__TLS__CERT", f(format!("{role}.pem")))
            .env("FORESIGHT_ZENOH__TLS__KEY", f(format!("{role}.key")));
    }
}

/// A client session through `endpoint` in `ns`, with `role`'s certificate from `certs` when
/// given, and its keys.
pub fn client_over(
    endpoint: &str,
    ns: &str,
    certs: Option<&Path>,
    role: &str,
) -> (zenoh::Session, foresight_common::protocol::Keys) {
    let mut z = foresight_common::config::ZenohConfig::client(&[endpoint]);
    z.namespace = ns.to_string();
    if let Some(dir) = certs {
        with_certificate(&mut z, dir, role);
    }
    (z.open().unwrap(), z.keys().unwrap())
}

/// `role`'s certificate from `certs` (and the CA) in `z`'s TLS settings.
pub fn with_certificate(z: &mut foresight_common::config::ZenohConfig, certs: &Path, role: &str) {
    z.tls.ca = Some(certs.join("ca.pem"));
    z.tls.cert = Some(certs.join(format!("{role}.pem")));
    z.tls.key = Some(certs.join(format!("{role}.key")));
}

/// `run` for `rounds` rounds in plain TCP (`None`) and TLS (`Some(certs)`), the order
/// alternating so that neither mode always runs on a warmer machine: (tcp, tls) per round.
pub fn tcp_tls_rounds<F>(
    rounds: usize,
    certs: &Path,
    tag: &str,
    run: impl Fn(Option<&Path>, &str) -> F,
) -> Vec<(F, F)> {
    (0..rounds)
        .map(|round| {
            let tcp = |r: &dyn Fn(Option<&Path>, &str) -> F| r(None, &format!("{tag}tcp{round}"));
            let tls =
                |r: &dyn Fn(Option<&Path>, &str) -> F| r(Some(certs), &format!("{tag}tls{round}"));
            if round % 2 == 0 {
                let a = tcp(&run);
                (a, tls(&run))
            } else {
                let b = tls(&run);
                (tcp(&run), b)
            }
        })
        .collect()
}

/// The median of `v` (the upper one of an even count).
pub fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// `foresight train` of a small policy (horizon 4, d_model 32, batch 16) on `data` for `steps`
/// steps into the run directory `run`.
pub fn small_train_args(data: &Path, run: &Path, steps: &str) -> Vec<String> {
    [
        "train",
        "--dataset",
        data.to_str().unwrap(),
        "--out",
        run.to_str().unwrap(),
        "--steps",
        steps,
        "--batch-size",
        "16",
        "--set",
        "model.horizon=4",
        "--set",
        "model.d_model=32",
    ]
    .map(String::from)
    .to_vec()
}

/// `tests/fixtures/lerobot-v3-success` (two tasks, written by lerobot itself) imported by
/// `foresight dataset import` into `dir/imported`, returned.
pub fn imported_fixture(dir: &Path) -> PathBuf {
    let fixture = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/lerobot-v3-success");
    let data = dir.join("imported");
    let out = Proc::foresight_command(&[
        "dataset",
        "import",
        "--from",
        "lerobot",
        fixture.to_str().unwrap(),
        "--out",
        data.to_str().unwrap(),
    ])
    .output()
    .unwrap();
    assert!(
        out.status.success(),
        "dataset import: {}",
        output_text(&out)
    );
    data
}

/// A finished command's stdout, then its stderr, as text.
pub fn output_text(out: &std::process::Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    )
}
