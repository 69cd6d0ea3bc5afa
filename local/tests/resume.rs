//! A stopped `reed-local train` goes on from its checkpoint: SIGKILL two feedback rounds
//! after it, `--resume`, and the run finishes with every evaluation once and exactly its
//! label budget, no query's labels twice in the log.

use std::process::Command;
use std::time::{Duration, Instant};

fn lines(path: &std::path::Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(path).unwrap_or_default().lines().filter_map(|l| serde_json::from_str(l).ok()).collect()
}

const BIN: &str = env!("CARGO_BIN_EXE_reed-local");

/// A point-mass PEBBLE run in a scratch directory: `(scratch, runs/r, train's arguments)`.
fn point_mass_run(tag: &str) -> (std::path::PathBuf, std::path::PathBuf, Vec<String>) {
    let config = concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/configs/point-mass-pebble.toml");
    let dir = std::env::temp_dir().join(format!("reed-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let run = dir.join("r");
    let args = ["train", "--config", config, "--name", "r", "--runs-dir", dir.to_str().unwrap()];
    (dir.clone(), run, args.map(String::from).to_vec())
}

/// Starts the run and SIGKILLs it once `ready(run dir)` holds (within two minutes).
fn kill_when(args: &[String], run: &std::path::Path, ready: impl Fn(&std::path::Path) -> bool) {
    let mut child = Command::new(BIN).args(args).stderr(std::process::Stdio::null()).spawn().unwrap();
    let end = Instant::now() + Duration::from_secs(120);
    while !ready(run) {
        assert!(Instant::now() < end && child.try_wait().unwrap().is_none(), "the run ended before it was killed");
        std::thread::sleep(Duration::from_millis(5));
    }
    child.kill().unwrap();
    child.wait().unwrap();
}

fn labelled(run: &std::path::Path) -> usize {
    std::fs::read_to_string(run.join("labels.log")).map_or(0, |t| t.lines().count())
}

#[test]
fn a_killed_run_resumes_from_its_checkpoint_and_finishes_exactly() {
    let (dir, run, args) = point_mass_run("resume");
    // Killed after two rounds were answered past the checkpoint (step 1000): their labels
    // and metrics are on disk, and the resume must make them again, not twice.
    kill_when(&args, &run, |r| r.join("checkpoint/state.bin").exists() && labelled(r) >= 20);
    let evals_before: Vec<u64> = lines(&run.join("metrics.jsonl"))
        .iter()
        .filter(|v| v["kind"] == "eval")
        .map(|v| v["step"].as_u64().unwrap())
        .collect();
    assert!(evals_before.last().is_some_and(|&s| s < 3000), "stopped mid-run: {evals_before:?}");

    let out = Command::new(BIN).args(&args).arg("--resume").output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let metrics = lines(&run.join("metrics.jsonl"));
    let evals: Vec<u64> = metrics.iter().filter(|v| v["kind"] == "eval").map(|v| v["step"].as_u64().unwrap()).collect();
    assert_eq!(evals, [1000, 2000, 3000], "every evaluation once");
    assert_eq!(metrics.iter().filter(|v| v["kind"] == "resume").count(), 1);
    let labels = lines(&run.join("labels.log"));
    let mut seen = std::collections::BTreeSet::new();
    for l in &labels {
        assert!(seen.insert((l["query"].as_u64(), l["pair"].as_u64())), "a label asked twice: {l}");
    }
    assert_eq!(labels.len(), 25, "exactly the budget");
    assert!(!run.join("checkpoint").exists(), "a finished run drops its checkpoint");
    assert!(run.join("reward_model.pt").exists());
    std::fs::remove_dir_all(&dir).ok();
}

/// A checkpoint is trusted only as far as its manifest vouches: a flipped byte is refused,
/// naming the file; a second learner on the run directory is refused, naming the first's pid;
/// a torn last line of `labels.log` is cut before the resumed run appends to it.
#[test]
fn a_corrupted_checkpoint_a_second_learner_and_a_torn_label_log_are_caught() {
    let (dir, run, args) = point_mass_run("resume-guard");
    kill_when(&args, &run, |r| r.join("checkpoint/MANIFEST").exists() && labelled(r) >= 10);
    let end = Instant::now() + Duration::from_secs(120);

    // One flipped byte in the networks' file.
    let models = run.join("checkpoint/models.pt");
    let mut bytes = std::fs::read(&models).unwrap();
    let at = bytes.len() / 2;
    bytes[at] ^= 0x01;
    std::fs::write(&models, &bytes).unwrap();
    let out = Command::new(BIN).args(&args).arg("--resume").output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "resumed from a corrupted checkpoint");
    assert!(stderr.contains("models.pt") && stderr.contains("SHA-256"), "{stderr}");
    bytes[at] ^= 0x01;
    std::fs::write(&models, &bytes).unwrap();

    // A torn record at the end of the label log (a crash mid-write).
    let log = run.join("labels.log");
    let mut text = std::fs::read_to_string(&log).unwrap();
    text.push_str("{\"query\":9,\"step\":");
    std::fs::write(&log, &text).unwrap();

    let mut first = Command::new(BIN).args(&args).arg("--resume").stderr(std::process::Stdio::null()).spawn().unwrap();
    while !lines(&run.join("metrics.jsonl")).iter().any(|v| v["kind"] == "resume_build") {
        assert!(Instant::now() < end && first.try_wait().unwrap().is_none(), "the resumed run did not start");
        std::thread::sleep(Duration::from_millis(5));
    }
    let second = Command::new(BIN).args(&args).arg("--resume").output().unwrap();
    let stderr = String::from_utf8_lossy(&second.stderr);
    assert!(!second.status.success(), "a second learner ran on the same directory");
    assert!(stderr.contains(&format!("in use by another learner (pid {})", first.id())), "{stderr}");

    assert!(first.wait().unwrap().success(), "the resumed run failed");
    let text = std::fs::read_to_string(&log).unwrap();
    assert!(text.ends_with('\n'));
    for l in text.lines() {
        serde_json::from_str::<serde_json::Value>(l).unwrap_or_else(|e| panic!("a torn or joined line {l:?}: {e}"));
    }
    assert_eq!(text.lines().count(), 25, "exactly the budget");
    std::fs::remove_dir_all(&dir).ok();
}

/// A fresh run into a directory that holds a run is refused (it would truncate that run's
/// metrics and mix label logs); `--force` starts it over, with nothing of the old run left.
#[test]
fn a_fresh_run_over_a_finished_one_is_refused_unless_forced() {
    let (dir, run, args) = point_mass_run("force");
    let first = Command::new(BIN).args(&args).output().unwrap();
    assert!(first.status.success(), "{}", String::from_utf8_lossy(&first.stderr));
    let metrics = std::fs::read(run.join("metrics.jsonl")).unwrap();

    let again = Command::new(BIN).args(&args).output().unwrap();
    let stderr = String::from_utf8_lossy(&again.stderr);
    assert!(!again.status.success(), "a second fresh run over the first");
    assert!(stderr.contains("holds a run already") && stderr.contains("--force"), "{stderr}");
    assert_eq!(std::fs::read(run.join("metrics.jsonl")).unwrap(), metrics, "the refused run touched the metrics");

    let forced = Command::new(BIN).args(&args).arg("--force").output().unwrap();
    assert!(forced.status.success(), "{}", String::from_utf8_lossy(&forced.stderr));
    let log = std::fs::read_to_string(run.join("labels.log")).unwrap();
    assert_eq!(log.lines().count(), 25, "one run's labels, not two runs'");
    let starts = lines(&run.join("metrics.jsonl")).iter().filter(|v| v["kind"] == "start").count();
    assert_eq!(starts, 1, "one run's metrics");
    std::fs::remove_dir_all(&dir).ok();
}

/// SIGTERM (Slurm's, at a requeue or before a time limit) stops a run where it is, resumably:
/// it writes its checkpoint at that step and exits 3; `--resume` finishes it with every
/// evaluation once and exactly its label budget, and it is the same run as one told
/// `--stop-at` that step (`scripts/same_run.py`).
#[test]
fn sigterm_checkpoints_where_the_run_is_and_it_resumes_as_a_stop_at_that_step_does() {
    let (dir, run, args) = point_mass_run("sigterm");
    let mut child = Command::new(BIN).args(&args).stderr(std::process::Stdio::piped()).spawn().unwrap();
    let end = Instant::now() + Duration::from_secs(120);
    while !run.join("checkpoint/state.bin").exists() {
        assert!(Instant::now() < end && child.try_wait().unwrap().is_none(), "the run ended before SIGTERM");
        std::thread::sleep(Duration::from_millis(5));
    }
    assert!(Command::new("kill").args(["-TERM", &child.id().to_string()]).status().unwrap().success());
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(3), "{stderr}");
    let line = stderr.lines().find(|l| l.contains("stopped at step")).unwrap_or_else(|| panic!("{stderr}"));
    assert!(line.contains("(a signal asked): its checkpoint is written"), "{line}");
    let step: u64 = line.split("stopped at step ").nth(1).unwrap().split(' ').next().unwrap().parse().unwrap();
    assert!((1000..3000).contains(&step), "stopped mid-run: {line}");
    let resumed = Command::new(BIN).args(&args).arg("--resume").output().unwrap();
    assert!(resumed.status.success(), "{}", String::from_utf8_lossy(&resumed.stderr));
    let metrics = lines(&run.join("metrics.jsonl"));
    let evals: Vec<u64> = metrics.iter().filter(|v| v["kind"] == "eval").map(|v| v["step"].as_u64().unwrap()).collect();
    assert_eq!(evals, [1000, 2000, 3000], "every evaluation once");
    let resume: Vec<u64> =
        metrics.iter().filter(|v| v["kind"] == "resume").map(|v| v["step"].as_u64().unwrap()).collect();
    assert_eq!(resume, [step], "resumed at the step it stopped");
    assert_eq!(labelled(&run), 25, "exactly the budget");

    // The same run, stopped at that step by --stop-at.
    let twin_dir = dir.join("twin");
    let mut twin_args = args.clone();
    let at = twin_args.iter().position(|a| a == "--runs-dir").unwrap() + 1;
    twin_args[at] = twin_dir.display().to_string();
    let stopped = Command::new(BIN).args(&twin_args).args(["--stop-at", &step.to_string()]).output().unwrap();
    assert_eq!(stopped.status.code(), Some(3), "{}", String::from_utf8_lossy(&stopped.stderr));
    // A stopped run keeps its last progress line's estimate (`eta.json`, what `reed-exp
    // status` reads of a run in flight); a finished run has none.
    let eta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(twin_dir.join("r/eta.json")).unwrap()).unwrap();
    assert!(eta["step"].as_u64().unwrap() <= step && eta["total_steps"] == 3000, "{eta}");
    assert!(eta["remaining_s"].as_f64().unwrap() > 0.0 && eta["pace"].as_f64().unwrap() > 0.0, "{eta}");
    let resumed = Command::new(BIN).args(&twin_args).arg("--resume").output().unwrap();
    assert!(resumed.status.success(), "{}", String::from_utf8_lossy(&resumed.stderr));
    assert!(!twin_dir.join("r/eta.json").exists() && !run.join("eta.json").exists());
    let same = Command::new("python3")
        .arg(concat!(env!("CARGO_MANIFEST_DIR"), "/../scripts/same_run.py"))
        .arg(&run)
        .arg(twin_dir.join("r"))
        .output()
        .unwrap();
    assert!(same.status.success(), "{}", String::from_utf8_lossy(&same.stdout));
    std::fs::remove_dir_all(&dir).ok();
}
