//! `reed-bench`: benchmarks that run reed and its Python anchor in the same invocation and
//! print ratios. Timings live here, never in tests.

#![forbid(unsafe_code)]

mod floor;
mod nn;
mod transport;

use std::process::Command;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};
use reed_envs::{
    Cheetah, DmcEnv, MetaWorldEnv, MetaWorldTask, NumpyRandomState, PhysicsEnv, Quadruped, TaskName, Walker,
};

#[derive(Parser)]
#[command(name = "reed-bench", about)]
struct Cli {
    #[command(subcommand)]
    command: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Control steps/s of each task in Rust and in dm_control, and raw mj_step/s as the limit.
    /// Transition batches actor→learner and policy broadcasts over loopback zenoh.
    Transport {
        #[arg(long, default_value_t = 7531)]
        port: u16,
        #[arg(long, default_value_t = 20000)]
        batches: u64,
        #[arg(long, default_value_t = 50)]
        steps_per_batch: usize,
    },
    /// Stand in for a run's learner: unlimited credit for every actor, count env steps/s.
    ActorSink {
        #[arg(long)]
        run: String,
        #[arg(long)]
        listen: String,
        #[arg(long, default_value_t = 5.0)]
        warmup_s: f64,
        #[arg(long, default_value_t = 20.0)]
        seconds: f64,
    },
    EnvThroughput {
        /// Control steps per measurement (resets excluded from the timing).
        #[arg(long, default_value_t = 10_000)]
        steps: usize,
        /// Measurements per task; the median is reported.
        #[arg(long, default_value_t = 3)]
        repeats: usize,
        /// Python with dm_control installed (`deploy/setup.sh --python-anchors`); empty to skip.
        #[arg(long, default_value = "third_party/venv/bin/python")]
        python: String,
        #[arg(
            long,
            value_delimiter = ',',
            default_value = "walker-walk,cheetah-run,quadruped-walk,button-press,sweep-into"
        )]
        tasks: Vec<TaskName>,
    },
    /// The learner's four network workloads in tch and in PyTorch, as ratios; and bf16-matmul.
    Nn {
        #[arg(long, default_value_t = 20)]
        iters: usize,
        #[arg(long, default_value_t = 2)]
        threads: i32,
        /// Python with torch==2.13.0 (deploy/setup.sh installs it); empty to skip PyTorch.
        #[arg(long, default_value = "third_party/torch/bin/python")]
        python: String,
    },
    /// One REED SPR step and one REED update of `round-steps` steps, tch vs PyTorch, at a
    /// task's Table 6 settings (default: cheetah — SGD 1e-3, batch 12, contrastive).
    ReedUpdate(ReedUpdateArgs),
    /// Milliseconds of one full SAC update (critic + actor + temperature + target).
    SacUpdate(SacUpdateArgs),
    /// Milliseconds of one epoch of reward-ensemble training (3 members, every member its own
    /// shuffle, one Adam step a minibatch), beside B-Pref's `train_reward` in PyTorch.
    RewardEpoch(RewardEpochArgs),
    /// Microseconds of the forward passes of every env step — the sampled action and the
    /// reward ensemble's r̂ of one row — beside B-Pref's `act` and `r_hat` in PyTorch
    PerStep(PerStepArgs),
    /// Milliseconds of one unsupervised-phase intrinsic reward (the k-NN state entropy of a
    /// batch against every stored state), beside B-Pref's `compute_state_entropy` in PyTorch
    StateEntropy(StateEntropyArgs),
    /// Each of the learner's CPU workloads (SAC update, SPR step, reward epoch) against its
    /// GEMM floor: the step's own products timed alone on this CPU in the same run.
    Floor {
        /// Measurements of every workload; min / median / max are printed.
        #[arg(long, default_value_t = 5)]
        repeats: usize,
        /// Only the workloads whose name contains this (e.g. "SAC update").
        #[arg(long, default_value = "")]
        only: String,
    },
}

#[derive(clap::Args)]
struct ReedUpdateArgs {
    #[arg(long, default_value_t = 17)]
    obs: i64,
    #[arg(long, default_value_t = 6)]
    act: i64,
    #[arg(long, default_value_t = 12)]
    batch: i64,
    /// SAF state and action embedding sizes (Table 8; cheetah's).
    #[arg(long, default_value_t = 17)]
    state_embed: i64,
    #[arg(long, default_value_t = 6)]
    action_embed: i64,
    /// paper (a linear bottleneck and head) or official (ml-reed's heads).
    #[arg(long, default_value = "official")]
    heads: String,
    /// Comparison units; default: 4 (Table 8, cheetah) with the paper's heads, 256 with
    /// the official.
    #[arg(long)]
    comparison: Option<i64>,
    /// simsiam or contrastive.
    #[arg(long, default_value = "contrastive")]
    objective: String,
    /// sgd or adam.
    #[arg(long, default_value = "sgd")]
    optimizer: String,
    #[arg(long, default_value_t = 1e-3)]
    lr: f64,
    #[arg(long, default_value_t = 300)]
    iters: usize,
    /// Steps in one REED update, for the per-round figure (the quick preset's fifth round:
    /// 20 epochs over 80 % of 25k transitions at batch 12).
    #[arg(long, default_value_t = 33_334)]
    round_steps: usize,
    #[arg(long, default_value_t = 1)]
    threads: i32,
    #[arg(long, default_value = "third_party/torch/bin/python")]
    python: String,
}

#[derive(clap::Args)]
struct SacUpdateArgs {
    #[arg(long, default_value_t = 24)]
    obs: i64,
    #[arg(long, default_value_t = 6)]
    act: i64,
    #[arg(long, default_value_t = 1024)]
    hidden: i64,
    #[arg(long, default_value_t = 512)]
    batch: i64,
    #[arg(long, default_value_t = 20)]
    iters: usize,
    #[arg(long, default_value_t = 2)]
    threads: i32,
    /// f32 or bf16-matmul.
    #[arg(long, default_value = "f32")]
    precision: String,
    /// reed's update with its twin critics on two threads, each product on one MKL thread
    /// (what a run with `device.threads` ≥ 2 trains with), rather than on MKL's `--threads`.
    #[arg(long)]
    apart: bool,
    /// Python with torch==2.13.0; empty to skip PyTorch.
    #[arg(long, default_value = "third_party/torch/bin/python")]
    python: String,
}

#[derive(clap::Args)]
struct RewardEpochArgs {
    #[arg(long, default_value_t = 17)]
    obs: i64,
    #[arg(long, default_value_t = 6)]
    act: i64,
    /// base (B-Pref's net on [s, a]) or saf (encoders first, as REED runs).
    #[arg(long, default_value = "base")]
    arch: String,
    #[arg(long, default_value_t = 17)]
    state_embed: i64,
    #[arg(long, default_value_t = 6)]
    action_embed: i64,
    /// Labelled pairs in the dataset.
    #[arg(long, default_value_t = 100)]
    pairs: usize,
    #[arg(long, default_value_t = 50)]
    segment: usize,
    /// Pairs per minibatch (M, the round's query count, unless `reward_train_batch` says).
    #[arg(long, default_value_t = 20)]
    batch: usize,
    #[arg(long, default_value_t = 10)]
    epochs: usize,
    #[arg(long, default_value_t = 1)]
    threads: i32,
    /// Python with torch==2.13.0; empty to skip PyTorch.
    #[arg(long, default_value = "third_party/torch/bin/python")]
    python: String,
}

#[derive(clap::Args)]
struct PerStepArgs {
    #[arg(long, default_value_t = 17)]
    obs: i64,
    #[arg(long, default_value_t = 6)]
    act: i64,
    #[arg(long, default_value_t = 256)]
    hidden: i64,
    #[arg(long, default_value_t = 3000)]
    iters: usize,
    /// Python with torch==2.13.0; empty to skip PyTorch.
    #[arg(long, default_value = "third_party/torch/bin/python")]
    python: String,
}

#[derive(clap::Args)]
struct StateEntropyArgs {
    #[arg(long, default_value_t = 256)]
    batch: i64,
    /// Stored states (the quick preset's unsupervised phase ends at 5000).
    #[arg(long, default_value_t = 5000)]
    n: i64,
    #[arg(long, default_value_t = 17)]
    obs: i64,
    #[arg(long, default_value_t = 5)]
    k: usize,
    #[arg(long, default_value_t = 200)]
    iters: usize,
    #[arg(long, default_value_t = 1)]
    threads: i32,
    /// Python with torch==2.13.0; empty to skip PyTorch.
    #[arg(long, default_value = "third_party/torch/bin/python")]
    python: String,
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Runs `steps` control steps `repeats` times from seed 0, resetting every episode (untimed).
/// `raw` replaces `env.step` by plain `mj_step` × substeps on the same controls: no observation,
/// no reward, no warning check — the most any wrapper of this MuJoCo build can do.
fn rates(mut env: impl PhysicsEnv, steps: usize, repeats: usize, raw: bool) -> Result<Vec<f64>> {
    let spec = env.spec().clone();
    let mut rng = NumpyRandomState::new(1);
    let actions: Vec<Vec<f64>> = (0..steps)
        .map(|_| (0..spec.action_dim()).map(|i| rng.uniform(spec.action_low[i], spec.action_high[i])).collect())
        .collect();
    let mut out = Vec::new();
    for _ in 0..repeats {
        env.reset(None)?;
        let mut elapsed = 0.0;
        let mut done = 0;
        while done < steps {
            let n = (steps - done).min(spec.episode_len);
            let t0 = Instant::now();
            for a in &actions[done..done + n] {
                if raw {
                    env.raw_step(a);
                } else {
                    std::hint::black_box(env.step(a)?);
                }
            }
            elapsed += t0.elapsed().as_secs_f64();
            done += n;
            env.reset(None)?;
        }
        out.push(steps as f64 / elapsed);
    }
    Ok(out)
}

fn rust_rates(task: TaskName, steps: usize, repeats: usize, raw: bool) -> Result<Vec<f64>> {
    match task {
        TaskName::WalkerWalk => rates(DmcEnv::new(Walker::walk(), 0)?, steps, repeats, raw),
        TaskName::CheetahRun => rates(DmcEnv::new(Cheetah::run(), 0)?, steps, repeats, raw),
        TaskName::QuadrupedWalk => rates(DmcEnv::new(Quadruped::walk(), 0)?, steps, repeats, raw),
        TaskName::ButtonPress => rates(MetaWorldEnv::new(MetaWorldTask::ButtonPress, 0)?, steps, repeats, raw),
        TaskName::SweepInto => rates(MetaWorldEnv::new(MetaWorldTask::SweepInto, 0)?, steps, repeats, raw),
        TaskName::PointMassReach => bail!("point-mass-reach has no MuJoCo physics and no Python counterpart"),
        TaskName::File(_) => rates(reed_envs::FileEnv::load(task, 0)?, steps, repeats, raw),
    }
}

fn python_rates(python: &str, tasks: &[TaskName], steps: usize, repeats: usize) -> Result<Vec<Option<f64>>> {
    let mut args = vec![steps.to_string(), repeats.to_string()];
    args.extend(tasks.iter().map(|t| t.to_string()));
    let mut by_task = vec![None; tasks.len()];
    for v in python_json_lines(python, "env_throughput.py", &args)? {
        let task: TaskName = v["task"].as_str().unwrap_or("").parse()?;
        let r: Vec<f64> = serde_json::from_value(v["steps_per_s"].clone())?;
        if let Some(i) = tasks.iter().position(|t| *t == task) {
            by_task[i] = Some(median(r));
        }
    }
    Ok(by_task)
}

fn env_throughput(steps: usize, repeats: usize, python: &str, tasks: &[TaskName]) -> Result<()> {
    eprintln!("env_throughput: {steps} control steps x {repeats} repeats per task, median, resets untimed");
    let py = if python.is_empty() {
        vec![None; tasks.len()]
    } else {
        eprintln!("  dm_control side: {python} bench/env_throughput.py ...");
        python_rates(python, tasks, steps, repeats)?
    };
    let mut rows = Vec::new();
    for (i, &task) in tasks.iter().enumerate() {
        eprintln!("  reed side: {task} ...");
        let reed = median(rust_rates(task, steps, repeats, false)?);
        let raw = median(rust_rates(task, steps, repeats, true)?);
        let substeps = reed_envs::make(task, 0)?.spec().substeps;
        let (py_s, ratio) = match py[i] {
            Some(p) => (format!("{p:.0}"), format!("{:.2}x", reed / p)),
            None => ("-".into(), "-".into()),
        };
        rows.push(format!(
            "| {task} | {substeps} | {reed:.0} | {py_s} | {ratio} | {raw:.0} ({:.0} mj_step/s) | {:.0} % |",
            raw * substeps as f64,
            100.0 * reed / raw
        ));
    }
    println!();
    println!(
        "| task | substeps | reed steps/s | Python (dm_control / metaworld) steps/s | reed / Python | raw mj_step limit (control steps/s) | reed / limit |"
    );
    println!("|---|---:|---:|---:|---:|---:|---:|");
    rows.iter().for_each(|r| println!("{r}"));
    Ok(())
}

/// Runs one of bench/'s Python anchors and returns its stdout.
fn run_python(python: &str, script: &str, args: &[String]) -> Result<String> {
    let path = format!("{}/{script}", env!("CARGO_MANIFEST_DIR"));
    let out = Command::new(python)
        .arg(&path)
        .args(args)
        .output()
        .with_context(|| format!("running {python} {script} (deploy/setup.sh installs the anchors)"))?;
    if !out.status.success() {
        bail!("{script} failed:\n{}", String::from_utf8_lossy(&out.stderr));
    }
    Ok(String::from_utf8(out.stdout)?)
}

fn python_json_lines(python: &str, script: &str, args: &[String]) -> Result<Vec<serde_json::Value>> {
    run_python(python, script, args)?.lines().map(|l| Ok(serde_json::from_str(l)?)).collect()
}

/// A script that prints one number: the median milliseconds.
fn python_ms(python: &str, script: &str, args: &[String]) -> Result<f64> {
    Ok(run_python(python, script, args)?.trim().parse::<f64>()?)
}

fn nn_bench(iters: usize, threads: i32, python: &str) -> Result<()> {
    use reed_common::config::Precision::{Bf16Matmul, F32};
    tch::set_num_threads(threads);
    eprintln!("nn: medians of {iters} iterations, {threads} threads, f32 unless noted");
    let torch: std::collections::HashMap<String, f64> = if python.is_empty() {
        Default::default()
    } else {
        eprintln!("  PyTorch side: {python} bench/nn.py ...");
        python_json_lines(python, "nn.py", &[iters.to_string(), threads.to_string()])?
            .into_iter()
            .map(|v| (v["workload"].as_str().unwrap_or("").to_string(), v["ms"].as_f64().unwrap_or(f64::NAN)))
            .collect()
    };
    eprintln!("  tch side ...");
    let ens_iters = (iters / 4).max(5);
    let rows: Vec<(&str, &str, f64, f64)> = vec![
        (
            "critic-1024",
            "SAC critic step, 30→1024→1024→1, batch 512, fwd+bwd+Adam",
            nn::train_step(1, 30, 1024, 2, 512, F32, iters),
            nn::train_step(1, 30, 1024, 2, 512, Bf16Matmul, iters),
        ),
        (
            "critic-256",
            "same, 256 wide",
            nn::train_step(1, 30, 256, 2, 512, F32, iters),
            nn::train_step(1, 30, 256, 2, 512, Bf16Matmul, iters),
        ),
        (
            "reward-ensemble",
            "reward ensemble step, 3 × (30→256×3→1), 12 800 rows",
            nn::train_step(3, 30, 256, 3, 12_800, F32, ens_iters),
            nn::train_step(3, 30, 256, 3, 12_800, Bf16Matmul, ens_iters),
        ),
    ];
    let (policy_tch, policy_rust) = nn::policy_forward(iters * 10);
    let fmt_ms = |s: f64| if s < 1e-3 { format!("{:.0} µs", s * 1e6) } else { format!("{:.2} ms", s * 1e3) };
    let ratio = |a: f64, b: Option<&f64>| b.map_or("-".to_string(), |b| format!("{:.2}", a * 1e3 / b));
    println!();
    println!("| workload | PyTorch | tch | tch / PyTorch | tch bf16-matmul | bf16 / f32 |");
    println!("|---|---:|---:|---:|---:|---:|");
    for (key, label, f32_s, bf16_s) in &rows {
        let py = torch.get(*key);
        println!(
            "| {label} | {} | {} | {} | {} | {:.2} |",
            py.map_or("-".into(), |m| fmt_ms(m / 1e3)),
            fmt_ms(*f32_s),
            ratio(*f32_s, py),
            fmt_ms(*bf16_s),
            bf16_s / f32_s
        );
    }
    let py = torch.get("policy-1row");
    println!(
        "| single-row policy forward, 24→1024→1024→12 | {} | {} | {} | pure Rust (actors): {} | Rust / PyTorch {} |",
        py.map_or("-".into(), |m| fmt_ms(m / 1e3)),
        fmt_ms(policy_tch),
        ratio(policy_tch, py),
        fmt_ms(policy_rust),
        ratio(policy_rust, py)
    );
    Ok(())
}

fn main() -> Result<()> {
    match Cli::parse().command {
        Cmd::Transport { port, batches, steps_per_batch } => transport::transport(port, batches, steps_per_batch),
        Cmd::ActorSink { run, listen, warmup_s, seconds } => transport::actor_sink(&run, &listen, warmup_s, seconds),
        Cmd::EnvThroughput { steps, repeats, python, tasks } => env_throughput(steps, repeats, &python, &tasks),
        Cmd::Nn { iters, threads, python } => nn_bench(iters, threads, &python),
        Cmd::ReedUpdate(args) => reed_update(args),
        Cmd::SacUpdate(args) => sac_update(args),
        Cmd::RewardEpoch(args) => reward_epoch(args),
        Cmd::PerStep(args) => per_step(args),
        Cmd::StateEntropy(args) => state_entropy_bench(args),
        Cmd::Floor { repeats, only } => floor::floor(repeats, &only),
    }
}

fn reed_update(args: ReedUpdateArgs) -> Result<()> {
    let ReedUpdateArgs {
        obs,
        act,
        batch,
        state_embed,
        action_embed,
        heads,
        comparison,
        objective,
        optimizer,
        lr,
        iters,
        round_steps,
        threads,
        python,
    } = args;
    use reed_learner::reed::{ReedConfig, SprObjective, SprOptimizer};
    tch::set_num_threads(threads);
    let obj = match objective.as_str() {
        "simsiam" => SprObjective::SimSiam,
        "contrastive" => SprObjective::Contrastive { temperature: 0.5 },
        o => bail!("--objective {o}: expected simsiam or contrastive"),
    };
    let spr_heads = match heads.as_str() {
        "paper" => reed_common::config::SprHeads::Paper,
        "official" => reed_common::config::SprHeads::Official,
        h => bail!("--heads {h}: expected paper or official"),
    };
    let comparison = comparison.unwrap_or(if spr_heads == reed_common::config::SprHeads::Paper { 4 } else { 256 });
    let opt = match optimizer.as_str() {
        "sgd" => SprOptimizer::Sgd,
        "adam" => SprOptimizer::Adam,
        o => bail!("--optimizer {o}: expected sgd or adam"),
    };
    let embed = (state_embed, action_embed);
    eprintln!(
        "reed_update: 3 SPR members, SAF embed {embed:?}, trunk 3×256, {heads} heads ({comparison} units), {objective}, {optimizer} lr {lr}, batch {batch}, {threads} thread(s), median of {iters}"
    );
    let torch_ms = if python.is_empty() {
        None
    } else {
        let args: Vec<String> = [obs, act, embed.0, embed.1, 256, 3, batch, iters as i64, comparison]
            .iter()
            .map(|v| v.to_string())
            .chain([objective.clone(), optimizer.clone(), lr.to_string(), threads.to_string(), heads.clone()])
            .collect();
        Some(python_ms(&python, "reed_update.py", &args)?)
    };
    let cfg = ReedConfig {
        objective: obj,
        optimizer: opt,
        lr,
        epochs: 1,
        batch_size: batch as usize,
        comparison_dim: comparison,
        heads: spr_heads,
        max_steps_per_update: None,
        k_step: 1,
        engine: reed_common::config::Engine::Auto,
        ahead: false,
    };
    let (tch_s, cpu_s) = nn::reed_step(obs, act, embed, batch, cfg, iters);
    let (tch_ms, cpu_ms) = (tch_s * 1e3, cpu_s * 1e3);
    println!();
    println!("| | PyTorch | tch | reed CPU step | tch / PyTorch | reed CPU / PyTorch |");
    println!("|---|---:|---:|---:|---:|---:|");
    let ratio = |ms: f64| torch_ms.map_or("-".into(), |t| format!("{:.2}", ms / t));
    let py = |f: f64| torch_ms.map_or("-".into(), |t| format!("{:.3}", t * f));
    println!(
        "| one SPR step | {} ms | {tch_ms:.3} ms | {cpu_ms:.3} ms | {} | {} |",
        py(1.0),
        ratio(tch_ms),
        ratio(cpu_ms)
    );
    println!(
        "| one REED update ({round_steps} steps) | {} s | {:.2} s | {:.2} s | | |",
        py(round_steps as f64 / 1e3),
        tch_ms * round_steps as f64 / 1e3,
        cpu_ms * round_steps as f64 / 1e3
    );
    Ok(())
}

fn sac_update(args: SacUpdateArgs) -> Result<()> {
    let SacUpdateArgs { obs, act, hidden, batch, iters, threads, precision, apart, python } = args;
    tch::set_num_threads(threads);
    if threads >= 2 || apart {
        // What a run on two threads or more keeps (`core::device`).
        reed_learner::blas::keep_freed_memory();
    }
    let p = match precision.as_str() {
        "f32" => reed_common::config::Precision::F32,
        "bf16-matmul" => reed_common::config::Precision::Bf16Matmul,
        p => bail!("--precision {p}: expected f32 or bf16-matmul"),
    };
    eprintln!(
        "sac_update: one full SAC update (critic + actor + temperature + target), {obs}→{hidden}×2→{act}, batch {batch}, {threads} threads, median of {iters}"
    );
    let torch_ms = if python.is_empty() {
        None
    } else {
        let args = [obs, act, hidden, batch, iters as i64, threads as i64].map(|v| v.to_string()).to_vec();
        Some(python_ms(&python, "sac_update.py", &args)?)
    };
    let (tch_s, ours_s) = nn::sac_update(obs, act, hidden, batch, p, apart, iters);
    let (ms, ours_ms) = (tch_s * 1e3, ours_s * 1e3);
    let ratio = |ms: f64| torch_ms.map_or("-".into(), |t| format!("{:.2}", ms / t));
    println!();
    println!("| shapes | PyTorch (f32) | tch ({precision}) | reed's update | tch / PyTorch | reed / PyTorch |");
    println!("|---|---:|---:|---:|---:|---:|");
    println!(
        "| {obs}→{hidden}×2→{act}, batch {batch} | {} | {ms:.2} ms | {ours_ms:.2} ms | {} | {} |",
        torch_ms.map_or("-".into(), |t| format!("{t:.2} ms")),
        ratio(ms),
        ratio(ours_ms)
    );
    eprintln!(
        "(reed's update: `sac::cpu` over {}, what a CPU learner runs with `device.engine = \"auto\"`{})",
        reed_learner::blas::backend(),
        if apart { "; its twin critics on two threads, one MKL thread each" } else { "" }
    );
    Ok(())
}

fn reward_epoch(args: RewardEpochArgs) -> Result<()> {
    let RewardEpochArgs { obs, act, arch, state_embed, action_embed, pairs, segment, batch, epochs, threads, python } =
        args;
    use reed_learner::reward::RewardArch;
    tch::set_num_threads(threads);
    let reward_arch = match arch.as_str() {
        "base" => RewardArch::Base,
        "saf" => RewardArch::Saf { state_embed, action_embed },
        a => bail!("--arch {a}: expected base or saf"),
    };
    eprintln!(
        "reward_epoch: 3 members, {arch} net ({obs}+{act} → 3×256 → 1), {pairs} pairs of {segment} steps, minibatch {batch}, {threads} thread(s), median of {epochs} epochs"
    );
    let torch_ms = if python.is_empty() {
        None
    } else {
        let args: Vec<String> = [obs, act]
            .iter()
            .map(|v| v.to_string())
            .chain([arch.clone()])
            .chain([state_embed, action_embed].iter().map(|v| v.to_string()))
            .chain([pairs, segment, batch, epochs].iter().map(|v| v.to_string()))
            .chain([threads.to_string()])
            .collect();
        Some(python_ms(&python, "reward_epoch.py", &args)?)
    };
    let (tch_s, ours_s) = nn::reward_epoch(obs, act, reward_arch, pairs, segment, batch, epochs);
    let (ms, ours_ms) = (tch_s * 1e3, ours_s * 1e3);
    let ratio = |ms: f64| torch_ms.map_or("-".into(), |t| format!("{:.2}", ms / t));
    println!();
    println!("| epoch | PyTorch (B-Pref) | tch | reed's step | tch / PyTorch | reed / PyTorch |");
    println!("|---|---:|---:|---:|---:|---:|");
    println!(
        "| {arch}, {pairs} pairs, minibatch {batch} | {} | {ms:.2} ms | {ours_ms:.2} ms | {} | {} |",
        torch_ms.map_or("-".into(), |t| format!("{t:.2} ms")),
        ratio(ms),
        ratio(ours_ms)
    );
    Ok(())
}

fn per_step(args: PerStepArgs) -> Result<()> {
    let PerStepArgs { obs, act, hidden, iters, python } = args;
    tch::set_num_threads(1);
    eprintln!("per-step: obs {obs}, act {act}, actor {hidden} × 2, reward 3 × 256 × 3, 1 thread, median of {iters}");
    let torch: std::collections::HashMap<String, f64> = if python.is_empty() {
        Default::default()
    } else {
        let args: Vec<String> = [obs, act, hidden, iters as i64, 1].iter().map(|v| v.to_string()).collect();
        python_json_lines(&python, "per_step.py", &args)?
            .into_iter()
            .map(|v| (v["workload"].as_str().unwrap_or("").to_string(), v["ms"].as_f64().unwrap_or(f64::NAN)))
            .collect()
    };
    let [act_s, base_s, saf_s] = nn::per_step(obs, act, hidden, iters);
    println!();
    println!("| per env step | PyTorch (B-Pref) | libtorch ops | reed's | libtorch / PyTorch | reed / PyTorch |");
    println!("|---|---:|---:|---:|---:|---:|");
    for (name, key, (before, now)) in [
        ("sampled action", "act", act_s),
        ("r̂ of one row, base net", "r_hat", base_s),
        ("r̂ of one row, SAF net", "r_hat", saf_s),
    ] {
        let t = torch.get(key).copied();
        let us = |s: f64| format!("{:.1} µs", s * 1e6);
        let ratio = |s: f64| t.map_or("-".into(), |t| format!("{:.2}", s * 1e3 / t));
        println!(
            "| {name} | {} | {} | {} | {} | {} |",
            t.map_or("-".into(), |t| us(t / 1e3)),
            us(before),
            us(now),
            ratio(before),
            ratio(now)
        );
    }
    println!("(PyTorch's r̂ is B-Pref's base net; the SAF row's ratio is over it too)");
    Ok(())
}

fn state_entropy_bench(args: StateEntropyArgs) -> Result<()> {
    let StateEntropyArgs { batch, n, obs, k, iters, threads, python } = args;
    tch::set_num_threads(threads);
    eprintln!(
        "state_entropy: batch {batch} against {n} states of {obs}, k = {k}, {threads} thread(s), median of {iters}"
    );
    let torch_ms = if python.is_empty() {
        None
    } else {
        let args: Vec<String> =
            [batch, n, obs, k as i64, iters as i64, threads as i64].iter().map(|v| v.to_string()).collect();
        Some(python_ms(&python, "state_entropy.py", &args)?)
    };
    let (topk_s, ours_s) = nn::state_entropy(batch, n, obs, k, iters);
    let (topk_ms, ours_ms) = (topk_s * 1e3, ours_s * 1e3);
    let ratio = |ms: f64| torch_ms.map_or("-".into(), |t| format!("{:.2}", ms / t));
    println!();
    println!("| call | PyTorch (B-Pref) | cdist + topk (tch) | reed's | cdist + topk / PyTorch | reed / PyTorch |");
    println!("|---|---:|---:|---:|---:|---:|");
    println!(
        "| {batch} × {n} states, k = {k} | {} | {topk_ms:.3} ms | {ours_ms:.3} ms | {} | {} |",
        torch_ms.map_or("-".into(), |t| format!("{t:.3} ms")),
        ratio(topk_ms),
        ratio(ours_ms)
    );
    Ok(())
}
