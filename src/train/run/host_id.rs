//! Which kind of CPU runs a part of a run, and the path its kernels take there. A run
//! logs it when it starts and at every resume, and a resume on another kind says so (a
//! `rehost` warning): a resume is bit for bit only where the kernels and libtorch's BLAS
//! round as they did before, and on another CPU kind they take other SIMD paths, so the
//! run goes on along another sample path than an unbroken one would have taken.

use crate::train::kernels::simd;
use std::path::Path;

/// This process's CPU and kernel path, in words (also the key two parts compare).
pub fn current() -> String {
    of(&simd::cpu_model(), simd::process())
}

fn of(cpu: &str, path: simd::Simd) -> String {
    format!("{cpu}, kernels on the {path} path")
}

/// The host of the last part of the run in `run_dir` (None when its events name none:
/// a run from before hosts were logged).
pub fn last_of_run(run_dir: &Path) -> Option<String> {
    crate::train::run::telemetry::last_event(run_dir, "host").map(|e| e.message)
}

/// The `rehost` warning for a part on `now` after one on `before`; None on the same host.
pub fn change(before: &str, now: &str, t_env: u64) -> Option<String> {
    (before != now).then(|| {
        format!(
            "this part runs on another CPU or kernel path than the part before it ({before}; now {now}): its arithmetic rounds differently, so from env step {t_env} the run goes on along another sample path than one unbroken run would have taken"
        )
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_part_on_another_path_is_a_change_and_the_last_host_is_read_back() {
        let zen5 = of("AMD EPYC (family 26 model 2)", simd::Simd::Avx512);
        let narrowed = of("AMD EPYC (family 26 model 2)", simd::Simd::Avx2);
        assert_eq!(change(&zen5, &zen5, 10), None);
        let said = change(&zen5, &narrowed, 1200).unwrap();
        assert!(
            said.contains("avx512 path; now") && said.contains("env step 1200"),
            "{said}"
        );

        let dir = tempfile::tempdir().unwrap();
        assert_eq!(last_of_run(dir.path()), None);
        let line = |m: &str| {
            serde_json::json!({"eval_index": 0, "env_steps": 0, "kind": "host", "message": m})
                .to_string()
        };
        let events = format!("{}\n{}\n", line(&zen5), line(&narrowed));
        std::fs::write(dir.path().join("events.jsonl"), events).unwrap();
        assert_eq!(last_of_run(dir.path()), Some(narrowed));
    }
}
