//! The single-process driver: an environment, the learner core and a scripted teacher in one
//! loop, no transport. Tests and benchmarks use it; the distributed runtime replaces the env
//! stepping with actors and the teacher with a service, over zenoh, and drives the same
//! [`LearnerCore`].
//!
//! Per step, in B-Pref's order: evaluate if due; pick the action (uniform random during the
//! seed steps, else the stochastic policy); a feedback round if due (answered on the spot);
//! one agent update; the environment step; the transition into the core.

#![forbid(unsafe_code)]

use std::path::{Path, PathBuf};
use std::time::Instant;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use reed_common::config::{Algorithm, RewardSource, RunConfig};
use reed_common::fmt_duration;
use reed_common::policy::Policy;
use reed_common::runlog::files;
use reed_envs::Env;
use reed_learner::core::checkpoint::Unverified;
use reed_learner::core::{CoreError, Due, LearnerCore, Proceed};
use reed_learner::eta::{Evaluations, RunEta};
use reed_learner::profile::Phase;
use reed_learner::replay::Transition;
use reed_learner::sac::Sac;
use reed_net::wire::TeacherQuery;

#[derive(Debug, thiserror::Error)]
pub enum LocalError {
    #[error(transparent)]
    Core(#[from] CoreError),
    #[error("environment: {0}")]
    Env(#[from] reed_envs::EnvError),
    #[error("teacher: {0}")]
    Teacher(#[from] reed_teacher::TeacherError),
    #[error("writing {path}: {source}")]
    Write { path: PathBuf, source: std::io::Error },
    #[error("resuming a PPO run is not supported yet: start it again")]
    PpoResume,
    /// Not a failure: the run stopped where it was asked to, checkpoint written.
    #[error("stopped at step {step} ({why}): its checkpoint is written; `--resume` goes on from it")]
    Stopped { step: u64, why: &'static str },
}

/// When a SAC run stops before its end, resumably: at a step (`reed-local train --stop-at`),
/// or when a signal asks (SIGTERM from Slurm before a time limit or at a requeue). It writes
/// its checkpoint where a run's checkpoints always are, before the step's round and update,
/// and returns [`LocalError::Stopped`]; at an evaluation step, after that evaluation, as the
/// periodic checkpoints are ([`LearnerCore::evaluated_here`] on resume relies on it). So a
/// run stopped at step S and resumed is the run resumed from a periodic checkpoint at S.
#[derive(Debug, Clone)]
pub struct Stop {
    pub at_step: Option<u64>,
    pub signal: reed_common::stop::StopSignal,
}

impl Default for Stop {
    fn default() -> Stop {
        Stop { at_step: None, signal: reed_common::stop::StopSignal::never() }
    }
}

impl Stop {
    /// Why the run stops before `step`, if it does.
    fn due(&self, step: u64) -> Option<&'static str> {
        if self.signal.raised() {
            Some("a signal asked")
        } else if self.at_step.is_some_and(|s| step >= s) {
            Some("--stop-at")
        } else {
            None
        }
    }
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
    train_from(cfg, out_dir, progress, None, &Stop::default())
}

/// How often a SAC run checkpoints (at its next evaluation after this long).
pub const CHECKPOINT_EVERY: std::time::Duration = std::time::Duration::from_secs(120);

/// [`train`] from the checkpoint a stopped SAC run left in `out_dir/checkpoint/` (written at
/// the first evaluation and then at most every [`CHECKPOINT_EVERY`]). The run goes on from the checkpoint's step with a fresh episode
/// on a stream of its own, so the interrupted episode is never cut into segments; metrics
/// and labels append to the files the run began.
pub fn resume(
    cfg: &RunConfig,
    out_dir: &Path,
    progress: bool,
    unverified: Unverified,
) -> Result<TrainSummary, LocalError> {
    train_from(cfg, out_dir, progress, Some(unverified), &Stop::default())
}

/// [`train`] (`resuming: None`) or [`resume`], stopping early, resumably, as `stop` says (a
/// PPO run cannot resume: it runs to its end).
pub fn train_from(
    cfg: &RunConfig,
    out_dir: &Path,
    progress: bool,
    resuming: Option<Unverified>,
    stop: &Stop,
) -> Result<TrainSummary, LocalError> {
    if progress {
        // The core's own lines (a round's long SPR or reward training, warnings) go with the
        // progress lines.
        reed_common::init_logging();
    }
    if cfg.algorithm == Algorithm::Ppo {
        if resuming.is_some() {
            return Err(LocalError::PpoResume);
        }
        return train_ppo(cfg, out_dir, progress);
    }
    let mut run = SacRun::open(cfg, out_dir, resuming, progress)?;
    while !run.core.done() {
        // (At an evaluation step, `before_step` stops after the evaluation.)
        if let Some(why) = stop.due(run.core.step()).filter(|_| !run.core.evaluation_due()) {
            return Err(stop_here(&mut run.core, out_dir, why));
        }
        // The action first: the update `before_step` runs changes the actor.
        run.act();
        run.before_step(stop)?;
        run.env_step()?;
    }
    let e = run.evaluate()?;
    finish(run.core, out_dir, run.evals, e, true)
}

/// A SAC (PEBBLE, REED) run in one process: the training env and its open episode, the
/// evaluation env, the core, the scripted teacher and what has been evaluated.
struct SacRun<'a> {
    cfg: &'a RunConfig,
    out_dir: &'a Path,
    core: LearnerCore,
    env: Box<dyn Env + Send>,
    eval_env: Box<dyn Env + Send>,
    spec: reed_envs::EnvSpec,
    teacher: Teacher,
    /// The seed steps' uniform random actions (a stream of their own).
    rng: ChaCha8Rng,
    /// The replay stream: a resumed run's first fresh episode is on a stream of its own.
    stream: u32,
    obs: Vec<f32>,
    qpos: Vec<f32>,
    action: Vec<f64>,
    /// The action as the replay stores it (reused every step).
    action32: Vec<f32>,
    evals: Vec<(u64, f64)>,
    /// Progress lines on stderr (and long evaluations announced).
    progress: bool,
    window: (Instant, u64),
    eta: RunEta,
    /// The last evaluation's seconds: the next one's expected duration.
    last_evaluation_s: Option<f64>,
    last_checkpoint: Option<Instant>,
}

impl<'a> SacRun<'a> {
    fn open(
        cfg: &'a RunConfig,
        out_dir: &'a Path,
        resuming: Option<Unverified>,
        progress: bool,
    ) -> Result<SacRun<'a>, LocalError> {
        let task = cfg.task;
        let dims = reed_envs::TaskInfo::of(task)?.sizes;
        // The scripted teacher answers again: labels after the checkpoint are asked afresh.
        let mut core = match resuming {
            Some(unverified) => LearnerCore::resume_discarding_later_labels(cfg, dims, out_dir, unverified)?,
            None => LearnerCore::new(cfg, dims, out_dir)?,
        };
        let resuming = resuming.is_some();
        let start = core.step();
        if resuming {
            // The checkpoint was written right after its step's evaluation.
            core.evaluated_here();
        }
        let mut env = reed_envs::make(task, if resuming { cfg.seed ^ (start as u32) } else { cfg.seed })?;
        let obs = f32s(env.reset(None)?);
        let qpos = f32s(&env.physics_state().qpos);
        Ok(SacRun {
            cfg,
            out_dir,
            spec: env.spec().clone(),
            env,
            eval_env: reed_envs::make(task, cfg.seed.wrapping_add(10_000))?,
            teacher: scripted_teacher(cfg)?,
            rng: ChaCha8Rng::seed_from_u64(cfg.seed as u64 ^ 0x5eed ^ start),
            stream: start as u32,
            obs,
            qpos,
            action: vec![0.0; dims.act_dim],
            action32: vec![0.0; dims.act_dim],
            evals: Vec::new(),
            progress,
            window: (Instant::now(), 0),
            // Evaluations run here, between steps: their time is the run's.
            eta: RunEta::new(&core, Evaluations::InProcess).recording(out_dir),
            last_evaluation_s: None,
            last_checkpoint: None,
            core,
        })
    }

    /// The policy's sample, or a uniform random action in the seed steps.
    fn act(&mut self) {
        if self.core.policy_acts() {
            let t0 = Instant::now();
            for (a, x) in self.action.iter_mut().zip(self.core.sac().expect("a SAC run").act(&self.obs, true)) {
                *a = x as f64;
            }
            self.core.profile.add(Phase::Act, t0.elapsed());
        } else {
            for (i, a) in self.action.iter_mut().enumerate() {
                *a = self.rng.random_range(self.spec.action_low[i]..self.spec.action_high[i]);
            }
        }
    }

    /// The current policy's evaluation episodes, timed.
    fn evaluate(&mut self) -> Result<Evaluation, LocalError> {
        let announce = self.progress.then_some((self.cfg, &mut self.last_evaluation_s));
        timed_evaluation(&mut self.core, self.eval_env.as_mut(), self.cfg.num_eval_episodes, announce)
    }

    /// The core's order before the step: an evaluation here (then a checkpoint, at most every
    /// [`CHECKPOINT_EVERY`]: a paper-scale replay buffer is hundreds of MB to write), a round
    /// answered by the scripted teacher, the update.
    fn before_step(&mut self, stop: &Stop) -> Result<(), LocalError> {
        let (cfg, out_dir, progress) = (self.cfg, self.out_dir, self.progress);
        let (eval_env, evals, teacher, last_checkpoint, last_evaluation_s) = (
            &mut self.eval_env,
            &mut self.evals,
            &mut self.teacher,
            &mut self.last_checkpoint,
            &mut self.last_evaluation_s,
        );
        self.core.before_step(|core, due| -> Result<Proceed, LocalError> {
            match due {
                Due::Eval(step) => {
                    let announce = progress.then_some((cfg, &mut *last_evaluation_s));
                    let e = timed_evaluation(core, eval_env.as_mut(), cfg.num_eval_episodes, announce)?;
                    core.record_eval(step, e.mean_return, e.success_rate)?;
                    evals.push((step, e.mean_return));
                    if let Some(why) = stop.due(step) {
                        return Err(stop_here(core, out_dir, why));
                    }
                    if last_checkpoint.is_none_or(|t| t.elapsed() >= CHECKPOINT_EVERY) {
                        let t0 = Instant::now();
                        core.checkpoint(out_dir)?;
                        core.profile.add(Phase::Checkpoint, t0.elapsed());
                        *last_checkpoint = Some(Instant::now());
                    }
                }
                Due::Query(query) => answer(core, teacher, query)?,
            }
            Ok(Proceed::Update)
        })?;
        Ok(())
    }

    /// The env's step with the chosen action, pushed; at an episode's end a progress line
    /// and a reset.
    fn env_step(&mut self) -> Result<(), LocalError> {
        let (env, core) = (&mut self.env, &mut self.core);
        let s = core.profile.time(Phase::Env, || env.step(&self.action))?;
        let next_obs = f32s(self.env.obs());
        self.action32.iter_mut().zip(&self.action).for_each(|(d, &a)| *d = a as f32);
        self.core.push(
            self.stream,
            &Transition {
                obs: &self.obs,
                action: &self.action32,
                next_obs: &next_obs,
                true_reward: s.reward as f32,
                terminal: false, // DMC tasks never terminate; time limits bootstrap
                episode_end: s.truncated,
                qpos: &self.qpos,
                predicted_reward: None,
            },
        )?;
        self.obs = next_obs;
        if self.progress {
            // (So no measured interval mixes two kinds of steps' costs.)
            self.eta.at_step(&self.core, 0.0);
        }
        if s.truncated {
            if self.progress {
                let last_eval = self.evals.last().copied();
                progress_line(self.cfg, &self.core, &mut self.eta, &mut self.window, last_eval);
            }
            let (env, core) = (&mut self.env, &mut self.core);
            self.obs = f32s(core.profile.time(Phase::Env, || env.reset(None))?);
        }
        self.qpos.clear();
        self.qpos.extend(self.env.physics_state().qpos.iter().map(|&x| x as f32));
        Ok(())
    }
}

/// [`Stop`]'s end of a run: its checkpoint, timed; the error that says so (or the
/// checkpoint's own).
fn stop_here(core: &mut LearnerCore, out_dir: &Path, why: &'static str) -> LocalError {
    let t0 = Instant::now();
    if let Err(e) = core.checkpoint(out_dir) {
        return e.into();
    }
    core.profile.add(Phase::Checkpoint, t0.elapsed());
    LocalError::Stopped { step: core.step(), why }
}

/// An evaluation expected to take this long (as the last one did) is announced when it
/// starts, and any that took this long when it ends: the run makes no step meanwhile.
const ANNOUNCE_AFTER: std::time::Duration = std::time::Duration::from_secs(5);

/// `episodes` episodes of the core's SAC policy, their time added to the profile. With
/// `announce` (the run's config and the last evaluation's seconds), a long one says so.
fn timed_evaluation(
    core: &mut LearnerCore,
    env: &mut dyn Env,
    episodes: usize,
    announce: Option<(&RunConfig, &mut Option<f64>)>,
) -> Result<Evaluation, LocalError> {
    let t0 = Instant::now();
    let long = ANNOUNCE_AFTER.as_secs_f64();
    if let Some((cfg, Some(last_s))) = &announce
        && *last_s >= long
    {
        let step = core.step();
        eprintln!("[{}] step {step}: evaluating {episodes} episodes (~{})", cfg.name, fmt_duration(*last_s));
    }
    let e = evaluate(core.sac().expect("a SAC run"), env, episodes)?;
    let took = t0.elapsed();
    core.profile.add(Phase::Evaluation, took);
    if let Some((cfg, last_s)) = announce {
        if took.as_secs_f64() >= long || last_s.is_some_and(|s| s >= long) {
            let (step, took) = (core.step(), fmt_duration(took.as_secs_f64()));
            eprintln!("[{}] step {step}: evaluated in {took}: return {:.1}", cfg.name, e.mean_return);
        }
        *last_s = Some(took.as_secs_f64());
    }
    Ok(e)
}

fn f32s(x: &[f64]) -> Vec<f32> {
    x.iter().map(|&v| v as f32).collect()
}

/// The end of a run, SAC's or PPO's: the final evaluation `e` recorded as the last step's,
/// the final policy and reward model written, the checkpoint (done with) removed, and
/// (`profile`) where the time went.
fn finish(
    mut core: LearnerCore,
    out_dir: &Path,
    mut evals: Vec<(u64, f64)>,
    e: Evaluation,
    profile: bool,
) -> Result<TrainSummary, LocalError> {
    let steps = core.step();
    core.record_eval(steps, e.mean_return, e.success_rate)?;
    evals.push((steps, e.mean_return));
    let path = out_dir.join(files::ACTOR_WEIGHTS);
    std::fs::write(&path, core.actor_weights()).map_err(|source| LocalError::Write { path, source })?;
    core.save_reward_model(out_dir)?;
    // Finished: what a resume would need is not needed any more, nor the estimate of the
    // time left.
    let _ = std::fs::remove_dir_all(out_dir.join(files::CHECKPOINT));
    let _ = std::fs::remove_file(out_dir.join(files::ETA));
    let profile = if profile { Some(core.record_profile()?) } else { None };
    Ok(TrainSummary {
        steps,
        wall_s: core.wall_s(),
        evals,
        labels: core.labels().map_or(0, |l| l.0),
        round_steps: core.round_steps().to_vec(),
        out_dir: out_dir.to_path_buf(),
        profile,
    })
}

/// The in-process scripted teacher, whether it uses B-Pref's ε² thresholds, and its kind's
/// name (each label's provenance).
type Teacher = Option<(reed_teacher::ScriptedTeacher, bool, String)>;

/// One progress line on stderr: steps, steps/s since the last line (`window`), the last
/// episode's return, the last evaluation, labels used and the ETA: the time the run's
/// remaining steps, rounds and evaluations take at the costs measured so far ([`RunEta`]).
fn progress_line(
    cfg: &RunConfig,
    core: &LearnerCore,
    eta: &mut RunEta,
    window: &mut (std::time::Instant, u64),
    last_eval: Option<(u64, f64)>,
) {
    let done = core.step();
    let rate = (done - window.1) as f64 / window.0.elapsed().as_secs_f64().max(1e-9);
    *window = (std::time::Instant::now(), done);
    // reed-local never waits: everything it does is the run's work.
    eta.observe(core, 0.0);
    let eta = eta.estimate(core).map_or("-".to_string(), fmt_duration);
    let eval = last_eval.map_or("-".to_string(), |(st, r)| format!("{r:.1} @{st}"));
    let labels = core.labels().map_or(String::new(), |(used, max)| format!(" | labels {used}/{max}"));
    eprintln!(
        "[{}] step {done}/{} ({:.0}%) | {rate:.0} steps/s | episode return {:.1} | eval {eval}{labels} | ETA {eta}",
        cfg.name,
        cfg.num_train_steps,
        100.0 * done as f64 / cfg.num_train_steps as f64,
        core.last_episode().unwrap_or(f64::NAN),
    );
}

fn scripted_teacher(cfg: &RunConfig) -> Result<Teacher, LocalError> {
    Ok(match (&cfg.reward, &cfg.pebble) {
        (RewardSource::Learned, Some(p)) => {
            reed_teacher::ScriptedTeacher::can_label(cfg.task)?;
            let kind = p.teacher;
            Some((
                reed_teacher::ScriptedTeacher::new(kind, cfg.seed as u64 + 7),
                p.bpref_eps_squared,
                kind.name().to_string(),
            ))
        }
        _ => None,
    })
}

/// A feedback round's query, answered on the spot by the scripted teacher.
fn answer(core: &mut LearnerCore, teacher: &mut Teacher, query: TeacherQuery) -> Result<(), LocalError> {
    let (t, eps_squared, name) = teacher.as_mut().expect("rounds happen only with a teacher");
    let labels = core.profile.time(Phase::Teacher, || t.answer(&query, *eps_squared))?;
    core.answer(query.id, &labels, name)?;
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

/// PPO / PrefPPO in one process: `n_envs` envs stepped `rollout` steps each with the round's
/// policy (the same pure-Rust forward pass actors run), then one PPO update; feedback rounds
/// answered on the spot; evaluation every `eval_frequency` steps.
fn train_ppo(cfg: &RunConfig, out_dir: &Path, progress: bool) -> Result<TrainSummary, LocalError> {
    let mut run = PpoRun::open(cfg, out_dir, progress)?;
    while !run.core.done() {
        run.round()?;
        if run.core.done() {
            break;
        }
        run.core.ppo_update()?;
        run.progress();
    }
    // The steps of a cut-short last round still train the policy that is evaluated.
    run.core.ppo_update()?;
    let e = evaluate_policy(&run.policy(), run.eval_env.as_mut(), cfg.num_eval_episodes)?;
    finish(run.core, out_dir, run.evals, e, false)
}

/// A PPO (PrefPPO) run in one process: its envs and their open episodes, the evaluation env,
/// the core, the scripted teacher and what has been evaluated — [`SacRun`]'s shape, stepping
/// every env once per step of a round.
struct PpoRun<'a> {
    cfg: &'a RunConfig,
    core: LearnerCore,
    envs: Vec<Box<dyn Env + Send>>,
    eval_env: Box<dyn Env + Send>,
    sizes: reed_envs::TaskSizes,
    teacher: Teacher,
    /// The policy's Gaussian noise.
    rng: ChaCha8Rng,
    /// Every env's observation and `qpos`, and the round's policy's draw and noise for each.
    obs: Vec<f32>,
    qpos: Vec<f32>,
    draw: Vec<f32>,
    noise: Vec<f32>,
    /// One env's action as the env takes it.
    action64: Vec<f64>,
    evals: Vec<(u64, f64)>,
    progress: bool,
    window: (Instant, u64),
    eta: RunEta,
    last_line: Instant,
}

impl<'a> PpoRun<'a> {
    fn open(cfg: &'a RunConfig, out_dir: &Path, progress: bool) -> Result<PpoRun<'a>, LocalError> {
        let task = cfg.task;
        let eval_env = reed_envs::make(task, cfg.seed.wrapping_add(10_000))?;
        let sizes = reed_envs::TaskInfo::of(task)?.sizes;
        let core = LearnerCore::new(cfg, sizes, out_dir)?;
        let n_envs = core.ppo_config().expect("a PPO run").n_envs;
        let mut envs = Vec::with_capacity(n_envs);
        let mut obs = Vec::with_capacity(n_envs * sizes.obs_dim);
        let mut qpos = Vec::with_capacity(n_envs * sizes.nq);
        for i in 0..n_envs {
            let mut env = reed_envs::make(task, cfg.seed.wrapping_add(i as u32))?;
            obs.extend(env.reset(None)?.iter().map(|&x| x as f32));
            qpos.extend(env.physics_state().qpos.iter().map(|&x| x as f32));
            envs.push(env);
        }
        let ad = sizes.act_dim;
        Ok(PpoRun {
            cfg,
            teacher: scripted_teacher(cfg)?,
            rng: ChaCha8Rng::seed_from_u64(cfg.seed as u64 ^ 0x9907),
            draw: vec![0.0; n_envs * ad],
            noise: vec![0.0; n_envs * ad],
            action64: vec![0.0; ad],
            evals: Vec::new(),
            progress,
            window: (Instant::now(), 0),
            eta: RunEta::new(&core, Evaluations::InProcess).recording(out_dir),
            last_line: Instant::now(),
            envs,
            eval_env,
            sizes,
            obs,
            qpos,
            core,
        })
    }

    /// The policy the core's weights make (the actors' forward pass).
    fn policy(&self) -> Policy {
        Policy::from_safetensors(&self.core.actor_weights()).expect("PPO weights")
    }

    /// One round's rollout: every env `rollout` steps with the round's policy, each step in
    /// the core's order; it stops where the run ends.
    fn round(&mut self) -> Result<(), LocalError> {
        let policy = self.policy();
        let rollout = self.core.ppo_config().expect("a PPO run").rollout;
        for _ in 0..rollout {
            self.noise.iter_mut().for_each(|e| *e = reed_common::policy::standard_normal(&mut self.rng));
            policy.draw(&self.obs, Some(&self.noise), &mut self.draw).expect("the policy fits the task");
            for i in 0..self.envs.len() {
                self.before_step(&policy)?;
                self.env_step(i)?;
                if self.core.done() {
                    return Ok(());
                }
            }
        }
        Ok(())
    }

    /// The core's order before the step: an evaluation of the round's policy here, a round
    /// answered by the scripted teacher. (PPO's update is `ppo_update`, once a round:
    /// `before_step` runs none.)
    fn before_step(&mut self, policy: &Policy) -> Result<(), LocalError> {
        let (cfg, eval_env, evals, teacher) = (self.cfg, &mut self.eval_env, &mut self.evals, &mut self.teacher);
        self.core.before_step(|core, due| -> Result<Proceed, LocalError> {
            match due {
                Due::Eval(step) => {
                    let e = evaluate_policy(policy, eval_env.as_mut(), cfg.num_eval_episodes)?;
                    core.record_eval(step, e.mean_return, e.success_rate)?;
                    evals.push((step, e.mean_return));
                }
                Due::Query(query) => answer(core, teacher, query)?,
            }
            Ok(Proceed::Update)
        })?;
        Ok(())
    }

    /// Env `i`'s step with its draw (clipped), pushed with the draw; at an episode's end a reset.
    fn env_step(&mut self, i: usize) -> Result<(), LocalError> {
        let (od, ad, nq) = (self.sizes.obs_dim, self.sizes.act_dim, self.sizes.nq);
        let env = &mut self.envs[i];
        let sample = &self.draw[i * ad..][..ad];
        let action32: Vec<f32> = sample.iter().map(|x| x.clamp(-1.0, 1.0)).collect();
        self.action64.iter_mut().zip(&action32).for_each(|(d, &a)| *d = a as f64);
        let s = env.step(&self.action64)?;
        let next_obs: Vec<f32> = env.obs().iter().map(|&x| x as f32).collect();
        let o = &mut self.obs[i * od..][..od];
        let q = &mut self.qpos[i * nq..][..nq];
        self.core.push_drawn(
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
        Ok(())
    }

    /// A progress line at most every 5 s (after a round's update).
    fn progress(&mut self) {
        if self.progress && self.last_line.elapsed().as_secs_f64() >= 5.0 {
            self.last_line = Instant::now();
            progress_line(self.cfg, &self.core, &mut self.eta, &mut self.window, self.evals.last().copied());
        }
    }
}
