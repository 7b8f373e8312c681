//! `reproduce` with the separate-critic baselines at a tiny size: FF-decoupled, IDQL and FQL
//! train on one dataset and backbone, are evaluated under their protocols (IDQL at K = 1 and K),
//! get Table 4 rows with side-by-side latencies, and their checkpoints load back.

use foresight_policy::{ChunkPolicy, load_any_policy};
mod support;

use foresight_policy::Method;

#[test]
fn idql_and_fql_join_the_reproduction() {
    let tmp = tempfile::tempdir().unwrap();
    let mut cfg = support::tiny_config(tmp.path(), "critics");
    cfg.methods = vec![Method::Decoupled, Method::Idql, Method::Fql];
    // One training seed: the multi-seed path is `pipeline.rs`'s.
    cfg.seeds = 1;
    assert_eq!("idql".parse::<Method>().unwrap(), Method::Idql);
    assert_eq!("fql".parse::<Method>().unwrap(), Method::Fql);
    assert!(
        !Method::ALL.contains(&Method::Fql),
        "not in the default set"
    );
    // CFM is no method of the comparison.
    let mut cfm = cfg.clone();
    cfm.methods.push(Method::Cfm);
    let e = cfm.validate().unwrap_err().to_string();
    assert!(e.contains("method cfm") && e.contains("idql, fql"), "{e}");

    let results = support::run(&cfg);
    let trained: Vec<Method> = results.training.iter().map(|t| t.method).collect();
    assert_eq!(trained, cfg.methods);
    // The critics train half the flow's steps unless told otherwise.
    assert_eq!(cfg.separate_critic_steps(), cfg.steps.div_ceil(2));
    for t in &results.training {
        let want = if t.method.has_separate_critic() {
            cfg.separate_critic_steps()
        } else {
            0
        };
        assert_eq!(t.critic_steps, want, "{:?}", t.method);
    }
    let plan: Vec<(Method, usize)> = results.evaluation.iter().map(|e| (e.method, e.k)).collect();
    assert_eq!(
        plan,
        vec![
            (Method::Decoupled, 5),
            (Method::Idql, 1),
            (Method::Fql, 1),
            (Method::Decoupled, 1),
            (Method::Idql, 5),
        ]
    );
    // Table 4 rows: the potential head against whole critics, latencies at K = 1 and K = 5.
    let rows: Vec<Method> = results.efficiency.iter().map(|e| e.method).collect();
    assert_eq!(rows, cfg.methods);
    let ff = &results.efficiency[0];
    assert_eq!(ff.params.critic, 16 + 1);
    for e in &results.efficiency[1..] {
        assert!(e.params.critic > 50 * ff.params.critic, "{e:?}");
        assert!(e.params.training_only > 0);
    }
    for e in &results.efficiency {
        assert!(e.train_s > 0.0);
        let ks: Vec<usize> = e.latency.iter().map(|l| l.0).collect();
        assert_eq!(ks, vec![1, 5]);
        assert!(e.latency.iter().all(|l| l.1 > 0.0 && l.2 >= l.1));
    }

    let report = foresight_report::write_report(&results, &cfg.out_dir).unwrap();
    let md = std::fs::read_to_string(&report).unwrap();
    for heading in [
        "Table 4 analogue",
        "Table 7 analogue, IDQL rows",
        "| IDQL | 1 |",
        "| FQL | 1 |",
    ] {
        assert!(md.contains(heading), "report lacks `{heading}`");
    }
    // Each checkpoint loads back as its own kind of policy and decides.
    let base = foresight_policy::load_policy(&results.base.as_ref().unwrap().dir, None).unwrap();
    let obs = vec![0.0f32; obs_dim(&results)];
    for t in &results.training {
        let policy = load_any_policy(&t.checkpoint).unwrap();
        assert_eq!(policy.method(), t.method);
        let mut rng = rand::rng();
        let d = policy.decide_chunk(&obs, 0, 2, &mut rng).unwrap();
        assert!(d.chunk.iter().all(|a| a.is_finite()));
        // Every flow (IDQL's actor, FQL's teacher and student too) kept the base's normalizer.
        let normalizer = match &policy {
            foresight_policy::AnyPolicy::ForesightFlow(p) => &p.normalizer,
            foresight_policy::AnyPolicy::Idql(p) => &p.flow.normalizer,
            foresight_policy::AnyPolicy::Fql(p) => &p.normalizer,
        };
        assert_eq!(*normalizer, base.normalizer, "{:?}", t.method);
    }
}

fn obs_dim(results: &foresight_report::Results) -> usize {
    let ckpt = &results.training[0].checkpoint;
    foresight_policy::load_policy(ckpt, None)
        .unwrap()
        .config
        .obs_dim
}
