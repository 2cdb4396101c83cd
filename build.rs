//! Embed an rpath to libtorch so binaries and tests run without LD_LIBRARY_PATH, and
//! record the libtorch version tch links against (for `clmarl info`).
use std::path::PathBuf;

fn main() {
    println!("cargo:rerun-if-env-changed=LIBTORCH");
    let Ok(libtorch) = std::env::var("LIBTORCH") else {
        println!("cargo:rustc-env=CLMARL_LIBTORCH_VERSION=unknown");
        return;
    };
    let path = PathBuf::from(&libtorch);
    let root = path.canonicalize().unwrap_or(path);
    println!(
        "cargo:rustc-link-arg=-Wl,-rpath,{}",
        root.join("lib").display()
    );
    // The pip wheel's torch/version.py holds `__version__ = '2.13.0+cu130'`.
    let version_py = root.join("version.py");
    println!("cargo:rerun-if-changed={}", version_py.display());
    let version = std::fs::read_to_string(&version_py)
        .ok()
        .and_then(|s| {
            s.lines().find_map(|l| {
                l.strip_prefix("__version__ = ")
                    .map(|v| v.trim_matches(['\'', '"']).to_string())
            })
        })
        .unwrap_or_else(|| "unknown".to_string());
    println!("cargo:rustc-env=CLMARL_LIBTORCH_VERSION={version}");
}
