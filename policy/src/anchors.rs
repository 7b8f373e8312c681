//! Chunk-relative action targets (openpi's delta actions).
//!
//! An environment names `[action index d, observation index o]` pairs (`EnvSpec::action_anchors`,
//! copied into `PolicyConfig::action_anchors`): action dimension d is an absolute target of the
//! quantity observed at o (a TCP coordinate, a wrist angle). For the chunk that starts at step t
//! the policy learns, for anchored d and every chunk step k,
//!
//! `target[k][d] = raw_action[t + k][d] - raw_obs[t][o]`
//!
//! in environment units, normalized afterwards with statistics fitted on those relative values;
//! at inference the denormalized chunk gets `raw_obs_now[o]` added back, where `obs_now` is the
//! observation the decision was made from. Unanchored dimensions are learned as they are.

use foresight_common::EnvSpec;

/// The anchor values of one raw observation: `obs[o]` for each pair, in the pairs' order.
pub fn offsets(anchors: &[[usize; 2]], obs: &[f32]) -> Vec<f32> {
    anchors.iter().map(|&[_, o]| obs[o]).collect()
}

/// Subtracts the anchor `offsets` (from [`offsets`]) from the anchored dimensions of every
/// action of a raw chunk ([.., d_a] flat).
pub fn relative_with(
    anchors: &[[usize; 2]],
    offsets: &[f32],
    action_dim: usize,
    chunk: &mut [f32],
) {
    for action in chunk.chunks_mut(action_dim) {
        for (&[d, _], &off) in anchors.iter().zip(offsets) {
            action[d] -= off;
        }
    }
}

/// Encodes a raw chunk ([.., d_a] flat) into chunk-relative targets for the observation `obs`
/// (raw) it starts from.
pub fn to_relative(anchors: &[[usize; 2]], obs: &[f32], action_dim: usize, chunk: &mut [f32]) {
    relative_with(anchors, &offsets(anchors, obs), action_dim, chunk);
}

/// Decodes chunk-relative targets (denormalized, [.., d_a] flat) into absolute environment
/// actions for the raw observation `obs` the decision was made from.
pub fn to_absolute(anchors: &[[usize; 2]], obs: &[f32], action_dim: usize, chunk: &mut [f32]) {
    for action in chunk.chunks_mut(action_dim) {
        for &[d, o] in anchors {
            action[d] += obs[o];
        }
    }
}

/// Indices within the action and observation, no action index twice.
pub fn validate(anchors: &[[usize; 2]], action_dim: usize, obs_dim: usize) -> anyhow::Result<()> {
    let mut seen = vec![false; action_dim];
    for &[d, o] in anchors {
        anyhow::ensure!(
            d < action_dim && o < obs_dim,
            "policy config: `action_anchors` pair [{d}, {o}] is out of range (action_dim {action_dim}, obs_dim {obs_dim})"
        );
        anyhow::ensure!(
            !seen[d],
            "policy config: `action_anchors` names action index {d} twice"
        );
        seen[d] = true;
    }
    Ok(())
}

/// The anchors every task of one environment shares; an error when two tasks disagree (one
/// policy serves them all).
pub fn shared_anchors<'a>(
    specs: impl IntoIterator<Item = &'a EnvSpec>,
) -> anyhow::Result<Vec<[usize; 2]>> {
    let mut shared: Option<(&str, &Vec<[usize; 2]>)> = None;
    for spec in specs {
        match shared {
            None => shared = Some((&spec.task, &spec.action_anchors)),
            Some((task, anchors)) => anyhow::ensure!(
                *anchors == spec.action_anchors,
                "tasks `{task}` and `{}` report different action anchors ({anchors:?} vs {:?}); one policy needs one action interface",
                spec.task,
                spec.action_anchors
            ),
        }
    }
    Ok(shared.map(|(_, a)| a.clone()).unwrap_or_default())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn encode_then_decode_with_the_same_obs_gives_the_raw_actions_back() {
        let anchors = [[0, 2], [2, 0]];
        let obs = [0.25, -3.0, 0.5];
        let raw = vec![0.7, 0.1, 0.3, 0.6, -0.2, 0.4];
        let mut chunk = raw.clone();
        to_relative(&anchors, &obs, 3, &mut chunk);
        assert_eq!(
            chunk,
            vec![0.7 - 0.5, 0.1, 0.3 - 0.25, 0.6 - 0.5, -0.2, 0.4 - 0.25]
        );
        to_absolute(&anchors, &obs, 3, &mut chunk);
        for (a, b) in chunk.iter().zip(&raw) {
            assert!((a - b).abs() < 1e-6, "{chunk:?} vs {raw:?}");
        }
    }

    #[test]
    fn tasks_of_one_env_must_share_their_anchors() {
        let spec = |task: &str, anchors: Vec<[usize; 2]>| EnvSpec {
            task: task.into(),
            instruction: String::new(),
            obs_dim: 4,
            action_dim: 2,
            privileged_dim: 0,
            control_hz: 10.0,
            max_steps: 10,
            stage_names: vec![],
            action_anchors: anchors,
            binary_actions: vec![],
        };
        let a = spec("a", vec![[0, 1]]);
        let b = spec("b", vec![[0, 1]]);
        let c = spec("c", vec![[1, 1]]);
        assert_eq!(shared_anchors([&a, &b]).unwrap(), vec![[0, 1]]);
        assert!(shared_anchors([&a, &c]).is_err());
        assert!(shared_anchors(std::iter::empty()).unwrap().is_empty());
    }
}
