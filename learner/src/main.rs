//! `reed-learner`: the learning role. `train` runs the single-process loop from a config.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use reed_common::config::RunConfig;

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
        #[arg(long)]
        config: PathBuf,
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
        Command::Train { config, name, seed, runs_dir } => {
            let mut cfg = RunConfig::from_file(&config)?;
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
                "[{}] {} SAC on the true reward, {} steps -> {}",
                cfg.name,
                cfg.task,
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
        Command::Plot { runs, out, title } => {
            let curves = runs.iter().map(|r| reed_learner::curves::read_run(r)).collect::<Result<Vec<_>, _>>()?;
            print!("{}", reed_learner::curves::table(&curves));
            reed_learner::curves::plot_svg(&curves, &title, &out)?;
            eprintln!("plot: {}", out.display());
            Ok(())
        }
    }
}
