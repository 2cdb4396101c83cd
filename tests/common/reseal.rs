//! Rewrite a checkpoint's manifest after a test changed its files on purpose (damage,
//! or a state file as an earlier build wrote it).

use clmarl::train::run::checkpoint;
use std::path::Path;

/// Rewrite a checkpoint's manifest to match its files as they are now (the buffer
/// segments it names outside its directory kept as they were).
pub fn reseal(ckpt: &Path) {
    let mut m = checkpoint::Manifest::default();
    if let Ok(text) = std::fs::read_to_string(ckpt.join(checkpoint::MANIFEST_FILE)) {
        let old: checkpoint::Manifest = serde_json::from_str(&text).unwrap();
        m.files
            .extend(old.files.into_iter().filter(|(k, _)| k.starts_with("../")));
    }
    for e in std::fs::read_dir(ckpt).unwrap() {
        let p = e.unwrap().path();
        let name = p.file_name().unwrap().to_string_lossy().to_string();
        if name == checkpoint::MANIFEST_FILE {
            continue;
        }
        let bytes = std::fs::read(&p).unwrap();
        let sum = checkpoint::FileSum {
            bytes: bytes.len() as u64,
            crc32: crc32fast::hash(&bytes),
        };
        m.files.insert(name, sum);
    }
    let text = serde_json::to_string_pretty(&m).unwrap();
    std::fs::write(ckpt.join(checkpoint::MANIFEST_FILE), text).unwrap();
}
