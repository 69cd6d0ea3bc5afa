//! A user's mistake as `reed-actor` reports it, in a shell with `RUST_BACKTRACE=1`: one line
//! naming what was given, exit code 1, no backtrace.

use std::process::Command;

#[test]
fn eval_of_a_missing_run_is_one_message() {
    let out = Command::new(env!("CARGO_BIN_EXE_reed-actor"))
        .args(["eval", "--policy", "/nonexistent/run"])
        .env("RUST_BACKTRACE", "1")
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(err.starts_with("error: ") && err.contains("/nonexistent/run"), "{err}");
    assert!(!err.to_lowercase().contains("stack backtrace") && !err.contains("Caused by"), "{err}");
    assert!(!err.lines().any(|l| l.trim_start().starts_with("0:")), "a backtrace frame: {err}");
    assert_eq!(err.matches("No such file").count(), 1, "said once: {err}");
    assert_eq!(err.lines().count(), 1, "{err}");
}

/// T12 of the turn-3 audit: `--envs 100000000` aborted on allocation.
#[test]
fn too_many_envs_is_refused_before_anything_is_allocated() {
    let out = Command::new(env!("CARGO_BIN_EXE_reed-actor"))
        .args(["run", "--run", "r", "--task", "cheetah-run", "--id", "a0", "--envs", "100000000"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(err.contains("--envs 100000000: at most 4096"), "{err}");
}

/// An actor given another actor's credentials is told so at start (the learner's access
/// control would drop its puts without a word, and it would wait for ever).
#[test]
fn another_actors_credentials_are_refused_naming_both() {
    let dir = std::env::temp_dir().join(format!("reed-actor-creds-{}", std::process::id()));
    let keys = reed_common::keys::RunKeys::new("r").unwrap();
    let creds = reed_net::trust::write_run_credentials(&dir, &keys, &["a0".to_string()]).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_reed-actor"))
        .args(["run", "--run", "r", "--task", "cheetah-run", "--id", "a1", "--zenoh-config"])
        .arg(&creds.actors[0].1)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(err.contains("`actor-a0`") && err.contains("`actor-a1`"), "{err}");
    std::fs::remove_dir_all(&dir).ok();
}
