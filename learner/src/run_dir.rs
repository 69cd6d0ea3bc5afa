//! What a learner keeps in its run directory safe from a second learner, a crash, a power loss
//! and a flipped bit: the directory's lock (in `reed_common::run_lock`, where `reed-exp` reads
//! who holds it), fsync of files and directories, and the checkpoint's
//! manifest (SHA-256 and length of every file, written last, checked on resume).

use reed_common::runlog::files;
use std::fs::File;
use std::io::{Read, Write};
use std::path::Path;

use sha2::{Digest, Sha256};

pub use reed_common::run_lock::{LockError, RunLock};

/// What marks `dir` as holding a run already: its metrics or a checkpoint, those present.
pub fn previous_run(dir: &Path) -> Vec<&'static str> {
    [files::METRICS, files::CHECKPOINT, files::CHECKPOINT_OLD].into_iter().filter(|f| dir.join(f).exists()).collect()
}

/// Clears what a previous run left in `dir` (`--force`): its checkpoints, metrics, label
/// log and last ETA, so a fresh run may start there. Refused while a learner holds the
/// directory.
pub fn clear_previous_run(dir: &Path) -> Result<(), LockError> {
    let _lock = RunLock::acquire(dir)?;
    let err = |source| LockError::Io { dir: dir.to_path_buf(), source };
    for d in [files::CHECKPOINT, files::CHECKPOINT_OLD, "checkpoint.tmp"] {
        match std::fs::remove_dir_all(dir.join(d)) {
            Err(e) if e.kind() != std::io::ErrorKind::NotFound => return Err(err(e)),
            _ => {}
        }
    }
    for f in [files::METRICS, files::LABELS, files::ETA] {
        match std::fs::remove_file(dir.join(f)) {
            Err(e) if e.kind() != std::io::ErrorKind::NotFound => return Err(err(e)),
            _ => {}
        }
    }
    Ok(())
}

/// fsync of a path by name: a file written (and closed) by someone else's writer, or a
/// directory, which makes the renames and creations inside it durable.
pub fn sync(path: &Path) -> std::io::Result<()> {
    File::open(path)?.sync_all()
}

pub const MANIFEST: &str = "MANIFEST";

fn digest(path: &Path) -> std::io::Result<(String, u64)> {
    let mut f = File::open(path)?;
    let (mut hasher, mut buf, mut len) = (Sha256::new(), vec![0u8; 1 << 20], 0u64);
    loop {
        let n = f.read(&mut buf)?;
        if n == 0 {
            break;
        }
        hasher.update(&buf[..n]);
        len += n as u64;
    }
    let hex: String = hasher.finalize().iter().map(|b| format!("{b:02x}")).collect();
    Ok((hex, len))
}

/// Writes `dir/MANIFEST`: `<sha256> <bytes> <name>` for each of `files`, read back from disk
/// (so it vouches for what the filesystem returns), then fsyncs it.
pub fn write_manifest(dir: &Path, files: &[&str]) -> std::io::Result<()> {
    let mut text = String::new();
    for name in files {
        let (hex, len) = digest(&dir.join(name))?;
        text += &format!("{hex} {len} {name}\n");
    }
    let path = dir.join(MANIFEST);
    let mut f = File::create(&path)?;
    f.write_all(text.as_bytes())?;
    f.sync_all()
}

/// What [`verify_manifest`] found.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Manifest {
    /// Every file listed is there with its length and digest.
    Verified,
    /// No manifest: a checkpoint written before reed wrote them.
    Absent,
}

/// Why a checkpoint's files are not what its manifest vouches for.
#[derive(Debug, thiserror::Error)]
pub enum ManifestError {
    #[error("reading {MANIFEST}: {0}")]
    Read(#[source] std::io::Error),
    #[error("{MANIFEST}: malformed line {0:?}")]
    Malformed(String),
    #[error("{MANIFEST}: names a file outside the checkpoint: {0:?}")]
    Outside(String),
    #[error("{name}: {source}")]
    File { name: String, source: std::io::Error },
    #[error("{name} is {got} bytes, the manifest says {want}")]
    Length { name: String, got: u64, want: u64 },
    #[error("{0} does not match its SHA-256 in the manifest (corrupted)")]
    Digest(String),
    #[error("{MANIFEST} lists no file")]
    Empty,
}

/// Checks every file `dir/MANIFEST` lists; the first mismatch, naming the file, is the error.
pub fn verify_manifest(dir: &Path) -> Result<Manifest, ManifestError> {
    let text = match std::fs::read_to_string(dir.join(MANIFEST)) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Manifest::Absent),
        Err(e) => return Err(ManifestError::Read(e)),
    };
    let mut listed = 0;
    for line in text.lines() {
        let mut parts = line.splitn(3, ' ');
        let (Some(hex), Some(len), Some(name)) = (parts.next(), parts.next(), parts.next()) else {
            return Err(ManifestError::Malformed(line.to_string()));
        };
        let want: u64 = len.parse().map_err(|_| ManifestError::Malformed(line.to_string()))?;
        if name.contains('/') || name.contains("..") {
            return Err(ManifestError::Outside(name.to_string()));
        }
        let (got_hex, got) =
            digest(&dir.join(name)).map_err(|source| ManifestError::File { name: name.to_string(), source })?;
        if got != want {
            return Err(ManifestError::Length { name: name.to_string(), got, want });
        }
        if got_hex != hex {
            return Err(ManifestError::Digest(name.to_string()));
        }
        listed += 1;
    }
    if listed == 0 {
        return Err(ManifestError::Empty);
    }
    Ok(Manifest::Verified)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::PathBuf;

    fn scratch(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("reed-run-dir-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn a_cleared_directory_keeps_nothing_of_the_previous_run_but_what_is_not_its_state() {
        let d = scratch("clear");
        for f in [files::METRICS, files::LABELS, files::ETA, files::CONFIG] {
            std::fs::write(d.join(f), "x").unwrap();
        }
        std::fs::create_dir_all(d.join(files::CHECKPOINT)).unwrap();
        assert_eq!(previous_run(&d), [files::METRICS, files::CHECKPOINT]);
        clear_previous_run(&d).unwrap();
        assert!(previous_run(&d).is_empty());
        for f in [files::LABELS, files::ETA] {
            assert!(!d.join(f).exists(), "{f} left");
        }
        // The config is written again by the fresh run; it is not cleared.
        assert!(d.join(files::CONFIG).exists());
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn the_manifest_catches_a_flipped_byte_a_truncation_and_trailing_junk() {
        let d = scratch("manifest");
        std::fs::write(d.join("a.bin"), vec![7u8; 5000]).unwrap();
        std::fs::write(d.join("b.bin"), b"state").unwrap();
        assert_eq!(verify_manifest(&d).unwrap(), Manifest::Absent);
        write_manifest(&d, &["a.bin", "b.bin"]).unwrap();
        assert_eq!(verify_manifest(&d).unwrap(), Manifest::Verified);
        let mut bytes = std::fs::read(d.join("a.bin")).unwrap();
        bytes[2500] ^= 0x10;
        std::fs::write(d.join("a.bin"), &bytes).unwrap();
        let e = verify_manifest(&d).unwrap_err();
        assert!(matches!(&e, ManifestError::Digest(n) if n == "a.bin"), "{e}");
        bytes[2500] ^= 0x10;
        std::fs::write(d.join("a.bin"), &bytes[..4000]).unwrap();
        assert!(matches!(verify_manifest(&d).unwrap_err(), ManifestError::Length { got: 4000, want: 5000, .. }));
        std::fs::write(d.join("a.bin"), &bytes).unwrap();
        std::fs::write(d.join("b.bin"), b"state+junk").unwrap();
        assert!(matches!(verify_manifest(&d).unwrap_err(), ManifestError::Length { name, .. } if name == "b.bin"));
        std::fs::remove_dir_all(&d).ok();
    }
}
