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
    if let Err(why) = load_cuda_library() {
        bail!(
            "--device {spec}: libtorch's CUDA library could not be loaded ({why}). A CPU machine's set-up installs only what libtorch's CPU library needs; on a GPU machine run `CLMARL_CUDA=1 scripts/setup.sh` (README, \"On a GPU\"), or train with --device cpu"
        );
    }
    let count = tch::Cuda::device_count().max(0) as usize;
    if count == 0 {
        bail!(
            "--device {spec}: libtorch's CUDA library is loaded but sees no GPU (no NVIDIA driver or device here): train with --device cpu"
        );
    }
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
    load_cuda_library()?;
    match tch::Cuda::device_count() {
        n if n > 0 => Ok(n as usize),
        _ => Err("libtorch's CUDA library is loaded but sees no GPU".into()),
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
