//! The learning role. The learner owns the replay buffer and every model; it never steps an
//! environment (actors do) and sees transitions only as data.
//!
//! So far: [`replay::ReplayBuffer`]. Networks and SAC (libtorch through tch), the reward
//! ensemble and REED arrive with their issues.

pub mod replay;
