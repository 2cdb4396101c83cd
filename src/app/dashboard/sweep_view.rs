//! `clmarl dashboard SWEEP_DIR`: every run of a sweep as a row (state, env steps, level,
//! last test win rate, a sparkline of it), refreshed live; a click opens one run's panel,
//! attached to its process or read-only on its files.

use super::Dashboard;
use super::attach::attach;
use crate::app::control::{client, protocol::Ask};
use crate::app::sweep::plan::{Experiment, PlannedRun, plan};
use crate::app::sweep::{RunState, run_state};
use anyhow::{Context, Result};
use std::path::{Path, PathBuf};
use std::time::Duration;

/// How often the rows are read again.
pub const REFRESH_EVERY: Duration = Duration::from_secs(2);

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RowState {
    /// Planned, not started.
    Waiting,
    Running,
    Paused,
    Finished,
    /// Stopped before its budget, with a checkpoint to resume from.
    Stopped,
    /// Started, no checkpoint yet (killed early, or just starting without an endpoint).
    Incomplete,
}

impl RowState {
    pub fn words(self) -> &'static str {
        match self {
            RowState::Waiting => "waiting",
            RowState::Running => "running",
            RowState::Paused => "paused",
            RowState::Finished => "finished",
            RowState::Stopped => "stopped (resumable)",
            RowState::Incomplete => "incomplete",
        }
    }
}

/// One run of the sweep as the overview shows it.
#[derive(Debug, Clone, PartialEq)]
pub struct SweepRow {
    pub id: String,
    pub dir: PathBuf,
    pub state: RowState,
    pub t_env: u64,
    pub t_max: u64,
    /// The level training plays (live), or the last cycle's next level.
    pub level: Option<u8>,
    pub pinned: bool,
    pub test_win: Option<f64>,
    /// Test win rate per cycle, for the sparkline.
    pub curve: Vec<f64>,
}

/// The plan whose runs are on disk: the quick one, or the `[full]` one where more of
/// its run directories exist.
fn chosen_plan(exp: &Experiment, dir: &Path) -> Result<Vec<PlannedRun>> {
    let quick = plan(exp, false)?;
    let on_disk = |runs: &[PlannedRun]| runs.iter().filter(|r| dir.join(&r.id).exists()).count();
    Ok(match plan(exp, true) {
        Ok(full) if on_disk(&full) > on_disk(&quick) => full,
        _ => quick,
    })
}

/// Every planned run of the sweep in `dir` (its output directory, holding the
/// experiment.toml that `clmarl sweep` copies there), in plan order.
pub fn rows(dir: &Path) -> Result<Vec<SweepRow>> {
    let file = dir.join("experiment.toml");
    let text = std::fs::read_to_string(&file).with_context(|| {
        format!(
            "{} is neither a run directory nor a sweep's output (no experiment.toml)",
            dir.display()
        )
    })?;
    let exp = Experiment::parse(&text).with_context(|| format!("in {}", file.display()))?;
    let mut out = vec![];
    for r in chosen_plan(&exp, dir)? {
        let run_dir = dir.join(&r.id);
        let metrics = crate::train::run::metrics::read_jsonl(&run_dir.join("metrics.jsonl"))
            .unwrap_or_default();
        let last = metrics.last();
        let live = client::ask(&run_dir, Ask::Status)
            .ok()
            .and_then(|r| r.state);
        let state = match (live, run_state(&run_dir)) {
            (Some(s), _) if s.paused => RowState::Paused,
            (Some(_), _) => RowState::Running,
            (None, RunState::Missing) => RowState::Waiting,
            (None, RunState::Finished) => RowState::Finished,
            (None, RunState::Resumable) => RowState::Stopped,
            (None, RunState::Incomplete) => RowState::Incomplete,
        };
        out.push(SweepRow {
            id: r.id.clone(),
            dir: run_dir,
            state,
            t_env: live.map_or(last.map_or(0, |c| c.env_steps), |s| s.t_env),
            t_max: r.steps,
            level: live
                .map(|s| s.difficulty)
                .or(last.map(|c| c.next_difficulty)),
            pinned: live.is_some_and(|s| s.pinned),
            test_win: last.map(|c| c.test_win_rate),
            curve: metrics.iter().map(|c| c.test_win_rate).collect(),
        });
    }
    Ok(out)
}

/// The overview, and the one run opened from it.
pub struct SweepView {
    pub dir: PathBuf,
    pub rows: Vec<SweepRow>,
    pub error: Option<String>,
    /// Fresh tables from the reader thread: asking every run's endpoint can wait on a
    /// busy run, which must never stall the window.
    fresh: crossbeam::channel::Receiver<Result<Vec<SweepRow>, String>>,
    /// The run opened from the table (its id and its panel).
    pub open: Option<(String, Box<Dashboard>)>,
}

impl SweepView {
    pub fn new(dir: &Path) -> Result<SweepView> {
        let table = rows(dir)?;
        let (tx, fresh) = crossbeam::channel::bounded(1);
        let reading = dir.to_path_buf();
        // Ends when the view is gone (its receiver dropped).
        std::thread::Builder::new()
            .name("sweep-overview".into())
            .spawn(move || {
                loop {
                    std::thread::sleep(REFRESH_EVERY);
                    if tx
                        .send(rows(&reading).map_err(|e| format!("{e:#}")))
                        .is_err()
                    {
                        break;
                    }
                }
            })?;
        Ok(SweepView {
            dir: dir.to_path_buf(),
            rows: table,
            error: None,
            fresh,
            open: None,
        })
    }

    /// Take the newest table the reader has, if it has one.
    fn refresh(&mut self) {
        while let Ok(r) = self.fresh.try_recv() {
            match r {
                Ok(r) => {
                    self.rows = r;
                    self.error = None;
                }
                Err(e) => self.error = Some(e),
            }
        }
    }

    /// Open one run's panel: attached where its process runs, read-only otherwise.
    pub fn open_run(&mut self, index: usize) {
        let Some(row) = self.rows.get(index) else {
            return;
        };
        let dash = match attach(&row.dir) {
            Ok(a) => a.into_dashboard(),
            Err(e) => {
                self.error = Some(format!("{}: {e:#}", row.id));
                return;
            }
        };
        self.open = Some((row.id.clone(), Box::new(dash)));
    }

    pub fn ui(&mut self, ui: &mut egui::Ui) {
        if let Some((id, dash)) = &mut self.open {
            let mut back = false;
            ui.horizontal(|ui| {
                back = ui.button("Back to all runs").clicked();
                ui.strong(id.as_str());
            });
            if back {
                self.open = None;
                return;
            }
            dash.ui(ui);
            return;
        }
        self.refresh();
        let count = |s: RowState| self.rows.iter().filter(|r| r.state == s).count();
        ui.heading(format!("Sweep {}", self.dir.display()));
        ui.label(format!(
            "{} runs: {} running, {} paused, {} finished, {} stopped, {} waiting (read every {} s; Open shows a run's panel)",
            self.rows.len(),
            count(RowState::Running),
            count(RowState::Paused),
            count(RowState::Finished),
            count(RowState::Stopped) + count(RowState::Incomplete),
            count(RowState::Waiting),
            REFRESH_EVERY.as_secs()
        ));
        if let Some(e) = &self.error {
            ui.colored_label(egui::Color32::LIGHT_RED, e);
        }
        let mut open = None;
        egui::ScrollArea::vertical().show(ui, |ui| {
            egui::Grid::new("sweep_rows")
                .striped(true)
                .num_columns(7)
                .show(ui, |ui| {
                    for h in [
                        "run",
                        "state",
                        "env steps",
                        "level",
                        "test win",
                        "test win over the run",
                        "",
                    ] {
                        ui.strong(h);
                    }
                    ui.end_row();
                    for (i, r) in self.rows.iter().enumerate() {
                        ui.label(&r.id);
                        ui.label(r.state.words());
                        ui.label(format!(
                            "{} / {} ({:.0}%)",
                            r.t_env,
                            r.t_max,
                            (100.0 * r.t_env as f64 / r.t_max.max(1) as f64).min(100.0)
                        ));
                        ui.label(match r.level {
                            Some(l) if r.pinned => format!("{l} (pinned)"),
                            Some(l) => l.to_string(),
                            None => "-".into(),
                        });
                        ui.label(r.test_win.map_or("-".into(), |w| format!("{w:.2}")));
                        sparkline(ui, &r.curve);
                        if r.state != RowState::Waiting && ui.button("Open").clicked() {
                            open = Some(i);
                        }
                        ui.end_row();
                    }
                });
        });
        if let Some(i) = open {
            self.open_run(i);
        }
        // Soon after the reader's next table, whenever it comes.
        ui.ctx().request_repaint_after(REFRESH_EVERY / 4);
    }
}

/// A small line of values in [0, 1], newest on the right.
fn sparkline(ui: &mut egui::Ui, values: &[f64]) {
    let (resp, painter) = ui.allocate_painter(egui::vec2(140.0, 22.0), egui::Sense::hover());
    let r = resp.rect;
    painter.rect_filled(r, 2.0, egui::Color32::from_gray(30));
    if values.len() >= 2 {
        let n = values.len() - 1;
        let pts: Vec<egui::Pos2> = values
            .iter()
            .enumerate()
            .map(|(i, v)| {
                egui::pos2(
                    r.left() + r.width() * i as f32 / n as f32,
                    r.bottom() - r.height() * v.clamp(0.0, 1.0) as f32,
                )
            })
            .collect();
        painter.add(egui::Shape::line(
            pts,
            egui::Stroke::new(1.5, egui::Color32::from_rgb(66, 133, 244)),
        ));
    }
}
