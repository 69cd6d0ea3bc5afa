//! What every reed process shares: the key layout, run configs and presets, the preference
//! label, the run directory's files and logs, and the policy forward pass actors use. No
//! networking: the wire messages and the zenoh session are `reed-net`'s, so a crate that reads
//! configs and run logs builds no zenoh.

pub mod cli;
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
pub mod stop;
pub mod transport;

pub use label::{Label, TeacherKind, UnknownTeacher};

/// Logs to stderr for every binary: `info`, with zenoh's chatter at `warn` and MuJoCo's at
/// `error` (its warnings are compile-time notes — a deprecated attribute in cheetah.xml — or
/// runtime ones `reed-envs` already turns into errors), unless `RUST_LOG` says otherwise.
///
/// A login that zenoh refused (a client or peer with no credentials or a wrong password) is
/// logged as a warning, `a login was refused`, whatever `RUST_LOG` says of zenoh: zenoh
/// itself says it only at `debug`, and a refused peer retries in silence ([`RefusedLogins`]).
pub fn init_logging() {
    use tracing_subscriber::prelude::*;
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info,zenoh=warn,mujoco=error"));
    let ansi = std::io::IsTerminal::is_terminal(&std::io::stderr());
    let fmt = tracing_subscriber::fmt::layer().with_writer(std::io::stderr).with_ansi(ansi).with_filter(filter);
    let _ = tracing_subscriber::registry().with(fmt).with(RefusedLogins::layer()).try_init();
}

/// Turns zenoh's `debug` line for a handshake its user-password check refused into one
/// `warn` of reed's (at most one every 10 s, with the count since the last): the learner's
/// log then says why a teacher or actor hears nothing. zenoh's line does not carry the
/// link's address.
#[derive(Default)]
pub struct RefusedLogins {
    state: std::sync::Mutex<(Option<std::time::Instant>, u64)>,
}

impl RefusedLogins {
    /// Where zenoh accepts (and refuses) a link's handshake.
    const TARGET: &'static str = "zenoh_transport::unicast::establishment";

    pub fn layer<S>() -> impl tracing_subscriber::Layer<S>
    where
        S: tracing::Subscriber + for<'a> tracing_subscriber::registry::LookupSpan<'a>,
    {
        use tracing_subscriber::Layer;
        RefusedLogins::default()
            .with_filter(tracing_subscriber::filter::Targets::new().with_target(Self::TARGET, tracing::Level::DEBUG))
    }

    /// zenoh's refusal, if `message` is one: its user-password extension failing on a
    /// handshake it received (not its own config being wrong, which fails the open itself).
    pub fn refusal(message: &str) -> Option<&str> {
        (message.contains("UsrPwd extension - Recv") && !message.contains("From config")).then_some(message)
    }
}

impl<S: tracing::Subscriber> tracing_subscriber::Layer<S> for RefusedLogins {
    fn on_event(&self, event: &tracing::Event<'_>, _ctx: tracing_subscriber::layer::Context<'_, S>) {
        struct Message(String);
        impl tracing::field::Visit for Message {
            fn record_debug(&mut self, field: &tracing::field::Field, value: &dyn std::fmt::Debug) {
                if field.name() == "message" {
                    self.0 = format!("{value:?}");
                }
            }
        }
        let mut m = Message(String::new());
        event.record(&mut m);
        let Some(why) = Self::refusal(&m.0) else { return };
        let mut state = self.state.lock().unwrap_or_else(|p| p.into_inner());
        state.1 += 1;
        if state.0.is_none_or(|at| at.elapsed() >= std::time::Duration::from_secs(10)) {
            let n = std::mem::take(&mut state.1);
            state.0 = Some(std::time::Instant::now());
            drop(state);
            tracing::warn!(
                target: "reed::trust",
                refused = n,
                "a login was refused (zenoh: {why}): a process without this run's credentials, or with a wrong password, tried to join"
            );
        }
    }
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

/// `4m05s` / `1h07m`, for ETAs and wall times in progress lines.
pub fn fmt_duration(secs: f64) -> String {
    let s = secs.max(0.0) as u64;
    if s >= 3600 { format!("{}h{:02}m", s / 3600, (s % 3600) / 60) } else { format!("{}m{:02}s", s / 60, s % 60) }
}
