//! Helpers the end-to-end tests share: run the built `clmarl` binary, read what it said.

use std::process::{Command, Output};

pub fn clmarl(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_clmarl"))
        .args(args)
        .output()
        .expect("run clmarl")
}

/// stdout then stderr, for assertions and failure messages.
pub fn text(o: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}
