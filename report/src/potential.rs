//! Batched potential read-outs of a trained policy: the generated potential of K candidates per
//! observation after N Euler steps (Eq. 9 at N = the sampler's NFE; Eq. 12-14 at N = 1), and,
//! for the curvature, the potential coordinates along the whole path.

use burn::prelude::*;
use foresight_common::Episode;
use foresight_policy::Policy;
use foresight_policy::model::Context;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

/// One observation to score: the raw (unnormalized) state and the task index.
#[derive(Debug, Clone, Copy)]
pub struct Frame<'a> {
    pub obs: &'a [f32],
    pub task: usize,
}

/// The potential part of K candidates per frame, candidate (b, k) at row b K + k.
pub struct PotentialPaths {
    pub k: usize,
    /// [B K][H]: potential coordinates of the endpoint after `nfe` steps.
    pub end: Vec<Vec<f32>>,
    /// [B K][nfe + 1][H] when recorded: the potential coordinates at sigma = 0, 1/N, ..., 1.
    pub path: Option<Vec<Vec<Vec<f32>>>>,
}

impl PotentialPaths {
    /// Chunk score (1/H) sum_j s_j (Eq. 9) of candidate row `row`.
    pub fn score(&self, row: usize) -> f64 {
        let s = &self.end[row];
        s.iter().map(|&v| v as f64).sum::<f64>() / s.len().max(1) as f64
    }
}

/// Standard normal noise for `n` candidates of `policy`, [n, H, d_a + 1] flat.
pub fn draw_noise(policy: &Policy, rng: &mut impl Rng, n: usize) -> Vec<f32> {
    (0..n * policy.endpoint_len())
        .map(|_| rng.sample::<f32, _>(StandardNormal))
        .collect()
}

fn potential_column(x: &Tensor<3>) -> anyhow::Result<Vec<Vec<f32>>> {
    let [b, h, t] = x.dims();
    let flat = x
        .clone()
        .narrow(2, t - 1, 1)
        .reshape([b, h])
        .into_data()
        .try_into_vec::<f32>()
        .map_err(|e| anyhow::anyhow!("reading the potential: {e:?}"))?;
    Ok(flat.chunks(h).map(|c| c.to_vec()).collect())
}

/// Integrates `noise.len() / (frames.len() H (d_a + 1))` candidates per frame for `nfe` Euler
/// steps, sigma: 0 -> 1, exactly as the sampler does (so NFE = 1 is the boundary estimate
/// x0 + v(x0, 0, c) of Eq. 12). `record` keeps the potential along the path.
pub fn potential_paths(
    policy: &Policy,
    frames: &[Frame],
    noise: &[f32],
    nfe: usize,
    record: bool,
) -> anyhow::Result<PotentialPaths> {
    let cfg = &policy.config;
    let (h, t) = (cfg.horizon, cfg.token_dim());
    anyhow::ensure!(!frames.is_empty(), "no frames to score");
    anyhow::ensure!(nfe >= 1, "NFE must be >= 1");
    let per = noise.len() / (frames.len() * h * t);
    anyhow::ensure!(
        per >= 1 && noise.len() == per * frames.len() * h * t,
        "noise has {} values, expected a multiple of frames x H x (d_a + 1) = {}",
        noise.len(),
        frames.len() * h * t
    );
    let rows = frames.len() * per;
    let mut obs = Vec::with_capacity(rows * cfg.obs_dim);
    let mut task = Vec::with_capacity(rows);
    for f in frames {
        anyhow::ensure!(
            f.obs.len() == cfg.obs_dim,
            "observation has {} values, the policy expects {}",
            f.obs.len(),
            cfg.obs_dim
        );
        let mut o = f.obs.to_vec();
        policy.normalizer.normalize_obs(&mut o);
        for _ in 0..per {
            obs.extend_from_slice(&o);
            task.push(f.task as i64);
        }
    }
    let device = &policy.device;
    let context = Context::from_host(obs, task, device);
    let cond = policy.model.encode(&context);
    let x0 = Tensor::<3>::from_data(TensorData::new(noise.to_vec(), [rows, h, t]), device);
    let mut x = foresight_policy::flow::flow_start(&policy.model, x0, true);
    let mut path: Option<Vec<Vec<Vec<f32>>>> =
        record.then(|| (0..rows).map(|_| Vec::with_capacity(nfe + 1)).collect());
    if let Some(p) = path.as_mut() {
        for (row, s) in potential_column(&x)?.into_iter().enumerate() {
            p[row].push(s);
        }
    }
    let dt = 1.0 / nfe as f32;
    for i in 0..nfe {
        let sigma = Tensor::<1>::full([rows], i as f32 * dt, device);
        let v = policy.model.forward_encoded(x.clone(), sigma, cond.clone());
        x = x + v * dt;
        if let Some(p) = path.as_mut() {
            for (row, s) in potential_column(&x)?.into_iter().enumerate() {
                p[row].push(s);
            }
        }
    }
    Ok(PotentialPaths {
        k: per,
        end: potential_column(&x)?,
        path,
    })
}

/// Mean chunk score of `samples` fresh candidates per frame at `nfe` Euler steps, for many
/// frames (processed `batch` frames at a time). `progress(done)` sees the frames done.
pub fn frame_scores(
    policy: &Policy,
    frames: &[Frame],
    samples: usize,
    nfe: usize,
    rng: &mut impl Rng,
    progress: &mut dyn FnMut(usize),
) -> anyhow::Result<Vec<f64>> {
    let batch = (256 / samples.max(1)).max(1);
    let mut out = Vec::with_capacity(frames.len());
    for chunk in frames.chunks(batch) {
        let noise = draw_noise(policy, rng, chunk.len() * samples);
        let p = potential_paths(policy, chunk, &noise, nfe, false)?;
        for b in 0..chunk.len() {
            let s: f64 = (0..samples).map(|k| p.score(b * samples + k)).sum();
            out.push(s / samples as f64);
        }
        progress(out.len());
    }
    Ok(out)
}

/// Every (episode, step) of `episodes`.
pub(crate) fn all_frames(episodes: &[Episode]) -> Vec<(usize, usize)> {
    episodes
        .iter()
        .enumerate()
        .flat_map(|(e, ep)| (0..ep.steps.len()).map(move |t| (e, t)))
        .collect()
}

/// `n` of `frames` drawn without replacement, in their order (all of them when fewer).
pub(crate) fn sample_frames(
    frames: &[(usize, usize)],
    n: usize,
    rng: &mut ChaCha8Rng,
) -> Vec<(usize, usize)> {
    if frames.len() <= n {
        return frames.to_vec();
    }
    let mut idx = rand::seq::index::sample(rng, frames.len(), n).into_vec();
    idx.sort_unstable();
    idx.into_iter().map(|i| frames[i]).collect()
}

/// The stage target y of step `t` (0 for an unlabeled episode).
pub(crate) fn label_of(ep: &Episode, t: usize) -> f64 {
    ep.labels.as_ref().map_or(0.0, |l| l.y[t] as f64)
}
