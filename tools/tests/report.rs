//! `reed-report report` on run directories as they lie: archived runs' gzipped metrics, a run
//! directory named by itself, and a directory that holds no run.

use std::path::{Path, PathBuf};
use std::process::Command;

use reed_tools::report::collect;

fn archive(matrix: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../bench/archive/runs").join(matrix)
}

/// `reed-report report ARGS...` (no --out: nothing written): success, stdout, stderr.
fn report(args: &[&Path]) -> (bool, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_reed-report")).arg("report").args(args).output().unwrap();
    (out.status.success(), String::from_utf8_lossy(&out.stdout).into(), String::from_utf8_lossy(&out.stderr).into())
}

/// A scratch directory of this test's own.
fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("reed-report-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// A copy of an archived run (its config and gzipped metrics) into `into`.
fn copy_run(run: &Path, into: &Path) -> PathBuf {
    let to = into.join(run.file_name().unwrap());
    std::fs::create_dir_all(&to).unwrap();
    for f in ["config.toml", "metrics.jsonl.gz"] {
        std::fs::copy(run.join(f), to.join(f)).unwrap();
    }
    to
}

#[test]
fn gzipped_metrics_are_read_where_the_plain_file_is_absent() {
    let sac = archive("long").join("long-walker-walk-sac-s0");
    assert!(!sac.join("metrics.jsonl").exists() && sac.join("metrics.jsonl.gz").exists());
    let curve = reed_tools::curves::read_run(&sac).unwrap();
    assert_eq!((curve.points.len(), curve.points[0].0, curve.points.last().unwrap().0), (20, 5000, 100_000));
    // The rest of a run's metrics (commit, diagnostics) come from the gzipped file too.
    let pebble = archive("long").join("long-walker-walk-pebble-100-oracle-s0");
    let c = collect(std::slice::from_ref(&pebble)).unwrap();
    assert_eq!(c.runs.len(), 1);
    let r = &c.runs[0];
    assert_eq!(r.commit.as_deref(), Some("af23611107b4"));
    assert!(r.diagnostics.heldout_accuracy.is_some() && r.diagnostics.reward_true_corr.is_some(), "{r:?}");
    // A directory with neither file: the error names the plain file and the missing .gz.
    let dir = scratch("no-metrics");
    let err = reed_tools::curves::read_run(&dir).unwrap_err().to_string();
    assert!(err.contains("metrics.jsonl") && err.contains("no metrics.jsonl.gz"), "{err}");
    std::fs::remove_dir_all(dir).ok();
}

#[test]
fn the_long_archive_is_reported_as_it_lies() {
    let (ok, out, err) = report(&[&archive("long")]);
    assert!(ok, "{err}");
    assert!(err.contains("no --out: tables only"), "{err}");
    assert!(
        out.contains(
            "| walker-walk | 100 | oracle | 0.48 [0.38, 0.58] (5) | 0.60 [0.46, 0.75] (5) | **0.80 [0.68, 0.94] (5)** |"
        ),
        "{out}"
    );
    // The headline, under the rule: complete separation over 5 + 5 seeds gives p = 2/252.
    let row = out
        .lines()
        .find(|l| l.starts_with("| walker-walk | 100 | oracle | PEBBLE +Contrast. | PEBBLE |"))
        .unwrap_or_else(|| panic!("{out}"));
    assert!(row.contains("| +0.33 [+0.21, +0.45] | 0.008 |") && row.contains("| REED ahead |"), "{row}");
    let simsiam = out
        .lines()
        .find(|l| l.starts_with("| walker-walk | 100 | oracle | PEBBLE +SimSiam | PEBBLE |"))
        .unwrap_or_else(|| panic!("{out}"));
    assert!(simsiam.contains("| +0.13 [-0.03, +0.26] |") && simsiam.contains("no difference shown"), "{simsiam}");
}

#[test]
fn a_run_directory_named_by_itself_is_reported() {
    let long = archive("long");
    // By itself: a cell of one run.
    let sac = long.join("long-walker-walk-sac-s0");
    let c = collect(std::slice::from_ref(&sac)).unwrap();
    assert_eq!(c.runs.iter().map(|r| r.name.as_str()).collect::<Vec<_>>(), ["long-walker-walk-sac-s0"]);
    let (ok, out, err) = report(&[&sac]);
    assert!(ok, "{err}");
    assert!(out.contains("| walker-walk · true reward | sac | 1 | 1.00 | n<3: no interval |"), "{out}");
    // Beside a directory of runs: it joins its cell (PEBBLE's fifth seed, alone in another
    // directory, makes the cell 5 seeds).
    let dir = scratch("alone");
    let (matrix, alone) = (dir.join("matrix"), dir.join("alone"));
    let mut runs: Vec<PathBuf> = std::fs::read_dir(&long).unwrap().map(|e| e.unwrap().path()).collect();
    runs.sort();
    let mut last_pebble = None;
    for run in runs.iter().filter(|r| r.join("config.toml").exists()) {
        let name = run.file_name().unwrap().to_string_lossy();
        if name == "long-walker-walk-pebble-100-oracle-s4" {
            last_pebble = Some(copy_run(run, &alone));
        } else if name.contains("-sac-") || name.contains("-pebble-") {
            copy_run(run, &matrix);
        }
    }
    let last_pebble = last_pebble.unwrap();
    let (ok, out, err) = report(&[&matrix, &last_pebble]);
    assert!(ok, "{err}");
    assert!(out.contains("| walker-walk · 100 oracle labels | pebble | 5 |"), "{out}");
    // Named twice (inside its directory and by itself), a run counts once.
    let c = collect(&[matrix.clone(), matrix.join("long-walker-walk-sac-s1")]).unwrap();
    assert_eq!((c.runs.len(), c.copies.len()), (9, 1), "{:?}", c.copies);
    std::fs::remove_dir_all(dir).ok();
}

#[test]
fn a_directory_that_holds_no_run_is_an_error_naming_it() {
    let dir = scratch("empty");
    std::fs::create_dir_all(dir.join("logs")).unwrap();
    let (ok, _, err) = report(&[&dir]);
    assert!(!ok);
    assert!(err.contains(&dir.display().to_string()) && err.contains("neither a run directory"), "{err}");
    // Even beside one that holds runs.
    let (ok, _, err) = report(&[&archive("long"), &dir]);
    assert!(!ok && err.contains(&dir.display().to_string()), "{err}");
    std::fs::remove_dir_all(dir).ok();
}
