//! Learning curves from runs' `metrics.jsonl`: a markdown table and an SVG plot.

use std::path::{Path, PathBuf};

use plotters::prelude::*;

#[derive(Debug, thiserror::Error)]
pub enum CurveError {
    #[error("{path}: {source}")]
    Read { path: PathBuf, source: std::io::Error },
    #[error("{path}:{line}: not a metrics line: {reason}")]
    Parse { path: PathBuf, line: usize, reason: String },
    #[error("{0}: no evaluation in metrics.jsonl")]
    Empty(PathBuf),
    #[error("drawing {path}: {reason}")]
    Draw { path: PathBuf, reason: String },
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

pub fn read_run(dir: &Path) -> Result<Curve, CurveError> {
    let path = dir.join("metrics.jsonl");
    let text = std::fs::read_to_string(&path).map_err(|source| CurveError::Read { path: path.clone(), source })?;
    let mut points = Vec::new();
    let (mut wall_s, mut wall_offset, mut last_wall) = (0.0, 0.0, 0.0);
    for (i, line) in text.lines().enumerate() {
        let v: serde_json::Value = serde_json::from_str(line).map_err(|e| CurveError::Parse {
            path: path.clone(),
            line: i + 1,
            reason: e.to_string(),
        })?;
        if v["kind"] == "eval" {
            let (Some(step), Some(r)) = (v["step"].as_u64(), v["eval_return"].as_f64()) else {
                return Err(CurveError::Parse {
                    path: path.clone(),
                    line: i + 1,
                    reason: "eval without step/eval_return".into(),
                });
            };
            points.push((step, r));
            // A resumed run's clock starts again at 0: add what the stopped attempt had run.
            if let Some(w) = v["wall_s"].as_f64() {
                if w < last_wall {
                    wall_offset += last_wall;
                }
                last_wall = w;
                wall_s = wall_offset + w;
            }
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

/// DejaVu Sans (from matplotlib's wheel, `deploy/setup.sh`): plots lay text out and draw it
/// with this font whatever fonts the machine has.
static FONT: &[u8] = include_bytes!(env!("REED_PLOT_FONT"));

/// Makes the font plotters' "sans-serif"; every plot calls it first.
pub(crate) fn use_plot_font() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        plotters::style::register_font("sans-serif", FontStyle::Normal, FONT)
            .unwrap_or_else(|_| panic!("the embedded plot font is not a TrueType font"));
    });
}

/// Evaluation return against environment steps, one line per run.
pub fn plot_svg(curves: &[Curve], title: &str, out: &Path) -> Result<(), CurveError> {
    use_plot_font();
    let draw_err = |e: String| CurveError::Draw { path: out.to_path_buf(), reason: e };
    let max_step = curves.iter().flat_map(|c| c.points.iter().map(|p| p.0)).max().unwrap_or(1).max(1);
    let max_r = curves.iter().flat_map(|c| c.points.iter().map(|p| p.1)).fold(1.0f64, f64::max) * 1.05;
    let root = SVGBackend::new(out, (900, 540)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| draw_err(e.to_string()))?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 24))
        .margin(16)
        .x_label_area_size(44)
        .y_label_area_size(64)
        .build_cartesian_2d(0u64..max_step, 0f64..max_r)
        .map_err(|e| draw_err(e.to_string()))?;
    chart
        .configure_mesh()
        .x_desc("environment steps")
        .y_desc("evaluation return (true reward)")
        .draw()
        .map_err(|e| draw_err(e.to_string()))?;
    for (i, c) in curves.iter().enumerate() {
        let color = Palette99::pick(i).to_rgba();
        chart
            .draw_series(LineSeries::new(c.points.iter().copied(), color.stroke_width(2)))
            .map_err(|e| draw_err(e.to_string()))?
            .label(c.label.clone())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], color.stroke_width(2)));
        chart
            .draw_series(c.points.iter().map(|&p| Circle::new(p, 3, color.filled())))
            .map_err(|e| draw_err(e.to_string()))?;
    }
    chart
        .configure_series_labels()
        .border_style(BLACK)
        .background_style(WHITE.mix(0.9))
        .position(SeriesLabelPosition::UpperLeft)
        .draw()
        .map_err(|e| draw_err(e.to_string()))?;
    root.present().map_err(|e| draw_err(e.to_string()))?;
    Ok(())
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
            run.join("metrics.jsonl"),
            "{\"kind\":\"eval\",\"step\":1000,\"eval_return\":5.0,\"wall_s\":1.0}\n\
             {\"kind\":\"train_episode\",\"step\":1000,\"episode_return\":3.0}\n\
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
            resumed.join("metrics.jsonl"),
            "{\"kind\":\"eval\",\"step\":1000,\"eval_return\":5.0,\"wall_s\":100.0}\n\
             {\"kind\":\"resume\",\"step\":1000}\n\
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
        std::fs::write(run.join("metrics.jsonl"), "not json\n").unwrap();
        assert!(matches!(read_run(&run), Err(CurveError::Parse { line: 1, .. })));
        std::fs::remove_dir_all(dir).ok();
    }
}
