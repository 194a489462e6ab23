//! Robots: URDF chains, forward kinematics and Jacobians ([`Chain`]).

mod chain;

pub use chain::*;
