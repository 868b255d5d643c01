//! hybrot-record's logic, beside its thin `main`: what each payload becomes in
//! the recording ([`recordable`]), the recorder as a table of topics
//! ([`topics`]), sample blocks merged into records and labels into runs
//! ([`blocks`]), and the stall baseline's probe ([`stall_probe`]).

pub mod blocks;
pub mod recordable;
pub mod stall_probe;
pub mod topics;
