//! `reed-learner`: the learning role (the zenoh service arrives with the distributed runtime),
//! plus the presets and the reports over finished runs.

use std::path::PathBuf;

use anyhow::Result;
use clap::{Parser, Subcommand};
use reed_common::presets::Preset;

#[derive(Parser)]
#[command(name = "reed-learner", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// List every preset name, one per line.
    Presets,
    /// Print one preset as a TOML config (to copy and edit).
    Preset { name: Preset },
    /// Compare methods over seeds: normalised returns (vs SAC on the true reward) as a
    /// markdown table on stdout, mean ± std learning curves per task as an SVG.
    Report {
        /// A directory of run directories (e.g. runs/pebble_vs_reed).
        dir: PathBuf,
        #[arg(long)]
        out: PathBuf,
        #[arg(long, default_value = "PEBBLE vs REED")]
        title: String,
    },
    /// Learning curves of finished runs: a markdown table on stdout and an SVG plot.
    Plot {
        /// Run directories (each with a metrics.jsonl).
        #[arg(required = true)]
        runs: Vec<PathBuf>,
        #[arg(long)]
        out: PathBuf,
        #[arg(long, default_value = "SAC, true reward")]
        title: String,
    },
}

fn main() -> Result<()> {
    match Cli::parse().command {
        Command::Presets => {
            for p in Preset::all() {
                println!("{p}");
            }
            Ok(())
        }
        Command::Preset { name } => {
            print!("{}", name.config().to_toml());
            Ok(())
        }
        Command::Report { dir, out, title } => {
            let (runs, unfinished) = reed_learner::report::collect(&dir)?;
            if !unfinished.is_empty() {
                eprintln!("left out (unfinished): {}", unfinished.join(", "));
            }
            let table = reed_learner::report::summarise(&runs)?;
            print!("{}", reed_learner::report::markdown(&table));
            reed_learner::report::plot(&runs, &title, &out)?;
            eprintln!("plot: {}", out.display());
            Ok(())
        }
        Command::Plot { runs, out, title } => {
            let curves = runs.iter().map(|r| reed_learner::curves::read_run(r)).collect::<Result<Vec<_>, _>>()?;
            print!("{}", reed_learner::curves::table(&curves));
            reed_learner::curves::plot_svg(&curves, &title, &out)?;
            eprintln!("plot: {}", out.display());
            Ok(())
        }
    }
}
