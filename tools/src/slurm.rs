//! A matrix on a Slurm cluster: `reed-exp run MATRIX --slurm` submits the runs that are not
//! finished as one job array (`sbatch --array`, one run a task, the SAC baselines at the
//! lowest indices so they are scheduled first) and a report job that waits for the whole
//! array (`--dependency=afterok`). Each task is `reed-exp slurm-task`, which runs its run's
//! `reed-local train` into the same runs directory, under the same name, as `reed-exp run`
//! on one host would: a matrix may be begun on a workstation and finished on a cluster, and
//! `reed-exp report` reads either.
//!
//! A submission lives in `<out>/slurm/sub-<n>/`: the runs it holds (`tasks.jsonl`, one per
//! array index), the two batch scripts, and the job ids Slurm gave (`jobs.json`). Each run's
//! attempts are recorded in `<out>/slurm/runs/<run>.jsonl` (job, node, restart count, how it
//! ended), so `reed-exp status` tells finished from failed, and names the exit code, without
//! `sacct` (which needs the accounting daemon many small clusters do not run).
//!
//! Preemption and time limits: tasks are submitted `--requeue`, so a preempted or failed
//! node's task runs again, resuming from the run's checkpoint. Slurm's SIGTERM (at a
//! requeue, a preemption, `scancel`) reaches `reed-local`, which writes its checkpoint and
//! exits. Before the time limit Slurm sends `USR1` to the task (`--signal=B:USR1@<warning>`):
//! the task passes SIGTERM on, waits for the checkpoint, and requeues itself, so a run longer
//! than the partition's limit goes on in the next allocation. (`USR1`, not `TERM`: a TERM is
//! also `scancel`'s, and a cancelled run must not come back.)

use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant, SystemTime};

use anyhow::{Context, Result, bail};
use reed_common::run_lock;
use serde::{Deserialize, Serialize};

use crate::matrix::{Job, State, state};

/// How the array is submitted: the matrix file's `[slurm]` table, each value overridden by
/// its `reed-exp run --slurm` flag (`sbatch` lines are added to the file's).
#[derive(Debug, Default, Clone, Deserialize, clap::Args)]
#[serde(deny_unknown_fields)]
pub struct SlurmOptions {
    /// The partition (`--partition`).
    #[arg(long)]
    pub partition: Option<String>,
    /// Each task's time limit (`--time`: minutes, `HH:MM:SS`, `D-HH:MM:SS`); a run longer
    /// than it checkpoints and requeues itself.
    #[arg(long)]
    pub time: Option<String>,
    /// Cores a task is given (`--cpus-per-task`; default 1: a run is single-threaded unless
    /// its config's `device.threads` says otherwise).
    #[arg(long)]
    pub cpus_per_task: Option<u32>,
    /// Memory a task is given (`--mem`, e.g. `8G`).
    #[arg(long)]
    pub mem: Option<String>,
    /// The account charged (`--account`).
    #[arg(long)]
    pub account: Option<String>,
    /// The quality of service (`--qos`).
    #[arg(long)]
    pub qos: Option<String>,
    /// At most this many runs at once (the array's `%N` throttle).
    #[arg(long)]
    pub max_running: Option<u32>,
    /// Seconds before the time limit at which a run is told to checkpoint and requeue
    /// (default 300: a paper-scale checkpoint writes a replay of hundreds of MB).
    #[arg(long)]
    pub warning_s: Option<u32>,
    /// An extra `#SBATCH` line for every task, e.g. `--sbatch=--constraint=avx2`
    /// (repeatable).
    #[arg(long = "sbatch", value_name = "OPTION")]
    #[serde(default)]
    pub sbatch: Vec<String>,
    /// Shell lines run before each task (`module load …`, `export …`); from the matrix
    /// file's `preamble`, or the file `--preamble` names.
    #[arg(skip)]
    pub preamble: Option<String>,
}

impl SlurmOptions {
    /// `self` (the matrix file's) with the flags' values over it.
    pub fn with_flags(mut self, flags: SlurmOptions, preamble_file: Option<&Path>) -> Result<SlurmOptions> {
        macro_rules! over {
            ($($f:ident),*) => { $( if flags.$f.is_some() { self.$f = flags.$f; } )* };
        }
        over!(partition, time, cpus_per_task, mem, account, qos, max_running, warning_s);
        self.sbatch.extend(flags.sbatch);
        if let Some(p) = preamble_file {
            self.preamble =
                Some(std::fs::read_to_string(p).with_context(|| format!("reading the preamble {}", p.display()))?);
        }
        self.check()?;
        Ok(self)
    }

    /// Every value goes into a batch script's `#SBATCH` lines: one with a newline, or with
    /// characters no Slurm value has, could add lines of its own to the script.
    fn check(&self) -> Result<()> {
        let plain = |what: &str, v: &str| -> Result<()> {
            if v.is_empty() || !v.chars().all(|c| c.is_ascii_alphanumeric() || "-_.:,+@%=[]/".contains(c)) {
                bail!("slurm {what} {v:?}: letters, digits and - _ . : , + @ % = [ ] / only");
            }
            Ok(())
        };
        for (what, v) in self.named() {
            if let Some(v) = v {
                plain(what, v)?;
            }
        }
        if self.cpus_per_task == Some(0) || self.max_running == Some(0) {
            bail!("slurm cpus_per_task and max_running: at least 1");
        }
        if self.warning_s.is_some_and(|w| !(10..=3600).contains(&w)) {
            bail!("slurm warning_s: 10 to 3600 seconds");
        }
        for line in &self.sbatch {
            if !line.starts_with("--") || line.contains(['\n', '\r']) {
                bail!("sbatch option {line:?}: one `--option[=value]`, on one line");
            }
        }
        Ok(())
    }

    /// The options that are `sbatch`'s own of the same name, with their values.
    fn named(&self) -> [(&'static str, &Option<String>); 5] {
        [
            ("partition", &self.partition),
            ("time", &self.time),
            ("mem", &self.mem),
            ("account", &self.account),
            ("qos", &self.qos),
        ]
    }

    /// Whether no option is set (a local `run` refuses Slurm's flags).
    pub fn is_empty(&self) -> bool {
        self.named().iter().all(|(_, v)| v.is_none())
            && self.cpus_per_task.is_none()
            && self.max_running.is_none()
            && self.warning_s.is_none()
            && self.sbatch.is_empty()
            && self.preamble.is_none()
    }

    /// The `#SBATCH` options every job of a submission shares.
    fn directives(&self) -> Vec<String> {
        let mut d = vec![format!("--cpus-per-task={}", self.cpus_per_task.unwrap_or(1))];
        d.extend(self.named().iter().filter_map(|(k, v)| v.as_ref().map(|v| format!("--{k}={v}"))));
        d.extend(self.sbatch.iter().cloned());
        d
    }
}

/// One `reed-exp run --slurm`: its directory, the runs by array index, and Slurm's job ids.
#[derive(Debug)]
pub struct Submission {
    pub dir: PathBuf,
    pub tasks: Vec<Job>,
    pub jobs: Jobs,
}

/// The job ids of a submission.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Jobs {
    pub array: String,
    pub report: String,
}

/// The runs directory a submission directory (`<out>/slurm/sub-<n>`) belongs to.
fn out_of(sub: &Path) -> Result<PathBuf> {
    sub.parent().and_then(Path::parent).map(Path::to_path_buf).context("a submission directory is <out>/slurm/sub-<n>")
}

/// The submissions made into `out`, oldest first.
pub fn submissions(out: &Path) -> Result<Vec<Submission>> {
    let Ok(entries) = std::fs::read_dir(out.join("slurm")) else { return Ok(Vec::new()) };
    let mut numbered: Vec<(u32, PathBuf)> = entries
        .flatten()
        .filter_map(|e| {
            let n = e.file_name().to_str()?.strip_prefix("sub-")?.parse().ok()?;
            Some((n, e.path()))
        })
        .collect();
    numbered.sort();
    let mut subs = Vec::new();
    for (_, dir) in numbered {
        let jobs_path = dir.join("jobs.json");
        let Ok(text) = std::fs::read_to_string(&jobs_path) else {
            continue; // written, never submitted (sbatch refused it)
        };
        let jobs = serde_json::from_str(&text).with_context(|| format!("reading {}", jobs_path.display()))?;
        subs.push(Submission { tasks: read_tasks(&dir)?, dir, jobs });
    }
    Ok(subs)
}

fn read_tasks(sub: &Path) -> Result<Vec<Job>> {
    let path = sub.join("tasks.jsonl");
    let text = std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
    text.lines()
        .enumerate()
        .map(|(i, l)| serde_json::from_str(l).with_context(|| format!("{}:{}", path.display(), i + 1)))
        .collect()
}

/// A program of Slurm's, run to its end: its stdout, or an error with its stderr.
fn slurm(program: &str, args: &[&str]) -> Result<String> {
    let out = Command::new(program).args(args).stdin(Stdio::null()).output().map_err(|e| {
        if e.kind() == std::io::ErrorKind::NotFound {
            anyhow::anyhow!(
                "{program}: not found: run this on a host of the cluster (a login node), with Slurm's commands on PATH"
            )
        } else {
            anyhow::anyhow!("running {program}: {e}")
        }
    })?;
    if !out.status.success() {
        bail!("{program} {}: {}", args.join(" "), String::from_utf8_lossy(&out.stderr).trim());
    }
    Ok(String::from_utf8_lossy(&out.stdout).into_owned())
}

/// `sbatch --parsable`'s job id (`ID` or `ID;CLUSTER`).
fn sbatch(args: &[&str]) -> Result<String> {
    let out = slurm("sbatch", &[&["--parsable"], args].concat())?;
    let id = out.trim().split(';').next().unwrap_or_default().to_string();
    if id.is_empty() || !id.chars().all(|c| c.is_ascii_digit()) {
        bail!("sbatch answered {out:?}, not a job id");
    }
    Ok(id)
}

/// Submits `runs` (baselines first) as one array and the report job after it. `out` must
/// hold `bin/reed-exp` and `bin/reed-local` (the matrix's own copies). With `dry_run`, the
/// scripts are written and shown, nothing is submitted.
pub fn submit(out: &Path, runs: &[&Job], opts: &SlurmOptions, dry_run: bool) -> Result<Option<Submission>> {
    let out = std::path::absolute(out).context("the runs directory")?;
    let slurm_dir = out.join("slurm");
    std::fs::create_dir_all(slurm_dir.join("runs")).with_context(|| format!("creating {}", slurm_dir.display()))?;
    let n = (1..).find(|n| !slurm_dir.join(format!("sub-{n}")).exists()).expect("a free number");
    let sub = slurm_dir.join(format!("sub-{n}"));
    std::fs::create_dir_all(&sub)?;
    // The baselines first: the lowest indices are scheduled first, and every learned run's
    // report row divides by them.
    let mut tasks: Vec<Job> = runs.iter().map(|&j| j.clone()).collect();
    tasks.sort_by_key(|j| !is_baseline(j));
    let mut lines = String::new();
    for t in &tasks {
        lines.push_str(&serde_json::to_string(t)?);
        lines.push('\n');
    }
    std::fs::write(sub.join("tasks.jsonl"), lines)?;
    let name = out.file_name().map_or("reed".into(), |n| n.to_string_lossy().into_owned());
    let name: String = name.chars().filter(|c| c.is_ascii_alphanumeric() || "-_.".contains(*c)).collect();
    let q = |p: &Path| shell_quote(&p.display().to_string());
    let bin = out.join("bin/reed-exp");
    let logs = out.join("logs");
    let throttle = opts.max_running.map_or(String::new(), |m| format!("%{m}"));
    let mut array = vec![
        format!("--job-name=reed-{name}"),
        format!("--array=0-{}{throttle}", tasks.len() - 1),
        format!("--output={}", logs.join("slurm-%A_%a.out").display()),
        "--open-mode=append".into(),
        "--requeue".into(),
        format!("--signal=B:USR1@{}", opts.warning_s.unwrap_or(300)),
    ];
    array.extend(opts.directives());
    let preamble = opts.preamble.as_deref().unwrap_or("");
    let script = |directives: &[String], body: &str| {
        let mut s = String::from("#!/bin/bash\n");
        for d in directives {
            s.push_str(&format!("#SBATCH {d}\n"));
        }
        s.push_str(&format!("# reed-exp run --slurm: submission {n} into {}\nset -e\n", out.display()));
        if !preamble.is_empty() {
            s.push_str("# the preamble\n");
            s.push_str(preamble.trim_end());
            s.push('\n');
        }
        s.push_str(body);
        s
    };
    let array_sh = script(&array, &format!("exec {} slurm-task {} \"$SLURM_ARRAY_TASK_ID\"\n", q(&bin), q(&sub)));
    let mut report = vec![
        format!("--job-name=reed-{name}-report"),
        format!("--output={}", logs.join("slurm-report-%j.out").display()),
    ];
    report.extend(opts.directives());
    let report_sh = script(&report, &format!("exec {} report {}\n", q(&bin), q(&out)));
    std::fs::write(sub.join("array.sh"), &array_sh)?;
    std::fs::write(sub.join("report.sh"), &report_sh)?;
    if dry_run {
        println!("{}:\n{array_sh}\n{}:\n{report_sh}", sub.join("array.sh").display(), sub.join("report.sh").display());
        for (i, t) in tasks.iter().enumerate() {
            println!("  task {i}: {}", t.name);
        }
        std::fs::remove_dir_all(&sub)?;
        return Ok(None);
    }
    let array_id = sbatch(&[&sub.join("array.sh").display().to_string()])?;
    let dependency = format!("--dependency=afterok:{array_id}");
    let report_id = sbatch(&[&dependency, "--kill-on-invalid-dep=yes", &sub.join("report.sh").display().to_string()])?;
    let jobs = Jobs { array: array_id, report: report_id };
    std::fs::write(sub.join("jobs.json"), serde_json::to_string(&jobs)?)?;
    Ok(Some(Submission { dir: sub, tasks, jobs }))
}

fn is_baseline(j: &Job) -> bool {
    j.preset.parse::<reed_common::presets::Preset>().is_ok_and(|p| p.method.is_baseline())
}

fn shell_quote(s: &str) -> String {
    format!("'{}'", s.replace('\'', r"'\''"))
}

/// One attempt of a run under Slurm, as `slurm-task` records it in
/// `<out>/slurm/runs/<run>.jsonl` (a line when it starts, one when it ends).
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(tag = "event", rename_all = "lowercase")]
pub enum Attempt {
    Start {
        job: String,
        node: String,
        restart: u32,
        state: State,
        time: u64,
    },
    End {
        job: String,
        node: String,
        /// `reed-local`'s exit code (`None`: ended by a signal).
        code: Option<i32>,
        /// It stopped resumably (a signal asked; its checkpoint is written).
        stopped: bool,
        /// The task requeued itself (its time limit was near).
        requeued: bool,
        time: u64,
    },
}

fn attempts_path(out: &Path, job: &Job) -> PathBuf {
    out.join("slurm/runs").join(format!("{}.jsonl", job.name))
}

/// A run's attempts, oldest first (a torn last line, from a node that died writing it, is
/// left out).
pub fn attempts(out: &Path, job: &Job) -> Vec<Attempt> {
    std::fs::read_to_string(attempts_path(out, job))
        .unwrap_or_default()
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect()
}

fn record(out: &Path, job: &Job, a: &Attempt) -> Result<()> {
    let path = attempts_path(out, job);
    let mut f = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&path)
        .with_context(|| format!("opening {}", path.display()))?;
    writeln!(f, "{}", serde_json::to_string(a)?).with_context(|| format!("writing {}", path.display()))?;
    f.sync_all().with_context(|| format!("syncing {}", path.display()))
}

fn now() -> u64 {
    SystemTime::now().duration_since(SystemTime::UNIX_EPOCH).map_or(0, |d| d.as_secs())
}

/// `reed-local`'s exit code for a run that stopped resumably (`reed-local train --help`).
const STOPPED: i32 = 3;

/// The array task `index` of submission `sub`: its run, fresh or resumed as the disk says,
/// signals passed on as the module's docs say. Returns the exit code the task ends with.
pub fn task(sub: &Path, index: usize) -> Result<i32> {
    let out = out_of(sub)?;
    let tasks = read_tasks(sub)?;
    let job = tasks.get(index).with_context(|| format!("{}: no task {index} (of {})", sub.display(), tasks.len()))?;
    let env = |k: &str| std::env::var(k).unwrap_or_default();
    let job_id = format!("{}_{}", env("SLURM_ARRAY_JOB_ID"), env("SLURM_ARRAY_TASK_ID"));
    // Slurm's name for the node (a run lock names the kernel's hostname, which is usually it).
    let node = std::env::var("SLURMD_NODENAME").unwrap_or_else(|_| run_lock::this_host());
    let restart: u32 = env("SLURM_RESTART_COUNT").parse().unwrap_or(0);
    // Installed before anything takes time: a signal from now on is seen.
    let (term, warned) = (Arc::new(AtomicBool::new(false)), Arc::new(AtomicBool::new(false)));
    signal_hook::flag::register(signal_hook::consts::SIGTERM, term.clone())?;
    signal_hook::flag::register(signal_hook::consts::SIGUSR1, warned.clone())?;
    let mut st = state(&out, job);
    record(&out, job, &Attempt::Start { job: job_id.clone(), node: node.clone(), restart, state: st, time: now() })?;
    if st == State::Done {
        eprintln!("{}: finished already", job.name);
        let a = Attempt::End { job: job_id, node, code: Some(0), stopped: false, requeued: false, time: now() };
        record(&out, job, &a)?;
        return Ok(0);
    }
    let run_dir = out.join(&job.name);
    // A lock another node holds: the task before this one, on a node that died (its
    // heartbeat stops; `run_lock::STALE` later the lock is free), or a run in flight under
    // another runner (it keeps beating: this task gives up, and says so).
    let deadline = Instant::now() + run_lock::STALE + Duration::from_secs(15);
    while let Some(h) = run_lock::holder(&run_dir) {
        if Instant::now() > deadline || term.load(Ordering::Relaxed) {
            bail!("{} is held by {h}, alive: another runner has this run", run_dir.display());
        }
        eprintln!("{}: held by {h}; waiting for its lock to go stale", job.name);
        std::thread::sleep(Duration::from_secs(5));
        st = state(&out, job);
    }
    if st == State::Fresh {
        // A run that stopped before its first checkpoint starts again from nothing.
        let _ = std::fs::remove_dir_all(&run_dir);
    }
    let log = std::fs::OpenOptions::new().create(true).append(true).open(job.log(&out))?;
    let bin = out.join("bin/reed-local");
    let mut child = job
        .train_command(&out, &bin, st)
        .stdout(Stdio::null())
        .stderr(log)
        .spawn()
        .with_context(|| format!("starting {}", bin.display()))?;
    eprintln!(
        "{}: {} on {node} ({job_id}, restart {restart})",
        job.name,
        if st == State::Resumable { "resuming" } else { "starting" }
    );
    let mut passed_on = false;
    let status = loop {
        if let Some(s) = child.try_wait()? {
            break s;
        }
        // Slurm's TERM reaches reed-local itself as well; passing it on covers a cluster
        // that signals the batch shell only. The warning before the time limit comes to
        // this process alone.
        if !passed_on && (term.load(Ordering::Relaxed) || warned.load(Ordering::Relaxed)) {
            reed_common::stop::terminate(child.id()).context("passing SIGTERM on to reed-local")?;
            passed_on = true;
        }
        std::thread::sleep(Duration::from_millis(200));
    };
    let code = status.code();
    let stopped = code == Some(STOPPED);
    // Near the time limit and not cancelled: the run goes on in a new allocation.
    let requeue = stopped && warned.load(Ordering::Relaxed) && !term.load(Ordering::Relaxed);
    if code == Some(0) {
        std::fs::write(job.done_marker(&out), "")?;
    }
    record(&out, job, &Attempt::End { job: job_id.clone(), node, code, stopped, requeued: requeue, time: now() })?;
    if requeue {
        slurm("scontrol", &["requeue", &job_id])?;
        eprintln!("{}: checkpointed before the time limit; requeued ({job_id})", job.name);
    }
    Ok(code.unwrap_or(1))
}

/// A task or job in Slurm's queue now.
#[derive(Debug, Clone)]
pub struct Queued {
    pub state: String,
    pub node: String,
    pub reason: String,
}

/// The queue's entries for `submissions`' jobs, keyed `ARRAY_INDEX` for array tasks and by
/// id for the report jobs (`squeue`: a job that ended has left it).
pub fn queue(submissions: &[Submission]) -> Result<BTreeMap<String, Queued>> {
    let ids: Vec<&str> = submissions.iter().flat_map(|s| [s.jobs.array.as_str(), s.jobs.report.as_str()]).collect();
    if ids.is_empty() {
        return Ok(BTreeMap::new());
    }
    // All of this user's jobs, filtered here: `squeue -j` with ids that all left the queue
    // is an error, not an empty list.
    // `%i` is `ARRAY_INDEX` for an array's task (one a line with `-r`), the id otherwise.
    let text = slurm("squeue", &["-h", "-r", "--me", "-o", "%i|%T|%N|%r"])?;
    let mut q = BTreeMap::new();
    for line in text.lines() {
        let f: Vec<&str> = line.trim().split('|').collect();
        let [id, st, node, reason] = f[..] else { continue };
        if !ids.contains(&id.split('_').next().unwrap_or_default()) {
            continue;
        }
        q.insert(id.to_string(), Queued { state: st.into(), node: node.into(), reason: reason.into() });
    }
    Ok(q)
}

/// The last `n` lines of a file (a log's tail).
fn tail(path: &Path, n: usize) -> Vec<String> {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let lines: Vec<&str> = text.lines().filter(|l| !l.trim().is_empty()).collect();
    lines[lines.len().saturating_sub(n)..].iter().map(|l| l.to_string()).collect()
}

/// `reed-exp status`'s Slurm part: each submission's runs as the queue and their attempt
/// records have them. Returns whether any job of `out` is still queued or running.
pub fn print_status(out: &Path) -> Result<bool> {
    let subs = submissions(out)?;
    if subs.is_empty() {
        return Ok(false);
    }
    let q = match queue(&subs) {
        Ok(q) => Some(q),
        Err(e) => {
            println!("slurm: the queue is not readable here ({e}); from the runs' records only:");
            None
        }
    };
    let mut live = false;
    for (k, s) in subs.iter().enumerate() {
        println!(
            "slurm submission {} (array {}, {} runs; report job {}):",
            s.dir.display(),
            s.jobs.array,
            s.tasks.len(),
            s.jobs.report
        );
        for (i, job) in s.tasks.iter().enumerate() {
            // The newest submission holding a run speaks for it.
            if subs.iter().rev().find(|t| t.tasks.iter().any(|j| j.name == job.name)).map(|t| &t.dir) != Some(&s.dir) {
                println!("  {}: resubmitted later", job.name);
                continue;
            }
            let attempts = attempts(out, job);
            let tries = attempts.iter().filter(|a| matches!(a, Attempt::Start { .. })).count();
            let tries = if tries > 1 { format!(", attempt {tries}") } else { String::new() };
            let queued = q.as_ref().and_then(|q| q.get(&format!("{}_{i}", s.jobs.array)));
            let progress = crate::matrix::progress(out, job)
                .map_or(String::new(), |(step, _)| format!(", step {step} of {}", job.total_steps));
            match (queued, attempts.last()) {
                (Some(e), _) if e.state == "RUNNING" => {
                    live = true;
                    println!("  {}: running on {}{progress}{tries}", job.name, e.node);
                }
                (Some(e), _) => {
                    live = true;
                    println!("  {}: {} ({}){progress}{tries}", job.name, e.state.to_lowercase(), e.reason);
                }
                (None, _) if state(out, job) == State::Done => println!("  {}: finished{tries}", job.name),
                (None, Some(Attempt::End { code, node, stopped, .. })) => {
                    let how = match code {
                        Some(STOPPED) if *stopped => "stopped resumably (its checkpoint written)".to_string(),
                        Some(c) => format!("failed with exit code {c}"),
                        None => "killed by a signal".to_string(),
                    };
                    println!("  {}: {how} on {node}{progress}{tries}; its log ends:", job.name);
                    for l in tail(&job.log(out), 3) {
                        println!("      | {l}");
                    }
                }
                (None, Some(Attempt::Start { node, .. })) => {
                    println!("  {}: ended on {node} without a record (the node died, or SIGKILL){progress}", job.name)
                }
                (None, None) => println!("  {}: never started (cancelled?)", job.name),
            }
        }
        match q.as_ref().and_then(|q| q.get(&s.jobs.report)) {
            Some(e) => {
                live = true;
                println!("  report job {}: {} ({})", s.jobs.report, e.state.to_lowercase(), e.reason);
            }
            None if k + 1 < subs.len() => println!("  report job {}: ended; a later submission reports", s.jobs.report),
            None if out.join("report.md").exists() => {
                println!("  report job {}: done ({})", s.jobs.report, out.join("report.md").display())
            }
            None => println!("  report job {}: not in the queue, no report written (a run failed?)", s.jobs.report),
        }
    }
    Ok(live)
}

/// `scancel` of every job of `out`'s submissions still in the queue; the running runs get
/// SIGTERM and checkpoint. Returns the ids cancelled.
pub fn cancel(out: &Path) -> Result<Vec<String>> {
    let subs = submissions(out)?;
    let q = queue(&subs)?;
    let ids: Vec<String> = subs
        .iter()
        .flat_map(|s| [s.jobs.array.clone(), s.jobs.report.clone()])
        .filter(|id| q.keys().any(|k| k == id || k.starts_with(&format!("{id}_"))))
        .collect();
    if !ids.is_empty() {
        let args: Vec<&str> = ids.iter().map(String::as_str).collect();
        slurm("scancel", &args)?;
    }
    Ok(ids)
}

/// Whether any job of `out`'s submissions is still queued or running (a second submission
/// beside it would run the same runs twice).
pub fn in_queue(out: &Path) -> Result<Vec<String>> {
    let subs = submissions(out)?;
    if subs.is_empty() {
        return Ok(Vec::new());
    }
    Ok(queue(&subs)?.keys().cloned().collect())
}
