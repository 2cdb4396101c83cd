//! SMACv2's observation options as plain data (`env.smacv2` in a config): what
//! `features_v2` featurises with and `features::FeatureLayout` sizes by.

use super::units::UnitKind;
use serde::{Deserialize, Serialize};

/// SMACv2's observation options, with SMACv2's names; `Default` is its scenario configs'
/// (`sc2_gen_*.yaml`): own position, unit ranges, attack range at least 2, types observed.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Smacv2Obs {
    pub obs_own_pos: bool,
    pub use_unit_ranges: bool,
    pub min_attack_range: f32,
    /// `capability_config.team_gen.observe`: teammates' unit types in the observation
    /// (an agent always sees its own). Zero-padded when false.
    pub observe_types: bool,
    pub fully_observable: bool,
    pub prob_obs_enemy: f32,
    /// False: every living enemy is attackable (the order walks into range).
    pub action_mask: bool,
    /// Sight and shooting in a cone along the agent's field-of-view direction, turned by
    /// `num_fov_actions` extra actions (SMACv2's `conic_fov`).
    pub conic_fov: bool,
    pub num_fov_actions: usize,
    /// `capability_config.enemy_mask.mask_probability`: each agent is shown an enemy's
    /// health and type with this probability per episode (SMACv2's `MaskDistribution`,
    /// whose entry 0 means shown); None: always shown.
    pub enemy_mask: Option<f32>,
}

impl Default for Smacv2Obs {
    fn default() -> Self {
        Smacv2Obs {
            obs_own_pos: true,
            use_unit_ranges: true,
            min_attack_range: 2.0,
            observe_types: true,
            fully_observable: false,
            prob_obs_enemy: 1.0,
            action_mask: true,
            conic_fov: false,
            num_fov_actions: 12,
            enemy_mask: None,
        }
    }
}

impl Smacv2Obs {
    /// SMACv2's field-of-view actions (0 without `conic_fov`).
    pub fn fov_actions(&self) -> usize {
        if self.conic_fov {
            self.num_fov_actions
        } else {
            0
        }
    }

    /// SMACv2's `unit_sight_range`.
    pub fn sight_range(&self, kind: UnitKind) -> f32 {
        if !self.use_unit_ranges {
            return 9.0;
        }
        use UnitKind::*;
        match kind {
            Stalker | Colossus | Marauder => 10.0,
            Zealot | Hydralisk | Marine => 9.0,
            Zergling | Baneling => 8.0,
            Medivac => 11.0,
            _ => 9.0,
        }
    }

    /// SMACv2's `unit_shoot_range`: the unit's range, at least `min_attack_range`.
    pub fn shoot_range(&self, kind: UnitKind) -> f32 {
        if !self.use_unit_ranges {
            return 6.0;
        }
        use UnitKind::*;
        let range = match kind {
            Stalker | Marauder => 6.0,
            Zealot | Zergling => 0.1,
            Colossus => 7.0,
            Baneling => 0.25,
            Hydralisk | Marine => 5.0,
            Medivac => 4.0,
            _ => 6.0,
        };
        f32::max(range, self.min_attack_range)
    }

    /// What is not a valid setting, in words naming the field.
    pub fn check(&self) -> Result<(), String> {
        if !(self.min_attack_range.is_finite() && (0.0..=32.0).contains(&self.min_attack_range)) {
            return Err(format!(
                "min_attack_range = {} is out of range: give 0..=32",
                self.min_attack_range
            ));
        }
        if self.conic_fov && !(1..=64).contains(&self.num_fov_actions) {
            return Err(format!(
                "num_fov_actions = {} is out of range: give 1..=64",
                self.num_fov_actions
            ));
        }
        if let Some(p) = self.enemy_mask.filter(|p| !(0.0..=1.0).contains(p)) {
            return Err(format!(
                "enemy_mask = {p} is out of range: give the probability an enemy is shown, in [0, 1]"
            ));
        }
        if !(0.0..=1.0).contains(&self.prob_obs_enemy) {
            return Err(format!(
                "prob_obs_enemy = {} is out of range: give a probability in [0, 1]",
                self.prob_obs_enemy
            ));
        }
        Ok(())
    }
}

/// SMACv2's options the arena does not offer, each with why: an option named anywhere
/// (a config, `--set`, Python) is refused with this reason rather than ignored.
pub fn refused_option(name: &str) -> Option<&'static str> {
    Some(match name {
        "attack" | "health" => {
            "the arena has no stochastic attack or health levels (SMACv2's capability_config attack/health, which its scenario configs leave off)"
        }
        _ => return None,
    })
}

/// Whether an environment featurises as SMACv2 (`env.smacv2` in a config): `false` (SMAC,
/// the default), `true` (SMACv2's scenario options, [`Smacv2Obs::default`]) or a table
/// of SMACv2's options.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum Smacv2Setting {
    #[default]
    Off,
    On(Smacv2Obs),
}

impl Smacv2Setting {
    pub fn options(&self) -> Option<Smacv2Obs> {
        match self {
            Smacv2Setting::Off => None,
            Smacv2Setting::On(o) => Some(*o),
        }
    }
}

impl Serialize for Smacv2Setting {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match self {
            Smacv2Setting::Off => s.serialize_bool(false),
            Smacv2Setting::On(o) => o.serialize(s),
        }
    }
}

impl<'de> Deserialize<'de> for Smacv2Setting {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        #[derive(Deserialize)]
        #[serde(untagged)]
        enum Either {
            Switch(bool),
            Options(Smacv2Obs),
        }
        Ok(match Either::deserialize(d).map_err(|_| {
            serde::de::Error::custom(
                "smacv2 takes true, false or a table of SMACv2's options (obs_own_pos, use_unit_ranges, min_attack_range, observe_types, fully_observable, prob_obs_enemy, action_mask, conic_fov, num_fov_actions, enemy_mask)",
            )
        })? {
            Either::Switch(false) => Smacv2Setting::Off,
            Either::Switch(true) => Smacv2Setting::On(Smacv2Obs::default()),
            Either::Options(o) => Smacv2Setting::On(o),
        })
    }
}
