//! IDQL: the IQL pieces on hand-computed cases (expectile loss, TD target, stage rewards and
//! chunk returns, the target EMA), the critic on a toy problem, and the max-Q / resampling
//! selection of the inference.

mod synthetic;

use burn::prelude::*;
use foresight_common::{
    Episode, EpisodeSource, EpisodeStep, StageEvent, StageEventKind, StageLabels,
};
use foresight_policy::any_policy::{ChunkPolicy, save_idql};
use foresight_policy::critic::{
    CriticConfig, TwinQ, expectile_loss, parameters_of, soft_update, td_target,
};
use foresight_policy::idql::{
    IdqlConfig, IdqlPolicy, IqlTrainer, Selection, advantage_weights, draw_index,
    resample_probabilities,
};
use foresight_policy::model::Context;
use foresight_policy::sampler::select_best;
use foresight_policy::trainer::cpu_device;
use foresight_policy::transitions::{
    TransitionBatch, TransitionDataset, chunk_return, step_rewards,
};
use foresight_policy::{
    AnyPolicy, Backbone, Batch, Method, Normalizer, PolicyConfig, Trainer, load_any_policy,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn t1(v: &[f32]) -> Tensor<1> {
    Tensor::from_data(TensorData::new(v.to_vec(), [v.len()]), &cpu_device())
}

fn value(t: Tensor<1>) -> f32 {
    t.into_data().try_into_vec::<f32>().unwrap()[0]
}

fn close(a: f32, b: f32, tol: f32) -> bool {
    (a - b).abs() <= tol
}

#[test]
fn expectile_loss_matches_hand_computed_cases() {
    // u = [1, -1, 2, -0.5], tau = 0.7: weights 0.7, 0.3, 0.7, 0.3 on u^2 = 1, 1, 4, 0.25.
    // (0.7 + 0.3 + 2.8 + 0.075) / 4 = 0.96875.
    let l = value(expectile_loss(t1(&[1.0, -1.0, 2.0, -0.5]), 0.7));
    assert!(close(l, 0.96875, 1e-6), "{l}");
    // tau = 0.5 is half the mean squared error: (1 + 1 + 4 + 0.25) / 4 / 2 = 0.78125.
    let l = value(expectile_loss(t1(&[1.0, -1.0, 2.0, -0.5]), 0.5));
    assert!(close(l, 0.78125, 1e-6), "{l}");
    // tau = 0.9 on u = [-2, 3]: (0.1 * 4 + 0.9 * 9) / 2 = 4.25. Asymmetric: the same |u| costs
    // 9x more above V than below.
    let l = value(expectile_loss(t1(&[-2.0, 3.0]), 0.9));
    assert!(close(l, 4.25, 1e-5), "{l}");
    let above = value(expectile_loss(t1(&[1.0]), 0.9));
    let below = value(expectile_loss(t1(&[-1.0]), 0.9));
    assert!(close(above / below, 9.0, 1e-4), "{above} / {below}");
}

#[test]
fn td_target_matches_hand_computed_cases() {
    // y = R + gamma^H (1 - done) V(c'), with gamma^H = 0.9:
    // [0.5 + 0.9 * 2, -1 (terminal), 0.25 + 0.9 * -1] = [2.3, -1, -0.65].
    let y = td_target(
        t1(&[0.5, -1.0, 0.25]),
        t1(&[0.0, 1.0, 0.0]),
        t1(&[2.0, 3.0, -1.0]),
        0.9,
    )
    .into_data()
    .try_into_vec::<f32>()
    .unwrap();
    for (got, want) in y.iter().zip([2.3f32, -1.0, -0.65]) {
        assert!(close(*got, want, 1e-6), "{y:?}");
    }
    // The chunk discount is gamma^H of the per-step gamma.
    let c = CriticConfig::new().with_gamma(0.5);
    assert!((c.chunk_discount(3) - 0.125).abs() < 1e-12);
}

fn labeled_episode(stage_of_step: Vec<u32>, y: Vec<f32>, completed: &[u32]) -> Episode {
    let n = stage_of_step.len();
    Episode {
        schema_version: foresight_common::EPISODE_SCHEMA_VERSION,
        id: "ep".into(),
        task: "synthetic".into(),
        instruction: String::new(),
        seed: 0,
        source: EpisodeSource::Expert,
        control_hz: 10.0,
        num_stages: 3,
        steps: (0..n)
            .map(|t| EpisodeStep {
                obs: vec![t as f32],
                action: vec![t as f32 * 0.1],
                privileged: vec![],
            })
            .collect(),
        stage_events: completed
            .iter()
            .map(|&s| StageEvent {
                step: 0,
                stage: s,
                kind: StageEventKind::Completed,
            })
            .collect(),
        decisions: vec![],
        labels: Some(StageLabels {
            stage_of_step,
            y,
            source: "test".into(),
        }),
    }
}

#[test]
fn stage_rewards_and_chunk_returns_match_hand_computed_cases() {
    let stages = vec![0, 0, 0, 1, 1, 1, 2, 2, 2, 2];
    // Success: each stage pays 1/3 where it is left (t = 2, 5) and the last at the last step.
    let success = labeled_episode(stages.clone(), vec![1.0; 10], &[0, 1, 2]);
    assert!(success.is_success());
    let r = step_rewards(success.labels.as_ref().unwrap(), 3, true);
    let third = 1.0 / 3.0;
    let want = [0.0, 0.0, third, 0.0, 0.0, third, 0.0, 0.0, 0.0, third];
    for (a, b) in r.iter().zip(want) {
        assert!(close(*a, b, 1e-6), "{r:?}");
    }
    assert!(close(r.iter().sum::<f32>(), 1.0, 1e-6));
    // Failure in stage 2 (y = 0 there): 1/3 at t = 2 and 5, and -1 on the last step.
    let mut y = vec![1.0; 10];
    y[6..].fill(0.0);
    let failed = labeled_episode(stages.clone(), y, &[0, 1]);
    assert!(!failed.is_success());
    let r = step_rewards(failed.labels.as_ref().unwrap(), 3, false);
    let want = [0.0, 0.0, third, 0.0, 0.0, third, 0.0, 0.0, 0.0, -1.0];
    for (a, b) in r.iter().zip(want) {
        assert!(close(*a, b, 1e-6), "{r:?}");
    }
    // A stage left twice with y = 1 pays once (the first time).
    let r = step_rewards(
        &StageLabels {
            stage_of_step: vec![0, 1, 0, 1],
            y: vec![1.0; 4],
            source: String::new(),
        },
        2,
        true,
    );
    assert_eq!(r, vec![0.5, 0.5, 0.0, 0.0]);

    // Chunk returns, H = 4, gamma = 0.5, on the failed episode's rewards.
    let (ret, done) = chunk_return(&r_failed(), 0, 4, 0.5);
    assert!(close(ret, third * 0.25, 1e-6) && !done, "{ret} {done}");
    let (ret, done) = chunk_return(&r_failed(), 5, 4, 0.5);
    assert!(close(ret, third, 1e-6) && !done);
    // t = 6: steps 6..9 reach the last step: -1 * 0.5^3, terminal.
    let (ret, done) = chunk_return(&r_failed(), 6, 4, 0.5);
    assert!(close(ret, -0.125, 1e-6) && done, "{ret} {done}");
    // t = 8 runs past the end: -1 * 0.5, terminal.
    let (ret, done) = chunk_return(&r_failed(), 8, 4, 0.5);
    assert!(close(ret, -0.5, 1e-6) && done);

    // The dataset cuts every step, repeats the last action past the end, and bootstraps from
    // c_{t+H} (identity normalizer: obs = t, action = 0.1 t).
    let config = PolicyConfig::new(1, 1, vec!["synthetic".into()]).with_horizon(4);
    let mut data = TransitionDataset::new(&config, Normalizer::identity(1, 1), 0.5);
    assert_eq!(data.push(&failed).unwrap(), 10);
    assert_eq!(data.len(), 10);
    let b = data.batch(&[0, 8]);
    assert_eq!(b.batch.obs, vec![0.0, 8.0]);
    assert_eq!(b.next_obs, vec![4.0, 9.0]);
    assert_eq!(b.done, vec![0.0, 1.0]);
    assert!(close(b.reward[0], third * 0.25, 1e-6) && close(b.reward[1], -0.5, 1e-6));
    let padded: Vec<f32> = b.batch.actions[4..].to_vec();
    for (a, want) in padded.iter().zip([0.8f32, 0.9, 0.9, 0.9]) {
        assert!(close(*a, want, 1e-6), "{padded:?}");
    }
}

fn r_failed() -> Vec<f32> {
    let third = 1.0 / 3.0;
    vec![0.0, 0.0, third, 0.0, 0.0, third, 0.0, 0.0, 0.0, -1.0]
}

#[test]
fn target_ema_moves_by_the_rate() {
    let config = PolicyConfig::new(2, 3, vec!["a".into()]).with_horizon(2);
    let critic = CriticConfig::new()
        .with_backbone(Some(Backbone::Mlp))
        .with_d_model(8);
    let dev = cpu_device();
    let build = || foresight_policy::trainer::exclusive_init(|| TwinQ::new(&config, &critic, &dev));
    let (target, source) = (build(), build());
    let (old, new) = (parameters_of(&target), parameters_of(&source));
    let blended = parameters_of(&soft_update(target, &source, 0.25));
    let mut differs = false;
    for ((o, n), b) in old.iter().zip(&new).zip(&blended) {
        for ((o, n), b) in o.iter().zip(n).zip(b) {
            assert!(close(*b, 0.75 * o + 0.25 * n, 1e-6));
            differs |= (o - n).abs() > 1e-4;
        }
    }
    assert!(differs, "the two networks should start apart");
}

/// Bandit transitions for the tiny config: context c ~ U[0, 1], a chunk near +1 or -1, reward 1
/// for +1 and 0 for -1, every chunk terminal.
fn bandit(rng: &mut ChaCha8Rng, size: usize, horizon: usize) -> TransitionBatch {
    let draw = |_: f32, rng: &mut ChaCha8Rng| {
        let good = rng.random_bool(0.5) as i32 as f32;
        (2.0 * good - 1.0, good)
    };
    synthetic::terminal_transitions(rng, size, horizon, draw, |level| {
        (level > 0.0) as i32 as f32
    })
}

fn tiny_critic(expectile: f64) -> CriticConfig {
    CriticConfig::new()
        .with_backbone(Some(Backbone::Mlp))
        .with_d_model(32)
        .with_depth(2)
        .with_learning_rate(2e-3)
        .with_target_ema(0.05)
        .with_expectile(expectile)
}

fn context(obs: &[f32]) -> Context {
    let dev = cpu_device();
    Context {
        obs: Tensor::from_data(TensorData::new(obs.to_vec(), [obs.len(), 1]), &dev),
        task: Tensor::from_data(TensorData::new(vec![0i64; obs.len()], [obs.len()]), &dev),
    }
}

fn chunks(levels: &[f32], horizon: usize) -> Tensor<3> {
    let v: Vec<f32> = levels
        .iter()
        .flat_map(|&l| std::iter::repeat_n(l, horizon))
        .collect();
    Tensor::from_data(
        TensorData::new(v, [levels.len(), horizon, 1]),
        &cpu_device(),
    )
}

#[test]
fn iql_critic_ranks_chunks_by_reward_and_v_is_an_upper_expectile() {
    // Q(c, +1) -> 1, Q(c, -1) -> 0. Under the data's 50/50 actions the tau-expectile of Q is
    // tau (0.9 * (1 - v) = 0.1 * v at v = 0.9; 0.5 at tau = 0.5): V must order with tau.
    let config = synthetic::tiny_config(Method::Bc);
    let h = config.horizon;
    let mut v_at = vec![];
    for tau in [0.5, 0.9] {
        let mut iql = IqlTrainer::new(&config, tiny_critic(tau)).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut first = None;
        let mut last = 0.0;
        for _ in 0..500 {
            let s = iql.train_step(&bandit(&mut rng, 64, h)).unwrap();
            first.get_or_insert(s.q_loss);
            last = s.q_loss;
        }
        assert!(last < 0.25 * first.unwrap(), "Q loss {first:?} -> {last}");
        let critic = iql.critic();
        let cs = [0.1f32, 0.5, 0.9];
        let ctx = context(&[0.1, 0.5, 0.9, 0.1, 0.5, 0.9]);
        let q = critic
            .q
            .min(chunks(&[1.0, 1.0, 1.0, -1.0, -1.0, -1.0], h), &ctx)
            .into_data()
            .try_into_vec::<f32>()
            .unwrap();
        for i in 0..cs.len() {
            assert!(
                q[i] > 0.75 && q[i + 3] < 0.25,
                "tau {tau}: Q(+1) {} Q(-1) {}",
                q[i],
                q[i + 3]
            );
        }
        let v = critic
            .v
            .forward(&context(&cs))
            .into_data()
            .try_into_vec::<f32>()
            .unwrap();
        v_at.push(v.iter().sum::<f32>() / v.len() as f32);
    }
    assert!(
        (v_at[0] - 0.5).abs() < 0.15,
        "tau 0.5: V {} should be near 0.5",
        v_at[0]
    );
    assert!(
        v_at[1] > v_at[0] + 0.2 && v_at[1] > 0.7,
        "tau 0.9: V {} should be well above the tau 0.5 V {}",
        v_at[1],
        v_at[0]
    );
}

fn small_transformer() -> PolicyConfig {
    PolicyConfig::new(3, 5, vec!["a".into(), "b".into()])
        .with_horizon(6)
        .with_d_model(32)
        .with_depth(2)
        .with_heads(4)
        .with_nfe(4)
        .with_objective(Method::Bc)
}

fn random_transitions(config: &PolicyConfig, rng: &mut ChaCha8Rng, size: usize) -> TransitionBatch {
    let h = config.horizon;
    let batch = Batch {
        size,
        obs: (0..size * config.obs_dim).map(|_| rng.random()).collect(),
        entry_obs: vec![],
        task: (0..size).map(|i| (i % 2) as i64).collect(),
        actions: (0..size * h * config.action_dim)
            .map(|_| rng.random::<f32>() * 2.0 - 1.0)
            .collect(),
        y: vec![0.0; size],
        success: vec![0.0; size],
        demonstration: vec![0.0; size],
        trained_steps: vec![],
    };
    // Reward: the chunk's mean first action coordinate, so Q depends on the action.
    let reward = (0..size)
        .map(|i| {
            (0..h)
                .map(|k| batch.actions[(i * h + k) * config.action_dim])
                .sum::<f32>()
                / h as f32
        })
        .collect();
    TransitionBatch {
        next_obs: (0..size * config.obs_dim).map(|_| rng.random()).collect(),
        done: (0..size).map(|i| (i % 4 == 0) as i32 as f32).collect(),
        reward,
        batch,
    }
}

fn trained_idql(selection: Selection) -> (IdqlPolicy, Trainer, IdqlConfig) {
    let config = small_transformer();
    let normalizer = Normalizer::identity(config.obs_dim, config.action_dim);
    let mut flow = Trainer::new(config.clone(), normalizer).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let critic_config = CriticConfig::new()
        .with_d_model(32)
        .with_learning_rate(1e-3);
    let mut iql = IqlTrainer::new(&config, critic_config.clone()).unwrap();
    for _ in 0..15 {
        let t = random_transitions(&config, &mut rng, 16);
        flow.train_step(&t.batch).unwrap();
        iql.train_step(&t).unwrap();
    }
    let idql_config = IdqlConfig::new(critic_config).with_selection(selection);
    (
        IdqlPolicy::new(flow.policy(), iql.critic(), idql_config.clone()),
        flow,
        idql_config,
    )
}

#[test]
fn idql_executes_the_max_q_candidate() {
    let (idql, _, _) = trained_idql(Selection::MaxQ);
    let config = idql.flow.config.clone();
    let (h, da) = (config.horizon, config.action_dim);
    let obs = [0.3, -0.2, 0.8, 0.1, 0.5];
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    for k in [2usize, 5, 8] {
        let noise = idql.flow.draw_noise(&mut rng, k);
        let d = idql.decide_with_noise(&obs, 1, &noise, &mut rng).unwrap();
        let cands = idql.candidates(&obs, 1, &noise).unwrap();
        // Each candidate's Q on its own (batch of one), independent of the batched scoring.
        let q: Vec<f32> = (0..k)
            .map(|i| {
                idql.q_values(&obs, 1, cands.clone().narrow(0, i, 1))
                    .unwrap()[0]
            })
            .collect();
        let spread =
            q.iter().cloned().fold(f32::MIN, f32::max) - q.iter().cloned().fold(f32::MAX, f32::min);
        assert!(spread > 1e-5, "candidates should differ in Q: {q:?}");
        for (a, b) in q.iter().zip(&d.scores) {
            assert!(close(*a, *b, 1e-4), "batched {b} vs single {a}");
        }
        let best = select_best(&q);
        assert_eq!(d.chosen, best, "K={k}: Q {q:?}");
        assert!(q.iter().all(|&s| s <= q[d.chosen]));
        let chosen: Vec<f32> = cands
            .narrow(0, best, 1)
            .into_data()
            .try_into_vec::<f32>()
            .unwrap();
        assert_eq!(chosen.len(), h * da);
        for (a, b) in chosen.iter().zip(&d.chunk) {
            assert!(
                close(*a, *b, 1e-5),
                "executed chunk is not the max-Q candidate"
            );
        }
    }
    // K = 1: the one candidate, the critic not run.
    let d = idql.decide_chunk(&obs, 0, 1, &mut rng).unwrap();
    assert_eq!(d.chosen, 0);
    assert!(d.scores.is_empty());
    assert_eq!(d.chunk.len(), h * da);
}

#[test]
fn importance_resampling_follows_exp_beta_q() {
    // exp(beta Q) normalized, hand-computed: Q = [0, ln 2, ln 3 ... ] with beta = 1 gives
    // weights 1 : 2 : 3 -> [1/6, 1/3, 1/2].
    let q = [0.0, 2f32.ln(), 3f32.ln()];
    let p = resample_probabilities(&q, 1.0);
    for (a, b) in p.iter().zip([1.0 / 6.0, 1.0 / 3.0, 0.5]) {
        assert!((a - b).abs() < 1e-6, "{p:?}");
    }
    // beta = 0 is uniform; a large beta is the argmax; non-finite scores never win.
    assert!(
        resample_probabilities(&q, 0.0)
            .iter()
            .all(|&x| (x - 1.0 / 3.0).abs() < 1e-12)
    );
    let p = resample_probabilities(&[0.1, 0.5, f32::NAN, 0.2], 200.0);
    assert!(p[1] > 0.999 && p[2] == 0.0, "{p:?}");
    // Draws follow the probabilities.
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut counts = [0usize; 3];
    let probs = resample_probabilities(&q, 1.0);
    for _ in 0..6000 {
        counts[draw_index(&probs, &mut rng)] += 1;
    }
    for (c, p) in counts.iter().zip(&probs) {
        let f = *c as f64 / 6000.0;
        assert!((f - p).abs() < 0.03, "frequency {f} vs probability {p}");
    }

    // The policy's resampling variant picks among candidates with these weights: with a very
    // large beta it agrees with max-Q on the same candidates.
    let (greedy, _, _) = trained_idql(Selection::MaxQ);
    let mut resampler = greedy.clone();
    resampler.config.selection = Selection::Resample { beta: 1e7 };
    let obs = [0.3, -0.2, 0.8, 0.1, 0.5];
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    for _ in 0..5 {
        let noise = greedy.flow.draw_noise(&mut rng, 6);
        let a = greedy.decide_with_noise(&obs, 0, &noise, &mut rng).unwrap();
        let b = resampler
            .decide_with_noise(&obs, 0, &noise, &mut rng)
            .unwrap();
        assert_eq!(a.chosen, b.chosen);
    }
}

#[test]
fn idql_checkpoint_round_trips() {
    let (idql, flow, idql_config) = trained_idql(Selection::MaxQ);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("idql");
    save_idql(&path, &flow, &idql.critic, &idql_config).unwrap();
    let loaded = load_any_policy(&path).unwrap();
    let AnyPolicy::Idql(loaded) = loaded else {
        panic!("expected an IDQL checkpoint");
    };
    let obs = [0.3, -0.2, 0.8, 0.1, 0.5];
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    let noise = idql.flow.draw_noise(&mut rng, 5);
    let a = idql.decide_with_noise(&obs, 1, &noise, &mut rng).unwrap();
    let b = loaded.decide_with_noise(&obs, 1, &noise, &mut rng).unwrap();
    assert_eq!(a.chosen, b.chosen);
    for (x, y) in a.scores.iter().zip(&b.scores) {
        assert!(close(*x, *y, 1e-6));
    }
    // A corrupted critic file is refused.
    std::fs::write(path.join("critic.bpk"), b"garbage").unwrap();
    let err = load_any_policy(&path).unwrap_err().to_string();
    assert!(err.contains("sha256"), "{err}");
}

#[test]
fn the_idql_actor_is_advantage_weighted_so_k1_is_not_plain_bc() {
    // Appendix B.4: the actor's action loss is weighted by min(M, exp(beta (Q - V))), beta = 1.
    // The data acts +1 (reward 1) or -1 (reward 0) half the time each: plain BC samples both
    // equally, the weighted flow prefers +1 by about exp(1) : 1.
    let config = synthetic::tiny_config(Method::Bc);
    let h = config.horizon;
    let idql = IdqlConfig::new(tiny_critic(0.7));
    assert_eq!((idql.actor_beta, idql.actor_weight_clip), (1.0, 20.0));
    let mut iql = IqlTrainer::new(&config, idql.critic.clone()).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    for _ in 0..400 {
        iql.train_step(&bandit(&mut rng, 64, h)).unwrap();
    }
    let critic = iql.critic();
    let weights = |batch: &Batch| {
        advantage_weights(
            &critic,
            batch,
            h,
            1,
            idql.actor_beta,
            idql.actor_weight_clip,
            &cpu_device(),
        )
        .unwrap()
    };
    // The weights themselves: about e times larger on the rewarded chunks.
    let probe = bandit(&mut rng, 256, h).batch;
    let w = weights(&probe);
    let mean_where = |good: bool| {
        let sel: Vec<f32> = (0..probe.size)
            .filter(|&i| (probe.actions[i * h] > 0.0) == good)
            .map(|i| w[i])
            .collect();
        sel.iter().sum::<f32>() / sel.len() as f32
    };
    let ratio = mean_where(true) / mean_where(false);
    assert!((1.8..4.0).contains(&ratio), "weight ratio {ratio}");

    // Two flows from the same initialization: plain BC and advantage-weighted.
    let dir = tempfile::tempdir().unwrap();
    let start = Trainer::new(config.clone(), synthetic::identity(&config)).unwrap();
    foresight_policy::save_checkpoint(&start, dir.path()).unwrap();
    let mut bc = foresight_policy::load_trainer(dir.path(), None).unwrap();
    let mut aw = foresight_policy::load_trainer(dir.path(), None).unwrap();
    for _ in 0..600 {
        let batch = bandit(&mut rng, 64, h).batch;
        bc.train_step(&batch).unwrap();
        aw.train_step_weighted(&batch, Some(&weights(&batch)))
            .unwrap();
    }
    let mean_action = |flow: &Trainer| {
        let policy = IdqlPolicy::new(flow.policy(), critic.clone(), idql.clone());
        let mut r = ChaCha8Rng::seed_from_u64(5);
        let n = 300;
        let total: f32 = (0..n)
            .map(|i| {
                let c = (i as f32 + 0.5) / n as f32;
                policy.decide(&[c], 0, 1, &mut r).unwrap().chunk[0]
            })
            .sum();
        total / n as f32
    };
    let (m_bc, m_aw) = (mean_action(&bc), mean_action(&aw));
    assert!(
        m_bc.abs() < 0.3,
        "BC should act +1 and -1 alike: mean {m_bc}"
    );
    assert!(
        m_aw > m_bc + 0.25,
        "the weighted actor should prefer the rewarded action at K = 1: {m_aw} vs BC {m_bc}"
    );
}
