//! A finished run continued to a longer budget (`clmarl train --resume RUN --set
//! t_max=N`, `clmarl sweep --extend-from`) as the run that had the longer budget from
//! the start: a screen's steps are then never paid twice.
//!
//! The one thing that tells them apart is the evaluation every run plays when it reaches
//! its budget: when it falls between two scheduled evaluations, the longer run never
//! plays it, and keeping it would move every later evaluation (and the cycle index its
//! episodes' seeds come from). So the continued run goes on from the state just before
//! it, and its row leaves metrics.jsonl (said in the run's `extend` event).

use crate::train::run::metrics::{CycleRecord, StatsMean};
use crate::train::run::state::TrainerState;

/// How a finished run goes on past its budget.
#[derive(Debug, Clone, PartialEq)]
pub enum Extension {
    /// Its last evaluation was one the schedule had due anyway: nothing to undo.
    OnSchedule,
    /// From the state the run saved before its end-of-budget evaluation: the longer run
    /// bit for bit. `dropped` is that evaluation's row.
    Exact { dropped: CycleRecord },
    /// From a state rebuilt out of the end row (a checkpoint written before runs kept the
    /// state, on a fixed level, whose end evaluation changes nothing but counters): the
    /// longer run bit for bit but for the first later row's training figures, whose
    /// sums over the cycle are rebuilt from means (equal to rounding).
    Rebuilt { dropped: CycleRecord },
    /// A curriculum run whose checkpoint lacks the state: its end evaluation moved the
    /// curriculum and cannot be undone, so the continued run's evaluations fall at other
    /// env steps than the longer run's.
    Shifted { end: CycleRecord },
}

impl Extension {
    /// The `extend` event's words (`from` and `to` the old and new budgets).
    pub fn message(&self, from: u64, to: u64) -> String {
        let budget = format!("t_max {from} -> {to}");
        let longer = format!("a run given {to} env steps from the start");
        match self {
            Extension::OnSchedule => format!(
                "{budget}: the run ended on a scheduled evaluation, so it goes on as {longer}"
            ),
            Extension::Exact { dropped } => format!(
                "{budget}: continued from the state before the end-of-budget evaluation at env step {} (cycle {}, test win rate {:.3}), which fell between two scheduled ones and which {longer} never plays: its row left metrics.jsonl, and the run goes on as that run would",
                dropped.env_steps, dropped.cycle, dropped.test_win_rate
            ),
            Extension::Rebuilt { dropped } => format!(
                "{budget}: continued from the state before the end-of-budget evaluation at env step {} (cycle {}, test win rate {:.3}), rebuilt from its row (this checkpoint predates runs keeping that state; on a fixed level that evaluation changed only counters), which {longer} never plays: its row left metrics.jsonl; the run trains and evaluates as that run would, and the next row's training means (loss, train win rate) are the same to rounding",
                dropped.env_steps, dropped.cycle, dropped.test_win_rate
            ),
            Extension::Shifted { end } => format!(
                "{budget}: the end-of-budget evaluation at env step {} (cycle {}) fell between two scheduled ones and moved the curriculum, and this checkpoint predates runs keeping the state before it, so it stays: from here on the run evaluates at other env steps than {longer}, and it is not that run",
                end.env_steps, end.cycle
            ),
        }
    }

    /// Whether the continued run is the longer run (its training and evaluations).
    pub fn is_exact(&self) -> bool {
        !matches!(self, Extension::Shifted { .. })
    }
}

/// The state a run resumed from `end` (its newest checkpoint) goes on from when its
/// budget grows from `budget` to `t_max`, and how; None unless the run had reached its
/// budget (and played its end evaluation) and `t_max` takes it further. `rows` is the
/// run's metrics.jsonl.
pub fn continue_from(
    mut end: TrainerState,
    budget: u64,
    t_max: u64,
    test_interval: u64,
    rows: &[CycleRecord],
) -> (TrainerState, Option<Extension>) {
    let finished = end.t_env >= budget && end.last_test_t == Some(end.t_env);
    if !finished || t_max <= end.t_env {
        return (end, None);
    }
    if let Some(before) = end.before_end_eval.take() {
        let dropped = row(rows, before.cycle).cloned().unwrap_or_default();
        return (*before, Some(Extension::Exact { dropped }));
    }
    let last = end.cycle.checked_sub(1).and_then(|c| row(rows, c));
    let previous = end.cycle.checked_sub(2).and_then(|c| row(rows, c));
    let (Some(last), Some(previous)) = (last, previous) else {
        return (end, Some(Extension::OnSchedule));
    };
    if last.env_steps != end.t_env || last.env_steps - previous.env_steps >= test_interval {
        return (end, Some(Extension::OnSchedule));
    }
    if end.schedule.is_curriculum() {
        return (end, Some(Extension::Shifted { end: last.clone() }));
    }
    let rebuilt = rebuild_before(end, last, previous);
    (
        rebuilt,
        Some(Extension::Rebuilt {
            dropped: last.clone(),
        }),
    )
}

fn row(rows: &[CycleRecord], cycle: u64) -> Option<&CycleRecord> {
    rows.iter().find(|r| r.cycle == cycle)
}

/// The state before the end evaluation `last`, `previous` the scheduled one before it:
/// the evaluation moved the cycle on, set the time of the last test and emptied the
/// cycle's counters, which its row holds as means.
fn rebuild_before(mut s: TrainerState, last: &CycleRecord, previous: &CycleRecord) -> TrainerState {
    s.cycle = last.cycle;
    s.last_test_t = Some(previous.env_steps);
    let episodes = last.train_episodes;
    s.cycle_episodes = episodes;
    s.cycle_wins = (last.train_win_rate.unwrap_or(0.0) * episodes as f64).round() as u64;
    s.cycle_return = last.train_return.unwrap_or(0.0) * episodes as f64;
    let n = last.updates.saturating_sub(previous.updates);
    let total = |mean: Option<f64>| mean.unwrap_or(0.0) * n as f64;
    let mut stats = StatsMean {
        n,
        ..StatsMean::default()
    };
    if n > 0 {
        let t = &mut stats.sum;
        t.loss = total(last.loss);
        t.td_loss = total(last.td_loss);
        t.grad_norm = total(last.grad_norm);
        t.td_error_abs = total(last.td_error_abs);
        t.q_taken_mean = total(last.q_taken_mean);
        t.target_mean = total(last.target_mean);
        t.adv_mean = total(last.adv_mean);
        t.adv_std = total(last.adv_std);
        t.kl_mean = total(last.kl_mean);
        t.td_fraction = total(last.td_fraction);
    }
    s.stats = stats;
    s
}
