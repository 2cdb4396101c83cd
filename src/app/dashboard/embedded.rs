//! `--embedded-viewer` (cargo feature `embedded-viewer`): the Rerun viewer (`re_viewer`,
//! in this process) and our panel in one window. The training stream reaches the
//! viewer through an in-process log channel instead of a socket; the `.rrd` file is
//! still written beside it.

use super::{Dashboard, DashboardApp, OnClose};
use anyhow::{Context, Result};
use rerun::external::re_viewer;
use rerun::external::re_viewer::external::{eframe, egui, re_log_channel};

/// A RecordingStream whose every message goes to the embedded viewer's channel.
pub fn in_process_stream() -> Result<(rerun::RecordingStream, re_log_channel::LogReceiver)> {
    let (tx, rx) = re_log_channel::log_channel(re_log_channel::LogSource::Sdk);
    let rec = rerun::RecordingStreamBuilder::new(crate::viz::sink::APP_ID)
        .buffered()
        .context("creating the in-process recording stream")?;
    rec.set_sink(Box::new(rerun::sink::CallbackSink::new(move |msgs| {
        for m in msgs {
            // A closed viewer drops the data; training goes on.
            let _ = tx.send(m.clone().into());
        }
    })));
    Ok((rec, rx))
}

/// Our panel on the right, the viewer in the rest of the window.
struct OneWindow {
    viewer: re_viewer::App,
    panel: DashboardApp,
}

impl eframe::App for OneWindow {
    fn logic(&mut self, ctx: &egui::Context, frame: &mut eframe::Frame) {
        self.viewer.logic(ctx, frame);
    }

    fn ui(&mut self, ui: &mut egui::Ui, frame: &mut eframe::Frame) {
        egui::Panel::right("clmarl_panel")
            .resizable(true)
            .default_size(520.0)
            .show(ui, |ui| self.panel.dash.ui(ui));
        self.viewer.ui(ui, frame);
    }

    fn save(&mut self, storage: &mut dyn eframe::Storage) {
        self.viewer.save(storage);
    }

    fn on_exit(&mut self, _gl: Option<&eframe::glow::Context>) {
        if let Some(f) = self.panel.on_close.take() {
            f(&mut self.panel.dash);
        }
    }
}

/// Open the combined window on this (the main) thread; returns when it closes.
pub fn run_embedded(
    dash: Dashboard,
    on_close: Option<OnClose>,
    rx: re_log_channel::LogReceiver,
) -> Result<()> {
    // The token asserts we are on the main thread: `clmarl train` runs windows there.
    let token = re_viewer::MainThreadToken::i_promise_i_am_on_the_main_thread();
    let runtime = tokio::runtime::Runtime::new().context("starting the viewer's runtime")?;
    let handle = runtime.handle().clone();
    let app_env = re_viewer::AppEnvironment::Custom("clmarl".into());
    re_viewer::run_native_app(
        token,
        Box::new(move |cc| {
            let mut viewer = re_viewer::App::new(
                token,
                re_viewer::build_info(),
                app_env,
                re_viewer::StartupOptions::default(),
                cc,
                None,
                re_viewer::AsyncRuntimeHandle::new_native(handle),
            );
            viewer.add_log_receiver(rx);
            Ok(Box::new(OneWindow {
                viewer,
                panel: DashboardApp { dash, on_close },
            }))
        }),
        None,
    )
    .map_err(|e| anyhow::anyhow!("the embedded viewer window failed: {e}"))
}
