//! Panics of libraries that are failures of the input, not bugs of ours (libtorch's
//! allocator on an impossible size, Rerun's decoder on a damaged length field): caught
//! without a backtrace so the caller can say in words what went wrong.

use std::cell::Cell;

thread_local! { static QUIET: Cell<bool> = const { Cell::new(false) }; }

/// `f`, with a panic caught and not printed: the caller reports it in words. The
/// process's panic hook is wrapped once, to stay silent only on this thread and only
/// while `f` runs; every other panic prints as before.
pub fn quietly_catch<T>(f: impl FnOnce() -> T) -> std::thread::Result<T> {
    static WRAPPED: std::sync::Once = std::sync::Once::new();
    WRAPPED.call_once(|| {
        let previous = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            if !QUIET.with(Cell::get) {
                previous(info);
            }
        }));
    });
    let was = QUIET.with(|q| q.replace(true));
    let out = std::panic::catch_unwind(std::panic::AssertUnwindSafe(f));
    QUIET.with(|q| q.set(was));
    out
}

/// The text of a caught panic.
pub fn message(payload: &(dyn std::any::Any + Send)) -> String {
    payload
        .downcast_ref::<String>()
        .cloned()
        .or_else(|| payload.downcast_ref::<&str>().map(|s| s.to_string()))
        .unwrap_or_else(|| "a panic without a message".into())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_caught_panic_comes_back_as_its_message() {
        let err = quietly_catch(|| -> u32 { panic!("no {} bytes", 12) }).unwrap_err();
        assert_eq!(message(err.as_ref()), "no 12 bytes");
        assert_eq!(quietly_catch(|| 7).unwrap(), 7);
    }
}
