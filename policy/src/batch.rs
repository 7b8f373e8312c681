//! Training batches: chunks (i, t) cut from labeled episodes, normalized, with their stage
//! targets y_{i,t} (Eq. 10). Anchored action dimensions are made relative to the chunk's first
//! observation before normalization (`anchors.rs`).

use crate::config::{PolicyConfig, RolloutChunks, TargetLevel};
use crate::normalize::Normalizer;
use foresight_common::{Episode, EpisodeSource, StageLabels};
use rand::Rng;

/// One batch on the host, flat and row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct Batch {
    pub size: usize,
    /// [B, obs_dim], normalized.
    pub obs: Vec<f32>,
    /// [B, obs_dim], normalized: the observation where each chunk's stage attempt began
    /// (`BaselineState::StageEntry`); empty: each chunk's own observation.
    pub entry_obs: Vec<f32>,
    /// [B] task indices.
    pub task: Vec<i64>,
    /// [B, H, d_a], normalized (anchored dimensions relative to the chunk's first observation).
    pub actions: Vec<f32>,
    /// [B] chunk stage targets y in {0, 1}.
    pub y: Vec<f32>,
    /// [B] 1 when the chunk's episode succeeded (for filtered BC).
    pub success: Vec<f32>,
    /// [B] 1 when the chunk's episode is an expert demonstration (for
    /// `rollout_action_weight`, `demonstration_action_weight` and
    /// `demonstration_potential_weight`).
    pub demonstration: Vec<f32>,
    /// [B] the leading steps of each chunk its action term trains on (H: all of them;
    /// `RolloutChunks::Decisions` cuts a rollout's chunk at its decision's executed steps);
    /// a count of H or more, or an empty vector, trains every step.
    pub trained_steps: Vec<u32>,
}

/// A labeled episode as the datasets keep it: flat, row-major.
pub(crate) struct PreparedEpisode {
    pub task: i64,
    /// [T, obs_dim], normalized.
    pub obs: Vec<f32>,
    /// [T, d_a], raw (environment units): a chunk's targets depend on where it starts, so they
    /// are made relative and normalized when the chunk is cut.
    pub actions: Vec<f32>,
    /// [T, anchors], the raw observation values the anchored action dimensions are relative to.
    pub anchor_obs: Vec<f32>,
    pub y: Vec<f32>,
    /// [T] the step where the stage attempted at each step began.
    pub stage_entry: Vec<u32>,
    pub success: bool,
    pub demonstration: bool,
    /// The steps where the policy decided a chunk, in order: read only for a rollout under
    /// `RolloutChunks::Decisions`, empty otherwise.
    pub decisions: Vec<u32>,
}

impl PreparedEpisode {
    pub fn len(&self) -> usize {
        self.y.len()
    }
}

/// The policy's shape and normalizer, which turn labeled episodes into [`PreparedEpisode`]s
/// and prepared episodes into batch rows; shared by the chunk and the transition datasets.
pub(crate) struct ChunkLayout {
    pub horizon: usize,
    pub obs_dim: usize,
    pub action_dim: usize,
    tasks: Vec<String>,
    anchors: Vec<[usize; 2]>,
    normalizer: Normalizer,
    /// Fill [`Batch::entry_obs`] (only `BaselineState::StageEntry` reads it).
    entry_obs: bool,
    targets: TargetLevel,
    rollout_chunks: RolloutChunks,
}

impl ChunkLayout {
    pub fn new(config: &PolicyConfig, normalizer: Normalizer) -> Self {
        Self {
            horizon: config.horizon,
            obs_dim: config.obs_dim,
            action_dim: config.action_dim,
            tasks: config.tasks.clone(),
            anchors: config.action_anchors.clone(),
            normalizer,
            entry_obs: config.baseline_state == crate::config::BaselineState::StageEntry,
            targets: config.targets,
            rollout_chunks: config.rollout_chunks,
        }
    }

    /// The episode's labels and its checked, normalized arrays. Errors name the episode and
    /// what is wrong with it (no labels, label count, task, dimensions, non-finite values).
    pub fn prepare<'e>(
        &self,
        episode: &'e Episode,
    ) -> anyhow::Result<(&'e StageLabels, PreparedEpisode)> {
        let id = &episode.id;
        let labels = episode.labels.as_ref().ok_or_else(|| {
            anyhow::anyhow!("episode {id} has no stage labels; run it through the labeler first")
        })?;
        let t_len = episode.steps.len();
        anyhow::ensure!(
            labels.y.len() == t_len,
            "episode {id}: {} labels for {t_len} steps",
            labels.y.len()
        );
        let (task, obs, actions, anchor_obs) = checked_arrays(
            episode,
            &self.tasks,
            self.obs_dim,
            self.action_dim,
            &self.anchors,
            &self.normalizer,
        )?;
        let success = episode.is_success();
        let demonstration = matches!(episode.source, EpisodeSource::Expert);
        let decisions = if self.rollout_chunks == RolloutChunks::Decisions && !demonstration {
            let mut d: Vec<u32> = episode
                .decisions
                .iter()
                .map(|d| d.step)
                .filter(|&s| (s as usize) < t_len)
                .collect();
            d.sort_unstable();
            d.dedup();
            d
        } else {
            Vec::new()
        };
        let y = match self.targets {
            TargetLevel::Stage => labels.y.clone(),
            TargetLevel::Episode => vec![if success { 1.0 } else { 0.0 }; t_len],
        };
        let prepared = PreparedEpisode {
            task,
            obs,
            actions,
            anchor_obs,
            y,
            stage_entry: stage_entries(&labels.stage_of_step),
            success,
            demonstration,
            decisions,
        };
        Ok((labels, prepared))
    }

    /// An empty batch with room for `n` chunks.
    pub fn batch_with_capacity(&self, n: usize) -> Batch {
        Batch {
            size: 0,
            obs: Vec::with_capacity(n * self.obs_dim),
            entry_obs: Vec::with_capacity(if self.entry_obs { n * self.obs_dim } else { 0 }),
            task: Vec::with_capacity(n),
            actions: Vec::with_capacity(n * self.horizon * self.action_dim),
            y: Vec::with_capacity(n),
            success: Vec::with_capacity(n),
            demonstration: Vec::with_capacity(n),
            trained_steps: Vec::with_capacity(n),
        }
    }

    /// The chunk starts of `ep` and how many leading steps of each train the actions: every
    /// step with all H; or, for a rollout under `RolloutChunks::Decisions` (its `decisions`
    /// are kept only then), each decision's step with the steps it executed, listed once per
    /// executed step.
    pub fn chunk_starts(&self, ep: &PreparedEpisode) -> Vec<(u32, u32)> {
        let (t_len, h) = (ep.len() as u32, self.horizon as u32);
        if ep.decisions.is_empty() {
            return (0..t_len).map(|t| (t, h)).collect();
        }
        let ends = ep.decisions.iter().skip(1).copied().chain([t_len]);
        ep.decisions
            .iter()
            .zip(ends)
            .flat_map(|(&start, end)| {
                let executed = (end - start).min(h);
                std::iter::repeat_n((start, executed), executed as usize)
            })
            .collect()
    }

    /// Appends the chunk of `ep` that starts at step `t`, its action term on the first
    /// `trained` steps; steps past the episode's end repeat its last action. Anchored
    /// dimensions become relative to step t's observation, then the chunk is normalized.
    pub fn push_chunk(&self, b: &mut Batch, ep: &PreparedEpisode, t: usize, trained: u32) {
        let (h, da, dobs) = (self.horizon, self.action_dim, self.obs_dim);
        b.size += 1;
        b.obs.extend_from_slice(&ep.obs[t * dobs..(t + 1) * dobs]);
        if self.entry_obs {
            let e = ep.stage_entry[t] as usize;
            b.entry_obs
                .extend_from_slice(&ep.obs[e * dobs..(e + 1) * dobs]);
        }
        b.task.push(ep.task);
        let start = b.actions.len();
        if t + h <= ep.len() {
            b.actions
                .extend_from_slice(&ep.actions[t * da..(t + h) * da]);
        } else {
            for k in 0..h {
                let s = (t + k).min(ep.len() - 1);
                b.actions
                    .extend_from_slice(&ep.actions[s * da..(s + 1) * da]);
            }
        }
        let chunk = &mut b.actions[start..];
        let n = self.anchors.len();
        crate::anchors::relative_with(&self.anchors, &ep.anchor_obs[t * n..(t + 1) * n], da, chunk);
        self.normalizer.normalize_actions(chunk);
        b.y.push(ep.y[t]);
        b.success.push(if ep.success { 1.0 } else { 0.0 });
        b.demonstration
            .push(if ep.demonstration { 1.0 } else { 0.0 });
        b.trained_steps.push(trained);
    }
}

/// All chunk start points of a set of labeled episodes.
pub struct ChunkDataset {
    layout: ChunkLayout,
    episodes: Vec<PreparedEpisode>,
    /// (episode, t, trained steps) for every step t < T (or a rollout's decisions,
    /// `ChunkLayout::chunk_starts`); chunks that run past the end repeat the last action
    /// (hold still), as LeRobot and openpi pad them. Cut only where t + H <= T (Algorithm 1),
    /// no demonstration's last H - 1 steps, where it finishes its task, were ever trained on
    /// (docs/results.md, "What v8 is").
    index: Vec<(u32, u32, u32)>,
    /// Which episodes' chunks are drawn at all ([`TrainedChunks`]).
    trained: TrainedChunks,
    /// Episodes pushed but not held, since none of their chunks carries a loss.
    skipped: usize,
}

/// Which episodes a [`ChunkDataset`] holds: under filtered BC (with
/// `PolicyConfig::sample_trained_chunks`) only those whose chunks carry a loss, the successful
/// episodes of a source whose action weight is above 0, so that every row of a batch trains
/// ("filter, then BC") instead of a failure's row taking a slot at weight 0. Measured on v12:
/// with the masked rows a 2,500-step fine-tune trained on about 68 of its 128 rows, 32 with the
/// demonstrations alone (docs/results.md, "Batches of the chunks that train").
#[derive(Debug, Clone, Copy)]
struct TrainedChunks {
    filter: bool,
    demonstration_weight: f64,
    rollout_weight: f64,
}

impl TrainedChunks {
    fn new(config: &PolicyConfig) -> Self {
        Self {
            filter: config.sample_trained_chunks
                && config.objective == crate::methods::Method::FilteredBc,
            demonstration_weight: config.demonstration_action_weight,
            rollout_weight: config.rollout_action_weight,
        }
    }

    fn holds(&self, ep: &PreparedEpisode) -> bool {
        let weight = crate::loss::source_weight(
            ep.demonstration,
            self.demonstration_weight,
            self.rollout_weight,
        );
        !self.filter || (ep.success && weight > 0.0)
    }
}

impl ChunkDataset {
    pub fn new(config: &PolicyConfig, normalizer: Normalizer) -> Self {
        Self {
            layout: ChunkLayout::new(config, normalizer),
            episodes: Vec::new(),
            index: Vec::new(),
            trained: TrainedChunks::new(config),
            skipped: 0,
        }
    }

    /// Adds a labeled episode; returns the number of chunks it contributed (one per step; 0
    /// for an episode none of whose chunks trains, [`TrainedChunks`]). Errors name the episode
    /// and what is wrong with it, whether it is held or not.
    pub fn push(&mut self, episode: &Episode) -> anyhow::Result<usize> {
        let (_, prepared) = self.layout.prepare(episode)?;
        if !self.trained.holds(&prepared) {
            self.skipped += 1;
            return Ok(0);
        }
        let e = self.episodes.len() as u32;
        let starts = self.layout.chunk_starts(&prepared);
        let chunks = starts.len();
        self.index
            .extend(starts.into_iter().map(|(t, trained)| (e, t, trained)));
        self.episodes.push(prepared);
        Ok(chunks)
    }

    /// Number of chunks.
    pub fn len(&self) -> usize {
        self.index.len()
    }

    pub fn is_empty(&self) -> bool {
        self.index.is_empty()
    }

    /// Episodes held (their chunks are drawn).
    pub fn num_episodes(&self) -> usize {
        self.episodes.len()
    }

    /// Episodes pushed but not held: under filtered BC, the failures and any source whose
    /// action weight is 0.
    pub fn skipped_episodes(&self) -> usize {
        self.skipped
    }

    /// A batch of the chunks at `indices`.
    pub fn batch(&self, indices: &[usize]) -> Batch {
        let mut b = self.layout.batch_with_capacity(indices.len());
        for &i in indices {
            let (e, t, trained) = self.index[i];
            self.layout
                .push_chunk(&mut b, &self.episodes[e as usize], t as usize, trained);
        }
        b
    }

    /// A batch of `size` chunks drawn uniformly with replacement.
    pub fn sample(&self, rng: &mut impl Rng, size: usize) -> Batch {
        let idx: Vec<usize> = (0..size).map(|_| rng.random_range(0..self.len())).collect();
        self.batch(&idx)
    }
}

/// For each step, the first step of the run of equal stages it belongs to: where the attempt at
/// its stage began.
pub fn stage_entries(stage_of_step: &[u32]) -> Vec<u32> {
    let mut entry = 0u32;
    stage_of_step
        .iter()
        .enumerate()
        .map(|(t, s)| {
            if t > 0 && stage_of_step[t - 1] != *s {
                entry = t as u32;
            }
            entry
        })
        .collect()
}

/// Task index, normalized observations, raw actions, raw anchor values.
type EpisodeArrays = (i64, Vec<f32>, Vec<f32>, Vec<f32>);

/// An episode's task index, its normalized observations, raw actions and raw anchor values,
/// flat and checked (dimensions, finiteness); errors name the episode and the step.
fn checked_arrays(
    episode: &Episode,
    tasks: &[String],
    obs_dim: usize,
    action_dim: usize,
    anchors: &[[usize; 2]],
    normalizer: &Normalizer,
) -> anyhow::Result<EpisodeArrays> {
    let id = &episode.id;
    let task = tasks
        .iter()
        .position(|t| *t == episode.task)
        .ok_or_else(|| {
            anyhow::anyhow!(
                "episode {id}: task `{}` is not in the policy's tasks {tasks:?}",
                episode.task
            )
        })?;
    let t_len = episode.steps.len();
    let mut obs = Vec::with_capacity(t_len * obs_dim);
    let mut actions = Vec::with_capacity(t_len * action_dim);
    let mut anchor_obs = Vec::with_capacity(t_len * anchors.len());
    for (t, step) in episode.steps.iter().enumerate() {
        anyhow::ensure!(
            step.obs.len() == obs_dim && step.action.len() == action_dim,
            "episode {id} step {t}: obs/action have {}/{} values, the policy expects {obs_dim}/{action_dim}",
            step.obs.len(),
            step.action.len()
        );
        anyhow::ensure!(
            step.obs.iter().chain(&step.action).all(|v| v.is_finite()),
            "episode {id} step {t}: non-finite observation or action"
        );
        obs.extend_from_slice(&step.obs);
        actions.extend_from_slice(&step.action);
        anchor_obs.extend(crate::anchors::offsets(anchors, &step.obs));
    }
    for o in obs.chunks_mut(obs_dim) {
        normalizer.normalize_obs(o);
    }
    Ok((task as i64, obs, actions, anchor_obs))
}

impl Batch {
    /// The observations the baseline is read at for `state`, [B, obs_dim].
    pub fn baseline_obs(&self, state: crate::config::BaselineState) -> &[f32] {
        match state {
            crate::config::BaselineState::StageEntry if !self.entry_obs.is_empty() => {
                &self.entry_obs
            }
            _ => &self.obs,
        }
    }

    /// Rows `rows` of this batch, every per-chunk field cut alike.
    pub fn rows(&self, rows: std::ops::Range<usize>) -> Batch {
        let per_row = |v: &[f32]| -> Vec<f32> {
            if v.is_empty() {
                Vec::new()
            } else {
                let width = v.len() / self.size.max(1);
                v[rows.start * width..rows.end * width].to_vec()
            }
        };
        Batch {
            size: rows.len(),
            obs: per_row(&self.obs),
            entry_obs: per_row(&self.entry_obs),
            task: self.task[rows.clone()].to_vec(),
            actions: per_row(&self.actions),
            y: per_row(&self.y),
            success: per_row(&self.success),
            demonstration: per_row(&self.demonstration),
            trained_steps: if self.trained_steps.is_empty() {
                Vec::new()
            } else {
                self.trained_steps[rows].to_vec()
            },
        }
    }

    /// Concatenates batches (for mixing offline and online data).
    pub fn concat(parts: Vec<Batch>) -> Batch {
        let mut out = Batch {
            size: 0,
            obs: vec![],
            entry_obs: vec![],
            task: vec![],
            actions: vec![],
            y: vec![],
            success: vec![],
            demonstration: vec![],
            trained_steps: vec![],
        };
        // Entry observations only where some part has them (a part without: its own obs).
        let with_entry = parts.iter().any(|p| !p.entry_obs.is_empty());
        // Trained-step counts only where some part has them (a part without: all steps).
        let with_trained = parts.iter().any(|p| !p.trained_steps.is_empty());
        for p in parts {
            out.size += p.size;
            if with_entry && p.entry_obs.is_empty() {
                out.entry_obs.extend_from_slice(&p.obs);
            } else {
                out.entry_obs.extend(p.entry_obs);
            }
            out.obs.extend(p.obs);
            out.task.extend(p.task);
            out.actions.extend(p.actions);
            out.y.extend(p.y);
            out.success.extend(p.success);
            if with_trained && p.trained_steps.is_empty() {
                out.trained_steps
                    .extend(std::iter::repeat_n(u32::MAX, p.size));
            } else {
                out.trained_steps.extend(p.trained_steps);
            }
            out.demonstration.extend(p.demonstration);
        }
        out
    }
}
