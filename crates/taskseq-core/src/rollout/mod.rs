//! Rollouts of the null-space IK and what they cost: the IK itself ([`ik`]), the variational-KL
//! cost of a step ([`cost`]), the joint-limit term ([`limits`]), the objective `Theta -> J`
//! ([`objective`]) and its exact gradient ([`gradient`]).

pub mod cost;
pub mod gradient;
pub mod ik;
pub mod limits;
pub mod objective;
