//! `clmarl info`: what this build is and what it runs with.

use crate::train::learn::torch_env::{self, Threads};
use serde::Serialize;
use std::process::ExitCode;

#[derive(Serialize)]
struct Info {
    clmarl_version: &'static str,
    libtorch: torch_env::TorchInfo,
    rerun_sdk_version: String,
    cpu: String,
    /// The fused kernels' SIMD path (`train::kernels::simd`; CLMARL_SIMD narrows it).
    simd: crate::train::kernels::simd::Simd,
    simd_detected: crate::train::kernels::simd::Simd,
    /// Which matrix products run where on that path (`train::kernels::gemm::routes`).
    gemm: String,
    /// Why `--device cuda` cannot run here, where it cannot.
    cuda_unavailable: Option<String>,
}

pub fn run(threads: Threads, json: bool) -> anyhow::Result<ExitCode> {
    torch_env::configure(threads);
    // First: libtorch reports CUDA only once its CUDA library is loaded.
    let cuda_unavailable = crate::train::learn::device::cuda_status().err();
    let info = Info {
        clmarl_version: env!("CARGO_PKG_VERSION"),
        libtorch: torch_env::info(),
        rerun_sdk_version: crate::viz::rerun_version(),
        cpu: crate::train::kernels::simd::cpu_model(),
        simd: crate::train::kernels::simd::process(),
        simd_detected: crate::train::kernels::simd::Simd::detected(),
        gemm: crate::train::kernels::gemm::routes(crate::train::kernels::simd::process()),
        cuda_unavailable,
    };
    if json {
        println!("{}", serde_json::to_string_pretty(&info)?);
    } else {
        let t = &info.libtorch;
        println!("clmarl          {}", info.clmarl_version);
        println!("libtorch        {}", t.libtorch_version);
        println!(
            "threads         {} intra-op, {} inter-op",
            t.threads.intra_op, t.threads.inter_op
        );
        println!(
            "cuda available  {} ({} devices){}",
            t.cuda_available,
            t.cuda_devices,
            info.cuda_unavailable
                .as_ref()
                .map(|why| format!(": {why} (docs/training.md, \"On a GPU\")"))
                .unwrap_or_default()
        );
        println!("mkldnn          {}", t.mkldnn);
        println!("rerun sdk       {}", info.rerun_sdk_version);
        println!("cpu             {}", info.cpu);
        println!(
            "kernels         {} path (the CPU's widest: {}; CLMARL_SIMD=portable|avx2|avx512 narrows it); {}",
            info.simd,
            info.simd_detected,
            if crate::train::kernels::simd::fused_kernels_pay(info.simd) {
                "new runs use the fused kernels"
            } else {
                "new runs use libtorch's ops (the portable path is slower)"
            }
        );
        println!("gemm            {}", info.gemm);
    }
    Ok(ExitCode::SUCCESS)
}
