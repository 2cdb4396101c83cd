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
    screenshot: Option<Screenshot>,
}

/// `CLMARL_SCREENSHOT=FILE.png` (and `CLMARL_SCREENSHOT_AFTER=SECONDS`, default 30): save
/// one frame of the window, read back from wgpu, for the docs. An X capture of a
/// software-rendered wgpu surface under Xvfb came out black here.
struct Screenshot {
    path: std::path::PathBuf,
    at: std::time::Instant,
    requested: bool,
}

impl Screenshot {
    fn from_env() -> Option<Screenshot> {
        let path = std::env::var_os("CLMARL_SCREENSHOT")?.into();
        let after = std::env::var("CLMARL_SCREENSHOT_AFTER")
            .ok()
            .and_then(|s| s.parse().ok())
            .unwrap_or(30.0);
        Some(Screenshot {
            path,
            at: std::time::Instant::now() + std::time::Duration::from_secs_f64(after),
            requested: false,
        })
    }

    /// Ask for the frame when it is time; save it when it arrives. True when done.
    fn poll(&mut self, ctx: &egui::Context) -> bool {
        if !self.requested {
            if std::time::Instant::now() >= self.at {
                ctx.send_viewport_cmd(egui::ViewportCommand::Screenshot(Default::default()));
                self.requested = true;
            }
            ctx.request_repaint_after(std::time::Duration::from_millis(200));
            return false;
        }
        let image = ctx.input(|i| {
            i.raw.events.iter().find_map(|e| match e {
                egui::Event::Screenshot { image, .. } => Some(image.clone()),
                _ => None,
            })
        });
        let Some(image) = image else {
            ctx.request_repaint();
            return false;
        };
        match save_png(&self.path, &image) {
            Ok(()) => eprintln!("screenshot saved to {}", self.path.display()),
            Err(e) => eprintln!("screenshot to {} failed: {e:#}", self.path.display()),
        }
        true
    }
}

fn save_png(path: &std::path::Path, image: &egui::ColorImage) -> Result<()> {
    let [w, h] = image.size;
    let file = std::io::BufWriter::new(std::fs::File::create(path)?);
    let mut enc = png::Encoder::new(file, w as u32, h as u32);
    enc.set_color(png::ColorType::Rgba);
    enc.set_depth(png::BitDepth::Eight);
    let bytes: Vec<u8> = image.pixels.iter().flat_map(|c| c.to_array()).collect();
    enc.write_header()?.write_image_data(&bytes)?;
    Ok(())
}

impl eframe::App for OneWindow {
    fn logic(&mut self, ctx: &egui::Context, frame: &mut eframe::Frame) {
        self.viewer.logic(ctx, frame);
    }

    fn ui(&mut self, ui: &mut egui::Ui, frame: &mut eframe::Frame) {
        if let Some(shot) = &mut self.screenshot
            && shot.poll(ui.ctx())
        {
            self.screenshot = None;
        }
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
                screenshot: Screenshot::from_env(),
            }))
        }),
        None,
    )
    .map_err(|e| anyhow::anyhow!("the embedded viewer window failed: {e}"))
}
