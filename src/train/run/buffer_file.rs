//! The replay buffer's file format: a magic tag, the buffer's shape, then each episode's
//! arrays, little-endian (a checkpoint's `buffer.bin` before the buffer log, and each of
//! the log's segments).

use crate::train::learn::buffer::{Dims, Episode, ReplayBuffer};
use crate::train::run::durable;
use anyhow::{Context, Result, bail};
use std::io::{BufReader, BufWriter, Read, Write};
use std::path::Path;

const BUFFER_MAGIC: &[u8; 6] = b"CLMB01";

fn write_slice<T: Copy, const N: usize>(
    w: &mut impl Write,
    v: &[T],
    to: impl Fn(T) -> [u8; N],
) -> Result<()> {
    w.write_all(&(v.len() as u64).to_le_bytes())?;
    for &x in v {
        w.write_all(&to(x))?;
    }
    Ok(())
}

fn read_slice<T, const N: usize>(r: &mut impl Read, from: impl Fn([u8; N]) -> T) -> Result<Vec<T>> {
    let mut len = [0u8; 8];
    r.read_exact(&mut len)?;
    let n = u64::from_le_bytes(len) as usize;
    let mut bytes = vec![0u8; n * N];
    r.read_exact(&mut bytes)?;
    Ok(bytes
        .chunks_exact(N)
        .map(|c| from(c.try_into().expect("chunk size")))
        .collect())
}

pub fn save_buffer(buf: &ReplayBuffer, episodes: &[&Episode], path: &Path) -> Result<()> {
    let run = || -> Result<()> {
        let mut f = durable::CountedFile::create(path)?;
        write_episodes(&mut f, buf, episodes)?;
        f.sync()?;
        Ok(())
    };
    run().with_context(|| format!("writing {}", path.display()))
}

/// `episodes` of `buf` in the buffer file format (a checkpoint's legacy `buffer.bin`,
/// or a segment of the buffer log).
pub fn write_episodes(
    out: &mut durable::CountedFile,
    buf: &ReplayBuffer,
    episodes: &[&Episode],
) -> Result<()> {
    let mut w = BufWriter::new(out);
    w.write_all(BUFFER_MAGIC)?;
    let header = serde_json::to_vec(&(buf.dims, buf.capacity))?;
    write_slice(&mut w, &header, |b| [b])?;
    w.write_all(&(episodes.len() as u64).to_le_bytes())?;
    for e in episodes {
        w.write_all(&(e.len as u64).to_le_bytes())?;
        write_slice(&mut w, &e.obs, f32::to_le_bytes)?;
        write_slice(&mut w, &e.state, f32::to_le_bytes)?;
        write_slice(&mut w, &e.avail, |b| [b])?;
        write_slice(&mut w, &e.actions, u16::to_le_bytes)?;
        write_slice(&mut w, &e.reward, f32::to_le_bytes)?;
        write_slice(&mut w, &e.terminated, |b| [b])?;
    }
    w.flush()?;
    Ok(())
}

pub fn load_buffer(path: &Path) -> Result<ReplayBuffer> {
    let read = || -> Result<ReplayBuffer> {
        let mut r = BufReader::new(std::fs::File::open(path)?);
        let mut magic = [0u8; 6];
        r.read_exact(&mut magic)?;
        if &magic != BUFFER_MAGIC {
            bail!("not a clmarl replay buffer");
        }
        let header: Vec<u8> = read_slice(&mut r, |b: [u8; 1]| b[0])?;
        let (dims, capacity): (Dims, usize) = serde_json::from_slice(&header)?;
        let mut buf = ReplayBuffer::new(dims, capacity);
        let mut n = [0u8; 8];
        r.read_exact(&mut n)?;
        for _ in 0..u64::from_le_bytes(n) {
            let mut len = [0u8; 8];
            r.read_exact(&mut len)?;
            let e = Episode {
                len: u64::from_le_bytes(len) as usize,
                obs: read_slice(&mut r, f32::from_le_bytes)?,
                state: read_slice(&mut r, f32::from_le_bytes)?,
                avail: read_slice(&mut r, |b: [u8; 1]| b[0])?,
                actions: read_slice(&mut r, u16::from_le_bytes)?,
                reward: read_slice(&mut r, f32::from_le_bytes)?,
                terminated: read_slice(&mut r, |b: [u8; 1]| b[0])?,
            };
            if !e.has_shape(&dims) {
                bail!("an episode's arrays do not match its length");
            }
            buf.insert(e);
        }
        Ok(buf)
    };
    read().with_context(|| format!("{} is damaged or not a replay buffer", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn buffer_round_trips_through_the_binary_file() {
        let d = Dims {
            n_agents: 2,
            n_actions: 3,
            obs: 2,
            state: 1,
        };
        let mut buf = ReplayBuffer::new(d, 4);
        for len in [1usize, 3] {
            let mut e = Episode::new(&d, len);
            for s in 0..=len {
                e.push_obs(
                    &[s as f32, 1.5, -2.0, 0.25],
                    &[s as f32],
                    &[1, 0, 1, 0, 1, 1],
                );
                if s < len {
                    e.push_transition(&[2, 1], 0.75, s + 1 == len);
                }
            }
            buf.insert(e);
        }
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("b.bin");
        save_buffer(&buf, &buf.episodes_ref(), &p).unwrap();
        let back = load_buffer(&p).unwrap();
        assert_eq!(back.len(), 2);
        assert_eq!(back.episodes_ref(), buf.episodes_ref());
        std::fs::write(&p, b"garbage").unwrap();
        assert!(load_buffer(&p).is_err());
    }
}
