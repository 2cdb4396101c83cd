//! The control endpoint of a training process: a Unix socket only its owner may use,
//! one request per connection, every command handed to the trainer as a `Request` from
//! the socket and answered with the trainer's own confirmation.
//!
//! Each connection is read on a thread of its own (up to [`MAX_CLIENTS`] at once), so a
//! client that connects and sends nothing delays nobody else; commands are carried out
//! one at a time. A stranger (another user), a malformed or oversized line, or a silent
//! client gets a refusal or a timeout, and every refusal is logged (the run's
//! `events.jsonl` and its terminal, at most one line a second); the trainer never waits
//! on a client.

use super::protocol::{self, Ask, MAX_LINE, Reply};
use crate::train::run::telemetry::{AckState, Origin, Request, Sink, confirmation};
use anyhow::{Context, Result, bail};
use crossbeam::channel::{Receiver, Sender, TrySendError, bounded};
use serde::{Deserialize, Serialize};
use std::io::{BufRead, BufReader, Read, Write};
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// Where a run's endpoint is written down, in its run directory.
pub const ENDPOINT_FILE: &str = "control.json";
/// How long a client may take to send its request.
pub const READ_TIMEOUT: Duration = Duration::from_secs(2);
/// How long a command may wait for the trainer's confirmation (an evaluation cycle in
/// progress delays it).
pub const ACK_TIMEOUT: Duration = Duration::from_secs(30);
/// Connections served at once; one more is refused at once (hung scripts, a flood).
pub const MAX_CLIENTS: usize = 64;

/// What `control.json` holds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Endpoint {
    pub socket: PathBuf,
    pub pid: u32,
}

/// The trainer's state as the socket reports it: the last confirmation, moved on by
/// every episode, and the evaluation cycle (for the refusals' log lines).
#[derive(Clone, Default)]
struct Shared {
    state: Arc<Mutex<Option<AckState>>>,
    cycle: Arc<AtomicU64>,
}

/// Sees the trainer's confirmations and episodes, for the server (added to the trainer
/// as a sink).
pub struct ControlSink {
    shared: Shared,
    acks: Sender<(Request, AckState)>,
}

impl Sink for ControlSink {
    fn on_cycle(&mut self, rec: &crate::train::run::metrics::CycleRecord) {
        self.shared.cycle.store(rec.cycle + 1, Ordering::Relaxed);
    }
    fn on_ack(&mut self, req: &Request, state: &AckState) {
        *self.shared.state.lock().unwrap_or_else(|p| p.into_inner()) = Some(*state);
        if req.from == Origin::Socket {
            let _ = self.acks.try_send((*req, *state));
        }
    }
    fn on_episode(
        &mut self,
        _out: &crate::train::run::runner::EpisodeOutcome,
        t_env: u64,
        episodes: u64,
        difficulty: u8,
        epsilon: f64,
    ) {
        let mut s = self.shared.state.lock().unwrap_or_else(|p| p.into_inner());
        if let Some(s) = s.as_mut() {
            s.t_env = t_env;
            s.episodes = episodes;
            s.difficulty = difficulty;
            s.epsilon = epsilon;
        }
    }
}

/// A running endpoint; dropping it stops the server and removes the socket and
/// `control.json`.
pub struct ControlServer {
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
    socket: PathBuf,
    endpoint_file: PathBuf,
}

impl Drop for ControlServer {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
        let _ = std::fs::remove_file(&self.socket);
        let _ = std::fs::remove_file(&self.endpoint_file);
    }
}

/// The socket's path: in the run directory where the path fits a Unix socket address
/// (108 bytes), else in an owner-only directory under the system's temporary one.
fn socket_path(run_dir: &Path) -> Result<PathBuf> {
    let abs = std::path::absolute(run_dir)?;
    let here = abs.join("control.sock");
    if here.as_os_str().len() < 100 {
        return Ok(here);
    }
    // SAFETY: geteuid has no preconditions.
    let uid = unsafe { libc::geteuid() };
    let dir = private_dir(
        &std::env::temp_dir().join(format!("clmarl-control-{uid}")),
        uid,
    )?;
    let hash = crc32fast::hash(abs.as_os_str().as_encoded_bytes());
    Ok(dir.join(format!("{hash:08x}.sock")))
}

/// `dir`, made owner-only if it is new. One that exists is used only if it is a real
/// directory (not a link) of `uid`'s that nobody else may write or enter: in a shared
/// temporary directory anyone can make that name first, and whoever owns it could put
/// a socket of their own in the run's place.
pub fn private_dir(dir: &Path, uid: u32) -> Result<PathBuf> {
    use std::os::unix::fs::{DirBuilderExt, MetadataExt, PermissionsExt};
    match std::fs::DirBuilder::new().mode(0o700).create(dir) {
        Ok(()) => return Ok(dir.to_path_buf()),
        Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {}
        Err(e) => return Err(e).with_context(|| format!("cannot create {}", dir.display())),
    }
    let meta =
        std::fs::symlink_metadata(dir).with_context(|| format!("cannot read {}", dir.display()))?;
    let fix = "remove it (or set TMPDIR to a directory of your own) and start again";
    if !meta.file_type().is_dir() {
        bail!(
            "{} is not a directory (a link or a file): the control socket is not put there; {fix}",
            dir.display()
        );
    }
    if meta.uid() != uid {
        bail!(
            "{} belongs to uid {}, not to you (uid {uid}): another user could replace the control socket in it; {fix}",
            dir.display(),
            meta.uid()
        );
    }
    if meta.permissions().mode() & 0o077 != 0 {
        std::fs::set_permissions(dir, std::fs::Permissions::from_mode(0o700))
            .with_context(|| format!("cannot make {} owner-only", dir.display()))?;
    }
    Ok(dir.to_path_buf())
}

/// The uid of the process at the other end of `s`.
pub fn peer_uid(s: &UnixStream) -> Option<u32> {
    use std::os::fd::AsRawFd;
    let mut cred = libc::ucred {
        pid: 0,
        uid: 0,
        gid: 0,
    };
    let mut len = std::mem::size_of::<libc::ucred>() as libc::socklen_t;
    // SAFETY: getsockopt writes at most `len` bytes into `cred`, a ucred.
    let rc = unsafe {
        libc::getsockopt(
            s.as_raw_fd(),
            libc::SOL_SOCKET,
            libc::SO_PEERCRED,
            (&mut cred as *mut libc::ucred).cast(),
            &mut len,
        )
    };
    (rc == 0).then_some(cred.uid)
}

/// Start the endpoint of the run in `run_dir`: commands go to `commands` (the trainer's
/// channel); add the returned sink to the trainer.
pub fn start(
    run_dir: &Path,
    commands: Sender<Request>,
    initial: AckState,
) -> Result<(ControlServer, ControlSink)> {
    let socket = socket_path(run_dir)?;
    if socket.exists() {
        if UnixStream::connect(&socket).is_ok() {
            bail!(
                "{} is in use: another process serves this run's controls",
                socket.display()
            );
        }
        // Left by a run that was killed.
        std::fs::remove_file(&socket)?;
    }
    let listener = UnixListener::bind(&socket)
        .with_context(|| format!("cannot listen on {}", socket.display()))?;
    use std::os::unix::fs::PermissionsExt;
    std::fs::set_permissions(&socket, std::fs::Permissions::from_mode(0o600))?;
    listener.set_nonblocking(true)?;
    let endpoint_file = run_dir.join(ENDPOINT_FILE);
    let endpoint = Endpoint {
        socket: socket.clone(),
        pid: std::process::id(),
    };
    crate::train::run::durable::write_atomic(
        &endpoint_file,
        serde_json::to_string(&endpoint)?.as_bytes(),
    )?;
    std::fs::set_permissions(&endpoint_file, std::fs::Permissions::from_mode(0o600))?;
    let shared = Shared::default();
    *shared.state.lock().unwrap_or_else(|p| p.into_inner()) = Some(initial);
    let (ack_tx, ack_rx) = bounded(16);
    let stop = Arc::new(AtomicBool::new(false));
    let ctx = Arc::new(ServerState {
        shared: shared.clone(),
        commands,
        acks: ack_rx,
        one_command: Mutex::new(()),
        clients: AtomicUsize::new(0),
        refusals: Refusals::new(run_dir.join("events.jsonl")),
    });
    let thread = {
        let stop = stop.clone();
        std::thread::Builder::new()
            .name("control".into())
            .spawn(move || serve(listener, &stop, &ctx))?
    };
    Ok((
        ControlServer {
            stop,
            thread: Some(thread),
            socket,
            endpoint_file,
        },
        ControlSink {
            shared,
            acks: ack_tx,
        },
    ))
}

/// What every connection's thread shares.
struct ServerState {
    shared: Shared,
    commands: Sender<Request>,
    acks: Receiver<(Request, AckState)>,
    /// Commands go to the trainer one at a time, each waiting for its own confirmation.
    one_command: Mutex<()>,
    clients: AtomicUsize,
    refusals: Refusals,
}

/// The log of refused requests: a line in the run's events.jsonl and on its terminal,
/// at most one a second (the ones in between are counted into the next).
struct Refusals {
    events: PathBuf,
    last: Mutex<(Option<Instant>, u64)>,
}

impl Refusals {
    fn new(events: PathBuf) -> Refusals {
        Refusals {
            events,
            last: Mutex::new((None, 0)),
        }
    }

    fn log(&self, why: &str, shared: &Shared) {
        let mut last = self.last.lock().unwrap_or_else(|p| p.into_inner());
        if last.0.is_some_and(|t| t.elapsed() < Duration::from_secs(1)) {
            last.1 += 1;
            return;
        }
        let more = std::mem::take(&mut last.1);
        *last = (Some(Instant::now()), 0);
        drop(last);
        let message = if more > 0 {
            format!("control: refused a request: {why} ({more} more refused before this one)")
        } else {
            format!("control: refused a request: {why}")
        };
        eprintln!("[refused] {message}");
        let t_env = shared
            .state
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .map_or(0, |s| s.t_env);
        let ev = crate::train::run::telemetry::TrainEvent {
            eval_index: shared.cycle.load(Ordering::Relaxed),
            env_steps: t_env,
            kind: "refused".into(),
            message,
            from: Some(Origin::Socket),
        };
        if let Ok(line) = serde_json::to_string(&ev)
            && let Err(e) = crate::train::run::durable::append_line(&self.events, &line)
        {
            log::warn!("control: cannot log a refusal: {e:#}");
        }
    }
}

/// Counts a connection in while it lives.
struct Client<'a>(&'a AtomicUsize);

impl Drop for Client<'_> {
    fn drop(&mut self) {
        self.0.fetch_sub(1, Ordering::SeqCst);
    }
}

fn serve(listener: UnixListener, stop: &AtomicBool, ctx: &Arc<ServerState>) {
    while !stop.load(Ordering::Relaxed) {
        match listener.accept() {
            Ok((stream, _)) => {
                if ctx.clients.fetch_add(1, Ordering::SeqCst) >= MAX_CLIENTS {
                    let _client = Client(&ctx.clients);
                    let why = format!(
                        "{MAX_CLIENTS} connections are open already: close idle clients and try again"
                    );
                    ctx.refusals.log(&why, &ctx.shared);
                    let _ = reply_and_close(&stream, &Reply::refused(why));
                    continue;
                }
                let ctx = ctx.clone();
                let spawned = std::thread::Builder::new()
                    .name("control-client".into())
                    .spawn(move || {
                        let _client = Client(&ctx.clients);
                        if let Err(e) = answer(stream, &ctx) {
                            log::info!("control: a client was dropped: {e:#}");
                        }
                    });
                if let Err(e) = spawned {
                    log::warn!("control: cannot start a client thread: {e}");
                }
            }
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                std::thread::sleep(Duration::from_millis(20));
            }
            Err(e) => {
                log::warn!("control: accept failed: {e}");
                std::thread::sleep(Duration::from_millis(200));
            }
        }
    }
}

/// Write `reply` and close. Whatever else the client sent is drained first (for a
/// moment), since closing a socket with unread data resets it, and the client would get
/// an error instead of the reply.
fn reply_and_close(stream: &UnixStream, reply: &Reply) -> Result<()> {
    stream.set_nonblocking(false)?;
    stream.set_write_timeout(Some(READ_TIMEOUT))?;
    let mut out = stream;
    writeln!(out, "{}", serde_json::to_string(reply)?)?;
    let _ = stream.shutdown(std::net::Shutdown::Write);
    stream.set_read_timeout(Some(Duration::from_millis(200)))?;
    let _ = std::io::copy(&mut out.take(1 << 16), &mut std::io::sink());
    Ok(())
}

/// One request line: `None` when the client closed without sending anything (a probe
/// of whether the run is live, `client::is_live`).
fn read_request(stream: &UnixStream) -> std::result::Result<Option<String>, String> {
    let mut line = String::new();
    let read = BufReader::new(stream)
        .take(MAX_LINE as u64 + 1)
        .read_line(&mut line);
    match read {
        Err(e)
            if matches!(
                e.kind(),
                std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
            ) =>
        {
            Err(format!("no request within {} s", READ_TIMEOUT.as_secs()))
        }
        Err(e) => Err(format!("cannot read the request: {e}")),
        Ok(0) => Ok(None),
        Ok(_) if line.len() > MAX_LINE => Err(format!("a request is at most {MAX_LINE} bytes")),
        Ok(_) => Ok(Some(line)),
    }
}

/// One connection: one request, one reply.
fn answer(stream: UnixStream, ctx: &ServerState) -> Result<()> {
    stream.set_nonblocking(false)?;
    stream.set_read_timeout(Some(READ_TIMEOUT))?;
    stream.set_write_timeout(Some(READ_TIMEOUT))?;
    // SAFETY: geteuid has no preconditions.
    let me = unsafe { libc::geteuid() };
    // Read before anything is decided, a stranger's request too: the reply then reaches
    // the client instead of a reset connection.
    let request = read_request(&stream);
    let reply = match (peer_uid(&stream), request) {
        (Some(uid), _) if uid != me => Reply::refused(format!(
            "refused: this run belongs to uid {me}, not to uid {uid}"
        )),
        (None, _) => Reply::refused("refused: the client's identity cannot be read"),
        (Some(_), Ok(None)) => return Ok(()),
        (Some(_), Err(why)) => Reply::refused(why),
        (Some(_), Ok(Some(line))) => match protocol::parse(&line) {
            Err(why) => Reply::refused(why),
            Ok(Ask::Status) => Reply {
                ok: true,
                message: "status".into(),
                state: *ctx.shared.state.lock().unwrap_or_else(|p| p.into_inner()),
            },
            Ok(Ask::Do(cmd)) => {
                let _one = ctx.one_command.lock().unwrap_or_else(|p| p.into_inner());
                carry_out(cmd, &ctx.commands, &ctx.acks)
            }
        },
    };
    if !reply.ok {
        ctx.refusals.log(&reply.message, &ctx.shared);
    }
    reply_and_close(&stream, &reply)
}

fn carry_out(
    cmd: crate::train::run::telemetry::Command,
    commands: &Sender<Request>,
    acks: &Receiver<(Request, AckState)>,
) -> Reply {
    // Confirmations of earlier requests whose clients stopped waiting.
    while acks.try_recv().is_ok() {}
    match commands.try_send(cmd.by(Origin::Socket)) {
        Ok(()) => {}
        Err(TrySendError::Full(_)) => {
            return Reply::refused("the trainer's command queue is full: try again");
        }
        Err(TrySendError::Disconnected(_)) => {
            return Reply::refused("the run has ended: it takes no more commands");
        }
    }
    let deadline = std::time::Instant::now() + ACK_TIMEOUT;
    while let Some(left) = deadline.checked_duration_since(std::time::Instant::now()) {
        match acks.recv_timeout(left) {
            Ok((req, state)) if req.cmd == cmd => {
                return Reply {
                    ok: true,
                    message: confirmation(cmd, &state),
                    state: Some(state),
                };
            }
            Ok(_) => continue,
            Err(_) => break,
        }
    }
    Reply::refused(format!(
        "sent, but not confirmed within {} s (an evaluation cycle may be running); it takes effect when the trainer reaches it",
        ACK_TIMEOUT.as_secs()
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::fs::PermissionsExt;

    #[test]
    fn the_socket_directory_is_used_only_when_it_is_ours_alone() {
        let tmp = tempfile::tempdir().unwrap();
        // SAFETY: geteuid has no preconditions.
        let me = unsafe { libc::geteuid() };
        let fresh = tmp.path().join("fresh");
        private_dir(&fresh, me).unwrap();
        let mode = std::fs::metadata(&fresh).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode, 0o700);
        // Ours but open to all: closed again before use.
        let open = tmp.path().join("open");
        std::fs::create_dir(&open).unwrap();
        std::fs::set_permissions(&open, std::fs::Permissions::from_mode(0o777)).unwrap();
        private_dir(&open, me).unwrap();
        let mode = std::fs::metadata(&open).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode, 0o700);
        // Someone else's (as seen by a user it does not belong to), or a link: refused.
        let err = format!("{:#}", private_dir(&open, me + 1).unwrap_err());
        assert!(err.contains(&format!("belongs to uid {me}")), "{err}");
        let link = tmp.path().join("link");
        std::os::unix::fs::symlink(&fresh, &link).unwrap();
        let err = format!("{:#}", private_dir(&link, me).unwrap_err());
        assert!(err.contains("not a directory"), "{err}");
    }
}
