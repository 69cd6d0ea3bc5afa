//! `reed-local train`: one run in one process (envs + learner core + scripted teacher, no
//! transport); writes runs/<name>/ with metrics, labels, the actor's weights and a plot.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Parser;
use reed_common::config::RunConfig;
use reed_common::presets::{Method, Preset};

#[derive(Parser)]
#[command(name = "reed-local", version, about)]
enum Cli {
    /// Train in one process; writes runs/<name>/.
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
}

fn main() -> Result<()> {
    let Cli::Train { config, preset, name, seed, runs_dir } = Cli::parse();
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
        Method::of(&cfg),
        cfg.seed,
        cfg.num_train_steps,
        out.display()
    );
    let summary = reed_local::train(&cfg, &out, true).context("training")?;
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
