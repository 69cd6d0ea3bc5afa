//! The run directories archived from earlier versions (`bench/archive/`, written before the
//! metrics had a typed schema) still read: every line is one of the schema's kinds, every run
//! has its curve, and the report collects them.

use std::path::{Path, PathBuf};

use reed_common::runlog::{MetricsLine, parse_metrics};

fn archived_runs() -> Vec<PathBuf> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../bench/archive/runs");
    let mut runs = Vec::new();
    for matrix in std::fs::read_dir(&root).unwrap().map(|e| e.unwrap().path()) {
        for run in std::fs::read_dir(&matrix).unwrap().map(|e| e.unwrap().path()) {
            if run.join("metrics.jsonl.gz").exists() {
                runs.push(run);
            }
        }
    }
    runs.sort();
    runs
}

#[test]
fn every_archived_run_reads_through_the_schema() {
    let runs = archived_runs();
    assert!(runs.len() >= 20, "the archive holds the faithful matrix's finished runs: {}", runs.len());
    let scratch = std::env::temp_dir().join(format!("reed-archive-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&scratch);
    let into = scratch.join("archived");
    for run in &runs {
        let out = std::process::Command::new("gzip").arg("-dc").arg(run.join("metrics.jsonl.gz")).output().unwrap();
        assert!(out.status.success(), "gzip -dc {}", run.display());
        let text = String::from_utf8(out.stdout).unwrap();
        let lines = parse_metrics(&text).unwrap_or_else(|(l, e)| panic!("{}: line {l}: {e}", run.display()));
        assert!(!lines.contains(&MetricsLine::Other), "{}: a kind the schema does not know", run.display());
        assert!(matches!(lines[0], MetricsLine::Start { .. }), "{}", run.display());
        assert!(lines.iter().any(|l| matches!(l, MetricsLine::Eval { .. })), "{}", run.display());
        // Laid out as archived, a directory per matrix: an ablation's runs share names with
        // the matrix they vary.
        let matrix = run.parent().unwrap().file_name().unwrap();
        let dir = into.join(matrix).join(run.file_name().unwrap());
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join("metrics.jsonl"), &text).unwrap();
        std::fs::copy(run.join("config.toml"), dir.join("config.toml")).unwrap();
        let curve = reed_tools::curves::read_run(&dir).unwrap();
        assert!(curve.points.len() >= 10, "{}: {} evaluations", run.display(), curve.points.len());
    }
    // The report collects them all, over every matrix, as finished runs.
    let mut matrices: Vec<PathBuf> = std::fs::read_dir(&into).unwrap().map(|e| e.unwrap().path()).collect();
    matrices.sort();
    let c = reed_tools::report::collect(&matrices).unwrap();
    assert_eq!((c.runs.len(), c.unfinished.len()), (runs.len(), 0), "{:?}", c.unfinished);
    std::fs::remove_dir_all(&scratch).ok();
}
