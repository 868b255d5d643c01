//! `hybrot-inject`'s parts, wired by its `main`: a command's or an input
//! sample's way to the output ([`apply`]) and the duty record a restarted
//! stage takes over ([`duty`]).

pub mod apply;
pub mod duty;
