//! The learning role. The learner owns the replay buffer and every model; it never steps an
//! environment (actors do) and sees transitions only as data.

pub mod blas;
pub mod core;
pub mod diagnostics;
pub mod error;
pub mod eta;
pub mod metrics;
pub mod nets;
pub mod optim;
pub mod pebble;
pub mod ppo;
pub mod profile;
pub mod query;
pub mod reed;
pub mod replay;
pub mod resolve;
pub mod reward;
pub mod run_dir;
pub mod sac;
pub mod saveable;
pub mod service;
pub mod tensorboard;
