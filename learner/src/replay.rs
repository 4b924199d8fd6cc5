//! The replay buffer D of RWM (paper Algorithm 1, eq. 1-2): per-environment trajectories,
//! sampled as windows of consecutive steps that never cross a reset.
//!
//! Data flow: actors' `TransitionBatch`es (or a recorded dataset) ->
//! [`ReplayBuffer::add_batch`] appends each row to the open episode of its
//! (actor, env) -> [`ReplayBuffer::sample_windows`] draws windows of L consecutive
//! transitions of one episode, uniformly over all such windows in the buffer (the
//! world model's training samples, L = M + N - 1 transitions = M + N observations);
//! [`ReplayBuffer::sample_contexts`] draws M-step start histories for imagination.
//!
//! An episode ends, and the next row of its environment opens a new one, when the row
//! is terminated or truncated, when the `episode` counter changes, or when `step` does
//! not follow the last stored step (a lost batch), so a window is always a true,
//! gap-free piece of one trajectory.
//!
//! Each actor holds a share of D: when more than `capacity` transitions are held, the
//! actor holding the most loses its oldest episode whole (its only episode, when it holds
//! one, loses its oldest steps instead). One actor that floods D therefore evicts its own
//! data, not the others': of k actors, each keeps all it sent or about capacity / k
//! transitions. An actor that left (`ReplayBuffer::retire_actor`) closes its episodes
//! and its data joins one shared pool of departed actors, so the per-actor bookkeeping
//! lasts only as long as the actor sends while its data stays useful.
//!
//! Pure Rust: no tch, no zenoh.

use std::collections::{BTreeMap, BTreeSet, HashMap};

use rand::Rng;
use rwm_protocol::{Contexts, TransitionBatch, PROTOCOL_VERSION};

/// What can go wrong when filling or sampling the buffer.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    /// A column of a batch has the wrong length.
    #[error("transition batch from actor {actor:?}: column `{column}` has {got} values, expected {expected} ({count} rows x {width})")]
    BatchShape {
        /// Actor that sent the batch.
        actor: String,
        /// Column name.
        column: &'static str,
        /// Values found.
        got: usize,
        /// Values expected.
        expected: usize,
        /// Rows in the batch.
        count: usize,
        /// Row width.
        width: usize,
    },
    /// A batch's dimensions differ from those already in the buffer.
    #[error("transition batch from actor {actor:?} has dimensions {got:?} (obs, act, priv, cmd) but the buffer holds {expected:?}: one buffer per robot and task")]
    Dimensions {
        /// Actor that sent the batch.
        actor: String,
        /// Dimensions of the buffer.
        expected: Dims,
        /// Dimensions of the batch.
        got: Dims,
    },
    /// No episode is long enough for the requested window.
    #[error("no window of {len} steps: the buffer holds {episodes} episodes, the longest has {longest} steps; collect more data or shorten the window")]
    NotEnoughData {
        /// Requested window length.
        len: usize,
        /// Episodes in the buffer.
        episodes: usize,
        /// Length of the longest episode.
        longest: usize,
    },
}

/// Row widths of the buffer: observation, action, privileged, command.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Dims {
    /// o_t.
    pub obs: usize,
    /// a_t.
    pub act: usize,
    /// c_{t+1}.
    pub privileged: usize,
    /// Task command (may be 0).
    pub(crate) cmd: usize,
}

/// A batch of windows of L consecutive transitions, each from one episode.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Windows {
    /// Windows B.
    pub batch: usize,
    /// Transitions per window L.
    pub len: usize,
    /// Observation width.
    pub obs_dim: usize,
    /// Action width.
    pub act_dim: usize,
    /// Privileged width.
    pub priv_dim: usize,
    /// o_t. Shape: `[B, L, obs]`.
    pub obs: Vec<f32>,
    /// a_t. Shape: `[B, L, act]`.
    pub action: Vec<f32>,
    /// o_{t+1}. Shape: `[B, L, obs]`.
    pub next_obs: Vec<f32>,
    /// c_{t+1}. Shape: `[B, L, priv]`.
    pub next_privileged: Vec<f32>,
    /// 1.0 where the episode terminated at t+1, else 0.0. Shape: `[B, L]`.
    pub terminated: Vec<f32>,
}

/// Mean and standard deviation of observations and actions over the buffer.
#[derive(Debug, Clone, PartialEq)]
pub struct ObservationStatistics {
    /// Transitions the statistics were computed from.
    pub(crate) count: usize,
    /// Shape: `[obs]`.
    pub obs_mean: Vec<f32>,
    /// Shape: `[obs]`.
    pub obs_std: Vec<f32>,
    /// Shape: `[act]`.
    pub act_mean: Vec<f32>,
    /// Shape: `[act]`.
    pub act_std: Vec<f32>,
}

/// One stored (piece of an) episode of one environment.
#[derive(Debug, Clone)]
struct Episode {
    /// Episode counter from the actor.
    episode: u64,
    /// Step t of the last stored transition.
    last_step: u32,
    /// The episode ended (terminated or truncated); nothing more is appended.
    closed: bool,
    /// Shape: `[len, obs]`.
    obs: Vec<f32>,
    /// Shape: `[len, act]`.
    action: Vec<f32>,
    /// Shape: `[len, obs]`.
    next_obs: Vec<f32>,
    /// Shape: `[len, priv]`.
    next_privileged: Vec<f32>,
    /// Shape: `[len]`.
    terminated: Vec<f32>,
    /// Shape: `[len]`.
    done: Vec<bool>,
    /// Shape: `[len, cmd]`.
    command: Vec<f32>,
}

impl Episode {
    fn len(&self) -> usize {
        self.done.len()
    }

    /// Start positions of windows of `len` transitions; with `open_end`, windows whose last
    /// transition ends the episode are excluded (contexts must lead somewhere).
    fn windows(&self, len: usize, open_end: bool) -> usize {
        if len == 0 || self.len() < len {
            return 0;
        }
        let all = self.len() - len + 1;
        if open_end && self.done[self.len() - 1] {
            all - 1
        } else {
            all
        }
    }

    /// Drops the first `n` transitions.
    fn drop_front(&mut self, n: usize, d: &Dims) {
        self.obs.drain(..n * d.obs);
        self.action.drain(..n * d.act);
        self.next_obs.drain(..n * d.obs);
        self.next_privileged.drain(..n * d.privileged);
        self.terminated.drain(..n);
        self.done.drain(..n);
        self.command.drain(..n * d.cmd);
    }
}

/// Who holds an episode: the actor that sent it, or the pool of actors that left.
type Owner = Option<String>;

/// One owner's part of D.
#[derive(Debug, Clone, Default)]
struct Share {
    /// Ids of its episodes (the smallest is the oldest).
    episodes: BTreeSet<u64>,
    /// Transitions in them.
    transitions: usize,
}

/// The replay buffer D.
#[derive(Debug, Clone)]
pub struct ReplayBuffer {
    capacity: usize,
    dims: Option<Dims>,
    /// Every stored episode by id; ids grow with each new episode, so the smallest is the oldest.
    episodes: BTreeMap<u64, Episode>,
    next_id: u64,
    /// actor -> env -> id of the episode rows are appended to.
    open: HashMap<String, HashMap<u32, u64>>,
    /// What each actor (`None`: the actors that left) holds.
    shares: HashMap<Owner, Share>,
    transitions: usize,
    evicted_total: u64,
}

impl ReplayBuffer {
    /// An empty buffer holding at most `capacity_transitions` transitions.
    pub fn new(capacity_transitions: usize) -> Self {
        Self {
            capacity: capacity_transitions.max(1),
            dims: None,
            episodes: BTreeMap::new(),
            next_id: 0,
            open: HashMap::new(),
            shares: HashMap::new(),
            transitions: 0,
            evicted_total: 0,
        }
    }

    /// Transitions held now.
    pub fn transitions(&self) -> usize {
        self.transitions
    }

    /// Episodes (or episode pieces) held now.
    pub fn episodes(&self) -> usize {
        self.episodes.len()
    }

    /// Transitions ever evicted.
    #[cfg(test)]
    pub(crate) fn evicted_total(&self) -> u64 {
        self.evicted_total
    }

    /// Row widths, once the first batch has arrived.
    pub fn dims(&self) -> Option<Dims> {
        self.dims
    }

    /// Windows of `len` transitions that [`Self::sample_windows`] can draw from.
    pub fn windows_available(&self, len: usize) -> usize {
        self.episodes.values().map(|e| e.windows(len, false)).sum()
    }

    /// Transitions each actor holds (`None`: the actors that left, together).
    pub(crate) fn shares(&self) -> impl Iterator<Item = (Option<&str>, usize)> {
        self.shares.iter().map(|(owner, share)| (owner.as_deref(), share.transitions))
    }

    /// Actors with an open episode or data of their own in D.
    #[cfg(test)]
    pub(crate) fn actors(&self) -> usize {
        let mut ids: BTreeSet<&str> = self.open.keys().map(String::as_str).collect();
        ids.extend(self.shares.keys().filter_map(|o| o.as_deref()));
        ids.len()
    }

    /// `actor` left: its open episodes end (a row it sends later starts a new episode) and
    /// its data joins the pool of departed actors, which eviction treats as one actor.
    pub(crate) fn retire_actor(&mut self, actor: &str) {
        self.open.remove(actor);
        let Some(share) = self.shares.remove(&Some(actor.to_owned())) else { return };
        for id in &share.episodes {
            if let Some(e) = self.episodes.get_mut(id) {
                e.closed = true;
            }
        }
        let pool = self.shares.entry(None).or_default();
        pool.transitions += share.transitions;
        pool.episodes.extend(share.episodes);
    }

    /// Appends the rows of `batch`; returns how many were added. `obs_dim`, `act_dim` and
    /// `priv_dim` are the widths of the actor's spec (the command width is inferred).
    pub fn add_batch(
        &mut self,
        batch: &TransitionBatch,
        obs_dim: usize,
        act_dim: usize,
        priv_dim: usize,
    ) -> Result<usize, ReplayError> {
        let n = batch.count as usize;
        let cmd = batch.command.len().checked_div(n).unwrap_or(0);
        let dims = Dims { obs: obs_dim, act: act_dim, privileged: priv_dim, cmd };
        check_batch(batch, &dims)?;
        match self.dims {
            Some(expected) if expected != dims && n > 0 => {
                return Err(ReplayError::Dimensions { actor: batch.actor_id.clone(), expected, got: dims })
            }
            Some(_) => {}
            None if n > 0 => self.dims = Some(dims),
            None => return Ok(0),
        }
        if n == 0 {
            return Ok(0);
        }
        let d = dims;
        let owner: Owner = Some(batch.actor_id.clone());
        let open = self.open.entry(batch.actor_id.clone()).or_default();
        let share = self.shares.entry(owner).or_default();
        for i in 0..n {
            let (env, episode, step) = (batch.env[i], batch.episode[i], batch.step[i]);
            let continues = open
                .get(&env)
                .and_then(|id| self.episodes.get(id))
                .is_some_and(|e| !e.closed && e.episode == episode && Some(step) == e.last_step.checked_add(1));
            if !continues {
                let id = self.next_id;
                self.next_id += 1;
                open.insert(env, id);
                share.episodes.insert(id);
                self.episodes.insert(
                    id,
                    Episode {
                        episode,
                        last_step: step,
                        closed: false,
                        obs: Vec::new(),
                        action: Vec::new(),
                        next_obs: Vec::new(),
                        next_privileged: Vec::new(),
                        terminated: Vec::new(),
                        done: Vec::new(),
                        command: Vec::new(),
                    },
                );
            }
            let Some(e) = open.get(&env).and_then(|id| self.episodes.get_mut(id)) else { continue };
            let rows = |w: usize| i * w..(i + 1) * w;
            e.obs.extend_from_slice(&batch.obs[rows(d.obs)]);
            e.action.extend_from_slice(&batch.action[rows(d.act)]);
            e.next_obs.extend_from_slice(&batch.next_obs[rows(d.obs)]);
            e.next_privileged.extend_from_slice(&batch.next_privileged[rows(d.privileged)]);
            e.command.extend_from_slice(&batch.command[rows(d.cmd)]);
            let (terminated, truncated) = (batch.terminated[i], batch.truncated[i]);
            e.terminated.push(if terminated { 1.0 } else { 0.0 });
            e.done.push(terminated || truncated);
            e.last_step = step;
            share.transitions += 1;
            if terminated || truncated {
                e.closed = true;
                open.remove(&env);
            }
        }
        // An actor between episodes keeps no entry: ids that come and go leave nothing behind.
        if open.is_empty() {
            self.open.remove(&batch.actor_id);
        }
        self.transitions += n;
        self.evict();
        Ok(n)
    }

    /// `batch` windows of `len` consecutive transitions, each from one episode, drawn
    /// uniformly (with replacement) over all windows in the buffer.
    pub fn sample_windows<R: Rng + ?Sized>(
        &self,
        batch: usize,
        len: usize,
        rng: &mut R,
    ) -> Result<Windows, ReplayError> {
        let d = self.dims.unwrap_or(Dims { obs: 0, act: 0, privileged: 0, cmd: 0 });
        let starts = self.draw_starts(batch, len, false, rng)?;
        let mut w = Windows {
            batch,
            len,
            obs_dim: d.obs,
            act_dim: d.act,
            priv_dim: d.privileged,
            obs: Vec::with_capacity(batch * len * d.obs),
            action: Vec::with_capacity(batch * len * d.act),
            next_obs: Vec::with_capacity(batch * len * d.obs),
            next_privileged: Vec::with_capacity(batch * len * d.privileged),
            terminated: Vec::with_capacity(batch * len),
        };
        for (e, s) in starts {
            let rows = |width: usize| s * width..(s + len) * width;
            w.obs.extend_from_slice(&e.obs[rows(d.obs)]);
            w.action.extend_from_slice(&e.action[rows(d.act)]);
            w.next_obs.extend_from_slice(&e.next_obs[rows(d.obs)]);
            w.next_privileged.extend_from_slice(&e.next_privileged[rows(d.privileged)]);
            w.terminated.extend_from_slice(&e.terminated[rows(1)]);
        }
        Ok(w)
    }

    /// `count` start histories of `history` steps for imagination: o and a of each step,
    /// and the command at the last one. A history never ends with the transition that
    /// ended its episode. `model_version` is left 0 for the caller to stamp.
    pub(crate) fn sample_contexts<R: Rng + ?Sized>(
        &self,
        count: usize,
        history: usize,
        rng: &mut R,
    ) -> Result<Contexts, ReplayError> {
        let d = self.dims.unwrap_or(Dims { obs: 0, act: 0, privileged: 0, cmd: 0 });
        let starts = self.draw_starts(count, history, true, rng)?;
        let mut c = Contexts {
            protocol_version: PROTOCOL_VERSION,
            count: count as u32,
            history: history as u32,
            obs: Vec::with_capacity(count * history * d.obs),
            action: Vec::with_capacity(count * history * d.act),
            command: Vec::with_capacity(count * d.cmd),
            model_version: 0,
            next_privileged: Vec::with_capacity(count * history * d.privileged),
        };
        for (e, s) in starts {
            c.obs.extend_from_slice(&e.obs[s * d.obs..(s + history) * d.obs]);
            c.action.extend_from_slice(&e.action[s * d.act..(s + history) * d.act]);
            c.next_privileged.extend_from_slice(&e.next_privileged[s * d.privileged..(s + history) * d.privileged]);
            let last = s + history - 1;
            c.command.extend_from_slice(&e.command[last * d.cmd..(last + 1) * d.cmd]);
        }
        Ok(c)
    }

    /// Mean and standard deviation (population) of o_t and a_t over every stored
    /// transition; `None` while the buffer is empty.
    pub fn observation_statistics(&self) -> Option<ObservationStatistics> {
        let d = self.dims?;
        if self.transitions == 0 {
            return None;
        }
        let moments = |width: usize, rows: &dyn Fn(&Episode) -> &[f32]| {
            let (mut sum, mut sq) = (vec![0f64; width], vec![0f64; width]);
            for e in self.episodes.values() {
                for row in rows(e).chunks_exact(width.max(1)) {
                    for ((s, q), &x) in sum.iter_mut().zip(sq.iter_mut()).zip(row) {
                        *s += x as f64;
                        *q += (x as f64) * (x as f64);
                    }
                }
            }
            let n = self.transitions as f64;
            let mean: Vec<f32> = sum.iter().map(|s| (s / n) as f32).collect();
            let std: Vec<f32> =
                sum.iter().zip(&sq).map(|(s, q)| ((q / n - (s / n).powi(2)).max(0.0)).sqrt() as f32).collect();
            (mean, std)
        };
        let (obs_mean, obs_std) = moments(d.obs, &|e| &e.obs);
        let (act_mean, act_std) = moments(d.act, &|e| &e.action);
        Some(ObservationStatistics { count: self.transitions, obs_mean, obs_std, act_mean, act_std })
    }

    /// `count` (episode, start) pairs, uniform over all windows of `len`.
    fn draw_starts<R: Rng + ?Sized>(
        &self,
        count: usize,
        len: usize,
        open_end: bool,
        rng: &mut R,
    ) -> Result<Vec<(&Episode, usize)>, ReplayError> {
        // cumulative[i] = windows in episodes[..=i]
        let episodes: Vec<&Episode> = self.episodes.values().collect();
        let mut cumulative = Vec::with_capacity(episodes.len());
        let mut total = 0usize;
        for e in &episodes {
            total += e.windows(len, open_end);
            cumulative.push(total);
        }
        if total == 0 {
            return Err(ReplayError::NotEnoughData {
                len,
                episodes: episodes.len(),
                longest: episodes.iter().map(|e| e.len()).max().unwrap_or(0),
            });
        }
        let mut out = Vec::with_capacity(count);
        for _ in 0..count {
            let u = rng.random_range(0..total);
            let i = cumulative.partition_point(|&c| c <= u);
            let before = if i == 0 { 0 } else { cumulative[i - 1] };
            out.push((episodes[i], u - before));
        }
        Ok(out)
    }

    /// Evicts while over capacity, always from the owner holding the most (ties: the one
    /// whose oldest episode is oldest): its oldest episode goes whole, or, when it holds a
    /// single episode longer than the excess, that episode loses its oldest transitions.
    fn evict(&mut self) {
        let Some(d) = self.dims else { return };
        while self.transitions > self.capacity {
            let excess = self.transitions - self.capacity;
            let Some(top) = self
                .shares
                .iter()
                .max_by_key(|(_, s)| (s.transitions, std::cmp::Reverse(s.episodes.first().copied())))
                .map(|(owner, _)| owner.clone())
            else {
                return;
            };
            let second = self.shares.iter().filter(|(o, _)| **o != top).map(|(_, s)| s.transitions).max().unwrap_or(0);
            let Some(share) = self.shares.get_mut(&top) else { return };
            let Some(&oldest) = share.episodes.first() else { return };
            let Some(e) = self.episodes.get_mut(&oldest) else { return };
            if share.episodes.len() == 1 && e.len() > excess {
                // Down to the next owner's level at most, so that the two then take turns.
                let n = excess.min(share.transitions.saturating_sub(second).max(1));
                e.drop_front(n, &d);
                share.transitions -= n;
                self.transitions -= n;
                self.evicted_total += n as u64;
                continue;
            }
            let gone = e.len();
            self.episodes.remove(&oldest);
            share.episodes.remove(&oldest);
            share.transitions -= gone;
            self.transitions -= gone;
            self.evicted_total += gone as u64;
            let owner = top;
            if let Some(actor) = &owner {
                if let Some(envs) = self.open.get_mut(actor) {
                    envs.retain(|_, id| *id != oldest);
                    if envs.is_empty() {
                        self.open.remove(actor);
                    }
                }
            }
            if self.shares.get(&owner).is_some_and(|s| s.episodes.is_empty()) {
                self.shares.remove(&owner);
            }
        }
    }
}

/// Checks every column of `batch` against `d`.
fn check_batch(batch: &TransitionBatch, d: &Dims) -> Result<(), ReplayError> {
    let n = batch.count as usize;
    let columns: [(&'static str, usize, usize); 10] = [
        ("env", batch.env.len(), 1),
        ("episode", batch.episode.len(), 1),
        ("step", batch.step.len(), 1),
        ("obs", batch.obs.len(), d.obs),
        ("action", batch.action.len(), d.act),
        ("next_obs", batch.next_obs.len(), d.obs),
        ("next_privileged", batch.next_privileged.len(), d.privileged),
        ("terminated", batch.terminated.len(), 1),
        ("truncated", batch.truncated.len(), 1),
        ("command", batch.command.len(), d.cmd),
    ];
    for (column, got, width) in columns {
        if got != n * width {
            return Err(ReplayError::BatchShape {
                actor: batch.actor_id.clone(),
                column,
                got,
                expected: n * width,
                count: n,
                width,
            });
        }
    }
    Ok(())
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use rand::rngs::StdRng;
    use rand::SeedableRng;

    /// o_t = [code, t], o_{t+1} = [code, t + 1], a_t = [t], c_{t+1} = [t + 1], where
    /// code = 1000 env + episode identifies the trajectory.
    fn code(env: u32, episode: u64) -> f32 {
        1000.0 * env as f32 + episode as f32
    }

    /// Rows (env, episode, step, terminated, truncated) as one batch.
    fn batch(actor: &str, rows: &[(u32, u64, u32, bool, bool)]) -> TransitionBatch {
        let mut b = TransitionBatch { actor_id: actor.into(), count: rows.len() as u32, ..Default::default() };
        for &(env, episode, step, terminated, truncated) in rows {
            let c = code(env, episode);
            b.env.push(env);
            b.episode.push(episode);
            b.step.push(step);
            b.obs.extend([c, step as f32]);
            b.action.push(step as f32);
            b.reward.push(0.0);
            b.next_obs.extend([c, step as f32 + 1.0]);
            b.next_privileged.push(step as f32 + 1.0);
            b.terminated.push(terminated);
            b.truncated.push(truncated);
        }
        b
    }

    /// Env 0: episodes of 12 (terminated), 3 (terminated), 20 (open). Env 1: episode 0 of
    /// 9 steps ends by a switch of the episode counter without done, then 15 truncated.
    /// Rows interleaved across envs, in batches of one step of both envs, as an actor sends.
    fn filled(capacity: usize) -> ReplayBuffer {
        let mut env0 = Vec::new();
        for (episode, len, terminated) in [(0u64, 12u32, true), (1, 3, true), (2, 20, false)] {
            for t in 0..len {
                env0.push((0, episode, t, terminated && t == len - 1, false));
            }
        }
        let mut env1 = Vec::new();
        for t in 0..9 {
            env1.push((1, 0, t, false, false));
        }
        for t in 0..15 {
            env1.push((1, 1, t, false, t == 14));
        }
        let mut buffer = ReplayBuffer::new(capacity);
        for i in 0..env0.len().max(env1.len()) {
            let rows: Vec<_> = env0.get(i).into_iter().chain(env1.get(i)).copied().collect();
            buffer.add_batch(&batch("a0", &rows), 2, 1, 1).unwrap();
        }
        buffer
    }

    fn check_window(w: &Windows, b: usize) {
        let l = w.len;
        let obs = &w.obs[b * l * 2..(b + 1) * l * 2];
        let next = &w.next_obs[b * l * 2..(b + 1) * l * 2];
        for j in 0..l {
            assert_eq!(obs[2 * j], obs[0], "window {b} crosses trajectories: {obs:?}");
            assert_eq!(obs[2 * j + 1], obs[1] + j as f32, "window {b} skips a step: {obs:?}");
            assert_eq!(next[2 * j + 1], obs[2 * j + 1] + 1.0);
            assert_eq!(w.action[b * l + j], obs[2 * j + 1]);
            assert_eq!(w.next_privileged[b * l + j], obs[2 * j + 1] + 1.0);
            // Only the last transition of a window can end an episode.
            if j + 1 < l {
                assert_eq!(w.terminated[b * l + j], 0.0);
            }
        }
    }

    #[test]
    fn windows_never_cross_a_reset() {
        let buffer = filled(1000);
        assert_eq!(buffer.transitions(), 12 + 3 + 20 + 9 + 15);
        assert_eq!(buffer.episodes(), 5);
        // Windows of 8: 5 + 0 + 13 + 2 + 8.
        assert_eq!(buffer.windows_available(8), 28);
        let mut rng = StdRng::seed_from_u64(0);
        let w = buffer.sample_windows(500, 8, &mut rng).unwrap();
        assert_eq!((w.obs.len(), w.action.len(), w.terminated.len()), (500 * 8 * 2, 500 * 8, 500 * 8));
        let mut seen = std::collections::BTreeSet::new();
        for b in 0..500 {
            check_window(&w, b);
            seen.insert((w.obs[b * 16] as i64, w.obs[b * 16 + 1] as i64));
        }
        // Uniform over windows: with 500 draws from 28, all appear.
        assert_eq!(seen.len(), 28);
        // The terminated final step of env 0 episode 0 (t = 11) is at the end of its window.
        assert!((0..500).any(|b| w.terminated[b * 8 + 7] == 1.0));
    }

    #[test]
    fn short_episodes_are_never_sampled() {
        let buffer = filled(1000);
        let mut rng = StdRng::seed_from_u64(1);
        let w = buffer.sample_windows(300, 12, &mut rng).unwrap();
        for b in 0..300 {
            check_window(&w, b);
            let c = w.obs[b * 24];
            // Env 0 episode 1 (3 steps) and env 1 episode 0 (9 steps) are shorter than 12.
            assert!(c != code(0, 1) && c != code(1, 0), "sampled a short episode {c}");
        }
        let err = buffer.sample_windows(1, 21, &mut rng).unwrap_err().to_string();
        assert!(err.contains("21") && err.contains("longest has 20"), "{err}");
    }

    #[test]
    fn capacity_evicts_oldest_episodes() {
        // 59 transitions into room for 40: the first episodes to start go first.
        let buffer = filled(40);
        assert!(buffer.transitions() <= 40);
        assert_eq!(buffer.evicted_total() + buffer.transitions() as u64, 59);
        let mut rng = StdRng::seed_from_u64(2);
        let w = buffer.sample_windows(200, 3, &mut rng).unwrap();
        for b in 0..200 {
            check_window(&w, b);
            assert_ne!(w.obs[b * 6], code(0, 0), "env 0 episode 0 is the oldest and was evicted");
        }
        // The open episode of env 0 still grows after an eviction.
        let mut buffer = buffer;
        let before = buffer.windows_available(20);
        buffer.add_batch(&batch("a0", &[(0, 2, 20, false, false)]), 2, 1, 1).unwrap();
        assert_eq!(buffer.windows_available(20), before + 1);
    }

    #[test]
    fn single_long_episode_keeps_its_newest_steps() {
        let rows: Vec<_> = (0..50).map(|t| (0, 0, t, false, false)).collect();
        let mut buffer = ReplayBuffer::new(20);
        buffer.add_batch(&batch("a0", &rows), 2, 1, 1).unwrap();
        assert_eq!(buffer.transitions(), 20);
        let w = buffer.sample_windows(50, 20, &mut StdRng::seed_from_u64(3)).unwrap();
        assert_eq!(w.obs[1], 30.0);
    }

    #[test]
    fn a_step_gap_or_another_actor_starts_a_new_episode() {
        let mut buffer = ReplayBuffer::new(100);
        let rows: Vec<_> = (0..5).chain(7..12).map(|t| (0, 0, t, false, false)).collect();
        buffer.add_batch(&batch("a0", &rows), 2, 1, 1).unwrap();
        buffer.add_batch(&batch("a1", &[(0, 0, 5, false, false)]), 2, 1, 1).unwrap();
        assert_eq!(buffer.episodes(), 3);
        assert_eq!(buffer.windows_available(6), 0);
        assert_eq!(buffer.windows_available(5), 2);
    }

    /// `steps` rows of one open episode of `env`, steps `from..from + steps`.
    fn run(actor: &str, env: u32, episode: u64, from: u32, steps: u32) -> TransitionBatch {
        let rows: Vec<_> = (from..from + steps).map(|t| (env, episode, t, false, false)).collect();
        batch(actor, &rows)
    }

    fn share(buffer: &ReplayBuffer, actor: Option<&str>) -> usize {
        buffer.shares().find(|(a, _)| *a == actor).map_or(0, |(_, n)| n)
    }

    /// Regression: eviction took the oldest episodes of any actor, so one actor sending
    /// fast pushed every other actor's data out of D.
    #[test]
    fn a_flooding_actor_evicts_its_own_data_first() {
        let mut buffer = ReplayBuffer::new(100);
        buffer.add_batch(&run("quiet", 0, 0, 0, 30), 2, 1, 1).unwrap();
        // 1,000 transitions in episodes of 10, all after the quiet actor's 30.
        for episode in 0..100 {
            let rows: Vec<_> = (0..10).map(|t| (0, episode, t, t == 9, false)).collect();
            buffer.add_batch(&batch("flood", &rows), 2, 1, 1).unwrap();
        }
        assert!(buffer.transitions() <= 100);
        assert_eq!(share(&buffer, Some("quiet")), 30, "below its share, the quiet actor keeps everything");
        assert_eq!(share(&buffer, Some("flood")), buffer.transitions() - 30);
        // The quiet actor's open episode still grows where it was.
        buffer.add_batch(&run("quiet", 0, 0, 30, 1), 2, 1, 1).unwrap();
        assert_eq!(buffer.windows_available(31), 1);

        // Past its share, the quiet actor loses only down to the flood's level.
        buffer.add_batch(&run("quiet", 0, 0, 31, 69), 2, 1, 1).unwrap();
        let (quiet, flood) = (share(&buffer, Some("quiet")), share(&buffer, Some("flood")));
        assert!(quiet + flood <= 100 && quiet >= 45 && flood >= 40, "quiet {quiet}, flood {flood}");
        let mut rng = StdRng::seed_from_u64(5);
        let w = buffer.sample_windows(100, 5, &mut rng).unwrap();
        for b in 0..100 {
            check_window(&w, b);
        }
    }

    /// An actor that left keeps its data in D, in the pool of departed actors, and leaves
    /// no bookkeeping of its own; the pool is evicted like one actor.
    #[test]
    fn a_retired_actor_leaves_its_data_to_the_departed_pool() {
        let mut buffer = ReplayBuffer::new(100);
        buffer.add_batch(&run("a0", 0, 0, 0, 10), 2, 1, 1).unwrap();
        buffer.add_batch(&run("gone", 0, 0, 0, 60), 2, 1, 1).unwrap();
        assert_eq!(buffer.actors(), 2);
        buffer.retire_actor("gone");
        assert_eq!(buffer.actors(), 1);
        assert_eq!((share(&buffer, None), share(&buffer, Some("gone"))), (60, 0));
        // Its episode is closed: a row it sends later starts a new one.
        buffer.add_batch(&run("gone", 0, 0, 60, 1), 2, 1, 1).unwrap();
        assert_eq!((buffer.episodes(), share(&buffer, Some("gone"))), (3, 1));
        assert_eq!(buffer.windows_available(61), 0);
        // Over capacity, the pool (the largest holder) loses first.
        buffer.add_batch(&run("a0", 0, 0, 10, 30), 2, 1, 1).unwrap();
        assert_eq!(buffer.transitions(), 100);
        assert_eq!((share(&buffer, Some("a0")), share(&buffer, Some("gone"))), (40, 1), "only the pool lost");
        assert_eq!(share(&buffer, None), 59);
    }

    #[test]
    fn contexts_are_histories_that_lead_somewhere() {
        let buffer = filled(1000);
        let mut rng = StdRng::seed_from_u64(4);
        let c = buffer.sample_contexts(400, 12, &mut rng).unwrap();
        assert_eq!((c.count, c.history), (400, 12));
        assert_eq!((c.obs.len(), c.action.len(), c.command.len()), (400 * 12 * 2, 400 * 12, 0));
        for b in 0..400 {
            let obs = &c.obs[b * 24..(b + 1) * 24];
            assert!(obs.chunks(2).enumerate().all(|(j, o)| o[0] == obs[0] && o[1] == obs[1] + j as f32));
            // env 0 episode 0 has 12 steps and ends terminated: no 12-step context leads on.
            assert_ne!(obs[0], code(0, 0));
        }
    }

    #[test]
    fn statistics_and_shape_errors() {
        let mut buffer = ReplayBuffer::new(100);
        assert!(buffer.observation_statistics().is_none());
        buffer.add_batch(&batch("a0", &[(0, 0, 0, false, false), (0, 0, 1, false, false)]), 2, 1, 1).unwrap();
        let s = buffer.observation_statistics().unwrap();
        assert_eq!(s.count, 2);
        assert_eq!(s.obs_mean, vec![0.0, 0.5]);
        assert_eq!(s.obs_std, vec![0.0, 0.5]);
        assert_eq!((s.act_mean[0], s.act_std[0]), (0.5, 0.5));
        let mut bad = batch("a0", &[(0, 0, 2, false, false)]);
        bad.next_obs.pop();
        let err = buffer.add_batch(&bad, 2, 1, 1).unwrap_err().to_string();
        assert!(err.contains("next_obs") && err.contains("expected 2"), "{err}");
        let mut narrow = batch("a0", &[(0, 0, 2, false, false)]);
        narrow.obs.pop();
        narrow.next_obs.pop();
        let err = buffer.add_batch(&narrow, 1, 1, 1).unwrap_err().to_string();
        assert!(err.contains("one buffer per robot"), "{err}");
    }
}
