//! Checkpoints: networks, targets, optimizer moments, counters, RNG, schedule state and
//! the replay buffer, written to a temporary directory and renamed into place so a
//! SIGKILL never leaves a half-written checkpoint behind.

use crate::train::buffer::{Dims, Episode, ReplayBuffer};
use crate::train::learner::Learner;
use anyhow::{Context, Result, bail};
use std::io::{BufReader, BufWriter, Read, Write};
use std::path::{Path, PathBuf};
use tch::Tensor;

pub const MODEL_FILE: &str = "model.safetensors";
pub const STATE_FILE: &str = "state.json";
pub const BUFFER_FILE: &str = "buffer.bin";
const LATEST: &str = "latest";
const BUFFER_MAGIC: &[u8; 6] = b"CLMB01";

pub fn checkpoints_dir(run_dir: &Path) -> PathBuf {
    run_dir.join("checkpoints")
}

fn named_tensors(l: &Learner) -> Vec<(String, Tensor)> {
    let mut out = vec![];
    for (prefix, vs) in [
        ("agent", &l.agent_vs),
        ("mixer", &l.mixer_vs),
        ("target_agent", &l.target_agent_vs),
        ("target_mixer", &l.target_mixer_vs),
    ] {
        let mut vars: Vec<_> = vs.variables().into_iter().collect();
        vars.sort_by(|a, b| a.0.cmp(&b.0));
        out.extend(vars.into_iter().map(|(k, v)| (format!("{prefix}|{k}"), v)));
    }
    for (i, t) in l.optimizer.state_tensors().iter().enumerate() {
        out.push((format!("opt|{i}"), t.shallow_clone()));
    }
    out
}

/// Write the learner's tensors to `path`.
pub fn save_model(l: &Learner, path: &Path) -> Result<()> {
    let named = named_tensors(l);
    let refs: Vec<(&str, &Tensor)> = named.iter().map(|(k, v)| (k.as_str(), v)).collect();
    Tensor::write_safetensors(&refs, path).with_context(|| format!("writing {}", path.display()))
}

/// Load tensors written by `save_model` into `l` (same architecture).
pub fn load_model(l: &mut Learner, path: &Path, optimizer_steps: i64) -> Result<()> {
    let loaded =
        Tensor::read_safetensors(path).with_context(|| format!("reading {}", path.display()))?;
    let mut by_name: std::collections::HashMap<String, Tensor> = loaded.into_iter().collect();
    for (prefix, vs) in [
        ("agent", &mut l.agent_vs),
        ("mixer", &mut l.mixer_vs),
        ("target_agent", &mut l.target_agent_vs),
        ("target_mixer", &mut l.target_mixer_vs),
    ] {
        for (k, mut v) in vs.variables() {
            let src = by_name.remove(&format!("{prefix}|{k}")).with_context(|| {
                format!(
                    "{}: no tensor {prefix}|{k} (different network?)",
                    path.display()
                )
            })?;
            if src.size() != v.size() {
                bail!(
                    "{}: {prefix}|{k} has shape {:?}, the network needs {:?}",
                    path.display(),
                    src.size(),
                    v.size()
                );
            }
            tch::no_grad(|| v.copy_(&src));
        }
    }
    let mut opt = vec![];
    let mut i = 0;
    while let Some(t) = by_name.remove(&format!("opt|{i}")) {
        opt.push(t);
        i += 1;
    }
    l.optimizer.load_state(&opt, optimizer_steps)
}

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
    let mut w = BufWriter::new(std::fs::File::create(path)?);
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
    let mut r = BufReader::new(
        std::fs::File::open(path).with_context(|| format!("opening {}", path.display()))?,
    );
    let mut magic = [0u8; 6];
    r.read_exact(&mut magic)?;
    if &magic != BUFFER_MAGIC {
        bail!("{} is not a clmarl replay buffer", path.display());
    }
    let header: Vec<u8> = read_slice(&mut r, |b: [u8; 1]| b[0])?;
    let (dims, capacity): (Dims, usize) = serde_json::from_slice(&header)?;
    let mut buf = ReplayBuffer::new(dims, capacity);
    let mut n = [0u8; 8];
    r.read_exact(&mut n)?;
    for _ in 0..u64::from_le_bytes(n) {
        let mut len = [0u8; 8];
        r.read_exact(&mut len)?;
        buf.insert(Episode {
            len: u64::from_le_bytes(len) as usize,
            obs: read_slice(&mut r, f32::from_le_bytes)?,
            state: read_slice(&mut r, f32::from_le_bytes)?,
            avail: read_slice(&mut r, |b: [u8; 1]| b[0])?,
            actions: read_slice(&mut r, u16::from_le_bytes)?,
            reward: read_slice(&mut r, f32::from_le_bytes)?,
            terminated: read_slice(&mut r, |b: [u8; 1]| b[0])?,
        });
    }
    Ok(buf)
}

/// Write a checkpoint named `name` atomically and point `latest` at it. Older
/// checkpoints keep their model and state; only the newest keeps the buffer.
pub fn save(
    run_dir: &Path,
    name: &str,
    learner: &Learner,
    state_json: &str,
    buffer: Option<&ReplayBuffer>,
) -> Result<PathBuf> {
    let dir = checkpoints_dir(run_dir);
    std::fs::create_dir_all(&dir)?;
    let tmp = dir.join(format!(".tmp-{name}"));
    if tmp.exists() {
        std::fs::remove_dir_all(&tmp)?;
    }
    std::fs::create_dir_all(&tmp)?;
    save_model(learner, &tmp.join(MODEL_FILE))?;
    std::fs::write(tmp.join(STATE_FILE), state_json)?;
    if let Some(b) = buffer {
        save_buffer(b, &b.episodes_ref(), &tmp.join(BUFFER_FILE))?;
    }
    let fin = dir.join(name);
    if fin.exists() {
        std::fs::remove_dir_all(&fin)?;
    }
    std::fs::rename(&tmp, &fin)?;
    let previous = latest(run_dir).ok();
    let ptr_tmp = dir.join(".latest.tmp");
    std::fs::write(&ptr_tmp, name)?;
    std::fs::rename(&ptr_tmp, dir.join(LATEST))?;
    if let Some(prev) = previous
        && prev != fin
    {
        let _ = std::fs::remove_file(prev.join(BUFFER_FILE));
    }
    Ok(fin)
}

/// The newest complete checkpoint of a run.
pub fn latest(run_dir: &Path) -> Result<PathBuf> {
    let dir = checkpoints_dir(run_dir);
    let name = std::fs::read_to_string(dir.join(LATEST))
        .with_context(|| format!("{} has no checkpoint yet", run_dir.display()))?;
    Ok(dir.join(name.trim()))
}

impl ReplayBuffer {
    pub fn episodes_ref(&self) -> Vec<&Episode> {
        (0..self.len()).map(|i| self.get(i)).collect()
    }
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
