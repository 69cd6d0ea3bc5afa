//! `reed-local train`: one run in one process (envs + learner core + scripted teacher, no
//! transport); writes runs/<name>/ with metrics, labels, the actor's weights and a plot.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Parser;
use reed_common::presets::Method;

#[derive(Parser)]
#[command(name = "reed-local", version, about)]
enum Cli {
    /// Train in one process; writes runs/<name>/.
    Train {
        #[command(flatten)]
        run: reed_common::presets::RunSelection,
        /// Where run directories go.
        #[arg(long, default_value = "runs")]
        runs_dir: PathBuf,
    },
}

fn main() -> Result<()> {
    let Cli::Train { run, runs_dir } = Cli::parse();
    let cfg = run.resolve()?;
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
