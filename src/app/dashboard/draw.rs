//! Drawing battles on an egui canvas (the live minimap and the replay tab).

use super::channel::MiniFrame;
use crate::arena::sim::Team;
use egui::{Color32, Pos2, Rect, Sense, Stroke, Vec2};

pub const ALLY: Color32 = Color32::from_rgb(66, 133, 244);
pub const ENEMY: Color32 = Color32::from_rgb(219, 68, 55);

/// A square canvas of `size` points mapping the map's (0..w, 0..h) with y up.
pub fn canvas(ui: &mut egui::Ui, size: f32, map: (f32, f32), units: &[(Team, f32, f32, f32, f32)]) {
    let (resp, painter) = ui.allocate_painter(Vec2::splat(size), Sense::hover());
    let rect = resp.rect;
    painter.rect_filled(rect, 2.0, Color32::from_gray(24));
    let scale = size / map.0.max(map.1).max(1.0);
    let to_screen = |x: f32, y: f32| Pos2::new(rect.left() + x * scale, rect.bottom() - y * scale);
    painter.rect_stroke(
        Rect::from_two_pos(to_screen(0.0, 0.0), to_screen(map.0, map.1)),
        0.0,
        Stroke::new(1.0, Color32::GRAY),
        egui::StrokeKind::Inside,
    );
    for &(team, x, y, r, health) in units {
        let c = if team == Team::Ally { ALLY } else { ENEMY };
        let p = to_screen(x, y);
        painter.circle_filled(p, (r * scale).max(2.0), c);
        // Health as a small bar above the unit.
        let w = (2.0 * r * scale).max(4.0);
        let top = p.y - r * scale - 3.0;
        painter.line_segment(
            [
                Pos2::new(p.x - w / 2.0, top),
                Pos2::new(p.x - w / 2.0 + w * health.clamp(0.0, 1.0), top),
            ],
            Stroke::new(2.0, Color32::from_rgb(52, 168, 83)),
        );
    }
}

pub fn minimap(ui: &mut egui::Ui, frame: Option<&MiniFrame>, size: f32) {
    match frame {
        None => {
            ui.label("no battle yet (training has not started an episode)");
        }
        Some(f) => {
            ui.small(format!(
                "step {}, difficulty {}, {} units alive",
                f.step,
                f.difficulty,
                f.units.len()
            ));
            let units: Vec<_> = f
                .units
                .iter()
                .map(|u| (u.team, u.x, u.y, u.radius, u.health))
                .collect();
            canvas(ui, size, f.map, &units);
        }
    }
}
