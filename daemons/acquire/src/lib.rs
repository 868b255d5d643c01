//! `hybrot-acquire`'s parts, wired by its `main`: the sampling thread
//! ([`sampler`]) on the run's sample clock ([`grid`]), the blocks cut from its
//! ring ([`blocks`]), and the output guard with acquisition's other
//! publications ([`guard`]).

pub mod blocks;
pub mod grid;
pub mod guard;
pub mod sampler;
