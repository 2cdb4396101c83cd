//! What a checkpoint restores of the training loop besides the networks and the
//! buffer: counters, random state, the schedule and the cycle's running sums.

use crate::train::curriculum::schedule::Schedule;
use crate::train::run::metrics::StatsMean;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// Counters and random state that a checkpoint restores.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TrainerState {
    pub cycle: u64,
    pub t_env: u64,
    pub episodes: u64,
    pub updates: u64,
    pub last_target_update_episode: u64,
    pub last_test_t: Option<u64>,
    pub rng: ChaCha8Rng,
    pub schedule: Schedule,
    pub wall_time_s: f64,
    pub optimizer_steps: i64,
    pub stats: StatsMean,
    pub cycle_episodes: u64,
    pub cycle_wins: u64,
    pub cycle_return: f64,
    /// The config (TOML) the run trained with up to this checkpoint: a resume says what
    /// changed in `config.toml` since, instead of mixing two configs without a word.
    #[serde(default)]
    pub config: Option<String>,
    /// The state just before the end-of-budget evaluation, when that evaluation fell
    /// between two scheduled ones: a run continued to a longer budget goes on from it, as
    /// the run that had the longer budget from the start (`extend`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub before_end_eval: Option<Box<TrainerState>>,
}
