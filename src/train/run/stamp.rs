//! Readable UTC timestamps for file and directory names (`20261217T053012Z`): sortable,
//! free of `:` (which some file systems and tools refuse), and readable at a glance.

/// The current time as `YYYYMMDDTHHMMSSZ`.
pub fn now() -> String {
    of(std::time::SystemTime::now())
}

pub fn of(t: std::time::SystemTime) -> String {
    humantime::format_rfc3339_seconds(t)
        .to_string()
        .replace(['-', ':'], "")
}

#[cfg(test)]
mod tests {
    #[test]
    fn a_stamp_is_compact_and_sortable() {
        let at = |secs| std::time::UNIX_EPOCH + std::time::Duration::from_secs(secs);
        assert_eq!(super::of(at(1_797_312_612)), "20261215T053012Z");
        assert!(super::of(at(1_797_312_612)) < super::of(at(1_797_312_613)));
    }
}
