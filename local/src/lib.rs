//! The single-process driver: an environment, the learner core and a scripted teacher in one
//! loop, no transport. Tests and benchmarks use it; the distributed runtime replaces the env
//! stepping with actors and the teacher with a service, over zenoh, and drives the same
//! [`LearnerCore`].
//!
//! Per step, in B-Pref's order: evaluate if due; pick the action (uniform random during the
//! seed steps, else the stochastic policy); a feedback round if due (answered on the spot);
//! one agent update; the environment step; the transition into the core.

use std::path::{Path, PathBuf};
use std::time::Instant;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use reed_common::config::{Algorithm, RewardSource, RunConfig};
use reed_common::policy::Policy;
use reed_envs::{Env, TaskName};
use reed_learner::core::{CoreError, EnvDims, LearnerCore};
use reed_learner::metrics::fmt_duration;
use reed_learner::profile::Phase;
use reed_learner::replay::Transition;
use reed_learner::sac::Sac;

#[derive(Debug, thiserror::Error)]
pub enum LocalError {
    #[error(transparent)]
    Core(#[from] CoreError),
    #[error("environment: {0}")]
    Env(#[from] reed_envs::EnvError),
    #[error("config: `pebble.teacher`: {0}")]
    Teacher(#[from] reed_teacher::TeacherError),
    #[error("writing {path}: {source}")]
    Write { path: PathBuf, source: std::io::Error },
    #[error("resuming a PPO run is not supported yet: start it again")]
    PpoResume,
}

/// An evaluation: the mean true return over its episodes, and for tasks with a success
/// condition the fraction of episodes that met it at some step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Evaluation {
    pub mean_return: f64,
    pub success_rate: Option<f64>,
}

/// `episodes` episodes acting with `act` (observation → action).
fn evaluate_with(
    env: &mut dyn Env,
    episodes: usize,
    mut act: impl FnMut(&[f32], &mut [f64]),
) -> Result<Evaluation, LocalError> {
    let (mut total, mut successes, mut has_success) = (0.0, 0usize, false);
    let mut obs32 = Vec::new();
    let mut action = vec![0.0; env.spec().action_dim()];
    for _ in 0..episodes {
        env.reset(None)?;
        let mut success = false;
        loop {
            obs32.clear();
            obs32.extend(env.obs().iter().map(|&x| x as f32));
            act(&obs32, &mut action);
            let step = env.step(&action)?;
            total += step.reward;
            has_success |= step.success.is_some();
            success |= step.success == Some(true);
            if step.truncated {
                break;
            }
        }
        successes += usize::from(success);
    }
    let n = episodes as f64;
    Ok(Evaluation { mean_return: total / n, success_rate: has_success.then_some(successes as f64 / n) })
}

/// `episodes` episodes of SAC's deterministic (tanh-mean) policy.
pub fn evaluate(sac: &Sac, env: &mut dyn Env, episodes: usize) -> Result<Evaluation, LocalError> {
    evaluate_with(env, episodes, |obs, action| {
        for (a, x) in action.iter_mut().zip(sac.act(obs, false)) {
            *a = x as f64;
        }
    })
}

/// What a finished run reports.
#[derive(Debug, Clone)]
pub struct TrainSummary {
    pub steps: u64,
    pub wall_s: f64,
    /// `(step, mean eval return)`, in order.
    pub evals: Vec<(u64, f64)>,
    /// Labels answered (PEBBLE), and the steps at which feedback rounds began.
    pub labels: usize,
    pub round_steps: Vec<u64>,
    pub out_dir: PathBuf,
    /// Where the wall time went, by phase (a markdown table; SAC runs).
    pub profile: Option<String>,
}

/// Trains as `cfg` says — SAC on the true reward, or PEBBLE (+REED) with the config's scripted
/// teacher — writing `out_dir/{config.toml, metrics.jsonl, actor.safetensors}` (and
/// `labels.log`), printing a progress line per episode to stderr when `progress` is set.
///
/// A seed makes one run, step for step (`tests/seeded_runs.rs`), as long as no other run
/// goes on in the same process at the same time: libtorch's generator is process-global.
pub fn train(cfg: &RunConfig, out_dir: &Path, progress: bool) -> Result<TrainSummary, LocalError> {
    train_from(cfg, out_dir, progress, false)
}

/// How often a SAC run checkpoints (at its next evaluation after this long).
pub const CHECKPOINT_EVERY: std::time::Duration = std::time::Duration::from_secs(120);

/// [`train`] from the checkpoint a stopped SAC run left in `out_dir/checkpoint/` (written at
/// the first evaluation and then at most every [`CHECKPOINT_EVERY`]). The run goes on from the checkpoint's step with a fresh episode
/// on a stream of its own, so the interrupted episode is never cut into segments; metrics
/// and labels append to the files the run began.
pub fn resume(cfg: &RunConfig, out_dir: &Path, progress: bool) -> Result<TrainSummary, LocalError> {
    train_from(cfg, out_dir, progress, true)
}

fn train_from(cfg: &RunConfig, out_dir: &Path, progress: bool, resuming: bool) -> Result<TrainSummary, LocalError> {
    if cfg.algorithm == Algorithm::Ppo {
        if resuming {
            return Err(LocalError::PpoResume);
        }
        return train_ppo(cfg, out_dir, progress);
    }
    let task: TaskName = cfg.task.parse()?;
    let mut env = reed_envs::make(task, cfg.seed)?;
    let mut eval_env = reed_envs::make(task, cfg.seed.wrapping_add(10_000))?;
    let spec = env.spec().clone();
    let dims =
        EnvDims { obs_dim: spec.obs_dim, act_dim: spec.action_dim(), qpos_dim: spec.nq, episode_len: spec.episode_len };
    // The scripted teacher answers again: labels after the checkpoint are asked afresh.
    let mut core = if resuming {
        LearnerCore::resume_discarding_later_labels(cfg, dims, out_dir)?
    } else {
        LearnerCore::new(cfg, dims, out_dir)?
    };
    let start = core.step();
    let stream = start as u32;
    if resuming {
        env = reed_envs::make(task, cfg.seed ^ (start as u32))?;
    }
    let mut teacher = scripted_teacher(cfg)?;
    // Uniform random actions of the seed steps come from their own stream.
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed as u64 ^ 0x5eed ^ start);

    let mut evals = Vec::new();
    let mut obs: Vec<f32> = env.reset(None)?.iter().map(|&x| x as f32).collect();
    let mut qpos: Vec<f32> = env.physics_state().qpos.iter().map(|&x| x as f32).collect();
    let (mut action, mut action32) = (vec![0.0f64; dims.act_dim], vec![0.0f32; dims.act_dim]);
    let mut last_eval: Option<(u64, f64)> = None;
    let mut window = (std::time::Instant::now(), 0u64);
    let mut last_checkpoint: Option<std::time::Instant> = None;

    for step in start..cfg.num_train_steps {
        if step > start && step % cfg.eval_frequency == 0 {
            let t0 = Instant::now();
            let e = evaluate(core.sac().expect("a SAC run"), eval_env.as_mut(), cfg.num_eval_episodes)?;
            core.profile.add(Phase::Evaluation, t0.elapsed());
            let r = e.mean_return;
            core.record_eval(step, r, e.success_rate)?;
            evals.push((step, r));
            last_eval = Some((step, r));
            // At an evaluation, at most every CHECKPOINT_EVERY: a paper-scale replay buffer is
            // hundreds of MB to write.
            if last_checkpoint.is_none_or(|t| t.elapsed() >= CHECKPOINT_EVERY) {
                let t0 = Instant::now();
                core.checkpoint(out_dir)?;
                core.profile.add(Phase::Checkpoint, t0.elapsed());
                last_checkpoint = Some(std::time::Instant::now());
            }
        }
        if core.policy_acts() {
            let t0 = Instant::now();
            for (a, x) in action.iter_mut().zip(core.sac().expect("a SAC run").act(&obs, true)) {
                *a = x as f64;
            }
            core.profile.add(Phase::Act, t0.elapsed());
        } else {
            for (i, a) in action.iter_mut().enumerate() {
                *a = rng.random_range(spec.action_low[i]..spec.action_high[i]);
            }
        }
        answer_due_round(&mut core, &mut teacher)?;
        core.update();

        let s = core.profile.time(Phase::Env, || env.step(&action))?;
        let next_obs: Vec<f32> = env.obs().iter().map(|&x| x as f32).collect();
        action32.iter_mut().zip(&action).for_each(|(d, &a)| *d = a as f32);
        core.push(
            stream,
            &Transition {
                obs: &obs,
                action: &action32,
                next_obs: &next_obs,
                true_reward: s.reward as f32,
                terminal: false, // DMC tasks never terminate; time limits bootstrap
                episode_end: s.truncated,
                qpos: &qpos,
                predicted_reward: None,
            },
        )?;
        obs = next_obs;
        if s.truncated {
            if progress {
                progress_line(cfg, &core, step + 1, &mut window, last_eval);
            }
            obs = core.profile.time(Phase::Env, || env.reset(None))?.iter().map(|&x| x as f32).collect();
        }
        qpos.clear();
        qpos.extend(env.physics_state().qpos.iter().map(|&x| x as f32));
    }
    let t0 = Instant::now();
    let e = evaluate(core.sac().expect("a SAC run"), eval_env.as_mut(), cfg.num_eval_episodes)?;
    core.profile.add(Phase::Evaluation, t0.elapsed());
    let (r, steps) = (e.mean_return, cfg.num_train_steps);
    core.record_eval(steps, r, e.success_rate)?;
    evals.push((steps, r));
    let path = out_dir.join("actor.safetensors");
    std::fs::write(&path, core.actor_weights()).map_err(|source| LocalError::Write { path, source })?;
    core.save_reward_model(out_dir)?;
    // Finished: what a resume would need is not needed any more.
    let _ = std::fs::remove_dir_all(out_dir.join("checkpoint"));
    let profile = core.record_profile()?;
    Ok(TrainSummary {
        steps,
        wall_s: core.wall_s(),
        evals,
        labels: core.labels().map_or(0, |l| l.0),
        round_steps: core.round_steps().to_vec(),
        out_dir: out_dir.to_path_buf(),
        profile: Some(profile),
    })
}

/// The in-process scripted teacher, whether it uses B-Pref's ε² thresholds, and its kind's
/// name (each label's provenance).
type Teacher = Option<(reed_teacher::ScriptedTeacher, bool, String)>;

/// One progress line on stderr: steps, steps/s since the last line (`window`), the last
/// episode's return, the last evaluation, labels used and the ETA.
fn progress_line(
    cfg: &RunConfig,
    core: &LearnerCore,
    done: u64,
    window: &mut (std::time::Instant, u64),
    last_eval: Option<(u64, f64)>,
) {
    let rate = (done - window.1) as f64 / window.0.elapsed().as_secs_f64().max(1e-9);
    *window = (std::time::Instant::now(), done);
    let eta = core.eta_s(cfg.num_train_steps);
    let eval = last_eval.map_or("-".to_string(), |(st, r)| format!("{r:.1} @{st}"));
    let labels = core.labels().map_or(String::new(), |(used, max)| format!(" | labels {used}/{max}"));
    eprintln!(
        "[{}] step {done}/{} ({:.0}%) | {rate:.0} steps/s | episode return {:.1} | eval {eval}{labels} | ETA {}",
        cfg.name,
        cfg.num_train_steps,
        100.0 * done as f64 / cfg.num_train_steps as f64,
        core.last_episode().unwrap_or(f64::NAN),
        fmt_duration(eta)
    );
}

fn scripted_teacher(cfg: &RunConfig) -> Result<Teacher, LocalError> {
    Ok(match (&cfg.reward, &cfg.pebble) {
        (RewardSource::Learned, Some(p)) => {
            let kind: reed_teacher::TeacherKind = p.teacher.parse()?;
            Some((reed_teacher::ScriptedTeacher::new(kind, cfg.seed as u64 + 7), p.bpref_eps_squared, kind.name()))
        }
        _ => None,
    })
}

/// A feedback round if one is due, answered on the spot by the scripted teacher.
fn answer_due_round(core: &mut LearnerCore, teacher: &mut Teacher) -> Result<(), LocalError> {
    if let Some(query) = core.due_round()? {
        let (t, eps_squared, name) = teacher.as_mut().expect("rounds happen only with a teacher");
        let labels = core.profile.time(Phase::Teacher, || t.answer(&query, *eps_squared))?;
        core.answer(query.id, &labels, name)?;
    }
    Ok(())
}

/// `episodes` episodes of a policy's mean action (the actors' code path).
pub fn evaluate_policy(policy: &Policy, env: &mut dyn Env, episodes: usize) -> Result<Evaluation, LocalError> {
    let mut a32 = vec![0.0f32; env.spec().action_dim()];
    evaluate_with(env, episodes, |obs, action| {
        policy.act(obs, None, &mut a32).expect("the policy fits the task");
        action.iter_mut().zip(&a32).for_each(|(d, &s)| *d = s as f64);
    })
}

/// A standard normal draw (Box–Muller).
fn normal(rng: &mut ChaCha8Rng) -> f32 {
    let u1: f64 = 1.0 - rng.random::<f64>();
    let u2: f64 = rng.random();
    ((-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()) as f32
}

/// PPO / PrefPPO in one process: `n_envs` envs stepped `rollout` steps each with the round's
/// policy (the same pure-Rust forward pass actors run), then one PPO update; feedback rounds
/// answered on the spot; evaluation every `eval_frequency` steps.
fn train_ppo(cfg: &RunConfig, out_dir: &Path, progress: bool) -> Result<TrainSummary, LocalError> {
    let task: TaskName = cfg.task.parse()?;
    let mut eval_env = reed_envs::make(task, cfg.seed.wrapping_add(10_000))?;
    let spec = eval_env.spec().clone();
    let dims =
        EnvDims { obs_dim: spec.obs_dim, act_dim: spec.action_dim(), qpos_dim: spec.nq, episode_len: spec.episode_len };
    let mut core = LearnerCore::new(cfg, dims, out_dir)?;
    let (n_envs, rollout) = {
        let p = core.ppo_config().expect("a PPO run");
        (p.n_envs, p.rollout)
    };
    let mut teacher = scripted_teacher(cfg)?;
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed as u64 ^ 0x9907);
    let (od, ad) = (dims.obs_dim, dims.act_dim);
    let mut envs = Vec::with_capacity(n_envs);
    let mut obs = Vec::with_capacity(n_envs * od);
    let mut qpos = Vec::with_capacity(n_envs * dims.qpos_dim);
    for i in 0..n_envs {
        let mut env = reed_envs::make(task, cfg.seed.wrapping_add(i as u32))?;
        obs.extend(env.reset(None)?.iter().map(|&x| x as f32));
        qpos.extend(env.physics_state().qpos.iter().map(|&x| x as f32));
        envs.push(env);
    }
    let (mut draw, mut noise, mut action64) = (vec![0.0f32; n_envs * ad], vec![0.0f32; n_envs * ad], vec![0.0f64; ad]);
    let mut evals = Vec::new();
    let mut last_eval: Option<(u64, f64)> = None;
    let mut window = (std::time::Instant::now(), 0u64);
    let mut last_line = std::time::Instant::now();
    let policy_of = |core: &LearnerCore| Policy::from_safetensors(&core.actor_weights()).expect("PPO weights");

    'run: while !core.done() {
        let policy = policy_of(&core);
        for _ in 0..rollout {
            noise.iter_mut().for_each(|e| *e = normal(&mut rng));
            policy.draw(&obs, Some(&noise), &mut draw).expect("the policy fits the task");
            for (i, env) in envs.iter_mut().enumerate() {
                let step = core.step();
                if step > 0 && step % cfg.eval_frequency == 0 {
                    let e = evaluate_policy(&policy, eval_env.as_mut(), cfg.num_eval_episodes)?;
                    let r = e.mean_return;
                    core.record_eval(step, r, e.success_rate)?;
                    evals.push((step, r));
                    last_eval = Some((step, r));
                }
                answer_due_round(&mut core, &mut teacher)?;
                let sample = &draw[i * ad..][..ad];
                let action32: Vec<f32> = sample.iter().map(|x| x.clamp(-1.0, 1.0)).collect();
                action64.iter_mut().zip(&action32).for_each(|(d, &a)| *d = a as f64);
                let s = env.step(&action64)?;
                let next_obs: Vec<f32> = env.obs().iter().map(|&x| x as f32).collect();
                let o = &mut obs[i * od..][..od];
                let q = &mut qpos[i * dims.qpos_dim..][..dims.qpos_dim];
                core.push_drawn(
                    i as u32,
                    &Transition {
                        obs: o,
                        action: &action32,
                        next_obs: &next_obs,
                        true_reward: s.reward as f32,
                        terminal: false, // DMC tasks never terminate; time limits bootstrap
                        episode_end: s.truncated,
                        qpos: q,
                        predicted_reward: None,
                    },
                    Some(sample),
                )?;
                if s.truncated {
                    o.iter_mut().zip(env.reset(None)?).for_each(|(d, &x)| *d = x as f32);
                } else {
                    o.copy_from_slice(&next_obs);
                }
                q.iter_mut().zip(&env.physics_state().qpos).for_each(|(d, &x)| *d = x as f32);
                if core.done() {
                    break 'run;
                }
            }
        }
        core.ppo_update()?;
        if progress && last_line.elapsed().as_secs_f64() >= 5.0 {
            last_line = std::time::Instant::now();
            progress_line(cfg, &core, core.step(), &mut window, last_eval);
        }
    }
    // The steps of a cut-short last round still train the policy that is evaluated.
    core.ppo_update()?;
    let e = evaluate_policy(&policy_of(&core), eval_env.as_mut(), cfg.num_eval_episodes)?;
    let (r, steps) = (e.mean_return, core.step());
    core.record_eval(steps, r, e.success_rate)?;
    evals.push((steps, r));
    let path = out_dir.join("actor.safetensors");
    std::fs::write(&path, core.actor_weights()).map_err(|source| LocalError::Write { path, source })?;
    core.save_reward_model(out_dir)?;
    Ok(TrainSummary {
        steps,
        wall_s: core.wall_s(),
        evals,
        labels: core.labels().map_or(0, |l| l.0),
        round_steps: core.round_steps().to_vec(),
        out_dir: out_dir.to_path_buf(),
        profile: None,
    })
}
