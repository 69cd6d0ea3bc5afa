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
pub mod prefs;
pub mod profile;
pub mod query;
pub mod reed;
pub mod reed_cpu;
pub mod replay;
pub mod reward;
pub mod reward_cpu;
pub mod run_dir;
pub mod sac;
pub mod sac_cpu;
pub mod service;
pub mod task_defaults;
pub mod tensorboard;
