//! The report's metrics against hand-computed cases: scoring and SR on constructed episodes,
//! Kendall tau, pairwise accuracy, top-1 agreement, MC gain, ECE, curvature.

use foresight_actor::eval::{markdown, score};
use foresight_common::{
    EPISODE_SCHEMA_VERSION, Episode, EpisodeSource, StageEvent, StageEventKind as K,
};
use foresight_report::calibration::{calibration_curve, ece, label_split};
use foresight_report::curvature::{curvature, fraction_below};
use foresight_report::ranking::{
    TauByOutcome, kendall_tau, mc_gain, mc_gain_ratio, median, pairwise_accuracy, rank_observation,
    summarize, top1_agreement,
};

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() < 1e-9
}

fn episode(id: &str, events: &[(u32, K)]) -> Episode {
    Episode {
        schema_version: EPISODE_SCHEMA_VERSION,
        id: id.into(),
        task: "t".into(),
        instruction: String::new(),
        seed: 0,
        source: EpisodeSource::Expert,
        control_hz: 10.0,
        num_stages: 3,
        steps: vec![],
        stage_events: events
            .iter()
            .enumerate()
            .map(|(i, &(stage, kind))| StageEvent {
                step: i as u32,
                stage,
                kind,
            })
            .collect(),
        decisions: vec![],
        labels: None,
    }
}

#[test]
fn stage_points_score_and_success_rate_on_constructed_episodes() {
    // All three stages completed: 1 + 1 + 1, a success.
    let a = episode(
        "a",
        &[(0, K::Completed), (1, K::Completed), (2, K::Completed)],
    );
    // Stage 2 only reached partial credit: 1 + 0.5 + 0.
    let b = episode("b", &[(0, K::Entered), (0, K::Completed), (1, K::Partial)]);
    // Stage 1 undone after completion counts 0; partial then completed counts 1: 0 + 1 + 0.
    let c = episode(
        "c",
        &[
            (0, K::Completed),
            (0, K::Failed),
            (1, K::Partial),
            (1, K::Completed),
        ],
    );
    // Nothing: 0.
    let d = episode("d", &[(0, K::Entered)]);
    assert_eq!(a.stage_points(), vec![1.0, 1.0, 1.0]);
    assert_eq!(b.stage_points(), vec![1.0, 0.5, 0.0]);
    assert_eq!(c.stage_points(), vec![0.0, 1.0, 0.0]);
    assert!(a.is_success() && !b.is_success() && !c.is_success() && !d.is_success());

    let r = score("t", &[a, b, c, d]);
    assert_eq!(r.trials, 4);
    assert!(close(r.success_rate, 0.25));
    // (3/3 + 1.5/3 + 1/3 + 0) / 4
    assert!((r.stage_score - (1.0 + 0.5 + 1.0 / 3.0) / 4.0).abs() < 1e-6);
    // Stage 1: a, b; stage 2: a, c; stage 3: a.
    assert_eq!(r.stage_completion.len(), 3);
    for (got, want) in r.stage_completion.iter().zip([0.5, 0.5, 0.25]) {
        assert!(close(*got, want), "{:?}", r.stage_completion);
    }
    let md = markdown(&[r]);
    assert!(
        md.contains("| t | 4 | 25.0% | [4.6, 69.9] | 0.458 | 50% / 50% / 25% |"),
        "{md}"
    );
}

#[test]
fn kendall_tau_pairwise_top1_by_hand() {
    let r = [1.0, 2.0, 3.0, 4.0];
    // Identical order.
    assert!(close(kendall_tau(&r, &r).unwrap(), 1.0));
    assert!(close(pairwise_accuracy(&r, &r).unwrap(), 1.0));
    assert!(top1_agreement(&r, &r));
    // Reversed.
    let rev = [4.0, 3.0, 2.0, 1.0];
    assert!(close(kendall_tau(&rev, &r).unwrap(), -1.0));
    assert!(close(pairwise_accuracy(&rev, &r).unwrap(), 0.0));
    assert!(!top1_agreement(&rev, &r));
    // One swapped pair of six: C = 5, D = 1, tau = 4/6, pairwise 5/6, same top.
    let p = [1.0, 3.0, 2.0, 4.0];
    assert!(close(kendall_tau(&p, &r).unwrap(), 4.0 / 6.0));
    assert!(close(pairwise_accuracy(&p, &r).unwrap(), 5.0 / 6.0));
    assert!(top1_agreement(&p, &r));
    // A tie in pred: tau-b = 2 / sqrt((3 - 1)(3 - 0)); the tied pair counts 1/2.
    let tied = [1.0, 1.0, 2.0];
    let r3 = [1.0, 2.0, 3.0];
    assert!(close(kendall_tau(&tied, &r3).unwrap(), 2.0 / 6f64.sqrt()));
    assert!(close(pairwise_accuracy(&tied, &r3).unwrap(), 2.5 / 3.0));
    // Constant vectors have no ranking.
    assert_eq!(kendall_tau(&[1.0, 1.0], &[1.0, 2.0]), None);
    assert_eq!(pairwise_accuracy(&[1.0, 2.0], &[3.0, 3.0]), None);
    // Top-1 picks the first maximum, as the sampler does.
    assert!(top1_agreement(&[2.0, 2.0, 1.0], &[5.0, 4.0, 0.0]));
    assert!(!top1_agreement(&[2.0, 2.0, 1.0], &[4.0, 5.0, 0.0]));
}

#[test]
fn mc_gain_by_hand() {
    // mean ref 0.4; pred picks candidate 1 (ref 0.4): retained 0, available 0.3.
    let g1 = mc_gain(&[0.2, 0.9, 0.5], &[0.1, 0.4, 0.7]);
    assert!(close(g1.retained, 0.0) && close(g1.available, 0.3));
    // mean ref 0.3; pred picks candidate 0 (ref 0.6), the reference's best too.
    let g2 = mc_gain(&[3.0, 1.0, 2.0], &[0.6, 0.0, 0.3]);
    assert!(close(g2.retained, 0.3) && close(g2.available, 0.3));
    // Pooled: (0 + 0.3) / (0.3 + 0.3).
    assert!(close(mc_gain_ratio(&[g1, g2]).unwrap(), 0.5));
    // Picking the worst candidate loses as much as the best gains here.
    let g3 = mc_gain(&[4.0, 3.0, 2.0, 1.0], &[1.0, 2.0, 3.0, 4.0]);
    assert!(close(mc_gain_ratio(&[g3]).unwrap(), -1.0));
    assert_eq!(mc_gain_ratio(&[mc_gain(&[1.0, 2.0], &[3.0, 3.0])]), None);

    let obs = [
        rank_observation(&[0.2, 0.9, 0.5], &[0.1, 0.4, 0.7]),
        rank_observation(&[3.0, 1.0, 2.0], &[0.6, 0.0, 0.3]),
    ];
    // Observation 1: pairs (0,1) c, (0,2) c, (1,2) d -> tau 1/3; observation 2: identical -> 1.
    assert!(close(obs[0].tau.unwrap(), 1.0 / 3.0));
    assert!(close(obs[1].tau.unwrap(), 1.0));
    let s = summarize(&obs);
    assert_eq!(s.observations, 2);
    assert!(close(s.tau_mean.unwrap(), 2.0 / 3.0));
    assert!(close(s.tau_median.unwrap(), 2.0 / 3.0));
    assert!(close(s.top1.unwrap(), 0.5));
    assert!(close(s.pairwise.unwrap(), (2.0 / 3.0 + 1.0) / 2.0));
    assert!(close(s.mc_gain.unwrap(), 0.5));
    assert_eq!(median(&[3.0, 1.0, 2.0]), Some(2.0));
}

#[test]
fn calibration_curve_and_ece_by_hand() {
    let pred = [0.05, 0.15, 0.95, 0.85];
    let y = [0.0, 1.0, 1.0, 1.0];
    // Ten bins: one frame each in bins 0, 1, 8, 9: (0.05 + 0.85 + 0.15 + 0.05) / 4.
    let c10 = calibration_curve(&pred, &y, 10);
    assert_eq!(c10.iter().map(|b| b.count).sum::<usize>(), 4);
    assert!(close(ece(&c10), 0.275));
    // Two bins: [0, 0.5): mean 0.1 vs 1/2 positive; [0.5, 1]: mean 0.9 vs all positive.
    let c2 = calibration_curve(&pred, &y, 2);
    assert!(close(c2[0].mean_pred, 0.1) && close(c2[0].frac_positive, 0.5));
    assert!(close(ece(&c2), 0.5 * 0.4 + 0.5 * 0.1));
    // Perfectly calibrated extremes.
    assert!(close(
        ece(&calibration_curve(&[0.0, 1.0], &[0.0, 1.0], 5)),
        0.0
    ));
    let s = label_split(&pred, &y);
    assert_eq!((s.failure_frames, s.success_frames), (1, 3));
    assert!(close(s.mean_on_failures, 0.05));
    assert!(close(s.mean_on_successes, (0.15 + 0.95 + 0.85) / 3.0));
    assert!(close(s.failures_above_half, 0.0));
}

#[test]
fn curvature_by_hand() {
    let v = |p: &[(f64, f64)]| p.iter().map(|&(a, b)| vec![a, b]).collect::<Vec<_>>();
    // A straight line at constant speed.
    assert!(close(
        curvature(&v(&[(0.0, 0.0), (1.0, 1.0), (2.0, 2.0)])).unwrap(),
        0.0
    ));
    // A right-angle bend: D = (2, 0); velocities (2, 2), (2, -2) stray by 2 each; 2 / |D| = 1.
    assert!(close(
        curvature(&v(&[(0.0, 0.0), (1.0, 1.0), (2.0, 0.0)])).unwrap(),
        1.0
    ));
    // Straight but uneven speed: v = 2, 0 against D = 1 -> mean |v - D| = 1.
    let uneven = vec![vec![0.0], vec![1.0], vec![1.0]];
    assert!(close(curvature(&uneven).unwrap(), 1.0));
    // A closed path has no direction.
    assert_eq!(curvature(&v(&[(0.0, 0.0), (1.0, 0.0), (0.0, 0.0)])), None);
    assert_eq!(curvature(&[vec![1.0]]), None);
    assert!(close(
        fraction_below(&[0.05, 0.2, 0.01, 0.1], 0.1).unwrap(),
        0.5
    ));
}

#[test]
fn median_tau_by_episode_outcome() {
    let taus = [
        (0.9, true),
        (0.5, false),
        (0.7, true),
        (0.1, false),
        (0.3, false),
        (0.8, true),
    ];
    let b = TauByOutcome::of(&taus);
    assert_eq!((b.success_n, b.failure_n), (3, 3));
    assert!(close(b.success_median.unwrap(), 0.8));
    assert!(close(b.failure_median.unwrap(), 0.3));
    let only_success = TauByOutcome::of(&taus[..1]);
    assert_eq!(only_success.failure_median, None);
    assert_eq!(only_success.failure_n, 0);
}
