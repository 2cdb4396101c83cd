//! Maps as data: teams, episode limits, races, SMAC's map types, geometry and terrain.
//!
//! SMAC's maps are SC2 map files; their exact geometry is not public in code, so ours are
//! approximations (documented in `docs/arena.md`): 32x32 open fields with the teams 14
//! units apart, and rectangles of unpathable terrain where a SMAC map has walls or cliffs.
//! What the learner sees (shapes, type ids, limits) follows SMAC exactly.

use super::units::UnitKind;
use serde::Serialize;
use std::fmt;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum Race {
    Terran,
    Protoss,
    Zerg,
}

impl Race {
    pub fn letter(self) -> &'static str {
        match self {
            Race::Terran => "T",
            Race::Protoss => "P",
            Race::Zerg => "Z",
        }
    }
    fn parse(s: &str) -> Option<Race> {
        match s {
            "terran" => Some(Race::Terran),
            "protoss" => Some(Race::Protoss),
            "zerg" => Some(Race::Zerg),
            _ => None,
        }
    }
    /// SMACv2's `weighted_teams` pool: unit kinds and their sampling weights.
    pub fn smacv2_pool(self) -> [(UnitKind, f64); 3] {
        match self {
            Race::Terran => [
                (UnitKind::Marine, 0.45),
                (UnitKind::Marauder, 0.45),
                (UnitKind::Medivac, 0.1),
            ],
            Race::Protoss => [
                (UnitKind::Stalker, 0.45),
                (UnitKind::Zealot, 0.45),
                (UnitKind::Colossus, 0.1),
            ],
            Race::Zerg => [
                (UnitKind::Zergling, 0.45),
                (UnitKind::Baneling, 0.1),
                (UnitKind::Hydralisk, 0.45),
            ],
        }
    }
}

/// SMAC's `map_type`: it decides the unit-type one-hot and the Medivac rules.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum MapType {
    Marines,
    StalkersAndZealots,
    ColossiStalkersZealots,
    Mmm,
    Zealots,
    Hydralisks,
    Stalkers,
    Colossus,
    Bane,
    /// SMACv2 generated teams of one race (type ids in the race's pool order).
    Generated(Race),
}

impl MapType {
    pub fn smac_name(self) -> &'static str {
        match self {
            MapType::Marines => "marines",
            MapType::StalkersAndZealots => "stalkers_and_zealots",
            MapType::ColossiStalkersZealots => "colossi_stalkers_zealots",
            MapType::Mmm => "MMM",
            MapType::Zealots => "zealots",
            MapType::Hydralisks => "hydralisks",
            MapType::Stalkers => "stalkers",
            MapType::Colossus => "colossus",
            MapType::Bane => "bane",
            MapType::Generated(_) => "generated",
        }
    }

    /// Type id of an agent's unit (SMAC: `unit_type - min_unit_type` of the map's custom
    /// ally types).
    pub fn ally_type_id(self, kind: UnitKind) -> usize {
        use UnitKind::*;
        match self {
            MapType::StalkersAndZealots => match kind {
                Stalker => 0,
                _ => 1,
            },
            MapType::ColossiStalkersZealots => match kind {
                Colossus => 0,
                Stalker => 1,
                _ => 2,
            },
            MapType::Mmm => match kind {
                Marauder => 0,
                Marine => 1,
                _ => 2,
            },
            MapType::Bane => match kind {
                Baneling => 0,
                _ => 1,
            },
            MapType::Generated(race) => race
                .smacv2_pool()
                .iter()
                .position(|(k, _)| *k == kind)
                .unwrap_or(0),
            _ => 0,
        }
    }

    /// Type id of an enemy unit. SMAC derives it from raw SC2 ids: on
    /// stalkers-and-zealots maps this gives zealot 0, stalker 1, the reverse of the
    /// allies (a SMAC quirk the arena reproduces).
    pub fn enemy_type_id(self, kind: UnitKind) -> usize {
        match self {
            MapType::StalkersAndZealots => match kind {
                UnitKind::Zealot => 0,
                _ => 1,
            },
            other => other.ally_type_id(kind),
        }
    }

    /// Whether a Medivac agent heals allies with its "attack" actions.
    pub fn medivac_heals(self) -> bool {
        matches!(self, MapType::Mmm | MapType::Generated(Race::Terran))
    }
}

/// Unpathable terrain. Walls block everything on the ground; cliffs block ground units
/// except cliff-walkers (the colossus). Air units ignore both.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub enum ObstacleKind {
    Wall,
    Cliff,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Obstacle {
    pub x0: f32,
    pub y0: f32,
    pub x1: f32,
    pub y1: f32,
    pub kind: ObstacleKind,
}

impl Obstacle {
    pub fn contains(&self, x: f32, y: f32) -> bool {
        x >= self.x0 && x < self.x1 && y >= self.y0 && y < self.y1
    }
}

/// Where teams start.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Spawn {
    pub ally: (f32, f32),
    pub enemy: (f32, f32),
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MapSpec {
    pub name: String,
    /// Agents in id order (SMAC sorts agents by type id, so same-type units are adjacent).
    pub allies: Vec<UnitKind>,
    /// Enemies in id order.
    pub enemies: Vec<UnitKind>,
    pub episode_limit: u32,
    pub ally_race: Race,
    pub enemy_race: Race,
    pub map_type: MapType,
    pub unit_type_bits: usize,
    pub map_x: f32,
    pub map_y: f32,
    pub spawn: Spawn,
    pub terrain: Vec<Obstacle>,
    /// False for maps SMAC does not ship (built the way their names read).
    pub in_smac: bool,
    /// SMACv2 generated scenario: teams are resampled every episode.
    pub generated: bool,
    pub description: String,
}

impl MapSpec {
    pub fn n_agents(&self) -> usize {
        self.allies.len()
    }
    pub fn n_enemies(&self) -> usize {
        self.enemies.len()
    }
    /// SMAC: 6 + n_enemies; SMACv2 terran with more agents than enemies: 6 + n_agents
    /// (so every Medivac heal target has an action).
    pub fn n_actions(&self) -> usize {
        if self.generated && self.ally_race == Race::Terran && self.n_agents() > self.n_enemies() {
            6 + self.n_agents()
        } else {
            6 + self.n_enemies()
        }
    }
    pub fn contains_kind(&self, kind: UnitKind) -> bool {
        self.allies.contains(&kind) || self.enemies.contains(&kind)
    }
}

#[derive(Debug, Clone, PartialEq, Eq)]
pub struct UnknownMap {
    pub name: String,
    pub suggestions: Vec<String>,
}

impl fmt::Display for UnknownMap {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "unknown map '{}'", self.name)?;
        if !self.suggestions.is_empty() {
            write!(f, " (did you mean {}?)", self.suggestions.join(", "))?;
        }
        write!(f, "; `clmarl maps` lists every map")
    }
}

impl std::error::Error for UnknownMap {}

use UnitKind::*;

fn team(groups: &[(UnitKind, usize)]) -> Vec<UnitKind> {
    groups
        .iter()
        .flat_map(|&(k, n)| std::iter::repeat_n(k, n))
        .collect()
}

/// One row of the classic-map table.
struct Row {
    name: &'static str,
    allies: &'static [(UnitKind, usize)],
    enemies: &'static [(UnitKind, usize)],
    limit: u32,
    races: (Race, Race),
    map_type: MapType,
    utb: usize,
    in_smac: bool,
    terrain: TerrainKind,
}

#[derive(Clone, Copy)]
enum TerrainKind {
    Open,
    Corridor,
    Cliff,
}

const T: Race = Race::Terran;
const P: Race = Race::Protoss;
const Z: Race = Race::Zerg;

#[rustfmt::skip]
const ROWS: &[Row] = &[
    Row { name: "3m", allies: &[(Marine, 3)], enemies: &[(Marine, 3)], limit: 60, races: (T, T), map_type: MapType::Marines, utb: 0, in_smac: true, terrain: TerrainKind::Open },
    Row { name: "5m", allies: &[(Marine, 5)], enemies: &[(Marine, 5)], limit: 90, races: (T, T), map_type: MapType::Marines, utb: 0, in_smac: false, terrain: TerrainKind::Open },
    Row { name: "8m", allies: &[(Marine, 8)], enemies: &[(Marine, 8)], limit: 120, races: (T, T), map_type: MapType::Marines, utb: 0, in_smac: true, terrain: TerrainKind::Open },
    Row { name: "25m", allies: &[(Marine, 25)], enemies: &[(Marine, 25)], limit: 150, races: (T, T), map_type: MapType::Marines, utb: 0, in_smac: true, terrain: TerrainKind::Open },
    Row { name: "5m_vs_6m", allies: &[(Marine, 5)], enemies: &[(Marine, 6)], limit: 70, races: (T, T), map_type: MapType::Marines, utb: 0, in_smac: true, terrain: TerrainKind::Open },
    Row { name: "8m_vs_9m", allies: &[(Marine, 8)], enemies: &[(Marine, 9)], limit: 120, races: (T, T), map_type: MapType::Marines, utb: 0, in_smac: true, terrain: TerrainKind::Open },
    Row { name: "10m_vs_11m", allies: &[(Marine, 10)], enemies: &[(Marine, 11)], limit: 150, races: (T, T), map_type: MapType::Marines, utb: 0, in_smac: true, terrain: TerrainKind::Open },
    Row { name: "27m_vs_30m", allies: &[(Marine, 27)], enemies: &[(Marine, 30)], limit: 180, races: (T, T), map_type: MapType::Marines, utb: 0, in_smac: true, terrain: TerrainKind::Open },
    Row { name: "MMM", allies: &[(Marauder, 2), (Marine, 7), (Medivac, 1)], enemies: &[(Marauder, 2), (Marine, 7), (Medivac, 1)], limit: 150, races: (T, T), map_type: MapType::Mmm, utb: 3, in_smac: true, terrain: TerrainKind::Open },
    Row { name: "MMM2", allies: &[(Marauder, 2), (Marine, 7), (Medivac, 1)], enemies: &[(Marauder, 3), (Marine, 8), (Medivac, 1)], limit: 180, races: (T, T), map_type: MapType::Mmm, utb: 3, in_smac: true, terrain: TerrainKind::Open },
    Row { name: "2s3z", allies: &[(Stalker, 2), (Zealot, 3)], enemies: &[(Stalker, 2), (Zealot, 3)], limit: 120, races: (P, P), map_type: MapType::StalkersAndZealots, utb: 2, in_smac: true, terrain: TerrainKind::Open },
    Row { name: "3s5z", allies: &[(Stalker, 3), (Zealot, 5)], enemies: &[(Stalker, 3), (Zealot, 5)], limit: 150, races: (P, P), map_type: MapType::StalkersAndZealots, utb: 2, in_smac: true, terrain: TerrainKind::Open },
    Row { name: "5s10z", allies: &[(Stalker, 5), (Zealot, 10)], enemies: &[(Stalker, 5), (Zealot, 10)], limit: 200, races: (P, P), map_type: MapType::StalkersAndZealots, utb: 2, in_smac: false, terrain: TerrainKind::Open },
    Row { name: "7s7z", allies: &[(Stalker, 7), (Zealot, 7)], enemies: &[(Stalker, 7), (Zealot, 7)], limit: 200, races: (P, P), map_type: MapType::StalkersAndZealots, utb: 2, in_smac: false, terrain: TerrainKind::Open },
    Row { name: "3s5z_vs_3s6z", allies: &[(Stalker, 3), (Zealot, 5)], enemies: &[(Stalker, 3), (Zealot, 6)], limit: 170, races: (P, P), map_type: MapType::StalkersAndZealots, utb: 2, in_smac: true, terrain: TerrainKind::Open },
    Row { name: "3s_vs_3z", allies: &[(Stalker, 3)], enemies: &[(Zealot, 3)], limit: 150, races: (P, P), map_type: MapType::Stalkers, utb: 0, in_smac: true, terrain: TerrainKind::Open },
    Row { name: "3s_vs_4z", allies: &[(Stalker, 3)], enemies: &[(Zealot, 4)], limit: 200, races: (P, P), map_type: MapType::Stalkers, utb: 0, in_smac: true, terrain: TerrainKind::Open },
    Row { name: "3s_vs_5z", allies: &[(Stalker, 3)], enemies: &[(Zealot, 5)], limit: 250, races: (P, P), map_type: MapType::Stalkers, utb: 0, in_smac: true, terrain: TerrainKind::Open },
    Row { name: "1c3s5z", allies: &[(Colossus, 1), (Stalker, 3), (Zealot, 5)], enemies: &[(Colossus, 1), (Stalker, 3), (Zealot, 5)], limit: 180, races: (P, P), map_type: MapType::ColossiStalkersZealots, utb: 3, in_smac: true, terrain: TerrainKind::Open },
    Row { name: "1c3s8z_vs_1c3s9z", allies: &[(Colossus, 1), (Stalker, 3), (Zealot, 8)], enemies: &[(Colossus, 1), (Stalker, 3), (Zealot, 9)], limit: 200, races: (P, P), map_type: MapType::ColossiStalkersZealots, utb: 3, in_smac: false, terrain: TerrainKind::Open },
    Row { name: "2m_vs_1z", allies: &[(Marine, 2)], enemies: &[(Zealot, 1)], limit: 150, races: (T, P), map_type: MapType::Marines, utb: 0, in_smac: true, terrain: TerrainKind::Open },
    Row { name: "corridor", allies: &[(Zealot, 6)], enemies: &[(Zergling, 24)], limit: 400, races: (P, Z), map_type: MapType::Zealots, utb: 0, in_smac: true, terrain: TerrainKind::Corridor },
    Row { name: "6h_vs_8z", allies: &[(Hydralisk, 6)], enemies: &[(Zealot, 8)], limit: 150, races: (Z, P), map_type: MapType::Hydralisks, utb: 0, in_smac: true, terrain: TerrainKind::Open },
    Row { name: "2s_vs_1sc", allies: &[(Stalker, 2)], enemies: &[(SpineCrawler, 1)], limit: 300, races: (P, Z), map_type: MapType::Stalkers, utb: 0, in_smac: true, terrain: TerrainKind::Open },
    Row { name: "so_many_baneling", allies: &[(Zealot, 7)], enemies: &[(Baneling, 32)], limit: 100, races: (P, Z), map_type: MapType::Zealots, utb: 0, in_smac: true, terrain: TerrainKind::Open },
    Row { name: "bane_vs_bane", allies: &[(Baneling, 4), (Zergling, 20)], enemies: &[(Baneling, 4), (Zergling, 20)], limit: 200, races: (Z, Z), map_type: MapType::Bane, utb: 2, in_smac: true, terrain: TerrainKind::Open },
    Row { name: "2c_vs_64zg", allies: &[(Colossus, 2)], enemies: &[(Zergling, 64)], limit: 400, races: (P, Z), map_type: MapType::Colossus, utb: 0, in_smac: true, terrain: TerrainKind::Cliff },
];

/// The maps of the CL-MARL paper's results table.
pub const PAPER_MAPS: &[&str] = &[
    "3m",
    "5m",
    "8m",
    "2s3z",
    "1c3s5z",
    "3s5z",
    "5s10z",
    "7s7z",
    "5m_vs_6m",
    "8m_vs_9m",
    "3s_vs_5z",
    "2c_vs_64zg",
    "bane_vs_bane",
    "1c3s8z_vs_1c3s9z",
    "MMM2",
    "3s5z_vs_3s6z",
    "27m_vs_30m",
];

/// SMACv2 scenario sizes (`{race}_{n}_vs_{m}`); any n, m in 1..=32 parse, these are listed.
pub const SMACV2_SIZES: &[(usize, usize)] = &[(5, 5), (10, 10), (20, 20), (10, 11), (20, 23)];

const MAP_SIZE: f32 = 32.0;

fn terrain(kind: TerrainKind) -> Vec<Obstacle> {
    let wall = |x0, y0, x1, y1| Obstacle {
        x0,
        y0,
        x1,
        y1,
        kind: ObstacleKind::Wall,
    };
    match kind {
        TerrainKind::Open => vec![],
        // A corridor 4 units wide between two wall blocks: the zealots can hold it.
        TerrainKind::Corridor => vec![wall(12.0, 0.0, 20.0, 14.0), wall(12.0, 18.0, 20.0, 32.0)],
        // A cliff edge between the colossi and the zerglings with open ends: zerglings
        // must run around it, colossi walk across.
        TerrainKind::Cliff => vec![Obstacle {
            x0: 13.0,
            y0: 8.0,
            x1: 15.0,
            y1: 24.0,
            kind: ObstacleKind::Cliff,
        }],
    }
}

fn classic(row: &Row) -> MapSpec {
    let allies = team(row.allies);
    let enemies = team(row.enemies);
    let spawn = match row.terrain {
        TerrainKind::Corridor => Spawn {
            ally: (6.0, 16.0),
            enemy: (26.0, 16.0),
        },
        _ => Spawn {
            ally: (9.0, 16.0),
            enemy: (23.0, 16.0),
        },
    };
    let vs = |g: &[(UnitKind, usize)]| {
        g.iter()
            .map(|(k, n)| format!("{n} {}", k.name()))
            .collect::<Vec<_>>()
            .join(" + ")
    };
    MapSpec {
        name: row.name.to_string(),
        allies,
        enemies,
        episode_limit: row.limit,
        ally_race: row.races.0,
        enemy_race: row.races.1,
        map_type: row.map_type,
        unit_type_bits: row.utb,
        map_x: MAP_SIZE,
        map_y: MAP_SIZE,
        spawn,
        terrain: terrain(row.terrain),
        in_smac: row.in_smac,
        generated: false,
        description: format!("{} vs {}", vs(row.allies), vs(row.enemies)),
    }
}

/// A SMACv2 scenario: `{terran|protoss|zerg}_{n}_vs_{m}`. The teams listed here are the
/// pool's first kind; the arena resamples them every episode with SMACv2's weights.
fn generated(race: Race, n: usize, m: usize) -> MapSpec {
    let first = race.smacv2_pool()[0].0;
    let name = format!(
        "{}_{n}_vs_{m}",
        match race {
            Race::Terran => "terran",
            Race::Protoss => "protoss",
            Race::Zerg => "zerg",
        }
    );
    MapSpec {
        name,
        allies: vec![first; n],
        enemies: vec![first; m],
        episode_limit: 200,
        ally_race: race,
        enemy_race: race,
        map_type: MapType::Generated(race),
        unit_type_bits: 3,
        map_x: MAP_SIZE,
        map_y: MAP_SIZE,
        spawn: Spawn {
            ally: (8.0, 16.0),
            enemy: (24.0, 16.0),
        },
        terrain: vec![],
        in_smac: false,
        generated: true,
        description: format!("SMACv2 {race:?} {n} vs {m}, unit types drawn per episode"),
    }
}

fn parse_generated(name: &str) -> Option<MapSpec> {
    let (race, rest) = name.split_once('_')?;
    let race = Race::parse(race)?;
    let (n, m) = rest.split_once("_vs_")?;
    let (n, m): (usize, usize) = (n.parse().ok()?, m.parse().ok()?);
    ((1..=32).contains(&n) && (1..=32).contains(&m)).then(|| generated(race, n, m))
}

/// Every map the arena knows: the classic table, then the listed SMACv2 scenarios.
pub fn all_maps() -> Vec<MapSpec> {
    let mut maps: Vec<MapSpec> = ROWS.iter().map(classic).collect();
    for race in [Race::Protoss, Race::Terran, Race::Zerg] {
        for &(n, m) in SMACV2_SIZES {
            maps.push(generated(race, n, m));
        }
    }
    maps
}

/// Look a map up by name (SMACv2 scenarios of any size parse).
pub fn map_by_name(name: &str) -> Result<MapSpec, UnknownMap> {
    if let Some(row) = ROWS.iter().find(|r| r.name == name) {
        return Ok(classic(row));
    }
    if let Some(m) = parse_generated(name) {
        return Ok(m);
    }
    let lower = name.to_lowercase();
    let suggestions = all_maps()
        .into_iter()
        .map(|m| m.name)
        .filter(|n| {
            let nl = n.to_lowercase();
            nl == lower || nl.contains(&lower) || (lower.len() >= 2 && lower.contains(&nl))
        })
        .take(5)
        .collect();
    Err(UnknownMap {
        name: name.to_string(),
        suggestions,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_maps_all_exist() {
        for name in PAPER_MAPS {
            let m = map_by_name(name).unwrap();
            assert_eq!(&m.name, name);
        }
        for name in ["5m", "5s10z", "7s7z", "1c3s8z_vs_1c3s9z"] {
            assert!(
                !map_by_name(name).unwrap().in_smac,
                "{name} is not a SMAC map"
            );
        }
    }

    #[test]
    fn unknown_map_suggests() {
        let err = map_by_name("mmm2").unwrap_err();
        assert!(err.suggestions.contains(&"MMM2".to_string()), "{err}");
        assert!(err.to_string().contains("clmarl maps"));
    }

    #[test]
    fn stalker_zealot_enemy_ids_are_reversed() {
        let t = MapType::StalkersAndZealots;
        assert_eq!(t.ally_type_id(Stalker), 0);
        assert_eq!(t.enemy_type_id(Stalker), 1);
        assert_eq!(t.enemy_type_id(Zealot), 0);
    }

    #[test]
    fn generated_scenarios_parse() {
        let m = map_by_name("terran_10_vs_11").unwrap();
        assert!(m.generated);
        assert_eq!((m.n_agents(), m.n_enemies(), m.n_actions()), (10, 11, 17));
        assert!(map_by_name("terran_0_vs_5").is_err());
    }
}
