//! Reading `.rrd` recordings back with Rerun's own decoder.
//!
//! Decoding stops at the first message that does not decode, so a file whose writer was
//! killed mid-write still yields its complete prefix (and says that it was cut).

use crate::panics::quietly_catch;
use anyhow::{Context, Result, bail};
use rerun::external::re_log_encoding::DecoderApp;
use rerun::log::{Chunk, LogMsg};
use rerun::{Component, ComponentIdentifier, StoreKind};
use std::collections::BTreeSet;
use std::path::Path;
use std::sync::Arc;

/// The decoded data chunks of one recording file.
pub struct Recording {
    /// Data chunks of the recording store (blueprint chunks are kept apart).
    pub chunks: Vec<Arc<Chunk>>,
    pub blueprint_chunks: Vec<Arc<Chunk>>,
    /// Application ids seen in the file.
    pub application_ids: BTreeSet<String>,
    /// Set when the file was not closed by its writer (killed, or still being written):
    /// no end-of-stream footer, possibly cut in the middle of a message.
    pub truncated: Option<String>,
    /// Set when a message in the file does not decode: the file is damaged there, and
    /// only the messages before it are here.
    pub corrupted: Option<String>,
    /// Every message up to the first that does not decode (for `repair`).
    messages: Vec<LogMsg>,
}

impl Recording {
    /// Decode a file. A missing file, or one that is not an `.rrd`, is an error that says
    /// so; a cut-off file decodes up to the cut.
    pub fn open(path: impl AsRef<Path>) -> Result<Recording> {
        let path = path.as_ref();
        let file = std::fs::File::open(path)
            .with_context(|| format!("cannot open recording {}", path.display()))?;
        let reader = std::io::BufReader::new(file);
        let mut rec = Recording::empty();
        let mut decoder = DecoderApp::decode_lazy(reader);
        loop {
            // Rerun's decoder panics where damage hits a length field (it asks for an
            // impossible allocation): that is damage too, not a crash of the reader.
            let next = quietly_catch(|| decoder.next());
            let msg = match next {
                Ok(None) => break,
                Ok(Some(Ok(m))) => m,
                Ok(Some(Err(e))) if rec.messages.is_empty() => {
                    bail!(
                        "{} is not a readable Rerun recording (.rrd): {e}",
                        path.display()
                    );
                }
                Ok(Some(Err(e))) => {
                    let n = rec.messages.len();
                    rec.corrupted = Some(format!("message {} does not decode: {e}", n + 1));
                    break;
                }
                Err(_) if rec.messages.is_empty() => {
                    bail!(
                        "{} is not a readable Rerun recording (.rrd): its first message is damaged",
                        path.display()
                    );
                }
                Err(_) => {
                    let n = rec.messages.len();
                    rec.corrupted = Some(format!(
                        "message {} does not decode: its length is damaged",
                        n + 1
                    ));
                    // The decoder's state is not to be trusted after it gave up.
                    return Ok(rec);
                }
            };
            if !rec.push(msg) {
                break;
            }
        }
        if rec.messages.is_empty() {
            bail!("{} is empty: not a Rerun recording", path.display());
        }
        // A writer that closed its file wrote an end-of-stream footer; a killed one did not
        // (everything it flushed is still here).
        if decoder.rrd_manifests().map_or(true, |m| m.is_empty()) {
            rec.truncated = Some("no end-of-stream footer".into());
        }
        Ok(rec)
    }

    fn empty() -> Recording {
        Recording {
            chunks: vec![],
            blueprint_chunks: vec![],
            application_ids: BTreeSet::new(),
            truncated: None,
            corrupted: None,
            messages: vec![],
        }
    }

    /// Take one decoded message in; false (and `corrupted` set) when its data does not
    /// decode, so that only the messages before it are kept.
    fn push(&mut self, msg: LogMsg) -> bool {
        let n = self.messages.len();
        match &msg {
            LogMsg::SetStoreInfo(info) => {
                self.application_ids
                    .insert(info.info.store_id.application_id().to_string());
            }
            LogMsg::ArrowMsg(store_id, arrow) => {
                let chunk = match Chunk::from_arrow_msg(arrow) {
                    Ok(c) => Arc::new(c),
                    Err(e) => {
                        self.corrupted =
                            Some(format!("message {}'s data does not decode: {e}", n + 1));
                        return false;
                    }
                };
                match store_id.kind() {
                    StoreKind::Recording => self.chunks.push(chunk),
                    StoreKind::Blueprint => self.blueprint_chunks.push(chunk),
                }
            }
            LogMsg::BlueprintActivationCommand(_) => {}
        }
        self.messages.push(msg);
        true
    }

    /// Read a served stream (`rerun+http://HOST:PORT/proxy`, as `clmarl train --serve`
    /// serves it) as a viewer that connects now would: the history the server kept, then
    /// what follows, until `done` says enough or nothing arrives for `idle`. A stream
    /// that sends nothing at all within `idle` is an error that names the URL.
    pub fn from_stream(
        url: &str,
        idle: std::time::Duration,
        mut done: impl FnMut(&Recording) -> bool,
    ) -> Result<Recording> {
        use re_log_channel::{DataSourceMessage, RecvTimeoutError, SmartMessagePayload};
        let uri: rerun::external::re_uri::ProxyUri = url.parse().with_context(|| {
            format!("{url} is not a Rerun stream URL (rerun+http://HOST:PORT/proxy)")
        })?;
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .enable_all()
            .build()
            .context("starting the stream reader's runtime")?;
        let handle = re_async::AsyncRuntimeHandle::new_native(runtime.handle().clone());
        let rx = rerun::external::re_grpc_client::read::stream(&handle, uri);
        let mut rec = Recording::empty();
        rec.truncated = Some("a live stream, read up to here".into());
        loop {
            match rx.recv_timeout(idle) {
                Ok(msg) => match msg.payload {
                    SmartMessagePayload::Msg(DataSourceMessage::LogMsg(m)) => {
                        if !rec.push(m) || done(&rec) {
                            break;
                        }
                    }
                    SmartMessagePayload::Msg(_) => {}
                    SmartMessagePayload::Flush { on_flush_done } => on_flush_done(),
                    SmartMessagePayload::Quit(err) => {
                        if let Some(e) = err {
                            if rec.messages.is_empty() {
                                bail!("cannot read the stream at {url}: {e}");
                            }
                            rec.corrupted = Some(format!("the stream ended with an error: {e}"));
                        }
                        break;
                    }
                },
                Err(RecvTimeoutError::Timeout) => {
                    if rec.messages.is_empty() {
                        bail!(
                            "nothing arrived from {url} within {idle:?}: is a run serving there (`clmarl train --serve`)?"
                        );
                    }
                    break;
                }
                Err(RecvTimeoutError::Disconnected) => break,
            }
        }
        runtime.shutdown_background();
        Ok(rec)
    }

    /// Write every message read from the file to `out` as a closed recording (with
    /// Rerun's end-of-stream footer, so `rerun rrd verify` accepts it); returns how
    /// many messages it holds. The original file is left as it is.
    pub fn write_closed_copy(&self, out: &Path) -> Result<usize> {
        use rerun::external::re_log_encoding::Encoder;
        let bytes = Encoder::encode(self.messages.iter().map(Ok))
            .with_context(|| format!("encoding {}", out.display()))?;
        crate::train::run::durable::write_atomic(out, &bytes)?;
        Ok(self.messages.len())
    }

    /// Every entity path with data, sorted.
    pub fn entity_paths(&self) -> BTreeSet<String> {
        self.chunks
            .iter()
            .map(|c| c.entity_path().to_string())
            .collect()
    }

    /// Every timeline name used by the data.
    pub fn timelines(&self) -> BTreeSet<String> {
        self.chunks
            .iter()
            .flat_map(|c| c.timelines().keys().map(|t| t.to_string()))
            .collect()
    }

    /// (time on `timeline`, values) for every row of `entity` that has `component`,
    /// sorted by time. Static rows report time `i64::MIN`.
    pub fn component_rows<C: Component>(
        &self,
        entity: &str,
        timeline: &str,
        component: ComponentIdentifier,
    ) -> Vec<(i64, Vec<C>)> {
        let Ok(tl) = rerun::TimelineName::try_new(timeline) else {
            return vec![];
        };
        let mut rows = vec![];
        for chunk in self
            .chunks
            .iter()
            .filter(|c| c.entity_path().to_string() == entity)
        {
            let times = chunk.iter_component_indices(tl, component);
            let values = chunk.iter_component::<C>(component);
            for ((t, _), v) in times.zip(values) {
                rows.push((t.as_i64(), v.to_vec()));
            }
        }
        rows.sort_by_key(|r| r.0);
        rows
    }

    /// Number of rows logged to `entity` (over all its chunks).
    pub fn row_count(&self, entity: &str) -> usize {
        self.chunks
            .iter()
            .filter(|c| c.entity_path().to_string() == entity)
            .map(|c| c.num_rows())
            .sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Damage anywhere in a file, a length field included (Rerun's decoder then asks for
    /// an impossible allocation and panics), reads as damage or as an error: never a
    /// panic. 256 scribbled bytes (as the reliability test scribbles) at 400 places
    /// across a recorded battle.
    #[test]
    fn damage_at_any_place_is_an_error_or_damage_never_a_panic() {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/recordings/3m_battle.rrd");
        let bytes = std::fs::read(path).unwrap();
        let tmp = tempfile::tempdir().unwrap();
        let (mut damaged, mut refused) = (0, 0);
        for k in 1..400 {
            let mut bad = bytes.clone();
            let from = bytes.len() * k / 400;
            let to = (from + 256).min(bad.len());
            bad[from..to].fill(0xA5);
            let file = tmp.path().join(format!("bad{k}.rrd"));
            std::fs::write(&file, &bad).unwrap();
            match std::panic::catch_unwind(|| Recording::open(&file)) {
                Ok(Ok(rec)) => {
                    damaged += usize::from(rec.corrupted.is_some() || rec.truncated.is_some())
                }
                Ok(Err(_)) => refused += 1,
                Err(_) => panic!("reading a file damaged at byte {from} panicked"),
            }
        }
        assert!(damaged + refused > 0, "no damage was seen");
    }
}
