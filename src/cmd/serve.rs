//! `foresight serve --checkpoint DIR`: a policy server for a robot stack that owns its control
//! loop (actor/src/serve.rs, docs/serve.md); `--bench N` measures its round trip over real
//! Zenoh on loopback.

use super::set_key;
use foresight_actor::serve::{
    ActReply, PolicyServer, SERVE_SCHEMA_VERSION, ServeConfig, ServeMetrics, policy_key, request,
    serve,
};
use foresight_common::config::{self, ServiceArgs, ZenohConfig};
use foresight_common::metrics::ServiceMetrics;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

#[derive(clap::Args)]
pub struct ServeArgs {
    #[command(flatten)]
    pub service: ServiceArgs,
    /// The checkpoint to serve (e.g. RUN/checkpoints/latest of `foresight train`).
    #[arg(long)]
    pub checkpoint: Option<PathBuf>,
    /// The server's name: it answers on `<namespace>/policy/<name>/*` (default `default`).
    #[arg(long)]
    pub name: Option<String>,
    /// Best-of-K candidates per decision when a request gives no `k` (default 5).
    #[arg(long)]
    pub k: Option<usize>,
    /// Print the effective configuration as TOML and exit.
    #[arg(long)]
    pub print_config: bool,
    /// Measure instead of serving: N `act` requests, one at a time, from a second Zenoh session
    /// over TCP on loopback, then the round-trip and server-side percentiles.
    #[arg(long, value_name = "N")]
    pub bench: Option<usize>,
}

pub fn run(mut args: ServeArgs) -> anyhow::Result<()> {
    set_key(
        &mut args.service,
        "checkpoint",
        args.checkpoint
            .as_deref()
            .map(|p| super::toml_string(&p.display().to_string())),
    );
    set_key(
        &mut args.service,
        "name",
        args.name.as_deref().map(super::toml_string),
    );
    set_key(&mut args.service, "k", args.k.map(|v| v.to_string()));
    let mut cfg: ServeConfig = config::load(&args.service)?;
    if args.print_config {
        print!("{}", config::to_toml(&cfg));
        return Ok(());
    }
    let server = PolicyServer::load(&cfg)?;
    if let Some(n) = args.bench {
        cfg.metrics.listen = String::new();
        return bench(cfg, server, n);
    }
    let base = ServiceMetrics::new("serve");
    let metrics_at = super::serve_metrics(&base, &cfg.metrics.listen)?;
    let session = cfg.zenoh.open()?;
    let c = &server.policy.config;
    let line = format!(
        "foresight serve {}: {} (step {}), tasks {:?}, obs {}, action {}, horizon {}, K {} \
         (max {}); serving on {}/* ({:?} mode); metrics on {metrics_at}",
        cfg.name,
        cfg.checkpoint.display(),
        server.version.step,
        c.tasks,
        c.obs_dim,
        c.action_dim,
        c.horizon,
        cfg.k,
        cfg.max_k,
        policy_key(&cfg.zenoh.namespace, &cfg.name),
        cfg.zenoh.mode
    );
    serve(
        &session,
        &cfg,
        server,
        ServeMetrics::new(&base),
        super::stop_on_signal(),
        &mut || println!("{line}"),
    )?;
    use zenoh::Wait;
    let _ = session.close().wait();
    Ok(())
}

/// The `q`-quantile (nearest rank) of sorted `v`.
fn quantile(v: &[f64], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    let i = ((q * v.len() as f64).ceil() as usize).clamp(1, v.len()) - 1;
    v[i]
}

fn summary(name: &str, mut v: Vec<f64>) -> String {
    v.sort_by(|a, b| a.total_cmp(b));
    let mean = v.iter().sum::<f64>() / v.len().max(1) as f64;
    format!(
        "{name:>22}: p50 {:.2} ms, p90 {:.2} ms, p99 {:.2} ms, mean {mean:.2} ms, max {:.2} ms",
        quantile(&v, 0.5),
        quantile(&v, 0.9),
        quantile(&v, 0.99),
        v.last().copied().unwrap_or(f64::NAN)
    )
}

/// `n` sequential requests over Zenoh on loopback: the server on one peer session listening on
/// a free port, the client on another connected to it over TCP.
fn bench(cfg: ServeConfig, mut server: PolicyServer, n: usize) -> anyhow::Result<()> {
    anyhow::ensure!(n >= 1, "--bench needs at least 1 request");
    let c = server.policy.config.clone();
    let task = c.tasks[0].clone();
    // A fixed observation inside the normalizer's range: the stats' means.
    let obs: Vec<f64> = server
        .policy
        .normalizer
        .obs
        .mean
        .iter()
        .map(|&v| v as f64)
        .collect();
    let body = |i: usize| {
        serde_json::to_vec(&serde_json::json!({
            "schema_version": SERVE_SCHEMA_VERSION,
            "task": task,
            "observation": obs,
            "k": cfg.k,
            "request_id": i.to_string(),
        }))
        .expect("JSON")
    };
    // In process first: the decision alone, without the network.
    let base = ServiceMetrics::new("serve");
    let metrics = ServeMetrics::new(&base);
    let mut local = Vec::with_capacity(n);
    for i in 0..n.min(200) + 10 {
        let t = Instant::now();
        let reply = server.handle("act", &body(i), &metrics);
        if i >= 10 {
            local.push(t.elapsed().as_secs_f64() * 1e3);
        }
        anyhow::ensure!(
            serde_json::from_slice::<ActReply>(&reply).is_ok(),
            "in-process request failed: {}",
            String::from_utf8_lossy(&reply)
        );
    }

    let port = std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let ns = format!("bench{}", std::process::id());
    let mut server_z = ZenohConfig::peer(&[&endpoint], &[]);
    server_z.namespace = ns.clone();
    let mut client_z = ZenohConfig::peer(&[], &[&endpoint]);
    client_z.namespace = ns.clone();
    let server_session = server_z.open()?;
    let client = client_z.open()?;
    let stop = Arc::new(AtomicBool::new(false));
    let (ready_tx, ready_rx) = std::sync::mpsc::channel();
    let name = cfg.name.clone();
    let worker = {
        let mut cfg = cfg.clone();
        cfg.zenoh.namespace = ns.clone();
        let (stop, session) = (stop.clone(), server_session);
        std::thread::spawn(move || {
            serve(&session, &cfg, server, metrics, stop, &mut || {
                let _ = ready_tx.send(());
            })
        })
    };
    ready_rx
        .recv_timeout(Duration::from_secs(30))
        .map_err(|_| anyhow::anyhow!("the bench server did not start"))?;
    let timeout = Duration::from_secs(30);
    // Warm-up: routing settles and the first decisions allocate.
    for i in 0..20 {
        request(&client, &ns, &name, "act", body(i), timeout)?;
    }
    let (mut rtt, mut on_server) = (Vec::with_capacity(n), Vec::with_capacity(n));
    let t_all = Instant::now();
    for i in 0..n {
        let t = Instant::now();
        let bytes = request(&client, &ns, &name, "act", body(i), timeout)?;
        rtt.push(t.elapsed().as_secs_f64() * 1e3);
        let reply: ActReply = serde_json::from_slice(&bytes).map_err(|e| {
            anyhow::anyhow!(
                "bad reply ({e}): {}",
                String::from_utf8_lossy(&bytes)
                    .chars()
                    .take(300)
                    .collect::<String>()
            )
        })?;
        on_server.push(reply.server_ms);
    }
    let total = t_all.elapsed().as_secs_f64();
    stop.store(true, Ordering::Relaxed);
    worker
        .join()
        .map_err(|_| anyhow::anyhow!("the bench server panicked"))??;
    println!(
        "serve bench: {} ({}), task {task}, obs {}, action {}, horizon {}, K {}, NFE {}, {} \
         requests one at a time over Zenoh TCP on loopback, {} cores",
        cfg.checkpoint.display(),
        c.shape_signature(),
        c.obs_dim,
        c.action_dim,
        c.horizon,
        cfg.k,
        c.nfe,
        n,
        std::thread::available_parallelism().map_or(1, |p| p.get())
    );
    println!("{}", summary("round trip", rtt));
    println!("{}", summary("on the server", on_server));
    println!("{}", summary("in process (no zenoh)", local));
    println!("{:>22}: {:.1} requests/s", "throughput", n as f64 / total);
    Ok(())
}
