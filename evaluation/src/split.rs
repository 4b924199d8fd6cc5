//! Train / held-out split of a recorded dataset by episode: every transition of one
//! (actor, environment, episode) goes to the same side, so held-out windows come from
//! trajectories no model has seen.

use std::collections::HashMap;

use anyhow::Context as _;
use rand::rngs::StdRng;
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rwm_learner::replay::ReplayBuffer;
use rwm_protocol::log::Dataset;
use rwm_protocol::TransitionBatch;

/// The two sides of the split, each a replay buffer.
#[derive(Debug)]
pub(crate) struct Split {
    /// Training episodes.
    pub(crate) train: ReplayBuffer,
    /// Held-out episodes.
    pub(crate) held_out: ReplayBuffer,
    /// Episodes on each side: (train, held-out).
    pub(crate) episodes: (usize, usize),
}

/// (actor, env, episode): one trajectory.
type EpisodeKey = (String, u32, u64);

/// Splits `dataset` so that about `held_out_fraction` of its episodes (at least one, and
/// at least one left for training) are held out; which ones is decided by `seed`.
pub(crate) fn split_by_episode(dataset: &Dataset, held_out_fraction: f64, seed: u64) -> anyhow::Result<Split> {
    let mut keys: Vec<EpisodeKey> = Vec::new();
    let mut seen: HashMap<EpisodeKey, ()> = HashMap::new();
    for b in &dataset.batches {
        for i in 0..b.count as usize {
            let key = (b.actor_id.clone(), b.env[i], b.episode[i]);
            if seen.insert(key.clone(), ()).is_none() {
                keys.push(key);
            }
        }
    }
    anyhow::ensure!(
        keys.len() >= 2,
        "the dataset holds {} episode(s); a train / held-out split needs at least 2: record longer or with more environments",
        keys.len()
    );
    keys.shuffle(&mut StdRng::seed_from_u64(seed));
    let held = ((keys.len() as f64 * held_out_fraction).round() as usize).clamp(1, keys.len() - 1);
    let held_out_keys: HashMap<EpisodeKey, ()> = keys[..held].iter().map(|k| (k.clone(), ())).collect();

    let capacity = dataset.transitions().max(1);
    let (mut train, mut held_out) = (ReplayBuffer::new(capacity), ReplayBuffer::new(capacity));
    for b in &dataset.batches {
        let spec = dataset
            .specs
            .get(&b.actor_id)
            .with_context(|| format!("dataset batch from actor {:?} has no robot spec in the dataset", b.actor_id))?;
        let (o, a, c) = (spec.obs_dim(), spec.act_dim(), spec.priv_dim());
        let rows: Vec<bool> = (0..b.count as usize)
            .map(|i| held_out_keys.contains_key(&(b.actor_id.clone(), b.env[i], b.episode[i])))
            .collect();
        for (buffer, side) in [(&mut train, false), (&mut held_out, true)] {
            let part = select_rows(b, &rows, side, o, a, c);
            if part.count > 0 {
                buffer.add_batch(&part, o, a, c)?;
            }
        }
    }
    Ok(Split { train, held_out, episodes: (keys.len() - held, held) })
}

/// The rows of `b` whose flag equals `side`, every column kept in step.
fn select_rows(b: &TransitionBatch, flags: &[bool], side: bool, o: usize, a: usize, c: usize) -> TransitionBatch {
    let n = b.count as usize;
    let cmd = b.command.len().checked_div(n).unwrap_or(0);
    let keep: Vec<usize> = (0..n).filter(|&i| flags[i] == side).collect();
    let pick = |values: &[f32], width: usize| -> Vec<f32> {
        keep.iter().flat_map(|&i| values[i * width..(i + 1) * width].iter().copied()).collect()
    };
    TransitionBatch {
        actor_id: b.actor_id.clone(),
        count: keep.len() as u32,
        env: keep.iter().map(|&i| b.env[i]).collect(),
        episode: keep.iter().map(|&i| b.episode[i]).collect(),
        step: keep.iter().map(|&i| b.step[i]).collect(),
        obs: pick(&b.obs, o),
        action: pick(&b.action, a),
        reward: keep.iter().map(|&i| b.reward.get(i).copied().unwrap_or(0.0)).collect(),
        next_obs: pick(&b.next_obs, o),
        next_privileged: pick(&b.next_privileged, c),
        terminated: keep.iter().map(|&i| b.terminated[i]).collect(),
        truncated: keep.iter().map(|&i| b.truncated[i]).collect(),
        command: pick(&b.command, cmd),
        ..b.clone()
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use rwm_protocol::{RobotSpec, VectorLayout};

    /// 3 envs x 2 episodes of 10 steps; obs = [env, episode], one batch per step.
    fn dataset() -> Dataset {
        let spec = RobotSpec {
            actor_id: "a".into(),
            observation: Some(VectorLayout::from_fields(&[("q", 2, "1")])),
            action: Some(VectorLayout::from_fields(&[("a", 1, "1")])),
            ..Default::default()
        };
        let mut data = Dataset::default();
        data.specs.insert("a".into(), spec);
        for episode in 0..2u64 {
            for t in 0..10u32 {
                let envs = [0u32, 1, 2];
                data.batches.push(TransitionBatch {
                    actor_id: "a".into(),
                    count: 3,
                    env: envs.to_vec(),
                    episode: vec![episode; 3],
                    step: vec![t; 3],
                    obs: envs.iter().flat_map(|&e| [e as f32, episode as f32]).collect(),
                    action: vec![0.0; 3],
                    reward: vec![0.0; 3],
                    next_obs: envs.iter().flat_map(|&e| [e as f32, episode as f32]).collect(),
                    terminated: vec![false; 3],
                    truncated: vec![t == 9; 3],
                    ..Default::default()
                });
            }
        }
        data
    }

    #[test]
    fn episodes_go_whole_to_one_side() {
        let data = dataset();
        let split = split_by_episode(&data, 0.34, 7).unwrap();
        assert_eq!(split.episodes, (4, 2));
        assert_eq!(split.train.transitions() + split.held_out.transitions(), 60);
        assert_eq!(split.held_out.episodes(), 2);
        let seen = |buffer: &ReplayBuffer| -> std::collections::BTreeSet<(i64, i64)> {
            let w = buffer.sample_windows(200, 10, &mut StdRng::seed_from_u64(1)).unwrap();
            w.obs.chunks(2).map(|p| (p[0] as i64, p[1] as i64)).collect()
        };
        let (train, held) = (seen(&split.train), seen(&split.held_out));
        assert_eq!(held.len(), 2);
        assert!(train.is_disjoint(&held), "{train:?} vs {held:?}");
        // The same seed gives the same split.
        let again = split_by_episode(&data, 0.34, 7).unwrap();
        assert_eq!(seen(&again.held_out), held);
    }
}
