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
