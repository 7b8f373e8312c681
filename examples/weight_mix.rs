//! Weight-space interpolation between a base policy and a policy fine-tuned from it (WiSE-FT,
//! Wortsman et al. 2022): theta_alpha = (1 - alpha) theta_base + alpha theta_tuned, written as a
//! checkpoint per alpha so `foresight eval` scores it. A fine-tune starts from the base's
//! weights, so the two lie in one basin and every point between them is a working policy.
//!
//! ```sh
//! BASE=data/base-v12 TUNED=runs/off-f1/checkpoints/latest ALPHAS=0.3,0.5 OUT=runs/mix \
//!   cargo run --release --example weight_mix
//! foresight eval --checkpoint runs/mix-0.5 --trials 50 --k 5
//! ```
use foresight_policy::critic::soft_update;
use foresight_policy::{Policy, fine_tune_trainer, load_policy, save_checkpoint};

#[path = "support/mod.rs"]
mod support;
use support::env;

fn main() -> anyhow::Result<()> {
    let base_dir: String = env("BASE", "data/base-v12".to_string());
    let tuned_dir: String = env("TUNED", String::new());
    anyhow::ensure!(
        !tuned_dir.is_empty(),
        "set TUNED to the fine-tuned checkpoint (its base is BASE, default data/base-v12)"
    );
    let alphas: String = env("ALPHAS", "0.5".to_string());
    let out: String = env("OUT", "runs/mix".to_string());
    let base = load_policy(base_dir.as_ref(), None)?;
    let tuned = load_policy(tuned_dir.as_ref(), None)?;
    // The base in the tuned policy's shape (a potential trunk the base lacks starts as the
    // fine-tune's did), so the two networks visit the same parameters in the same order.
    let start = fine_tune_trainer(tuned.config.clone(), &base)?.policy();
    for alpha in alphas.split(',') {
        let a: f32 = alpha
            .trim()
            .parse()
            .map_err(|e| anyhow::anyhow!("ALPHAS: {alpha:?} is not a number ({e})"))?;
        anyhow::ensure!((0.0..=1.0).contains(&a), "ALPHAS: {a} is outside [0, 1]");
        let mixed = soft_update(start.model.clone(), &tuned.model, a);
        let policy = Policy::new(
            tuned.config.clone(),
            tuned.normalizer.clone(),
            mixed,
            tuned.device.clone(),
        );
        let dir = format!("{out}-{}", alpha.trim());
        save_checkpoint(
            &fine_tune_trainer(tuned.config.clone(), &policy)?,
            dir.as_ref(),
        )?;
        println!("alpha {a}: {dir}");
    }
    Ok(())
}
