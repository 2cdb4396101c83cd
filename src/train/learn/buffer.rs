//! The episode replay buffer (pymarl's `ReplayBuffer`): whole episodes, uniform sampling
//! without replacement, batches cut to their longest episode.
//!
//! Episodes are stored at their own length (padding happens when a batch is built), so
//! memory grows with steps collected, not with episode_limit x capacity.

use rand::Rng;
use rand::seq::index::sample;
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;

/// Shapes shared by every episode of a run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Dims {
    pub n_agents: usize,
    pub n_actions: usize,
    pub obs: usize,
    pub state: usize,
}

impl Dims {
    /// The shapes of an arena environment.
    pub fn from_info(info: &crate::arena::EnvInfo) -> Dims {
        Dims {
            n_agents: info.n_agents,
            n_actions: info.n_actions,
            obs: info.obs_shape,
            state: info.state_shape,
        }
    }

    /// Agent network input: obs + last action one-hot + agent id one-hot.
    pub fn agent_input(&self) -> usize {
        self.obs + self.n_actions + self.n_agents
    }
}

/// One episode: `len` transitions and `len + 1` observations (the last one is where the
/// episode ended, for bootstrapping a truncated episode).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Episode {
    pub len: usize,
    pub obs: Vec<f32>,
    pub state: Vec<f32>,
    pub avail: Vec<u8>,
    pub actions: Vec<u16>,
    pub reward: Vec<f32>,
    /// 1 where the battle ended (win, loss, draw); a timeout is 0 (truncation).
    pub terminated: Vec<u8>,
}

impl Episode {
    pub fn new(d: &Dims, limit: usize) -> Episode {
        Episode {
            len: 0,
            obs: Vec::with_capacity((limit + 1) * d.n_agents * d.obs),
            state: Vec::with_capacity((limit + 1) * d.state),
            avail: Vec::with_capacity((limit + 1) * d.n_agents * d.n_actions),
            actions: Vec::with_capacity(limit * d.n_agents),
            reward: Vec::with_capacity(limit),
            terminated: Vec::with_capacity(limit),
        }
    }

    /// Empty the episode, keeping its room, to collect the next one into (the buffer
    /// stores exact copies, so the room reserved for the episode limit is taken once).
    pub fn clear(&mut self) {
        self.len = 0;
        self.obs.clear();
        self.state.clear();
        self.avail.clear();
        self.actions.clear();
        self.reward.clear();
        self.terminated.clear();
    }

    /// Record the observation of the current step.
    pub fn push_obs(&mut self, obs: &[f32], state: &[f32], avail: &[u8]) {
        self.obs.extend_from_slice(obs);
        self.state.extend_from_slice(state);
        self.avail.extend_from_slice(avail);
    }

    /// Record the transition taken from the last pushed observation.
    pub fn push_transition(&mut self, actions: &[usize], reward: f32, terminated: bool) {
        self.actions.extend(actions.iter().map(|&a| a as u16));
        self.reward.push(reward);
        self.terminated.push(u8::from(terminated));
        self.len += 1;
    }

    /// Whether every array has the length `len` and `d` give it (a buffer file read
    /// back must not hold an episode that would index out of its arrays).
    pub fn has_shape(&self, d: &Dims) -> bool {
        let (n, l) = (d.n_agents, self.len);
        self.obs.len() == (l + 1) * n * d.obs
            && self.state.len() == (l + 1) * d.state
            && self.avail.len() == (l + 1) * n * d.n_actions
            && self.actions.len() == l * n
            && self.reward.len() == l
            && self.terminated.len() == l
    }

    /// Give back the room reserved for the episode limit that the episode did not use.
    pub fn shrink_to_fit(&mut self) {
        self.obs.shrink_to_fit();
        self.state.shrink_to_fit();
        self.avail.shrink_to_fit();
        self.actions.shrink_to_fit();
        self.reward.shrink_to_fit();
        self.terminated.shrink_to_fit();
    }

    /// Heap bytes the episode holds, reserved room included.
    pub fn reserved_bytes(&self) -> usize {
        self.obs.capacity() * 4
            + self.state.capacity() * 4
            + self.avail.capacity()
            + self.actions.capacity() * 2
            + self.reward.capacity() * 4
            + self.terminated.capacity()
    }

    pub fn bytes(&self) -> usize {
        self.obs.len() * 4
            + self.state.len() * 4
            + self.avail.len()
            + self.actions.len() * 2
            + self.reward.len() * 5
    }
}

/// A padded batch as flat row-major arrays (T = longest episode in the batch).
#[derive(Debug, Clone, PartialEq)]
pub struct Batch {
    pub b: usize,
    pub t: usize,
    /// Agent inputs [B, T+1, n, obs + n_actions + n_agents].
    pub inputs: Vec<f32>,
    /// [B, T+1, S]
    pub state: Vec<f32>,
    /// [B, T+1, n, A]; padded steps have only the no-op available (keeps softmaxes
    /// defined; they are masked out of every loss).
    pub avail: Vec<f32>,
    /// [B, T, n]
    pub actions: Vec<i64>,
    /// [B, T]
    pub reward: Vec<f32>,
    pub terminated: Vec<f32>,
    /// 1 for real transitions, 0 for padding [B, T].
    pub filled: Vec<f32>,
}

impl Batch {
    /// Each episode's real transitions (its filled steps of T), in batch order.
    pub fn real_steps(&self) -> Vec<usize> {
        (0..self.b)
            .map(|e| {
                self.filled[e * self.t..(e + 1) * self.t]
                    .iter()
                    .filter(|&&f| f != 0.0)
                    .count()
            })
            .collect()
    }
}

/// Build the agent network's input for one step: obs, last action one-hot, id one-hot.
pub fn write_agent_inputs(d: &Dims, obs: &[f32], last_actions: Option<&[u16]>, out: &mut [f32]) {
    let w = d.agent_input();
    for a in 0..d.n_agents {
        let row = &mut out[a * w..(a + 1) * w];
        row[..d.obs].copy_from_slice(&obs[a * d.obs..(a + 1) * d.obs]);
        row[d.obs..].fill(0.0);
        if let Some(la) = last_actions {
            row[d.obs + la[a] as usize] = 1.0;
        }
        row[d.obs + d.n_actions + a] = 1.0;
    }
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ReplayBuffer {
    pub dims: Dims,
    pub capacity: usize,
    episodes: VecDeque<Episode>,
    /// Episodes ever inserted: the stored ones are the last `len` of them (the buffer
    /// log on disk numbers them by it).
    #[serde(default)]
    inserted: u64,
}

impl ReplayBuffer {
    pub fn new(dims: Dims, capacity: usize) -> ReplayBuffer {
        ReplayBuffer {
            dims,
            capacity,
            episodes: VecDeque::with_capacity(capacity.min(1 << 16)),
            inserted: 0,
        }
    }

    /// Episodes ever inserted (the stored ones are the last `len()` of them).
    pub fn inserted(&self) -> u64 {
        self.inserted
    }

    /// Number the stored episodes as the last of `inserted` (a buffer read back from
    /// disk); `inserted` is at least `len()`.
    pub fn set_inserted(&mut self, inserted: u64) {
        self.inserted = inserted.max(self.episodes.len() as u64);
    }

    /// The stored episodes, oldest first, borrowed.
    pub fn episodes_ref(&self) -> Vec<&Episode> {
        self.episodes.iter().collect()
    }

    /// The stored episodes, oldest first.
    pub fn into_episodes(self) -> impl Iterator<Item = Episode> {
        self.episodes.into_iter()
    }

    pub fn len(&self) -> usize {
        self.episodes.len()
    }

    pub fn is_empty(&self) -> bool {
        self.episodes.is_empty()
    }

    pub fn get(&self, i: usize) -> &Episode {
        &self.episodes[i]
    }

    /// Store an episode at its own length: an episode collected into room for the
    /// whole episode limit gives the rest back here (on 3m that room was most of the
    /// buffer's memory).
    pub fn insert(&mut self, mut ep: Episode) {
        ep.shrink_to_fit();
        if self.episodes.len() == self.capacity {
            self.episodes.pop_front();
        }
        self.episodes.push_back(ep);
        self.inserted += 1;
    }

    pub fn bytes(&self) -> usize {
        self.episodes.iter().map(Episode::bytes).sum()
    }

    /// Heap bytes of the stored episodes, reserved room included (what `bench` reports).
    pub fn reserved_bytes(&self) -> usize {
        self.episodes.iter().map(Episode::reserved_bytes).sum()
    }

    /// `batch` distinct episodes, uniformly.
    pub fn sample_indices(&self, batch: usize, rng: &mut impl Rng) -> Vec<usize> {
        sample(rng, self.episodes.len(), batch.min(self.episodes.len())).into_vec()
    }

    pub fn batch(&self, indices: &[usize]) -> Batch {
        let d = &self.dims;
        let eps: Vec<&Episode> = indices.iter().map(|&i| &self.episodes[i]).collect();
        let t = eps.iter().map(|e| e.len).max().unwrap_or(0);
        let b = eps.len();
        let (n, na, w) = (d.n_agents, d.n_actions, d.agent_input());
        let mut out = Batch {
            b,
            t,
            inputs: vec![0.0; b * (t + 1) * n * w],
            state: vec![0.0; b * (t + 1) * d.state],
            avail: vec![0.0; b * (t + 1) * n * na],
            actions: vec![0; b * t * n],
            reward: vec![0.0; b * t],
            terminated: vec![0.0; b * t],
            filled: vec![0.0; b * t],
        };
        for (bi, e) in eps.iter().enumerate() {
            for s in 0..=t {
                let base = bi * (t + 1) + s;
                let avail = &mut out.avail[base * n * na..(base + 1) * n * na];
                if s <= e.len {
                    let last = (s > 0).then(|| &e.actions[(s - 1) * n..s * n]);
                    write_agent_inputs(
                        d,
                        &e.obs[s * n * d.obs..(s + 1) * n * d.obs],
                        last,
                        &mut out.inputs[base * n * w..(base + 1) * n * w],
                    );
                    out.state[base * d.state..(base + 1) * d.state]
                        .copy_from_slice(&e.state[s * d.state..(s + 1) * d.state]);
                    for (dst, &src) in avail.iter_mut().zip(&e.avail[s * n * na..(s + 1) * n * na])
                    {
                        *dst = f32::from(src);
                    }
                } else {
                    for a in 0..n {
                        avail[a * na] = 1.0;
                    }
                }
            }
            for s in 0..e.len {
                let base = bi * t + s;
                for a in 0..n {
                    out.actions[base * n + a] = e.actions[s * n + a] as i64;
                }
                out.reward[base] = e.reward[s];
                out.terminated[base] = f32::from(e.terminated[s]);
                out.filled[base] = 1.0;
            }
        }
        out
    }
}

/// Small episodes for the tests of this module and of the buffer's files.
#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use rand::SeedableRng;

    pub(crate) fn dims() -> Dims {
        Dims {
            n_agents: 2,
            n_actions: 3,
            obs: 2,
            state: 1,
        }
    }

    /// An episode of `len` steps whose observations carry `tag`.
    pub(crate) fn episode(len: usize, tag: f32) -> Episode {
        let d = dims();
        let mut e = Episode::new(&d, len);
        for s in 0..=len {
            e.push_obs(
                &[tag, s as f32, tag, -(s as f32)],
                &[s as f32],
                &[0, 1, 1, 1, 1, 0],
            );
            if s < len {
                e.push_transition(&[1, 2], 0.5, s + 1 == len);
            }
        }
        e
    }

    #[test]
    fn an_episode_is_stored_at_its_own_length_not_the_limit() {
        let d = dims();
        let mut e = Episode::new(&d, 120);
        for s in 0..=3 {
            e.push_obs(&[0.0; 4], &[s as f32], &[1; 6]);
            if s < 3 {
                e.push_transition(&[0, 1], 1.0, s == 2);
            }
        }
        assert!(e.has_shape(&d));
        let room = e.reserved_bytes();
        let mut buf = ReplayBuffer::new(d, 4);
        buf.insert(e);
        // 4 observations of 2 agents x 2 floats, ... against room for 121 of them.
        assert_eq!(
            buf.reserved_bytes(),
            4 * 16 + 4 * 4 + 4 * 6 + 3 * 4 + 3 * 4 + 3
        );
        assert!(room > 20 * buf.reserved_bytes(), "{room}");
        let mut torn = episode(2, 1.0);
        torn.reward.pop();
        assert!(!torn.has_shape(&d));
    }

    #[test]
    fn batches_pad_to_the_longest_episode() {
        let mut buf = ReplayBuffer::new(dims(), 10);
        buf.insert(episode(2, 1.0));
        buf.insert(episode(4, 2.0));
        let b = buf.batch(&[0, 1]);
        assert_eq!((b.b, b.t), (2, 4));
        assert_eq!(b.filled, vec![1.0, 1.0, 0.0, 0.0, 1.0, 1.0, 1.0, 1.0]);
        assert_eq!(b.real_steps(), vec![2, 4]);
        assert_eq!(b.terminated[1], 1.0);
        let w = dims().agent_input();
        // episode 0, step 1 (rows 2, 3 are its two agents), agent 0: obs [1, 1], last
        // action 1, id 0.
        let row = &b.inputs[2 * w..3 * w];
        assert_eq!(row, &[1.0, 1.0, 0.0, 1.0, 0.0, 1.0, 0.0]);
        // episode 0, step 3 (padding): only the no-op is available.
        let base = (3 * 2) * 3;
        assert_eq!(&b.avail[base..base + 6], &[1.0, 0.0, 0.0, 1.0, 0.0, 0.0]);
    }

    #[test]
    fn sampling_is_without_replacement_and_capacity_evicts_oldest() {
        let mut buf = ReplayBuffer::new(dims(), 3);
        for i in 0..5 {
            buf.insert(episode(1, i as f32));
        }
        assert_eq!(buf.len(), 3);
        let b = buf.batch(&[0]);
        assert_eq!(b.inputs[0], 2.0, "episodes 0 and 1 were evicted");
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
        let mut idx = buf.sample_indices(3, &mut rng);
        idx.sort();
        assert_eq!(idx, vec![0, 1, 2]);
    }
}
