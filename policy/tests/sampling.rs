//! Best-of-K selection and checkpoints, on the default transformer backbone (checkpoints on
//! the residual MLP too).

use foresight_policy::sampler::select_best;
use foresight_policy::{
    Normalizer, PolicyConfig, Trainer, WeightsBlob, load_policy, load_trainer, save_checkpoint,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn small_transformer() -> PolicyConfig {
    PolicyConfig::new(4, 6, vec!["a".into(), "b".into()])
        .with_horizon(8)
        .with_d_model(32)
        .with_depth(2)
        .with_heads(4)
        .with_nfe(4)
}

fn random_batch(
    config: &PolicyConfig,
    rng: &mut ChaCha8Rng,
    size: usize,
) -> foresight_policy::Batch {
    let h = config.horizon;
    foresight_policy::Batch {
        size,
        obs: (0..size * config.obs_dim)
            .map(|_| rng.random::<f32>())
            .collect(),
        entry_obs: vec![],
        task: (0..size).map(|i| (i % 2) as i64).collect(),
        actions: (0..size * h * config.action_dim)
            .map(|_| rng.random::<f32>() * 2.0 - 1.0)
            .collect(),
        y: (0..size).map(|i| (i % 3 == 0) as i32 as f32).collect(),
        success: (0..size).map(|i| (i % 3 == 0) as i32 as f32).collect(),
        demonstration: vec![0.0; size],
        trained_steps: vec![],
    }
}

fn trained(config: &PolicyConfig, steps: usize) -> Trainer {
    let mut t = Trainer::new(
        config.clone(),
        Normalizer::identity(config.obs_dim, config.action_dim),
    )
    .unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    for _ in 0..steps {
        let b = random_batch(config, &mut rng, 16);
        t.train_step(&b).unwrap();
    }
    t
}

#[test]
fn best_of_k_returns_the_argmax_potential_candidate() {
    let config = small_transformer();
    let policy = trained(&config, 20).policy();
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let obs = [0.1, 0.5, -0.3, 0.9, 0.0, 0.2];
    for k in [2usize, 5, 8] {
        let noise = policy.draw_noise(&mut rng, k);
        let d = policy.decide_with_noise(&obs, 1, &noise).unwrap();
        assert_eq!(d.scores.len(), k);
        // Recompute every candidate's mean potential from the endpoints of the same noise.
        let ends = policy
            .sample_endpoints(&obs, 1, &noise)
            .unwrap()
            .into_data()
            .try_into_vec::<f32>()
            .unwrap();
        let t = config.action_dim + 1;
        let means: Vec<f32> = ends
            .chunks(config.horizon * t)
            .map(|c| c.chunks(t).map(|tok| tok[t - 1]).sum::<f32>() / config.horizon as f32)
            .collect();
        for (a, b) in means.iter().zip(&d.scores) {
            assert!((a - b).abs() < 1e-5, "score {b} vs mean potential {a}");
        }
        let best = means
            .iter()
            .enumerate()
            .max_by(|a, b| a.1.total_cmp(b.1))
            .unwrap()
            .0;
        assert_eq!(
            d.chosen, best,
            "chose {} but the max-potential candidate is {best}",
            d.chosen
        );
        assert!(d.scores.iter().all(|&s| s <= d.scores[d.chosen]));
        assert_eq!(d.potential.len(), config.horizon);
        assert_eq!(d.chunk.len(), config.horizon * config.action_dim);
    }
    assert_eq!(select_best(&[0.1, f32::NAN, 0.3, 0.3]), 2);
}

#[test]
fn k_equal_one_is_plain_sampling_from_the_same_noise() {
    let config = small_transformer();
    let policy = trained(&config, 10).policy();
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let obs = [0.3, -0.5, 0.2, 0.1, 0.0, 1.0];
    let noise = policy.draw_noise(&mut rng, 1);
    let d = policy.decide_with_noise(&obs, 0, &noise).unwrap();
    let ends = policy
        .sample_endpoints(&obs, 0, &noise)
        .unwrap()
        .into_data()
        .try_into_vec::<f32>()
        .unwrap();
    let t = config.action_dim + 1;
    let actions: Vec<f32> = ends
        .chunks(t)
        .flat_map(|tok| tok[..t - 1].to_vec())
        .collect();
    assert_eq!(d.chosen, 0);
    assert_eq!(
        d.chunk, actions,
        "K = 1 must return the plain sample (identity normalizer)"
    );
}

/// The residual MLP trunk at the same small size.
fn small_residual_mlp() -> PolicyConfig {
    small_transformer().with_backbone(foresight_policy::Backbone::ResidualMlp)
}

#[test]
fn checkpoint_round_trip_gives_bit_identical_samples_and_resumes_training_exactly() {
    for config in [small_transformer(), small_residual_mlp()] {
        checkpoint_round_trip(config);
    }
}

fn checkpoint_round_trip(config: PolicyConfig) {
    let mut t = trained(&config, 15);
    let dir = tempfile::tempdir().unwrap();
    let ckpt = dir.path().join("ckpt");
    let manifest = save_checkpoint(&t, &ckpt).unwrap();
    assert_eq!(manifest.step, 15);

    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let obs = [0.3, -0.5, 0.2, 0.1, 0.0, 1.0];
    let noise = t.policy().draw_noise(&mut rng, 4);
    let before = t.policy().decide_with_noise(&obs, 1, &noise).unwrap();
    let after = load_policy(&ckpt, Some(&config))
        .unwrap()
        .decide_with_noise(&obs, 1, &noise)
        .unwrap();
    assert_eq!(
        before, after,
        "a loaded checkpoint must sample bit-identically"
    );

    // The weights blob actors receive decodes to the same policy.
    let blob = WeightsBlob::from_policy(&t.policy()).unwrap();
    let from_blob = blob
        .into_policy(Some(&config))
        .unwrap()
        .decide_with_noise(&obs, 1, &noise)
        .unwrap();
    assert_eq!(before, from_blob);

    // A crash while a newer checkpoint replaces this one leaves it beside the target as
    // `<dir>.prev`; loading finds it there.
    std::fs::rename(&ckpt, dir.path().join("ckpt.prev")).unwrap();
    let crashed = load_policy(&ckpt, Some(&config))
        .unwrap()
        .decide_with_noise(&obs, 1, &noise)
        .unwrap();
    assert_eq!(before, crashed);
    save_checkpoint(&t, &ckpt).unwrap();
    assert!(
        !dir.path().join("ckpt.prev").exists(),
        "the previous checkpoint is removed once the new one is in place"
    );

    // Resume: the same next steps from the original and the restored trainer.
    let mut resumed = load_trainer(&ckpt, Some(&config)).unwrap();
    assert_eq!(resumed.step, 15);
    let mut r1 = ChaCha8Rng::seed_from_u64(77);
    let mut r2 = ChaCha8Rng::seed_from_u64(77);
    for _ in 0..3 {
        let s1 = t.train_step(&random_batch(&config, &mut r1, 16)).unwrap();
        let s2 = resumed
            .train_step(&random_batch(&config, &mut r2, 16))
            .unwrap();
        assert_eq!(s1, s2, "resumed training diverged");
    }
}

#[test]
fn corrupt_or_mismatched_checkpoints_give_clear_errors() {
    let config = small_transformer();
    let t = trained(&config, 2);
    let dir = tempfile::tempdir().unwrap();
    let ckpt = dir.path().join("ckpt");
    save_checkpoint(&t, &ckpt).unwrap();

    // Another architecture: the error names both shapes.
    let other = config.clone().with_d_model(64);
    let err = load_policy(&ckpt, Some(&other)).unwrap_err().to_string();
    assert!(
        err.contains("d_model=32") && err.contains("d_model=64"),
        "{err}"
    );

    // A flipped byte in the weights.
    let model = ckpt.join("model.bpk");
    let mut bytes = std::fs::read(&model).unwrap();
    let mid = bytes.len() / 2;
    bytes[mid] ^= 0xff;
    std::fs::write(&model, &bytes).unwrap();
    let err = load_policy(&ckpt, None).unwrap_err().to_string();
    assert!(
        err.contains("corrupt checkpoint") && err.contains("model.bpk"),
        "{err}"
    );

    // A truncated file.
    std::fs::write(&model, &bytes[..bytes.len() / 3]).unwrap();
    assert!(load_trainer(&ckpt, None).is_err());

    // Not a checkpoint at all.
    let err = load_policy(dir.path(), None).unwrap_err().to_string();
    assert!(err.contains("not a checkpoint"), "{err}");

    // A tampered weights blob is refused, and so are non-finite weights.
    let mut blob = WeightsBlob::from_policy(&t.policy()).unwrap();
    blob.model[10] ^= 1;
    assert!(
        blob.into_policy(None)
            .unwrap_err()
            .to_string()
            .contains("checksum")
    );

    let mut poisoned = t.policy();
    poisoned.model.potential_head.bias = Some(burn::module::Param::from_tensor(
        burn::tensor::Tensor::full([1], f32::NAN, &poisoned.device),
    ));
    let blob = WeightsBlob::from_policy(&poisoned).unwrap();
    let err = blob.into_policy(None).unwrap_err().to_string();
    assert!(err.contains("non-finite"), "{err}");
}

#[test]
fn parameter_counts_are_reported() {
    let config = PolicyConfig::new(10, 48, vec!["x".into()]);
    let t = Trainer::new(config.clone(), Normalizer::identity(48, 10)).unwrap();
    let (total, head) = foresight_policy::parameter_counts(&t.model);
    assert_eq!(
        head,
        config.d_model + 1,
        "the potential head is d_model -> 1 with a bias"
    );
    assert!(total > 100 * head);
    // The residual MLP's heads read its narrow per-step features, never wider than the trunk.
    let config = config.with_backbone(foresight_policy::Backbone::ResidualMlp);
    for (d_model, width) in [
        (512, foresight_policy::model::RESIDUAL_TOKEN_WIDTH),
        (16, 16),
    ] {
        let config = config.clone().with_d_model(d_model);
        let t = Trainer::new(config, Normalizer::identity(48, 10)).unwrap();
        let (_, head) = foresight_policy::parameter_counts(&t.model);
        assert_eq!(head, width + 1, "d_model {d_model}");
    }
}

/// `AnyPolicy::set_noise_scale` is what `eval --noise-scale` and `dataset rollouts
/// --noise-scale` call: at noise scale 0 every draw is the same chunk, at the trained 1 they
/// differ, and a scale the config refuses changes nothing.
#[test]
fn the_noise_scale_set_through_any_policy_is_the_one_that_acts() {
    use foresight_policy::{AnyPolicy, ChunkPolicy};
    let config = small_transformer();
    let mut policy = AnyPolicy::ForesightFlow(trained(&config, 5).policy());
    let obs = [0.1, 0.5, -0.3, 0.9, 0.0, 0.2];
    let draw = |p: &AnyPolicy, seed: u64| {
        p.decide_chunk(&obs, 0, 1, &mut ChaCha8Rng::seed_from_u64(seed))
            .unwrap()
            .chunk
    };
    assert_ne!(
        draw(&policy, 1),
        draw(&policy, 2),
        "noise scale 1 draws differ"
    );
    let err = policy.set_noise_scale(-1.0).unwrap_err().to_string();
    assert!(err.contains("noise_scale"), "{err}");
    assert_eq!(policy.config().noise_scale, 1.0);
    policy.set_noise_scale(0.0).unwrap();
    assert_eq!(policy.config().noise_scale, 0.0);
    assert_eq!(
        draw(&policy, 1),
        draw(&policy, 2),
        "noise scale 0 is deterministic"
    );
}
