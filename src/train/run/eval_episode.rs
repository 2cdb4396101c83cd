//! How one greedy evaluation episode ended, kept whole: `clmarl eval --episodes-out`
//! writes one per line, so a win rate or a timeout share can be read back to the battles
//! that make it (where the last enemies stood, whether the sides still saw each other).

use crate::arena::Env;
use crate::arena::sim::Event;
use crate::arena::world::{Team, Unit, dist2};
use crate::train::run::runner::EpisodeOutcome;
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
    /// The first step (1-based) in which a unit fired: how long the approach took.
    pub first_shot_step: Option<u32>,
    /// The step (1-based) after which the opponent marched on the agents (levels 1-6
    /// break a stalemate so), if it did.
    pub march_step: Option<u32>,
    /// Every unit at the end (dead ones with health 0), allies first.
    pub units: Vec<Unit>,
}

/// What an episode's steps showed on the way, gathered one step at a time.
#[derive(Debug, Clone, Copy, Default)]
pub struct EpisodeMilestones {
    first_shot_step: Option<u32>,
    march_step: Option<u32>,
}

impl EpisodeMilestones {
    /// Note what `env`'s last step showed.
    pub fn observe(&mut self, env: &Env) {
        let step = env.episode_step();
        let fired = || {
            env.events()
                .iter()
                .any(|e| matches!(e, Event::Attack { .. }))
        };
        if self.first_shot_step.is_none() && fired() {
            self.first_shot_step = Some(step);
        }
        if self.march_step.is_none() && env.opponent_marching() {
            self.march_step = Some(step);
        }
    }
}

impl EvalEpisode {
    /// The record of `env`'s episode, just ended as `out` says.
    pub fn at_end(
        env: &Env,
        level: u8,
        episode: usize,
        env_seed: u64,
        out: &EpisodeOutcome,
        seen: EpisodeMilestones,
    ) -> EvalEpisode {
        let (won, steps, episode_return) = (out.won, out.steps, out.episode_return);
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
            timed_out: out.timed_out(),
            steps,
            episode_return,
            allies_alive,
            enemies_alive,
            nearest_enemy_distance,
            first_shot_step: seen.first_shot_step,
            march_step: seen.march_step,
            units,
        }
    }
}
