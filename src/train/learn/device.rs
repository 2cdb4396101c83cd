//! The learner's device, opened: `cpu`, or a CUDA GPU once libtorch's CUDA library is
//! loaded. The binary links only libtorch's CPU library (the linker drops the CUDA one,
//! whose symbols nothing names), so a CUDA run loads it by hand before asking libtorch
//! for a GPU; where it or a GPU is missing, the error says what to install or choose.

use crate::train::config::device::DeviceSpec;
use anyhow::{Result, bail};
use std::sync::OnceLock;
use tch::Device;

/// libtorch's device for `spec`, or an error that says why this machine cannot give it.
pub fn open(spec: DeviceSpec) -> Result<Device> {
    let DeviceSpec::Cuda(index) = spec else {
        return Ok(Device::Cpu);
    };
    let count = match gpus() {
        Ok(n) => n,
        Err(NoCuda::Library(why)) => bail!(
            "--device {spec}: libtorch's CUDA library could not be loaded ({why}). A CPU machine's set-up installs only what libtorch's CPU library needs; on a GPU machine run `CLMARL_CUDA=1 scripts/setup.sh` (docs/training.md, \"On a GPU\"), or train with --device cpu"
        ),
        Err(NoCuda::NoGpu) => bail!(
            "--device {spec}: {}: train with --device cpu",
            NoCuda::NoGpu
        ),
    };
    if index >= count {
        bail!(
            "--device {spec}: this machine has {count} GPU(s), cuda:0 to cuda:{}",
            count - 1
        );
    }
    Ok(Device::Cuda(index))
}

/// Whether CUDA can be used here, and if not, why (for `clmarl info`).
pub fn cuda_status() -> Result<usize, String> {
    gpus().map_err(|e| e.to_string())
}

/// Why CUDA cannot run here.
enum NoCuda {
    Library(String),
    NoGpu,
}

impl std::fmt::Display for NoCuda {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            NoCuda::Library(why) => f.write_str(why),
            NoCuda::NoGpu => f.write_str(
                "libtorch's CUDA library is loaded but sees no GPU (no NVIDIA driver or device here)",
            ),
        }
    }
}

/// How many GPUs libtorch sees, once its CUDA library is loaded: the one count that
/// `open` and `cuda_status` read.
fn gpus() -> Result<usize, NoCuda> {
    load_cuda_library().map_err(NoCuda::Library)?;
    match tch::Cuda::device_count() {
        n if n > 0 => Ok(n as usize),
        _ => Err(NoCuda::NoGpu),
    }
}

/// dlopen libtorch_cuda.so from the binary's run path (the torch wheel's lib folder),
/// once per process; global, so that libtorch's CUDA backend registers itself.
fn load_cuda_library() -> Result<(), String> {
    static LOADED: OnceLock<Result<(), String>> = OnceLock::new();
    LOADED
        .get_or_init(|| {
            use libloading::os::unix::{Library, RTLD_GLOBAL, RTLD_NOW};
            // SAFETY: libtorch_cuda's initialisers only register its CUDA backend with
            // the already-loaded libtorch_cpu; nothing of it is called through this handle.
            let lib = unsafe { Library::open(Some("libtorch_cuda.so"), RTLD_NOW | RTLD_GLOBAL) }
                .map_err(|e| format!("loading libtorch_cuda.so: {e}"))?;
            // Kept for the life of the process: the backend must never be unloaded.
            std::mem::forget(lib);
            Ok(())
        })
        .clone()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cpu_always_opens() {
        assert_eq!(open(DeviceSpec::Cpu).unwrap(), Device::Cpu);
    }

    /// On a machine without a GPU, CUDA is a clear error naming what to do; with one,
    /// an index past the last GPU is.
    #[test]
    fn cuda_opens_or_says_why_not() {
        match cuda_status() {
            Err(_) => {
                let e = open(DeviceSpec::Cuda(0)).unwrap_err().to_string();
                assert!(
                    e.contains("--device cuda:0") && e.contains("--device cpu"),
                    "{e}"
                );
            }
            Ok(n) => {
                assert_eq!(open(DeviceSpec::Cuda(0)).unwrap(), Device::Cuda(0));
                let e = open(DeviceSpec::Cuda(n)).unwrap_err().to_string();
                assert!(e.contains(&format!("has {n} GPU")), "{e}");
            }
        }
    }
}
