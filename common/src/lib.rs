//! What every reed process shares: wire types, key expressions, run configuration.
//!
//! The key layout, the wire messages and their encoding, the one way to open a zenoh session,
//! run configs and presets, the preference label, and the policy forward pass actors use.
//! Everything that crosses a process boundary is defined in this crate.

pub mod config;
#[doc(hidden)]
pub mod fuzz;
pub mod keys;
mod label;
pub mod label_log;
pub mod policy;
pub mod presets;
pub mod run_lock;
pub mod runlog;
pub mod session;
pub mod trust;
pub mod wire;

pub use label::{Label, TeacherKind, UnknownTeacher};

/// Logs to stderr for every binary: `info`, with zenoh's chatter at `warn` and MuJoCo's at
/// `error` (its warnings are compile-time notes — a deprecated attribute in cheetah.xml — or
/// runtime ones `reed-envs` already turns into errors), unless `RUST_LOG` says otherwise.
pub fn init_logging() {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info,zenoh=warn,mujoco=error"));
    let ansi = std::io::IsTerminal::is_terminal(&std::io::stderr());
    let _ = tracing_subscriber::fmt().with_writer(std::io::stderr).with_ansi(ansi).with_env_filter(filter).try_init();
}

/// For the commands whose whole job is their stdout (`reed-exp status`, `reed-report`,
/// `reed-learner resolve`): piped into `head`, they end as `cat` does once `head` has read its
/// fill, killed by SIGPIPE without a word. Rust's runtime ignores SIGPIPE, so without this the
/// next `println!` panics ("failed printing to stdout: Broken pipe") and the shell shows a
/// backtrace. Services keep SIGPIPE ignored: a peer closing a socket is an error they handle.
pub fn end_quietly_when_stdout_closes() {
    // SAFETY: restores the default disposition of one signal; called first in `main`, before
    // any thread of ours exists. Children spawned by std get the default anyway.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
}

/// Version of the wire protocol; every message carries it and a mismatch is rejected.
pub const PROTOCOL_VERSION: u16 = 3;

/// `4m05s` / `1h07m`, for ETAs and wall times in progress lines.
pub fn fmt_duration(secs: f64) -> String {
    let s = secs.max(0.0) as u64;
    if s >= 3600 { format!("{}h{:02}m", s / 3600, (s % 3600) / 60) } else { format!("{}m{:02}s", s / 60, s % 60) }
}
