//! Unit types and their statistics, kept as data.
//!
//! Times are in SC2 game loops (22.4 loops per real second at "Faster" speed, which is
//! what SMAC runs and what Liquipedia's LotV numbers are quoted in). Distances are in
//! SC2 map units. Every number names its source in the `source` field of its row, so that
//! `docs/arena.md` can print the table with provenance.

use serde::Serialize;

/// Game loops per real second at SC2's "Faster" speed.
pub const LOOPS_PER_SECOND: f32 = 22.4;

/// Unit kinds the arena simulates. The order is only for iteration; type ids seen by
/// the learner come from the map's type table (see `maps::MapType`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum UnitKind {
    Marine,
    Marauder,
    Medivac,
    Stalker,
    Zealot,
    Colossus,
    Zergling,
    Baneling,
    Hydralisk,
    SpineCrawler,
}

impl UnitKind {
    pub const ALL: [UnitKind; 10] = [
        UnitKind::Marine,
        UnitKind::Marauder,
        UnitKind::Medivac,
        UnitKind::Stalker,
        UnitKind::Zealot,
        UnitKind::Colossus,
        UnitKind::Zergling,
        UnitKind::Baneling,
        UnitKind::Hydralisk,
        UnitKind::SpineCrawler,
    ];

    pub fn name(self) -> &'static str {
        match self {
            UnitKind::Marine => "marine",
            UnitKind::Marauder => "marauder",
            UnitKind::Medivac => "medivac",
            UnitKind::Stalker => "stalker",
            UnitKind::Zealot => "zealot",
            UnitKind::Colossus => "colossus",
            UnitKind::Zergling => "zergling",
            UnitKind::Baneling => "baneling",
            UnitKind::Hydralisk => "hydralisk",
            UnitKind::SpineCrawler => "spine_crawler",
        }
    }

    pub fn from_name(name: &str) -> Option<UnitKind> {
        UnitKind::ALL.into_iter().find(|k| k.name() == name)
    }

    pub fn stats(self) -> &'static UnitStats {
        &UNIT_STATS[self as usize]
    }

    /// Whether the unit's weapon can hit air units (the Medivac is the only air unit).
    pub fn hits_air(self) -> bool {
        matches!(
            self,
            UnitKind::Marine | UnitKind::Stalker | UnitKind::Hydralisk
        )
    }
}

/// SC2 attributes that matter for bonus damage.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct Attributes {
    pub light: bool,
    pub armored: bool,
    pub biological: bool,
    pub mechanical: bool,
    pub massive: bool,
    pub structure: bool,
}

const fn attrs(light: bool, armored: bool, biological: bool, mechanical: bool) -> Attributes {
    Attributes {
        light,
        armored,
        biological,
        mechanical,
        massive: false,
        structure: false,
    }
}

/// How a weapon's damage spreads beyond its target.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub enum Splash {
    None,
    /// Baneling: the attacker dies and damages every opposing ground unit whose centre is
    /// within `radius` (+ the victim's radius) of the attacker.
    Explode {
        radius: f32,
    },
    /// Colossus: a line `length` long and `width` wide, centred on the target and
    /// perpendicular to the shooter-target line.
    Line {
        length: f32,
        width: f32,
    },
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct UnitStats {
    pub kind: UnitKind,
    pub health: f32,
    pub shield: f32,
    pub armor: f32,
    /// Damage per hit before bonuses and armor.
    pub damage: f32,
    /// Hits per attack (zealot and colossus strike twice).
    pub attacks: u8,
    pub bonus_vs_light: f32,
    pub bonus_vs_armored: f32,
    /// Weapon period in game loops (Faster seconds x 22.4).
    pub cooldown: f32,
    /// Attack range, edge to edge (SC2 convention): in range if centre distance
    /// <= range + own radius + target radius. Melee is 0.1.
    pub range: f32,
    /// Speed in map units per game loop (Faster units/s / 22.4).
    pub speed: f32,
    pub radius: f32,
    pub sight: f32,
    pub attributes: Attributes,
    pub air: bool,
    /// Health regenerated per game loop (zerg).
    pub regen: f32,
    pub splash: Splash,
    /// Medivac: healing per loop, energy per healed hit point, start/max energy, energy
    /// regeneration per loop.
    pub heal_rate: f32,
    pub heal_energy_per_hp: f32,
    pub start_energy: f32,
    pub max_energy: f32,
    pub energy_regen: f32,
    /// SMAC's `unit_max_cooldown`: the normaliser of the cooldown feature in the state.
    pub smac_max_cooldown: f32,
    /// Where the numbers come from.
    pub source: &'static str,
}

const L: f32 = LOOPS_PER_SECOND;

const BASE: UnitStats = UnitStats {
    kind: UnitKind::Marine,
    health: 0.0,
    shield: 0.0,
    armor: 0.0,
    damage: 0.0,
    attacks: 1,
    bonus_vs_light: 0.0,
    bonus_vs_armored: 0.0,
    cooldown: 1.0,
    range: 0.1,
    speed: 0.0,
    radius: 0.5,
    sight: 9.0,
    attributes: attrs(false, false, false, false),
    air: false,
    regen: 0.0,
    splash: Splash::None,
    heal_rate: 0.0,
    heal_energy_per_hp: 0.0,
    start_energy: 0.0,
    max_energy: 0.0,
    energy_regen: 0.0,
    smac_max_cooldown: 15.0,
    source: "",
};

/// Zerg regeneration: 0.38 hp per Faster second (SMAClite).
const ZERG_REGEN: f32 = 0.38 / L;

/// The unit table, indexed by `UnitKind as usize`.
pub static UNIT_STATS: [UnitStats; 10] = [
    UnitStats {
        kind: UnitKind::Marine,
        health: 45.0,
        damage: 6.0,
        cooldown: 0.61 * L,
        range: 5.0,
        speed: 3.15 / L,
        radius: 0.375,
        attributes: attrs(true, false, true, false),
        smac_max_cooldown: 15.0,
        source: "SMAClite marine.json (= Liquipedia LotV); SMAC max_cd 15",
        ..BASE
    },
    UnitStats {
        kind: UnitKind::Marauder,
        health: 125.0,
        armor: 1.0,
        damage: 10.0,
        bonus_vs_armored: 10.0,
        cooldown: 1.07 * L,
        range: 6.0,
        speed: 3.15 / L,
        radius: 0.5625,
        sight: 10.0,
        attributes: attrs(false, true, true, false),
        smac_max_cooldown: 25.0,
        source: "SMAClite marauder.json (= Liquipedia LotV); SMAC max_cd 25",
        ..BASE
    },
    UnitStats {
        kind: UnitKind::Medivac,
        health: 150.0,
        armor: 1.0,
        range: 4.0,
        speed: 3.5 / L,
        radius: 0.75,
        sight: 11.0,
        attributes: attrs(false, true, false, true),
        air: true,
        heal_rate: 12.6 / L,
        heal_energy_per_hp: 1.0 / 3.0,
        start_energy: 50.0,
        max_energy: 200.0,
        energy_regen: 0.7875 / L,
        smac_max_cooldown: 200.0,
        source: "Liquipedia LotV (heal 12.6 hp/s, energy regen 0.7875/s at Faster; SMAClite uses the Normal-speed 9 and 0.5625); SMAC normalises energy by 200",
        ..BASE
    },
    UnitStats {
        kind: UnitKind::Stalker,
        health: 80.0,
        shield: 80.0,
        armor: 1.0,
        damage: 13.0,
        bonus_vs_armored: 5.0,
        cooldown: 1.34 * L,
        range: 6.0,
        speed: 4.13 / L,
        radius: 0.625,
        sight: 10.0,
        attributes: attrs(false, true, false, true),
        smac_max_cooldown: 35.0,
        source: "SMAClite stalker.json (= Liquipedia LotV, cooldown 1.34 s Faster; SMAX's 1.87 is the Normal value); SMAC max_cd 35",
        ..BASE
    },
    UnitStats {
        kind: UnitKind::Zealot,
        health: 100.0,
        shield: 50.0,
        armor: 1.0,
        damage: 8.0,
        attacks: 2,
        cooldown: 0.86 * L,
        range: 0.1,
        speed: 3.15 / L,
        radius: 0.5,
        attributes: attrs(true, false, true, false),
        smac_max_cooldown: 22.0,
        source: "SMAClite zealot.json (= Liquipedia LotV, 8x2, no Charge); SMAC max_cd 22",
        ..BASE
    },
    UnitStats {
        kind: UnitKind::Colossus,
        health: 200.0,
        shield: 150.0,
        armor: 1.0,
        damage: 10.0,
        attacks: 2,
        bonus_vs_light: 5.0,
        cooldown: 1.07 * L,
        range: 7.0,
        speed: 3.15 / L,
        radius: 1.0,
        sight: 10.0,
        attributes: Attributes {
            massive: true,
            ..attrs(false, true, false, true)
        },
        splash: Splash::Line {
            length: 2.8,
            width: 0.3,
        },
        smac_max_cooldown: 24.0,
        source: "SMAClite colossus.json (= Liquipedia LotV, line splash 2.8x0.3 from SMAClite); SMAC max_cd 24",
        ..BASE
    },
    UnitStats {
        kind: UnitKind::Zergling,
        health: 35.0,
        damage: 5.0,
        cooldown: 0.497 * L,
        range: 0.1,
        speed: 4.13 / L,
        radius: 0.375,
        sight: 8.0,
        attributes: attrs(true, false, true, false),
        regen: ZERG_REGEN,
        smac_max_cooldown: 11.0,
        source: "SMAClite zergling.json (= Liquipedia LotV, no Metabolic Boost); SMAC max_cd 11",
        ..BASE
    },
    UnitStats {
        kind: UnitKind::Baneling,
        health: 30.0,
        damage: 16.0,
        bonus_vs_light: 19.0,
        cooldown: 1.0 * L,
        range: 0.25,
        speed: 3.5 / L,
        radius: 0.375,
        sight: 8.0,
        attributes: attrs(false, false, true, false),
        regen: ZERG_REGEN,
        splash: Splash::Explode { radius: 2.2 },
        smac_max_cooldown: 1.0,
        source: "Liquipedia LotV (16 +19 vs light, speed 3.5; SMAClite's flat 80 is the anti-structure value); splash 2.2 from SMAClite; SMAC max_cd 1",
        ..BASE
    },
    UnitStats {
        kind: UnitKind::Hydralisk,
        health: 90.0,
        damage: 12.0,
        cooldown: 0.59 * L,
        range: 5.0,
        speed: 3.15 / L,
        radius: 0.625,
        attributes: attrs(true, false, true, false),
        regen: ZERG_REGEN,
        smac_max_cooldown: 10.0,
        source: "Liquipedia LotV (90 hp; SMAX uses 80); cooldown 0.59 s as SMAX; SMAC max_cd 10",
        ..BASE
    },
    UnitStats {
        kind: UnitKind::SpineCrawler,
        health: 300.0,
        armor: 2.0,
        damage: 25.0,
        bonus_vs_armored: 5.0,
        cooldown: 1.32 * L,
        range: 7.0,
        speed: 0.0,
        radius: 1.0,
        sight: 11.0,
        attributes: Attributes {
            structure: true,
            ..attrs(false, true, true, false)
        },
        regen: ZERG_REGEN,
        smac_max_cooldown: 15.0,
        source: "SMAClite spine_crawler.json (= Liquipedia LotV; rooted, never moves); SMAC default max_cd 15",
        ..BASE
    },
];

/// Damage one hit of `attacker` does to `target` before shields and armor.
pub fn hit_damage(attacker: &UnitStats, target: &UnitStats, damage_scale: f32) -> f32 {
    let mut d = attacker.damage;
    if target.attributes.light {
        d += attacker.bonus_vs_light;
    }
    if target.attributes.armored {
        d += attacker.bonus_vs_armored;
    }
    d * damage_scale
}

/// Apply `hits` hits of `per_hit` damage to a unit with the given shield/health/armor.
/// Shields absorb first and ignore armor; armor reduces each hit's health damage, with
/// SC2's floor of 0.5 per hit. Returns (new_shield, new_health).
pub fn apply_hits(shield: f32, health: f32, armor: f32, per_hit: f32, hits: u8) -> (f32, f32) {
    let (mut s, mut h) = (shield, health);
    for _ in 0..hits {
        let mut rest = per_hit;
        if s > 0.0 {
            let absorbed = rest.min(s);
            s -= absorbed;
            rest -= absorbed;
        }
        if rest > 0.0 {
            h -= (rest - armor).max(0.5);
        }
    }
    (s, h.max(0.0))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn table_is_indexed_by_kind() {
        for k in UnitKind::ALL {
            assert_eq!(k.stats().kind, k);
            assert_eq!(UnitKind::from_name(k.name()), Some(k));
            assert!(!k.stats().source.is_empty());
        }
    }

    #[test]
    fn marauder_bonus_vs_armored_stalker() {
        let m = UnitKind::Marauder.stats();
        assert_eq!(hit_damage(m, UnitKind::Stalker.stats(), 1.0), 20.0);
        assert_eq!(hit_damage(m, UnitKind::Marine.stats(), 1.0), 10.0);
    }

    #[test]
    fn shields_absorb_before_armor() {
        // A zealot (8x2) against a stalker with 5 shield and armor 1:
        // hit 1: 5 to shield, 3 - 1 = 2 to health; hit 2: 8 - 1 = 7 to health.
        let (s, h) = apply_hits(5.0, 80.0, 1.0, 8.0, 2);
        assert_eq!(s, 0.0);
        assert_eq!(h, 71.0);
        // Armor never reduces a hit below 0.5.
        let (_, h) = apply_hits(0.0, 10.0, 5.0, 3.0, 1);
        assert_eq!(h, 9.5);
    }

    #[test]
    fn time_scale_is_faster_loops() {
        // A marine moves 3.15 units per Faster second: 1.125 per SMAC step of 8 loops.
        let per_step = UnitKind::Marine.stats().speed * 8.0;
        assert!((per_step - 1.125).abs() < 1e-6);
    }
}
