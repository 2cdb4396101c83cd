//! FlexDiff, the paper's difficulty scheduler, as a pure function.
//!
//! `FlexDiff::step` takes the configuration, the scheduler state (window, momentum,
//! difficulty, last switch) and one evaluation cycle's (win rate, normalised return) and
//! returns the new state with every statistic of `shared/spec/flexdiff.md`. No tensors,
//! threads or I/O, so every number is unit-tested by hand.
//!
//! Project decisions where the paper is silent or ambiguous (documented in
//! `docs/flexdiff.md`):
//! - returns enter normalised to [0, 1] (divide SMAC's return by 20);
//! - with fewer than N pairs no switch is allowed; the second difference needs 3;
//! - momentum keeps updating during a cooldown (the authors' code froze it);
//! - while the difficulty is pinned the statistics and the would-be decision are still
//!   computed at the pinned level, and on release the scheduler continues from the pinned
//!   level with its window intact (the window was measured there).

use serde::{Deserialize, Serialize};
use std::collections::VecDeque;

/// What the momentum integrates each cycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MomentumInput {
    /// The paper: tanh(beta_w + 0.5 d2r), beta_w the OLS slope per cycle.
    Slope,
    /// The `calibrated` preset: tanh(beta_w (n - 1) + 0.5 d2r), the fitted change of the
    /// win rate across the window, so the term has a win-rate scale at any N.
    WindowChange,
}

/// How the momentum gates a promotion.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PromoteGate {
    /// The paper: m > L_toler (sustained improvement).
    Rising,
    /// The `calibrated` preset: m > -L_toler (mastered and not declining).
    NotFalling,
}

/// What a demotion needs besides a low window (mu_w < tau_l, or d2r < -R_toler).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DemoteGate {
    /// The paper: m < -L_toler (a sustained decline).
    Falling,
    /// The `calibrated` preset: a falling momentum, or a full window below tau_l whose
    /// fitted change is not positive. After a promotion to a level the agent cannot win
    /// at all, the cleared window fills with zeros: flat, so the momentum stays near 0
    /// and `Falling` never fires (measured in training: 8m cl-marl stuck at level 8).
    FallingOrStuck,
}

/// The stability test S.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StabilityRule {
    /// sigma_w < stab_w and sigma_r < stab_r_frac * mu_r (the paper's table, the code).
    Limits,
    /// The paper's equation: sigma_w < L_toler and sigma_r < R_toler.
    Equation,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind", content = "cycles")]
pub enum AfterSwitch {
    /// Clear the window: the next decision needs N fresh cycles at the new level.
    ClearWindow,
    /// Keep the window and block switches for this many evaluation cycles, counted on the
    /// global evaluation index.
    Cooldown(u64),
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FlexDiffConfig {
    pub window: usize,
    pub gamma_m: f64,
    pub zeta: f64,
    pub l_toler: f64,
    pub r_toler: f64,
    pub tau_h_anchor: f64,
    pub tau_h_scale: f64,
    pub tau_l_anchor: f64,
    pub tau_l_scale: f64,
    pub phi_max: f64,
    pub phi_min: f64,
    pub stab_w: f64,
    pub stab_r_frac: f64,
    pub stability: StabilityRule,
    pub momentum_input: MomentumInput,
    pub promote_gate: PromoteGate,
    pub demote_gate: DemoteGate,
    /// A promotion to a level the scheduler has demoted from k times needs
    /// `window * retry_backoff^k` cycles at the current level (1: no back-off, the
    /// paper). Without it a level beyond the agent's reach is retried every 2N cycles.
    pub retry_backoff: u32,
    /// A promotion whose first `revert_after` cycles at the new level win nothing at all
    /// is reverted at once, without waiting for a full window (0: never, the paper).
    /// Training where the agent never wins undoes the level below within a few cycles
    /// (measured: 8m cl-marl and 5m_vs_6m qmix+flexdiff at level 8), and no win in 3 x 32
    /// episodes happens by chance only at a win rate of a few percent.
    pub revert_after: u32,
    pub after_switch: AfterSwitch,
    /// The paper's ablation reading of zeta ("the momentum threshold zeta that gates the
    /// slope-based promotion signal beta_w"): a promotion also needs the improving
    /// regime, beta_w > zeta. Off in every preset (the paper's main text uses zeta only
    /// to name the regime); on in the `cl-marl-paper` method. With the paper's
    /// N = 20 a learning curve's slope is a few hundredths per cycle, so zeta = 0.1
    /// blocks every promotion (docs/flexdiff.md, "Ablations that can act").
    #[serde(default)]
    pub zeta_gate: bool,
    pub d_min: u8,
    pub d_start: u8,
    pub d_max: u8,
}

impl Default for FlexDiffConfig {
    fn default() -> Self {
        FlexDiffConfig::paper()
    }
}

impl FlexDiffConfig {
    /// The paper's reading (spec table, left column).
    pub fn paper() -> Self {
        FlexDiffConfig {
            window: 20,
            gamma_m: 0.9,
            zeta: 0.10,
            l_toler: 0.2,
            r_toler: 0.05,
            tau_h_anchor: 0.5,
            tau_h_scale: 0.02,
            tau_l_anchor: 0.5,
            tau_l_scale: 0.02,
            phi_max: 0.75,
            phi_min: 0.25,
            stab_w: 0.08,
            stab_r_frac: 0.1,
            stability: StabilityRule::Limits,
            momentum_input: MomentumInput::Slope,
            promote_gate: PromoteGate::Rising,
            demote_gate: DemoteGate::Falling,
            retry_backoff: 1,
            revert_after: 0,
            after_switch: AfterSwitch::ClearWindow,
            zeta_gate: false,
            d_min: 1,
            d_start: 5,
            d_max: 10,
        }
    }

    /// What the authors' public code does (spec table, right column), with the global
    /// cooldown index fixed.
    pub fn reference_code() -> Self {
        FlexDiffConfig {
            window: 5,
            gamma_m: 0.8,
            tau_h_scale: 0.03,
            tau_l_anchor: 0.4,
            phi_max: 0.8,
            phi_min: 0.3,
            after_switch: AfterSwitch::Cooldown(35),
            d_max: 7,
            ..FlexDiffConfig::paper()
        }
    }

    /// The project's own preset (see `docs/flexdiff.md`): the paper's thresholds and
    /// stability test, a 10-cycle window, momentum on the fitted change across the window,
    /// promotion from a mastered level that is not declining, demotion from a level
    /// where a full window stays low without improving, a growing wait before a failed
    /// level is retried, and a promotion that wins nothing in 3 cycles reverted.
    pub fn calibrated() -> Self {
        FlexDiffConfig {
            window: 10,
            gamma_m: 0.8,
            momentum_input: MomentumInput::WindowChange,
            promote_gate: PromoteGate::NotFalling,
            demote_gate: DemoteGate::FallingOrStuck,
            retry_backoff: 2,
            revert_after: 3,
            ..FlexDiffConfig::paper()
        }
    }

    pub fn preset(name: &str) -> Result<Self, String> {
        match name {
            "paper" => Ok(Self::paper()),
            "reference-code" => Ok(Self::reference_code()),
            "calibrated" => Ok(Self::calibrated()),
            other => Err(format!(
                "unknown FlexDiff preset '{other}': use paper, reference-code or calibrated"
            )),
        }
    }

    /// Reject configurations the rule cannot run with.
    pub fn validate(&self) -> Result<(), String> {
        if self.window < 3 {
            return Err(format!(
                "FlexDiff window N = {} is too short: it needs at least 3 cycles (the second difference uses 3)",
                self.window
            ));
        }
        if self.window > MAX_WINDOW {
            return Err(format!(
                "FlexDiff window N = {} is too long: at most {MAX_WINDOW} cycles",
                self.window
            ));
        }
        for (name, d) in [
            ("d_min", self.d_min),
            ("d_start", self.d_start),
            ("d_max", self.d_max),
        ] {
            if !(1..=10).contains(&d) {
                return Err(format!("FlexDiff {name} = {d} is outside the levels 1..10"));
            }
        }
        if !(self.d_min <= self.d_start && self.d_start <= self.d_max) {
            return Err(format!(
                "FlexDiff needs d_min <= d_start <= d_max, got {} <= {} <= {}",
                self.d_min, self.d_start, self.d_max
            ));
        }
        if self.retry_backoff == 0 {
            return Err("FlexDiff retry_backoff must be at least 1 (1: no back-off)".into());
        }
        if !(0.0..1.0).contains(&self.gamma_m) {
            return Err(format!(
                "FlexDiff gamma_m = {} must be in [0, 1)",
                self.gamma_m
            ));
        }
        Ok(())
    }

    pub fn tau_h(&self, d: u8) -> f64 {
        self.phi_max
            .min(self.tau_h_anchor + self.tau_h_scale * d as f64)
    }

    pub fn tau_l(&self, d: u8) -> f64 {
        self.phi_min
            .max(self.tau_l_anchor - self.tau_l_scale * d as f64)
    }
}

/// The longest window a config may ask for (far beyond any run's number of cycles).
pub const MAX_WINDOW: usize = 1000;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FlexDiffState {
    /// The last N (win rate, normalised return) pairs, oldest first.
    pub window: VecDeque<(f64, f64)>,
    pub momentum: f64,
    pub difficulty: u8,
    /// Global evaluation index of the last switch.
    pub last_switch: Option<u64>,
    /// A user's pin: the level the arena plays while the scheduler only reports.
    pub pinned: Option<u8>,
    /// Demotions from each level (index = level), for `retry_backoff`.
    #[serde(default)]
    pub demoted_from: Vec<u32>,
    /// Whether the current level was reached by a promotion (for `revert_after`).
    #[serde(default)]
    pub promoted_into: bool,
}

impl FlexDiffState {
    pub fn new(cfg: &FlexDiffConfig) -> Self {
        FlexDiffState {
            window: VecDeque::with_capacity(cfg.window + 1),
            momentum: 0.0,
            difficulty: cfg.d_start,
            last_switch: None,
            pinned: None,
            demoted_from: vec![],
            promoted_into: false,
        }
    }

    /// Cycles at level `d` that a promotion from it needs beyond a full window: none
    /// unless the next level failed before and `retry_backoff` > 1.
    fn cycles_to_promote(&self, cfg: &FlexDiffConfig, d: u8) -> u64 {
        let k = self.demoted_from.get(d as usize + 1).copied().unwrap_or(0);
        if k == 0 || cfg.retry_backoff <= 1 {
            return 0;
        }
        cfg.window as u64 * (cfg.retry_backoff as u64).saturating_pow(k.min(16))
    }

    /// The level the arena plays now.
    pub fn effective_difficulty(&self) -> u8 {
        self.pinned.unwrap_or(self.difficulty)
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Regime {
    Improving,
    Stationary,
    Degrading,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Decision {
    Promote,
    Demote,
    Hold,
    /// The window has fewer than N cycles.
    WindowFilling,
    /// A switch was due but the cooldown blocks it.
    BlockedByCooldown,
    /// A promotion at d_max or a demotion at d_min: nothing changes.
    AtLimit,
    /// The difficulty is pinned; `would` in the report says what the rule wanted.
    Pinned,
}

/// Everything one scheduler step computed (what the dashboard and recordings plot).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FlexDiffReport {
    pub eval_index: u64,
    pub difficulty_before: u8,
    pub difficulty: u8,
    pub win_rate: f64,
    pub norm_return: f64,
    pub window_len: usize,
    pub mu_w: f64,
    pub sigma_w: f64,
    pub mu_r: f64,
    pub sigma_r: f64,
    pub beta_w: f64,
    pub regime: Regime,
    /// None until three returns are in the window.
    pub d2r: Option<f64>,
    pub momentum: f64,
    pub tau_h: f64,
    pub tau_l: f64,
    pub stable: bool,
    pub decision: Decision,
    /// What the rule wanted before limits, cooldown and pins.
    pub would: Decision,
    pub reason: String,
}

/// Mean and population standard deviation.
pub fn mean_std(xs: impl ExactSizeIterator<Item = f64> + Clone) -> (f64, f64) {
    let n = xs.len();
    if n == 0 {
        return (0.0, 0.0);
    }
    let mean = xs.clone().sum::<f64>() / n as f64;
    let var = xs.map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64;
    (mean, var.sqrt())
}

/// Closed-form OLS slope of ys over x = 0..n-1 (0 for fewer than two points).
pub fn ols_slope(ys: impl ExactSizeIterator<Item = f64>) -> f64 {
    let n = ys.len();
    if n < 2 {
        return 0.0;
    }
    let (mut sx, mut sy, mut sxy, mut sxx) = (0.0, 0.0, 0.0, 0.0);
    for (i, y) in ys.enumerate() {
        let x = i as f64;
        sx += x;
        sy += y;
        sxy += x * y;
        sxx += x * x;
    }
    let nf = n as f64;
    (nf * sxy - sx * sy) / (nf * sxx - sx * sx)
}

/// r_t - 2 r_{t-1} + r_{t-2} over the last three returns of the window.
pub fn second_difference(window: &VecDeque<(f64, f64)>) -> Option<f64> {
    let n = window.len();
    (n >= 3).then(|| window[n - 1].1 - 2.0 * window[n - 2].1 + window[n - 3].1)
}

/// The window's statistics (the paper's Eqs. for mu_w, sigma_w, mu_r, sigma_r and the
/// OLS slope beta_w), taken after the newest evaluation joined the window.
#[derive(Debug, Clone, Copy)]
struct WindowStats {
    n: usize,
    mu_w: f64,
    sigma_w: f64,
    mu_r: f64,
    sigma_r: f64,
    beta_w: f64,
    /// r_t - 2 r_{t-1} + r_{t-2}, once three returns are in.
    d2r: Option<f64>,
    /// The window's fitted change, beta_w over its length: the calibrated momentum's
    /// input and the stuck test's.
    change: f64,
}

fn window_statistics(window: &VecDeque<(f64, f64)>) -> WindowStats {
    let n = window.len();
    let (mu_w, sigma_w) = mean_std(window.iter().map(|p| p.0));
    let (mu_r, sigma_r) = mean_std(window.iter().map(|p| p.1));
    let beta_w = ols_slope(window.iter().map(|p| p.0));
    WindowStats {
        n,
        mu_w,
        sigma_w,
        mu_r,
        sigma_r,
        beta_w,
        d2r: second_difference(window),
        change: beta_w * (n.max(1) - 1) as f64,
    }
}

/// The regime the slope names (zeta's only role unless `zeta_gate` is on).
fn regime(cfg: &FlexDiffConfig, beta_w: f64) -> Regime {
    if beta_w > cfg.zeta {
        Regime::Improving
    } else if beta_w < -cfg.zeta {
        Regime::Degrading
    } else {
        Regime::Stationary
    }
}

/// m_t = gamma_m m_{t-1} + (1 - gamma_m) tanh(trend + d2r / 2), the trend being the slope
/// (the paper) or the window's change (calibrated).
fn momentum(cfg: &FlexDiffConfig, previous: f64, w: &WindowStats) -> f64 {
    let trend = match cfg.momentum_input {
        MomentumInput::Slope => w.beta_w,
        MomentumInput::WindowChange => w.change,
    };
    cfg.gamma_m * previous + (1.0 - cfg.gamma_m) * (trend + 0.5 * w.d2r.unwrap_or(0.0)).tanh()
}

/// Every test the decision reads, at level `d` with momentum `m`.
#[derive(Debug, Clone, Copy)]
struct Gates {
    tau_h: f64,
    tau_l: f64,
    full: bool,
    stable: bool,
    gate_up: bool,
    slope_up: bool,
    /// Mastered, stable, rising (and the slope gate) but too soon after a failed try.
    backing_off: bool,
    promote: bool,
    falling: bool,
    stuck: bool,
    /// The revert: no win in the first `revert_after` cycles after a promotion.
    failed_promotion: bool,
    /// Cycles at this level so far, and how many a promotion needs.
    here: u64,
    needed: u64,
}

fn gates(
    cfg: &FlexDiffConfig,
    s: &FlexDiffState,
    w: &WindowStats,
    m: f64,
    d: u8,
    eval_index: u64,
) -> Gates {
    let (tau_h, tau_l) = (cfg.tau_h(d), cfg.tau_l(d));
    let stable = match cfg.stability {
        StabilityRule::Limits => w.sigma_w < cfg.stab_w && w.sigma_r < cfg.stab_r_frac * w.mu_r,
        StabilityRule::Equation => w.sigma_w < cfg.l_toler && w.sigma_r < cfg.r_toler,
    };
    let gate_up = match cfg.promote_gate {
        PromoteGate::Rising => m > cfg.l_toler,
        PromoteGate::NotFalling => m > -cfg.l_toler,
    };
    let slope_up = !cfg.zeta_gate || w.beta_w > cfg.zeta;
    // Cycles spent at this level (since the last switch, or since the start).
    let here = s
        .last_switch
        .map_or(eval_index + 1, |l| eval_index.saturating_sub(l));
    let needed = s.cycles_to_promote(cfg, d);
    let mastered = w.mu_w > tau_h && stable && gate_up && slope_up;
    let backing_off = mastered && here < needed;
    let falling = (w.mu_w < tau_l || w.d2r.is_some_and(|x| x < -cfg.r_toler)) && m < -cfg.l_toler;
    let stuck = cfg.demote_gate == DemoteGate::FallingOrStuck && w.mu_w < tau_l && w.change <= 0.0;
    let m_revert = cfg.revert_after as usize;
    let failed_promotion = m_revert > 0
        && s.promoted_into
        && here == m_revert as u64
        && w.n >= m_revert
        && s.window.iter().rev().take(m_revert).all(|p| p.0 == 0.0);
    Gates {
        tau_h,
        tau_l,
        full: w.n >= cfg.window,
        stable,
        gate_up,
        slope_up,
        backing_off,
        promote: mastered && !backing_off,
        falling,
        stuck,
        failed_promotion,
        here,
        needed,
    }
}

/// What the gates ask for, before pins, cooldowns and limits, with the reason in words.
fn proposal(cfg: &FlexDiffConfig, w: &WindowStats, g: &Gates, m: f64, d: u8) -> (Decision, String) {
    let (mu_w, tau_h, tau_l) = (w.mu_w, g.tau_h, g.tau_l);
    if g.failed_promotion {
        let k = cfg.revert_after;
        return (
            Decision::Demote,
            format!("promotion failed: no win in the first {k} cycles at {d}"),
        );
    }
    if !g.full {
        return (
            Decision::WindowFilling,
            format!("window {}/{}", w.n, cfg.window),
        );
    }
    if g.promote {
        return (
            Decision::Promote,
            format!("mu_w {mu_w:.3} > tau_h {tau_h:.3}, stable, m {m:.3} passes the gate"),
        );
    }
    if g.falling {
        let why = if mu_w < tau_l {
            format!("mu_w {mu_w:.3} < tau_l {tau_l:.3}")
        } else {
            format!("d2r {:.3} < -R_toler", w.d2r.unwrap_or(0.0))
        };
        return (
            Decision::Demote,
            format!("{why} and m {m:.3} < -{}", cfg.l_toler),
        );
    }
    if g.stuck {
        return (
            Decision::Demote,
            format!(
                "mu_w {mu_w:.3} < tau_l {tau_l:.3} over a full window, not improving (change {:.3})",
                w.change
            ),
        );
    }
    let mut why = vec![];
    if g.backing_off {
        why.push(format!(
            "mastered, but level {} failed before: {} cycles here needed, {} so far",
            d + 1,
            g.needed,
            g.here
        ));
    }
    if mu_w <= tau_h {
        why.push(format!("mu_w {mu_w:.3} <= tau_h {tau_h:.3}"));
    }
    if !g.stable {
        why.push(format!("unstable (sigma_w {:.3})", w.sigma_w));
    }
    if !g.gate_up {
        why.push(format!("m {m:.3} below the promotion gate"));
    }
    if !g.slope_up {
        why.push(format!("beta_w {:.3} <= zeta {}", w.beta_w, cfg.zeta));
    }
    (Decision::Hold, why.join(", "))
}

/// Carry a proposal out on the state: a pin, a cooldown or the ladder's ends can stop a
/// switch (the reason then says which); a switch moves the level and books it.
fn enact(
    cfg: &FlexDiffConfig,
    s: &mut FlexDiffState,
    would: Decision,
    reason: &mut String,
    d: u8,
    eval_index: u64,
) -> Decision {
    match would {
        Decision::Promote | Decision::Demote => {
            let cooling = match cfg.after_switch {
                AfterSwitch::Cooldown(c) => s.last_switch.is_some_and(|l| eval_index < l + c),
                AfterSwitch::ClearWindow => false,
            };
            let target = if would == Decision::Promote {
                d + 1
            } else {
                d.saturating_sub(1)
            };
            if s.pinned.is_some() {
                *reason = format!("pinned at {d}; would {would:?}: {reason}");
                Decision::Pinned
            } else if cooling {
                *reason = format!(
                    "cooldown since evaluation {}: {reason}",
                    s.last_switch.unwrap_or(0)
                );
                Decision::BlockedByCooldown
            } else if target > cfg.d_max || target < cfg.d_min {
                *reason = format!("already at the limit {d}: {reason}");
                Decision::AtLimit
            } else {
                if would == Decision::Demote {
                    let from = d as usize;
                    if s.demoted_from.len() <= from {
                        s.demoted_from.resize(from + 1, 0);
                    }
                    s.demoted_from[from] += 1;
                }
                s.promoted_into = would == Decision::Promote;
                s.difficulty = target;
                s.last_switch = Some(eval_index);
                if cfg.after_switch == AfterSwitch::ClearWindow {
                    s.window.clear();
                }
                would
            }
        }
        other if s.pinned.is_some() => {
            *reason = format!("pinned at {d}; would {other:?}: {reason}");
            Decision::Pinned
        }
        other => other,
    }
}

/// One scheduler step after evaluation cycle `eval_index` (global, 0-based): the window
/// takes the evaluation in, then statistics, momentum, gates, proposal and enactment, in
/// that order.
pub fn step(
    cfg: &FlexDiffConfig,
    state: &FlexDiffState,
    eval_index: u64,
    win_rate: f64,
    norm_return: f64,
) -> (FlexDiffState, FlexDiffReport) {
    let mut s = state.clone();
    s.window.push_back((win_rate, norm_return));
    while s.window.len() > cfg.window {
        s.window.pop_front();
    }
    let w = window_statistics(&s.window);
    s.momentum = momentum(cfg, s.momentum, &w);
    let m = s.momentum;
    let d = s.effective_difficulty();
    let g = gates(cfg, &s, &w, m, d, eval_index);
    let (would, mut reason) = proposal(cfg, &w, &g, m, d);
    let decision = enact(cfg, &mut s, would, &mut reason, d, eval_index);
    let report = FlexDiffReport {
        eval_index,
        difficulty_before: d,
        difficulty: s.effective_difficulty(),
        win_rate,
        norm_return,
        window_len: w.n,
        mu_w: w.mu_w,
        sigma_w: w.sigma_w,
        mu_r: w.mu_r,
        sigma_r: w.sigma_r,
        beta_w: w.beta_w,
        regime: regime(cfg, w.beta_w),
        d2r: w.d2r,
        momentum: m,
        tau_h: g.tau_h,
        tau_l: g.tau_l,
        stable: g.stable,
        decision,
        would,
        reason,
    };
    (s, report)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64) {
        assert!((a - b).abs() < 1e-12, "{a} != {b}");
    }

    #[test]
    fn statistics_by_hand() {
        let (m, s) = mean_std([0.2, 0.4, 0.6].into_iter());
        close(m, 0.4);
        // population variance ((0.04 + 0 + 0.04) / 3)
        close(s, (0.08f64 / 3.0).sqrt());
        // y = 1 + 2x exactly: slope 2.
        close(ols_slope([1.0, 3.0, 5.0, 7.0].into_iter()), 2.0);
        // x = 0..4, w = [0.1, 0.3, 0.2, 0.5, 0.4]: Sx=10, Sw=1.5, Sxw=3.8, Sxx=30
        // slope = (5*3.8 - 10*1.5) / (5*30 - 100) = 4/50 = 0.08
        close(ols_slope([0.1, 0.3, 0.2, 0.5, 0.4].into_iter()), 0.08);
        close(ols_slope([0.7].into_iter()), 0.0);
        let w: VecDeque<(f64, f64)> = [(0.0, 0.5), (0.0, 0.2), (0.0, 0.6)].into_iter().collect();
        close(second_difference(&w).unwrap(), 0.6 - 0.4 + 0.5);
        assert!(second_difference(&w.iter().copied().take(2).collect()).is_none());
    }

    #[test]
    fn thresholds_at_several_levels() {
        let p = FlexDiffConfig::paper();
        close(p.tau_h(5), 0.6);
        close(p.tau_h(10), 0.7);
        close(p.tau_l(5), 0.4);
        close(p.tau_l(10), 0.3);
        let r = FlexDiffConfig::reference_code();
        close(r.tau_h(5), 0.65);
        close(r.tau_h(7), 0.71);
        close(r.tau_h(10), 0.8);
        close(r.tau_l(5), 0.3);
        close(r.tau_l(2), 0.36);
    }

    #[test]
    fn momentum_is_the_ema_of_tanh() {
        let cfg = FlexDiffConfig {
            window: 3,
            ..FlexDiffConfig::paper()
        };
        let st = FlexDiffState::new(&cfg);
        let (st, r1) = step(&cfg, &st, 0, 0.2, 0.1);
        // one point: slope 0, no d2r: m = 0.9*0 + 0.1*tanh(0)
        close(r1.momentum, 0.0);
        let (st, r2) = step(&cfg, &st, 1, 0.4, 0.3);
        // slope over [0.2, 0.4] = 0.2
        close(r2.beta_w, 0.2);
        close(r2.momentum, 0.1 * 0.2f64.tanh());
        let (_, r3) = step(&cfg, &st, 2, 0.9, 0.2);
        // slope over [0.2,0.4,0.9] = (3*2.2 - 3*1.5)/(3*5 - 9) = 0.35; d2r = 0.2-0.6+0.1
        close(r3.beta_w, 0.35);
        close(r3.d2r.unwrap(), -0.3);
        let m2 = 0.1 * 0.2f64.tanh();
        close(r3.momentum, 0.9 * m2 + 0.1 * (0.35f64 - 0.15).tanh());
        assert_eq!(r3.regime, Regime::Improving);
    }

    fn cfg3() -> FlexDiffConfig {
        // Window 3 and gamma_m 0 (m = tanh of this cycle's input), so every branch is
        // reachable with numbers checked by hand.
        FlexDiffConfig {
            window: 3,
            gamma_m: 0.0,
            l_toler: 0.1,
            ..FlexDiffConfig::paper()
        }
    }

    fn with_window(cfg: &FlexDiffConfig, pairs: &[(f64, f64)]) -> FlexDiffState {
        FlexDiffState {
            window: pairs.iter().copied().collect(),
            ..FlexDiffState::new(cfg)
        }
    }

    /// Window w [0.78, 0.80, 0.82], r [0.8, 0.7, 0.8]: mu_w 0.8, sigma_w 0.0163,
    /// sigma_r 0.0471 < 0.1 * 0.7667; beta_w 0.02, d2r 0.2, m = tanh(0.02 + 0.1) = 0.1194.
    const RISING: [(f64, f64); 2] = [(0.78, 0.8), (0.80, 0.7)];

    #[test]
    fn hold_when_the_slope_alone_is_too_weak() {
        let cfg = cfg3();
        let st = with_window(&cfg, &[(0.78, 0.8), (0.80, 0.8)]);
        let (_, r) = step(&cfg, &st, 2, 0.82, 0.8);
        // Same wins, flat returns: m = tanh(0.02) = 0.019997 < 0.1.
        close(r.momentum, 0.02f64.tanh());
        assert!(r.stable && r.mu_w > r.tau_h);
        assert_eq!(r.decision, Decision::Hold, "{}", r.reason);
    }

    #[test]
    fn promotion_clears_the_window() {
        let cfg = cfg3();
        let (st, r) = step(&cfg, &with_window(&cfg, &RISING), 6, 0.82, 0.8);
        close(r.mu_w, 0.8);
        close(r.beta_w, 0.02);
        close(r.d2r.unwrap(), 0.2);
        close(r.momentum, 0.12f64.tanh());
        assert!(r.stable);
        assert_eq!(r.decision, Decision::Promote, "{}", r.reason);
        assert_eq!((r.difficulty_before, r.difficulty), (5, 6));
        assert!(st.window.is_empty(), "the paper preset clears the window");
        assert_eq!(st.last_switch, Some(6));
    }

    #[test]
    fn the_zeta_gate_needs_a_slope_above_zeta() {
        // RISING's window has beta_w = 0.02: it promotes without the gate (above),
        // passes a gate of 0.019 and is held by one of 0.021, with the reason.
        let gated = |zeta| FlexDiffConfig {
            zeta_gate: true,
            zeta,
            ..cfg3()
        };
        let (_, r) = step(&gated(0.019), &with_window(&cfg3(), &RISING), 6, 0.82, 0.8);
        assert_eq!(r.decision, Decision::Promote, "{}", r.reason);
        let (_, r) = step(&gated(0.021), &with_window(&cfg3(), &RISING), 6, 0.82, 0.8);
        assert_eq!(r.decision, Decision::Hold);
        assert!(
            r.reason.contains("beta_w 0.020 <= zeta 0.021"),
            "{}",
            r.reason
        );
        // Without the gate zeta only names the regime: no value changes a decision.
        let named = FlexDiffConfig {
            zeta: 0.5,
            ..cfg3()
        };
        let (_, r) = step(&named, &with_window(&cfg3(), &RISING), 6, 0.82, 0.8);
        assert_eq!(
            (r.decision, r.regime),
            (Decision::Promote, Regime::Stationary)
        );
    }

    #[test]
    fn promotion_at_d_max_is_a_reported_no_op() {
        let cfg = FlexDiffConfig {
            d_start: 10,
            ..cfg3()
        };
        // tau_h(10) = min(0.75, 0.7) = 0.7 < mu_w 0.8.
        let (st, r) = step(&cfg, &with_window(&cfg, &RISING), 0, 0.82, 0.8);
        assert_eq!(r.would, Decision::Promote);
        assert_eq!(r.decision, Decision::AtLimit);
        assert_eq!(st.difficulty, 10);
    }

    #[test]
    fn demotion_cooldown_on_the_global_index() {
        // Wins flat at 0.1 (mu_w < tau_l), returns zig-zag 0.2/0.6: d2r alternates -0.8
        // and +0.8, so m = tanh(-0.4) = -0.38 (demote) or +0.38 (hold).
        let cfg = FlexDiffConfig {
            after_switch: AfterSwitch::Cooldown(4),
            ..cfg3()
        };
        let st = with_window(&cfg, &[(0.1, 0.2), (0.1, 0.6)]);
        let (st, r) = step(&cfg, &st, 10, 0.1, 0.2);
        close(r.d2r.unwrap(), -0.8);
        assert_eq!(r.decision, Decision::Demote, "{}", r.reason);
        assert_eq!(st.difficulty, 4);
        assert_eq!(st.window.len(), 3, "a cooldown keeps the window");
        let (st, r) = step(&cfg, &st, 11, 0.1, 0.6);
        assert_eq!(r.decision, Decision::Hold);
        let (st, r) = step(&cfg, &st, 12, 0.1, 0.2);
        assert_eq!(r.would, Decision::Demote);
        assert_eq!(r.decision, Decision::BlockedByCooldown, "12 < 10 + 4");
        let (st, _) = step(&cfg, &st, 13, 0.1, 0.6);
        close(st.momentum, 0.4f64.tanh());
        let (st, r) = step(&cfg, &st, 14, 0.1, 0.2);
        assert_eq!(r.decision, Decision::Demote, "the cooldown ends at 10 + 4");
        assert_eq!(st.difficulty, 3);
    }

    #[test]
    fn a_flat_low_window_demotes_under_the_calibrated_gate_only() {
        // A level the agent cannot win at all: a full window of zero wins and constant
        // returns, so beta_w = d2r = 0 and the momentum stays exactly 0.
        for (cfg, demotes) in [
            (FlexDiffConfig::calibrated(), true),
            (FlexDiffConfig::paper(), false),
        ] {
            let mut st = FlexDiffState::new(&cfg);
            for i in 0..cfg.window as u64 - 1 {
                st = step(&cfg, &st, i, 0.0, 0.2).0;
            }
            let (st, r) = step(&cfg, &st, cfg.window as u64 - 1, 0.0, 0.2);
            close(r.momentum, 0.0);
            assert_eq!(r.decision == Decision::Demote, demotes, "{}", r.reason);
            assert_eq!(st.difficulty, if demotes { 4 } else { 5 });
        }
        // A low window that climbs (0, 0.03, ..., 0.27: fitted change +0.27) is kept.
        let cfg = FlexDiffConfig::calibrated();
        let mut st = FlexDiffState::new(&cfg);
        let mut last = None;
        for i in 0..cfg.window {
            let w = 0.03 * i as f64;
            let (s, r) = step(&cfg, &st, i as u64, w, 0.2 + 0.75 * w);
            st = s;
            last = Some(r);
        }
        let r = last.unwrap();
        assert!(r.mu_w < r.tau_l && r.beta_w > 0.0);
        assert_eq!(r.decision, Decision::Hold, "{}", r.reason);
    }

    #[test]
    fn a_level_that_failed_is_retried_after_a_growing_wait() {
        // Mastered at 7, nothing won at 8: promote after N, demote after N at 8, then
        // N * 2, N * 4 cycles at 7 before each retry of 8 (without the quick revert of a
        // failed promotion, which `a_promotion_that_wins_nothing_is_reverted` covers).
        let cfg = FlexDiffConfig {
            d_start: 7,
            revert_after: 0,
            ..FlexDiffConfig::calibrated()
        };
        let n = cfg.window;
        let mut st = FlexDiffState::new(&cfg);
        let (mut ups, mut downs) = (vec![], vec![]);
        for i in 0..12 * n as u64 {
            let w = if st.difficulty <= 7 { 0.9 } else { 0.0 };
            let (s, r) = step(&cfg, &st, i, w, 0.2 + 0.75 * w);
            match r.decision {
                Decision::Promote => ups.push(i),
                Decision::Demote => downs.push(i),
                _ => {}
            }
            st = s;
        }
        let n = n as u64;
        assert_eq!(ups, vec![n - 1, 4 * n - 1, 9 * n - 1]);
        assert_eq!(downs, vec![2 * n - 1, 5 * n - 1, 10 * n - 1]);
        assert_eq!(st.demoted_from.get(8), Some(&3));
        // Without the back-off (the paper's 1) the retries come every 2N cycles.
        let plain = FlexDiffConfig {
            retry_backoff: 1,
            ..cfg.clone()
        };
        let mut st = FlexDiffState::new(&plain);
        let mut ups = 0;
        for i in 0..12 * n {
            let w = if st.difficulty <= 7 { 0.9 } else { 0.0 };
            let (s, r) = step(&plain, &st, i, w, 0.2 + 0.75 * w);
            ups += (r.decision == Decision::Promote) as usize;
            st = s;
        }
        assert_eq!(ups, 6);
    }

    #[test]
    fn a_promotion_that_wins_nothing_is_reverted() {
        // Mastered at 7 (0.9): promoted at N-1; at 8 three cycles without a win revert it
        // at N+2, and the back-off then holds 7 for 2N cycles before the retry.
        let cfg = FlexDiffConfig {
            d_start: 7,
            ..FlexDiffConfig::calibrated()
        };
        assert_eq!(cfg.revert_after, 3);
        let n = cfg.window as u64;
        let run = |wins_at_8: &dyn Fn(u64) -> f64, cycles: u64| {
            let mut st = FlexDiffState::new(&cfg);
            let mut log = vec![];
            let mut since = 0;
            for i in 0..cycles {
                let w = if st.difficulty <= 7 {
                    0.9
                } else {
                    wins_at_8(since)
                };
                let (s, r) = step(&cfg, &st, i, w, 0.2 + 0.75 * w);
                since = if s.difficulty == st.difficulty {
                    since + 1
                } else {
                    0
                };
                if matches!(r.decision, Decision::Promote | Decision::Demote) {
                    log.push((i, r.decision, r.reason.clone()));
                }
                st = s;
            }
            (st, log)
        };
        let (st, log) = run(&|_| 0.0, 4 * n);
        let at: Vec<(u64, Decision)> = log.iter().map(|l| (l.0, l.1)).collect();
        assert_eq!(
            at,
            vec![
                (n - 1, Decision::Promote),
                (n + 2, Decision::Demote),
                (3 * n + 2, Decision::Promote),
                (3 * n + 5, Decision::Demote),
            ]
        );
        assert!(
            log[1].2.contains("no win in the first 3 cycles at 8"),
            "{}",
            log[1].2
        );
        assert_eq!(st.demoted_from.get(8), Some(&2));
        // One win in the first three cycles (1 of 32, the third) and the level is kept
        // until the full-window rules decide.
        let (_, log) = run(&|c| if c == 2 { 1.0 / 32.0 } else { 0.0 }, n + 6);
        assert_eq!(log.len(), 1, "{log:?}");
        // A level the run started at (not promoted into) is left only by the window rules.
        let cfg0 = FlexDiffConfig::calibrated();
        let mut st = FlexDiffState::new(&cfg0);
        for i in 0..n - 1 {
            let (s, r) = step(&cfg0, &st, i, 0.0, 0.2);
            assert_eq!(r.decision, Decision::WindowFilling);
            st = s;
        }
        let (st, r) = step(&cfg0, &st, n - 1, 0.0, 0.2);
        assert_eq!(r.decision, Decision::Demote);
        assert!(r.reason.contains("full window"), "{}", r.reason);
        // ...and a demotion is not a promotion: at 4, zeros again wait for a full window.
        assert!(!st.promoted_into);
        let mut st = st;
        for i in n..n + 3 {
            let (s, r) = step(&cfg0, &st, i, 0.0, 0.2);
            assert_eq!(r.decision, Decision::WindowFilling);
            st = s;
        }
        // The paper never reverts.
        assert_eq!(FlexDiffConfig::paper().revert_after, 0);
    }

    #[test]
    fn demotion_at_d_min_is_a_reported_no_op() {
        let cfg = FlexDiffConfig {
            d_start: 1,
            ..cfg3()
        };
        let st = with_window(&cfg, &[(0.1, 0.2), (0.1, 0.6)]);
        let (st, r) = step(&cfg, &st, 0, 0.1, 0.2);
        assert_eq!(r.would, Decision::Demote);
        assert_eq!(r.decision, Decision::AtLimit);
        assert_eq!(st.difficulty, 1);
    }

    #[test]
    fn pin_reports_would_be_decision_and_release_keeps_window() {
        let cfg = cfg3();
        let st = FlexDiffState {
            pinned: Some(3),
            ..with_window(&cfg, &RISING)
        };
        let (mut st, r) = step(&cfg, &st, 0, 0.82, 0.8);
        assert_eq!(r.decision, Decision::Pinned);
        assert_eq!(r.would, Decision::Promote);
        assert_eq!(r.difficulty, 3);
        // Thresholds are those of the pinned level: tau_h(3) = 0.56.
        close(r.tau_h, 0.56);
        st.pinned = None;
        assert_eq!(st.window.len(), 3);
    }

    #[test]
    fn window_must_fill_before_switching() {
        let cfg = FlexDiffConfig::paper();
        let mut st = FlexDiffState::new(&cfg);
        for i in 0..19 {
            let (s, r) = step(&cfg, &st, i, 1.0, 1.0);
            assert_eq!(r.decision, Decision::WindowFilling);
            st = s;
        }
    }

    #[test]
    fn bad_configs_are_rejected() {
        let short = FlexDiffConfig {
            window: 2,
            ..FlexDiffConfig::paper()
        };
        assert!(short.validate().unwrap_err().contains("at least 3"));
        let bad = FlexDiffConfig {
            d_max: 11,
            ..FlexDiffConfig::paper()
        };
        assert!(bad.validate().is_err());
        let no_retry = FlexDiffConfig {
            retry_backoff: 0,
            ..FlexDiffConfig::calibrated()
        };
        assert!(no_retry.validate().unwrap_err().contains("retry_backoff"));
        assert!(
            FlexDiffConfig::preset("nope")
                .unwrap_err()
                .contains("unknown FlexDiff preset")
        );
        for p in ["paper", "reference-code", "calibrated"] {
            FlexDiffConfig::preset(p).unwrap().validate().unwrap();
        }
    }
}
