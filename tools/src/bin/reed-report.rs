//! `reed-report`: what finished runs show, read from their run directories
//! (`metrics.jsonl`, or an archived run's `metrics.jsonl.gz`, and `config.toml`; the schema
//! is `reed_common::runlog`'s).
//!
//!   reed-report report DIR... [--out PLOT.svg] [--title T] methods compared over seeds
//!   reed-report plot RUN... [--out PLOT.svg] [--title T]    learning curves, one line per run

#![forbid(unsafe_code)]

use std::path::PathBuf;

use anyhow::{Result, bail};
use clap::{Parser, Subcommand};
use reed_tools::{curves, report};

#[derive(Parser)]
#[command(name = "reed-report", version, about = "Reports and plots of finished reed runs")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Compare methods over seeds: normalised returns (the area ratio and eq. 3 literally, each
    /// divided by the mean curve of SAC, or PPO for PrefPPO, on the true reward) and the final
    /// return, with 95 % bootstrap intervals, in Table-1-shaped markdown tables on stdout;
    /// REED − PEBBLE, and each setting of a method against its default (ablations), on all
    /// three with interval, exact permutation p, minimum detectable effect and a verdict
    /// (ahead/behind only where the interval excludes 0 and p < 0.05; under 3 seeds, none);
    /// a Table-9-shaped table when the runs span several teachers, every cell's details (IQM,
    /// seed-matched ratio) and the diagnostics; with --out, mean ± std learning curves per
    /// task and feedback amount as SVG and PNG, and every evaluation as CSV. Runs whose configs
    /// differ (other than name and seed) are never pooled as seeds.
    Report {
        /// Run directories (each with a config.toml) and directories of them (e.g.
        /// runs/pebble_vs_reed), reported as one; a directory that is neither is an error.
        #[arg(required = true)]
        dirs: Vec<PathBuf>,
        /// The SVG plot (its extension made .svg); the PNG and the CSV of every evaluation go
        /// beside it. Without it, the tables alone (nothing is written).
        #[arg(long)]
        out: Option<PathBuf>,
        #[arg(long, default_value = "PEBBLE vs REED")]
        title: String,
    },
    /// Learning curves of runs (finished or not): a markdown table on stdout and an SVG plot.
    Plot {
        /// Run directories (each with a metrics.jsonl, or an archived metrics.jsonl.gz).
        #[arg(required = true)]
        runs: Vec<PathBuf>,
        /// The SVG to write; with one run, RUN/curve.svg when absent.
        #[arg(long)]
        out: Option<PathBuf>,
        /// The plot's title; with one run, its name when absent.
        #[arg(long)]
        title: Option<String>,
    },
}

fn main() -> std::process::ExitCode {
    reed_common::cli::exit(try_main())
}

fn try_main() -> Result<()> {
    reed_common::end_quietly_when_stdout_closes();
    match Cli::parse().command {
        Command::Report { dirs, out, title } => {
            let (c, md) = match &out {
                Some(out) => report::write(&dirs, out, &title)?,
                None => report::tables(&dirs)?,
            };
            if !c.unfinished.is_empty() {
                eprintln!("left out (unfinished): {}", c.unfinished.join(", "));
            }
            if !c.reused.is_empty() {
                eprintln!("left out (on a reused reward model): {}", c.reused.join(", "));
            }
            print!("{md}");
            match out.map(|out| out.with_extension("svg")) {
                Some(svg) => eprintln!(
                    "plots: {} and {}; every point: {}",
                    svg.display(),
                    svg.with_extension("png").display(),
                    svg.with_extension("csv").display()
                ),
                None => eprintln!("no --out: tables only (no plots, no CSV)"),
            }
            Ok(())
        }
        Command::Plot { runs, out, title } => {
            let curves = runs.iter().map(|r| curves::read_run(r)).collect::<Result<Vec<_>, _>>()?;
            let (out, title) = match (&runs[..], out, title) {
                (_, Some(out), Some(title)) => (out, title),
                ([run], out, title) => (
                    out.unwrap_or_else(|| run.join(reed_common::runlog::files::CURVE_SVG)),
                    title.unwrap_or_else(|| curves[0].label.clone()),
                ),
                (_, None, _) => bail!("--out: several runs make one plot; say where it goes"),
                (_, Some(out), None) => (out, "learning curves".to_string()),
            };
            print!("{}", curves::table(&curves));
            curves::plot_svg(&curves, &title, &out)?;
            eprintln!("plot: {}", out.display());
            Ok(())
        }
    }
}
