//! The offline phase: read an MCAP dataset, label it, fit the normalizer, pretrain.

use anyhow::Context as _;
use foresight_common::Episode;
use foresight_common::mcap_episode::{list_episode_files, read_episode};
use foresight_labeler::{LabelOutcome, label_in_place};
use foresight_policy::normalize::Stats;
use foresight_policy::{Batch, ChunkDataset, Normalizer, PolicyConfig, StepStats, Trainer};
use rand::Rng;
use std::path::Path;

/// Reads every episode under `dir` and labels it from its stage events. Unreadable files are
/// errors naming the file; episodes with no label source are skipped and counted.
pub fn load_labeled_dataset(
    dir: &Path,
    progress: &dyn Fn(usize, usize),
) -> anyhow::Result<(Vec<Episode>, usize)> {
    let files =
        list_episode_files(dir).with_context(|| format!("listing dataset {}", dir.display()))?;
    anyhow::ensure!(
        !files.is_empty(),
        "dataset {} holds no .mcap episodes; run `foresight dataset generate --out {}`",
        dir.display(),
        dir.display()
    );
    let mut episodes = Vec::with_capacity(files.len());
    let mut unlabeled = 0;
    for (i, f) in files.iter().enumerate() {
        let mut ep = read_episode(f).map_err(|e| anyhow::anyhow!("{e}"))?;
        match label_in_place(&mut ep, None).map_err(|e| anyhow::anyhow!("{}: {e}", f.display()))? {
            LabelOutcome::Labeled(_) => episodes.push(ep),
            LabelOutcome::NoSource => unlabeled += 1,
        }
        progress(i + 1, files.len());
    }
    Ok((episodes, unlabeled))
}

/// Where a dataset's tasks come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DatasetKind {
    /// The embedded simulator's suite: its five tasks in their order, with their anchors.
    Embedded,
    /// Anything else (an imported LeRobotDataset, a robot's recordings): the tasks the
    /// episodes name, their dimensions from the data.
    Own,
}

/// What kind of dataset `dir` is: the embedded suite when it is absent (it is generated then),
/// holds the suite's `suite.json`, or, with neither `suite.json` nor an importer's
/// `import.json`, only episodes under directories named after the suite's tasks (suite v1
/// wrote no `suite.json`); the dataset's own otherwise.
pub fn dataset_kind(dir: &Path) -> anyhow::Result<DatasetKind> {
    if !dir.exists() || dir.join(foresight_sim::dataset::SUITE_FILE).exists() {
        return Ok(DatasetKind::Embedded);
    }
    if dir.join(IMPORT_FILE).exists() {
        return Ok(DatasetKind::Own);
    }
    let files =
        list_episode_files(dir).with_context(|| format!("listing dataset {}", dir.display()))?;
    let embedded = files.iter().all(|f| {
        f.parent()
            .and_then(|p| p.file_name())
            .and_then(|n| n.to_str())
            .is_some_and(|n| foresight_sim::TASKS.contains(&n))
    });
    Ok(if embedded {
        DatasetKind::Embedded
    } else {
        DatasetKind::Own
    })
}

/// The file `foresight dataset import` writes beside the episodes it imports.
pub const IMPORT_FILE: &str = "import.json";

/// At most about this many (chunk start, chunk step) pairs fit the anchored action dimensions.
const RELATIVE_ROWS: usize = 400_000;

/// Normalization statistics of the dataset's observations and actions, in `config`'s mode.
/// Unanchored action dimensions are fitted on the per-step actions; anchored ones
/// (`config.action_anchors`) on the chunk-relative targets the policy learns,
/// `a[t + k][d] - obs[t][o]` for chunk steps k < H (past the end the last action repeats, as in
/// the batches), over every chunk start t or, on large datasets, a deterministic stride of them.
pub fn fit_normalizer(episodes: &[Episode], config: &PolicyConfig) -> anyhow::Result<Normalizer> {
    let first = episodes
        .first()
        .and_then(|e| e.steps.first())
        .context("no steps to fit the normalizer on")?;
    let (od, ad) = (first.obs.len(), first.action.len());
    let steps = episodes.iter().flat_map(|e| &e.steps);
    let obs = Stats::fit("observation", od, steps.clone().map(|s| s.obs.as_slice()))?;
    let mut action = Stats::fit("action", ad, steps.map(|s| s.action.as_slice()))?;
    let anchors = &config.action_anchors;
    if !anchors.is_empty() {
        let h = config.horizon.max(1);
        let total: usize = episodes.iter().map(|e| e.steps.len()).sum::<usize>() * h;
        let stride = total.div_ceil(RELATIVE_ROWS).max(1);
        let mut rows: Vec<f32> = Vec::with_capacity((total / stride + 1) * anchors.len());
        for ep in episodes {
            let n = ep.steps.len();
            for t in (0..n).step_by(stride) {
                let o = &ep.steps[t].obs;
                for k in 0..h {
                    let a = &ep.steps[(t + k).min(n - 1)].action;
                    for &[d, oi] in anchors {
                        anyhow::ensure!(
                            d < a.len() && oi < o.len(),
                            "episode {}: action anchor [{d}, {oi}] is out of range of its {}/{} action/observation values",
                            ep.id,
                            a.len(),
                            o.len()
                        );
                        rows.push(a[d] - o[oi]);
                    }
                }
            }
        }
        let rel = Stats::fit(
            "chunk-relative action",
            anchors.len(),
            rows.chunks(anchors.len()),
        )?;
        for (j, &[d, _]) in anchors.iter().enumerate() {
            action.mean[d] = rel.mean[j];
            action.std[d] = rel.std[j];
            action.q01[d] = rel.q01[j];
            action.q99[d] = rel.q99[j];
        }
    }
    Ok(Normalizer::new(config.normalization, obs, action))
}

/// Chunks of every episode; errors name the episode.
pub fn chunk_dataset(
    config: &PolicyConfig,
    normalizer: &Normalizer,
    episodes: &[Episode],
) -> anyhow::Result<ChunkDataset> {
    let mut data = ChunkDataset::new(config, normalizer.clone());
    for ep in episodes {
        data.push(ep)?;
    }
    Ok(data)
}

/// The fraction of a batch to draw from the online chunks: `cap` as it is (`Fixed`), or the
/// online chunks' share of all chunks, at most `cap` (`Proportional`).
pub fn online_share(
    mixing: crate::config::OnlineMixing,
    cap: f64,
    offline_chunks: usize,
    online_chunks: usize,
) -> f64 {
    match mixing {
        crate::config::OnlineMixing::Fixed => cap,
        crate::config::OnlineMixing::Proportional => {
            let all = offline_chunks + online_chunks;
            if all == 0 {
                0.0
            } else {
                (online_chunks as f64 / all as f64).min(cap)
            }
        }
    }
}

/// A batch mixing offline and online chunks: `online_fraction` of it from `online` when that
/// has data, the rest from `offline`.
pub fn mixed_batch(
    offline: &ChunkDataset,
    online: &ChunkDataset,
    size: usize,
    online_fraction: f64,
    rng: &mut impl Rng,
) -> Batch {
    let n_online = if online.is_empty() {
        0
    } else {
        ((size as f64) * online_fraction).round() as usize
    };
    let n_online = if offline.is_empty() {
        size
    } else {
        n_online.min(size)
    };
    let mut parts = Vec::new();
    if n_online < size {
        parts.push(offline.sample(rng, size - n_online));
    }
    if n_online > 0 {
        parts.push(online.sample(rng, n_online));
    }
    Batch::concat(parts)
}

/// `steps` gradient steps on `data`; `progress` sees every step's stats.
pub fn pretrain(
    trainer: &mut Trainer,
    data: &ChunkDataset,
    steps: u64,
    batch_size: usize,
    progress: &mut dyn FnMut(&StepStats),
) -> anyhow::Result<()> {
    anyhow::ensure!(
        !data.is_empty(),
        "no training chunks (episodes shorter than the horizon?)"
    );
    for _ in 0..steps {
        let batch = data.sample(&mut trainer.rng, batch_size);
        let stats = trainer.train_step(&batch)?;
        progress(&stats);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::OnlineMixing;

    #[test]
    fn the_online_share_is_fixed_or_follows_the_chunks_up_to_its_cap() {
        assert_eq!(online_share(OnlineMixing::Fixed, 0.5, 1000, 1), 0.5);
        assert_eq!(online_share(OnlineMixing::Proportional, 0.5, 900, 100), 0.1);
        assert_eq!(online_share(OnlineMixing::Proportional, 0.5, 100, 900), 0.5);
        assert_eq!(online_share(OnlineMixing::Proportional, 0.5, 0, 0), 0.0);
        assert_eq!(online_share(OnlineMixing::Proportional, 0.5, 0, 10), 0.5);
    }
}
