//! The scripted opponent: one decision per agent step for every enemy unit.
//!
//! Levels 1-7 attack-move toward the agents' start and let the simulator acquire targets
//! (random or nearest, after the level's reaction delay, with attention lapses at the
//! low levels). v1's focus-fire levels give every unit explicit orders every step: one
//! focus target for everyone who can reach it (healers first, then the most dangerous
//! per remaining hit point), the nearest agent anywhere for the others (they chase), and
//! where the level kites, ranged units step back while reloading and hurt units fall
//! back. v2's upper levels mix the two: on each step a unit plays v1's focus fire with
//! probability `chase_focus`, else fires at the focus target if it is in reach with
//! probability `reach_focus`, else attack-moves as at 7. v5's easier levels break a
//! stalemate: once `hunt_after_unseen` steps have passed with no agent in sight, the
//! enemy attack-moves on the nearest agent instead of the agents' start (v11 counts steps
//! with no agent in scan range instead, v12 steps in which nothing landed; v13, the
//! default, counts as v5 and also marches after as many steps with nothing landed once a
//! fight began: `HuntCount`).

use super::difficulty::{HuntCount, LevelProfile, TargetRule};
use super::mechanics::Mechanics;
use super::units::UnitKind;
use super::world::{LOOPS_PER_STEP, Order, Team, Unit, dist2, weapon_reach};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// Reach slack for focus fire: a unit joins the focus if it can get in range within
/// about one step.
const FOCUS_SLACK: f32 = 0.0;
const RETREAT_HEALTH: f32 = 0.3;
const KITE_DISTANCE: f32 = 2.0;

#[derive(Clone)]
pub struct Opponent {
    priority: Vec<(usize, f32)>,
    /// Consecutive steps the level's `HuntCount` counted (no agent in sight, none in
    /// scan range, or nothing landed).
    unseen_steps: u32,
    /// Every unit's health plus shields at the last decision (the counts that watch
    /// shots land).
    last_hit_points: Vec<f32>,
    /// Consecutive steps in which nothing landed since something first did
    /// (`HuntCount::SightOrStoppedFight`); `None` before the first landing.
    quiet_steps: Option<u32>,
    /// Set once the level's `hunt_after_unseen` is reached; kept for the episode, so
    /// the march does not turn back at the first glimpse.
    hunting: bool,
}

impl Opponent {
    pub fn new(n_agents: usize) -> Opponent {
        Opponent {
            priority: Vec::with_capacity(n_agents),
            unseen_steps: 0,
            last_hit_points: Vec::new(),
            quiet_steps: None,
            hunting: false,
        }
    }

    /// Whether the enemy has started the march of levels 1-6 (kept to the episode's end).
    pub fn marching(&self) -> bool {
        self.hunting
    }

    /// Forget the last episode's stalemate count.
    pub fn reset(&mut self) {
        self.unseen_steps = 0;
        self.last_hit_points.clear();
        self.quiet_steps = None;
        self.hunting = false;
    }

    #[allow(clippy::too_many_arguments)]
    pub fn decide(
        &mut self,
        p: &LevelProfile,
        mechanics: &Mechanics,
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
            // v1's cheat levels: every unit takes the team's focus order, every step.
            self.rank(units, na);
            for i in na..units.len() {
                if let Some(order) = self.focus_order(p, units, na, i, enemy_home) {
                    units[i].order = order;
                }
            }
            return;
        }
        let mixed = p.reach_focus > 0.0 || p.chase_focus > 0.0;
        if mixed {
            self.rank(units, na);
        }
        for i in na..units.len() {
            if !units[i].alive() || units[i].kind == UnitKind::Medivac {
                continue;
            }
            // SMAC's attack-move, after the level's reaction delay, with its lapses.
            let u = &mut units[i];
            u.wait = u.wait.saturating_sub(1);
            u.order = if p.lapse > 0.0 && rng.random::<f64>() < p.lapse {
                Order::Idle
            } else {
                Order::AttackMove {
                    x: ally_home.0,
                    y: ally_home.1,
                }
            };
            if !mixed || u.wait > 0 {
                continue;
            }
            // On some steps, a unit plays as the focus-fire levels do.
            if p.chase_focus > 0.0 && rng.random::<f64>() < p.chase_focus {
                if let Some(order) = self.focus_order(p, units, na, i, enemy_home) {
                    units[i].order = order;
                }
            } else if p.reach_focus > 0.0
                && rng.random::<f64>() < p.reach_focus
                && let Some(target) = self.focus_in_reach(units, i)
            {
                units[i].order = Order::Attack { target };
            }
        }
        if let Some(after) = p.hunt_after_unseen {
            self.hunt_if_stalemate(after, p.hunt_counts, mechanics, units, na);
        }
    }

    /// After `after` steps of the stalemate `counts` names, every enemy attack-moves on
    /// its nearest living agent (engaging what it meets on the way), for the episode's
    /// rest.
    fn hunt_if_stalemate(
        &mut self,
        after: u32,
        counts: HuntCount,
        mechanics: &Mechanics,
        units: &mut [Unit],
        na: usize,
    ) {
        if !self.hunting {
            let in_play = match counts {
                HuntCount::NothingLanded => self.something_landed(units),
                HuntCount::NoAgentInSight
                | HuntCount::NoAgentInScanRange
                | HuntCount::SightOrStoppedFight => agent_in_reach(counts, mechanics, units, na),
            };
            self.unseen_steps = if in_play { 0 } else { self.unseen_steps + 1 };
            if counts == HuntCount::SightOrStoppedFight {
                self.quiet_steps = match (self.something_landed(units), self.quiet_steps) {
                    (true, _) => Some(0),
                    (false, quiet) => quiet.map(|q| q + 1),
                };
            }
            self.hunting = self.unseen_steps >= after || self.quiet_steps >= Some(after);
        }
        if !self.hunting {
            return;
        }
        for i in na..units.len() {
            if !units[i].alive() || units[i].kind == UnitKind::Medivac {
                continue;
            }
            let nearest = units[..na]
                .iter()
                .filter(|a| a.alive())
                .min_by(|a, b| dist2(a, &units[i]).total_cmp(&dist2(b, &units[i])));
            if let Some(a) = nearest {
                units[i].order = Order::AttackMove { x: a.x, y: a.y };
            }
        }
    }

    /// Whether any unit lost health or shields since the last decision (a step's shots
    /// land in its ticks, between two decisions).
    fn something_landed(&mut self, units: &[Unit]) -> bool {
        let now = units.iter().map(|u| u.health.max(0.0) + u.shield);
        let landed = self.last_hit_points.len() == units.len()
            && now
                .clone()
                .zip(&self.last_hit_points)
                .any(|(h, &before)| h < before);
        self.last_hit_points.clear();
        self.last_hit_points.extend(now);
        landed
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

    /// The first agent of the team's priority that unit `i` can fire at from where it is.
    fn focus_in_reach(&self, units: &[Unit], i: usize) -> Option<usize> {
        let u = &units[i];
        let s = u.stats();
        self.priority.iter().map(|&(a, _)| a).find(|&a| {
            let v = &units[a];
            let reach = weapon_reach(s, v.stats()) + FOCUS_SLACK;
            can_target(u, v) && dist2(u, v) <= reach * reach
        })
    }

    /// v1's focus fire for unit `i`: the priority target in reach, else the nearest agent
    /// anywhere (it chases); where the level kites, ranged units step back while
    /// reloading and hurt units fall back. None: nothing to fight (the order stays).
    fn focus_order(
        &self,
        p: &LevelProfile,
        units: &[Unit],
        na: usize,
        i: usize,
        enemy_home: (f32, f32),
    ) -> Option<Order> {
        let u = units[i];
        if !u.alive() || u.kind == UnitKind::Medivac {
            return None;
        }
        let s = u.stats();
        let nearest = self
            .priority
            .iter()
            .map(|&(a, _)| a)
            .filter(|&a| can_target(&u, &units[a]))
            .min_by(|&a, &b| dist2(&u, &units[a]).total_cmp(&dist2(&u, &units[b])))?;
        if p.kite {
            let threat = &units[nearest];
            let d = dist2(&u, threat).sqrt();
            let hurt = u.health / u.health_max < RETREAT_HEALTH;
            let healthy_friend = units[na..]
                .iter()
                .any(|f| f.alive() && f.kind != UnitKind::Medivac && f.health / f.health_max > 0.6);
            let threat_reach = threat.stats().range + threat.stats().radius + s.radius + 0.5;
            let reloading = u.cooldown > LOOPS_PER_STEP as f32 && s.range >= 4.0;
            if (hurt && healthy_friend && d < threat_reach + 2.0) || (reloading && d < threat_reach)
            {
                let (dx, dy) = (u.x - threat.x, u.y - threat.y);
                let (hx, hy) = (enemy_home.0 - u.x, enemy_home.1 - u.y);
                // Away from the threat, biased toward home so units do not pin
                // themselves against the map edge.
                let n = dx.hypot(dy).max(1e-3);
                let hn = hx.hypot(hy).max(1e-3);
                let (mx, my) = (dx / n + 0.5 * hx / hn, dy / n + 0.5 * hy / hn);
                let m = mx.hypot(my).max(1e-3);
                return Some(Order::Move {
                    x: u.x + mx / m * KITE_DISTANCE,
                    y: u.y + my / m * KITE_DISTANCE,
                });
            }
        }
        let target = self.focus_in_reach(units, i).unwrap_or(nearest);
        Some(Order::Attack { target })
    }
}

/// Whether a living agent is in a living enemy's sight (`NoAgentInSight` and v13's
/// sight count) or within an armed enemy's scan range of it (`NoAgentInScanRange`).
fn agent_in_reach(counts: HuntCount, mechanics: &Mechanics, units: &[Unit], na: usize) -> bool {
    let (agents, enemies) = units.split_at(na);
    enemies.iter().filter(|e| e.alive()).any(|e| {
        let s = e.stats();
        agents.iter().filter(|a| a.alive()).any(|a| {
            let reach = match counts {
                HuntCount::NoAgentInScanRange if e.kind == UnitKind::Medivac => return false,
                HuntCount::NoAgentInScanRange if !can_target(e, a) => return false,
                HuntCount::NoAgentInScanRange => mechanics.scan_range(s, a.stats()),
                HuntCount::NoAgentInSight
                | HuntCount::NothingLanded
                | HuntCount::SightOrStoppedFight => s.sight,
            };
            dist2(a, e) <= reach * reach
        })
    })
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::arena::difficulty::{Difficulty, HUNT_AFTER_UNSEEN, Ladder};
    use crate::arena::world::new_unit;
    use rand::SeedableRng;

    /// One decision of the enemy's, one agent, the agents' start at (10, 10) and the
    /// enemy's at (30, 30), on SC2's mechanics.
    fn decide(
        opponent: &mut Opponent,
        profile: &LevelProfile,
        units: &mut [Unit],
        rng: &mut ChaCha8Rng,
    ) {
        opponent.decide(
            profile,
            &Mechanics::SC2,
            units,
            1,
            (10.0, 10.0),
            (30.0, 30.0),
            rng,
        );
    }

    /// One marine per side, far out of each other's sight; the orders the enemy gets on
    /// each of `steps` steps, with the agent moved into sight on `glimpse`.
    fn enemy_orders(ladder: Ladder, level: i64, steps: u32, glimpse: Option<u32>) -> Vec<Order> {
        orders_with_agent_at(ladder, level, steps, |step| {
            if glimpse == Some(step) { 26.0 } else { 2.0 }
        })
    }

    /// The enemy marine's orders on each of `steps` steps (it stands at (30, 30)), the
    /// agent's marine standing at (`at(step)`, `at(step)`) on each.
    fn orders_with_agent_at(
        ladder: Ladder,
        level: i64,
        steps: u32,
        at: impl Fn(u32) -> f32,
    ) -> Vec<Order> {
        let profile = *Difficulty::new(level).unwrap().profile_on(ladder);
        let mut units = vec![
            new_unit(UnitKind::Marine, Team::Ally, 2.0, 2.0, 1.0),
            new_unit(UnitKind::Marine, Team::Enemy, 30.0, 30.0, 1.0),
        ];
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let mut opponent = Opponent::new(1);
        (0..steps)
            .map(|step| {
                (units[0].x, units[0].y) = (at(step), at(step));
                decide(&mut opponent, &profile, &mut units, &mut rng);
                units[1].order
            })
            .collect()
    }

    /// Where the agent stands on the diagonal to be `d` from the enemy.
    fn off_by(d: f32) -> f32 {
        30.0 - d / std::f32::consts::SQRT_2
    }

    #[test]
    fn easier_levels_of_v5_march_on_agents_kept_out_of_sight() {
        let to_start = Order::AttackMove { x: 10.0, y: 10.0 };
        let to_agent = Order::AttackMove { x: 2.0, y: 2.0 };
        let n = HUNT_AFTER_UNSEEN;
        let orders = enemy_orders(Ladder::V5, 3, n + 5, None);
        assert!(orders[..n as usize - 1].iter().all(|o| *o == to_start));
        assert!(orders[n as usize - 1..].iter().all(|o| *o == to_agent));
        // A glimpse restarts the count.
        let orders = enemy_orders(Ladder::V5, 3, 2 * n, Some(10));
        assert!(orders[..(10 + n) as usize].iter().all(|o| *o == to_start));
        assert_eq!(orders[(10 + n) as usize], to_agent);
        // Level 7, and every level of v4, keep SMAC's attack-move to the agents' start.
        for (ladder, level) in [(Ladder::V5, 7), (Ladder::V4, 3), (Ladder::V5, 8)] {
            let orders = enemy_orders(ladder, level, 3 * n, None);
            assert!(orders.iter().all(|o| *o == to_start), "{ladder} {level}");
        }
    }

    #[test]
    fn v11_marches_on_agents_in_sight_and_out_of_scan_range() {
        let scan = Mechanics::SC2.scan_range(UnitKind::Marine.stats(), UnitKind::Marine.stats());
        let sight = UnitKind::Marine.stats().sight;
        assert!((scan - 6.25).abs() < 1e-6 && sight == 9.0);
        let to_start = Order::AttackMove { x: 10.0, y: 10.0 };
        let n = HUNT_AFTER_UNSEEN as usize;
        // Standing off at 8: in sight, out of scan range (the 5m_vs_6m stalemate).
        let stand_off = |ladder| orders_with_agent_at(ladder, 1, 3 * n as u32, |_| off_by(8.0));
        let (v10, v11) = (stand_off(Ladder::V10), stand_off(Ladder::V11));
        assert!(v10.iter().all(|o| *o == to_start), "v10 never marches");
        assert!(v11[..n - 1].iter().all(|o| *o == to_start));
        assert!(
            v11[n - 1..]
                .iter()
                .all(|o| matches!(o, Order::AttackMove { x, .. } if (*x - 10.0).abs() > 1.0)),
            "v11 marches on the agent after {n} steps: {:?}",
            &v11[n - 1..]
        );
        // An agent within scan range on one step restarts the count, on v11 as on v10.
        let glimpse = orders_with_agent_at(Ladder::V11, 1, 2 * n as u32, |s| {
            if s == 10 { off_by(6.0) } else { off_by(8.0) }
        });
        assert!(glimpse[..10 + n].iter().all(|o| *o == to_start));
        assert_ne!(glimpse[10 + n], to_start);
        // Level 7 never marches, on v11 either.
        assert!(
            orders_with_agent_at(Ladder::V11, 7, 3 * n as u32, |_| off_by(8.0))
                .iter()
                .all(|o| *o == to_start)
        );
    }

    /// The enemy marine's orders over `steps` steps on `ladder`'s level 2, the agent's
    /// marine standing 5 from it (in its sight and scan range) and a shot landing on the
    /// agent on step `shot` if any; and the opponent after them.
    fn orders_with_a_shot(
        ladder: Ladder,
        steps: usize,
        shot: Option<usize>,
    ) -> (Vec<Order>, Opponent, Vec<Unit>) {
        let profile = *Difficulty::new(2).unwrap().profile_on(ladder);
        let at = off_by(5.0);
        let mut units = vec![
            new_unit(UnitKind::Marine, Team::Ally, at, at, 1.0),
            new_unit(UnitKind::Marine, Team::Enemy, 30.0, 30.0, 1.0),
        ];
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let mut opponent = Opponent::new(1);
        let orders = (0..steps)
            .map(|step| {
                if shot == Some(step) {
                    units[0].health -= 6.0;
                }
                decide(&mut opponent, &profile, &mut units, &mut rng);
                units[1].order
            })
            .collect();
        (orders, opponent, units)
    }

    #[test]
    fn v12_marches_once_nothing_has_landed_for_twenty_steps() {
        let n = HUNT_AFTER_UNSEEN as usize;
        let to_start = Order::AttackMove { x: 10.0, y: 10.0 };
        // A shot lands on step 10 only: the count restarts there.
        let shot = 10;
        let (orders, mut opponent, mut units) =
            orders_with_a_shot(Ladder::V12, shot + 2 * n, Some(shot));
        assert!(
            orders[..shot + n].iter().all(|o| *o == to_start),
            "{orders:?}"
        );
        let at = off_by(5.0);
        assert_eq!(orders[shot + n], Order::AttackMove { x: at, y: at });
        // v10 counts sight instead: an agent 5 away keeps it at zero, the march never comes.
        let (v10, ..) = orders_with_a_shot(Ladder::V10, shot + 2 * n, Some(shot));
        assert!(v10.iter().all(|o| *o == to_start));
        // After a reset the last episode's hit points are forgotten: no phantom shot.
        opponent.reset();
        units[0].health = 45.0;
        let profile = *Difficulty::new(2).unwrap().profile_on(Ladder::V12);
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        decide(&mut opponent, &profile, &mut units, &mut rng);
        assert_eq!(opponent.unseen_steps, 1);
    }

    #[test]
    fn v13_marches_on_a_fight_that_stopped_and_where_v10_does() {
        let n = HUNT_AFTER_UNSEEN as usize;
        let to_start = Order::AttackMove { x: 10.0, y: 10.0 };
        // Nothing ever landed: an approach, never counted, as long as it lasts.
        let (never, ..) = orders_with_a_shot(Ladder::V13, 3 * n, None);
        assert!(never.iter().all(|o| *o == to_start));
        // A shot landed on step 7 and nothing since: the march after 20 quiet steps.
        let (stopped, ..) = orders_with_a_shot(Ladder::V13, 3 * n, Some(7));
        assert!(
            stopped[..7 + n].iter().all(|o| *o == to_start),
            "{stopped:?}"
        );
        assert_ne!(stopped[7 + n], to_start);
        // v10's count runs beside it: an agent kept out of sight is marched on as on v10.
        let far = orders_with_agent_at(Ladder::V13, 2, 2 * n as u32, |_| 2.0);
        assert_eq!(
            far,
            orders_with_agent_at(Ladder::V10, 2, 2 * n as u32, |_| 2.0)
        );
        assert_ne!(far[n - 1], to_start);
    }
}
