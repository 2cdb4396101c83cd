//! A recording in parts: `recording.rrd`, then `recording-001.rrd`, `recording-002.rrd`,
//! ... A rollover starts the next part, and so does a resumed run, so that what was
//! recorded before a kill is never overwritten. Pure path logic, no Rerun calls.

use std::path::{Path, PathBuf};

/// The path of part `index` of the recording whose first part is `base`.
pub fn part_path(base: &Path, index: u32) -> PathBuf {
    if index == 0 {
        return base.to_path_buf();
    }
    let stem = base
        .file_stem()
        .and_then(|s| s.to_str())
        .unwrap_or("recording");
    base.with_file_name(format!("{stem}-{index:03}.rrd"))
}

/// The index of a part file name, if `name` is a part of `base`.
fn part_index(base: &Path, name: &str) -> Option<u32> {
    let base_name = base.file_name()?.to_str()?;
    if name == base_name {
        return Some(0);
    }
    let stem = base.file_stem()?.to_str()?;
    let n = name
        .strip_prefix(stem)?
        .strip_prefix('-')?
        .strip_suffix(".rrd")?;
    (n.len() >= 3 && n.bytes().all(|b| b.is_ascii_digit()))
        .then(|| n.parse().ok())
        .flatten()
        .filter(|&i| i > 0)
}

/// The parts of `base` that exist, in order.
pub fn existing(base: &Path) -> Vec<PathBuf> {
    let dir = base
        .parent()
        .filter(|d| !d.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let mut found: Vec<(u32, PathBuf)> = std::fs::read_dir(dir)
        .map(|entries| {
            entries
                .filter_map(|e| e.ok())
                .filter_map(|e| {
                    let name = e.file_name().to_string_lossy().into_owned();
                    part_index(base, &name).map(|i| (i, part_path(base, i)))
                })
                .collect()
        })
        .unwrap_or_default();
    found.sort();
    found.into_iter().map(|(_, p)| p).collect()
}

/// The first index after every existing part (0 when there is none).
pub fn next_index(base: &Path) -> u32 {
    let dir = base
        .parent()
        .filter(|d| !d.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    std::fs::read_dir(dir)
        .map(|entries| {
            entries
                .filter_map(|e| e.ok())
                .filter_map(|e| part_index(base, &e.file_name().to_string_lossy()))
                .map(|i| i + 1)
                .max()
                .unwrap_or(0)
        })
        .unwrap_or(0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parts_are_numbered_after_the_first_and_listed_in_order() {
        let dir = tempfile::tempdir().unwrap();
        let base = dir.path().join("recording.rrd");
        assert_eq!(next_index(&base), 0);
        assert!(existing(&base).is_empty());
        for name in ["recording.rrd", "recording-002.rrd", "recording-001.rrd"] {
            std::fs::write(dir.path().join(name), b"x").unwrap();
        }
        // Not parts: another recording, a repaired copy, a short number.
        for name in ["other.rrd", "recording.repaired.rrd", "recording-1.rrd"] {
            std::fs::write(dir.path().join(name), b"x").unwrap();
        }
        assert_eq!(next_index(&base), 3);
        assert_eq!(
            existing(&base),
            vec![base.clone(), part_path(&base, 1), part_path(&base, 2)]
        );
        assert_eq!(
            part_path(&base, 12).file_name().unwrap(),
            "recording-012.rrd"
        );
    }
}
