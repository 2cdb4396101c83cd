//! The dashboard's CPU priority. Where the window renders on the CPU (software OpenGL,
//! no GPU) or cores are few, every frame the UI draws is taken from the training step,
//! which uses all cores; a lower priority (a higher nice value) lets the UI run mostly
//! on time the trainer leaves idle (acting, evaluation), so the trainer never waits for
//! it. Input still redraws at once: a niced thread is scheduled, just behind the trainer.

/// Nice values a user may ask for (0 = the trainer's own priority).
pub const NICE_RANGE: std::ops::RangeInclusive<i32> = 0..=19;

/// Set the calling thread's nice value. On Linux nice is per thread: the trainer's
/// threads keep theirs, and the threads this one starts later (Mesa's llvmpipe
/// workers, wgpu's) inherit the new value. Elsewhere it would apply to the whole
/// process, so it does nothing there.
pub fn nice_this_thread(nice: i32) -> std::io::Result<()> {
    if !NICE_RANGE.contains(&nice) {
        return Err(std::io::Error::new(
            std::io::ErrorKind::InvalidInput,
            format!("nice value {nice} is outside 0..=19"),
        ));
    }
    #[cfg(target_os = "linux")]
    {
        // SAFETY: setpriority only reads its arguments; `who = 0` is this thread.
        if unsafe { libc::setpriority(libc::PRIO_PROCESS, 0, nice) } != 0 {
            return Err(std::io::Error::last_os_error());
        }
    }
    Ok(())
}

/// This thread's nice value (Linux; 0 elsewhere).
pub fn this_thread_nice() -> i32 {
    #[cfg(target_os = "linux")]
    {
        // SAFETY: as above; getpriority returns the nice value itself.
        unsafe { libc::getpriority(libc::PRIO_PROCESS, 0) }
    }
    #[cfg(not(target_os = "linux"))]
    0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nicing_a_thread_leaves_its_siblings_alone() {
        let before = this_thread_nice();
        // Raising nice needs no privilege; lowering it would.
        let target = (before + 3).min(19);
        let niced = std::thread::spawn(move || {
            nice_this_thread(target).unwrap();
            let mine = this_thread_nice();
            // A thread started from the niced one inherits its value.
            let child = std::thread::spawn(this_thread_nice).join().unwrap();
            (mine, child)
        })
        .join()
        .unwrap();
        if cfg!(target_os = "linux") {
            assert_eq!(niced, (target, target));
        }
        assert_eq!(this_thread_nice(), before, "the caller's priority changed");
    }

    #[test]
    fn out_of_range_nice_is_refused() {
        assert!(nice_this_thread(-1).is_err());
        assert!(nice_this_thread(20).is_err());
    }
}
