//! A comparison of methods over seeds: normalised returns (mean ± std) in a markdown table
//! and mean ± std learning curves per task in one SVG.
//!
//! The normalised return follows the paper (its eq. 3, after B-Pref) and DESIGN.md §6: the
//! learned-reward policy's true return divided by that of SAC on the true reward, averaged
//! over training. We divide the averages, not average the per-evaluation ratios: early in a
//! run SAC's return is ≈ 0 (cheetah: 0.1 at 5k steps) and a per-step ratio there is
//! unbounded noise, while the ratio of the areas under the two curves weights every
//! evaluation by what is at stake. One number per seed (against the SAC seeds' mean curve);
//! mean ± sample std over seeds.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use plotters::prelude::*;
use reed_common::config::RunConfig;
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
    Empty(PathBuf),
    #[error("{task}: no finished {baseline} (true reward) run to normalise by")]
    NoBaseline { task: String, baseline: &'static str },
}

/// One finished run.
#[derive(Debug, Clone)]
pub struct RunResult {
    pub task: String,
    pub method: Method,
    pub seed: u32,
    pub curve: Curve,
}

/// Runs in the subdirectories of `dir` that finished (their last evaluation is at
/// `num_train_steps`); the unfinished ones are returned by name.
pub fn collect(dir: &Path) -> Result<(Vec<RunResult>, Vec<String>), ReportError> {
    let entries = std::fs::read_dir(dir).map_err(|source| ReportError::Read { path: dir.to_path_buf(), source })?;
    let mut paths: Vec<PathBuf> = entries.filter_map(|e| e.ok().map(|e| e.path())).filter(|p| p.is_dir()).collect();
    paths.sort();
    let (mut done, mut unfinished) = (Vec::new(), Vec::new());
    for run in paths {
        let config = run.join("config.toml");
        if !config.exists() {
            continue;
        }
        let cfg = RunConfig::from_file(&config).map_err(|source| ReportError::Config { path: config, source })?;
        let curve = match read_run(&run) {
            Ok(c) => c,
            Err(CurveError::Empty(_)) => {
                unfinished.push(cfg.name);
                continue;
            }
            Err(e) => return Err(e.into()),
        };
        if curve.points.last().map(|p| p.0) != Some(cfg.num_train_steps) {
            unfinished.push(cfg.name);
            continue;
        }
        done.push(RunResult { task: cfg.task.clone(), method: Method::of(&cfg), seed: cfg.seed, curve });
    }
    if done.is_empty() {
        return Err(ReportError::Empty(dir.to_path_buf()));
    }
    Ok((done, unfinished))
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

/// One seed's normalised return against the baseline's mean curve: the ratio of the two
/// curves' sums over the evaluations both have.
pub fn normalised_return(curve: &Curve, baseline: &[(u64, f64, f64)]) -> f64 {
    let (mut num, mut den) = (0.0, 0.0);
    for &(step, r) in &curve.points {
        if let Some(&(_, b, _)) = baseline.iter().find(|p| p.0 == step) {
            num += r;
            den += b;
        }
    }
    num / den
}

/// One (task, method) cell of the table.
#[derive(Debug, Clone)]
pub struct Cell {
    pub seeds: usize,
    pub normalised: (f64, f64),
    pub final_return: (f64, f64),
    pub wall_s: f64,
}

pub type Table = BTreeMap<String, BTreeMap<Method, Cell>>;

pub fn summarise(runs: &[RunResult]) -> Result<Table, ReportError> {
    let mut groups: BTreeMap<String, BTreeMap<Method, Vec<&RunResult>>> = BTreeMap::new();
    for r in runs {
        groups.entry(r.task.clone()).or_default().entry(r.method).or_default().push(r);
    }
    let mut table = Table::new();
    for (task, methods) in groups {
        let mut baselines = BTreeMap::new();
        for method in methods.keys() {
            let base = method.baseline();
            if let std::collections::btree_map::Entry::Vacant(e) = baselines.entry(base) {
                let Some(runs) = methods.get(&base) else {
                    return Err(ReportError::NoBaseline { task, baseline: base.name() });
                };
                e.insert(band(&runs.iter().map(|r| &r.curve).collect::<Vec<_>>()));
            }
        }
        let row = table.entry(task).or_default();
        for (method, rs) in &methods {
            // SAC-based methods against SAC, PPO-based ones against PPO (the paper's eq. 3).
            let baseline = &baselines[&method.baseline()];
            let norm: Vec<f64> = rs.iter().map(|r| normalised_return(&r.curve, baseline)).collect();
            let last: Vec<f64> = rs.iter().map(|r| r.curve.points.last().expect("finished").1).collect();
            let wall: Vec<f64> = rs.iter().map(|r| r.curve.wall_s).collect();
            row.insert(
                *method,
                Cell {
                    seeds: rs.len(),
                    normalised: mean_std(&norm),
                    final_return: mean_std(&last),
                    wall_s: mean_std(&wall).0,
                },
            );
        }
    }
    Ok(table)
}

pub fn markdown(table: &Table) -> String {
    let mut out = String::from(
        "| task | method | seeds | normalised return | final return | wall per run |\n|---|---|---:|---:|---:|---:|\n",
    );
    for (task, row) in table {
        for (method, c) in row {
            out += &format!(
                "| {task} | {method} | {} | {:.2} ± {:.2} | {:.1} ± {:.1} | {:.1} min |\n",
                c.seeds,
                c.normalised.0,
                c.normalised.1,
                c.final_return.0,
                c.final_return.1,
                c.wall_s / 60.0
            );
        }
    }
    out
}

fn method_color(m: Method) -> RGBColor {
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

/// One panel per task: each method's mean evaluation return with a ±1 std band.
pub fn plot(runs: &[RunResult], title: &str, out: &Path) -> Result<(), ReportError> {
    let draw_err = |e: String| CurveError::Draw { path: out.to_path_buf(), reason: e };
    let mut groups: BTreeMap<&str, BTreeMap<Method, Vec<&Curve>>> = BTreeMap::new();
    for r in runs {
        groups.entry(&r.task).or_default().entry(r.method).or_default().push(&r.curve);
    }
    let root = SVGBackend::new(out, (560 * groups.len() as u32, 500)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| draw_err(e.to_string()))?;
    let root = root.titled(title, ("sans-serif", 22)).map_err(|e| draw_err(e.to_string()))?;
    for (area, (task, methods)) in root.split_evenly((1, groups.len())).iter().zip(&groups) {
        let bands: Vec<(Method, Band)> = methods.iter().map(|(m, cs)| (*m, band(cs))).collect();
        let max_step = bands.iter().flat_map(|(_, b)| b.iter().map(|p| p.0)).max().unwrap_or(1).max(1);
        let max_r = bands.iter().flat_map(|(_, b)| b.iter().map(|p| p.1 + p.2)).fold(1.0f64, f64::max) * 1.05;
        let seeds = methods.values().map(Vec::len).min().unwrap_or(0);
        let mut chart = ChartBuilder::on(area)
            .caption(format!("{task} ({seeds}+ seeds, mean ± std)"), ("sans-serif", 18))
            .margin(14)
            .x_label_area_size(40)
            .y_label_area_size(56)
            .build_cartesian_2d(0u64..max_step, 0f64..max_r)
            .map_err(|e| draw_err(e.to_string()))?;
        chart
            .configure_mesh()
            .x_desc("environment steps")
            .y_desc("evaluation return (true reward)")
            .draw()
            .map_err(|e| draw_err(e.to_string()))?;
        for (method, b) in &bands {
            let color = method_color(*method);
            let mut outline: Vec<(u64, f64)> = b.iter().map(|p| (p.0, p.1 + p.2)).collect();
            outline.extend(b.iter().rev().map(|p| (p.0, (p.1 - p.2).max(0.0))));
            chart
                .draw_series(std::iter::once(Polygon::new(outline, color.mix(0.15))))
                .map_err(|e| draw_err(e.to_string()))?;
            chart
                .draw_series(LineSeries::new(b.iter().map(|p| (p.0, p.1)), color.stroke_width(2)))
                .map_err(|e| draw_err(e.to_string()))?
                .label(method.name())
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], color.stroke_width(2)));
        }
        chart
            .configure_series_labels()
            .border_style(BLACK)
            .background_style(WHITE.mix(0.9))
            .position(SeriesLabelPosition::UpperLeft)
            .draw()
            .map_err(|e| draw_err(e.to_string()))?;
    }
    root.present().map_err(|e| draw_err(e.to_string()))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(method: Method, seed: u32, returns: &[f64]) -> RunResult {
        let points = returns.iter().enumerate().map(|(i, &r)| ((i as u64 + 1) * 1000, r)).collect();
        RunResult { task: "cheetah-run".into(), method, seed, curve: Curve { label: "x".into(), points, wall_s: 60.0 } }
    }

    #[test]
    fn normalises_by_the_sac_mean_curve() {
        // SAC seeds average to [1, 3, 6]: sum 10. PEBBLE seeds sum to 5 and 15.
        let runs = [
            run(Method::Sac, 0, &[0.0, 2.0, 6.0]),
            run(Method::Sac, 1, &[2.0, 4.0, 6.0]),
            run(Method::Pebble, 0, &[1.0, 1.0, 3.0]),
            run(Method::Pebble, 1, &[3.0, 5.0, 7.0]),
        ];
        let t = summarise(&runs).unwrap();
        let sac = &t["cheetah-run"][&Method::Sac];
        assert!((sac.normalised.0 - 1.0).abs() < 1e-12, "{:?}", sac.normalised);
        let p = &t["cheetah-run"][&Method::Pebble];
        assert!((p.normalised.0 - 1.0).abs() < 1e-12);
        // Ratios 0.5 and 1.5: sample std sqrt(0.5).
        assert!((p.normalised.1 - 0.5f64.sqrt()).abs() < 1e-12);
        assert_eq!(p.final_return, (5.0, 8.0f64.sqrt()));
        let md = markdown(&t);
        assert!(md.contains("| cheetah-run | pebble | 2 | 1.00 ± 0.71 | 5.0 ± 2.8 | 1.0 min |"), "{md}");
        let svg = std::env::temp_dir().join(format!("reed-report-{}.svg", std::process::id()));
        plot(&runs, "test", &svg).unwrap();
        let text = std::fs::read_to_string(&svg).unwrap();
        assert!(text.contains("pebble") && text.contains("<polygon"), "{}", &text[..200.min(text.len())]);
        std::fs::remove_file(svg).ok();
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
        assert!((t["cheetah-run"][&Method::Pebble].normalised.0 - 0.5).abs() < 1e-12);
        assert!((t["cheetah-run"][&Method::PrefPpoContrastive].normalised.0 - 0.5).abs() < 1e-12);
        assert!((t["cheetah-run"][&Method::Ppo].normalised.0 - 1.0).abs() < 1e-12);
    }
}
