//! SMAC's featurisation as a pure function.
//!
//! `featurise` maps (layout, geometry, units in id order, last actions, episode step) to
//! observations, state and available actions, exactly as SMAC's `get_obs_agent`,
//! `get_state` and `get_avail_agent_actions` do at their default flags. Nothing is read
//! from the simulator, so any configuration (a recorded one, a conformance vector) can be
//! featurised. SMAC's quirks are reproduced on purpose; `docs/arena.md` lists them.

use super::maps::{MapSpec, MapType, Obstacle, ObstacleKind, Race};
pub use super::smacv2_options::Smacv2Obs;
use super::units::UnitKind;
use serde::Serialize;

/// SMAC's fixed ranges: every unit sees 9 and may be ordered to attack within 6.
pub const SIGHT_RANGE: f32 = 9.0;
pub const SHOOT_RANGE: f32 = 6.0;
/// Move orders target a point 2 units away; availability checks 1 unit away.
pub const MOVE_AMOUNT: f32 = 2.0;
pub const N_ACTIONS_NO_ATTACK: usize = 6;

/// What featurisation needs to know about a unit. Health 0 means dead.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct UnitView {
    pub kind: UnitKind,
    pub x: f32,
    pub y: f32,
    pub health: f32,
    pub health_max: f32,
    pub shield: f32,
    /// Weapon cooldown in game loops.
    pub cooldown: f32,
    pub energy: f32,
}

impl UnitView {
    pub fn alive(&self) -> bool {
        self.health > 0.0
    }
}

/// SMAC's `unit_max_shield`.
pub fn max_shield(kind: UnitKind) -> f32 {
    match kind {
        UnitKind::Stalker => 80.0,
        UnitKind::Zealot => 50.0,
        UnitKind::Colossus => 150.0,
        _ => 1.0,
    }
}

/// The pathing grid: one flag per integer cell, as SC2's `pathing_grid`.
#[derive(Debug, Clone, PartialEq)]
pub struct Geometry {
    pub map_x: f32,
    pub map_y: f32,
    pub playable_w: f32,
    pub playable_h: f32,
    width: usize,
    height: usize,
    /// Ground pathable for ordinary units (walls and cliffs block).
    pathable: Vec<bool>,
    /// Pathable for cliff walkers (only walls block).
    walkable_cliff: Vec<bool>,
}

impl Geometry {
    pub fn new(map_x: f32, map_y: f32, obstacles: &[Obstacle]) -> Geometry {
        let (w, h) = (map_x.ceil() as usize, map_y.ceil() as usize);
        let mut pathable = vec![true; w * h];
        let mut walkable_cliff = vec![true; w * h];
        for cx in 0..w {
            for cy in 0..h {
                let (px, py) = (cx as f32 + 0.5, cy as f32 + 0.5);
                for o in obstacles.iter().filter(|o| o.contains(px, py)) {
                    pathable[cx * h + cy] = false;
                    if o.kind == ObstacleKind::Wall {
                        walkable_cliff[cx * h + cy] = false;
                    }
                }
            }
        }
        Geometry {
            map_x,
            map_y,
            playable_w: map_x,
            playable_h: map_y,
            width: w,
            height: h,
            pathable,
            walkable_cliff,
        }
    }

    pub fn for_map(map: &MapSpec) -> Geometry {
        Geometry::new(map.map_x, map.map_y, &map.terrain)
    }

    /// SMAC's `check_bounds` + `pathing_grid[int(x), int(y)]`. `int()` truncates toward
    /// zero, so points in (-1, 0) count as cell 0, as in SMAC.
    pub fn pathable(&self, x: f32, y: f32) -> bool {
        self.cell(x, y).is_some_and(|i| self.pathable[i])
    }

    /// Whether a unit may stand at (x, y): bounds and terrain for its movement class.
    pub fn passable(&self, x: f32, y: f32, cliff_walker: bool, air: bool) -> bool {
        if !(x >= 0.0 && y >= 0.0 && x <= self.map_x && y <= self.map_y) {
            return false;
        }
        if air {
            return true;
        }
        let cx = (x as usize).min(self.width - 1);
        let cy = (y as usize).min(self.height - 1);
        let i = cx * self.height + cy;
        if cliff_walker {
            self.walkable_cliff[i]
        } else {
            self.pathable[i]
        }
    }

    fn cell(&self, x: f32, y: f32) -> Option<usize> {
        let (cx, cy) = (x.trunc(), y.trunc());
        if cx < 0.0 || cy < 0.0 || cx >= self.map_x || cy >= self.map_y {
            return None;
        }
        let (cx, cy) = (cx as usize, cy as usize);
        (cx < self.width && cy < self.height).then(|| cx * self.height + cy)
    }
}

/// SMAC's optional observation and state flags (defaults are SMAC's).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, serde::Deserialize)]
#[serde(default)]
pub struct FeatureFlags {
    pub obs_last_action: bool,
    pub obs_timestep_number: bool,
    pub state_last_action: bool,
    pub state_timestep_number: bool,
}

impl Default for FeatureFlags {
    fn default() -> Self {
        FeatureFlags {
            obs_last_action: false,
            obs_timestep_number: false,
            state_last_action: true,
            state_timestep_number: false,
        }
    }
}

/// Sizes and offsets of SMAC's feature blocks for one map.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FeatureLayout {
    pub n_agents: usize,
    pub n_enemies: usize,
    pub n_actions: usize,
    /// The first attack action: 6, after SMACv2's field-of-view actions where they exist.
    pub n_actions_no_attack: usize,
    pub map_type: MapType,
    pub unit_type_bits: usize,
    pub shield_bits_ally: usize,
    pub shield_bits_enemy: usize,
    pub episode_limit: u32,
    pub flags: FeatureFlags,
    pub move_feats: usize,
    pub enemy_feats: usize,
    pub ally_feats: usize,
    pub own_feats: usize,
    pub obs_size: usize,
    pub state_ally_feats: usize,
    pub state_enemy_feats: usize,
    pub state_size: usize,
    /// SMACv2's featurisation (`features_v2`) instead of SMAC's.
    pub smacv2: Option<Smacv2Obs>,
}

impl FeatureLayout {
    /// SMACv2's layout: SMAC's, with the agent's own position and field-of-view direction
    /// in its own features, the direction in the state's ally rows, and the FOV actions
    /// between the moves and the attacks.
    pub fn smacv2(map: &MapSpec, flags: FeatureFlags, v2: Smacv2Obs) -> FeatureLayout {
        let mut l = FeatureLayout::new(map, flags);
        let fov = v2.fov_actions();
        let cone = if v2.conic_fov { 2 } else { 0 };
        l.n_actions += fov;
        l.n_actions_no_attack += fov;
        if flags.obs_last_action {
            l.ally_feats += fov;
        }
        l.own_feats += cone + if v2.obs_own_pos { 2 } else { 0 };
        l.state_ally_feats += cone;
        l.obs_size = l.move_feats
            + l.n_enemies * l.enemy_feats
            + (l.n_agents - 1) * l.ally_feats
            + l.own_feats;
        l.state_size = l.n_agents * l.state_ally_feats
            + l.n_enemies * l.state_enemy_feats
            + if flags.state_last_action {
                l.n_agents * l.n_actions
            } else {
                0
            }
            + usize::from(flags.state_timestep_number);
        l.smacv2 = Some(v2);
        l
    }

    pub fn new(map: &MapSpec, flags: FeatureFlags) -> FeatureLayout {
        let (n_agents, n_enemies, n_actions) = (map.n_agents(), map.n_enemies(), map.n_actions());
        let utb = map.unit_type_bits;
        let sa = usize::from(map.ally_race == Race::Protoss);
        let se = usize::from(map.enemy_race == Race::Protoss);
        let move_feats = 4;
        let enemy_feats = 4 + utb + 1 + se;
        let ally_feats = 4 + utb + 1 + sa + if flags.obs_last_action { n_actions } else { 0 };
        let own_feats = utb + 1 + sa + usize::from(flags.obs_timestep_number);
        let obs_size =
            move_feats + n_enemies * enemy_feats + (n_agents - 1) * ally_feats + own_feats;
        let state_ally_feats = 4 + sa + utb;
        let state_enemy_feats = 3 + se + utb;
        let state_size = n_agents * state_ally_feats
            + n_enemies * state_enemy_feats
            + if flags.state_last_action {
                n_agents * n_actions
            } else {
                0
            }
            + usize::from(flags.state_timestep_number);
        FeatureLayout {
            n_agents,
            n_enemies,
            n_actions,
            n_actions_no_attack: N_ACTIONS_NO_ATTACK,
            map_type: map.map_type,
            unit_type_bits: utb,
            shield_bits_ally: sa,
            shield_bits_enemy: se,
            episode_limit: map.episode_limit,
            flags,
            move_feats,
            enemy_feats,
            ally_feats,
            own_feats,
            obs_size,
            state_ally_feats,
            state_enemy_feats,
            state_size,
            smacv2: None,
        }
    }

    /// A human reading of obs index `i`: (block, entity index, feature name).
    pub fn describe_obs(&self, i: usize) -> String {
        let enemy_end = self.move_feats + self.n_enemies * self.enemy_feats;
        let ally_end = enemy_end + (self.n_agents - 1) * self.ally_feats;
        if i < self.move_feats {
            return format!("move[{}]", ["north", "south", "east", "west"][i]);
        }
        if i < enemy_end {
            let j = i - self.move_feats;
            let f = j % self.enemy_feats;
            return format!(
                "enemy {} {}",
                j / self.enemy_feats,
                self.unit_feat_name(f, false)
            );
        }
        if i < ally_end {
            let j = i - enemy_end;
            let f = j % self.ally_feats;
            return format!(
                "ally slot {} {}",
                j / self.ally_feats,
                self.unit_feat_name(f, true)
            );
        }
        format!("own[{}]", i - ally_end)
    }

    fn unit_feat_name(&self, f: usize, ally: bool) -> String {
        let shield = if ally {
            self.shield_bits_ally
        } else {
            self.shield_bits_enemy
        };
        match f {
            0 => if ally { "visible" } else { "attackable" }.into(),
            1 => "distance".into(),
            2 => "dx".into(),
            3 => "dy".into(),
            4 => "health".into(),
            5 if shield == 1 => "shield".into(),
            f if f < 5 + shield + self.unit_type_bits => format!("type[{}]", f - 5 - shield),
            f => format!("last_action[{}]", f - 5 - shield - self.unit_type_bits),
        }
    }

    /// A human reading of state index `i`.
    pub fn describe_state(&self, i: usize) -> String {
        let allies_end = self.n_agents * self.state_ally_feats;
        let enemies_end = allies_end + self.n_enemies * self.state_enemy_feats;
        if i < allies_end {
            let names = ["health", "cooldown/energy", "x", "y"];
            let (a, f) = (i / self.state_ally_feats, i % self.state_ally_feats);
            let name = names.get(f).map(|s| s.to_string()).unwrap_or_else(|| {
                if f == 4 && self.shield_bits_ally == 1 {
                    "shield".into()
                } else {
                    "type".into()
                }
            });
            return format!("ally {a} {name}");
        }
        if i < enemies_end {
            let names = ["health", "x", "y"];
            let j = i - allies_end;
            let (e, f) = (j / self.state_enemy_feats, j % self.state_enemy_feats);
            let name = names.get(f).map(|s| s.to_string()).unwrap_or_else(|| {
                if f == 3 && self.shield_bits_enemy == 1 {
                    "shield".into()
                } else {
                    "type".into()
                }
            });
            return format!("enemy {e} {name}");
        }
        let j = i - enemies_end;
        if self.flags.state_last_action && j < self.n_agents * self.n_actions {
            return format!(
                "last_action agent {} action {}",
                j / self.n_actions,
                j % self.n_actions
            );
        }
        "timestep".into()
    }
}

/// Flat feature buffers, reused across steps.
#[derive(Debug, Clone, PartialEq)]
pub struct Features {
    /// n_agents x obs_size.
    pub obs: Vec<f32>,
    pub state: Vec<f32>,
    /// n_agents x n_actions, 0/1.
    pub avail: Vec<u8>,
    /// Scratch: centre distances agent x (allies then enemies).
    dist: Vec<f32>,
}

impl Features {
    pub fn new(layout: &FeatureLayout) -> Features {
        Features {
            obs: vec![0.0; layout.n_agents * layout.obs_size],
            state: vec![0.0; layout.state_size],
            avail: vec![0; layout.n_agents * layout.n_actions],
            dist: vec![0.0; layout.n_agents * (layout.n_agents + layout.n_enemies)],
        }
    }

    pub fn agent_obs(&self, layout: &FeatureLayout, agent: usize) -> &[f32] {
        &self.obs[agent * layout.obs_size..(agent + 1) * layout.obs_size]
    }

    pub fn agent_avail(&self, layout: &FeatureLayout, agent: usize) -> &[u8] {
        &self.avail[agent * layout.n_actions..(agent + 1) * layout.n_actions]
    }
}

/// Whether a unit's "attack" actions heal allies (a Medivac on a map whose Medivacs heal).
pub(crate) fn is_healer(layout: &FeatureLayout, kind: UnitKind) -> bool {
    kind == UnitKind::Medivac && layout.map_type.medivac_heals()
}

/// Compute observations, state and available actions into `out`.
///
/// `allies` and `enemies` are in id order; `last_actions` has one action id per agent.
pub fn featurise(
    layout: &FeatureLayout,
    geom: &Geometry,
    allies: &[UnitView],
    enemies: &[UnitView],
    last_actions: &[usize],
    episode_step: u32,
    out: &mut Features,
) {
    debug_assert_eq!(allies.len(), layout.n_agents);
    debug_assert_eq!(enemies.len(), layout.n_enemies);
    let (na, ne) = (layout.n_agents, layout.n_enemies);
    let stride = na + ne;
    // Distances from each agent to every unit, shared by avail and obs.
    for (a, u) in allies.iter().enumerate() {
        let row = &mut out.dist[a * stride..(a + 1) * stride];
        for (d, v) in row.iter_mut().zip(allies.iter().chain(enemies)) {
            *d = ((v.x - u.x).powi(2) + (v.y - u.y).powi(2)).sqrt();
        }
    }
    avail_actions(layout, geom, allies, enemies, out);
    observations(layout, allies, enemies, episode_step, out);
    write_obs_last_actions(layout, allies, last_actions, out);
    let mt = layout.map_type;
    let smac_type = |kind, ally| {
        if ally {
            mt.ally_type_id(kind)
        } else {
            mt.enemy_type_id(kind)
        }
    };
    state(
        layout,
        geom,
        (allies, enemies),
        last_actions,
        episode_step,
        smac_type,
        None,
        &mut out.state,
    );
}

/// An agent's first actions, SMAC's and SMACv2's alike: a dead agent has only the no-op
/// (false: nothing more to add); a living one stop, and each move whose cell one unit
/// away is pathable. Every other action is cleared.
pub(crate) fn no_op_or_moves(geom: &Geometry, u: &UnitView, av: &mut [u8]) -> bool {
    av.fill(0);
    if !u.alive() {
        av[0] = 1;
        return false;
    }
    let half = MOVE_AMOUNT / 2.0;
    av[1] = 1;
    av[2] = u8::from(geom.pathable(u.x, u.y + half));
    av[3] = u8::from(geom.pathable(u.x, u.y - half));
    av[4] = u8::from(geom.pathable(u.x + half, u.y));
    av[5] = u8::from(geom.pathable(u.x - half, u.y));
    true
}

fn avail_actions(
    layout: &FeatureLayout,
    geom: &Geometry,
    allies: &[UnitView],
    enemies: &[UnitView],
    out: &mut Features,
) {
    let (na, nact) = (layout.n_agents, layout.n_actions);
    let stride = na + layout.n_enemies;
    for (a, u) in allies.iter().enumerate() {
        let av = &mut out.avail[a * nact..(a + 1) * nact];
        if !no_op_or_moves(geom, u, av) {
            continue;
        }
        let dist = &out.dist[a * stride..(a + 1) * stride];
        if is_healer(layout, u.kind) {
            // Medivacs heal allies (not themselves or other Medivacs) with the same ids.
            for (t, v) in allies.iter().enumerate() {
                if v.kind != UnitKind::Medivac && v.alive() && dist[t] <= SHOOT_RANGE {
                    av[N_ACTIONS_NO_ATTACK + t] = 1;
                }
            }
        } else {
            for (e, v) in enemies.iter().enumerate() {
                if v.alive() && dist[na + e] <= SHOOT_RANGE {
                    av[N_ACTIONS_NO_ATTACK + e] = 1;
                }
            }
        }
    }
}

/// One visible unit `v` in `u`'s observation, SMAC's (and SMACv2's) order for enemies and
/// allies alike: `first` (attackable / visible), distance `d` and relative x and y over
/// the sight range, health, then the shield and a one-hot unit type where the map has them.
#[allow(clippy::too_many_arguments)]
pub(crate) fn seen_unit(
    f: &mut [f32],
    first: f32,
    d: f32,
    sight: f32,
    u: &UnitView,
    v: &UnitView,
    shield: bool,
    type_id: Option<usize>,
) {
    f[0] = first;
    f[1] = d / sight;
    f[2] = (v.x - u.x) / sight;
    f[3] = (v.y - u.y) / sight;
    f[4] = v.health / v.health_max;
    let mut ind = 5;
    if shield {
        f[ind] = v.shield / max_shield(v.kind);
        ind += 1;
    }
    if let Some(t) = type_id {
        f[ind + t] = 1.0;
    }
}

fn observations(
    layout: &FeatureLayout,
    allies: &[UnitView],
    enemies: &[UnitView],
    episode_step: u32,
    out: &mut Features,
) {
    let (na, nact, size) = (layout.n_agents, layout.n_actions, layout.obs_size);
    let stride = na + layout.n_enemies;
    let utb = layout.unit_type_bits;
    for (a, u) in allies.iter().enumerate() {
        let obs = &mut out.obs[a * size..(a + 1) * size];
        obs.fill(0.0);
        if !u.alive() {
            continue;
        }
        let av = &out.avail[a * nact..(a + 1) * nact];
        let dist = &out.dist[a * stride..(a + 1) * stride];
        for m in 0..4 {
            obs[m] = f32::from(av[m + 2]);
        }
        let mut base = layout.move_feats;
        for (e, v) in enemies.iter().enumerate() {
            let f = &mut obs[base + e * layout.enemy_feats..base + (e + 1) * layout.enemy_feats];
            let d = dist[na + e];
            if d < SIGHT_RANGE && v.alive() {
                // For a Medivac this reads the heal availability of *ally* e (SMAC quirk).
                let type_id = (utb > 0).then(|| layout.map_type.enemy_type_id(v.kind));
                let first = f32::from(av[N_ACTIONS_NO_ATTACK + e]);
                let shield = layout.shield_bits_enemy == 1;
                seen_unit(f, first, d, SIGHT_RANGE, u, v, shield, type_id);
            }
        }
        base += layout.n_enemies * layout.enemy_feats;
        for (slot, (t, v)) in allies
            .iter()
            .enumerate()
            .filter(|(t, _)| *t != a)
            .enumerate()
        {
            let f =
                &mut obs[base + slot * layout.ally_feats..base + (slot + 1) * layout.ally_feats];
            let d = dist[t];
            if d < SIGHT_RANGE && v.alive() {
                let type_id = (utb > 0).then(|| layout.map_type.ally_type_id(v.kind));
                let shield = layout.shield_bits_ally == 1;
                seen_unit(f, 1.0, d, SIGHT_RANGE, u, v, shield, type_id);
            }
        }
        base += (na - 1) * layout.ally_feats;
        let own = &mut obs[base..base + layout.own_feats];
        own[0] = u.health / u.health_max;
        let mut ind = 1;
        if layout.shield_bits_ally == 1 {
            own[ind] = u.shield / max_shield(u.kind);
            ind += 1;
        }
        if utb > 0 {
            own[ind + layout.map_type.ally_type_id(u.kind)] = 1.0;
            ind += utb;
        }
        if layout.flags.obs_timestep_number {
            own[ind] = episode_step as f32 / layout.episode_limit as f32;
        }
    }
}

/// SMAC's `obs_last_action`: ally feature blocks end with that ally's last action
/// one-hot. Kept apart so the default path never touches it.
fn write_obs_last_actions(
    layout: &FeatureLayout,
    allies: &[UnitView],
    last_actions: &[usize],
    out: &mut Features,
) {
    if !layout.flags.obs_last_action {
        return;
    }
    let (na, size) = (layout.n_agents, layout.obs_size);
    let base = layout.move_feats + layout.n_enemies * layout.enemy_feats;
    let off = 5 + layout.shield_bits_ally + layout.unit_type_bits;
    for (a, u) in allies.iter().enumerate() {
        if !u.alive() {
            continue;
        }
        let obs = &mut out.obs[a * size..(a + 1) * size];
        for (slot, t) in (0..na).filter(|t| *t != a).enumerate() {
            let f =
                &mut obs[base + slot * layout.ally_feats..base + (slot + 1) * layout.ally_feats];
            if f[0] == 1.0 {
                f[off + last_actions[t]] = 1.0;
            }
        }
    }
}

/// The global state, SMAC's `get_state` and SMACv2's alike: per ally health, cooldown (a
/// healer's energy), position, shield, the field-of-view direction where SMACv2's cones
/// are on (`fov`), one-hot type (`type_of(kind, ally)`: the map's ids); per enemy health,
/// position, shield, type; then the last actions and the episode's progress.
#[allow(clippy::too_many_arguments)]
pub(crate) fn state(
    layout: &FeatureLayout,
    geom: &Geometry,
    (allies, enemies): (&[UnitView], &[UnitView]),
    last_actions: &[usize],
    episode_step: u32,
    type_of: impl Fn(UnitKind, bool) -> usize,
    fov: Option<&[[f64; 2]]>,
    state: &mut [f32],
) {
    state.fill(0.0);
    let (cx, cy) = (geom.map_x / 2.0, geom.map_y / 2.0);
    let utb = layout.unit_type_bits;
    let fa = layout.state_ally_feats;
    for (a, u) in allies.iter().enumerate() {
        if !u.alive() {
            continue;
        }
        let row = &mut state[a * fa..(a + 1) * fa];
        row[0] = u.health / u.health_max;
        let max_cd = u.kind.stats().smac_max_cooldown;
        // SMAC divides without clipping: a cooldown above the nominal maximum reads > 1.
        row[1] = if is_healer(layout, u.kind) {
            u.energy / max_cd
        } else {
            u.cooldown / max_cd
        };
        row[2] = (u.x - cx) / geom.playable_w;
        row[3] = (u.y - cy) / geom.playable_h;
        if layout.shield_bits_ally == 1 {
            row[4] = u.shield / max_shield(u.kind);
        }
        if let Some(fov) = fov {
            let at = 4 + layout.shield_bits_ally;
            row[at] = fov[a][0] as f32;
            row[at + 1] = fov[a][1] as f32;
        }
        // The type bits end the row.
        if utb > 0 {
            row[fa - utb + type_of(u.kind, true)] = 1.0;
        }
    }
    let base = layout.n_agents * fa;
    let fe = layout.state_enemy_feats;
    for (e, v) in enemies.iter().enumerate() {
        if !v.alive() {
            continue;
        }
        let row = &mut state[base + e * fe..base + (e + 1) * fe];
        row[0] = v.health / v.health_max;
        row[1] = (v.x - cx) / geom.playable_w;
        row[2] = (v.y - cy) / geom.playable_h;
        if layout.shield_bits_enemy == 1 {
            row[3] = v.shield / max_shield(v.kind);
        }
        if utb > 0 {
            row[fe - utb + type_of(v.kind, false)] = 1.0;
        }
    }
    state_tail(
        layout,
        last_actions,
        episode_step,
        &mut state[base + layout.n_enemies * fe..],
    );
}

/// The state's last blocks after the units': every agent's last action one-hot, then the
/// episode's progress (SMAC's and SMACv2's alike).
pub(crate) fn state_tail(
    layout: &FeatureLayout,
    last_actions: &[usize],
    episode_step: u32,
    tail: &mut [f32],
) {
    let mut off = 0;
    if layout.flags.state_last_action {
        for (a, &act) in last_actions.iter().enumerate() {
            tail[off + a * layout.n_actions + act] = 1.0;
        }
        off += layout.n_agents * layout.n_actions;
    }
    if layout.flags.state_timestep_number {
        tail[off] = episode_step as f32 / layout.episode_limit as f32;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::arena::maps::map_by_name;

    fn shapes(name: &str) -> (usize, usize, usize) {
        let m = map_by_name(name).unwrap();
        let l = FeatureLayout::new(&m, FeatureFlags::default());
        (l.obs_size, l.state_size, l.n_actions)
    }

    #[test]
    fn smac_shape_table() {
        // obs, state, n_actions at SMAC's default flags (smac-reference.md section 1.9).
        let table: &[(&str, usize, usize, usize)] = &[
            ("3m", 30, 48, 9),
            ("8m", 80, 168, 14),
            ("25m", 250, 950, 31),
            ("5m_vs_6m", 55, 98, 12),
            ("8m_vs_9m", 85, 179, 15),
            ("10m_vs_11m", 105, 243, 17),
            ("27m_vs_30m", 285, 1170, 36),
            ("MMM", 160, 290, 16),
            ("MMM2", 176, 322, 18),
            ("2s3z", 80, 120, 11),
            ("3s5z", 128, 216, 14),
            ("3s5z_vs_3s6z", 136, 230, 15),
            ("3s_vs_3z", 36, 54, 9),
            ("3s_vs_4z", 42, 61, 10),
            ("3s_vs_5z", 48, 68, 11),
            ("1c3s5z", 162, 270, 15),
            ("2m_vs_1z", 16, 26, 7),
            ("corridor", 156, 282, 30),
            ("6h_vs_8z", 78, 140, 14),
            ("2s_vs_1sc", 17, 27, 7),
            ("so_many_baneling", 202, 397, 38),
            ("bane_vs_bane", 336, 984, 30),
            ("2c_vs_64zg", 332, 342, 70),
        ];
        for &(name, obs, state, nact) in table {
            assert_eq!(shapes(name), (obs, state, nact), "{name}");
        }
    }

    #[test]
    fn pathable_truncates_like_python_int() {
        let g = Geometry::new(32.0, 32.0, &[]);
        assert!(g.pathable(-0.5, 3.0), "int(-0.5) == 0 is in bounds in SMAC");
        assert!(!g.pathable(-1.0, 3.0));
        assert!(!g.pathable(32.0, 3.0));
        assert!(g.pathable(31.99, 31.99));
    }

    #[test]
    fn dead_agent_sees_nothing_and_may_only_noop() {
        let m = map_by_name("3m").unwrap();
        let l = FeatureLayout::new(&m, FeatureFlags::default());
        let g = Geometry::for_map(&m);
        let unit = |x, health| UnitView {
            kind: UnitKind::Marine,
            x,
            y: 16.0,
            health,
            health_max: 45.0,
            shield: 0.0,
            cooldown: 0.0,
            energy: 0.0,
        };
        let allies = [unit(10.0, 0.0), unit(11.0, 45.0), unit(12.0, 45.0)];
        let enemies = [unit(15.0, 45.0), unit(16.0, 45.0), unit(30.0, 45.0)];
        let mut f = Features::new(&l);
        featurise(&l, &g, &allies, &enemies, &[0, 1, 1], 0, &mut f);
        assert!(f.agent_obs(&l, 0).iter().all(|&v| v == 0.0));
        assert_eq!(f.agent_avail(&l, 0), &[1, 0, 0, 0, 0, 0, 0, 0, 0]);
        // Agent 1 at x=11: enemy 0 at distance 4 (attackable), enemy 1 at 5, enemy 2 at 19.
        assert_eq!(f.agent_avail(&l, 1), &[0, 1, 1, 1, 1, 1, 1, 1, 0]);
        let o = f.agent_obs(&l, 1);
        assert_eq!(&o[4..9], &[1.0, 4.0 / 9.0, 4.0 / 9.0, 0.0, 1.0]);
        assert!(
            o[14..19].iter().all(|&v| v == 0.0),
            "enemy 2 is out of sight"
        );
    }
}
