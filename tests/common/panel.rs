//! Helpers of the tests that drive the dashboard's panel headless (egui_kittest).

use clmarl::app::dashboard::Dashboard;
use clmarl::train::run::telemetry::Command;
use egui_kittest::Harness;
use std::time::{Duration, Instant};

/// Step the panel until `cond` holds, failing after 60 s with `what`.
pub fn wait(h: &mut Harness<'_, Dashboard>, what: &str, cond: impl Fn(&Dashboard) -> bool) {
    let start = Instant::now();
    while !cond(h.state()) {
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "timed out waiting for {what}"
        );
        h.step();
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// Whether the trainer has confirmed `c` to the panel.
pub fn acked(d: &Dashboard, c: Command) -> bool {
    d.acks.iter().any(|a| a.cmd == c)
}
