//! The learner's schedule without any transport or environment: transitions come in, SAC
//! updates and feedback rounds happen, queries go out and answers come back. The
//! single-process driver (`reed-local`) and the zenoh learner (`reed-learner serve`) both
//! drive this one type.
//!
//! It follows B-Pref's `train_SAC.py` and `train_PEBBLE.py` step for step. For the `t`-th
//! environment step (`t` = transitions received so far), [`LearnerCore::before_step`] runs
//! what B-Pref runs before `env.step` — an evaluation every `eval_frequency` steps, a feedback
//! round when one is due, the update — asking its driver for what only the driver can do
//! ([`Due`]: evaluate, answer or send a query); then [`LearnerCore::push`] stores the
//! transition. Both drivers are loops over these two calls:
//!
//! 1. `t < num_seed_steps`: nothing (actions are uniform random);
//! 2. SAC on the true reward (`reward = "true"`), or for PEBBLE:
//!    - `(seed, seed + unsup)`: SAC on the k-NN state-entropy reward, normalised by its
//!      running std;
//!    - `t = seed + unsup`: the first feedback round (uniform pairs). When its answer comes
//!      back the buffer is relabelled, the critic reset and `reset_update` updates run;
//!    - every `num_interact` steps after the previous round began, while labels remain:
//!      (REED) → pairs with the configured sampler → teacher → reward training → relabel;
//!    - SAC trains on the predicted reward once the first answer is in.
//!
//! A round's query is out while SAC goes on (a human takes minutes); its answer is applied
//! whenever it arrives, by id, once.

use std::path::Path;
use std::time::Instant;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use reed_common::config::{Algorithm, RewardSource, RunConfig};
use reed_common::runlog::{MetricsLine, PpoRewardSource, files};
use reed_envs::{TaskName, TaskSizes};
use reed_net::wire::TeacherQuery;
use tch::{Device, Tensor};

use crate::metrics::Metrics;
use crate::pebble::{RunningMeanStd, all_observations, intrinsic_reward};
use crate::ppo::{FlatRollout, Ppo, PpoConfig, PpoStats, Rollout, StreamSteps, ppo_config};
use crate::profile::{Phase, Profile};
use crate::replay::{BatchRows, ReplayBuffer, ReplayError, RewardColumn, Transition};
use crate::reward::RewardEnsemble;
use crate::run_dir::{self, RunLock};
use crate::sac::{Batch, Sac, UpdateStats, sac_config};

pub use crate::error::CoreError;
use crate::error::io;

pub mod checkpoint;
mod feedback;

use feedback::Pebble;
pub use feedback::{REWARD_MODEL_FILE, REWARD_MODEL_SAFETENSORS, load_reward_model};

/// `device.kind` as this machine resolves it; `None`: CUDA asked for and not there.
fn resolved_device(cfg: &RunConfig) -> Option<Device> {
    use reed_common::config::DeviceKind;
    match cfg.device.kind {
        DeviceKind::Cpu => Some(Device::Cpu),
        DeviceKind::Cuda if tch::Cuda::is_available() => Some(Device::Cuda(0)),
        DeviceKind::Cuda => None,
        DeviceKind::Auto => Some(Device::cuda_if_available()),
    }
}

/// libtorch's threads (and MKL's, process-wide). A SAC run on the CPU's own steps
/// (`engine = "auto"`) keeps them at one whatever `device.threads` is: its other cores go to
/// SAC's twin critics (`Sac::run_critics_apart`) and REED's task beside SAC (`reed::ahead`),
/// each product there on one MKL thread, so the run is its one-thread run to the bit until
/// the first task beside SAC is joined, at the second round (without REED: to the end), and
/// a two-thread check compares seed with seed. What is left on libtorch (the reward
/// ensemble, the state entropy, relabelling) was no faster on two threads here: 147 s
/// against 144 s, 13 s against 15 s, 4 s against 7 s over a long walker REED run
/// (docs/benchmarks.md, "one run on two cores"). PPO, libtorch's engine and CUDA take all
/// of `device.threads`.
pub(crate) fn libtorch_threads(cfg: &RunConfig, device: Device) -> i32 {
    let own_steps = device == Device::Cpu
        && cfg.device.engine == reed_common::config::Engine::Auto
        && cfg.algorithm == Algorithm::Sac;
    if own_steps { 1 } else { cfg.device.threads as i32 }
}

pub fn device(cfg: &RunConfig) -> Result<Device, CoreError> {
    let device = resolved_device(cfg).ok_or(CoreError::NoCuda)?;
    tch::set_num_threads(libtorch_threads(cfg, device));
    if device == Device::Cpu && cfg.device.threads >= 2 {
        crate::blas::keep_freed_memory();
    }
    if device == Device::Cpu
        && cfg.device.precision == reed_common::config::Precision::Bf16Matmul
        && !crate::blas::native_bf16()
    {
        // A valid run, but one that is slower than in f32, not faster: say so at the start.
        tracing::warn!(
            "device.precision = \"bf16-matmul\" on a CPU without native bfloat16 (AVX512-BF16): its \
             products are emulated and several times slower than f32; use \"f32\" here"
        );
    }
    Ok(device)
}

/// Whether `cfg`'s REED rounds after the first train beside SAC (`reed::ahead`): its device
/// as [`device`] resolves it, without setting anything.
pub(crate) fn spr_runs_ahead(cfg: &RunConfig) -> bool {
    resolved_device(cfg).is_some_and(|d| feedback::spr_runs_ahead(cfg, d))
}

/// The commit the learner was built from (`-dirty`: with uncommitted changes).
pub const BUILD_COMMIT: &str = env!("REED_COMMIT");

// The stamp was taken in this crate's own clone: a build script run for another clone that
// shares the target directory (`build.rs`) would name that clone's commit for this code.
const _: () = assert!(
    same_str(env!("REED_COMMIT_DIR"), env!("CARGO_MANIFEST_DIR")),
    "REED_COMMIT was taken in another clone sharing this target directory: run `cargo clean -p reed-learner` (or give each clone its own target directory) and build again"
);

const fn same_str(a: &str, b: &str) -> bool {
    let (a, b) = (a.as_bytes(), b.as_bytes());
    if a.len() != b.len() {
        return false;
    }
    let mut i = 0;
    while i < a.len() {
        if a[i] != b[i] {
            return false;
        }
        i += 1;
    }
    true
}

/// What [`LearnerCore::before_step`] asks of its driver, in B-Pref's order.
#[derive(Debug)]
pub enum Due {
    /// Evaluate the current policy as of this step.
    Eval(u64),
    /// A feedback round's query, to answer or send.
    Query(TeacherQuery),
}

/// Whether a step goes on to its update, or waits (the driver holds it for a query's labels).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Proceed {
    Update,
    Hold,
}

/// Where the run stands, for progress lines and metrics.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Progress {
    pub step: u64,
    pub labels: Option<(usize, usize)>,
    pub critic_loss: f64,
    pub alpha: f64,
}

/// What trains the policy.
enum Agent {
    Sac(Box<Sac>),
    Ppo(Box<PpoAgent>),
}

struct PpoAgent {
    ppo: Ppo,
    /// The open round's steps.
    rollout: Rollout,
    updates: u64,
}

/// The core's own state (the components hold theirs): one value, so a checkpoint writes
/// `&self.state` where it lies and a resume moves the decoded value in.
#[derive(Clone, serde::Serialize, serde::Deserialize)]
pub(super) struct RunState {
    /// Transitions received: the index of the next environment step.
    step: u64,
    /// The step at which the first answer reset the critic.
    reset_at: Option<u64>,
    critic_loss: f64,
    alpha: f64,
    /// The running return of each stream's open episode.
    episode_returns: std::collections::BTreeMap<u32, f64>,
    recent_returns: Vec<f64>,
    episodes: u64,
    rng: ChaCha8Rng,
    replay: ReplayBuffer,
}

pub struct LearnerCore {
    cfg: RunConfig,
    task: TaskName,
    dims: TaskSizes,
    device: Device,
    agent: Agent,
    /// The counters, draws and data a checkpoint writes whole and a resume moves back in.
    state: RunState,
    pebble: Option<Pebble>,
    /// `reward = "model"`: another run's reward model, frozen.
    frozen: Option<RewardEnsemble>,
    metrics: Metrics,
    unsup_end: u64,
    /// The step whose evaluation [`LearnerCore::before_step`] last asked for (or that was
    /// done before a resume): asked once per step, however often the step is begun.
    evaluated: Option<u64>,
    rows: BatchRows,
    idx: Vec<usize>,
    /// Streams whose open episode is not whole: found to be two joined ones (see
    /// `push_drawn`), or with steps lost before it ([`LearnerCore::break_stream`]); their
    /// steps up to the next end make no episode. Not in checkpoints: a resumed stream starts
    /// afresh.
    spliced: std::collections::BTreeSet<u32>,
    /// Each stream's open episode under the learned reward: Σ r̂ and the steps summed (none
    /// while no reward model exists). Not in checkpoints: an episode resumed mid-way has no
    /// predicted return, rather than a partial one.
    predicted_returns: std::collections::BTreeMap<u32, (f64, usize)>,
    /// The last actor update's loss and policy entropy (B-Pref logs both).
    actor_loss: Option<f64>,
    entropy: Option<f64>,
    start: Instant,
    window: (Instant, u64),
    /// Where the wall time goes, by phase (the driver adds its own: env, act, evaluation).
    pub profile: Profile,
    /// The step of the last checkpoint this process wrote or resumed from (a diverged run
    /// names it).
    pub(crate) checkpointed: std::cell::Cell<Option<u64>>,
    /// No second learner writes this run's directory while this one lives.
    _lock: RunLock,
}

impl LearnerCore {
    /// Writes `out_dir/config.toml` and opens `metrics.jsonl` (and `labels.log` for PEBBLE).
    /// A directory that holds a run already (its metrics or a checkpoint) is refused: a fresh
    /// start there would truncate that run's record.
    pub fn new(cfg: &RunConfig, dims: TaskSizes, out_dir: &Path) -> Result<LearnerCore, CoreError> {
        let lock = RunLock::acquire(out_dir)?;
        let found = run_dir::previous_run(out_dir);
        if !found.is_empty() {
            return Err(CoreError::RunExists { dir: out_dir.to_path_buf(), what: found.join(", ") });
        }
        Self::build(cfg, dims, out_dir, lock, false)
    }

    fn build(
        cfg: &RunConfig,
        dims: TaskSizes,
        out_dir: &Path,
        lock: RunLock,
        resuming: bool,
    ) -> Result<LearnerCore, CoreError> {
        let task = cfg.task;
        refuse_unrunnable(cfg, dims, resuming)?;
        let capacity = cfg.replay_rows();
        let device = device(cfg)?;
        tch::manual_seed(cfg.seed as i64);
        let sac_cfg = sac_config(cfg, task, dims.obs_dim, dims.act_dim);
        let mut agent = match cfg.algorithm {
            Algorithm::Sac => Agent::Sac(Box::new(Sac::new(sac_cfg.clone(), device))),
            Algorithm::Ppo => Agent::Ppo(Box::new(PpoAgent {
                ppo: Ppo::new(ppo_config(cfg, task, dims.obs_dim, dims.act_dim), device),
                rollout: Rollout::default(),
                updates: 0,
            })),
        };
        // The actor file names its task (`reed_common::policy::ActorHeader`).
        match &mut agent {
            Agent::Sac(sac) => {
                sac.set_task(task.as_str(), BUILD_COMMIT);
                // Two cores or more: the twin critics on two threads (the same bits as one).
                sac.run_critics_apart(cfg.device.threads >= 2);
            }
            Agent::Ppo(p) => p.ppo.set_task(task.as_str(), BUILD_COMMIT),
        }
        std::fs::create_dir_all(out_dir).map_err(io(format!("creating {}", out_dir.display())))?;
        pin_task_file(cfg, out_dir, resuming)?;
        std::fs::write(out_dir.join(files::CONFIG), cfg.to_toml()).map_err(io("writing config.toml"))?;
        let path = out_dir.join(files::METRICS);
        let mut metrics = if resuming { Metrics::append(&path)? } else { Metrics::create(&path)? };
        // Which code made this run (and, after a resume, which code went on with it).
        let (commit, name, device_name) = (BUILD_COMMIT.to_string(), cfg.name.clone(), Some(format!("{device:?}")));
        metrics.write(&if resuming {
            MetricsLine::ResumeBuild { commit, name, device: device_name }
        } else {
            MetricsLine::Start { commit, name, device: device_name }
        })?;
        if !resuming {
            // TensorBoard's text and HParams views of the run: every default filled in.
            metrics.run_config(&crate::resolve::resolved(cfg, task, dims.obs_dim, dims.act_dim).to_toml())?;
        }
        let pebble = Pebble::new(cfg, task, dims, device, out_dir, resuming)?;
        let frozen = match (&cfg.reward, &cfg.reward_model) {
            (RewardSource::Model, Some(dir)) => Some(load_reward_model(dir, task, dims, device)?),
            _ => None,
        };
        // Before the first round SAC's reward is the true one (seed steps only matter for
        // PEBBLE: its unsupervised phase replaces the reward), after it the ensemble's.
        let unsup_end = cfg.seed_steps() + pebble.as_ref().map_or(0, |p| p.cfg.num_unsup_steps);
        Ok(LearnerCore {
            cfg: cfg.clone(),
            task,
            dims,
            device,
            idx: Vec::with_capacity(sac_cfg.batch_size),
            agent,
            state: RunState {
                step: 0,
                reset_at: None,
                critic_loss: f64::NAN,
                alpha: sac_cfg.init_temperature,
                episode_returns: Default::default(),
                recent_returns: Vec::new(),
                episodes: 0,
                rng: ChaCha8Rng::seed_from_u64(cfg.seed as u64),
                replay: ReplayBuffer::new(capacity, dims.obs_dim, dims.act_dim, dims.nq),
            },
            pebble,
            frozen,
            metrics,
            unsup_end,
            evaluated: None,
            rows: BatchRows::default(),
            spliced: Default::default(),
            predicted_returns: Default::default(),
            actor_loss: None,
            entropy: None,
            start: Instant::now(),
            window: (Instant::now(), 0),
            profile: Profile::default(),
            checkpointed: std::cell::Cell::new(None),
            _lock: lock,
        })
    }

    pub fn config(&self) -> &RunConfig {
        &self.cfg
    }
    pub fn task(&self) -> TaskName {
        self.task
    }
    pub fn dims(&self) -> TaskSizes {
        self.dims
    }
    pub fn step(&self) -> u64 {
        self.state.step
    }
    pub fn done(&self) -> bool {
        self.state.step >= self.cfg.num_train_steps
    }
    /// The SAC agent (`None` in a PPO run).
    pub fn sac(&self) -> Option<&Sac> {
        match &self.agent {
            Agent::Sac(s) => Some(s),
            Agent::Ppo(_) => None,
        }
    }
    /// PPO's settings (`None` in a SAC run).
    pub fn ppo_config(&self) -> Option<&PpoConfig> {
        match &self.agent {
            Agent::Sac(_) => None,
            Agent::Ppo(p) => Some(&p.ppo.cfg),
        }
    }
    /// Steps in the open PPO round's rollout.
    pub fn rollout_len(&self) -> usize {
        match &self.agent {
            Agent::Sac(_) => 0,
            Agent::Ppo(p) => p.rollout.len(),
        }
    }
    pub fn wall_s(&self) -> f64 {
        self.start.elapsed().as_secs_f64()
    }
    /// The next step's action comes from the policy (not uniform random).
    pub fn policy_acts(&self) -> bool {
        self.state.step >= self.cfg.seed_steps()
    }
    /// The reward model's r̂(s, a) once it has been trained.
    pub fn predicted_reward(&self, obs: &[f32], action: &[f32]) -> Option<f32> {
        let ens =
            self.pebble.as_ref().filter(|p| p.feedback.labels.rounds > 0).map(|p| &p.ens).or(self.frozen.as_ref());
        ens.map(|e| e.predict(obs, action)[0])
    }
    pub fn progress(&self) -> Progress {
        Progress {
            step: self.state.step,
            labels: self.pebble.as_ref().map(|p| (p.feedback.labels.asked, p.cfg.max_feedback)),
            critic_loss: self.state.critic_loss,
            alpha: self.state.alpha,
        }
    }
    /// Labels answered so far and the budget.
    pub fn labels(&self) -> Option<(usize, usize)> {
        self.progress().labels
    }
    /// Steps at which feedback rounds began.
    pub fn round_steps(&self) -> &[u64] {
        self.pebble.as_ref().map_or(&[], |p| &p.round.round_steps)
    }
    /// REED's task for the coming round beside SAC (`reed::ahead`), if one is in flight.
    pub fn spr_beside(&self) -> Option<crate::reed::ahead::TaskView> {
        self.reed().and_then(|r| r.ahead_view())
    }
    /// Seconds this process's rounds have waited for that task to finish (inside their SPR
    /// time).
    pub fn spr_waited_s(&self) -> f64 {
        self.reed().map_or(0.0, |r| r.ahead_waited().as_secs_f64())
    }
    fn reed(&self) -> Option<&crate::reed::Reed> {
        self.pebble.as_ref().and_then(|p| p.reed.as_ref())
    }
    /// The query out with the teacher, if any (to resend it).
    pub fn pending_query(&self) -> Option<&TeacherQuery> {
        self.pebble.as_ref().and_then(|p| p.round.pending_query.as_ref())
    }
    pub fn metrics(&mut self) -> &mut Metrics {
        &mut self.metrics
    }

    fn batch(&mut self, column: RewardColumn) -> Batch {
        self.idx.clear();
        let n = self.state.replay.len();
        let bs = self.idx.capacity();
        for _ in 0..bs {
            self.idx.push(self.state.rng.random_range(0..n));
        }
        self.state.replay.gather(&self.idx, column, &mut self.rows);
        let rows = &self.rows;
        let m = rows.reward.len() as i64;
        let t = |v: &[f32], d: usize| Tensor::from_slice(v).view([m, d as i64]).to_device(self.device);
        Batch {
            obs: t(&rows.obs, self.dims.obs_dim),
            action: t(&rows.action, self.dims.act_dim),
            reward: t(&rows.reward, 1),
            next_obs: t(&rows.next_obs, self.dims.obs_dim),
            not_done: t(&rows.not_terminal, 1),
        }
    }

    fn sac_update(&mut self, column: RewardColumn) -> Result<(), CoreError> {
        let b = self.batch(column);
        let Agent::Sac(sac) = &mut self.agent else { return Ok(()) };
        let stats = sac.update(&b, self.state.step);
        self.sac_stats(&stats, "the SAC update")
    }

    /// Keeps a SAC update's numbers, or stops the run if one of them is not finite.
    fn sac_stats(&mut self, stats: &UpdateStats, phase: &'static str) -> Result<(), CoreError> {
        (self.state.critic_loss, self.state.alpha) = (stats.critic_loss, stats.alpha);
        self.actor_loss = stats.actor_loss.or(self.actor_loss);
        self.entropy = stats.entropy.or(self.entropy);
        self.metrics.sac_update(stats);
        self.finite(
            phase,
            &[
                ("the critic loss", Some(stats.critic_loss)),
                ("the actor loss", stats.actor_loss),
                ("the temperature loss", stats.alpha_loss),
                ("the temperature α", Some(stats.alpha)),
            ],
        )
    }

    /// Stops the run at the first of `values` that is not finite: a NaN spreads through every
    /// update after it, and a run that goes on from one reports numbers that mean nothing
    /// (and would checkpoint it over the last good state).
    pub(crate) fn finite(&self, phase: &'static str, values: &[(&str, Option<f64>)]) -> Result<(), CoreError> {
        match values.iter().find_map(|(what, v)| v.filter(|v| !v.is_finite()).map(|v| (what, v))) {
            None => Ok(()),
            Some((what, v)) => Err(self.diverged(phase, format!("{what} is {v}"))),
        }
    }

    pub(crate) fn diverged(&self, phase: &'static str, what: String) -> CoreError {
        let resume = match self.checkpointed.get() {
            Some(step) => format!("the last checkpoint (step {step}) is untouched: `--resume` goes on from it"),
            None => "no checkpoint was written before it".to_string(),
        };
        CoreError::Diverged { step: self.state.step, phase, what, resume }
    }

    /// B-Pref's order before environment step [`LearnerCore::step`] (`train_SAC.py`'s and
    /// `train_PEBBLE.py`'s loop), written once for every driver:
    ///
    /// 1. every `eval_frequency` steps, an evaluation of the current policy
    ///    ([`Due::Eval`]; asked once per step, however often the step is begun);
    /// 2. a feedback round, if one is due ([`Due::Query`]: REED has trained and the pairs are
    ///    chosen); the driver answers it or sends it, and may hold the step
    ///    ([`Proceed::Hold`]) until its labels are in, beginning it again then;
    /// 3. the agent's update ([`LearnerCore::update`]).
    ///
    /// Then the driver pushes the step's transition ([`LearnerCore::push`]). `driver` does
    /// what each [`Due`] asks, the way its process can: `reed-local` evaluates and answers in
    /// process, `reed-learner serve` asks an actor and sends the query to the teacher.
    pub fn before_step<E: From<CoreError>>(
        &mut self,
        mut driver: impl FnMut(&mut LearnerCore, Due) -> Result<Proceed, E>,
    ) -> Result<Proceed, E> {
        let step = self.state.step;
        if self.evaluation_due() {
            self.evaluated = Some(step);
            if driver(self, Due::Eval(step))? == Proceed::Hold {
                return Ok(Proceed::Hold);
            }
        }
        if let Some(query) = self.due_round()?
            && driver(self, Due::Query(query))? == Proceed::Hold
        {
            return Ok(Proceed::Hold);
        }
        self.update()?;
        Ok(Proceed::Update)
    }

    /// The evaluation at the current step is done already (`reed-local` evaluates, then
    /// checkpoints: a run resumed from that checkpoint does not evaluate the step again).
    pub fn evaluated_here(&mut self) {
        self.evaluated = Some(self.state.step);
    }

    /// Whether [`LearnerCore::before_step`] evaluates at this step (one not yet done).
    pub fn evaluation_due(&self) -> bool {
        let step = self.state.step;
        step > 0 && step.is_multiple_of(self.cfg.eval_frequency) && self.evaluated != Some(step)
    }

    /// The agent update B-Pref runs before the `step()`-th environment step (SAC; PPO updates
    /// once per round, [`LearnerCore::ppo_update`]).
    pub fn update(&mut self) -> Result<(), CoreError> {
        let step = self.state.step;
        let seed_steps = self.cfg.seed_steps();
        if matches!(self.agent, Agent::Ppo(_))
            || step < seed_steps
            || self.state.replay.is_empty()
            || self.state.reset_at == Some(step)
        {
            // (After the first answer the critic reset's updates were this step's.)
            return Ok(());
        }
        let t0 = Instant::now();
        let Some(p) = self.pebble.as_ref() else {
            self.sac_update(if self.frozen.is_some() { RewardColumn::Predicted } else { RewardColumn::True })?;
            self.profile.add(Phase::Sac, t0.elapsed());
            return Ok(());
        };
        if p.feedback.labels.rounds > 0 {
            self.sac_update(RewardColumn::Predicted)?;
            self.profile.add(Phase::Sac, t0.elapsed());
        } else if step > seed_steps {
            // Unsupervised pre-training (and its continuation while the first answer is out):
            // the reward is the state entropy of the batch.
            let mut b = self.batch(RewardColumn::True);
            let p = self.pebble.as_mut().expect("checked");
            let all = all_observations(&self.state.replay, self.device);
            b.reward = intrinsic_reward(&b.obs, &all, p.cfg.knn_k, self.cfg.device.engine, &mut p.round.entropy_stats);
            let Agent::Sac(sac) = &mut self.agent else { return Ok(()) };
            let stats = sac.update(&b, step);
            self.sac_stats(&stats, "the unsupervised SAC update (state entropy)")?;
            self.profile.add(Phase::StateEntropy, t0.elapsed());
        }
        Ok(())
    }

    /// PPO's update at the end of a round, on the rollout pushed since the last one: the
    /// reward is the true one (`reward = "true"`), else the k-NN state entropy until the first
    /// answer is in (PrefPPO's unsupervised phase, with `unsup_epochs` passes), then the
    /// reward ensemble's mean prediction. `None` in a SAC run or with an empty rollout.
    pub fn ppo_update(&mut self) -> Result<Option<PpoStats>, CoreError> {
        let Agent::Ppo(agent) = &mut self.agent else { return Ok(None) };
        if agent.rollout.is_empty() {
            return Ok(None);
        }
        let t0 = Instant::now();
        let flat = agent.rollout.flatten();
        agent.rollout.clear();
        let cfg = &agent.ppo.cfg;
        let (rewards, source, epochs) = match self.pebble.as_mut() {
            None => (flat.steps.true_reward.clone(), PpoRewardSource::True, cfg.epochs),
            Some(p) if p.feedback.labels.rounds > 0 => {
                (predicted_rewards(&p.ens, &flat), PpoRewardSource::Predicted, cfg.epochs)
            }
            Some(p) => {
                let all = all_observations(&self.state.replay, self.device);
                let ent = rollout_state_entropy(
                    &flat,
                    &all,
                    p.cfg.knn_k,
                    self.cfg.device.engine,
                    &mut p.round.entropy_stats,
                    self.device,
                );
                (ent, PpoRewardSource::StateEntropy, cfg.unsup_epochs)
            }
        };
        let stats = agent.ppo.update(&flat, &rewards, epochs, &mut self.state.rng);
        agent.updates += 1;
        self.state.critic_loss = stats.value_loss;
        let updates = agent.updates;
        self.finite(
            "the PPO update",
            &[("the policy loss", Some(stats.policy_loss)), ("the value loss", Some(stats.value_loss))],
        )?;
        self.metrics.write(&MetricsLine::PpoUpdate {
            step: self.state.step,
            update: updates,
            samples: stats.samples,
            streams: flat.spans.len(),
            reward: source,
            epochs,
            minibatches: stats.minibatches,
            policy_loss: stats.policy_loss,
            value_loss: stats.value_loss,
            entropy: stats.entropy,
            approx_kl: stats.approx_kl,
            clip_fraction: stats.clip_fraction,
            explained_variance: stats.explained_variance,
            mean_reward: stats.mean_reward,
            update_ms: t0.elapsed().as_secs_f64() * 1e3,
        })?;
        Ok(Some(stats))
    }

    /// Stores the `step()`-th transition, from `stream` (one per env of each actor; episodes
    /// of different streams interleave), and advances the step. Transitions arriving after a
    /// reward model exists carry its prediction (B-Pref's r̂ at insertion).
    pub fn push(&mut self, stream: u32, t: &Transition) -> Result<(), CoreError> {
        self.push_drawn(stream, t, None)
    }

    /// [`LearnerCore::push`] for PPO, with the policy's Gaussian draw behind the action: the
    /// step joins the open round's rollout too.
    pub fn push_drawn(&mut self, stream: u32, t: &Transition, sample: Option<&[f32]>) -> Result<(), CoreError> {
        if let Agent::Ppo(agent) = &mut self.agent {
            let Some(sample) = sample.filter(|s| s.len() == self.dims.act_dim) else {
                return Err(CoreError::Replay(ReplayError::Dim {
                    field: "sample (PPO's Gaussian draw)",
                    want: self.dims.act_dim,
                    got: sample.map_or(0, |s| s.len()),
                }));
            };
            let s: &mut StreamSteps = agent.rollout.streams.entry(stream).or_default();
            s.obs.extend_from_slice(t.obs);
            s.sample.extend_from_slice(sample);
            s.action.extend_from_slice(t.action);
            s.next_obs.extend_from_slice(t.next_obs);
            s.true_reward.push(t.true_reward);
            s.terminal.push(t.terminal);
            s.episode_end.push(t.episode_end);
        }
        let predicted_reward = t.predicted_reward.or_else(|| self.predicted_reward(t.obs, t.action));
        let spliced = self.spliced.contains(&stream);
        // Every episode of every task is `episode_len` steps (a time limit; none terminates
        // early), so an end after fewer has lost its start: the learner took the stream up
        // mid-episode (an actor that went on through a learner's restart), or the actor's env
        // failed and was reset (`actor/src/service.rs::restart_episode`). B-Pref's segments
        // and returns are of whole episodes only.
        let open = self.state.replay.open_len(stream) + 1;
        let short = t.episode_end && !spliced && open < self.dims.episode_len;
        let stored = Transition { predicted_reward, episode_end: t.episode_end && !spliced && !short, ..t.clone() };
        self.state.replay.push_from(stream, &stored)?;
        self.state.step += 1;
        if let Some(p) = self.pebble.as_mut() {
            p.round.interact += 1;
        }
        if short {
            tracing::warn!(
                stream,
                step = self.state.step,
                "an episode ended after {open} of its {} steps (its start is not here: taken up mid-episode, or its env was reset): its steps are kept for SAC but not as an episode",
                self.dims.episode_len
            );
            self.let_go_of_open(stream);
            return Ok(());
        }
        // A stream past `episode_len` without an end has two episodes joined: its env failed
        // mid-episode and the actor reset it after the start had gone out, or steps were lost
        // across an end. Those steps, up to the next end, never make an episode or a return.
        if spliced || (!t.episode_end && self.state.replay.open_len(stream) >= self.dims.episode_len) {
            if self.spliced.insert(stream) {
                tracing::warn!(
                    stream,
                    step = self.state.step,
                    "an episode past {} steps without an end (its env was reset mid-episode): its steps are kept for SAC but not as an episode",
                    self.dims.episode_len
                );
            }
            self.let_go_of_open(stream);
            if t.episode_end {
                self.spliced.remove(&stream);
            }
            return Ok(());
        }
        let episode_return = self.state.episode_returns.entry(stream).or_insert(0.0);
        *episode_return += t.true_reward as f64;
        match predicted_reward {
            Some(r) => {
                let p = self.predicted_returns.entry(stream).or_insert((0.0, 0));
                *p = (p.0 + r as f64, p.1 + 1);
            }
            None => {
                self.predicted_returns.remove(&stream);
            }
        }
        if t.episode_end {
            let episode_return = self.state.episode_returns.remove(&stream).unwrap_or(0.0);
            // Only an episode the model scored from its first step to its last.
            let predicted =
                self.predicted_returns.remove(&stream).filter(|&(_, n)| n == self.dims.episode_len).map(|(r, _)| r);
            let done = self.state.step;
            let rate = (done - self.window.1) as f64 / self.window.0.elapsed().as_secs_f64().max(1e-9);
            self.window = (Instant::now(), done);
            let labels = self.labels().map(|l| l.0);
            self.metrics.write(&MetricsLine::TrainEpisode {
                step: done,
                episode: self.state.episodes,
                episode_return,
                episode_predicted_return: predicted,
                steps_per_s: rate,
                critic_loss: self.state.critic_loss,
                alpha: self.state.alpha,
                actor_loss: self.actor_loss,
                entropy: self.entropy,
                labels,
                wall_s: self.wall_s(),
            })?;
            self.state.recent_returns.push(episode_return);
            self.state.episodes += 1;
        }
        Ok(())
    }

    /// Steps of `stream` were lost in transit (a gap in its actor's batches): its open
    /// episode has a hole, so its steps up to the next end make no episode and no return. A
    /// hole of a whole episode's length would pass the length checks of
    /// [`LearnerCore::push_drawn`]; this does not rely on them.
    pub fn break_stream(&mut self, stream: u32) {
        if self.spliced.insert(stream) {
            tracing::warn!(
                stream,
                step = self.state.step,
                "steps of this stream were lost: its open episode is let go"
            );
        }
        self.let_go_of_open(stream);
    }

    /// `stream`'s open episode will never be one: its rows stay for SAC, its running returns go.
    fn let_go_of_open(&mut self, stream: u32) {
        self.state.replay.abandon_open(stream);
        self.state.episode_returns.remove(&stream);
        self.predicted_returns.remove(&stream);
    }

    /// The last finished training episode's return and the recent steps/s.
    pub fn last_episode(&self) -> Option<f64> {
        self.state.recent_returns.last().copied()
    }

    /// Writes where the run's time went (`"kind": "profile"`) and returns it as a table.
    pub fn record_profile(&mut self) -> Result<String, CoreError> {
        self.metrics.write(&self.profile.metrics_line())?;
        Ok(self.profile.table())
    }

    /// An evaluation's mean true return (and, for tasks with a success condition, the fraction
    /// of episodes that met it).
    pub fn record_eval(&mut self, step: u64, eval_return: f64, success_rate: Option<f64>) -> Result<(), CoreError> {
        let wall_s = self.wall_s();
        self.metrics.write(&MetricsLine::Eval { step, eval_return, success_rate, wall_s })
    }

    /// The policy actors act with, as safetensors bytes (`reed_common::policy::Policy` reads it).
    pub fn actor_weights(&self) -> Vec<u8> {
        match &self.agent {
            Agent::Sac(sac) => sac.actor_weights(),
            Agent::Ppo(p) => p.ppo.policy_weights(),
        }
    }
}

/// The ensemble's mean r̂(s, a) for every row of a rollout.
fn predicted_rewards(ens: &RewardEnsemble, r: &FlatRollout) -> Vec<f32> {
    const CHUNK: usize = 8192;
    let (od, ad) = (r.steps.obs.len() / r.len().max(1), r.steps.action.len() / r.len().max(1));
    let mut out = Vec::with_capacity(r.len());
    for start in (0..r.len()).step_by(CHUNK) {
        let end = (start + CHUNK).min(r.len());
        out.extend(ens.predict(&r.steps.obs[start * od..end * od], &r.steps.action[start * ad..end * ad]));
    }
    out
}

/// PrefPPO's unsupervised reward for every row of a rollout: the k-NN state entropy of its
/// observation among every stored one, normalised by the running std (in row chunks, so the
/// distance matrix stays small).
fn rollout_state_entropy(
    r: &FlatRollout,
    all: &Tensor,
    k: usize,
    engine: reed_common::config::Engine,
    stats: &mut RunningMeanStd,
    device: Device,
) -> Vec<f32> {
    const CHUNK: usize = 1024;
    let od = r.steps.obs.len() / r.len().max(1);
    let mut out = Vec::with_capacity(r.len());
    for start in (0..r.len()).step_by(CHUNK) {
        let end = (start + CHUNK).min(r.len());
        let obs = Tensor::from_slice(&r.steps.obs[start * od..end * od]).view([-1, od as i64]).to_device(device);
        let ent = intrinsic_reward(&obs, all, k, engine, stats);
        out.extend(Vec::<f32>::try_from(ent.to_kind(tch::Kind::Float).view([-1]).to_device(Device::Cpu)).expect("f32"));
    }
    out
}

/// A run that cannot run is refused at its start, by the field to change: segments longer than
/// an episode (none could be cut), a replay buffer larger than the memory (refused by name, not
/// by the allocator aborting; a resume checks before it decodes, `resume_with`), a PEBBLE run
/// that ends before its first round.
/// A task-file run keeps its task as it began in `runs/NAME/task/` (the spec, its model and
/// their identity): the run directory says what it learned, and a resume on a task file
/// edited since is refused (it would step another task under the same name).
fn pin_task_file(cfg: &RunConfig, out_dir: &Path, resuming: bool) -> Result<(), CoreError> {
    let Some(file) = cfg.task.file() else { return Ok(()) };
    let info = reed_envs::TaskInfo::of(cfg.task)?;
    let dir = out_dir.join(files::TASK_COPY);
    let pinned = dir.join(files::TASK_IDENTITY);
    if resuming && pinned.exists() {
        let was = std::fs::read_to_string(&pinned).map_err(io(format!("reading {}", pinned.display())))?;
        if was.trim() != info.identity {
            return Err(CoreError::Config {
                field: "task",
                reason: format!(
                    "{} changed since this run began (it was {}, it is {}): put back the files in {} to resume, \
                     or start a new run on the new task",
                    file.path(),
                    was.trim(),
                    info.identity,
                    dir.display()
                ),
            });
        }
        return Ok(());
    }
    std::fs::create_dir_all(&dir).map_err(io(format!("creating {}", dir.display())))?;
    for from in &info.files {
        let name = from.file_name().map(|n| dir.join(n)).unwrap_or_else(|| dir.join("model"));
        std::fs::copy(from, &name).map_err(io(format!("copying {} into {}", from.display(), dir.display())))?;
    }
    std::fs::write(&pinned, format!("{}\n", info.identity)).map_err(io(format!("writing {}", pinned.display())))?;
    Ok(())
}

fn refuse_unrunnable(cfg: &RunConfig, dims: TaskSizes, resuming: bool) -> Result<(), CoreError> {
    let task = cfg.task;
    if cfg.reward == reed_common::config::RewardSource::True
        && task.file().is_some()
        && !reed_envs::TaskInfo::of(task)?.has_reward
    {
        return Err(CoreError::Config {
            field: "reward",
            reason: format!(
                "{task} has no [reward]: a run on the task's own reward would learn from zeros (give the \
                 task file a [reward], or learn one from people: a [pebble] section)"
            ),
        });
    }
    if let Some(p) = &cfg.pebble
        && p.segment > dims.episode_len
    {
        // Segments come from whole episodes: a longer one could never be cut, and the
        // run would end with no label asked.
        return Err(CoreError::Config {
            field: "pebble.segment",
            reason: format!("{} steps, longer than {task}'s {}-step episodes", p.segment, dims.episode_len),
        });
    }
    // The replay buffer is allocated whole: one that cannot fit is refused by name here,
    // not by the allocator aborting the process. (A checkpoint writes the buffer from
    // where it lies and a resume decodes it from the file as it reads: neither needs a
    // second copy. A resume has its buffer decoded by now, so it checks nothing here:
    // `resume_with` checks before reading.)
    let capacity = cfg.replay_rows();
    let need = replay_bytes(capacity, dims);
    if let Some(have) = available_memory().filter(|_| !resuming)
        && need > have
    {
        let field = if cfg.replay_capacity.is_some() { "replay_capacity" } else { "num_train_steps" };
        return Err(CoreError::Config {
            field,
            reason: format!(
                "a replay buffer of {capacity} transitions needs {:.1} GB; this machine has {:.1} GB available",
                need as f64 / 1e9,
                have as f64 / 1e9
            ),
        });
    }
    if let Some(p) = &cfg.pebble {
        // The first round needs its unsupervised phase done and one whole episode.
        let first = (cfg.seed_steps() + p.num_unsup_steps).max(dims.episode_len as u64);
        if cfg.num_train_steps <= first {
            return Err(CoreError::Config {
                field: "num_train_steps",
                reason: format!(
                    "{} steps ask for no label: the first feedback round can come only after step {first} \
                     (num_seed_steps + pebble.num_unsup_steps, and one whole {}-step episode of {task})",
                    cfg.num_train_steps, dims.episode_len
                ),
            });
        }
    }
    Ok(())
}

/// The bytes a replay buffer of `capacity` rows of a task of `dims` takes.
pub(crate) fn replay_bytes(capacity: usize, dims: TaskSizes) -> u64 {
    let row_bytes = 4 * (2 * dims.obs_dim + dims.act_dim + dims.nq + 3);
    capacity.saturating_mul(row_bytes) as u64
}

/// `MemAvailable` of `/proc/meminfo`, in bytes (None where there is no such file).
pub(crate) fn available_memory() -> Option<u64> {
    let info = std::fs::read_to_string("/proc/meminfo").ok()?;
    let kb: u64 = info
        .lines()
        .find_map(|l| l.strip_prefix("MemAvailable:"))?
        .trim()
        .trim_end_matches("kB")
        .trim()
        .parse()
        .ok()?;
    Some(kb * 1024)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_segment_longer_than_an_episode_is_refused() {
        let dims = TaskSizes { obs_dim: 17, act_dim: 6, nq: 9, episode_len: 1000 };
        let cfg = "tiny/cheetah-run/pebble/50/oracle".parse::<reed_common::presets::Preset>().unwrap().config();
        let cfg = cfg.with_overrides(&["pebble.segment=1001".into()]).unwrap();
        let dir = std::env::temp_dir().join(format!("reed-core-segment-{}", std::process::id()));
        let err = LearnerCore::new(&cfg, dims, &dir).err().expect("refused").to_string();
        assert!(err.contains("`pebble.segment`") && err.contains("1000-step episodes"), "{err}");
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn a_replay_buffer_larger_than_the_memory_is_refused_by_name() {
        let dims = TaskSizes { obs_dim: 17, act_dim: 6, nq: 9, episode_len: 1000 };
        let cfg = "tiny/cheetah-run/sac".parse::<reed_common::presets::Preset>().unwrap().config();
        let cfg = cfg.with_overrides(&["replay_capacity=900000000".into()]).unwrap();
        let dir = std::env::temp_dir().join(format!("reed-core-memory-{}", std::process::id()));
        let err = LearnerCore::new(&cfg, dims, &dir).err().expect("refused").to_string();
        assert!(err.contains("`replay_capacity`") && err.contains("GB available"), "{err}");
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn a_pebble_run_too_short_for_one_round_is_refused_at_start() {
        let dims = TaskSizes { obs_dim: 17, act_dim: 6, nq: 9, episode_len: 1000 };
        let cfg = "tiny/cheetah-run/pebble/50/oracle".parse::<reed_common::presets::Preset>().unwrap().config();
        let cfg = cfg.with_overrides(&["num_train_steps=100".into()]).unwrap();
        let dir = std::env::temp_dir().join(format!("reed-core-short-{}", std::process::id()));
        let err = LearnerCore::new(&cfg, dims, &dir).err().expect("refused").to_string();
        assert!(err.contains("`num_train_steps`") && err.contains("ask for no label"), "{err}");
        std::fs::remove_dir_all(&dir).ok();
    }

    /// A NaN in the critic (what 1e30 observations or a rate of 1e300 made) stops the run at
    /// the update that meets it, naming the step, the phase and the checkpoint to go on from;
    /// no checkpoint is written from the diverged networks, and the last one resumes.
    #[test]
    fn a_diverged_update_stops_the_run_and_leaves_the_last_checkpoint_whole() {
        let (mut core, dir) = ten_step_core("diverged");
        let seed = core.cfg.seed_steps();
        for t in 0..seed + 10 {
            push_step(&mut core, 0, 1.0, t % 10 == 9);
        }
        core.update().unwrap();
        core.checkpoint(&dir).unwrap();
        let at = core.step();
        let Agent::Sac(sac) = &mut core.agent else { unreachable!() };
        tch::no_grad(|| {
            for (_, mut t) in sac.critic_vs.variables() {
                let _ = t.fill_(f64::NAN);
            }
        });
        let err = core.update().expect_err("diverged").to_string();
        assert_eq!(
            err,
            format!(
                "training diverged at step {at}, in the SAC update: the critic loss is NaN; \
                 the last checkpoint (step {at}) is untouched: `--resume` goes on from it"
            )
        );
        let err = core.checkpoint(&dir).expect_err("not written").to_string();
        assert!(err.contains("in checkpointing: parameter `") && err.contains("not finite"), "{err}");
        let cfg = core.cfg.clone();
        drop(core);
        let resumed = LearnerCore::resume(
            &cfg,
            TaskSizes { obs_dim: 2, act_dim: 1, nq: 1, episode_len: 10 },
            &dir,
            Default::default(),
        )
        .expect("the last checkpoint resumes");
        assert_eq!(resumed.step(), at);
        let Agent::Sac(sac) = &resumed.agent else { unreachable!() };
        for (name, t) in sac.critic_vs.variables() {
            assert_eq!(t.isfinite().all().int64_value(&[]), 1, "{name}");
        }
        std::fs::remove_dir_all(&dir).ok();
    }

    /// T10 of the turn-3 audit: deleting a checkpoint's MANIFEST turned its verification off.
    #[test]
    fn a_checkpoint_without_its_manifest_resumes_only_when_told_to() {
        let (mut core, dir) = ten_step_core("unverified");
        for t in 0..20 {
            push_step(&mut core, 0, 1.0, t % 10 == 9);
        }
        core.checkpoint(&dir).unwrap();
        let cfg = core.cfg.clone();
        drop(core);
        std::fs::remove_file(dir.join("checkpoint").join("MANIFEST")).unwrap();
        let dims = TaskSizes { obs_dim: 2, act_dim: 1, nq: 1, episode_len: 10 };
        let err = LearnerCore::resume(&cfg, dims, &dir, checkpoint::Unverified::Refuse).err().expect("refused");
        let err = err.to_string();
        assert!(err.contains("no MANIFEST") && err.contains("--accept-unverified"), "{err}");
        let core = LearnerCore::resume(&cfg, dims, &dir, checkpoint::Unverified::Accept).expect("told to");
        assert_eq!(core.step(), 20);
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn two_episodes_joined_by_a_reset_mid_episode_make_no_episode_and_no_return() {
        let (mut core, dir) = ten_step_core("spliced");
        // Stream 1: 4 steps of an episode whose env failed, then a whole new one (10 steps).
        for t in 0..14 {
            push_step(&mut core, 1, 1.0, t == 13);
        }
        // Stream 2: one whole episode.
        for t in 0..10 {
            push_step(&mut core, 2, 1.0, t == 9);
        }
        assert_eq!(core.state.replay.episodes().len(), 1, "only stream 2's episode is whole");
        assert_eq!(core.state.replay.episodes().next().unwrap().len, 10);
        assert_eq!(core.state.recent_returns, [10.0], "no return is reported for the joined steps");
        // After the end, stream 1 is whole again.
        for t in 0..10 {
            push_step(&mut core, 1, 1.0, t == 9);
        }
        assert_eq!((core.state.replay.episodes().len(), core.state.recent_returns.len()), (2, 2));
        std::fs::remove_dir_all(&dir).ok();
    }

    /// A core of 10-step episodes (SAC, tiny preset) in a fresh scratch directory.
    fn ten_step_core(dir: &str) -> (LearnerCore, std::path::PathBuf) {
        let dims = TaskSizes { obs_dim: 2, act_dim: 1, nq: 1, episode_len: 10 };
        let cfg = "tiny/cheetah-run/sac".parse::<reed_common::presets::Preset>().unwrap().config();
        let dir = std::env::temp_dir().join(format!("reed-core-{dir}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        (LearnerCore::new(&cfg, dims, &dir).unwrap(), dir)
    }

    /// One step of `stream` with reward `r`, ending its episode if `end`.
    fn push_step(core: &mut LearnerCore, stream: u32, r: f32, end: bool) {
        let t = Transition {
            obs: &[0.0, 0.0],
            action: &[0.0],
            next_obs: &[0.0, 0.0],
            true_reward: r,
            terminal: false,
            episode_end: end,
            qpos: &[0.0],
            predicted_reward: None,
        };
        core.push(stream, &t).unwrap();
    }

    #[test]
    fn an_episode_that_ends_short_of_its_length_makes_no_episode_and_no_return() {
        // A learner that takes up an actor's stream 4 steps into an episode (the actor went on
        // through the learner's restart) sees it end after 6.
        let (mut core, dir) = ten_step_core("short");
        for t in 0..6 {
            push_step(&mut core, 0, 1.0, t == 5);
        }
        assert_eq!(core.state.replay.episodes().len(), 0, "6 steps of a 10-step episode are not an episode");
        assert!(core.state.recent_returns.is_empty(), "no return for them: {:?}", core.state.recent_returns);
        assert_eq!(core.state.replay.len(), 6, "their rows stay for SAC");
        for t in 0..10 {
            push_step(&mut core, 0, 2.0, t == 9);
        }
        assert_eq!(core.state.replay.episodes().len(), 1);
        assert_eq!(core.state.recent_returns, [20.0], "the next episode is whole, with a return of its own");
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn a_stream_that_lost_steps_makes_no_episode_until_its_next_end() {
        // 4 steps of episode A, then (lost) A's last 6 and B's first 4, then B's last 6: the
        // stream shows 10 steps and an end, the right length for the wrong steps.
        let (mut core, dir) = ten_step_core("broken");
        for _ in 0..4 {
            push_step(&mut core, 0, 1.0, false);
        }
        core.break_stream(0);
        for t in 0..6 {
            push_step(&mut core, 0, 3.0, t == 5);
        }
        assert_eq!(core.state.replay.episodes().len(), 0, "A's start and B's end are not an episode");
        assert!(core.state.recent_returns.is_empty(), "{:?}", core.state.recent_returns);
        for t in 0..10 {
            push_step(&mut core, 0, 2.0, t == 9);
        }
        assert_eq!((core.state.replay.episodes().len(), &core.state.recent_returns[..]), (1, &[20.0][..]));
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn a_resumed_core_takes_a_new_episode_on_a_stream_whose_episode_the_checkpoint_left_open() {
        // The learner service numbers its actors' streams from 0 again after a resume: the
        // first actor back gets stream 0, which the checkpoint left 4 steps into an episode.
        let (mut core, dir) = ten_step_core("resume-open");
        for t in 0..14 {
            push_step(&mut core, 0, 1.0, t == 9);
        }
        assert_eq!((core.state.replay.episodes().len(), core.state.replay.open_len(0)), (1, 4));
        core.checkpoint(&dir).unwrap();
        let (cfg, dims) = (core.config().clone(), core.dims());
        drop(core);
        let mut core = LearnerCore::resume(&cfg, dims, &dir, Default::default()).unwrap();
        assert_eq!(core.state.replay.open_len(0), 0, "the checkpoint's open episode is let go");
        for t in 0..10 {
            push_step(&mut core, 0, 2.0, t == 9);
        }
        // Before, the 4 old steps and the new 10 were one 14-step stream: no episode at all.
        assert_eq!(core.state.replay.episodes().len(), 2, "the new episode is whole");
        assert_eq!(core.state.replay.episodes().last().unwrap().len, 10);
        assert_eq!(core.state.recent_returns.last(), Some(&20.0), "its return is its own steps'");
        std::fs::remove_dir_all(&dir).ok();
    }
}
