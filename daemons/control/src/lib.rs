//! `hybrot-control`'s parts, wired by its `main`: what it decides with
//! ([`decide`]: intervals, the command scheduler, the commands it sends), the
//! robots it drives ([`robots`]) and `robot-rescue`'s input ([`rescue`]).

pub mod decide;
pub mod rescue;
pub mod robots;
