//! The Environment contract and dataset generation into a real directory.

use foresight_common::Environment;
use foresight_common::mcap_episode::{list_episode_files, read_episode};
use foresight_sim::{
    ACTION_DIM, Composition, DatasetConfig, OBS_DIM, PRIVILEGED_DIM, Sim, TASKS, generate_dataset,
};

#[test]
fn environment_contract() {
    let mut env: Box<dyn Environment> = Box::new(Sim::new());
    assert_eq!(env.tasks(), TASKS.map(String::from).to_vec());
    assert!(env.step(&[0.0; ACTION_DIM]).is_err(), "step before reset");
    assert!(env.reset("no_such_task", 0).is_err());
    assert!(env.spec("no_such_task").is_err());
    for task in TASKS {
        let spec = env.spec(task).unwrap();
        assert_eq!(
            (spec.obs_dim, spec.action_dim, spec.privileged_dim),
            (OBS_DIM, ACTION_DIM, PRIVILEGED_DIM)
        );
        assert_eq!(spec.control_hz, 20.0);
        assert!((3..=4).contains(&spec.stage_names.len()), "{task}");
        assert!(!spec.instruction.is_empty());
        let obs = env.reset(task, 3).unwrap();
        assert_eq!(obs.state.len(), OBS_DIM);
        assert_eq!(obs.privileged.len(), PRIVILEGED_DIM);
        assert!(env.step(&[0.0; 3]).is_err(), "wrong action length");
        // doing nothing never completes a task and ends at the horizon
        let mut steps = 0;
        let mut first_events = None;
        loop {
            let r = env.step(&[0.0; ACTION_DIM]).unwrap();
            if first_events.is_none() {
                first_events = Some(r.events.clone());
            }
            steps += 1;
            if r.done {
                break;
            }
        }
        // zero actions complete no stage: the episode ends at the stall limit, before the horizon
        assert_eq!(steps, foresight_sim::stall_limit(spec.max_steps), "{task}");
        let ev = first_events.unwrap();
        assert_eq!(ev[0].kind, foresight_common::StageEventKind::Entered);
        assert_eq!((ev[0].step, ev[0].stage), (0, 0));
        // actions are TCP position targets in the base frame (+x forward), tracked at up to
        // 2 cm per step
        let mut env = Sim::new();
        let before = env.reset(task, 3).unwrap().state;
        let mut a = env.world().unwrap().hold_action();
        a[0] += 0.1;
        let after = env.step(&a).unwrap().observation.state;
        assert!(
            (after[0] - before[0] - 0.02).abs() < 1e-4,
            "{} -> {}",
            before[0],
            after[0]
        );
        assert!((after[1] - before[1]).abs() < 1e-4);
    }
}

#[test]
fn generate_small_dataset_and_resume() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = DatasetConfig {
        expert: 3,
        autonomous: 2,
        tasks: vec!["cube_stack".into(), "wipe_whiteboard".into()],
        threads: 2,
        resume: true,
        draw: 0,
    };
    let calls = std::sync::atomic::AtomicUsize::new(0);
    let comp = generate_dataset(dir.path(), &cfg, |_, total| {
        assert_eq!(total, 10);
        calls.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    })
    .unwrap();
    assert_eq!(calls.into_inner(), 10);
    assert_eq!(comp.written, 10);
    let files = list_episode_files(dir.path()).unwrap();
    assert_eq!(files.len(), 10);
    assert!(files[0].starts_with(dir.path().join("cube_stack")));
    let eps: Vec<_> = files.iter().map(|f| read_episode(f).unwrap()).collect();
    let from_files = Composition::from_episodes(&eps);
    assert_eq!(from_files.tasks, comp.tasks);
    for t in &comp.tasks {
        assert_eq!(t.expert.episodes, 3);
        assert_eq!(t.auto_total(), 2);
        assert!(t.expert.frames > 0);
    }
    assert!(comp.table().contains("wipe_whiteboard"));
    // a second run keeps the complete files; a damaged one is regenerated
    let victim = &files[0];
    let len = std::fs::metadata(victim).unwrap().len();
    let f = std::fs::OpenOptions::new()
        .write(true)
        .open(victim)
        .unwrap();
    f.set_len(len / 2).unwrap();
    let again = generate_dataset(dir.path(), &cfg, |_, _| {}).unwrap();
    assert_eq!(again.written, 1);
    assert_eq!(again.tasks, comp.tasks);
    assert!(read_episode(victim).is_ok());
    // another draw is other scenes: the same counts, no episode of draw 0
    let other = tempfile::tempdir().unwrap();
    let draw1 = DatasetConfig {
        draw: 1,
        ..cfg.clone()
    };
    generate_dataset(other.path(), &draw1, |_, _| {}).unwrap();
    let seeds = |dir: &std::path::Path| -> std::collections::BTreeSet<u64> {
        list_episode_files(dir)
            .unwrap()
            .iter()
            .map(|f| read_episode(f).unwrap().seed)
            .collect()
    };
    let (seeds0, seeds1) = (seeds(dir.path()), seeds(other.path()));
    assert_eq!(seeds1.len(), seeds0.len());
    assert!(seeds0.is_disjoint(&seeds1), "{seeds0:?} {seeds1:?}");
    assert!(seeds1.contains(&foresight_sim::dataset::DRAW_SEED_STRIDE));
    let far = DatasetConfig {
        draw: foresight_sim::dataset::MAX_DRAWS,
        ..cfg.clone()
    };
    let err = generate_dataset(other.path(), &far, |_, _| {})
        .unwrap_err()
        .to_string();
    assert!(err.contains("draw"), "{err}");
    // unknown task names are rejected
    let bad = DatasetConfig {
        tasks: vec!["nope".into()],
        ..cfg
    };
    assert!(generate_dataset(dir.path(), &bad, |_, _| {}).is_err());
}

/// A learned policy's rollouts are the robot's own experience: `dataset inspect` counts them in
/// the outcome columns (mode `policy`), not as expert demonstrations.
#[test]
fn policy_rollouts_count_as_experience_not_as_demonstrations() {
    let mut rollout = foresight_sim::expert_episode("cube_stack", 1);
    rollout.source = foresight_common::EpisodeSource::Policy {
        actor_id: "actor-0".into(),
        policy_version: 3,
        k: 5,
    };
    let expert = foresight_sim::expert_episode("cube_stack", 2);
    let comp = Composition::from_episodes([&rollout, &expert]);
    let t = &comp.tasks[0];
    assert_eq!(t.expert.episodes, 1);
    assert_eq!(t.auto_total(), 1);
    assert_eq!(t.auto_success.episodes, rollout.is_success() as usize);
    assert_eq!(t.modes, vec![("policy".to_string(), 1)]);
}
