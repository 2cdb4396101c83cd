//! Battles as Rerun entities: one point per unit (`battle/allies/3`, `battle/enemies/0`)
//! with its type's radius, team colour and a label; health and shield bars; attack lines,
//! healing beams and splash circles for the step; deaths clear the unit's entity.

use crate::arena::maps::ObstacleKind;
use crate::arena::sim::{Event, Team, Unit};
use crate::arena::{Env, StepResult};
use rerun::RecordingStream;

pub const ALLY_COLOR: [u8; 4] = [66, 133, 244, 255];
pub const ENEMY_COLOR: [u8; 4] = [219, 68, 55, 255];
const HEALTH_COLOR: [u8; 4] = [52, 168, 83, 255];
const SHIELD_COLOR: [u8; 4] = [80, 200, 255, 255];
const BEAM_COLOR: [u8; 4] = [120, 255, 120, 200];
const SPLASH_COLOR: [u8; 4] = [255, 170, 0, 120];

/// Battles with more units than this show unit labels on hover only.
pub const MAX_LABELLED_UNITS: usize = 12;

/// Timelines battles are logged on.
pub const GAME_STEP: &str = "game_step";
pub const EPISODE: &str = "episode";
pub const ENV_STEP: &str = "env_step";

pub fn unit_path(team: Team, index: usize) -> String {
    match team {
        Team::Ally => format!("battle/allies/{index}"),
        Team::Enemy => format!("battle/enemies/{index}"),
    }
}

/// Index of a global unit within its team.
fn team_index(env: &Env, i: usize) -> (Team, usize) {
    let na = env.n_agents();
    if i < na {
        (Team::Ally, i)
    } else {
        (Team::Enemy, i - na)
    }
}

/// A short id that does not pile up beside its neighbours: `a0` (ally 0), `e2`, with
/// hit points; the unit's type is in its entity's hover and its radius.
fn label(u: &Unit, team: Team, index: usize) -> String {
    let side = if team == Team::Ally { 'a' } else { 'e' };
    format!("{side}{index} {:.0}", u.health + u.shield)
}

/// Map bounds and terrain, static.
pub fn log_map(rec: &RecordingStream, env: &Env) -> rerun::RecordingStreamResult<()> {
    let m = env.map();
    let (w, h) = (m.map_x, m.map_y);
    rec.log_static(
        "battle/map/bounds",
        &rerun::LineStrips2D::new([[[0.0, 0.0], [w, 0.0], [w, h], [0.0, h], [0.0, 0.0]]])
            .with_colors([[160, 160, 160, 255]]),
    )?;
    if !m.terrain.is_empty() {
        let mins: Vec<[f32; 2]> = m.terrain.iter().map(|o| [o.x0, o.y0]).collect();
        let sizes: Vec<[f32; 2]> = m
            .terrain
            .iter()
            .map(|o| [o.x1 - o.x0, o.y1 - o.y0])
            .collect();
        let colors: Vec<[u8; 4]> = m
            .terrain
            .iter()
            .map(|o| match o.kind {
                ObstacleKind::Wall => [90, 90, 90, 255],
                ObstacleKind::Cliff => [140, 110, 70, 255],
            })
            .collect();
        rec.log_static(
            "battle/map/terrain",
            &rerun::Boxes2D::from_mins_and_sizes(mins, sizes).with_colors(colors),
        )?;
    }
    Ok(())
}

/// Metadata at a battle's first step: the replay tab lists battles from these.
pub fn log_battle_start(
    rec: &RecordingStream,
    episode: u64,
    difficulty: u8,
    label: &str,
) -> rerun::RecordingStreamResult<()> {
    rec.log(
        "battle/meta/episode",
        &rerun::Scalars::single(episode as f64),
    )?;
    rec.log(
        "battle/meta/difficulty",
        &rerun::Scalars::single(difficulty as f64),
    )?;
    rec.log(
        "battle/log",
        &rerun::TextLog::new(format!(
            "battle start: episode {episode}, {label} at difficulty {difficulty}"
        )),
    )
}

/// One step of a battle (the state after the step): the units, what they did, and at
/// the end the battle's outcome.
pub fn log_step(
    rec: &RecordingStream,
    env: &Env,
    result: &StepResult,
    episode_return: f64,
) -> rerun::RecordingStreamResult<()> {
    log_units(rec, env)?;
    log_events(rec, env)?;
    if result.done() {
        log_outcome(rec, result, episode_return)?;
    }
    Ok(())
}

/// Every living unit as a disc with its health and shield bars; a unit that died this
/// step is cleared (one that died earlier is gone already).
fn log_units(rec: &RecordingStream, env: &Env) -> rerun::RecordingStreamResult<()> {
    let units = env.units();
    let died: Vec<usize> = env
        .events()
        .iter()
        .filter_map(|e| match e {
            Event::Death { unit } => Some(*unit),
            _ => None,
        })
        .collect();
    for (i, u) in units.iter().enumerate() {
        let (team, idx) = team_index(env, i);
        let path = unit_path(team, idx);
        if !u.alive() {
            if died.contains(&i) {
                rec.log(path.as_str(), &rerun::Clear::recursive())?;
            }
            continue;
        }
        let color = if team == Team::Ally {
            ALLY_COLOR
        } else {
            ENEMY_COLOR
        };
        let r = u.stats().radius;
        // Labels on the canvas only where they do not pile up; on larger maps the
        // label shows on hover.
        rec.log(
            path.as_str(),
            &rerun::Points2D::new([(u.x, u.y)])
                .with_radii([r])
                .with_colors([color])
                .with_labels([label(u, team, idx)])
                .with_show_labels(units.len() <= MAX_LABELLED_UNITS),
        )?;
        rec.log(format!("{path}/bars"), &bars(u, r))?;
    }
    Ok(())
}

/// Bars above a unit: health (green) then shield (blue), width 2r at full.
fn bars(u: &Unit, r: f32) -> rerun::LineStrips2D {
    let y = u.y + r + 0.25;
    let hf = (u.health / u.health_max).clamp(0.0, 1.0);
    let mut strips = vec![vec![[u.x - r, y], [u.x - r + 2.0 * r * hf, y]]];
    let mut colors = vec![HEALTH_COLOR];
    if u.shield_max > 0.0 {
        let sf = (u.shield / u.shield_max).clamp(0.0, 1.0);
        strips.push(vec![
            [u.x - r, y + 0.15],
            [u.x - r + 2.0 * r * sf, y + 0.15],
        ]);
        colors.push(SHIELD_COLOR);
    }
    rerun::LineStrips2D::new(strips)
        .with_colors(colors)
        .with_radii([0.06])
}

/// This step's shots, heal beams and splashes (each logged every step, empty when none,
/// so the last step's lines do not linger).
fn log_events(rec: &RecordingStream, env: &Env) -> rerun::RecordingStreamResult<()> {
    let units = env.units();
    let (mut attacks, mut attack_colors, mut beams, mut splash, mut splash_r) =
        (vec![], vec![], vec![], vec![], vec![]);
    for e in env.events() {
        match *e {
            Event::Attack { from, to } => {
                let (a, b) = (&units[from], &units[to]);
                attacks.push(vec![[a.x, a.y], [b.x, b.y]]);
                attack_colors.push(if from < env.n_agents() {
                    ALLY_COLOR
                } else {
                    ENEMY_COLOR
                });
            }
            Event::Heal { from, to } => {
                let (a, b) = (&units[from], &units[to]);
                beams.push(vec![[a.x, a.y], [b.x, b.y]]);
            }
            Event::Splash { x, y, radius, .. } => {
                splash.push([x, y]);
                splash_r.push(radius);
            }
            Event::Death { .. } => {}
        }
    }
    rec.log(
        "battle/attacks",
        &rerun::LineStrips2D::new(attacks)
            .with_colors(attack_colors)
            .with_radii([0.04]),
    )?;
    rec.log(
        "battle/heals",
        &rerun::LineStrips2D::new(beams)
            .with_colors([BEAM_COLOR])
            .with_radii([0.08]),
    )?;
    rec.log(
        "battle/splash",
        &rerun::Points2D::new(splash)
            .with_radii(splash_r)
            .with_colors([SPLASH_COLOR]),
    )
}

/// The battle's end: return, won, and a line of text (units still standing stay
/// visible until the next battle clears them).
fn log_outcome(
    rec: &RecordingStream,
    result: &StepResult,
    episode_return: f64,
) -> rerun::RecordingStreamResult<()> {
    let outcome = if result.battle_won {
        "won"
    } else if result.terminated {
        "lost"
    } else {
        "timeout"
    };
    rec.log(
        "battle/meta/return",
        &rerun::Scalars::single(episode_return),
    )?;
    rec.log(
        "battle/meta/won",
        &rerun::Scalars::single(f64::from(u8::from(result.battle_won))),
    )?;
    rec.log(
        "battle/outcome",
        &rerun::TextDocument::new(format!(
            "{outcome} after {} steps, return {episode_return:.2} ({} allies and {} enemies dead)",
            result.episode_step, result.dead_allies, result.dead_enemies
        )),
    )?;
    rec.log(
        "battle/log",
        &rerun::TextLog::new(format!("battle end: {outcome}, return {episode_return:.2}")),
    )
}

/// Remove every unit of the previous battle.
pub fn clear_units(rec: &RecordingStream) -> rerun::RecordingStreamResult<()> {
    rec.log("battle/allies", &rerun::Clear::recursive())?;
    rec.log("battle/enemies", &rerun::Clear::recursive())
}
