//! Battles read back from a recording as plain data (for `clmarl replay` and the
//! dashboard's replay tab, which draws them without the Rerun viewer).

use crate::arena::sim::Team;
use crate::viz::battle::GAME_STEP;
use crate::viz::read::Recording;
use rerun::components::{Position2D, Radius, Scalar};
use std::collections::BTreeMap;

#[derive(Debug, Clone, PartialEq)]
pub struct ReplayUnit {
    pub team: Team,
    pub index: usize,
    pub x: f32,
    pub y: f32,
    pub radius: f32,
}

#[derive(Debug, Clone, PartialEq)]
pub struct ReplayFrame {
    pub game_step: i64,
    /// Units alive at this step (a unit is logged every step while it lives).
    pub units: Vec<ReplayUnit>,
}

#[derive(Debug, Clone, PartialEq)]
pub struct ReplayBattle {
    pub episode: u64,
    pub difficulty: u8,
    pub won: Option<bool>,
    pub episode_return: Option<f64>,
    pub frames: Vec<ReplayFrame>,
}

impl ReplayBattle {
    pub fn outcome(&self) -> &'static str {
        match self.won {
            Some(true) => "won",
            Some(false) => "not won",
            None => "unfinished",
        }
    }
}

fn scalar_rows(rec: &Recording, entity: &str) -> Vec<(i64, f64)> {
    rec.component_rows::<Scalar>(
        entity,
        GAME_STEP,
        rerun::Scalars::descriptor_scalars().component,
    )
    .into_iter()
    .filter_map(|(t, v)| v.first().map(|s| (t, s.0.0)))
    .collect()
}

fn parse_unit_path(path: &str) -> Option<(Team, usize)> {
    let rest = path.strip_prefix("/battle/")?;
    let (team, idx) = rest.split_once('/')?;
    let team = match team {
        "allies" => Team::Ally,
        "enemies" => Team::Enemy,
        _ => return None,
    };
    Some((team, idx.parse().ok()?))
}

/// Every battle in the recording, in order.
pub fn battles(rec: &Recording) -> Vec<ReplayBattle> {
    let starts = scalar_rows(rec, "/battle/meta/episode");
    let difficulty: BTreeMap<i64, f64> = scalar_rows(rec, "/battle/meta/difficulty")
        .into_iter()
        .collect();
    let returns = scalar_rows(rec, "/battle/meta/return");
    let wins = scalar_rows(rec, "/battle/meta/won");
    let mut by_step: BTreeMap<i64, Vec<ReplayUnit>> = BTreeMap::new();
    let positions = rerun::Points2D::descriptor_positions().component;
    let radii = rerun::Points2D::descriptor_radii().component;
    for path in rec.entity_paths() {
        let Some((team, index)) = parse_unit_path(&path) else {
            continue;
        };
        let rs: BTreeMap<i64, f32> = rec
            .component_rows::<Radius>(&path, GAME_STEP, radii)
            .into_iter()
            .filter_map(|(t, v)| v.first().map(|r| (t, r.0.0)))
            .collect();
        for (t, ps) in rec.component_rows::<Position2D>(&path, GAME_STEP, positions) {
            if let Some(p) = ps.first() {
                by_step.entry(t).or_default().push(ReplayUnit {
                    team,
                    index,
                    x: p.x(),
                    y: p.y(),
                    radius: rs.get(&t).copied().unwrap_or(0.5),
                });
            }
        }
    }
    let mut out = vec![];
    for (k, &(t0, ep)) in starts.iter().enumerate() {
        let t1 = starts.get(k + 1).map_or(i64::MAX, |s| s.0);
        let in_range = |t: &i64| *t >= t0 && *t < t1;
        let mut frames: Vec<ReplayFrame> = by_step
            .range(t0..t1)
            .map(|(&t, us)| {
                let mut units = us.clone();
                units.sort_by_key(|u| (u.team == Team::Enemy, u.index));
                ReplayFrame {
                    game_step: t,
                    units,
                }
            })
            .collect();
        frames.sort_by_key(|f| f.game_step);
        out.push(ReplayBattle {
            episode: ep as u64,
            difficulty: difficulty.get(&t0).copied().unwrap_or(0.0) as u8,
            won: wins
                .iter()
                .find(|(t, _)| in_range(t))
                .map(|(_, w)| *w > 0.5),
            episode_return: returns.iter().find(|(t, _)| in_range(t)).map(|(_, r)| *r),
            frames,
        });
    }
    out
}
