//! A real `foresight learner` process restarted on a run directory whose replay store holds
//! bad episodes (issue 13): a record with NaN observations, one with the wrong observation
//! length, one with an action of 3e38 (all with valid checksums, as an older build or a bug
//! could have stored them), a record whose bytes changed on disk (checksum mismatch in the
//! middle of the log) and a torn tail (a record cut short). The learner starts, logs each with
//! the log file, counts them, moves each out of the log into `replay/quarantine/` (nothing is
//! deleted) and trains past its checkpoint's step on the rest.

mod support;

use foresight_common::Episode;
use foresight_common::metrics::scrape;
use foresight_common::protocol::{LabeledEpisode, SignedMessage};
use foresight_common::signing::Sig;
use foresight_learner::ReplayStore;
use std::time::Duration;
use support::*;

#[test]
fn a_restarted_learner_sets_bad_stored_episodes_aside_and_trains_on() {
    let dir = TempDir::new("bad-replay");
    let d = dir.path();
    small_dataset(&d.join("dataset"), 1);
    let ns = namespace("badreplay");
    let (_router, endpoint) = Proc::router(&ns);

    // First run: offline phase and a few online steps, then it stops with a checkpoint.
    let args = learner_args(&endpoint, &ns, d, &["--max-steps", "20"]);
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let mut first = Proc::foresight("learner-1", &args);
    let code = wait_for(Duration::from_secs(300), || first.child.try_wait().unwrap())
        .expect("the first learner stops at max_steps");
    assert!(code.success(), "{code:?}");
    let ckpt = checkpoint_step(&d.join("run"));
    assert!(ckpt >= 20, "checkpoint at step {ckpt}");

    // The replay store: good episodes from the dataset, and bad ones between them.
    let (eps, _) =
        foresight_learner::offline::load_labeled_dataset(&d.join("dataset"), &|_, _| {}).unwrap();
    let wrap = |id: &str, f: &dyn Fn(&mut Episode)| {
        let mut e = eps[id.len() % eps.len()].clone();
        e.id = id.to_string();
        f(&mut e);
        LabeledEpisode {
            actor_id: "a0".into(),
            episode: e,
            finished_unix_ms: 1,
            signature: Sig::default(),
        }
        .signed(&labeler_key())
    };
    let replay = d.join("run/replay");
    {
        let (mut s, _) = ReplayStore::open(&replay, None).unwrap();
        assert!(s.is_empty());
        let keep = |_: &mut Episode| {};
        s.append(&wrap("good-0", &keep)).unwrap();
        s.append(&wrap("nan-obs", &|e: &mut Episode| {
            e.steps[3].obs[0] = f32::NAN
        }))
        .unwrap();
        s.append(&wrap("good-1-corrupted", &keep)).unwrap();
        s.append(&wrap("wrong-dims", &|e: &mut Episode| {
            for st in &mut e.steps {
                st.obs.push(0.0);
            }
        }))
        .unwrap();
        s.append(&wrap("good-2", &keep)).unwrap();
        s.append(&wrap("huge-action", &|e: &mut Episode| {
            e.steps[2].action[0] = 3e38
        }))
        .unwrap();
        s.append(&wrap("good-3", &keep)).unwrap();
    }
    let log = replay.join(foresight_learner::replay::LOG_FILE);
    let mut bytes = std::fs::read(&log).unwrap();
    let at = bytes
        .windows(16)
        .position(|w| w == b"good-1-corrupted")
        .unwrap();
    bytes[at + 16 + 40] ^= 0x5a;
    // A torn tail: a record header claiming 1000 payload bytes, and 20 of them.
    bytes.extend_from_slice(b"FSRR");
    bytes.extend_from_slice(&5u32.to_le_bytes());
    bytes.extend_from_slice(&1000u32.to_le_bytes());
    bytes.extend_from_slice(&0u32.to_le_bytes());
    bytes.extend_from_slice(b"torn!");
    bytes.extend_from_slice(&[7u8; 20]);
    std::fs::write(&log, &bytes).unwrap();

    // Restart on it.
    let args = learner_args(&endpoint, &ns, d, &[]);
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let mut learner = Proc::foresight("learner-2", &args);
    let m = learner.metrics_addr();
    wait_for(Duration::from_secs(300), || {
        (metric(m, "foresight_learner_train_step") >= (ckpt + 15) as f64).then_some(())
    })
    .unwrap_or_else(|| {
        panic!(
            "the restarted learner does not train past step {ckpt}: {}",
            scrape(m).unwrap_or_default()
        )
    });
    assert!(learner.alive());
    assert_eq!(metric(m, "foresight_learner_start_step"), ckpt as f64);
    assert_eq!(metric(m, "foresight_learner_skipped_episodes_total"), 3.0);
    assert_eq!(metric(m, "foresight_replay_set_aside_total"), 3.0);
    assert_eq!(metric(m, "foresight_replay_corrupt_records_total"), 1.0);
    assert_eq!(metric(m, "foresight_replay_torn_tail_total"), 1.0);
    assert_eq!(metric(m, "foresight_replay_episodes"), 3.0);
    assert_eq!(metric(m, "foresight_learner_online_episodes"), 3.0);
    let text = scrape(m).unwrap();
    let refused: f64 = text
        .lines()
        .filter(|l| {
            l.starts_with("foresight_refused_messages_total") && l.contains("key=\"replay\"")
        })
        .map(|l| l.rsplit(' ').next().unwrap().parse::<f64>().unwrap())
        .sum();
    assert_eq!(refused, 3.0, "{text}");
    let lines: Vec<String> = learner.lines.try_iter().collect();
    for id in ["nan-obs", "wrong-dims", "huge-action"] {
        assert!(
            lines
                .iter()
                .any(|l| l.contains(&log.display().to_string()) && l.contains(id)),
            "no log line names {} and `{id}`: {lines:#?}",
            log.display()
        );
    }
    assert!(
        lines
            .iter()
            .any(|l| l.contains("corrupt record") && l.contains(&log.display().to_string())),
        "{lines:#?}"
    );

    // Moved aside, not deleted: 3 unusable records, the corrupt one and the torn tail.
    let mut aside: Vec<String> = std::fs::read_dir(replay.join("quarantine"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    aside.sort();
    assert_eq!(
        aside.iter().filter(|n| n.ends_with(".unusable")).count(),
        3,
        "{aside:?}"
    );
    assert_eq!(
        aside.iter().filter(|n| n.ends_with(".bad")).count(),
        1,
        "{aside:?}"
    );
    assert_eq!(
        aside.iter().filter(|n| n.ends_with(".torn")).count(),
        1,
        "{aside:?}"
    );
    let corrupt = aside.iter().find(|n| n.ends_with(".bad")).unwrap();
    let kept = std::fs::read(replay.join("quarantine").join(corrupt)).unwrap();
    assert!(
        kept.windows(16).any(|w| w == b"good-1-corrupted"),
        "the corrupt record's bytes are kept"
    );
    learner.kill();

    // What is left in the log is the good episodes, and it opens clean.
    let (s, r) = ReplayStore::open(&replay, None).unwrap();
    assert_eq!((r.records, r.moved_aside.len()), (3, 0));
    let ids: Vec<&str> = (0..3).map(|i| s.id_at(i).unwrap()).collect();
    assert_eq!(ids, ["good-0", "good-2", "good-3"]);
}
