//! `reproduce` end to end at a tiny size: a 4-episode dataset, a few steps per method, one trial,
//! every analysis, the report and its PNGs written.

mod support;

use foresight_report::{Hooks, Method, Provenance, ReproduceConfig};

#[test]
fn tiny_reproduction_writes_the_report() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = support::tiny_config(tmp.path(), "tiny");

    let results = support::run(&cfg);
    assert_eq!(results.dataset.episodes, 4);
    assert_eq!(results.dataset.heldout_episodes, 2);
    assert_eq!(results.training.len(), 4);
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
        assert_eq!(e.results.len(), 1);
        assert_eq!(e.results[0].trials, 1);
        assert_eq!(e.results[0].stage_completion.len(), 3);
    }
    // Coupled and decoupled, each at NFE 1 and the sampler's NFE.
    assert_eq!(results.calibration.len(), 4);
    let rk = results.ranking.as_ref().expect("ranking ran");
    assert_eq!(rk.per_task.len(), 1);
    assert_eq!(rk.per_task[0].summary.observations, 3);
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
        "Table 7 analogue",
        "Table 5 analogue",
        "Figure 5 analogue",
        "Table 6 analogue",
        "Compute",
        "Appendix E analogue",
    ] {
        assert!(md.contains(heading), "report lacks `{heading}`");
    }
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
    assert!(cfg.out_dir.join("results.json").exists());
    // Every method's checkpoint loads back for `foresight eval`.
    for t in &results.training {
        foresight_policy::load_policy(&t.checkpoint, None).unwrap();
    }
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
