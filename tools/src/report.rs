//! A comparison of methods over seeds: normalised returns in a markdown table shaped like the
//! paper's Table 1 (and, over several teachers, one shaped like its Table 9), each cell with a
//! 95 % bootstrap interval; REED − PEBBLE per task and feedback amount (and each setting of a
//! method against its default) on three statistics with intervals, permutation p, minimum
//! detectable effect and the verdict the rule below gives; learning curves (mean with a ±1 std
//! band, one panel per task and feedback amount) as SVG and PNG; a CSV of every evaluation;
//! the reward model's and REED's diagnostics per method.
//!
//! Two normalised returns, named for what they are. Both divide by the true-reward
//! baseline's **mean curve over its seeds** (SAC for PEBBLE-family methods, PPO for
//! PrefPPO-family ones): the paper gives no pairing, and seed s of a learned-reward run and of
//! the baseline share only their random-action steps, so dividing seed by seed adds the
//! baseline seed's noise to every ratio rather than removing any.
//! - **area ratio**: Σ_t R(t) / Σ_t R̄_base(t) over the evaluations both have — every
//!   evaluation weighted by what is at stake (the primary statistic);
//! - **eq. 3**, literally: (1/T) Σ_t R(t) / R̄_base(t) — the mean of per-evaluation ratios,
//!   which early evaluations with R̄_base ≈ 0 dominate (evaluations where it is exactly 0
//!   are left out).
//!
//! The third statistic is the **final return**, the last evaluation's return (unnormalised).
//! The seed-matched area ratio (seed s ÷ the baseline's seed s) is kept as a secondary column.
//! Intervals are percentile bootstraps (10 000 resamples, a fixed seed) that resample the
//! method's seeds and the baseline's seeds independently, rliable-style stratified by run
//! group; cells of ≥ 5 seeds also give the interquartile mean (IQM). A difference's interval
//! resamples both methods and the baseline.
//!
//! **The rule, for every comparison** (REED − PEBBLE, one setting − another; on each of the
//! three statistics): a difference is "ahead" or "behind" only when its 95 % bootstrap interval
//! excludes 0 **and** an exact permutation test over seeds ([`permutation_p`]: every relabeling
//! of the two cells' per-seed values when there are at most 10^5, else 10^5 random ones from a
//! fixed seed) gives a two-sided p < 0.05. Otherwise it is "no difference shown", beside the
//! minimum detectable effect ([`mde`], 80 % power at 5 % two-sided) that says how large a
//! difference those seeds could have shown. With 5 seeds a percentile interval tends to be too
//! narrow; the permutation test is exact under exchangeable seeds, so it is the one that
//! guards the verdict. A cell of fewer than 3 seeds prints its mean and "n<3: no interval"
//! (a bootstrap over 1 or 2 seeds has at most 3 distinct resampled means: its "interval" is
//! the seeds' range, or a point), and a comparison with such a cell gets no verdict beyond
//! "too few seeds". With 3 + 3 seeds the smallest two-sided permutation p is 2/20 = 0.1, so
//! no difference can be shown at all; the MDE is then the reading.
//!
//! Cells are keyed on everything that differs between runs: runs of one task, method,
//! feedback amount and teacher whose resolved configs (minus name and seed) differ are never
//! pooled as seeds; each setting gets its own column, named by the keys that differ.
//!
//! Runs are read as they lie: a run's metrics from `metrics.jsonl`, or an archived run's from
//! `metrics.jsonl.gz` ([`crate::curves::metrics_text`]); a directory named on the command
//! line is a run when it holds a `config.toml`, and a directory of runs otherwise.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use plotters::style::RGBColor;
use reed_common::config::{RewardSource, RunConfig};
use reed_common::presets::Method;

use reed_common::runlog::{MetricsLine, RunLogError, files};

use crate::curves::{Curve, CurveError, read_run};

#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    #[error(transparent)]
    Curve(#[from] CurveError),
    #[error("{path}: {source}")]
    Read { path: PathBuf, source: std::io::Error },
    #[error("{source}")]
    Config { path: PathBuf, source: reed_common::config::ConfigError },
    #[error("no finished runs under {0}")]
    Empty(String),
    #[error(
        "{}: neither a run directory (no config.toml in it) nor a directory of runs (none of its subdirectories has one)",
        .0.display()
    )]
    NoRuns(PathBuf),
    #[error("run {name} is in both {} and {} with one config and other evaluations: a seed would count twice", first.display(), second.display())]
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
    /// REED: the spread of the SPR projections on held-out transitions after the last
    /// round's training (about 1 spread out, 0 collapsed).
    pub projection_spread: Option<f64>,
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
    /// The config minus `name` and `seed`, flattened to dotted keys: what must agree for two
    /// runs to be seeds of one cell.
    pub config: BTreeMap<String, String>,
}

/// What a directory of runs holds.
#[derive(Debug, Default)]
pub struct Collected {
    pub runs: Vec<RunResult>,
    /// Runs whose last evaluation is not at `num_train_steps` (running or stopped).
    pub unfinished: Vec<String>,
    /// Runs on a reused reward model (`reward = "model"`): not a method of the table.
    pub reused: Vec<String>,
    /// Runs found in more than one directory as the same run (same config, same
    /// evaluations: a copy), counted once.
    pub copies: Vec<String>,
}

/// `cfg` minus `name` and `seed` as `dotted.key → value` (absent options left out).
pub fn flat_config(cfg: &RunConfig) -> BTreeMap<String, String> {
    fn walk(prefix: &str, v: &serde_json::Value, out: &mut BTreeMap<String, String>) {
        match v {
            serde_json::Value::Object(m) => {
                for (k, v) in m {
                    walk(&if prefix.is_empty() { k.clone() } else { format!("{prefix}.{k}") }, v, out);
                }
            }
            serde_json::Value::Null => {}
            v => {
                out.insert(prefix.to_string(), v.to_string().trim_matches('"').to_string());
            }
        }
    }
    let mut out = BTreeMap::new();
    walk("", &serde_json::to_value(cfg).expect("a RunConfig serialises"), &mut out);
    out.remove("name");
    out.remove("seed");
    out
}

/// The run's reward diagnostics and the commit that started it.
/// A run's diagnostics, the code that made it, and the teachers that actually answered its
/// rounds (by kind: `oracle`, `human`, …; none in runs from before provenance was logged).
fn run_meta(run: &Path) -> (RunDiagnostics, Option<String>, Option<String>) {
    // A run being written may end in half a line: what reads is what it has so far. An
    // archived run's metrics are gzipped.
    let text = crate::curves::metrics_text(run).map(|(_, text)| text).unwrap_or_default();
    let lines: Vec<MetricsLine> = text.lines().filter_map(|l| serde_json::from_str(l).ok()).collect();
    // The commit that started it and those that went on with it after a resume.
    let mut commits: Vec<&str> = lines
        .iter()
        .filter_map(|l| match l {
            MetricsLine::Start { commit, .. } | MetricsLine::ResumeBuild { commit, .. } => Some(commit.as_str()),
            _ => None,
        })
        .collect();
    commits.dedup();
    let commit = (!commits.is_empty()).then(|| commits.join("+"));
    struct Round<'a> {
        round: u64,
        teacher: Option<&'a str>,
        heldout_accuracy: Option<f64>,
        reward_true_corr: Option<f64>,
        reward_update_relative: Option<f64>,
    }
    let rounds: Vec<Round> = lines
        .iter()
        .filter_map(|l| match l {
            MetricsLine::FeedbackRound {
                round,
                teacher,
                heldout_accuracy,
                reward_true_corr,
                reward_update_relative,
                ..
            } => Some(Round {
                round: *round,
                teacher: teacher.as_deref(),
                heldout_accuracy: *heldout_accuracy,
                reward_true_corr: *reward_true_corr,
                reward_update_relative: *reward_update_relative,
            }),
            _ => None,
        })
        .collect();
    let mean = |xs: Vec<f64>| {
        let xs: Vec<f64> = xs.into_iter().filter(|x| x.is_finite()).collect();
        (!xs.is_empty()).then(|| xs.iter().sum::<f64>() / xs.len() as f64)
    };
    let d = RunDiagnostics {
        // Round 0's model is untrained (runs before that was left out wrote its accuracy too).
        heldout_accuracy: mean(rounds.iter().filter(|r| r.round > 0).filter_map(|r| r.heldout_accuracy).collect()),
        reward_true_corr: rounds.iter().rev().find_map(|r| r.reward_true_corr),
        update_relative: mean(rounds.iter().filter_map(|r| r.reward_update_relative).collect()),
        projection_spread: lines.iter().rev().find_map(|l| match l {
            MetricsLine::Query { reed_projection_spread, .. } => *reed_projection_spread,
            _ => None,
        }),
    };
    let teachers: std::collections::BTreeSet<&str> =
        rounds.iter().filter_map(|r| r.teacher).map(|t| t.split(':').next().unwrap_or(t)).collect();
    let teacher = (!teachers.is_empty()).then(|| teachers.into_iter().collect::<Vec<_>>().join("+"));
    (d, commit, teacher)
}

/// The run directories `dirs` name: each one that holds a `config.toml` is a run (reported
/// as itself), any other a directory of runs (its subdirectories that hold one, in name
/// order). One that is neither is an error naming it, not a silent skip.
fn run_dirs(dirs: &[PathBuf]) -> Result<Vec<PathBuf>, ReportError> {
    let mut paths: Vec<PathBuf> = Vec::new();
    for dir in dirs {
        if dir.join(files::CONFIG).is_file() {
            paths.push(dir.clone());
            continue;
        }
        let entries = std::fs::read_dir(dir).map_err(|source| ReportError::Read { path: dir.to_path_buf(), source })?;
        let mut here: Vec<PathBuf> = entries
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.is_dir() && p.join(files::CONFIG).is_file())
            .collect();
        if here.is_empty() {
            return Err(ReportError::NoRuns(dir.clone()));
        }
        here.sort();
        paths.extend(here);
    }
    Ok(paths)
}

/// The runs `dirs` name: run directories (each a directory with a `config.toml`, and its
/// metrics in `metrics.jsonl` or, archived, `metrics.jsonl.gz`) and directories of them. A run
/// is its name and its config: an ablation's runs share their names with the matrix they
/// vary (`--set` overrides are not in the name) and are other runs. A run (name and config)
/// found twice is counted once if both copies have the same evaluations, and is an error
/// otherwise: the same seed counted twice would narrow every interval.
pub fn collect(dirs: &[PathBuf]) -> Result<Collected, ReportError> {
    let paths = run_dirs(dirs)?;
    let mut out = Collected::default();
    let mut seen: BTreeMap<(String, BTreeMap<String, String>), PathBuf> = BTreeMap::new();
    let same_curve = |a: &Path, b: &Path| {
        let curve = |p: &Path| read_run(p).ok().map(|c| c.points);
        curve(a).is_some() && curve(a) == curve(b)
    };
    for run in paths {
        let config = run.join(files::CONFIG);
        let cfg = RunConfig::from_file(&config).map_err(|source| ReportError::Config { path: config, source })?;
        let config = flat_config(&cfg);
        let identity = (cfg.name.clone(), config.clone());
        if let Some(first) = seen.get(&identity) {
            if same_curve(first, &run) {
                out.copies.push(cfg.name);
                continue;
            }
            return Err(ReportError::Duplicate { name: cfg.name, first: first.clone(), second: run });
        }
        seen.insert(identity, run.clone());
        if cfg.reward == RewardSource::Model {
            out.reused.push(cfg.name);
            continue;
        }
        let curve = match read_run(&run) {
            Ok(c) => c,
            // A run being written (or killed mid-line) is not finished; it spoils no report.
            Err(CurveError::Empty(_) | CurveError::Log(RunLogError::Parse { .. })) => {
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
        let (diagnostics, commit, answered_by) = run_meta(&run);
        out.runs.push(RunResult {
            name: cfg.name.clone(),
            task: cfg.task.to_string(),
            method: Method::of(&cfg),
            feedback: pebble.map(|p| p.max_feedback),
            // Who answered, where the run says (a `--human` run of an oracle preset is a
            // person's), else the config's teacher.
            teacher: pebble.map(|p| answered_by.clone().unwrap_or_else(|| p.teacher.to_string())),
            seed: cfg.seed,
            curve,
            diagnostics,
            commit,
            config,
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

/// `(step, return)` evaluations of one run.
pub type Points = [(u64, f64)];

/// The mean curve of several runs over the steps all of them evaluated at.
pub fn mean_curve(curves: &[&Points]) -> Vec<(u64, f64)> {
    let Some(first) = curves.first() else { return Vec::new() };
    first
        .iter()
        .filter_map(|&(step, _)| {
            let mut sum = 0.0;
            for c in curves {
                sum += c.iter().find(|p| p.0 == step)?.1;
            }
            Some((step, sum / curves.len() as f64))
        })
        .collect()
}

/// The area ratio: Σ_t R(t) / Σ_t R_base(t) over the evaluations both have (NaN when they
/// share none, or the baseline's sum is 0: shown as such).
pub fn area_ratio(curve: &Points, baseline: &Points) -> f64 {
    let (mut num, mut den) = (0.0, 0.0);
    for &(step, r) in curve {
        if let Some(&(_, b)) = baseline.iter().find(|p| p.0 == step) {
            num += r;
            den += b;
        }
    }
    if den == 0.0 { f64::NAN } else { num / den }
}

/// The paper's eq. 3 as written: the mean over shared evaluations of R(t) / R_base(t)
/// (evaluations where the baseline is exactly 0 are left out).
pub fn eq3_ratio(curve: &Points, baseline: &Points) -> f64 {
    let ratios: Vec<f64> = curve
        .iter()
        .filter_map(|&(step, r)| baseline.iter().find(|p| p.0 == step && p.1 != 0.0).map(|&(_, b)| r / b))
        .collect();
    if ratios.is_empty() { f64::NAN } else { ratios.iter().sum::<f64>() / ratios.len() as f64 }
}

/// The interquartile mean (rliable's IQM: `scipy.stats.trim_mean(x, 0.25)`, which drops
/// ⌊n/4⌋ values from each end).
pub fn iqm(xs: &[f64]) -> f64 {
    let mut v = xs.to_vec();
    v.sort_by(f64::total_cmp);
    let k = v.len() / 4;
    mean_std(&v[k..v.len() - k]).0
}

/// The q-quantile of sorted values, interpolated linearly (numpy's default).
fn quantile(sorted: &[f64], q: f64) -> f64 {
    let pos = q * (sorted.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    sorted[lo] + (sorted[hi] - sorted[lo]) * (pos - lo as f64)
}

/// Bootstrap resamples of every interval.
pub const BOOTSTRAP: usize = 10_000;

/// A normalised return of one run against a baseline curve.
pub type Ratio = fn(&Points, &Points) -> f64;

/// The 95 % percentile interval of `statistic` (of the groups' normalised returns, each
/// group's runs divided by the baseline's mean curve) over `BOOTSTRAP` resamples that draw
/// every group's runs and the baseline's runs with replacement, independently.
pub fn bootstrap(
    groups: &[&[&Points]],
    baseline: &[&Points],
    ratio: Ratio,
    statistic: &dyn Fn(&[Vec<f64>]) -> f64,
) -> (f64, f64) {
    use rand::{Rng, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2026);
    let mut stats = Vec::with_capacity(BOOTSTRAP);
    let pick = |n: usize, rng: &mut rand_chacha::ChaCha8Rng| (0..n).map(|_| rng.random_range(0..n)).collect::<Vec<_>>();
    for _ in 0..BOOTSTRAP {
        let base: Vec<&Points> = pick(baseline.len(), &mut rng).into_iter().map(|i| baseline[i]).collect();
        let base = mean_curve(&base);
        let values: Vec<Vec<f64>> =
            groups.iter().map(|g| pick(g.len(), &mut rng).into_iter().map(|i| ratio(g[i], &base)).collect()).collect();
        let v = statistic(&values);
        if v.is_finite() {
            stats.push(v);
        }
    }
    if stats.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    stats.sort_by(f64::total_cmp);
    (quantile(&stats, 0.025), quantile(&stats, 0.975))
}

/// The last evaluation's return (the baseline is not used): the third statistic, unnormalised.
pub fn final_return(curve: &Points, _baseline: &Points) -> f64 {
    curve.last().map_or(f64::NAN, |p| p.1)
}

/// Fewest seeds in a cell for an interval, and in both cells of a comparison for a verdict.
pub const MIN_SEEDS: usize = 3;

/// What a cell of fewer than [`MIN_SEEDS`] seeds prints where its interval would be.
const NO_INTERVAL: &str = "n<3: no interval";

/// The footnote of a table with such a cell.
const NO_INTERVAL_NOTE: &str = "n<3: no interval — a bootstrap over 1 or 2 seeds has at most 3 distinct resampled means, \
     so its \"95 % interval\" would be the seeds' range (or a point), and 2 seeds say next to nothing about the spread: \
     such a cell gives its mean alone, and a comparison with it no verdict beyond \"too few seeds\".";

/// Relabelings the permutation test enumerates at most (else it draws this many).
pub const PERMUTATIONS: usize = 100_000;

/// The two-sided p below which (with an interval that excludes 0) a difference is shown.
pub const ALPHA: f64 = 0.05;

/// z_{0.975} and z_{0.8} of the standard normal: 5 % two-sided and 80 % power.
pub const Z_975: f64 = 1.959_963_984_540_054;
pub const Z_80: f64 = 0.841_621_233_572_914_3;

/// C(n, k), or `None` above `cap`.
fn binomial(n: usize, k: usize, cap: u128) -> Option<u128> {
    let k = k.min(n - k);
    let mut c: u128 = 1;
    for i in 0..k {
        // Exact at every step: c · (n − i) is divisible by (i + 1) after c = C(n, i).
        c = c * (n - i) as u128 / (i + 1) as u128;
        if c > cap {
            return None;
        }
    }
    Some(c)
}

/// The two-sided p of a permutation test of mean(a) − mean(b) over seeds: the share of
/// relabelings of the pooled values into groups of |a| and |b| whose |difference of means| is
/// at least the observed one (ties to rounding counted as at least). Exact — every
/// relabeling, the observed one included — when there are at most [`PERMUTATIONS`]
/// (C(|a|+|b|, |a|) ≤ 10^5: up to 9 + 9 seeds); otherwise [`PERMUTATIONS`] random relabelings
/// from a fixed seed, p = (1 + extreme draws) / (1 + draws). NaN if a group is empty or a
/// value is not finite. 5 + 5 seeds with every a above every b: 2/252 ≈ 0.0079, the least a
/// 5 + 5 design can give.
pub fn permutation_p(a: &[f64], b: &[f64]) -> f64 {
    let (k, n) = (a.len(), a.len() + b.len());
    if a.is_empty() || b.is_empty() || a.iter().chain(b).any(|x| !x.is_finite()) {
        return f64::NAN;
    }
    let pooled: Vec<f64> = a.iter().chain(b).copied().collect();
    let total: f64 = pooled.iter().sum();
    let diff = |sum_a: f64| sum_a / k as f64 - (total - sum_a) / (n - k) as f64;
    let observed = diff(a.iter().sum()).abs();
    let tol = 1e-9 * pooled.iter().fold(0.0_f64, |m, x| m.max(x.abs())).max(1e-300);
    let extreme = |sum_a: f64| diff(sum_a).abs() >= observed - tol;
    if let Some(count) = binomial(n, k, PERMUTATIONS as u128) {
        // Every k-subset of 0..n as group a, in lexicographic order.
        let mut idx: Vec<usize> = (0..k).collect();
        let mut hits = 0u128;
        loop {
            if extreme(idx.iter().map(|&i| pooled[i]).sum()) {
                hits += 1;
            }
            let Some(i) = (0..k).rev().find(|&i| idx[i] < n - k + i) else { break };
            idx[i] += 1;
            for j in i + 1..k {
                idx[j] = idx[j - 1] + 1;
            }
        }
        return hits as f64 / count as f64;
    }
    use rand::{Rng, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2026);
    let mut order: Vec<usize> = (0..n).collect();
    let mut hits = 0usize;
    for _ in 0..PERMUTATIONS {
        // A partial Fisher–Yates shuffle: the first k of `order` are a uniform k-subset.
        for i in 0..k {
            let j = rng.random_range(i..n);
            order.swap(i, j);
        }
        if extreme(order[..k].iter().map(|&i| pooled[i]).sum()) {
            hits += 1;
        }
    }
    (hits + 1) as f64 / (PERMUTATIONS + 1) as f64
}

/// The minimum detectable effect of mean(a) − mean(b): the true difference these seeds would
/// show with 80 % power in a 5 % two-sided test, by the normal approximation from each
/// group's per-seed sample SD (unpooled, Welch's standard error):
/// MDE = (z_{0.975} + z_{0.8}) · sqrt(s_a²/n_a + s_b²/n_b) ≈ 2.80 · SE. The normal
/// approximation understates it at few seeds (with 5 + 5 a t-based one, Welch df ≈ 8, is
/// about 14 % larger): read it as a lower bound on what the design could show.
pub fn mde(a: &[f64], b: &[f64]) -> f64 {
    let ((_, sa), (_, sb)) = (mean_std(a), mean_std(b));
    (Z_975 + Z_80) * (sa * sa / a.len() as f64 + sb * sb / b.len() as f64).sqrt()
}

/// A statistic over a cell's seeds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Stat {
    pub mean: f64,
    pub std: f64,
    /// The 95 % bootstrap interval of the mean; `None` under [`MIN_SEEDS`] seeds.
    pub ci: Option<(f64, f64)>,
    /// The interquartile mean, where the cell has ≥ 5 seeds.
    pub iqm: Option<f64>,
}

impl Stat {
    fn of(runs: &[&Points], baseline: &[&Points], ratio: Ratio) -> Stat {
        let base = mean_curve(baseline);
        let values: Vec<f64> = runs.iter().map(|r| ratio(r, &base)).collect();
        let (mean, std) = mean_std(&values);
        let ci = (runs.len() >= MIN_SEEDS).then(|| bootstrap(&[runs], baseline, ratio, &|v| mean_std(&v[0]).0));
        Stat { mean, std, ci, iqm: (values.len() >= 5).then(|| iqm(&values)) }
    }

    /// `mean [lo, hi]`, or under 3 seeds `mean [n<3: no interval]`.
    fn show(&self, digits: usize) -> String {
        match self.ci {
            Some((lo, hi)) => format!("{:.digits$} [{lo:.digits$}, {hi:.digits$}]", self.mean),
            None => format!("{:.digits$} [{NO_INTERVAL}]", self.mean),
        }
    }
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
    fn baseline(&self) -> RowKey {
        RowKey { task: self.task.clone(), feedback: None, teacher: None }
    }
}

/// A column: a method, and where runs of that method in one row differ in their configs, the
/// setting (`key=value, …` over the keys that differ; empty where none do).
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord)]
pub struct Column {
    pub method: Method,
    pub variant: String,
}

impl Column {
    fn plain(method: Method) -> Column {
        Column { method, variant: String::new() }
    }

    /// The paper's column head, and the setting where there is one.
    fn head(&self) -> String {
        let name = match self.method {
            Method::Pebble => "PEBBLE",
            Method::PebbleSaf => "PEBBLE (SAF net)",
            Method::ReedSimsiam => "PEBBLE +SimSiam",
            Method::ReedContrastive => "PEBBLE +Contrast.",
            Method::PrefPpo => "PrefPPO",
            Method::PrefPpoSimsiam => "PrefPPO +SimSiam",
            Method::PrefPpoContrastive => "PrefPPO +Contrast.",
            Method::Sac => "SAC",
            Method::Ppo => "PPO",
        };
        if self.variant.is_empty() { name.to_string() } else { format!("{name} [{}]", self.variant) }
    }

    fn label(&self) -> String {
        if self.variant.is_empty() { self.method.to_string() } else { format!("{} [{}]", self.method, self.variant) }
    }
}

/// One (row, column) cell.
#[derive(Debug, Clone)]
pub struct Cell {
    pub seeds: usize,
    /// The area ratio against the baseline's mean curve (the primary statistic).
    pub area: Stat,
    /// Eq. 3 literally, against the baseline's mean curve.
    pub eq3: Stat,
    /// Seeds with a baseline run of the same seed, and the area ratio of those seeds against
    /// that run (mean ± std; a secondary column).
    pub matched: usize,
    pub area_matched: Option<(f64, f64)>,
    /// The last evaluation's return.
    pub final_return: Stat,
    pub wall_s: f64,
    pub diagnostics: RunDiagnostics,
    /// The distinct commits of its runs ("?" for runs from before commits were recorded).
    pub commits: Vec<String>,
    /// Every seed's evaluations, and the baseline's it is divided by (for differences).
    pub curves: Vec<Vec<(u64, f64)>>,
    pub baseline: Vec<Vec<(u64, f64)>>,
}

pub type Table = BTreeMap<RowKey, BTreeMap<Column, Cell>>;

fn mean_of(xs: impl Iterator<Item = Option<f64>>) -> Option<f64> {
    let v: Vec<f64> = xs.flatten().collect();
    (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
}

/// Each run's column: its method, and the config keys in which the runs of its row and
/// method differ (so different settings are never pooled as seeds; a key one run leaves unset
/// takes the config's default, shown so).
fn columns(runs: &[RunResult]) -> Vec<Column> {
    let mut groups: BTreeMap<(RowKey, Method), Vec<usize>> = BTreeMap::new();
    for (i, r) in runs.iter().enumerate() {
        groups.entry((RowKey::of(r), r.method)).or_default().push(i);
    }
    let mut out = vec![Column::plain(Method::Sac); runs.len()];
    for ((_, method), idx) in groups {
        let keys: BTreeSet<&String> = idx.iter().flat_map(|&i| runs[i].config.keys()).collect();
        let differing: Vec<&String> = keys
            .into_iter()
            .filter(|k| {
                let first = runs[idx[0]].config.get(*k);
                idx.iter().any(|&i| runs[i].config.get(*k) != first)
            })
            .collect();
        for &i in &idx {
            let variant = differing
                .iter()
                .map(|k| format!("{k}={}", runs[i].config.get(*k).map_or("(unset: the default)", String::as_str)))
                .collect::<Vec<_>>()
                .join(", ");
            out[i] = Column { method, variant };
        }
    }
    out
}

pub fn summarise(runs: &[RunResult]) -> Result<Table, ReportError> {
    let cols = columns(runs);
    let mut groups: BTreeMap<RowKey, BTreeMap<Column, Vec<&RunResult>>> = BTreeMap::new();
    for (r, c) in runs.iter().zip(cols) {
        groups.entry(RowKey::of(r)).or_default().entry(c).or_default().push(r);
    }
    let mut table = Table::new();
    for (key, row_columns) in &groups {
        let row = table.entry(key.clone()).or_default();
        for (col, rs) in row_columns {
            // SAC-based methods against SAC, PPO-based ones against PPO (the paper's eq. 3).
            let base = col.method.baseline();
            let base_runs: Vec<&RunResult> = groups
                .get(&key.baseline())
                .into_iter()
                .flat_map(|m| m.iter().filter(|(c, _)| c.method == base).flat_map(|(_, rs)| rs.iter().copied()))
                .collect();
            if base_runs.is_empty() {
                return Err(ReportError::NoBaseline { task: key.task.clone(), baseline: base.name() });
            }
            let curves: Vec<&Points> = rs.iter().map(|r| r.curve.points.as_slice()).collect();
            let base_curves: Vec<&Points> = base_runs.iter().map(|r| r.curve.points.as_slice()).collect();
            let matched: Vec<f64> = rs
                .iter()
                .filter_map(|r| {
                    base_runs.iter().find(|b| b.seed == r.seed).map(|b| area_ratio(&r.curve.points, &b.curve.points))
                })
                .collect();
            let wall: Vec<f64> = rs.iter().map(|r| r.curve.wall_s).collect();
            row.insert(
                col.clone(),
                Cell {
                    seeds: rs.len(),
                    area: Stat::of(&curves, &base_curves, area_ratio),
                    eq3: Stat::of(&curves, &base_curves, eq3_ratio),
                    matched: matched.len(),
                    area_matched: (!matched.is_empty()).then(|| mean_std(&matched)),
                    final_return: Stat::of(&curves, &base_curves, final_return),
                    wall_s: mean_std(&wall).0,
                    diagnostics: RunDiagnostics {
                        heldout_accuracy: mean_of(rs.iter().map(|r| r.diagnostics.heldout_accuracy)),
                        reward_true_corr: mean_of(rs.iter().map(|r| r.diagnostics.reward_true_corr)),
                        update_relative: mean_of(rs.iter().map(|r| r.diagnostics.update_relative)),
                        projection_spread: mean_of(rs.iter().map(|r| r.diagnostics.projection_spread)),
                    },
                    commits: {
                        let mut c: Vec<String> = rs.iter().map(|r| r.commit.clone().unwrap_or("?".into())).collect();
                        c.sort();
                        c.dedup();
                        c
                    },
                    curves: curves.iter().map(|c| c.to_vec()).collect(),
                    baseline: base_curves.iter().map(|c| c.to_vec()).collect(),
                },
            );
        }
    }
    Ok(table)
}

/// What a difference supports under the report's rule (the module's doc).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// The interval lies above 0 and p < 0.05.
    Ahead,
    /// The interval holds 0, or p ≥ 0.05.
    NoDifference,
    /// The interval lies below 0 and p < 0.05.
    Behind,
    /// Fewer than 3 seeds in either cell.
    TooFewSeeds,
}

/// The rule: ahead or behind only where the 95 % interval excludes 0 and the permutation p is
/// below 0.05.
pub fn verdict(ci: (f64, f64), p: f64) -> Verdict {
    if p < ALPHA && ci.0 > 0.0 {
        Verdict::Ahead
    } else if p < ALPHA && ci.1 < 0.0 {
        Verdict::Behind
    } else {
        Verdict::NoDifference
    }
}

/// One statistic's difference between two cells.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Comparison {
    /// Mean of `this` minus mean of `against`.
    pub mean: f64,
    /// Its 95 % bootstrap interval, the permutation test's two-sided p and the minimum
    /// detectable effect; `None` under 3 seeds in either cell.
    pub ci: Option<(f64, f64)>,
    pub p: Option<f64>,
    pub mde: Option<f64>,
    pub verdict: Verdict,
}

/// One method of a row against another: a REED method against the same family's method
/// without REED, or one setting of a method against another (an ablation); on the area
/// ratio, eq. 3 literally and the final return.
#[derive(Debug, Clone, PartialEq)]
pub struct Difference {
    pub this: Column,
    pub against: Column,
    pub area: Comparison,
    pub eq3: Comparison,
    pub final_return: Comparison,
}

/// `this` − `against` on one statistic: the interval resamples both cells' seeds and the
/// baseline's; the permutation test and the MDE take each seed's value against the baseline's
/// mean curve.
fn compare(t: &Cell, a: &Cell, ratio: Ratio) -> Comparison {
    fn values(c: &Cell, ratio: Ratio) -> Vec<f64> {
        let base = mean_curve(&c.baseline.iter().map(Vec::as_slice).collect::<Vec<_>>());
        c.curves.iter().map(|r| ratio(r, &base)).collect()
    }
    fn curves(c: &Cell) -> Vec<&Points> {
        c.curves.iter().map(Vec::as_slice).collect()
    }
    let (tv, av) = (values(t, ratio), values(a, ratio));
    let mean = mean_std(&tv).0 - mean_std(&av).0;
    if t.seeds < MIN_SEEDS || a.seeds < MIN_SEEDS {
        return Comparison { mean, ci: None, p: None, mde: None, verdict: Verdict::TooFewSeeds };
    }
    let ci =
        bootstrap(&[&curves(t), &curves(a)], &t.baseline.iter().map(Vec::as_slice).collect::<Vec<_>>(), ratio, &|v| {
            mean_std(&v[0]).0 - mean_std(&v[1]).0
        });
    let p = permutation_p(&tv, &av);
    Comparison { mean, ci: Some(ci), p: Some(p), mde: Some(mde(&tv, &av)), verdict: verdict(ci, p) }
}

/// `this` − `against` on all three statistics.
fn difference(this: (&Column, &Cell), against: (&Column, &Cell)) -> Difference {
    let ((tc, t), (ac, a)) = (this, against);
    Difference {
        this: tc.clone(),
        against: ac.clone(),
        area: compare(t, a, area_ratio),
        eq3: compare(t, a, eq3_ratio),
        final_return: compare(t, a, final_return),
    }
}

/// REED − PEBBLE (and PrefPPO+REED − PrefPPO) in every row that has both; where the row also
/// holds PEBBLE with REED's SAF reward net (`pebble-saf`, the architecture ablation), REED −
/// PEBBLE-SAF (the SPR task's own share: the same net, without SPR) and PEBBLE-SAF − PEBBLE
/// (the net's share).
pub fn differences(row: &BTreeMap<Column, Cell>) -> Vec<Difference> {
    let mut out = Vec::new();
    let against = |method: Method| row.iter().filter(move |(c, _)| c.method == method);
    for reed in row.iter().filter(|(c, _)| c.method.uses_reed()) {
        let plain: &[Method] = if reed.0.method.algorithm() == reed_common::config::Algorithm::Sac {
            &[Method::Pebble, Method::PebbleSaf]
        } else {
            &[Method::PrefPpo]
        };
        for &m in plain {
            out.extend(against(m).map(|without| difference(reed, without)));
        }
    }
    for saf in against(Method::PebbleSaf) {
        out.extend(against(Method::Pebble).map(|base| difference(saf, base)));
    }
    out
}

/// An ablation's comparisons: where a row holds one method in several settings, each setting
/// against the method's first (columns sort a setting the runs leave unset, the default,
/// first).
pub fn setting_differences(row: &BTreeMap<Column, Cell>) -> Vec<Difference> {
    let mut out = Vec::new();
    for (i, first) in row.iter().enumerate() {
        if row.iter().take(i).any(|(c, _)| c.method == first.0.method) {
            continue;
        }
        out.extend(
            row.iter()
                .skip(i + 1)
                .filter(|(c, _)| c.method == first.0.method)
                .map(|setting| difference(setting, first)),
        );
    }
    out
}

/// `mean ± std`, or the mean alone over one seed: its std is not 0 but unknown.
fn pm((mean, std): (f64, f64), seeds: usize, digits: usize) -> String {
    if seeds > 1 { format!("{mean:.digits$} ± {std:.digits$}") } else { format!("{mean:.digits$}") }
}

fn opt(x: Option<f64>, digits: usize) -> String {
    x.map_or("–".into(), |v| format!("{v:.digits$}"))
}

/// A Table-1-shaped table of one statistic: rows task × feedback × teacher, a column per
/// learned-reward method (and setting), the best mean of each family in bold.
fn table_1(table: &Table, learned: &[Column], stat: fn(&Cell) -> Stat, digits: usize) -> String {
    let mut out = String::from("| task | feedback | teacher |");
    for c in learned {
        out += &format!(" {} |", c.head());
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
            row.iter().filter(|(c, _)| c.method.algorithm() == alg).map(|(_, c)| stat(c).mean).fold(f64::NAN, f64::max)
        };
        for col in learned {
            out += &match row.get(col) {
                Some(c) => {
                    let text = format!("{} ({})", stat(c).show(digits), c.seeds);
                    if stat(c).mean == best(col.method.algorithm()) && row.len() > 1 {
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
    let few = table
        .iter()
        .filter(|(k, _)| k.feedback.is_some())
        .any(|(_, row)| learned.iter().any(|col| row.get(col).is_some_and(|c| c.seeds < MIN_SEEDS)));
    if few {
        out += &format!("\n{NO_INTERVAL_NOTE}\n");
    }
    out
}

/// A p value as the tables print it.
fn show_p(p: f64) -> String {
    if p < 0.001 { "<0.001".into() } else { format!("{p:.3}") }
}

/// A comparison's four columns: difference [interval], p, MDE, verdict.
fn comparison_cells(c: &Comparison, who: &str, digits: usize) -> String {
    let interval = c.ci.map_or(format!("[{NO_INTERVAL}]"), |(lo, hi)| format!("[{lo:+.digits$}, {hi:+.digits$}]"));
    let verdict = match c.verdict {
        Verdict::Ahead => format!("{who} ahead"),
        Verdict::Behind => format!("{who} behind"),
        Verdict::NoDifference => "no difference shown".into(),
        Verdict::TooFewSeeds => "too few seeds".into(),
    };
    format!(
        " {:+.digits$} {interval} | {} | {} | {verdict} |",
        c.mean,
        c.p.map_or("–".into(), show_p),
        c.mde.map_or("–".into(), |m| format!("{m:.digits$}"))
    )
}

/// The rule, as the comparison tables state it.
const RULE: &str = "Each statistic: the difference of means [95 % bootstrap interval]; p, two-sided, of an exact permutation \
     test over seeds (every relabeling up to 10^5 of them, else 10^5 random ones from a fixed seed); MDE, the minimum \
     detectable effect at 80 % power and 5 % two-sided (normal approximation, (z_0.975 + z_0.8) · √(s₁²/n₁ + s₂²/n₂) from \
     the per-seed SDs). A difference is ahead or behind only where the interval excludes 0 **and** p < 0.05; otherwise \
     no difference shown (a difference smaller than the MDE was unlikely to be seen). Under 3 seeds in either cell: too \
     few seeds.";

/// REED − PEBBLE (or one setting − another) rows, the three statistics side by side.
fn comparison_table(diffs: &[(&RowKey, Difference)], who: &str, [this, against]: [&str; 2]) -> String {
    let mut out = format!(
        "{RULE}\n\n| task | feedback | teacher | {this} | {against} | area ratio | p | MDE | verdict | eq. 3 | p | MDE | verdict \
         | final return | p | MDE | verdict |\n|---|---:|---|---|---|{}\n",
        "---:|---:|---:|---|".repeat(3)
    );
    for (key, d) in diffs {
        out += &format!(
            "| {} | {} | {} | {} | {} |{}{}{}\n",
            key.task,
            key.feedback.unwrap_or(0),
            key.teacher.as_deref().unwrap_or(""),
            d.this.head(),
            d.against.head(),
            comparison_cells(&d.area, who, 2),
            comparison_cells(&d.eq3, who, 2),
            comparison_cells(&d.final_return, who, 0)
        );
    }
    if diffs.iter().any(|(_, d)| d.area.verdict == Verdict::TooFewSeeds) {
        out += &format!("\n{NO_INTERVAL_NOTE}\n");
    }
    out
}

/// The markdown tables: the area ratio shaped like the paper's Table 1, eq. 3 literally and
/// the final return the same way, REED − PEBBLE and each setting against its default on all
/// three with the rule's verdicts, over several teachers the paper's Table 9 shape, every
/// cell's details, and the reward model's and REED's diagnostics.
pub fn markdown(table: &Table) -> String {
    let learned: Vec<Column> = {
        let mut cs: Vec<Column> =
            table.values().flat_map(|row| row.keys().cloned()).filter(|c| !c.method.is_baseline()).collect();
        cs.sort();
        cs.dedup();
        cs
    };
    let mut out = String::from(
        "### Normalised return: area ratio (÷ the baseline's mean curve), mean [95 % bootstrap interval] (seeds)\n\n",
    );
    out += &table_1(table, &learned, |c| c.area, 2);
    out += "\n### Eq. 3 literally: the mean of per-evaluation ratios (÷ the baseline's mean curve), mean [95 % bootstrap interval] (seeds)\n\n";
    out += &table_1(table, &learned, |c| c.eq3, 2);
    out += "\n### Final return: the last evaluation's return, mean [95 % bootstrap interval] (seeds)\n\n";
    out += &table_1(table, &learned, |c| c.final_return, 1);
    let diffs: Vec<(&RowKey, Difference)> =
        table.iter().flat_map(|(k, row)| differences(row).into_iter().map(move |d| (k, d))).collect();
    if !diffs.is_empty() {
        out += "\n### REED − the same method without REED (and, where run, − PEBBLE with the SAF net): area ratio, eq. 3 literally and final return\n\n";
        out += &comparison_table(&diffs, "REED", ["REED", "without"]);
    }
    let settings: Vec<(&RowKey, Difference)> =
        table.iter().flat_map(|(k, row)| setting_differences(row).into_iter().map(move |d| (k, d))).collect();
    if !settings.is_empty() {
        out += "\n### One setting of a method − another: area ratio, eq. 3 literally and final return\n\n";
        out += &comparison_table(&settings, "the setting", ["setting", "against"]);
    }
    out += &by_teacher(table, &learned);
    out += "\n### Every cell\n\nArea ratio ÷ the baseline's mean curve; IQM where ≥ 5 seeds; seed-matched: the area ratio of each seed \
            against the baseline's run of the same seed (a secondary reading: the two share only their random-action steps).\n\n\
            | row | method | seeds | area ratio | interval | IQM | eq. 3 | seed-matched (seeds) | final return | wall per run | commits |\n\
            |---|---|---:|---:|---|---:|---:|---:|---:|---:|---|\n";
    for (key, row) in table {
        for (col, c) in row {
            out += &format!(
                "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {:.1} min | {} |\n",
                key.label(),
                col.label(),
                c.seeds,
                pm((c.area.mean, c.area.std), c.seeds, 2),
                c.area.ci.map_or(NO_INTERVAL.to_string(), |(lo, hi)| format!("[{lo:.2}, {hi:.2}]")),
                opt(c.area.iqm, 2),
                c.eq3.show(2),
                c.area_matched.map_or("–".into(), |m| format!("{} ({})", pm(m, c.matched, 2), c.matched)),
                pm((c.final_return.mean, c.final_return.std), c.seeds, 1),
                c.wall_s / 60.0,
                c.commits.join(", ")
            );
        }
    }
    if table.values().flat_map(|row| row.values()).any(|c| c.seeds < MIN_SEEDS) {
        out += &format!("\n{NO_INTERVAL_NOTE}\n");
    }
    out += "\n### Reward model and REED, mean over seeds\n\nHeld-out accuracy: each round's strict labels, before the model trains on them. Correlation: \
            predicted vs true reward over replay after the last round. Update change: mean squared change of predictions on a fixed \
            probe per update, over their variance (lower is steadier). Projection spread: REED's SPR projections of held-out \
            transitions after the last round, √d × the mean per-dimension std of the L2-normalised vectors (about 1 spread out, 0 \
            collapsed).\n\n\
            | row | method | held-out accuracy | reward correlation | update change | projection spread |\n|---|---|---:|---:|---:|---:|\n";
    for (key, row) in table.iter().filter(|(k, _)| k.feedback.is_some()) {
        for (col, c) in row {
            let d = c.diagnostics;
            out += &format!(
                "| {} | {} | {} | {} | {} | {} |\n",
                key.label(),
                col.label(),
                opt(d.heldout_accuracy, 2),
                opt(d.reward_true_corr, 2),
                opt(d.update_relative, 3),
                opt(d.projection_spread, 2)
            );
        }
    }
    out
}

/// The paper's Table 9 column order for the B-Pref teachers; any other teacher (a person)
/// follows them.
const TEACHER_COLUMNS: [&str; 6] = ["oracle", "mistake", "equal", "skip", "myopic", "noisy"];

/// Area ratios shaped like the paper's Table 9: a row per task × feedback × method, a column
/// per teacher, and their mean. Empty unless the runs span more than one teacher, where
/// Table 1's shape (a row per teacher) makes the teachers hard to compare.
fn by_teacher(table: &Table, learned: &[Column]) -> String {
    let mut teachers: Vec<&str> = table.keys().filter_map(|k| k.teacher.as_deref()).collect();
    teachers.sort_by_key(|t| (TEACHER_COLUMNS.iter().position(|c| c == t).unwrap_or(TEACHER_COLUMNS.len()), *t));
    teachers.dedup();
    if teachers.len() < 2 {
        return String::new();
    }
    let mut out = String::from(
        "\n### Area ratio by teacher (the paper's Table 9 shape), mean (std) over seeds\n\n| task | feedback | method |",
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
        for col in learned {
            let cells: Vec<Option<&Cell>> = teachers
                .iter()
                .map(|t| {
                    let key =
                        RowKey { task: task.to_string(), feedback: Some(*feedback), teacher: Some(t.to_string()) };
                    table.get(&key).and_then(|row| row.get(col))
                })
                .collect();
            if cells.iter().all(Option::is_none) {
                continue;
            }
            out += &format!("| {task} | {feedback} | {} |", col.head());
            for c in &cells {
                out += &match c {
                    Some(c) if c.seeds > 1 => format!(" {:.2} ({:.2}) n={} |", c.area.mean, c.area.std, c.seeds),
                    Some(c) => format!(" {:.2} n=1 |", c.area.mean),
                    None => " – |".into(),
                };
            }
            // The paper's Mean is over all six teachers; over fewer it would mislead.
            out += &match cells.iter().map(|c| c.map(|c| c.area.mean)).collect::<Option<Vec<f64>>>() {
                Some(means) => format!(" {:.2} |\n", means.iter().sum::<f64>() / means.len() as f64),
                None => " – |\n".into(),
            };
        }
    }
    out
}

/// Every evaluation of every run:
/// `run,task,method,feedback,teacher,seed,step,eval_return,setting`. `setting` is the
/// column's (`key=value, …` over the config keys in which the runs of its row and method
/// differ, quoted; empty where they agree), so two settings of one method are told apart
/// even where their runs share names (one matrix's seeds against another's).
pub fn csv(runs: &[RunResult]) -> String {
    let mut out = String::from("run,task,method,feedback,teacher,seed,step,eval_return,setting\n");
    for (r, col) in runs.iter().zip(columns(runs)) {
        let setting =
            if col.variant.is_empty() { String::new() } else { format!("\"{}\"", col.variant.replace('"', "\"\"")) };
        for &(step, ret) in &r.curve.points {
            out += &format!(
                "{},{},{},{},{},{},{step},{ret},{setting}\n",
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

/// The `k`-th setting of a method's colour: itself, then alternately darker and lighter.
fn setting_shade(RGBColor(r, g, b): RGBColor, k: usize) -> RGBColor {
    let towards = |c: u8, to: u8, f: f64| (f64::from(c) + (f64::from(to) - f64::from(c)) * f) as u8;
    let f = 0.55_f64.min(0.3 * k.div_ceil(2) as f64);
    match k {
        0 => RGBColor(r, g, b),
        _ if k % 2 == 1 => RGBColor(towards(r, 0, f + 0.15), towards(g, 0, f + 0.15), towards(b, 0, f + 0.15)),
        _ => RGBColor(towards(r, 255, f), towards(g, 255, f), towards(b, 255, f)),
    }
}

/// The panels: one per task and feedback amount/teacher, each with that row's columns and
/// the task's baselines.
fn panels(runs: &[RunResult]) -> Vec<(String, BTreeMap<Column, Vec<&Curve>>)> {
    let cols = columns(runs);
    let mut rows: BTreeMap<RowKey, BTreeMap<Column, Vec<&Curve>>> = BTreeMap::new();
    for (r, c) in runs.iter().zip(&cols).filter(|(r, _)| r.feedback.is_some()) {
        rows.entry(RowKey::of(r)).or_default().entry(c.clone()).or_default().push(&r.curve);
    }
    if rows.is_empty() {
        // Baselines only: one panel per task.
        for (r, c) in runs.iter().zip(&cols) {
            rows.entry(RowKey::of(r)).or_default().entry(c.clone()).or_default().push(&r.curve);
        }
        return rows.into_iter().map(|(k, m)| (k.label(), m)).collect();
    }
    for (key, methods) in rows.iter_mut() {
        for (r, c) in runs.iter().zip(&cols).filter(|(r, _)| r.feedback.is_none() && r.task == key.task) {
            methods.entry(c.clone()).or_default().push(&r.curve);
        }
    }
    rows.into_iter().map(|(k, m)| (k.label(), m)).collect()
}

/// The panels as the plot module draws them: each method's mean ± std over its seeds.
fn series(panels: &[(String, BTreeMap<Column, Vec<&Curve>>)]) -> Vec<(String, Vec<crate::plot::Series>)> {
    panels
        .iter()
        .map(|(caption, methods)| {
            let lines = methods
                .iter()
                .map(|(col, curves)| crate::plot::Series {
                    label: format!("{} ({})", col.label(), curves.len()),
                    // The method's first setting in its colour (columns sort the default
                    // first), each other one a shade of it: the settings told apart, the
                    // method still recognised.
                    color: setting_shade(
                        method_color(col.method),
                        methods.keys().take_while(|c| *c != col).filter(|c| c.method == col.method).count(),
                    ),
                    points: band(curves),
                    markers: false,
                })
                .collect();
            (caption.clone(), lines)
        })
        .collect()
}

/// The learning curves as SVG.
pub fn plot(runs: &[RunResult], title: &str, out: &Path) -> Result<(), ReportError> {
    crate::plot::write(&series(&panels(runs)), title, out)
        .map_err(|source| CurveError::Draw { path: out.to_path_buf(), source }.into())
}

/// The report's tables of the runs `dirs` name (run directories and directories of them), with
/// what was collected; no files written.
pub fn tables(dirs: &[PathBuf]) -> Result<(Collected, String), ReportError> {
    let c = collect(dirs)?;
    let md = markdown(&summarise(&c.runs)?);
    Ok((c, md))
}

/// The whole report of the runs `dirs` name: its markdown (returned, with what was
/// collected), `out` (SVG) and beside it the PNG and the CSV of every evaluation.
pub fn write(dirs: &[PathBuf], out: &Path, title: &str) -> Result<(Collected, String), ReportError> {
    let (c, md) = tables(dirs)?;
    let io = |path: &Path| {
        let path = path.to_path_buf();
        move |source| ReportError::Read { path, source }
    };
    if let Some(parent) = out.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent).map_err(io(parent))?;
    }
    let (png, csv_path) = (out.with_extension("png"), out.with_extension("csv"));
    plot(&c.runs, title, &out.with_extension("svg"))?;
    plot(&c.runs, title, &png)?;
    std::fs::write(&csv_path, csv(&c.runs)).map_err(io(&csv_path))?;
    Ok((c, md))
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
            config: BTreeMap::from([("task".to_string(), "cheetah-run".to_string())]),
        }
    }

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-9
    }

    #[test]
    fn normalises_by_the_baselines_mean_curve_with_an_interval() {
        // SAC's mean curve is [1, 3, 6] (sum 10). PEBBLE's seeds sum to 5, 15 and 10: area
        // ratios 0.5, 1.5, 1.0. Eq. 3 literally: the mean of the per-evaluation ratios.
        // Seed-matched (secondary): seed 0 ÷ SAC seed 0 (sum 8), seed 1 ÷ SAC seed 1 (12).
        let runs = [
            run(Method::Sac, 0, &[0.0, 2.0, 6.0]),
            run(Method::Sac, 1, &[2.0, 4.0, 6.0]),
            run(Method::Pebble, 0, &[1.0, 1.0, 3.0]),
            run(Method::Pebble, 1, &[3.0, 5.0, 7.0]),
            run(Method::Pebble, 2, &[2.0, 3.0, 5.0]),
        ];
        let t = summarise(&runs).unwrap();
        let base = RowKey { task: "cheetah-run".into(), feedback: None, teacher: None };
        let sac = &t[&base][&Column::plain(Method::Sac)];
        assert!(close(sac.area.mean, 1.0) && sac.matched == 2);
        let key = RowKey { task: "cheetah-run".into(), feedback: Some(100), teacher: Some("oracle".into()) };
        let p = &t[&key][&Column::plain(Method::Pebble)];
        assert!(close(p.area.mean, 1.0) && close(p.area.std, 0.5), "{:?}", p.area);
        let eq3 = [(1.0 + 1.0 / 3.0 + 0.5) / 3.0, (3.0 + 5.0 / 3.0 + 7.0 / 6.0) / 3.0, (2.0 + 1.0 + 5.0 / 6.0) / 3.0];
        assert!(close(p.eq3.mean, mean_std(&eq3).0), "{:?}", p.eq3);
        let m = p.area_matched.unwrap();
        assert!(close(m.0, (5.0 / 8.0 + 15.0 / 12.0) / 2.0) && p.matched == 2, "{m:?}");
        // The interval holds the mean, is not a point, and is the same every time.
        let (lo, hi) = p.area.ci.unwrap();
        // (Resampling SAC too: a draw of SAC seed 0 twice divides by 8, not 10.)
        assert!(lo < 1.0 && 1.0 < hi && lo >= 0.5 && hi <= 15.0 / 8.0, "{lo} {hi}");
        assert_eq!(summarise(&runs).unwrap()[&key][&Column::plain(Method::Pebble)].area.ci, Some((lo, hi)));
        assert_eq!(sac.area.ci, None, "2 seeds: no interval");
        assert!(p.area.iqm.is_none(), "no IQM under 5 seeds");
        assert!((p.diagnostics.heldout_accuracy.unwrap() - 0.6).abs() < 1e-12);
        let md = markdown(&t);
        assert!(md.contains("| task | feedback | teacher | PEBBLE |"), "{md}");
        assert!(md.contains(&format!("| cheetah-run | 100 | oracle | 1.00 [{lo:.2}, {hi:.2}] (3) |")), "{md}");
        assert!(md.contains("| cheetah-run · 100 oracle labels | pebble | 3 | 1.00 ± 0.50 |"), "{md}");
        let c = csv(&runs);
        assert_eq!(c.lines().count(), 1 + 5 * 3);
        assert!(c.contains("\npebble-s2,cheetah-run,pebble,100,oracle,2,3000,5,\n"), "{c}");
        let dir = std::env::temp_dir().join(format!("reed-report-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        plot(&runs, "test", &dir.join("r.svg")).unwrap();
        let text = std::fs::read_to_string(dir.join("r.svg")).unwrap();
        assert!(
            text.contains("pebble (3)") && text.contains("sac (2)") && text.contains("<polygon"),
            "{}",
            &text[..200]
        );
        plot(&runs, "test", &dir.join("r.png")).unwrap();
        let png = std::fs::read(dir.join("r.png")).unwrap();
        assert!(png.starts_with(b"\x89PNG") && png.len() > 10_000, "{} bytes", png.len());
        // A title wider than the plot is drawn smaller, not cut at both edges.
        let font_size = |title: &str| -> f64 {
            plot(&runs, title, &dir.join("t.svg")).unwrap();
            let svg = std::fs::read_to_string(dir.join("t.svg")).unwrap();
            let end = svg.find(&format!("\n{title}\n</text>")).unwrap_or_else(|| panic!("no title in {svg}"));
            let tag = &svg[svg[..end].rfind("<text").unwrap()..end];
            tag.split("font-size=\"").nth(1).unwrap().split('"').next().unwrap().parse().unwrap()
        };
        // (plotters writes a size-24 font as its pixel height, 24 / 1.24.)
        let (short, long) =
            ("short", "cheetah-run at the long preset with 100 oracle labels over five seeds, every method");
        assert!((font_size(short) - 24.0 / 1.24).abs() < 0.01, "{}", font_size(short));
        assert!(font_size(long) < 0.8 * font_size(short), "{} against {}", font_size(long), font_size(short));
        std::fs::remove_dir_all(dir).ok();
    }

    #[test]
    fn iqm_is_scipys_trim_mean_at_a_quarter() {
        assert!(close(iqm(&[100.0, 2.0, 1.0, 4.0, 3.0]), 3.0));
        assert!(close(iqm(&[1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0]), 4.5));
        assert!(close(quantile(&[0.0, 10.0], 0.25), 2.5));
    }

    #[test]
    fn pebble_with_the_saf_net_splits_reeds_gain_into_the_spr_tasks_and_the_nets() {
        let sac: Vec<RunResult> = (0..5).map(|s| run(Method::Sac, s, &[1.0, 2.0, 3.0 + s as f64 * 0.1])).collect();
        let pebble: Vec<RunResult> =
            (0..5).map(|s| run(Method::Pebble, s, &[1.0, 1.0 + s as f64 * 0.1, 2.0])).collect();
        let saf: Vec<RunResult> =
            (0..5).map(|s| run(Method::PebbleSaf, s, &[1.5, 2.0 + s as f64 * 0.1, 3.0])).collect();
        let reed: Vec<RunResult> =
            (0..5).map(|s| run(Method::ReedContrastive, s, &[2.0, 3.0 + s as f64 * 0.1, 4.0])).collect();
        let t = summarise(&[sac, pebble, saf, reed].concat()).unwrap();
        let key = RowKey { task: "cheetah-run".into(), feedback: Some(100), teacher: Some("oracle".into()) };
        let pairs: Vec<(Method, Method)> =
            differences(&t[&key]).iter().map(|d| (d.this.method, d.against.method)).collect();
        assert_eq!(
            pairs,
            [
                (Method::ReedContrastive, Method::Pebble),
                (Method::ReedContrastive, Method::PebbleSaf),
                (Method::PebbleSaf, Method::Pebble)
            ],
            "REED against both PEBBLEs, and the net's own share"
        );
        let md = markdown(&t);
        assert!(md.contains("| PEBBLE +Contrast. | PEBBLE (SAF net) | +"), "{md}");
    }

    #[test]
    fn a_difference_gets_the_verdict_its_interval_supports() {
        let sac: Vec<RunResult> = (0..5).map(|s| run(Method::Sac, s, &[1.0, 2.0, 3.0 + s as f64 * 0.1])).collect();
        let pebble: Vec<RunResult> =
            (0..5).map(|s| run(Method::Pebble, s, &[1.0, 1.0 + s as f64 * 0.1, 2.0])).collect();
        let ahead: Vec<RunResult> =
            (0..5).map(|s| run(Method::ReedContrastive, s, &[2.0, 3.0 + s as f64 * 0.1, 4.0])).collect();
        let level: Vec<RunResult> =
            (0..5).map(|s| run(Method::ReedSimsiam, s, &[1.0, 1.0 + (4 - s) as f64 * 0.1, 2.0])).collect();
        let runs: Vec<RunResult> = [sac, pebble, ahead, level].concat();
        let t = summarise(&runs).unwrap();
        let key = RowKey { task: "cheetah-run".into(), feedback: Some(100), teacher: Some("oracle".into()) };
        let d = differences(&t[&key]);
        let of = |m| d.iter().find(|d| d.this.method == m).unwrap();
        // Every contrastive seed above every PEBBLE seed: p = 2/252, and the interval above 0.
        let ahead = of(Method::ReedContrastive).area;
        assert_eq!(ahead.verdict, Verdict::Ahead, "{ahead:?}");
        assert!(ahead.ci.unwrap().0 > 0.0 && close(ahead.p.unwrap(), 2.0 / 252.0), "{ahead:?}");
        assert_eq!(of(Method::ReedSimsiam).area.verdict, Verdict::NoDifference, "{:?}", of(Method::ReedSimsiam));
        assert!(t[&key][&Column::plain(Method::Pebble)].area.iqm.is_some(), "5 seeds give an IQM");
        let md = markdown(&t);
        assert!(
            md.contains("| PEBBLE +Contrast. | PEBBLE | +")
                && md.contains("| 0.008 |")
                && md.contains("| REED ahead |"),
            "{md}"
        );
        assert!(md.contains("no difference shown"), "{md}");
    }

    #[test]
    fn runs_of_other_settings_are_never_pooled_as_seeds() {
        let with = |seed, lr: &str, returns: &[f64]| {
            let mut r = run(Method::Pebble, seed, returns);
            r.name = format!("pebble-{lr}-s{seed}");
            r.config.insert("sac.lr".into(), lr.into());
            r
        };
        let runs = [
            run(Method::Sac, 0, &[2.0, 2.0]),
            with(0, "0.001", &[1.0, 1.0]),
            with(1, "0.001", &[1.0, 1.0]),
            with(0, "0.0005", &[2.0, 2.0]),
        ];
        let t = summarise(&runs).unwrap();
        let key = RowKey { task: "cheetah-run".into(), feedback: Some(100), teacher: Some("oracle".into()) };
        let cols: Vec<&Column> = t[&key].keys().collect();
        assert_eq!(cols.len(), 2, "{cols:?}");
        let a = &t[&key][&Column { method: Method::Pebble, variant: "sac.lr=0.001".into() }];
        let b = &t[&key][&Column { method: Method::Pebble, variant: "sac.lr=0.0005".into() }];
        assert_eq!((a.seeds, b.seeds), (2, 1));
        assert!(close(a.area.mean, 0.5) && close(b.area.mean, 1.0));
        let md = markdown(&t);
        assert!(md.contains("PEBBLE [sac.lr=0.001]") && md.contains("PEBBLE [sac.lr=0.0005]"), "{md}");
    }

    #[test]
    fn an_ablation_compares_each_setting_with_the_default() {
        let sac: Vec<RunResult> = (0..5).map(|s| run(Method::Sac, s, &[1.0, 2.0, 3.0 + s as f64 * 0.1])).collect();
        let pebble: Vec<RunResult> =
            (0..5).map(|s| run(Method::Pebble, s, &[1.0, 1.0 + s as f64 * 0.1, 2.0])).collect();
        // The default heads (the key left unset) level with PEBBLE, the paper's well ahead.
        let official: Vec<RunResult> =
            (0..5).map(|s| run(Method::ReedContrastive, s, &[1.0, 1.0 + (4 - s) as f64 * 0.1, 2.0])).collect();
        let paper: Vec<RunResult> = (0..5)
            .map(|s| {
                let mut r = run(Method::ReedContrastive, s, &[2.0, 3.0 + s as f64 * 0.1, 4.0]);
                r.config.insert("reed.heads".into(), "paper".into());
                r
            })
            .collect();
        let t = summarise(&[sac.clone(), pebble.clone(), official.clone(), paper.clone()].concat()).unwrap();
        let key = RowKey { task: "cheetah-run".into(), feedback: Some(100), teacher: Some("oracle".into()) };
        let d = setting_differences(&t[&key]);
        assert_eq!(d.len(), 1, "one method in two settings: {d:?}");
        assert_eq!(
            (d[0].this.variant.as_str(), d[0].against.variant.as_str()),
            ("reed.heads=paper", "reed.heads=(unset: the default)")
        );
        assert_eq!(d[0].area.verdict, Verdict::Ahead, "{:?}", d[0]);
        assert!(d[0].area.mean > 0.5 && d[0].area.ci.unwrap().0 > 0.0);
        // Both settings still meet PEBBLE.
        let vs_pebble = differences(&t[&key]);
        assert_eq!(vs_pebble.len(), 2, "{vs_pebble:?}");
        let md = markdown(&t);
        assert!(md.contains("### One setting of a method − another"), "{md}");
        // The CSV tells the two settings' runs apart, though their names are the same.
        let all = [sac, pebble, official, paper].concat();
        let c = csv(&all);
        let of = |name: &str| c.lines().filter(|l| l.starts_with(name)).map(|l| l.to_string()).collect::<Vec<_>>();
        assert_eq!(c.lines().next(), Some("run,task,method,feedback,teacher,seed,step,eval_return,setting"));
        let both = of("reed-contrastive-s0,");
        assert_eq!(both.len(), 6, "{c}");
        assert!(both[..3].iter().all(|l| l.ends_with(",\"reed.heads=(unset: the default)\"")), "{both:?}");
        assert!(both[3..].iter().all(|l| l.ends_with(",\"reed.heads=paper\"")), "{both:?}");
        let pebble_s0 = of("pebble-s0,");
        assert!(
            pebble_s0.len() == 3 && pebble_s0.iter().all(|l| l.ends_with(',') && !l.contains('"')),
            "{pebble_s0:?}"
        );
        assert!(
            md.contains(
                "| PEBBLE +Contrast. [reed.heads=paper] | PEBBLE +Contrast. [reed.heads=(unset: the default)] | +"
            ),
            "{md}"
        );
        assert!(md.contains("| the setting ahead |"), "{md}");
    }

    #[test]
    fn each_setting_of_a_method_is_drawn_in_a_colour_of_its_own() {
        let with = |method, seed, heads: Option<&str>| {
            let mut r = run(method, seed, &[1.0, 2.0]);
            if let Some(h) = heads {
                r.config.insert("reed.heads".into(), h.into());
            }
            r
        };
        let runs = [
            with(Method::Sac, 0, None),
            with(Method::Pebble, 0, None),
            with(Method::ReedContrastive, 0, None),
            with(Method::ReedContrastive, 0, Some("paper")),
            with(Method::ReedContrastive, 0, Some("zz-third")),
        ];
        let panels = series(&panels(&runs));
        assert_eq!(panels.len(), 1);
        let colours: Vec<(String, RGBColor)> = panels[0].1.iter().map(|s| (s.label.clone(), s.color)).collect();
        let of = |label: &str| colours.iter().find(|(l, _)| l.starts_with(label)).map(|c| c.1).unwrap();
        // The default keeps the method's colour (and the plain methods theirs).
        assert_eq!(of("reed-contrastive [reed.heads=(unset"), method_color(Method::ReedContrastive));
        assert_eq!(of("pebble"), method_color(Method::Pebble));
        for (i, (a, ca)) in colours.iter().enumerate() {
            for (b, cb) in &colours[i + 1..] {
                assert_ne!(ca, cb, "{a} and {b} share a colour: {colours:?}");
            }
        }
    }

    #[test]
    fn a_run_is_reported_under_the_teacher_that_answered_it() {
        let dir = std::env::temp_dir().join(format!("reed-report-teacher-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let round = |round: u64, teacher: Option<&str>| {
            MetricsLine::FeedbackRound {
                step: 1000 * (round + 1),
                query_step: 1000 * (round + 1),
                round,
                teacher: teacher.map(str::to_string),
                asked: 10,
                labelled: 10,
                labels_total: 10 * (round as usize + 1),
                dataset: 10 * (round as usize + 1),
                reward_epochs: 50,
                reward_train_accuracy: 0.9,
                reward_loss: 0.3,
                heldout_accuracy: None,
                heldout_pairs: 0,
                reward_true_corr: None,
                reward_update_mean_sq: None,
                reward_update_relative: None,
            }
            .to_json()
        };
        let rounds = [round(0, Some("human:tab-a,tab-b")), round(1, Some("human:tab-a"))];
        std::fs::write(dir.join(reed_common::runlog::files::METRICS), rounds.join("\n")).unwrap();
        assert_eq!(run_meta(&dir).2.as_deref(), Some("human"));
        std::fs::write(dir.join(reed_common::runlog::files::METRICS), round(0, None)).unwrap();
        assert_eq!(run_meta(&dir).2, None, "a run from before provenance: the config's teacher");
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn the_best_of_each_family_is_bold() {
        let runs = [
            run(Method::Sac, 0, &[2.0, 2.0]),
            run(Method::Pebble, 0, &[1.0, 1.0]),
            run(Method::ReedContrastive, 0, &[1.0, 3.0]),
        ];
        let md = markdown(&summarise(&runs).unwrap());
        // One seed has no interval to print.
        assert!(md.contains("| 0.50 [n<3: no interval] (1) | **1.00 [n<3: no interval] (1)** |"), "{md}");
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
        assert!(close(t[&key][&Column::plain(Method::Pebble)].area.mean, 0.5));
        assert!(close(t[&key][&Column::plain(Method::PrefPpoContrastive)].area.mean, 0.5));
        let base = RowKey { task: "cheetah-run".into(), feedback: None, teacher: None };
        assert!(close(t[&base][&Column::plain(Method::Ppo)].area.mean, 1.0));
    }

    #[test]
    fn the_permutation_p_is_exact_where_it_can_be() {
        // 5 + 5 seeds, every a above every b: of the C(10, 5) = 252 relabelings only the
        // observed one and its mirror are as extreme, so p = 2/252 two-sided.
        let a = [0.64, 0.87, 0.87, 0.86, 0.78];
        let b = [0.52, 0.39, 0.35, 0.58, 0.54];
        assert!(close(permutation_p(&a, &b), 2.0 / 252.0), "{}", permutation_p(&a, &b));
        assert!(close(permutation_p(&b, &a), 2.0 / 252.0));
        // 3 + 3 completely separated: 2/20, never below 0.05.
        assert!(close(permutation_p(&[4.0, 5.0, 6.0], &[1.0, 2.0, 3.0]), 0.1));
        // 2 + 2, a = {3, 4}, b = {1, 2}: |diff| over the 6 splits is 2, 1, 0, 0, 1, 2 → p = 2/6.
        assert!(close(permutation_p(&[3.0, 4.0], &[1.0, 2.0]), 2.0 / 6.0));
        // No difference at all: every relabeling is at least as extreme.
        assert!(close(permutation_p(&[1.0, 2.0, 3.0], &[3.0, 2.0, 1.0]), 1.0));
        // 10 + 10 (C(20, 10) = 184 756 > 10^5): 10^5 random relabelings from a fixed seed.
        // The exact p is 2/184 756; the estimate is (1 + hits) / (1 + 10^5), the same each time.
        let hi: Vec<f64> = (0..10).map(|i| 10.0 + i as f64).collect();
        let lo: Vec<f64> = (0..10).map(|i| i as f64).collect();
        let p = permutation_p(&hi, &lo);
        assert!((1.0 / 100_001.0..1e-4).contains(&p), "{p}");
        assert_eq!(p, permutation_p(&hi, &lo));
        assert!(permutation_p(&[1.0, f64::NAN], &[1.0]).is_nan());
    }

    #[test]
    fn the_mde_is_the_normal_approximation_from_the_per_seed_sds() {
        // s_a = 1, s_b = 2, 3 seeds each: (1.959964 + 0.841621) · √(1/3 + 4/3) = 2.801585 · 1.290994.
        let m = mde(&[1.0, 2.0, 3.0], &[2.0, 4.0, 6.0]);
        assert!((m - 3.616829).abs() < 1e-5, "{m}");
        // 5 + 5: s_a = √2.5, s_b = 0: 2.801585 · √(2.5/5) = 1.981015.
        let m = mde(&[1.0, 2.0, 3.0, 4.0, 5.0], &[1.0; 5]);
        assert!((m - 1.981015).abs() < 1e-5, "{m}");
    }

    /// A row of 3 + 3 seeds whose REED seeds all lie above PEBBLE's, on one evaluation each:
    /// every bootstrap resample keeps them apart, yet 3 + 3 seeds cannot give p < 0.05.
    #[test]
    fn an_interval_that_excludes_0_without_the_permutation_test_shows_no_difference() {
        let runs: Vec<RunResult> = [
            (0..3).map(|s| run(Method::Sac, s, &[10.0 + s as f64])).collect::<Vec<_>>(),
            (0..3).map(|s| run(Method::Pebble, s, &[1.0 + s as f64])).collect(),
            (0..3).map(|s| run(Method::ReedContrastive, s, &[4.0 + s as f64])).collect(),
        ]
        .concat();
        let t = summarise(&runs).unwrap();
        let key = RowKey { task: "cheetah-run".into(), feedback: Some(100), teacher: Some("oracle".into()) };
        let d = differences(&t[&key]);
        assert_eq!(d.len(), 1);
        for c in [d[0].area, d[0].eq3, d[0].final_return] {
            assert!(c.ci.unwrap().0 > 0.0, "the interval excludes 0: {c:?}");
            assert!(close(c.p.unwrap(), 0.1), "{c:?}");
            assert_eq!(c.verdict, Verdict::NoDifference, "{c:?}");
        }
        // Final return: 5 − 2 = +3 with an MDE of 2.801585 · √(1/3 + 1/3) = 2.287.
        assert!(close(d[0].final_return.mean, 3.0));
        assert!((d[0].final_return.mde.unwrap() - 2.287).abs() < 1e-3, "{:?}", d[0].final_return);
        let md = markdown(&t);
        let row =
            md.lines().find(|l| l.starts_with("| cheetah-run | 100 | oracle | PEBBLE +Contrast. | PEBBLE |")).unwrap();
        assert!(!row.contains("ahead") && row.matches("| 0.100 |").count() == 3, "{row}");
        assert_eq!(row.matches("no difference shown").count(), 3, "{row}");
        assert!(row.contains("| +3 ["), "final return, no decimals: {row}");
        assert!(md.contains("**and** p < 0.05"), "the rule is stated: {md}");
    }

    #[test]
    fn under_3_seeds_a_cell_has_no_interval_and_a_comparison_no_verdict() {
        let runs: Vec<RunResult> = [
            // SAC's mean curve sums to 20: PEBBLE 0.10 and 0.20, REED 0.85 and 0.95.
            (0..2).map(|s| run(Method::Sac, s, &[10.0, 10.0])).collect::<Vec<_>>(),
            (0..2).map(|s| run(Method::Pebble, s, &[1.0, 1.0 + 2.0 * s as f64])).collect(),
            (0..2).map(|s| run(Method::ReedContrastive, s, &[8.0, 9.0 + 2.0 * s as f64])).collect(),
        ]
        .concat();
        let t = summarise(&runs).unwrap();
        let key = RowKey { task: "cheetah-run".into(), feedback: Some(100), teacher: Some("oracle".into()) };
        let cell = &t[&key][&Column::plain(Method::Pebble)];
        assert_eq!((cell.area.ci, cell.eq3.ci, cell.final_return.ci), (None, None, None));
        let d = &differences(&t[&key])[0];
        for c in [d.area, d.eq3, d.final_return] {
            assert_eq!((c.ci, c.p, c.mde, c.verdict), (None, None, None, Verdict::TooFewSeeds), "{c:?}");
        }
        let md = markdown(&t);
        // The mean, and in place of its interval "n<3: no interval", in every table; why, below.
        assert!(md.contains("| cheetah-run | 100 | oracle | 0.15 [n<3: no interval] (2) |"), "{md}");
        assert!(md.contains("| pebble | 2 | 0.15 ± 0.07 | n<3: no interval |"), "{md}");
        assert!(md.contains("| +0.75 [n<3: no interval] | – | – | too few seeds |"), "{md}");
        assert!(md.contains(NO_INTERVAL_NOTE), "{md}");
        let rows: Vec<&str> = md.lines().filter(|l| l.starts_with("| cheetah-run")).collect();
        assert!(rows.iter().all(|l| !l.contains("ahead") && !l.contains("no difference shown")), "{md}");
        // No bracketed pair of numbers anywhere: no interval is printed.
        let numbers = |x: &str| x.split(", ").all(|v| v.parse::<f64>().is_ok());
        assert!(!md.split('[').skip(1).filter_map(|s| s.split(']').next()).any(numbers), "{md}");
    }
}
