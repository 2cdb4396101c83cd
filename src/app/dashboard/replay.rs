//! The replay tab: the battles of a recording, a scrubber (slider, play/pause, speed,
//! step) and our own canvas, so scrubbing works where the Rerun viewer is not installed.

use super::draw;
use crate::viz::read::Recording;
use crate::viz::replay::{ReplayBattle, ReplayFrame, battles};
use std::path::{Path, PathBuf};

#[derive(Default)]
pub struct ReplayTab {
    pub path: Option<PathBuf>,
    pub battles: Vec<ReplayBattle>,
    pub selected: usize,
    /// Frame index within the selected battle.
    pub cursor: usize,
    pub playing: bool,
    /// Frames per second of playback.
    pub speed: f32,
    acc: f32,
    pub error: Option<String>,
    pub map: (f32, f32),
    path_input: String,
}

impl ReplayTab {
    pub fn open(path: &Path) -> ReplayTab {
        let mut t = ReplayTab {
            speed: 8.0,
            map: (32.0, 32.0),
            ..ReplayTab::default()
        };
        t.load(path);
        t
    }

    pub fn with_battles(path: &Path, battles: Vec<ReplayBattle>) -> ReplayTab {
        ReplayTab {
            path: Some(path.to_path_buf()),
            battles,
            speed: 8.0,
            map: (32.0, 32.0),
            path_input: path.display().to_string(),
            ..ReplayTab::default()
        }
    }

    pub fn load(&mut self, path: &Path) {
        self.path_input = path.display().to_string();
        match Recording::open(path) {
            Ok(rec) => {
                self.battles = battles(&rec);
                self.path = Some(path.to_path_buf());
                self.selected = 0;
                self.cursor = 0;
                self.error = if self.battles.is_empty() {
                    Some("this recording holds no battles".into())
                } else {
                    None
                };
            }
            Err(e) => self.error = Some(format!("{e:#}")),
        }
    }

    pub fn current(&self) -> Option<&ReplayFrame> {
        self.battles
            .get(self.selected)
            .and_then(|b| b.frames.get(self.cursor))
    }

    fn len(&self) -> usize {
        self.battles
            .get(self.selected)
            .map_or(0, |b| b.frames.len())
    }

    pub fn ui(&mut self, ui: &mut egui::Ui) {
        ui.horizontal(|ui| {
            ui.label("recording:");
            ui.text_edit_singleline(&mut self.path_input);
            if ui.button("Open").clicked() {
                let p = PathBuf::from(self.path_input.trim());
                self.load(&p);
            }
        });
        if let Some(e) = &self.error {
            ui.colored_label(egui::Color32::LIGHT_RED, e);
        }
        if self.battles.is_empty() {
            return;
        }
        egui::Panel::left("battles")
            .resizable(true)
            .default_size(280.0)
            .show(ui, |ui| {
                ui.heading("Battles");
                egui::ScrollArea::vertical().show(ui, |ui| {
                    for (i, b) in self.battles.iter().enumerate() {
                        let text = format!(
                            "#{i} episode {} · d{} · {} · return {} · {} steps",
                            b.episode,
                            b.difficulty,
                            b.outcome(),
                            b.episode_return.map_or("-".into(), |r| format!("{r:.1}")),
                            b.frames.len()
                        );
                        if ui.selectable_label(self.selected == i, text).clicked() {
                            self.selected = i;
                            self.cursor = 0;
                        }
                    }
                });
            });
        egui::CentralPanel::default().show(ui, |ui| {
            let n = self.len();
            ui.horizontal(|ui| {
                if ui.button("⏮ Step back").clicked() {
                    self.cursor = self.cursor.saturating_sub(1);
                }
                if ui
                    .button(if self.playing { "Pause replay" } else { "Play" })
                    .clicked()
                {
                    self.playing = !self.playing;
                }
                if ui.button("Step ⏭").clicked() {
                    self.cursor = (self.cursor + 1).min(n.saturating_sub(1));
                }
                ui.add(egui::Slider::new(&mut self.speed, 1.0..=30.0).text("steps/s"));
            });
            // The slider counts the battle's own steps from 1, as its label does.
            let mut step = self.cursor + 1;
            ui.add(
                egui::Slider::new(&mut step, 1..=n.max(1)).text(format!("battle step (of {n})")),
            );
            self.cursor = step - 1;
            if self.playing {
                self.acc += ui.input(|i| i.stable_dt) * self.speed;
                while self.acc >= 1.0 {
                    self.acc -= 1.0;
                    if self.cursor + 1 < n {
                        self.cursor += 1;
                    } else {
                        self.playing = false;
                    }
                }
                ui.ctx().request_repaint();
            }
            if let Some(f) = self.current() {
                ui.small(format!(
                    "battle step {} of {n} (the recording's game_step {})",
                    self.cursor + 1,
                    f.game_step
                ));
                let units: Vec<draw::Dot> = f
                    .units
                    .iter()
                    .map(|u| draw::Dot {
                        team: u.team,
                        x: u.x,
                        y: u.y,
                        radius: u.radius,
                        health: 1.0,
                    })
                    .collect();
                draw::legend(ui, &units);
                let size = ui.available_width().min(ui.available_height()).max(200.0);
                draw::canvas(ui, size, self.map, &units);
            }
        });
    }
}
