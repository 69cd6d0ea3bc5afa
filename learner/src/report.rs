//! A comparison of methods over seeds, as the paper reports it: normalised returns
//! (mean ± std) in a markdown table shaped like its Table 1 (and, over several teachers,
//! one shaped like its Table 9), learning curves (mean with a
//! ±1 std band, one panel per task and feedback amount) as SVG and PNG, a CSV of every
//! evaluation, and the reward model's diagnostics per method.
//!
//! The normalised return follows the paper (its eq. 3, after B-Pref) and DESIGN.md §6: the
//! learned-reward policy's true return divided by that of the true-reward baseline (SAC for
//! PEBBLE-family methods, PPO for PrefPPO-family ones), averaged over training, **matched by
//! seed**: seed s is divided by the baseline's seed s; a seed the baseline lacks is divided
//! by the baseline seeds' mean curve (the table counts how many were matched). We divide the
//! averages, not average the per-evaluation ratios: early in a run the baseline's return is
//! ≈ 0 (cheetah: 0.1 at 5k steps) and a per-step ratio there is unbounded noise, while the
//! ratio of the areas under the two curves weights every evaluation by what is at stake.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use plotters::coord::Shift;
use plotters::prelude::*;
use reed_common::config::{RewardSource, RunConfig};
use reed_common::presets::Method;

use crate::curves::{Curve, CurveError, read_run};

#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    #[error(transparent)]
    Curve(#[from] CurveError),
    #[error("{path}: {source}")]
    Read { path: PathBuf, source: std::io::Error },
    #[error("{path}: {source}")]
    Config { path: PathBuf, source: reed_common::config::ConfigError },
    #[error("no finished runs under {0}")]
    Empty(String),
    #[error("run {name} is in both {} and {}: a seed would count twice", first.display(), second.display())]
    Duplicate { name: String, first: PathBuf, second: PathBuf },
    #[error("{task}: no finished {baseline} (true reward) run to normalise by")]
    NoBaseline { task: String, baseline: &'static str },
}

/// The reward model's diagnostics over a run's feedback rounds (see `diagnostics`).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct RunDiagnostics {
    /// Mean over rounds of the accuracy on each round's labels before training on them.
    pub heldout_accuracy: Option<f64>,
    /// Predicted vs true reward over replay after the last round.
    pub reward_true_corr: Option<f64>,
    /// Mean over updates of the relative change of predictions on the probe.
    pub update_relative: Option<f64>,
}

/// One finished run.
#[derive(Debug, Clone)]
pub struct RunResult {
    pub name: String,
    pub task: String,
    pub method: Method,
    /// The label budget and teacher (`None` for the true-reward baselines).
    pub feedback: Option<usize>,
    pub teacher: Option<String>,
    pub seed: u32,
    pub curve: Curve,
    pub diagnostics: RunDiagnostics,
    /// The commit that made the run (`a+b` when a resume went on with another; from its
    /// metrics' `start`/`resume_build` lines: older runs have none).
    pub commit: Option<String>,
}

/// What a directory of runs holds.
#[derive(Debug, Default)]
pub struct Collected {
    pub runs: Vec<RunResult>,
    /// Runs whose last evaluation is not at `num_train_steps` (running or stopped).
    pub unfinished: Vec<String>,
    /// Runs on a reused reward model (`reward = "model"`): not a method of the table.
    pub reused: Vec<String>,
}

/// The run's reward diagnostics and the commit that started it.
fn run_meta(run: &Path) -> (RunDiagnostics, Option<String>) {
    let text = std::fs::read_to_string(run.join("metrics.jsonl")).unwrap_or_default();
    let lines: Vec<serde_json::Value> =
        text.lines().filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok()).collect();
    // The commit that started it and those that went on with it after a resume.
    let mut commits: Vec<&str> = lines
        .iter()
        .filter(|v| v["kind"] == "start" || v["kind"] == "resume_build")
        .filter_map(|v| v["commit"].as_str())
        .collect();
    commits.dedup();
    let commit = (!commits.is_empty()).then(|| commits.join("+"));
    let rounds: Vec<&serde_json::Value> = lines.iter().filter(|v| v["kind"] == "feedback_round").collect();
    let mean = |key: &str| {
        let xs: Vec<f64> = rounds.iter().filter_map(|r| r[key].as_f64()).filter(|x| x.is_finite()).collect();
        (!xs.is_empty()).then(|| xs.iter().sum::<f64>() / xs.len() as f64)
    };
    // Round 0's model is untrained (runs before that was left out wrote its accuracy too).
    let heldout: Vec<f64> = rounds
        .iter()
        .filter(|r| r["round"].as_u64().is_some_and(|k| k > 0))
        .filter_map(|r| r["heldout_accuracy"].as_f64())
        .collect();
    let d = RunDiagnostics {
        heldout_accuracy: (!heldout.is_empty()).then(|| heldout.iter().sum::<f64>() / heldout.len() as f64),
        reward_true_corr: rounds.iter().rev().find_map(|r| r["reward_true_corr"].as_f64()),
        update_relative: mean("reward_update_relative"),
    };
    (d, commit)
}

/// The runs in the subdirectories of `dirs` (each run a directory with a `config.toml`). A
/// run name found in two of them is an error: the same seed counted twice would narrow
/// every std.
pub fn collect(dirs: &[PathBuf]) -> Result<Collected, ReportError> {
    let mut paths: Vec<PathBuf> = Vec::new();
    for dir in dirs {
        let entries = std::fs::read_dir(dir).map_err(|source| ReportError::Read { path: dir.to_path_buf(), source })?;
        let mut here: Vec<PathBuf> = entries.filter_map(|e| e.ok().map(|e| e.path())).filter(|p| p.is_dir()).collect();
        here.sort();
        paths.extend(here);
    }
    let mut out = Collected::default();
    let mut seen: BTreeMap<String, PathBuf> = BTreeMap::new();
    for run in paths {
        let config = run.join("config.toml");
        if !config.exists() {
            continue;
        }
        let cfg = RunConfig::from_file(&config).map_err(|source| ReportError::Config { path: config, source })?;
        if let Some(first) = seen.insert(cfg.name.clone(), run.clone()) {
            return Err(ReportError::Duplicate { name: cfg.name, first, second: run });
        }
        if cfg.reward == RewardSource::Model {
            out.reused.push(cfg.name);
            continue;
        }
        let curve = match read_run(&run) {
            Ok(c) => c,
            // A run being written (or killed mid-line) is not finished; it spoils no report.
            Err(CurveError::Empty(_) | CurveError::Parse { .. }) => {
                out.unfinished.push(cfg.name);
                continue;
            }
            Err(e) => return Err(e.into()),
        };
        if curve.points.last().map(|p| p.0) != Some(cfg.num_train_steps) {
            out.unfinished.push(cfg.name);
            continue;
        }
        let learned = cfg.reward == RewardSource::Learned;
        let pebble = cfg.pebble.as_ref().filter(|_| learned);
        let (diagnostics, commit) = run_meta(&run);
        out.runs.push(RunResult {
            name: cfg.name.clone(),
            task: cfg.task.clone(),
            method: Method::of(&cfg),
            feedback: pebble.map(|p| p.max_feedback),
            teacher: pebble.map(|p| p.teacher.clone()),
            seed: cfg.seed,
            curve,
            diagnostics,
            commit,
        });
    }
    if out.runs.is_empty() {
        return Err(ReportError::Empty(dirs.iter().map(|d| d.display().to_string()).collect::<Vec<_>>().join(", ")));
    }
    Ok(out)
}

/// Mean and sample standard deviation (0 for one value).
pub fn mean_std(xs: &[f64]) -> (f64, f64) {
    let n = xs.len() as f64;
    let mean = xs.iter().sum::<f64>() / n;
    let var = if xs.len() > 1 { xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0) } else { 0.0 };
    (mean, var.sqrt())
}

/// `(step, mean, std)` per evaluation step.
pub type Band = Vec<(u64, f64, f64)>;

/// Per-step mean ± std of several curves, over the steps all of them evaluated at.
pub fn band(curves: &[&Curve]) -> Band {
    let Some(first) = curves.first() else { return Vec::new() };
    first
        .points
        .iter()
        .filter_map(|&(step, _)| {
            let at: Vec<f64> =
                curves.iter().filter_map(|c| c.points.iter().find(|p| p.0 == step).map(|p| p.1)).collect();
            (at.len() == curves.len()).then(|| {
                let (m, s) = mean_std(&at);
                (step, m, s)
            })
        })
        .collect()
}

/// A curve's normalised return against a baseline curve: the ratio of the two curves' sums
/// over the evaluations both have.
/// (NaN when they share no evaluation step, or the baseline's sum is 0: shown as such.)
pub fn normalised_return(curve: &Curve, baseline: &[(u64, f64)]) -> f64 {
    let (mut num, mut den) = (0.0, 0.0);
    for &(step, r) in &curve.points {
        if let Some(&(_, b)) = baseline.iter().find(|p| p.0 == step) {
            num += r;
            den += b;
        }
    }
    if den == 0.0 { f64::NAN } else { num / den }
}

/// A row of the table: a task at one feedback amount and teacher (`None`: the baselines).
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord)]
pub struct RowKey {
    pub task: String,
    pub feedback: Option<usize>,
    pub teacher: Option<String>,
}

impl RowKey {
    fn of(r: &RunResult) -> RowKey {
        RowKey { task: r.task.clone(), feedback: r.feedback, teacher: r.teacher.clone() }
    }
    fn label(&self) -> String {
        match (&self.feedback, &self.teacher) {
            (Some(f), Some(t)) => format!("{} · {f} {t} labels", self.task),
            _ => format!("{} · true reward", self.task),
        }
    }
}

/// One (row, method) cell.
#[derive(Debug, Clone)]
pub struct Cell {
    pub seeds: usize,
    /// Seeds divided by the baseline's same seed (the rest by its mean curve).
    pub matched: usize,
    pub normalised: (f64, f64),
    pub final_return: (f64, f64),
    pub wall_s: f64,
    pub diagnostics: RunDiagnostics,
    /// The distinct commits of its runs ("?" for runs from before commits were recorded).
    pub commits: Vec<String>,
}

pub type Table = BTreeMap<RowKey, BTreeMap<Method, Cell>>;

fn mean_of(xs: impl Iterator<Item = Option<f64>>) -> Option<f64> {
    let v: Vec<f64> = xs.flatten().collect();
    (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
}

pub fn summarise(runs: &[RunResult]) -> Result<Table, ReportError> {
    let mut groups: BTreeMap<RowKey, BTreeMap<Method, Vec<&RunResult>>> = BTreeMap::new();
    for r in runs {
        groups.entry(RowKey::of(r)).or_default().entry(r.method).or_default().push(r);
    }
    let mut table = Table::new();
    for (key, methods) in &groups {
        let row = table.entry(key.clone()).or_default();
        for (method, rs) in methods {
            // SAC-based methods against SAC, PPO-based ones against PPO (the paper's eq. 3).
            let base = method.baseline();
            let base_key = RowKey { task: key.task.clone(), feedback: None, teacher: None };
            let Some(base_runs) = groups.get(&base_key).and_then(|m| m.get(&base)) else {
                return Err(ReportError::NoBaseline { task: key.task.clone(), baseline: base.name() });
            };
            let mean_curve: Vec<(u64, f64)> =
                band(&base_runs.iter().map(|r| &r.curve).collect::<Vec<_>>()).iter().map(|p| (p.0, p.1)).collect();
            let mut matched = 0;
            let norm: Vec<f64> = rs
                .iter()
                .map(|r| match base_runs.iter().find(|b| b.seed == r.seed) {
                    Some(b) => {
                        matched += 1;
                        normalised_return(&r.curve, &b.curve.points)
                    }
                    None => normalised_return(&r.curve, &mean_curve),
                })
                .collect();
            let last: Vec<f64> = rs.iter().map(|r| r.curve.points.last().expect("finished").1).collect();
            let wall: Vec<f64> = rs.iter().map(|r| r.curve.wall_s).collect();
            row.insert(
                *method,
                Cell {
                    seeds: rs.len(),
                    matched,
                    normalised: mean_std(&norm),
                    final_return: mean_std(&last),
                    wall_s: mean_std(&wall).0,
                    diagnostics: RunDiagnostics {
                        heldout_accuracy: mean_of(rs.iter().map(|r| r.diagnostics.heldout_accuracy)),
                        reward_true_corr: mean_of(rs.iter().map(|r| r.diagnostics.reward_true_corr)),
                        update_relative: mean_of(rs.iter().map(|r| r.diagnostics.update_relative)),
                    },
                    commits: {
                        let mut c: Vec<String> = rs.iter().map(|r| r.commit.clone().unwrap_or("?".into())).collect();
                        c.sort();
                        c.dedup();
                        c
                    },
                },
            );
        }
    }
    Ok(table)
}

/// The paper's column heads for the methods of its Table 1.
fn column(m: Method) -> &'static str {
    match m {
        Method::Pebble => "PEBBLE",
        Method::PebbleSaf => "PEBBLE (SAF net)",
        Method::ReedSimsiam => "PEBBLE +SimSiam",
        Method::ReedContrastive => "PEBBLE +Contrast.",
        Method::PrefPpo => "PrefPPO",
        Method::PrefPpoSimsiam => "PrefPPO +SimSiam",
        Method::PrefPpoContrastive => "PrefPPO +Contrast.",
        Method::Sac => "SAC",
        Method::Ppo => "PPO",
    }
}

/// `mean ± std`, or the mean alone over one seed: its std is not 0 but unknown.
fn pm((mean, std): (f64, f64), seeds: usize, digits: usize) -> String {
    if seeds > 1 { format!("{mean:.digits$} ± {std:.digits$}") } else { format!("{mean:.digits$}") }
}

fn opt(x: Option<f64>, digits: usize) -> String {
    x.map_or("–".into(), |v| format!("{v:.digits$}"))
}

/// The markdown tables: normalised returns shaped like the paper's Table 1 (rows task ×
/// feedback × teacher, a column per learned-reward method, the best of each family in
/// bold), over several teachers the same shaped like its Table 9, every cell's details,
/// and the reward model's diagnostics.
pub fn markdown(table: &Table) -> String {
    let learned: Vec<Method> = {
        let mut ms: Vec<Method> =
            table.values().flat_map(|row| row.keys().copied()).filter(|m| !m.is_baseline()).collect();
        ms.sort();
        ms.dedup();
        ms
    };
    let mut out = String::from("### Normalised return (eq. 3), mean ± std over seeds\n\n| task | feedback | teacher |");
    for m in &learned {
        out += &format!(" {} |", column(*m));
    }
    out += "\n|---|---:|---|";
    out += &"---:|".repeat(learned.len());
    out += "\n";
    for (key, row) in table.iter().filter(|(k, _)| k.feedback.is_some()) {
        out += &format!(
            "| {} | {} | {} |",
            key.task,
            key.feedback.expect("filtered"),
            key.teacher.as_deref().unwrap_or("")
        );
        // Bold: the best mean of each family (the paper's PEBBLE and PrefPPO halves).
        let best = |alg| {
            row.iter().filter(|(m, _)| m.algorithm() == alg).map(|(_, c)| c.normalised.0).fold(f64::NAN, f64::max)
        };
        for m in &learned {
            out += &match row.get(m) {
                Some(c) => {
                    let text = format!("{} ({})", pm(c.normalised, c.seeds, 2), c.seeds);
                    if c.normalised.0 == best(m.algorithm()) && row.len() > 1 {
                        format!(" **{text}** |")
                    } else {
                        format!(" {text} |")
                    }
                }
                None => " |".into(),
            };
        }
        out += "\n";
    }
    out += &by_teacher(table, &learned);
    out += "\n### Every cell\n\n| row | method | seeds | seed-matched | normalised return | final return | wall per run | commits |\n|---|---|---:|---:|---:|---:|---:|---|\n";
    for (key, row) in table {
        for (method, c) in row {
            out += &format!(
                "| {} | {method} | {} | {} | {} | {} | {:.1} min | {} |\n",
                key.label(),
                c.seeds,
                c.matched,
                pm(c.normalised, c.seeds, 2),
                pm(c.final_return, c.seeds, 1),
                c.wall_s / 60.0,
                c.commits.join(", ")
            );
        }
    }
    out += "\n### Reward model, mean over seeds\n\nHeld-out accuracy: each round's strict labels, before the model trains on them. Correlation: \
            predicted vs true reward over replay after the last round. Update change: mean squared change of predictions on a fixed \
            probe per update, over their variance (lower is steadier).\n\n\
            | row | method | held-out accuracy | reward correlation | update change |\n|---|---|---:|---:|---:|\n";
    for (key, row) in table.iter().filter(|(k, _)| k.feedback.is_some()) {
        for (method, c) in row {
            let d = c.diagnostics;
            out += &format!(
                "| {} | {method} | {} | {} | {} |\n",
                key.label(),
                opt(d.heldout_accuracy, 2),
                opt(d.reward_true_corr, 2),
                opt(d.update_relative, 3)
            );
        }
    }
    out
}

/// The paper's Table 9 column order for the B-Pref teachers; any other teacher (a person)
/// follows them.
const TEACHER_COLUMNS: [&str; 6] = ["oracle", "mistake", "equal", "skip", "myopic", "noisy"];

/// Normalised returns shaped like the paper's Table 9: a row per task × feedback × method, a
/// column per teacher, and their mean. Empty unless the runs span more than one teacher,
/// where Table 1's shape (a row per teacher) makes the teachers hard to compare.
fn by_teacher(table: &Table, learned: &[Method]) -> String {
    let mut teachers: Vec<&str> = table.keys().filter_map(|k| k.teacher.as_deref()).collect();
    teachers.sort_by_key(|t| (TEACHER_COLUMNS.iter().position(|c| c == t).unwrap_or(TEACHER_COLUMNS.len()), *t));
    teachers.dedup();
    if teachers.len() < 2 {
        return String::new();
    }
    let mut out = String::from(
        "\n### Normalised return by teacher (the paper's Table 9), mean (std) over seeds\n\n| task | feedback | method |",
    );
    for t in &teachers {
        out += &format!(" {t} |");
    }
    out += " mean |\n|---|---:|---|";
    out += &"---:|".repeat(teachers.len() + 1);
    out += "\n";
    let groups: BTreeSet<(&str, usize)> =
        table.keys().filter_map(|k| k.feedback.map(|f| (k.task.as_str(), f))).collect();
    for (task, feedback) in &groups {
        for m in learned {
            let cells: Vec<Option<&Cell>> = teachers
                .iter()
                .map(|t| {
                    let key =
                        RowKey { task: task.to_string(), feedback: Some(*feedback), teacher: Some(t.to_string()) };
                    table.get(&key).and_then(|row| row.get(m))
                })
                .collect();
            if cells.iter().all(Option::is_none) {
                continue;
            }
            out += &format!("| {task} | {feedback} | {} |", column(*m));
            for c in &cells {
                out += &match c {
                    Some(c) if c.seeds > 1 => {
                        format!(" {:.2} ({:.2}) n={} |", c.normalised.0, c.normalised.1, c.seeds)
                    }
                    Some(c) => format!(" {:.2} n=1 |", c.normalised.0),
                    None => " – |".into(),
                };
            }
            // The paper's Mean is over all six teachers; over fewer it would mislead.
            out += &match cells.iter().map(|c| c.map(|c| c.normalised.0)).collect::<Option<Vec<f64>>>() {
                Some(means) => format!(" {:.2} |\n", means.iter().sum::<f64>() / means.len() as f64),
                None => " – |\n".into(),
            };
        }
    }
    out
}

/// Every evaluation of every run: `run,task,method,feedback,teacher,seed,step,eval_return`.
pub fn csv(runs: &[RunResult]) -> String {
    let mut out = String::from("run,task,method,feedback,teacher,seed,step,eval_return\n");
    for r in runs {
        for &(step, ret) in &r.curve.points {
            out += &format!(
                "{},{},{},{},{},{},{step},{ret}\n",
                r.name,
                r.task,
                r.method,
                r.feedback.map_or(String::new(), |f| f.to_string()),
                r.teacher.as_deref().unwrap_or(""),
                r.seed
            );
        }
    }
    out
}

pub fn method_color(m: Method) -> RGBColor {
    match m {
        Method::Sac => RGBColor(60, 60, 60),
        Method::Pebble => RGBColor(31, 119, 180),
        Method::PebbleSaf => RGBColor(140, 86, 180),
        Method::ReedSimsiam => RGBColor(44, 160, 44),
        Method::ReedContrastive => RGBColor(214, 39, 40),
        Method::Ppo => RGBColor(127, 127, 127),
        Method::PrefPpo => RGBColor(23, 190, 207),
        Method::PrefPpoSimsiam => RGBColor(188, 189, 34),
        Method::PrefPpoContrastive => RGBColor(255, 127, 14),
    }
}

/// The panels: one per task and feedback amount/teacher, each with that row's methods and
/// the task's baselines.
fn panels(runs: &[RunResult]) -> Vec<(String, BTreeMap<Method, Vec<&Curve>>)> {
    let mut rows: BTreeMap<RowKey, BTreeMap<Method, Vec<&Curve>>> = BTreeMap::new();
    for r in runs.iter().filter(|r| r.feedback.is_some()) {
        rows.entry(RowKey::of(r)).or_default().entry(r.method).or_default().push(&r.curve);
    }
    if rows.is_empty() {
        // Baselines only: one panel per task.
        for r in runs {
            rows.entry(RowKey::of(r)).or_default().entry(r.method).or_default().push(&r.curve);
        }
        return rows.into_iter().map(|(k, m)| (k.label(), m)).collect();
    }
    for (key, methods) in rows.iter_mut() {
        for r in runs.iter().filter(|r| r.feedback.is_none() && r.task == key.task) {
            methods.entry(r.method).or_default().push(&r.curve);
        }
    }
    rows.into_iter().map(|(k, m)| (k.label(), m)).collect()
}

fn draw_panels<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    panels: &[(String, BTreeMap<Method, Vec<&Curve>>)],
    title: &str,
    cols: usize,
) -> Result<(), String> {
    crate::curves::use_plot_font();
    let e = |e: DrawingAreaErrorKind<DB::ErrorType>| e.to_string();
    root.fill(&WHITE).map_err(e)?;
    let root = root.titled(title, ("sans-serif", 24)).map_err(e)?;
    let rows = panels.len().div_ceil(cols);
    for (area, (caption, methods)) in root.split_evenly((rows, cols)).iter().zip(panels) {
        let bands: Vec<(Method, Band, usize)> = methods.iter().map(|(m, cs)| (*m, band(cs), cs.len())).collect();
        let max_step = bands.iter().flat_map(|(_, b, _)| b.iter().map(|p| p.0)).max().unwrap_or(1).max(1);
        let max_r = bands.iter().flat_map(|(_, b, _)| b.iter().map(|p| p.1 + p.2)).fold(1.0f64, f64::max) * 1.05;
        let mut chart = ChartBuilder::on(area)
            .caption(caption, ("sans-serif", 18))
            .margin(14)
            .x_label_area_size(40)
            .y_label_area_size(56)
            .build_cartesian_2d(0u64..max_step, 0f64..max_r)
            .map_err(e)?;
        chart
            .configure_mesh()
            .x_desc("environment steps")
            .y_desc("evaluation return (true reward)")
            .draw()
            .map_err(e)?;
        for (method, b, seeds) in &bands {
            let color = method_color(*method);
            let mut outline: Vec<(u64, f64)> = b.iter().map(|p| (p.0, p.1 + p.2)).collect();
            outline.extend(b.iter().rev().map(|p| (p.0, (p.1 - p.2).max(0.0))));
            chart.draw_series(std::iter::once(Polygon::new(outline, color.mix(0.15)))).map_err(e)?;
            chart
                .draw_series(LineSeries::new(b.iter().map(|p| (p.0, p.1)), color.stroke_width(2)))
                .map_err(e)?
                .label(format!("{method} ({seeds})"))
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], color.stroke_width(2)));
        }
        chart
            .configure_series_labels()
            .border_style(BLACK)
            .background_style(WHITE.mix(0.9))
            .position(SeriesLabelPosition::UpperLeft)
            .draw()
            .map_err(e)?;
    }
    root.present().map_err(e)?;
    Ok(())
}

fn grid(n: usize) -> (usize, u32, u32) {
    let cols = n.clamp(1, 3);
    let rows = n.div_ceil(cols).max(1);
    (cols, 560 * cols as u32, 60 + 460 * rows as u32)
}

/// The learning curves as SVG (no fonts needed to write it).
pub fn plot(runs: &[RunResult], title: &str, out: &Path) -> Result<(), ReportError> {
    let p = panels(runs);
    let (cols, w, h) = grid(p.len());
    draw_panels(SVGBackend::new(out, (w, h)).into_drawing_area(), &p, title, cols)
        .map_err(|reason| CurveError::Draw { path: out.to_path_buf(), reason }.into())
}

/// The whole report of the runs under `dirs`: its markdown (returned, with what was
/// collected), `out` (SVG) and beside it the PNG and the CSV of every evaluation.
pub fn write(dirs: &[PathBuf], out: &Path, title: &str) -> Result<(Collected, String), ReportError> {
    let c = collect(dirs)?;
    let md = markdown(&summarise(&c.runs)?);
    let io = |path: &Path| {
        let path = path.to_path_buf();
        move |source| ReportError::Read { path, source }
    };
    if let Some(parent) = out.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent).map_err(io(parent))?;
    }
    let (png, csv_path) = (out.with_extension("png"), out.with_extension("csv"));
    plot(&c.runs, title, &out.with_extension("svg"))?;
    plot_png(&c.runs, title, &png)?;
    std::fs::write(&csv_path, csv(&c.runs)).map_err(io(&csv_path))?;
    Ok((c, md))
}

/// The learning curves as PNG.
pub fn plot_png(runs: &[RunResult], title: &str, out: &Path) -> Result<(), ReportError> {
    let p = panels(runs);
    let (cols, w, h) = grid(p.len());
    draw_panels(BitMapBackend::new(out, (w, h)).into_drawing_area(), &p, title, cols)
        .map_err(|reason| CurveError::Draw { path: out.to_path_buf(), reason }.into())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(method: Method, seed: u32, returns: &[f64]) -> RunResult {
        let points = returns.iter().enumerate().map(|(i, &r)| ((i as u64 + 1) * 1000, r)).collect();
        let learned = !method.is_baseline();
        RunResult {
            name: format!("{method}-s{seed}"),
            task: "cheetah-run".into(),
            method,
            feedback: learned.then_some(100),
            teacher: learned.then(|| "oracle".to_string()),
            seed,
            curve: Curve { label: "x".into(), points, wall_s: 60.0 },
            diagnostics: RunDiagnostics { heldout_accuracy: Some(0.5 + seed as f64 / 10.0), ..Default::default() },
            commit: (seed == 0).then(|| "abc".to_string()),
        }
    }

    #[test]
    fn normalises_each_seed_by_the_baselines_same_seed() {
        // SAC seed 0 sums to 8, seed 1 to 12. PEBBLE seed 0 sums to 5 (÷8), seed 1 to 15 (÷12);
        // seed 2 has no SAC seed: ÷ the SAC mean curve's sum, 10.
        let runs = [
            run(Method::Sac, 0, &[0.0, 2.0, 6.0]),
            run(Method::Sac, 1, &[2.0, 4.0, 6.0]),
            run(Method::Pebble, 0, &[1.0, 1.0, 3.0]),
            run(Method::Pebble, 1, &[3.0, 5.0, 7.0]),
            run(Method::Pebble, 2, &[2.0, 3.0, 5.0]),
        ];
        let t = summarise(&runs).unwrap();
        let base = RowKey { task: "cheetah-run".into(), feedback: None, teacher: None };
        let sac = &t[&base][&Method::Sac];
        assert_eq!((sac.normalised.0, sac.matched), (1.0, 2));
        let key = RowKey { task: "cheetah-run".into(), feedback: Some(100), teacher: Some("oracle".into()) };
        let p = &t[&key][&Method::Pebble];
        let want = mean_std(&[5.0 / 8.0, 15.0 / 12.0, 10.0 / 10.0]);
        assert!((p.normalised.0 - want.0).abs() < 1e-12 && (p.normalised.1 - want.1).abs() < 1e-12, "{p:?}");
        assert_eq!((p.seeds, p.matched), (3, 2));
        assert!((p.diagnostics.heldout_accuracy.unwrap() - 0.6).abs() < 1e-12);
        let md = markdown(&t);
        assert!(md.contains("| task | feedback | teacher | PEBBLE |"), "{md}");
        assert!(md.contains("| cheetah-run | 100 | oracle | 0.96 ± 0.31 (3) |"), "{md}");
        assert!(
            md.contains("| cheetah-run · 100 oracle labels | pebble | 3 | 2 | 0.96 ± 0.31 | 5.0 ± 2.0 | 1.0 min |"),
            "{md}"
        );
        let c = csv(&runs);
        assert_eq!(c.lines().count(), 1 + 5 * 3);
        assert!(c.contains("\npebble-s2,cheetah-run,pebble,100,oracle,2,3000,5\n"), "{c}");
        let dir = std::env::temp_dir().join(format!("reed-report-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        plot(&runs, "test", &dir.join("r.svg")).unwrap();
        let text = std::fs::read_to_string(dir.join("r.svg")).unwrap();
        assert!(
            text.contains("pebble (3)") && text.contains("sac (2)") && text.contains("<polygon"),
            "{}",
            &text[..200]
        );
        plot_png(&runs, "test", &dir.join("r.png")).unwrap();
        let png = std::fs::read(dir.join("r.png")).unwrap();
        assert!(png.starts_with(b"\x89PNG") && png.len() > 10_000, "{} bytes", png.len());
        std::fs::remove_dir_all(dir).ok();
    }

    #[test]
    fn the_best_of_each_family_is_bold() {
        let runs = [
            run(Method::Sac, 0, &[2.0, 2.0]),
            run(Method::Pebble, 0, &[1.0, 1.0]),
            run(Method::ReedContrastive, 0, &[1.0, 3.0]),
        ];
        let md = markdown(&summarise(&runs).unwrap());
        // One seed has no std to print (not ± 0.00).
        assert!(md.contains("| 0.50 (1) | **1.00 (1)** |"), "{md}");
    }

    #[test]
    fn several_teachers_give_table_9s_shape() {
        let with_teacher = |method, seed, teacher: &str, returns: &[f64]| RunResult {
            teacher: Some(teacher.to_string()),
            name: format!("{method}-{teacher}-s{seed}"),
            ..run(method, seed, returns)
        };
        let runs = [
            run(Method::Sac, 0, &[2.0, 2.0]),
            with_teacher(Method::Pebble, 0, "noisy", &[1.0, 1.0]),
            with_teacher(Method::Pebble, 0, "oracle", &[2.0, 2.0]),
            with_teacher(Method::ReedContrastive, 0, "oracle", &[1.0, 3.0]),
        ];
        let md = markdown(&summarise(&runs).unwrap());
        // Columns in the paper's order (oracle before noisy), the mean over both teachers, and
        // a dash, not a mean, where a teacher has no run.
        assert!(md.contains("| task | feedback | method | oracle | noisy | mean |"), "{md}");
        assert!(md.contains("| cheetah-run | 100 | PEBBLE | 1.00 n=1 | 0.50 n=1 | 0.75 |"), "{md}");
        assert!(md.contains("| cheetah-run | 100 | PEBBLE +Contrast. | 1.00 n=1 | – | – |"), "{md}");
        // One teacher: Table 1's shape alone.
        let md = markdown(&summarise(&runs[..2]).unwrap());
        assert!(!md.contains("by teacher"), "{md}");
    }

    #[test]
    fn a_task_without_its_baseline_is_an_error() {
        let err = summarise(&[run(Method::Pebble, 0, &[1.0])]).unwrap_err();
        assert!(matches!(err, ReportError::NoBaseline { baseline: "sac", .. }));
        // SAC does not normalise PrefPPO: PPO does.
        let err = summarise(&[run(Method::Sac, 0, &[1.0]), run(Method::PrefPpo, 0, &[1.0])]).unwrap_err();
        assert_eq!(err.to_string(), "cheetah-run: no finished ppo (true reward) run to normalise by");
    }

    #[test]
    fn prefppo_is_normalised_by_ppo_and_pebble_by_sac() {
        let runs = [
            run(Method::Sac, 0, &[2.0, 2.0]),
            run(Method::Pebble, 0, &[1.0, 1.0]),
            run(Method::Ppo, 0, &[1.0, 3.0]),
            run(Method::PrefPpoContrastive, 0, &[1.0, 1.0]),
        ];
        let t = summarise(&runs).unwrap();
        let key = RowKey { task: "cheetah-run".into(), feedback: Some(100), teacher: Some("oracle".into()) };
        assert!((t[&key][&Method::Pebble].normalised.0 - 0.5).abs() < 1e-12);
        assert!((t[&key][&Method::PrefPpoContrastive].normalised.0 - 0.5).abs() < 1e-12);
        let base = RowKey { task: "cheetah-run".into(), feedback: None, teacher: None };
        assert!((t[&base][&Method::Ppo].normalised.0 - 1.0).abs() < 1e-12);
    }
}
