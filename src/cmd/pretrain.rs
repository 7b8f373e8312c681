//! `foresight pretrain`: the base policy every method fine-tunes from (learner/src/pretrain.rs):
//! BC on a separate set of scripted expert demonstrations, cached in `--out` with `base.json`.

use foresight_learner::pretrain::{
    Base, DEFAULT_BASE_DIR, DEFAULT_BASE_EXPERTS, DEFAULT_BASE_STEPS, PretrainProgress,
    PretrainSettings, ensure_base, pretrain_base,
};
use indicatif::{ProgressBar, ProgressStyle};
use std::path::{Path, PathBuf};

#[derive(clap::Args)]
pub struct PretrainArgs {
    /// Where the base's checkpoint and base.json go (reproduce's and up's default `--base`).
    #[arg(long, default_value = DEFAULT_BASE_DIR)]
    pub out: PathBuf,
    /// Gradient steps (the cosine schedule decays over all of them).
    #[arg(long, default_value_t = DEFAULT_BASE_STEPS)]
    pub steps: u64,
    /// Scripted expert demonstrations per task (seeds 3,000,000 + i, which no dataset uses).
    #[arg(long, default_value_t = DEFAULT_BASE_EXPERTS)]
    pub expert: usize,
    /// Chunks per gradient step (default: the learner's batch_size).
    #[arg(long)]
    pub batch_size: Option<usize>,
    /// Tasks demonstrated (repeatable; default: all five).
    #[arg(long = "task")]
    pub tasks: Vec<String>,
    /// Threads each training step splits its batch over (0.94-1.29x at 2 on 2 cores,
    /// docs/benchmarks.md; the base then differs from a 1-thread base by float rounding).
    #[arg(long, default_value_t = 1)]
    pub train_threads: usize,
    /// Pretrain again even when `--out` holds a base with these settings.
    #[arg(long)]
    pub force: bool,
    /// The model's seed (its initial weights, batch order and flow noise; default the
    /// learner's, 0): another seed gives another base of the same recipe, so the spread of
    /// its success rate over training seeds can be measured.
    #[arg(long)]
    pub seed: Option<u64>,
}

/// The base's settings `args` ask for.
fn settings_of(args: &PretrainArgs) -> PretrainSettings {
    let mut settings = PretrainSettings {
        steps: args.steps,
        experts_per_task: args.expert,
        train_threads: args.train_threads,
        ..PretrainSettings::default()
    };
    if let Some(b) = args.batch_size {
        settings.batch_size = b;
    }
    if !args.tasks.is_empty() {
        settings.tasks = args.tasks.clone();
    }
    if let Some(seed) = args.seed {
        settings.model.seed = seed;
    }
    settings
}

pub fn run(args: PretrainArgs) -> anyhow::Result<()> {
    let settings = settings_of(&args);
    println!(
        "foresight pretrain: BC for {} steps (batch {}) on {} expert demonstrations per task of {} \
         (seeds {}+), model {:?} d_model {} depth {} seed {}; output {}",
        settings.steps,
        settings.batch_size,
        settings.experts_per_task,
        settings.tasks.join(", "),
        settings.seed_base,
        settings.model.backbone,
        settings.model.d_model,
        settings.model.depth,
        settings.model.seed,
        args.out.display()
    );
    let base = with_bars(&args.out, &settings, args.force)?;
    let i = &base.info;
    println!(
        "base: {}\n{} episodes ({} successful), {} chunks; {:.0} s generating, {:.0} s training \
         ({:.1} steps/s); checkpoint {} (base.json beside it; `foresight eval --checkpoint {}`)",
        base.summary(),
        i.episodes,
        i.expert_successes,
        i.chunks,
        i.generate_s,
        i.train_s,
        i.steps_per_s,
        base.dir.display(),
        base.dir.display()
    );
    Ok(())
}

/// [`ensure_base`] (or, with `force`, [`pretrain_base`]) with progress bars for the
/// demonstrations and the gradient steps.
pub fn with_bars(dir: &Path, settings: &PretrainSettings, force: bool) -> anyhow::Result<Base> {
    let style = |unit: &str| {
        ProgressStyle::with_template(&format!(
            "{{msg:>14}} [{{bar:40}}] {{pos}}/{{len}} {unit} ({{per_sec}}, eta {{eta}})"
        ))
        .expect("valid template")
        .progress_chars("=> ")
    };
    // The bars appear with the first event: a cached base draws none.
    let experts = std::sync::OnceLock::new();
    let steps = std::sync::OnceLock::new();
    let progress = |p: PretrainProgress| match p {
        PretrainProgress::Generate(d, t) => {
            let bar = experts.get_or_init(|| {
                let b = ProgressBar::new(t as u64).with_style(style("episodes"));
                b.set_message("experts");
                b
            });
            bar.set_position(d as u64);
            if d == t {
                bar.finish();
            }
        }
        PretrainProgress::Train(s, t) => {
            let bar = steps.get_or_init(|| ProgressBar::new(t).with_style(style("steps")));
            if s.step % 10 == 0 || s.step == t {
                bar.set_position(s.step);
                bar.set_message(format!("loss {:.3}", s.loss));
            }
            if s.step == t {
                bar.finish();
            }
        }
    };
    let env = super::sim_interface()?;
    if force {
        pretrain_base(dir, settings, &env, &progress)
    } else {
        ensure_base(dir, settings, &env, &progress)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        args: PretrainArgs,
    }

    #[test]
    fn the_seed_flag_sets_the_models_seed_and_without_it_the_learners_stays() {
        let default = settings_of(&Cli::parse_from(["pretrain"]).args);
        assert_eq!(default.model.seed, PretrainSettings::default().model.seed);
        let seeded = settings_of(&Cli::parse_from(["pretrain", "--seed", "7"]).args);
        assert_eq!(seeded.model.seed, 7);
        // A cached base of the default seed is reused for the default, not for another seed.
        let cached = foresight_learner::pretrain::BaseInfo {
            suite_version: foresight_sim::SUITE_VERSION,
            settings: PretrainSettings {
                model: default.base_model(),
                ..default.clone()
            },
            policy: String::new(),
            episodes: 0,
            expert_successes: 0,
            chunks: 0,
            generate_s: 0.0,
            train_s: 0.0,
            wall_s: 0.0,
            steps_per_s: 0.0,
            final_loss: 0.0,
            content_hash: String::new(),
        };
        assert!(cached.matches(&default));
        assert!(!cached.matches(&seeded));
    }
}
