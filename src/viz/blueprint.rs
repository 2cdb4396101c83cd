//! The default layout sent with every recording: battle, curriculum and learning panels
//! at once, so a new user (and a file opened later) sees everything without arranging.

use rerun::RecordingStream;
use rerun::blueprint::{
    Blueprint, BlueprintActivation, Horizontal, Spatial2DView, TextLogView, TimePanel,
    TimeSeriesView, Vertical,
};

pub fn layout() -> Blueprint {
    let battle = Spatial2DView::new("Battle").with_origin("/battle");
    let curriculum = TimeSeriesView::new("Curriculum: win rate, window, thresholds, d_t")
        .with_origin("/curriculum");
    let test = TimeSeriesView::new("Test at the fixed level").with_origin("/test");
    let learning =
        TimeSeriesView::new("Learning (and CGRPA)").with_contents(["/learning/**", "/cgrpa/**"]);
    let events = TextLogView::new("Events").with_contents(["/events", "/battle/log"]);
    let right = Vertical::new([
        curriculum.into(),
        test.into(),
        learning.into(),
        events.into(),
    ])
    .with_row_shares([3.0, 2.0, 2.0, 1.5]);
    Blueprint::new(Horizontal::new([battle.into(), right.into()]).with_column_shares([1.2, 1.0]))
        .with_time_panel(TimePanel::new().with_timeline("game_step"))
}

pub fn send(rec: &RecordingStream) -> anyhow::Result<()> {
    layout().send(
        rec,
        BlueprintActivation {
            make_active: true,
            make_default: true,
        },
    )?;
    Ok(())
}
