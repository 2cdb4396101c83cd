//! Durable file writes: a run's files are either their old or their new contents after
//! any crash, every write error names the file, and a failed write leaves no temporary
//! file behind (a full disk is not kept full by our own leftovers).
//!
//! Two test-only fault hooks, read from the environment, let the tests break a run the
//! way a flaky machine does, without timing races:
//! - `CLMARL_FAULT_KILL_AT=POINT[:N]` sends SIGKILL to this process the N-th time (1 by
//!   default) it passes the named [`fault_point`];
//! - `CLMARL_FAULT_DISK_BYTES=B` lets the files written here take B bytes in all, then
//!   fails like a full disk (`ENOSPC`) after writing the part that fitted.

use anyhow::{Context, Result};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicU64, Ordering};

const KILL_VAR: &str = "CLMARL_FAULT_KILL_AT";
const DISK_VAR: &str = "CLMARL_FAULT_DISK_BYTES";

/// A place in the run's I/O where the kill hook may fire.
pub fn fault_point(name: &str) {
    static PASSES: Mutex<Vec<(String, u64)>> = Mutex::new(Vec::new());
    let Ok(spec) = std::env::var(KILL_VAR) else {
        return;
    };
    let (point, nth) = match spec.split_once(':') {
        Some((p, n)) => (p.to_string(), n.parse().unwrap_or(1)),
        None => (spec, 1),
    };
    if point != name {
        return;
    }
    let mut passes = PASSES.lock().unwrap_or_else(|e| e.into_inner());
    let count = match passes.iter_mut().find(|(p, _)| p == name) {
        Some((_, c)) => {
            *c += 1;
            *c
        }
        None => {
            passes.push((name.to_string(), 1));
            1
        }
    };
    if count == nth {
        // SAFETY: kill(2) on our own pid with a constant signal has no memory effects.
        unsafe {
            libc::kill(libc::getpid(), libc::SIGKILL);
        }
    }
}

/// A run directory's lock file: one clmarl process at a time trains in a directory.
pub const LOCK_FILE: &str = ".lock";

/// An exclusive `flock` on `RUN_DIR/.lock`, held while a run trains. The kernel drops
/// it when the process ends, even by SIGKILL, so a crash never leaves a stale lock.
#[derive(Debug)]
pub struct RunLock {
    _file: std::fs::File,
}

/// Take the lock of `run_dir` (which must exist), or say who holds it.
pub fn lock_run(run_dir: &Path) -> Result<RunLock> {
    use std::io::Read;
    use std::os::unix::io::AsRawFd;
    let path = run_dir.join(LOCK_FILE);
    let mut file = std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(false)
        .open(&path)
        .with_context(|| format!("cannot open {}", path.display()))?;
    // SAFETY: flock on a descriptor this function owns.
    let rc = unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) };
    if rc != 0 {
        let mut holder = String::new();
        let _ = file.read_to_string(&mut holder);
        anyhow::bail!(
            "{} is in use by another clmarl process (pid {}): one run directory trains in one process at a time; wait for it, or stop it first",
            run_dir.display(),
            holder.trim()
        );
    }
    file.set_len(0)
        .and_then(|()| write!(file, "{}", std::process::id()))
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(RunLock { _file: file })
}

/// The pid of the process that trains in `run_dir` now, if one does (its lock is held).
pub fn lock_holder(run_dir: &Path) -> Option<String> {
    use std::io::Read;
    use std::os::unix::io::AsRawFd;
    let mut file = std::fs::File::open(run_dir.join(LOCK_FILE)).ok()?;
    // SAFETY: flock on a descriptor this function owns; closing it releases the lock.
    let rc = unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) };
    if rc == 0 {
        return None;
    }
    let mut holder = String::new();
    let _ = file.read_to_string(&mut holder);
    Some(holder.trim().to_string())
}

/// Whether `name` is a temporary file of [`write_with`] (`.NAME.tmp-PID`).
pub fn is_temp_name(name: &str) -> bool {
    name.starts_with('.') && name.contains(".tmp-")
}

/// Bytes the disk-full hook still lets through (u64::MAX without the hook).
fn disk_budget() -> &'static AtomicU64 {
    static BUDGET: std::sync::OnceLock<AtomicU64> = std::sync::OnceLock::new();
    BUDGET.get_or_init(|| {
        let b = std::env::var(DISK_VAR)
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(u64::MAX);
        AtomicU64::new(b)
    })
}

fn disk_full() -> std::io::Error {
    std::io::Error::from_raw_os_error(libc::ENOSPC)
}

/// Take `n` bytes from the hook's budget: how many of them fit.
fn charge(n: usize) -> usize {
    let budget = disk_budget();
    let mut left = budget.load(Ordering::SeqCst);
    loop {
        let take = left.min(n as u64);
        match budget.compare_exchange(left, left - take, Ordering::SeqCst, Ordering::SeqCst) {
            Ok(_) => return take as usize,
            Err(now) => left = now,
        }
    }
}

/// A file being written: writes go through the disk-full hook.
pub struct CountedFile {
    file: std::fs::File,
}

impl Write for CountedFile {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let fits = charge(buf.len());
        if fits == 0 && !buf.is_empty() {
            return Err(disk_full());
        }
        self.file.write(&buf[..fits])
    }

    fn flush(&mut self) -> std::io::Result<()> {
        self.file.flush()
    }
}

impl CountedFile {
    pub fn create(path: &Path) -> Result<CountedFile> {
        let file = std::fs::File::create(path)
            .with_context(|| format!("cannot create {}", path.display()))?;
        Ok(CountedFile { file })
    }

    /// Flush to the disk (fsync) and close.
    pub fn sync(self) -> std::io::Result<()> {
        self.file.sync_all()
    }
}

/// Charge a file that another library wrote (libtorch's safetensors writer) to the
/// disk-full hook: past the budget it is cut where the disk would have filled.
pub fn charge_written(path: &Path) -> Result<()> {
    let len = std::fs::metadata(path)
        .with_context(|| format!("cannot read {}", path.display()))?
        .len() as usize;
    let fits = charge(len);
    if fits < len {
        let f = std::fs::OpenOptions::new().write(true).open(path)?;
        f.set_len(fits as u64)?;
        return Err(disk_full()).with_context(|| format!("writing {}", path.display()));
    }
    Ok(())
}

/// fsync a directory, so that renames in it survive a power cut.
pub fn sync_dir(dir: &Path) -> Result<()> {
    let d = std::fs::File::open(dir).with_context(|| format!("cannot open {}", dir.display()))?;
    d.sync_all()
        .with_context(|| format!("cannot sync {}", dir.display()))
}

/// The temporary name `path` is written under before it is renamed into place.
pub fn temp_path(path: &Path) -> PathBuf {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    path.with_file_name(format!(".{name}.tmp-{}", std::process::id()))
}

/// Write `path` through `fill` all at once: a temporary file, fsync, rename, fsync of
/// the directory. On any error the temporary file is removed and the old `path` stays.
pub fn write_with(path: &Path, fill: impl FnOnce(&mut CountedFile) -> Result<()>) -> Result<()> {
    let tmp = temp_path(path);
    let attempt = || -> Result<()> {
        let mut f = CountedFile::create(&tmp)?;
        fill(&mut f)?;
        f.flush()?;
        f.sync()?;
        fault_point("before-rename");
        std::fs::rename(&tmp, path)?;
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            sync_dir(dir)?;
        }
        Ok(())
    };
    attempt().map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        e.context(format!("writing {}", path.display()))
    })
}

/// Remove the temporary files (`.NAME.tmp-PID`) that a killed process left in `dir`.
pub fn remove_stray_temps(dir: &Path) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for e in entries.filter_map(|e| e.ok()) {
        let name = e.file_name().to_string_lossy().into_owned();
        if is_temp_name(&name) && e.path().is_file() {
            let _ = std::fs::remove_file(e.path());
        }
    }
}

/// `write_with` for bytes in memory.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    write_with(path, |f| Ok(f.write_all(bytes)?))
}

/// Append one line to `path` and fsync it (events, metrics): a crash loses at most the
/// line being written, and the readers skip a torn line. A file that ends in a torn
/// line (a kill, a cut file) gets its newline first, so the new line stands on its own
/// instead of being glued onto the torn one.
pub fn append_line(path: &Path, line: &str) -> Result<()> {
    let run = || -> Result<()> {
        let file = std::fs::OpenOptions::new()
            .create(true)
            .read(true)
            .append(true)
            .open(path)?;
        let len = file.metadata()?.len();
        let mut bytes = Vec::with_capacity(line.len() + 2);
        if len > 0 && !ends_with_newline(&file, len)? {
            bytes.push(b'\n');
        }
        let mut f = CountedFile { file };
        bytes.extend_from_slice(line.as_bytes());
        bytes.push(b'\n');
        if let Err(e) = f.write_all(&bytes) {
            // Take a partial line back, so the file ends on a whole record.
            let _ = f.file.set_len(len);
            return Err(e.into());
        }
        f.file.sync_data()?;
        Ok(())
    };
    run().with_context(|| format!("writing {}", path.display()))
}

/// Whether the last of a file's `len` bytes is a newline.
fn ends_with_newline(file: &std::fs::File, len: u64) -> std::io::Result<bool> {
    use std::os::unix::fs::FileExt;
    let mut last = [0u8; 1];
    file.read_exact_at(&mut last, len - 1)?;
    Ok(last[0] == b'\n')
}

/// Exchange two paths atomically (Linux `renameat2(RENAME_EXCHANGE)`): both exist
/// before and after, so a crash never leaves neither. Falls back to a plain rename of
/// `new` over `old` where the call is missing (the target then must be a file).
pub fn exchange(new: &Path, old: &Path) -> Result<()> {
    #[cfg(target_os = "linux")]
    {
        use std::os::unix::ffi::OsStrExt;
        let a = std::ffi::CString::new(new.as_os_str().as_bytes())?;
        let b = std::ffi::CString::new(old.as_os_str().as_bytes())?;
        // SAFETY: both are valid NUL-terminated paths that outlive the call.
        let rc = unsafe {
            libc::renameat2(
                libc::AT_FDCWD,
                a.as_ptr(),
                libc::AT_FDCWD,
                b.as_ptr(),
                libc::RENAME_EXCHANGE,
            )
        };
        if rc == 0 {
            return Ok(());
        }
        let err = std::io::Error::last_os_error();
        if err.raw_os_error() != Some(libc::EINVAL) && err.raw_os_error() != Some(libc::ENOSYS) {
            return Err(err)
                .with_context(|| format!("cannot swap {} and {}", new.display(), old.display()));
        }
    }
    std::fs::rename(new, old)
        .with_context(|| format!("cannot move {} to {}", new.display(), old.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn atomic_write_replaces_and_exchange_swaps_directories() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.txt");
        write_atomic(&p, b"one").unwrap();
        write_atomic(&p, b"two").unwrap();
        assert_eq!(std::fs::read_to_string(&p).unwrap(), "two");
        let names: Vec<_> = std::fs::read_dir(dir.path()).unwrap().collect();
        assert_eq!(names.len(), 1, "no temporary file is left");
        let (x, y) = (dir.path().join("x"), dir.path().join("y"));
        std::fs::create_dir(&x).unwrap();
        std::fs::create_dir(&y).unwrap();
        std::fs::write(x.join("f"), "new").unwrap();
        std::fs::write(y.join("f"), "old").unwrap();
        exchange(&x, &y).unwrap();
        assert_eq!(std::fs::read_to_string(y.join("f")).unwrap(), "new");
        assert_eq!(std::fs::read_to_string(x.join("f")).unwrap(), "old");
    }

    #[test]
    fn a_line_appended_after_a_torn_one_stands_on_its_own() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("events.jsonl");
        append_line(&p, r#"{"kind":"start"}"#).unwrap();
        let mut f = std::fs::OpenOptions::new().append(true).open(&p).unwrap();
        f.write_all(br#"{"kind":"con"#).unwrap();
        append_line(&p, r#"{"kind":"resume"}"#).unwrap();
        let text = std::fs::read_to_string(&p).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(
            lines,
            [
                r#"{"kind":"start"}"#,
                r#"{"kind":"con"#,
                r#"{"kind":"resume"}"#
            ]
        );
        assert!(text.ends_with('\n'));
    }

    #[test]
    fn a_failed_fill_leaves_the_old_file_and_no_temporary() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("m.jsonl");
        write_atomic(&p, b"kept").unwrap();
        let err = write_with(&p, |f| {
            f.write_all(b"half")?;
            anyhow::bail!("the disk went away")
        })
        .unwrap_err();
        assert!(format!("{err:#}").contains("m.jsonl"), "{err:#}");
        assert_eq!(std::fs::read_to_string(&p).unwrap(), "kept");
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
    }
}
