//! A disk that can't take more writes (issue 13), for real, on the actor's spool and on the
//! learner's replay store, each a real `foresight` process in a cluster on loopback (router,
//! labeler, learner, actor in the embedded simulator).
//!
//! How the full disk is made: a file size limit, `RLIMIT_FSIZE`, on the service's process
//! (set in the child before exec, raised later from the test with `prlimit(2)`). Writes past
//! it fail with EFBIG, which the services handle exactly as ENOSPC (both are I/O errors of a
//! write; `foresight` ignores SIGXFSZ so the limit is an error and not a kill). Why this and
//! not a real full filesystem: a tiny tmpfs or loop mount needs root and would be shared by
//! the whole machine, and a read-only directory does not stop root (these tests may run as
//! root) nor an append to a log that is already open. The limit stops exactly the process
//! under test, for every file it writes, and is lifted without restarting it, which is what
//! "space returns" has to look like.
//!
//! What must hold: neither service exits or acks what it could not store; each counts the
//! error in a metric; the actor keeps its finished episode in memory and pauses rollouts while
//! its sender goes on; the learner keeps training and serving; both recover by themselves
//! when writes work again, and every acked episode is in the replay store.

mod support;

use std::os::unix::process::CommandExt;
use std::process::Command;
use std::time::Duration;
use support::*;

/// `cmd` with its soft file size limit at `bytes` (the hard limit stays unlimited, so the
/// test can raise it again).
fn with_file_size_limit(cmd: &mut Command, bytes: u64) {
    // SAFETY: only async-signal-safe calls between fork and exec.
    unsafe {
        cmd.pre_exec(move || {
            let r = libc::rlimit {
                rlim_cur: bytes,
                rlim_max: libc::RLIM_INFINITY,
            };
            if libc::setrlimit(libc::RLIMIT_FSIZE, &r) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            Ok(())
        });
    }
}

/// Sets the soft file size limit of the running process `pid`.
fn set_file_size_limit(pid: u32, bytes: u64) {
    let r = libc::rlimit {
        rlim_cur: bytes,
        rlim_max: libc::RLIM_INFINITY,
    };
    // SAFETY: plain syscall on valid pointers.
    let rc = unsafe {
        libc::prlimit(
            pid as libc::pid_t,
            libc::RLIMIT_FSIZE,
            &r,
            std::ptr::null_mut(),
        )
    };
    assert_eq!(rc, 0, "prlimit: {}", std::io::Error::last_os_error());
}

/// `foresight ROLE` on the test's router and namespace, then `extra`.
fn command(role: &str, endpoint: &str, ns: &str, extra: &[String]) -> Command {
    let mut v = service_args(role, endpoint, ns);
    v.extend(extra.iter().cloned());
    let args: Vec<&str> = v.iter().map(String::as_str).collect();
    Proc::foresight_command(&args)
}

#[test]
fn a_full_disk_degrades_the_actor_and_the_learner_and_both_recover() {
    let dir = TempDir::new("full-disk");
    let d = dir.path();
    small_dataset(&d.join("dataset"), 1);
    let ns = namespace("fulldisk");
    let (_router, endpoint) = Proc::router(&ns);
    let labeler = Proc::spawn(
        "labeler",
        command(
            "labeler",
            &endpoint,
            &ns,
            &["--hold-dir".into(), d.join("hold").display().to_string()],
        ),
    );
    labeler.metrics_addr();
    let mut learner_extra: Vec<String> = vec![
        "--dataset-dir".into(),
        d.join("dataset").display().to_string(),
        "--run-dir".into(),
        d.join("learner").display().to_string(),
        "--offline-steps".into(),
        "10".into(),
    ];
    learner_extra.extend(tiny_learner_sets());
    let mut learner = Proc::spawn(
        "learner",
        command("learner", &endpoint, &ns, &learner_extra),
    );
    let lm = learner.metrics_addr();

    // The actor starts on a "full disk": no spool file (each episode is KBs) fits in 1 KB.
    let mut actor_cmd = command(
        "actor",
        &endpoint,
        &ns,
        &[
            "--instance".into(),
            "a0".into(),
            "--k".into(),
            "2".into(),
            "--spool-dir".into(),
            d.join("spool").display().to_string(),
            "--set".into(),
            "tasks=[\"set_paper_roll\"]".into(),
        ],
    );
    with_file_size_limit(&mut actor_cmd, 1024);
    let mut actor = Proc::spawn("actor", actor_cmd);
    let am = actor.metrics_addr();
    let long = Duration::from_secs(300);
    wait_for(long, || {
        (metric(am, "foresight_spool_write_errors_total") >= 2.0).then_some(())
    })
    .expect("the actor's spool writes fail and are counted");
    assert!(actor.alive(), "the actor does not exit on a full disk");
    assert_eq!(metric(am, "foresight_spool_write_failing"), 1.0);
    assert_eq!(metric(am, "foresight_spool_depth"), 0.0);
    assert_eq!(
        metric(am, "foresight_spool_acked_total"),
        0.0,
        "nothing acked"
    );
    assert_eq!(
        std::fs::read_dir(d.join("spool")).unwrap().count(),
        0,
        "no partial spool file left behind"
    );

    // Space returns: the episode kept in memory is spooled, sent, stored and acked.
    set_file_size_limit(actor.child.id(), libc::RLIM_INFINITY);
    wait_for(long, || {
        (metric(am, "foresight_spool_acked_total") >= 2.0).then_some(())
    })
    .expect("the actor recovers: episodes spooled and acked");
    assert_eq!(metric(am, "foresight_spool_write_failing"), 0.0);

    // Now the learner's disk fills: no record fits in what is left of the replay log.
    let bytes = metric(lm, "foresight_replay_bytes");
    assert!(bytes > 12.0);
    set_file_size_limit(learner.child.id(), bytes as u64 + 100);
    wait_for(long, || {
        (metric(lm, "foresight_learner_store_errors_total") >= 1.0).then_some(())
    })
    .expect("the learner's appends fail and are counted");
    std::thread::sleep(Duration::from_secs(1));
    let acked = metric(am, "foresight_spool_acked_total");
    let stored = metric(lm, "foresight_replay_episodes");
    let step = metric(lm, "foresight_learner_train_step");
    std::thread::sleep(Duration::from_secs(4));
    assert!(learner.alive() && actor.alive());
    assert_eq!(
        metric(am, "foresight_spool_acked_total"),
        acked,
        "nothing is acked while the learner can't store"
    );
    assert_eq!(metric(lm, "foresight_replay_episodes"), stored);
    assert!(
        metric(lm, "foresight_learner_train_step") > step,
        "the learner keeps training"
    );
    assert!(
        metric(am, "foresight_spool_depth") >= 1.0,
        "the spool keeps them"
    );
    assert!(stored >= acked, "every acked episode is stored");

    // Space returns on the learner: the spool's episodes go in and are acked.
    set_file_size_limit(learner.child.id(), libc::RLIM_INFINITY);
    wait_for(long, || {
        (metric(am, "foresight_spool_acked_total") > acked).then_some(())
    })
    .expect("the learner recovers: the spooled episodes are stored and acked");
    let errors = metric(lm, "foresight_learner_store_errors_total");
    std::thread::sleep(Duration::from_secs(2));
    assert_eq!(
        metric(lm, "foresight_learner_store_errors_total"),
        errors,
        "appends work again"
    );
    let acked = metric(am, "foresight_spool_acked_total");
    assert!(metric(lm, "foresight_replay_episodes") >= acked);
    assert!(learner.alive() && actor.alive());
}
