//! The exclusive lock on a run directory, and who holds it now: one learner per directory,
//! and a way for `reed-exp status` to tell a run in flight from one that stopped, without
//! touching the lock (a probe that took it, however briefly, could make a learner starting
//! at that moment refuse its own directory).

use std::fs::File;
use std::io::{Read, Write};
use std::path::{Path, PathBuf};

use crate::runlog::files;

/// The exclusive lock on a run directory (`flock` on `<dir>/lock`, which holds the holder's
/// pid), held as long as this value lives; the kernel drops it when the process dies.
#[derive(Debug)]
pub struct RunLock {
    _file: File,
}

/// Why a run directory could not be locked.
#[derive(Debug, thiserror::Error)]
pub enum LockError {
    #[error("{dir} is in use by another learner (pid {pid}); stop it, or use another run name")]
    Held { dir: PathBuf, pid: String },
    #[error("locking {dir}: {source}")]
    Io { dir: PathBuf, source: std::io::Error },
}

impl RunLock {
    pub fn acquire(dir: &Path) -> Result<RunLock, LockError> {
        let err = |source| LockError::Io { dir: dir.to_path_buf(), source };
        std::fs::create_dir_all(dir).map_err(err)?;
        let path = dir.join(files::LOCK);
        let mut file =
            std::fs::OpenOptions::new().read(true).write(true).create(true).truncate(false).open(&path).map_err(err)?;
        // SAFETY: flock on a file descriptor this function owns.
        if unsafe { libc::flock(std::os::fd::AsRawFd::as_raw_fd(&file), libc::LOCK_EX | libc::LOCK_NB) } != 0 {
            let e = std::io::Error::last_os_error();
            if e.raw_os_error() == Some(libc::EWOULDBLOCK) {
                let mut pid = String::new();
                let _ = file.read_to_string(&mut pid);
                let pid = if pid.trim().is_empty() { "unknown".to_string() } else { pid.trim().to_string() };
                return Err(LockError::Held { dir: dir.to_path_buf(), pid });
            }
            return Err(err(e));
        }
        file.set_len(0).map_err(err)?;
        file.write_all(format!("{}\n", std::process::id()).as_bytes()).map_err(err)?;
        Ok(RunLock { _file: file })
    }
}

/// The pid of the process that holds `dir`'s lock now, read without taking it: the pid the
/// lock file names, if that process is alive and has the lock file open (a [`RunLock`] keeps
/// it open exactly as long as it holds the lock; a learner that was refused the lock closes
/// it at once and never writes its pid). The file is matched by device and inode, so a run
/// directory reached through a symlink or a bind mount is the same. `None` for a run no one
/// holds, one whose holder died, and one whose holder this process cannot see: in another
/// pid namespace (a container beside this one), or another user's (`/proc/<pid>/fd` is
/// closed to it).
pub fn holder(dir: &Path) -> Option<u32> {
    use std::os::unix::fs::MetadataExt;
    let path = dir.join(files::LOCK);
    let pid: u32 = std::fs::read_to_string(&path).ok()?.trim().parse().ok()?;
    let lock = std::fs::metadata(&path).ok()?;
    let open = std::fs::read_dir(format!("/proc/{pid}/fd")).ok()?;
    // `metadata` follows each fd's link to the file it has open (deleted ones too).
    open.flatten()
        .any(|fd| std::fs::metadata(fd.path()).is_ok_and(|f| (f.dev(), f.ino()) == (lock.dev(), lock.ino())))
        .then_some(pid)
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
        drop(held);
        RunLock::acquire(&d).expect("free again once the holder is gone");
        std::fs::remove_dir_all(&d).ok();
    }

    #[test]
    fn the_holder_is_named_while_it_holds_the_lock_and_not_after() {
        let d = scratch("holder");
        assert_eq!(holder(&d), None, "no lock file");
        let held = RunLock::acquire(&d).unwrap();
        assert_eq!(holder(&d), Some(std::process::id()));
        // A second learner refused the lock leaves the holder named.
        RunLock::acquire(&d).expect_err("held");
        assert_eq!(holder(&d), Some(std::process::id()));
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
        assert_eq!(holder(&link), Some(std::process::id()));
        drop(held);
        std::fs::remove_file(&link).unwrap();
        std::fs::write(d.join(files::LOCK), format!("{}\n", u32::MAX)).unwrap();
        assert_eq!(holder(&d), None);
        std::fs::write(d.join(files::LOCK), "not a pid").unwrap();
        assert_eq!(holder(&d), None);
        std::fs::remove_dir_all(&d).ok();
    }
}
