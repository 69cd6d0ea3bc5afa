//! The single-process training loop: environments, replay and SAC in one process, no
//! transport. Tests and benchmarks use it; the distributed runtime replaces the env stepping
//! with actors over zenoh and keeps the rest.
//!
//! It follows B-Pref's `train_SAC.py`: `num_seed_steps` uniform random actions, then one SAC
//! update per environment step (update-to-data ratio 1) before the step is taken; evaluation
//! every `eval_frequency` steps with the deterministic policy on the true reward.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use reed_common::config::{DeviceKind, RewardSource, RunConfig};
use reed_envs::{Env, TaskName};
use serde_json::json;
use tch::{Device, Tensor};

use crate::replay::{BatchRows, ReplayBuffer, RewardColumn, Transition};
use crate::sac::{Batch, Sac, SacConfig};

#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    #[error("config: `task`: {0}")]
    Task(#[from] reed_envs::EnvError),
    #[error("config: `reward`: \"learned\" needs the preference pipeline, which this build does not have yet")]
    LearnedRewardUnavailable,
    #[error("config: `device.kind` is \"cuda\" but libtorch sees no CUDA device")]
    NoCuda,
    #[error("{context}: {source}")]
    Io { context: String, source: std::io::Error },
}

fn io(context: impl Into<String>) -> impl FnOnce(std::io::Error) -> TrainError {
    let context = context.into();
    move |source| TrainError::Io { context, source }
}

/// Table 4's SAC for `task`, with the config's overrides applied.
pub fn sac_config(cfg: &RunConfig, task: TaskName, obs_dim: usize, act_dim: usize) -> SacConfig {
    let lr = match task {
        TaskName::WalkerWalk => 5e-4,
        TaskName::CheetahRun => 1e-3,
        TaskName::QuadrupedWalk => 1e-4,
        TaskName::PointMassReach => 1e-3,
    };
    let s = &cfg.sac;
    let base = SacConfig::dmc(obs_dim as i64, act_dim as i64, s.lr.unwrap_or(lr));
    SacConfig {
        alpha_lr: s.alpha_lr.unwrap_or(base.alpha_lr),
        batch_size: s.batch_size.unwrap_or(base.batch_size),
        hidden_dim: s.hidden_dim.unwrap_or(base.hidden_dim),
        hidden_depth: s.hidden_depth.unwrap_or(base.hidden_depth),
        discount: s.discount.unwrap_or(base.discount),
        tau: s.tau.unwrap_or(base.tau),
        init_temperature: s.init_temperature.unwrap_or(base.init_temperature),
        critic_target_update_frequency: s.critic_target_update_frequency.unwrap_or(base.critic_target_update_frequency),
        actor_update_frequency: s.actor_update_frequency.unwrap_or(base.actor_update_frequency),
        precision: cfg.device.precision,
        ..base
    }
}

pub fn device(cfg: &RunConfig) -> Result<Device, TrainError> {
    tch::set_num_threads(cfg.device.threads as i32);
    match cfg.device.kind {
        DeviceKind::Cpu => Ok(Device::Cpu),
        DeviceKind::Cuda if tch::Cuda::is_available() => Ok(Device::Cuda(0)),
        DeviceKind::Cuda => Err(TrainError::NoCuda),
        DeviceKind::Auto => Ok(Device::cuda_if_available()),
    }
}

/// JSON lines, flushed per line so a crash loses at most the line being written.
pub struct Metrics {
    file: std::fs::File,
}

impl Metrics {
    pub fn create(path: &Path) -> Result<Metrics, TrainError> {
        let file = std::fs::File::create(path).map_err(io(format!("creating {}", path.display())))?;
        Ok(Metrics { file })
    }
    pub fn write(&mut self, v: serde_json::Value) -> Result<(), TrainError> {
        writeln!(self.file, "{v}").and_then(|_| self.file.flush()).map_err(io("writing metrics.jsonl"))
    }
}

/// Mean true return of `episodes` deterministic-policy episodes.
pub fn evaluate(sac: &Sac, env: &mut dyn Env, episodes: usize) -> Result<f64, TrainError> {
    let mut total = 0.0;
    let mut obs32 = Vec::new();
    let mut action = vec![0.0; env.spec().action_dim()];
    for _ in 0..episodes {
        env.reset(None)?;
        loop {
            obs32.clear();
            obs32.extend(env.obs().iter().map(|&x| x as f32));
            for (a, x) in action.iter_mut().zip(sac.act(&obs32, false)) {
                *a = x as f64;
            }
            let step = env.step(&action)?;
            total += step.reward;
            if step.truncated {
                break;
            }
        }
    }
    Ok(total / episodes as f64)
}

fn to_batch(rows: &BatchRows, obs_dim: usize, act_dim: usize, device: Device) -> Batch {
    let n = rows.reward.len() as i64;
    let t = |v: &[f32], d: usize| Tensor::from_slice(v).view([n, d as i64]).to_device(device);
    Batch {
        obs: t(&rows.obs, obs_dim),
        action: t(&rows.action, act_dim),
        reward: t(&rows.reward, 1),
        next_obs: t(&rows.next_obs, obs_dim),
        not_done: t(&rows.not_terminal, 1),
    }
}

fn fmt_duration(secs: f64) -> String {
    let s = secs.max(0.0) as u64;
    if s >= 3600 { format!("{}h{:02}m", s / 3600, (s % 3600) / 60) } else { format!("{}m{:02}s", s / 60, s % 60) }
}

/// What a finished run reports.
#[derive(Debug, Clone)]
pub struct TrainSummary {
    pub steps: u64,
    pub wall_s: f64,
    /// `(step, mean eval return)`, in order.
    pub evals: Vec<(u64, f64)>,
    pub out_dir: PathBuf,
}

/// Trains SAC on the true reward as `cfg` says, writing `out_dir/{config.toml, metrics.jsonl,
/// actor.safetensors}`, printing progress to stderr when `progress` is set.
pub fn train(cfg: &RunConfig, out_dir: &Path, progress: bool) -> Result<TrainSummary, TrainError> {
    if cfg.reward == RewardSource::Learned {
        return Err(TrainError::LearnedRewardUnavailable);
    }
    let task: TaskName = cfg.task.parse()?;
    let device = device(cfg)?;
    tch::manual_seed(cfg.seed as i64);
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed as u64);
    let mut env = reed_envs::make(task, cfg.seed)?;
    let mut eval_env = reed_envs::make(task, cfg.seed.wrapping_add(10_000))?;
    let spec = env.spec().clone();
    let (obs_dim, act_dim) = (spec.obs_dim, spec.action_dim());
    let sac_cfg = sac_config(cfg, task, obs_dim, act_dim);
    let mut sac = Sac::new(sac_cfg.clone(), device);

    std::fs::create_dir_all(out_dir).map_err(io(format!("creating {}", out_dir.display())))?;
    std::fs::write(out_dir.join("config.toml"), cfg.to_toml()).map_err(io("writing config.toml"))?;
    let mut metrics = Metrics::create(&out_dir.join("metrics.jsonl"))?;
    let capacity = cfg.replay_capacity.unwrap_or(cfg.num_train_steps as usize);
    let mut replay = ReplayBuffer::new(capacity, obs_dim, act_dim, spec.nq);

    let start = Instant::now();
    let mut evals = Vec::new();
    let (mut rows, mut idx) = (BatchRows::default(), Vec::with_capacity(sac_cfg.batch_size));
    let mut obs: Vec<f32> = env.reset(None)?.iter().map(|&x| x as f32).collect();
    let mut qpos: Vec<f32> = env.physics_state().qpos.iter().map(|&x| x as f32).collect();
    let (mut action, mut action32) = (vec![0.0f64; act_dim], vec![0.0f32; act_dim]);
    let (mut episode_return, mut episode) = (0.0, 0u64);
    let (mut last_critic_loss, mut last_alpha) = (f64::NAN, sac_cfg.init_temperature);
    let mut last_eval: Option<(u64, f64)> = None;
    let mut window = (Instant::now(), 0u64);

    for step in 0..cfg.num_train_steps {
        if step > 0 && step % cfg.eval_frequency == 0 {
            let r = evaluate(&sac, eval_env.as_mut(), cfg.num_eval_episodes)?;
            metrics.write(
                json!({"kind": "eval", "step": step, "eval_return": r, "wall_s": start.elapsed().as_secs_f64()}),
            )?;
            evals.push((step, r));
            last_eval = Some((step, r));
        }
        if step < cfg.num_seed_steps {
            for (i, a) in action.iter_mut().enumerate() {
                *a = rng.random_range(spec.action_low[i]..spec.action_high[i]);
            }
        } else {
            for (a, x) in action.iter_mut().zip(sac.act(&obs, true)) {
                *a = x as f64;
            }
        }
        if step >= cfg.num_seed_steps && !replay.is_empty() {
            idx.clear();
            idx.extend((0..sac_cfg.batch_size).map(|_| rng.random_range(0..replay.len())));
            replay.gather(&idx, RewardColumn::True, &mut rows);
            let stats = sac.update(&to_batch(&rows, obs_dim, act_dim, device), step);
            (last_critic_loss, last_alpha) = (stats.critic_loss, stats.alpha);
        }
        let s = env.step(&action)?;
        let next_obs: Vec<f32> = env.obs().iter().map(|&x| x as f32).collect();
        action32.iter_mut().zip(&action).for_each(|(d, &a)| *d = a as f32);
        replay
            .push(&Transition {
                obs: &obs,
                action: &action32,
                next_obs: &next_obs,
                true_reward: s.reward as f32,
                terminal: false, // DMC tasks never terminate; time limits bootstrap
                episode_end: s.truncated,
                qpos: &qpos,
            })
            .expect("shapes come from the env's own spec");
        episode_return += s.reward;
        obs = next_obs;
        qpos.clear();
        qpos.extend(env.physics_state().qpos.iter().map(|&x| x as f32));

        if s.truncated {
            let done = step + 1;
            let rate = (done - window.1) as f64 / window.0.elapsed().as_secs_f64();
            window = (Instant::now(), done);
            metrics.write(json!({
                "kind": "train_episode", "step": done, "episode": episode, "episode_return": episode_return,
                "steps_per_s": rate, "critic_loss": last_critic_loss, "alpha": last_alpha,
                "wall_s": start.elapsed().as_secs_f64(),
            }))?;
            if progress {
                let eta = (cfg.num_train_steps - done) as f64 / rate.max(1e-9);
                let eval = last_eval.map_or("-".to_string(), |(st, r)| format!("{r:.1} @{st}"));
                eprintln!(
                    "[{}] step {done}/{} ({:.0}%) | {rate:.0} steps/s | episode return {episode_return:.1} | eval {eval} | ETA {}",
                    cfg.name,
                    cfg.num_train_steps,
                    100.0 * done as f64 / cfg.num_train_steps as f64,
                    fmt_duration(eta)
                );
            }
            episode += 1;
            episode_return = 0.0;
            obs = env.reset(None)?.iter().map(|&x| x as f32).collect();
            qpos.clear();
            qpos.extend(env.physics_state().qpos.iter().map(|&x| x as f32));
        }
    }
    let r = evaluate(&sac, eval_env.as_mut(), cfg.num_eval_episodes)?;
    let steps = cfg.num_train_steps;
    metrics.write(json!({"kind": "eval", "step": steps, "eval_return": r, "wall_s": start.elapsed().as_secs_f64()}))?;
    evals.push((steps, r));
    std::fs::write(out_dir.join("actor.safetensors"), sac.actor_weights()).map_err(io("writing actor.safetensors"))?;
    Ok(TrainSummary { steps, wall_s: start.elapsed().as_secs_f64(), evals, out_dir: out_dir.to_path_buf() })
}
