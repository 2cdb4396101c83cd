//! What would another FlexDiff rule have decided on a recorded run? The scheduler is a
//! pure function of the evaluations at the training level, so feeding a run's recorded
//! (win rate, normalised return) stream to another rule gives that rule's decisions
//! exactly, up to the first cycle where it would have moved the level differently; after
//! it the run would have trained elsewhere and its record says nothing. Pure: plain data
//! in, plain data out.

use crate::train::curriculum::flexdiff::{Decision, FlexDiffConfig, FlexDiffState, step};
use serde::Serialize;

/// One evaluation cycle of a run, as its metrics recorded it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Observed {
    pub cycle: u64,
    pub env_steps: u64,
    /// The level trained during the cycle.
    pub difficulty: u8,
    pub win_rate: f64,
    pub norm_return: f64,
    /// The level the run went on with.
    pub next_difficulty: u8,
    /// A user's pin during the cycle.
    pub pinned: Option<u8>,
}

/// The first cycle where the replayed rule leaves the run's path.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Divergence {
    pub cycle: u64,
    pub env_steps: u64,
    pub difficulty: u8,
    pub recorded_next: u8,
    pub replayed_next: u8,
    pub decision: Decision,
    pub reason: String,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Replay {
    /// Cycles where the replayed rule went where the run went.
    pub agreed: usize,
    /// Switches in those cycles.
    pub switches_agreed: usize,
    pub divergence: Option<Divergence>,
}

/// Replays `cycles` (in order) through `cfg`, starting from `cfg.d_start`.
pub fn replay(cfg: &FlexDiffConfig, cycles: &[Observed]) -> Replay {
    let mut st = FlexDiffState::new(cfg);
    let (mut agreed, mut switches) = (0, 0);
    for c in cycles {
        st.pinned = c.pinned;
        let (s, r) = step(cfg, &st, c.cycle, c.win_rate, c.norm_return);
        let next = s.effective_difficulty();
        if next != c.next_difficulty || r.difficulty_before != c.difficulty {
            return Replay {
                agreed,
                switches_agreed: switches,
                divergence: Some(Divergence {
                    cycle: c.cycle,
                    env_steps: c.env_steps,
                    difficulty: c.difficulty,
                    recorded_next: c.next_difficulty,
                    replayed_next: next,
                    decision: r.decision,
                    reason: r.reason,
                }),
            };
        }
        switches += (next != c.difficulty) as usize;
        agreed += 1;
        st = s;
    }
    Replay {
        agreed,
        switches_agreed: switches,
        divergence: None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A run's record made by `cfg` itself on win rates `w(level, cycle)`.
    fn record(cfg: &FlexDiffConfig, w: impl Fn(u8, u64) -> f64, n: u64) -> Vec<Observed> {
        let mut st = FlexDiffState::new(cfg);
        (0..n)
            .map(|i| {
                let d = st.effective_difficulty();
                let win = w(d, i);
                let (s, _) = step(cfg, &st, i, win, 0.2 + 0.75 * win);
                st = s;
                Observed {
                    cycle: i,
                    env_steps: i * 10_000,
                    difficulty: d,
                    win_rate: win,
                    norm_return: 0.2 + 0.75 * win,
                    next_difficulty: st.effective_difficulty(),
                    pinned: None,
                }
            })
            .collect()
    }

    #[test]
    fn a_rule_replayed_on_its_own_record_agrees_everywhere() {
        let cfg = FlexDiffConfig::calibrated();
        let rec = record(&cfg, |d, _| if d <= 7 { 0.9 } else { 0.0 }, 60);
        let r = replay(&cfg, &rec);
        assert_eq!((r.agreed, r.divergence.clone()), (60, None));
        assert!(r.switches_agreed >= 4, "{r:?}");
    }

    #[test]
    fn another_rule_is_followed_to_its_first_different_move() {
        // Recorded under the calibrated rule without the quick revert: 5 -> 6 -> 7 -> 8 at
        // cycles 9, 19, 29, nothing won at 8, demoted by the full window at 39.
        let s9 = FlexDiffConfig {
            revert_after: 0,
            ..FlexDiffConfig::calibrated()
        };
        let rec = record(&s9, |d, _| if d <= 7 { 0.9 } else { 0.0 }, 45);
        assert_eq!(rec[39].next_difficulty, 7);
        // The calibrated preset reverts the failed promotion after 3 cycles at 8.
        let r = replay(&FlexDiffConfig::calibrated(), &rec);
        let d = r.divergence.unwrap();
        assert_eq!((d.cycle, d.recorded_next, d.replayed_next), (32, 8, 7));
        assert_eq!(d.decision, Decision::Demote);
        assert!(d.reason.contains("promotion failed"), "{}", d.reason);
        assert_eq!((r.agreed, r.switches_agreed), (32, 3));
        // The paper's rule never promotes: it leaves the run at the first promotion.
        let r = replay(&FlexDiffConfig::paper(), &rec);
        assert_eq!(r.divergence.unwrap().cycle, 9);
    }
}
