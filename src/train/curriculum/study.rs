//! Does FlexDiff do what the paper claims? Synthetic evaluation streams with the binomial
//! noise of K = 32 episodes per cycle, fed to each preset. Pure: no tensors or I/O.
//!
//! Streams: a mastered plateau (w = 0.9), a steady rise 0 -> 1 over 60 cycles (then 1),
//! a collapse 0.9 -> 0.2, pure noise around 0.5, a toy learner whose win rate
//! depends on the level the scheduler sets and which improves while it trains, and a
//! ceiling: 0.9 up to level 7 and nothing above it (what 8m cl-marl met at level 8), and
//! the same ceiling with a learner that forgets: training at a level it never wins erodes
//! its skill, so staying above the ceiling costs the level-7 test win rate (what 8m
//! cl-marl seed 3 lost: 1.00 -> 0.19 at level 7 while stuck at 8).

use crate::train::curriculum::flexdiff::{Decision, FlexDiffConfig, FlexDiffState, step};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

pub const EPISODES_PER_CYCLE: u32 = 32;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Stream {
    Plateau,
    Rise,
    Collapse,
    Noise,
    ToyLearner,
    Ceiling,
    Forgetting,
}

impl Stream {
    pub const ALL: [Stream; 7] = [
        Stream::Plateau,
        Stream::Rise,
        Stream::Collapse,
        Stream::Noise,
        Stream::ToyLearner,
        Stream::Ceiling,
        Stream::Forgetting,
    ];

    /// The ceiling stream's highest winnable level.
    pub const CEILING: u8 = 7;

    pub fn cycles(self) -> usize {
        match self {
            Stream::Plateau | Stream::Noise => 1000,
            Stream::Rise => 200,
            Stream::Collapse => 200,
            Stream::ToyLearner | Stream::Ceiling | Stream::Forgetting => 600,
        }
    }

    /// When the collapse happens.
    pub const COLLAPSE_AT: usize = 100;

    /// The cycles at the end over which the forgetting stream's level-7 test is averaged.
    pub const LATE_CYCLES: usize = 100;
}

/// One cycle's observation: K binomial episodes at win probability p; the normalised
/// return follows the win rate (0.2 + 0.75 w) with a little noise of its own.
fn observe(p: f64, rng: &mut ChaCha8Rng) -> (f64, f64) {
    let wins = (0..EPISODES_PER_CYCLE)
        .filter(|_| rng.random::<f64>() < p)
        .count();
    let w = wins as f64 / EPISODES_PER_CYCLE as f64;
    let noise: f64 = (rng.random::<f64>() - 0.5) * 0.06;
    (w, (0.2 + 0.75 * w + noise).clamp(0.0, 1.0))
}

/// The toy learner: skill s in level units, win probability at level d is
/// 1 / (1 + exp(-3 (s - d))); each cycle the skill grows by 0.02, faster (0.04) while the
/// level is within one of the skill (it learns at its level), capped at 10.5.
fn toy_win_prob(skill: f64, d: u8) -> f64 {
    1.0 / (1.0 + (-3.0 * (skill - d as f64)).exp())
}

/// The toy learner's growth for one cycle at level d.
fn toy_growth(skill: f64, d: u8) -> f64 {
    if (skill - d as f64).abs() <= 1.0 {
        0.04
    } else {
        0.02
    }
}

/// The forgetting learner: the toy learner up to the ceiling (skill capped at
/// `FORGET_CAP`, level 7 won 0.86 of the time), no wins above it, and each cycle trained
/// there costs `FORGET_RATE` of skill (floor: the starting skill).
const FORGET_CAP: f64 = 7.6;
const FORGET_RATE: f64 = 0.03;
const START_SKILL: f64 = 4.0;

fn forgetting_win_prob(skill: f64, d: u8) -> f64 {
    if d <= Stream::CEILING {
        toy_win_prob(skill, d)
    } else {
        0.0
    }
}

fn forgetting_skill(skill: f64, d: u8) -> f64 {
    if d <= Stream::CEILING {
        (skill + toy_growth(skill, d)).min(FORGET_CAP)
    } else {
        (skill - FORGET_RATE).max(START_SKILL)
    }
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Trace {
    pub difficulty: Vec<u8>,
    pub momentum: Vec<f64>,
    pub promotions: Vec<usize>,
    pub demotions: Vec<usize>,
    /// The win probability at the test level 7 after each cycle (exact, no sampling), for
    /// the streams with a learner; empty for the others.
    pub test7: Vec<f64>,
}

pub fn run(cfg: &FlexDiffConfig, stream: Stream, seed: u64) -> Trace {
    let mut rng = ChaCha8Rng::seed_from_u64(seed.wrapping_mul(31) ^ stream as u64);
    let mut st = FlexDiffState::new(cfg);
    let mut trace = Trace {
        difficulty: vec![],
        momentum: vec![],
        promotions: vec![],
        demotions: vec![],
        test7: vec![],
    };
    let mut skill = START_SKILL;
    for i in 0..stream.cycles() {
        let d = st.effective_difficulty();
        let p = match stream {
            Stream::Plateau => 0.9,
            Stream::Rise => (i as f64 / 60.0).min(1.0),
            Stream::Collapse => {
                if i < Stream::COLLAPSE_AT {
                    0.9
                } else {
                    0.2
                }
            }
            Stream::Noise => 0.5,
            Stream::ToyLearner => toy_win_prob(skill, d),
            Stream::Forgetting => forgetting_win_prob(skill, d),
            Stream::Ceiling => {
                if d <= Stream::CEILING {
                    0.9
                } else {
                    0.0
                }
            }
        };
        let (w, r) = observe(p, &mut rng);
        let (s, rep) = step(cfg, &st, i as u64, w, r);
        st = s;
        match rep.decision {
            Decision::Promote => trace.promotions.push(i),
            Decision::Demote => trace.demotions.push(i),
            _ => {}
        }
        trace.difficulty.push(rep.difficulty);
        trace.momentum.push(rep.momentum);
        match stream {
            Stream::ToyLearner => {
                skill = (skill + toy_growth(skill, d)).min(10.5);
                trace.test7.push(toy_win_prob(skill, 7));
            }
            Stream::Forgetting => {
                skill = forgetting_skill(skill, d);
                trace.test7.push(forgetting_win_prob(skill, 7));
            }
            _ => {}
        }
    }
    trace
}

/// Aggregates over seeds for one preset and stream.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StudyRow {
    pub preset: String,
    pub stream: Stream,
    pub seeds: usize,
    pub cycles: usize,
    pub promotions_mean: f64,
    pub demotions_mean: f64,
    /// Median cycle of the first promotion (None: no seed promoted).
    pub first_promotion_median: Option<f64>,
    /// Collapse: median cycles from the collapse to the first demotion after it.
    pub demotion_delay_median: Option<f64>,
    /// Switches per 1,000 cycles (the false-switch rate on plateau/noise streams).
    pub switches_per_1000: f64,
    pub max_momentum: f64,
    pub final_difficulty_mean: f64,
    /// Toy and forgetting learners: median cycle at which level 7 is first reached.
    pub reach7_median: Option<f64>,
    /// Ceiling and forgetting: the share of cycles spent above the highest winnable level.
    pub above_ceiling_share: Option<f64>,
    /// Forgetting: the mean level-7 test win probability over the last `LATE_CYCLES`.
    pub test7_late: Option<f64>,
}

/// The median, None for no values.
fn median(v: Vec<f64>) -> Option<f64> {
    clmarl_core::stats::median_if_any(&v)
}

pub fn study(preset: &str, cfg: &FlexDiffConfig, stream: Stream, seeds: usize) -> StudyRow {
    let traces: Vec<Trace> = (0..seeds as u64).map(|s| run(cfg, stream, s)).collect();
    let n = seeds as f64;
    let cycles = stream.cycles();
    let switches: usize = traces
        .iter()
        .map(|t| t.promotions.len() + t.demotions.len())
        .sum();
    StudyRow {
        preset: preset.to_string(),
        stream,
        seeds,
        cycles,
        promotions_mean: traces
            .iter()
            .map(|t| t.promotions.len() as f64)
            .sum::<f64>()
            / n,
        demotions_mean: traces.iter().map(|t| t.demotions.len() as f64).sum::<f64>() / n,
        first_promotion_median: median(
            traces
                .iter()
                .filter_map(|t| t.promotions.first().map(|&c| c as f64))
                .collect(),
        ),
        demotion_delay_median: (stream == Stream::Collapse)
            .then(|| {
                median(
                    traces
                        .iter()
                        .filter_map(|t| t.demotions.iter().find(|&&c| c >= Stream::COLLAPSE_AT))
                        .map(|&c| (c - Stream::COLLAPSE_AT) as f64)
                        .collect(),
                )
            })
            .flatten(),
        switches_per_1000: switches as f64 / n * 1000.0 / cycles as f64,
        max_momentum: traces
            .iter()
            .flat_map(|t| t.momentum.iter().copied())
            .fold(f64::NEG_INFINITY, f64::max),
        final_difficulty_mean: traces
            .iter()
            .map(|t| *t.difficulty.last().unwrap_or(&0) as f64)
            .sum::<f64>()
            / n,
        reach7_median: matches!(stream, Stream::ToyLearner | Stream::Forgetting)
            .then(|| {
                median(
                    traces
                        .iter()
                        .filter_map(|t| t.difficulty.iter().position(|&d| d >= 7).map(|c| c as f64))
                        .collect(),
                )
            })
            .flatten(),
        above_ceiling_share: matches!(stream, Stream::Ceiling | Stream::Forgetting).then(|| {
            let above: usize = traces
                .iter()
                .map(|t| {
                    t.difficulty
                        .iter()
                        .filter(|&&d| d > Stream::CEILING)
                        .count()
                })
                .sum();
            above as f64 / (n * cycles as f64)
        }),
        test7_late: (stream == Stream::Forgetting).then(|| {
            let late: f64 = traces
                .iter()
                .map(|t| {
                    t.test7[t.test7.len() - Stream::LATE_CYCLES..]
                        .iter()
                        .sum::<f64>()
                })
                .sum();
            late / (n * Stream::LATE_CYCLES as f64)
        }),
    }
}

/// The whole table: every preset on every stream.
pub fn table(seeds: usize) -> Vec<StudyRow> {
    let presets = [
        ("paper", FlexDiffConfig::paper()),
        ("reference-code", FlexDiffConfig::reference_code()),
        ("calibrated", FlexDiffConfig::calibrated()),
    ];
    let mut rows = vec![];
    for (name, cfg) in &presets {
        for s in Stream::ALL {
            rows.push(study(name, cfg, s, seeds));
        }
    }
    rows
}
