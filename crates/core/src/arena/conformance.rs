//! SMAC conformance: featurise recorded unit configurations with the arena's own code and
//! compare with the observations, state and available actions SMAC computed for them
//! (the format of `tests/data/smac_featurisation.json`, produced by SMAC's own code).

use super::features::{
    FeatureFlags, FeatureLayout, Features, Geometry, Smacv2Obs, UnitView, featurise,
};
use super::features_v2::{self, Spotting};
use super::maps::map_by_name;
use super::units::UnitKind;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// Differences above this fail (the vectors are rounded to 6 decimals).
pub const TOLERANCE: f64 = 1e-5;

#[derive(Debug, Deserialize)]
pub struct VectorFile {
    #[serde(default)]
    pub source: String,
    pub maps: BTreeMap<String, VectorMap>,
}

/// SMACv2's constructor arguments a SMACv2 file's map was featurised with; a missing one
/// takes SMACv2's constructor default (not its scenario configs').
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Smacv2Kwargs {
    pub obs_own_pos: Option<bool>,
    pub use_unit_ranges: Option<bool>,
    pub min_attack_range: Option<f32>,
    pub fully_observable: Option<bool>,
    pub prob_obs_enemy: Option<f32>,
    pub action_mask: Option<bool>,
    pub conic_fov: Option<bool>,
    pub num_fov_actions: Option<usize>,
    /// `capability_config.enemy_mask.mask_probability`.
    pub mask_probability: Option<f32>,
}

impl Smacv2Kwargs {
    fn obs(&self, observe_types: bool) -> Smacv2Obs {
        Smacv2Obs {
            obs_own_pos: self.obs_own_pos.unwrap_or(false),
            use_unit_ranges: self.use_unit_ranges.unwrap_or(false),
            min_attack_range: self.min_attack_range.unwrap_or(2.0),
            observe_types,
            fully_observable: self.fully_observable.unwrap_or(false),
            prob_obs_enemy: self.prob_obs_enemy.unwrap_or(1.0),
            action_mask: self.action_mask.unwrap_or(true),
            conic_fov: self.conic_fov.unwrap_or(false),
            num_fov_actions: self.num_fov_actions.unwrap_or(12),
            enemy_mask: self.mask_probability,
        }
    }
}

#[derive(Debug, Deserialize)]
pub struct VectorMap {
    /// A SMACv2 file's map: the options it ran with (the map then featurises as SMACv2).
    #[serde(default)]
    pub options: Option<Smacv2Kwargs>,
    #[serde(default)]
    pub observe_types: Option<bool>,
    /// What SMACv2's own code raised on this map instead of featurising it.
    #[serde(default)]
    pub error: Option<String>,
    pub n_agents: usize,
    pub n_enemies: usize,
    pub n_actions: usize,
    pub obs_shape: usize,
    pub state_shape: usize,
    #[serde(default)]
    pub episode_limit: Option<u32>,
    pub cases: Vec<VectorCase>,
}

#[derive(Debug, Deserialize)]
pub struct VectorUnit {
    pub kind: String,
    pub x: f64,
    pub y: f64,
    pub health: f64,
    #[serde(default)]
    pub shield: f64,
    #[serde(default)]
    pub weapon_cooldown: f64,
    #[serde(default)]
    pub energy: f64,
}

#[derive(Debug, Deserialize)]
pub struct VectorCase {
    pub map_x: f64,
    pub map_y: f64,
    pub playable_w: f64,
    pub playable_h: f64,
    pub allies: Vec<VectorUnit>,
    pub enemies: Vec<VectorUnit>,
    pub last_action: Vec<usize>,
    pub episode_step: u32,
    pub obs: Vec<Vec<f64>>,
    pub state: Vec<f64>,
    pub avail_actions: Vec<Vec<u8>>,
    /// SMACv2: who had spotted which enemy before the case and after it, and the order
    /// in which `get_obs` visited the agents.
    #[serde(default)]
    pub enemy_tags_before: Option<Vec<Option<usize>>>,
    #[serde(default)]
    pub obs_enemies_before: Option<Vec<Vec<u8>>>,
    #[serde(default)]
    pub agent_order: Option<Vec<usize>>,
    #[serde(default)]
    pub enemy_tags_after: Option<Vec<Option<usize>>>,
    #[serde(default)]
    pub obs_enemies_after: Option<Vec<Vec<u8>>>,
    /// SMACv2 with `conic_fov`: where each agent looks.
    #[serde(default)]
    pub fov_directions: Option<Vec<[f64; 2]>>,
    /// SMACv2's `enemy_mask` (agent x enemy, 1: health and type not shown).
    #[serde(default)]
    pub enemy_mask: Option<Vec<Vec<u8>>>,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Mismatch {
    pub case: usize,
    /// "obs", "state" or "avail".
    pub what: String,
    pub agent: Option<usize>,
    pub index: usize,
    /// The feature's meaning, e.g. "enemy 2 health".
    pub meaning: String,
    pub expected: f64,
    pub actual: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MapReport {
    pub map: String,
    /// Why the map was not compared (the reference code's own error on it).
    pub skipped: Option<String>,
    pub cases: usize,
    pub max_obs_diff: f64,
    pub max_state_diff: f64,
    pub avail_mismatches: usize,
    pub first_mismatch: Option<Mismatch>,
}

impl MapReport {
    pub fn passed(&self) -> bool {
        self.first_mismatch.is_none()
    }
}

fn parse_kind(name: &str) -> Result<UnitKind, String> {
    UnitKind::from_name(name).ok_or_else(|| format!("unknown unit kind '{name}'"))
}

fn view(u: &VectorUnit) -> Result<UnitView, String> {
    let kind = parse_kind(&u.kind)?;
    Ok(UnitView {
        kind,
        x: u.x as f32,
        y: u.y as f32,
        health: u.health as f32,
        health_max: kind.stats().health,
        shield: u.shield as f32,
        cooldown: u.weapon_cooldown as f32,
        energy: u.energy as f32,
    })
}

/// Parse a vector file; malformed JSON is an error that says where.
pub fn parse(text: &str) -> Result<VectorFile, String> {
    serde_json::from_str(text).map_err(|e| format!("malformed conformance file: {e}"))
}

/// Check every case of every map in the file.
/// A file with no map, or a map with no case, is an error: "all maps match" must never
/// be said of nothing.
pub fn check(file: &VectorFile) -> Result<Vec<MapReport>, String> {
    if file.maps.is_empty() {
        return Err(
            "the conformance file holds no maps: nothing to compare (expected the format of tests/data/smac_featurisation.json)"
                .into(),
        );
    }
    let reports: Vec<MapReport> = file
        .maps
        .iter()
        .map(|(name, m)| check_map(name, m))
        .collect::<Result<_, _>>()?;
    if let Some(empty) = reports.iter().find(|r| r.cases == 0 && r.skipped.is_none()) {
        return Err(format!(
            "map {} in the conformance file has no cases: nothing to compare",
            empty.map
        ));
    }
    Ok(reports)
}

/// One case's units featurised by the arena's own code (SMAC's default feature flags),
/// for callers that compare the result themselves (the Python package's test).
pub fn featurise_case(map: &str, case: &VectorCase) -> Result<(FeatureLayout, Features), String> {
    let spec = map_by_name(map).map_err(|e| e.to_string())?;
    let layout = FeatureLayout::new(&spec, FeatureFlags::default());
    let mut out = Features::new(&layout);
    featurise_into(&layout, case, &mut out)?;
    Ok((layout, out))
}

/// Featurise one case; a SMACv2 map's spotting state after it comes back.
fn featurise_into(
    layout: &FeatureLayout,
    case: &VectorCase,
    out: &mut Features,
) -> Result<Option<Spotting>, String> {
    if case.allies.len() != layout.n_agents || case.last_action.len() != layout.n_agents {
        return Err("allies/last_action has the wrong length".into());
    }
    if case.enemies.len() != layout.n_enemies {
        return Err("enemies has the wrong length".into());
    }
    if let Some(&bad) = case.last_action.iter().find(|&&a| a >= layout.n_actions) {
        return Err(format!("last action {bad} is out of range"));
    }
    let allies: Vec<UnitView> = case.allies.iter().map(view).collect::<Result<_, _>>()?;
    let enemies: Vec<UnitView> = case.enemies.iter().map(view).collect::<Result<_, _>>()?;
    let mut geom = Geometry::new(case.map_x as f32, case.map_y as f32, &[]);
    geom.playable_w = case.playable_w as f32;
    geom.playable_h = case.playable_h as f32;
    let Some(v2) = &layout.smacv2 else {
        featurise(
            layout,
            &geom,
            &allies,
            &enemies,
            &case.last_action,
            case.episode_step,
            out,
        );
        return Ok(None);
    };
    let mut spotting = spotting_of(
        layout,
        case.enemy_tags_before.as_deref(),
        case.obs_enemies_before.as_deref(),
    )?;
    if let Some(fov) = &case.fov_directions {
        if fov.len() != layout.n_agents {
            return Err("fov_directions has the wrong length".into());
        }
        spotting.fov = fov.clone();
    }
    if let Some(mask) = &case.enemy_mask {
        if mask.len() != layout.n_agents || mask.iter().any(|r| r.len() != layout.n_enemies) {
            return Err("enemy_mask has the wrong shape".into());
        }
        spotting.hidden = mask.iter().flatten().map(|&m| m != 0).collect();
    }
    let order = case
        .agent_order
        .clone()
        .unwrap_or_else(|| (0..layout.n_agents).collect());
    let mut sorted = order.clone();
    sorted.sort_unstable();
    if sorted != (0..layout.n_agents).collect::<Vec<_>>() {
        return Err("agent_order is not an order of the agents".into());
    }
    // The file's probabilities are 0 or 1, where SMACv2's draws decide nothing.
    let mut draw = || 0.5;
    features_v2::featurise(
        layout,
        v2,
        &geom,
        &allies,
        &enemies,
        &case.last_action,
        case.episode_step,
        &mut spotting,
        &order,
        &mut draw,
        out,
    );
    Ok(Some(spotting))
}

/// A SMACv2 case's spotting state from its `enemy_tags` and `obs_enemies` (none: fresh).
fn spotting_of(
    layout: &FeatureLayout,
    tags: Option<&[Option<usize>]>,
    seen: Option<&[Vec<u8>]>,
) -> Result<Spotting, String> {
    let (na, ne) = (layout.n_agents, layout.n_enemies);
    let mut s = Spotting::new(ne, na);
    if let Some(tags) = tags {
        if tags.len() != ne || tags.iter().flatten().any(|&a| a >= na) {
            return Err("enemy_tags has the wrong length or names no agent".into());
        }
        s.tags = tags.to_vec();
    }
    if let Some(seen) = seen {
        if seen.len() != ne || seen.iter().any(|r| r.len() != na) {
            return Err("obs_enemies has the wrong shape".into());
        }
        s.seen = seen.iter().flatten().map(|&b| b != 0).collect();
    }
    Ok(s)
}

/// One map's cases through our featurisation, compared with the file's values. A SMACv2
/// map is named `MAP` or `MAP+VARIANT` (the variant says what its options change).
fn check_map(name: &str, vm: &VectorMap) -> Result<MapReport, String> {
    let map = name.split('+').next().unwrap_or(name);
    let spec = map_by_name(map).map_err(|e| e.to_string())?;
    let layout = match &vm.options {
        None => FeatureLayout::new(&spec, FeatureFlags::default()),
        Some(kw) => FeatureLayout::smacv2(
            &spec,
            FeatureFlags::default(),
            kw.obs(vm.observe_types.unwrap_or(true)),
        ),
    };
    let mut report = MapReport {
        map: name.to_string(),
        skipped: vm.error.clone(),
        cases: vm.cases.len(),
        max_obs_diff: 0.0,
        max_state_diff: 0.0,
        avail_mismatches: 0,
        first_mismatch: None,
    };
    if report.skipped.is_some() {
        return Ok(report);
    }
    check_sizes(name, &layout, vm)?;
    let mut out = Features::new(&layout);
    for (ci, case) in vm.cases.iter().enumerate() {
        let at = |what: String| format!("map {name} case {ci}: {what}");
        check_lengths(&layout, case).map_err(|what| at(format!("{what} has the wrong length")))?;
        let spotted = featurise_into(&layout, case, &mut out).map_err(at)?;
        compare_case(&mut report, &layout, ci, case, &out);
        if let Some(ours) = spotted {
            compare_spotting(&mut report, &layout, ci, case, &ours).map_err(at)?;
        }
    }
    Ok(report)
}

/// A SMACv2 case's spotting state after featurisation, against SMACv2's.
fn compare_spotting(
    report: &mut MapReport,
    layout: &FeatureLayout,
    ci: usize,
    case: &VectorCase,
    ours: &Spotting,
) -> Result<(), String> {
    let want = spotting_of(
        layout,
        case.enemy_tags_after.as_deref(),
        case.obs_enemies_after.as_deref(),
    )?;
    let same = want.tags == ours.tags && want.seen == ours.seen;
    if report.first_mismatch.is_some() || same {
        return Ok(());
    }
    let (index, expected, actual) =
        match (0..want.tags.len()).find(|&e| want.tags[e] != ours.tags[e]) {
            Some(e) => (e, want.tags[e], ours.tags[e]),
            None => {
                let i = (0..want.seen.len())
                    .find(|&i| want.seen[i] != ours.seen[i])
                    .unwrap_or(0);
                (
                    i,
                    Some(usize::from(want.seen[i])),
                    Some(usize::from(ours.seen[i])),
                )
            }
        };
    let as_f64 = |v: Option<usize>| v.map_or(-1.0, |a| a as f64);
    report.first_mismatch = Some(Mismatch {
        case: ci,
        what: "spotting".into(),
        agent: None,
        index,
        meaning: "enemy_tags (agent that spotted enemy i, -1 none), else obs_enemies flat".into(),
        expected: as_f64(expected),
        actual: as_f64(actual),
    });
    Ok(())
}

/// The file's map sizes must be the arena's, or no case can be compared.
fn check_sizes(name: &str, layout: &FeatureLayout, vm: &VectorMap) -> Result<(), String> {
    let ours = (
        layout.n_agents,
        layout.n_enemies,
        layout.n_actions,
        layout.obs_size,
        layout.state_size,
    );
    let theirs = (
        vm.n_agents,
        vm.n_enemies,
        vm.n_actions,
        vm.obs_shape,
        vm.state_shape,
    );
    if ours != theirs {
        return Err(format!(
            "map {name}: the file's (agents, enemies, actions, obs, state) {theirs:?} differ from the arena's {ours:?}"
        ));
    }
    Ok(())
}

/// Which of a case's vectors, if any, has the wrong length for the map.
fn check_lengths(layout: &FeatureLayout, case: &VectorCase) -> Result<(), &'static str> {
    let rows_of =
        |rows: usize, len: usize, v: &[Vec<_>]| v.len() == rows && v.iter().all(|r| r.len() == len);
    if !rows_of(layout.n_agents, layout.obs_size, &case.obs) {
        return Err("obs");
    }
    if case.state.len() != layout.state_size {
        return Err("state");
    }
    if case.avail_actions.len() != layout.n_agents
        || case
            .avail_actions
            .iter()
            .any(|a| a.len() != layout.n_actions)
    {
        return Err("avail_actions");
    }
    Ok(())
}

/// Our features of one case against the file's, into the report: the largest
/// differences, the available-action mismatches and the first mismatch of any kind.
fn compare_case(
    report: &mut MapReport,
    layout: &FeatureLayout,
    ci: usize,
    case: &VectorCase,
    out: &Features,
) {
    let first = &mut report.first_mismatch;
    let mismatch = |what: &str, agent, index, meaning, (expected, actual)| Mismatch {
        case: ci,
        what: what.into(),
        agent,
        index,
        meaning,
        expected,
        actual,
    };
    for a in 0..layout.n_agents {
        let d = largest_diff(&case.obs[a], out.agent_obs(layout, a), first, |i, v| {
            mismatch("obs", Some(a), i, layout.describe_obs(i), v)
        });
        report.max_obs_diff = report.max_obs_diff.max(d);
        let got = out.agent_avail(layout, a);
        for (i, (&e, &g)) in case.avail_actions[a].iter().zip(got).enumerate() {
            if e != g {
                report.avail_mismatches += 1;
                let m = mismatch(
                    "avail",
                    Some(a),
                    i,
                    format!("action {i}"),
                    (e as f64, g as f64),
                );
                first.get_or_insert(m);
            }
        }
    }
    let d = largest_diff(&case.state, &out.state, first, |i, v| {
        mismatch("state", None, i, layout.describe_state(i), v)
    });
    report.max_state_diff = report.max_state_diff.max(d);
}

/// The largest |expected - ours| of two feature vectors; the first entry beyond
/// `TOLERANCE` becomes `first` (made by `mismatch` from its index and both values) if
/// no mismatch was found before it.
fn largest_diff(
    expected: &[f64],
    ours: &[f32],
    first: &mut Option<Mismatch>,
    mismatch: impl Fn(usize, (f64, f64)) -> Mismatch,
) -> f64 {
    let mut largest = 0.0f64;
    for (i, (&e, &g)) in expected.iter().zip(ours).enumerate() {
        let d = (e - g as f64).abs();
        largest = largest.max(d);
        if d > TOLERANCE && first.is_none() {
            *first = Some(mismatch(i, (e, g as f64)));
        }
    }
    largest
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unknown_map_and_malformed_file_are_clear_errors() {
        assert!(parse("{not json").unwrap_err().contains("malformed"));
        let f = parse(r#"{"maps":{"nope":{"n_agents":1,"n_enemies":1,"n_actions":7,"obs_shape":1,"state_shape":1,"cases":[]}}}"#).unwrap();
        assert!(check(&f).unwrap_err().contains("unknown map 'nope'"));
        let f = parse(r#"{"maps":{"3m":{"n_agents":3,"n_enemies":3,"n_actions":9,"obs_shape":31,"state_shape":48,"cases":[]}}}"#).unwrap();
        assert!(check(&f).unwrap_err().contains("differ"));
    }

    #[test]
    fn a_file_with_nothing_to_compare_is_an_error() {
        let none = parse(r#"{"maps":{}}"#).unwrap();
        assert!(check(&none).unwrap_err().contains("holds no maps"));
        let info = crate::arena::Env::new(
            map_by_name("3m").unwrap(),
            crate::arena::EnvConfig::default(),
        )
        .info();
        let empty = parse(&format!(
            r#"{{"maps":{{"3m":{{"n_agents":{},"n_enemies":3,"n_actions":{},"obs_shape":{},"state_shape":{},"cases":[]}}}}}}"#,
            info.n_agents, info.n_actions, info.obs_shape, info.state_shape
        ))
        .unwrap();
        assert!(check(&empty).unwrap_err().contains("has no cases"));
    }
}
