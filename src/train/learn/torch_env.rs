//! libtorch set-up: thread counts and what the linked build offers.

use serde::Serialize;

/// The libtorch version the build linked (read from the wheel by build.rs).
pub const LIBTORCH_VERSION: &str = env!("CLMARL_LIBTORCH_VERSION");

/// Thread settings. One intra-op and one inter-op thread is the default: on this
/// 2-core machine libtorch's defaults made a QMIX step ~20x slower.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct Threads {
    pub intra_op: i32,
    pub inter_op: i32,
}

impl Default for Threads {
    fn default() -> Self {
        Threads {
            intra_op: 1,
            inter_op: 1,
        }
    }
}

/// Apply thread settings. libtorch allows setting inter-op threads only once per
/// process, before any parallel work, so later calls keep the first value.
pub fn configure(threads: Threads) -> Threads {
    static INTEROP: std::sync::Once = std::sync::Once::new();
    CONFIGURED.store(true, std::sync::atomic::Ordering::SeqCst);
    keep_large_allocations();
    tch::set_num_threads(threads.intra_op);
    INTEROP.call_once(|| tch::set_num_interop_threads(threads.inter_op));
    current()
}

/// A training step allocates and frees tens of MB of temporaries; glibc returns those to
/// the kernel (mmap/munmap) and the next step page-faults them back in. Keeping them in
/// the heap cut the CGRPA step on MMM2 shapes by about a third here.
fn keep_large_allocations() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        // SAFETY: mallopt only tunes glibc's allocator; called once, before heavy use.
        unsafe {
            libc::mallopt(libc::M_MMAP_THRESHOLD, 1 << 30);
            libc::mallopt(libc::M_TRIM_THRESHOLD, 1 << 30);
            libc::mallopt(libc::M_TOP_PAD, 256 << 20);
        }
    });
}

static CONFIGURED: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

/// Apply the defaults unless the process already chose its thread settings.
pub fn ensure_configured() {
    if !CONFIGURED.load(std::sync::atomic::Ordering::SeqCst) {
        configure(Threads::default());
    }
}

pub fn current() -> Threads {
    Threads {
        intra_op: tch::get_num_threads(),
        inter_op: tch::get_num_interop_threads(),
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct TorchInfo {
    pub libtorch_version: &'static str,
    pub threads: Threads,
    pub cuda_available: bool,
    pub cuda_devices: i64,
    pub mkldnn: bool,
}

pub fn info() -> TorchInfo {
    TorchInfo {
        libtorch_version: LIBTORCH_VERSION,
        threads: current(),
        cuda_available: tch::Cuda::is_available(),
        cuda_devices: tch::Cuda::device_count(),
        mkldnn: tch::utils::has_mkldnn(),
    }
}
