//! Rollouts of the null-space IK and what they cost: the IK itself ([`ik`]), the variational-KL
//! cost and the objective ([`cost`]), and its exact gradient ([`gradient`]).

pub mod cost;
pub mod gradient;
pub mod ik;
