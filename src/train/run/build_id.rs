//! Which build of the program runs a part of a run: its version, and its executable's
//! size and modification time. A run logs it when it starts and at every resume, and a
//! resume by another build says so (a `rebuild` warning): a run continued by a changed
//! program is a different experiment from its start, and nothing else would show it.

use std::path::Path;

/// This process's build, in words, and the part of it that tells two builds apart.
pub fn current() -> (String, String) {
    let exe = std::env::current_exe().ok();
    let meta = exe.as_ref().and_then(|p| std::fs::metadata(p).ok());
    let key = match &meta {
        Some(m) => format!(
            "{} bytes, built {}",
            m.len(),
            m.modified()
                .map(crate::train::run::stamp::of)
                .unwrap_or_else(|_| "at an unknown time".into())
        ),
        None => "an executable that cannot be read".into(),
    };
    let path = exe.map_or_else(|| "?".into(), |p| p.display().to_string());
    (
        format!("clmarl {} at {path} ({key})", env!("CARGO_PKG_VERSION")),
        key,
    )
}

/// The key of the build that ran the last part of the run in `run_dir` (None when its
/// events name none: a run from before builds were logged).
pub fn last_of_run(run_dir: &Path) -> Option<String> {
    let event = crate::train::run::telemetry::last_event(run_dir, "build")?;
    let (_, key) = event.message.rsplit_once(" (")?;
    Some(key.trim_end_matches(')').to_string())
}

#[cfg(test)]
mod tests {
    #[test]
    fn the_key_is_the_tail_of_the_words() {
        let (words, key) = super::current();
        assert!(words.starts_with("clmarl ") && words.ends_with(&format!("({key})")));
        assert!(key.contains(" bytes, built "), "{key}");
        let dir = tempfile::tempdir().unwrap();
        assert_eq!(super::last_of_run(dir.path()), None);
        let line =
            serde_json::json!({"eval_index": 0, "env_steps": 0, "kind": "build", "message": words});
        std::fs::write(dir.path().join("events.jsonl"), format!("{line}\n")).unwrap();
        assert_eq!(super::last_of_run(dir.path()), Some(key));
    }
}
