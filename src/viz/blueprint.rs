//! The default layouts sent with every recording, so a new user (and a file opened
//! later) sees everything without arranging: the battle, the curriculum and learning on
//! the `env_step` timeline, one scale per plot. A battle-only recording gets the battle
//! and its log, never empty plots.

use rerun::RecordingStream;
use rerun::blueprint::{
    Blueprint, BlueprintActivation, ContainerLike, Grid, Horizontal, Spatial2DView, Tabs,
    TextLogView, TimePanel, TimeSeriesView, Vertical,
};

/// A plot of the layout: its title and the series (entity paths) it holds, of one scale.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PlotSpec {
    pub title: &'static str,
    pub paths: &'static [&'static str],
}

const fn plot(title: &'static str, paths: &'static [&'static str]) -> PlotSpec {
    PlotSpec { title, paths }
}

/// The curriculum, side by side: what FlexDiff decides and what it decides from.
pub const CURRICULUM: &[PlotSpec] = &[
    plot(
        "Training level d_t and the next level",
        &["curriculum/difficulty", "curriculum/next_difficulty"],
    ),
    plot(
        "Win rate at the training level: window mu_w +- sigma_w, tau_h, tau_l",
        &[
            "curriculum/win_rate",
            "curriculum/window/mu_w",
            "curriculum/window/upper",
            "curriculum/window/lower",
            "curriculum/tau_h",
            "curriculum/tau_l",
        ],
    ),
    plot(
        "Momentum m_t and its gates +-L_toler",
        &[
            "curriculum/momentum/m_t",
            "curriculum/momentum/gate_up",
            "curriculum/momentum/gate_down",
        ],
    ),
    plot(
        "beta_w (window slope) and d2r (second difference)",
        &["curriculum/beta_w", "curriculum/d2r"],
    ),
];

/// One tab each: the test at the fixed level, then learning and CGRPA.
pub const DETAILS: &[PlotSpec] = &[
    plot("Test win rate at the fixed level", &["test/win_rate"]),
    plot("Test return", &["test/return"]),
    plot(
        "Normalised return at the training level",
        &["curriculum/norm_return"],
    ),
    plot("Stable S (1: window stable)", &["curriculum/stable"]),
    plot("Loss", &["learning/loss"]),
    plot("Grad norm", &["learning/grad_norm"]),
    plot("Epsilon", &["learning/epsilon"]),
    plot("|TD error|", &["learning/td_error_abs"]),
    plot("Q of the taken actions", &["learning/q_taken_mean"]),
    plot("Env steps per second", &["learning/steps_per_second"]),
    plot(
        "CGRPA advantage: mean and sd",
        &["cgrpa/adv_mean", "cgrpa/adv_std"],
    ),
    plot("CGRPA KL", &["cgrpa/kl_mean"]),
    plot(
        "CGRPA shares: TD fraction, KL share, shift",
        &["cgrpa/td_fraction", "cgrpa/kl_share", "cgrpa/shift_rel"],
    ),
];

/// Every plot of the training layout.
pub fn plots() -> impl Iterator<Item = &'static PlotSpec> {
    CURRICULUM.iter().chain(DETAILS)
}

fn view(p: &PlotSpec) -> ContainerLike {
    TimeSeriesView::new(p.title)
        .with_contents(p.paths.iter().map(|s| format!("/{s}")))
        .into()
}

/// What a recording holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Layout {
    /// A training run: battles, curriculum, learning, events.
    Training,
    /// Battles only (the sample recordings): the battle view and its log.
    Battles,
}

fn battle() -> Spatial2DView {
    Spatial2DView::new("Battle").with_origin("/battle")
}

pub fn layout(kind: Layout) -> Blueprint {
    match kind {
        Layout::Battles => Blueprint::new(
            Vertical::new([
                battle().into(),
                TextLogView::new("Battle log")
                    .with_contents(["/battle/log"])
                    .into(),
            ])
            .with_row_shares([4.0, 1.0]),
        )
        .with_time_panel(TimePanel::new().with_timeline(crate::viz::battle::GAME_STEP)),
        Layout::Training => {
            let curriculum = Grid::new(CURRICULUM.iter().map(view))
                .with_grid_columns(2)
                .with_name("Curriculum");
            let details = Tabs::new(DETAILS.iter().map(view)).with_name("Test and learning");
            let events = TextLogView::new("Events").with_contents(["/events", "/battle/log"]);
            let right = Vertical::new([curriculum.into(), details.into(), events.into()])
                .with_row_shares([3.0, 2.0, 1.2]);
            Blueprint::new(
                Horizontal::new([battle().into(), right.into()]).with_column_shares([1.0, 1.3]),
            )
            // Curves over the run, not battle frames: a 60k-step run fills the axis.
            // (Rerun's "following" play state would narrow every plot to the cursor.)
            .with_time_panel(TimePanel::new().with_timeline(crate::viz::battle::ENV_STEP))
        }
    }
}

pub fn send(rec: &RecordingStream, kind: Layout) -> anyhow::Result<()> {
    layout(kind).send(
        rec,
        BlueprintActivation {
            make_active: true,
            make_default: true,
        },
    )?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_series_is_in_exactly_one_plot() {
        let mut seen = std::collections::HashSet::new();
        for p in plots() {
            assert!(!p.paths.is_empty(), "{} is empty", p.title);
            for path in p.paths {
                assert!(seen.insert(*path), "{path} is in two plots");
            }
        }
    }
}
