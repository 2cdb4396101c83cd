//! The live tab's plots, one scale each: win rates with FlexDiff's window and band, the
//! training level as a step function, m_t with its gates, and one learning metric the
//! user picks, smoothed as TensorBoard smooths. Every plot's x axis is env steps.

use crate::train::run::metrics::CycleRecord;
use egui_plot::{Corner, HLine, Legend, Line, LineStyle, Plot, PlotPoints};

/// A learning curve the metric picker offers.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Metric {
    Loss,
    GradNorm,
    Epsilon,
    TestReturn,
    TdError,
    QTaken,
    StepsPerSecond,
    CgrpaShift,
    KlShare,
    AdvStd,
}

impl Metric {
    pub const ALL: [Metric; 10] = [
        Metric::Loss,
        Metric::GradNorm,
        Metric::Epsilon,
        Metric::TestReturn,
        Metric::TdError,
        Metric::QTaken,
        Metric::StepsPerSecond,
        Metric::CgrpaShift,
        Metric::KlShare,
        Metric::AdvStd,
    ];

    /// The picker's entry and the plot's y-axis title (with its unit).
    pub fn label(self) -> &'static str {
        match self {
            Metric::Loss => "loss (cycle mean)",
            Metric::GradNorm => "grad norm (before clipping)",
            Metric::Epsilon => "epsilon (exploration)",
            Metric::TestReturn => "test return (reward units)",
            Metric::TdError => "|TD error| (cycle mean)",
            Metric::QTaken => "Q of the taken actions",
            Metric::StepsPerSecond => "env steps per second",
            Metric::CgrpaShift => "CGRPA shift (|lambda| rms A / |Q_tot|)",
            Metric::KlShare => "CGRPA KL share of the loss",
            Metric::AdvStd => "CGRPA advantage sd",
        }
    }

    pub fn value(self, c: &CycleRecord) -> Option<f64> {
        match self {
            Metric::Loss => c.loss,
            Metric::GradNorm => c.grad_norm,
            Metric::Epsilon => Some(c.epsilon),
            Metric::TestReturn => Some(c.test_return),
            Metric::TdError => c.td_error_abs,
            Metric::QTaken => c.q_taken_mean,
            Metric::StepsPerSecond => Some(c.steps_per_second),
            Metric::CgrpaShift => c.cgrpa_shift_rel,
            Metric::KlShare => c.kl_share,
            Metric::AdvStd => c.adv_std,
        }
    }
}

/// The user's choices on the plots.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlotChoice {
    pub metric: Metric,
    /// TensorBoard's smoothing weight, 0 (raw) to 0.99.
    pub smoothing: f64,
}

impl Default for PlotChoice {
    fn default() -> Self {
        PlotChoice {
            metric: Metric::Loss,
            smoothing: 0.6,
        }
    }
}

/// `(env step, value)` for every cycle where `f` has a value.
pub fn series(cycles: &[CycleRecord], f: impl Fn(&CycleRecord) -> Option<f64>) -> Vec<[f64; 2]> {
    cycles
        .iter()
        .filter_map(|c| f(c).map(|v| [c.env_steps as f64, v]))
        .collect()
}

/// The level training played, as a step function: flat while a level is played, a
/// vertical step at the env step where it changed; `now` extends the last level to the
/// current env step (a level pinned between cycles shows there too).
pub fn difficulty_steps(cycles: &[CycleRecord], now: Option<(u64, u8)>) -> Vec<[f64; 2]> {
    let mut raw = Vec::new();
    if let Some(first) = cycles.first() {
        raw.push([0.0, first.difficulty as f64]);
    }
    for c in cycles {
        let x = c.env_steps as f64;
        raw.push([x, c.difficulty as f64]);
        raw.push([x, c.next_difficulty as f64]);
    }
    if let (Some((t, d)), Some(&[last_x, last_y])) = (now, raw.last()) {
        let x = (t as f64).max(last_x);
        raw.push([x, last_y]);
        raw.push([x, d as f64]);
    }
    // Drop repeats and the inner points of flat stretches.
    let mut pts: Vec<[f64; 2]> = Vec::new();
    for p in raw {
        let n = pts.len();
        if pts.last() == Some(&p) {
            continue;
        }
        if n >= 2 && pts[n - 1][1] == p[1] && pts[n - 2][1] == p[1] {
            pts[n - 1] = p;
        } else {
            pts.push(p);
        }
    }
    pts
}

/// TensorBoard's smoothing: an exponential moving average with weight `w`, debiased so
/// that the first points are not pulled toward zero. `w = 0` returns the points as they are.
pub fn smooth(points: &[[f64; 2]], w: f64) -> Vec<[f64; 2]> {
    let w = w.clamp(0.0, 0.999);
    let mut last = 0.0;
    let mut weight = 1.0;
    points
        .iter()
        .map(|&[x, y]| {
            last = last * w + (1.0 - w) * y;
            weight *= w;
            [x, last / (1.0 - weight)]
        })
        .collect()
}

fn plot<'a>(id: &'a str, height: f32, y_title: &'a str) -> Plot<'a> {
    Plot::new(id)
        .height(height)
        .x_axis_label("env steps")
        .y_axis_label(y_title)
        .y_axis_min_width(36.0)
        // The newest data is on the right: the legend goes where the oldest is.
        .legend(
            Legend::default()
                .position(Corner::LeftTop)
                .text_style(egui::TextStyle::Small)
                .background_alpha(0.6),
        )
}

fn line(name: &str, pts: Vec<[f64; 2]>) -> Line<'static> {
    Line::new(name.to_string(), PlotPoints::from(pts))
}

/// All the live plots, sharing `height` each.
pub fn live(
    ui: &mut egui::Ui,
    cycles: &[CycleRecord],
    now: Option<(u64, u8)>,
    l_toler: f64,
    choice: &mut PlotChoice,
    height: f32,
) {
    ui.small(
        "drag to pan, scroll to zoom, double-click a plot to follow new data again; x: env steps",
    );
    ui.label(egui::RichText::new("Win rate").strong());
    plot("win", height, "win rate")
        .include_y(0.0)
        .include_y(1.0)
        .show(ui, |p| {
            p.line(line(
                "current level (cycle)",
                series(cycles, |c| c.cur_win_rate),
            ));
            p.line(line("window mean mu_w", series(cycles, |c| c.fd_mu_w)));
            let band = |sign: f64| series(cycles, move |c| Some(c.fd_mu_w? + sign * c.fd_sigma_w?));
            p.line(line("mu_w ± sigma_w", band(1.0)).style(LineStyle::dashed_dense()));
            p.line(line("mu_w ± sigma_w", band(-1.0)).style(LineStyle::dashed_dense()));
            p.line(line("tau_h", series(cycles, |c| c.fd_tau_h)).style(LineStyle::dashed_loose()));
            p.line(line("tau_l", series(cycles, |c| c.fd_tau_l)).style(LineStyle::dashed_loose()));
            p.line(line(
                "test (fixed level)",
                series(cycles, |c| Some(c.test_win_rate)),
            ));
        });
    ui.label(egui::RichText::new("Training level d_t").strong());
    plot("difficulty", height * 0.8, "level (1-10)")
        .include_y(1.0)
        .include_y(10.0)
        .show(ui, |p| {
            p.line(line("d_t", difficulty_steps(cycles, now)));
        });
    ui.label(egui::RichText::new("FlexDiff momentum m_t").strong());
    plot("momentum", height * 0.8, "m_t")
        .include_y(-l_toler * 1.5)
        .include_y(l_toler * 1.5)
        .show(ui, |p| {
            p.line(line("m_t", series(cycles, |c| c.fd_momentum)));
            p.hline(HLine::new("+L_toler (up gate)", l_toler).style(LineStyle::dashed_loose()));
            p.hline(HLine::new("-L_toler (down gate)", -l_toler).style(LineStyle::dashed_loose()));
        });
    ui.horizontal_wrapped(|ui| {
        ui.label(egui::RichText::new("Learning").strong());
        egui::ComboBox::from_label("metric")
            .selected_text(choice.metric.label())
            .show_ui(ui, |ui| {
                for m in Metric::ALL {
                    ui.selectable_value(&mut choice.metric, m, m.label());
                }
            });
        ui.add(egui::Slider::new(&mut choice.smoothing, 0.0..=0.99).text("smoothing"));
    });
    let metric = choice.metric;
    let raw = series(cycles, |c| metric.value(c));
    if raw.is_empty() {
        ui.weak(format!("no {} in this run yet", metric.label()));
    }
    plot("learning", height, metric.label()).show(ui, |p| {
        if choice.smoothing > 0.0 {
            p.line(line("smoothed", smooth(&raw, choice.smoothing)));
        }
        p.line(line("raw", raw).style(if choice.smoothing > 0.0 {
            LineStyle::dotted_dense()
        } else {
            LineStyle::Solid
        }));
    });
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cycle(env_steps: u64, difficulty: u8, next: u8) -> CycleRecord {
        CycleRecord {
            env_steps,
            difficulty,
            next_difficulty: next,
            ..CycleRecord::default()
        }
    }

    #[test]
    fn the_level_is_a_step_at_the_env_step_where_it_changed() {
        let cycles = [
            cycle(10_000, 5, 5),
            cycle(20_000, 5, 6),
            cycle(30_000, 6, 6),
            cycle(40_000, 6, 4),
        ];
        let pts = difficulty_steps(&cycles, Some((45_000, 4)));
        assert_eq!(
            pts,
            vec![
                [0.0, 5.0],
                [20_000.0, 5.0],
                [20_000.0, 6.0],
                [40_000.0, 6.0],
                [40_000.0, 4.0],
                [45_000.0, 4.0]
            ]
        );
        // A pin between cycles: a step at the current env step.
        let pinned = difficulty_steps(&cycles, Some((42_000, 9)));
        assert_eq!(
            &pinned[pinned.len() - 2..],
            &[[42_000.0, 4.0], [42_000.0, 9.0]]
        );
        assert!(difficulty_steps(&[], None).is_empty());
    }

    #[test]
    fn smoothing_is_tensorboards_debiased_average() {
        let pts = [[0.0, 1.0], [1.0, 3.0], [2.0, 3.0]];
        assert_eq!(smooth(&pts, 0.0), pts.to_vec());
        let s = smooth(&pts, 0.5);
        // Debiased: the first point is itself, not half of it.
        assert!((s[0][1] - 1.0).abs() < 1e-12);
        // (0.5 * 0.5 * 1 + 0.5 * 3) / (1 - 0.25) = 1.75 / 0.75
        assert!((s[1][1] - 1.75 / 0.75).abs() < 1e-12);
        assert_eq!(
            s.iter().map(|p| p[0]).collect::<Vec<_>>(),
            vec![0.0, 1.0, 2.0]
        );
    }

    #[test]
    fn every_metric_reads_its_own_field() {
        let c = CycleRecord {
            loss: Some(0.5),
            grad_norm: Some(2.0),
            epsilon: 0.3,
            kl_share: Some(0.1),
            ..CycleRecord::default()
        };
        assert_eq!(Metric::Loss.value(&c), Some(0.5));
        assert_eq!(Metric::GradNorm.value(&c), Some(2.0));
        assert_eq!(Metric::Epsilon.value(&c), Some(0.3));
        assert_eq!(Metric::KlShare.value(&c), Some(0.1));
        assert_eq!(Metric::CgrpaShift.value(&c), None);
        let labels: std::collections::HashSet<_> = Metric::ALL.iter().map(|m| m.label()).collect();
        assert_eq!(labels.len(), Metric::ALL.len());
    }
}
