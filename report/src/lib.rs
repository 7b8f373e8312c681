//! Reproducing the paper on the embedded suite (issue 5): train BC, filtered BC and both
//! ForesightFlow variants from one dataset, evaluate them under the paper's protocols and write
//! `reports/<name>/report.md` with PNG figures.
//!
//! | paper | file |
//! |---|---|
//! | Kendall tau, top-1 agreement, pairwise accuracy, MC gain (Table 6) | `ranking.rs` |
//! | calibration curve, ECE, potential on failure vs success frames (Figure 5) | `calibration.rs` |
//! | curvature kappa of the potential path (Table 6, Figure 9a) | `curvature.rs` |
//! | batched potential read-outs at any NFE (Eq. 9, 12-14) | `potential.rs` |
//! | Figure 5 for one method (`CalibrationRun`) / Table 6 for one method (`Ranking`) | `calibration.rs` / `ranking.rs` |
//! | the one-step baseline's cost (`Timing`) / appendix E's potential curves (`Curve`) | `timing.rs` / `curves.rs` |
//! | a run's settings (`ReproduceConfig`), provenance and progress hooks | `config.rs` |
//! | the pipeline: the list of phases and the results they fill | `reproduce.rs` |
//! | training seeds pooled: SR with Wilson intervals, score spread | `seeds.rs` |
//! | PNG charts (plotters, embedded font) / the report's figures | `plots.rs` / `figures.rs` |
//! | `report.md` | `markdown.rs` |

pub mod calibration;
pub mod config;
pub mod curvature;
pub mod curves;
pub mod figures;
pub mod markdown;
pub mod plots;
pub mod potential;
pub mod ranking;
pub mod reproduce;
pub mod seeds;
pub mod timing;

pub use config::{Hooks, Provenance, ReproduceConfig};
pub use reproduce::{Results, run};

use anyhow::Context as _;
use std::path::{Path, PathBuf};

/// Writes `results.json`, the figures and `report.md` into `dir`; returns the report's path.
pub fn write_report(results: &Results, dir: &Path) -> anyhow::Result<PathBuf> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    std::fs::write(
        dir.join("results.json"),
        serde_json::to_vec_pretty(results)?,
    )
    .with_context(|| format!("writing {}", dir.join("results.json").display()))?;
    let written = figures::write_figures(results, dir)?;
    let path = dir.join("report.md");
    std::fs::write(&path, markdown::render(results, &written))
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(path)
}
