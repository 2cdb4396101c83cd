//! Checkpoints: networks, targets, optimizer moments, counters, RNG, schedule state and
//! the replay buffer, written to a temporary directory with a manifest of checksums and
//! swapped into place, so a SIGKILL, a full disk or a scribbled file never passes for a
//! good checkpoint, and a resume always finds the newest complete one.

use crate::train::learn::buffer::ReplayBuffer;
use crate::train::learn::learner::Learner;
use crate::train::run::buffer_file::load_buffer;
use crate::train::run::buffer_log::{self, BufferIndex, BufferLog};
use crate::train::run::durable;
use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use tch::Tensor;

pub const MODEL_FILE: &str = "model.safetensors";
pub const STATE_FILE: &str = "state.json";
pub const BUFFER_FILE: &str = "buffer.bin";
pub const MANIFEST_FILE: &str = "manifest.json";
pub use crate::train::run::buffer_log::BUFFER_INDEX;
const LATEST: &str = "latest";
const TMP_PREFIX: &str = ".tmp-";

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

/// The tensors of a model file, every one of them finite: a NaN or an infinity (a
/// checkpoint written from diverged weights) is an error that names the tensor.
fn read_finite(path: &Path) -> Result<Vec<(String, Tensor)>> {
    let loaded =
        Tensor::read_safetensors(path).with_context(|| format!("reading {}", path.display()))?;
    for (name, t) in &loaded {
        let bad = t
            .isfinite()
            .logical_not()
            .sum(tch::Kind::Int64)
            .int64_value(&[]);
        if bad > 0 {
            bail!(
                "{} is damaged: tensor {name} holds {bad} non-finite values (NaN or inf)",
                path.display()
            );
        }
    }
    Ok(loaded)
}

/// Whether a checkpoint can be continued from: its files match its manifest and its
/// weights are finite.
pub fn usable(dir: &Path) -> Result<()> {
    verify(dir)?;
    read_finite(&dir.join(MODEL_FILE)).map(drop)
}

/// Load tensors written by `save_model` into `l` (same architecture).
pub fn load_model(l: &mut Learner, path: &Path, optimizer_steps: i64) -> Result<()> {
    let loaded = read_finite(path)?;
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

/// Whether a checkpoint keeps a replay buffer (an index into the buffer log, or a
/// whole `buffer.bin` as checkpoints before the log wrote).
pub fn has_buffer(ckpt: &Path) -> bool {
    ckpt.join(BUFFER_INDEX).exists() || ckpt.join(BUFFER_FILE).exists()
}

/// A checkpoint's replay buffer and the log a run continuing from it extends (empty for
/// a whole `buffer.bin`, whose episodes go into the log's first segment); None without
/// a buffer.
pub fn load_checkpoint_buffer(ckpt: &Path) -> Result<Option<(ReplayBuffer, BufferLog)>> {
    let index_path = ckpt.join(BUFFER_INDEX);
    if index_path.exists() {
        let index: BufferIndex = serde_json::from_str(
            &std::fs::read_to_string(&index_path)
                .with_context(|| format!("cannot read {}", index_path.display()))?,
        )
        .with_context(|| format!("{} is damaged", index_path.display()))?;
        let buf = buffer_log::load(ckpt, &index)?;
        return Ok(Some((buf, BufferLog::from_index(&index))));
    }
    let whole = ckpt.join(BUFFER_FILE);
    if whole.exists() {
        let mut buf = load_buffer(&whole)?;
        buf.set_inserted(buf.len() as u64);
        return Ok(Some((buf, BufferLog::default())));
    }
    Ok(None)
}

/// Whether a manifest entry belongs to a checkpoint's replay buffer.
fn is_buffer_entry(name: &str) -> bool {
    name == BUFFER_FILE || name == BUFFER_INDEX || name.starts_with(buffer_log::SEGMENT_PREFIX)
}

/// The buffer segments every checkpoint's manifest (named or `.tmp-*`) lists.
fn named_segments(checkpoints: &Path) -> Vec<String> {
    let Ok(entries) = std::fs::read_dir(checkpoints) else {
        return vec![];
    };
    entries
        .filter_map(|e| e.ok())
        .filter(|e| e.path().join(MANIFEST_FILE).exists())
        .filter_map(|e| read_manifest(&e.path()).ok())
        .flat_map(|m| m.files.into_keys())
        .filter(|k| k.starts_with(buffer_log::SEGMENT_PREFIX))
        .collect()
}

/// Every file of a checkpoint with its size and CRC-32, written last: a checkpoint
/// directory is complete exactly when its manifest is there and matches.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    pub files: BTreeMap<String, FileSum>,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FileSum {
    pub bytes: u64,
    pub crc32: u32,
}

fn file_sum(path: &Path) -> Result<FileSum> {
    let mut f =
        std::fs::File::open(path).with_context(|| format!("cannot read {}", path.display()))?;
    let mut h = crc32fast::Hasher::new();
    let mut chunk = vec![0u8; 1 << 16];
    let mut bytes = 0u64;
    loop {
        let n = f
            .read(&mut chunk)
            .with_context(|| format!("cannot read {}", path.display()))?;
        if n == 0 {
            break;
        }
        h.update(&chunk[..n]);
        bytes += n as u64;
    }
    Ok(FileSum {
        bytes,
        crc32: h.finalize(),
    })
}

fn write_manifest(dir: &Path, names: &[&str]) -> Result<()> {
    let mut m = Manifest::default();
    for n in names {
        m.files.insert(n.to_string(), file_sum(&dir.join(n))?);
    }
    durable::write_atomic(
        &dir.join(MANIFEST_FILE),
        serde_json::to_string_pretty(&m)?.as_bytes(),
    )
}

/// Check every file of a checkpoint against its manifest. A checkpoint without one is
/// refused: its files cannot be told from damaged ones (every checkpoint this program
/// writes has one, written before the directory takes its name, so only outside damage
/// or a hand-made directory lacks it).
pub fn verify(dir: &Path) -> Result<()> {
    let mpath = dir.join(MANIFEST_FILE);
    if !mpath.exists() {
        bail!(
            "checkpoint {} has no {MANIFEST_FILE}, so its files cannot be checked against damage: it is not used (a resume falls back to the newest checked checkpoint; to evaluate it anyway, restore its manifest)",
            dir.display()
        );
    }
    let m = read_manifest(dir)?;
    for (name, want) in &m.files {
        let p = dir.join(name);
        let got = file_sum(&p)?;
        if got.bytes != want.bytes {
            bail!(
                "checkpoint file {} is truncated or overwritten: {} bytes, the checkpoint wrote {}",
                p.display(),
                got.bytes,
                want.bytes
            );
        }
        if got.crc32 != want.crc32 {
            bail!(
                "checkpoint file {} is damaged: its CRC-32 is {:08x}, the checkpoint wrote {:08x}",
                p.display(),
                got.crc32,
                want.crc32
            );
        }
    }
    Ok(())
}

fn read_manifest(dir: &Path) -> Result<Manifest> {
    let mpath = dir.join(MANIFEST_FILE);
    let text = std::fs::read_to_string(&mpath)
        .with_context(|| format!("cannot read {}", mpath.display()))?;
    serde_json::from_str(&text).with_context(|| format!("{} is damaged", mpath.display()))
}

/// Copy a checkpoint's policy (model and state, without the replay buffer) to `to`,
/// verified first, with a manifest that lists what was copied (its checksums
/// unchanged), so that `eval` and `report --levels` can read the copy. `to` must not
/// exist yet.
pub fn copy_policy(from: &Path, to: &Path) -> Result<()> {
    verify(from)?;
    std::fs::create_dir_all(to).with_context(|| format!("cannot create {}", to.display()))?;
    for name in [MODEL_FILE, STATE_FILE] {
        let (src, dst) = (from.join(name), to.join(name));
        std::fs::copy(&src, &dst)
            .with_context(|| format!("cannot copy {} to {}", src.display(), dst.display()))?;
    }
    let mut m = read_manifest(from)?;
    m.files.retain(|name, _| !is_buffer_entry(name));
    durable::write_atomic(
        &to.join(MANIFEST_FILE),
        serde_json::to_string_pretty(&m)?.as_bytes(),
    )?;
    verify(to)
}

/// Write a checkpoint named `name` atomically and point `latest` at it. Older
/// checkpoints keep their model and state; only the newest keeps the buffer, which it
/// writes as the episodes `log` lacks (`buffer_log`), moving `log` on once it is saved.
///
/// Every file is fsynced and summed into the manifest, then the directory takes its
/// name by an atomic exchange (a checkpoint of the same name is replaced without a
/// moment where neither exists), and `latest` moves last. Any failure removes what this
/// call wrote and leaves the previous checkpoints as they were.
pub fn save(
    run_dir: &Path,
    name: &str,
    learner: &Learner,
    state_json: &str,
    buffer: Option<(&ReplayBuffer, &mut BufferLog)>,
) -> Result<PathBuf> {
    let dir = checkpoints_dir(run_dir);
    std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let tmp = dir.join(format!("{TMP_PREFIX}{name}"));
    if tmp.exists() {
        std::fs::remove_dir_all(&tmp)?;
    }
    let write = || -> Result<Option<BufferIndex>> {
        std::fs::create_dir_all(&tmp)?;
        let model = tmp.join(MODEL_FILE);
        save_model(learner, &model)?;
        durable::charge_written(&model)?;
        std::fs::File::open(&model)?.sync_all()?;
        let state = tmp.join(STATE_FILE);
        let mut f = durable::CountedFile::create(&state)?;
        f.write_all(state_json.as_bytes())
            .and_then(|()| f.sync())
            .with_context(|| format!("writing {}", state.display()))?;
        let mut files = vec![MODEL_FILE.to_string(), STATE_FILE.to_string()];
        let mut index = None;
        if let Some((b, log)) = &buffer {
            let ix = buffer_log::append(&dir, log, b)?;
            durable::write_atomic(&tmp.join(BUFFER_INDEX), &serde_json::to_vec_pretty(&ix)?)?;
            files.push(BUFFER_INDEX.to_string());
            files.extend(ix.segments.iter().map(|s| s.manifest_name()));
            index = Some(ix);
        }
        let names: Vec<&str> = files.iter().map(String::as_str).collect();
        write_manifest(&tmp, &names)?;
        durable::sync_dir(&tmp)?;
        Ok(index)
    };
    let index = match write() {
        Ok(index) => index,
        Err(e) => {
            let _ = std::fs::remove_dir_all(&tmp);
            return Err(e.context(format!("saving checkpoint {name}")));
        }
    };
    durable::fault_point("checkpoint-written");
    let fin = dir.join(name);
    if fin.exists() {
        durable::exchange(&tmp, &fin)?;
        durable::fault_point("checkpoint-exchanged");
        std::fs::remove_dir_all(&tmp)?;
    } else {
        std::fs::rename(&tmp, &fin)?;
    }
    durable::sync_dir(&dir)?;
    let previous = latest(run_dir).ok();
    durable::write_atomic(&dir.join(LATEST), name.as_bytes())?;
    durable::fault_point("checkpoint-latest");
    if let (Some((_, log)), Some(index)) = (buffer, &index) {
        *log = BufferLog::from_index(index);
    }
    if let Some(prev) = previous
        && prev != fin
        && has_buffer(&prev)
        && let Err(e) = drop_buffer(&prev)
    {
        // The new checkpoint is complete; an old buffer left behind only costs disk.
        log::warn!(
            "could not remove the replay buffer of {}: {e:#}",
            prev.display()
        );
    }
    // Segments that a killed save wrote, or that no checkpoint names any more.
    buffer_log::collect_garbage(&dir, &named_segments(&dir));
    Ok(fin)
}

/// Remove a checkpoint's replay buffer (an older checkpoint's, or a finished run's: it
/// is never read again), its manifest first so that the checkpoint stays complete at
/// every moment, then the buffer segments no checkpoint names any more; the bytes freed.
pub fn drop_buffer(ckpt: &Path) -> Result<u64> {
    if !has_buffer(ckpt) {
        return Ok(0);
    }
    if ckpt.join(MANIFEST_FILE).exists() {
        let mut m = read_manifest(ckpt)?;
        m.files.retain(|name, _| !is_buffer_entry(name));
        durable::write_atomic(
            &ckpt.join(MANIFEST_FILE),
            serde_json::to_string_pretty(&m)?.as_bytes(),
        )?;
    }
    let mut freed = 0;
    for name in [BUFFER_FILE, BUFFER_INDEX] {
        let path = ckpt.join(name);
        if let Ok(meta) = std::fs::metadata(&path) {
            std::fs::remove_file(&path)
                .with_context(|| format!("cannot remove {}", path.display()))?;
            freed += meta.len();
        }
    }
    if let Some(checkpoints) = ckpt.parent() {
        freed += buffer_log::collect_garbage(checkpoints, &named_segments(checkpoints));
    }
    Ok(freed)
}

/// A checkpoint directory, or a run directory's latest checkpoint, verified against its
/// checksums (a damaged file is an error that names it): `(run directory, checkpoint)`.
pub fn resolve(path: &Path) -> Result<(PathBuf, PathBuf)> {
    if !path.exists() {
        bail!(
            "{} does not exist: give a run directory or one of its checkpoints (RUN/checkpoints/cycle_N)",
            path.display()
        );
    }
    // Absolute, so that `cycle_N` named from inside RUN/checkpoints finds its run.
    let path = &path.canonicalize().unwrap_or_else(|_| path.to_path_buf());
    if path.join(MODEL_FILE).exists() {
        let run = path
            .parent()
            .and_then(Path::parent)
            .context("a checkpoint directory lives in RUN/checkpoints/")?;
        verify(path)?;
        return Ok((run.to_path_buf(), path.to_path_buf()));
    }
    let ckpt = latest(path)?;
    verify(&ckpt)?;
    Ok((path.to_path_buf(), ckpt))
}

/// The checkpoint `latest` points at (not verified: for messages and eval of a named
/// checkpoint; resume goes through `resume_point`).
pub fn latest(run_dir: &Path) -> Result<PathBuf> {
    let dir = checkpoints_dir(run_dir);
    let name = std::fs::read_to_string(dir.join(LATEST))
        .with_context(|| format!("{} has no checkpoint yet", run_dir.display()))?;
    Ok(dir.join(name.trim()))
}

/// Whether a run directory holds any checkpoint at all, complete or not.
pub fn has_any(run_dir: &Path) -> bool {
    std::fs::read_dir(checkpoints_dir(run_dir))
        .map(|mut d| d.any(|e| e.is_ok()))
        .unwrap_or(false)
}

/// The checkpoint to continue from, and what was done to find it when `latest` was not
/// usable (for the user).
#[derive(Debug, Clone, PartialEq)]
pub struct ResumePoint {
    pub dir: PathBuf,
    pub note: Option<String>,
}

/// The newest complete checkpoint of a run. `latest` is trusted when it verifies;
/// otherwise (a crash mid-save, a damaged file) every complete checkpoint, and a complete
/// `.tmp-*` one that never got its name, is a candidate, the one with the most env
/// steps wins (with its buffer before one without), a `.tmp-*` winner is moved into
/// place, and `latest` is pointed at it.
pub fn resume_point(run_dir: &Path) -> Result<ResumePoint> {
    let dir = checkpoints_dir(run_dir);
    let pointed = latest(run_dir);
    let why = match &pointed {
        Ok(p) => match usable(p) {
            Ok(()) => {
                return Ok(ResumePoint {
                    dir: p.clone(),
                    note: None,
                });
            }
            Err(e) => format!("{e:#}"),
        },
        Err(_) if !has_any(run_dir) => {
            bail!("{} has no checkpoint yet", run_dir.display())
        }
        Err(e) => format!("{e:#}"),
    };
    let mut found: Vec<(bool, u64, bool, PathBuf)> = vec![];
    let mut rejected = vec![];
    let mut entries: Vec<PathBuf> = std::fs::read_dir(&dir)
        .with_context(|| format!("cannot read {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .collect();
    entries.sort();
    for path in entries {
        // `latest`'s own checkpoint was refused above, with its reason.
        if pointed.as_ref().is_ok_and(|p| *p == path) {
            continue;
        }
        let name = path
            .file_name()
            .unwrap_or_default()
            .to_string_lossy()
            .to_string();
        let is_tmp = name.starts_with(TMP_PREFIX);
        if !path.is_dir() || !(name.starts_with("cycle_") || is_tmp) {
            continue;
        }
        // A .tmp-* directory is complete only with its manifest (it is written last).
        if is_tmp && !path.join(MANIFEST_FILE).exists() {
            continue;
        }
        match usable(&path).and_then(|()| read_state_steps(&path)) {
            Ok(t_env) => found.push((has_buffer(&path), t_env, is_tmp, path)),
            Err(e) => rejected.push(format!("{e:#}")),
        }
    }
    found.sort_by_key(|(buffer, t_env, tmp, _)| (*buffer, *t_env, *tmp));
    let Some((buffer, t_env, is_tmp, mut best)) = found.pop() else {
        bail!(
            "{} has no complete checkpoint: {why}{}",
            run_dir.display(),
            rejected
                .iter()
                .map(|r| format!("; {r}"))
                .collect::<String>()
        );
    };
    let mut did = vec![format!("the latest checkpoint is not usable ({why})")];
    if is_tmp {
        let name = best
            .file_name()
            .unwrap_or_default()
            .to_string_lossy()
            .trim_start_matches(TMP_PREFIX)
            .to_string();
        let fin = dir.join(&name);
        if fin.exists() {
            durable::exchange(&best, &fin)?;
            std::fs::remove_dir_all(&best)?;
        } else {
            std::fs::rename(&best, &fin)?;
        }
        did.push(format!(
            "adopted the complete checkpoint that a crash left unnamed as {name}"
        ));
        best = fin;
    }
    let name = best
        .file_name()
        .unwrap_or_default()
        .to_string_lossy()
        .to_string();
    durable::write_atomic(&dir.join(LATEST), name.as_bytes())?;
    did.push(format!(
        "resuming from {name} (env step {t_env}){}",
        if buffer {
            ""
        } else {
            "; it has no replay buffer, so training goes on with an empty one and is not identical to an uninterrupted run"
        }
    ));
    Ok(ResumePoint {
        dir: best,
        note: Some(did.join("; ")),
    })
}

/// The env steps a checkpoint was taken at (its `state.json`).
pub fn read_state_steps(ckpt: &Path) -> Result<u64> {
    let p = ckpt.join(STATE_FILE);
    let v: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(&p).with_context(|| format!("cannot read {}", p.display()))?,
    )
    .with_context(|| format!("{} is damaged", p.display()))?;
    v["t_env"]
        .as_u64()
        .with_context(|| format!("{} has no t_env", p.display()))
}
