//! The exclusive lock on a run directory, and who holds it now: one learner per directory,
//! and a way for `reed-exp status` to tell a run in flight from one that stopped, without
//! touching the lock (a probe that took it, however briefly, could make a learner starting
//! at that moment refuse its own directory).
//!
//! On a cluster the run directory sits on a file system that several nodes share, and two
//! things the kernel does for one host are not given there: a process on another node is not
//! in this node's `/proc`, and some shared file systems (Lustre or GPFS mounted `localflock`,
//! NFS without a lock manager) do not carry `flock` between nodes. So the lock file names its
//! holder's host as well as its pid, and the holder touches it every [`HEARTBEAT`]: a lock
//! another node holds is respected while its heartbeat is fresh, and taken over once it has
//! been silent for [`STALE`] (the node died, or lost the file system, with the lock).

use std::fs::File;
use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::time::{Duration, SystemTime};

use crate::runlog::files;

/// How often a holder touches its lock file.
pub const HEARTBEAT: Duration = Duration::from_secs(10);
/// A lock another host holds whose file has not been touched for this long is its dead
/// holder's: six heartbeats missed (a node's clock may be a few seconds off another's).
pub const STALE: Duration = Duration::from_secs(60);

/// The exclusive lock on a run directory (`flock` on `<dir>/lock`, which holds the holder's
/// pid and host), held as long as this value lives; the kernel drops it when the process
/// dies, and the heartbeat stops with it.
#[derive(Debug)]
pub struct RunLock {
    _file: File,
    /// The heartbeat thread, and the sender whose drop ends it.
    heartbeat: Option<(mpsc::Sender<()>, std::thread::JoinHandle<()>)>,
}

impl Drop for RunLock {
    /// The heartbeat ends before the lock is let go: a lock taken again at once by this
    /// process (`--force` clears a run, then trains in it) never sees it beating.
    fn drop(&mut self) {
        if let Some((stop, thread)) = self.heartbeat.take() {
            drop(stop);
            let _ = thread.join();
        }
    }
}

/// Who holds a run directory: a process on this host or on another.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Holder {
    pub pid: u32,
    pub host: String,
}

impl std::fmt::Display for Holder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.host == this_host() {
            write!(f, "pid {}", self.pid)
        } else {
            write!(f, "pid {} on {}", self.pid, self.host)
        }
    }
}

/// Why a run directory could not be locked.
#[derive(Debug, thiserror::Error)]
pub enum LockError {
    #[error("{dir} is in use by another learner ({holder}); stop it, or use another run name")]
    Held { dir: PathBuf, holder: String },
    #[error(
        "{dir} is in use by a learner on {host} (pid {pid}, its lock touched {age_s} s ago); stop it, or wait {stale_s} s after its node died"
    )]
    HeldElsewhere { dir: PathBuf, host: String, pid: u32, age_s: u64, stale_s: u64 },
    #[error("locking {dir}: {source}")]
    Io { dir: PathBuf, source: std::io::Error },
}

/// This host's name, as the lock file records it (the kernel's hostname; `localhost` if
/// unreadable).
pub fn this_host() -> String {
    std::fs::read_to_string("/proc/sys/kernel/hostname")
        .map(|h| h.trim().to_string())
        .ok()
        .filter(|h| !h.is_empty())
        .unwrap_or_else(|| "localhost".into())
}

/// The lock file's `pid host` (a file from before hosts were recorded holds only the pid:
/// this host's).
fn parse(text: &str) -> Option<Holder> {
    let mut words = text.split_whitespace();
    let pid = words.next()?.parse().ok()?;
    let host = words.next().map_or_else(this_host, str::to_string);
    Some(Holder { pid, host })
}

/// How long ago the lock file was last touched (zero for a time in the future: a clock a
/// little ahead of this one).
fn age(path: &Path) -> Option<Duration> {
    let modified = std::fs::metadata(path).ok()?.modified().ok()?;
    Some(SystemTime::now().duration_since(modified).unwrap_or_default())
}

impl RunLock {
    pub fn acquire(dir: &Path) -> Result<RunLock, LockError> {
        let err = |source| LockError::Io { dir: dir.to_path_buf(), source };
        std::fs::create_dir_all(dir).map_err(err)?;
        let path = dir.join(files::LOCK);
        let mut file =
            std::fs::OpenOptions::new().read(true).write(true).create(true).truncate(false).open(&path).map_err(err)?;
        let mut text = String::new();
        // SAFETY: flock on a file descriptor this function owns.
        if unsafe { libc::flock(std::os::fd::AsRawFd::as_raw_fd(&file), libc::LOCK_EX | libc::LOCK_NB) } != 0 {
            let e = std::io::Error::last_os_error();
            if e.raw_os_error() == Some(libc::EWOULDBLOCK) {
                let _ = file.read_to_string(&mut text);
                let holder = parse(&text).map_or_else(|| "pid unknown".to_string(), |h| h.to_string());
                return Err(LockError::Held { dir: dir.to_path_buf(), holder });
            }
            return Err(err(e));
        }
        let _ = file.read_to_string(&mut text);
        let me = this_host();
        // The flock is this host's; a holder on another node may not show in it.
        if let Some(h) = parse(&text).filter(|h| h.host != me) {
            let age = age(&path).unwrap_or(STALE);
            if age < STALE {
                let (age_s, stale_s) = (age.as_secs(), STALE.as_secs());
                return Err(LockError::HeldElsewhere {
                    dir: dir.to_path_buf(),
                    host: h.host,
                    pid: h.pid,
                    age_s,
                    stale_s,
                });
            }
            tracing::warn!(
                "taking over {}: its holder, pid {} on {}, has not touched it for {} s (its node is gone)",
                dir.display(),
                h.pid,
                h.host,
                age.as_secs()
            );
        }
        file.set_len(0).map_err(err)?;
        use std::io::Seek;
        file.seek(std::io::SeekFrom::Start(0)).map_err(err)?;
        file.write_all(format!("{} {me}\n", std::process::id()).as_bytes()).map_err(err)?;
        file.sync_all().map_err(err)?;
        // Its own open of the file, not a duplicate of the locked descriptor: a `flock` is
        // let go only when every descriptor of its open file is closed.
        let beat = std::fs::OpenOptions::new().write(true).open(&path).map_err(err)?;
        let (stop, stopped) = mpsc::channel::<()>();
        let thread = std::thread::Builder::new()
            .name("run-lock-heartbeat".into())
            .spawn(move || {
                // Until the lock is dropped (the sender goes: `Disconnected`).
                while let Err(mpsc::RecvTimeoutError::Timeout) = stopped.recv_timeout(HEARTBEAT) {
                    if let Err(e) = beat.set_modified(SystemTime::now()) {
                        tracing::warn!("touching the run lock (its heartbeat): {e}");
                    }
                }
            })
            .map_err(err)?;
        Ok(RunLock { _file: file, heartbeat: Some((stop, thread)) })
    }
}

/// Who holds `dir`'s lock now, read without taking it. On this host: the process the lock
/// file names, if it is alive and has the lock file open (a [`RunLock`] keeps it open exactly
/// as long as it holds the lock; a learner that was refused the lock closes it at once and
/// never writes its pid). The file is matched by device and inode, so a run directory reached
/// through a symlink or a bind mount is the same. `None` for a run no one holds, one whose
/// holder died, and one whose holder this process cannot see: in another pid namespace (a
/// container beside this one), or another user's (`/proc/<pid>/fd` is closed to it). On
/// another host: its holder while the file's heartbeat is fresher than [`STALE`].
pub fn holder(dir: &Path) -> Option<Holder> {
    use std::os::unix::fs::MetadataExt;
    let path = dir.join(files::LOCK);
    let h = parse(&std::fs::read_to_string(&path).ok()?)?;
    if h.host != this_host() {
        return (age(&path)? < STALE).then_some(h);
    }
    let lock = std::fs::metadata(&path).ok()?;
    let open = std::fs::read_dir(format!("/proc/{}/fd", h.pid)).ok()?;
    // `metadata` follows each fd's link to the file it has open (deleted ones too).
    open.flatten()
        .any(|fd| std::fs::metadata(fd.path()).is_ok_and(|f| (f.dev(), f.ino()) == (lock.dev(), lock.ino())))
        .then_some(h)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("reed-run-lock-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn a_second_lock_on_a_run_directory_is_refused_naming_the_holder() {
        let d = scratch("lock");
        let held = RunLock::acquire(&d).unwrap();
        let err = RunLock::acquire(&d).expect_err("a second learner on the same directory");
        assert!(err.to_string().contains(&format!("pid {}", std::process::id())), "{err}");
        assert!(!err.to_string().contains(" on "), "this host's holder is named by its pid alone: {err}");
        drop(held);
        RunLock::acquire(&d).expect("free again once the holder is gone");
        std::fs::remove_dir_all(&d).ok();
    }

    #[test]
    fn the_holder_is_named_while_it_holds_the_lock_and_not_after() {
        let d = scratch("holder");
        assert_eq!(holder(&d), None, "no lock file");
        let held = RunLock::acquire(&d).unwrap();
        assert_eq!(holder(&d).map(|h| h.pid), Some(std::process::id()));
        // A second learner refused the lock leaves the holder named.
        RunLock::acquire(&d).expect_err("held");
        assert_eq!(holder(&d).map(|h| h.pid), Some(std::process::id()));
        drop(held);
        assert_eq!(holder(&d), None, "released: the pid is still in the file, the file no longer open");
        // A process of this user, alive, that does not have the file open, and one that is
        // gone, are not holders.
        let mut other = std::process::Command::new("sleep").arg("30").spawn().unwrap();
        std::fs::write(d.join(files::LOCK), format!("{}\n", other.id())).unwrap();
        assert_eq!(holder(&d), None);
        other.kill().unwrap();
        other.wait().unwrap();
        // Reached through a symlink, the held file is the same file.
        let held = RunLock::acquire(&d).unwrap();
        let link = d.with_extension("link");
        let _ = std::fs::remove_file(&link);
        std::os::unix::fs::symlink(&d, &link).unwrap();
        assert_eq!(holder(&link).map(|h| h.pid), Some(std::process::id()));
        drop(held);
        std::fs::remove_file(&link).unwrap();
        std::fs::write(d.join(files::LOCK), format!("{}\n", u32::MAX)).unwrap();
        assert_eq!(holder(&d), None);
        std::fs::write(d.join(files::LOCK), "not a pid").unwrap();
        assert_eq!(holder(&d), None);
        std::fs::remove_dir_all(&d).ok();
    }

    /// A lock file another node wrote: respected while its heartbeat is fresh, taken over
    /// once it is stale; the holder's own heartbeat keeps its file fresh.
    #[test]
    fn another_nodes_lock_is_respected_while_it_beats_and_taken_over_when_it_stops() {
        let d = scratch("node");
        let path = d.join(files::LOCK);
        std::fs::write(&path, "4242 node-b\n").unwrap();
        assert_eq!(holder(&d), Some(Holder { pid: 4242, host: "node-b".into() }));
        let err = RunLock::acquire(&d).expect_err("node-b's heartbeat is fresh");
        let text = err.to_string();
        assert!(text.contains("on node-b (pid 4242") && text.contains("wait 60 s"), "{text}");
        // Silent for longer than STALE: node-b is gone.
        let old = SystemTime::now() - STALE - Duration::from_secs(1);
        std::fs::File::options().write(true).open(&path).unwrap().set_modified(old).unwrap();
        assert_eq!(holder(&d), None, "a stale lock holds nothing");
        let held = RunLock::acquire(&d).expect("taken over");
        let written = std::fs::read_to_string(&path).unwrap();
        assert_eq!(written, format!("{} {}\n", std::process::id(), this_host()));
        assert!(age(&path).unwrap() < STALE, "taken with a fresh touch");
        drop(held);
        // A lock file from before hosts were recorded is this host's.
        assert_eq!(parse("17\n"), Some(Holder { pid: 17, host: this_host() }));
        std::fs::remove_dir_all(&d).ok();
    }

    #[test]
    fn the_heartbeat_touches_the_lock_file() {
        let d = scratch("beat");
        let path = d.join(files::LOCK);
        let held = RunLock::acquire(&d).unwrap();
        let old = SystemTime::now() - Duration::from_secs(3600);
        std::fs::File::options().write(true).open(&path).unwrap().set_modified(old).unwrap();
        let end = std::time::Instant::now() + HEARTBEAT * 3;
        while age(&path).unwrap() > Duration::from_secs(600) {
            assert!(std::time::Instant::now() < end, "no heartbeat in {:?}", HEARTBEAT * 3);
            std::thread::sleep(Duration::from_millis(200));
        }
        drop(held);
        std::fs::remove_dir_all(&d).ok();
    }
}
