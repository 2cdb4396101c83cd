//! A run's control channel: the endpoint every `clmarl train` process serves (a Unix
//! socket only its owner may use, named in RUN_DIR/control.json), its wire format, and the
//! client that `clmarl control` and an attached dashboard use.

pub mod client;
pub mod protocol;
pub mod server;
