//! The client side of a run's control endpoint: find it from the run directory, send
//! one request, read the reply.

use super::protocol::{self, Ask, Reply};
use super::server::{ACK_TIMEOUT, ENDPOINT_FILE, Endpoint};
use anyhow::{Context, Result, bail};
use std::io::{BufRead, BufReader, Write};
use std::os::unix::net::UnixStream;
use std::path::Path;

/// The endpoint a running run wrote into its directory.
pub fn endpoint(run_dir: &Path) -> Result<Endpoint> {
    if !crate::train::run::trainer::is_run_dir(run_dir) {
        bail!(
            "{} is not a run directory (no config.toml and metrics.jsonl): give a directory `clmarl train` made",
            run_dir.display()
        );
    }
    let file = run_dir.join(ENDPOINT_FILE);
    let text = std::fs::read_to_string(&file).map_err(|_| {
        anyhow::anyhow!(
            "{} has no control endpoint ({ENDPOINT_FILE}): the run is not running",
            run_dir.display()
        )
    })?;
    serde_json::from_str(&text).with_context(|| format!("{} is damaged", file.display()))
}

/// Whether someone listens on the run's endpoint now.
pub fn is_live(run_dir: &Path) -> bool {
    endpoint(run_dir).is_ok_and(|e| UnixStream::connect(&e.socket).is_ok())
}

/// Send `ask` to the run in `run_dir` and wait for its reply.
pub fn ask(run_dir: &Path, ask: Ask) -> Result<Reply> {
    let ep = endpoint(run_dir)?;
    let mut s = UnixStream::connect(&ep.socket).with_context(|| {
        format!(
            "nobody listens on {} (the run's process {} has ended?)",
            ep.socket.display(),
            ep.pid
        )
    })?;
    s.set_read_timeout(Some(ACK_TIMEOUT + std::time::Duration::from_secs(5)))?;
    writeln!(s, "{}", protocol::request_line(ask))?;
    let mut line = String::new();
    BufReader::new(&s).read_line(&mut line)?;
    serde_json::from_str(line.trim()).with_context(|| format!("not a reply: {line:?}"))
}
