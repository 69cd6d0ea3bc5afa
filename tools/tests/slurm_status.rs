//! `reed-exp status` of a matrix submitted to Slurm, read where the queue cannot be (a host
//! off the cluster, or after the jobs left it): each run from its tasks' attempt records — a
//! failed run with its exit code, node and its log's last lines; one stopped resumably; one
//! whose node died before it could record its end.

use std::process::Command;

#[test]
fn status_names_each_runs_end_from_its_attempt_records() {
    let dir = std::env::temp_dir().join(format!("reed-slurm-status-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let out = dir.join("runs");
    std::fs::create_dir_all(out.join("slurm/sub-1")).unwrap();
    std::fs::create_dir_all(out.join("slurm/runs")).unwrap();
    std::fs::create_dir_all(out.join("logs")).unwrap();
    let matrix = dir.join("m.toml");
    std::fs::write(
        &matrix,
        format!(
            "out = {:?}\nscale = \"tiny\"\ntasks = [\"cheetah-run\"]\nmethods = [\"pebble\"]\nfeedback = [50]\nseeds = 2\n",
            out.display().to_string()
        ),
    )
    .unwrap();
    let names = [
        "tiny-cheetah-run-sac-s0",
        "tiny-cheetah-run-sac-s1",
        "tiny-cheetah-run-pebble-50-oracle-s0",
        "tiny-cheetah-run-pebble-50-oracle-s1",
    ];
    let presets = [
        "tiny/cheetah-run/sac",
        "tiny/cheetah-run/sac",
        "tiny/cheetah-run/pebble/50/oracle",
        "tiny/cheetah-run/pebble/50/oracle",
    ];
    let tasks: String = names
        .iter()
        .zip(presets)
        .enumerate()
        .map(|(i, (n, p))| {
            format!("{{\"name\":\"{n}\",\"preset\":\"{p}\",\"seed\":{},\"sets\":[],\"total_steps\":4000}}\n", i % 2)
        })
        .collect();
    std::fs::write(out.join("slurm/sub-1/tasks.jsonl"), tasks).unwrap();
    std::fs::write(out.join("slurm/sub-1/jobs.json"), r#"{"array":"41","report":"42"}"#).unwrap();
    let start = |job: &str| {
        format!(r#"{{"event":"start","job":"{job}","node":"node-a","restart":0,"state":"Fresh","time":1}}"#)
    };
    let end = |job: &str, code: i32, stopped: bool| {
        format!(
            r#"{{"event":"end","job":"{job}","node":"node-a","code":{code},"stopped":{stopped},"requeued":false,"time":2}}"#
        )
    };
    let record = |name: &str, lines: &[String]| {
        std::fs::write(out.join("slurm/runs").join(format!("{name}.jsonl")), lines.join("\n") + "\n").unwrap();
    };
    std::fs::write(out.join(format!("{}.done", names[0])), "").unwrap();
    record(names[0], &[start("41_0"), end("41_0", 0, false)]);
    record(names[1], &[start("41_1"), end("41_1", 1, false)]);
    std::fs::write(
        out.join("logs").join(format!("{}.log", names[1])),
        "step 1\nstep 2\nerror: training: the disk is full\n",
    )
    .unwrap();
    record(names[2], &[start("41_2"), end("41_2", 3, true)]);
    // A torn last line (the node died writing it) is left out.
    record(names[3], &[start("41_3"), "{\"event\":\"end\",\"jo".into()]);
    let o = Command::new(env!("CARGO_BIN_EXE_reed-exp"))
        .args(["status", matrix.to_str().unwrap()])
        // No cluster's configuration (a SLURM_CONF naming a missing file would make squeue
        // retry for 60 s before it fails).
        .env_remove("SLURM_CONF")
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{text}{}", String::from_utf8_lossy(&o.stderr));
    assert!(text.contains("slurm: the queue is not readable here"), "{text}");
    assert!(text.contains("slurm submission") && text.contains("(array 41, 4 runs; report job 42)"), "{text}");
    assert!(text.contains(&format!("  {}: finished\n", names[0])), "{text}");
    assert!(text.contains(&format!("  {}: failed with exit code 1 on node-a; its log ends:", names[1])), "{text}");
    assert!(text.contains("      | error: training: the disk is full"), "{text}");
    assert!(text.contains(&format!("  {}: stopped resumably (its checkpoint written) on node-a", names[2])), "{text}");
    assert!(text.contains(&format!("  {}: ended on node-a without a record", names[3])), "{text}");
    assert!(text.contains("report job 42: not in the queue, no report written"), "{text}");
    std::fs::remove_dir_all(&dir).ok();
}

/// Every Slurm value lands in a batch script's `#SBATCH` lines: one that could add a line of
/// its own is refused, naming it, before anything is written; Slurm's flags without
/// `--slurm` are refused too.
#[test]
fn slurm_values_that_could_add_script_lines_are_refused() {
    let dir = std::env::temp_dir().join(format!("reed-slurm-refuse-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let matrix = dir.join("m.toml");
    let out = dir.join("runs");
    let base = format!(
        "out = {:?}\nscale = \"tiny\"\ntasks = [\"cheetah-run\"]\nmethods = [\"sac\"]\nseeds = 1\n",
        out.display().to_string()
    );
    let exp = |args: &[&str]| {
        let o = Command::new(env!("CARGO_BIN_EXE_reed-exp")).args(args).output().unwrap();
        (o.status.success(), String::from_utf8_lossy(&o.stderr).into_owned())
    };
    let m = matrix.to_str().unwrap();
    std::fs::write(&matrix, &base).unwrap();
    let (ok, err) = exp(&["run", m, "--slurm", "--dry-run", "--partition", "cpu\n#SBATCH --uid=0"]);
    assert!(!ok && err.contains("slurm partition") && err.contains("letters, digits"), "{err}");
    let (ok, err) = exp(&["run", m, "--slurm", "--dry-run", "--sbatch=--comment=x\nrm -rf /"]);
    assert!(!ok && err.contains("one `--option[=value]`, on one line"), "{err}");
    let (ok, err) = exp(&["run", m, "--partition", "cpu"]);
    assert!(!ok && err.contains("go with --slurm"), "{err}");
    std::fs::write(&matrix, format!("{base}[slurm]\ntime = \"1:00:00; touch /tmp/x\"\n")).unwrap();
    let (ok, err) = exp(&["run", m, "--slurm", "--dry-run"]);
    assert!(!ok && err.contains("slurm time"), "{err}");
    std::fs::write(&matrix, format!("{base}[slurm]\npartitoin = \"cpu\"\n")).unwrap();
    let (ok, err) = exp(&["run", m, "--slurm", "--dry-run"]);
    assert!(!ok && err.contains("unknown field `partitoin`"), "{err}");
    assert!(!out.join("slurm").exists(), "nothing written for a refused submission");
    std::fs::remove_dir_all(&dir).ok();
}
