//! A run asked to stop by a signal: SIGTERM (Slurm's warning before a time limit, a
//! requeue, a preemption, `scancel`, `kill`) or SIGINT (Ctrl-C) sets a flag the run polls
//! between steps, so it can write its checkpoint and exit. A second Ctrl-C, while that
//! checkpoint is being written, ends the process at once (exit 1); a second SIGTERM does
//! not: Slurm signals every process of a job and a wrapper may pass the signal on as well,
//! and a run must not lose its checkpoint to the echo (Slurm's SIGKILL after `KillWait` is
//! the hard stop).

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

/// Set once SIGTERM or SIGINT arrived.
#[derive(Debug, Clone)]
pub struct StopSignal(Arc<AtomicBool>);

impl StopSignal {
    /// Installs the handlers (for the whole process: call once, in a binary's `main`).
    pub fn install() -> std::io::Result<StopSignal> {
        let flag = Arc::new(AtomicBool::new(false));
        // Registered first, so it sees the flag before this signal sets it: a second
        // Ctrl-C finds it set and exits.
        signal_hook::flag::register_conditional_shutdown(signal_hook::consts::SIGINT, 1, flag.clone())?;
        for sig in [signal_hook::consts::SIGTERM, signal_hook::consts::SIGINT] {
            signal_hook::flag::register(sig, flag.clone())?;
        }
        Ok(StopSignal(flag))
    }

    /// Whether a stop was asked for.
    pub fn raised(&self) -> bool {
        self.0.load(Ordering::Relaxed)
    }

    /// A flag no signal sets (a run that stops only at its end, or at a step).
    pub fn never() -> StopSignal {
        StopSignal(Arc::new(AtomicBool::new(false)))
    }
}

/// Sends SIGTERM to `pid` (a child asked to stop, as a signal to this process asked it).
pub fn terminate(pid: u32) -> std::io::Result<()> {
    let pid = libc::pid_t::try_from(pid).map_err(|_| std::io::Error::other("pid out of range"))?;
    // SAFETY: kill(2) with a pid and a signal number; no memory is involved.
    if unsafe { libc::kill(pid, libc::SIGTERM) } == 0 { Ok(()) } else { Err(std::io::Error::last_os_error()) }
}
