//! The native Rerun viewer: finding it, spawning it as our child (so it is cleaned up
//! when the run ends), connecting to it, and knowing when there is no display.
//!
//! Rerun's own `spawn()` returns Ok without a display and then silently drops all data,
//! so we check for a display ourselves before promising a live view.

use anyhow::{Context, Result, bail};
use rerun::RecordingStream;
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};

/// Whether a graphical display is reachable (X11 or Wayland).
pub fn has_display() -> bool {
    ["DISPLAY", "WAYLAND_DISPLAY"]
        .iter()
        .any(|v| std::env::var(v).is_ok_and(|s| !s.trim().is_empty()))
}

/// The `rerun` viewer binary: $CLMARL_RERUN, the project venv, or PATH.
pub fn find_viewer() -> Option<PathBuf> {
    if let Ok(p) = std::env::var("CLMARL_RERUN") {
        return Some(PathBuf::from(p));
    }
    let cache = std::env::var("CLMARL_CACHE")
        .map(PathBuf::from)
        .unwrap_or_else(|_| {
            PathBuf::from(std::env::var("HOME").unwrap_or_default()).join(".cache/clmarl")
        });
    let mut candidates = vec![
        cache.join("venv/bin/rerun"),
        PathBuf::from(".venv/bin/rerun"),
    ];
    if let Some(path) = std::env::var_os("PATH") {
        candidates.extend(std::env::split_paths(&path).map(|d| d.join("rerun")));
    }
    candidates.into_iter().find(|p| p.is_file())
}

/// A viewer process we started; killed when dropped.
pub struct ViewerProcess {
    child: Child,
    pub port: u16,
}

impl ViewerProcess {
    /// Start the viewer listening on `port` (optionally opening files).
    pub fn spawn(port: u16, files: &[PathBuf]) -> Result<ViewerProcess> {
        if !has_display() {
            bail!(
                "no display (DISPLAY/WAYLAND_DISPLAY unset): the Rerun viewer cannot open; record with --rrd FILE and replay it where a display exists"
            );
        }
        let exe = find_viewer().context(
            "the Rerun viewer is not installed: run `make setup` (it installs rerun-sdk==0.36.3 into the venv) or set CLMARL_RERUN",
        )?;
        let child = Command::new(&exe)
            .arg("--port")
            .arg(port.to_string())
            .args(files)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .with_context(|| format!("cannot start {}", exe.display()))?;
        Ok(ViewerProcess { child, port })
    }

    /// A recording stream connected to this viewer.
    pub fn connect(&self) -> Result<RecordingStream> {
        connect(&format!("127.0.0.1:{}", self.port))
    }

    pub fn is_running(&mut self) -> bool {
        matches!(self.child.try_wait(), Ok(None))
    }
}

impl Drop for ViewerProcess {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Connect to a viewer at `addr` (host:port, or a full rerun+http:// URL).
pub fn connect(addr: &str) -> Result<RecordingStream> {
    let url = if addr.starts_with("rerun+http") {
        addr.to_string()
    } else {
        format!("rerun+http://{addr}/proxy")
    };
    rerun::RecordingStreamBuilder::new(crate::viz::sink::APP_ID)
        .connect_grpc_opts(url.clone())
        .with_context(|| format!("cannot connect to a Rerun viewer at {url}"))
}
