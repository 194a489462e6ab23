//! Robots: URDF text read and checked (`urdf.rs`, [`sanitize_urdf`]), and the serial chains
//! built from it with their forward kinematics and Jacobians ([`Chain`], `chain.rs`).

mod chain;
mod urdf;

pub use chain::*;
pub use urdf::sanitize_urdf;
