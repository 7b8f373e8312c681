//! `report.md`: the tables of a reproduction run, each beside the paper's figure, with every
//! metric defined where it is used.

use crate::figures;
use crate::reproduce::{EvalRun, Results};
use foresight_actor::eval::{Proportion, pooled_success};
use foresight_policy::Method;
use std::fmt::Write as _;

/// SR of a task over every trial of every seed, with its 95 % Wilson interval.
fn task_success(e: &EvalRun, task: &str) -> Option<Proportion> {
    e.seed_task(task)
        .map(|t| t.success)
        .or_else(|| e.task(task).map(|r| r.success()))
}

/// SR averaged over tasks, with the Wilson interval over every trial of every task and seed.
fn average_success(e: &EvalRun) -> Proportion {
    if e.average.success.trials > 0 {
        e.average.success
    } else {
        pooled_success(&e.results)
    }
}

/// `"40.0% [27.6, 53.8]"`.
fn sr_cell(p: Proportion) -> String {
    p.percent(1)
}

/// The stage score of a task: the mean over seeds, ± the sample sd over seeds when there are
/// several.
fn task_score(e: &EvalRun, task: &str) -> Option<String> {
    match e.seed_task(task) {
        Some(t) if t.seeds > 1 => Some(t.score.pm(3)),
        Some(t) => Some(format!("{:.3}", t.score.mean)),
        None => e.task(task).map(|r| format!("{:.3}", r.stage_score)),
    }
}

fn average_score(e: &EvalRun) -> String {
    if e.average.score.per_seed.len() > 1 {
        e.average.score.pm(3)
    } else {
        format!("{:.3}", e.mean_score())
    }
}

/// The paper's averages over its five BEHAVIOR-1K tasks (Table 1): (score, SR %).
pub fn paper_table1(m: Method) -> Option<(f64, f64)> {
    match m {
        Method::Bc => Some((0.35, 31.0)),
        Method::FilteredBc => Some((0.38, 31.6)),
        Method::Decoupled => Some((0.46, 39.6)),
        Method::Idql => Some((0.44, 39.0)),
        Method::Fql => Some((0.39, 34.4)),
        Method::Coupled | Method::Cfm => None,
    }
}

/// Table 7, ForesightFlow averages: K = 1 and K = 5 (score, SR %).
pub const PAPER_TABLE7: [(usize, f64, f64); 2] = [(1, 0.43, 34.6), (5, 0.46, 39.6)];

/// Table 7, IDQL averages: K = 1 and K = 5 (score, SR %).
pub const PAPER_TABLE7_IDQL: [(usize, f64, f64); 2] = [(1, 0.44, 39.0), (5, 0.43, 38.4)];

/// Table 4: (method, training GPU hours, critic params, total params, latency ms K = 1, K = 5).
pub const PAPER_TABLE4: [(Method, &str, &str, &str, f64, f64); 2] = [
    (Method::Idql, "287", "~500 M", "~2.84 B", 119.0, 183.0),
    (Method::Decoupled, "178", "~1 K", "2.35 B", 127.0, 155.0),
];

/// The Table 4 analogue and IDQL's K = 1 vs K rows, when a separate-critic baseline ran.
fn separate_critics(s: &mut String, r: &Results) {
    let c = &r.config;
    if let (Some(k1), Some(kk)) = (r.eval(Method::Idql, 1), r.eval(Method::Idql, c.k))
        && c.k != 1
    {
        let _ = writeln!(
            s,
            "## Table 7 analogue, IDQL rows: K = 1 vs K = {}\n\nSame IDQL weights; K = {} \
             executes the flow candidate with the highest min(Q1, Q2) of the separate critic.\n",
            c.k, c.k
        );
        let _ = writeln!(
            s,
            "| IDQL | avg score | avg SR [95% CI] | paper avg (score / SR) |\n|---|---|---|---|"
        );
        for (k, e) in [(1, k1), (c.k, kk)] {
            let paper = PAPER_TABLE7_IDQL
                .iter()
                .find(|p| p.0 == k)
                .map_or("-".into(), |p| format!("{:.2} / {:.1}", p.1, p.2));
            let _ = writeln!(
                s,
                "| K = {k} | {} | {} | {paper} |",
                average_score(e),
                sr_cell(average_success(e))
            );
        }
    }
    if r.efficiency.is_empty() {
        return;
    }
    let ks: Vec<usize> = r.efficiency[0].latency.iter().map(|l| l.0).collect();
    let _ = writeln!(
        s,
        "\n## Table 4 analogue: ForesightFlow vs separate critics\n\nSame backbone and data. \
         *Critic params* counts only value-related parameters (ForesightFlow's potential head; \
         IDQL's twin Q + V; FQL's twin Q); *training-only* parameters are never deployed (target \
         Q copies, FQL's frozen teacher). Training time is the wall time of all of a method's \
         stages while the methods trained concurrently. Decision latency: median (p90) over \
         decisions made side by side, in turn, after training. All from the seed-{} \
         policies.\n",
        r.analysis_seed
    );
    let mut head = String::from(
        "| method | policy params | critic params | training-only params | train wall |",
    );
    let mut rule = String::from("|---|---|---|---|---|");
    for k in &ks {
        let _ = write!(head, " latency K={k} |");
        rule += "---|";
    }
    head += " paper (GPU h, critic, latency K=1 / K=5) |";
    rule += "---|";
    let _ = writeln!(s, "{head}\n{rule}");
    for e in &r.efficiency {
        let mut row = format!(
            "| {} | {} | {} | {} | {:.0} s |",
            e.method.name(),
            e.params.policy,
            e.params.critic,
            e.params.training_only,
            e.train_s
        );
        for (_, median, p90) in &e.latency {
            let _ = write!(row, " {median:.2} ms ({p90:.2}) |");
        }
        let paper = PAPER_TABLE4
            .iter()
            .find(|p| p.0 == e.method)
            .map_or("-".into(), |p| {
                format!("{} h, {}, {:.0} / {:.0} ms", p.1, p.2, p.4, p.5)
            });
        let _ = writeln!(s, "{row} {paper} |");
    }
}

/// Table 5 (Turning on Radio), stage completion %.
pub fn paper_table5(m: Method) -> Option<[f64; 3]> {
    match m {
        Method::Bc => Some([88.0, 59.0, 44.0]),
        Method::Coupled => Some([92.0, 62.0, 42.0]),
        Method::Decoupled => Some([97.0, 60.0, 51.0]),
        Method::FilteredBc | Method::Idql | Method::Fql | Method::Cfm => None,
    }
}

/// Table 6, mean row: tau, top-1 %, pairwise %, MC gain %, kappa median, kappa < 0.1 %.
pub const PAPER_TABLE6_MEAN: (f64, f64, f64, f64, f64, f64) =
    (0.834, 87.2, 91.7, 96.8, 0.030, 96.2);

fn opt(v: Option<f64>, digits: usize) -> String {
    match v {
        Some(x) if x.is_finite() => format!("{x:.digits$}"),
        _ => "n/a".into(),
    }
}

fn pct(v: Option<f64>) -> String {
    match v {
        Some(x) if x.is_finite() => format!("{:.1}%", x * 100.0),
        _ => "n/a".into(),
    }
}

fn num(x: f64, digits: usize) -> String {
    opt(Some(x), digits)
}

fn image(s: &mut String, written: &[&str], file: &str, alt: &str) {
    if written.contains(&file) {
        let _ = writeln!(s, "\n![{alt}]({file})\n");
    }
}

/// Renders the report; `written` lists the figures that exist beside it.
pub fn render(r: &Results, written: &[&str]) -> String {
    let c = &r.config;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "# ForesightFlow reproduction on the embedded suite: `{}`\n",
        c.name
    );
    let _ = writeln!(
        s,
        "Generated by `foresight reproduce`{}. Every number below was measured in this run; \
         the paper's figures are quoted beside them for comparison only (the paper's tasks are \
         BEHAVIOR-1K with a pi0.5 backbone, ours are the five embedded rapier tasks with a small \
         CPU model, so absolute values are not comparable; the *direction* of each claim is).\n",
        if c.quick { " with `--quick`" } else { "" }
    );
    let _ = writeln!(s, "| | |\n|---|---|");
    let _ = writeln!(s, "| command | `{}` |", r.provenance.command);
    let _ = writeln!(s, "| commit | `{}` |", r.provenance.commit);
    let _ = writeln!(
        s,
        "| suite | embedded suite v{}; dataset suite v{} |",
        r.suite_version,
        r.dataset_suite_version
            .map_or("unknown".to_string(), |v| v.to_string())
    );
    let _ = writeln!(
        s,
        "| wall time | {:.1} min ({}) |",
        r.wall_s / 60.0,
        r.phases
            .iter()
            .map(|(p, t)| format!("{p} {t:.0} s"))
            .collect::<Vec<_>>()
            .join(", ")
    );
    let d = &r.dataset;
    let _ = writeln!(
        s,
        "| dataset | `{}`: {} labeled episodes; {} for training ({} chunks), {} held out for the analyses (every {}-th per task, {} frames) |",
        c.dataset.display(),
        d.episodes,
        d.train_episodes,
        d.train_chunks,
        d.heldout_episodes,
        c.holdout_every,
        d.heldout_frames
    );
    let _ = writeln!(
        s,
        "| policy | {} ({} parameters, potential head {}), sampler NFE {}, one multi-task policy per method |",
        r.policy, r.parameters, r.potential_head_parameters, c.model.nfe
    );
    let seeds: Vec<String> = (0..c.seeds)
        .map(|i| crate::seeds::training_seed(c.model.seed, i).to_string())
        .collect();
    let _ = writeln!(
        s,
        "| training | {} steps per method and seed{}, batch {}, tau {}; {} training seed(s) per method (init and sampling seed {}) on the same data |",
        c.steps,
        if c.methods.iter().any(|m| m.has_separate_critic()) {
            format!(
                "; IDQL's critic and FQL's student + critic {} steps",
                c.separate_critic_steps()
            )
        } else {
            String::new()
        },
        c.batch_size,
        c.model.tau,
        c.seeds,
        seeds.join(", ")
    );
    match &r.base {
        Some(b) => {
            let _ = writeln!(
                s,
                "| base | every method fine-tunes from the base policy `{}` (its weights and normalizer; IDQL's and FQL's flows too): {} |",
                b.dir.display(),
                b.summary
            );
        }
        None => {
            let _ = writeln!(
                s,
                "| base | none: every method trains from scratch (`--no-base`) |"
            );
        }
    }
    let _ = writeln!(
        s,
        "| draw | {}: the seeds of the base's demonstrations and init and of the dataset's episodes (`reproduce --draw`) |",
        match c.draw {
            0 => "0, the default".to_string(),
            d => format!(
                "{d}, shifted {} seeds from the default",
                foresight_sim::dataset::draw_offset(d)
            ),
        }
    );
    let _ = writeln!(
        s,
        "| evaluation | {} trials per task, setting and training seed ({} per task pooled), tasks {}, execute {} steps of each chunk; the same fixed trial seeds for every training seed |",
        c.trials,
        c.trials * c.seeds,
        c.eval_tasks.join(", "),
        c.execute_steps
    );
    let _ = writeln!(
        s,
        "| analyses | calibration, ranking fidelity, curvature, potential curves and Table 4 use each method's seed-{} policy |",
        r.analysis_seed
    );

    let _ = writeln!(
        s,
        "\n**Scoring.** Each stage of a trial earns 1 point when completed (and not undone \
         later), 0.5 for partial credit, else 0; the *normalized stage score* is the mean over \
         stages, averaged over trials. *SR* is the fraction of trials that complete every stage. \
         *Stage completion* is, per stage, the fraction of trials that completed it.\n"
    );
    let _ = writeln!(
        s,
        "**Seeds and intervals.** Every method is trained from {} seed(s); each is evaluated on \
         the same {} trials per task. *SR* is the mean over seeds (all seeds run the same trials, \
         so it is the pooled rate) with its 95 % Wilson score interval in brackets, binomial over \
         a task's {} trials ({} per seed x {} seeds) pooled (for the average, over every trial of \
         every task and seed). *Score* is the mean over seeds{}.\n",
        c.seeds,
        c.trials,
        c.trials * c.seeds,
        c.trials,
        c.seeds,
        if c.seeds > 1 {
            " ± the sample standard deviation over seeds"
        } else {
            ""
        }
    );

    // Table 1/2.
    let _ = writeln!(
        s,
        "## Table 1/2 analogue: score and success rate\n\nForesightFlow at K = {} \
         (self-guided), the imitation baselines at K = 1, as the paper's default protocols.\n",
        c.k
    );
    let mut head = String::from("| method | K |");
    let mut rule = String::from("|---|---|");
    for t in &c.eval_tasks {
        let _ = write!(head, " {t} score | {t} SR [95% CI] |");
        rule += "---|---|";
    }
    head += " **avg score** | **avg SR [95% CI]** | paper avg (score / SR) |";
    rule += "---|---|---|";
    let _ = writeln!(s, "{head}\n{rule}");
    for m in &c.methods {
        let k = m.deployed_k(c.k);
        let Some(e) = r.eval(*m, k) else { continue };
        let mut row = format!("| {} | {k} |", m.name());
        for t in &c.eval_tasks {
            match (task_score(e, t), task_success(e, t)) {
                (Some(score), Some(sr)) => {
                    let _ = write!(row, " {score} | {} |", sr_cell(sr));
                }
                _ => row += " n/a | n/a |",
            }
        }
        let _ = write!(
            row,
            " **{}** | **{}** | {} |",
            average_score(e),
            sr_cell(average_success(e)),
            paper_table1(*m).map_or("-".into(), |(a, b)| format!("{a:.2} / {b:.1}"))
        );
        let _ = writeln!(s, "{row}");
    }
    image(&mut s, written, figures::MAIN, "score and SR per task");

    // Table 7.
    if c.k != 1
        && let (Some(k1), Some(kk)) = (r.eval(Method::Decoupled, 1), r.eval(Method::Decoupled, c.k))
    {
        let _ = writeln!(
            s,
            "## Table 7 analogue: best-of-K, K = 1 vs K = {}\n\nSame FF-decoupled weights; \
                 K = 1 executes one sampled chunk, K = {} executes the candidate with the highest \
                 generated potential (Eq. 17).\n",
            c.k, c.k
        );
        let _ = writeln!(
            s,
            "| FF-decoupled | avg score | avg SR [95% CI] | per-task SR [95% CI] | paper avg (score / SR) |\n|---|---|---|---|---|"
        );
        for (k, e) in [(1, k1), (c.k, kk)] {
            let per: Vec<String> = e
                .results
                .iter()
                .map(|t| {
                    let p = task_success(e, &t.task).unwrap_or_else(|| t.success());
                    format!(
                        "{} {:.0}% [{:.0}, {:.0}]",
                        t.task,
                        p.rate * 100.0,
                        p.lo * 100.0,
                        p.hi * 100.0
                    )
                })
                .collect();
            let paper = PAPER_TABLE7
                .iter()
                .find(|p| p.0 == k)
                .map_or("-".into(), |p| format!("{:.2} / {:.1}", p.1, p.2));
            let _ = writeln!(
                s,
                "| K = {k} | {} | {} | {} | {paper} |",
                average_score(e),
                sr_cell(average_success(e)),
                per.join(", ")
            );
        }
        let (a1, ak) = (average_success(k1), average_success(kk));
        let _ = writeln!(
            s,
            "\nChange from K = 1 to K = {}: score {:+.3}, SR {:+.1} pp (paper: +0.03, +5.0 pp); \
             the two SR intervals {}.",
            c.k,
            kk.mean_score() - k1.mean_score(),
            (kk.mean_success() - k1.mean_success()) * 100.0,
            if ak.lo > a1.hi || a1.lo > ak.hi {
                "do not overlap"
            } else {
                "overlap"
            }
        );
        image(&mut s, written, figures::K_ABLATION, "K = 1 vs K = 5");
    }

    separate_critics(&mut s, r);

    // Table 5.
    let task = &c.stage_task;
    let stages = r.stage_names(task);
    let _ = writeln!(
        s,
        "## Table 5 analogue: stage-wise completion on `{task}`\n\nPercent of the {} trials \
         ({} per training seed x {} seeds) that completed each stage, with the 95 % Wilson \
         interval (paper: Turning on Radio, 100 trials).\n",
        c.trials * c.seeds,
        c.trials,
        c.seeds
    );
    let mut head = String::from("| method | K |");
    let mut rule = String::from("|---|---|");
    for (i, st) in stages.iter().enumerate() {
        let _ = write!(head, " S{} {st} |", i + 1);
        rule += "---|";
    }
    head += " paper (Radio S1 / S2 / S3) |";
    rule += "---|";
    let _ = writeln!(s, "{head}\n{rule}");
    for m in [Method::Bc, Method::Coupled, Method::Decoupled] {
        let k = m.deployed_k(c.k);
        let Some(e) = r.eval(m, k) else { continue };
        let cells: Vec<String> = match (e.seed_task(task), e.task(task)) {
            (Some(t), _) => t
                .stage_completion
                .iter()
                .map(|p| {
                    format!(
                        "{:.0}% [{:.0}, {:.0}]",
                        p.rate * 100.0,
                        p.lo * 100.0,
                        p.hi * 100.0
                    )
                })
                .collect(),
            (None, Some(t)) => t
                .stage_completion
                .iter()
                .map(|x| format!("{:.0}%", x * 100.0))
                .collect(),
            (None, None) => continue,
        };
        let paper =
            paper_table5(m).map_or("-".into(), |p| format!("{} / {} / {}", p[0], p[1], p[2]));
        let _ = writeln!(
            s,
            "| {} | {k} | {} | {paper} |",
            m.name(),
            cells.join(" | ")
        );
    }
    image(&mut s, written, figures::STAGES, "stage-wise completion");

    // Figure 5.
    if !r.calibration.is_empty() {
        let _ = writeln!(
            s,
            "## Figure 5 analogue: value calibration, coupled vs decoupled\n\nSeed-{} policies. \
             {} held-out frames (never trained on), each labelled with its stage target y (1 when the stage being \
             attempted at that frame is completed in the episode). The predicted potential of a \
             frame is the chunk score (1/H) sum_j s_j (Eq. 9) of the generated endpoint, averaged \
             over {} noise samples, at NFE = 1 (the one-step estimate V_hat of Eq. 12-14, which \
             drives the AWR weight) and at the sampler's NFE (what best-of-K ranks by).\n",
            r.analysis_seed,
            r.calibration[0].split.failure_frames + r.calibration[0].split.success_frames,
            c.potential_samples
        );
        let _ = writeln!(
            s,
            "*ECE* (expected calibration error): frames are put in {} equal-width bins of \
             predicted potential on [0, 1]; ECE = sum_b (n_b / N) |frac(y = 1)_b - mean \
             prediction_b|. *Failures > 0.5* is the fraction of y = 0 frames predicted above 0.5 \
             (hallucinated value). The paper's claim (Figure 5, appendix A.4): coupled weighting \
             overrates failures, decoupled keeps them low.\n",
            c.calibration_bins
        );
        let _ = writeln!(
            s,
            "| method | NFE | y = 0 frames | mean potential on y = 0 | mean potential on y = 1 | failures > 0.5 | ECE |\n|---|---|---|---|---|---|---|"
        );
        for cr in &r.calibration {
            let _ = writeln!(
                s,
                "| {} | {} | {} | {} | {} | {} | {} |",
                cr.method.name(),
                cr.nfe,
                cr.split.failure_frames,
                num(cr.split.mean_on_failures, 3),
                num(cr.split.mean_on_successes, 3),
                pct(Some(cr.split.failures_above_half)),
                num(cr.ece, 3)
            );
        }
        image(&mut s, written, figures::CALIBRATION, "calibration");
    }

    // Table 6.
    if let Some(rk) = &r.ranking {
        let _ = writeln!(
            s,
            "## Table 6 analogue: NFE = 1 vs NFE = {} ranking fidelity\n\nFinal {} model of \
             training seed {}. For each held-out observation ({} per task, drawn uniformly from held-out frames), K = {} \
             candidates are the same K noise samples x0^(k) scored two ways: by the one-step \
             boundary estimate x0 + v(x0, 0, c) (NFE = 1) and by {}-step Euler integration (the \
             reference); a candidate's score is its chunk score (Eq. 9).\n",
            rk.reference_nfe,
            rk.method.name(),
            r.analysis_seed,
            c.ranking_observations,
            rk.k,
            rk.reference_nfe
        );
        let _ = writeln!(
            s,
            "- *Kendall tau*: tau-b between the two K-vectors of scores, (C - D) / \
             sqrt((n0 - n1)(n0 - n2)), C / D concordant / discordant pairs, n0 = K(K-1)/2, n1 / n2 \
             pairs tied in either; averaged over observations.\n\
             - *Top-1 agree*: fraction of observations where both scorers pick the same candidate \
             (Eq. 17).\n\
             - *Pairwise acc*: over candidate pairs the reference orders strictly, the fraction \
             the NFE = 1 score orders the same way (ties count one half); averaged over \
             observations.\n\
             - *MC gain*: the fraction of the reference's best-of-K improvement kept when picking \
             by the NFE = 1 score: sum over observations of (ref[argmax s1] - mean ref) over the \
             sum of (max ref - mean ref).\n\
             - *kappa*: curvature of the reference path in the potential subspace, mean over its \
             Euler steps of ||v_i - D|| / ||D||, v_i the step velocity and D = x1 - x0 (0 for a \
             straight path at constant speed, when one Euler step is exact); median over \
             candidates and the fraction below 0.1.\n\
             - *Median tau by outcome*: the median per-observation tau over observations from \
             held-out episodes that succeeded / did not succeed (failure or partial), with their \
             counts; the paper: median tau >= 0.80 in both groups.\n"
        );
        let _ = writeln!(
            s,
            "| task | obs | Kendall tau | top-1 agree | pairwise acc | MC gain | kappa median | kappa < 0.1 | mean tau success / other | median tau success (n) / unsuccessful (n) |\n|---|---|---|---|---|---|---|---|---|---|"
        );
        let by_outcome = |b: &crate::ranking::TauByOutcome| {
            format!(
                "{} ({}) / {} ({})",
                opt(b.success_median, 3),
                b.success_n,
                opt(b.failure_median, 3),
                b.failure_n
            )
        };
        for t in &rk.per_task {
            let _ = writeln!(
                s,
                "| {} | {} | {} | {} | {} | {} | {} | {} | {} / {} | {} |",
                t.task,
                t.summary.observations,
                opt(t.summary.tau_mean, 3),
                pct(t.summary.top1),
                pct(t.summary.pairwise),
                pct(t.summary.mc_gain),
                opt(t.kappa_median, 3),
                pct(t.kappa_below_0_1),
                opt(t.tau_success, 3),
                opt(t.tau_failure, 3),
                by_outcome(&t.by_outcome)
            );
        }
        let o = &rk.overall;
        let _ = writeln!(
            s,
            "| **all** | {} | **{}** | **{}** | **{}** | **{}** | **{}** | **{}** | | **{}** |",
            o.observations,
            opt(o.tau_mean, 3),
            pct(o.top1),
            pct(o.pairwise),
            pct(o.mc_gain),
            opt(rk.kappa_median, 3),
            pct(rk.kappa_below_0_1),
            by_outcome(&rk.by_outcome)
        );
        let p = PAPER_TABLE6_MEAN;
        let _ = writeln!(
            s,
            "| paper (mean) | | {:.3} | {:.1}% | {:.1}% | {:.1}% | {:.3} | {:.1}% | | median tau >= 0.80 in both |",
            p.0, p.1, p.2, p.3, p.4, p.5
        );
        image(
            &mut s,
            written,
            figures::SCATTER,
            "NFE 1 vs reference scores",
        );
        image(
            &mut s,
            written,
            figures::RANKING_DIST,
            "tau by outcome and kappa",
        );
    }

    // Compute.
    let t = &r.timing;
    let _ = writeln!(
        s,
        "## Compute: one-step vs NFE = {} baseline\n\nTraining time per 1k steps, batch {}, \
         measured in this run on the same data: {} steps per variant, in 4 interleaved blocks \
         after one untimed warm-up step, on one core.\n",
        t.baseline_nfe, t.batch_size, t.steps
    );
    let _ = writeln!(s, "| variant | s per 1k steps |\n|---|---|");
    for (l, v) in &t.rows {
        let _ = writeln!(s, "| {l} | {v:.1} |");
    }
    let _ = writeln!(
        s,
        "\nRatio one-step / NFE = {}: {:.2} (paper: 8.4 h / 11 h = 0.76 per 5k steps on its \
         2-3B model); decoupled overhead over BC: {:.2}x.",
        t.baseline_nfe,
        t.one_step_s_per_1k / t.multi_step_s_per_1k,
        t.one_step_s_per_1k / t.bc_s_per_1k
    );
    image(&mut s, written, figures::COMPUTE, "training time");

    // Appendix E.
    if !r.curves.is_empty() {
        let _ = writeln!(
            s,
            "## Appendix E analogue: potential over time\n\nFF-decoupled chunk score (Eq. 9, \
             sampler NFE, mean of {} samples) every {} steps along one held-out successful and one \
             unsuccessful episode per task; dashed: the stage target y of the same frame.\n",
            c.potential_samples, c.curve_stride
        );
        let _ = writeln!(
            s,
            "| task | outcome | episode | steps | mean potential | stage completions at |\n|---|---|---|---|---|---|"
        );
        for cv in &r.curves {
            let mean = cv.potential.iter().sum::<f64>() / cv.potential.len().max(1) as f64;
            let _ = writeln!(
                s,
                "| {} | {} | {} | {} | {:.3} | {:?} |",
                cv.task,
                cv.outcome.as_str(),
                cv.episode,
                cv.steps.last().map_or(0, |x| x + 1),
                mean,
                cv.completions
            );
        }
        image(&mut s, written, figures::CURVES, "potential over time");
    }

    // Training.
    let _ = writeln!(
        s,
        "## Training runs\n\n| method | seed (init) | steps | wall | steps/s | final loss | checkpoint |\n|---|---|---|---|---|---|---|"
    );
    for tr in &r.training {
        let _ = writeln!(
            s,
            "| {} | {} ({}) | {} | {:.0} s | {:.1} | {:.4} | `{}` |",
            tr.method.name(),
            tr.seed,
            tr.policy_seed,
            if tr.critic_steps > 0 {
                format!("{} + {} critic", tr.steps, tr.critic_steps)
            } else {
                tr.steps.to_string()
            },
            tr.wall_s,
            tr.steps_per_s,
            tr.final_loss,
            tr.checkpoint.display()
        );
    }
    let _ = writeln!(
        s,
        "\nTraining runs (methods x seeds) train concurrently ({} threads, one run each), so \
         steps/s here is under load; the compute section above is the clean comparison. Each checkpoint opens with \
         `foresight eval --checkpoint <dir>`.",
        c.threads
    );
    if !r.notes.is_empty() {
        let _ = writeln!(s, "\n## Notes\n");
        for n in &r.notes {
            let _ = writeln!(s, "- {n}");
        }
    }
    let _ = writeln!(s, "\nRaw numbers: `results.json` beside this file.");
    s
}
