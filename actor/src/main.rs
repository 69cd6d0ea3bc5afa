//! `reed-actor`: the acting role. `run` joins a run over zenoh and steps its envs with the
//! learner's newest policy; `eval` watches a trained policy; `rollout` and `random` step a
//! task alone (parity checks, a host's smoke test). Links MuJoCo, not libtorch.

#![forbid(unsafe_code)]

use reed_net::session::Zenoh as _;
use std::io::{BufWriter, Write};
use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};
use reed_envs::{NumpyRandomState, PhysicsState, TaskName};

mod eval;
mod export;
mod ledger;
mod raster;
mod service;

#[derive(Parser)]
#[command(name = "reed-actor", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Reset a task (from a seed or a physics state), step it, print JSON lines:
    /// `{"obs":[...]}` after the reset, then `{"obs":[...],"reward":r}` per step (past an
    /// episode's end, a line without a reward starts the next episode).
    Rollout(RolloutArgs),
    /// Run whole episodes with uniform random actions; print each episode's return and the
    /// throughput (a random-policy baseline and a smoke test of a task).
    Random {
        #[arg(long)]
        task: TaskName,
        #[arg(long, default_value_t = 0)]
        seed: u32,
        #[arg(long, default_value_t = 2)]
        episodes: usize,
    },
    /// Watch and evaluate a trained policy: deterministic episodes of RUN_DIR's
    /// actor.safetensors, their true returns printed, with --html a player of them and with
    /// --gif an animated GIF.
    Eval {
        /// A run directory (with config.toml and actor.safetensors), e.g. runs/NAME.
        #[arg(long)]
        policy: PathBuf,
        #[arg(long, default_value_t = 5)]
        episodes: u32,
        /// The env's seed (episode i is the i-th reset from it).
        #[arg(long, default_value_t = 0)]
        seed: u32,
        /// Write a self-contained HTML player of the episodes here.
        #[arg(long)]
        html: Option<PathBuf>,
        /// Write an animated GIF of the episodes here (drawn as the player draws them).
        #[arg(long)]
        gif: Option<PathBuf>,
        /// Which episodes the GIF shows, one after another (1-based, comma-separated).
        #[arg(long, value_delimiter = ',', default_value = "1", requires = "gif")]
        gif_episodes: Vec<u32>,
        /// The GIF's size in pixels.
        #[arg(long, default_value = "320x240", value_name = "WIDTHxHEIGHT", requires = "gif")]
        gif_size: raster::Size,
        /// A frame every this many control steps [default: the fewest for at most 25 frames/s,
        /// 2 for the DMC tasks' 40 steps/s].
        #[arg(long, requires = "gif")]
        gif_stride: Option<usize>,
        /// Only the first this many seconds of each episode [default: all of it].
        #[arg(long, requires = "gif")]
        gif_seconds: Option<f64>,
    },
    /// Export a trained policy for runtimes outside reed: an ONNX model taking observations
    /// `obs` [N, obs_dim] (float32) to the deterministic action `action` [N, act_dim].
    Export {
        /// A run directory (with actor.safetensors), e.g. runs/NAME, or an actor file.
        #[arg(long)]
        policy: PathBuf,
        /// Where to write the ONNX model.
        #[arg(long)]
        onnx: PathBuf,
    },
    /// Join a run over zenoh: step envs with the learner's newest policy, publish transitions,
    /// answer evaluation requests, until the learner finishes the run.
    Run {
        /// The run to join (keys under reed/<run>/).
        #[arg(long)]
        run: String,
        /// The run's task; without it the actor asks the run's learner (and waits for one).
        #[arg(long)]
        task: Option<TaskName>,
        /// This actor's id (unique in the run).
        #[arg(long, default_value = "a0")]
        id: String,
        /// Environments stepped in lockstep (one batched policy forward per step).
        #[arg(long, default_value_t = 1)]
        envs: usize,
        /// Env i is seeded seed + i; give each actor its own range.
        #[arg(long, default_value_t = 0)]
        seed: u32,
        /// Steps per published batch, per env.
        #[arg(long, default_value_t = 50)]
        batch: usize,
        /// Fault injection for tests: abort the process (no goodbye, like a crash) after this
        /// many steps.
        #[arg(long, hide = true)]
        crash_after: Option<u64>,
        /// Fault injection for tests: after this many steps, give env 0 a state MuJoCo warns
        /// about on its next step (an unstable episode, which the actor must survive).
        #[arg(long, hide = true)]
        destabilise_at: Option<u64>,
        #[command(flatten)]
        transport: reed_net::session::TransportArgs,
    },
}

#[derive(clap::Args)]
#[command(group = clap::ArgGroup::new("start").required(true).args(["seed", "init"]))]
struct RolloutArgs {
    /// A task: walker-walk, cheetah-run, quadruped-walk, button-press or sweep-into.
    #[arg(long)]
    task: TaskName,
    /// Random reset with this seed (the same initial state as dm_control's `random=SEED`).
    #[arg(long)]
    seed: Option<u32>,
    /// JSON file `{"qpos":[...],"qvel":[...],"act":[...]}`: start from this physics state.
    #[arg(long)]
    init: Option<PathBuf>,
    /// JSON file with an array of action arrays; random uniform actions when absent.
    #[arg(long)]
    actions: Option<PathBuf>,
    /// Control steps (default: all given actions, or one episode).
    #[arg(long)]
    steps: Option<usize>,
}

/// A fresh session after the router was lost: tried every 2 s for up to 10 minutes.
fn reopen(transport: &reed_common::transport::TransportConfig) -> Result<reed_net::session::Session> {
    let start = std::time::Instant::now();
    let mut last_said = None::<std::time::Instant>;
    loop {
        match transport.open() {
            Ok(s) => {
                tracing::info!(after_s = start.elapsed().as_secs(), "a fresh session to the router");
                return Ok(s);
            }
            Err(e) if start.elapsed() < std::time::Duration::from_secs(600) => {
                if last_said.is_none_or(|t| t.elapsed() > std::time::Duration::from_secs(30)) {
                    tracing::warn!("the router cannot be reached yet ({e}): trying every 2 s");
                    last_said = Some(std::time::Instant::now());
                }
                std::thread::sleep(std::time::Duration::from_secs(2));
            }
            Err(e) => bail!("the router could not be reached for 10 minutes: {e}"),
        }
    }
}

fn read_json<T: serde::de::DeserializeOwned>(path: &PathBuf, what: &str) -> Result<T> {
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {what} file {}", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("parsing {what} file {}", path.display()))
}

fn rollout(args: RolloutArgs) -> Result<()> {
    let mut env = reed_envs::make(args.task, args.seed.unwrap_or(0))?;
    let spec = env.spec().clone();
    let actions: Option<Vec<Vec<f64>>> = args.actions.as_ref().map(|p| read_json(p, "actions")).transpose()?;
    if let Some((i, a)) = actions.iter().flatten().enumerate().find(|(_, a)| a.len() != spec.action_dim()) {
        bail!("action {i} has {} values, {} takes {}", a.len(), spec.task, spec.action_dim());
    }
    let steps = args.steps.unwrap_or(actions.as_ref().map_or(spec.episode_len, Vec::len));
    if let Some(a) = &actions
        && a.len() < steps
    {
        bail!("--steps {steps} but the actions file has only {} actions", a.len());
    }

    let mut out = BufWriter::new(std::io::stdout().lock());
    let obs = match &args.init {
        Some(path) => {
            let state: PhysicsState = read_json(path, "init")?;
            env.set_physics_state(&state)?
        }
        None => env.reset(args.seed)?,
    };
    serde_json::to_writer(&mut out, &serde_json::json!({ "obs": obs }))?;
    writeln!(out)?;

    // Random actions come from their own stream, so a seed's reset matches dm_control's.
    let mut rng = NumpyRandomState::new(args.seed.unwrap_or(0).wrapping_add(1));
    let mut action = vec![0.0; spec.action_dim()];
    for t in 0..steps {
        match &actions {
            Some(a) => action.copy_from_slice(&a[t]),
            None => {
                for (i, x) in action.iter_mut().enumerate() {
                    *x = rng.uniform(spec.action_low[i], spec.action_high[i]);
                }
            }
        }
        if env.steps() >= spec.episode_len {
            // Episode truncated: a line without a reward marks the next episode's start.
            let obs = env.reset(None)?;
            serde_json::to_writer(&mut out, &serde_json::json!({ "obs": obs }))?;
            writeln!(out)?;
        }
        let step = env.step(&action).with_context(|| format!("step {t}"))?;
        serde_json::to_writer(&mut out, &serde_json::json!({ "obs": env.obs(), "reward": step.reward }))?;
        writeln!(out)?;
    }
    out.flush()?;
    Ok(())
}

fn random(task: TaskName, seed: u32, episodes: usize) -> Result<()> {
    let mut env = reed_envs::make(task, seed)?;
    let spec = env.spec().clone();
    let mut rng = NumpyRandomState::new(seed.wrapping_add(1));
    let mut action = vec![0.0; spec.action_dim()];
    let start = std::time::Instant::now();
    let mut total_steps = 0usize;
    for ep in 0..episodes {
        env.reset(None)?;
        let (mut ret, t0) = (0.0, std::time::Instant::now());
        loop {
            for (i, x) in action.iter_mut().enumerate() {
                *x = rng.uniform(spec.action_low[i], spec.action_high[i]);
            }
            let step = env.step(&action)?;
            ret += step.reward;
            if step.truncated {
                break;
            }
        }
        total_steps += env.steps();
        let rate = env.steps() as f64 / t0.elapsed().as_secs_f64();
        println!(
            "{task} episode {}/{episodes}: return {ret:7.2} over {} steps, {rate:.0} steps/s",
            ep + 1,
            env.steps()
        );
    }
    let rate = total_steps as f64 / start.elapsed().as_secs_f64();
    println!(
        "{task}: {total_steps} steps in {:.2}s, {rate:.0} steps/s (resets included)",
        start.elapsed().as_secs_f64()
    );
    Ok(())
}

fn main() -> std::process::ExitCode {
    reed_common::cli::exit(try_main())
}

fn try_main() -> Result<()> {
    reed_common::init_logging();
    match Cli::parse().command {
        Command::Rollout(args) => rollout(args),
        Command::Random { task, seed, episodes } => random(task, seed, episodes),
        Command::Eval { policy, episodes, seed, html, gif, gif_episodes, gif_size, gif_stride, gif_seconds } => {
            anyhow::ensure!((1..=service::MAX_EVAL_EPISODES).contains(&episodes), "--episodes must be in 1..=1000");
            let gif = gif.map(|path| eval::GifRequest {
                path,
                episodes: gif_episodes,
                options: raster::GifOptions { size: gif_size, stride: gif_stride, seconds: gif_seconds },
            });
            eval::eval(&policy, episodes, seed, html.as_deref(), gif.as_ref())
        }
        Command::Export { policy, onnx } => {
            println!("{}", export::export(&policy, &onnx)?);
            Ok(())
        }
        Command::Run { run, task, id, envs, seed, batch, crash_after, destabilise_at, transport } => {
            anyhow::ensure!(envs > 0 && batch > 0, "--envs and --batch must be positive");
            let most = reed_net::wire::MAX_ENVS as usize;
            anyhow::ensure!(envs <= most, "--envs {envs}: at most {most} (each env is a replay stream on the learner)");
            let keys = reed_common::keys::RunKeys::new(&run)?;
            let transport = transport.apply(&Default::default())?;
            // A run's credentials are per actor id: another id's puts would be dropped by the
            // learner's access control, silently, and this actor would wait for ever.
            // (A shared `actor` user, as deploy/multihost/'s router has, names no id.)
            if let Some(user) = transport.user()?
                && user.starts_with("actor-")
                && user != reed_net::trust::actor_user(&id)
            {
                anyhow::bail!(
                    "--zenoh-config logs in as `{user}`, not as `{}`: start this actor with the config of its id \
                     (actor-{id}.json5 from `reed-learner credentials --actors ...`)",
                    reed_net::trust::actor_user(&id)
                );
            }
            let mut session = transport.open()?;
            let task = match task {
                Some(t) => t,
                None => service::ask_task(&session, &keys, std::time::Duration::from_secs(600))?,
            };
            let cfg = service::ActorConfig { id, task, envs, seed, batch, crash_after, destabilise_at };
            let s = loop {
                match service::run(&session, &keys, &cfg) {
                    Err(service::ActorError::RouterLost) => session = reopen(&transport)?,
                    other => break other?,
                }
            };
            eprintln!(
                "actor {}: {} steps in {} batches, {} evaluations, last policy v{}, {} bad messages dropped, {} envs reset after a failure, {} policies refused",
                cfg.id, s.steps, s.batches, s.evals, s.policy_version, s.dropped, s.env_resets, s.policies_refused
            );
            Ok(())
        }
    }
}
