//! Task sequencing inputs: demonstration files ([`demos`]) and activation schedules with the
//! weighted Gaussian product and the joint mixture ([`blend`]), and the basis functions of the
//! null-space velocity ([`basis`]).

pub mod basis;
pub mod blend;
pub mod demos;
