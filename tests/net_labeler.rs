//! A router and a labeler as separate OS processes over real Zenoh on loopback.

mod support;

use foresight_common::config::ZenohConfig;
use foresight_common::metrics::{key_pattern, sample_value, scrape};
use foresight_common::protocol::{
    EpisodeAck, Keys, LabeledEpisode, RawEpisode, SignedMessage, WireMessage,
};
use std::net::SocketAddr;
use std::time::Duration;
use support::*;
use zenoh::Wait;

struct Cluster {
    router: Proc,
    labeler: Proc,
    labeler_metrics: SocketAddr,
    session: zenoh::Session,
    keys: Keys,
    labeled: zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
    _dirs: Vec<TempDir>,
    annotations: std::path::PathBuf,
}

fn start(tag: &str) -> Cluster {
    let ns = namespace(tag);
    let (router, endpoint) = Proc::router(&ns);
    let hold = TempDir::new("hold");
    let ann = TempDir::new("ann");
    let labeler = Proc::labeler(
        &endpoint,
        &ns,
        hold.path(),
        &[
            "--annotation-dir",
            ann.path().to_str().unwrap(),
            "--set",
            "rescan_s=0.2",
        ],
    );
    let labeler_metrics = labeler.metrics_addr();
    let mut z = ZenohConfig::client(&[&endpoint]);
    z.namespace = ns.clone();
    let keys = z.keys().unwrap();
    let session = z.open().unwrap();
    let labeled = session
        .declare_subscriber(keys.labeled_episodes_all())
        .wait()
        .unwrap();
    // The labeler is up once its liveliness token is visible through the router.
    let alive = wait_for(Duration::from_secs(30), || {
        let replies = session
            .liveliness()
            .get(keys.alive_service("labeler"))
            .timeout(Duration::from_secs(1))
            .wait()
            .ok()?;
        replies.recv().ok().map(|_| ())
    });
    assert!(alive.is_some(), "labeler liveliness token never appeared");
    let annotations = ann.path().to_path_buf();
    Cluster {
        router,
        labeler,
        labeler_metrics,
        session,
        keys,
        labeled,
        _dirs: vec![hold, ann],
        annotations,
    }
}

impl Cluster {
    /// Publishes `payload` on `key` every 300 ms until a labeled episode with `id` arrives.
    fn publish_until_labeled(&self, key: &str, payload: &[u8], id: &str) -> LabeledEpisode {
        let end = std::time::Instant::now() + Duration::from_secs(30);
        while std::time::Instant::now() < end {
            self.session.put(key, payload.to_vec()).wait().unwrap();
            let until = std::time::Instant::now() + Duration::from_millis(300);
            while let Some(left) = until.checked_duration_since(std::time::Instant::now()) {
                let Ok(Some(s)) = self.labeled.recv_timeout(left) else {
                    break;
                };
                let k = s.key_expr().as_str().to_string();
                let msg = LabeledEpisode::decode(&k, &s.payload().to_bytes()).unwrap();
                if msg.episode.id == id {
                    return msg;
                }
            }
        }
        panic!("no labeled episode `{id}` within 30 s");
    }

    fn metric(&self, name: &str, labels: &[(&str, &str)]) -> Option<f64> {
        sample_value(&scrape(self.labeler_metrics).ok()?, name, labels)
    }
}

#[test]
fn raw_episode_is_labeled_and_arrives() {
    let c = start("lab");
    let raw = RawEpisode {
        actor_id: "actor-0".into(),
        episode: sim_episode("ep-net-1", "actor-0", 6, true),
        finished_unix_ms: 1,
    };
    let got = c.publish_until_labeled(&c.keys.raw_episode("actor-0"), &raw.encode(), "ep-net-1");
    assert_eq!(got.actor_id, "actor-0");
    got.verify_with(&foresight_common::signing::Verifier::of(&labeler_key()))
        .expect("labeled episodes carry the labeler's signature");
    let labels = got.episode.labels.clone().expect("labels attached");
    assert_eq!(labels.source, "sim_events");
    assert_eq!(labels.stage_of_step, vec![0, 0, 0, 1, 1, 1]);
    assert_eq!(labels.y, vec![1.0, 1.0, 1.0, 0.0, 0.0, 0.0]);
    assert_eq!(got.episode.steps, raw.episode.steps);
    let labeled = wait_for(Duration::from_secs(5), || {
        c.metric(
            "foresight_labeler_episodes_total",
            &[
                ("task", "cube_stack"),
                ("source", "sim_events"),
                ("outcome", "partial"),
            ],
        )
    });
    assert_eq!(labeled, Some(1.0));
    drop(c.router);
}

#[test]
fn malformed_payloads_are_counted_dropped_and_the_labeler_stays_up() {
    let mut c = start("bad");
    let bad_key = c.keys.raw_episode("intruder");
    let ack = EpisodeAck {
        learner_id: "x".into(),
        actor_id: "intruder".into(),
        episode_ids: vec![],
        replay_len: 0,
        signature: Default::default(),
    };
    let mut future = RawEpisode {
        actor_id: "actor-0".into(),
        episode: sim_episode("ep-future", "actor-0", 3, true),
        finished_unix_ms: 1,
    }
    .encode();
    future[6] = 77; // schema version byte of the header
    let mut truncated = RawEpisode {
        actor_id: "actor-0".into(),
        episode: sim_episode("ep-cut", "actor-0", 3, true),
        finished_unix_ms: 1,
    }
    .encode();
    truncated.truncate(truncated.len() / 2);
    let payloads: Vec<(Vec<u8>, &str)> = vec![
        (b"definitely not an episode".to_vec(), "not_foresight"),
        (vec![], "not_foresight"),
        (ack.encode(), "wrong_kind"),
        (future, "schema_version"),
        (truncated, "malformed"),
    ];
    // Subscriptions propagate asynchronously: keep sending the junk until every reason shows.
    let all_counted = wait_for(Duration::from_secs(30), || {
        for (p, _) in &payloads {
            c.session.put(&bad_key, p.clone()).wait().unwrap();
        }
        std::thread::sleep(Duration::from_millis(200));
        let text = scrape(c.labeler_metrics).ok()?;
        payloads
            .iter()
            .all(|(_, reason)| {
                sample_value(
                    &text,
                    "foresight_refused_messages_total",
                    &[
                        ("service", "labeler"),
                        ("key", &key_pattern(&bad_key)),
                        ("reason", reason),
                    ],
                )
                .is_some_and(|v| v >= 1.0)
            })
            .then_some(())
    });
    assert!(
        all_counted.is_some(),
        "not every malformed payload was counted"
    );
    assert!(c.labeler.alive(), "labeler crashed on malformed input");
    assert_eq!(
        c.metric("foresight_labeler_published_total", &[]),
        Some(0.0),
        "nothing malformed was published"
    );

    // Still serving.
    let raw = RawEpisode {
        actor_id: "actor-1".into(),
        episode: sim_episode("ep-after-junk", "actor-1", 4, true),
        finished_unix_ms: 1,
    };
    let got = c.publish_until_labeled(
        &c.keys.raw_episode("actor-1"),
        &raw.encode(),
        "ep-after-junk",
    );
    assert_eq!(got.episode.labels.unwrap().y.len(), 4);
    assert!(c.labeler.alive());
}

#[test]
fn unlabeled_episode_is_held_until_its_annotation_arrives() {
    let c = start("hold");
    let raw = RawEpisode {
        actor_id: "robot-1".into(),
        episode: sim_episode("take/17", "robot-1", 5, false),
        finished_unix_ms: 1,
    };
    let key = c.keys.raw_episode("robot-1");
    let held = wait_for(Duration::from_secs(30), || {
        c.session.put(&key, raw.encode()).wait().unwrap();
        std::thread::sleep(Duration::from_millis(200));
        c.metric("foresight_labeler_held_episodes", &[])
            .filter(|&v| v == 1.0)
    });
    assert_eq!(held, Some(1.0), "episode without labels was not held");
    assert!(
        c.labeled.try_recv().unwrap().is_none(),
        "an unlabeled episode must not be published"
    );

    std::fs::write(
        c.annotations.join("take_17.json"),
        r#"{"format":"foresight.annotation","version":1,"episode_id":"take/17","num_stages":2,
            "segments":[{"stage":0,"start":0,"end":3},{"stage":1,"start":3,"end":5}],
            "completed_stages":[1]}"#,
    )
    .unwrap();
    // The rescan labels it without any resend.
    let s = c
        .labeled
        .recv_timeout(Duration::from_secs(15))
        .unwrap()
        .expect("held episode published after its annotation appeared");
    let msg = LabeledEpisode::decode(s.key_expr().as_str(), &s.payload().to_bytes()).unwrap();
    assert_eq!(msg.episode.id, "take/17");
    let labels = msg.episode.labels.unwrap();
    assert_eq!(labels.source, "annotation");
    assert_eq!(labels.y, vec![0.0, 0.0, 0.0, 1.0, 1.0]);
    let empty = wait_for(Duration::from_secs(5), || {
        c.metric("foresight_labeler_held_episodes", &[])
            .filter(|&v| v == 0.0)
    });
    assert_eq!(empty, Some(0.0));
}
