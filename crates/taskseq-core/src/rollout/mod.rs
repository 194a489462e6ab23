//! Rollouts of the null-space IK and what they cost: the basis functions of its null-space
//! velocity ([`basis`]), the IK itself ([`ik`]), the variational-KL
//! cost of a step ([`cost`]), the joint-limit term ([`limits`]), the objective `Theta -> J`
//! ([`objective`]) and its exact gradient ([`gradient`]), the recorder of a whole rollout (`record`), written once for the position and the pose task
//! spaces ([`space`]); and the step under a box of joint bounds ([`saturate`]) built from the
//! joints' position, velocity and acceleration limits ([`bounds`]), which `ik.joint_limits = "hard"`
//! applies in every rollout step (`hard`).
//!
//! ```
//! use taskseq_core::rollout::limits::LimitPenalty;
//!
//! // The joint-limit term is 0 away from the limits and grows inside the 5 % margin.
//! let limits = LimitPenalty::new(&[-1.0], &[1.0], 0.05, 1000.0);
//! assert_eq!(limits.of(&[0.0]), 0.0);
//! assert!(limits.of(&[0.99]) > 0.0);
//! ```

pub mod basis;
pub mod bounds;
pub mod cost;
pub mod gradient;
pub(crate) mod hard;
pub mod ik;
pub mod limits;
pub mod objective;
pub(crate) mod record;
pub mod saturate;
pub mod space;
