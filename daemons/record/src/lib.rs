//! hybrot-record's logic, beside its thin `main`: what each payload becomes in
//! the recording ([`recordable`]), the recorder as a table of topics
//! ([`topics`]), sample blocks merged into records and labels into runs
//! ([`blocks`]), the stall baseline's probe ([`stall_probe`]), and the output
//! that survives a full disk ([`sink`]).

pub mod blocks;
pub mod recordable;
pub mod sink;
pub mod stall_probe;
pub mod topics;
