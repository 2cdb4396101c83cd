//! Difficulty schedules: FlexDiff, and the baselines `fixed:D`, `threshold`, `linear:A..B`.

use crate::arena::Difficulty;
use crate::train::curriculum::flexdiff::{self, FlexDiffConfig, FlexDiffReport, FlexDiffState};
use anyhow::{Result, bail};
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Schedule {
    /// One level throughout; a pin overrides it until released. A checkpoint written
    /// before fixed schedules could be pinned holds the bare level.
    #[serde(deserialize_with = "fixed_fields")]
    Fixed {
        d: Difficulty,
        pinned: Option<Difficulty>,
    },
    /// Boxed: the config and state are far larger than the other variants.
    FlexDiff {
        cfg: Box<FlexDiffConfig>,
        state: Box<FlexDiffState>,
    },
    /// The authors' "fixed" mode: +1 whenever the cycle's win rate exceeds `threshold`.
    Threshold {
        threshold: f64,
        d: Difficulty,
        d_max: Difficulty,
        pinned: Option<Difficulty>,
    },
    /// A hand-made curriculum from `a` to `b`, evenly over `cycles` evaluations.
    Linear {
        a: Difficulty,
        b: Difficulty,
        cycles: u64,
        index: u64,
        pinned: Option<Difficulty>,
    },
}

type FixedFields = (Difficulty, Option<Difficulty>);

fn fixed_fields<'de, D: serde::Deserializer<'de>>(de: D) -> Result<FixedFields, D::Error> {
    #[derive(Deserialize)]
    #[serde(untagged)]
    enum Fixed {
        Level(Difficulty),
        Pinnable {
            d: Difficulty,
            pinned: Option<Difficulty>,
        },
    }
    Ok(match Fixed::deserialize(de)? {
        Fixed::Level(d) => (d, None),
        Fixed::Pinnable { d, pinned } => (d, pinned),
    })
}

/// What a schedule did after one evaluation cycle.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScheduleStep {
    pub difficulty_before: Difficulty,
    pub difficulty: Difficulty,
    pub flexdiff: Option<FlexDiffReport>,
}

fn level(s: &str, what: &str) -> Result<Difficulty> {
    s.parse().map_err(|e| anyhow::anyhow!("{what}: {e}"))
}

/// A level FlexDiff's pure state holds: checked there against its config's bounds
/// (`FlexDiffConfig::validate` keeps d_min..d_max within 1..=10).
fn checked(level: u8) -> Difficulty {
    Difficulty::new(i64::from(level)).expect("FlexDiff keeps its level within 1..=10")
}

impl Schedule {
    /// Parse a schedule name. `flexdiff` uses `flexdiff_cfg`; `flexdiff:PRESET` a preset.
    /// `cycles` is the run's planned number of evaluation cycles (for `linear`).
    pub fn parse(spec: &str, flexdiff_cfg: &FlexDiffConfig, cycles: u64) -> Result<Schedule> {
        let (name, arg) = spec.split_once(':').unwrap_or((spec, ""));
        Ok(match name {
            "fixed" => Schedule::Fixed {
                d: level(arg, "fixed:D")?,
                pinned: None,
            },
            "flexdiff" => {
                let cfg = if arg.is_empty() {
                    flexdiff_cfg.clone()
                } else {
                    FlexDiffConfig::preset(arg).map_err(anyhow::Error::msg)?
                };
                cfg.validate().map_err(anyhow::Error::msg)?;
                Schedule::FlexDiff {
                    state: Box::new(FlexDiffState::new(&cfg)),
                    cfg: Box::new(cfg),
                }
            }
            "threshold" => Schedule::Threshold {
                threshold: 0.75,
                d: checked(flexdiff_cfg.d_start),
                d_max: checked(flexdiff_cfg.d_max),
                pinned: None,
            },
            "linear" => {
                let (a, b) = arg.split_once("..").ok_or_else(|| {
                    anyhow::anyhow!("linear schedule needs linear:A..B, got '{spec}'")
                })?;
                Schedule::Linear {
                    a: level(a, "linear")?,
                    b: level(b, "linear")?,
                    cycles,
                    index: 0,
                    pinned: None,
                }
            }
            other => bail!(
                "unknown schedule '{other}': use fixed:D, flexdiff[:paper|reference-code|calibrated], threshold or linear:A..B"
            ),
        })
    }

    pub fn is_curriculum(&self) -> bool {
        !matches!(self, Schedule::Fixed { .. })
    }

    /// The level training plays now.
    pub fn difficulty(&self) -> Difficulty {
        match self {
            Schedule::FlexDiff { state, .. } => checked(state.effective_difficulty()),
            Schedule::Fixed { d, pinned } | Schedule::Threshold { d, pinned, .. } => {
                pinned.unwrap_or(*d)
            }
            Schedule::Linear {
                a,
                b,
                cycles,
                index,
                pinned,
            } => pinned.unwrap_or_else(|| {
                let span = (*cycles).max(2) - 1;
                let f = (*index).min(span) as f64 / span as f64;
                let (a, b) = (f64::from(a.level()), f64::from(b.level()));
                // Between two checked levels, so a level itself.
                checked((a + (b - a) * f).round() as u8)
            }),
        }
    }

    /// Pin (Some) or release (None) the difficulty; a release returns to the schedule's
    /// own level (a fixed schedule's too).
    pub fn pin(&mut self, level: Option<Difficulty>) {
        match self {
            Schedule::FlexDiff { state, .. } => state.pinned = level.map(|d| d.level()),
            Schedule::Fixed { pinned, .. }
            | Schedule::Threshold { pinned, .. }
            | Schedule::Linear { pinned, .. } => *pinned = level,
        }
    }

    pub fn pinned(&self) -> Option<Difficulty> {
        match self {
            Schedule::FlexDiff { state, .. } => state.pinned.map(checked),
            Schedule::Fixed { pinned, .. }
            | Schedule::Threshold { pinned, .. }
            | Schedule::Linear { pinned, .. } => *pinned,
        }
    }

    /// Feed one evaluation cycle at the current training level.
    pub fn observe(&mut self, eval_index: u64, win_rate: f64, norm_return: f64) -> ScheduleStep {
        let before = self.difficulty();
        let mut report = None;
        match self {
            Schedule::Fixed { .. } => {}
            Schedule::FlexDiff { cfg, state } => {
                let (s, r) = flexdiff::step(cfg, state, eval_index, win_rate, norm_return);
                **state = s;
                report = Some(r);
            }
            Schedule::Threshold {
                threshold,
                d,
                d_max,
                pinned,
            } => {
                if pinned.is_none() && win_rate > *threshold && *d < *d_max {
                    *d = checked(d.level() + 1);
                }
            }
            Schedule::Linear { index, .. } => *index += 1,
        }
        ScheduleStep {
            difficulty_before: before,
            difficulty: self.difficulty(),
            flexdiff: report,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lv(l: u8) -> Difficulty {
        Difficulty::new(i64::from(l)).unwrap()
    }

    #[test]
    fn parse_and_behave() {
        let fd = FlexDiffConfig::calibrated();
        assert_eq!(
            Schedule::parse("fixed:7", &fd, 10).unwrap().difficulty(),
            lv(7)
        );
        assert!(Schedule::parse("fixed:11", &fd, 10).is_err());
        let err = Schedule::parse("fixed:x", &fd, 10).unwrap_err().to_string();
        assert_eq!(
            err,
            "fixed:D: difficulty 'x' is not a number between 1 and 10"
        );
        let err = Schedule::parse("linear:3..12", &fd, 10)
            .unwrap_err()
            .to_string();
        assert!(
            err.starts_with("linear: difficulty 12 is out of range"),
            "{err}"
        );
        assert!(Schedule::parse("linear:1", &fd, 10).is_err());
        assert!(Schedule::parse("flexdiff:nope", &fd, 10).is_err());
        assert!(Schedule::parse("curriculum", &fd, 10).is_err());
        let mut lin = Schedule::parse("linear:1..10", &fd, 10).unwrap();
        let mut seen = vec![lin.difficulty().level()];
        for i in 0..9 {
            seen.push(lin.observe(i, 0.0, 0.0).difficulty.level());
        }
        assert_eq!(seen, vec![1, 2, 3, 4, 5, 6, 7, 8, 9, 10]);
        let mut th = Schedule::parse("threshold", &fd, 10).unwrap();
        assert_eq!(th.difficulty(), lv(5));
        assert_eq!(th.observe(0, 0.8, 0.5).difficulty, lv(6));
        assert_eq!(th.observe(1, 0.7, 0.5).difficulty, lv(6));
        th.pin(Some(lv(2)));
        assert_eq!(th.observe(2, 0.9, 0.5).difficulty, lv(2));
        th.pin(None);
        assert_eq!(th.difficulty(), lv(6));
        let mut fixed = Schedule::parse("fixed:7", &fd, 10).unwrap();
        fixed.pin(Some(lv(3)));
        assert_eq!(
            (fixed.observe(0, 1.0, 1.0).difficulty, fixed.pinned()),
            (lv(3), Some(lv(3)))
        );
        fixed.pin(None);
        assert_eq!((fixed.difficulty(), fixed.pinned()), (lv(7), None));
        let mut f = Schedule::parse("flexdiff:paper", &fd, 10).unwrap();
        assert_eq!(f.difficulty(), lv(5));
        let step = f.observe(0, 1.0, 1.0);
        assert_eq!(step.flexdiff.unwrap().window_len, 1);
    }

    #[test]
    fn a_fixed_schedule_reads_back_from_old_and_new_checkpoints() {
        let old: Schedule = serde_json::from_str(r#"{"Fixed":7}"#).unwrap();
        assert_eq!(
            old,
            Schedule::Fixed {
                d: lv(7),
                pinned: None
            }
        );
        let pinned = Schedule::Fixed {
            d: lv(7),
            pinned: Some(lv(2)),
        };
        let json = serde_json::to_string(&pinned).unwrap();
        assert_eq!(serde_json::from_str::<Schedule>(&json).unwrap(), pinned);
        assert_eq!(pinned.difficulty(), lv(2));
    }
}
