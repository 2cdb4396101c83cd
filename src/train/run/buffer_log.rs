//! The replay buffer on disk as a log of immutable segments, so that a checkpoint
//! writes only the episodes inserted since the one before it instead of the whole
//! buffer (0.5-1 GB on 8m_vs_9m, every few minutes).
//!
//! Episodes carry their insertion index (`ReplayBuffer::inserted`). A segment,
//! `checkpoints/buffer/EPISODES_FIRST-END.bin`, holds episodes `[FIRST, END)` in the
//! buffer file format, written once (temporary name, fsync, rename) and never changed.
//! A checkpoint's `buffer.json` names the segments that hold its buffer's episodes, the
//! window `[inserted - len, inserted)` they are taken from and the buffer's shape; its
//! manifest sums `buffer.json` and every one of those segments (as `../buffer/NAME`), so
//! `checkpoint::verify` checks them all. Segments no checkpoint names any more are
//! removed once the newer checkpoint is complete. A resume reads the window back into
//! the same FIFO, in order: the same buffer, bit for bit.

use crate::train::learn::buffer::{Dims, Episode, ReplayBuffer};
use crate::train::run::durable;
use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// A checkpoint's index of its buffer.
pub const BUFFER_INDEX: &str = "buffer.json";
/// The segments' folder, beside the checkpoints.
pub const SEGMENTS_DIR: &str = "buffer";
/// How a manifest names a segment, relative to its checkpoint's directory.
pub const SEGMENT_PREFIX: &str = "../buffer/";

/// One segment: episodes `[first, end)`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Segment {
    pub first: u64,
    pub end: u64,
}

impl Segment {
    pub fn file_name(&self) -> String {
        format!("episodes_{:012}-{:012}.bin", self.first, self.end)
    }

    /// Its name in a checkpoint's manifest.
    pub fn manifest_name(&self) -> String {
        format!("{SEGMENT_PREFIX}{}", self.file_name())
    }
}

/// What a checkpoint's `buffer.json` says.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BufferIndex {
    pub dims: Dims,
    pub capacity: usize,
    /// Episodes ever inserted; the buffer holds `[window_start, inserted)`.
    pub inserted: u64,
    pub window_start: u64,
    pub segments: Vec<Segment>,
}

/// The segments this run's last checkpoint names, which the next one extends.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct BufferLog {
    segments: Vec<Segment>,
}

impl BufferLog {
    /// The log a checkpoint's index describes (its segments, checked by its manifest).
    pub fn from_index(index: &BufferIndex) -> BufferLog {
        BufferLog {
            segments: index.segments.clone(),
        }
    }

    fn end(&self) -> u64 {
        self.segments.last().map_or(0, |s| s.end)
    }
}

pub fn segments_dir(checkpoints: &Path) -> PathBuf {
    checkpoints.join(SEGMENTS_DIR)
}

/// Write the segment of `buf`'s episodes that `log` does not hold yet (none when it
/// holds them all) and return the index of the whole buffer; the caller moves `log` on
/// to it (`BufferLog::from_index`) once the checkpoint naming it is complete.
pub fn append(checkpoints: &Path, log: &BufferLog, buf: &ReplayBuffer) -> Result<BufferIndex> {
    let inserted = buf.inserted();
    let window_start = inserted - buf.len() as u64;
    let first = log.end().max(window_start);
    if log.end() > inserted {
        bail!(
            "the buffer log runs to episode {} but the buffer holds {inserted}: not this run's log",
            log.end()
        );
    }
    let mut segments: Vec<Segment> = log
        .segments
        .iter()
        .filter(|s| s.end > window_start)
        .cloned()
        .collect();
    if first < inserted {
        let seg = Segment {
            first,
            end: inserted,
        };
        let dir = segments_dir(checkpoints);
        std::fs::create_dir_all(&dir)
            .with_context(|| format!("cannot create {}", dir.display()))?;
        let skip = (first - window_start) as usize;
        let episodes: Vec<&Episode> = (skip..buf.len()).map(|i| buf.get(i)).collect();
        let path = dir.join(seg.file_name());
        durable::write_with(&path, |f| {
            crate::train::run::buffer_file::write_episodes(f, buf, &episodes)
        })?;
        segments.push(seg);
    }
    Ok(BufferIndex {
        dims: buf.dims,
        capacity: buf.capacity,
        inserted,
        window_start,
        segments,
    })
}

/// The buffer a checkpoint's index describes: its window, read from its segments in
/// order.
pub fn load(ckpt: &Path, index: &BufferIndex) -> Result<ReplayBuffer> {
    let mut buf = ReplayBuffer::new(index.dims, index.capacity);
    let mut next = index.window_start;
    for seg in &index.segments {
        let path = ckpt.join(seg.manifest_name());
        let part = crate::train::run::buffer_file::load_buffer(&path)?;
        if part.len() as u64 != seg.end - seg.first || part.dims != index.dims {
            bail!(
                "{} holds {} episodes of another shape or count than its name says",
                path.display(),
                part.len()
            );
        }
        for (k, e) in (seg.first..seg.end).zip(part.into_episodes()) {
            if k >= next {
                buf.insert(e);
                next = k + 1;
            }
        }
    }
    if next != index.inserted || buf.len() as u64 != index.inserted - index.window_start {
        bail!(
            "the buffer's segments in {} do not cover episodes {}..{}",
            ckpt.display(),
            index.window_start,
            index.inserted
        );
    }
    buf.set_inserted(index.inserted);
    Ok(buf)
}

/// Remove the segments (and temporary files) in `checkpoints/buffer` that no
/// checkpoint's manifest names; the bytes freed.
pub fn collect_garbage(checkpoints: &Path, named: &[String]) -> u64 {
    let Ok(entries) = std::fs::read_dir(segments_dir(checkpoints)) else {
        return 0;
    };
    let mut freed = 0;
    for e in entries.filter_map(|e| e.ok()) {
        let name = e.file_name().to_string_lossy().into_owned();
        let wanted = named
            .iter()
            .any(|n| n.strip_prefix(SEGMENT_PREFIX) == Some(&name));
        if !wanted && e.path().is_file() {
            let len = e.metadata().map(|m| m.len()).unwrap_or(0);
            if std::fs::remove_file(e.path()).is_ok() {
                freed += len;
            }
        }
    }
    freed
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::train::learn::buffer::tests::{dims, episode};

    fn segment_files(checkpoints: &Path) -> Vec<String> {
        let mut names: Vec<String> = std::fs::read_dir(segments_dir(checkpoints))
            .map(|d| {
                d.filter_map(|e| e.ok())
                    .map(|e| e.file_name().to_string_lossy().into_owned())
                    .collect()
            })
            .unwrap_or_default();
        names.sort();
        names
    }

    #[test]
    fn each_save_writes_only_the_new_episodes_and_reads_back_the_same_buffer() {
        let tmp = tempfile::tempdir().unwrap();
        let (ck, ckpt) = (tmp.path(), tmp.path().join("cycle_1"));
        std::fs::create_dir_all(&ckpt).unwrap();
        let mut buf = ReplayBuffer::new(dims(), 5);
        let mut log = BufferLog::default();
        let mut tag = 0;
        let mut add = |buf: &mut ReplayBuffer, n: u64| {
            for _ in 0..n {
                buf.insert(episode(1 + (tag % 3) as usize, tag as f32));
                tag += 1;
            }
        };
        add(&mut buf, 3);
        let first = append(ck, &log, &buf).unwrap();
        assert_eq!(first.segments, vec![Segment { first: 0, end: 3 }]);
        log = BufferLog::from_index(&first);
        // Four more: the buffer (capacity 5) holds 2..7; only 3..7 is written.
        add(&mut buf, 4);
        let second = append(ck, &log, &buf).unwrap();
        assert_eq!(
            second.segments,
            vec![Segment { first: 0, end: 3 }, Segment { first: 3, end: 7 }]
        );
        assert_eq!((second.window_start, second.inserted), (2, 7));
        let back = load(&ckpt, &second).unwrap();
        assert_eq!(back.episodes_ref(), buf.episodes_ref());
        assert_eq!(back.inserted(), 7);
        // Nothing new: no segment written, the same index.
        log = BufferLog::from_index(&second);
        assert_eq!(append(ck, &log, &buf).unwrap(), second);
        // Five more push every old episode out: one new segment, the old ones unnamed
        // and collected.
        add(&mut buf, 5);
        let third = append(ck, &log, &buf).unwrap();
        assert_eq!(third.segments, vec![Segment { first: 7, end: 12 }]);
        let named: Vec<String> = third.segments.iter().map(Segment::manifest_name).collect();
        assert!(collect_garbage(ck, &named) > 0);
        assert_eq!(
            segment_files(ck),
            vec!["episodes_000000000007-000000000012.bin"]
        );
        assert_eq!(
            load(&ckpt, &third).unwrap().episodes_ref(),
            buf.episodes_ref()
        );
        // A log from another run (it ends past what this buffer ever held) is refused.
        let ahead = BufferLog {
            segments: vec![Segment { first: 0, end: 99 }],
        };
        assert!(append(ck, &ahead, &buf).is_err());
        // An index whose segments miss part of the window is an error naming it.
        let holey = BufferIndex {
            window_start: 6,
            ..third.clone()
        };
        let err = format!("{:#}", load(&ckpt, &holey).unwrap_err());
        assert!(err.contains("do not cover episodes 6..12"), "{err}");
    }
}
