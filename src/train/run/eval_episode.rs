//! How one greedy evaluation episode ended, kept whole: `clmarl eval --episodes-out`
//! writes one per line, so a win rate or a timeout share can be read back to the battles
//! that make it (where the last enemies stood, whether the sides still saw each other).

use crate::arena::Env;
use crate::arena::world::{Team, Unit, dist2};
use serde::Serialize;

/// One evaluation episode's end.
#[derive(Debug, Clone, Serialize)]
pub struct EvalEpisode {
    pub level: u8,
    /// The episode's index within its level's evaluation (its seed's position).
    pub episode: usize,
    /// The seed the env was reset with: `Env::reset(seed)` plays the battle again.
    pub env_seed: u64,
    pub won: bool,
    /// The time limit ran out with both sides standing.
    pub timed_out: bool,
    pub steps: u32,
    pub episode_return: f64,
    pub allies_alive: usize,
    pub enemies_alive: usize,
    /// The smallest distance between a living agent and a living enemy at the end (none
    /// when one side is gone): a timeout with the sides far apart is a stalemate, one with
    /// them close a fight that did not finish.
    pub nearest_enemy_distance: Option<f32>,
    /// Every unit at the end (dead ones with health 0), allies first.
    pub units: Vec<Unit>,
}

impl EvalEpisode {
    /// The record of `env`'s episode, just ended.
    pub fn at_end(
        env: &Env,
        level: u8,
        episode: usize,
        env_seed: u64,
        won: bool,
        steps: u32,
        episode_return: f64,
    ) -> EvalEpisode {
        let units = env.units().to_vec();
        let living = |team| units.iter().filter(move |u| u.team == team && u.alive());
        let (allies_alive, enemies_alive) =
            (living(Team::Ally).count(), living(Team::Enemy).count());
        let nearest_enemy_distance = living(Team::Ally)
            .flat_map(|a| living(Team::Enemy).map(move |e| dist2(a, e).sqrt()))
            .min_by(f32::total_cmp);
        EvalEpisode {
            level,
            episode,
            env_seed,
            won,
            timed_out: !won && allies_alive > 0 && enemies_alive > 0,
            steps,
            episode_return,
            allies_alive,
            enemies_alive,
            nearest_enemy_distance,
            units,
        }
    }
}
