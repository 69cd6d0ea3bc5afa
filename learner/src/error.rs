//! The learner core's error, and the helpers that make one with its context.

use std::path::{Path, PathBuf};

use crate::pebble::RoundError;
use crate::replay::ReplayError;

#[derive(Debug, thiserror::Error)]
pub enum CoreError {
    #[error("config: `task`: {0}")]
    Task(#[from] reed_envs::EnvError),
    #[error("feedback round: {0}")]
    Round(#[from] RoundError),
    #[error("transition: {0}")]
    Replay(#[from] ReplayError),
    #[error("config: `device.kind` is \"cuda\" but libtorch sees no CUDA device")]
    NoCuda,
    #[error("{context}: {source}")]
    Io { context: String, source: std::io::Error },
    #[error("checkpoint {path}: {reason}")]
    Checkpoint { path: PathBuf, reason: String },
    #[error("config: `reward_model`: {path}: {reason}")]
    RewardModel { path: PathBuf, reason: String },
    #[error("config: `{field}`: {reason}")]
    Config { field: &'static str, reason: String },
    #[error("config: `pebble.initial_preferences`: {0}")]
    InitialPreferences(#[source] crate::pebble::prefs::PrefsError),
    #[error("run directory: {0}")]
    Lock(#[from] crate::run_dir::LockError),
    /// A loss or a parameter left the finite numbers: nothing after it can be trusted, and
    /// no checkpoint is written from it.
    #[error("training diverged at step {step}, in {phase}: {what}; {resume}")]
    Diverged { step: u64, phase: &'static str, what: String, resume: String },
    #[error(
        "{} holds a run already ({what}): `--resume` goes on with it, `--force` starts it over, or give another `--name`",
        dir.display()
    )]
    RunExists { dir: PathBuf, what: String },
}

/// Wraps an I/O error with what was being done (`io("writing config.toml")`).
pub(crate) fn io(context: impl Into<String>) -> impl FnOnce(std::io::Error) -> CoreError {
    let context = context.into();
    move |source| CoreError::Io { context, source }
}

pub(crate) fn model_err(path: &Path, reason: impl std::fmt::Display) -> CoreError {
    CoreError::RewardModel { path: path.to_path_buf(), reason: reason.to_string() }
}

pub(crate) fn ckpt_err(path: &Path, reason: impl std::fmt::Display) -> CoreError {
    CoreError::Checkpoint { path: path.to_path_buf(), reason: reason.to_string() }
}
