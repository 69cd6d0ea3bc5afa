//! `reed-exp`: runs a matrix of presets (tasks × methods × feedback amounts × teachers ×
//! seeds) as `reed-local train` processes, a few at a time, then the report.
//!
//!   reed-exp run MATRIX.toml [--jobs 2] [--dry-run]
//!   reed-exp run MATRIX.toml --slurm [--partition P --time T --cpus-per-task C --mem M ...]
//!   reed-exp status MATRIX.toml [--jobs 2]   (how far, each resumable run's step, the time left;
//!                                             with --slurm submissions, the queue's view too)
//!   reed-exp cancel MATRIX.toml               (the matrix's Slurm jobs)
//!   reed-exp report MATRIX.toml|RUNS_DIR
//!
//! Each run lives in `<out>/<preset>-s<seed>/` and logs to `<out>/logs/`. A run that finished
//! (its `.done` marker) is skipped; one that stopped with a checkpoint goes on from it
//! (`--resume`); one that stopped before its first checkpoint starts again. The matrix file:
//!
//! ```toml
//! out = "runs/exp"              # where the runs go
//! scale = "quick"               # tiny, quick or paper
//! tasks = ["walker-walk", "cheetah-run"]
//! methods = ["pebble", "reed-simsiam", "reed-contrastive"]   # the baselines join by themselves
//! feedback = [50, 100]
//! teachers = ["oracle"]
//! seeds = 5                     # seeds 0..5
//! overrides = ["reed.heads=paper"]   # optional: `--set`s for every learned-reward run
//!
//! [variants]                    # optional: one more axis, each a named set of `--set`s
//! default = []
//! lr-half = ["sac.lr=0.00015"]
//! paper-heads = ["reed.heads=paper"]
//! ```
//!
//! `[cells]` gives some cells settings of their own: a key is a task, a method or
//! `task/method`, its value `--set`s for those runs (baselines too, if named), e.g.
//! `"quadruped-walk/reed-contrastive" = ["reed.batch_size=128"]`.
//!
//! `variants` make settings an axis of their own: every learned-reward run of the matrix is
//! run once per variant (named `…-<variant>-s<seed>`; the variant `default`, or one with
//! no sets, keeps the plain name), on top of `overrides`.
//!
//! `[slurm]` says how `--slurm` submits the matrix (`reed_tools::slurm`, docs/cluster.md):
//! `partition`, `time`, `cpus_per_task`, `mem`, `account`, `qos`, `max_running`,
//! `warning_s`, `sbatch = ["--constraint=avx2"]` (extra `#SBATCH` lines) and `preamble`
//! (shell lines before each run: `module load …`); each has its flag, which wins.
//!
//! `overrides` make an ablation: they apply to the learned-reward runs only (the true-reward
//! baselines are the divisor and stay as the preset has them), so give an ablation its own
//! `out` — the report keys cells on every config key in which runs differ, so runs of two
//! settings are never pooled as seeds either way.

#![forbid(unsafe_code)]

use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};
use reed_common::fmt_duration;
use reed_common::run_lock;
use reed_tools::matrix::{Job, Matrix, State, eta, progress, state};
use reed_tools::slurm::{self, SlurmOptions};

#[derive(Parser)]
#[command(name = "reed-exp", version, about = "Runs a matrix of reed experiments, resumably, then the report")]
struct Cli {
    #[command(subcommand)]
    command: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Run what is not finished, `--jobs` at a time (one thread each), then the report; or,
    /// with `--slurm`, submit it to a Slurm cluster as one job array and a report job.
    Run {
        matrix: PathBuf,
        #[arg(long, default_value_t = 2)]
        jobs: usize,
        /// List the runs and what would happen to each (with --slurm: show the batch
        /// scripts); run and submit nothing.
        #[arg(long)]
        dry_run: bool,
        /// Seconds between progress lines (each running run's step, the time left).
        #[arg(long, default_value_t = 600, value_parser = clap::value_parser!(u64).range(1..=86_400))]
        progress_every: u64,
        /// Submit to Slurm (`sbatch`) instead of running here; `reed-exp status` follows it.
        #[arg(long)]
        slurm: bool,
        #[command(flatten)]
        slurm_options: Box<SlurmOptions>,
        /// With --slurm: a file of shell lines run before each task (modules, env).
        #[arg(long, value_name = "FILE")]
        preamble: Option<PathBuf>,
    },
    /// How far the matrix is: finished, resumable (each run's step), not started, and the
    /// time left; for a matrix submitted to Slurm, each run's place in the queue (pending,
    /// running on which node, finished, failed with its exit code and its log's tail).
    Status {
        matrix: PathBuf,
        /// Runs at a time, for the time left.
        #[arg(long, default_value_t = 2)]
        jobs: usize,
    },
    /// Cancel the matrix's Slurm jobs (each running run writes its checkpoint first).
    Cancel { matrix: PathBuf },
    /// The report of a matrix (its file, or its runs directory): report.md, .svg, .png, .csv.
    Report { matrix: PathBuf },
    /// One array task of a Slurm submission (what the batch script runs).
    #[command(hide = true)]
    SlurmTask { submission: PathBuf, index: usize },
}

/// [`eta`] as `run` prints it: the runs in flight count as part-way, the failed ones are
/// left out (they will not run again in this invocation); `?` before any run is timed.
fn eta_while_running(
    out: &Path,
    all: &[Job],
    running: &[(Child, &Job, State, Instant)],
    failed: &[String],
    jobs: usize,
) -> String {
    let names: Vec<&str> = running.iter().map(|r| r.1.name.as_str()).collect();
    let pending: Vec<(&Job, State)> =
        all.iter().filter(|j| !failed.contains(&j.name)).map(|j| (j, state(out, j))).collect();
    eta(out, &pending, &names, jobs).map_or("?".into(), |(t, _)| fmt_duration(t))
}

fn run(matrix: &Path, jobs: usize, dry_run: bool, progress_every: Duration) -> Result<()> {
    let m = Matrix::load(matrix)?;
    let all = m.runs()?;
    let out = &m.out;
    std::fs::create_dir_all(out.join("logs")).with_context(|| format!("creating {}", out.display()))?;
    let bin = out.join("bin/reed-local");
    if !dry_run {
        prepare(out, &all)?;
    }
    let mut queue: VecDeque<(&Job, State)> =
        all.iter().map(|j| (j, state(out, j))).filter(|(_, s)| *s != State::Done).collect();
    let done_before = all.len() - queue.len();
    println!(
        "reed-exp: {} runs in {}: {done_before} finished, {} to resume, {} to start; {jobs} at a time",
        all.len(),
        out.display(),
        queue.iter().filter(|(_, s)| *s == State::Resumable).count(),
        queue.iter().filter(|(_, s)| *s == State::Fresh).count()
    );
    if dry_run {
        for (j, s) in &queue {
            let sets: String = j.sets.iter().map(|s| format!(", --set {s}")).collect();
            println!("  {:?}: {} (preset {}, seed {}{sets})", s, j.name, j.preset, j.seed);
        }
        return Ok(());
    }
    let start = Instant::now();
    let mut running: Vec<(Child, &Job, State, Instant)> = Vec::new();
    let (mut finished, mut failed) = (0usize, Vec::new());
    let mut last_progress = Instant::now();
    while !queue.is_empty() || !running.is_empty() {
        while running.len() < jobs.max(1)
            && let Some((job, st)) = queue.pop_front()
        {
            match start_job(out, &bin, job, st)? {
                Some(child) => running.push((child, job, st, Instant::now())),
                None => failed.push(job.name.clone()),
            }
        }
        std::thread::sleep(Duration::from_millis(500));
        if last_progress.elapsed() >= progress_every {
            last_progress = Instant::now();
            let eta = eta_while_running(out, &all, &running, &failed, jobs);
            let steps: Vec<String> = running
                .iter()
                .map(|(_, j, _, _)| match progress(out, j) {
                    Some((step, _)) => format!("{} at step {step} of {}", j.name, j.total_steps),
                    None => format!("{} before its first evaluation", j.name),
                })
                .collect();
            println!("       {} | {} left | ETA {eta}", steps.join(", "), queue.len() + running.len());
        }
        let mut i = 0;
        while i < running.len() {
            if let Some(status) = running[i].0.try_wait()? {
                let (_, job, st, t0) = running.swap_remove(i);
                let wall = t0.elapsed().as_secs_f64();
                if status.success() {
                    std::fs::write(job.done_marker(out), "")?;
                    finished += 1;
                } else {
                    failed.push(job.name.clone());
                }
                let left = queue.len() + running.len();
                let eta = eta_while_running(out, &all, &running, &failed, jobs);
                let wall = if st == State::Resumable {
                    format!("{} (resumed)", fmt_duration(wall))
                } else {
                    fmt_duration(wall)
                };
                println!(
                    "{} {} in {} | {}/{} finished | {left} left | ETA {eta}",
                    if status.success() { "done  " } else { "FAILED" },
                    job.name,
                    wall,
                    done_before + finished,
                    all.len()
                );
            } else {
                i += 1;
            }
        }
    }
    println!("reed-exp: {finished} runs in {}", fmt_duration(start.elapsed().as_secs_f64()));
    if !failed.is_empty() {
        bail!("{} runs failed (logs in {}): {}", failed.len(), out.join("logs").display(), failed.join(", "));
    }
    report(out)
}

/// The matrix's own copy of the `reed-local` beside this binary (each run uses it, so
/// rebuilding the tree mid-matrix changes nothing of a running experiment), and a `.done`
/// marker for every run that finished while no reed-exp watched.
fn prepare(out: &Path, all: &[Job]) -> Result<()> {
    let exe = std::env::current_exe()?;
    let here = exe.parent().context("reed-exp's directory")?;
    std::fs::create_dir_all(out.join("bin"))?;
    // reed-exp too: a Slurm task runs `bin/reed-exp slurm-task`, the report job `report`.
    for (from, name) in [(here.join("reed-local"), "reed-local"), (exe.clone(), "reed-exp")] {
        // Copied beside and renamed over: a binary still running from an earlier invocation
        // keeps its own file.
        let tmp = out.join(format!("bin/{name}.new"));
        std::fs::copy(&from, &tmp).with_context(|| format!("copying {} (build it first)", from.display()))?;
        std::fs::rename(&tmp, out.join("bin").join(name))?;
    }
    for (j, s) in all.iter().map(|j| (j, state(out, j))) {
        if s == State::Done && !j.done_marker(out).exists() {
            std::fs::write(j.done_marker(out), "")?;
        }
    }
    Ok(())
}

/// Starts `job` (niced, its log appended to), fresh or resuming as `st` says; `None` when a
/// learner holds its run directory now: another invocation's run in flight, neither cleared
/// (a run before its first checkpoint looks fresh) nor started beside it.
fn start_job(out: &Path, bin: &Path, job: &Job, st: State) -> Result<Option<Child>> {
    let run_dir = out.join(&job.name);
    if let Some(h) = run_lock::holder(&run_dir) {
        println!("held   {}: a learner ({h}) has it; another reed-exp run? left to it", job.name);
        return Ok(None);
    }
    if st == State::Fresh {
        // A run that stopped before its first checkpoint starts again from nothing.
        let _ = std::fs::remove_dir_all(&run_dir);
    }
    // Appended: a resumed run's log keeps the stopped attempt's.
    let log = std::fs::OpenOptions::new().create(true).append(true).open(job.log(out))?;
    // Niced: a matrix shares this host with whoever works on it.
    let train = job.train_command(out, bin, st);
    let mut cmd = Command::new("nice");
    cmd.args(["-n", "10"]).arg(train.get_program()).args(train.get_args());
    let child = cmd.stdout(Stdio::null()).stderr(log).spawn().context("starting reed-local")?;
    println!("start  {}{}", job.name, if st == State::Resumable { " (resuming)" } else { "" });
    Ok(Some(child))
}

/// `<out>/report.md` (the tables), `report.svg`/`.png` (the curves), `report.csv`.
fn report(out: &Path) -> Result<()> {
    let title = format!("{}", out.display());
    let (c, md) = reed_tools::report::write(&[out.to_path_buf()], &out.join("report.svg"), &title)?;
    std::fs::write(out.join("report.md"), &md)?;
    print!("{md}");
    if !c.unfinished.is_empty() {
        println!("left out (unfinished): {}", c.unfinished.join(", "));
    }
    println!("report: {0}/report.md, {0}/report.png, {0}/report.svg, {0}/report.csv", out.display());
    Ok(())
}

fn status(matrix: &Path, jobs: usize) -> Result<()> {
    let m = Matrix::load(matrix)?;
    let all = m.runs()?;
    // Each run's state once: it is read off the disk. A run whose directory a learner holds
    // now is in flight (a `reed-exp run` elsewhere), whatever its checkpoint says.
    let runs: Vec<(&Job, State)> = all.iter().map(|j| (j, state(&m.out, j))).collect();
    let holders: Vec<(&Job, run_lock::Holder)> = runs
        .iter()
        .filter(|(_, st)| *st != State::Done)
        .filter_map(|&(j, _)| run_lock::holder(&m.out.join(&j.name)).map(|h| (j, h)))
        .collect();
    let running: Vec<&str> = holders.iter().map(|(j, _)| j.name.as_str()).collect();
    let count = |s| runs.iter().filter(|(j, st)| *st == s && !running.contains(&j.name.as_str())).count();
    println!(
        "{}: {} runs: {} finished, {} running, {} resumable, {} not started",
        m.out.display(),
        all.len(),
        count(State::Done),
        running.len(),
        count(State::Resumable),
        count(State::Fresh)
    );
    let line = |what: &str, j: &Job| match progress(&m.out, j) {
        Some((step, wall)) => println!(
            "  {what}: step {step} of {} ({:.0} %), {} of wall so far",
            j.total_steps,
            100.0 * step as f64 / j.total_steps as f64,
            fmt_duration(wall)
        ),
        None => println!("  {what}: no evaluation yet"),
    };
    for (j, h) in &holders {
        line(&format!("running {} ({h})", j.name), j);
    }
    for (j, _) in runs.iter().filter(|(j, st)| *st == State::Resumable && !running.contains(&j.name.as_str())) {
        line(&format!("resumable {}", j.name), j);
    }
    if count(State::Done) < all.len() {
        match eta(&m.out, &runs, &running, jobs) {
            Some((t, basis)) => println!("  ETA at {jobs} at a time: {} ({basis})", fmt_duration(t)),
            None => println!("  ETA at {jobs} at a time: ? (no run of this matrix timed yet)"),
        }
    }
    slurm::print_status(&m.out)?;
    Ok(())
}

/// `run --slurm`: the matrix's binaries copied into `<out>/bin`, its unfinished runs
/// submitted (none while an earlier submission of it is in the queue).
fn submit(matrix: &Path, options: SlurmOptions, preamble: Option<&Path>, dry_run: bool) -> Result<()> {
    let m = Matrix::load(matrix)?;
    let options = m.slurm.clone().with_flags(options, preamble)?;
    let all = m.runs()?;
    let out = &m.out;
    let queued = slurm::in_queue(out)?;
    if !queued.is_empty() {
        bail!(
            "{} is in the queue already ({}): `reed-exp status {}` follows it, `reed-exp cancel` stops it",
            out.display(),
            queued.join(", "),
            matrix.display()
        );
    }
    std::fs::create_dir_all(out.join("logs")).with_context(|| format!("creating {}", out.display()))?;
    prepare(out, &all)?;
    let left: Vec<&Job> = all.iter().filter(|j| state(out, j) != State::Done).collect();
    if left.is_empty() {
        println!("reed-exp: all {} runs in {} finished; nothing to submit", all.len(), out.display());
        return report(out);
    }
    let Some(sub) = slurm::submit(out, &left, &options, dry_run)? else { return Ok(()) };
    println!(
        "reed-exp: submitted {} of {} runs in {} as array job {} (tasks 0-{}), the report as job {} after it",
        left.len(),
        all.len(),
        out.display(),
        sub.jobs.array,
        left.len() - 1,
        sub.jobs.report
    );
    println!("  follow it: reed-exp status {0}; stop it: reed-exp cancel {0}", matrix.display());
    Ok(())
}

/// The runs directory a `report` argument names: a matrix file's `out`, or a directory.
fn runs_dir(target: &Path) -> Result<PathBuf> {
    if target.is_dir() { Ok(target.to_path_buf()) } else { Ok(Matrix::load(target)?.out) }
}

fn main() -> std::process::ExitCode {
    reed_common::cli::exit(try_main())
}

fn try_main() -> Result<()> {
    reed_common::end_quietly_when_stdout_closes();
    match Cli::parse().command {
        Cmd::Run { matrix, jobs, dry_run, progress_every, slurm, slurm_options, preamble } => {
            if slurm {
                submit(&matrix, *slurm_options, preamble.as_deref(), dry_run)
            } else {
                if !slurm_options.is_empty() || preamble.is_some() {
                    bail!("the Slurm options (--partition, --time, ...) go with --slurm");
                }
                run(&matrix, jobs, dry_run, Duration::from_secs(progress_every))
            }
        }
        Cmd::Status { matrix, jobs } => status(&matrix, jobs),
        Cmd::Cancel { matrix } => {
            let out = Matrix::load(&matrix)?.out;
            let ids = slurm::cancel(&out)?;
            if ids.is_empty() {
                println!("reed-exp: nothing of {} is in the queue", out.display());
            } else {
                println!(
                    "reed-exp: cancelled {} (running runs write their checkpoint on Slurm's SIGTERM; `reed-exp run --slurm` goes on from them)",
                    ids.join(", ")
                );
            }
            Ok(())
        }
        Cmd::Report { matrix } => report(&runs_dir(&matrix)?),
        Cmd::SlurmTask { submission, index } => {
            let code = slurm::task(&submission, index)?;
            if code != 0 {
                std::process::exit(code);
            }
            Ok(())
        }
    }
}
