//! Scripted policies for our agents: SMAC's heuristic (the calibration reference) and a
//! uniformly random policy. They act through the same action ids a learner uses.

use super::features::N_ACTIONS_NO_ATTACK;
use super::sim::Env;
use super::units::UnitKind;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// SMAC's `heuristic_ai` with `heuristic_rest`: each agent picks the nearest living
/// enemy (marauders skip Medivacs) and keeps it until it dies; a Medivac heals the
/// nearest damaged non-Medivac ally. When the target is not attackable yet, the agent
/// steps toward it along the axis of larger distance.
pub struct HeuristicPolicy {
    targets: Vec<Option<usize>>,
}

impl HeuristicPolicy {
    pub fn new(n_agents: usize) -> HeuristicPolicy {
        HeuristicPolicy {
            targets: vec![None; n_agents],
        }
    }

    pub fn reset(&mut self) {
        self.targets.iter_mut().for_each(|t| *t = None);
    }

    pub fn act(&mut self, env: &Env, actions: &mut [usize]) {
        let na = env.n_agents();
        let units = env.units();
        let heals = env.map().map_type.medivac_heals();
        for (a, action) in actions.iter_mut().enumerate() {
            let u = &units[a];
            let avail = env.agent_avail(a);
            if !u.alive() {
                *action = 0;
                continue;
            }
            let healer = heals && u.kind == UnitKind::Medivac;
            // Target index in action space (enemy id, or ally id for a healer).
            let valid = |t: usize| {
                if healer {
                    let v = &units[t];
                    v.alive() && v.health < v.health_max && v.kind != UnitKind::Medivac
                } else {
                    units[na + t].alive()
                }
            };
            if !self.targets[a].is_some_and(valid) {
                let candidates: Box<dyn Iterator<Item = usize>> = if healer {
                    Box::new((0..na).filter(|&t| valid(t)))
                } else {
                    Box::new((0..units.len() - na).filter(|&t| {
                        valid(t)
                            && !(u.kind == UnitKind::Marauder
                                && units[na + t].kind == UnitKind::Medivac)
                    }))
                };
                let off = if healer { 0 } else { na };
                self.targets[a] = candidates.min_by(|&x, &y| {
                    let (vx, vy) = (&units[off + x], &units[off + y]);
                    let dx = (vx.x - u.x).hypot(vx.y - u.y);
                    let dy = (vy.x - u.x).hypot(vy.y - u.y);
                    dx.total_cmp(&dy)
                });
            }
            *action = match self.targets[a] {
                None => 1,
                Some(t) if avail[N_ACTIONS_NO_ATTACK + t] == 1 => N_ACTIONS_NO_ATTACK + t,
                Some(t) => {
                    let v = if healer { &units[t] } else { &units[na + t] };
                    let (dx, dy) = (v.x - u.x, v.y - u.y);
                    let dir = if dx.abs() > dy.abs() {
                        if dx > 0.0 { 4 } else { 5 }
                    } else if dy > 0.0 {
                        2
                    } else {
                        3
                    };
                    if avail[dir] == 1 { dir } else { 1 }
                }
            };
        }
    }
}

/// Uniformly random over each agent's available actions.
pub fn random_actions(env: &Env, rng: &mut ChaCha8Rng, actions: &mut [usize]) {
    for (a, action) in actions.iter_mut().enumerate() {
        let avail = env.agent_avail(a);
        let n = avail.iter().filter(|&&v| v == 1).count();
        let mut k = rng.random_range(0..n);
        for (i, &v) in avail.iter().enumerate() {
            if v == 1 {
                if k == 0 {
                    *action = i;
                    break;
                }
                k -= 1;
            }
        }
    }
}
