//! The tiny reproduction the pipeline tests run: a 4-episode dataset of one task and the
//! smallest settings that still exercise every analysis, with two training seeds, every method
//! fine-tuned from a tiny base policy.

use foresight_report::{Hooks, Provenance, ReproduceConfig, Results};
use foresight_sim::{DatasetConfig, generate_dataset};
use std::path::Path;

/// Generates the dataset under `root` and returns the config writing to `root/reports/<name>`.
pub fn tiny_config(root: &Path, name: &str) -> ReproduceConfig {
    let data = root.join("data");
    let task = "set_paper_roll";
    generate_dataset(
        &data,
        &DatasetConfig {
            expert: 2,
            autonomous: 2,
            tasks: vec![task.into()],
            threads: 2,
            resume: false,
            draw: 0,
        },
        |_, _| {},
    )
    .unwrap();

    let mut cfg = ReproduceConfig::quick(data);
    cfg.name = name.into();
    cfg.out_dir = root.join("reports").join(name);
    cfg.steps = 3;
    cfg.seeds = 2;
    cfg.batch_size = 8;
    cfg.model.d_model = 16;
    cfg.model.depth = 1;
    cfg.model.heads = 2;
    cfg.model.nfe = 3;
    cfg.eval_tasks = vec![task.into()];
    cfg.stage_task = task.into();
    cfg.trials = 2;
    cfg.holdout_every = 2;
    cfg.calibration_frames = 24;
    cfg.potential_samples = 2;
    cfg.ranking_observations = 3;
    cfg.ranking_reference_nfe = 6;
    cfg.timing_steps = 4;
    cfg.timing_baseline_nfe = 3;
    cfg.curve_stride = 40;
    cfg.threads = 2;
    // A tiny base every method fine-tunes from: one demonstration per task, a few steps.
    cfg.base = Some(root.join("base"));
    cfg.base_steps = 5;
    cfg.base_experts = 1;
    cfg
}

/// Runs the reproduction quietly, with a test provenance.
pub fn run(cfg: &ReproduceConfig) -> Results {
    let provenance = Provenance {
        command: "test".into(),
        commit: "test".into(),
    };
    foresight_report::run(cfg, provenance, &Hooks::quiet()).unwrap()
}
