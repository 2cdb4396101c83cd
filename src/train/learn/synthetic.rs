//! Replay buffers of random features at a map's real shapes: the benchmarks' worst case
//! (full-length episodes, every agent alive, every action but no-op available) and the
//! learner tests' batches. No arena play: the shapes are what matter.

use crate::arena::{Env, EnvConfig, map_by_name};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// A buffer of full-length episodes with random features (shapes are what matter).
pub fn synthetic_buffer(
    map: &str,
    episodes: usize,
) -> anyhow::Result<(
    crate::train::learn::buffer::ReplayBuffer,
    crate::arena::EnvInfo,
)> {
    let limit = Env::new(map_by_name(map)?, EnvConfig::default())
        .info()
        .episode_limit as usize;
    synthetic_buffer_with_lengths(map, &vec![limit; episodes])
}

/// `synthetic_buffer` with episodes of the given lengths (at most the episode limit);
/// an episode shorter than the limit ends in a termination, as a won or lost battle.
pub fn synthetic_buffer_with_lengths(
    map: &str,
    lengths: &[usize],
) -> anyhow::Result<(
    crate::train::learn::buffer::ReplayBuffer,
    crate::arena::EnvInfo,
)> {
    use crate::train::learn::buffer::{Dims, Episode, ReplayBuffer};
    use rand::Rng;
    let env = Env::new(map_by_name(map)?, EnvConfig::default());
    let info = env.info();
    let d = Dims::from_info(&info);
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let mut buf = ReplayBuffer::new(d, lengths.len());
    let limit = info.episode_limit as usize;
    for &len in lengths {
        anyhow::ensure!(
            (1..=limit).contains(&len),
            "an episode of {len} steps on {map} (1..={limit})"
        );
        let mut e = Episode::new(&d, limit);
        for s in 0..=len {
            let obs: Vec<f32> = (0..d.n_agents * d.obs)
                .map(|_| rng.random::<f32>())
                .collect();
            let st: Vec<f32> = (0..d.state).map(|_| rng.random::<f32>()).collect();
            let av: Vec<u8> = (0..d.n_agents * d.n_actions)
                .map(|i| u8::from(i % d.n_actions != 0))
                .collect();
            e.push_obs(&obs, &st, &av);
            if s < len {
                let acts: Vec<usize> = (0..d.n_agents)
                    .map(|_| rng.random_range(1..d.n_actions))
                    .collect();
                let end = s + 1 == len && len < limit;
                e.push_transition(&acts, rng.random::<f32>(), end);
            }
        }
        buf.insert(e);
    }
    Ok((buf, info))
}
