//! T8 of the turn-3 audit: the disk fills while a checkpoint is written. The run stops with
//! an error naming the file and the cause, exit code 1 — not libtorch's SIGABRT — and the
//! half-written checkpoint is gone again. (A small tmpfs is the full disk: skipped where this
//! process may not mount one.)

use std::process::Command;

#[test]
fn a_disk_that_fills_during_a_checkpoint_stops_the_run_with_the_reason() {
    let dir = std::env::temp_dir().join(format!("reed-full-disk-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let mounted = Command::new("mount").args(["-t", "tmpfs", "-o", "size=1m", "tmpfs"]).arg(&dir).status();
    if !mounted.is_ok_and(|s| s.success()) {
        eprintln!("cannot mount a tmpfs here: skipped");
        return;
    }
    // All but 96 KiB taken: room for the run's config and metrics, not for a checkpoint.
    let free = || {
        let out = Command::new("df").args(["--output=avail", "-B1"]).arg(&dir).output().unwrap();
        String::from_utf8_lossy(&out.stdout).lines().nth(1).unwrap().trim().parse::<u64>().unwrap()
    };
    std::fs::write(dir.join("filler"), vec![0u8; (free() - (96 << 10)) as usize]).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_reed-local"))
        .args(["train", "--preset", "tiny/cheetah-run/sac", "--runs-dir"])
        .arg(&dir)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    let leftover = std::fs::read_dir(dir.join("tiny-cheetah-run-sac"))
        .map(|d| d.filter_map(|e| e.ok()).map(|e| e.file_name().to_string_lossy().into_owned()).collect::<Vec<_>>());
    let _ = Command::new("umount").arg(&dir).status();
    eprintln!("{err}");
    assert_eq!(out.status.code(), Some(1), "not a clean exit: {:?}\n{err}", out.status);
    assert!(err.contains("No space left on device") && err.contains("checkpoint"), "{err}");
    let leftover = leftover.unwrap();
    assert!(!leftover.iter().any(|f| f == "checkpoint.tmp"), "the half-written checkpoint stays: {leftover:?}");
}
