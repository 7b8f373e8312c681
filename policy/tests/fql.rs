//! FQL: the one-step student's distillation loss falls on a toy problem while the teacher stays
//! frozen, its Q term moves actions towards higher Q, inference executes the max-Q candidate,
//! and a checkpoint round-trips.

mod synthetic;

use burn::prelude::*;
use foresight_policy::any_policy::{ChunkPolicy, latency_side_by_side, save_fql};
use foresight_policy::critic::{CriticConfig, parameters_of};
use foresight_policy::fql::{FqlConfig, FqlPolicy, FqlTrainer, flow_chunk};
use foresight_policy::model::Context;
use foresight_policy::sampler::select_best;
use foresight_policy::trainer::cpu_device;
use foresight_policy::transitions::TransitionBatch;
use foresight_policy::{AnyPolicy, Backbone, Method, Trainer, load_any_policy};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use synthetic::*;

fn tiny_critic() -> CriticConfig {
    CriticConfig::new()
        .with_backbone(Some(Backbone::Mlp))
        .with_d_model(32)
        .with_depth(2)
        .with_learning_rate(2e-3)
        .with_target_ema(0.05)
}

/// Every chunk terminal with reward `reward(level)`, the chunk's action level drawn by `level`.
fn transitions(
    rng: &mut ChaCha8Rng,
    size: usize,
    horizon: usize,
    level: impl Fn(f32, &mut ChaCha8Rng) -> f32,
    reward: impl Fn(f32) -> f32,
) -> TransitionBatch {
    terminal_transitions(rng, size, horizon, |c, rng| (level(c, rng), 0.0), reward)
}

fn bimodal(c: f32, rng: &mut ChaCha8Rng) -> f32 {
    if rng.random::<f32>() < c { 1.0 } else { -1.0 }
}

fn half_half(_: f32, rng: &mut ChaCha8Rng) -> f32 {
    if rng.random_bool(0.5) { 1.0 } else { -1.0 }
}

fn uniform(_: f32, rng: &mut ChaCha8Rng) -> f32 {
    rng.random::<f32>() * 2.0 - 1.0
}

/// A BC teacher on chunks whose level is drawn by `level`.
fn teacher(steps: usize, level: fn(f32, &mut ChaCha8Rng) -> f32) -> Trainer {
    let config = tiny_config(Method::Bc);
    let mut t = Trainer::new(config.clone(), identity(&config)).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(21);
    for _ in 0..steps {
        let b = transitions(&mut rng, 128, config.horizon, level, |_| 0.0);
        t.train_step(&b.batch).unwrap();
    }
    t
}

fn contexts(n: usize) -> Context {
    let dev = cpu_device();
    let obs: Vec<f32> = (0..n).map(|i| (i as f32 + 0.5) / n as f32).collect();
    Context {
        obs: Tensor::from_data(TensorData::new(obs, [n, 1]), &dev),
        task: Tensor::from_data(TensorData::new(vec![0i64; n], [n]), &dev),
    }
}

fn noise(rng: &mut ChaCha8Rng, n: usize, h: usize) -> Tensor<3> {
    let v: Vec<f32> = (0..n * h * 2)
        .map(|_| rng.sample::<f32, _>(StandardNormal))
        .collect();
    Tensor::from_data(TensorData::new(v, [n, h, 2]), &cpu_device())
}

fn mean_student_action(policy: &FqlPolicy, z: Tensor<3>, ctx: &Context) -> f32 {
    let a = flow_chunk(&policy.student, z, ctx, policy.fql.student_steps)
        .into_data()
        .try_into_vec::<f32>()
        .unwrap();
    a.iter().sum::<f32>() / a.len() as f32
}

#[test]
fn the_distillation_sub_batch_is_the_batch_head_or_all_of_it() {
    let config = FqlConfig::new(tiny_critic());
    assert_eq!(config.distill_chunks(128), 32, "the default sub-batch");
    assert_eq!(config.distill_chunks(20), 20, "never more than the batch");
    assert_eq!(
        config.with_distill_batch(0).distill_chunks(128),
        128,
        "0: all"
    );
}

#[test]
fn distillation_loss_falls_and_the_teacher_stays_frozen() {
    // The teacher maps noise onto the two modes +-1 in 20 Euler steps; the student starts as the
    // teacher used with one step (close to the conditional mean 0) and must learn the map, from
    // a distillation term estimated on 16 of each batch's 64 chunks.
    let bc = teacher(1000, half_half);
    let config = FqlConfig::new(tiny_critic())
        .with_distill_batch(16)
        .with_alpha_q(0.0)
        .with_alpha_bc(0.0)
        .with_alpha_distill(1.0)
        .with_student_learning_rate(1e-3);
    let mut fql = FqlTrainer::new(&bc.policy(), config).unwrap();
    let teacher_before = parameters_of(&fql.teacher);
    let h = fql.policy_config.horizon;
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let mut losses = vec![];
    for _ in 0..500 {
        let t = transitions(&mut rng, 64, h, half_half, |_| 0.0);
        losses.push(fql.train_step(&t).unwrap().distill_loss);
    }
    let first = losses[..10].iter().sum::<f32>() / 10.0;
    let last = losses[losses.len() - 10..].iter().sum::<f32>() / 10.0;
    println!("distillation loss {first} -> {last}");
    assert!(
        first > 0.05,
        "the toy should start with a real gap to the teacher, got {first}"
    );
    assert!(
        last < 0.5 * first,
        "distillation loss should fall by half: {first} -> {last}"
    );
    assert_eq!(
        parameters_of(&fql.teacher),
        teacher_before,
        "the teacher must stay frozen"
    );
    // And the student's one-step chunks are now close to the teacher's 20-step ones.
    let ctx = contexts(32);
    let z = noise(&mut rng, 32, h);
    let policy = fql.policy();
    let student = flow_chunk(&policy.student, z.clone(), &ctx, policy.fql.student_steps)
        .into_data()
        .try_into_vec::<f32>()
        .unwrap();
    let teacher = flow_chunk(&fql.teacher, z, &ctx, 20)
        .into_data()
        .try_into_vec::<f32>()
        .unwrap();
    let gap = student
        .iter()
        .zip(&teacher)
        .map(|(a, b)| (a - b).powi(2))
        .sum::<f32>()
        / student.len() as f32;
    assert!(gap < 0.5 * first, "held-out gap {gap} vs initial {first}");
}

#[test]
fn a_few_step_student_starts_nearer_its_teacher_than_a_one_step_one() {
    // The untrained student is the teacher's network: integrated with 4 Euler steps it lands
    // near the teacher's 20-step chunks on the two modes +-1; with one step it lands near
    // their mean 0, which is no action of either mode.
    let bc = teacher(1000, half_half);
    let fql = FqlTrainer::new(&bc.policy(), FqlConfig::new(tiny_critic())).unwrap();
    assert_eq!(
        fql.config.student_steps, 1,
        "the default student: FQL's one step"
    );
    let h = fql.policy_config.horizon;
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let ctx = contexts(64);
    let z = noise(&mut rng, 64, h);
    let host = |t: Tensor<3>| t.into_data().try_into_vec::<f32>().unwrap();
    let teacher = host(flow_chunk(&fql.teacher, z.clone(), &ctx, 20));
    let gap = |steps: usize| {
        let student = host(flow_chunk(&fql.policy().student, z.clone(), &ctx, steps));
        student
            .iter()
            .zip(&teacher)
            .map(|(a, b)| (a - b).powi(2))
            .sum::<f32>()
            / student.len() as f32
    };
    let (one, four) = (gap(1), gap(4));
    println!("gap to the teacher: 1 step {one}, 4 steps {four}");
    assert!(
        four < 0.5 * one,
        "4 steps should halve the 1-step gap: {one} -> {four}"
    );
}

#[test]
fn q_term_moves_student_actions_towards_higher_q() {
    // Reward = the chunk's action level (data levels uniform in [-1, 1], mean 0), so Q increases
    // with the action. Both runs anchor the student to the data (alpha_BC = 1); one adds the Q
    // term. With Q ~ a and the |Q| normalization the two balance near a = 1 / sqrt(2 alpha_BC)
    // ~ 0.7: the Q run's actions must move up and stay bounded; the anchored run's must end near
    // the data mean.
    let bc = teacher(100, uniform);
    let h = bc.config.horizon;
    let mut finals = vec![];
    for alpha_q in [1.0, 0.0] {
        let config = FqlConfig::new(tiny_critic())
            .with_alpha_q(alpha_q)
            .with_alpha_bc(1.0)
            .with_alpha_distill(0.0)
            .with_student_learning_rate(2e-3);
        let mut fql = FqlTrainer::new(&bc.policy(), config).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let ctx = contexts(32);
        let z = noise(&mut ChaCha8Rng::seed_from_u64(1), 32, h);
        let before = mean_student_action(&fql.policy(), z.clone(), &ctx);
        for _ in 0..400 {
            let t = transitions(&mut rng, 64, h, uniform, |a| a);
            fql.train_step(&t).unwrap();
        }
        let policy = fql.policy();
        let after = mean_student_action(&policy, z, &ctx);
        // The critic learned the reward's direction.
        let qs: Vec<f32> = [-0.8f32, 0.8]
            .iter()
            .map(|&l| {
                let chunk = Tensor::<3>::from_data(
                    TensorData::new(vec![l; 32 * h], [32, h, 1]),
                    &cpu_device(),
                );
                let q = policy
                    .q
                    .min(chunk, &ctx)
                    .into_data()
                    .try_into_vec::<f32>()
                    .unwrap();
                q.iter().sum::<f32>() / q.len() as f32
            })
            .collect();
        assert!(
            qs[1] > qs[0] + 0.8,
            "Q(+0.8) {} vs Q(-0.8) {}",
            qs[1],
            qs[0]
        );
        finals.push((before, after));
    }
    let (q_before, q_after) = finals[0];
    let (bc_before, bc_after) = finals[1];
    println!("with the Q term: {q_before} -> {q_after}; anchor only: {bc_before} -> {bc_after}");
    assert!(
        q_after > q_before + 0.3 && q_after < 2.0,
        "Q term: mean action {q_before} -> {q_after} should rise, held by the anchor"
    );
    assert!(
        bc_after.abs() < 0.2,
        "anchor only: mean action {bc_before} -> {bc_after} should end near the data mean 0"
    );
    assert!(q_after > bc_after + 0.3);
}

#[test]
fn fql_executes_the_max_q_candidate_and_round_trips() {
    let bc = teacher(50, bimodal);
    let mut fql = FqlTrainer::new(&bc.policy(), FqlConfig::new(tiny_critic())).unwrap();
    let h = fql.policy_config.horizon;
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    for _ in 0..30 {
        let t = transitions(&mut rng, 32, h, uniform, |a| a);
        fql.train_step(&t).unwrap();
    }
    let policy = fql.policy();
    let obs = [0.4];
    for k in [2usize, 5] {
        let noise: Vec<f32> = (0..k * policy.endpoint_len())
            .map(|_| rng.sample::<f32, _>(StandardNormal))
            .collect();
        let d = policy.decide_with_noise(&obs, 0, &noise).unwrap();
        let cands = policy.candidates(&obs, 0, &noise).unwrap();
        let q: Vec<f32> = (0..k)
            .map(|i| {
                let one = cands.clone().narrow(0, i, 1);
                let ctx = Context {
                    obs: Tensor::from_data(TensorData::new(vec![0.4f32], [1, 1]), &cpu_device()),
                    task: Tensor::from_data(TensorData::new(vec![0i64], [1]), &cpu_device()),
                };
                policy
                    .q
                    .min(one, &ctx)
                    .into_data()
                    .try_into_vec::<f32>()
                    .unwrap()[0]
            })
            .collect();
        assert_eq!(d.chosen, select_best(&q), "Q {q:?}");
        for (a, b) in q.iter().zip(&d.scores) {
            assert!((a - b).abs() < 1e-4);
        }
        let chosen = cands
            .narrow(0, d.chosen, 1)
            .into_data()
            .try_into_vec::<f32>()
            .unwrap();
        for (a, b) in chosen.iter().zip(&d.chunk) {
            assert!((a - b).abs() < 1e-5);
        }
    }
    // K = 1 runs the student once and no critic.
    let d = policy.decide_chunk(&obs, 0, 1, &mut rng).unwrap();
    assert!(d.scores.is_empty() && d.chunk.len() == h);

    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("fql");
    save_fql(&path, &bc, &policy.student, &policy.q, &policy.fql).unwrap();
    let AnyPolicy::Fql(loaded) = load_any_policy(&path).unwrap() else {
        panic!("expected an FQL checkpoint");
    };
    let noise: Vec<f32> = (0..4 * policy.endpoint_len())
        .map(|_| rng.sample::<f32, _>(StandardNormal))
        .collect();
    let a = policy.decide_with_noise(&obs, 0, &noise).unwrap();
    let b = loaded.decide_with_noise(&obs, 0, &noise).unwrap();
    assert_eq!(a.chosen, b.chosen);
    for (x, y) in a.chunk.iter().zip(&b.chunk) {
        assert!((x - y).abs() < 1e-6);
    }
    let fql_any = AnyPolicy::Fql(loaded);
    let counts = fql_any.parameter_counts();
    assert!(counts.critic > 0 && counts.policy > 0 && counts.training_only > counts.critic);
    assert!(fql_any.as_foresight().is_none());

    // Side-by-side latency: one entry per policy and K, every round counted once.
    let ff = AnyPolicy::ForesightFlow(bc.policy());
    assert!(ff.as_foresight().is_some());
    let lat = latency_side_by_side(&[&ff, &fql_any], &obs, 0, &[1, 3], 1, 4, &mut rng).unwrap();
    assert_eq!(lat.len(), 2);
    for per_k in &lat {
        assert_eq!(per_k.iter().map(|l| l.k).collect::<Vec<_>>(), vec![1, 3]);
        for l in per_k {
            assert_eq!(l.samples, 4);
            assert!(l.median_ms > 0.0 && l.p90_ms >= l.median_ms);
        }
    }
}
