//! Demonstrations and where they come from: demonstration CSV files ([`file`](mod@file)), robot
//! recordings (ROS 2 bags, MCAP logs, joint CSV logs: [`recording`]) and how one recording
//! becomes demonstrations ([`cut`]). The math that learns from them is in [`crate::mixture`].

pub mod cut;
pub mod file;
pub mod recording;
