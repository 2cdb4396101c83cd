//! Rerun logging and recordings. Rerun calls stay in this module.

pub mod battle;
pub mod blueprint;
pub mod parts;
pub mod read;
pub mod replay;
pub mod serve;
pub mod sink;
pub mod viewer;

/// The Rerun SDK version this build uses.
pub fn rerun_version() -> String {
    rerun::external::re_build_info::CrateVersion::LOCAL.to_string()
}
