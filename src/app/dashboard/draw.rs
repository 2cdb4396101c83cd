//! Drawing battles on an egui canvas (the live minimap and the replay tab): zoomed to
//! the fight, with the map's outline, a legend and each side's alive count.

use super::channel::MiniFrame;
use crate::arena::sim::Team;
use egui::{Color32, Pos2, Rect, Sense, Stroke, Vec2};

pub const ALLY: Color32 = Color32::from_rgb(66, 133, 244);
pub const ENEMY: Color32 = Color32::from_rgb(219, 68, 55);
const HEALTH: Color32 = Color32::from_rgb(52, 168, 83);

/// One unit to draw: team, position, radius (map units) and health as a share of full.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Dot {
    pub team: Team,
    pub x: f32,
    pub y: f32,
    pub radius: f32,
    pub health: f32,
}

/// The square of the map to show: the units' extent with a margin (so the fight fills
/// the canvas on a 32x32 map as on a 64x64 one), or the whole map when no unit stands.
/// Returns (x0, y0, side) in map units.
pub fn fit(map: (f32, f32), units: &[Dot]) -> (f32, f32, f32) {
    let whole = (0.0, 0.0, map.0.max(map.1).max(1.0));
    let Some(first) = units.first() else {
        return whole;
    };
    let (mut x0, mut y0, mut x1, mut y1) = (first.x, first.y, first.x, first.y);
    for u in units {
        x0 = x0.min(u.x - u.radius);
        y0 = y0.min(u.y - u.radius);
        x1 = x1.max(u.x + u.radius);
        y1 = y1.max(u.y + u.radius);
    }
    // A margin of a fifth of the extent, and never closer than 12 map units (twice a
    // marine's attack range) so that a lone survivor does not fill the canvas.
    let side = ((x1 - x0).max(y1 - y0) * 1.2).max(12.0);
    if side >= whole.2 {
        return whole;
    }
    let (cx, cy) = ((x0 + x1) / 2.0, (y0 + y1) / 2.0);
    (cx - side / 2.0, cy - side / 2.0, side)
}

/// Alive units per side.
pub fn alive(units: &[Dot]) -> (usize, usize) {
    let allies = units.iter().filter(|u| u.team == Team::Ally).count();
    (allies, units.len() - allies)
}

/// A legend line: the two sides' colours and alive counts.
pub fn legend(ui: &mut egui::Ui, units: &[Dot]) {
    let (a, e) = alive(units);
    ui.horizontal(|ui| {
        ui.colored_label(ALLY, "allies (agents)");
        ui.label(format!("{a} alive"));
        ui.colored_label(ENEMY, "enemies (scripted)");
        ui.label(format!("{e} alive"));
    });
}

/// A square canvas of `size` points showing the fit of the map around the units, y up.
pub fn canvas(ui: &mut egui::Ui, size: f32, map: (f32, f32), units: &[Dot]) {
    let (resp, painter) = ui.allocate_painter(Vec2::splat(size), Sense::hover());
    let rect = resp.rect;
    let painter = painter.with_clip_rect(rect);
    painter.rect_filled(rect, 2.0, Color32::from_gray(24));
    let (x0, y0, side) = fit(map, units);
    let scale = size / side;
    let to_screen = |x: f32, y: f32| {
        Pos2::new(
            rect.left() + (x - x0) * scale,
            rect.bottom() - (y - y0) * scale,
        )
    };
    painter.rect_stroke(
        Rect::from_two_pos(to_screen(0.0, 0.0), to_screen(map.0, map.1)),
        0.0,
        Stroke::new(1.0, Color32::GRAY),
        egui::StrokeKind::Inside,
    );
    for u in units {
        let c = if u.team == Team::Ally { ALLY } else { ENEMY };
        let p = to_screen(u.x, u.y);
        painter.circle_filled(p, (u.radius * scale).max(2.0), c);
        let w = (2.0 * u.radius * scale).max(4.0);
        let top = p.y - u.radius * scale - 3.0;
        painter.line_segment(
            [
                Pos2::new(p.x - w / 2.0, top),
                Pos2::new(p.x - w / 2.0 + w * u.health.clamp(0.0, 1.0), top),
            ],
            Stroke::new(2.0, HEALTH),
        );
    }
    if side < map.0.max(map.1) {
        painter.text(
            rect.left_top() + Vec2::new(4.0, 4.0),
            egui::Align2::LEFT_TOP,
            format!("zoomed to the fight: {side:.0} of {:.0} map units", map.0),
            egui::FontId::proportional(11.0),
            Color32::GRAY,
        );
    }
}

/// The live training battle: its map, step, level, legend and canvas, as large as the
/// space left allows.
pub fn minimap(
    ui: &mut egui::Ui,
    frame: Option<&MiniFrame>,
    map_name: &str,
    pinned: bool,
    max_size: f32,
) {
    let Some(f) = frame else {
        ui.label("no battle yet (training has not started an episode)");
        return;
    };
    let units: Vec<Dot> = f
        .units
        .iter()
        .map(|u| Dot {
            team: u.team,
            x: u.x,
            y: u.y,
            radius: u.radius,
            health: u.health,
        })
        .collect();
    ui.label(format!(
        "{map_name}, training battle at difficulty {}{}, step {}",
        f.difficulty,
        if pinned { " (pinned)" } else { "" },
        f.step
    ));
    legend(ui, &units);
    let size = ui
        .available_width()
        .min(ui.available_height())
        .min(max_size)
        .max(160.0);
    canvas(ui, size, f.map, &units);
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dot(team: Team, x: f32, y: f32) -> Dot {
        Dot {
            team,
            x,
            y,
            radius: 0.5,
            health: 1.0,
        }
    }

    #[test]
    fn the_view_fits_the_fight_and_falls_back_to_the_map() {
        let map = (32.0, 32.0);
        assert_eq!(fit(map, &[]), (0.0, 0.0, 32.0));
        // Two groups 10 apart: the square holds both with a margin, centred on them.
        let units = [dot(Team::Ally, 10.0, 16.0), dot(Team::Enemy, 20.0, 16.0)];
        let (x0, y0, side) = fit(map, &units);
        assert!((side - 11.0 * 1.2).abs() < 1e-4, "{side}");
        assert!((x0 + side / 2.0 - 15.0).abs() < 1e-4 && (y0 + side / 2.0 - 16.0).abs() < 1e-4);
        for u in &units {
            assert!(u.x - u.radius >= x0 && u.x + u.radius <= x0 + side);
        }
        // A lone unit: at least 12 map units across, not a unit-sized view.
        assert_eq!(fit(map, &[dot(Team::Ally, 5.0, 5.0)]).2, 12.0);
        // Units spread over the whole map: the whole map.
        let spread = [dot(Team::Ally, 1.0, 1.0), dot(Team::Enemy, 31.0, 31.0)];
        assert_eq!(fit(map, &spread), (0.0, 0.0, 32.0));
        assert_eq!(alive(&units), (1, 1));
    }
}
