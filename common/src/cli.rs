//! How every binary's `main` ends: a user's error is a message, a bug is a panic.
//!
//! `fn main() -> anyhow::Result<()>` prints `Error: {:?}`, which is anyhow's report: the
//! message, `Caused by:` with every cause numbered (a cause that repeats its message printed
//! twice), and with `RUST_BACKTRACE=1` — set in many Rust users' shells — a stack backtrace
//! of where the error was made, for a typo in a flag. Instead each binary's `main` is
//!
//! ```ignore
//! fn main() -> std::process::ExitCode {
//!     reed_common::cli::exit(try_main())
//! }
//!
//! fn try_main() -> anyhow::Result<()> { /* what main was */ }
//! ```
//!
//! and a failure prints `error: <message>: <cause>: …` (a cause the message already says is
//! left out) on stderr and exits with 1, never with a backtrace. Panics are bugs and keep
//! Rust's own report, `RUST_BACKTRACE` included; clap's usage errors keep clap's report and
//! its exit code 2.

use std::error::Error;
use std::io::Write;
use std::process::ExitCode;

/// Ends `main`: success is exit code 0; an error is printed as [`message`] after `error: `
/// and is exit code 1 (a clap error in the chain prints as clap prints it, with its code).
pub fn exit<E: AsRef<dyn Error>>(result: Result<(), E>) -> ExitCode {
    let Err(e) = result else { return ExitCode::SUCCESS };
    let e = e.as_ref();
    if let Some(clap) = chain(e).find_map(|c| c.downcast_ref::<clap::Error>()) {
        let _ = clap.print();
        return ExitCode::from(u8::try_from(clap.exit_code()).unwrap_or(1));
    }
    // A closed stderr has nowhere to say it either; the exit code still does.
    let _ = writeln!(std::io::stderr().lock(), "error: {}", message(e));
    ExitCode::from(1)
}

/// An error and its causes as one message, `outer: inner: …`, without the causes that an
/// outer message already contains (a `#[error("config: {0}")]` with `#[from]` displays its
/// source and also returns it as the source). Never a backtrace.
pub fn message(e: &(dyn Error + 'static)) -> String {
    let mut parts: Vec<String> = Vec::new();
    for cause in chain(e) {
        let text = cause.to_string();
        let text = text.trim();
        if text.is_empty() || parts.iter().any(|p| p.contains(text)) {
            continue;
        }
        parts.push(text.to_string());
    }
    parts.join(": ")
}

fn chain<'a>(e: &'a (dyn Error + 'static)) -> impl Iterator<Item = &'a (dyn Error + 'static)> {
    std::iter::successors(Some(e), |&c| c.source())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `#[error("config: {0}")] Parse(#[from] Inner)`: displays its source and returns it.
    #[derive(Debug, thiserror::Error)]
    enum Outer {
        #[error("config: {0}")]
        Says(#[from] Inner),
        #[error("reading {path}")]
        Wraps { path: String, source: Inner },
    }

    #[derive(Debug, thiserror::Error)]
    #[error("unknown field `max_feedbak`")]
    struct Inner;

    #[test]
    fn a_cause_the_message_repeats_is_said_once() {
        assert_eq!(message(&Outer::Says(Inner)), "config: unknown field `max_feedbak`");
        let e = Outer::Wraps { path: "a.toml".into(), source: Inner };
        assert_eq!(message(&e), "reading a.toml: unknown field `max_feedbak`");
    }

    #[test]
    fn an_error_ends_with_code_1_and_success_with_0() {
        let err: Box<dyn Error> = Box::new(Inner);
        assert_eq!(exit(Err(err)), ExitCode::from(1));
        assert_eq!(exit(Ok::<(), Box<dyn Error>>(())), ExitCode::SUCCESS);
    }
}
