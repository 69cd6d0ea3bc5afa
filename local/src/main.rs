//! `reed-local train`: one run in one process (envs + learner core + scripted teacher, no
//! transport); writes runs/<name>/ with metrics, labels, the actor's weights, the reward
//! model and a plot. `reed-local reuse` trains a fresh policy on a finished run's reward.

#![forbid(unsafe_code)]

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Parser;
use reed_common::presets::Method;
use reed_learner::core::checkpoint::Unverified;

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
        /// Go on from the checkpoint a stopped run left in runs/<name>/checkpoint/.
        #[arg(long)]
        resume: bool,
        /// With --resume: take a checkpoint that has no MANIFEST (nothing in it verified).
        #[arg(long, requires = "resume")]
        accept_unverified: bool,
        /// Start over in runs/<name>/ though a run is there (its checkpoints, metrics and
        /// labels go); without it a fresh run into an existing run's directory is refused.
        #[arg(long, conflicts_with = "resume")]
        force: bool,
        /// Stop at this step (after its evaluation, if it has one), with a checkpoint that
        /// `--resume` goes on from; exit code 3. SIGTERM and Ctrl-C stop a
        /// SAC run the same way wherever it is (a second one ends it at once).
        #[arg(long, value_name = "STEP")]
        stop_at: Option<u64>,
    },
    /// Train a fresh SAC policy on a finished run's reward model (frozen, no feedback):
    /// does the learned reward teach a new policy as well as it taught its own?
    Reuse {
        /// The finished learned-reward run (its directory, with reward_model.pt).
        #[arg(long)]
        from: PathBuf,
        #[arg(long, default_value_t = 0)]
        seed: u32,
        /// The new run's name (default: <from's name>-reuse-s<seed>).
        #[arg(long)]
        name: Option<String>,
        #[arg(long, default_value = "runs")]
        runs_dir: PathBuf,
        /// Start over though a run of that name is there.
        #[arg(long)]
        force: bool,
    },
}

/// The exit code of a run that stopped resumably (`--stop-at`, SIGTERM): not finished, not
/// failed.
const STOPPED: u8 = 3;

fn main() -> std::process::ExitCode {
    match try_main() {
        Err(e) if e.chain().any(|c| matches!(c.downcast_ref(), Some(reed_local::LocalError::Stopped { .. }))) => {
            eprintln!("{}", reed_common::cli::message(e.as_ref()));
            std::process::ExitCode::from(STOPPED)
        }
        r => reed_common::cli::exit(r),
    }
}

fn try_main() -> Result<()> {
    let mut stop_at = None;
    let (cfg, runs_dir, resume, force, unverified) = match Cli::parse() {
        Cli::Train { run, runs_dir, resume, accept_unverified, force, stop_at: at } => {
            let unverified = if accept_unverified { Unverified::Accept } else { Unverified::Refuse };
            stop_at = at;
            (run.resolve()?, runs_dir, resume, force, unverified)
        }
        Cli::Reuse { from, seed, name, runs_dir, force } => {
            let src_path = from.join(reed_common::runlog::files::CONFIG);
            let src = reed_common::config::RunConfig::from_file(&src_path)
                .with_context(|| format!("{} is not a run directory", from.display()))?;
            let name = name.unwrap_or_else(|| format!("{}-reuse-s{seed}", src.name));
            (src.reusing_reward_of(&from, seed, name)?, runs_dir, false, force, Unverified::Refuse)
        }
    };
    let out = runs_dir.join(&cfg.name);
    if force {
        reed_learner::run_dir::clear_previous_run(&out).context("--force")?;
    }
    eprintln!(
        "[{}] {} {}, seed {}, {} steps -> {}",
        cfg.name,
        cfg.task,
        Method::of(&cfg),
        cfg.seed,
        cfg.num_train_steps,
        out.display()
    );
    // A SAC run checkpoints and stops on SIGTERM; a PPO run cannot resume, so the signal
    // ends it as it would any process.
    let signal = if cfg.algorithm == reed_common::config::Algorithm::Sac {
        reed_common::stop::StopSignal::install().context("installing the SIGTERM handler")?
    } else {
        reed_common::stop::StopSignal::never()
    };
    let stop = reed_local::Stop { at_step: stop_at, signal };
    let resuming = resume.then_some(unverified);
    let summary = reed_local::train_from(&cfg, &out, true, resuming, &stop).context(if resume {
        "resuming"
    } else {
        "training"
    })?;
    println!("| step | eval return |\n|---:|---:|");
    for (step, r) in &summary.evals {
        println!("| {step} | {r:.1} |");
    }
    if let Some(profile) = &summary.profile {
        println!("\nWhere the time went:\n\n{profile}");
    }
    println!(
        "{}: {} steps in {:.0}s; metrics in {} (plot them: reed-report plot {})",
        cfg.name,
        summary.steps,
        summary.wall_s,
        out.join(reed_common::runlog::files::METRICS).display(),
        out.display()
    );
    Ok(())
}
