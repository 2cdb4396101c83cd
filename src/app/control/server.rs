//! The control endpoint of a training process: a Unix socket only its owner may use,
//! one request per connection, every command handed to the trainer as a `Request` from
//! the socket and answered with the trainer's own confirmation.
//!
//! A stranger (another user), a malformed or oversized line, or a client that connects
//! and sends nothing gets a refusal or a timeout; the trainer never waits on a client.

use super::protocol::{self, Ask, MAX_LINE, Reply};
use crate::train::run::telemetry::{AckState, Origin, Request, Sink, confirmation};
use anyhow::{Context, Result, bail};
use crossbeam::channel::{Receiver, Sender, TrySendError, bounded};
use serde::{Deserialize, Serialize};
use std::io::{BufRead, BufReader, Read, Write};
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// Where a run's endpoint is written down, in its run directory.
pub const ENDPOINT_FILE: &str = "control.json";
/// How long a client may take to send its request.
pub const READ_TIMEOUT: Duration = Duration::from_secs(2);
/// How long a command may wait for the trainer's confirmation (an evaluation cycle in
/// progress delays it).
pub const ACK_TIMEOUT: Duration = Duration::from_secs(30);

/// What `control.json` holds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Endpoint {
    pub socket: PathBuf,
    pub pid: u32,
}

/// The trainer's state as the socket reports it: the last confirmation, moved on by
/// every episode.
#[derive(Clone, Default)]
struct Shared {
    state: Arc<Mutex<Option<AckState>>>,
}

/// Sees the trainer's confirmations and episodes, for the server (added to the trainer
/// as a sink).
pub struct ControlSink {
    shared: Shared,
    acks: Sender<(Request, AckState)>,
}

impl Sink for ControlSink {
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
    let dir = std::env::temp_dir().join(format!("clmarl-control-{uid}"));
    std::fs::create_dir_all(&dir)?;
    use std::os::unix::fs::PermissionsExt;
    std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o700))?;
    let hash = crc32fast::hash(abs.as_os_str().as_encoded_bytes());
    Ok(dir.join(format!("{hash:08x}.sock")))
}

/// The uid of the process at the other end of `s`.
fn peer_uid(s: &UnixStream) -> Option<u32> {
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
    let thread = {
        let (stop, shared) = (stop.clone(), shared.clone());
        std::thread::Builder::new()
            .name("control".into())
            .spawn(move || serve(listener, &stop, &shared, &commands, &ack_rx))?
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

fn serve(
    listener: UnixListener,
    stop: &AtomicBool,
    shared: &Shared,
    commands: &Sender<Request>,
    acks: &Receiver<(Request, AckState)>,
) {
    while !stop.load(Ordering::Relaxed) {
        match listener.accept() {
            Ok((stream, _)) => {
                if let Err(e) = answer(stream, shared, commands, acks) {
                    log::info!("control: a client was dropped: {e:#}");
                }
            }
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                std::thread::sleep(Duration::from_millis(50));
            }
            Err(e) => {
                log::warn!("control: accept failed: {e}");
                std::thread::sleep(Duration::from_millis(200));
            }
        }
    }
}

/// One connection: one request, one reply.
fn answer(
    stream: UnixStream,
    shared: &Shared,
    commands: &Sender<Request>,
    acks: &Receiver<(Request, AckState)>,
) -> Result<()> {
    stream.set_nonblocking(false)?;
    stream.set_read_timeout(Some(READ_TIMEOUT))?;
    stream.set_write_timeout(Some(READ_TIMEOUT))?;
    let mut out = stream.try_clone()?;
    // SAFETY: geteuid has no preconditions.
    let me = unsafe { libc::geteuid() };
    let reply = match peer_uid(&stream) {
        Some(uid) if uid == me => {
            let mut line = String::new();
            let read = BufReader::new(&stream)
                .take(MAX_LINE as u64 + 1)
                .read_line(&mut line);
            match read {
                Err(e)
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                    ) =>
                {
                    Reply::refused(format!("no request within {} s", READ_TIMEOUT.as_secs()))
                }
                Err(e) => Reply::refused(format!("cannot read the request: {e}")),
                Ok(_) if line.len() > MAX_LINE => {
                    Reply::refused(format!("a request is at most {MAX_LINE} bytes"))
                }
                Ok(_) => match protocol::parse(&line) {
                    Err(why) => Reply::refused(why),
                    Ok(ask) => carry_out(ask, shared, commands, acks),
                },
            }
        }
        Some(uid) => Reply::refused(format!(
            "refused: this run belongs to uid {me}, not to uid {uid}"
        )),
        None => Reply::refused("refused: the client's identity cannot be read"),
    };
    writeln!(out, "{}", serde_json::to_string(&reply)?)?;
    Ok(())
}

fn carry_out(
    ask: Ask,
    shared: &Shared,
    commands: &Sender<Request>,
    acks: &Receiver<(Request, AckState)>,
) -> Reply {
    let now = || *shared.state.lock().unwrap_or_else(|p| p.into_inner());
    let cmd = match ask {
        Ask::Status => {
            return Reply {
                ok: true,
                message: "status".into(),
                state: now(),
            };
        }
        Ask::Do(c) => c,
    };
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
