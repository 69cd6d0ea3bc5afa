//! `reed-bench`: benchmarks that run reed and its Python anchor in the same invocation and
//! print ratios. Timings live here, never in tests.

use std::process::Command;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};
use reed_envs::{Cheetah, DmcEnv, DmcTask, Env, NumpyRandomState, Quadruped, TaskName, Walker};

#[derive(Parser)]
#[command(name = "reed-bench", about)]
struct Cli {
    #[command(subcommand)]
    command: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Control steps/s of each task in Rust and in dm_control, and raw mj_step/s as the limit.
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
        #[arg(long, value_delimiter = ',', default_value = "walker-walk,cheetah-run,quadruped-walk")]
        tasks: Vec<TaskName>,
    },
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Runs `steps` control steps `repeats` times from seed 0, resetting every episode (untimed).
/// `raw` replaces `env.step` by plain `mj_step` × substeps on the same controls: no observation,
/// no reward, no warning check — the most any wrapper of this MuJoCo build can do.
fn rates<T: DmcTask>(task: T, steps: usize, repeats: usize, raw: bool) -> Result<Vec<f64>> {
    let mut env = DmcEnv::new(task, 0)?;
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
                    let p = env.physics_mut();
                    p.ctrl_mut().copy_from_slice(a);
                    p.raw_steps(spec.substeps);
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
        TaskName::WalkerWalk => rates(Walker::walk(), steps, repeats, raw),
        TaskName::CheetahRun => rates(Cheetah::run(), steps, repeats, raw),
        TaskName::QuadrupedWalk => rates(Quadruped::walk(), steps, repeats, raw),
        TaskName::PointMassReach => bail!("point-mass-reach has no MuJoCo physics and no dm_control counterpart"),
    }
}

fn python_rates(python: &str, tasks: &[TaskName], steps: usize, repeats: usize) -> Result<Vec<Option<f64>>> {
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/env_throughput.py");
    let mut cmd = Command::new(python);
    cmd.arg(script).arg(steps.to_string()).arg(repeats.to_string());
    cmd.args(tasks.iter().map(|t| t.as_str()));
    let out =
        cmd.output().with_context(|| format!("running {python} (deploy/setup.sh --python-anchors installs it)"))?;
    if !out.status.success() {
        bail!("dm_control side failed:\n{}", String::from_utf8_lossy(&out.stderr));
    }
    let mut by_task = vec![None; tasks.len()];
    for line in String::from_utf8(out.stdout)?.lines() {
        let v: serde_json::Value = serde_json::from_str(line)?;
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
        "| task | substeps | reed steps/s | dm_control steps/s | reed / dm_control | raw mj_step limit (control steps/s) | reed / limit |"
    );
    println!("|---|---:|---:|---:|---:|---:|---:|");
    rows.iter().for_each(|r| println!("{r}"));
    Ok(())
}

fn main() -> Result<()> {
    match Cli::parse().command {
        Cmd::EnvThroughput { steps, repeats, python, tasks } => env_throughput(steps, repeats, &python, &tasks),
    }
}
