//! An experiment matrix: the file `reed-exp` reads (tasks × methods × feedback amounts ×
//! teachers × seeds, variants and cells; see `reed-exp`'s docs), the runs it expands to,
//! where each stands on disk, and the time left. One home for both runners: `reed-exp run`
//! on this host and `reed-exp run --slurm` on a cluster ([`crate::slurm`]).

use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{Context, Result, bail};
use reed_common::presets::{METHODS, Method, Preset};
use reed_common::runlog::files;
use serde::{Deserialize, Serialize};

/// A matrix file (the module's docs show one).
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Matrix {
    pub out: PathBuf,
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
    /// How `reed-exp run --slurm` submits it (flags override).
    #[serde(default)]
    pub slurm: crate::slurm::SlurmOptions,
}

impl Matrix {
    fn default_teachers() -> Vec<String> {
        vec!["oracle".into()]
    }

    pub fn load(path: &Path) -> Result<Matrix> {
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
    pub fn runs(&self) -> Result<Vec<Job>> {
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

/// One run of a matrix: `reed-local train` of a preset and seed, with `--set`s, into
/// `<out>/<name>/`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Job {
    pub name: String,
    pub preset: String,
    pub seed: u32,
    pub sets: Vec<String>,
    /// Environment steps the run trains for (its preset's, after the sets).
    pub total_steps: u64,
}

impl Job {
    /// `<out>/<name>.done`: the run finished (under this runner's eyes or not).
    pub fn done_marker(&self, out: &Path) -> PathBuf {
        out.join(format!("{}.done", self.name))
    }

    /// `<out>/logs/<name>.log`: the run's stderr, every attempt's, appended.
    pub fn log(&self, out: &Path) -> PathBuf {
        out.join("logs").join(format!("{}.log", self.name))
    }

    /// `bin train` of this run into `out`, fresh or resuming as `st` says (stdout and stderr
    /// left to the caller).
    pub fn train_command(&self, out: &Path, bin: &Path, st: State) -> Command {
        let mut cmd = Command::new(bin);
        cmd.args(["train", "--preset", &self.preset, "--seed"]);
        cmd.arg(self.seed.to_string()).args(["--name", &self.name]).arg("--runs-dir").arg(out);
        for set in &self.sets {
            cmd.args(["--set", set]);
        }
        if st == State::Resumable {
            cmd.arg("--resume");
        }
        cmd
    }
}

/// Where a run stands, by what is on disk.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum State {
    Done,
    Resumable,
    Fresh,
}

/// A run's [`State`], read off `out`.
pub fn state(out: &Path, job: &Job) -> State {
    let run = out.join(&job.name);
    // `actor.safetensors` is written when a run ends: a run that finished while reed-exp was
    // gone (before it wrote the marker) is finished all the same.
    if job.done_marker(out).exists() || run.join(files::ACTOR_WEIGHTS).exists() {
        State::Done
    } else if [files::CHECKPOINT, files::CHECKPOINT_OLD].iter().any(|c| run.join(c).join("state.bin").exists()) {
        State::Resumable
    } else {
        State::Fresh
    }
}

/// How far a run that goes on from its checkpoint got, by its metrics: the last evaluation's
/// step and the wall to it (summed over its attempts). `None` before its first evaluation.
pub fn progress(out: &Path, job: &Job) -> Option<(u64, f64)> {
    let curve = crate::curves::read_run(&out.join(&job.name)).ok()?;
    curve.points.last().map(|&(step, _)| (step, curve.wall_s))
}

/// Time left for the matrix at `jobs` at a time: a run in flight by its own estimate (the
/// `eta.json` its progress line last wrote: the learner's model by phase and pace, less the
/// time since); a run stopped part-way by the estimate it wrote last, as it stood when the run
/// stopped (nothing has run since; the steps between its checkpoint and that line, which it
/// runs again, are not counted: a few minutes at the checkpoint cadence of a long run); any
/// other unfinished run by its whole wall (the mean
/// of this matrix's finished runs of its preset and settings, else of all its finished runs,
/// else what the runs part-way through extrapolate to) times the share of it left, laid on
/// `jobs` slots as `run` starts them. The walls are the runs' own, read from their metrics,
/// so the estimate holds across sittings and does not move with whichever run happened to
/// finish last. `runs` are the runs counted, each with its [`state`]. `None` before any run
/// is timed; with it, what it rests on, in words.
pub fn eta(out: &Path, runs: &[(&Job, State)], running: &[&str], jobs: usize) -> Option<(f64, String)> {
    let key = |j: &Job| (j.preset.clone(), j.sets.clone());
    let mut finished: std::collections::BTreeMap<(String, Vec<String>), Vec<f64>> = Default::default();
    // (run, share of it done, its own estimate of the seconds it has left)
    let mut left: Vec<(&Job, f64, Option<f64>)> = Vec::new();
    let now_unix_s = reed_common::runlog::EtaRecord::now_unix_s();
    let (mut own, mut stopped) = (0, 0);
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
                let in_flight = running.contains(&j.name.as_str());
                let estimate = reed_common::runlog::EtaRecord::read(&out.join(&j.name))
                    .map(|r| if in_flight { r.remaining_at(now_unix_s) } else { r.remaining_s });
                if estimate.is_some() {
                    if in_flight { own += 1 } else { stopped += 1 }
                }
                left.push((j, done, estimate));
            }
            _ => left.push((j, 0.0, None)),
        }
    }
    let mean = |v: &[f64]| (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64);
    let every: Vec<f64> = finished.values().flatten().copied().collect();
    let (fallback, mut basis) = match (mean(&every), mean(&extrapolated)) {
        (Some(m), _) => (m, format!("as this matrix's {} finished runs took", every.len())),
        (None, Some(m)) => (m, format!("extrapolated from {} runs part-way, none finished", extrapolated.len())),
        (None, None) => return None,
    };
    let by_own = match (own, stopped) {
        (0, 0) => None,
        (o, 0) => Some(format!("{o} in flight by their own estimate")),
        (0, s) => Some(format!("{s} stopped part-way by the estimate they last wrote")),
        (o, s) => Some(format!("{o} in flight by their own estimate, {s} stopped part-way by the one they last wrote")),
    };
    if let Some(by_own) = by_own {
        basis = format!("{by_own}, the rest {basis}");
    }
    // The runs in flight go on where they are; the rest start, in the matrix's order, as a
    // slot frees: the time left is when the last slot is done.
    left.sort_by_key(|(j, ..)| !running.contains(&j.name.as_str()));
    let mut slots = vec![0.0f64; jobs.max(1)];
    for (j, done, estimate) in &left {
        let whole = finished.get(&key(j)).and_then(|w| mean(w)).unwrap_or(fallback);
        let first_free = slots.iter_mut().min_by(|a, b| a.total_cmp(b)).expect("one slot at least");
        *first_free += estimate.unwrap_or(whole * (1.0 - done));
    }
    Some((slots.into_iter().fold(0.0, f64::max), basis))
}
