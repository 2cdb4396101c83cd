//! The dashboard: our egui panel beside the Rerun viewer. It shows what Rerun does not
//! (run status, FlexDiff's state and reason, compact live plots, a minimap) and drives
//! the training thread with typed commands; its replay tab scrubs recorded battles on its
//! own canvas, so replay works without the Rerun viewer.

pub mod ab_probe;
pub mod attach;
pub mod channel;
mod draw;
pub mod plots;
pub mod replay;
pub mod sweep_view;

use crate::train::run::metrics::CycleRecord;
use crate::train::run::progress::duration_words;
use crate::train::run::telemetry::{AckState, Command, Origin, Request, confirmation};
use channel::{MiniFrame, Status, UiMsg};
use crossbeam::channel::{Receiver, Sender};
use std::collections::VecDeque;
use std::time::Instant;

/// A command the trainer carried out, with its state after it and the words for it.
#[derive(Debug, Clone, PartialEq)]
pub struct Ack {
    pub cmd: Command,
    pub state: AckState,
    pub text: String,
}

/// Facts about the run that do not change.
#[derive(Debug, Clone, PartialEq)]
pub struct RunInfo {
    pub map: String,
    pub method: String,
    pub schedule: String,
    pub t_max: u64,
    pub test_difficulty: u8,
    pub l_toler: f64,
    pub run_dir: String,
    /// Shown under the heading (`--demo`'s settings), if any.
    pub note: Option<String>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Tab {
    Live,
    /// A finished run's curves, read back from its metrics.jsonl.
    Curves,
    Replay,
    /// Every run of a sweep (`clmarl dashboard SWEEP_DIR`).
    Sweep,
}

/// A finished run's curves for the Curves tab.
#[derive(Debug, Clone, PartialEq)]
pub struct Curves {
    /// What they are of (the run directory).
    pub name: String,
    pub cycles: Vec<CycleRecord>,
    pub l_toler: f64,
}

pub struct Dashboard {
    pub info: Option<RunInfo>,
    rx: Option<Receiver<UiMsg>>,
    cmd: Option<Sender<Request>>,
    pub status: Option<Status>,
    pub cycles: Vec<CycleRecord>,
    pub events: VecDeque<String>,
    /// Confirmations of commands, newest last.
    pub acks: Vec<Ack>,
    pub frame: Option<MiniFrame>,
    pub paused: bool,
    pub difficulty: Option<u8>,
    /// Whether the training level is pinned (from the trainer's confirmations).
    pub pinned: bool,
    pub finished: Option<Result<String, String>>,
    /// When the run's end arrived: elapsed time stops there.
    finished_at: Option<Instant>,
    /// The learning plot's metric and smoothing.
    pub plot_choice: plots::PlotChoice,
    /// A finished run's curves (`clmarl replay RUN_DIR`).
    pub curves: Option<Curves>,
    /// A sweep's overview (`clmarl dashboard SWEEP_DIR`).
    pub sweep: Option<sweep_view::SweepView>,
    /// Attached to a run another process trains (`clmarl dashboard RUN_DIR`): elapsed is
    /// the run's own, and there is no live battle to draw.
    pub attached: bool,
    /// Whether the window has been placed on the screen yet.
    placed: bool,
    /// A Rerun viewer window was started beside this one: take the right of the screen.
    pub beside_viewer: bool,
    pub tab: Tab,
    pub replay: replay::ReplayTab,
    started: Instant,
    frames: u64,
    fps_window: (Instant, u64),
    pub fps: f32,
    /// How often the panel redraws on its own (new data shows at this rate; input
    /// redraws at once). Software rendering costs the trainer CPU, so it is low.
    pub refresh: std::time::Duration,
    /// Choose `refresh` from the OpenGL renderer at the first frame ([`auto_ui_fps`]).
    pub refresh_auto: bool,
    /// The OpenGL renderer's name, once known (shown beside the frame rate).
    pub renderer: Option<String>,
    /// The in-run measurement of the panel's cost (hidden `--ui-ab-secs`).
    pub ab: Option<ab_probe::AbProbe>,
}

/// Redraws a second when `--ui-fps` is not given: software OpenGL (Mesa's llvmpipe,
/// softpipe, swrast) draws on the CPU that the training step uses, about 18 ms of CPU per
/// frame of this panel here, so it redraws twice a second; a GPU redraws ten times.
pub fn auto_ui_fps(renderer: Option<&str>) -> f64 {
    let software = ["llvmpipe", "softpipe", "swrast", "software", "swr"];
    match renderer.map(str::to_ascii_lowercase) {
        Some(r) if !software.iter().any(|s| r.contains(s)) => 10.0,
        // Unknown renderer: assume the cautious case.
        _ => 2.0,
    }
}

impl Dashboard {
    /// A dashboard driving a training thread.
    pub fn live(
        info: RunInfo,
        rx: Receiver<UiMsg>,
        cmd: Sender<Request>,
        paused: bool,
        pinned: bool,
    ) -> Dashboard {
        Dashboard {
            info: Some(info),
            rx: Some(rx),
            cmd: Some(cmd),
            paused,
            pinned,
            ..Dashboard::empty(Tab::Live)
        }
    }

    /// A replay-only dashboard.
    pub fn replay_only(tab: replay::ReplayTab) -> Dashboard {
        Dashboard {
            replay: tab,
            ..Dashboard::empty(Tab::Replay)
        }
    }

    /// A sweep's overview.
    pub fn sweep_overview(view: sweep_view::SweepView) -> Dashboard {
        Dashboard {
            sweep: Some(view),
            ..Dashboard::empty(Tab::Sweep)
        }
    }

    /// A finished run: its curves (opened first) and its recorded battles.
    pub fn finished_run(curves: Curves, tab: replay::ReplayTab) -> Dashboard {
        Dashboard {
            replay: tab,
            curves: Some(curves),
            ..Dashboard::empty(Tab::Curves)
        }
    }

    fn empty(tab: Tab) -> Dashboard {
        Dashboard {
            info: None,
            rx: None,
            cmd: None,
            status: None,
            cycles: vec![],
            events: VecDeque::new(),
            acks: vec![],
            frame: None,
            paused: false,
            difficulty: None,
            pinned: false,
            finished: None,
            finished_at: None,
            plot_choice: plots::PlotChoice::default(),
            curves: None,
            sweep: None,
            attached: false,
            placed: false,
            beside_viewer: false,
            tab,
            replay: replay::ReplayTab::default(),
            started: Instant::now(),
            frames: 0,
            fps_window: (Instant::now(), 0),
            fps: 0.0,
            refresh: std::time::Duration::from_millis(250),
            refresh_auto: false,
            renderer: None,
            ab: None,
        }
    }

    /// Drain the channel (never blocks).
    pub fn poll(&mut self) {
        let Some(rx) = &self.rx else { return };
        while let Ok(m) = rx.try_recv() {
            match m {
                UiMsg::Status(s) => {
                    self.difficulty = Some(s.difficulty);
                    self.status = Some(s);
                }
                UiMsg::Cycle(c) => {
                    self.difficulty = Some(c.next_difficulty);
                    self.cycles.push(*c);
                }
                UiMsg::Event(e) => {
                    self.events.push_back(format!(
                        "[{}] env step {}: {}",
                        e.kind, e.env_steps, e.message
                    ));
                    while self.events.len() > 200 {
                        self.events.pop_front();
                    }
                }
                UiMsg::Ack { req, state } => {
                    self.paused = state.paused;
                    self.pinned = state.pinned;
                    self.difficulty = Some(state.difficulty);
                    self.status = Some(Status {
                        t_env: state.t_env,
                        episodes: state.episodes,
                        epsilon: state.epsilon,
                        difficulty: state.difficulty,
                    });
                    self.acks.push(Ack {
                        cmd: req.cmd,
                        state,
                        text: confirmation(req.cmd, &state),
                    });
                }
                UiMsg::Frame(f) => self.frame = Some(f),
                UiMsg::State(s) => {
                    self.paused = s.paused;
                    self.pinned = s.pinned;
                    self.difficulty = Some(s.difficulty);
                }
                UiMsg::Notice(text) => self.events.push_back(text),
                UiMsg::Finished(r) => {
                    self.finished = Some(r);
                    self.finished_at = Some(Instant::now());
                }
            }
        }
    }

    /// Send a command as the panel.
    pub fn send(&mut self, c: Command) {
        let ok = self
            .cmd
            .as_ref()
            .is_some_and(|tx| tx.try_send(c.by(Origin::Panel)).is_ok());
        if !ok {
            self.events.push_back(format!(
                "could not send {c:?}: the training thread is not listening"
            ));
        }
    }

    /// The level training plays, in words: "3 (pinned)".
    pub fn level_text(&self) -> String {
        match self.difficulty {
            None => "-".into(),
            Some(d) if self.pinned => format!("{d} (pinned)"),
            Some(d) => d.to_string(),
        }
    }

    /// The state line: finished, stopped, paused or training.
    pub fn state_text(&self) -> String {
        match (&self.finished, self.paused) {
            (Some(Ok(_)), _) => "finished".into(),
            (Some(Err(e)), _) => format!("stopped: {e}"),
            (None, true) => "paused".into(),
            (None, false) => "training".into(),
        }
    }

    /// Frames drawn since the panel opened, and the mean rate (for the docs' figures:
    /// logged at `info` when a run's window closes).
    pub fn frame_rate(&self) -> (u64, f64) {
        let secs = self.started.elapsed().as_secs_f64();
        (self.frames, self.frames as f64 / secs.max(1e-9))
    }

    fn count_frame(&mut self) {
        self.frames += 1;
        let (t0, f0) = self.fps_window;
        let dt = t0.elapsed().as_secs_f32();
        if dt >= 1.0 {
            self.fps = (self.frames - f0) as f32 / dt;
            self.fps_window = (Instant::now(), self.frames);
        }
    }

    /// The whole panel (used by the window and by the headless UI tests).
    pub fn ui(&mut self, ui: &mut egui::Ui) {
        self.poll();
        if let Some(ab) = &mut self.ab {
            let t_env = self.status.map_or(0, |s| s.t_env);
            if let Some(idle) = ab.frame(Instant::now(), t_env) {
                ui.ctx().request_repaint_after(idle);
                return;
            }
        }
        self.count_frame();
        ui.horizontal(|ui| {
            if self.info.is_some() {
                ui.selectable_value(&mut self.tab, Tab::Live, "Live run");
            }
            if self.sweep.is_some() {
                ui.selectable_value(&mut self.tab, Tab::Sweep, "Sweep");
            }
            if self.curves.is_some() {
                ui.selectable_value(&mut self.tab, Tab::Curves, "Curves");
            }
            if self.sweep.is_none() {
                ui.selectable_value(&mut self.tab, Tab::Replay, "Replay");
            }
            ui.separator();
            ui.label(format!("{:.0} fps", self.fps));
            if let Some(r) = &self.renderer {
                ui.weak(r);
            }
        });
        ui.separator();
        self.finished_ui(ui);
        match self.tab {
            Tab::Live => self.live_ui(ui),
            Tab::Curves => self.curves_ui(ui),
            Tab::Sweep => {
                if let Some(v) = &mut self.sweep {
                    v.ui(ui);
                }
            }
            Tab::Replay => self.replay.ui(ui),
        }
        ui.ctx().request_repaint_after(self.refresh);
    }

    /// When the run has ended: say so, with how to go on, and offer to close.
    fn finished_ui(&mut self, ui: &mut egui::Ui) {
        let Some(r) = &self.finished else { return };
        let t_env = self.status.map_or(0, |s| s.t_env);
        let (color, text) = match r {
            Ok(_) => (
                egui::Color32::from_rgb(52, 168, 83),
                format!(
                    "The run has ended at env step {t_env}: its checkpoint, metrics and recording are saved (the terminal has the summary)."
                ),
            ),
            Err(e) => (
                egui::Color32::LIGHT_RED,
                format!("The run stopped with an error at env step {t_env}: {e}"),
            ),
        };
        ui.horizontal(|ui| {
            ui.colored_label(color, text);
            if ui.button("Close window").clicked() {
                ui.ctx().send_viewport_cmd(egui::ViewportCommand::Close);
            }
        });
        ui.separator();
    }

    fn live_ui(&mut self, ui: &mut egui::Ui) {
        // A narrow window (beside the viewer on a laptop screen) reads as one column;
        // a wide one has the run's state on the left and plots and battle beside it.
        if ui.available_width() < NARROW {
            let plot_h = (ui.available_height() / 4.5).clamp(120.0, 260.0);
            egui::ScrollArea::vertical()
                .id_salt("column")
                .show(ui, |ui| {
                    self.side_ui(ui);
                    ui.separator();
                    self.plots_and_battle_ui(ui, plot_h, false);
                });
            return;
        }
        egui::Panel::left("status")
            .resizable(true)
            .default_size(330.0)
            .show(ui, |ui| {
                egui::ScrollArea::vertical().show(ui, |ui| self.side_ui(ui));
            });
        egui::CentralPanel::default().show(ui, |ui| {
            let wide = ui.available_width() >= NARROW;
            let plot_h = if wide {
                (ui.available_height() - 170.0) / 3.6
            } else {
                ui.available_height() / 4.5
            }
            .clamp(110.0, 320.0);
            egui::ScrollArea::vertical()
                .id_salt("live")
                .show(ui, |ui| self.plots_and_battle_ui(ui, plot_h, wide));
        });
    }

    /// A finished run's curves, with the same plots as the live tab.
    fn curves_ui(&mut self, ui: &mut egui::Ui) {
        let Some(c) = &self.curves else { return };
        ui.label(format!(
            "{}: {} evaluation cycles, to env step {}",
            c.name,
            c.cycles.len(),
            c.cycles.last().map_or(0, |r| r.env_steps)
        ));
        let plot_h = (ui.available_height() / 4.6).clamp(110.0, 320.0);
        let choice = &mut self.plot_choice;
        egui::ScrollArea::vertical()
            .id_salt("curves")
            .show(ui, |ui| {
                plots::live(ui, &c.cycles, None, c.l_toler, choice, plot_h);
            });
    }

    /// The run's state, the controls, FlexDiff's last decision and the events.
    fn side_ui(&mut self, ui: &mut egui::Ui) {
        self.status_ui(ui);
        ui.separator();
        self.controls_ui(ui);
        ui.separator();
        self.flexdiff_ui(ui);
        ui.separator();
        ui.heading("Events");
        for e in self.events.iter().rev().take(12) {
            ui.small(e);
        }
    }

    /// The plots and the live battle: in two columns, or one under the other.
    fn plots_and_battle_ui(&mut self, ui: &mut egui::Ui, plot_h: f32, columns: bool) {
        let l_toler = self.info.as_ref().map_or(0.2, |i| i.l_toler);
        let now = self
            .status
            .map(|s| (s.t_env, self.difficulty.unwrap_or(s.difficulty)));
        let map = self
            .info
            .as_ref()
            .map_or("", |i| i.map.as_str())
            .to_string();
        let (cycles, pinned, frame) = (&self.cycles, self.pinned, self.frame.as_ref());
        let attached = self.attached;
        let choice = &mut self.plot_choice;
        if columns {
            ui.columns(2, |cols| {
                plots::live(&mut cols[0], cycles, now, l_toler, choice, plot_h);
                battle_ui(&mut cols[1], frame, &map, pinned, attached);
            });
        } else {
            plots::live(ui, cycles, now, l_toler, choice, plot_h);
            ui.separator();
            battle_ui(ui, frame, &map, pinned, attached);
        }
    }

    fn status_ui(&mut self, ui: &mut egui::Ui) {
        let Some(info) = self.info.clone() else {
            return;
        };
        ui.heading(format!("{} on {}", info.method, info.map));
        if let Some(note) = &info.note {
            ui.colored_label(egui::Color32::from_rgb(230, 180, 60), note);
        }
        let s = self.status.unwrap_or(Status {
            t_env: 0,
            episodes: 0,
            epsilon: 1.0,
            difficulty: 0,
        });
        let last = self.cycles.last();
        let t_env = s.t_env.max(last.map_or(0, |c| c.env_steps));
        let elapsed = match (self.attached, last) {
            (true, Some(c)) => c.wall_time_s,
            _ => self
                .finished_at
                .unwrap_or_else(Instant::now)
                .duration_since(self.started)
                .as_secs_f64(),
        };
        let sps = last.map_or(0.0, |c| c.steps_per_second);
        // Rates and ETA only while training runs: paused or ended, they would lie.
        let moving = self.finished.is_none() && !self.paused;
        let (rate, eta) = if !moving {
            let why = if self.finished.is_some() {
                "ended"
            } else {
                "paused"
            };
            (why.to_string(), why.to_string())
        } else if sps > 0.0 {
            let secs = info.t_max.saturating_sub(t_env) as f64 / sps;
            (format!("{sps:.0} (last cycle)"), duration_words(secs))
        } else {
            ("-".into(), "after the first cycle".into())
        };
        egui::Grid::new("status_grid")
            .num_columns(2)
            .show(ui, |ui| {
                let mut row = |k: &str, v: String| {
                    ui.label(k);
                    ui.label(v);
                    ui.end_row();
                };
                row("state", self.state_text());
                row("schedule", info.schedule.clone());
                row(
                    "env steps",
                    format!(
                        "{t_env} / {} ({:.0}%)",
                        info.t_max,
                        100.0 * t_env as f64 / info.t_max.max(1) as f64
                    ),
                );
                row("episodes", s.episodes.to_string());
                row("epsilon", format!("{:.3}", s.epsilon));
                row("difficulty", self.level_text());
                row("steps/s", rate);
                row("elapsed", duration_words(elapsed));
                row("ETA", eta);
                if let Some(c) = last {
                    row(
                        &format!("test win @{}", c.test_difficulty),
                        format!("{:.2}", c.test_win_rate),
                    );
                }
                row("run dir", info.run_dir.clone());
            });
    }

    fn controls_ui(&mut self, ui: &mut egui::Ui) {
        ui.heading("Controls");
        let live = self.finished.is_none();
        ui.add_enabled_ui(live, |ui| {
            ui.horizontal(|ui| {
                if self.paused {
                    if ui.button("Resume").clicked() {
                        self.send(Command::Resume);
                    }
                } else if ui.button("Pause").clicked() {
                    self.send(Command::Pause);
                }
                if ui.button("Step episode").clicked() {
                    self.send(Command::StepEpisode);
                }
                if ui.button("Step cycle").clicked() {
                    self.send(Command::StepCycle);
                }
            });
            ui.horizontal_wrapped(|ui| {
                ui.label("Pin difficulty:");
                for d in crate::arena::Difficulty::all() {
                    if ui
                        .small_button(format!("Pin {d}"))
                        .on_hover_text(format!(
                            "Train at level {d} from the next episode until released"
                        ))
                        .clicked()
                    {
                        self.send(Command::Pin(d));
                    }
                }
            });
            ui.horizontal(|ui| {
                if ui.button("Release pin").clicked() {
                    self.send(Command::Release);
                }
                if ui.button("Record battle").clicked() {
                    self.send(Command::RecordBattle);
                }
                if ui.button("Checkpoint").clicked() {
                    self.send(Command::Checkpoint);
                }
                if ui.button("Stop").clicked() {
                    self.send(Command::Stop);
                }
            });
        });
        if let Some(a) = self.acks.last() {
            ui.small(format!("confirmed: {}", a.text));
        }
    }

    fn flexdiff_ui(&self, ui: &mut egui::Ui) {
        ui.heading("FlexDiff (last cycle)");
        let Some(c) = self.cycles.iter().rev().find(|c| c.fd_decision.is_some()) else {
            ui.label("no curriculum decision yet");
            return;
        };
        let f = |v: Option<f64>| v.map_or("-".into(), |v| format!("{v:.3}"));
        egui::Grid::new("fd_grid").num_columns(2).show(ui, |ui| {
            let mut row = |k: &str, v: String| {
                ui.label(k);
                ui.label(v);
                ui.end_row();
            };
            if self.pinned {
                row(
                    "d_t",
                    format!(
                        "{} (FlexDiff's decisions are shown, not applied, until the pin is released)",
                        self.level_text()
                    ),
                );
            } else {
                row("d_t", c.next_difficulty.to_string());
            }
            row(
                "mu_w ± sigma_w",
                format!("{} ± {}", f(c.fd_mu_w), f(c.fd_sigma_w)),
            );
            row(
                "beta_w",
                format!(
                    "{} ({})",
                    f(c.fd_beta_w),
                    c.fd_regime.clone().unwrap_or_default()
                ),
            );
            let l = self.info.as_ref().map_or(0.2, |i| i.l_toler);
            row("m_t", format!("{} (gates ±{l})", f(c.fd_momentum)));
            row(
                "tau_l .. tau_h",
                format!("{} .. {}", f(c.fd_tau_l), f(c.fd_tau_h)),
            );
            row(
                "stable S",
                c.fd_stable.map_or("-".into(), |s| s.to_string()),
            );
            row(
                "decision",
                decision_words(c.fd_decision.as_deref().unwrap_or("-")).to_string(),
            );
        });
        ui.small(c.fd_reason.clone().unwrap_or_default());
    }
}

fn battle_ui(
    ui: &mut egui::Ui,
    frame: Option<&MiniFrame>,
    map: &str,
    pinned: bool,
    attached: bool,
) {
    ui.label(egui::RichText::new("Current training battle").strong());
    if attached {
        ui.weak("drawn only in the training process's own window (battles do not travel over the control socket; the run's recording has them)");
        return;
    }
    draw::minimap(ui, frame, map, pinned, 720.0);
}

/// Below this width (points) the live tab is one column.
const NARROW: f32 = 1000.0;

/// FlexDiff's decision names in words.
pub fn decision_words(name: &str) -> &str {
    match name {
        "promote" => "promote",
        "demote" => "demote",
        "hold" => "hold: no gate passed",
        "windowfilling" => "wait: the window is filling",
        "blockedbycooldown" => "wait: cooldown after a switch",
        "atlimit" => "none: at the end of the ladder",
        "pinned" => "none: the level is pinned",
        other => other,
    }
}

/// Runs once when the window closes.
pub type OnClose = Box<dyn FnOnce(&mut Dashboard)>;

#[cfg(feature = "embedded-viewer")]
pub mod embedded;

/// Which window a dashboard run opens.
pub enum Window {
    /// Our own window (the Rerun viewer, if any, is a separate process).
    Own,
    /// The Rerun viewer in process with our panel beside it.
    #[cfg(feature = "embedded-viewer")]
    Embedded(rerun::external::re_viewer::external::re_log_channel::LogReceiver),
}

/// The native window around a dashboard.
struct DashboardApp {
    dash: Dashboard,
    on_close: Option<OnClose>,
}

impl eframe::App for DashboardApp {
    fn ui(&mut self, ui: &mut egui::Ui, frame: &mut eframe::Frame) {
        if self.dash.refresh_auto {
            self.dash.refresh_auto = false;
            use eframe::glow::HasContext;
            // SAFETY: a plain glGetString on eframe's current context, on its thread.
            let renderer = frame
                .gl()
                .map(|gl| unsafe { gl.get_parameter_string(eframe::glow::RENDERER) });
            let fps = auto_ui_fps(renderer.as_deref());
            log::info!("dashboard: OpenGL renderer {renderer:?}, {fps} redraws a second");
            self.dash.refresh = std::time::Duration::from_secs_f64(1.0 / fps);
            self.dash.renderer = renderer.map(|r| format!("{r}, {fps} redraws/s"));
        }
        // Ctrl-C / SIGTERM: the trainer checkpoints and stops; the window closes too.
        if crate::train::run::trainer::interrupt_requested() {
            ui.ctx().send_viewport_cmd(egui::ViewportCommand::Close);
        }
        if !self.dash.placed {
            self.dash.placed = place_window(ui.ctx(), self.dash.beside_viewer);
        }
        self.dash.ui(ui);
    }

    fn on_exit(&mut self, _gl: Option<&eframe::glow::Context>) {
        if let Some(f) = self.on_close.take() {
            f(&mut self.dash);
        }
    }
}

/// The window's position and size on a screen of `screen` pixels: the right part beside
/// the Rerun viewer's window, else most of the screen.
fn window_on(screen: (u32, u32), beside_viewer: bool) -> ((u32, u32), (u32, u32)) {
    if beside_viewer {
        let (_, pos, size) = crate::viz::viewer::viewer_window(screen);
        (pos, size)
    } else {
        let (w, h) = (screen.0 * 9 / 10, screen.1 * 9 / 10);
        (((screen.0 - w) / 2, (screen.1 - h) / 2), (w, h))
    }
}

/// Where no X screen size was read (Wayland): size the window once the monitor's size
/// is known (true then).
fn place_window(ctx: &egui::Context, beside_viewer: bool) -> bool {
    let Some(m) = ctx.input(|i| i.viewport().monitor_size) else {
        return false;
    };
    let ((x, y), (w, h)) = window_on(
        (m.x.max(640.0) as u32, m.y.max(480.0) as u32),
        beside_viewer,
    );
    ctx.send_viewport_cmd(egui::ViewportCommand::OuterPosition(egui::pos2(
        x as f32, y as f32,
    )));
    ctx.send_viewport_cmd(egui::ViewportCommand::InnerSize(egui::vec2(
        w as f32, h as f32,
    )));
    true
}

/// Open a window; `on_close` runs when it closes (stop the run, flush).
pub fn run_window(
    title: &str,
    mut dash: Dashboard,
    on_close: Option<OnClose>,
) -> anyhow::Result<()> {
    let mut viewport = egui::ViewportBuilder::default()
        .with_inner_size([1500.0, 940.0])
        .with_title(title);
    if let Some(((x, y), (w, h))) =
        crate::viz::viewer::screen_size().map(|s| window_on(s, dash.beside_viewer))
    {
        viewport = viewport
            .with_position([x as f32, y as f32])
            .with_inner_size([w as f32, h as f32]);
        // Placed from the X screen's size: nothing to do at the first frame.
        dash.placed = true;
    }
    let options = eframe::NativeOptions {
        viewport,
        ..Default::default()
    };
    eframe::run_native(
        title,
        options,
        Box::new(|_cc| Ok(Box::new(DashboardApp { dash, on_close }))),
    )
    .map_err(|e| anyhow::anyhow!("the dashboard window failed: {e}"))
}

/// `clmarl dashboard RUN_DIR`: the panel on a run another process trains (commands go
/// through its control endpoint; closing the window leaves the run going), or a finished
/// run's curves, read-only.
pub fn attach_window(run_dir: &std::path::Path) -> anyhow::Result<()> {
    if !crate::train::run::trainer::is_run_dir(run_dir) && run_dir.join("experiment.toml").is_file()
    {
        let view = sweep_view::SweepView::new(run_dir)?;
        return run_window("clmarl — sweep", Dashboard::sweep_overview(view), None);
    }
    let attached = attach::attach(run_dir)?;
    let title = match attached {
        attach::Attached::Live { .. } => "clmarl — attached",
        attach::Attached::Finished(_) => "clmarl — finished run",
    };
    let mut dash = attached.into_dashboard();
    dash.refresh_auto = true;
    run_window(title, dash, None)
}

/// `clmarl replay` with a display: the Rerun viewer on the file (when installed) and our
/// window with the replay tab.
pub fn replay_window(
    paths: &[std::path::PathBuf],
    battles: Vec<crate::viz::replay::ReplayBattle>,
    curves: Option<Curves>,
) -> anyhow::Result<()> {
    let _viewer = if paths.is_empty() {
        None
    } else {
        match crate::viz::viewer::ViewerProcess::spawn(paths, 0) {
            Ok(v) => Some(v),
            Err(e) => {
                eprintln!("{e:#}; scrubbing in the dashboard only");
                None
            }
        }
    };
    let tab = match paths.first() {
        Some(path) => replay::ReplayTab::with_battles(path, battles),
        None => replay::ReplayTab::default(),
    };
    let dash = match curves {
        Some(c) => Dashboard::finished_run(c, tab),
        None if paths.is_empty() => anyhow::bail!("no recording to show"),
        None => Dashboard::replay_only(tab),
    };
    run_window("clmarl replay", dash, None)
}

/// How the dashboard window behaves (from `clmarl train`'s flags).
#[derive(Debug, Clone, Default)]
pub struct UiOptions {
    /// Redraws a second; None: chosen from the renderer ([`auto_ui_fps`]).
    pub fps: Option<f64>,
    /// Nice value of the window's thread (and the renderer threads it starts).
    pub nice: i32,
    /// Alternate drawing and not drawing for this many seconds ([`ab_probe`]).
    pub ab_secs: Option<f64>,
    /// The viewer process (group) the run started, paused with the panel by the probe.
    pub viewer_pid: Option<u32>,
    /// A line under the run's heading (`--demo`'s settings).
    pub note: Option<String>,
}

/// Train with the dashboard: the trainer runs on its own thread, the window on this one.
/// Closing the window stops the run cleanly (checkpoint, flush) before returning.
/// `cmd_tx` sends into the trainer's command channel (which the run's control endpoint
/// shares).
pub fn train_with_dashboard(
    mut trainer: crate::train::run::trainer::Trainer,
    cmd_tx: Sender<Request>,
    window: Window,
    ui: UiOptions,
) -> anyhow::Result<()> {
    let (sink, rx) = channel::ui_channel();
    let finisher = sink.finisher();
    trainer.add_sink(Box::new(sink));
    let info = RunInfo {
        map: trainer.cfg.map.clone(),
        method: trainer.cfg.method.clone(),
        schedule: trainer.cfg.schedule.to_string(),
        t_max: trainer.cfg.t_max,
        test_difficulty: trainer.cfg.test_difficulty.level(),
        l_toler: trainer.cfg.flexdiff.l_toler,
        run_dir: trainer.opts.run_dir.display().to_string(),
        note: ui.note.clone(),
    };
    let paused = trainer.is_paused();
    let pinned = trainer.pinned().is_some();
    let handle = std::thread::Builder::new()
        .name("trainer".into())
        .spawn(move || {
            let r = trainer.run();
            finisher.finished(
                r.as_ref()
                    .map(|_| "done".to_string())
                    .map_err(|e| format!("{e:#}")),
            );
            r
        })?;
    // The trainer thread keeps its priority; this one (the window, and the renderer
    // threads it starts) drops to `ui_nice`.
    if let Err(e) = crate::app::priority::nice_this_thread(ui.nice) {
        log::warn!(
            "cannot lower the dashboard's priority to nice {}: {e}",
            ui.nice
        );
    }
    let stop = cmd_tx.clone();
    let mut dash = Dashboard::live(info, rx, cmd_tx, paused, pinned);
    dash.beside_viewer = ui.viewer_pid.is_some();
    match ui.fps {
        Some(fps) => dash.refresh = std::time::Duration::from_secs_f64(1.0 / fps.clamp(0.5, 120.0)),
        None => dash.refresh_auto = true,
    }
    if let Some(secs) = ui.ab_secs {
        let secs = std::time::Duration::from_secs_f64(secs.max(1.0));
        let mut probe = ab_probe::AbProbe::new(secs, std::time::Duration::from_secs(15));
        probe.pause_group = ui.viewer_pid;
        dash.ab = Some(probe);
    }
    let on_close: OnClose = Box::new(move |d: &mut Dashboard| {
        let (frames, fps) = d.frame_rate();
        log::info!("dashboard: {frames} frames drawn, {fps:.1} per second on average");
        if let Some(ab) = &d.ab {
            match ab.summary() {
                Some(s) => eprintln!("ui a/b: {s}"),
                None => eprintln!(
                    "ui a/b: the run was too short for a drawing stretch between two idle ones"
                ),
            }
        }
        let _ = stop.send(Command::Stop.by(Origin::Panel));
    });
    let window = match window {
        Window::Own => run_window("clmarl — CL-MARL dashboard", dash, Some(on_close)),
        #[cfg(feature = "embedded-viewer")]
        Window::Embedded(rx) => embedded::run_embedded(dash, Some(on_close), rx),
    };
    // Whether the window closed or failed to open, the run stops cleanly.
    let trained = handle
        .join()
        .map_err(|_| anyhow::anyhow!("the training thread panicked"))?;
    window?;
    trained
}

#[cfg(test)]
mod tests {
    use super::auto_ui_fps;

    #[test]
    fn software_renderers_redraw_less_often() {
        // What Mesa and drivers report as GL_RENDERER.
        for soft in [
            "llvmpipe (LLVM 19.1.7, 256 bits)",
            "softpipe",
            "Software Rasterizer",
            "Mesa X11 swrast",
        ] {
            assert_eq!(auto_ui_fps(Some(soft)), 2.0, "{soft}");
        }
        for gpu in [
            "NVIDIA GeForce RTX 4090/PCIe/SSE2",
            "AMD Radeon RX 7900 XTX (radeonsi, navi31, LLVM 17.0.6, DRM 3.57)",
            "Mesa Intel(R) UHD Graphics 620 (KBL GT2)",
        ] {
            assert_eq!(auto_ui_fps(Some(gpu)), 10.0, "{gpu}");
        }
        assert_eq!(auto_ui_fps(None), 2.0);
    }
}
