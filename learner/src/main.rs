//! `reed-learner`: the learning role — `serve` runs a run's learner over zenoh (SAC/PEBBLE or
//! PPO/PrefPPO, REED) — plus per-run `credentials`, `presets`, `resolve` and the export of a
//! finished run's labelled pairs. (Reports and plots are `reed-report`'s, in tools/; the router
//! of multi-host runs is `reed-router`'s, in net/: neither links libtorch.)

use reed_net::session::Zenoh as _;
use std::path::PathBuf;

use anyhow::{Context, Result};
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
    /// The learner process of a distributed run: listens for actors and a teacher over zenoh,
    /// trains, and writes runs/<name>/ (metrics, labels, the actor's weights).
    Serve(ServeArgs),
    /// Write fresh zenoh credentials for run RUN into DIR (mode 0700): learner.json5,
    /// teacher.json5 and actor-<ID>.json5 for each actor id, for `--zenoh-config`, and the
    /// users the learner accepts (docs/trust.md). Each actor may publish only as its own id.
    /// Prints the paths, one a line: the learner's, the teacher's, then the actors' in order.
    Credentials {
        #[arg(long)]
        run: String,
        #[arg(long)]
        dir: std::path::PathBuf,
        /// The run's actor ids, comma-separated: an actor started with `--id X` logs in
        /// with actor-X.json5.
        #[arg(long, value_delimiter = ',', default_value = "a0")]
        actors: Vec<String>,
    },
    /// Every labelled pair of a run — both segments' observations, actions, qpos and true
    /// rewards, the label, the teacher, the time — as one safetensors file (learner/src/pebble/prefs.rs).
    ExportPrefs {
        /// The run directory, e.g. runs/NAME.
        run: std::path::PathBuf,
        #[arg(long)]
        out: std::path::PathBuf,
    },
    /// List every preset name, one per line.
    Presets,
    /// Print one preset as a TOML config (to copy and edit).
    Preset { name: Preset },
    /// Print a run's config with its `[sac]` or `[ppo]` section filled with the numbers the
    /// run will use (the task's defaults from the paper's tables where the config is silent).
    Resolve {
        #[command(flatten)]
        run: reed_common::presets::RunSelection,
    },
}

#[derive(clap::Args)]
struct ServeArgs {
    #[command(flatten)]
    run: reed_common::presets::RunSelection,
    #[arg(long, default_value = "runs")]
    runs_dir: PathBuf,
    /// Let actors run free (no update-to-data pacing), for throughput measurements.
    #[arg(long)]
    no_pace: bool,
    /// Resend an unanswered query after this many seconds.
    #[arg(long, default_value_t = 30.0, value_parser = reed_common::config::parse_seconds)]
    query_timeout_s: f64,
    /// Checkpoint every this many steps (absent: every `eval_frequency`), and after every
    /// answered query.
    #[arg(long)]
    checkpoint_every: Option<u64>,
    /// Continue the run from runs/<name>/checkpoint/ (same config).
    #[arg(long)]
    resume: bool,
    /// With --resume: take a checkpoint that has no MANIFEST (nothing in it verified).
    #[arg(long, requires = "resume")]
    accept_unverified: bool,
    /// Start over in runs/<name>/ though a run is there (its checkpoints, metrics and
    /// labels go); without it a fresh run into an existing run's directory is refused.
    #[arg(long, conflicts_with = "resume")]
    force: bool,
    /// PPO: a round goes on without an actor that has sent nothing for this many seconds.
    #[arg(long, default_value_t = 30.0, value_parser = reed_common::config::parse_seconds)]
    round_timeout_s: f64,
    /// SAC: take no step while a query is out, so a person's slow labels land at the step
    /// that asked for them (run_local.sh --human sets it; `--no-wait` there does not).
    #[arg(long)]
    wait_for_labels: bool,
    /// Print a progress line (step, steps/s, actors, eval, labels, ETA) this often.
    #[arg(long, default_value_t = 10.0, value_parser = reed_common::config::parse_seconds)]
    progress_every_s: f64,
    /// Run without credentials: anyone who reaches the learner can join as an actor,
    /// label and evaluate (docs/trust.md). Without it, a learner with no
    /// `--zenoh-config` login refuses to start.
    #[arg(long)]
    insecure_open: bool,
    #[command(flatten)]
    transport: reed_net::session::TransportArgs,
}

fn main() -> std::process::ExitCode {
    reed_common::cli::exit(try_main())
}

fn try_main() -> Result<()> {
    match Cli::parse().command {
        Command::Serve(args) => serve(args),
        Command::ExportPrefs { run, out } => {
            let n = reed_learner::pebble::prefs::export(&run, &out)?;
            eprintln!("{n} labelled pairs of {} in {}", run.display(), out.display());
            Ok(())
        }
        Command::Credentials { run, dir, actors } => {
            let keys = reed_common::keys::RunKeys::new(&run)?;
            let c = reed_net::trust::write_run_credentials(&dir, &keys, &actors)?;
            for p in [&c.learner, &c.teacher].into_iter().chain(c.actors.iter().map(|(_, p)| p)) {
                println!("{}", p.display());
            }
            Ok(())
        }
        Command::Presets => {
            use std::io::Write;
            let mut out = std::io::stdout().lock();
            for p in Preset::all() {
                match writeln!(out, "{p}") {
                    Ok(()) => {}
                    // `reed-learner presets | head`: the reader has what it wanted.
                    Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => return Ok(()),
                    Err(e) => return Err(e.into()),
                }
            }
            Ok(())
        }
        Command::Preset { name } => {
            print!("{}", name.config().to_toml());
            Ok(())
        }
        Command::Resolve { run } => {
            reed_common::end_quietly_when_stdout_closes();
            let cfg = run.resolve()?;
            let task = cfg.task;
            let sizes = reed_envs::TaskInfo::of(task)?.sizes;
            let full = reed_learner::resolve::resolved(&cfg, task, sizes.obs_dim, sizes.act_dim);
            print!("{}", full.to_documented_toml());
            Ok(())
        }
    }
}

/// `reed-learner serve`: the learner role over zenoh until the run's last step, then its
/// summary (and exit status 3 for a preference run that learned from no preferences).
fn serve(args: ServeArgs) -> Result<()> {
    let ServeArgs {
        run,
        runs_dir,
        no_pace,
        query_timeout_s,
        checkpoint_every,
        resume,
        accept_unverified,
        force,
        round_timeout_s,
        progress_every_s,
        wait_for_labels,
        insecure_open,
        transport,
    } = args;
    reed_common::init_logging();
    let cfg = run.resolve()?;
    // The learner reads the task's sizes (a static table, or the task file); it never steps
    // an env.
    let task = reed_envs::TaskInfo::of(cfg.task)?;
    if !task.renderable && cfg.pebble.is_some() {
        tracing::warn!(task = %cfg.task, "this task has no model to draw: the labelling page cannot show it, only a scripted teacher can label it");
    }
    if let Some(env) = &task.external {
        tracing::info!(task = %cfg.task, env = %env, "an external task: its actors are another program's (docs/actor-protocol.md)");
    }
    let keys = reed_common::keys::RunKeys::new(&cfg.name)?;
    let transport = transport.apply(&cfg.transport)?;
    let open = !transport.secured()?;
    if open && !insecure_open {
        anyhow::bail!(
            "no credentials: anyone who reaches this learner could join as an actor, label and evaluate. \
             Give `--zenoh-config learner.json5` (from `reed-learner credentials --run {} --actors a0,... \
             --dir DIR`, which holds its users and access control; deploy/run_local.sh makes them; or a \
             client config with a login, to a router), or `--insecure-open` to run open anyway",
            cfg.name
        );
    }
    if open {
        tracing::warn!("running open (--insecure-open): no credentials, no access control");
    }
    let session = transport.open()?;
    let out = runs_dir.join(&cfg.name);
    if force {
        reed_learner::run_dir::clear_previous_run(&out).context("--force")?;
    }
    let opts = reed_learner::service::ServeOptions {
        pace: !no_pace,
        query_timeout: std::time::Duration::from_secs_f64(query_timeout_s),
        checkpoint_every: checkpoint_every.unwrap_or(cfg.eval_frequency).max(1),
        resume,
        round_timeout: std::time::Duration::from_secs_f64(round_timeout_s),
        wait_for_labels,
        progress_every: std::time::Duration::from_secs_f64(progress_every_s),
        open,
        unverified: if accept_unverified {
            reed_learner::core::checkpoint::Unverified::Accept
        } else {
            reed_learner::core::checkpoint::Unverified::Refuse
        },
        ..Default::default()
    };
    let s = reed_learner::service::LearnerService::new(&session, keys, opts, &task).run(&cfg, &out)?;
    print_summary(&cfg, &s, wait_for_labels, &out);
    let _ = zenoh::Wait::wait(session.close());
    end_on_preferences(&cfg, &s);
    Ok(())
}

/// The run's evaluations as a table and its one-line summary, on stdout.
fn print_summary(
    cfg: &reed_common::config::RunConfig,
    s: &reed_learner::service::ServeSummary,
    wait_for_labels: bool,
    out: &std::path::Path,
) {
    println!("| step | eval return |\n|---:|---:|");
    for (step, r) in &s.evals {
        println!("| {step} | {r:.1} |");
    }
    println!(
        "{}: {} steps in {:.0}s, {} labels{}, {} batches ({:.1} MB) in, transport {:.1}% of the loop, {} bad messages dropped{}; metrics in {}",
        cfg.name,
        s.steps,
        s.wall_s,
        s.labels,
        if wait_for_labels {
            format!(" ({:.0}s of it waiting for them)", s.waited_for_labels_s)
        } else {
            String::new()
        },
        s.batches,
        s.bytes_in as f64 / 1e6,
        100.0 * s.transport_s / s.wall_s.max(1e-9),
        s.dropped.values().sum::<u64>(),
        // By key and kind, where there were any (an empty map printed a stray `{}`).
        if s.dropped.is_empty() { String::new() } else { format!(" {:?}", s.dropped) },
        out.join(reed_common::runlog::files::METRICS).display()
    );
}

/// A preference run that learned from no preferences is not a result: it says so and exits
/// with status 3; one that used fewer labels than its budget says so.
fn end_on_preferences(cfg: &reed_common::config::RunConfig, s: &reed_learner::service::ServeSummary) {
    use reed_common::runlog::Preferences;
    let refused = s.dropped.iter().filter(|(k, _)| k.contains("teacher")).map(|(_, n)| n).sum::<u64>();
    let teacher_said = format!(
        "{} queries sent, {} answers not used (late, a second teacher's, or wrong-sized), {refused} teacher messages undecodable",
        s.queries_sent, s.answers_ignored
    );
    match s.preferences {
        // A preference run that learned from no preferences is not a result.
        Preferences::None => {
            eprintln!(
                "reed-learner: FAILED: {} learned its reward from no preferences: 0 of {} labels used ({teacher_said}); \
                 the learner's log says why each answer was refused (`bad answer dropped`), docs/teachers.md what to check",
                cfg.name, s.label_budget
            );
            std::process::exit(3);
        }
        Preferences::Short => eprintln!(
            "reed-learner: WARNING: {} used {} of its {} labels ({teacher_said})",
            cfg.name, s.labels, s.label_budget
        ),
        Preferences::Complete | Preferences::NotAsked => {}
    }
}
