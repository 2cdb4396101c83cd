//! A run's control endpoint: an attached dashboard steering a headless run, and the
//! endpoint refusing what it must refuse while training goes on.

#[path = "common/panel.rs"]
mod panel;

use clmarl::app::control::protocol::{Ask, Reply};
use clmarl::app::control::{client, server};
use clmarl::app::dashboard::Dashboard;
use clmarl::app::dashboard::attach::{Attached, attach};
use clmarl::app::dashboard::channel::command_channel;
use clmarl::arena::Difficulty;
use clmarl::train::config::TrainConfig;
use clmarl::train::run::telemetry::{AckState, Command, Origin, TrainEvent};
use clmarl::train::run::trainer::{RunOptions, Trainer};
use clmarl::viz::read::Recording;
use clmarl::viz::serve;
use clmarl::viz::sink::{BattleSelection, RerunSink};
use egui_kittest::Harness;
use egui_kittest::kittest::Queryable;
use panel::{acked, wait};
use std::io::{Read, Write};
use std::os::unix::net::UnixStream;
use std::path::Path;
use std::time::{Duration, Instant};

/// A long headless run in a thread with its control endpoint and its Rerun stream served
/// (`--serve`), as `clmarl train --headless --serve` runs it; a test every
/// `test_interval` env steps.
fn headless_run_every(dir: &Path, test_interval: u64) -> (std::thread::JoinHandle<()>, String) {
    let mut cfg = TrainConfig::pymarl();
    cfg.apply_method("qmix+flexdiff").unwrap();
    cfg.t_max = 5_000_000;
    cfg.test_interval = test_interval;
    cfg.test_nepisode = 2;
    cfg.batch_size = 4;
    cfg.save_every_cycles = 0;
    let l_toler = cfg.flexdiff.l_toler;
    let mut trainer = Trainer::new(
        cfg,
        RunOptions {
            run_dir: dir.to_path_buf(),
            ..Default::default()
        },
    )
    .unwrap();
    let (tx, rx) = command_channel();
    trainer.set_commands(rx);
    let (endpoint, sink) = server::start(dir, tx, trainer.control_state()).unwrap();
    trainer.add_sink(Box::new(sink));
    let port = clmarl::viz::viewer::free_local_port().unwrap();
    let addr = std::net::SocketAddr::from(([127, 0, 0, 1], port));
    let served = serve::serve(addr, rerun::MemoryLimit::from_bytes(64 << 20), None).unwrap();
    let url = served.urls.grpc.clone();
    let rerun_sink = RerunSink::new(
        None,
        None,
        vec![served.stream.clone()],
        BattleSelection::None,
        l_toler,
    )
    .unwrap();
    trainer.add_sink(Box::new(rerun_sink));
    let run = std::thread::spawn(move || {
        trainer.run().unwrap();
        drop(endpoint);
        drop(served);
    });
    (run, url)
}

fn headless_run(dir: &Path) -> std::thread::JoinHandle<()> {
    headless_run_every(dir, 100_000).0
}

fn status(dir: &Path) -> AckState {
    client::ask(dir, Ask::Status).unwrap().state.unwrap()
}

fn until(what: &str, mut cond: impl FnMut() -> bool) {
    let start = Instant::now();
    while !cond() {
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "timed out waiting for {what}"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

#[test]
fn an_attached_dashboard_steers_a_headless_run() {
    let dir = tempfile::tempdir().unwrap();
    let run = headless_run(dir.path());
    until("training to start", || status(dir.path()).episodes >= 3);
    let Attached::Live { info, rx, tx } = attach(dir.path()).unwrap() else {
        panic!("a running run attaches live");
    };
    let mut h = Harness::new_ui_state(
        |ui, d: &mut Dashboard| d.ui(ui),
        Dashboard::live(info, rx, tx, false, false),
    );
    wait(&mut h, "the followed status", |d| d.status.is_some());

    h.get_by_label("Pause").click();
    wait(&mut h, "the pause", |d| {
        acked(d, Command::Pause) && d.paused
    });
    let frozen = status(dir.path()).t_env;
    std::thread::sleep(Duration::from_millis(400));
    assert_eq!(
        status(dir.path()).t_env,
        frozen,
        "paused through the socket: no env steps"
    );

    let three = Difficulty::new(3).unwrap();
    h.get_by_label("Pin 3").click();
    wait(&mut h, "the pin", |d| {
        acked(d, Command::Pin(three)) && d.pinned
    });
    assert_eq!(h.state().level_text(), "3 (pinned)");
    h.get_by_label("Resume").click();
    wait(&mut h, "the resume", |d| {
        acked(d, Command::Resume) && !d.paused
    });
    until("episodes at level 3", || {
        let s = status(dir.path());
        s.difficulty == 3 && s.t_env > frozen
    });
    h.get_by_label("Release pin").click();
    wait(&mut h, "the release", |d| {
        acked(d, Command::Release) && !d.pinned
    });
    assert_eq!(
        h.state().difficulty,
        Some(5),
        "FlexDiff's own level comes back"
    );

    h.get_by_label("Stop").click();
    wait(&mut h, "the run's end", |d| d.finished.is_some());
    assert_eq!(h.state().finished, Some(Ok("done".to_string())));
    run.join().unwrap();
    assert!(
        !dir.path().join(server::ENDPOINT_FILE).exists(),
        "the endpoint goes with the process"
    );
    // Each command took effect and was logged as coming through the socket.
    let events: Vec<TrainEvent> = std::fs::read_to_string(dir.path().join("events.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let control: Vec<&TrainEvent> = events.iter().filter(|e| e.kind == "control").collect();
    let said: Vec<&str> = control.iter().map(|e| e.message.as_str()).collect();
    for words in [
        "paused at env step",
        "pinned at 3 from the next episode",
        "resumed at env step",
        "pin released: the schedule's level 5",
        "stopping at env step",
    ] {
        assert!(
            said.iter().any(|m| m.starts_with(words)),
            "no '{words}' in {said:#?}"
        );
    }
    assert!(
        control.iter().all(|e| e.from == Some(Origin::Socket)),
        "{control:#?}"
    );
    // A finished run opens read-only.
    assert!(matches!(attach(dir.path()).unwrap(), Attached::Finished(_)));
}

#[test]
fn a_viewer_that_connects_late_gets_the_cycles_it_missed() {
    use rerun::components::Scalar;
    let dir = tempfile::tempdir().unwrap();
    let (run, url) = headless_run_every(dir.path(), 300);
    let metrics_path = dir.path().join("metrics.jsonl");
    let cycles = || {
        clmarl::train::run::metrics::read_jsonl(&metrics_path)
            .map(|m| m.len())
            .unwrap_or(0)
    };
    until("four cycles", || cycles() >= 4);
    // Paused, so that the metrics file and the stream hold the same cycles.
    assert!(client::ask(dir.path(), Ask::Do(Command::Pause)).unwrap().ok);
    until("the pause", || status(dir.path()).paused);
    let metrics = clmarl::train::run::metrics::read_jsonl(&metrics_path).unwrap();
    let series = |rec: &Recording, entity: &str| {
        rec.component_rows::<Scalar>(
            entity,
            "env_step",
            rerun::Scalars::descriptor_scalars().component,
        )
    };
    // Read as a viewer that connects now: until both series hold every cycle (their
    // chunks may arrive in either order), or nothing more comes.
    let rec = Recording::from_stream(&url, Duration::from_secs(10), |r| {
        ["/test/win_rate", "/curriculum/difficulty"]
            .iter()
            .all(|e| series(r, e).len() >= metrics.len())
    })
    .unwrap();
    // Every cycle logged before the viewer connected, in order, with the run's numbers.
    let rows = series(&rec, "/test/win_rate");
    assert_eq!(rows.len(), metrics.len(), "{rows:?}");
    for (row, m) in rows.iter().zip(&metrics) {
        assert_eq!(row.0, m.env_steps as i64);
        assert_eq!(row.1[0].0.0, m.test_win_rate);
    }
    let levels = series(&rec, "/curriculum/difficulty");
    assert_eq!(
        levels.iter().map(|r| r.1[0].0.0).collect::<Vec<_>>(),
        metrics
            .iter()
            .map(|m| m.difficulty as f64)
            .collect::<Vec<_>>()
    );
    assert!(
        !rec.blueprint_chunks.is_empty(),
        "the layout is served with the data"
    );
    assert!(client::ask(dir.path(), Ask::Do(Command::Stop)).unwrap().ok);
    run.join().unwrap();
    // The server goes with the run: nothing to read any more.
    until("the server to close", || {
        Recording::from_stream(&url, Duration::from_secs(1), |_| true).is_err()
    });
}

/// One raw exchange with the endpoint: what the server answers to `bytes`.
fn raw(dir: &Path, bytes: &[u8]) -> (Reply, Duration) {
    let ep = client::endpoint(dir).unwrap();
    let mut s = UnixStream::connect(&ep.socket).unwrap();
    let start = Instant::now();
    s.write_all(bytes).unwrap();
    let mut text = String::new();
    s.read_to_string(&mut text).unwrap();
    (serde_json::from_str(text.trim()).unwrap(), start.elapsed())
}

#[test]
fn strangers_and_bad_requests_are_refused_while_training_goes_on() {
    let dir = tempfile::tempdir().unwrap();
    let run = headless_run(dir.path());
    until("training to start", || status(dir.path()).episodes >= 2);
    let before = status(dir.path()).t_env;

    let (r, _) = raw(dir.path(), b"pause please\n");
    assert!(
        !r.ok && r.message.contains("one JSON object per line"),
        "{r:?}"
    );
    let (r, _) = raw(dir.path(), &[b'x'; 5000]);
    assert!(!r.ok && r.message.contains("at most 1024 bytes"), "{r:?}");
    let (r, _) = raw(dir.path(), b"{\"cmd\":\"pin\",\"level\":11}\n");
    assert!(!r.ok && r.message.contains("out of range"), "{r:?}");
    // A client that connects and says nothing is dropped after the read timeout.
    let (r, took) = raw(dir.path(), b"");
    assert!(!r.ok && r.message.contains("no request within"), "{r:?}");
    assert!(
        took >= server::READ_TIMEOUT - Duration::from_millis(100),
        "{took:?}"
    );
    // Clients that connect and say nothing hold nobody else up.
    let idle: Vec<UnixStream> = (0..10)
        .map(|_| UnixStream::connect(client::endpoint(dir.path()).unwrap().socket).unwrap())
        .collect();
    std::thread::sleep(Duration::from_millis(100));
    let asked = Instant::now();
    status(dir.path());
    let took = asked.elapsed();
    assert!(
        took < server::READ_TIMEOUT / 2,
        "status took {took:?} behind {} idle clients",
        idle.len()
    );
    drop(idle);
    // Every refusal is in the run's events (folded to one line a second).
    let events = std::fs::read_to_string(dir.path().join("events.jsonl")).unwrap();
    let refused: Vec<TrainEvent> = events
        .lines()
        .filter_map(|l| serde_json::from_str::<TrainEvent>(l).ok())
        .filter(|e| e.kind == "refused")
        .collect();
    assert!(
        refused
            .first()
            .is_some_and(|e| e.message.contains("one JSON object per line")),
        "{events}"
    );
    // None of that paused or pinned anything, and training went on meanwhile.
    let after = status(dir.path());
    assert!(
        after.t_env > before,
        "training stalled: {before} -> {}",
        after.t_env
    );
    assert!(!after.paused && !after.pinned);

    // The socket and control.json are the owner's alone.
    use std::os::unix::fs::PermissionsExt;
    let ep = client::endpoint(dir.path()).unwrap();
    for p in [&ep.socket, &dir.path().join(server::ENDPOINT_FILE)] {
        let mode = std::fs::metadata(p).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode, 0o600, "{}", p.display());
    }
    another_user_is_refused(&ep.socket);

    // One episode on a running run: it then holds, as the reply says.
    let r = client::ask(dir.path(), Ask::Do(Command::StepEpisode)).unwrap();
    assert!(r.ok && r.message.contains("then paused"), "{r:?}");
    until("the pause after one episode", || status(dir.path()).paused);
    std::thread::sleep(Duration::from_millis(300));
    let held = status(dir.path()).t_env;
    std::thread::sleep(Duration::from_millis(400));
    assert_eq!(
        status(dir.path()).t_env,
        held,
        "step-episode paused the run"
    );

    assert!(client::ask(dir.path(), Ask::Do(Command::Stop)).unwrap().ok);
    run.join().unwrap();
}

/// Another user, let past the file permissions, is refused by the server's own check of
/// the peer's uid. Needs root (to run a client as another uid) and /usr/bin/python3.
fn another_user_is_refused(socket: &Path) {
    // SAFETY: geteuid has no preconditions.
    let root = unsafe { libc::geteuid() } == 0;
    let python = Path::new("/usr/bin/python3");
    if !root || !python.exists() {
        eprintln!(
            "note: not root or no /usr/bin/python3: the other-user refusal is not tested here"
        );
        return;
    }
    // A copy of the socket's path another user can reach: a link in a world-readable
    // directory, the socket opened to all for this check only.
    use std::os::unix::fs::PermissionsExt;
    let open = tempfile::Builder::new()
        .prefix("clmarl-ctl")
        .tempdir_in("/tmp")
        .unwrap();
    std::fs::set_permissions(open.path(), std::fs::Permissions::from_mode(0o755)).unwrap();
    let link = open.path().join("s");
    std::fs::hard_link(socket, &link).unwrap();
    std::fs::set_permissions(&link, std::fs::Permissions::from_mode(0o666)).unwrap();
    let script = format!(
        "import socket\ns = socket.socket(socket.AF_UNIX)\ns.connect({:?})\ns.sendall(b'{{\"cmd\":\"pause\"}}\\n')\nprint(s.recv(4096).decode())",
        link.to_str().unwrap()
    );
    use std::os::unix::process::CommandExt;
    let out = std::process::Command::new(python)
        .args(["-c", &script])
        .uid(65534)
        .gid(65534)
        .output()
        .unwrap();
    std::fs::set_permissions(&link, std::fs::Permissions::from_mode(0o600)).unwrap();
    let said = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let reply: Reply = serde_json::from_str(said.trim()).unwrap();
    assert!(
        !reply.ok && reply.message.contains("not to uid 65534"),
        "{reply:?}"
    );
}

#[test]
fn the_sweep_overview_shows_every_run_and_opens_one() {
    use clmarl::app::dashboard::sweep_view::{RowState, SweepView, rows};
    let sweep = tempfile::tempdir().unwrap();
    std::fs::write(
        sweep.path().join("experiment.toml"),
        "name = \"overview\"\nmaps = [\"3m\"]\nmethods = [\"qmix+flexdiff\"]\nseeds = [1, 2, 3]\nsteps = 300\n",
    )
    .unwrap();
    let run = |seed: u64| {
        sweep
            .path()
            .join(format!("3m/qmix+flexdiff/base/seed{seed}"))
    };
    // Seed 1 finished, seed 2 training (paused and pinned at 3), seed 3 not started.
    let mut cfg = TrainConfig::pymarl();
    cfg.apply_method("qmix+flexdiff").unwrap();
    cfg.t_max = 300;
    cfg.test_interval = 100;
    cfg.test_nepisode = 2;
    cfg.batch_size = 4;
    let mut done = Trainer::new(
        cfg,
        RunOptions {
            run_dir: run(1),
            ..Default::default()
        },
    )
    .unwrap();
    done.run().unwrap();
    std::fs::create_dir_all(run(2).parent().unwrap()).unwrap();
    let going = headless_run(&run(2));
    until("seed 2 to train", || status(&run(2)).episodes >= 2);
    for c in [Command::Pause, Command::Pin(Difficulty::new(3).unwrap())] {
        assert!(client::ask(&run(2), Ask::Do(c)).unwrap().ok);
    }
    let table = rows(sweep.path()).unwrap();
    let states: Vec<RowState> = table.iter().map(|r| r.state).collect();
    assert_eq!(
        states,
        [RowState::Finished, RowState::Paused, RowState::Waiting]
    );
    assert!(table[0].t_env >= 300 && !table[0].curve.is_empty());
    assert_eq!((table[1].level, table[1].pinned), (Some(3), true));
    assert_eq!((table[2].t_env, table[2].t_max), (0, 300));

    let view = SweepView::new(sweep.path()).unwrap();
    let mut h = Harness::builder()
        .with_size((1200.0, 800.0))
        .build_ui_state(
            |ui, d: &mut Dashboard| d.ui(ui),
            Dashboard::sweep_overview(view),
        );
    h.step();
    for words in ["finished", "paused", "waiting", "3 (pinned)"] {
        assert!(
            h.query_by_label(words).is_some(),
            "no '{words}' in the table"
        );
    }
    // The paused run's row opens its panel, attached: Resume is offered.
    h.get_all_by_label("Open").nth(1).unwrap().click();
    h.step();
    assert!(h.state().sweep.as_ref().unwrap().open.is_some());
    wait(&mut h, "the attached panel", |d| {
        d.sweep
            .as_ref()
            .unwrap()
            .open
            .as_ref()
            .is_some_and(|(_, p)| p.paused)
    });
    assert!(h.query_by_label("Resume").is_some());
    assert!(client::ask(&run(2), Ask::Do(Command::Stop)).unwrap().ok);
    going.join().unwrap();
    // Not running any more: the row says where it stands, and the open overview learns
    // it from its reader thread while its window goes on drawing.
    let after = rows(sweep.path()).unwrap();
    assert_eq!(after[1].state, RowState::Stopped);
    h.get_by_label("Back to all runs").click();
    wait(&mut h, "the overview to see the stop", |d| {
        d.sweep
            .as_ref()
            .is_some_and(|v| v.open.is_none() && v.rows[1].state == RowState::Stopped)
    });
}
