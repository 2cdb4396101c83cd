//! The scripted opponent: one decision per agent step for every enemy unit.
//!
//! Levels 1-7 attack-move toward the agents' start and let the simulator acquire targets
//! (random or nearest, after the level's reaction delay, with attention lapses at the
//! low levels). Focus-fire levels give the level's share of the units explicit orders
//! every step: one focus target for everyone who can reach it (healers first, then the
//! most dangerous per remaining hit point), and where the level kites, ranged units
//! step back while reloading and hurt units fall back; the others attack-move as at 7.

use super::difficulty::{LevelProfile, TargetRule};
use super::sim::{LOOPS_PER_STEP, Order, Team, Unit, dist2};
use super::units::UnitKind;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// Reach slack for focus fire: a unit joins the focus if it can get in range within
/// about one step.
const FOCUS_SLACK: f32 = 0.0;
const RETREAT_HEALTH: f32 = 0.3;
const KITE_DISTANCE: f32 = 2.0;

pub struct Opponent {
    priority: Vec<(usize, f32)>,
}

impl Opponent {
    pub fn new(n_agents: usize) -> Opponent {
        Opponent {
            priority: Vec::with_capacity(n_agents),
        }
    }

    pub fn decide(
        &mut self,
        p: &LevelProfile,
        units: &mut [Unit],
        na: usize,
        ally_home: (f32, f32),
        enemy_home: (f32, f32),
        rng: &mut ChaCha8Rng,
    ) {
        for i in na..units.len() {
            if units[i].alive() && units[i].kind == UnitKind::Medivac {
                units[i].order = medivac_order(units, na, i);
            }
        }
        if p.target_rule == TargetRule::FocusThreat {
            self.focus(p, units, na, enemy_home);
            if p.focus_share >= 1.0 {
                return;
            }
        }
        if p.target_rule == TargetRule::FocusInReach {
            self.rank(units, na);
        }
        for (j, u) in units[na..]
            .iter_mut()
            .enumerate()
            .filter(|(_, u)| u.alive() && u.kind != UnitKind::Medivac)
        {
            if p.target_rule == TargetRule::FocusThreat && focuses(p.focus_share, j) {
                continue;
            }
            u.wait = u.wait.saturating_sub(1);
            u.order = if p.lapse > 0.0 && rng.random::<f64>() < p.lapse {
                Order::Idle
            } else {
                Order::AttackMove {
                    x: ally_home.0,
                    y: ally_home.1,
                }
            };
        }
        if p.target_rule == TargetRule::FocusInReach {
            for i in na..units.len() {
                let u = units[i];
                if !u.alive()
                    || u.kind == UnitKind::Medivac
                    || u.wait > 0
                    || (p.focus_share < 1.0 && rng.random::<f32>() >= p.focus_share)
                {
                    continue;
                }
                let s = u.stats();
                let in_reach = self.priority.iter().map(|&(a, _)| a).find(|&a| {
                    let v = &units[a];
                    let reach = s.range + s.radius + v.stats().radius + FOCUS_SLACK;
                    can_target(&u, v) && dist2(&u, v) <= reach * reach
                });
                if let Some(target) = in_reach {
                    units[i].order = Order::Attack { target };
                }
            }
        }
    }

    /// The team's priority over living agents: healers first, then least time-to-kill per
    /// unit of damage the agent deals, lowest effective health breaking ties.
    fn rank(&mut self, units: &[Unit], na: usize) {
        self.priority.clear();
        for (i, a) in units[..na].iter().enumerate().filter(|(_, a)| a.alive()) {
            let s = a.stats();
            let ehp = a.health + a.shield;
            let key = if s.heal_rate > 0.0 {
                -1.0
            } else {
                let dps = s.damage * s.attacks as f32 / s.cooldown.max(1.0);
                ehp / dps.max(1e-3)
            };
            self.priority.push((i, key));
        }
        self.priority.sort_by(|a, b| a.1.total_cmp(&b.1));
    }

    fn focus(&mut self, p: &LevelProfile, units: &mut [Unit], na: usize, enemy_home: (f32, f32)) {
        self.rank(units, na);
        if self.priority.is_empty() {
            return;
        }
        for i in na..units.len() {
            let u = units[i];
            if !u.alive() || u.kind == UnitKind::Medivac || !focuses(p.focus_share, i - na) {
                continue;
            }
            let s = u.stats();
            let nearest = self
                .priority
                .iter()
                .map(|&(a, _)| a)
                .filter(|&a| can_target(&u, &units[a]))
                .min_by(|&a, &b| dist2(&u, &units[a]).total_cmp(&dist2(&u, &units[b])));
            let Some(nearest) = nearest else { continue };
            if p.kite {
                let threat = &units[nearest];
                let d = dist2(&u, threat).sqrt();
                let hurt = u.health / u.health_max < RETREAT_HEALTH;
                let healthy_friend = units[na..].iter().any(|f| {
                    f.alive() && f.kind != UnitKind::Medivac && f.health / f.health_max > 0.6
                });
                let threat_reach = threat.stats().range + threat.stats().radius + s.radius + 0.5;
                let reloading = u.cooldown > LOOPS_PER_STEP as f32 && s.range >= 4.0;
                if (hurt && healthy_friend && d < threat_reach + 2.0)
                    || (reloading && d < threat_reach)
                {
                    let (dx, dy) = (u.x - threat.x, u.y - threat.y);
                    let (hx, hy) = (enemy_home.0 - u.x, enemy_home.1 - u.y);
                    // Away from the threat, biased toward home so units do not pin
                    // themselves against the map edge.
                    let n = dx.hypot(dy).max(1e-3);
                    let hn = hx.hypot(hy).max(1e-3);
                    let (mx, my) = (dx / n + 0.5 * hx / hn, dy / n + 0.5 * hy / hn);
                    let m = mx.hypot(my).max(1e-3);
                    units[i].order = Order::Move {
                        x: u.x + mx / m * KITE_DISTANCE,
                        y: u.y + my / m * KITE_DISTANCE,
                    };
                    continue;
                }
            }
            let target = self
                .priority
                .iter()
                .map(|&(a, _)| a)
                .find(|&a| {
                    let v = &units[a];
                    let reach = s.range + s.radius + v.stats().radius + FOCUS_SLACK;
                    can_target(&u, v) && dist2(&u, v) <= reach * reach
                })
                .unwrap_or(nearest);
            units[i].order = Order::Attack { target };
        }
    }
}

/// Whether enemy unit `j` (its index among the enemy units) takes the team's focus
/// target at this share: spread over the list (share 1/3: units 2, 5, 8, ...), so that on
/// a mixed map every kind has focusers, and fixed for the episode.
fn focuses(share: f32, j: usize) -> bool {
    if share >= 1.0 {
        return true;
    }
    let at = |k: usize| (k as f32 * share + 1e-4).floor();
    at(j + 1) > at(j)
}

fn can_target(u: &Unit, v: &Unit) -> bool {
    v.alive() && (!v.stats().air || u.kind.hits_air())
}

/// Enemy Medivacs heal the most hurt biological friend nearby, else follow the nearest
/// friend.
fn medivac_order(units: &[Unit], na: usize, i: usize) -> Order {
    let u = units[i];
    let mut best: Option<(usize, f32)> = None;
    let mut nearest: Option<(usize, f32)> = None;
    for (j, f) in units.iter().enumerate().skip(na) {
        if j == i || !f.alive() || f.team != Team::Enemy || !f.stats().attributes.biological {
            continue;
        }
        let d2 = dist2(&u, f);
        if nearest.is_none_or(|(_, nd)| d2 < nd) {
            nearest = Some((j, d2));
        }
        let frac = f.health / f.health_max;
        if frac < 1.0 && d2 <= 64.0 && best.is_none_or(|(_, bf)| frac < bf) {
            best = Some((j, frac));
        }
    }
    match (best, nearest) {
        (Some((j, _)), _) => Order::Heal { target: j },
        (None, Some((j, d2))) if d2 > 4.0 => Order::Move {
            x: units[j].x,
            y: units[j].y,
        },
        _ => Order::Idle,
    }
}
