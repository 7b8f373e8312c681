//! Same seed, same episode bytes.

use foresight_common::mcap_episode::{encode_episode, write_episode};
use foresight_sim::{TASKS, autonomous_episode, expert_episode};

#[test]
fn same_seed_gives_byte_identical_episodes() {
    let dir = tempfile::tempdir().unwrap();
    for task in TASKS {
        for (kind, seed) in [("expert", 7u64), ("auto", 1_000_003)] {
            let gen_ = |s| {
                if kind == "expert" {
                    expert_episode(task, s)
                } else {
                    autonomous_episode(task, s)
                }
            };
            let a = gen_(seed);
            let b = gen_(seed);
            assert_eq!(a, b, "{task} {kind}");
            let pa = dir.path().join(format!("{task}-{kind}-a.mcap"));
            let pb = dir.path().join(format!("{task}-{kind}-b.mcap"));
            write_episode(&pa, &a).unwrap();
            write_episode(&pb, &b).unwrap();
            let (ba, bb) = (std::fs::read(&pa).unwrap(), std::fs::read(&pb).unwrap());
            assert!(ba == bb, "{task} {kind}: files differ");
            // and a different seed gives a different episode
            let c = gen_(seed + 1);
            assert_ne!(encode_episode(&c).unwrap(), ba, "{task} {kind}");
        }
    }
}
