//! `reed-exp`: runs a matrix of presets (tasks × methods × feedback amounts × teachers ×
//! seeds) as `reed-local train` processes, a few at a time, then the report.
//!
//!   reed-exp run MATRIX.toml [--jobs 2] [--dry-run]
//!   reed-exp status MATRIX.toml [--jobs 2]   (how far, each resumable run's step, the time left)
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
use reed_common::presets::{METHODS, Method, Preset};
use reed_common::run_lock;
use reed_common::runlog::files;
use serde::Deserialize;

#[derive(Parser)]
#[command(name = "reed-exp", version, about = "Runs a matrix of reed experiments, resumably, then the report")]
struct Cli {
    #[command(subcommand)]
    command: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Run what is not finished, `--jobs` at a time (one thread each), then the report.
    Run {
        matrix: PathBuf,
        #[arg(long, default_value_t = 2)]
        jobs: usize,
        /// List the runs and what would happen to each; run nothing.
        #[arg(long)]
        dry_run: bool,
        /// Seconds between progress lines (each running run's step, the time left).
        #[arg(long, default_value_t = 600, value_parser = clap::value_parser!(u64).range(1..=86_400))]
        progress_every: u64,
    },
    /// How far the matrix is: finished, resumable (each run's step), not started, and the
    /// time left.
    Status {
        matrix: PathBuf,
        /// Runs at a time, for the time left.
        #[arg(long, default_value_t = 2)]
        jobs: usize,
    },
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct Matrix {
    out: PathBuf,
    scale: String,
    tasks: Vec<String>,
    methods: Vec<String>,
    #[serde(default)]
    feedback: Vec<usize>,
    #[serde(default = "Matrix::default_teachers")]
    teachers: Vec<String>,
    seeds: u32,
    #[serde(default)]
    overrides: Vec<String>,
    #[serde(default)]
    variants: std::collections::BTreeMap<String, Vec<String>>,
    #[serde(default)]
    cells: std::collections::BTreeMap<String, Vec<String>>,
}

impl Matrix {
    fn default_teachers() -> Vec<String> {
        vec!["oracle".into()]
    }

    fn load(path: &Path) -> Result<Matrix> {
        let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
        // `m.toml:3:1: unknown field `seed`, did you mean `seeds`?`, not the TOML and its excerpt.
        let m: Matrix = toml::from_str(&text)
            .map_err(|e| reed_common::config::toml_file_error(&path.display().to_string(), &text, &e))?;
        if m.seeds == 0 || m.tasks.is_empty() || m.methods.is_empty() {
            bail!("{}: tasks, methods and seeds must not be empty", path.display());
        }
        if let Some(v) = m
            .variants
            .keys()
            .find(|v| v.is_empty() || !v.chars().all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_'))
        {
            bail!("{}: variant {v:?}: a name of letters, digits, '-' and '_'", path.display());
        }
        Ok(m)
    }

    /// Every run, seed-major: after the first pass every cell has one seed.
    fn runs(&self) -> Result<Vec<Job>> {
        let mut methods: Vec<Method> = Vec::new();
        for name in &self.methods {
            let Some(&(_, m)) = METHODS.iter().find(|(n, _)| n == name) else {
                let choices: Vec<&str> = METHODS.iter().map(|(n, _)| *n).collect();
                bail!("method {name}: not one of {}", choices.join(", "));
            };
            for m in [m.baseline(), m] {
                if !methods.contains(&m) {
                    methods.push(m);
                }
            }
        }
        let mut out = Vec::new();
        for seed in 0..self.seeds {
            for task in &self.tasks {
                for &m in &methods {
                    let presets: Vec<String> = if m.is_baseline() {
                        vec![format!("{}/{task}/{m}", self.scale)]
                    } else {
                        if self.feedback.is_empty() {
                            bail!("method {m} learns its reward: give `feedback` amounts");
                        }
                        self.feedback
                            .iter()
                            .flat_map(|f| {
                                self.teachers.iter().map(move |t| format!("{}/{task}/{m}/{f}/{t}", self.scale))
                            })
                            .collect()
                    };
                    // The variants axis (learned-reward runs only: the baselines are the divisor).
                    let plain = [(String::new(), Vec::new())];
                    let variants: Vec<(String, Vec<String>)> = if m.is_baseline() || self.variants.is_empty() {
                        plain.to_vec()
                    } else {
                        self.variants.iter().map(|(k, v)| (k.clone(), v.clone())).collect()
                    };
                    for p in presets {
                        // Parsing names any bad scale, task, amount or teacher now, not mid-run.
                        let preset: Preset = p.parse().map_err(|e| anyhow::anyhow!("preset {p}: {e}"))?;
                        // This cell's own settings: by task, method, or both.
                        let cell: Vec<String> = [task.clone(), m.to_string(), format!("{task}/{m}")]
                            .iter()
                            .filter_map(|k| self.cells.get(k))
                            .flatten()
                            .cloned()
                            .collect();
                        for (variant, extra) in &variants {
                            let mut sets = if m.is_baseline() { Vec::new() } else { self.overrides.clone() };
                            sets.extend(cell.iter().cloned());
                            sets.extend(extra.iter().cloned());
                            // A bad override fails now, naming the key, not in every run.
                            let total_steps = preset
                                .config()
                                .with_overrides(&sets)
                                .map_err(|e| anyhow::anyhow!("preset {p} {variant}: {e}"))?
                                .num_train_steps;
                            let tag = if variant.is_empty() || variant == "default" || extra.is_empty() {
                                String::new()
                            } else {
                                format!("-{variant}")
                            };
                            out.push(Job {
                                name: format!("{}{tag}-s{seed}", p.replace('/', "-")),
                                preset: preset.to_string(),
                                seed,
                                sets,
                                total_steps,
                            });
                        }
                    }
                }
            }
        }
        Ok(out)
    }
}

struct Job {
    name: String,
    preset: String,
    seed: u32,
    sets: Vec<String>,
    /// Environment steps the run trains for (its preset's, after the sets).
    total_steps: u64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum State {
    Done,
    Resumable,
    Fresh,
}

fn state(out: &Path, job: &Job) -> State {
    let run = out.join(&job.name);
    // `actor.safetensors` is written when a run ends: a run that finished while reed-exp was
    // gone (before it wrote the marker) is finished all the same.
    if out.join(format!("{}.done", job.name)).exists() || run.join(files::ACTOR_WEIGHTS).exists() {
        State::Done
    } else if [files::CHECKPOINT, files::CHECKPOINT_OLD].iter().any(|c| run.join(c).join("state.bin").exists()) {
        State::Resumable
    } else {
        State::Fresh
    }
}

/// How far a run that goes on from its checkpoint got, by its metrics: the last evaluation's
/// step and the wall to it (summed over its attempts). `None` before its first evaluation.
fn progress(out: &Path, job: &Job) -> Option<(u64, f64)> {
    let curve = reed_tools::curves::read_run(&out.join(&job.name)).ok()?;
    curve.points.last().map(|&(step, _)| (step, curve.wall_s))
}

/// Time left for the matrix at `jobs` at a time: each unfinished run's whole wall (the mean
/// of this matrix's finished runs of its preset and settings, else of all its finished runs,
/// else what the runs part-way through extrapolate to) times the share of it left, laid on
/// `jobs` slots as `run` starts them. The walls are the runs' own, read from their metrics,
/// so the estimate holds across sittings and does not move with whichever run happened to
/// finish last. `runs` are the runs counted, each with its [`state`]. `None` before any run
/// is timed; with it, what it rests on, in words.
fn eta(out: &Path, runs: &[(&Job, State)], running: &[&str], jobs: usize) -> Option<(f64, String)> {
    let key = |j: &Job| (j.preset.clone(), j.sets.clone());
    let mut finished: std::collections::BTreeMap<(String, Vec<String>), Vec<f64>> = Default::default();
    let mut left: Vec<(&Job, f64)> = Vec::new(); // (run, share of it done)
    let mut extrapolated = Vec::new();
    for &(j, st) in runs {
        match st {
            State::Done => {
                if let Some((_, wall)) = progress(out, j) {
                    finished.entry(key(j)).or_default().push(wall);
                }
            }
            // A run with no checkpoint starts again from nothing, unless it is running now.
            s if s == State::Resumable || running.contains(&j.name.as_str()) => {
                let (step, wall) = progress(out, j).unwrap_or((0, 0.0));
                let done = (step as f64 / j.total_steps as f64).min(1.0);
                if done >= 0.1 {
                    extrapolated.push(wall / done);
                }
                left.push((j, done));
            }
            _ => left.push((j, 0.0)),
        }
    }
    let mean = |v: &[f64]| (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64);
    let every: Vec<f64> = finished.values().flatten().copied().collect();
    let (fallback, basis) = match (mean(&every), mean(&extrapolated)) {
        (Some(m), _) => (m, format!("as this matrix's {} finished runs took", every.len())),
        (None, Some(m)) => (m, format!("extrapolated from {} runs part-way, none finished", extrapolated.len())),
        (None, None) => return None,
    };
    // The runs in flight go on where they are; the rest start, in the matrix's order, as a
    // slot frees: the time left is when the last slot is done.
    left.sort_by_key(|(j, _)| !running.contains(&j.name.as_str()));
    let mut slots = vec![0.0f64; jobs.max(1)];
    for (j, done) in &left {
        let whole = finished.get(&key(j)).and_then(|w| mean(w)).unwrap_or(fallback);
        let first_free = slots.iter_mut().min_by(|a, b| a.total_cmp(b)).expect("one slot at least");
        *first_free += whole * (1.0 - done);
    }
    Some((slots.into_iter().fold(0.0, f64::max), basis))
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
                    std::fs::write(out.join(format!("{}.done", job.name)), "")?;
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
    let here = std::env::current_exe()?.parent().context("reed-exp's directory")?.join("reed-local");
    std::fs::create_dir_all(out.join("bin"))?;
    // Copied beside and renamed over: a reed-local still running from an earlier invocation
    // keeps its own file.
    let tmp = out.join("bin/reed-local.new");
    std::fs::copy(&here, &tmp).with_context(|| format!("copying {} (build it first)", here.display()))?;
    std::fs::rename(&tmp, out.join("bin/reed-local"))?;
    for (j, s) in all.iter().map(|j| (j, state(out, j))) {
        if s == State::Done && !out.join(format!("{}.done", j.name)).exists() {
            std::fs::write(out.join(format!("{}.done", j.name)), "")?;
        }
    }
    Ok(())
}

/// Starts `job` (niced, its log appended to), fresh or resuming as `st` says; `None` when a
/// learner holds its run directory now: another invocation's run in flight, neither cleared
/// (a run before its first checkpoint looks fresh) nor started beside it.
fn start_job(out: &Path, bin: &Path, job: &Job, st: State) -> Result<Option<Child>> {
    let run_dir = out.join(&job.name);
    if let Some(pid) = run_lock::holder(&run_dir) {
        println!("held   {}: a learner (pid {pid}) has it; another reed-exp run? left to it", job.name);
        return Ok(None);
    }
    if st == State::Fresh {
        // A run that stopped before its first checkpoint starts again from nothing.
        let _ = std::fs::remove_dir_all(&run_dir);
    }
    // Appended: a resumed run's log keeps the stopped attempt's.
    let log = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(out.join("logs").join(format!("{}.log", job.name)))?;
    let mut cmd = Command::new("nice");
    cmd.args(["-n", "10"]).arg(bin).args(["train", "--preset", &job.preset, "--seed"]);
    cmd.arg(job.seed.to_string()).args(["--name", &job.name]).arg("--runs-dir").arg(out);
    for set in &job.sets {
        cmd.args(["--set", set]);
    }
    if st == State::Resumable {
        cmd.arg("--resume");
    }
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
    let holders: Vec<(&Job, u32)> = runs
        .iter()
        .filter(|(_, st)| *st != State::Done)
        .filter_map(|&(j, _)| run_lock::holder(&m.out.join(&j.name)).map(|pid| (j, pid)))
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
    for (j, pid) in &holders {
        line(&format!("running {} (pid {pid})", j.name), j);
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
    Ok(())
}

fn main() -> std::process::ExitCode {
    reed_common::cli::exit(try_main())
}

fn try_main() -> Result<()> {
    reed_common::end_quietly_when_stdout_closes();
    match Cli::parse().command {
        Cmd::Run { matrix, jobs, dry_run, progress_every } => {
            run(&matrix, jobs, dry_run, Duration::from_secs(progress_every))
        }
        Cmd::Status { matrix, jobs } => status(&matrix, jobs),
    }
}
