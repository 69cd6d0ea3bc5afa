//! `reed-learner`: the learning role. `train` runs the single-process loop from a config.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use reed_common::config::RunConfig;
use reed_common::presets::Preset;

#[derive(Parser)]
#[command(name = "reed-learner", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Train in one process (envs + SAC, no transport); writes runs/<name>/.
    Train {
        /// A run config (TOML); see deploy/configs/.
        #[arg(long, required_unless_present = "preset", conflicts_with = "preset")]
        config: Option<PathBuf>,
        /// A named preset instead of a config, e.g. quick/cheetah-run/reed-contrastive/100/oracle
        /// (`reed-learner presets` lists them).
        #[arg(long)]
        preset: Option<Preset>,
        /// Overrides the config's `name`.
        #[arg(long)]
        name: Option<String>,
        /// Overrides the config's `seed`.
        #[arg(long)]
        seed: Option<u32>,
        /// Where run directories go.
        #[arg(long, default_value = "runs")]
        runs_dir: PathBuf,
    },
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
        Command::Train { config, preset, name, seed, runs_dir } => {
            let mut cfg = match (config, preset) {
                (Some(path), _) => RunConfig::from_file(&path)?,
                (None, Some(p)) => p.config(),
                (None, None) => unreachable!("clap requires one of --config, --preset"),
            };
            if let Some(n) = name {
                cfg.name = n;
            }
            if let Some(s) = seed {
                cfg.seed = s;
            }
            // Re-validate after overrides (a bad --name is refused like a bad config).
            let cfg = RunConfig::from_toml(&cfg.to_toml())?;
            let out = runs_dir.join(&cfg.name);
            eprintln!(
                "[{}] {} {}, seed {}, {} steps -> {}",
                cfg.name,
                cfg.task,
                reed_common::presets::Method::of(&cfg),
                cfg.seed,
                cfg.num_train_steps,
                out.display()
            );
            let summary = reed_learner::train::train(&cfg, &out, true).context("training")?;
            println!("| step | eval return |\n|---:|---:|");
            for (step, r) in &summary.evals {
                println!("| {step} | {r:.1} |");
            }
            let curve = reed_learner::curves::read_run(&out)?;
            reed_learner::curves::plot_svg(&[curve], &format!("{} ({})", cfg.name, cfg.task), &out.join("curve.svg"))?;
            println!(
                "{}: {} steps in {:.0}s; metrics in {}, plot in {}",
                cfg.name,
                summary.steps,
                summary.wall_s,
                out.join("metrics.jsonl").display(),
                out.join("curve.svg").display()
            );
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
