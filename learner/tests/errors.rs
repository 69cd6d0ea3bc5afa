//! A user's mistake as `reed-learner` reports it, in a shell with `RUST_BACKTRACE=1` (common
//! among Rust users): one message naming the flag or the file and line it came from, with a
//! suggestion for a mistyped key, exit code 1, and no backtrace (those are for bugs).

use std::process::{Command, Output};

fn learner(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_reed-learner")).args(args).env("RUST_BACKTRACE", "1").output().unwrap()
}

/// stderr of a failed run, checked for what every user error must be.
fn user_error(out: &Output) -> String {
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(err.starts_with("error: "), "{err}");
    assert!(!err.to_lowercase().contains("stack backtrace") && !err.contains("Caused by"), "{err}");
    assert!(!err.lines().any(|l| l.trim_start().starts_with("0:")), "a backtrace frame: {err}");
    err
}

#[test]
fn a_mistyped_set_names_the_flag_and_what_was_meant() {
    let out = learner(&[
        "resolve",
        "--preset",
        "tiny/walker-walk/reed-contrastive/50/oracle",
        "--set",
        "pebble.max_feedbak=30",
    ]);
    let err = user_error(&out);
    assert!(err.contains("--set pebble.max_feedbak=30") && err.contains("did you mean `max_feedback`?"), "{err}");
    assert!(!err.contains("line") && !err.contains("column"), "a line of TOML reed generated: {err}");
    assert_eq!(err.matches("max_feedbak`").count(), 1, "said once: {err}");
    assert!(out.stdout.is_empty());
}

#[test]
fn a_mistyped_config_file_names_the_file_and_its_line() {
    let dir = std::env::temp_dir().join(format!("reed-learner-errors-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let out = learner(&["preset", "tiny/walker-walk/reed-contrastive/50/oracle"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8(out.stdout).unwrap();
    let line = 1 + text.lines().position(|l| l.starts_with("max_feedback =")).expect("the preset has max_feedback");
    let path = dir.join("walker.toml");
    std::fs::write(&path, text.replacen("max_feedback =", "max_feedbak =", 1)).unwrap();
    let err = user_error(&learner(&["resolve", "--config", path.to_str().unwrap()]));
    assert!(err.contains(&format!("{}:{line}:1: ", path.display())), "{err}");
    assert!(err.contains("did you mean `max_feedback`?"), "{err}");
    assert_eq!(err.matches("max_feedbak`").count(), 1, "said once: {err}");
    let err = user_error(&learner(&["resolve", "--config", dir.join("absent.toml").to_str().unwrap()]));
    assert_eq!(err.matches("No such file").count(), 1, "said once: {err}");
    assert_eq!(err.lines().count(), 1, "{err}");
    std::fs::remove_dir_all(&dir).ok();
}

/// Usage errors stay clap's: its message and exit code 2.
#[test]
fn a_usage_error_is_clap_s() {
    let out = learner(&["resolve", "--bogus"]);
    assert_eq!(out.status.code(), Some(2), "{}", String::from_utf8_lossy(&out.stderr));
}
