//! `reproduce` end to end at a tiny size: a 4-episode dataset, a few steps per method, two
//! training seeds, two trials per seed, every analysis, the report and its PNGs written.

mod support;

use foresight_actor::eval::{Z95, wilson_interval};
use foresight_policy::{ChunkPolicy, Method};
use foresight_report::{Hooks, Provenance, ReproduceConfig};
use rand::SeedableRng;

#[test]
fn tiny_reproduction_writes_the_report() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = support::tiny_config(tmp.path(), "tiny");

    assert_eq!(cfg.seeds, 2);
    let results = support::run(&cfg);
    assert_eq!(results.dataset.episodes, 4);
    assert_eq!(results.dataset.heldout_episodes, 2);
    assert_eq!(results.suite_version, foresight_sim::SUITE_VERSION);
    assert_eq!(
        results.dataset_suite_version,
        Some(foresight_sim::SUITE_VERSION)
    );
    // Every method from both seeds, in method then seed order, each from its own init seed.
    let runs: Vec<(Method, usize)> = results
        .training
        .iter()
        .map(|t| (t.method, t.seed))
        .collect();
    let want: Vec<(Method, usize)> = Method::ALL
        .into_iter()
        .flat_map(|m| [(m, 0), (m, 1)])
        .collect();
    assert_eq!(runs, want);
    for t in &results.training {
        assert_eq!(t.policy_seed, cfg.model.seed + t.seed as u64);
    }
    // BC, filtered BC at K = 1, both FF variants at K = 5, FF-decoupled again at K = 1.
    let plan: Vec<(Method, usize)> = results.evaluation.iter().map(|e| (e.method, e.k)).collect();
    assert_eq!(
        plan,
        vec![
            (Method::Bc, 1),
            (Method::FilteredBc, 1),
            (Method::Coupled, 5),
            (Method::Decoupled, 5),
            (Method::Decoupled, 1)
        ]
    );
    for e in &results.evaluation {
        // Pooled: 2 trials x 2 seeds; each seed's own results kept.
        assert_eq!(e.results.len(), 1);
        assert_eq!(e.results[0].trials, 4);
        assert_eq!(e.results[0].stage_completion.len(), 3);
        assert_eq!(e.per_seed.len(), 2);
        assert!(e.per_seed.iter().all(|r| r.len() == 1 && r[0].trials == 2));
        let t = e.seed_task("set_paper_roll").expect("per-task summary");
        assert_eq!((t.seeds, t.trials_per_seed), (2, 2));
        assert_eq!(t.success.trials, 4);
        let successes: usize = e.per_seed.iter().map(|r| r[0].success().successes).sum();
        assert_eq!(t.success.successes, successes);
        let (lo, hi) = wilson_interval(successes, 4, Z95);
        assert_eq!((t.success.lo, t.success.hi), (lo, hi));
        assert!(t.success.lo <= t.success.rate && t.success.rate <= t.success.hi);
        assert!(
            t.success.hi - t.success.lo > 0.3,
            "4 trials: a wide interval"
        );
        assert_eq!(t.score.per_seed.len(), 2);
        let mean = (e.per_seed[0][0].stage_score + e.per_seed[1][0].stage_score) / 2.0;
        assert!((t.score.mean - mean).abs() < 1e-12);
        assert!(t.score.sd >= 0.0 && t.score.sd.is_finite());
        assert_eq!(t.stage_completion.len(), 3);
        assert!(
            t.stage_completion
                .iter()
                .all(|p| p.trials == 4 && p.lo <= p.hi)
        );
        assert_eq!(e.average.success.trials, 4);
        assert_eq!(e.average.score.per_seed.len(), 2);
    }
    // The seeds are different policies: same observation, same noise, other chunks.
    let obs = &results.training[0].checkpoint;
    let p0 = foresight_policy::load_policy(obs, None).unwrap();
    let p1 = foresight_policy::load_policy(&results.training[1].checkpoint, None).unwrap();
    assert_ne!(
        results.training[0].checkpoint,
        results.training[1].checkpoint
    );
    let o = vec![0.1f32; p0.config.obs_dim];
    let decide = |p: &foresight_policy::Policy| {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        p.decide_chunk(&o, 0, 1, &mut rng).unwrap().chunk
    };
    assert_ne!(
        decide(&p0),
        decide(&p1),
        "seed 1 trained the same policy as seed 0"
    );
    // Coupled and decoupled, each at NFE 1 and the sampler's NFE.
    assert_eq!(results.calibration.len(), 4);
    let rk = results.ranking.as_ref().expect("ranking ran");
    assert_eq!(rk.per_task.len(), 1);
    assert_eq!(rk.per_task[0].summary.observations, 3);
    // Median tau by outcome: the two groups partition the observations with a defined tau.
    let b = &rk.per_task[0].by_outcome;
    assert_eq!(b.success_n + b.failure_n, rk.per_task[0].taus.len());
    assert_eq!(
        rk.by_outcome.success_n + rk.by_outcome.failure_n,
        b.success_n + b.failure_n
    );
    assert_eq!(rk.per_task[0].points.len(), 3 * 8);
    assert!(
        rk.per_task[0]
            .kappas
            .iter()
            .all(|k| k.is_finite() && *k >= 0.0)
    );
    assert!(results.timing.multi_step_s_per_1k > 0.0 && results.timing.one_step_s_per_1k > 0.0);
    assert!(!results.curves.is_empty());

    let report = foresight_report::write_report(&results, &cfg.out_dir).unwrap();
    let md = std::fs::read_to_string(&report).unwrap();
    for heading in [
        "Table 1/2 analogue",
        "SR [95% CI]",
        "95 % Wilson score interval",
        "each method's seed-0 policy",
        "median tau success (n) / unsuccessful (n)",
        "| BC | 1 (",
        "Table 7 analogue",
        "Table 5 analogue",
        "Figure 5 analogue",
        "Table 6 analogue",
        "Compute",
        "Appendix E analogue",
    ] {
        assert!(md.contains(heading), "report lacks `{heading}`");
    }
    let v = foresight_sim::SUITE_VERSION;
    let suite = format!("embedded suite v{v}; dataset suite v{v}");
    assert!(md.contains(&suite), "report lacks `{suite}`");
    for png in [
        "main_results.png",
        "k_ablation.png",
        "stage_ablation.png",
        "calibration.png",
        "nfe_scatter.png",
        "ranking_distributions.png",
        "compute.png",
        "potential_curves.png",
    ] {
        let bytes =
            std::fs::read(cfg.out_dir.join(png)).unwrap_or_else(|_| panic!("{png} missing"));
        assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "{png} is not a PNG");
        assert!(md.contains(png), "report does not embed {png}");
    }
    // The per-seed intervals land in results.json too.
    let json: serde_json::Value =
        serde_json::from_slice(&std::fs::read(cfg.out_dir.join("results.json")).unwrap()).unwrap();
    assert_eq!(json["suite_version"], v);
    assert_eq!(json["dataset_suite_version"], v);
    assert_eq!(json["config"]["seeds"], 2);
    let sr = &json["evaluation"][0]["tasks"][0]["success"];
    assert_eq!(sr["trials"], 4);
    assert!(sr["lo"].is_number() && sr["hi"].is_number());
    assert_eq!(
        json["evaluation"][0]["per_seed"].as_array().unwrap().len(),
        2
    );
    // Every method's checkpoint loads back for `foresight eval`, and each kept the base's
    // normalizer (it fine-tuned from the base, pretrained by this run).
    let base = results.base.as_ref().expect("a base policy");
    assert!(base.trained, "{base:?}");
    assert_eq!(base.info.settings.steps, 5);
    assert_eq!(base.info.settings.experts_per_task, 1);
    let base_policy = foresight_policy::load_policy(&base.dir, None).unwrap();
    for t in &results.training {
        let p = foresight_policy::load_policy(&t.checkpoint, None).unwrap();
        assert_eq!(p.normalizer, base_policy.normalizer, "{:?}", t.method);
    }
    let md = std::fs::read_to_string(cfg.out_dir.join("report.md")).unwrap();
    assert!(md.contains("| base | every method fine-tunes from the base policy"));
    assert!(md.contains("pretrained 5 steps in"), "{md}");
}

#[test]
fn dataset_of_another_suite_version_is_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("v1");
    std::fs::create_dir_all(&data).unwrap();
    std::fs::write(data.join("suite.json"), "{\"suite_version\": 1}\n").unwrap();
    let mut cfg = ReproduceConfig::quick(data.clone());
    cfg.out_dir = tmp.path().join("out");
    let err = foresight_report::run(&cfg, Provenance::default(), &Hooks::quiet())
        .unwrap_err()
        .to_string();
    let want = foresight_sim::dataset::check_suite_version(&data)
        .unwrap_err()
        .to_string();
    assert_eq!(err, want);
    let current = format!("v{}", foresight_sim::SUITE_VERSION);
    assert!(err.contains("v1") && err.contains(&current), "{err}");
}

#[test]
fn missing_dataset_is_a_clear_error() {
    let tmp = tempfile::tempdir().unwrap();
    let mut cfg = ReproduceConfig::quick(tmp.path().join("nope"));
    cfg.out_dir = tmp.path().join("out");
    let err = foresight_report::run(&cfg, Provenance::default(), &Hooks::quiet())
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("nope") && err.contains("foresight dataset generate"),
        "{err}"
    );
}
