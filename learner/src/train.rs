//! The single-process training loop: environments, replay and SAC in one process, no
//! transport. Tests and benchmarks use it; the distributed runtime replaces the env stepping
//! with actors over zenoh and keeps the rest.
//!
//! It follows B-Pref's `train_SAC.py` and `train_PEBBLE.py`: `num_seed_steps` uniform random
//! actions, then one SAC update per environment step (update-to-data ratio 1) before the step
//! is taken; evaluation every `eval_frequency` steps with the deterministic policy on the true
//! reward. With `reward = "learned"` (PEBBLE):
//!
//! 1. steps (seed, seed + unsup): SAC on the k-NN state-entropy reward, normalised by its
//!    running std;
//! 2. step seed + unsup: the first feedback round (uniform pairs), relabel the buffer, reset the
//!    critic and run `reset_update` updates;
//! 3. every `num_interact` steps after, while labels remain: a round with the configured
//!    sampler, then relabel; SAC trains on the predicted reward.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use reed_common::config::{DeviceKind, RewardSource, RunConfig};
use reed_envs::{Env, TaskName};
use serde_json::json;
use tch::{Device, Tensor};

use crate::pebble::{Feedback, RunningMeanStd, all_observations, intrinsic_reward, relabel, teacher_margin};
use crate::query::{QuerySpec, SamplerKind};
use crate::reed::{Reed, ReedConfig, SprObjective, SprOptimizer};
use crate::replay::{BatchRows, ReplayBuffer, RewardColumn, Transition};
use crate::reward::{RewardArch, RewardConfig, RewardEnsemble};
use crate::sac::{Batch, Sac, SacConfig};

#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    #[error("config: `task`: {0}")]
    Task(#[from] reed_envs::EnvError),
    #[error("config: `pebble.teacher`: {0}")]
    Teacher(#[from] reed_teacher::TeacherError),
    #[error("feedback round: {0}")]
    Round(#[from] crate::pebble::RoundError),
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
    /// Labels asked of the teacher (PEBBLE), and the steps of the feedback rounds.
    pub labels: usize,
    pub round_steps: Vec<u64>,
    pub out_dir: PathBuf,
}

/// REED's settings for `task`: the config's, else the paper's Table 6.
pub fn reed_config(r: &reed_common::config::ReedSection, task: TaskName) -> ReedConfig {
    use reed_common::config::{SprObjective as O, SprOptimizer as Opt};
    // (optimizer, lr, epochs, batch)
    let (opt, lr, epochs, batch) = match task {
        TaskName::WalkerWalk | TaskName::CheetahRun => (Opt::Sgd, 1e-3, 20, 12),
        TaskName::QuadrupedWalk | TaskName::PointMassReach => (Opt::Adam, 1e-4, 20, 128),
    };
    // Table 8's comparison units.
    let comparison = match task {
        TaskName::WalkerWalk => 5,
        TaskName::CheetahRun | TaskName::PointMassReach => 4,
        TaskName::QuadrupedWalk => 10,
    };
    let objective = match r.objective {
        O::Simsiam => SprObjective::SimSiam,
        O::Contrastive => SprObjective::Contrastive { temperature: r.temperature.unwrap_or(0.5) },
    };
    ReedConfig {
        objective,
        optimizer: match r.optimizer.unwrap_or(opt) {
            Opt::Sgd => SprOptimizer::Sgd,
            Opt::Adam => SprOptimizer::Adam,
        },
        lr: r.lr.unwrap_or(lr),
        epochs: r.epochs.unwrap_or(epochs),
        batch_size: r.batch_size.unwrap_or(batch),
        comparison_dim: r.comparison_dim.unwrap_or(comparison),
        max_steps_per_update: r.max_steps_per_update,
    }
}

/// The preference side of a PEBBLE run.
struct Pebble {
    cfg: reed_common::config::PebbleSection,
    ens: RewardEnsemble,
    reed: Option<Reed>,
    teacher: reed_teacher::ScriptedTeacher,
    feedback: Feedback,
    entropy_stats: RunningMeanStd,
    interact: u64,
    round_steps: Vec<u64>,
}

impl Pebble {
    fn new(
        cfg: &RunConfig,
        obs_dim: usize,
        act_dim: usize,
        device: Device,
        out_dir: &Path,
    ) -> Result<Option<Pebble>, TrainError> {
        let Some(p) = cfg.pebble.clone().filter(|_| cfg.reward == RewardSource::Learned) else { return Ok(None) };
        let arch = match p.reward_net {
            reed_common::config::RewardNet::Base => RewardArch::Base,
            reed_common::config::RewardNet::Saf => {
                // Table 8's SAF embedding sizes.
                let task: TaskName = cfg.task.parse()?;
                let (state_embed, action_embed) = p.embed.unwrap_or(match task {
                    TaskName::WalkerWalk => (20, 10),
                    TaskName::CheetahRun => (17, 6),
                    TaskName::QuadrupedWalk => (78, 12),
                    TaskName::PointMassReach => (4, 2),
                });
                RewardArch::Saf { state_embed, action_embed }
            }
        };
        let rcfg = RewardConfig {
            lr: p.reward_lr,
            max_epochs: p.reward_update,
            ..RewardConfig::pebble(obs_dim as i64, act_dim as i64, arch)
        };
        let kind: reed_teacher::TeacherKind = p.teacher.parse()?;
        let task: TaskName = cfg.task.parse()?;
        let reed = cfg.reed.as_ref().map(|r| Reed::new(reed_config(r, task), &rcfg, device));
        let log = out_dir.join("labels.log");
        let feedback = Feedback::create(&log).map_err(io(format!("opening {}", log.display())))?;
        Ok(Some(Pebble {
            ens: RewardEnsemble::new(rcfg, device),
            reed,
            teacher: reed_teacher::ScriptedTeacher::new(kind, cfg.seed as u64 + 7),
            feedback,
            entropy_stats: RunningMeanStd::default(),
            interact: 0,
            round_steps: Vec::new(),
            cfg: p,
        }))
    }

    fn labels_left(&self) -> usize {
        self.cfg.max_feedback.saturating_sub(self.feedback.asked)
    }

    /// A feedback round at `step`: M pairs (fewer if the budget ends), labels, reward training,
    /// relabelling. The first round samples uniformly.
    fn round(
        &mut self,
        step: u64,
        replay: &mut ReplayBuffer,
        recent_returns: &[f64],
        episode_len: usize,
        rng: &mut ChaCha8Rng,
        metrics: &mut Metrics,
    ) -> Result<(), TrainError> {
        let first = self.feedback.rounds == 0;
        let sampler = if first { SamplerKind::Uniform } else { self.cfg.sampler };
        let q = QuerySpec {
            sampler,
            pairs: self.cfg.reward_batch.min(self.labels_left()),
            segment_len: self.cfg.segment,
            episodes: 100,
            large_batch: 10,
        };
        // REED: the SPR task over every transition, then its encoders seed the reward net.
        let reed_stats = self.reed.as_mut().map(|r| {
            let t0 = Instant::now();
            r.copy_from(&self.ens);
            let st = r.train(replay, rng);
            r.copy_into(&mut self.ens);
            (st, t0.elapsed().as_secs_f64() * 1e3)
        });
        let margin = teacher_margin(recent_returns, self.cfg.segment, episode_len);
        let t = reed_teacher::Thresholds::from_margin(
            self.teacher.params(),
            margin,
            self.feedback.rounds,
            self.cfg.bpref_eps_squared,
        );
        self.teacher.set_thresholds(t);
        let stats = self.feedback.round(&q, &mut self.ens, replay, &mut self.teacher, step, rng)?;
        relabel(replay, &self.ens);
        self.round_steps.push(step);
        metrics.write(json!({
            "kind": "feedback_round", "step": step, "round": self.feedback.rounds - 1, "asked": stats.asked,
            "labelled": stats.labelled, "labels_total": self.feedback.asked, "reward_epochs": stats.train.epochs,
            "reward_train_accuracy": stats.train.accuracy, "reward_loss": stats.train.loss,
            "reed_steps": reed_stats.map(|(s, _)| s.steps), "reed_loss_first": reed_stats.map(|(s, _)| s.first_loss),
            "reed_loss_last": reed_stats.map(|(s, _)| s.last_loss), "reed_ms": reed_stats.map(|(_, ms)| ms),
        }))
    }
}

/// Trains SAC as `cfg` says — on the true reward, or PEBBLE on a learned one — writing
/// `out_dir/{config.toml, metrics.jsonl, actor.safetensors}` (and `labels.log` for PEBBLE),
/// printing progress to stderr when `progress` is set.
pub fn train(cfg: &RunConfig, out_dir: &Path, progress: bool) -> Result<TrainSummary, TrainError> {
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
    let mut pebble = Pebble::new(cfg, obs_dim, act_dim, device, out_dir)?;
    // Before the first round SAC's reward is the true one (seed steps only matter for PEBBLE:
    // its unsupervised phase replaces the reward), after it the ensemble's.
    let unsup_end = cfg.num_seed_steps + pebble.as_ref().map_or(0, |p| p.cfg.num_unsup_steps);

    let start = Instant::now();
    let mut evals = Vec::new();
    let (mut rows, mut idx) = (BatchRows::default(), Vec::with_capacity(sac_cfg.batch_size));
    let mut obs: Vec<f32> = env.reset(None)?.iter().map(|&x| x as f32).collect();
    let mut qpos: Vec<f32> = env.physics_state().qpos.iter().map(|&x| x as f32).collect();
    let (mut action, mut action32) = (vec![0.0f64; act_dim], vec![0.0f32; act_dim]);
    let (mut episode_return, mut episode) = (0.0, 0u64);
    let mut recent_returns: Vec<f64> = Vec::new();
    let (mut last_critic_loss, mut last_alpha) = (f64::NAN, sac_cfg.init_temperature);
    let mut last_eval: Option<(u64, f64)> = None;
    let mut window = (Instant::now(), 0u64);

    let sample_batch =
        |replay: &ReplayBuffer, rng: &mut ChaCha8Rng, rows: &mut BatchRows, idx: &mut Vec<usize>, column| {
            idx.clear();
            idx.extend((0..sac_cfg.batch_size).map(|_| rng.random_range(0..replay.len())));
            replay.gather(idx, column, rows);
            to_batch(rows, obs_dim, act_dim, device)
        };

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

        match pebble.as_mut() {
            None if step >= cfg.num_seed_steps && !replay.is_empty() => {
                let b = sample_batch(&replay, &mut rng, &mut rows, &mut idx, RewardColumn::True);
                let stats = sac.update(&b, step);
                (last_critic_loss, last_alpha) = (stats.critic_loss, stats.alpha);
            }
            None => {}
            Some(p) if step == unsup_end => {
                // First feedback: then a fresh critic learns the new reward from scratch.
                p.round(step, &mut replay, &recent_returns, spec.episode_len, &mut rng, &mut metrics)?;
                sac.reset_critic();
                for _ in 0..p.cfg.reset_update {
                    let b = sample_batch(&replay, &mut rng, &mut rows, &mut idx, RewardColumn::Predicted);
                    last_critic_loss = sac.update(&b, step).critic_loss;
                }
                p.interact = 0;
            }
            Some(p) if step > unsup_end => {
                if p.labels_left() > 0 && p.interact == p.cfg.num_interact {
                    p.round(step, &mut replay, &recent_returns, spec.episode_len, &mut rng, &mut metrics)?;
                    p.interact = 0;
                }
                let b = sample_batch(&replay, &mut rng, &mut rows, &mut idx, RewardColumn::Predicted);
                let stats = sac.update(&b, step);
                (last_critic_loss, last_alpha) = (stats.critic_loss, stats.alpha);
            }
            Some(p) if step > cfg.num_seed_steps => {
                // Unsupervised pre-training: the reward is the state entropy of the batch.
                let mut b = sample_batch(&replay, &mut rng, &mut rows, &mut idx, RewardColumn::True);
                b.reward =
                    intrinsic_reward(&b.obs, &all_observations(&replay, device), p.cfg.knn_k, &mut p.entropy_stats);
                let stats = sac.update(&b, step);
                (last_critic_loss, last_alpha) = (stats.critic_loss, stats.alpha);
            }
            Some(_) => {}
        }

        let s = env.step(&action)?;
        let next_obs: Vec<f32> = env.obs().iter().map(|&x| x as f32).collect();
        action32.iter_mut().zip(&action).for_each(|(d, &a)| *d = a as f32);
        // Once a reward model exists, new transitions carry its prediction (B-Pref's r_hat at add).
        let predicted_reward =
            pebble.as_ref().filter(|p| p.feedback.rounds > 0).map(|p| p.ens.predict(&obs, &action32)[0]);
        replay
            .push(&Transition {
                obs: &obs,
                action: &action32,
                next_obs: &next_obs,
                true_reward: s.reward as f32,
                terminal: false, // DMC tasks never terminate; time limits bootstrap
                episode_end: s.truncated,
                qpos: &qpos,
                predicted_reward,
            })
            .expect("shapes come from the env's own spec");
        if let Some(p) = pebble.as_mut() {
            p.interact += 1;
        }
        episode_return += s.reward;
        obs = next_obs;
        qpos.clear();
        qpos.extend(env.physics_state().qpos.iter().map(|&x| x as f32));

        if s.truncated {
            let done = step + 1;
            let rate = (done - window.1) as f64 / window.0.elapsed().as_secs_f64();
            window = (Instant::now(), done);
            let labels = pebble.as_ref().map(|p| p.feedback.asked);
            metrics.write(json!({
                "kind": "train_episode", "step": done, "episode": episode, "episode_return": episode_return,
                "steps_per_s": rate, "critic_loss": last_critic_loss, "alpha": last_alpha, "labels": labels,
                "wall_s": start.elapsed().as_secs_f64(),
            }))?;
            if progress {
                let eta = (cfg.num_train_steps - done) as f64 / rate.max(1e-9);
                let eval = last_eval.map_or("-".to_string(), |(st, r)| format!("{r:.1} @{st}"));
                let labels = pebble
                    .as_ref()
                    .map_or(String::new(), |p| format!(" | labels {}/{}", p.feedback.asked, p.cfg.max_feedback));
                eprintln!(
                    "[{}] step {done}/{} ({:.0}%) | {rate:.0} steps/s | episode return {episode_return:.1} | eval {eval}{labels} | ETA {}",
                    cfg.name,
                    cfg.num_train_steps,
                    100.0 * done as f64 / cfg.num_train_steps as f64,
                    fmt_duration(eta)
                );
            }
            recent_returns.push(episode_return);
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
    let (labels, round_steps) = pebble.map_or((0, vec![]), |p| (p.feedback.asked, p.round_steps));
    Ok(TrainSummary {
        steps,
        wall_s: start.elapsed().as_secs_f64(),
        evals,
        labels,
        round_steps,
        out_dir: out_dir.to_path_buf(),
    })
}
