//! The base policy (`foresight pretrain`) at a tiny size: it writes base.json and a loadable
//! checkpoint, a second `ensure_base` reuses it without training, other settings retrain it;
//! a method fine-tuned from it starts from its weights and keeps its normalizer, in
//! `pretrain::fine_tune` and in the learner's offline phase (`init_checkpoint`).

use foresight_learner::config::{LearnerConfig, default_model};
use foresight_learner::interface::{EnvInterface, policy_config};
use foresight_learner::pretrain::{
    BASE_FILE, BASE_SEED_BASE, PretrainSettings, ensure_base, fine_tune, read_base_info,
};
use foresight_learner::service::prepare;
use foresight_policy::PolicyConfig;
use foresight_policy::{Method, WeightsBlob, load_policy};
use rand::SeedableRng;
use rand::rngs::StdRng;
use std::path::Path;

const TASK: &str = "cube_stack";

fn env() -> EnvInterface {
    let specs = foresight_sim::TASKS
        .iter()
        .map(|t| foresight_sim::spec(t))
        .collect::<anyhow::Result<Vec<_>>>()
        .unwrap();
    EnvInterface::from_specs(&specs).unwrap()
}

fn tiny_model() -> PolicyConfig {
    default_model()
        .with_d_model(16)
        .with_depth(1)
        .with_heads(2)
        .with_horizon(4)
        .with_nfe(2)
        .with_warmup_steps(2)
}

fn tiny_settings() -> PretrainSettings {
    PretrainSettings {
        steps: 20,
        experts_per_task: 3,
        tasks: vec![TASK.into()],
        batch_size: 8,
        model: tiny_model(),
        threads: 2,
        ..PretrainSettings::default()
    }
}

fn mtime(p: &Path) -> std::time::SystemTime {
    std::fs::metadata(p).unwrap().modified().unwrap()
}

#[test]
fn pretrain_writes_a_base_and_ensure_base_reuses_it() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("base");
    let settings = tiny_settings();
    let env = env();
    let steps_seen = std::sync::Mutex::new(Vec::new());
    let base = ensure_base(&dir, &settings, &env, &|p| {
        if let foresight_learner::pretrain::PretrainProgress::Train(s, _) = p {
            steps_seen.lock().unwrap().push(s.step);
        }
    })
    .unwrap();
    assert!(base.trained);
    assert_eq!(*steps_seen.lock().unwrap(), (1..=20).collect::<Vec<u64>>());
    let info = read_base_info(&dir).unwrap().expect("base.json");
    assert_eq!(info.content_hash, base.info.content_hash);
    assert_eq!(info.policy, base.info.policy);
    assert_eq!(info.suite_version, foresight_sim::SUITE_VERSION);
    assert_eq!(
        (
            info.settings.steps,
            info.settings.experts_per_task,
            info.episodes
        ),
        (20, 3, 3)
    );
    assert_eq!(info.settings.seed_base, BASE_SEED_BASE);
    assert_eq!(info.settings.batch_size, 8);
    assert_eq!(info.settings.model.objective, Method::Bc);
    assert_eq!(info.settings.model.d_model, 16);
    assert!(info.final_loss.is_finite() && info.final_loss > 0.0);
    assert!(info.wall_s > 0.0 && info.chunks > 0);
    // The checkpoint loads: a BC policy that knows every task of the suite.
    let policy = load_policy(&dir, None).unwrap();
    assert_eq!(policy.config.objective, Method::Bc);
    assert_eq!(policy.config.tasks.len(), foresight_sim::TASKS.len());
    assert_eq!(policy.config.decay_steps, 20 - 2);
    assert!(base.summary().starts_with("pretrained 20 steps in"));

    // The same settings again: reused, nothing written.
    let (json, manifest) = (dir.join(BASE_FILE), dir.join("manifest.json"));
    let before = (mtime(&json), mtime(&manifest));
    let again = ensure_base(&dir, &settings, &env, &|_| panic!("must not train")).unwrap();
    assert!(!again.trained);
    assert_eq!(again.info, info);
    assert_eq!((mtime(&json), mtime(&manifest)), before);
    assert!(again.summary().starts_with("cached: 20 steps"));
    // A base.json of an older build, which named the objective `loss_mode`: the same base.
    let mut older: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    let model = older["model"].as_object_mut().unwrap();
    let objective = model.remove("objective").unwrap();
    model.insert("loss_mode".into(), objective);
    std::fs::write(&json, serde_json::to_vec_pretty(&older).unwrap()).unwrap();
    assert_eq!(read_base_info(&dir).unwrap(), Some(info.clone()));
    // The noise scale is inference only: still the same base.
    let mut noisier = settings.clone();
    noisier.model.noise_scale = 0.9;
    assert!(!ensure_base(&dir, &noisier, &env, &|_| {}).unwrap().trained);
    // Nor the AWR temperature, which weights nothing in BC.
    let mut softer = settings.clone();
    softer.model.tau = 10.0;
    assert!(!ensure_base(&dir, &softer, &env, &|_| {}).unwrap().trained);

    // Other settings (more steps): trained again, in place.
    let longer = PretrainSettings {
        steps: 21,
        ..settings.clone()
    };
    let retrained = ensure_base(&dir, &longer, &env, &|_| {}).unwrap();
    assert!(retrained.trained);
    assert_eq!(read_base_info(&dir).unwrap().unwrap().settings.steps, 21);
}

#[test]
fn a_method_fine_tuned_from_the_base_starts_from_it() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("base");
    let env = env();
    ensure_base(&dir, &tiny_settings(), &env, &|_| {}).unwrap();
    let base = load_policy(&dir, None).unwrap();
    let obs = foresight_sim::expert_episode(TASK, 7).steps[5].obs.clone();
    let task = base.config.task_index(TASK).unwrap();

    let learner = LearnerConfig {
        model: tiny_model(),
        fine_tune_learning_rate: 2e-4,
        offline_steps: 50,
        init_checkpoint: Some(dir.clone()),
        ..LearnerConfig::default()
    };
    let config = policy_config(&learner, base.config.obs_dim, base.config.action_dim, &env);
    // fine-tuning runs at its own rate; the base trained at `learning_rate`
    assert_eq!(config.learning_rate, 2e-4);
    assert_eq!(base.config.learning_rate, tiny_model().learning_rate);
    for mode in [Method::Bc, Method::FilteredBc, Method::Decoupled] {
        let trainer = fine_tune(
            config.clone().with_objective(mode).with_seed(11),
            &base,
            &dir,
        )
        .unwrap();
        // The method's own objective, seed and schedule, from step 0, with the base's
        // normalizer and weights.
        assert_eq!(trainer.config.objective, mode);
        assert_eq!(trainer.config.seed, 11);
        assert_eq!(trainer.config.decay_steps, 50 - 2);
        assert_eq!(trainer.step, 0);
        assert_eq!(trainer.normalizer, base.normalizer);
        let policy = trainer.policy();
        assert_eq!(
            WeightsBlob::from_policy(&policy).unwrap().model,
            WeightsBlob::from_policy(&base).unwrap().model,
            "{mode:?}: the acting weights are the base's"
        );
        assert_eq!(
            WeightsBlob::from_policy(&trainer.raw_policy())
                .unwrap()
                .model,
            WeightsBlob::from_policy(&base).unwrap().model,
            "{mode:?}: the trained weights are the base's"
        );
        if !mode.has_potential() {
            // The same decision for the same observation and noise, before any step.
            let noise = base.draw_noise(&mut StdRng::seed_from_u64(3), 2);
            let a = base.decide_with_noise(&obs, task, &noise).unwrap();
            let b = policy.decide_with_noise(&obs, task, &noise).unwrap();
            assert_eq!(a.chunk, b.chunk, "{mode:?}");
        }
    }

    // A base that does not fit (another network) is refused with the fix named.
    let other = policy_config(
        &LearnerConfig {
            model: tiny_model().with_d_model(32),
            ..learner.clone()
        },
        base.config.obs_dim,
        base.config.action_dim,
        &env,
    );
    let err = fine_tune(other, &base, &dir).err().unwrap().to_string();
    assert!(
        err.contains("d_model=16") && err.contains("d_model=32"),
        "{err}"
    );
    assert!(
        err.contains("foresight pretrain") && err.contains("--no-base"),
        "{err}"
    );
    let narrower = policy_config(
        &learner,
        base.config.obs_dim - 1,
        base.config.action_dim,
        &env,
    );
    let err = fine_tune(narrower, &base, &dir).err().unwrap().to_string();
    assert!(err.contains("obs_dim"), "{err}");
}

#[test]
fn the_learner_fine_tunes_from_an_init_checkpoint() {
    let tmp = tempfile::tempdir().unwrap();
    let base_dir = tmp.path().join("base");
    let env = env();
    ensure_base(&base_dir, &tiny_settings(), &env, &|_| {}).unwrap();
    let base = load_policy(&base_dir, None).unwrap();
    let data = tmp.path().join("data");
    foresight_sim::generate_dataset(
        &data,
        &foresight_sim::DatasetConfig {
            expert: 1,
            autonomous: 1,
            tasks: vec![TASK.into()],
            threads: 2,
            resume: false,
            draw: 0,
        },
        |_, _| {},
    )
    .unwrap();
    let cfg = LearnerConfig {
        dataset_dir: data,
        run_dir: tmp.path().join("run"),
        init_checkpoint: Some(base_dir.clone()),
        offline_steps: 3,
        batch_size: 8,
        model: tiny_model(),
        ..LearnerConfig::default()
    };
    let mut steps = Vec::new();
    let (trainer, _) = prepare(&cfg, &env, None, &mut |s| steps.push(s.step)).unwrap();
    // From step 0 with the learner's own objective, not the base's 20 BC steps.
    assert_eq!(steps, vec![1, 2, 3]);
    assert_eq!(trainer.config.objective, Method::Decoupled);
    assert_eq!(trainer.normalizer, base.normalizer);
    // The learner's checkpoint now exists; a restart resumes from it, not from the base.
    let (resumed, _) = prepare(&cfg, &env, None, &mut |_| panic!("no steps left")).unwrap();
    assert_eq!(resumed.step, 3);
}

#[test]
fn with_no_offline_phase_a_fine_tune_trains_at_the_online_rate() {
    let learner = |offline_steps: u64, decay_steps: u64| LearnerConfig {
        init_checkpoint: Some("base".into()),
        offline_steps,
        model: tiny_model()
            .with_min_lr_ratio(0.1)
            .with_decay_steps(decay_steps),
        fine_tune_learning_rate: 1e-3,
        ..LearnerConfig::default()
    };
    let rate_at = |cfg: &LearnerConfig, step: u64| {
        policy_config(
            cfg,
            foresight_sim::OBS_DIM,
            foresight_sim::ACTION_DIM,
            &env(),
        )
        .learning_rate_at(step)
    };
    // an offline phase decays from the peak to the online rate, where online training stays
    let with_offline = learner(1000, 0);
    assert!((rate_at(&with_offline, 2) - 1e-3).abs() < 1e-9);
    assert!((rate_at(&with_offline, 5000) - 1e-4).abs() < 1e-9);
    // without one, training starts online at that rate (after the warm-up), not at the peak
    let online_only = learner(0, 0);
    assert!((rate_at(&online_only, 10) - 1e-4).abs() < 1e-9);
    assert!((rate_at(&online_only, 5000) - 1e-4).abs() < 1e-9);
    // a decay of its own is the user's schedule, from the peak
    assert!((rate_at(&learner(0, 100), 2) - 1e-3).abs() < 1e-9);
}
