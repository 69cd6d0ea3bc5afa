//! Learning curves from runs' `metrics.jsonl` (or, in an archived run, `metrics.jsonl.gz`,
//! read transparently): a markdown table and an SVG plot.

use std::io::Read;
use std::path::{Path, PathBuf};

use reed_common::runlog::{MetricsLine, RunLogError, files, parse_metrics};

/// What an archived run's metrics are called (`bench/archive/runs/*/*/`): gzip of
/// [`files::METRICS`].
pub const METRICS_GZ: &str = "metrics.jsonl.gz";

/// A run's metrics as text, and the file they came from: `metrics.jsonl` where it exists (a
/// live or finished run), else `metrics.jsonl.gz` decompressed (an archived one). Neither is
/// an error naming the plain file and saying the gzipped one is missing too.
pub fn metrics_text(dir: &Path) -> Result<(PathBuf, String), RunLogError> {
    let plain = dir.join(files::METRICS);
    let gz = dir.join(METRICS_GZ);
    if !plain.exists() && gz.exists() {
        let read = |gz: &Path| -> std::io::Result<String> {
            let mut text = String::new();
            flate2::read::MultiGzDecoder::new(std::fs::File::open(gz)?).read_to_string(&mut text)?;
            Ok(text)
        };
        return read(&gz).map(|text| (gz.clone(), text)).map_err(|source| RunLogError::Read { path: gz, source });
    }
    match std::fs::read_to_string(&plain) {
        Ok(text) => Ok((plain, text)),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Err(RunLogError::Read {
            path: plain,
            source: std::io::Error::new(e.kind(), format!("{e} (and no {METRICS_GZ} beside it)")),
        }),
        Err(source) => Err(RunLogError::Read { path: plain, source }),
    }
}

#[derive(Debug, thiserror::Error)]
pub enum CurveError {
    #[error(transparent)]
    Log(#[from] RunLogError),
    #[error("{0}: no evaluation in it")]
    Empty(PathBuf),
    #[error("drawing {path}: {source}")]
    Draw { path: PathBuf, source: crate::plot::PlotError },
}

/// One run's evaluation curve.
#[derive(Debug, Clone, PartialEq)]
pub struct Curve {
    pub label: String,
    /// `(step, eval_return)` in step order.
    pub points: Vec<(u64, f64)>,
    /// Wall seconds at the last evaluation, summed over a resumed run's attempts.
    pub wall_s: f64,
}

/// A run's evaluation curve, from `metrics.jsonl` or an archived run's `metrics.jsonl.gz`.
pub fn read_run(dir: &Path) -> Result<Curve, CurveError> {
    let mut points = Vec::new();
    let (mut wall_s, mut wall_offset, mut last_wall) = (0.0, 0.0, 0.0);
    let (path, text) = metrics_text(dir)?;
    let lines = parse_metrics(&text).map_err(|(line, reason)| RunLogError::Parse {
        path: path.clone(),
        line,
        what: "metrics",
        reason,
    })?;
    for line in lines {
        if let MetricsLine::Eval { step, eval_return, wall_s: w, .. } = line {
            points.push((step, eval_return));
            // A resumed run's clock starts again at 0: add what the stopped attempt had run.
            if w < last_wall {
                wall_offset += last_wall;
            }
            last_wall = w;
            wall_s = wall_offset + w;
        }
    }
    if points.is_empty() {
        return Err(CurveError::Empty(path));
    }
    let label = dir.file_name().map_or_else(|| dir.display().to_string(), |n| n.to_string_lossy().into_owned());
    Ok(Curve { label, points, wall_s })
}

/// Markdown: one row per evaluation step, one column per run.
pub fn table(curves: &[Curve]) -> String {
    let mut steps: Vec<u64> = curves.iter().flat_map(|c| c.points.iter().map(|p| p.0)).collect();
    steps.sort_unstable();
    steps.dedup();
    let mut out = format!(
        "| step | {} |\n|---:|{}\n",
        curves.iter().map(|c| c.label.as_str()).collect::<Vec<_>>().join(" | "),
        "---:|".repeat(curves.len())
    );
    for s in steps {
        let cells: Vec<String> = curves
            .iter()
            .map(|c| c.points.iter().find(|p| p.0 == s).map_or("".into(), |p| format!("{:.1}", p.1)))
            .collect();
        out += &format!("| {s} | {} |\n", cells.join(" | "));
    }
    out
}

/// Evaluation return against environment steps, one line per run.
pub fn plot_svg(curves: &[Curve], title: &str, out: &Path) -> Result<(), CurveError> {
    let series = curves
        .iter()
        .enumerate()
        .map(|(i, c)| crate::plot::Series {
            label: c.label.clone(),
            color: crate::plot::pick(i),
            points: c.points.iter().map(|&(s, r)| (s, r, 0.0)).collect(),
            markers: true,
        })
        .collect();
    crate::plot::write(&[(String::new(), series)], title, out)
        .map_err(|source| CurveError::Draw { path: out.to_path_buf(), source })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_evals_and_draws_them() {
        let dir = std::env::temp_dir().join(format!("reed-curves-{}", std::process::id()));
        let run = dir.join("run-a");
        std::fs::create_dir_all(&run).unwrap();
        std::fs::write(
            run.join(reed_common::runlog::files::METRICS),
            "{\"kind\":\"eval\",\"step\":1000,\"eval_return\":5.0,\"wall_s\":1.0}\n\
             {\"kind\":\"profile\",\"wall_s\":1.0,\"phase_s\":{\"sac\":0.5}}\n\
             {\"kind\":\"eval\",\"step\":2000,\"eval_return\":50.5,\"wall_s\":2.5}\n",
        )
        .unwrap();
        let c = read_run(&run).unwrap();
        assert_eq!(c.points, [(1000, 5.0), (2000, 50.5)]);
        assert_eq!(c.wall_s, 2.5);
        // A resumed run's clock starts again: its attempts' times add up.
        let resumed = dir.join("run-b");
        std::fs::create_dir_all(&resumed).unwrap();
        std::fs::write(
            resumed.join(reed_common::runlog::files::METRICS),
            "{\"kind\":\"eval\",\"step\":1000,\"eval_return\":5.0,\"wall_s\":100.0}\n\
             {\"kind\":\"resume\",\"step\":1000,\"labels_from_log\":0}\n\
             {\"kind\":\"eval\",\"step\":2000,\"eval_return\":6.0,\"wall_s\":30.0}\n",
        )
        .unwrap();
        assert_eq!(read_run(&resumed).unwrap().wall_s, 130.0);
        let t = table(std::slice::from_ref(&c));
        assert!(t.contains("| 2000 | 50.5 |"), "{t}");
        let svg = dir.join("c.svg");
        plot_svg(&[c], "test", &svg).unwrap();
        let text = std::fs::read_to_string(&svg).unwrap();
        assert!(
            text.starts_with("<svg") && text.contains("run-a") && text.contains("<polyline"),
            "{}",
            &text[..200.min(text.len())]
        );
        std::fs::write(run.join(reed_common::runlog::files::METRICS), "not json\n").unwrap();
        assert!(matches!(read_run(&run), Err(CurveError::Log(RunLogError::Parse { line: 1, .. }))));
        std::fs::remove_dir_all(dir).ok();
    }

    #[test]
    fn an_archived_runs_gzipped_metrics_read_like_the_plain_file() {
        use std::io::Write;
        let dir = std::env::temp_dir().join(format!("reed-curves-gz-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let text = "{\"kind\":\"eval\",\"step\":1000,\"eval_return\":5.0,\"wall_s\":1.0}\n";
        let mut gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::default());
        gz.write_all(text.as_bytes()).unwrap();
        std::fs::write(dir.join(METRICS_GZ), gz.finish().unwrap()).unwrap();
        assert_eq!(read_run(&dir).unwrap().points, [(1000, 5.0)]);
        assert_eq!(metrics_text(&dir).unwrap(), (dir.join(METRICS_GZ), text.to_string()));
        // A plain metrics.jsonl beside it (a run going on) is the one read.
        std::fs::write(dir.join(files::METRICS), text.replace("5.0", "6.0")).unwrap();
        assert_eq!(read_run(&dir).unwrap().points, [(1000, 6.0)]);
        // A bad line in the gzipped file names that file.
        std::fs::remove_file(dir.join(files::METRICS)).unwrap();
        let mut gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::default());
        gz.write_all(b"not json\n").unwrap();
        std::fs::write(dir.join(METRICS_GZ), gz.finish().unwrap()).unwrap();
        let err = read_run(&dir).unwrap_err().to_string();
        assert!(err.contains("metrics.jsonl.gz:1"), "{err}");
        std::fs::remove_dir_all(dir).ok();
    }
}
