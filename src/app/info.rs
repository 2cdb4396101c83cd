//! `clmarl info`: what this build is and what it runs with.

use crate::train::torch_env::{self, Threads};
use serde::Serialize;
use std::process::ExitCode;

#[derive(Serialize)]
struct Info {
    clmarl_version: &'static str,
    libtorch: torch_env::TorchInfo,
    rerun_sdk_version: String,
}

pub fn run(threads: Threads, json: bool) -> anyhow::Result<ExitCode> {
    torch_env::configure(threads);
    let info = Info {
        clmarl_version: env!("CARGO_PKG_VERSION"),
        libtorch: torch_env::info(),
        rerun_sdk_version: crate::viz::rerun_version(),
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
            "cuda available  {} ({} devices)",
            t.cuda_available, t.cuda_devices
        );
        println!("mkldnn          {}", t.mkldnn);
        println!("rerun sdk       {}", info.rerun_sdk_version);
    }
    Ok(ExitCode::SUCCESS)
}
