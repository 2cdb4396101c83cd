//! The battle simulator: SMAC's environment interface over our own combat rules.
//!
//! One agent step is SMAC's 8 game loops, simulated as 4 ticks of 2 loops. Within a tick
//! all units decide, all shots land at once (so draws are possible), then units move and
//! ground units are pushed apart. Everything random (spawn jitter, weapon jitter, the
//! opponent's choices) draws from one seeded ChaCha stream, so a seed and an action
//! sequence give bit-identical trajectories.

use super::difficulty::{Difficulty, LevelProfile};
use super::features::{
    FeatureFlags, FeatureLayout, Features, Geometry, MOVE_AMOUNT, N_ACTIONS_NO_ATTACK, UnitView,
    featurise,
};
use super::features_v2::{self, Smacv2Setting, Spotting};
use super::maps::MapSpec;
use super::mechanics::Mechanics;
use super::opponent::Opponent;
use super::units::{Splash, UnitKind, apply_hits, hit_damage};
pub use super::world::{LOOPS_PER_STEP, LOOPS_PER_TICK, Order, TICKS_PER_STEP, Team, Unit, dist2};
use super::world::{new_unit, weapon_reach};
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::fmt;

/// Weapon jitter in loops added to every reload, so identical starts diverge (SMAX does
/// the same with U(-1/16, 2/16) s).
const RELOAD_JITTER: f32 = 2.0;
const SPAWN_JITTER: f32 = 0.3;

/// What happened in a step, for telemetry (attack lines, beams, deaths, splash).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub enum Event {
    Attack {
        from: usize,
        to: usize,
    },
    Heal {
        from: usize,
        to: usize,
    },
    Death {
        unit: usize,
    },
    Splash {
        from: usize,
        x: f32,
        y: f32,
        radius: f32,
    },
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum StartPositions {
    /// The map's fixed spawns (SMAC).
    #[default]
    Fixed,
    /// SMACv2: allies in the centre, enemies in 1-4 groups on the diagonals.
    Surrounded,
    /// SMACv2: allies uniform on the left half, enemies mirrored.
    Reflect,
    /// SMACv2's default: surrounded or reflect with probability 1/2 each.
    SurroundedAndReflect,
}

/// Environment options. Defaults are SMAC's.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct EnvConfig {
    pub start_positions: StartPositions,
    pub features: FeatureFlags,
    pub reward_only_positive: bool,
    pub reward_sparse: bool,
    pub reward_death_value: f32,
    pub reward_win: f32,
    pub reward_defeat: f32,
    pub reward_negative_scale: f32,
    pub reward_scale: bool,
    pub reward_scale_rate: f32,
    /// Override the map's episode limit (the paper's episode-limit ablation).
    pub episode_limit: Option<u32>,
    /// The opponent's ladder of levels: the newest for new runs (a run directory without
    /// the field ran v1, and reads so).
    pub ladder: crate::arena::Ladder,
    /// SMACv2's featurisation (`features_v2`): off (SMAC's), or SMACv2's options.
    pub smacv2: Smacv2Setting,
    /// Which of SC2's fight mechanics play (`mechanics`): by default the ones the default
    /// ladder was graded on (SC2's documented ones); none for a run directory without
    /// the field, as before they existed.
    pub mechanics: Mechanics,
    /// A draft of the ladder's lever being graded (`clmarl grade-ladder --draft-*`);
    /// never in a run's config: runs play named ladders.
    #[serde(skip)]
    pub draft: crate::arena::difficulty::LevelDraft,
}

impl Default for EnvConfig {
    fn default() -> Self {
        EnvConfig {
            start_positions: StartPositions::Fixed,
            features: FeatureFlags::default(),
            reward_only_positive: true,
            reward_sparse: false,
            reward_death_value: 10.0,
            reward_win: 200.0,
            reward_defeat: 0.0,
            reward_negative_scale: 0.5,
            reward_scale: true,
            reward_scale_rate: 20.0,
            episode_limit: None,
            ladder: crate::arena::Ladder::default(),
            smacv2: Smacv2Setting::Off,
            mechanics: crate::arena::Ladder::default().graded_on(),
            draft: Default::default(),
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Default)]
pub struct StepResult {
    pub reward: f32,
    /// The battle ended (win, loss or draw).
    pub terminated: bool,
    /// The episode hit its limit without a result: not a termination for bootstrapping.
    pub truncated: bool,
    pub battle_won: bool,
    pub dead_allies: usize,
    pub dead_enemies: usize,
    pub episode_step: u32,
}

impl StepResult {
    pub fn done(&self) -> bool {
        self.terminated || self.truncated
    }
}

#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ActionError {
    Unavailable {
        agent: usize,
        action: usize,
        step: u32,
    },
    WrongCount {
        expected: usize,
        got: usize,
    },
    EpisodeOver {
        step: u32,
    },
}

impl fmt::Display for ActionError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ActionError::Unavailable {
                agent,
                action,
                step,
            } => write!(
                f,
                "agent {agent} chose action {action} at step {step}, which is not available (check avail_actions)"
            ),
            ActionError::WrongCount { expected, got } => {
                write!(f, "expected {expected} actions (one per agent), got {got}")
            }
            ActionError::EpisodeOver { step } => {
                write!(f, "the episode ended at step {step}; call reset() first")
            }
        }
    }
}

impl std::error::Error for ActionError {}

/// SMAC's `get_env_info`, plus unit types for viewers.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EnvInfo {
    pub map: String,
    pub n_agents: usize,
    pub n_enemies: usize,
    pub n_actions: usize,
    pub obs_shape: usize,
    pub state_shape: usize,
    pub episode_limit: u32,
    pub ally_types: Vec<UnitKind>,
    pub enemy_types: Vec<UnitKind>,
}

/// Mixed into an episode's seed for SMACv2's observation draws.
const OBS_SEED: u64 = 0x5AC2_0B5E_0000_0001;

/// Clone: the Python package's batched arenas start as copies of one configured arena.
#[derive(Clone)]
pub struct Env {
    map: MapSpec,
    cfg: EnvConfig,
    layout: FeatureLayout,
    geom: Geometry,
    difficulty: Difficulty,
    rng: ChaCha8Rng,
    units: Vec<Unit>,
    na: usize,
    episode_step: u32,
    episode_limit: u32,
    last_actions: Vec<usize>,
    features: Features,
    views: Vec<UnitView>,
    dead_counted: Vec<bool>,
    prev_hp: Vec<f32>,
    max_reward: Option<f32>,
    over: bool,
    events: Vec<Event>,
    shots: Vec<(usize, usize)>,
    moves: Vec<(f32, f32)>,
    /// SMACv2: who has spotted which enemy, the order `get_obs` visits the agents in and
    /// the draws of `prob_obs_enemy`, from an RNG of their own (the battle's is untouched).
    spotting: Spotting,
    obs_order: Vec<usize>,
    obs_rng: ChaCha8Rng,
    /// The agents' starting centre: where level <= 7 opponents attack-move to.
    ally_home: (f32, f32),
    enemy_home: (f32, f32),
    opponent: Opponent,
}

impl Env {
    pub fn new(map: MapSpec, cfg: EnvConfig) -> Env {
        let layout = match cfg.smacv2.options() {
            Some(v2) => FeatureLayout::smacv2(&map, cfg.features, v2),
            None => FeatureLayout::new(&map, cfg.features),
        };
        let geom = Geometry::for_map(&map);
        let features = Features::new(&layout);
        let n = map.n_agents() + map.n_enemies();
        let na = map.n_agents();
        let episode_limit = cfg.episode_limit.unwrap_or(map.episode_limit);
        let mut env = Env {
            layout,
            geom,
            difficulty: Difficulty::TEST,
            rng: ChaCha8Rng::seed_from_u64(0),
            units: Vec::with_capacity(n),
            na,
            episode_step: 0,
            episode_limit,
            last_actions: vec![0; na],
            features,
            views: Vec::with_capacity(n),
            dead_counted: vec![false; n],
            prev_hp: vec![0.0; n],
            max_reward: None,
            over: false,
            events: Vec::with_capacity(4 * n),
            shots: Vec::with_capacity(n),
            moves: vec![(0.0, 0.0); n],
            spotting: Spotting::new(map.n_enemies(), na),
            obs_order: (0..na).collect(),
            obs_rng: ChaCha8Rng::seed_from_u64(0),
            ally_home: map.spawn.ally,
            enemy_home: map.spawn.enemy,
            opponent: Opponent::new(na),
            map,
            cfg,
        };
        env.layout.episode_limit = episode_limit;
        env.reset(0);
        env
    }

    pub fn map(&self) -> &MapSpec {
        &self.map
    }
    pub fn layout(&self) -> &FeatureLayout {
        &self.layout
    }
    pub fn geometry(&self) -> &Geometry {
        &self.geom
    }
    /// The options this env plays with (what a run's config records as `[env]`).
    pub fn config(&self) -> &EnvConfig {
        &self.cfg
    }

    pub fn difficulty(&self) -> Difficulty {
        self.difficulty
    }
    /// Takes effect at the next `reset` (stat bonuses are applied at spawn).
    pub fn set_difficulty(&mut self, d: Difficulty) {
        self.difficulty = d;
    }
    pub fn units(&self) -> &[Unit] {
        &self.units
    }
    /// Whether the opponent has started the march of levels 1-6 that breaks a stalemate.
    pub fn opponent_marching(&self) -> bool {
        self.opponent.marching()
    }
    pub fn n_agents(&self) -> usize {
        self.na
    }
    pub fn episode_step(&self) -> u32 {
        self.episode_step
    }
    pub fn events(&self) -> &[Event] {
        &self.events
    }
    pub fn last_actions(&self) -> &[usize] {
        &self.last_actions
    }
    pub fn ally_home(&self) -> (f32, f32) {
        self.ally_home
    }

    pub fn info(&self) -> EnvInfo {
        EnvInfo {
            map: self.map.name.clone(),
            n_agents: self.layout.n_agents,
            n_enemies: self.layout.n_enemies,
            n_actions: self.layout.n_actions,
            obs_shape: self.layout.obs_size,
            state_shape: self.layout.state_size,
            episode_limit: self.episode_limit,
            ally_types: self.units[..self.na].iter().map(|u| u.kind).collect(),
            enemy_types: self.units[self.na..].iter().map(|u| u.kind).collect(),
        }
    }

    /// All agents' observations, flat (n_agents x obs_shape).
    pub fn obs(&self) -> &[f32] {
        &self.features.obs
    }
    pub fn agent_obs(&self, agent: usize) -> &[f32] {
        self.features.agent_obs(&self.layout, agent)
    }
    pub fn state(&self) -> &[f32] {
        &self.features.state
    }
    /// Actions per agent (SMAC's, and SMACv2's field-of-view actions where on).
    pub fn n_actions(&self) -> usize {
        self.layout.n_actions
    }

    /// All agents' available actions, flat (n_agents x n_actions), 0/1.
    pub fn avail_actions(&self) -> &[u8] {
        &self.features.avail
    }
    pub fn agent_avail(&self, agent: usize) -> &[u8] {
        self.features.agent_avail(&self.layout, agent)
    }

    /// The level the opponent plays: its ladder's row, or a draft's.
    fn level_profile(&self) -> crate::arena::difficulty::LevelProfile {
        self.cfg.draft.apply(
            *self
                .difficulty
                .profile_on_map(self.cfg.ladder, &self.map.name),
        )
    }

    /// Start a new episode. The same seed gives the same episode.
    pub fn reset(&mut self, seed: u64) {
        self.rng = ChaCha8Rng::seed_from_u64(seed);
        self.opponent.reset();
        self.episode_step = 0;
        self.over = false;
        self.events.clear();
        self.last_actions.iter_mut().for_each(|a| *a = 0);
        let (allies, enemies) = self.draw_teams();
        let profile = self.level_profile();
        self.spawn(&allies, &enemies, &profile);
        if self.max_reward.is_none() {
            // SMAC computes the normaliser once, from the first episode's enemies, at
            // nominal stats, so a perfect episode returns reward_scale_rate at every level.
            let hp: f32 = enemies
                .iter()
                .map(|k| k.stats().health + k.stats().shield)
                .sum();
            self.max_reward =
                Some(self.cfg.reward_death_value * enemies.len() as f32 + self.cfg.reward_win + hp);
        }
        for (i, u) in self.units.iter().enumerate() {
            self.dead_counted[i] = false;
            self.prev_hp[i] = (u.health + u.shield) / u.nominal_hp_divisor();
        }
        self.spotting = Spotting::new(self.map.n_enemies(), self.na);
        self.obs_rng = ChaCha8Rng::seed_from_u64(seed ^ OBS_SEED);
        if let Some(shown) = self.layout.smacv2.and_then(|v2| v2.enemy_mask) {
            // SMACv2's MaskDistribution: an entry is 0 (shown) with this probability.
            for h in &mut self.spotting.hidden {
                *h = self.obs_rng.random::<f32>() >= shown;
            }
        }
        if self.layout.smacv2.is_some() {
            // SMACv2's reset returns get_obs(), and pymarl's runner asks for it again: the
            // second look, with the first one's spotting, is what the learner sees.
            self.refresh_features();
        }
        self.refresh_features();
    }

    fn draw_teams(&mut self) -> (Vec<UnitKind>, Vec<UnitKind>) {
        if !self.map.generated {
            return (self.map.allies.clone(), self.map.enemies.clone());
        }
        let race = self.map.ally_race;
        let pool = race.smacv2_pool();
        let total: f64 = pool.iter().map(|p| p.1).sum();
        let exception = |k: UnitKind| matches!(k, UnitKind::Medivac | UnitKind::Baneling);
        let draw = |rng: &mut ChaCha8Rng| {
            let mut r = rng.random::<f64>() * total;
            for (k, w) in pool {
                if r < w {
                    return k;
                }
                r -= w;
            }
            pool[0].0
        };
        let (n, m) = (self.map.n_agents(), self.map.n_enemies());
        // SMACv2's `_gen_team`: a team that is all exception types is drawn again.
        let team = |size: usize, rng: &mut ChaCha8Rng| loop {
            let t: Vec<UnitKind> = (0..size).map(|_| draw(rng)).collect();
            if !t.iter().all(|&k| exception(k)) {
                return t;
            }
        };
        let mut allies = team(n, &mut self.rng);
        // SMACv2: the enemy team copies the allies, extra enemies are a team of their own.
        let mut enemies: Vec<UnitKind> = allies.iter().copied().take(m).collect();
        if m > n {
            enemies.extend(team(m - n, &mut self.rng));
        }
        if self.layout.smacv2.is_some() {
            // SMACv2 numbers its agents by its unit ids (then position, after the
            // spawn) and its enemies in the order they were made.
            allies.sort_by_key(|&k| features_v2::unit_id_rank(k));
            return (allies, enemies);
        }
        let mt = self.map.map_type;
        allies.sort_by_key(|&k| mt.ally_type_id(k));
        enemies.sort_by_key(|&k| mt.enemy_type_id(k));
        (allies, enemies)
    }

    fn spawn(&mut self, allies: &[UnitKind], enemies: &[UnitKind], profile: &LevelProfile) {
        self.units.clear();
        let mode = match self.cfg.start_positions {
            StartPositions::SurroundedAndReflect => {
                if self.rng.random::<f64>() > 0.5 {
                    StartPositions::Surrounded
                } else {
                    StartPositions::Reflect
                }
            }
            m => m,
        };
        let (ax, ay, ex, ey) = match mode {
            StartPositions::Fixed | StartPositions::SurroundedAndReflect => {
                let a = formation(allies, self.map.spawn.ally, 1.0);
                let e = formation(enemies, self.map.spawn.enemy, -1.0);
                (a.0, a.1, e.0, e.1)
            }
            StartPositions::Reflect => self.reflect_positions(allies.len(), enemies.len()),
            StartPositions::Surrounded => self.surrounded_positions(allies.len(), enemies.len()),
        };
        for (i, &k) in allies.iter().enumerate() {
            let (x, y) = self.jitter(ax[i], ay[i]);
            let mut u = new_unit(k, Team::Ally, x, y, 1.0);
            u.hits_per_shot = profile.ally_hits_per_shot;
            self.units.push(u);
        }
        for (i, &k) in enemies.iter().enumerate() {
            let (x, y) = self.jitter(ex[i], ey[i]);
            let mut u = new_unit(k, Team::Enemy, x, y, profile.stat_bonus);
            u.hits_per_shot = profile.hits_per_shot;
            u.wait = profile.reaction_delay;
            self.units.push(u);
        }
        if self.layout.smacv2.is_some() && self.map.generated {
            self.units[..self.na].sort_by(|a, b| {
                let key = |u: &Unit| (features_v2::unit_id_rank(u.kind), u.x, u.y);
                key(a)
                    .partial_cmp(&key(b))
                    .unwrap_or(std::cmp::Ordering::Equal)
            });
        }
        let centre = |us: &[Unit]| {
            let n = us.len().max(1) as f32;
            (
                us.iter().map(|u| u.x).sum::<f32>() / n,
                us.iter().map(|u| u.y).sum::<f32>() / n,
            )
        };
        self.ally_home = centre(&self.units[..self.na]);
        self.enemy_home = centre(&self.units[self.na..]);
        let home = self.ally_home;
        for u in &mut self.units[self.na..] {
            u.order = Order::AttackMove {
                x: home.0,
                y: home.1,
            };
        }
    }

    fn jitter(&mut self, x: f32, y: f32) -> (f32, f32) {
        let dx = self.rng.random_range(-SPAWN_JITTER..SPAWN_JITTER);
        let dy = self.rng.random_range(-SPAWN_JITTER..SPAWN_JITTER);
        let m = 0.5;
        (
            (x + dx).clamp(m, self.map.map_x - m),
            (y + dy).clamp(m, self.map.map_y - m),
        )
    }

    fn reflect_positions(
        &mut self,
        n: usize,
        m: usize,
    ) -> (Vec<f32>, Vec<f32>, Vec<f32>, Vec<f32>) {
        let (mx, my) = (self.map.map_x, self.map.map_y);
        let ax: Vec<f32> = (0..n)
            .map(|_| self.rng.random_range(0.0..mx / 2.0 - 1.0))
            .collect();
        let ay: Vec<f32> = (0..n).map(|_| self.rng.random_range(0.0..my)).collect();
        let mut ex: Vec<f32> = ax.iter().take(m).map(|x| mx - x).collect();
        let mut ey: Vec<f32> = ay.iter().take(m).copied().collect();
        while ex.len() < m {
            ex.push(self.rng.random_range(mx / 2.0..mx));
            ey.push(self.rng.random_range(0.0..my));
        }
        (ax, ay, ex, ey)
    }

    fn surrounded_positions(
        &mut self,
        n: usize,
        m: usize,
    ) -> (Vec<f32>, Vec<f32>, Vec<f32>, Vec<f32>) {
        let (mx, my) = (self.map.map_x, self.map.map_y);
        let (cx, cy) = (mx / 2.0, my / 2.0);
        let a = formation(&vec![UnitKind::Marine; n], (cx, cy), 1.0);
        // 1-4 groups on distinct diagonals, each at t (centre +- 2) + (1 - t) corner.
        let groups = self.rng.random_range(1..=4usize);
        let mut diagonals = [0usize, 1, 2, 3];
        for i in (1..4).rev() {
            let j = self.rng.random_range(0..=i);
            diagonals.swap(i, j);
        }
        let corners = [
            (0.0, 0.0, -2.0, -2.0),
            (mx, 0.0, 2.0, -2.0),
            (0.0, my, -2.0, 2.0),
            (mx, my, 2.0, 2.0),
        ];
        let mut anchors = Vec::with_capacity(groups);
        for &d in &diagonals[..groups] {
            let (kx, ky, ox, oy) = corners[d];
            let t: f32 = self.rng.random_range(0.0..1.0);
            anchors.push((
                t * (cx + ox) + (1.0 - t) * kx,
                t * (cy + oy) + (1.0 - t) * ky,
            ));
        }
        // SMACv2: multinomial group sizes, the groups filled with consecutive enemies.
        let mut sizes = vec![0usize; groups];
        for _ in 0..m {
            sizes[self.rng.random_range(0..groups)] += 1;
        }
        let (mut ex, mut ey) = (Vec::with_capacity(m), Vec::with_capacity(m));
        for (g, &size) in anchors.iter().zip(&sizes) {
            for slot in 0..size {
                // Units SC2 would push apart, a small grid around the group's point.
                let slot = slot as f32;
                ex.push((g.0 + 0.8 * (slot % 3.0 - 1.0)).clamp(0.5, mx - 0.5));
                ey.push((g.1 + 0.8 * (slot / 3.0).floor()).clamp(0.5, my - 0.5));
            }
        }
        (a.0, a.1, ex, ey)
    }

    /// Apply one joint action (one action id per agent) for 8 game loops.
    pub fn step(&mut self, actions: &[usize]) -> Result<StepResult, ActionError> {
        if self.over {
            return Err(ActionError::EpisodeOver {
                step: self.episode_step,
            });
        }
        if actions.len() != self.na {
            return Err(ActionError::WrongCount {
                expected: self.na,
                got: actions.len(),
            });
        }
        let nact = self.layout.n_actions;
        for (agent, &action) in actions.iter().enumerate() {
            if action >= nact || self.features.avail[agent * nact + action] == 0 {
                return Err(ActionError::Unavailable {
                    agent,
                    action,
                    step: self.episode_step,
                });
            }
        }
        self.events.clear();
        for (agent, &action) in actions.iter().enumerate() {
            self.apply_agent_action(agent, action);
        }
        self.last_actions.copy_from_slice(actions);
        let profile = self.level_profile();
        self.opponent.decide(
            &profile,
            &self.cfg.mechanics,
            &mut self.units,
            self.na,
            self.ally_home,
            self.enemy_home,
            &mut self.rng,
        );
        for _ in 0..TICKS_PER_STEP {
            self.tick(&profile);
        }
        self.episode_step += 1;
        let result = self.finish_step();
        self.refresh_features();
        Ok(result)
    }

    fn apply_agent_action(&mut self, agent: usize, action: usize) {
        let u = &mut self.units[agent];
        if !u.alive() {
            return;
        }
        let heals = u.kind == UnitKind::Medivac && self.map.map_type.medivac_heals();
        let first_attack = self.layout.n_actions_no_attack;
        if (N_ACTIONS_NO_ATTACK..first_attack).contains(&action) {
            // SMACv2's FOV actions turn the cone and give the unit no order: it goes on
            // with the one it has.
            let n = first_attack - N_ACTIONS_NO_ATTACK;
            self.spotting.fov[agent] = Spotting::canonical_fov(action - N_ACTIONS_NO_ATTACK, n);
            return;
        }
        u.order = match action {
            0 | 1 => Order::Idle,
            2 => Order::Move {
                x: u.x,
                y: u.y + MOVE_AMOUNT,
            },
            3 => Order::Move {
                x: u.x,
                y: u.y - MOVE_AMOUNT,
            },
            4 => Order::Move {
                x: u.x + MOVE_AMOUNT,
                y: u.y,
            },
            5 => Order::Move {
                x: u.x - MOVE_AMOUNT,
                y: u.y,
            },
            a if heals => Order::Heal {
                target: a - first_attack,
            },
            a => Order::Attack {
                target: self.na + a - first_attack,
            },
        };
    }

    fn tick(&mut self, profile: &LevelProfile) {
        let n = self.units.len();
        self.shots.clear();
        // 1. Regeneration and reloads.
        let (shield_delay, shield_regen) = self.cfg.mechanics.shield_regen();
        for u in self.units.iter_mut().filter(|u| u.alive()) {
            let s = u.stats();
            u.cooldown = (u.cooldown - LOOPS_PER_TICK).max(0.0);
            if s.regen > 0.0 {
                u.health = (u.health + s.regen * LOOPS_PER_TICK).min(u.health_max);
            }
            if u.shield_max > 0.0 {
                u.shield_idle += LOOPS_PER_TICK;
                if u.shield_idle >= shield_delay {
                    u.shield = (u.shield + shield_regen * LOOPS_PER_TICK).min(u.shield_max);
                }
            }
            if s.max_energy > 0.0 {
                u.energy = (u.energy + s.energy_regen * LOOPS_PER_TICK).min(s.max_energy);
            }
        }
        // 2. Decide: who fires, who heals, where everyone wants to go.
        for i in 0..n {
            self.moves[i] = (0.0, 0.0);
            if !self.units[i].alive() {
                continue;
            }
            self.decide_unit(i, profile);
        }
        // 3. Shots land simultaneously.
        for k in 0..self.shots.len() {
            let (from, to) = self.shots[k];
            self.fire(from, to);
        }
        // 4. Movement, terrain and separation.
        self.move_units();
    }

    fn team_range(&self, team: Team) -> std::ops::Range<usize> {
        match team {
            Team::Ally => 0..self.na,
            Team::Enemy => self.na..self.units.len(),
        }
    }

    fn decide_unit(&mut self, i: usize, profile: &LevelProfile) {
        let u = self.units[i];
        match u.order {
            Order::Idle => {}
            Order::Move { x, y } => {
                let (dx, dy) = (x - u.x, y - u.y);
                let d = (dx * dx + dy * dy).sqrt();
                let step = u.stats().speed * LOOPS_PER_TICK;
                if d <= step.max(1e-4) {
                    self.moves[i] = (dx, dy);
                    self.units[i].order = Order::Idle;
                } else {
                    self.moves[i] = (dx / d * step, dy / d * step);
                }
            }
            Order::Attack { target } => {
                if self.units[target].alive() {
                    self.engage(i, target);
                } else if u.team == Team::Enemy {
                    // An enemy whose target died goes back to attack-moving.
                    let (x, y) = self.ally_home;
                    self.units[i].order = Order::AttackMove { x, y };
                    self.units[i].target = None;
                    self.units[i].wait = profile.reaction_delay;
                } else {
                    self.units[i].order = Order::Idle;
                }
            }
            Order::AttackMove { x, y } => {
                let keep = u.target.filter(|&t| self.keeps_target(i, t));
                if keep.is_none()
                    && let Some(lost) = u.target
                {
                    self.units[i].target = None;
                    // A target that died is a new reaction; under SC2's scan rule one
                    // that left the weapon's range is re-evaluated at once.
                    if !(self.cfg.mechanics.scan_range_lotv && self.units[lost].alive()) {
                        self.units[i].wait = self.units[i].wait.max(profile.reaction_delay);
                    }
                }
                let keep = keep.map(|t| self.threat_in_reach_over(i, t).unwrap_or(t));
                let target = match keep {
                    Some(t) => Some(t),
                    None if self.units[i].wait == 0 => self.acquire(i, profile),
                    None => None,
                };
                self.units[i].target = target;
                match target {
                    Some(t) => self.engage(i, t),
                    None => {
                        let (dx, dy) = (x - u.x, y - u.y);
                        let d = (dx * dx + dy * dy).sqrt();
                        let step = u.stats().speed * LOOPS_PER_TICK;
                        if d > 0.5 {
                            self.moves[i] = (dx / d * step, dy / d * step);
                        }
                    }
                }
            }
            Order::Heal { target } => self.heal(i, target),
        }
    }

    /// An attack-moving unit keeps its target while it lives and stays within the keep
    /// range (`Mechanics::keep_range`), or while it keeps shooting at the unit.
    fn keeps_target(&self, i: usize, t: usize) -> bool {
        let (u, v) = (&self.units[i], &self.units[t]);
        if !v.alive() {
            return false;
        }
        if u.last_attacker == Some(t) {
            return true;
        }
        let keep = self.cfg.mechanics.keep_range(u.stats(), v.stats());
        dist2(u, v) <= keep * keep
    }

    /// Whether `v` can attack `u`: SC2's first targeting criterion (a Medivac, or a
    /// ground-only weapon against an air unit, is no threat).
    fn is_threat(u: &Unit, v: &Unit) -> bool {
        v.stats().damage > 0.0 && (!u.stats().air || v.kind.hits_air())
    }

    /// With `threats_first`, the nearest threat within weapon reach of unit `i` when its
    /// target `t` is none: SC2 switches to a higher-priority target that enters the
    /// weapon's range.
    fn threat_in_reach_over(&self, i: usize, t: usize) -> Option<usize> {
        let u = &self.units[i];
        if !self.cfg.mechanics.threats_first || Self::is_threat(u, &self.units[t]) {
            return None;
        }
        let s = u.stats();
        self.team_range(u.team.other())
            .filter(|&k| {
                let v = &self.units[k];
                let reach = weapon_reach(s, v.stats());
                v.alive() && Self::is_threat(u, v) && dist2(u, v) <= reach * reach
            })
            .min_by(|&a, &b| dist2(u, &self.units[a]).total_cmp(&dist2(u, &self.units[b])))
    }

    /// A new target for an attack-moving unit among those in scan range (and its last
    /// attacker at any range): the nearest, or a random one at levels that draw them;
    /// with `threats_first`, among the threats if there are any.
    fn acquire(&mut self, i: usize, profile: &LevelProfile) -> Option<usize> {
        let u = self.units[i];
        let threats_first = self.cfg.mechanics.threats_first;
        // Candidates rank by (not a threat, distance); without `threats_first` every
        // candidate ranks as a threat.
        let mut best: Option<(usize, (bool, f32))> = None;
        let mut count = 0u32;
        for t in self.team_range(u.team.other()) {
            let v = &self.units[t];
            if !v.alive() || (v.stats().air && !u.kind.hits_air()) {
                continue;
            }
            let d2 = dist2(&u, v);
            let r = self.cfg.mechanics.scan_range(u.stats(), v.stats());
            if d2 > r * r && u.last_attacker != Some(t) {
                continue;
            }
            let rank = (threats_first && !Self::is_threat(&u, v), d2);
            match profile.target_rule {
                super::difficulty::TargetRule::Random => {
                    // Reservoir sampling: uniform over the best class of candidates in
                    // one pass (a better class restarts the count).
                    match best {
                        Some((_, (no_threat, _))) if no_threat && !rank.0 => count = 0,
                        Some((_, (no_threat, _))) if !no_threat && rank.0 => continue,
                        _ => {}
                    }
                    count += 1;
                    if self.rng.random_range(0..count) == 0 {
                        best = Some((t, rank));
                    }
                }
                _ => {
                    if best.is_none_or(|(_, b)| rank < b) {
                        best = Some((t, rank));
                    }
                }
            }
        }
        best.map(|b| b.0)
    }

    /// Move toward `target` or fire at it if in range and reloaded.
    fn engage(&mut self, i: usize, target: usize) {
        let (u, v) = (self.units[i], self.units[target]);
        let s = u.stats();
        if s.damage <= 0.0 {
            return;
        }
        if v.stats().air && !u.kind.hits_air() {
            // Ground-only weapons cannot hit air units: stand.
            return;
        }
        let reach = weapon_reach(s, v.stats());
        let (dx, dy) = (v.x - u.x, v.y - u.y);
        let d = (dx * dx + dy * dy).sqrt();
        if d <= reach {
            if u.cooldown <= 0.0 {
                self.shots.push((i, target));
            }
        } else if s.speed > 0.0 {
            let step = (s.speed * LOOPS_PER_TICK).min(d - reach + 1e-3);
            self.moves[i] = (dx / d * step, dy / d * step);
        }
    }

    fn heal(&mut self, i: usize, target: usize) {
        let (u, v) = (self.units[i], self.units[target]);
        if !v.alive() || v.health >= v.health_max || !v.stats().attributes.biological {
            self.units[i].order = Order::Idle;
            return;
        }
        let s = u.stats();
        let reach = weapon_reach(s, v.stats());
        let (dx, dy) = (v.x - u.x, v.y - u.y);
        let d = (dx * dx + dy * dy).sqrt();
        if d <= reach {
            let amount = (s.heal_rate * LOOPS_PER_TICK)
                .min(v.health_max - v.health)
                .min(u.energy / s.heal_energy_per_hp);
            if amount > 0.0 {
                self.units[target].health += amount;
                self.units[i].energy -= amount * s.heal_energy_per_hp;
                self.events.push(Event::Heal {
                    from: i,
                    to: target,
                });
            }
        } else {
            let step = (s.speed * LOOPS_PER_TICK).min(d - reach + 1e-3);
            self.moves[i] = (dx / d * step, dy / d * step);
        }
    }

    fn fire(&mut self, from: usize, to: usize) {
        let a = self.units[from];
        let s = a.stats();
        let jitter = self.rng.random_range(0.0..RELOAD_JITTER);
        self.units[from].cooldown = s.cooldown + jitter;
        self.events.push(Event::Attack { from, to });
        let hits = s.attacks * self.landings(a.hits_per_shot);
        match s.splash {
            Splash::None => self.hit(from, to, hits),
            Splash::Line { length, width } => {
                self.hit(from, to, hits);
                let t = self.units[to];
                let (dx, dy) = (t.x - a.x, t.y - a.y);
                let d = dx.hypot(dy).max(1e-6);
                let (ux, uy) = (dx / d, dy / d);
                let foes = self.team_range(self.units[to].team);
                for k in foes {
                    let v = self.units[k];
                    if k == to || !v.alive() || v.stats().air {
                        continue;
                    }
                    let (wx, wy) = (v.x - t.x, v.y - t.y);
                    let along = (wx * -uy + wy * ux).abs();
                    let across = (wx * ux + wy * uy).abs();
                    let r = v.stats().radius;
                    if along <= length / 2.0 + r && across <= width / 2.0 + r {
                        self.hit(from, k, hits);
                    }
                }
                self.events.push(Event::Splash {
                    from,
                    x: t.x,
                    y: t.y,
                    radius: length / 2.0,
                });
            }
            Splash::Explode { radius } => {
                let foes = self.team_range(self.units[to].team);
                for k in foes {
                    let v = self.units[k];
                    if !v.alive() || v.stats().air {
                        continue;
                    }
                    let r = radius + v.stats().radius;
                    if dist2(&a, &v) <= r * r {
                        self.hit(from, k, hits);
                    }
                }
                self.units[from].health = 0.0;
                self.events.push(Event::Splash {
                    from,
                    x: a.x,
                    y: a.y,
                    radius,
                });
                self.events.push(Event::Death { unit: from });
            }
        }
    }

    /// How many times a shot lands, for a unit landing `expected` times per shot. No
    /// draw at exactly 1, so levels without the lever replay as before it existed.
    fn landings(&mut self, expected: f32) -> u8 {
        if expected == 1.0 {
            return 1;
        }
        let whole = expected.floor();
        let extra = self.rng.random::<f32>() < expected - whole;
        whole as u8 + u8::from(extra)
    }

    fn hit(&mut self, from: usize, to: usize, hits: u8) {
        if hits == 0 {
            return; // a miss: no damage, and the target does not learn who fired
        }
        let a = self.units[from];
        let per_hit = hit_damage(a.stats(), self.units[to].stats(), a.damage_scale);
        let v = &mut self.units[to];
        if !v.alive() {
            return;
        }
        let (s, h) = apply_hits(v.shield, v.health, v.stats().armor, per_hit, hits);
        v.shield = s;
        v.health = h;
        v.shield_idle = 0.0;
        v.last_attacker = Some(from);
        if h <= 0.0 {
            v.shield = 0.0;
            self.events.push(Event::Death { unit: to });
        }
    }

    fn move_units(&mut self) {
        let n = self.units.len();
        for i in 0..n {
            let (mx, my) = self.moves[i];
            if mx == 0.0 && my == 0.0 {
                continue;
            }
            let u = self.units[i];
            let s = u.stats();
            let cliff = u.kind == UnitKind::Colossus;
            let (nx, ny) = (u.x + mx, u.y + my);
            let g = &self.geom;
            let (x, y) = if g.passable(nx, ny, cliff, s.air) {
                (nx, ny)
            } else if g.passable(nx, u.y, cliff, s.air) && mx.abs() > 1e-6 {
                (nx, u.y)
            } else if g.passable(u.x, ny, cliff, s.air) && my.abs() > 1e-6 {
                (u.x, ny)
            } else {
                // Blocked head-on by terrain: slide along it toward the nearer open end.
                let step = mx.hypot(my);
                let up = g.passable(u.x, u.y + step, cliff, s.air);
                let down = g.passable(u.x, u.y - step, cliff, s.air);
                let dir = if u.y >= self.map.map_y / 2.0 {
                    1.0
                } else {
                    -1.0
                };
                match (up, down) {
                    (true, true) => (u.x, u.y + dir * step),
                    (true, false) => (u.x, u.y + step),
                    (false, true) => (u.x, u.y - step),
                    _ => (u.x, u.y),
                }
            };
            let v = &mut self.units[i];
            v.x = x.clamp(0.0, self.map.map_x);
            v.y = y.clamp(0.0, self.map.map_y);
        }
        // Push overlapping ground units apart (structures do not move).
        for i in 0..n {
            let ui = self.units[i];
            if !ui.alive() || ui.stats().air {
                continue;
            }
            for j in i + 1..n {
                let uj = self.units[j];
                if !uj.alive() || uj.stats().air {
                    continue;
                }
                let min = ui.stats().radius + uj.stats().radius;
                let (dx, dy) = (uj.x - ui.x, uj.y - ui.y);
                let d2 = dx * dx + dy * dy;
                if d2 >= min * min {
                    continue;
                }
                let d = d2.sqrt();
                let (nx, ny) = if d > 1e-6 {
                    (dx / d, dy / d)
                } else {
                    (1.0, 0.0)
                };
                let overlap = min - d;
                let (wi, wj) = match (ui.stats().speed == 0.0, uj.stats().speed == 0.0) {
                    (true, true) => (0.0, 0.0),
                    (true, false) => (0.0, 1.0),
                    (false, true) => (1.0, 0.0),
                    _ => (0.5, 0.5),
                };
                self.push(i, -nx * overlap * wi, -ny * overlap * wi);
                self.push(j, nx * overlap * wj, ny * overlap * wj);
            }
        }
    }

    fn push(&mut self, i: usize, dx: f32, dy: f32) {
        let u = self.units[i];
        let (x, y) = (
            (u.x + dx).clamp(0.0, self.map.map_x),
            (u.y + dy).clamp(0.0, self.map.map_y),
        );
        if self
            .geom
            .passable(x, y, u.kind == UnitKind::Colossus, false)
        {
            self.units[i].x = x;
            self.units[i].y = y;
        }
    }

    /// SMAC's `reward_battle` and end-of-episode checks.
    fn finish_step(&mut self) -> StepResult {
        let cfg = &self.cfg;
        let (mut delta_enemy, mut delta_deaths, mut delta_ally) = (0.0f32, 0.0f32, 0.0f32);
        for (i, u) in self.units.iter().enumerate() {
            if self.dead_counted[i] {
                continue;
            }
            let now = (u.health + u.shield) / u.nominal_hp_divisor();
            let prev = self.prev_hp[i];
            let ally = i < self.na;
            if !u.alive() {
                self.dead_counted[i] = true;
                if ally {
                    if !cfg.reward_only_positive {
                        delta_deaths -= cfg.reward_death_value * cfg.reward_negative_scale;
                    }
                    delta_ally += prev * cfg.reward_negative_scale;
                } else {
                    delta_deaths += cfg.reward_death_value;
                    delta_enemy += prev;
                }
            } else if ally {
                delta_ally += cfg.reward_negative_scale * (prev - now);
            } else {
                delta_enemy += prev - now;
            }
            self.prev_hp[i] = now;
        }
        let mut reward = if cfg.reward_sparse {
            0.0
        } else if cfg.reward_only_positive {
            (delta_enemy + delta_deaths).abs()
        } else {
            delta_enemy + delta_deaths - delta_ally
        };
        let medivac_rule = self.map.map_type.medivac_heals();
        let allies = &self.units[..self.na];
        let enemies = &self.units[self.na..];
        let allies_alive = allies.iter().filter(|u| u.alive()).count();
        let enemies_alive = enemies.iter().filter(|u| u.alive()).count();
        let allies_fighting = allies
            .iter()
            .filter(|u| u.alive() && u.kind != UnitKind::Medivac)
            .count();
        let only_enemy_medivac = medivac_rule
            && enemies_alive == 1
            && enemies
                .iter()
                .any(|u| u.alive() && u.kind == UnitKind::Medivac);
        let lost =
            (allies_alive == 0 && enemies_alive > 0) || (medivac_rule && allies_fighting == 0);
        let won = !lost && ((allies_alive > 0 && enemies_alive == 0) || only_enemy_medivac);
        let draw = allies_alive == 0 && enemies_alive == 0;
        let mut result = StepResult {
            dead_allies: self.na - allies_alive,
            dead_enemies: enemies.len() - enemies_alive,
            episode_step: self.episode_step,
            ..StepResult::default()
        };
        if won || lost || draw {
            result.terminated = true;
            if won {
                result.battle_won = true;
                reward = if cfg.reward_sparse {
                    1.0
                } else {
                    reward + cfg.reward_win
                };
            } else if lost {
                reward = if cfg.reward_sparse {
                    -1.0
                } else {
                    reward + cfg.reward_defeat
                };
            }
        } else if self.episode_step >= self.episode_limit {
            result.truncated = true;
        }
        if cfg.reward_scale && !cfg.reward_sparse {
            reward /= self.max_reward.unwrap_or(1.0) / cfg.reward_scale_rate;
        }
        result.reward = reward;
        self.over = result.done();
        result
    }

    fn refresh_features(&mut self) {
        self.views.clear();
        self.views.extend(self.units.iter().map(Unit::view));
        let (allies, enemies) = self.views.split_at(self.na);
        if let Some(v2) = self.layout.smacv2 {
            self.spotting.forget_the_dead(allies, enemies);
            self.obs_order.sort_unstable();
            self.obs_order.shuffle(&mut self.obs_rng);
            let rng = &mut self.obs_rng;
            features_v2::featurise(
                &self.layout,
                &v2,
                &self.geom,
                allies,
                enemies,
                &self.last_actions,
                self.episode_step,
                &mut self.spotting,
                &self.obs_order,
                &mut || rng.random::<f32>(),
                &mut self.features,
            );
            return;
        }
        featurise(
            &self.layout,
            &self.geom,
            allies,
            enemies,
            &self.last_actions,
            self.episode_step,
            &mut self.features,
        );
    }

    /// Whether the episode is over (a further `step` is an error).
    pub fn is_over(&self) -> bool {
        self.over
    }
}

/// A team's starting formation around `centre`, front facing `facing` (+1 east, -1 west):
/// melee in front, ranged behind, support at the back; columns along y.
fn formation(kinds: &[UnitKind], centre: (f32, f32), facing: f32) -> (Vec<f32>, Vec<f32>) {
    let rank = |k: UnitKind| {
        let s = k.stats();
        if s.heal_rate > 0.0 {
            2
        } else if s.range < 1.0 {
            0
        } else {
            1
        }
    };
    let n = kinds.len();
    let per_col = ((n as f32 * 1.5).sqrt().ceil() as usize).clamp(1, 12);
    let spacing = kinds
        .iter()
        .map(|k| k.stats().radius)
        .fold(0.0f32, f32::max)
        * 2.0
        + 0.3;
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by_key(|&i| rank(kinds[i]));
    let cols = n.div_ceil(per_col);
    let (mut xs, mut ys) = (vec![0.0; n], vec![0.0; n]);
    for (slot, &i) in order.iter().enumerate() {
        let (col, row) = (slot / per_col, slot % per_col);
        let in_col = (n - col * per_col).min(per_col);
        let x = centre.0 + facing * spacing * ((cols as f32 - 1.0) / 2.0 - col as f32);
        let y = centre.1 + spacing * (row as f32 - (in_col as f32 - 1.0) / 2.0);
        xs[i] = x;
        ys[i] = y;
    }
    (xs, ys)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::Rng;

    fn env() -> Env {
        let mut e = Env::new(
            crate::arena::map_by_name("3m").unwrap(),
            EnvConfig::default(),
        );
        e.reset(5);
        e
    }

    #[test]
    fn landings_average_to_the_level_lever() {
        let mut e = env();
        let n = 40_000;
        for expected in [0.6f32, 1.07, 1.45, 1.8] {
            let draws: Vec<u8> = (0..n).map(|_| e.landings(expected)).collect();
            let (lo, hi) = (expected.floor() as u8, expected.ceil() as u8);
            assert!(draws.iter().all(|&d| d == lo || d == hi), "{expected}");
            let mean = draws.iter().map(|&d| d as f64).sum::<f64>() / n as f64;
            // Binomial sd at n = 40k is at most 0.0025.
            assert!((mean - expected as f64).abs() < 0.01, "{expected}: {mean}");
        }
    }

    #[test]
    fn a_lever_of_one_draws_nothing() {
        // Levels without the lever replay exactly as before it existed.
        let mut e = env();
        let mut before = e.rng.clone();
        assert_eq!(e.landings(1.0), 1);
        assert_eq!(before.random::<u64>(), e.rng.random::<u64>());
    }

    /// `map` reset with `mechanics`, every unit standing idle far from the fight the
    /// test sets up (allies along the bottom edge, enemies along the top).
    fn still_scene(map: &str, mechanics: Mechanics) -> Env {
        let cfg = EnvConfig {
            mechanics,
            ..EnvConfig::default()
        };
        let mut e = Env::new(crate::arena::map_by_name(map).unwrap(), cfg);
        e.reset(1);
        let na = e.na;
        for (k, u) in e.units.iter_mut().enumerate() {
            u.order = Order::Idle;
            u.target = None;
            (u.x, u.y) = if k < na {
                (2.0 + k as f32 * 1.5, 1.0)
            } else {
                (2.0 + (k - na) as f32 * 1.5, 31.0)
            };
        }
        e
    }

    fn first(e: &Env, team: Team, kind: UnitKind) -> usize {
        (0..e.units.len())
            .find(|&k| e.units[k].team == team && e.units[k].kind == kind)
            .unwrap()
    }

    fn level7() -> LevelProfile {
        *Difficulty::TEST.profile_on(crate::arena::Ladder::default())
    }

    #[test]
    fn a_game_plays_its_maps_own_levels_on_ladder_v10() {
        let ten = Difficulty::new(10).unwrap();
        let on = |map: &str| {
            let cfg = EnvConfig {
                ladder: crate::arena::Ladder::V10,
                ..EnvConfig::default()
            };
            let mut e = Env::new(crate::arena::map_by_name(map).unwrap(), cfg);
            e.set_difficulty(ten);
            e.level_profile().hits_per_shot
        };
        assert_eq!(on("5m_vs_6m"), 1.40);
        assert_eq!(on("8m"), 1.30);
        assert_eq!(on("2s3z"), 1.25);
        assert_eq!(on("3m"), 1.25, "a map without levels of its own plays v8's");
    }

    #[test]
    fn a_draft_replaces_only_its_levels_lever_and_is_never_saved() {
        let below = [1.5, 1.4, 1.3, 1.2, 1.1, 1.05];
        let draft = EnvConfig {
            draft: crate::arena::difficulty::LevelDraft {
                agents_below_7: Some(below),
                enemy_above_7: Some([1.05, 1.1, 1.2]),
                enemy_focus_above_7: Some([0.0, 0.1, 0.5]),
            },
            ..EnvConfig::default()
        };
        let mut e = Env::new(crate::arena::map_by_name("3m").unwrap(), draft.clone());
        let ladder = crate::arena::Ladder::default();
        for level in 1..=10 {
            let d = Difficulty::new(level).unwrap();
            e.set_difficulty(d);
            let (got, row) = (e.level_profile(), *d.profile_on(ladder));
            let (agents, enemy) = match level {
                1..=6 => (below[level as usize - 1], row.hits_per_shot),
                8 => (row.ally_hits_per_shot, 1.05),
                9 => (row.ally_hits_per_shot, 1.1),
                10 => (row.ally_hits_per_shot, 1.2),
                _ => (row.ally_hits_per_shot, row.hits_per_shot),
            };
            assert_eq!(
                (got.ally_hits_per_shot, got.hits_per_shot),
                (agents, enemy),
                "level {level}"
            );
            let focus = match level {
                9 => 0.1,
                10 => 0.5,
                _ => row.reach_focus,
            };
            assert_eq!(got.reach_focus, focus, "level {level}");
            let same = LevelProfile {
                ally_hits_per_shot: row.ally_hits_per_shot,
                hits_per_shot: row.hits_per_shot,
                reach_focus: row.reach_focus,
                ..got
            };
            assert_eq!(same, row);
        }
        let saved = serde_json::to_string(&draft).unwrap();
        assert!(!saved.contains("draft"), "{saved}");
    }

    #[test]
    fn shields_recharge_after_ten_game_seconds_with_sc2s_mechanics() {
        // Ticks (2 loops each) until a drained shield starts to recharge: 160 loops on
        // SC2's clock, 224 on the first rule's.
        let first_rise = |m: Mechanics| {
            let mut e = still_scene("2s3z", m);
            let k = first(&e, Team::Enemy, UnitKind::Stalker);
            (e.units[k].shield, e.units[k].shield_idle) = (0.0, 0.0);
            (1..=200)
                .find(|_| {
                    e.tick(&level7());
                    e.units[k].shield > 0.0
                })
                .unwrap()
        };
        assert_eq!(first_rise(Mechanics::SC2), 80);
        assert_eq!(first_rise(Mechanics::default()), 112);
    }

    /// An enemy marine attack-moving west at (16, 16), a Medivac 3 in front of it and
    /// a marine `marine_at` away, both agents.
    fn marine_meets_medivac(m: Mechanics, marine_at: f32) -> (Env, usize, usize, usize) {
        let mut e = still_scene("MMM", m);
        let (me, medivac, marine) = (
            first(&e, Team::Enemy, UnitKind::Marine),
            first(&e, Team::Ally, UnitKind::Medivac),
            first(&e, Team::Ally, UnitKind::Marine),
        );
        (e.units[me].x, e.units[me].y) = (16.0, 16.0);
        e.units[me].order = Order::AttackMove { x: 2.0, y: 16.0 };
        (e.units[medivac].x, e.units[medivac].y) = (13.0, 16.0);
        (e.units[marine].x, e.units[marine].y) = (16.0 - marine_at, 16.5);
        (e, me, medivac, marine)
    }

    #[test]
    fn threats_come_first_with_sc2s_targeting() {
        // Both in scan range: the nearest is the Medivac, the threat the marine.
        for (m, want_marine) in [(Mechanics::default(), false), (Mechanics::SC2, true)] {
            let (mut e, me, medivac, marine) = marine_meets_medivac(m, 5.0);
            e.tick(&level7());
            let want = if want_marine { marine } else { medivac };
            assert_eq!(e.units[me].target, Some(want), "{m:?}");
        }
        // Shooting the Medivac, a marine that steps into weapon range takes over (SC2:
        // a higher-priority target entered the weapon's range); the first rule stays.
        for (m, switched) in [(Mechanics::default(), false), (Mechanics::SC2, true)] {
            let (mut e, me, medivac, marine) = marine_meets_medivac(m, 12.0);
            e.tick(&level7());
            assert_eq!(e.units[me].target, Some(medivac), "{m:?}");
            (e.units[marine].x, e.units[marine].y) = (12.0, 16.0);
            e.tick(&level7());
            let want = if switched { marine } else { medivac };
            assert_eq!(e.units[me].target, Some(want), "{m:?}");
        }
    }

    #[test]
    fn a_target_out_of_weapon_range_is_dropped_with_sc2s_scan_rule() {
        // An enemy marine engaged with an agent marine 6.5 away (out of its reach of
        // 5.75, inside the first rule's leash of 7.75): SC2 drops it (and, the target
        // alive, re-evaluates at once even at a level with a reaction delay; 6.5 is
        // beyond the scan range of 6.25 too, so it walks on), the first rule chases.
        let slow = *Difficulty::new(1)
            .unwrap()
            .profile_on(crate::arena::Ladder::V1);
        assert!(slow.reaction_delay > 0);
        for (m, kept) in [(Mechanics::default(), true), (Mechanics::SC2, false)] {
            let mut e = still_scene("3m", m);
            let (me, foe) = (e.na, 0);
            (e.units[me].x, e.units[me].y) = (16.0, 16.0);
            (e.units[foe].x, e.units[foe].y) = (9.5, 16.0);
            e.units[me].order = Order::AttackMove { x: 2.0, y: 16.0 };
            e.units[me].target = Some(foe);
            e.tick(&slow);
            let want = if kept { Some(foe) } else { None };
            assert_eq!(e.units[me].target, want, "{m:?}");
            if !kept {
                assert_eq!(e.units[me].wait, 0, "no new reaction delay");
            }
            // Either way it moves west: chasing, or walking on toward the agents' start.
            assert!(e.units[me].x < 16.0);
        }
    }
}
