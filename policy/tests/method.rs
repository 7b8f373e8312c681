//! Tests that fail when the method is wrong: the boundary identity (Thm A.1), value
//! hallucination under coupled weighting (A.4), the decoupled gradient, and the AWR weight.

mod synthetic;

use burn::prelude::*;
use foresight_policy::baseline::{advantage, baseline_value, boundary_estimate};
use foresight_policy::flow::{cfm_target, interpolate};
use foresight_policy::loss::{
    awr_weight, clip_fraction, coupled_loss, decoupled_loss, velocity_errors,
};
use foresight_policy::model::{Context, VelocityField};
use foresight_policy::trainer::cpu_device;
use foresight_policy::{Method, PolicyConfig, PotentialCoupling, Trainer};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use synthetic::*;

/// One-step estimates x0 + v(x0, 0, c), one noise draw per context: [n][H * 2] values.
fn one_step_at(trainer: &Trainer, contexts: &[f32], rng: &mut ChaCha8Rng) -> Vec<Vec<f32>> {
    let policy = trainer.policy();
    let dev = policy.device.clone();
    let h = policy.config.horizon;
    let n = contexts.len();
    let ctx = Context {
        obs: Tensor::from_data(TensorData::new(contexts.to_vec(), [n, 1]), &dev),
        task: Tensor::from_data(TensorData::new(vec![0i64; n], [n]), &dev),
    };
    let x0: Vec<f32> = (0..n * h * 2)
        .map(|_| rng.sample::<f32, _>(rand_distr::StandardNormal))
        .collect();
    let x0 = Tensor::<3>::from_data(TensorData::new(x0, [n, h, 2]), &dev);
    let cond = policy.model.encode(&ctx);
    let x1_hat = boundary_estimate(&policy.model, x0, cond, 1);
    x1_hat
        .into_data()
        .try_into_vec::<f32>()
        .unwrap()
        .chunks(h * 2)
        .map(|r| r.to_vec())
        .collect()
}

fn one_step_estimates(trainer: &Trainer, c: f32, n: usize, rng: &mut ChaCha8Rng) -> Vec<Vec<f32>> {
    one_step_at(trainer, &vec![c; n], rng)
}

fn mean(v: &[f32]) -> f32 {
    v.iter().sum::<f32>() / v.len() as f32
}

fn std(v: &[f32]) -> f32 {
    let m = mean(v);
    (v.iter().map(|x| (x - m).powi(2)).sum::<f32>() / v.len() as f32).sqrt()
}

/// Worst errors over five contexts of the one-step estimate x0 + v(x0, 0, c) of a model of
/// `config` trained on the mixture with P(Y = 1 | c) = 0.2 + 0.6 c: (action vs E[a | c],
/// potential vs P(Y = 1 | c), spread over x0).
fn boundary_errors(config: PolicyConfig) -> (f32, f32, f32) {
    let p = |c: f32| 0.2 + 0.6 * c;
    let mut trainer = Trainer::new(config.clone(), identity(&config)).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    for step in 0..5000 {
        // A short anneal at the end: the identity holds at the optimum, so get close to it.
        if step == 3500 {
            trainer.config.learning_rate = 2e-4;
        }
        let batch = mixture_batch(&mut rng, 256, config.horizon, p);
        trainer.train_step(&batch).unwrap();
    }
    let mut worst = (0.0f32, 0.0f32, 0.0f32);
    for c in [0.1f32, 0.3, 0.5, 0.7, 0.9] {
        let est = one_step_estimates(&trainer, c, 256, &mut rng);
        let actions: Vec<f32> = est.iter().flat_map(|r| [r[0], r[2]]).collect();
        let potentials: Vec<f32> = est.iter().map(|r| (r[1] + r[3]) / 2.0).collect();
        let action_err = (mean(&actions) - (2.0 * c - 1.0)).abs();
        let potential_err = (mean(&potentials) - p(c)).abs();
        let spread = std(&actions).max(std(&potentials));
        eprintln!(
            "c={c}: E[a|c] err {action_err:.3}, P(Y|c) err {potential_err:.3}, spread over x0 {spread:.3}"
        );
        worst = (
            worst.0.max(action_err),
            worst.1.max(potential_err),
            worst.2.max(spread),
        );
    }
    worst
}

fn assert_boundary_identity(worst: (f32, f32, f32)) {
    assert!(
        worst.0 < 0.12,
        "one-step action estimate misses E[a|c] by {:.3}",
        worst.0
    );
    assert!(
        worst.1 < 0.08,
        "one-step potential misses P(Y=1|c) by {:.3}",
        worst.1
    );
    // The raw data spread of x1 is 1 (two modes at +-1); the estimate must not follow x0.
    assert!(
        worst.2 < 0.15,
        "one-step estimate depends on x0: std {:.3}",
        worst.2
    );
}

#[test]
fn boundary_identity_recovers_conditional_mean_and_success_probability() {
    // Thm A.1: at the optimum, x0 + v(x0, 0, c) = E[x1 | c] for every x0, and its potential
    // part is P(Y = 1 | c). Here E[a | c] = 2c - 1 and P(Y = 1 | c) = 0.2 + 0.6 c.
    assert_boundary_identity(boundary_errors(tiny_config(Method::Cfm)));
}

#[test]
fn a_read_out_potential_keeps_the_boundary_identity_and_never_reaches_the_actions() {
    let config = tiny_config(Method::Cfm).with_potential_coupling(PotentialCoupling::Readout);
    // The actions' velocity does not read the potential coordinate: two inputs that differ
    // only there give the same output, the potential's velocity included.
    let dev = cpu_device();
    let model = foresight_policy::trainer::exclusive_init(|| VelocityField::new(&config, &dev));
    let ctx = Context {
        obs: Tensor::from_data(TensorData::new(vec![0.3f32, 0.8], [2, 1]), &dev),
        task: Tensor::from_data(TensorData::new(vec![0i64, 0], [2]), &dev),
    };
    let sigma = Tensor::<1>::from_data(TensorData::new(vec![0.4f32, 0.7], [2]), &dev);
    let with_s = |s: f32| {
        let x = vec![0.2f32, s, -0.5, s, 0.9, s, 0.1, s];
        let x = Tensor::<3>::from_data(TensorData::new(x, [2, 2, 2]), &dev);
        model
            .forward(x, sigma.clone(), &ctx)
            .into_data()
            .try_into_vec::<f32>()
            .unwrap()
    };
    assert_eq!(
        with_s(0.0),
        with_s(1.7),
        "the trunk read the potential coordinate"
    );
    // And the one-step estimate of its potential is P(Y = 1 | c), free of the noise.
    assert_boundary_identity(boundary_errors(config));
}

/// Mean one-step baseline V_hat on failure-labelled samples of a fresh batch, and the true
/// success rate at those samples' contexts.
fn potential_on_failures(
    trainer: &Trainer,
    p: impl Fn(f32) -> f32 + Copy,
    rng: &mut ChaCha8Rng,
) -> (f32, f32) {
    let batch = mixed_quality_batch(rng, 1024, trainer.config.horizon, p, None);
    let failures: Vec<f32> = (0..batch.size)
        .filter(|&i| batch.y[i] < 0.5)
        .map(|i| batch.obs[i])
        .collect();
    let est = one_step_at(trainer, &failures, rng);
    let predicted: Vec<f32> = est.iter().map(|r| (r[1] + r[3]) / 2.0).collect();
    let truth: Vec<f32> = failures.iter().map(|&c| p(c)).collect();
    (mean(&predicted), mean(&truth))
}

#[test]
fn coupled_weighting_hallucinates_value_on_failures_decoupled_stays_calibrated() {
    // Appendix A.4. Start from a model that over-rates everything (trained on all-success
    // labels), then train each mode for the same steps on the true mixed labels.
    let p = |c: f32| 0.2 + 0.3 * c;
    let base = tiny_config(Method::Cfm);
    let mut optimist = Trainer::new(base.clone(), identity(&base)).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    for _ in 0..600 {
        let batch = mixed_quality_batch(&mut rng, 256, base.horizon, p, Some(1.0));
        optimist.train_step(&batch).unwrap();
    }
    let (start, truth) = potential_on_failures(&optimist, p, &mut rng);
    assert!(
        start > 0.85,
        "the starting model should over-rate failures, got {start:.3}"
    );

    let dir = tempfile::tempdir().unwrap();
    foresight_policy::save_checkpoint(&optimist, dir.path()).unwrap();
    let mut finals = vec![];
    for mode in [Method::Coupled, Method::Decoupled] {
        let mut t = foresight_policy::load_trainer(dir.path(), None).unwrap();
        t.config.objective = mode;
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for _ in 0..1500 {
            let batch = mixed_quality_batch(&mut rng, 256, base.horizon, p, None);
            t.train_step(&batch).unwrap();
        }
        let (v, truth_here) = potential_on_failures(&t, p, &mut rng);
        eprintln!(
            "{mode:?}: mean predicted potential on failures {v:.3} (true rate {truth_here:.3})"
        );
        finals.push(v);
    }
    let (coupled, decoupled) = (finals[0], finals[1]);
    assert!(
        (decoupled - truth).abs() < 0.1,
        "decoupled potential on failures {decoupled:.3} vs true rate {truth:.3}"
    );
    assert!(
        coupled > decoupled + 0.25,
        "coupled {coupled:.3} should hallucinate well above decoupled {decoupled:.3}"
    );
}

/// Gradient of the potential head's weight for one over-rated failure sample.
fn potential_head_grad(mode: Method) -> (f32, f32) {
    let mut config = tiny_config(mode);
    config.tau = 0.05;
    let dev = cpu_device().autodiff();
    let mut model =
        foresight_policy::trainer::seeded_init(&dev, 11, || VelocityField::new(&config, &dev));
    // Make the model over-rate: the potential velocity is biased so V_hat ~ 1.5 for y = 0.
    model.potential_head.bias = Some(burn::module::Param::from_tensor(Tensor::full(
        [1],
        1.5,
        &dev,
    )));
    let ctx = Context {
        obs: Tensor::from_data(TensorData::new(vec![0.3f32], [1, 1]), &dev),
        task: Tensor::from_data(TensorData::new(vec![0i64], [1]), &dev),
    };
    let x0 = Tensor::<3>::from_data(
        TensorData::new(vec![0.1f32, -0.2, 0.05, 0.1], [1, 2, 2]),
        &dev,
    );
    let x1 = Tensor::<3>::from_data(
        TensorData::new(vec![-1.0f32, 0.0, -1.0, 0.0], [1, 2, 2]),
        &dev,
    );
    // The baseline pass runs on the plain device: no gradient can reach it.
    let plain = model.valid();
    let pdev = cpu_device();
    let ctx_plain = Context {
        obs: Tensor::from_data(TensorData::new(vec![0.3f32], [1, 1]), &pdev),
        task: Tensor::from_data(TensorData::new(vec![0i64], [1]), &pdev),
    };
    let x0_plain = Tensor::<3>::from_data(x0.to_data(), &pdev);
    let y = Tensor::<1>::from_data(TensorData::new(vec![0.0f32], [1]), &pdev);
    let cond = plain.encode(&ctx_plain);
    let v_hat = baseline_value(boundary_estimate(&plain, x0_plain, cond, 1));
    let w = awr_weight(advantage(y, v_hat), config.tau, config.clip_m);
    let w_val = w.clone().into_data().try_into_vec::<f32>().unwrap()[0];
    let w = Tensor::<1>::from_data(w.into_data(), &dev);
    let sigma = Tensor::<1>::from_data(TensorData::new(vec![0.5f32], [1]), &dev);
    let v = model.forward(
        interpolate(x0.clone(), x1.clone(), sigma.clone()),
        sigma,
        &ctx,
    );
    let (ea, es) = velocity_errors(v, cfm_target(x0, x1));
    let terms = match mode {
        Method::Coupled => coupled_loss(ea, es, w),
        _ => decoupled_loss(ea, es, w),
    };
    let grads = terms.total.backward();
    let g = model
        .potential_head
        .weight
        .val()
        .grad(&grads)
        .expect("potential head has a gradient");
    let norm = g
        .powi_scalar(2)
        .sum()
        .sqrt()
        .into_data()
        .try_into_vec::<f32>()
        .unwrap()[0];
    (norm, w_val)
}

#[test]
fn potential_head_keeps_its_gradient_on_masked_failures_only_when_decoupled() {
    let (decoupled, w) = potential_head_grad(Method::Decoupled);
    let (coupled, w2) = potential_head_grad(Method::Coupled);
    assert!(
        w < 1e-6 && w2 < 1e-6,
        "the over-rated failure should get w ~ 0, got {w}, {w2}"
    );
    eprintln!(
        "potential-head grad norm: decoupled {decoupled:.3e}, coupled {coupled:.3e} (w = {w:.2e})"
    );
    assert!(
        decoupled > 1e-3,
        "decoupled potential-head gradient vanished: {decoupled}"
    );
    assert!(
        coupled < decoupled * 1e-4,
        "coupled potential-head gradient should be masked: {coupled} vs {decoupled}"
    );
}

#[test]
fn awr_weight_is_clipped_exponential_of_advantage() {
    let dev = cpu_device();
    let a = vec![-2.0f32, -0.3, 0.0, 0.3, 0.5, 0.9, 1.0, 3.0];
    let (tau, m) = (0.3, 20.0);
    let w = awr_weight(
        Tensor::<1>::from_data(TensorData::new(a.clone(), [a.len()]), &dev),
        tau,
        m,
    )
    .into_data()
    .try_into_vec::<f32>()
    .unwrap();
    for (ai, wi) in a.iter().zip(&w) {
        let expected = ((*ai as f64 / tau).exp()).min(m) as f32;
        assert!(
            (wi - expected).abs() <= 1e-5 * expected.max(1.0),
            "w({ai}) = {wi}, expected {expected}"
        );
    }
    // exp(0.9/0.3) = 20.09 > 20, exp(1/0.3) and exp(10) clip: 3 of 8.
    assert_eq!(clip_fraction(&w, m), 3.0 / 8.0);
    assert_eq!(clip_fraction(&[1.0, 2.0], m), 0.0);
}

/// The first step's loss terms of a fresh trainer with `rollout_action_weight` = `rollout` and
/// `demonstration_potential_weight` = `demo` on a batch whose chunks are all rollouts
/// (`demonstration` = 0) or all demonstrations.
fn first_step_terms(rollout: f64, demo: f64, demonstrations: bool) -> (f32, f32) {
    let config = tiny_config(Method::Decoupled)
        .with_rollout_action_weight(rollout)
        .with_demonstration_potential_weight(demo);
    let mut trainer = Trainer::new(config.clone(), identity(&config)).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let mut batch = mixture_batch(&mut rng, 64, config.horizon, |c| c);
    batch.demonstration = vec![if demonstrations { 1.0 } else { 0.0 }; batch.size];
    let stats = trainer.train_step(&batch).unwrap();
    (stats.action_loss, stats.potential_loss)
}

#[test]
fn the_source_weights_scale_their_own_term_of_their_own_chunks_and_nothing_else() {
    let (full, potential_full) = first_step_terms(1.0, 1.0, false);
    let (half, potential_half) = first_step_terms(0.5, 1.0, false);
    let (none, potential_none) = first_step_terms(0.0, 1.0, false);
    assert!(
        full > 1e-3,
        "the unscaled action term should be positive: {full}"
    );
    assert!(
        (half - 0.5 * full).abs() < 1e-4 * full,
        "weight 0.5 should halve the rollouts' action term: {half} vs {full}"
    );
    assert_eq!(none, 0.0, "weight 0 leaves the rollouts no action term");
    assert_eq!(
        potential_full, potential_half,
        "the potential term is not scaled"
    );
    assert_eq!(
        potential_full, potential_none,
        "the potential term is not scaled"
    );
    let (demos, demo_potential) = first_step_terms(0.0, 1.0, true);
    assert_eq!(demos, full, "demonstrations keep their whole action term");
    // The demonstrations' potential weight: their potential term only, never a rollout's.
    let (demos_half, demo_potential_half) = first_step_terms(1.0, 0.5, true);
    assert_eq!(demos_half, full, "the action term is not scaled");
    assert!(
        (demo_potential_half - 0.5 * demo_potential).abs() < 1e-4 * demo_potential,
        "weight 0.5 should halve the demonstrations' potential term: {demo_potential_half} vs \
         {demo_potential}"
    );
    let (_, rollout_potential) = first_step_terms(1.0, 0.0, false);
    assert_eq!(
        rollout_potential, potential_full,
        "rollouts keep their potential term"
    );
    for bad in [
        tiny_config(Method::Decoupled).with_rollout_action_weight(1.5),
        tiny_config(Method::Decoupled).with_demonstration_potential_weight(-0.1),
    ] {
        let err = bad.validate().unwrap_err().to_string();
        assert!(err.contains("_weight` must be in [0, 1]"), "{err}");
    }
}

/// Largest change of the action velocity on fixed inputs over 20 steps with the actions
/// untrained (rollouts only, weight 0), so only the potential's loss can move the network.
fn action_drift_from_potential_loss(shape: impl Fn(PolicyConfig) -> PolicyConfig) -> f32 {
    action_drift_from_potential_loss_on(false, shape)
}

/// [`action_drift_from_potential_loss`] on batches of demonstrations (`demonstrations`) or of
/// rollouts.
fn action_drift_from_potential_loss_on(
    demonstrations: bool,
    shape: impl Fn(PolicyConfig) -> PolicyConfig,
) -> f32 {
    let config = shape(
        tiny_config(Method::Decoupled)
            .with_rollout_action_weight(0.0)
            .with_ema_decay(0.0),
    );
    let mut trainer = Trainer::new(config.clone(), identity(&config)).unwrap();
    let action_velocity = |trainer: &Trainer| -> Vec<f32> {
        let policy = trainer.policy();
        let dev = policy.device.clone();
        let n = 8;
        let ctx = Context {
            obs: Tensor::from_data(TensorData::new(vec![0.4f32; n], [n, 1]), &dev),
            task: Tensor::from_data(TensorData::new(vec![0i64; n], [n]), &dev),
        };
        let x: Vec<f32> = (0..n * 2 * 2).map(|i| (i as f32 * 0.37).sin()).collect();
        let x = Tensor::<3>::from_data(TensorData::new(x, [n, 2, 2]), &dev);
        let sigma = Tensor::<1>::from_data(TensorData::new(vec![0.3f32; n], [n]), &dev);
        let v = policy.model.forward(x, sigma, &ctx);
        v.narrow(2, 0, 1).into_data().try_into_vec::<f32>().unwrap()
    };
    let before = action_velocity(&trainer);
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    for _ in 0..20 {
        let mut batch = mixture_batch(&mut rng, 64, config.horizon, |c| c);
        batch.demonstration = vec![if demonstrations { 1.0 } else { 0.0 }; batch.size];
        let stats = trainer.train_step(&batch).unwrap();
        assert!(stats.potential_loss > 0.0);
    }
    let after = action_velocity(&trainer);
    max_abs_diff(&before, &after)
}

#[test]
fn with_both_action_weights_zero_demonstrations_move_no_action_either() {
    // The same 20 steps, every chunk a demonstration: only the demonstrations' action weight
    // can keep the action velocity where it was.
    let drift = |demo_action: f64| {
        action_drift_from_potential_loss_on(true, |c| {
            c.with_potential_coupling(PotentialCoupling::Separate)
                .with_potential_width(32)
                .with_demonstration_action_weight(demo_action)
        })
    };
    let (trained, frozen) = (drift(1.0), drift(0.0));
    assert!(
        trained > 1e-3,
        "demonstrations at weight 1 should train the actions: {trained}"
    );
    assert!(
        frozen < 1e-5,
        "at weight 0 the demonstrations should leave the actions as they were: {frozen}"
    );
    let err = tiny_config(Method::Decoupled)
        .with_demonstration_action_weight(2.0)
        .validate()
        .unwrap_err()
        .to_string();
    assert!(err.contains("demonstration_action_weight"), "{err}");
}

#[test]
fn a_potential_that_trains_its_head_only_leaves_the_action_model_unchanged() {
    let shared = action_drift_from_potential_loss(|c| c);
    let head_only = action_drift_from_potential_loss(|c| c.with_potential_trains_trunk(false));
    let own_trunk = action_drift_from_potential_loss(|c| {
        c.with_potential_coupling(PotentialCoupling::Separate)
            .with_potential_width(32)
    });
    eprintln!(
        "action-velocity drift from the potential's loss: shared {shared:.2e}, head only \
         {head_only:.2e}, own trunk {own_trunk:.2e}"
    );
    assert!(
        shared > 1e-3,
        "with a shared trunk the potential's loss should move the actions: {shared}"
    );
    assert!(
        head_only < 1e-5,
        "with the potential on its own head the actions should not move: {head_only}"
    );
    assert!(
        own_trunk < 1e-5,
        "with the potential on its own trunk the actions should not move: {own_trunk}"
    );
}

/// A tiny BC policy after 50 steps on the mixture, as a base to fine-tune from.
fn bc_base(seed: u64) -> foresight_policy::Policy {
    let config = tiny_config(Method::Bc);
    let mut base = Trainer::new(config.clone(), identity(&config)).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    for _ in 0..50 {
        let batch = mixture_batch(&mut rng, 64, config.horizon, |c| c);
        base.train_step(&batch).unwrap();
    }
    base.policy()
}

#[test]
fn a_potential_trunk_fine_tuned_from_a_joint_base_takes_over_the_bases_actions() {
    let base = bc_base(4);
    let config = tiny_config(Method::Decoupled)
        .with_potential_coupling(PotentialCoupling::Separate)
        .with_potential_width(32);
    let tuned = foresight_policy::fine_tune_trainer(config.clone(), &base)
        .unwrap()
        .policy();
    assert!(tuned.model.potential_trunk.is_some());
    // Same noise, same context: the actions the two generate are the same chunk.
    let noise: Vec<f32> = (0..3 * tuned.endpoint_len())
        .map(|i| ((i as f32) * 0.61).sin())
        .collect();
    let actions = |p: &foresight_policy::Policy| -> Vec<f32> {
        let x = p.sample_endpoints(&[0.35], 0, &noise).unwrap();
        let [_, _, t] = x.dims();
        x.narrow(2, 0, t - 1)
            .into_data()
            .try_into_vec::<f32>()
            .unwrap()
    };
    let (from_base, from_tuned) = (actions(&base), actions(&tuned));
    let worst = max_abs_diff(&from_base, &from_tuned);
    assert!(
        worst < 1e-5,
        "the fine-tuned actions differ from the base's by {worst}"
    );
}

#[test]
fn a_fine_tunes_acting_average_starts_warm_and_stays_near_the_base() {
    let base = bc_base(5);
    // One fine-tune at a rate that moves the raw weights far; it acts with the weights' EMA
    // (decay 0.999) of that same path, so the comparison does not hang on the batches' noise.
    let config = tiny_config(Method::Bc)
        .with_learning_rate(1e-2)
        .with_ema_decay(0.999);
    let mut tuned = foresight_policy::fine_tune_trainer(config.clone(), &base).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(6);
    for _ in 0..10 {
        let batch = mixture_batch(&mut rng, 64, config.horizon, |c| c);
        tuned.train_step(&batch).unwrap();
    }
    assert_eq!(
        tuned.ema_age,
        foresight_policy::checkpoint::WARM_EMA_AGE + 10
    );
    let (averaged, raw) = (tuned.policy(), tuned.raw_policy());
    let noise: Vec<f32> = (0..3 * base.endpoint_len())
        .map(|i| ((i as f32) * 0.37).cos())
        .collect();
    let actions = |p: &foresight_policy::Policy| -> Vec<f32> {
        p.sample_endpoints(&[0.35], 0, &noise)
            .unwrap()
            .into_data()
            .try_into_vec::<f32>()
            .unwrap()
    };
    let from_base = actions(&base);
    let off = |p: &foresight_policy::Policy| -> f32 {
        actions(p)
            .iter()
            .zip(&from_base)
            .map(|(a, b)| (a - b).abs())
            .sum()
    };
    let (off_raw, off_averaged) = (off(&raw), off(&averaged));
    // 10 updates at rate 1 - 0.999 move the average about 1 % of the way the raw weights
    // went; the warm-up decay of a fresh average (0.1 .. 0.53 over 10 steps) would follow them.
    assert!(off_raw > 1e-3, "the raw weights did not move: {off_raw}");
    assert!(
        off_averaged < 0.05 * off_raw,
        "the acting average moved {off_averaged} against the raw weights' {off_raw}"
    );
}

#[test]
fn the_normalized_weights_give_every_context_the_total_weight_one_or_its_potential() {
    // Z(c) = E_{y ~ Bernoulli(V)}[w]: over the two outcomes, the normalized weights average 1
    // at every V, and within a context success : failure stays exp(1 / tau).
    let dev = cpu_device();
    let (tau, m) = (0.3, 20.0);
    let vs = [0.0f32, 0.05, 0.3, 0.5, 0.9, 1.0];
    let v = Tensor::<1>::from_data(TensorData::new(vs.to_vec(), [vs.len()]), &dev);
    let z = foresight_policy::loss::awr_partition(v.clone(), tau, m)
        .into_data()
        .try_into_vec::<f32>()
        .unwrap();
    let w_of = |y: f32| {
        let y = Tensor::<1>::full([vs.len()], y, &dev);
        awr_weight(advantage(y, v.clone()), tau, m)
            .into_data()
            .try_into_vec::<f32>()
            .unwrap()
    };
    let (win, lose) = (w_of(1.0), w_of(0.0));
    for i in 0..vs.len() {
        let p = vs[i];
        let mean = p * win[i] / z[i] + (1.0 - p) * lose[i] / z[i];
        assert!((mean - 1.0).abs() < 1e-5, "V = {p}: E[w / Z] = {mean}");
        // `Success` gives the context its success potential as its total weight instead.
        let mass = p * (p * win[i] / z[i]) + (1.0 - p) * (p * lose[i] / z[i]);
        assert!((mass - p).abs() < 1e-5, "V = {p}: E[w V / Z] = {mass}");
        let ratio = win[i] / lose[i];
        let want = ((1.0 / tau).exp() as f32).min(m as f32 / lose[i]);
        assert!(
            (ratio - want).abs() / want < 1e-4,
            "V = {p}: {ratio} vs {want}"
        );
    }
    // Unnormalized, a hard context weighs more than an easy one: the shift Z removes.
    assert!(z[2] > 2.5 * z[4], "Z(0.3) = {}, Z(0.9) = {}", z[2], z[4]);
    // An estimate outside [0, 1] is read at the nearest bound.
    let out = Tensor::<1>::from_data(TensorData::new(vec![-0.2f32, 1.3], [2]), &dev);
    let z_out = foresight_policy::loss::awr_partition(out, tau, m)
        .into_data()
        .try_into_vec::<f32>()
        .unwrap();
    assert!((z_out[0] - z[0]).abs() < 1e-6 && (z_out[1] - z[5]).abs() < 1e-6);
}
