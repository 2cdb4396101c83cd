//! The opponent's ten difficulty levels, as data.
//!
//! SC2's built-in AI levels barely change micro (SMAC's maintainers saw no difference
//! between 7 and 10), so a curriculum over them has no lever. Ours change the game for
//! real. Level 7, the test level, plays like the opponent on SMAC's maps (attack-move
//! toward the agents, acquire the nearest attacker, keep it, no coordinated focus fire,
//! no kiting), so results at 7 stay comparable with SMAC's. The levels around it come
//! in ladders. From v3 on they keep level 7's behaviour everywhere and move one lever,
//! how often a shot lands (the agents' below 7, the enemy's above), because behaviours a
//! trained policy never met play as a different game, not a harder one; from v5 on, below
//! 7 a game never sits in the stalemate SMAC's attack-move leaves when the agents keep
//! out of sight. v6 sets the steps above 7 on policies trained on the arena's first
//! rules; v7 sets them again on SC2's documented fight mechanics, graded on policies
//! trained on those, v8 re-sets level 10, and v10, the default, sets levels 8-10 per map
//! for the maps it is graded on (v8's elsewhere). v1 (slower reactions, random targets and lapses at 1-6,
//! focus fire, global vision, kiting and stat bonuses at 8-10) and the v2 draft stay
//! selectable (docs/arena.md).

use super::mechanics::Mechanics;
use serde::{Deserialize, Serialize};
use std::fmt;

/// Which table of ten levels the opponent plays. Level 7 is the same in every ladder
/// (SMAC's opponent), so level-7 results compare across ladders.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Default, Serialize, Deserialize,
)]
#[serde(rename_all = "snake_case")]
pub enum Ladder {
    /// The first ladder: 1-4 random targets and lapses, 5-6 slower reactions, 8-10 team
    /// focus fire with global vision (a cliff for learned policies, docs/arena.md).
    V1,
    /// A draft graded for learners: 1-6 are level 7 against weaker units (the same game,
    /// easier), 8-10 add in-reach focus fire, then v1's level 8 (docs/arena.md).
    V2,
    /// Every level is level 7 (SMAC's opponent) with one lever, the agents' shots (1-6)
    /// or the enemy's (8-10) landing twice on a share of shots; its last step (80% of
    /// the enemy's shots at 10) is too big for strong 8m policies (docs/arena.md).
    V3,
    /// v3 with a smaller last step (70% of the enemy's shots land twice at 10).
    V4,
    /// v4, but below 7 an enemy that has seen no agent for 20 steps marches on them, so
    /// an easier level never ends in a stalemate that level 7 would leave standing.
    V5,
    /// v5 with smaller steps above 7 (20%, 42% and 68% of the enemy's shots land twice
    /// at 8, 9 and 10), so that no map's masters lose more than 0.4 from one level to
    /// the next; graded on policies trained on the arena's first rules (docs/arena.md).
    V6,
    /// v6's levers on SC2's documented fight mechanics (`Mechanics::SC2`, the mechanics
    /// the arena froze at) with smaller shares (60% to 5% of the agents' shots landing
    /// twice at 1-6, 5%, 14% and 22% of the enemy's at 8-10), graded on policies trained
    /// on those mechanics (docs/arena.md, "v7").
    V7,
    /// v7 with a harder level 10 (25% of the enemy's shots land twice, v7's 22%), set by
    /// the rule written before its drafts on every policy v7 was graded on and checked on
    /// new ones (docs/arena.md, "v8"); it fails no check v7 passes. No share of one lever
    /// for all maps gets 8m's masters to 0.2 at 10 without a step over 0.4 on 2s3z or
    /// 5m_vs_6m.
    V8,
    /// v8 with levels 8-10 set per map for the maps it was graded on (2s3z, 5m_vs_6m,
    /// 8m; every other map plays v8's), by the rule written before its drafts
    /// (docs/arena.md, "v10"): one share for every map could not take both 8m's and
    /// 2s3z's masters through 8-10 in steps of at most 0.4 to 0.2 at 10. A level then
    /// means the same lever on every map, set where that map's masters are graded. The
    /// default until v13: on its 46 tuning and 11 held-out policies it fails one check
    /// (one policy's level 1, as every ladder with v8's levels 1-7), v8 four.
    V10,
    /// v10 with the march of levels 1-6 counted by SC2's scan range instead of sight
    /// (`HuntCount::NoAgentInScanRange`): on SC2's mechanics the one policy v10's checks
    /// failed lost level 1 only to stalemates with the agents in the last enemy's sight
    /// and out of its reach (docs/arena.md, "v11"). Levels 7-10 are v10's, per map.
    /// Graded, it failed a check v10 passes (a policy's fights were marched on).
    V11,
    /// v10 with the march of levels 1-6 counted in steps in which no shot landed
    /// (`HuntCount::NothingLanded`): the game has stopped, whoever sees whom
    /// (docs/arena.md, "v12"). Levels 7-10 are v10's, per map. Graded, it failed a
    /// check v10 passes (the count reached 20 as a fight began).
    V12,
    /// v10 with a second way for the march of levels 1-6 to start: 20 steps in which
    /// nothing landed once something has, beside v10's 20 steps with no agent in sight
    /// (`HuntCount::SightOrStoppedFight`, docs/arena.md, "v13"). Levels 7-10 are v10's.
    /// The default for new runs: on v10's 57 policies it fails no check (v10 one, a
    /// policy's level 1 lost to stalemates that v13's march ends).
    #[default]
    V13,
}

impl Ladder {
    pub const ALL: [Ladder; 12] = [
        Ladder::V1,
        Ladder::V2,
        Ladder::V3,
        Ladder::V4,
        Ladder::V5,
        Ladder::V6,
        Ladder::V7,
        Ladder::V8,
        Ladder::V10,
        Ladder::V11,
        Ladder::V12,
        Ladder::V13,
    ];

    /// The ladder's levels on a map it sets no levels of its own for (every map but
    /// v10's three): [`Ladder::levels_on`] is what a game on a named map plays.
    pub fn levels(self) -> &'static [LevelProfile; 10] {
        match self {
            Ladder::V1 => &LEVELS,
            Ladder::V2 => &LEVELS_V2,
            Ladder::V3 => &LEVELS_V3,
            Ladder::V4 => &LEVELS_V4,
            Ladder::V5 => &LEVELS_V5,
            Ladder::V6 => &LEVELS_V6,
            Ladder::V7 => &LEVELS_V7,
            Ladder::V8 | Ladder::V10 => &LEVELS_V8,
            Ladder::V11 => &LEVELS_V11,
            Ladder::V12 => &LEVELS_V12,
            Ladder::V13 => &LEVELS_V13,
        }
    }

    /// The levels a game on `map` plays on this ladder.
    pub fn levels_on(self, map: &str) -> &'static [LevelProfile; 10] {
        match self {
            Ladder::V10 => per_map(&LEVELS_V10_PER_MAP, map).unwrap_or(self.levels()),
            Ladder::V11 => per_map(&LEVELS_V11_PER_MAP, map).unwrap_or(self.levels()),
            Ladder::V12 => per_map(&LEVELS_V12_PER_MAP, map).unwrap_or(self.levels()),
            Ladder::V13 => per_map(&LEVELS_V13_PER_MAP, map).unwrap_or(self.levels()),
            _ => self.levels(),
        }
    }

    /// The fight mechanics the ladder's levels were graded on: a level other than 7
    /// means what its grading says only on these (v1-v6 on the arena's first rules).
    pub fn graded_on(self) -> Mechanics {
        match self {
            Ladder::V1 | Ladder::V2 | Ladder::V3 | Ladder::V4 | Ladder::V5 | Ladder::V6 => {
                Mechanics::default()
            }
            Ladder::V7 | Ladder::V8 | Ladder::V10 | Ladder::V11 | Ladder::V12 | Ladder::V13 => {
                Mechanics::SC2
            }
        }
    }
}

impl fmt::Display for Ladder {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Ladder::V1 => "v1",
            Ladder::V2 => "v2",
            Ladder::V3 => "v3",
            Ladder::V4 => "v4",
            Ladder::V5 => "v5",
            Ladder::V6 => "v6",
            Ladder::V7 => "v7",
            Ladder::V8 => "v8",
            Ladder::V10 => "v10",
            Ladder::V11 => "v11",
            Ladder::V12 => "v12",
            Ladder::V13 => "v13",
        })
    }
}

impl std::str::FromStr for Ladder {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "v1" => Ok(Ladder::V1),
            "v2" => Ok(Ladder::V2),
            "v3" => Ok(Ladder::V3),
            "v4" => Ok(Ladder::V4),
            "v5" => Ok(Ladder::V5),
            "v6" => Ok(Ladder::V6),
            "v7" => Ok(Ladder::V7),
            "v8" => Ok(Ladder::V8),
            "v10" => Ok(Ladder::V10),
            "v11" => Ok(Ladder::V11),
            "v12" => Ok(Ladder::V12),
            "v13" => Ok(Ladder::V13),
            "v9" => Err(
                "unknown ladder 'v9': v9 was drafted and not frozen (docs/arena.md, \"v9\"); use v1 to v8 or v10 to v13"
                    .to_string(),
            ),
            other => Err(format!(
                "unknown ladder '{other}': use v1 to v8 or v10 to v13"
            )),
        }
    }
}

/// A validated difficulty level, 1..=10 (read back from JSON through the same check).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(try_from = "i64")]
pub struct Difficulty(u8);

/// SMAC's default level, 7.
impl Default for Difficulty {
    fn default() -> Difficulty {
        Difficulty::TEST
    }
}

impl TryFrom<i64> for Difficulty {
    type Error = DifficultyError;
    fn try_from(level: i64) -> Result<Difficulty, DifficultyError> {
        Difficulty::new(level)
    }
}

#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DifficultyError(pub i64);

impl fmt::Display for DifficultyError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "difficulty {} is out of range: levels are 1 (VeryEasy) to 10 (CheatInsane), 7 is SMAC's default",
            self.0
        )
    }
}

impl std::error::Error for DifficultyError {}

/// Levels named on a command line: `7`, `6-8`, `1,7,10`, `all`, or a mix (`1-3,7`).
/// Sorted and without repeats, so a table over them reads from easy to hard.
pub fn parse_levels(spec: &str) -> Result<Vec<Difficulty>, String> {
    let level = |t: &str| -> Result<Difficulty, String> {
        t.parse()
            .map_err(|e| format!("{e} (a list of levels reads e.g. 7, 6-8, 1,7,10 or all)"))
    };
    let mut out = Vec::new();
    for part in spec.split(',') {
        let part = part.trim();
        if part == "all" {
            out.extend(Difficulty::all());
        } else if part.starts_with('-') {
            return Err(format!(
                "difficulty {part} is out of range: levels are 1-10 (a list of levels reads e.g. 7, 6-8, 1,7,10 or all)"
            ));
        } else if let Some((a, b)) = part.split_once('-') {
            let (a, b) = (level(a)?, level(b)?);
            if a > b {
                return Err(format!("'{part}': a range goes from the easier level up"));
            }
            out.extend((a.0..=b.0).map(Difficulty));
        } else {
            out.push(level(part)?);
        }
    }
    out.sort();
    out.dedup();
    Ok(out)
}

impl Difficulty {
    pub const MIN: Difficulty = Difficulty(1);
    pub const MAX: Difficulty = Difficulty(10);
    /// SMAC's default and the project's fixed test level.
    pub const TEST: Difficulty = Difficulty(7);

    pub fn new(level: i64) -> Result<Difficulty, DifficultyError> {
        if (1..=10).contains(&level) {
            Ok(Difficulty(level as u8))
        } else {
            Err(DifficultyError(level))
        }
    }

    pub fn level(self) -> u8 {
        self.0
    }

    pub fn all() -> impl Iterator<Item = Difficulty> {
        (1..=10).map(Difficulty)
    }

    /// The level on the first ladder (v1).
    pub fn profile(self) -> &'static LevelProfile {
        self.profile_on(Ladder::V1)
    }

    /// The level on a ladder's table for maps it sets no levels of its own for.
    pub fn profile_on(self, ladder: Ladder) -> &'static LevelProfile {
        &ladder.levels()[self.0 as usize - 1]
    }

    /// The level a game on `map` plays on `ladder`.
    pub fn profile_on_map(self, ladder: Ladder, map: &str) -> &'static LevelProfile {
        &ladder.levels_on(map)[self.0 as usize - 1]
    }

    /// SC2's names for the API difficulty levels.
    pub fn name(self) -> &'static str {
        self.profile().name
    }
}

impl fmt::Display for Difficulty {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.0)
    }
}

impl std::str::FromStr for Difficulty {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let v: i64 = s
            .trim()
            .parse()
            .map_err(|_| format!("difficulty '{s}' is not a number between 1 and 10"))?;
        Difficulty::new(v).map_err(|e| e.to_string())
    }
}

/// How an enemy unit picks a target among the agents it can engage.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum TargetRule {
    /// Uniformly random among candidates (spreads damage: weak).
    Random,
    /// The nearest candidate, kept until it dies or escapes (SMAC's attack-move).
    Nearest,
    /// The team picks one target for everyone who can reach it: healers first, then the
    /// highest damage per remaining hit point, then the lowest health.
    FocusThreat,
}

/// What one level does.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct LevelProfile {
    pub level: u8,
    pub name: &'static str,
    /// Steps a unit waits, after the start or after its target dies, before it engages
    /// again.
    pub reaction_delay: u32,
    pub target_rule: TargetRule,
    /// Probability per step that a unit lapses (holds still, does not fire).
    pub lapse: f64,
    /// Ranged units step back while their weapon reloads, and badly hurt units retreat
    /// behind healthy friends.
    pub kite: bool,
    /// Multiplier on the opponent's health, shields and damage ("resources").
    pub stat_bonus: f32,
    /// Per unit and step: the probability of playing v1's focus fire (the team's target
    /// in reach, else chase the nearest agent wherever it is: v1's "global vision"), on
    /// levels that attack-move otherwise.
    pub chase_focus: f64,
    /// Per unit and step (when not chasing): the probability of firing at the team's
    /// focus target when it is in reach.
    pub reach_focus: f64,
    /// Expected landings of an enemy shot: below 1 that share of shots lands (the rest
    /// miss), above 1 every shot lands and the excess is the chance of landing twice.
    /// Drawn per shot, so the enemy's damage moves in steps of any size, not in the
    /// whole shots a kill takes (45 marine health at 6 damage is 8 shots at 95-100%).
    pub hits_per_shot: f32,
    /// The same for the agents' shots: above 1 the enemy dies sooner while it still
    /// deals the damage of level 7.
    pub ally_hits_per_shot: f32,
    /// When no living agent has been in any enemy's sight for this many steps, the
    /// enemy marches on the nearest agents for the rest of the episode. SMAC's
    /// attack-move stops at the agents' start, so agents that keep away (a lone enemy
    /// left after a won fight, a team that ran) otherwise stand off to the time limit;
    /// below 7 that stalemate would make an easier level lose games level 7 also times
    /// out on. `None`: never (level 7 and every level of v1-v4).
    pub hunt_after_unseen: Option<u32>,
    /// What keeps the march's count at zero: an agent in an enemy's sight (v5-v10),
    /// within the range at which an enemy would acquire it (v11), a shot landing (v12),
    /// or both an agent in sight and, once the fight began, a shot landing (v13).
    pub hunt_counts: HuntCount,
    pub summary: &'static str,
}

/// The steps that count toward the march of levels 1-6 (`hunt_after_unseen`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum HuntCount {
    /// Steps with no living agent in any living enemy's sight (v5's rule, set on the
    /// first rules).
    NoAgentInSight,
    /// Steps with no living agent within any armed enemy's scan range
    /// (`Mechanics::scan_range`): on SC2's mechanics an enemy acquires only within
    /// 6.25 (marines), inside its sight of 9, so agents standing off in sight and out of
    /// reach leave a stalemate the sight rule never counts (v11; docs/arena.md).
    NoAgentInScanRange,
    /// Steps in which no unit of either side lost health or shields: no shot landed, so
    /// the game has stopped whoever sees whom (v12; docs/arena.md).
    NothingLanded,
    /// Either count: steps with no living agent in any living enemy's sight, or steps in
    /// which nothing landed once something has (a fight that began and stopped; the
    /// approach before the first shot never counts). v13; docs/arena.md.
    SightOrStoppedFight,
}

// One row of the ladder table below; positional so the table reads as a table.
#[allow(clippy::too_many_arguments)]
const fn level(
    level: u8,
    name: &'static str,
    reaction_delay: u32,
    target_rule: TargetRule,
    lapse: f64,
    kite: bool,
    stat_bonus: f32,
    (chase_focus, reach_focus): (f64, f64),
    summary: &'static str,
) -> LevelProfile {
    LevelProfile {
        level,
        name,
        reaction_delay,
        target_rule,
        lapse,
        kite,
        stat_bonus,
        chase_focus,
        reach_focus,
        hits_per_shot: 1.0,
        ally_hits_per_shot: 1.0,
        hunt_after_unseen: None,
        hunt_counts: HuntCount::NoAgentInSight,
        summary,
    }
}

/// A v3 row: level 7 exactly, with the agents' and the enemy's shots landing
/// `ally_hits` and `enemy_hits` times per shot in expectation.
const fn level7_landing(
    level: u8,
    name: &'static str,
    (ally_hits, enemy_hits): (f32, f32),
    summary: &'static str,
) -> LevelProfile {
    let mut p = LEVELS[6];
    p.level = level;
    p.name = name;
    p.ally_hits_per_shot = ally_hits;
    p.hits_per_shot = enemy_hits;
    p.summary = summary;
    p
}

use TargetRule::*;

#[rustfmt::skip]
pub static LEVELS: [LevelProfile; 10] = [
    level(1, "VeryEasy", 4, Random, 0.30, false, 1.0, (0.0, 0.0), "slow to react, random targets, often idle"),
    level(2, "Easy", 3, Random, 0.20, false, 1.0, (0.0, 0.0), "slow, random targets, sometimes idle"),
    level(3, "Medium", 3, Random, 0.10, false, 1.0, (0.0, 0.0), "random targets, occasional lapses"),
    level(4, "MediumHard", 2, Random, 0.05, false, 1.0, (0.0, 0.0), "random targets, quicker"),
    level(5, "Hard", 2, Nearest, 0.0, false, 1.0, (0.0, 0.0), "attack-move to nearest, 2-step reactions"),
    level(6, "Harder", 1, Nearest, 0.0, false, 1.0, (0.0, 0.0), "attack-move to nearest, 1-step reactions"),
    level(7, "VeryHard", 0, Nearest, 0.0, false, 1.0, (0.0, 0.0), "SMAC's opponent: attack-move, nearest attacker, keep target"),
    level(8, "CheatVision", 0, FocusThreat, 0.0, false, 1.0, (1.0, 0.0), "global vision, coordinated focus fire by threat"),
    level(9, "CheatMoney", 0, FocusThreat, 0.0, true, 1.1, (1.0, 0.0), "focus fire, kiting and retreat, +10% stats"),
    level(10, "CheatInsane", 0, FocusThreat, 0.0, true, 1.25, (1.0, 0.0), "focus fire, kiting and retreat, +25% stats"),
];

/// The second ladder, a draft (docs/arena.md has what it does to trained policies and
/// why it is not the default yet). Below 7: SMAC's opponent (nearest target, kept, no
/// delay, no lapses) with weaker units, so an easier level is the same game with less
/// at stake. Above 7 it adds, one at a time, the two behaviours trained policies are
/// measured to break on: firing at the team's focus target when it is in reach (the
/// hard 5m_vs_6m policies), on 3% of a unit's steps at 8 and 30% at 9; then, at 10, the
/// focus fire of v1's level 8, which chases its target (what the 8m policies break on).
#[rustfmt::skip]
pub static LEVELS_V2: [LevelProfile; 10] = [
    level(1, "VeryEasy", 0, Nearest, 0.0, false, 0.6, (0.0, 0.0), "level 7 against units at 60% health, shields and damage"),
    level(2, "Easy", 0, Nearest, 0.0, false, 0.7, (0.0, 0.0), "level 7 against units at 70%"),
    level(3, "Medium", 0, Nearest, 0.0, false, 0.8, (0.0, 0.0), "level 7 against units at 80%"),
    level(4, "MediumHard", 0, Nearest, 0.0, false, 0.85, (0.0, 0.0), "level 7 against units at 85%"),
    level(5, "Hard", 0, Nearest, 0.0, false, 0.9, (0.0, 0.0), "level 7 against units at 90%"),
    level(6, "Harder", 0, Nearest, 0.0, false, 0.95, (0.0, 0.0), "level 7 against units at 95%"),
    level(7, "VeryHard", 0, Nearest, 0.0, false, 1.0, (0.0, 0.0), "SMAC's opponent: attack-move, nearest attacker, keep target"),
    level(8, "CheatVision", 0, Nearest, 0.0, false, 1.0, (0.0, 0.03), "level 7, but on 3% of its steps a unit fires at the team's focus target when it is in reach"),
    level(9, "CheatMoney", 0, Nearest, 0.0, false, 1.0, (0.0, 0.3), "level 7, but on 30% of its steps a unit fires at the team's focus target when it is in reach"),
    level(10, "CheatInsane", 0, FocusThreat, 0.0, false, 1.0, (1.0, 0.0), "v1's level 8: every unit plays the team's focus fire, every step"),
];

/// The third ladder: every level is level 7 (SMAC's opponent, unchanged behaviour) with
/// one lever, how often a shot lands. Below 7 the agents' shots land twice on a share of
/// shots (the enemy dies sooner but hits as at 7, so a policy meets the fights it knows,
/// only shorter); above 7 the enemy's do. Drawn per shot, so a step can be any size.
#[rustfmt::skip]
pub static LEVELS_V3: [LevelProfile; 10] = [
    level7_landing(1, "VeryEasy", (1.8, 1.0), "level 7, but 80% of the agents' shots land twice"),
    level7_landing(2, "Easy", (1.6, 1.0), "level 7, 60% of the agents' shots land twice"),
    level7_landing(3, "Medium", (1.45, 1.0), "level 7, 45% of the agents' shots land twice"),
    level7_landing(4, "MediumHard", (1.3, 1.0), "level 7, 30% of the agents' shots land twice"),
    level7_landing(5, "Hard", (1.15, 1.0), "level 7, 15% of the agents' shots land twice"),
    level7_landing(6, "Harder", (1.07, 1.0), "level 7, 7% of the agents' shots land twice"),
    level7_landing(7, "VeryHard", (1.0, 1.0), "SMAC's opponent: attack-move, nearest attacker, keep target"),
    level7_landing(8, "CheatVision", (1.0, 1.25), "level 7, but 25% of the enemy's shots land twice"),
    level7_landing(9, "CheatMoney", (1.0, 1.45), "level 7, 45% of the enemy's shots land twice"),
    level7_landing(10, "CheatInsane", (1.0, 1.8), "level 7, 80% of the enemy's shots land twice"),
];

/// The fourth ladder: v3 with a smaller last step. Level 10's 80% put the strongest 8m
/// masters from about 0.55 at 9 to under 0.1 at 10 (a drop over the 0.4 a step may
/// take); at 70% they keep about 0.15, while 2s3z's and 5m_vs_6m's masters stay under
/// 0.1 (docs/history/arena.md, "v4").
pub static LEVELS_V4: [LevelProfile; 10] = {
    let mut t = LEVELS_V3;
    t[9] = level7_landing(
        10,
        "CheatInsane",
        (1.0, 1.7),
        "level 7, 70% of the enemy's shots land twice",
    );
    t
};

/// Steps without an agent in sight after which v5's easier levels march on the agents:
/// about a sixth of a 120-step episode (8m's limit), longer than a fight's lulls.
pub const HUNT_AFTER_UNSEEN: u32 = 20;

/// The fifth ladder: v4, but levels 1-6 break the stalemate SMAC's attack-move can
/// leave (the enemy standing at the agents' start, the agents out of sight) by marching
/// on the agents after `HUNT_AFTER_UNSEEN` steps. Levels 7-10 are v4's, row for row; a
/// fight the agents stay in plays exactly as on v4 (docs/history/arena.md, "v5").
pub static LEVELS_V5: [LevelProfile; 10] = {
    let mut t = LEVELS_V4;
    let mut i = 0;
    while i < 6 {
        t[i].hunt_after_unseen = Some(HUNT_AFTER_UNSEEN);
        i += 1;
    }
    t
};

/// The sixth ladder: v5 with smaller steps above 7. On v5 the 5m_vs_6m masters held out
/// for it lost 0.44 in median from 7 to 8 (over the 0.4 a step may take) and 2s3z's
/// 0.38; 20% / 42% / 68% of the enemy's shots landing twice at 8 / 9 / 10 take every
/// map's median down in steps of at most 0.36 to at most 0.16 at 10, on every graded
/// policy (docs/arena.md, "v6"). Levels 1-7 are v5's, row for row.
pub static LEVELS_V6: [LevelProfile; 10] = {
    let mut t = LEVELS_V5;
    t[7] = level7_landing(
        8,
        "CheatVision",
        (1.0, 1.2),
        "level 7, but 20% of the enemy's shots land twice",
    );
    t[8] = level7_landing(
        9,
        "CheatMoney",
        (1.0, 1.42),
        "level 7, 42% of the enemy's shots land twice",
    );
    t[9] = level7_landing(
        10,
        "CheatInsane",
        (1.0, 1.68),
        "level 7, 68% of the enemy's shots land twice",
    );
    t
};

/// A draft of the one lever of a ladder's levels (v3 on), graded before it becomes a
/// ladder (`clmarl grade-ladder --draft-below-7/--draft-above-7`): expected landings per
/// shot in place of the ladder's, the agents' at 1-6 and the enemy's at 8-10, and
/// optionally in-reach focus fire at 8-10 (`--draft-focus-above-7`). Never in a run's
/// config: runs play named ladders.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LevelDraft {
    pub agents_below_7: Option<[f32; 6]>,
    pub enemy_above_7: Option<[f32; 3]>,
    /// A second lever above 7: the probability per unit and step of firing at the
    /// team's focus target when it is in reach (`LevelProfile::reach_focus`) at 8-10.
    pub enemy_focus_above_7: Option<[f64; 3]>,
}

impl LevelDraft {
    /// `p` with the draft's lever where the draft sets one for its level.
    pub fn apply(&self, mut p: LevelProfile) -> LevelProfile {
        let l = p.level as usize;
        match (l, self.agents_below_7, self.enemy_above_7) {
            (1..=6, Some(a), _) => p.ally_hits_per_shot = a[l - 1],
            (8..=10, _, Some(e)) => p.hits_per_shot = e[l - 8],
            _ => {}
        }
        if let (8..=10, Some(f)) = (l, self.enemy_focus_above_7) {
            p.reach_focus = f[l - 8];
        }
        p
    }
}

/// The seventh ladder: v6's levers and stalemate rule on SC2's documented fight
/// mechanics (`Ladder::graded_on`), with smaller shares both sides of 7. Set on the
/// tuning set of policies trained on those mechanics by the rule written before any
/// grading (docs/arena.md, "v7"): v6's table put the masters' median from 0.9 at 7 to
/// 0.1-0.3 at 8, and one policy lost to timeouts at 1-3, so the agents' shares at 1-6
/// are v6's scaled by 0.75 and the enemy's at 8-10 are 5%, 14% and 22%.
#[rustfmt::skip]
pub static LEVELS_V7: [LevelProfile; 10] = {
    let mut t = [
        level7_landing(1, "VeryEasy", (1.60, 1.0), "level 7, but 60% of the agents' shots land twice"),
        level7_landing(2, "Easy", (1.45, 1.0), "level 7, 45% of the agents' shots land twice"),
        level7_landing(3, "Medium", (1.34, 1.0), "level 7, 34% of the agents' shots land twice"),
        level7_landing(4, "MediumHard", (1.22, 1.0), "level 7, 22% of the agents' shots land twice"),
        level7_landing(5, "Hard", (1.11, 1.0), "level 7, 11% of the agents' shots land twice"),
        level7_landing(6, "Harder", (1.05, 1.0), "level 7, 5% of the agents' shots land twice"),
        level7_landing(7, "VeryHard", (1.0, 1.0), "SMAC's opponent: attack-move, nearest attacker, keep target"),
        level7_landing(8, "CheatVision", (1.0, 1.05), "level 7, but 5% of the enemy's shots land twice"),
        level7_landing(9, "CheatMoney", (1.0, 1.14), "level 7, 14% of the enemy's shots land twice"),
        level7_landing(10, "CheatInsane", (1.0, 1.22), "level 7, 22% of the enemy's shots land twice"),
    ];
    let mut i = 0;
    while i < 6 {
        t[i].hunt_after_unseen = Some(HUNT_AFTER_UNSEEN);
        i += 1;
    }
    t
};

/// The eighth ladder: v7 with 25% of the enemy's shots landing twice at 10. Of the 48
/// drafts of levels 8-10 graded on v7's masters by the rule written before them
/// (docs/arena.md, "v8"), none passes every check: 8m's masters keep 0.66 at 9 where
/// 2s3z's and 5m_vs_6m's steps allow no more than 14%, and reach 0.2 at 10 only with a
/// step over 0.4. This one fails only 8m's level 10 (0.30; v7 0.35), with the smallest
/// largest step (0.39).
pub static LEVELS_V8: [LevelProfile; 10] = {
    let mut t = LEVELS_V7;
    t[9].hits_per_shot = 1.25;
    t[9].summary = "level 7, 25% of the enemy's shots land twice";
    t
};

/// v8 with the enemy's shares at 8, 9 and 10 of one map's v10 levels.
const fn v8_above_7(hits: [f32; 3], summaries: [&'static str; 3]) -> [LevelProfile; 10] {
    let mut t = LEVELS_V8;
    let mut i = 0;
    while i < 3 {
        t[7 + i].hits_per_shot = hits[i];
        t[7 + i].summary = summaries[i];
        i += 1;
    }
    t
}

/// The tenth ladder's own levels, per map: each map's drafts of levels 8-10 graded on
/// its masters among the 46 policies v8 was graded on, the smallest largest step among
/// those failing no check (docs/arena.md, "v10"; `scripts/ladder-map-drafts.py`).
#[rustfmt::skip]
pub static LEVELS_V10_PER_MAP: [(&str, [LevelProfile; 10]); 3] = [
    ("2s3z", v8_above_7([1.08, 1.14, 1.25], [
        "level 7, but 8% of the enemy's shots land twice",
        "level 7, 14% of the enemy's shots land twice",
        "level 7, 25% of the enemy's shots land twice",
    ])),
    ("5m_vs_6m", v8_above_7([1.08, 1.18, 1.40], [
        "level 7, but 8% of the enemy's shots land twice",
        "level 7, 18% of the enemy's shots land twice",
        "level 7, 40% of the enemy's shots land twice",
    ])),
    ("8m", v8_above_7([1.08, 1.18, 1.30], [
        "level 7, but 8% of the enemy's shots land twice",
        "level 7, 18% of the enemy's shots land twice",
        "level 7, 30% of the enemy's shots land twice",
    ])),
];

/// A ladder's own table for `map`, if it sets one.
fn per_map(
    tables: &'static [(&str, [LevelProfile; 10])],
    map: &str,
) -> Option<&'static [LevelProfile; 10]> {
    tables.iter().find(|(m, _)| *m == map).map(|(_, t)| t)
}

/// `t` with the march of levels 1-6 counted as `counts` says.
const fn march_counted(mut t: [LevelProfile; 10], counts: HuntCount) -> [LevelProfile; 10] {
    let mut i = 0;
    while i < 6 {
        t[i].hunt_counts = counts;
        i += 1;
    }
    t
}

/// v10's per-map tables with the march counted as `counts` says.
const fn v10_per_map_march_counted(counts: HuntCount) -> [(&'static str, [LevelProfile; 10]); 3] {
    let v10 = LEVELS_V10_PER_MAP;
    [
        (v10[0].0, march_counted(v10[0].1, counts)),
        (v10[1].0, march_counted(v10[1].1, counts)),
        (v10[2].0, march_counted(v10[2].1, counts)),
    ]
}

/// The eleventh ladder on the maps v10 sets no levels for: v8 with the march counted out
/// of scan range (docs/arena.md, "v11").
pub static LEVELS_V11: [LevelProfile; 10] = march_counted(LEVELS_V8, HuntCount::NoAgentInScanRange);

/// The eleventh ladder's own levels, per map: v10's, with the march counted out of scan
/// range.
pub static LEVELS_V11_PER_MAP: [(&str, [LevelProfile; 10]); 3] =
    v10_per_map_march_counted(HuntCount::NoAgentInScanRange);

/// The twelfth ladder on the maps v10 sets no levels for: v8 with the march counted in
/// steps in which nothing landed (docs/arena.md, "v12").
pub static LEVELS_V12: [LevelProfile; 10] = march_counted(LEVELS_V8, HuntCount::NothingLanded);

/// The twelfth ladder's own levels, per map: v10's, with the march counted in steps in
/// which nothing landed.
pub static LEVELS_V12_PER_MAP: [(&str, [LevelProfile; 10]); 3] =
    v10_per_map_march_counted(HuntCount::NothingLanded);

/// The thirteenth ladder on the maps v10 sets no levels for: v8 with the march also
/// started by a fight that stopped (docs/arena.md, "v13").
pub static LEVELS_V13: [LevelProfile; 10] =
    march_counted(LEVELS_V8, HuntCount::SightOrStoppedFight);

/// The thirteenth ladder's own levels, per map: v10's, with the march also started by a
/// fight that stopped.
pub static LEVELS_V13_PER_MAP: [(&str, [LevelProfile; 10]); 3] =
    v10_per_map_march_counted(HuntCount::SightOrStoppedFight);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn level_lists_parse_sorted_and_checked() {
        let lv = |s: &str| parse_levels(s).map(|v| v.iter().map(|d| d.level()).collect::<Vec<_>>());
        assert_eq!(lv("7"), Ok(vec![7]));
        assert_eq!(lv("6-8"), Ok(vec![6, 7, 8]));
        assert_eq!(lv("10, 1,7,7"), Ok(vec![1, 7, 10]));
        assert_eq!(lv("1-3,2-4"), Ok(vec![1, 2, 3, 4]));
        assert_eq!(lv("all").unwrap().len(), 10);
        assert!(lv("0").unwrap_err().contains("out of range"));
        assert!(lv("7-11").unwrap_err().contains("out of range"));
        assert!(lv("8-6").unwrap_err().contains("easier level up"));
        assert!(lv("seven").unwrap_err().contains("not a number"));
        assert!(lv("").unwrap_err().contains("not a number"));
        assert!(
            lv("-1")
                .unwrap_err()
                .contains("difficulty -1 is out of range")
        );
    }

    #[test]
    fn range_is_checked() {
        assert!(Difficulty::new(0).is_err());
        assert!(Difficulty::new(11).is_err());
        assert_eq!(Difficulty::new(7).unwrap(), Difficulty::TEST);
        assert!(
            "11".parse::<Difficulty>()
                .unwrap_err()
                .contains("out of range")
        );
        assert!("x".parse::<Difficulty>().is_err());
    }

    #[test]
    fn names_follow_sc2() {
        let names: Vec<_> = Difficulty::all().map(|d| d.name()).collect();
        assert_eq!(names[0], "VeryEasy");
        assert_eq!(names[6], "VeryHard");
        assert_eq!(names[9], "CheatInsane");
        for (i, p) in LEVELS.iter().enumerate() {
            assert_eq!(p.level as usize, i + 1);
        }
    }

    #[test]
    fn level_seven_is_the_same_on_every_ladder() {
        for l in Ladder::ALL {
            let (a, b) = (Difficulty::TEST.profile_on(l), Difficulty::TEST.profile());
            assert_eq!(
                (a.reaction_delay, a.target_rule, a.lapse),
                (b.reaction_delay, b.target_rule, b.lapse)
            );
            assert_eq!(
                (a.kite, a.stat_bonus, a.chase_focus),
                (b.kite, b.stat_bonus, b.chase_focus)
            );
        }
        assert_eq!("v2".parse::<Ladder>(), Ok(Ladder::V2));
        assert!(
            "v0".parse::<Ladder>()
                .unwrap_err()
                .contains("v1 to v8 or v10 to v13")
        );
        for l in Ladder::ALL {
            assert_eq!(l.to_string().parse::<Ladder>(), Ok(l));
            assert_eq!(Difficulty::TEST.profile_on(l).hunt_after_unseen, None);
        }
        // v2 below 7: one lever, the units' strength, and SMAC's own targeting.
        let v2 = Ladder::V2.levels();
        for w in v2[..7].windows(2) {
            assert!(w[0].stat_bonus < w[1].stat_bonus && w[0].target_rule == TargetRule::Nearest);
        }
        // v2's 10 is v1's 8.
        let (a, b) = (&v2[9], &LEVELS[7]);
        assert_eq!(
            (a.target_rule, a.chase_focus, a.kite),
            (b.target_rule, b.chase_focus, b.kite)
        );
        assert!(
            v2.iter()
                .all(|l| l.lapse == 0.0 && l.reaction_delay == 0 && !l.kite)
        );
        assert_eq!(v2[9].stat_bonus, LEVELS[7].stat_bonus);
    }

    #[test]
    fn v3_is_level_seven_with_one_lever() {
        let v3 = Ladder::V3.levels();
        let seven = Difficulty::TEST.profile();
        for (i, l) in v3.iter().enumerate() {
            assert_eq!(l.level as usize, i + 1);
            // Everything but the landings is level 7's.
            let mut same = *l;
            (same.level, same.name, same.summary) = (7, seven.name, seven.summary);
            (same.hits_per_shot, same.ally_hits_per_shot) = (1.0, 1.0);
            assert_eq!(same, *seven, "level {}", l.level);
        }
        // Easier below 7 (the agents' shots land more), harder above (the enemy's do).
        for w in v3[..7].windows(2) {
            assert!(w[0].ally_hits_per_shot > w[1].ally_hits_per_shot);
            assert_eq!(w[0].hits_per_shot, 1.0);
        }
        for w in v3[6..].windows(2) {
            assert!(w[0].hits_per_shot < w[1].hits_per_shot);
            assert_eq!(w[1].ally_hits_per_shot, 1.0);
        }
        assert_eq!(v3[6], LevelProfile { level: 7, ..*seven });
        // The earlier ladders never draw a landing.
        for l in LEVELS.iter().chain(LEVELS_V2.iter()) {
            assert_eq!((l.hits_per_shot, l.ally_hits_per_shot), (1.0, 1.0));
        }
    }

    #[test]
    fn v4_is_v3_with_a_smaller_last_step() {
        let (v3, v4) = (Ladder::V3.levels(), Ladder::V4.levels());
        assert_eq!(v3[..9], v4[..9]);
        assert_eq!(v4[9].hits_per_shot, 1.7);
        assert!(v4[8].hits_per_shot < v4[9].hits_per_shot);
        assert!(v4[9].hits_per_shot < v3[9].hits_per_shot);
        assert_eq!(
            LevelProfile {
                hits_per_shot: 1.0,
                summary: "",
                ..v4[9]
            },
            LevelProfile {
                hits_per_shot: 1.0,
                summary: "",
                ..v3[9]
            }
        );
    }

    #[test]
    fn v5_is_v4_with_stalemates_broken_below_seven() {
        let (v4, v5) = (Ladder::V4.levels(), Ladder::V5.levels());
        assert_eq!(v4[6..], v5[6..]);
        for (a, b) in v4[..6].iter().zip(&v5[..6]) {
            assert_eq!(b.hunt_after_unseen, Some(HUNT_AFTER_UNSEEN));
            assert_eq!(
                *a,
                LevelProfile {
                    hunt_after_unseen: None,
                    ..*b
                }
            );
        }
        for l in [&LEVELS, &LEVELS_V2, &LEVELS_V3, &LEVELS_V4] {
            assert!(l.iter().all(|p| p.hunt_after_unseen.is_none()));
        }
    }

    #[test]
    fn v6_is_v5_with_smaller_steps_above_seven() {
        let (v5, v6) = (Ladder::V5.levels(), Ladder::V6.levels());
        assert_eq!(v5[..7], v6[..7]);
        let hits: Vec<f32> = v6[6..].iter().map(|p| p.hits_per_shot).collect();
        assert_eq!(hits, [1.0, 1.2, 1.42, 1.68]);
        for (a, b) in v5[7..].iter().zip(&v6[7..]) {
            assert!(b.hits_per_shot < a.hits_per_shot);
            assert_eq!(
                *a,
                LevelProfile {
                    hits_per_shot: a.hits_per_shot,
                    summary: a.summary,
                    ..*b
                }
            );
        }
    }

    #[test]
    fn v7_is_v6_with_smaller_shares_on_sc2s_mechanics() {
        let (v6, v7) = (Ladder::V6.levels(), Ladder::V7.levels());
        let agents: Vec<f32> = v7[..7].iter().map(|p| p.ally_hits_per_shot).collect();
        assert_eq!(agents, [1.6, 1.45, 1.34, 1.22, 1.11, 1.05, 1.0]);
        let enemy: Vec<f32> = v7[6..].iter().map(|p| p.hits_per_shot).collect();
        assert_eq!(enemy, [1.0, 1.05, 1.14, 1.22]);
        // One lever each side, and v6's stalemate rule below 7: every other field is v6's.
        for (a, b) in v6.iter().zip(v7) {
            assert_eq!(
                LevelProfile {
                    hits_per_shot: b.hits_per_shot,
                    ally_hits_per_shot: b.ally_hits_per_shot,
                    summary: b.summary,
                    ..*a
                },
                *b
            );
            assert!(
                b.ally_hits_per_shot <= a.ally_hits_per_shot && b.hits_per_shot <= a.hits_per_shot
            );
        }
        assert_eq!(v6[6], v7[6]);
        assert_eq!(Ladder::V7.graded_on(), Mechanics::SC2);
        for l in &Ladder::ALL[..6] {
            assert_eq!(l.graded_on(), Mechanics::default(), "{l}");
        }
        assert_eq!("v7".parse::<Ladder>(), Ok(Ladder::V7));
        assert!("v9".parse::<Ladder>().unwrap_err().contains("not frozen"));
        assert!("v14".parse::<Ladder>().unwrap_err().contains("v10 to v13"));
    }

    #[test]
    fn v8_is_v7_with_a_harder_level_ten() {
        let (v7, v8) = (Ladder::V7.levels(), Ladder::V8.levels());
        assert_eq!(v7[..9], v8[..9]);
        assert_eq!(v8[9].hits_per_shot, 1.25);
        assert_eq!(
            LevelProfile {
                hits_per_shot: 1.22,
                summary: v7[9].summary,
                ..v8[9]
            },
            v7[9]
        );
        assert_eq!(Ladder::V8.graded_on(), Mechanics::SC2);
        assert_eq!("v8".parse::<Ladder>(), Ok(Ladder::V8));
        assert_eq!(Ladder::V8.to_string(), "v8");
    }

    #[test]
    fn v10_sets_levels_above_seven_per_map_and_plays_v8_elsewhere() {
        let v8 = Ladder::V8.levels();
        let shares = |map: &str| -> Vec<f32> {
            Ladder::V10.levels_on(map)[7..]
                .iter()
                .map(|p| p.hits_per_shot)
                .collect()
        };
        assert_eq!(shares("2s3z"), [1.08, 1.14, 1.25]);
        assert_eq!(shares("5m_vs_6m"), [1.08, 1.18, 1.40]);
        assert_eq!(shares("8m"), [1.08, 1.18, 1.30]);
        for map in ["2s3z", "5m_vs_6m", "8m"] {
            let t = Ladder::V10.levels_on(map);
            assert_eq!(t[..7], v8[..7], "{map}: levels 1-7 are v8's");
            for (a, b) in t[7..].iter().zip(&v8[7..]) {
                assert_eq!(
                    LevelProfile {
                        hits_per_shot: b.hits_per_shot,
                        summary: b.summary,
                        ..*a
                    },
                    *b,
                    "{map}: only the share of double shots differs above 7"
                );
            }
            assert!(
                t.windows(2)
                    .skip(6)
                    .all(|w| w[0].hits_per_shot < w[1].hits_per_shot)
            );
        }
        for map in ["3m", "MMM2", "protoss_5_vs_5"] {
            assert_eq!(Ladder::V10.levels_on(map), v8, "{map} plays v8's levels");
        }
        assert_eq!(Ladder::V8.levels_on("8m"), v8);
        assert_eq!(
            LEVELS_V10_PER_MAP.map(|(m, _)| m),
            ["2s3z", "5m_vs_6m", "8m"]
        );
        assert_eq!(Ladder::V10.graded_on(), Mechanics::SC2);
        assert_eq!("v10".parse::<Ladder>(), Ok(Ladder::V10));
        assert_eq!(Ladder::V10.to_string(), "v10");
        let ten = Difficulty::new(10).unwrap();
        assert_eq!(
            ten.profile_on_map(Ladder::V10, "5m_vs_6m").hits_per_shot,
            1.40
        );
        assert_eq!(ten.profile_on_map(Ladder::V10, "3m").hits_per_shot, 1.25);
    }

    #[test]
    fn v11_to_v13_are_v10_with_the_march_counted_otherwise() {
        let cases = [
            (Ladder::V11, HuntCount::NoAgentInScanRange),
            (Ladder::V12, HuntCount::NothingLanded),
            (Ladder::V13, HuntCount::SightOrStoppedFight),
        ];
        for ((ladder, below_7), map) in cases.into_iter().flat_map(|c| {
            ["2s3z", "5m_vs_6m", "8m", "3m", "MMM2", "protoss_5_vs_5"].map(|m| (c, m))
        }) {
            let (v10, v11) = (Ladder::V10.levels_on(map), ladder.levels_on(map));
            for (a, b) in v10.iter().zip(v11) {
                let counts = if b.level < 7 {
                    below_7
                } else {
                    HuntCount::NoAgentInSight
                };
                assert_eq!(b.hunt_counts, counts, "{map} level {}", b.level);
                assert_eq!(
                    *a,
                    LevelProfile {
                        hunt_counts: a.hunt_counts,
                        ..*b
                    },
                    "{map}"
                );
                assert_eq!(a.hunt_counts, HuntCount::NoAgentInSight);
            }
        }
        assert_eq!(Ladder::V11.graded_on(), Mechanics::SC2);
        assert_eq!("v11".parse::<Ladder>(), Ok(Ladder::V11));
        assert_eq!(Ladder::V11.to_string(), "v11");
        assert_eq!("v12".parse::<Ladder>(), Ok(Ladder::V12));
        assert_eq!(Ladder::V12.graded_on(), Mechanics::SC2);
        assert_eq!("v13".parse::<Ladder>(), Ok(Ladder::V13));
        assert_eq!(Ladder::V13.graded_on(), Mechanics::SC2);
        assert_eq!(Ladder::default(), Ladder::V13, "new runs play v13");
    }

    #[test]
    fn level_seven_is_smac_like() {
        let p = Difficulty::TEST.profile();
        assert_eq!(p.target_rule, TargetRule::Nearest);
        assert_eq!((p.reaction_delay, p.lapse, p.kite), (0, 0.0, false));
        assert_eq!(p.stat_bonus, 1.0);
    }
}
