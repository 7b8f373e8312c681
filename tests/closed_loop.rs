//! The closed loop as separate OS processes over real Zenoh on loopback: router, labeler,
//! learner and two actors running the real policy in the embedded simulator.
//!
//! Phase 1: the learner ingests episodes from both actors and at least 3 weight versions reach
//! both. Phase 2: the labeler and then the learner are SIGKILLed mid-run and restarted; the
//! learner resumes from its checkpoint at the checkpoint's step with the replay it had. Phase 3:
//! the actors stop; every episode they finished is in the replay store exactly once.
//!
//! The same services also run as Zenoh peers in a full mesh with no router (`foresight up`'s
//! topology): episodes reach the learner and weight versions reach the actor.

mod support;

use std::process::Command;
use std::time::Duration;
use support::*;

struct Cluster {
    endpoint: String,
    ns: String,
    dir: TempDir,
    /// Peers instead of router clients: the endpoints of the services started so far, each of
    /// which a new service connects to (a full mesh).
    mesh: Option<std::cell::RefCell<Vec<String>>>,
}

impl Cluster {
    fn common(&self, v: &mut Vec<String>) {
        match &self.mesh {
            None => v.extend(["--router".into(), self.endpoint.clone()]),
            Some(mesh) => {
                let mut earlier = mesh.borrow_mut();
                let own = format!("tcp/127.0.0.1:{}", free_port());
                v.extend(["--listen".into(), own.clone()]);
                if !earlier.is_empty() {
                    v.extend(["--peer".into(), earlier.join(",")]);
                }
                earlier.push(own);
            }
        }
        v.extend([
            "--namespace".into(),
            self.ns.clone(),
            "--metrics".into(),
            "127.0.0.1:0".into(),
        ]);
    }

    fn start(&self, name: &str, role: &str, extra: &[String]) -> Proc {
        let mut v = vec![role.to_string()];
        self.common(&mut v);
        v.extend(extra.iter().cloned());
        let args: Vec<&str> = v.iter().map(String::as_str).collect();
        Proc::foresight(name, &args)
    }

    fn labeler(&self) -> Proc {
        self.start(
            "labeler",
            "labeler",
            &[
                "--hold-dir".into(),
                self.dir.path().join("hold").display().to_string(),
            ],
        )
    }

    fn learner(&self) -> Proc {
        let d = self.dir.path();
        let mut extra: Vec<String> = vec![
            "--dataset-dir".into(),
            d.join("dataset").display().to_string(),
            "--run-dir".into(),
            d.join("learner").display().to_string(),
            "--offline-steps".into(),
            "10".into(),
        ];
        extra.extend(tiny_learner_sets());
        self.start("learner", "learner", &extra)
    }

    fn actor(&self, i: usize) -> Proc {
        let mut extra: Vec<String> = vec![
            "--instance".into(),
            format!("a{i}"),
            "--k".into(),
            "2".into(),
            "--spool-dir".into(),
            self.dir
                .path()
                .join(format!("spool{i}"))
                .display()
                .to_string(),
        ];
        extra.extend(["--set".into(), "tasks=[\"set_paper_roll\"]".into()]);
        self.start(&format!("actor{i}"), "actor", &extra)
    }
}

#[test]
fn peers_without_a_router_close_the_loop() {
    let dir = TempDir::new("mesh");
    small_dataset(&dir.path().join("dataset"), 2);
    let c = Cluster {
        endpoint: String::new(),
        ns: namespace("mesh"),
        dir,
        mesh: Some(Default::default()),
    };
    let labeler = c.labeler();
    labeler.metrics_addr();
    let learner = c.learner();
    learner.metrics_addr();
    let actor = c.actor(0);
    let m = actor.metrics_addr();
    let long = Duration::from_secs(240);
    let first = wait_for(long, || {
        let v = metric(m, "foresight_actor_weights_version");
        (v >= 1.0).then_some(v)
    })
    .expect("the actor receives weights from the learner peer");
    wait_for(long, || {
        (metric(m, "foresight_spool_acked_total") >= 1.0).then_some(())
    })
    .expect("the learner peer stores and acks the actor's episodes, labeled by the labeler peer");
    wait_for(long, || {
        (metric(m, "foresight_actor_weights_version") >= first + 2.0).then_some(())
    })
    .expect("at least 3 weight versions reach the actor");
}

#[test]
fn closed_loop_ingests_from_both_actors_survives_kills_and_loses_nothing() {
    let dir = TempDir::new("loop");
    small_dataset(&dir.path().join("dataset"), 2);
    let c = Cluster {
        endpoint: format!("tcp/127.0.0.1:{}", free_port()),
        ns: namespace("loop"),
        dir,
        mesh: None,
    };
    let router = Proc::foresight(
        "router",
        &[
            "router",
            "--listen",
            &c.endpoint,
            "--metrics",
            "127.0.0.1:0",
            "--namespace",
            &c.ns,
        ],
    );
    router.metrics_addr();
    let mut labeler = c.labeler();
    labeler.metrics_addr();
    let mut learner = c.learner();
    let mut learner_m = learner.metrics_addr();
    let a0 = c.actor(0);
    let a1 = c.actor(1);
    let (m0, m1) = (a0.metrics_addr(), a1.metrics_addr());

    // Phase 1: episodes from both actors are stored and acked; >= 3 versions reach both.
    let long = Duration::from_secs(240);
    let first_version = wait_for(long, || {
        let v = metric(m0, "foresight_actor_weights_version")
            .min(metric(m1, "foresight_actor_weights_version"));
        (v >= 1.0).then_some(v)
    })
    .expect("both actors receive weights");
    wait_for(long, || {
        (metric(m0, "foresight_spool_acked_total") >= 1.0
            && metric(m1, "foresight_spool_acked_total") >= 1.0)
            .then_some(())
    })
    .expect("the learner stores and acks episodes from both actors");
    wait_for(long, || {
        let v = metric(m0, "foresight_actor_weights_version")
            .min(metric(m1, "foresight_actor_weights_version"));
        (v >= first_version + 2.0).then_some(())
    })
    .expect("at least 3 weight versions reach both actors");

    // Phase 2: SIGKILL the labeler mid-run, restart it; then the learner.
    labeler.kill();
    std::thread::sleep(Duration::from_secs(2));
    let labeler = c.labeler();
    labeler.metrics_addr();
    let stored_before = metric(learner_m, "foresight_replay_episodes");
    wait_for(long, || {
        (metric(learner_m, "foresight_replay_episodes") > stored_before).then_some(())
    })
    .expect("episodes keep arriving after the labeler restart");
    let run_dir = c.dir.path().join("learner");
    // Kill right after a checkpoint lands, so the kill is mid-run and the resume point known.
    let ckpt = wait_for(long, || {
        let s = checkpoint_step(&run_dir);
        (s >= 20).then_some(s)
    })
    .unwrap();
    let replay_before = metric(learner_m, "foresight_replay_episodes");
    learner.kill();
    let ckpt_at_kill = checkpoint_step(&run_dir);
    assert!(ckpt_at_kill >= ckpt);
    learner = c.learner();
    learner_m = learner.metrics_addr();
    // The step it restored, set once before its first training step (train_step - steps_total
    // is no measure of it: two metrics are never read atomically while the learner trains, so
    // a scrape between them sees a few more steps in one than the other).
    let (start, step, taken) = wait_for(long, || {
        let step = metric(learner_m, "foresight_learner_train_step");
        let taken = metric(learner_m, "foresight_learner_train_steps_total");
        let start = metric(learner_m, "foresight_learner_start_step");
        (step > 0.0 && taken > 0.0).then_some((start, step, taken))
    })
    .expect("the restarted learner trains");
    assert_eq!(
        start as u64, ckpt_at_kill,
        "the learner must resume at its checkpoint's step"
    );
    // Training goes on from there: past it, and (the total read after the step) never more
    // steps ahead of it than this process took.
    assert!(
        step > start && step - taken <= start,
        "train_step {step} after {taken} steps of this process, resumed at {start}"
    );
    let replay_after = wait_for(long, || {
        let r = metric(learner_m, "foresight_replay_episodes");
        (r >= 0.0).then_some(r)
    })
    .unwrap();
    assert!(
        replay_after >= replay_before,
        "replay shrank across the restart: {replay_before} -> {replay_after}"
    );

    // Phase 3: stop the actors once more episodes went through, then account for every one.
    let more = replay_after + 2.0;
    wait_for(long, || {
        (metric(learner_m, "foresight_replay_episodes") >= more).then_some(())
    })
    .expect("ingest resumes");
    let mut finished = Vec::new();
    for a in [a0, a1] {
        let mut a = a;
        let _ = Command::new("kill")
            .arg("-TERM")
            .arg(a.child.id().to_string())
            .status();
        // "foresight actor <id>: stopped after <n> finished episodes"
        let line = a.wait_line("finished episodes", Duration::from_secs(60));
        let n: usize = line
            .split("stopped after ")
            .nth(1)
            .and_then(|r| r.split(' ').next())
            .and_then(|n| n.parse().ok())
            .unwrap_or_else(|| panic!("bad stop line: {line}"));
        finished.push(n);
        wait_for(Duration::from_secs(60), || {
            a.child.try_wait().ok().flatten()
        })
        .expect("actor stops on SIGTERM");
    }
    // Let the last acks land, then stop the learner cleanly (it releases the replay lock).
    std::thread::sleep(Duration::from_secs(3));
    let _ = Command::new("kill")
        .arg("-TERM")
        .arg(learner.child.id().to_string())
        .status();
    wait_for(Duration::from_secs(60), || {
        learner.child.try_wait().ok().flatten()
    })
    .expect("learner stops on SIGTERM");

    let (store, _) = foresight_learner::ReplayStore::open(&run_dir.join("replay"), None).unwrap();
    let stored: Vec<String> = (0..store.len())
        .map(|i| store.id_at(i).unwrap().to_string())
        .collect();
    let mut unique = stored.clone();
    unique.sort();
    unique.dedup();
    assert_eq!(unique.len(), stored.len(), "an episode was stored twice");
    let actor_of: Vec<String> = (0..store.len())
        .map(|i| store.get(i).unwrap().actor_id)
        .collect();
    for (i, &finished) in finished.iter().enumerate() {
        let actor = format!("a{i}");
        let spool = foresight_actor::Spool::open(
            &c.dir.path().join(format!("spool{i}")),
            &actor,
            foresight_actor::Backoff::default(),
            None,
        )
        .unwrap();
        let spooled = spool.pending_ids();
        // Ids are random (uuid v4): every episode the actor says it finished must be stored
        // or, not yet acked, still spooled, and none twice.
        let of_actor: Vec<&String> = stored
            .iter()
            .zip(&actor_of)
            .filter(|(_, a)| **a == actor)
            .map(|(id, _)| id)
            .collect();
        assert!(!of_actor.is_empty(), "nothing of {actor} was stored");
        let mut all: Vec<&String> = of_actor.iter().copied().chain(&spooled).collect();
        all.sort();
        all.dedup();
        assert_eq!(
            all.len(),
            finished,
            "{actor}: finished {} episodes, stored or spooled {} (stored {of_actor:?}, spooled \
             {spooled:?})",
            finished,
            all.len()
        );
        assert!(
            all.iter().all(|id| uuid::Uuid::parse_str(id).is_ok()),
            "episode ids are uuids: {all:?}"
        );
    }
}
