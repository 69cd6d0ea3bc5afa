//! `reed-exp`: a matrix runs (its baseline joining by itself), the report follows, a second
//! invocation skips what finished, a stopped run with a checkpoint is resumed, a report
//! reads several directories as one (a copied run counted once, a run of the same name and
//! another config kept apart), overrides make an ablation, and a bad matrix is refused naming what is wrong.

use std::process::Command;

use reed_common::run_lock::RunLock;

fn exp(args: &[&str]) -> (bool, String) {
    let exe = std::path::Path::new(env!("CARGO_BIN_EXE_reed-exp"));
    // reed-exp runs the reed-local beside it (a reed-local crate's binary: not a dependency
    // of this crate, which links no libtorch).
    let local = exe.with_file_name("reed-local");
    assert!(local.exists(), "{} is not built: run `cargo build --workspace` (deploy/test.sh does)", local.display());
    let out = Command::new(exe).args(args).output().unwrap();
    (out.status.success(), format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr)))
}

/// A fresh scratch directory `<name>-<pid>` with `m.toml`: one tiny cheetah-run PEBBLE cell
/// (its SAC baseline joining by itself), one seed, runs in `runs/`.
fn tiny_matrix(name: &str) -> (std::path::PathBuf, std::path::PathBuf) {
    let dir = std::env::temp_dir().join(format!("{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let matrix = dir.join("m.toml");
    std::fs::write(
        &matrix,
        format!(
            "out = {:?}\nscale = \"tiny\"\ntasks = [\"cheetah-run\"]\nmethods = [\"pebble\"]\nfeedback = [50]\nseeds = 1\n",
            dir.join("runs").display().to_string()
        ),
    )
    .unwrap();
    (dir, matrix)
}

#[test]
fn a_matrix_runs_resumably_and_ends_with_the_report() {
    let (dir, matrix) = tiny_matrix("reed-exp");
    let out = dir.join("runs");
    let m = matrix.to_str().unwrap();
    let (ok, text) = exp(&["run", m, "--jobs", "2", "--progress-every", "1"]);
    assert!(ok, "{text}");
    assert!(text.contains("2 runs in") && text.contains("0 finished, 0 to resume, 2 to start"), "{text}");
    // Progress while the runs go: each running run's step of its total (the tiny preset's 4000).
    assert!(
        text.lines()
            .any(|l| l.contains("tiny-cheetah-run-sac-s0 at step ") && l.contains(" of 4000") && l.contains("| ETA")),
        "{text}"
    );
    for run in ["tiny-cheetah-run-sac-s0", "tiny-cheetah-run-pebble-50-oracle-s0"] {
        assert!(out.join(format!("{run}.done")).exists(), "{run} finished: {text}");
    }
    let report = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(report.contains("| cheetah-run | 50 | oracle |"), "{report}");
    for f in ["report.png", "report.svg", "report.csv"] {
        assert!(out.join(f).exists(), "{f}");
    }
    // A report over several directories reads them as one (the baseline in one, the learned
    // run in the other), and refuses a run that is in two of them.
    let (a, b) = (dir.join("a"), dir.join("b"));
    for (to, run) in [(&a, "tiny-cheetah-run-sac-s0"), (&b, "tiny-cheetah-run-pebble-50-oracle-s0")] {
        std::fs::create_dir_all(to).unwrap();
        assert!(Command::new("cp").arg("-r").arg(out.join(run)).arg(to).status().unwrap().success());
    }
    let both = reed_tools::report::collect(&[a.clone(), b.clone()]).unwrap();
    let table = reed_tools::report::summarise(&both.runs).unwrap();
    assert_eq!(table.len(), 2, "the baseline's row and the learned row: {table:?}");
    // A copy of a run in two directories is one run, counted once ...
    let copies = reed_tools::report::collect(&[out.clone(), b.clone()]).unwrap();
    assert_eq!((copies.runs.len(), copies.copies.len()), (2, 1), "{:?}", copies.copies);
    // ... while a run of that name with another config (an ablation's: its overrides are
    // not in the name) is another run, in a column of its own.
    let c = dir.join("c");
    std::fs::create_dir_all(&c).unwrap();
    assert!(
        Command::new("cp")
            .arg("-r")
            .arg(out.join("tiny-cheetah-run-pebble-50-oracle-s0"))
            .arg(&c)
            .status()
            .unwrap()
            .success()
    );
    let config = c.join("tiny-cheetah-run-pebble-50-oracle-s0/config.toml");
    let text = std::fs::read_to_string(&config).unwrap();
    assert!(text.contains("\nreward_lr = 0.0003\n"), "{text}");
    std::fs::write(&config, text.replace("\nreward_lr = 0.0003\n", "\nreward_lr = 0.001\n")).unwrap();
    let ablation = reed_tools::report::collect(&[out.clone(), c.clone()]).unwrap();
    assert_eq!((ablation.runs.len(), ablation.copies.len()), (3, 0), "{:?}", ablation.copies);
    let table = reed_tools::report::summarise(&ablation.runs).unwrap();
    let (_, learned) = table.iter().find(|(key, _)| key.feedback == Some(50)).expect("the learned row");
    let variants: Vec<&str> = learned.keys().map(|c| c.variant.as_str()).collect();
    assert_eq!(variants, ["pebble.reward_lr=0.0003", "pebble.reward_lr=0.001"], "{table:?}");
    // ... and two different runs under one name are refused.
    let metrics = b.join("tiny-cheetah-run-pebble-50-oracle-s0/metrics.jsonl");
    let text = std::fs::read_to_string(&metrics).unwrap();
    let (at, _) = text.match_indices("\"eval_return\":").last().unwrap();
    let changed = format!("{}\"eval_return\":12345.0,\"was\":{}", &text[..at], &text[at + 14..]);
    std::fs::write(&metrics, changed).unwrap();
    let err = reed_tools::report::collect(&[out.clone(), b.clone()]).unwrap_err().to_string();
    assert!(err.starts_with("run tiny-cheetah-run-pebble-50-oracle-s0 is in both"), "{err}");

    // Again: nothing to do.
    let (ok, text) = exp(&["run", m]);
    assert!(ok && text.contains("2 finished, 0 to resume, 0 to start"), "{text}");
    let (ok, text) = exp(&["status", m]);
    assert!(ok && text.contains("2 runs: 2 finished") && !text.contains("ETA"), "{text}");
    // A run that finished while reed-exp was gone (no marker) is finished all the same.
    std::fs::remove_file(out.join("tiny-cheetah-run-sac-s0.done")).unwrap();
    let (ok, text) = exp(&["run", m]);
    assert!(ok && text.contains("2 finished, 0 to resume, 0 to start"), "{text}");
    assert!(out.join("tiny-cheetah-run-sac-s0.done").exists());
    // A run that stopped with a checkpoint is resumed; one without starts again.
    for run in ["tiny-cheetah-run-pebble-50-oracle-s0", "tiny-cheetah-run-sac-s0"] {
        std::fs::remove_file(out.join(format!("{run}.done"))).unwrap();
        std::fs::remove_file(out.join(run).join("actor.safetensors")).unwrap();
    }
    let ckpt = out.join("tiny-cheetah-run-pebble-50-oracle-s0/checkpoint");
    std::fs::create_dir_all(&ckpt).unwrap();
    std::fs::write(ckpt.join("state.bin"), b"").unwrap();
    let (ok, text) = exp(&["run", m, "--dry-run"]);
    assert!(ok, "{text}");
    assert!(text.contains("Resumable: tiny-cheetah-run-pebble-50-oracle-s0"), "{text}");
    assert!(text.contains("Fresh: tiny-cheetah-run-sac-s0"), "{text}");
    let (ok, text) = exp(&["status", m]);
    assert!(ok && text.contains("2 runs: 0 finished, 0 running, 1 resumable, 1 not started"), "{text}");
    // Each resumable run's step, by its metrics (PEBBLE's reached its last evaluation), and
    // the time left: with no run finished, what the part-way one extrapolates to, for the
    // SAC run that starts again from nothing (PEBBLE's share left is 0), at 1 or 2 at a time.
    assert!(text.contains("resumable tiny-cheetah-run-pebble-50-oracle-s0: step 4000 of 4000 (100 %)"), "{text}");
    let pebble_wall = reed_tools::curves::read_run(&out.join("tiny-cheetah-run-pebble-50-oracle-s0")).unwrap().wall_s;
    let eta = |text: &str, at: &str| {
        let rest = &text[text.find(at).unwrap_or_else(|| panic!("{at}: {text}")) + at.len()..];
        let t = rest.split_whitespace().next().unwrap();
        let (m, s) = t.trim_end_matches('s').split_once('m').unwrap();
        m.parse::<f64>().unwrap() * 60.0 + s.parse::<f64>().unwrap()
    };
    assert!(text.contains("(extrapolated from 1 runs part-way, none finished)"), "{text}");
    let at2 = eta(&text, "ETA at 2 at a time: ");
    assert!((at2 - pebble_wall).abs() <= 1.0, "{at2} s against PEBBLE's {pebble_wall} s: {text}");
    let (ok, text) = exp(&["status", m, "--jobs", "1"]);
    assert!(ok && (eta(&text, "ETA at 1 at a time: ") - pebble_wall).abs() <= 1.0, "{text}");
    // A run a learner holds now is in flight (a `reed-exp run` elsewhere): it goes on where
    // its metrics are (SAC's at its last step), not from nothing, so nothing is left.
    let sac_lock = RunLock::acquire(&out.join("tiny-cheetah-run-sac-s0")).unwrap();
    let (ok, text) = exp(&["status", m]);
    assert!(ok && text.contains("2 runs: 0 finished, 1 running, 1 resumable, 0 not started"), "{text}");
    let pid = std::process::id();
    assert!(
        text.contains(&format!("running tiny-cheetah-run-sac-s0 (pid {pid}): step 4000 of 4000 (100 %)")),
        "{text}"
    );
    assert!(eta(&text, "ETA at 2 at a time: ") <= 1.0, "{text}");
    // Where its progress line wrote its own estimate (`eta.json`), that is what it has left,
    // less the time since it was written.
    let now = reed_common::runlog::EtaRecord::now_unix_s();
    let record = reed_common::runlog::EtaRecord {
        step: 2000,
        total_steps: 4000,
        remaining_s: 600.0,
        pace: 1.3,
        written_unix_s: now - 5.0,
    };
    let sac_dir = out.join("tiny-cheetah-run-sac-s0");
    record.write(&sac_dir).unwrap();
    let (ok, text) = exp(&["status", m]);
    let own = eta(&text, "ETA at 2 at a time: ");
    assert!(ok && (590.0..=595.0).contains(&own), "{own} s: {text}");
    assert!(text.contains("(1 in flight by their own estimate, the rest extrapolated from"), "{text}");
    std::fs::remove_file(sac_dir.join(reed_common::runlog::files::ETA)).unwrap();
    // A second `run` leaves runs held elsewhere to their holder: the fresh-looking SAC run is
    // not cleared (its metrics stay), and neither run is started beside its learner.
    let pebble_lock = RunLock::acquire(&out.join("tiny-cheetah-run-pebble-50-oracle-s0")).unwrap();
    let (ok, text) = exp(&["run", m]);
    assert!(!ok && text.contains("held   tiny-cheetah-run-sac-s0: a learner (pid"), "{text}");
    assert!(text.contains("held   tiny-cheetah-run-pebble-50-oracle-s0") && text.contains("2 runs failed"), "{text}");
    assert!(out.join("tiny-cheetah-run-sac-s0/metrics.jsonl").exists(), "a held run's directory was cleared");
    drop((sac_lock, pebble_lock));
    let (ok, text) = exp(&["status", m]);
    assert!(ok && text.contains("0 running, 1 resumable, 1 not started"), "{text}");
    // A run stopped part-way with an estimate of its own has what it said it had left when it
    // stopped: nothing has run since, so the time since is not taken off.
    let pebble_dir = out.join("tiny-cheetah-run-pebble-50-oracle-s0");
    let stopped = reed_common::runlog::EtaRecord { remaining_s: 300.0, written_unix_s: now - 1000.0, ..record };
    stopped.write(&pebble_dir).unwrap();
    let (ok, text) = exp(&["status", m, "--jobs", "1"]);
    let at1 = eta(&text, "ETA at 1 at a time: ");
    assert!(ok && (at1 - 300.0 - pebble_wall).abs() <= 1.0, "{at1} s: {text}");
    assert!(text.contains("(1 stopped part-way by the estimate they last wrote, the rest extrapolated from"), "{text}");
    std::fs::remove_file(pebble_dir.join(reed_common::runlog::files::ETA)).unwrap();

    std::fs::write(&matrix, std::fs::read_to_string(&matrix).unwrap().replace("\"pebble\"", "\"peble\"")).unwrap();
    let (ok, text) = exp(&["status", m]);
    assert!(!ok && text.contains("method peble: not one of sac, pebble"), "{text}");
    // An ablation's overrides reach the learned-reward runs; a bad one is refused naming it.
    let text = std::fs::read_to_string(&matrix).unwrap().replace("\"peble\"", "\"pebble\"");
    std::fs::write(&matrix, format!("{text}overrides = [\"pebble.reward_update=7\"]\n")).unwrap();
    let (ok, text) = exp(&["run", m, "--dry-run"]);
    assert!(ok, "{text}");
    assert!(
        text.contains("seed 0, --set pebble.reward_update=7)")
            && text.contains("(preset tiny/cheetah-run/sac, seed 0)"),
        "{text}"
    );
    // Variants: an axis of named `--set`s, on top of the overrides, learned-reward runs only.
    let with_variants = format!(
        "{}\n[variants]\ndefault = []\nlr-half = [\"sac.lr=0.00015\"]\n",
        std::fs::read_to_string(&matrix).unwrap()
    );
    std::fs::write(&matrix, &with_variants).unwrap();
    let (ok, text) = exp(&["run", m, "--dry-run"]);
    assert!(ok, "{text}");
    assert!(text.contains("3 runs in"), "{text}");
    assert!(
        text.contains("tiny-cheetah-run-pebble-50-oracle-lr-half-s0 (preset tiny/cheetah-run/pebble/50/oracle, seed 0, --set pebble.reward_update=7, --set sac.lr=0.00015)"),
        "{text}"
    );
    // A cell's own settings: by task/method (the baseline too, when named).
    std::fs::write(&matrix, format!("{with_variants}[cells]\n\"cheetah-run/sac\" = [\"sac.batch_size=64\"]\n"))
        .unwrap();
    let (ok, text) = exp(&["run", m, "--dry-run"]);
    assert!(ok && text.contains("(preset tiny/cheetah-run/sac, seed 0, --set sac.batch_size=64)"), "{text}");
    std::fs::write(&matrix, with_variants.replace("sac.lr=0.00015", "sac.lr=-1")).unwrap();
    let (ok, text) = exp(&["status", m]);
    assert!(!ok && text.contains("lr-half") && text.contains("sac.lr"), "{text}");
    std::fs::write(&matrix, with_variants.replace("\n[variants]\ndefault = []\nlr-half = [\"sac.lr=0.00015\"]\n", ""))
        .unwrap();
    std::fs::write(&matrix, std::fs::read_to_string(&matrix).unwrap().replace("reward_update=7", "nope=1")).unwrap();
    let (ok, text) = exp(&["status", m]);
    assert!(!ok && text.contains("--set pebble.nope=1") && text.contains("unknown field `nope`"), "{text}");
    std::fs::remove_dir_all(&dir).ok();
}

/// `reed-exp status m.toml | head -1`: once `head` has closed the pipe, reed-exp ends as `cat`
/// would, by SIGPIPE and without a word, not with a panic and its backtrace on the terminal.
/// The pipe's read end is closed before reed-exp starts, so its first line meets it closed.
#[test]
fn a_status_piped_into_a_reader_that_left_ends_quietly() {
    use std::os::unix::process::ExitStatusExt;
    let (dir, matrix) = tiny_matrix("reed-exp-pipe");
    let (reader, writer) = std::io::pipe().unwrap();
    drop(reader);
    let out = Command::new(env!("CARGO_BIN_EXE_reed-exp")).arg("status").arg(&matrix).stdout(writer).output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!stderr.contains("panicked"), "reed-exp panicked on the closed pipe: {stderr}");
    assert_eq!(out.status.signal(), Some(libc::SIGPIPE), "{:?}: {stderr}", out.status);
    std::fs::remove_dir_all(&dir).ok();
}
