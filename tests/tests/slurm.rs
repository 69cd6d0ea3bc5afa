//! reed on a real Slurm (a one-node cluster this test configures, starts and stops: munged,
//! slurmctld and slurmd from Debian's slurm-wlm 22.05, `deploy/setup.sh --slurm`).
//!
//! A 2 × 2 matrix (SAC and PEBBLE on tiny cheetah-run, seeds 0 and 1) submitted with
//! `reed-exp run --slurm`; one PEBBLE run requeued mid-run by `scontrol requeue` (its SIGTERM:
//! a requeue's, a preemption's), the other told its time limit is near (`USR1` to the batch
//! shell, what `--signal=B:USR1@…` sends): each writes its checkpoint where it is and
//! resumes from it. The report equals that of the same matrix run locally with the same two
//! runs stopped at the same steps (`reed-local --stop-at`), and every run is the same run
//! (`scripts/same_run.py`). The transcript prints (`--nocapture`).
//!
//! And a distributed run placed by Slurm on two nodes: `deploy/slurm/distributed.sbatch`, the
//! learner and teacher in the batch step, an actor on each node by `srun`, as
//! docs/cluster.md shows it.

use std::path::Path;
use std::process::Command;
use std::time::Duration;

use reed_tests::slurm::SlurmCluster;
use reed_tests::{bin, root, wait_until};

const SAC: [&str; 2] = ["tiny-cheetah-run-sac-s0", "tiny-cheetah-run-sac-s1"];
const PEBBLE: [&str; 2] = ["tiny-cheetah-run-pebble-50-oracle-s0", "tiny-cheetah-run-pebble-50-oracle-s1"];

fn matrix(path: &Path, out: &Path, seeds: u32) {
    let text = format!(
        "out = {:?}\nscale = \"tiny\"\ntasks = [\"cheetah-run\"]\nmethods = [\"pebble\"]\nfeedback = [50]\nseeds = {seeds}\n\n\
         [slurm]\ntime = \"30\"\nmax_running = 2\nsbatch = [\"--comment=reed-test\"]\n\
         preamble = \"echo \\\"preamble on $(hostname)\\\"\"\n",
        out.display().to_string()
    );
    std::fs::write(path, text).unwrap();
}

/// The step a run's `resume` metrics line names (it resumed once).
fn resumed_at(run: &Path) -> u64 {
    let text = std::fs::read_to_string(run.join("metrics.jsonl")).unwrap();
    let resumes: Vec<u64> = text
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter(|v| v["kind"] == "resume")
        .map(|v| v["step"].as_u64().unwrap())
        .collect();
    assert_eq!(resumes.len(), 1, "{} resumed once: {resumes:?}", run.display());
    resumes[0]
}

/// One cluster at a time: the tests share this machine's cores and its node name.
static ONE_CLUSTER: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn transcript(what: &str, text: &str) {
    println!("--- {what}\n{}", text.trim_end());
}

#[test]
fn a_matrix_on_slurm_is_requeued_and_time_limited_and_reports_as_it_does_locally() {
    let _one = ONE_CLUSTER.lock().unwrap_or_else(|e| e.into_inner());
    let c = SlurmCluster::start("slurm-matrix");
    let (out, m) = (c.dir.join("runs"), c.dir.join("m.toml"));
    matrix(&m, &out, 2);
    let ms = m.display().to_string();
    // A dry run shows the scripts and submits nothing.
    let (ok, text) = c.reed_exp(&["run", &ms, "--slurm", "--dry-run"]);
    assert!(ok && text.contains("#SBATCH --array=0-3%2") && text.contains("task 3: tiny-cheetah-run-pebble"), "{text}");
    assert!(c.queue().is_empty() && !out.join("slurm/sub-1").exists(), "a dry run submitted: {text}");
    let (ok, text) = c.reed_exp(&["run", &ms, "--slurm", "--cpus-per-task", "1"]);
    transcript(&format!("reed-exp run {ms} --slurm --cpus-per-task 1"), &text);
    assert!(ok && text.contains("submitted 4 of 4 runs"), "{text}");
    let jobs: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("slurm/sub-1/jobs.json")).unwrap()).unwrap();
    let array = jobs["array"].as_str().unwrap().to_string();
    // The baselines at the lowest indices; every #SBATCH line the matrix and flags asked for.
    let tasks = std::fs::read_to_string(out.join("slurm/sub-1/tasks.jsonl")).unwrap();
    let order: Vec<String> = tasks
        .lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap()["name"].as_str().unwrap().to_string())
        .collect();
    assert_eq!(order, [SAC[0], SAC[1], PEBBLE[0], PEBBLE[1]]);
    let script = std::fs::read_to_string(out.join("slurm/sub-1/array.sh")).unwrap();
    for line in
        ["--array=0-3%2", "--requeue", "--signal=B:USR1@300", "--time=30", "--cpus-per-task=1", "--comment=reed-test"]
    {
        assert!(script.contains(&format!("#SBATCH {line}\n")), "{line}: {script}");
    }
    // A second submission while the first is queued would run the runs twice.
    let (ok, text) = c.reed_exp(&["run", &ms, "--slurm"]);
    assert!(!ok && text.contains("is in the queue already"), "{text}");

    // Each PEBBLE run interrupted once its first checkpoint (step 1000) is on disk: task 2
    // by a requeue (SIGTERM to the job), task 3 by the time limit's warning (USR1).
    let (mut requeued, mut warned) = (false, false);
    wait_until("both PEBBLE runs interrupted", Duration::from_secs(300), || {
        let ckpt = |r: &str| out.join(r).join("checkpoint/state.bin").exists();
        if !requeued && ckpt(PEBBLE[0]) {
            let (ok, text) = c.reed_exp(&["status", &ms]);
            transcript("reed-exp status (PEBBLE s0 past its first checkpoint)", &text);
            assert!(ok && text.contains(&format!("{}: running on {}", PEBBLE[0], c.nodes[0])), "{text}");
            c.run("scontrol", &["requeue", &format!("{array}_2")]);
            transcript(&format!("scontrol requeue {array}_2"), "");
            requeued = true;
        }
        if !warned && ckpt(PEBBLE[1]) {
            c.run("scancel", &["--batch", "--signal=USR1", &format!("{array}_3")]);
            transcript(&format!("scancel --batch --signal=USR1 {array}_3 (the time limit's warning)"), "");
            warned = true;
        }
        requeued && warned
    });
    for i in [2, 3] {
        c.release(&format!("{array}_{i}"));
    }
    wait_until("the matrix and its report job done", Duration::from_secs(600), || {
        out.join("report.md").exists() && c.queue().is_empty()
    });
    let (ok, text) = c.reed_exp(&["status", &ms]);
    transcript("reed-exp status (the end)", &text);
    assert!(ok && text.contains("4 runs: 4 finished"), "{text}");
    for r in SAC {
        assert!(text.contains(&format!("  {r}: finished\n")), "{r}: {text}");
    }
    for r in PEBBLE {
        assert!(text.contains(&format!("  {r}: finished, attempt 2\n")), "{r}: {text}");
    }
    assert!(text.contains("report job") && text.contains(": done ("), "{text}");
    // Each interrupted run said why it stopped, and its task how it went on.
    for (i, r) in PEBBLE.iter().enumerate() {
        let log = std::fs::read_to_string(out.join("logs").join(format!("{r}.log"))).unwrap();
        let stop = log.lines().find(|l| l.contains("stopped at step")).unwrap_or_else(|| panic!("{r}: {log}"));
        assert!(stop.contains("(a signal asked): its checkpoint is written"), "{stop}");
        let task = std::fs::read_to_string(out.join("logs").join(format!("slurm-{array}_{}.out", i + 2))).unwrap();
        transcript(&format!("{r}: its task's output"), &task);
        transcript(&format!("{r}: its log's stop"), stop);
        assert!(task.contains(&format!("preamble on {}", c.nodes[0])), "{task}");
        assert!(task.contains(&format!("{r}: resuming on {} ({array}_{}, restart 1)", c.nodes[0], i + 2)), "{task}");
        let self_requeued = task.contains("checkpointed before the time limit; requeued");
        assert_eq!(self_requeued, i == 1, "only the time-limited task requeues itself: {task}");
        let attempts = std::fs::read_to_string(out.join("slurm/runs").join(format!("{r}.jsonl"))).unwrap();
        assert_eq!(attempts.lines().count(), 4, "two attempts, a start and an end each: {attempts}");
        assert!(attempts.contains("\"code\":3,\"stopped\":true"), "{attempts}");
    }
    let report = std::fs::read_to_string(out.join("report.md")).unwrap();
    let (ok, text) = c.reed_exp(&["report", &ms]);
    assert!(ok && text.contains("| cheetah-run | 50 | oracle |"), "{text}");
    let (ok, text) = c.reed_exp(&["cancel", &ms]);
    assert!(ok && text.contains("is in the queue"), "nothing left to cancel: {text}");
    transcript("report.md (the report job's)", &report.lines().take(6).collect::<Vec<_>>().join("\n"));

    // The same matrix on this host, the same two runs stopped at the same steps.
    same_as_local(&c, &out, &report, 2, &PEBBLE);
}

/// The matrix of `seeds` run on this host into `<cluster>/local`, each of `stopped` stopped
/// (`--stop-at`) where the cluster's run resumed: every run is the cluster's
/// (`scripts/same_run.py`), and the report is the cluster's `report`.
fn same_as_local(c: &SlurmCluster, out: &Path, report: &str, seeds: u32, stopped: &[&str]) {
    let local = c.dir.join("local");
    let lm = c.dir.join("local.toml");
    matrix(&lm, &local, seeds);
    for r in stopped {
        let at = resumed_at(&out.join(r));
        let seed = &r[r.len() - 1..];
        let o = Command::new(bin("reed-local"))
            .args(["train", "--preset", "tiny/cheetah-run/pebble/50/oracle", "--seed", seed, "--name", r])
            .arg("--runs-dir")
            .arg(&local)
            .args(["--stop-at", &at.to_string()])
            .output()
            .unwrap();
        assert_eq!(o.status.code(), Some(3), "stopped resumably: {}", String::from_utf8_lossy(&o.stderr));
    }
    let o = Command::new(bin("reed-exp")).args(["run", &lm.display().to_string(), "--jobs", "2"]).output().unwrap();
    let text = String::from_utf8_lossy(&o.stdout);
    let runs = 2 * seeds as usize;
    let plan = format!("{runs} runs in");
    let resumed = format!("{} to resume, {} to start", stopped.len(), runs - stopped.len());
    assert!(o.status.success() && text.contains(&plan) && text.contains(&resumed), "{text}");
    for r in SAC[..seeds as usize].iter().chain(&PEBBLE[..seeds as usize]) {
        let same = Command::new("python3")
            .arg(root().join("scripts/same_run.py"))
            .arg(out.join(r))
            .arg(local.join(r))
            .output()
            .unwrap();
        let said = String::from_utf8_lossy(&same.stdout);
        transcript(&format!("scripts/same_run.py slurm/{r} local/{r}"), &said);
        assert!(same.status.success(), "{r}: {said}");
    }
    let local_report = std::fs::read_to_string(local.join("report.md")).unwrap();
    // The first line is the title (the runs directory's path); the walls are timings.
    let body = |t: &str| {
        let untimed = |l: &str| {
            let cells: Vec<&str> =
                l.split('|').map(|c| if c.trim().ends_with(" min") { " (wall) " } else { c }).collect();
            cells.join("|")
        };
        t.lines().skip(1).map(untimed).collect::<Vec<_>>().join("\n")
    };
    assert_eq!(body(report), body(&local_report), "the Slurm matrix's report and the local one's");
    transcript("the report", "the Slurm matrix's report.md and the local matrix's are the same");
}

/// Two nodes (network and UTS namespaces, `sim.sh`). The node running PEBBLE dies with
/// everything on it: Slurm requeues the task onto the other node, whose task finds the run
/// locked by the dead node (its lock file names it and was touched seconds ago), waits for
/// that lock to go stale, and resumes from the run's last checkpoint, taking the lock over.
#[test]
fn a_run_whose_node_dies_resumes_on_another_node_taking_its_lock_over() {
    let _one = ONE_CLUSTER.lock().unwrap_or_else(|e| e.into_inner());
    let c = SlurmCluster::start_nodes("slurm-nodes", 2);
    let (out, m) = (c.dir.join("runs"), c.dir.join("m.toml"));
    matrix(&m, &out, 1);
    let ms = m.display().to_string();
    let (ok, text) = c.reed_exp(&["run", &ms, "--slurm"]);
    transcript(&format!("reed-exp run {ms} --slurm (nodes {})", c.nodes.join(", ")), &text);
    assert!(ok && text.contains("submitted 2 of 2 runs"), "{text}");
    let jobs: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("slurm/sub-1/jobs.json")).unwrap()).unwrap();
    let task = format!("{}_1", jobs["array"].as_str().unwrap());
    let pebble = out.join(PEBBLE[0]);
    wait_until("PEBBLE's first checkpoint", Duration::from_secs(300), || pebble.join("checkpoint/state.bin").exists());
    let line = c.queue().into_iter().find(|l| l.starts_with(&format!("{task}|RUNNING|"))).expect("PEBBLE running");
    let dead = line.split('|').nth(2).unwrap().to_string();
    let other = c.nodes.iter().find(|n| **n != dead).unwrap().clone();
    c.kill_node(&dead);
    transcript(&format!("{dead} dies (every process on it SIGKILLed), PEBBLE's task {task} on it"), "");
    let lock = std::fs::read_to_string(pebble.join("lock")).unwrap();
    assert!(lock.trim().ends_with(&format!(" {dead}")), "the lock names the dead node: {lock}");
    c.release(&task);
    wait_until("the matrix and its report job done", Duration::from_secs(600), || {
        out.join("report.md").exists() && c.queue().is_empty()
    });
    let (ok, text) = c.reed_exp(&["status", &ms]);
    transcript("reed-exp status (the end)", &text);
    assert!(ok && text.contains(&format!("  {}: finished, attempt 2\n", PEBBLE[0])), "{text}");
    let task_out = std::fs::read_to_string(out.join("logs").join(format!("slurm-{task}.out"))).unwrap();
    transcript(&format!("{task}'s output"), &task_out);
    assert!(task_out.contains(&format!("starting on {dead}")), "{task_out}");
    assert!(task_out.contains(&format!(" on {dead}; waiting for its lock to go stale")), "{task_out}");
    assert!(task_out.contains(&format!("resuming on {other} ({task}, restart 1)")), "{task_out}");
    let log = std::fs::read_to_string(out.join("logs").join(format!("{}.log", PEBBLE[0]))).unwrap();
    let took = log.lines().find(|l| l.contains("taking over")).unwrap_or_else(|| panic!("no takeover: {log}"));
    transcript("the run's log", took);
    assert!(took.contains(&format!("on {dead}, has not touched it for")), "{took}");
    assert_eq!(resumed_at(&pebble), 1000, "from its last checkpoint, the first evaluation's");
    let report = std::fs::read_to_string(out.join("report.md")).unwrap();
    same_as_local(&c, &out, &report, 1, &[PEBBLE[0]]);
}

#[test]
fn a_distributed_run_has_its_actors_placed_by_srun_on_two_nodes() {
    let _one = ONE_CLUSTER.lock().unwrap_or_else(|e| e.into_inner());
    let c = SlurmCluster::start_nodes("slurm-distributed", 2);
    let runs = c.dir.join("runs");
    let bins = bin("reed-learner").parent().unwrap().to_path_buf();
    // As docs/cluster.md has it, from the repository's root.
    let o = c
        .command("sbatch")
        .current_dir(root())
        .args(["--parsable", "--nodes=2", "--ntasks=2", "--cpus-per-task=1"])
        .arg(format!("--output={}", c.dir.join("distributed-%j.out").display()))
        .args(["deploy/slurm/distributed.sbatch", "tiny/cheetah-run/pebble/50/oracle"])
        .env("REED_BIN", &bins)
        .env("REED_RUNS", &runs)
        // The batch step runs on the allocation's first node, n1; the namespaces' node names
        // do not resolve, so the actors reach it by its address.
        .env("REED_LEARNER_HOST", "10.77.0.2")
        .output()
        .unwrap();
    assert!(o.status.success(), "sbatch: {}", String::from_utf8_lossy(&o.stderr));
    let job = String::from_utf8_lossy(&o.stdout).trim().to_string();
    wait_until("the distributed job done", Duration::from_secs(600), || c.queue().is_empty());
    let out = std::fs::read_to_string(c.dir.join(format!("distributed-{job}.out"))).unwrap_or_default();
    transcript(&format!("sbatch --nodes=2 --ntasks=2 deploy/slurm/distributed.sbatch (job {job})"), &out);
    for (a, node) in [("a0", "n1"), ("a1", "n2")] {
        assert!(out.contains(&format!("distributed.sbatch: actor {a} on {node}")), "{a} on {node}: {out}");
    }
    let run = runs.join("tiny-cheetah-run-pebble-50-oracle-s0");
    assert!(out.contains("finished:") && run.join("actor.safetensors").exists(), "{out}");
    let learner = std::fs::read_to_string(run.join("logs/learner.log")).unwrap();
    for a in ["a0", "a1"] {
        assert!(learner.contains(&format!("actor joined actor={a}")), "{a} joined: {learner}");
    }
    let labels = std::fs::read_to_string(run.join("labels.log")).unwrap();
    assert_eq!(labels.lines().count(), 50, "the label budget, from the teacher the job started");
}

/// `reed-exp cancel` mid-run: the running PEBBLE run takes Slurm's SIGTERM, writes its
/// checkpoint and stops resumably (status says so); `run --slurm` again submits what is left,
/// as a second submission, and the run goes on from its checkpoint.
#[test]
fn a_cancelled_matrix_is_submitted_again_and_goes_on_from_its_checkpoints() {
    let _one = ONE_CLUSTER.lock().unwrap_or_else(|e| e.into_inner());
    let c = SlurmCluster::start("slurm-cancel");
    let (out, m) = (c.dir.join("runs"), c.dir.join("m.toml"));
    matrix(&m, &out, 1);
    let ms = m.display().to_string();
    let (ok, text) = c.reed_exp(&["run", &ms, "--slurm"]);
    assert!(ok && text.contains("submitted 2 of 2 runs"), "{text}");
    let pebble = out.join(PEBBLE[0]);
    wait_until("PEBBLE's first checkpoint", Duration::from_secs(300), || pebble.join("checkpoint/state.bin").exists());
    let (ok, text) = c.reed_exp(&["cancel", &ms]);
    transcript(&format!("reed-exp cancel {ms}"), &text);
    assert!(ok && text.contains("reed-exp: cancelled 1, 2"), "{text}");
    wait_until("the queue empty", Duration::from_secs(120), || c.queue().is_empty());
    let (ok, text) = c.reed_exp(&["status", &ms]);
    transcript("reed-exp status (cancelled)", &text);
    assert!(ok && text.contains(&format!("  {}: stopped resumably (its checkpoint written) on", PEBBLE[0])), "{text}");
    assert!(text.contains("report job 2: not in the queue, no report written"), "{text}");
    // What is left goes in a second submission (the baseline too, unless it had finished).
    let left = [SAC[0], PEBBLE[0]].iter().filter(|r| !out.join(format!("{r}.done")).exists()).count();
    let (ok, text) = c.reed_exp(&["run", &ms, "--slurm"]);
    transcript(&format!("reed-exp run {ms} --slurm (again)"), &text);
    let submitted = format!("submitted {left} of 2 runs");
    assert!(ok && text.contains(&submitted) && out.join("slurm/sub-2/jobs.json").exists(), "{text}");
    wait_until("the second submission done", Duration::from_secs(300), || {
        out.join("report.md").exists() && c.queue().is_empty()
    });
    let (ok, text) = c.reed_exp(&["status", &ms]);
    transcript("reed-exp status (the end)", &text);
    assert!(ok && text.contains("2 runs: 2 finished"), "{text}");
    assert!(text.contains(&format!("  {}: resubmitted later", PEBBLE[0])), "the first submission's view: {text}");
    assert!(text.contains("report job 2: ended; a later submission reports"), "{text}");
    assert!(text.contains(&format!("  {}: finished, attempt 2", PEBBLE[0])), "{text}");
    assert!(resumed_at(&pebble) >= 1000, "went on from its checkpoint");
}
