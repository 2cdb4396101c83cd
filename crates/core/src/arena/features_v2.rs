//! SMACv2's featurisation as a pure function (oxwhirl/smacv2 `starcraft2.py`:
//! `get_obs_agent`, `get_state`, `get_avail_agent_actions` at its scenario configs).
//!
//! What SMACv2 adds to SMAC's: per-type sight and shoot ranges (`use_unit_ranges`, the
//! shoot range at least `min_attack_range`), the agent's own position (`obs_own_pos`),
//! teammates' unit types shown or zero-padded (`team_gen.observe`), `fully_observable`,
//! `action_mask`, sight and shooting in a turnable cone (`conic_fov`), enemies' health and
//! type denied per agent (`enemy_mask`), and a *spotting* state: an enemy is observed by
//! an agent only once some agent has spotted it (`enemy_tags`), after which every other
//! agent observes it with probability `prob_obs_enemy`, until the spotter or the enemy
//! dies. SMACv2's code
//! is followed where it surprises, and `docs/arena.md` says where: an agent for which an
//! enemy is unspotted loses its features of *every* enemy before it
//! (`enemy_feats = np.zeros(...)`, smacv2 issue #50), the agents are visited in a
//! shuffled order (`get_obs`), and a dead enemy within sight is spotted too.
//! `tests/data/smacv2_featurisation.json` holds SMACv2's own outputs for these.

use super::features::{
    FeatureLayout, Features, Geometry, N_ACTIONS_NO_ATTACK, UnitView, is_healer, max_shield,
    seen_unit, state,
};
use super::maps::{MapType, Race};
pub use super::smacv2_options::{Smacv2Obs, Smacv2Setting, refused_option};
use super::units::UnitKind;
use serde::{Deserialize, Serialize};

/// SMACv2's type ids: on the generated maps its own order per race (not the sampling
/// pool's), elsewhere SMAC's. (SMACv2's own `get_unit_type_id` lost SMAC's ally branch
/// on the classic maps: allies index past their features on 2s3z, and all read as type 2
/// on MMM; the arena keeps SMAC's ids there.)
pub fn type_id(map_type: MapType, kind: UnitKind, ally: bool) -> usize {
    use UnitKind::*;
    match map_type {
        MapType::Generated(Race::Terran) => match kind {
            Marine => 0,
            Marauder => 1,
            _ => 2,
        },
        MapType::Generated(Race::Protoss) => match kind {
            Stalker => 0,
            Zealot => 1,
            _ => 2,
        },
        MapType::Generated(Race::Zerg) => match kind {
            Zergling => 0,
            Hydralisk => 1,
            _ => 2,
        },
        other if ally => other.ally_type_id(kind),
        other => other.enemy_type_id(kind),
    }
}

/// The rank of a unit's id among SMACv2's nine RL unit types on the generated maps
/// (`_init_ally_unit_types`: alphabetical), by which `init_units` numbers the agents.
pub fn unit_id_rank(kind: UnitKind) -> usize {
    use UnitKind::*;
    match kind {
        Baneling => 0,
        Colossus => 1,
        Hydralisk => 2,
        Marauder => 3,
        Marine => 4,
        Medivac => 5,
        Stalker => 6,
        Zealot => 7,
        Zergling => 8,
        _ => 9,
    }
}

/// What SMACv2 keeps of each agent's view besides the units: who has spotted which enemy
/// (`enemy_tags`, `obs_enemies`), where each agent looks (`fov_directions`, with
/// `conic_fov`) and which enemies' health and type it is denied (`enemy_mask`). Part of an
/// episode's state: fresh at reset, moved on by deaths, FOV actions and featurisation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Spotting {
    pub n_agents: usize,
    /// The agent that spotted each enemy first.
    pub tags: Vec<Option<usize>>,
    /// Enemy-major: whether agent a observes enemy e, at `e * n_agents + a`.
    pub seen: Vec<bool>,
    /// Each agent's field-of-view direction (SMACv2 starts every agent looking east).
    pub fov: Vec<[f64; 2]>,
    /// Agent-major: whether agent a is denied enemy e's health and type, at
    /// `a * n_enemies + e`.
    pub hidden: Vec<bool>,
}

impl Spotting {
    pub fn new(n_enemies: usize, n_agents: usize) -> Spotting {
        Spotting {
            n_agents,
            tags: vec![None; n_enemies],
            seen: vec![false; n_enemies * n_agents],
            fov: vec![[1.0, 0.0]; n_agents],
            hidden: vec![false; n_agents * n_enemies],
        }
    }

    /// SMACv2's `canonical_fov_directions[i]` of `n` (its FOV action 6 + i).
    pub fn canonical_fov(i: usize, n: usize) -> [f64; 2] {
        let t = 2.0 * std::f64::consts::PI * (i as f64 / n as f64);
        [t.cos(), t.sin()]
    }

    fn is_hidden(&self, a: usize, e: usize) -> bool {
        let ne = self.tags.len();
        self.hidden[a * ne + e]
    }

    fn seen(&self, e: usize, a: usize) -> bool {
        self.seen[e * self.n_agents + a]
    }

    fn set(&mut self, e: usize, a: usize, v: bool) {
        self.seen[e * self.n_agents + a] = v;
    }

    /// SMACv2's `step` after the units moved: a dead spotter's enemies are unspotted
    /// (and it observes none), a dead enemy is unspotted.
    pub fn forget_the_dead(&mut self, allies: &[UnitView], enemies: &[UnitView]) {
        let na = self.n_agents;
        for (a, u) in allies.iter().enumerate() {
            if u.alive() {
                continue;
            }
            for e in 0..self.tags.len() {
                if self.tags[e] == Some(a) {
                    self.tags[e] = None;
                    self.seen[e * na..(e + 1) * na].fill(false);
                    for f in 0..self.tags.len() {
                        self.set(f, a, false);
                    }
                }
            }
        }
        for (e, v) in enemies.iter().enumerate() {
            if !v.alive() {
                self.tags[e] = None;
                self.seen[e * na..(e + 1) * na].fill(false);
            }
        }
    }
}

/// The distance of two units, as SMACv2's `math.hypot`.
fn dist(u: &UnitView, v: &UnitView) -> f32 {
    (v.x - u.x).hypot(v.y - u.y)
}

/// SMACv2's `EPS`, with which `is_position_in_cone` keeps its divisions finite.
const EPS: f64 = 1e-7;

/// SMACv2's `is_position_in_cone`: within `range` of `u` and within half the cone's
/// angle of the direction `fov`, with SMACv2's arithmetic: angles by `arctan`, not by
/// `atan2`, and the direction's x taken with the sign of the offset's, so the cone also
/// opens behind the agent (a bow tie), as SMACv2's does.
fn in_cone(u: &UnitView, v: &UnitView, fov: [f64; 2], range: f32, angle: f64) -> bool {
    let (ux, uy, vx, vy) = (u.x as f64, u.y as f64, v.x as f64, v.y as f64);
    if (vx - ux).hypot(vy - uy) > range as f64 {
        return false;
    }
    let dx = vx - ux;
    let dx = if dx > 0.0 { dx.max(EPS) } else { dx.min(-EPS) };
    let object = ((vy - uy) / dx).atan();
    let x = if dx > 0.0 {
        fov[0].max(EPS)
    } else {
        fov[0].min(-EPS)
    };
    let facing = (fov[1] / x).atan();
    (object - facing).abs() < angle / 2.0
}

/// Whether `u` sees (`range` = its sight, `strict`) or may shoot (its shoot range) `v`:
/// within the range, and with `conic_fov` within its cone.
fn reaches(
    v2: &Smacv2Obs,
    u: &UnitView,
    v: &UnitView,
    fov: [f64; 2],
    range: f32,
    strict: bool,
) -> bool {
    if v2.conic_fov {
        let angle = 2.0 * std::f64::consts::PI / v2.num_fov_actions as f64;
        in_cone(u, v, fov, range, angle)
    } else if strict {
        dist(u, v) < range
    } else {
        dist(u, v) <= range
    }
}

/// Every agent's available actions into `avail`. `masked = false` drops the range check
/// (SMACv2's `action_mask = False`); the enemy features always read the checked ones.
#[allow(clippy::too_many_arguments)]
fn avail_actions(
    layout: &FeatureLayout,
    v2: &Smacv2Obs,
    geom: &Geometry,
    allies: &[UnitView],
    enemies: &[UnitView],
    fov: &[[f64; 2]],
    masked: bool,
    avail: &mut [u8],
) {
    let nact = layout.n_actions;
    for (a, u) in allies.iter().enumerate() {
        let av = &mut avail[a * nact..(a + 1) * nact];
        if !super::features::no_op_or_moves(geom, u, av) {
            continue;
        }
        av[N_ACTIONS_NO_ATTACK..layout.n_actions_no_attack].fill(1);
        let shoot = v2.shoot_range(u.kind);
        let healer = is_healer(layout, u.kind);
        let targets: &[UnitView] = if healer { allies } else { enemies };
        for (t, v) in targets.iter().enumerate() {
            if healer && v.kind == UnitKind::Medivac {
                continue;
            }
            if v.alive() && (!masked || reaches(v2, u, v, fov[a], shoot, false)) {
                av[layout.n_actions_no_attack + t] = 1;
            }
        }
    }
}

/// SMACv2's observations (agents visited in `order`, moving `spotting` on as SMACv2
/// does; `draw` gives SMACv2's `np.random.rand()` for each other agent when an enemy is
/// spotted), state and available actions into `out`.
#[allow(clippy::too_many_arguments)]
pub fn featurise(
    layout: &FeatureLayout,
    v2: &Smacv2Obs,
    geom: &Geometry,
    allies: &[UnitView],
    enemies: &[UnitView],
    last_actions: &[usize],
    episode_step: u32,
    spotting: &mut Spotting,
    order: &[usize],
    draw: &mut dyn FnMut() -> f32,
    out: &mut Features,
) {
    let (na, ne, nact) = (layout.n_agents, layout.n_enemies, layout.n_actions);
    // The enemy features read the range-checked actions, whatever `action_mask` says.
    let mut true_avail = vec![0u8; na * nact];
    let fov = spotting.fov.clone();
    avail_actions(
        layout,
        v2,
        geom,
        allies,
        enemies,
        &fov,
        true,
        &mut true_avail,
    );
    if v2.action_mask {
        out.avail.copy_from_slice(&true_avail);
    } else {
        avail_actions(
            layout,
            v2,
            geom,
            allies,
            enemies,
            &fov,
            false,
            &mut out.avail,
        );
    }
    let utb = layout.unit_type_bits;
    let size = layout.obs_size;
    for &a in order {
        let u = &allies[a];
        let obs = &mut out.obs[a * size..(a + 1) * size];
        obs.fill(0.0);
        if !u.alive() {
            continue;
        }
        let av = &true_avail[a * nact..(a + 1) * nact];
        let sight = v2.sight_range(u.kind);
        for (o, &moves) in obs[..4]
            .iter_mut()
            .zip(&out.avail[a * nact + 2..a * nact + 6])
        {
            *o = f32::from(moves);
        }
        let base = layout.move_feats;
        let block = ne * layout.enemy_feats;
        for (e, v) in enemies.iter().enumerate() {
            let mut visible = reaches(v2, u, v, fov[a], sight, true);
            if visible && spotting.tags[e].is_none() {
                spotting.set(e, a, true);
                spotting.tags[e] = Some(a);
                for b in (0..na).filter(|&b| b != a) {
                    if draw() < v2.prob_obs_enemy {
                        spotting.set(e, b, true);
                    }
                }
            }
            if !spotting.seen(e, a) {
                visible = false;
            }
            if (visible || v2.fully_observable) && v.alive() {
                let start = base + e * layout.enemy_feats;
                let f = &mut obs[start..start + layout.enemy_feats];
                let first = f32::from(av[layout.n_actions_no_attack + e]);
                if spotting.is_hidden(a, e) {
                    // enemy_mask: where it is, not what it is or how it stands.
                    f[0] = first;
                    f[1] = dist(u, v) / sight;
                    f[2] = (v.x - u.x) / sight;
                    f[3] = (v.y - u.y) / sight;
                } else {
                    let t = (utb > 0).then(|| type_id(layout.map_type, v.kind, false));
                    let shield = layout.shield_bits_enemy == 1;
                    seen_unit(f, first, dist(u, v), sight, u, v, shield, t);
                }
            }
            if !spotting.seen(e, a) {
                // SMACv2 zeroes the whole enemy block here, not enemy e's row.
                obs[base..base + block].fill(0.0);
            }
        }
        let base = base + block;
        for (slot, (t, v)) in allies
            .iter()
            .enumerate()
            .filter(|(t, _)| *t != a)
            .enumerate()
        {
            if (reaches(v2, u, v, fov[a], sight, true) || v2.fully_observable) && v.alive() {
                let start = base + slot * layout.ally_feats;
                let f = &mut obs[start..start + layout.ally_feats];
                let shown =
                    (utb > 0 && v2.observe_types).then(|| type_id(layout.map_type, v.kind, true));
                let shield = layout.shield_bits_ally == 1;
                seen_unit(f, 1.0, dist(u, v), sight, u, v, shield, shown);
                if layout.flags.obs_last_action {
                    f[5 + layout.shield_bits_ally + utb + last_actions[t]] = 1.0;
                }
            }
        }
        let base = base + (na - 1) * layout.ally_feats;
        let own = &mut obs[base..base + layout.own_feats];
        own_features(layout, v2, geom, u, fov[a], episode_step, own);
    }
    // SMAC's state with SMACv2's type ids and, with its cones, the agents' directions.
    state(
        layout,
        geom,
        (allies, enemies),
        last_actions,
        episode_step,
        |kind, ally| type_id(layout.map_type, kind, ally),
        v2.conic_fov.then_some(fov.as_slice()),
        &mut out.state,
    );
}

/// An agent's own features, SMACv2's order: health, shield, own position, field-of-view
/// direction, one-hot type (always its own, whatever `observe_types`), episode progress.
fn own_features(
    layout: &FeatureLayout,
    v2: &Smacv2Obs,
    geom: &Geometry,
    u: &UnitView,
    fov: [f64; 2],
    episode_step: u32,
    own: &mut [f32],
) {
    own[0] = u.health / u.health_max;
    let mut ind = 1;
    if layout.shield_bits_ally == 1 {
        own[ind] = u.shield / max_shield(u.kind);
        ind += 1;
    }
    if v2.obs_own_pos {
        own[ind] = u.x / geom.map_x;
        own[ind + 1] = u.y / geom.map_y;
        ind += 2;
    }
    if v2.conic_fov {
        own[ind] = fov[0] as f32;
        own[ind + 1] = fov[1] as f32;
        ind += 2;
    }
    if layout.unit_type_bits > 0 {
        own[ind + type_id(layout.map_type, u.kind, true)] = 1.0;
        ind += layout.unit_type_bits;
    }
    if layout.flags.obs_timestep_number {
        own[ind] = episode_step as f32 / layout.episode_limit as f32;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::arena::features::FeatureFlags;
    use crate::arena::maps::map_by_name;

    fn unit(kind: UnitKind, x: f32, y: f32) -> UnitView {
        let s = kind.stats();
        UnitView {
            kind,
            x,
            y,
            health: s.health,
            health_max: s.health,
            shield: s.shield,
            cooldown: 0.0,
            energy: 0.0,
        }
    }

    #[test]
    fn an_unspotted_enemy_wipes_every_enemy_before_it_as_smacv2_does() {
        let map = map_by_name("terran_5_vs_5").unwrap();
        let v2 = Smacv2Obs::default();
        let layout = FeatureLayout::smacv2(&map, FeatureFlags::default(), v2);
        assert_eq!(
            (layout.obs_size, layout.state_size),
            (82, 120),
            "SMACv2's shapes"
        );
        let geom = Geometry::new(32.0, 32.0, &[]);
        let m = UnitKind::Marine;
        let allies: Vec<UnitView> = (0..5).map(|i| unit(m, 10.0, 10.0 + i as f32)).collect();
        // Enemy 0 stands beside the agents; enemy 4 is far from everyone.
        let mut enemies: Vec<UnitView> = (0..4).map(|i| unit(m, 14.0, 10.0 + i as f32)).collect();
        enemies.push(unit(m, 30.0, 30.0));
        let mut out = Features::new(&layout);
        let mut spotting = Spotting::new(5, 5);
        let order: Vec<usize> = (0..5).collect();
        let mut draw = || 0.5;
        featurise(
            &layout,
            &v2,
            &geom,
            &allies,
            &enemies,
            &[1; 5],
            0,
            &mut spotting,
            &order,
            &mut draw,
            &mut out,
        );
        // Every agent spotted enemies 0-3 and none enemy 4, so all lost enemies 0-3.
        assert_eq!(spotting.tags[..4], [Some(0); 4]);
        assert_eq!(spotting.tags[4], None);
        let enemy_block = 4..4 + 5 * layout.enemy_feats;
        for a in 0..5 {
            assert!(
                out.agent_obs(&layout, a)[enemy_block.clone()]
                    .iter()
                    .all(|&v| v == 0.0)
            );
        }
        // With enemy 4 spotted (here: standing in sight), enemy 0 shows again.
        enemies[4] = unit(m, 13.0, 12.0);
        featurise(
            &layout,
            &v2,
            &geom,
            &allies,
            &enemies,
            &[1; 5],
            1,
            &mut spotting,
            &order,
            &mut draw,
            &mut out,
        );
        let o = out.agent_obs(&layout, 0);
        assert_eq!(
            o[4], 1.0,
            "enemy 0 attackable at distance 4 < marine range 5"
        );
        assert!(
            (o[5] - 4.0 / 9.0).abs() < 1e-6,
            "distance over the marine's sight 9"
        );
        // Own position and own type after health: x/32, y/32, marine bit.
        let own = &o[layout.obs_size - layout.own_feats..];
        assert_eq!(own, &[1.0, 10.0 / 32.0, 10.0 / 32.0, 1.0, 0.0, 0.0]);
        // The spotter dies: its enemies are unspotted, and it observes none.
        let mut dead = allies.clone();
        dead[0].health = 0.0;
        spotting.forget_the_dead(&dead, &enemies);
        assert!(spotting.tags.iter().all(|t| t.is_none()));
    }

    #[test]
    fn ranges_follow_the_unit_type_and_the_attack_floor() {
        let v2 = Smacv2Obs::default();
        assert_eq!(v2.sight_range(UnitKind::Medivac), 11.0);
        assert_eq!(
            v2.shoot_range(UnitKind::Zealot),
            2.0,
            "0.1, at least min_attack_range"
        );
        assert_eq!(v2.shoot_range(UnitKind::Colossus), 7.0);
        let smac = Smacv2Obs {
            use_unit_ranges: false,
            ..v2
        };
        assert_eq!(
            (
                smac.sight_range(UnitKind::Zergling),
                smac.shoot_range(UnitKind::Zergling)
            ),
            (9.0, 6.0)
        );
        assert!(
            Smacv2Obs {
                prob_obs_enemy: 1.5,
                ..v2
            }
            .check()
            .unwrap_err()
            .contains("prob_obs_enemy")
        );
    }

    #[test]
    fn the_setting_reads_a_switch_or_a_table() {
        #[derive(Debug, Deserialize)]
        struct C {
            smacv2: Smacv2Setting,
        }
        let on: C = serde_json::from_str(r#"{"smacv2": true}"#).unwrap();
        assert_eq!(on.smacv2, Smacv2Setting::On(Smacv2Obs::default()));
        let off: C = serde_json::from_str(r#"{"smacv2": false}"#).unwrap();
        assert_eq!(off.smacv2, Smacv2Setting::Off);
        let t: C =
            serde_json::from_str(r#"{"smacv2": {"prob_obs_enemy": 0.0, "action_mask": false}}"#)
                .unwrap();
        let Smacv2Setting::On(o) = t.smacv2 else {
            panic!("a table turns SMACv2 on")
        };
        assert_eq!(
            (o.prob_obs_enemy, o.action_mask, o.obs_own_pos),
            (0.0, false, true)
        );
        let err = serde_json::from_str::<C>(r#"{"smacv2": {"attack": true}}"#).unwrap_err();
        assert!(err.to_string().contains("SMACv2's options"), "{err}");
    }
}
