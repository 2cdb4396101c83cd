//! The native Rerun viewer: finding it, spawning it as our child (so it is cleaned up
//! when the run ends), connecting to it, and knowing when there is no display.
//!
//! Rerun's own `spawn()` returns Ok without a display and then silently drops all data,
//! so we check for a display ourselves before promising a live view.

use anyhow::{Context, Result, bail};
use rerun::RecordingStream;
use std::path::{Path, PathBuf};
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
    [cache.join("venv"), PathBuf::from(".venv")]
        .iter()
        .find_map(|venv| venv_viewer(venv))
        .or_else(|| {
            let path = std::env::var_os("PATH")?;
            std::env::split_paths(&path)
                .map(|d| d.join("rerun"))
                .find(|p| p.is_file())
        })
}

/// The viewer in a Python venv: the native binary that the `rerun-sdk` wheel ships,
/// else the venv's `bin/rerun`. That one is a Python wrapper which starts the native
/// binary as its own child, so killing it alone left the viewer running.
pub fn venv_viewer(venv: &Path) -> Option<PathBuf> {
    let native = std::fs::read_dir(venv.join("lib")).ok().and_then(|dirs| {
        dirs.flatten()
            .filter(|e| e.file_name().to_string_lossy().starts_with("python"))
            .map(|e| e.path().join("site-packages/rerun_sdk/rerun_cli/rerun"))
            .find(|p| p.is_file())
    });
    native.or_else(|| Some(venv.join("bin/rerun")).filter(|p| p.is_file()))
}

/// The X screen's size in pixels, where an X display is reachable (None on Wayland
/// alone or without a display): the viewer and the panel share it side by side.
pub fn screen_size() -> Option<(u32, u32)> {
    if std::env::var("DISPLAY").is_err() {
        return None;
    }
    use x11rb::connection::Connection;
    let (conn, screen) = x11rb::connect(None).ok()?;
    let root = conn.setup().roots.get(screen)?;
    Some((
        u32::from(root.width_in_pixels),
        u32::from(root.height_in_pixels),
    ))
}

/// Side by side on a screen of `(w, h)`: the viewer's window size (it opens at the left,
/// where a window manager-less X puts it) and the panel's position and size on the right.
pub fn viewer_window(screen: (u32, u32)) -> ((u32, u32), (u32, u32), (u32, u32)) {
    let (w, h) = screen;
    let viewer_w = w * 11 / 20;
    let height = h * 92 / 100;
    ((viewer_w, height), (viewer_w, 0), (w - viewer_w, height))
}

/// A port on the loopback interface that nothing listens on now (for a viewer, a served
/// stream in a benchmark or a test). A fixed port made a second run's viewer exit at once
/// while an earlier viewer still held it.
pub fn free_local_port() -> Result<u16> {
    let listener =
        std::net::TcpListener::bind("127.0.0.1:0").context("cannot find a free local port")?;
    Ok(listener.local_addr()?.port())
}

/// A viewer process we started, in a process group of its own; the whole group is
/// stopped when this is dropped (a viewer can outlive its parent otherwise).
pub struct ViewerProcess {
    child: Child,
    pub port: u16,
    /// Where the viewer's own messages go (read back when it exits at once).
    log: Option<PathBuf>,
}

/// Whether a Vulkan driver is installed (Mesa's lavapipe draws the viewer on the CPU
/// where there is no GPU; software OpenGL cannot).
pub fn has_vulkan_driver() -> bool {
    ["/usr/share/vulkan/icd.d", "/etc/vulkan/icd.d"]
        .iter()
        .filter_map(|d| std::fs::read_dir(d).ok())
        .flatten()
        .flatten()
        .any(|e| e.path().extension().is_some_and(|x| x == "json"))
}

/// Why a viewer exited at once, from its log and the machine, with what to do.
pub fn explain_exit(log: &str, vulkan: bool) -> String {
    let plain = |l: &str| {
        // Strip ANSI colour codes.
        let mut out = String::new();
        let mut skip = false;
        for c in l.chars() {
            match (skip, c) {
                (false, '\u{1b}') => skip = true,
                (true, 'm') => skip = false,
                (false, c) => out.push(c),
                _ => {}
            }
        }
        out.trim().to_string()
    };
    let errors: Vec<String> = log
        .lines()
        .map(plain)
        .filter(|l| {
            l.contains("ERROR")
                || l.starts_with("error")
                || l.contains("panicked")
                || l.contains("does not support")
        })
        .collect();
    let said = match errors.len() {
        0 => String::new(),
        n => format!("; it said: {}", errors[n.saturating_sub(3)..].join(" | ")),
    };
    let advice = if vulkan {
        "run the viewer by hand (`rerun`) to see more, or use --no-viewer"
    } else {
        "no Vulkan driver is installed: without a GPU the viewer draws through Mesa's lavapipe (`apt-get install mesa-vulkan-drivers`, which `make setup` does); software OpenGL (llvmpipe) cannot draw the R32Float textures it needs"
    };
    format!("the Rerun viewer exited at once{said}; {advice}")
}

impl ViewerProcess {
    /// Start the installed viewer on a free port (optionally opening files), at nice
    /// value `nice` (0 = ours; higher lets it draw on the time training leaves idle).
    pub fn spawn(files: &[PathBuf], nice: i32) -> Result<ViewerProcess> {
        if !has_display() {
            bail!(
                "no display (DISPLAY/WAYLAND_DISPLAY unset): the Rerun viewer cannot open; record with --rrd FILE and replay it where a display exists"
            );
        }
        let exe = find_viewer().context(
            "the Rerun viewer is not installed: run `make setup` (it installs rerun-sdk==0.36.3 into the venv) or set CLMARL_RERUN",
        )?;
        let size = screen_size().map(|s| viewer_window(s).0);
        Self::spawn_exe(&exe, free_local_port()?, files, nice, size)
    }

    /// Start `exe --port PORT FILES... [--window-size WxH]` as the viewer.
    pub fn spawn_exe(
        exe: &Path,
        port: u16,
        files: &[PathBuf],
        nice: i32,
        window: Option<(u32, u32)>,
    ) -> Result<ViewerProcess> {
        let log =
            std::env::temp_dir().join(format!("clmarl-viewer-{}-{port}.log", std::process::id()));
        let stderr = std::fs::File::create(&log).map_or_else(|_| Stdio::null(), Stdio::from);
        let log = Some(log);
        let mut cmd = Command::new(exe);
        #[cfg(unix)]
        {
            use std::os::unix::process::CommandExt;
            cmd.process_group(0);
            // SAFETY: runs in the forked child before exec; setpriority and prctl are
            // async-signal-safe and touch no memory. A refusal of either only costs
            // training speed or leaves the viewer open after a SIGKILL of this process.
            unsafe {
                cmd.pre_exec(move || {
                    #[cfg(target_os = "linux")]
                    libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM);
                    if nice > 0 {
                        libc::setpriority(libc::PRIO_PROCESS, 0, nice);
                    }
                    Ok(())
                });
            }
        }
        let child = cmd
            .arg("--port")
            .arg(port.to_string())
            .args(files)
            .args(window.map(|(w, h)| format!("--window-size={w}x{h}")))
            .stdout(Stdio::null())
            .stderr(stderr)
            .spawn()
            .with_context(|| format!("cannot start {}", exe.display()))?;
        Ok(ViewerProcess { child, port, log })
    }

    /// A recording stream connected to this viewer.
    pub fn connect(&self) -> Result<RecordingStream> {
        connect(&format!("127.0.0.1:{}", self.port))
    }

    /// Why the viewer exited, for the terminal ([`explain_exit`]).
    pub fn why_it_exited(&self) -> String {
        let text = self
            .log
            .as_ref()
            .and_then(|p| std::fs::read_to_string(p).ok())
            .unwrap_or_default();
        explain_exit(&text, has_vulkan_driver())
    }

    pub fn is_running(&mut self) -> bool {
        matches!(self.child.try_wait(), Ok(None))
    }

    /// The process group's id (the child's pid: it leads its own group).
    pub fn pid(&self) -> u32 {
        self.child.id()
    }
}

impl Drop for ViewerProcess {
    fn drop(&mut self) {
        #[cfg(unix)]
        {
            // The group: the viewer and anything it started. SIGTERM first so that it can
            // close its window, then SIGKILL whatever is left.
            let group = -(self.child.id() as i32);
            // SAFETY: kill only sends a signal to our own child's process group.
            unsafe { libc::kill(group, libc::SIGTERM) };
            let deadline = std::time::Instant::now() + std::time::Duration::from_millis(500);
            while std::time::Instant::now() < deadline && self.is_running() {
                std::thread::sleep(std::time::Duration::from_millis(20));
            }
            // SAFETY: as above.
            unsafe { libc::kill(group, libc::SIGKILL) };
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
        if let Some(p) = &self.log {
            let _ = std::fs::remove_file(p);
        }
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

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::{Duration, Instant};

    fn scratch(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("clmarl-viewer-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn a_venv_viewer_is_the_native_binary_not_the_python_wrapper() {
        let venv = scratch("venv");
        assert_eq!(venv_viewer(&venv), None);
        std::fs::create_dir_all(venv.join("bin")).unwrap();
        std::fs::write(venv.join("bin/rerun"), "#!/usr/bin/env python3").unwrap();
        assert_eq!(venv_viewer(&venv), Some(venv.join("bin/rerun")));
        let cli = venv.join("lib/python3.11/site-packages/rerun_sdk/rerun_cli");
        std::fs::create_dir_all(&cli).unwrap();
        std::fs::write(cli.join("rerun"), "").unwrap();
        assert_eq!(venv_viewer(&venv), Some(cli.join("rerun")));
        std::fs::remove_dir_all(&venv).unwrap();
    }

    #[cfg(target_os = "linux")]
    fn alive(pid: i32) -> bool {
        // A zombie has ended: only its parent's wait is missing.
        std::fs::read_to_string(format!("/proc/{pid}/stat")).is_ok_and(|s| {
            s.rsplit(')')
                .next()
                .is_some_and(|r| !r.trim_start().starts_with('Z'))
        })
    }

    /// What the venv's Python wrapper did: start the real viewer as a child and wait.
    #[cfg(target_os = "linux")]
    #[test]
    fn dropping_a_viewer_stops_the_processes_it_started() {
        let dir = scratch("group");
        let script = dir.join("fake-rerun");
        std::fs::write(&script, "#!/bin/sh\nsleep 300 &\necho $! > \"$3\"\nwait\n").unwrap();
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&script, std::fs::Permissions::from_mode(0o755)).unwrap();
        let pidfile = dir.join("grandchild.pid");
        let port = free_local_port().unwrap();
        let mut v = ViewerProcess::spawn_exe(
            &script,
            port,
            std::slice::from_ref(&pidfile),
            3,
            Some((800, 600)),
        )
        .unwrap();
        let t0 = Instant::now();
        let grandchild: i32 = loop {
            if let Some(p) = std::fs::read_to_string(&pidfile)
                .ok()
                .and_then(|s| s.trim().parse().ok())
            {
                break p;
            }
            assert!(
                t0.elapsed() < Duration::from_secs(10),
                "the fake viewer did not start"
            );
            std::thread::sleep(Duration::from_millis(10));
        };
        assert!(v.is_running() && alive(grandchild));
        let nice = std::fs::read_to_string(format!("/proc/{grandchild}/stat")).unwrap();
        let fields: Vec<&str> = nice
            .rsplit(')')
            .next()
            .unwrap()
            .split_whitespace()
            .collect();
        // Field 19 of /proc/PID/stat is the nice value (the 17th after the name).
        assert_eq!(fields[16], "3", "the viewer's children keep its nice value");
        drop(v);
        let t0 = Instant::now();
        while alive(grandchild) {
            assert!(
                t0.elapsed() < Duration::from_secs(5),
                "the viewer's child outlived it"
            );
            std::thread::sleep(Duration::from_millis(10));
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn the_viewer_and_the_panel_split_the_screen_without_overlap() {
        let ((vw, vh), (px, py), (pw, ph)) = viewer_window((1600, 1000));
        assert_eq!((vw, vh), (880, 920));
        assert_eq!((px, py), (880, 0), "the panel starts where the viewer ends");
        assert_eq!((pw, ph), (720, 920));
        assert_eq!(vw + pw, 1600);
    }

    #[test]
    fn a_viewer_that_exits_at_once_is_explained() {
        let log = "\u{1b}[2m2026\u{1b}[0m INFO loading\nthread 'main' panicked at 'Adapter does not support drawing to texture format R32Float'\n";
        let why = explain_exit(log, false);
        assert!(
            why.contains("Adapter does not support drawing to texture format R32Float"),
            "{why}"
        );
        assert!(why.contains("apt-get install mesa-vulkan-drivers"), "{why}");
        assert!(!why.contains('\u{1b}'), "{why}");
        let why = explain_exit("", true);
        assert_eq!(
            why,
            "the Rerun viewer exited at once; run the viewer by hand (`rerun`) to see more, or use --no-viewer"
        );
    }

    #[test]
    fn free_ports_can_be_listened_on() {
        // Another process (a parallel test starting a viewer) may take a port between
        // the two calls; that race is the caller's to handle, so allow a few tries.
        let bound = (0..5).any(|_| {
            let port = free_local_port().unwrap();
            assert_ne!(port, 0);
            std::net::TcpListener::bind(("127.0.0.1", port)).is_ok()
        });
        assert!(bound, "five free ports in a row could not be listened on");
    }
}
