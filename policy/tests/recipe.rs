//! The policy-side fixes of issue 12, each with a test that fails when the fix is undone: BC-style
//! modes that nothing of `y` reaches, chunk-relative action targets (training batches, critic
//! transitions, decisions), and the EMA of the weights that acts (math and checkpoints).

mod synthetic;

use burn::prelude::*;
use foresight_common::{
    ChunkDecision, Episode, EpisodeSource, EpisodeStep, StageEvent, StageEventKind, StageLabels,
};
use foresight_policy::critic::parameters_of;
use foresight_policy::normalize::Stats;
use foresight_policy::sampler::Decision;
use foresight_policy::trainer::ema_decay_at;
use foresight_policy::transitions::TransitionDataset;
use foresight_policy::{
    BaselineState, Batch, ChunkDataset, Method, NormalizationMode, Normalizer, Policy,
    PolicyConfig, RolloutChunks, TargetLevel, Trainer, load_policy, load_trainer, save_checkpoint,
};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use synthetic::*;

/// Two identical trainers of `config` (one saved and loaded twice, so their weights, optimizer
/// and RNG agree exactly).
fn twin_trainers(config: PolicyConfig) -> (Trainer, Trainer) {
    let dir = tempfile::tempdir().unwrap();
    let trainer = Trainer::new(config, identity(&tiny_config(Method::Bc))).unwrap();
    save_checkpoint(&trainer, dir.path()).unwrap();
    (
        load_trainer(dir.path(), None).unwrap(),
        load_trainer(dir.path(), None).unwrap(),
    )
}

fn with_labels(batch: &Batch, y: f32) -> Batch {
    Batch {
        y: vec![y; batch.size],
        ..batch.clone()
    }
}

fn chunk_of(policy: &Policy, noise: &[f32]) -> Vec<f32> {
    policy.decide_with_noise(&[0.3], 0, noise).unwrap().chunk
}

#[test]
fn bc_style_modes_do_not_depend_on_the_label() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let batch = mixed_quality_batch(&mut rng, 32, 2, |c| c, None);
    for mode in [Method::Bc, Method::FilteredBc] {
        let (mut a, mut b) = twin_trainers(tiny_config(mode));
        for step in 0..5 {
            let sa = a.train_step(&with_labels(&batch, 0.0)).unwrap();
            let sb = b.train_step(&with_labels(&batch, 1.0)).unwrap();
            assert_eq!(sa.loss, sb.loss, "{mode:?} step {step}: the loss sees y");
        }
        let (pa, pb) = (a.policy(), b.policy());
        let mut noise = pa.draw_noise(&mut rng, 3);
        let chunk = chunk_of(&pa, &noise);
        assert_eq!(chunk, chunk_of(&pb, &noise), "{mode:?}: actions see y");
        // Nor does the potential part of the noise reach the trunk.
        foresight_policy::flow::zero_potential_host(&mut noise, pa.config.token_dim());
        assert_eq!(
            chunk,
            chunk_of(&pa, &noise),
            "{mode:?}: the potential slot leaks"
        );
        let endpoints = pa.sample_endpoints(&[0.3], 0, &noise).unwrap();
        let pot = endpoints
            .narrow(2, 1, 1)
            .into_data()
            .try_into_vec::<f32>()
            .unwrap();
        assert!(pot.iter().all(|&v| v == 0.0), "{mode:?}: {pot:?}");
    }
    // The control: a mode with a potential does see y, so the test above can fail.
    let (mut a, mut b) = twin_trainers(tiny_config(Method::Decoupled));
    let sa = a.train_step(&with_labels(&batch, 0.0)).unwrap();
    let sb = b.train_step(&with_labels(&batch, 1.0)).unwrap();
    assert_ne!(sa.loss, sb.loss);
}

/// Three action dims, four observation dims; action 0 follows obs 2, action 2 follows obs 1.
const ANCHORS: [[usize; 2]; 2] = [[0, 2], [2, 1]];

fn anchored_config() -> PolicyConfig {
    PolicyConfig::new(3, 4, vec!["t".into()])
        .with_horizon(3)
        .with_backbone(foresight_policy::Backbone::Mlp)
        .with_d_model(16)
        .with_depth(1)
        .with_action_anchors(ANCHORS.to_vec())
}

fn obs_at(t: usize) -> Vec<f32> {
    let t = t as f32;
    vec![0.1 * t, 0.5 + 0.01 * t, -0.3 + 0.02 * t, 0.0]
}

fn action_at(t: usize) -> Vec<f32> {
    let t = t as f32;
    vec![0.2 + 0.05 * t, -0.1 * t, 0.4 - 0.03 * t]
}

fn episode(len: usize) -> Episode {
    Episode {
        schema_version: foresight_common::EPISODE_SCHEMA_VERSION,
        id: "e".into(),
        task: "t".into(),
        instruction: String::new(),
        seed: 0,
        source: EpisodeSource::Expert,
        control_hz: 10.0,
        num_stages: 1,
        steps: (0..len)
            .map(|t| EpisodeStep {
                obs: obs_at(t),
                action: action_at(t),
                privileged: vec![],
            })
            .collect(),
        stage_events: vec![],
        decisions: vec![],
        labels: Some(StageLabels {
            stage_of_step: vec![0; len],
            y: vec![1.0; len],
            source: "annotation".into(),
        }),
    }
}

/// Action statistics that are not the identity, so the test sees the order "relative, then
/// normalize".
fn normalizer() -> Normalizer {
    let action = Stats {
        mean: vec![0.1, -0.2, 0.3],
        std: vec![0.5, 2.0, 0.25],
        q01: vec![0.0; 3],
        q99: vec![1.0; 3],
    };
    let obs = Stats {
        mean: vec![0.0; 4],
        std: vec![1.0; 4],
        q01: vec![0.0; 4],
        q99: vec![1.0; 4],
    };
    Normalizer::new(NormalizationMode::MeanStd, obs, action)
}

fn expected_target(t: usize, k: usize, len: usize) -> Vec<f32> {
    let n = normalizer();
    let a = action_at((t + k).min(len - 1));
    let o = obs_at(t);
    let rel = [a[0] - o[2], a[1], a[2] - o[1]];
    (0..3)
        .map(|d| (rel[d] - n.action.mean[d]) / n.action.std[d])
        .collect()
}

#[test]
fn training_chunks_are_relative_to_their_first_observation() {
    let len = 6;
    let config = anchored_config();
    let mut data = ChunkDataset::new(&config, normalizer());
    // every step starts a chunk, the last ones padded with the last action
    assert_eq!(data.push(&episode(len)).unwrap(), len);
    let mut transitions = TransitionDataset::new(&config, normalizer(), 0.99);
    transitions.push(&episode(len)).unwrap();
    for t in 0..len {
        let b = data.batch(&[t]);
        let tb = transitions.batch(&[t]);
        assert_eq!(
            b.actions, tb.batch.actions,
            "the critics see the same chunks"
        );
        for k in 0..3 {
            let got = &b.actions[k * 3..(k + 1) * 3];
            let want = expected_target(t, k, len);
            for (g, w) in got.iter().zip(&want) {
                assert!((g - w).abs() < 1e-6, "t {t} k {k}: {got:?} vs {want:?}");
            }
        }
    }
    // A transition past the episode's end repeats the last action, still relative to its start.
    let tb = transitions.batch(&[5]);
    for k in 0..3 {
        let got = &tb.batch.actions[k * 3..(k + 1) * 3];
        let want = expected_target(5, k, len);
        for (g, w) in got.iter().zip(&want) {
            assert!((g - w).abs() < 1e-6, "k {k}: {got:?} vs {want:?}");
        }
    }
}

#[test]
fn decisions_add_the_anchors_back() {
    let config = anchored_config();
    let trainer = Trainer::new(config.clone(), normalizer()).unwrap();
    let anchored = trainer.policy();
    let plain = Policy::new(
        config.clone().with_action_anchors(vec![]),
        normalizer(),
        anchored.model.clone(),
        anchored.device.clone(),
    );
    let obs = [0.7, -0.4, 0.25, 0.1];
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let noise = anchored.draw_noise(&mut rng, 2);
    let a = anchored.decide_with_noise(&obs, 0, &noise).unwrap();
    let p = plain.decide_with_noise(&obs, 0, &noise).unwrap();
    assert_eq!(a.chosen, p.chosen);
    for (k, (ra, rp)) in a.chunk.chunks(3).zip(p.chunk.chunks(3)).enumerate() {
        assert!(
            (ra[0] - (rp[0] + obs[2])).abs() < 1e-6,
            "step {k}: {ra:?} {rp:?}"
        );
        assert_eq!(ra[1], rp[1]);
        assert!(
            (ra[2] - (rp[2] + obs[1])).abs() < 1e-6,
            "step {k}: {ra:?} {rp:?}"
        );
    }
    // The separate-critic policies decode their candidates the same way: a normalized target
    // chunk built from raw actions comes back as those raw actions.
    let raw: Vec<f32> = (0..3).flat_map(action_at).collect();
    let mut target = raw.clone();
    foresight_policy::anchors::to_relative(&config.action_anchors, &obs, 3, &mut target);
    normalizer().normalize_actions(&mut target);
    let chunks = Tensor::<3>::from_data(TensorData::new(target, [1, 3, 3]), &anchored.device);
    let d = Decision::from_candidates(chunks, 0, vec![], &config, &normalizer(), &obs).unwrap();
    for (g, w) in d.chunk.iter().zip(&raw) {
        assert!((g - w).abs() < 1e-5, "{:?} vs {raw:?}", d.chunk);
    }
}

fn flat(params: &[Vec<f32>]) -> Vec<f32> {
    params.iter().flatten().copied().collect()
}

#[test]
fn the_weights_ema_follows_its_update_rule_and_is_what_acts() {
    assert_eq!(ema_decay_at(0.999, 0), 0.1);
    assert_eq!(ema_decay_at(0.999, 90), 91.0 / 100.0);
    assert_eq!(ema_decay_at(0.999, 1_000_000), 0.999);
    assert_eq!(ema_decay_at(0.5, 90), 0.5);

    let config = tiny_config(Method::Bc).with_ema_decay(0.9);
    let mut trainer = Trainer::new(config, identity(&tiny_config(Method::Bc))).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let mut ema = flat(&parameters_of(&trainer.model.valid()));
    for n in 0..3u64 {
        trainer
            .train_step(&mixture_batch(&mut rng, 16, 2, |c| c))
            .unwrap();
        let current = flat(&parameters_of(&trainer.model.valid()));
        let d = ema_decay_at(0.9, n) as f32;
        for (e, c) in ema.iter_mut().zip(&current) {
            *e = d * *e + (1.0 - d) * c;
        }
        let kept = flat(&parameters_of(trainer.ema_weights.as_ref().unwrap()));
        let err = max_abs_diff(&kept, &ema);
        assert!(err < 1e-5, "update {n}: max error {err}");
        assert_ne!(kept, current);
    }
    // Evaluation, checkpoints and broadcasts act with the EMA; training resumes from both.
    let ema = flat(&parameters_of(trainer.ema_weights.as_ref().unwrap()));
    assert_eq!(flat(&parameters_of(&trainer.policy().model)), ema);
    let dir = tempfile::tempdir().unwrap();
    save_checkpoint(&trainer, dir.path()).unwrap();
    assert_eq!(
        flat(&parameters_of(
            &load_policy(dir.path(), None).unwrap().model
        )),
        ema
    );
    let resumed = load_trainer(dir.path(), None).unwrap();
    assert_eq!(
        flat(&parameters_of(resumed.ema_weights.as_ref().unwrap())),
        ema
    );
    assert_eq!(
        flat(&parameters_of(&resumed.model.valid())),
        flat(&parameters_of(&trainer.model.valid()))
    );

    // ema_decay = 0: the raw weights act.
    let mut raw = Trainer::new(
        tiny_config(Method::Bc).with_ema_decay(0.0),
        identity(&tiny_config(Method::Bc)),
    )
    .unwrap();
    raw.train_step(&mixture_batch(&mut rng, 16, 2, |c| c))
        .unwrap();
    assert!(raw.ema_weights.is_none());
    assert_eq!(
        flat(&parameters_of(&raw.policy().model)),
        flat(&parameters_of(&raw.model.valid()))
    );
}

#[test]
fn the_schedule_drives_the_step_learning_rate() {
    let config = tiny_config(Method::Bc)
        .with_warmup_steps(4)
        .with_decay_steps(4)
        .with_min_lr_ratio(0.0);
    let mut trainer = Trainer::new(config, identity(&tiny_config(Method::Bc))).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let lrs: Vec<f32> = (0..9)
        .map(|_| {
            trainer
                .train_step(&mixture_batch(&mut rng, 8, 2, |c| c))
                .unwrap()
                .learning_rate
        })
        .collect();
    let want = [
        0.25e-3,
        0.5e-3,
        0.75e-3,
        1e-3,
        1e-3,
        0.853_553_4e-3,
        0.5e-3,
        0.146_446_6e-3,
        0.0,
    ];
    for (g, w) in lrs.iter().zip(want) {
        assert!((g - w).abs() < 1e-8, "{lrs:?}");
    }
}

#[test]
fn each_chunk_carries_the_observation_where_its_stage_attempt_began() {
    let config = anchored_config().with_baseline_state(BaselineState::StageEntry);
    let mut ep = episode(6);
    ep.labels.as_mut().unwrap().stage_of_step = vec![0, 0, 1, 1, 1, 2];
    // The paper's baseline reads no entry observations, so none are copied.
    let mut plain = ChunkDataset::new(&anchored_config(), normalizer());
    plain.push(&ep).unwrap();
    assert!(plain.batch(&[3]).entry_obs.is_empty());
    assert_eq!(
        foresight_policy::batch::stage_entries(&[0, 0, 1, 1, 1, 2]),
        vec![0, 0, 2, 2, 2, 5]
    );
    let mut data = ChunkDataset::new(&config, normalizer());
    data.push(&ep).unwrap();
    for (t, entry) in [0, 0, 2, 2, 2, 5].into_iter().enumerate() {
        let b = data.batch(&[t]);
        let mut want = obs_at(entry);
        normalizer().normalize_obs(&mut want);
        assert_eq!(b.entry_obs, want, "step {t}: its attempt began at {entry}");
        assert_eq!(b.baseline_obs(BaselineState::StageEntry), &want[..]);
        assert_eq!(b.baseline_obs(BaselineState::Chunk), &b.obs[..]);
    }
}

/// With `baseline_state = stage_entry` the one-step baseline is read at the batch's entry
/// observations: the same as at the chunk where they are the chunk's own, different elsewhere.
#[test]
fn the_stage_entry_baseline_reads_the_entry_observation() {
    let chunk = tiny_config(Method::Decoupled);
    let entry = chunk.clone().with_baseline_state(BaselineState::StageEntry);
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let mut batch = mixed_quality_batch(&mut rng, 64, chunk.horizon, |c| c, None);
    let step = |config: &PolicyConfig, batch: &Batch| {
        Trainer::new(config.clone(), identity(config))
            .unwrap()
            .train_step(batch)
            .unwrap()
    };
    batch.entry_obs = batch.obs.clone();
    let (a0, b) = (step(&chunk, &batch), step(&entry, &batch));
    assert_eq!(
        a0.mean_weight, b.mean_weight,
        "entry = chunk: the same weights"
    );
    batch.entry_obs = batch.obs.iter().map(|c| 1.0 - c).collect();
    let (a, b) = (step(&chunk, &batch), step(&entry, &batch));
    assert_eq!(
        a.mean_weight, a0.mean_weight,
        "the chunk baseline ignores the entry observations"
    );
    assert_ne!(
        a.mean_weight, b.mean_weight,
        "the stage-entry baseline reads them"
    );
}

/// The event of `stage` completed during `step`.
fn completed(stage: u32, step: u32) -> StageEvent {
    StageEvent {
        step,
        stage,
        kind: StageEventKind::Completed,
    }
}

/// `targets = episode` gives every chunk its episode's outcome, `stage` (the paper) the stage
/// label: a failed episode's completed first stage keeps y = 1 only under `stage`.
#[test]
fn episode_targets_replace_the_stage_credit_with_the_outcome() {
    let mut failed = episode(6);
    failed.num_stages = 2;
    failed.stage_events = vec![completed(0, 2)];
    let labels = failed.labels.as_mut().unwrap();
    labels.stage_of_step = vec![0, 0, 0, 1, 1, 1];
    labels.y = vec![1.0, 1.0, 1.0, 0.0, 0.0, 0.0];
    let mut succeeded = failed.clone();
    succeeded.stage_events.push(completed(1, 5));
    succeeded.labels.as_mut().unwrap().y = vec![1.0; 6];
    let y_of = |targets, ep: &Episode| {
        let mut data = ChunkDataset::new(&anchored_config().with_targets(targets), normalizer());
        data.push(ep).unwrap();
        data.batch(&[0, 1, 2, 3, 4, 5]).y
    };
    assert_eq!(
        y_of(TargetLevel::Stage, &failed),
        vec![1.0, 1.0, 1.0, 0.0, 0.0, 0.0]
    );
    assert_eq!(y_of(TargetLevel::Episode, &failed), vec![0.0; 6]);
    assert_eq!(y_of(TargetLevel::Stage, &succeeded), vec![1.0; 6]);
    assert_eq!(y_of(TargetLevel::Episode, &succeeded), vec![1.0; 6]);
}

/// Filtered BC draws its batches from the chunks that train: a failure's (and, with
/// `rollout_action_weight = 0`, a rollout's) chunks are not held, so every row of a batch is a
/// successful episode's; `sample_trained_chunks = false` and the other objectives hold them all.
#[test]
fn filtered_bc_batches_hold_only_the_chunks_that_train() {
    let mut succeeded = episode(6);
    succeeded.stage_events = vec![completed(0, 5)];
    let mut failed = episode(8);
    failed.source = EpisodeSource::Policy {
        actor_id: "a1".into(),
        policy_version: 1,
        k: 1,
    };
    let mut rollout = succeeded.clone();
    rollout.source = failed.source.clone();
    let filtered = anchored_config().with_objective(Method::FilteredBc);
    let held = |config: &PolicyConfig| {
        let mut data = ChunkDataset::new(config, normalizer());
        let chunks: Vec<usize> = [&succeeded, &failed, &rollout]
            .iter()
            .map(|e| data.push(e).unwrap())
            .collect();
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let batch = data.sample(&mut rng, 64);
        let successes = batch.success.iter().filter(|&&s| s > 0.5).count();
        (chunks, data.skipped_episodes(), successes)
    };
    assert_eq!(held(&filtered), (vec![6, 0, 6], 1, 64));
    assert_eq!(
        held(&filtered.clone().with_rollout_action_weight(0.0)),
        (vec![6, 0, 0], 2, 64)
    );
    let (chunks, skipped, successes) = held(&filtered.clone().with_sample_trained_chunks(false));
    assert_eq!((chunks, skipped), (vec![6, 8, 6], 0));
    assert!(successes < 64, "the failure's rows are drawn too");
    let (chunks, skipped, _) = held(&anchored_config().with_objective(Method::Decoupled));
    assert_eq!((chunks, skipped), (vec![6, 8, 6], 0));
}

/// `rollout_chunks = decisions`: a rollout's chunks start where its policy decided, each
/// training the steps that decision executed (one sample, no seam), listed once per executed
/// step so the rollout keeps its share; a demonstration, and `every_step`, keep every start.
#[test]
fn decision_chunks_train_one_sample_each_and_keep_the_rollouts_share() {
    let mut rollout = episode(10);
    rollout.source = EpisodeSource::Policy {
        actor_id: "a1".into(),
        policy_version: 1,
        k: 1,
    };
    rollout.decisions = [8, 0, 4]
        .map(|step| ChunkDecision {
            step,
            chosen: 0,
            scores: vec![0.0],
        })
        .to_vec();
    let config = anchored_config().with_horizon(5);
    let decisions = config.clone().with_rollout_chunks(RolloutChunks::Decisions);
    let all: Vec<usize> = (0..10).collect();

    let mut data = ChunkDataset::new(&decisions, normalizer());
    assert_eq!(
        data.push(&rollout).unwrap(),
        10,
        "one chunk per executed step"
    );
    let b = data.batch(&all);
    assert_eq!(b.trained_steps, vec![4, 4, 4, 4, 4, 4, 4, 4, 2, 2]);
    assert_eq!(b.obs, normalized_obs_at(&[0, 0, 0, 0, 4, 4, 4, 4, 8, 8]));

    let mut expert = ChunkDataset::new(&decisions, normalizer());
    expert.push(&episode(10)).unwrap();
    assert_eq!(expert.batch(&all).trained_steps, vec![5; 10]);
    let mut every = ChunkDataset::new(&config, normalizer());
    every.push(&rollout).unwrap();
    let b = every.batch(&all);
    assert_eq!(b.trained_steps, vec![5; 10]);
    assert_eq!(b.obs, normalized_obs_at(&all));
}

/// The normalized observations at these steps, one row each.
fn normalized_obs_at(steps: &[usize]) -> Vec<f32> {
    steps
        .iter()
        .flat_map(|&t| {
            let mut o = obs_at(t);
            normalizer().normalize_obs(&mut o);
            o
        })
        .collect()
}

/// The action term ignores a chunk's steps past its `trained_steps`: changing them leaves the
/// loss as it was, while a change on a trained step moves it.
#[test]
fn the_action_term_ignores_untrained_steps() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let mut batch = mixed_quality_batch(&mut rng, 16, 2, |c| c, None);
    batch.trained_steps = vec![1; batch.size];
    let da = 1;
    let shifted = |batch: &Batch, step: usize| {
        let mut b = batch.clone();
        for i in 0..b.size {
            b.actions[(i * 2 + step) * da] += 0.5;
        }
        b
    };
    // The loss of one step from twin trainers, on the batch and on it shifted at `step`.
    let losses = |mode, step| {
        let (mut a, mut b) = twin_trainers(tiny_config(mode));
        let sa = a.train_step(&batch).unwrap();
        let sb = b.train_step(&shifted(&batch, step)).unwrap();
        (sa.loss, sb.loss)
    };
    for mode in [Method::Bc, Method::Decoupled] {
        let (a, b) = losses(mode, 1);
        assert_eq!(a, b, "{mode:?}: the untrained step reached the loss");
        let (a, b) = losses(mode, 0);
        assert_ne!(a, b, "{mode:?}: the trained step must reach the loss");
    }
}

#[test]
fn a_schedule_measured_in_progress_sets_the_steps_rate_after_the_warm_up() {
    let config = tiny_config(Method::Bc)
        .with_warmup_steps(2)
        .with_min_lr_ratio(0.1);
    let mut trainer = Trainer::new(config.clone(), identity(&config)).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let mut rates = Vec::new();
    for progress in [1.0, 1.0, 0.0, 0.5, 1.0, 2.0] {
        trainer.schedule_progress = Some(progress);
        let batch = mixture_batch(&mut rng, 16, config.horizon, |c| c);
        rates.push(trainer.train_step(&batch).unwrap().learning_rate as f64);
    }
    let close = |a: f64, b: f64| (a - b).abs() < 1e-9;
    // Steps 0 and 1 warm up whatever the progress; then the cosine at the progress given.
    assert!(
        close(rates[0], 0.5e-3) && close(rates[1], 1e-3),
        "{rates:?}"
    );
    assert!(close(rates[2], 1e-3), "{rates:?}");
    assert!(close(rates[3], 0.55e-3), "{rates:?}");
    assert!(close(rates[4], 1e-4) && close(rates[5], 1e-4), "{rates:?}");
}
