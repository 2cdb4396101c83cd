//! The dashboard on a run that another process trains (`clmarl dashboard RUN_DIR`):
//! the same panel, fed from the run's own files as they grow and from its control
//! endpoint, and sending its commands through that endpoint. Closing it leaves the run
//! alone.

use super::channel::{Status, UiMsg};
use super::{Curves, RunInfo};
use crate::app::control::{client, protocol::Ask};
use crate::train::config::TrainConfig;
use crate::train::run::metrics::CycleRecord;
use crate::train::run::telemetry::{Origin, Request, TrainEvent};
use anyhow::Result;
use crossbeam::channel::{Receiver, Sender, bounded};
use std::io::{Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};
use std::time::Duration;

/// How often the files are read again and the run's state asked for.
pub const FOLLOW_EVERY: Duration = Duration::from_millis(300);

/// What `clmarl dashboard RUN_DIR` opens.
pub enum Attached {
    /// A run in progress: the panel's messages and the sender of its commands.
    Live {
        info: RunInfo,
        rx: Receiver<UiMsg>,
        tx: Sender<Request>,
    },
    /// A run no process trains any more: its curves, read-only.
    Finished(Curves),
}

impl Attached {
    /// The panel for it: live and attached (commands through the endpoint, the run's own
    /// elapsed time), or the curves read-only.
    pub fn into_dashboard(self) -> super::Dashboard {
        match self {
            Attached::Live { info, rx, tx } => {
                let mut d = super::Dashboard::live(info, rx, tx, false, false);
                d.attached = true;
                d
            }
            Attached::Finished(curves) => {
                super::Dashboard::finished_run(curves, super::replay::ReplayTab::default())
            }
        }
    }
}

/// Lines appended to a file since the last read (whole lines only: a line being written
/// waits for the next read).
struct Follow {
    path: PathBuf,
    offset: u64,
    partial: String,
}

impl Follow {
    fn new(path: PathBuf) -> Follow {
        Follow {
            path,
            offset: 0,
            partial: String::new(),
        }
    }

    fn new_lines(&mut self) -> Vec<String> {
        let Ok(mut f) = std::fs::File::open(&self.path) else {
            return vec![];
        };
        if f.seek(SeekFrom::Start(self.offset)).is_err() {
            return vec![];
        }
        let mut text = String::new();
        if let Ok(n) = f.read_to_string(&mut text) {
            self.offset += n as u64;
        }
        self.partial.push_str(&text);
        let Some(end) = self.partial.rfind('\n') else {
            return vec![];
        };
        let rest = self.partial.split_off(end + 1);
        let done = std::mem::replace(&mut self.partial, rest);
        done.lines()
            .map(String::from)
            .filter(|l| !l.trim().is_empty())
            .collect()
    }
}

/// Open a run directory for the dashboard: live where its process answers on the
/// control endpoint, read-only otherwise; an error where it is not a run.
pub fn attach(run_dir: &Path) -> Result<Attached> {
    if !crate::train::run::trainer::is_run_dir(run_dir) {
        anyhow::bail!(
            "{} is not a run directory (no config.toml and metrics.jsonl): give a directory `clmarl train` made, or a sweep's output",
            run_dir.display()
        );
    }
    let cfg = TrainConfig::of_run(run_dir)?;
    if !client::is_live(run_dir) {
        let cycles = crate::train::run::metrics::read_jsonl(&run_dir.join("metrics.jsonl"))?;
        return Ok(Attached::Finished(Curves {
            name: format!("{} (not running: read-only)", run_dir.display()),
            cycles,
            l_toler: cfg.flexdiff.l_toler,
        }));
    }
    let info = RunInfo {
        map: cfg.map.clone(),
        method: cfg.method.clone(),
        schedule: cfg.schedule.to_string(),
        t_max: cfg.t_max,
        test_difficulty: cfg.test_difficulty.level(),
        l_toler: cfg.flexdiff.l_toler,
        run_dir: run_dir.display().to_string(),
        note: Some(match crate::viz::serve::served_urls(run_dir) {
            Some(urls) => format!(
                "attached: closing this window leaves the run going; its Rerun stream: `rerun {}`",
                urls.grpc
            ),
            None => "attached: closing this window leaves the run going".into(),
        }),
    };
    let (ui_tx, ui_rx) = bounded(1024);
    let (cmd_tx, cmd_rx) = bounded::<Request>(16);
    let dir = run_dir.to_path_buf();
    {
        let (dir, ui_tx) = (dir.clone(), ui_tx.clone());
        std::thread::Builder::new()
            .name("attach-follow".into())
            .spawn(move || follow(&dir, &ui_tx))?;
    }
    std::thread::Builder::new()
        .name("attach-commands".into())
        .spawn(move || {
            for req in cmd_rx {
                let msg = match client::ask(&dir, Ask::Do(req.cmd)) {
                    Ok(r) if r.ok => match r.state {
                        Some(state) => UiMsg::Ack {
                            req: req.cmd.by(Origin::Socket),
                            state,
                        },
                        None => UiMsg::Notice(r.message),
                    },
                    Ok(r) => UiMsg::Notice(format!("refused: {}", r.message)),
                    Err(e) => UiMsg::Notice(format!("not sent: {e:#}")),
                };
                if ui_tx.send(msg).is_err() {
                    return;
                }
            }
        })?;
    Ok(Attached::Live {
        info,
        rx: ui_rx,
        tx: cmd_tx,
    })
}

/// Feed the panel from the run's files and its endpoint until the panel closes or the
/// run ends.
fn follow(dir: &Path, ui: &Sender<UiMsg>) {
    let mut metrics = Follow::new(dir.join("metrics.jsonl"));
    let mut events = Follow::new(dir.join("events.jsonl"));
    let mut ended = false;
    // New events to the panel (`ended`: the newest is `end`); false once the panel has closed.
    let mut send_events = |ended: &mut bool| {
        for line in events.new_lines() {
            if let Ok(e) = serde_json::from_str::<TrainEvent>(&line) {
                // The newest event decides: a resumed run writes more after an old `end`.
                *ended = e.kind == "end";
                if ui.send(UiMsg::Event(e)).is_err() {
                    return false;
                }
            }
        }
        true
    };
    loop {
        for line in metrics.new_lines() {
            if let Ok(c) = serde_json::from_str::<CycleRecord>(&line)
                && ui.send(UiMsg::Cycle(Box::new(c))).is_err()
            {
                return;
            }
        }
        if !send_events(&mut ended) {
            return;
        }
        match client::ask(dir, Ask::Status) {
            Ok(r) => {
                if let Some(s) = r.state {
                    let status = Status {
                        t_env: s.t_env,
                        episodes: s.episodes,
                        epsilon: s.epsilon,
                        difficulty: s.difficulty,
                    };
                    if ui.send(UiMsg::State(s)).is_err() || ui.send(UiMsg::Status(status)).is_err()
                    {
                        return;
                    }
                }
            }
            // The process is gone: it ended (an `end` event, perhaps written since the
            // read above) or was killed.
            Err(_) => {
                if !send_events(&mut ended) {
                    return;
                }
                let how = if ended {
                    Ok("done".to_string())
                } else {
                    Err("the run's process is gone without an end event (killed?); resume it with `clmarl train --resume`".to_string())
                };
                let _ = ui.send(UiMsg::Finished(how));
                return;
            }
        }
        std::thread::sleep(FOLLOW_EVERY);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_follower_returns_whole_new_lines_once() {
        let dir = std::env::temp_dir().join(format!("clmarl-follow-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("f.jsonl");
        std::fs::write(&path, "one\ntw").unwrap();
        let mut f = Follow::new(path.clone());
        assert_eq!(f.new_lines(), vec!["one"]);
        assert!(f.new_lines().is_empty(), "nothing new");
        use std::io::Write;
        let mut w = std::fs::OpenOptions::new()
            .append(true)
            .open(&path)
            .unwrap();
        write!(w, "o\nthree\n").unwrap();
        assert_eq!(f.new_lines(), vec!["two", "three"]);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
