//! One file per command: each takes its options as a plain struct (built from the flags in
//! `flags.rs`) and returns `Ok` or the [`crate::failure::Failure`] that ends the program.

pub mod asktell;
pub mod demos;
pub mod export;
pub mod fit;
pub mod fk;
pub mod inspect;
pub mod plan;
pub mod sequence;
pub mod sweep;
