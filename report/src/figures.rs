//! The report's figures, built from [`Results`] with the generic charts of `plots.rs`.

use crate::plots::{Bars, Lines, Panel, Series, Style, render};
use crate::reproduce::Results;
use foresight_policy::Method;
use std::path::Path;

/// File names of the figures, in report order.
pub const MAIN: &str = "main_results.png";
pub const K_ABLATION: &str = "k_ablation.png";
pub const STAGES: &str = "stage_ablation.png";
pub const CALIBRATION: &str = "calibration.png";
pub const SCATTER: &str = "nfe_scatter.png";
pub const RANKING_DIST: &str = "ranking_distributions.png";
pub const COMPUTE: &str = "compute.png";
pub const CURVES: &str = "potential_curves.png";

/// [0, 1], widened to take in values outside it.
fn unit_or_wider(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = values
        .filter(|v| v.is_finite())
        .fold((0.0f64, 1.0f64), |(lo, hi), v| (lo.min(v), hi.max(v)));
    if lo < 0.0 || hi > 1.0 {
        (lo - 0.05, hi + 0.05)
    } else {
        (0.0, 1.0)
    }
}

fn with_average(r: &Results) -> Vec<String> {
    let mut g = r.config.eval_tasks.clone();
    g.push("average".into());
    g
}

fn score_sr_panels(
    r: &Results,
    rows: &[(String, usize, Method, usize)],
    title: &str,
) -> Vec<Panel> {
    let groups = with_average(r);
    let mut score = Vec::new();
    let mut sr = Vec::new();
    for (name, color, m, k) in rows {
        let Some(e) = r.eval(*m, *k) else { continue };
        let mut s: Vec<f64> = r
            .config
            .eval_tasks
            .iter()
            .map(|t| e.task(t).map_or(f64::NAN, |x| x.stage_score))
            .collect();
        s.push(e.mean_score());
        let mut q: Vec<f64> = r
            .config
            .eval_tasks
            .iter()
            .map(|t| e.task(t).map_or(f64::NAN, |x| x.success_rate * 100.0))
            .collect();
        q.push(e.mean_success() * 100.0);
        score.push((name.clone(), *color, s));
        sr.push((name.clone(), *color, q));
    }
    vec![
        Panel::Bars(Bars {
            title: format!("{title}: normalized stage score"),
            y_desc: "stage score".into(),
            groups: groups.clone(),
            series: score,
            y_max: None,
        }),
        Panel::Bars(Bars {
            title: format!("{title}: success rate"),
            y_desc: "SR (%)".into(),
            groups,
            series: sr,
            y_max: None,
        }),
    ]
}

fn main_rows(r: &Results) -> Vec<(String, usize, Method, usize)> {
    r.config
        .methods
        .iter()
        .map(|m| {
            let k = m.deployed_k(r.config.k);
            (format!("{} (K={k})", m.name()), m.color(), *m, k)
        })
        .collect()
}

/// Writes every figure that has data into `dir`; returns the file names written.
pub fn write_figures(r: &Results, dir: &Path) -> anyhow::Result<Vec<&'static str>> {
    let mut written = Vec::new();
    let wide = (760, 440);

    render(
        &dir.join(MAIN),
        &score_sr_panels(r, &main_rows(r), "Table 1/2"),
        1,
        (900, 400),
    )?;
    written.push(MAIN);

    if r.eval(Method::Decoupled, 1).is_some() && r.config.k != 1 {
        let k = r.config.k;
        let rows = vec![
            ("FF-decoupled K=1".to_string(), 7, Method::Decoupled, 1),
            (format!("FF-decoupled K={k}"), 2, Method::Decoupled, k),
        ];
        render(
            &dir.join(K_ABLATION),
            &score_sr_panels(r, &rows, "Table 7"),
            1,
            (900, 400),
        )?;
        written.push(K_ABLATION);
    }

    let stage_task = &r.config.stage_task;
    let stages = r.stage_names(stage_task);
    let mut series = Vec::new();
    for m in [Method::Bc, Method::Coupled, Method::Decoupled] {
        let k = m.deployed_k(r.config.k);
        if let Some(t) = r.eval(m, k).and_then(|e| e.task(stage_task)) {
            series.push((
                format!("{} (K={k})", m.name()),
                m.color(),
                t.stage_completion
                    .iter()
                    .map(|c| c * 100.0)
                    .collect::<Vec<f64>>(),
            ));
        }
    }
    if !series.is_empty() {
        let groups = if stages.is_empty() {
            (1..=series[0].2.len())
                .map(|i| format!("stage {i}"))
                .collect()
        } else {
            stages
                .iter()
                .enumerate()
                .map(|(i, s)| format!("S{} {s}", i + 1))
                .collect()
        };
        render(
            &dir.join(STAGES),
            &[Panel::Bars(Bars {
                title: format!("Table 5: stage-wise completion on {stage_task}"),
                y_desc: "trials completing the stage (%)".into(),
                groups,
                series,
                y_max: None,
            })],
            1,
            (900, 440),
        )?;
        written.push(STAGES);
    }

    if !r.calibration.is_empty() {
        let mut panels = Vec::new();
        let mut nfes: Vec<usize> = r.calibration.iter().map(|c| c.nfe).collect();
        nfes.sort_unstable();
        nfes.dedup();
        for nfe in &nfes {
            let series = r
                .calibration
                .iter()
                .filter(|c| c.nfe == *nfe)
                .map(|c| Series {
                    name: format!("{} (ECE {:.3})", c.method.name(), c.ece),
                    color: c.method.color(),
                    style: Style::LinePoints,
                    points: c
                        .curve
                        .iter()
                        .filter(|b| b.count > 0)
                        .map(|b| (b.mean_pred, b.frac_positive))
                        .collect(),
                })
                .collect();
            panels.push(Panel::Lines(Lines {
                title: format!("reliability, potential at NFE = {nfe}"),
                x_desc: "predicted potential (bin mean)".into(),
                y_desc: "fraction of frames with y = 1".into(),
                series,
                x_range: Some(unit_or_wider(
                    r.calibration
                        .iter()
                        .filter(|c| c.nfe == *nfe)
                        .flat_map(|c| c.curve.iter().filter(|b| b.count > 0).map(|b| b.mean_pred)),
                )),
                y_range: Some((0.0, 1.0)),
                diagonal: true,
                integer_x: false,
            }));
        }
        let bins = r.config.calibration_bins;
        let centers: Vec<f64> = (0..bins).map(|b| (b as f64 + 0.5) / bins as f64).collect();
        let mut hist = Vec::new();
        for c in r.calibration.iter().filter(|c| c.nfe == 1) {
            hist.push(Series {
                name: format!("{}, y = 0 frames", c.method.name()),
                color: c.method.color(),
                style: Style::LinePoints,
                points: centers
                    .iter()
                    .copied()
                    .zip(c.failure_histogram.iter().copied())
                    .collect(),
            });
            hist.push(Series {
                name: format!("{}, y = 1 frames", c.method.name()),
                color: c.method.color(),
                style: Style::Dashed,
                points: centers
                    .iter()
                    .copied()
                    .zip(c.success_histogram.iter().copied())
                    .collect(),
            });
        }
        panels.push(Panel::Lines(Lines {
            title: "potential (NFE = 1) on failure vs success frames".into(),
            x_desc: "predicted potential".into(),
            y_desc: "fraction of frames".into(),
            series: hist,
            x_range: Some((0.0, 1.0)),
            y_range: None,
            diagonal: false,
            integer_x: false,
        }));
        let groups = r
            .calibration
            .iter()
            .map(|c| format!("{} NFE {}", c.method.name(), c.nfe))
            .collect();
        let fail = r
            .calibration
            .iter()
            .map(|c| c.split.mean_on_failures)
            .collect();
        let succ = r
            .calibration
            .iter()
            .map(|c| c.split.mean_on_successes)
            .collect();
        panels.push(Panel::Bars(Bars {
            title: "Figure 5: mean predicted potential by label".into(),
            y_desc: "mean potential".into(),
            groups,
            series: vec![
                ("y = 0 (failure) frames".into(), 3, fail),
                ("y = 1 (success) frames".into(), 2, succ),
            ],
            y_max: None,
        }));
        render(&dir.join(CALIBRATION), &panels, 2, wide)?;
        written.push(CALIBRATION);
    }

    if let Some(rk) = &r.ranking {
        let panels: Vec<Panel> = rk
            .per_task
            .iter()
            .enumerate()
            .map(|(i, t)| {
                Panel::Lines(Lines {
                    title: format!(
                        "{}: tau {}",
                        t.task,
                        t.summary
                            .tau_mean
                            .map_or("n/a".into(), |v| format!("{v:.3}"))
                    ),
                    x_desc: "score at NFE = 1".into(),
                    y_desc: format!("score at NFE = {}", rk.reference_nfe),
                    series: vec![Series {
                        name: String::new(),
                        color: i,
                        style: Style::Points,
                        points: t.points.clone(),
                    }],
                    x_range: None,
                    y_range: None,
                    diagonal: true,
                    integer_x: false,
                })
            })
            .collect();
        if !panels.is_empty() {
            render(&dir.join(SCATTER), &panels, 3, (520, 440))?;
            written.push(SCATTER);

            let tau_bins = 10;
            let tau_hist = |want: bool| {
                let v: Vec<f64> = rk
                    .per_task
                    .iter()
                    .flat_map(|t| t.taus.iter())
                    .filter(|t| t.1 == want)
                    .map(|t| (t.0 + 1.0) / 2.0)
                    .collect();
                let h = crate::calibration::histogram(&v, tau_bins);
                (0..tau_bins)
                    .map(|b| (-1.0 + (b as f64 + 0.5) * 2.0 / tau_bins as f64, h[b]))
                    .collect::<Vec<_>>()
            };
            let kappas: Vec<f64> = rk
                .per_task
                .iter()
                .flat_map(|t| t.kappas.iter().copied())
                .collect();
            let kmax = kappas.iter().copied().fold(0.2f64, f64::max).min(2.0);
            let kb = 20;
            let kh = crate::calibration::histogram(
                &kappas.iter().map(|k| k / kmax).collect::<Vec<_>>(),
                kb,
            );
            render(
                &dir.join(RANKING_DIST),
                &[
                    Panel::Lines(Lines {
                        title: "Figure 8b: Kendall tau by episode outcome".into(),
                        x_desc: "Kendall tau (per observation)".into(),
                        y_desc: "fraction of observations".into(),
                        series: vec![
                            Series {
                                name: "success episodes".into(),
                                color: 2,
                                style: Style::LinePoints,
                                points: tau_hist(true),
                            },
                            Series {
                                name: "unsuccessful episodes".into(),
                                color: 3,
                                style: Style::LinePoints,
                                points: tau_hist(false),
                            },
                        ],
                        x_range: Some((-1.0, 1.0)),
                        y_range: None,
                        diagonal: false,
                        integer_x: false,
                    }),
                    Panel::Lines(Lines {
                        title: "Figure 9a: curvature kappa of the potential path".into(),
                        x_desc: "kappa".into(),
                        y_desc: "fraction of candidates".into(),
                        series: vec![Series {
                            name: format!(
                                "median {}",
                                rk.kappa_median.map_or("n/a".into(), |v| format!("{v:.3}"))
                            ),
                            color: 4,
                            style: Style::LinePoints,
                            points: (0..kb)
                                .map(|b| ((b as f64 + 0.5) * kmax / kb as f64, kh[b]))
                                .collect(),
                        }],
                        x_range: Some((0.0, kmax)),
                        y_range: None,
                        diagonal: false,
                        integer_x: false,
                    }),
                ],
                2,
                wide,
            )?;
            written.push(RANKING_DIST);
        }
    }

    let t = &r.timing;
    render(
        &dir.join(COMPUTE),
        &[Panel::Bars(Bars {
            title: format!(
                "training time per 1k steps (batch {}, same run)",
                t.batch_size
            ),
            y_desc: "seconds per 1k steps".into(),
            groups: vec![
                "BC".into(),
                "decoupled, NFE 1 baseline".into(),
                format!("decoupled, NFE {} baseline", t.baseline_nfe),
            ],
            series: vec![(
                "s / 1k steps".into(),
                0,
                vec![t.bc_s_per_1k, t.one_step_s_per_1k, t.multi_step_s_per_1k],
            )],
            y_max: None,
        })],
        1,
        (900, 420),
    )?;
    written.push(COMPUTE);

    if !r.curves.is_empty() {
        let mut panels = Vec::new();
        for task in &r.config.eval_tasks {
            let mut series = Vec::new();
            for c in r.curves.iter().filter(|c| &c.task == task) {
                let color = if c.outcome == foresight_common::Outcome::Success {
                    2
                } else {
                    3
                };
                let xs: Vec<f64> = c.steps.iter().map(|&s| s as f64).collect();
                series.push(Series {
                    name: format!("{} potential", c.outcome.as_str()),
                    color,
                    style: Style::Line,
                    points: xs
                        .iter()
                        .copied()
                        .zip(c.potential.iter().copied())
                        .collect(),
                });
                series.push(Series {
                    name: format!("{} target y", c.outcome.as_str()),
                    color,
                    style: Style::Dashed,
                    points: xs.iter().copied().zip(c.y.iter().copied()).collect(),
                });
            }
            if !series.is_empty() {
                panels.push(Panel::Lines(Lines {
                    title: format!("{task}: potential over time (FF-decoupled)"),
                    x_desc: "control step".into(),
                    y_desc: "chunk score (Eq. 9)".into(),
                    series,
                    x_range: None,
                    y_range: Some((-0.3, 1.8)),
                    diagonal: false,
                    integer_x: true,
                }));
            }
        }
        if !panels.is_empty() {
            render(&dir.join(CURVES), &panels, 2, wide)?;
            written.push(CURVES);
        }
    }
    Ok(written)
}
