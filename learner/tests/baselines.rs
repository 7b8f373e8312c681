//! The learner's methods end to end on a tiny labeled dataset: each of ForesightFlow
//! (decoupled), IDQL and FQL trains, reports its stages and parameter counts, saves a checkpoint
//! that loads back as the same method, and decides at K = 1 and K = 3; the `[baselines]`
//! settings nest IDQL's and FQL's configs and load from TOML, the environment and flags.

use foresight_common::{Episode, EpisodeSource, EpisodeStep, StageEvent, StageEventKind};
use foresight_learner::baselines::train_method;
use foresight_learner::config::BaselineSettings;
use foresight_learner::config::LearnerConfig;
use foresight_learner::offline::fit_normalizer;
use foresight_policy::any_policy::checkpoint_method;
use foresight_policy::critic::CriticConfig;
use foresight_policy::{
    Backbone, ChunkPolicy, Method, NormalizationMode, PolicyConfig, load_any_policy,
};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

/// `n` episodes of 30 steps with two stages; every other one completes both.
fn episodes(n: usize) -> Vec<Episode> {
    let mut rng = StdRng::seed_from_u64(4);
    (0..n)
        .map(|i| {
            let success = i % 2 == 0;
            let mut events = vec![
                StageEvent {
                    step: 0,
                    stage: 0,
                    kind: StageEventKind::Entered,
                },
                StageEvent {
                    step: 12,
                    stage: 0,
                    kind: StageEventKind::Completed,
                },
            ];
            if success {
                events.push(StageEvent {
                    step: 29,
                    stage: 1,
                    kind: StageEventKind::Completed,
                });
            }
            let mut ep = Episode {
                schema_version: foresight_common::EPISODE_SCHEMA_VERSION,
                id: format!("ep{i}"),
                task: "t".into(),
                instruction: String::new(),
                seed: i as u64,
                source: EpisodeSource::Expert,
                control_hz: 10.0,
                num_stages: 2,
                steps: (0..30)
                    .map(|_| EpisodeStep {
                        obs: (0..3).map(|_| rng.random::<f32>()).collect(),
                        action: (0..2).map(|_| rng.random::<f32>() * 2.0 - 1.0).collect(),
                        privileged: vec![],
                    })
                    .collect(),
                stage_events: events,
                decisions: vec![],
                labels: None,
            };
            foresight_labeler::label_in_place(&mut ep, None).unwrap();
            assert!(ep.labels.is_some());
            ep
        })
        .collect()
}

#[test]
fn every_method_trains_saves_loads_and_decides() {
    let eps = episodes(6);
    let config = PolicyConfig::new(2, 3, vec!["t".into()])
        .with_horizon(4)
        .with_d_model(16)
        .with_depth(1)
        .with_heads(2)
        .with_nfe(2)
        .with_normalization(NormalizationMode::Quantile);
    let normalizer = fit_normalizer(&eps, &config).unwrap();
    let mut settings = BaselineSettings::default();
    settings.fql.teacher_nfe = 2;
    let dir = tempfile::tempdir().unwrap();
    let mut critic_params = vec![];
    for method in [Method::Decoupled, Method::Idql, Method::Fql] {
        let mut seen = vec![];
        let trained = train_method(
            method,
            &config,
            &normalizer,
            &eps,
            &settings,
            3,
            2,
            8,
            None,
            &mut |phase, step, loss| {
                assert!(loss.is_finite(), "{phase} step {step}: loss {loss}");
                seen.push(phase.to_string());
            },
        )
        .unwrap();
        let report = &trained.report;
        let want: &[&str] = match method {
            Method::Idql => &["iql_critic", "idql_actor"],
            Method::Fql => &["bc_teacher", "fql_student_critic"],
            flow => &[flow.slug()],
        };
        let names: Vec<&str> = report.phases.iter().map(|p| p.name.as_str()).collect();
        assert_eq!(names, want);
        assert_eq!(
            seen.len() as u64,
            report.phases.iter().map(|p| p.steps).sum::<u64>()
        );
        assert!(report.phases.iter().all(|p| p.seconds > 0.0));
        critic_params.push(report.params.critic);

        let path = dir.path().join(method.slug());
        trained.save(&path).unwrap();
        let loaded = load_any_policy(&path).unwrap();
        assert_eq!(loaded.method(), method);
        assert_eq!(checkpoint_method(&path).unwrap(), method);
        // The flow trained with the method's objective (BC inside IDQL and FQL).
        assert_eq!(trained.flow.config.objective, method.flow_objective());
        assert_eq!(loaded.parameter_counts(), report.params);
        let mut rng = StdRng::seed_from_u64(1);
        let obs = [0.2, 0.4, 0.6];
        for k in [1usize, 3] {
            let d = loaded.decide_chunk(&obs, 0, k, &mut rng).unwrap();
            assert_eq!(d.chunk.len(), 4 * 2);
            assert!(d.chosen < k && d.chunk.iter().all(|a| a.is_finite()));
        }
    }
    // ForesightFlow's "critic" is the potential head (d_model + 1); the separate critics are
    // whole networks.
    assert_eq!(critic_params[0], 16 + 1);
    assert!(critic_params[1] > 100 * critic_params[0]);
    assert!(critic_params[2] > 100 * critic_params[0]);
}

#[test]
fn the_baselines_settings_nest_the_idql_and_fql_configs() {
    let cfg: LearnerConfig = serde_json::from_str(
        r#"{"baselines": {"idql": {"selection": {"kind": "resample", "beta": 2.0}}}}"#,
    )
    .unwrap();
    let policy = PolicyConfig::new(2, 3, vec!["t".into()]);
    let idql = cfg.baselines.idql_config(&policy);
    assert_eq!(
        idql.selection,
        foresight_policy::idql::Selection::Resample { beta: 2.0 }
    );
    // The keys left out keep their defaults, the paper's constants.
    let defaults = BaselineSettings::default();
    assert_eq!(idql.actor_beta, defaults.idql.actor_beta);
    assert_eq!(cfg.baselines.fql, defaults.fql);
    // The critic follows the policy's backbone unless set, as it did with the flat keys.
    assert_eq!(idql.critic.backbone, Some(policy.backbone));
    assert_eq!(
        (idql.critic.d_model, idql.critic.depth, idql.critic.heads),
        (policy.d_model, policy.depth, policy.heads)
    );
    assert_eq!(idql.critic.mlp_ratio, policy.mlp_ratio);
    let mlp = policy.clone().with_backbone(Backbone::ResidualMlp);
    let fql = cfg.baselines.fql_config(&mlp);
    assert_eq!(fql.critic.backbone, Some(Backbone::ResidualMlp));
    assert_eq!(fql.critic.heads, 1);
    // What the flat keys set before: the same configs.
    let c = CriticConfig::new();
    assert_eq!(
        (
            fql.critic.learning_rate,
            fql.critic.expectile,
            fql.critic.gamma
        ),
        (c.learning_rate, c.expectile, c.gamma)
    );
    assert_eq!(fql.critic.target_ema, c.target_ema);
    // The learner trains no baseline itself: no `method` key, and the old flat keys are gone.
    assert!(serde_json::from_str::<LearnerConfig>(r#"{"method": "idql"}"#).is_err());
    assert!(serde_json::from_str::<LearnerConfig>(r#"{"baselines": {"idql_beta": 0.5}}"#).is_err());
    assert_eq!("FQL".parse::<Method>().unwrap(), Method::Fql);
}

#[test]
fn a_learner_toml_overriding_baselines_knobs_round_trips() {
    use foresight_common::config::{ServiceArgs, load_from, to_toml};
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("learner.toml");
    std::fs::write(
        &file,
        "[baselines]\ncritic_steps = 7\n\
         [baselines.idql]\nactor_beta = 0.5\nselection = { kind = \"resample\", beta = 2.0 }\n\
         [baselines.idql.critic]\nd_model = 24\nbackbone = \"mlp\"\n\
         [baselines.fql]\nalpha_bc = 2.5\n[baselines.fql.critic]\ndepth = 1\n",
    )
    .unwrap();
    let args = ServiceArgs {
        config: Some(file.clone()),
        ..ServiceArgs::default()
    };
    let cfg: LearnerConfig = load_from(&args, &[]).unwrap();
    let b = &cfg.baselines;
    assert_eq!(b.critic_steps, 7);
    assert_eq!(b.idql.actor_beta, 0.5);
    assert_eq!(
        b.idql.selection,
        foresight_policy::idql::Selection::Resample { beta: 2.0 }
    );
    assert_eq!(
        (b.idql.critic.d_model, b.idql.critic.backbone),
        (24, Some(Backbone::Mlp))
    );
    assert_eq!((b.fql.alpha_bc, b.fql.critic.depth), (2.5, 1));
    // What the file leaves out keeps its one default.
    let defaults = BaselineSettings::default();
    assert_eq!(b.idql.actor_weight_clip, defaults.idql.actor_weight_clip);
    assert_eq!(b.idql.critic.depth, 0);
    assert_eq!(b.fql.critic.backbone, None);
    assert_eq!(b.fql.alpha_distill, defaults.fql.alpha_distill);
    // The environment and flags reach every nested knob, over the file.
    let env = vec![
        (
            "FORESIGHT_LEARNER__BASELINES__IDQL__ACTOR_WEIGHT_CLIP".to_string(),
            "10".to_string(),
        ),
        (
            "FORESIGHT_LEARNER__BASELINES__FQL__CRITIC__GAMMA".to_string(),
            "0.9".to_string(),
        ),
    ];
    let flags = ServiceArgs {
        set: vec![
            "baselines.fql.normalize_q=false".into(),
            "baselines.idql.critic.weight_decay=0.001".into(),
        ],
        ..args.clone()
    };
    let cfg: LearnerConfig = load_from(&flags, &env).unwrap();
    let b = &cfg.baselines;
    assert_eq!(b.idql.actor_weight_clip, 10.0);
    assert_eq!(b.fql.critic.gamma, 0.9);
    assert!(!b.fql.normalize_q);
    assert_eq!(b.idql.critic.weight_decay, 0.001);
    assert_eq!(b.idql.actor_beta, 0.5);
    // `--print-config` renders it, and the rendering loads back to the same config.
    let text = to_toml(&cfg);
    assert!(!text.starts_with("# cannot render"), "{text}");
    assert!(text.contains("[baselines.idql.critic]"), "{text}");
    let back = dir.path().join("back.toml");
    std::fs::write(&back, &text).unwrap();
    let again: LearnerConfig = load_from(
        &ServiceArgs {
            config: Some(back),
            ..ServiceArgs::default()
        },
        &[],
    )
    .unwrap();
    assert_eq!(again, cfg);
    // A misspelt knob is refused by name, with the keys of its table.
    for (key, listed) in [
        ("baselines.idql.actor_bta", "actor_beta"),
        ("baselines.fql.critic.gama", "gamma"),
    ] {
        let e = load_from::<LearnerConfig>(
            &ServiceArgs {
                set: vec![format!("{key}=1")],
                ..args.clone()
            },
            &[],
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains(&format!("`{key}`")) && e.contains(listed), "{e}");
    }
}

#[test]
fn the_normalizer_fits_anchored_dims_on_chunk_relative_targets() {
    use foresight_policy::normalize::Stats;
    let eps = episodes(4);
    let h = 4;
    let config = PolicyConfig::new(2, 3, vec!["t".into()])
        .with_horizon(h)
        .with_action_anchors(vec![[1, 2]]);
    let fitted = fit_normalizer(&eps, &config).unwrap();
    let plain = fit_normalizer(&eps, &config.clone().with_action_anchors(vec![]))
        .unwrap()
        .action;
    let mut rel = Vec::new();
    for ep in &eps {
        let n = ep.steps.len();
        for t in 0..n {
            for k in 0..h {
                rel.push(ep.steps[(t + k).min(n - 1)].action[1] - ep.steps[t].obs[2]);
            }
        }
    }
    let want = Stats::fit("rel", 1, rel.chunks(1)).unwrap();
    let a = &fitted.action;
    assert_eq!(
        (a.mean[1], a.std[1], a.q01[1], a.q99[1]),
        (want.mean[0], want.std[0], want.q01[0], want.q99[0])
    );
    // The unanchored dimension keeps its per-step statistics; the anchored one moved.
    assert_eq!(
        (a.mean[0], a.std[0], a.q01[0], a.q99[0]),
        (plain.mean[0], plain.std[0], plain.q01[0], plain.q99[0])
    );
    assert_ne!(a.q01[1], plain.q01[1]);
    assert_eq!(fitted.obs, fit_normalizer(&eps, &config).unwrap().obs);
}
