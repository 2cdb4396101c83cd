//! Difficulty schedules: FlexDiff, and the baselines `fixed:D`, `threshold`, `linear:A..B`.

use crate::arena::Difficulty;
use crate::train::curriculum::flexdiff::{self, FlexDiffConfig, FlexDiffReport, FlexDiffState};
use anyhow::{Result, bail};
use serde::{Deserialize, Serialize};

/// Which schedule a run trains under, as its config names it: `fixed:D`, `flexdiff` (the
/// rule in the config's `[flexdiff]` section), `threshold` or `linear:A..B`. Parsed once,
/// where the config is read, and carried typed from there; written back as the same
/// string, so config files read as before. `flexdiff:PRESET` is not a schedule of its own:
/// the config turns it into `flexdiff` with the preset's fields under `[flexdiff]`
/// (`config::preset_of_schedule`), so that the saved config states the rule that ran.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub enum ScheduleSpec {
    Fixed(Difficulty),
    FlexDiff,
    Threshold,
    Linear(Difficulty, Difficulty),
}

impl ScheduleSpec {
    pub fn is_flexdiff(self) -> bool {
        self == ScheduleSpec::FlexDiff
    }
}

impl std::str::FromStr for ScheduleSpec {
    type Err = anyhow::Error;
    fn from_str(spec: &str) -> Result<ScheduleSpec> {
        let (name, arg) = spec.split_once(':').unwrap_or((spec, ""));
        Ok(match (name, arg) {
            ("fixed", d) => ScheduleSpec::Fixed(level(d, "fixed:D")?),
            ("flexdiff", "") => ScheduleSpec::FlexDiff,
            ("flexdiff", preset) => bail!(
                "schedule 'flexdiff:{preset}' names a preset: give it as --set schedule=flexdiff:{preset} or schedule = \"flexdiff:{preset}\" in a config file, which set the preset's fields under [flexdiff]"
            ),
            ("threshold", "") => ScheduleSpec::Threshold,
            ("linear", range) => {
                let (a, b) = range.split_once("..").ok_or_else(|| {
                    anyhow::anyhow!("linear schedule needs linear:A..B, got '{spec}'")
                })?;
                ScheduleSpec::Linear(level(a, "linear")?, level(b, "linear")?)
            }
            _ => bail!(
                "unknown schedule '{spec}': use fixed:D, flexdiff[:paper|reference-code|calibrated], threshold or linear:A..B"
            ),
        })
    }
}

impl std::fmt::Display for ScheduleSpec {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ScheduleSpec::Fixed(d) => write!(f, "fixed:{d}"),
            ScheduleSpec::FlexDiff => f.write_str("flexdiff"),
            ScheduleSpec::Threshold => f.write_str("threshold"),
            ScheduleSpec::Linear(a, b) => write!(f, "linear:{a}..{b}"),
        }
    }
}

impl TryFrom<String> for ScheduleSpec {
    type Error = anyhow::Error;
    fn try_from(s: String) -> Result<ScheduleSpec> {
        s.parse()
    }
}

impl From<ScheduleSpec> for String {
    fn from(s: ScheduleSpec) -> String {
        s.to_string()
    }
}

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
    /// The schedule a spec names, at its start. `flexdiff` plays `flexdiff_cfg`;
    /// `cycles` is the run's planned number of evaluation cycles (for `linear`).
    pub fn new(spec: ScheduleSpec, flexdiff_cfg: &FlexDiffConfig, cycles: u64) -> Result<Schedule> {
        Ok(match spec {
            ScheduleSpec::Fixed(d) => Schedule::Fixed { d, pinned: None },
            ScheduleSpec::FlexDiff => {
                flexdiff_cfg.validate().map_err(anyhow::Error::msg)?;
                Schedule::FlexDiff {
                    state: Box::new(FlexDiffState::new(flexdiff_cfg)),
                    cfg: Box::new(flexdiff_cfg.clone()),
                }
            }
            ScheduleSpec::Threshold => Schedule::Threshold {
                threshold: 0.75,
                d: checked(flexdiff_cfg.d_start),
                d_max: checked(flexdiff_cfg.d_max),
                pinned: None,
            },
            ScheduleSpec::Linear(a, b) => Schedule::Linear {
                a,
                b,
                cycles,
                index: 0,
                pinned: None,
            },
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

    fn parse(spec: &str, fd: &FlexDiffConfig) -> Result<Schedule> {
        Schedule::new(spec.parse()?, fd, 10)
    }

    #[test]
    fn specs_read_and_write_as_their_names() {
        for name in ["fixed:7", "flexdiff", "threshold", "linear:2..9"] {
            let spec: ScheduleSpec = name.parse().unwrap();
            assert_eq!(spec.to_string(), name);
        }
        assert_eq!(
            "fixed:3".parse::<ScheduleSpec>().unwrap(),
            ScheduleSpec::Fixed(lv(3))
        );
        let err = "flexdiff:paper"
            .parse::<ScheduleSpec>()
            .unwrap_err()
            .to_string();
        assert!(err.contains("names a preset"), "{err}");
        // In TOML, as a string.
        #[derive(Serialize, Deserialize)]
        struct C {
            schedule: ScheduleSpec,
        }
        let c: C = toml::from_str("schedule = \"linear:1..10\"").unwrap();
        assert_eq!(c.schedule, ScheduleSpec::Linear(lv(1), lv(10)));
        assert_eq!(
            toml::to_string(&c).unwrap().trim(),
            "schedule = \"linear:1..10\""
        );
        assert!(toml::from_str::<C>("schedule = \"fixed:0\"").is_err());
    }

    #[test]
    fn parse_and_behave() {
        let fd = FlexDiffConfig::calibrated();
        assert_eq!(parse("fixed:7", &fd).unwrap().difficulty(), lv(7));
        assert!(parse("fixed:11", &fd).is_err());
        let err = parse("fixed:x", &fd).unwrap_err().to_string();
        assert_eq!(
            err,
            "fixed:D: difficulty 'x' is not a number between 1 and 10"
        );
        let err = parse("linear:3..12", &fd).unwrap_err().to_string();
        assert!(
            err.starts_with("linear: difficulty 12 is out of range"),
            "{err}"
        );
        assert!(parse("linear:1", &fd).is_err());
        assert!(parse("flexdiff:nope", &fd).is_err());
        assert!(parse("curriculum", &fd).is_err());
        let mut lin = parse("linear:1..10", &fd).unwrap();
        let mut seen = vec![lin.difficulty().level()];
        for i in 0..9 {
            seen.push(lin.observe(i, 0.0, 0.0).difficulty.level());
        }
        assert_eq!(seen, vec![1, 2, 3, 4, 5, 6, 7, 8, 9, 10]);
        let mut th = parse("threshold", &fd).unwrap();
        assert_eq!(th.difficulty(), lv(5));
        assert_eq!(th.observe(0, 0.8, 0.5).difficulty, lv(6));
        assert_eq!(th.observe(1, 0.7, 0.5).difficulty, lv(6));
        th.pin(Some(lv(2)));
        assert_eq!(th.observe(2, 0.9, 0.5).difficulty, lv(2));
        th.pin(None);
        assert_eq!(th.difficulty(), lv(6));
        let mut fixed = parse("fixed:7", &fd).unwrap();
        fixed.pin(Some(lv(3)));
        assert_eq!(
            (fixed.observe(0, 1.0, 1.0).difficulty, fixed.pinned()),
            (lv(3), Some(lv(3)))
        );
        fixed.pin(None);
        assert_eq!((fixed.difficulty(), fixed.pinned()), (lv(7), None));
        let mut f = parse("flexdiff", &FlexDiffConfig::paper()).unwrap();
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
