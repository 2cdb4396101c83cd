//! The world the simulator and the scripted opponent share: units, teams, orders and the
//! step's timing. Kept apart from `sim` so that the opponent reads units without
//! importing the simulator that calls it.

use super::features::UnitView;
use super::units::{UnitKind, UnitStats};
use serde::Serialize;

pub const LOOPS_PER_STEP: u32 = 8;
pub const TICKS_PER_STEP: u32 = 4;
pub const LOOPS_PER_TICK: f32 = (LOOPS_PER_STEP / TICKS_PER_STEP) as f32;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum Team {
    Ally,
    Enemy,
}

impl Team {
    /// The team this one fights.
    pub fn other(self) -> Team {
        match self {
            Team::Ally => Team::Enemy,
            Team::Enemy => Team::Ally,
        }
    }
}

/// A unit's standing order. Indices are global unit indices (allies first).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub enum Order {
    /// Stop: stand, do not fire (agents are passive in SMAC).
    Idle,
    Move {
        x: f32,
        y: f32,
    },
    Attack {
        target: usize,
    },
    /// Walk to the point, engaging what comes in range on the way.
    AttackMove {
        x: f32,
        y: f32,
    },
    Heal {
        target: usize,
    },
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Unit {
    pub kind: UnitKind,
    pub team: Team,
    pub x: f32,
    pub y: f32,
    pub health: f32,
    pub health_max: f32,
    pub shield: f32,
    pub shield_max: f32,
    /// Weapon cooldown in game loops.
    pub cooldown: f32,
    pub energy: f32,
    /// The level's stat multiplier on this unit's damage, health and shields (1 for
    /// agents): its damage scales with it and the reward divides it out of its health.
    pub damage_scale: f32,
    /// Expected landings per shot (the level's `hits_per_shot` for enemies,
    /// `ally_hits_per_shot` for agents): a shot lands `floor` times, and once more with
    /// the fractional part's probability.
    pub hits_per_shot: f32,
    pub order: Order,
    /// Current engagement of an attack-moving unit.
    pub target: Option<usize>,
    /// Steps to wait before acquiring a new target (the opponent's reaction delay).
    pub wait: u32,
    /// Who hit this unit last (enemies retaliate at any range).
    pub last_attacker: Option<usize>,
    /// Loops since the unit last took damage (shields regenerate after a delay).
    pub(super) shield_idle: f32,
}

impl Unit {
    pub fn alive(&self) -> bool {
        self.health > 0.0
    }
    pub fn stats(&self) -> &'static UnitStats {
        self.kind.stats()
    }
    pub fn view(&self) -> UnitView {
        UnitView {
            kind: self.kind,
            x: self.x,
            y: self.y,
            health: self.health,
            health_max: self.health_max,
            shield: self.shield,
            cooldown: self.cooldown,
            energy: self.energy,
        }
    }
}

impl Unit {
    /// Health and shields count toward the reward at nominal scale: a buffed opponent's
    /// extra hit points are divided out, so a perfect episode returns the same at every
    /// level.
    pub(super) fn nominal_hp_divisor(&self) -> f32 {
        if self.team == Team::Enemy {
            self.damage_scale
        } else {
            1.0
        }
    }
}

/// A unit at full strength, its stats multiplied by `bonus` (the level's stat multiplier).
pub(super) fn new_unit(kind: UnitKind, team: Team, x: f32, y: f32, bonus: f32) -> Unit {
    let s = kind.stats();
    Unit {
        kind,
        team,
        x,
        y,
        health: s.health * bonus,
        health_max: s.health * bonus,
        shield: s.shield * bonus,
        shield_max: s.shield * bonus,
        cooldown: 0.0,
        energy: s.start_energy,
        damage_scale: bonus,
        hits_per_shot: 1.0,
        order: Order::Idle,
        target: None,
        wait: 0,
        last_attacker: None,
        shield_idle: 0.0,
    }
}

/// The centre-to-centre distance within which a unit with stats `s` reaches one with
/// stats `t`: SC2's ranges are edge to edge.
pub fn weapon_reach(s: &UnitStats, t: &UnitStats) -> f32 {
    s.range + s.radius + t.radius
}

pub fn dist2(a: &Unit, b: &Unit) -> f32 {
    let (dx, dy) = (a.x - b.x, a.y - b.y);
    dx * dx + dy * dy
}
