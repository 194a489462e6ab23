//! Robots: URDF text read and checked (`urdf.rs`), and the serial chains
//! built from it with their forward kinematics and Jacobians ([`Chain`], `chain.rs`).
//!
//! ```
//! use taskseq_core::robot::{Chain, ChainOptions};
//!
//! let urdf = r#"<robot name="one"><link name="base"/><link name="tip"/>
//!   <joint name="j" type="revolute"><parent link="base"/><child link="tip"/><origin xyz="0 0 0"/>
//!     <axis xyz="0 0 1"/><limit lower="-1" upper="1" effort="1" velocity="1"/></joint></robot>"#;
//! let chain = Chain::from_urdf_str(urdf, "base", "tip", &ChainOptions::default())?;
//! assert_eq!(chain.joint_names(), ["j"]);
//! // A base that is not an ancestor of the tip is an error that says so, not a panic.
//! assert!(Chain::from_urdf_str(urdf, "tip", "base", &ChainOptions::default()).is_err());
//! # Ok::<(), taskseq_core::Error>(())
//! ```

mod chain;
mod urdf;

pub use chain::*;
#[cfg(test)]
pub(crate) use urdf::prepare_text;
pub use urdf::{JointSummary, UrdfSummary};
