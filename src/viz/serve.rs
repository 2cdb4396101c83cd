//! `--serve`: the run's Rerun stream from Rerun's own gRPC server, so that a viewer
//! started later (here, or through an SSH tunnel from a laptop) connects and gets the
//! history it missed; `--serve-web` adds Rerun's web viewer, served over HTTP.
//!
//! The server keeps the stream in memory up to a bound (`--serve-memory`); past it the
//! earliest data goes first, while static data (the map, the blueprint) is kept.

use anyhow::{Context, Result};
use rerun::RecordingStream;
use std::net::{IpAddr, Ipv4Addr, SocketAddr};

/// Where a run serves when `--serve` names no address: loopback, Rerun's usual port. The
/// stream carries no credentials, so it is reachable from elsewhere only when asked for
/// (`--serve 0.0.0.0:9876`) or through a tunnel.
pub const DEFAULT_ADDR: SocketAddr = SocketAddr::new(IpAddr::V4(Ipv4Addr::LOCALHOST), 9876);

/// The server's history bound when none is given: Rerun's own default. A 1M-step run's
/// whole stream is a few MB (its `.rrd` file), so this keeps every cycle of any run.
pub const DEFAULT_MEMORY: &str = "1GiB";

/// The web viewer's port when `--serve-web` names none.
pub const DEFAULT_WEB_PORT: u16 = 9090;

/// What a served run offers, for the terminal and the run directory's `serve.json`.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct ServedUrls {
    /// `rerun URL` connects a viewer to it.
    pub grpc: String,
    /// The web viewer's page, already pointed at the stream (with `--serve-web`).
    pub web: Option<String>,
}

/// The file in a served run's directory that says where it serves (removed when the run
/// ends): how `clmarl dashboard` and a user find the stream of a sweep's run.
pub const SERVE_FILE: &str = "serve.json";

/// Where the run in `run_dir` serves its stream, if it does.
pub fn served_urls(run_dir: &std::path::Path) -> Option<ServedUrls> {
    let text = std::fs::read_to_string(run_dir.join(SERVE_FILE)).ok()?;
    serde_json::from_str(&text).ok()
}

/// A served stream and, with `--serve-web`, the web viewer's HTTP server. Dropping it
/// shuts both down (Rerun's sink closes its server with the last stream handle).
pub struct Served {
    pub stream: RecordingStream,
    pub urls: ServedUrls,
    _web: Option<re_web_viewer_server::WebViewerServer>,
}

/// The URL a viewer connects to for a server bound at `addr` (an unspecified address
/// such as 0.0.0.0 is reached as this machine's name).
pub fn proxy_url(addr: SocketAddr) -> String {
    let host = if addr.ip().is_unspecified() {
        hostname().unwrap_or_else(|| "localhost".into())
    } else {
        match addr.ip() {
            IpAddr::V6(ip) => format!("[{ip}]"),
            IpAddr::V4(ip) => ip.to_string(),
        }
    };
    format!("rerun+http://{host}:{}/proxy", addr.port())
}

fn hostname() -> Option<String> {
    std::fs::read_to_string("/proc/sys/kernel/hostname")
        .ok()
        .map(|s| s.trim().to_string())
        .filter(|s| !s.is_empty())
}

/// Bind `addr` for a moment: Rerun's server binds on a thread of its own and only logs a
/// failure there, so a taken port would otherwise serve nothing without a word.
fn check_free(addr: SocketAddr, flag: &str) -> Result<()> {
    std::net::TcpListener::bind(addr)
        .map(drop)
        .with_context(|| format!("cannot serve on {addr}; choose a free port with {flag}"))
}

/// Serve a new stream at `addr`, keeping at most `memory` of history; with `web_port`,
/// Rerun's web viewer too, bound on the same interface.
pub fn serve(
    addr: SocketAddr,
    memory: rerun::MemoryLimit,
    web_port: Option<u16>,
) -> Result<Served> {
    check_free(addr, "--serve HOST:PORT")?;
    if let Some(port) = web_port {
        check_free(SocketAddr::new(addr.ip(), port), "--serve-web PORT")?;
    }
    let options = rerun::ServerOptions {
        memory_limit: memory,
        ..Default::default()
    };
    let stream = rerun::RecordingStreamBuilder::new(crate::viz::sink::APP_ID)
        .serve_grpc_opts(addr.ip().to_string(), addr.port(), options)
        .with_context(|| format!("cannot serve the Rerun stream on {addr}"))?;
    let grpc = proxy_url(addr);
    let (web, web_url) = match web_port {
        None => (None, None),
        Some(port) => {
            let server = rerun::web_viewer::WebViewerConfig {
                bind_ip: addr.ip().to_string(),
                web_port: port.into(),
                connect_to: vec![grpc.clone()],
                open_browser: false,
                ..Default::default()
            }
            .host_web_viewer()
            .with_context(|| format!("cannot serve the web viewer on port {port}"))?;
            let url = web_page_url(&server.server_url(), &grpc);
            (Some(server), Some(url))
        }
    };
    Ok(Served {
        stream,
        urls: ServedUrls { grpc, web: web_url },
        _web: web,
    })
}

/// The web viewer's page with the stream to open (`?url=`, percent-encoded as Rerun's
/// own `host_web_viewer` writes it).
fn web_page_url(server: &str, grpc: &str) -> String {
    let encoded = percent_encoding::utf8_percent_encode(grpc, percent_encoding::NON_ALPHANUMERIC);
    format!("{server}?url={encoded}")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn urls_name_the_address_a_viewer_can_reach() {
        let local: SocketAddr = "127.0.0.1:9876".parse().unwrap();
        assert_eq!(proxy_url(local), "rerun+http://127.0.0.1:9876/proxy");
        let v6: SocketAddr = "[::1]:9000".parse().unwrap();
        assert_eq!(proxy_url(v6), "rerun+http://[::1]:9000/proxy");
        let any: SocketAddr = "0.0.0.0:9876".parse().unwrap();
        assert!(!proxy_url(any).contains("0.0.0.0"), "{}", proxy_url(any));
        assert_eq!(
            web_page_url("http://127.0.0.1:9090", "rerun+http://127.0.0.1:9876/proxy"),
            "http://127.0.0.1:9090?url=rerun%2Bhttp%3A%2F%2F127%2E0%2E0%2E1%3A9876%2Fproxy"
        );
    }

    #[test]
    fn a_taken_port_is_an_error_that_says_what_to_do() {
        let taken = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        let addr = taken.local_addr().unwrap();
        let err = serve(addr, rerun::MemoryLimit::from_bytes(1 << 20), None)
            .err()
            .expect("a taken port cannot be served");
        let msg = format!("{err:#}");
        assert!(msg.contains("--serve HOST:PORT"), "{msg}");
        assert!(msg.contains(&addr.to_string()), "{msg}");
    }
}
