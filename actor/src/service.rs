//! The actor role over zenoh: N environments stepped with the newest policy it has, transition
//! batches out, pacing credits and evaluation requests in.
//!
//! Joining: it announces itself on `join` (again every second until the learner grants
//! credits) and asks the learner's `policy` queryable for the newest weights, so an actor that
//! starts late or restarts acts with the current policy at once. Until any policy exists it
//! acts uniformly at random (the seed steps). It never steps past its credit: the learner
//! grants `received + window`, so it runs at most `window` steps ahead of the updates.
//!
//! PPO: credit comes a round at a time (`envs × rollout` steps) with the policy version those
//! steps must use; the actor fetches that policy if it has not arrived, sends each step's
//! Gaussian draw with the clipped action, and flushes its batches when the credit is spent
//! so the round's last steps reach the learner at once.

use std::time::{Duration, Instant};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use reed_common::keys::RunKeys;
use reed_common::policy::{Policy, standard_normal};
use reed_envs::{Env, TaskName};
use reed_net::session::{
    DropCounter, Session, SessionError, data_publisher, decode_sample, fifo_subscriber, latest_subscriber,
    liveliness_subscriber, liveliness_token, put,
};
use reed_net::wire::{EvalRequest, EvalResult, Join, Pace, PolicyUpdate, RunInfo, TransitionBatch};

use crate::ledger::{EvalAnswers, Ledger, PaceEffect};
use zenoh::Wait;

#[derive(Debug, thiserror::Error)]
pub enum ActorError {
    #[error(transparent)]
    Session(#[from] SessionError),
    #[error(transparent)]
    Keys(#[from] reed_common::keys::KeyError),
    #[error("environment: {0}")]
    Env(#[from] reed_envs::EnvError),
    #[error(
        "the run's task is the task file {0} on the learner's host, which this host does not have: \
         give --task file:PATH of your copy (the learner takes any copy with the same contents)"
    )]
    TaskFileElsewhere(String),
    #[error("the learner refused this actor: {0}")]
    Refused(String),
    #[error("no learner of this run said its task within {0} s: pass --task, or start the learner")]
    NoLearner(u64),
    /// The session lost its router (a link down past the lease), or, a client of a router,
    /// its learner for [`crate::ledger::LEARNER_GONE_REOPEN`]: the caller opens a fresh session and joins
    /// again as a new incarnation.
    #[error("lost the connection to the router")]
    RouterLost,
}

#[derive(Debug, Clone)]
pub struct ActorConfig {
    pub id: String,
    pub task: TaskName,
    pub envs: usize,
    pub seed: u32,
    /// Steps per published batch (per env).
    pub batch: usize,
    /// Abort after this many steps (fault-injection for tests).
    pub crash_after: Option<u64>,
    /// After this many steps, put env 0 in a state MuJoCo warns about on its next step
    /// (fault-injection for tests: an unstable episode).
    pub destabilise_at: Option<u64>,
}

/// Evaluation episodes one request may ask for (the config allows at most 1000).
pub const MAX_EVAL_EPISODES: u32 = 1000;

/// What the actor did, printed when it stops.
#[derive(Debug, Clone, Default)]
pub struct ActorSummary {
    pub steps: u64,
    pub batches: u64,
    pub evals: u64,
    pub policy_version: u64,
    pub dropped: u64,
    /// Episodes cut short: an env failed (a MuJoCo warning) and was reset.
    pub env_resets: u64,
    /// Policies refused because they yielded non-finite actions.
    pub policies_refused: u64,
}

struct Slot {
    env: Box<dyn Env + Send>,
    obs: Vec<f32>,
    qpos: Vec<f32>,
    batch: TransitionBatch,
}

fn f32s(x: &[f64]) -> Vec<f32> {
    x.iter().map(|&v| v as f32).collect()
}

fn load_policy(update: &PolicyUpdate, obs_dim: usize, act_dim: usize) -> Option<Policy> {
    match Policy::from_safetensors(&update.weights) {
        Ok(p) if p.obs_dim() == obs_dim && p.act_dim() == act_dim => Some(p),
        Ok(p) => {
            tracing::warn!(
                version = update.version,
                "policy for {}→{} does not fit this task's {obs_dim}→{act_dim}: ignored",
                p.obs_dim(),
                p.act_dim()
            );
            None
        }
        Err(e) => {
            tracing::warn!(version = update.version, "unreadable policy: {e}");
            None
        }
    }
}

/// True returns of `episodes` episodes of the deterministic policy, and whether each met the
/// task's success condition at some step (empty for tasks without one). An episode whose env
/// fails (a MuJoCo warning) is dropped and one more is run in its place, up to `episodes` such
/// failures; `resets` counts them.
/// `on_state(episode, t, env)` sees every state of every kept episode (`t = 0` after the
/// reset; a failed episode's run again from `t = 0` under the same index).
pub fn evaluate(
    policy: &Policy,
    env: &mut dyn Env,
    episodes: u32,
    resets: &mut u64,
    mut on_state: impl FnMut(usize, usize, &dyn Env),
) -> Result<(Vec<f64>, Vec<bool>), ActorError> {
    let act_dim = env.spec().action_dim();
    let (mut a32, mut a64) = (vec![0.0f32; act_dim], vec![0.0f64; act_dim]);
    let (mut returns, mut successes) = (Vec::new(), Vec::new());
    let mut failures = 0;
    'episodes: while returns.len() < episodes as usize {
        env.reset(None)?;
        on_state(returns.len(), 0, env);
        let (mut total, mut success) = (0.0, None::<bool>);
        for t in 1.. {
            policy.act(&f32s(env.obs()), None, &mut a32).expect("sizes checked at load");
            a64.iter_mut().zip(&a32).for_each(|(d, &s)| *d = s as f64);
            let s = match env.step(&a64) {
                Ok(s) => s,
                Err(e) if failures < episodes => {
                    failures += 1;
                    *resets += 1;
                    tracing::warn!("evaluation episode failed and is run again: {e}");
                    continue 'episodes;
                }
                Err(e) => return Err(e.into()),
            };
            on_state(returns.len(), t, env);
            total += s.reward;
            if let Some(now) = s.success {
                success = Some(success.unwrap_or(false) || now);
            }
            if s.truncated {
                break;
            }
        }
        returns.push(total);
        successes.extend(success);
    }
    Ok((returns, successes))
}

/// Ends `slot`'s episode after its env failed (a MuJoCo warning, a non-finite action): the
/// last step it has buffered ends the episode, and the env starts a new one. The learner lets
/// the cut-short episode go (it ends before its length), or, if that step had gone out
/// already, sees the episode run past its length and lets it go then.
fn restart_episode(
    slot: &mut Slot,
    env_index: usize,
    why: &reed_envs::EnvError,
    summary: &mut ActorSummary,
) -> Result<(), ActorError> {
    summary.env_resets += 1;
    if let Some(end) = slot.batch.episode_end.last_mut() {
        *end = true;
    }
    tracing::warn!(env = env_index, resets = summary.env_resets, "env failed mid-episode and was reset: {why}");
    slot.obs = f32s(slot.env.reset(None)?);
    slot.qpos = f32s(&slot.env.physics_state().qpos);
    Ok(())
}

/// The run's task, as its learner says (asked every second until one answers, at most `wait`).
pub fn ask_task(session: &Session, keys: &RunKeys, wait: Duration) -> Result<TaskName, ActorError> {
    let drops = DropCounter::default();
    let end = Instant::now() + wait;
    tracing::info!("no --task: asking the learner of {}", keys.run_info());
    while Instant::now() < end {
        if let Ok(replies) = session.get(keys.run_info()).timeout(Duration::from_secs(1)).wait() {
            while let Ok(reply) = replies.recv() {
                if let Ok(sample) = reply.result()
                    && let Some(info) = decode_sample::<RunInfo>(sample, &drops)
                {
                    let task = info.task.parse::<TaskName>().map_err(reed_envs::EnvError::from)?;
                    if let Some(f) = task.file()
                        && !std::path::Path::new(f.path()).exists()
                    {
                        return Err(ActorError::TaskFileElsewhere(f.path().to_string()));
                    }
                    tracing::info!(task = task.as_str(), "the learner's task");
                    return Ok(task);
                }
            }
        }
        std::thread::sleep(Duration::from_secs(1));
    }
    Err(ActorError::NoLearner(wait.as_secs()))
}

/// Whether the session is connected to a zenoh router.
fn has_router(session: &Session) -> bool {
    session.info().routers_zid().wait().next().is_some()
}

/// Runs the actor until the learner finishes the run (or refuses it, or the router is lost).
///
/// Each turn: paces in (a finish or a refusal ends the run), the learner's liveliness (a
/// restarted learner is joined again), a join if none was granted, the newest policy,
/// evaluation requests; then, with credit and the round's policy, one step of every env.
pub fn run(session: &Session, keys: &RunKeys, cfg: &ActorConfig) -> Result<ActorSummary, ActorError> {
    let mut a = ActorLoop::open(session, keys, cfg)?;
    tracing::info!(id = %cfg.id, envs = cfg.envs, task = cfg.task.as_str(), "actor joining {}", keys.join(&cfg.id)?);
    loop {
        // (Checked before the paces come in: out of credit, the pace subscription is waited on.)
        let out_of_credit = a.out_of_credit();
        if let Some(end) = a.drain_paces(out_of_credit)? {
            return Ok(end);
        }
        a.watch_learners()?;
        a.rejoin()?;
        a.take_policy_update();
        a.serve_evals()?;
        if a.out_of_credit() {
            a.flush()?;
            continue;
        }
        if a.policy_version() < a.ledger.required_version {
            a.fetch_required_policy();
            std::thread::sleep(Duration::from_millis(2));
            continue;
        }
        if a.choose_actions() {
            a.step_all()?;
        }
    }
}

/// An actor's subscriptions, envs, policy and counters for one incarnation.
struct ActorLoop<'s> {
    session: &'s Session,
    keys: &'s RunKeys,
    cfg: &'s ActorConfig,
    /// A client of a router (deploy/multihost/) starts over with a fresh session when it
    /// loses it; a peer of the learner waits for it to come back.
    routed: bool,
    _alive: zenoh::liveliness::LivelinessToken,
    pace_sub: Fifo,
    policy_sub: zenoh::pubsub::Subscriber<zenoh::handlers::RingChannelHandler<zenoh::sample::Sample>>,
    eval_sub: Fifo,
    /// The learner's liveliness: a learner that restarts (`--resume`) is joined again.
    learners: Fifo,
    tx: zenoh::pubsub::Publisher<'static>,
    join_pub: zenoh::pubsub::Publisher<'static>,
    eval_pub: zenoh::pubsub::Publisher<'static>,
    drops: DropCounter,
    slots: Vec<Slot>,
    spec: reed_envs::EnvSpec,
    eval_env: Box<dyn Env + Send>,
    eval_answers: EvalAnswers,
    join: Join,
    /// The policy acting, the one before it (for when the current one is refused), and the
    /// versions refused.
    policy: Option<(u64, Policy)>,
    previous: Option<(u64, Policy)>,
    refused_versions: std::collections::BTreeSet<u64>,
    /// When the round's policy was last asked for.
    last_fetch: Option<Instant>,
    rng: ChaCha8Rng,
    summary: ActorSummary,
    ledger: Ledger,
    destabilise_at: Option<u64>,
    /// Every env's observation, action, noise and (PPO) draw, for one batched forward pass.
    obs_all: Vec<f32>,
    act_all: Vec<f32>,
    noise: Vec<f32>,
    draw_all: Vec<f32>,
    /// One env's action as the env takes it.
    action64: Vec<f64>,
}

type Fifo = zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>;

impl<'s> ActorLoop<'s> {
    fn open(session: &'s Session, keys: &'s RunKeys, cfg: &'s ActorConfig) -> Result<Self, ActorError> {
        let incarnation = {
            let t = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap_or_default();
            (t.as_nanos() as u64) ^ ((std::process::id() as u64) << 32)
        };
        let mut slots = Vec::with_capacity(cfg.envs);
        for i in 0..cfg.envs {
            let mut env = reed_envs::make(cfg.task, cfg.seed.wrapping_add(i as u32))?;
            let obs = f32s(env.reset(None)?);
            let qpos = f32s(&env.physics_state().qpos);
            let batch = empty_batch(cfg, incarnation, i as u32, env.spec());
            slots.push(Slot { env, obs, qpos, batch });
        }
        let spec = slots[0].env.spec().clone();
        let act_dim = spec.action_dim();
        let join = Join {
            actor: cfg.id.clone(),
            incarnation,
            // The task's name, or a task file's name and digest: an actor with its own copy
            // of the learner's files fits wherever they lie.
            task: reed_envs::TaskInfo::of(cfg.task)?.identity,
            obs_dim: spec.obs_dim as u32,
            act_dim: act_dim as u32,
            qpos_dim: spec.nq as u32,
            envs: cfg.envs as u32,
            window: (2 * cfg.envs * cfg.batch) as u64,
            sent: 0,
            next_seq: 0,
        };
        let mut a = ActorLoop {
            session,
            keys,
            cfg,
            routed: has_router(session),
            _alive: liveliness_token(session, keys.alive("actor", &cfg.id)?)?,
            pace_sub: fifo_subscriber(session, keys.pace(&cfg.id)?, 1024)?,
            policy_sub: latest_subscriber(session, keys.policy())?,
            eval_sub: fifo_subscriber(session, keys.eval_request(&cfg.id)?, 16)?,
            tx: data_publisher(session, keys.transitions(&cfg.id)?)?,
            join_pub: data_publisher(session, keys.join(&cfg.id)?)?,
            eval_pub: data_publisher(session, keys.eval_result(&cfg.id)?)?,
            learners: liveliness_subscriber(session, keys.alive_all("learner"), 16)?,
            drops: DropCounter::default(),
            eval_env: reed_envs::make(cfg.task, cfg.seed.wrapping_add(10_000))?,
            eval_answers: Default::default(),
            slots,
            spec,
            join,
            policy: None,
            previous: None,
            refused_versions: Default::default(),
            last_fetch: None,
            rng: ChaCha8Rng::seed_from_u64(cfg.seed as u64 ^ incarnation),
            summary: ActorSummary::default(),
            ledger: Ledger::new(incarnation, cfg.envs, Instant::now()),
            destabilise_at: cfg.destabilise_at,
            obs_all: Vec::new(),
            act_all: vec![0.0; cfg.envs * act_dim],
            noise: Vec::new(),
            draw_all: vec![0.0; cfg.envs * act_dim],
            action64: vec![0.0; act_dim],
        };
        // The newest policy, if the learner already has one.
        a.fetch_policy(0, Duration::from_secs(2));
        Ok(a)
    }

    fn out_of_credit(&self) -> bool {
        self.ledger.out_of_credit()
    }

    fn policy_version(&self) -> u64 {
        self.policy.as_ref().map_or(0, |(v, _)| *v)
    }

    /// Paces for this incarnation (cumulative, so only the largest grant matters); out of
    /// credit, waits up to 20 ms for one. `Some` when the learner finished the run.
    fn drain_paces(&mut self, out_of_credit: bool) -> Result<Option<ActorSummary>, ActorError> {
        let mut paces = Vec::new();
        if out_of_credit && let Ok(Some(s)) = self.pace_sub.recv_timeout(Duration::from_millis(20)) {
            paces.push(s);
        }
        while let Ok(Some(s)) = self.pace_sub.try_recv() {
            paces.push(s);
        }
        for s in paces {
            let Some(p) = decode_sample::<Pace>(&s, &self.drops) else { continue };
            match self.ledger.pace(&self.cfg.id, p, Instant::now()) {
                PaceEffect::NotOurs | PaceEffect::Granted => {}
                PaceEffect::Refused(why) => {
                    let _ = self.session.close().wait();
                    return Err(ActorError::Refused(why));
                }
                PaceEffect::Finished => {
                    tracing::info!(steps = self.summary.steps, "the learner finished the run");
                    self.summary.dropped = self.drops.total();
                    let _ = self.session.close().wait();
                    return Ok(Some(self.summary.clone()));
                }
            }
        }
        Ok(None)
    }

    /// The learner leaving: pause until one is back (its credits were the old learner's);
    /// a client whose router is gone, or whose learner has not come back in
    /// [`LEARNER_GONE_REOPEN`], leaves for a fresh session.
    fn watch_learners(&mut self) -> Result<(), ActorError> {
        while let Ok(Some(s)) = self.learners.try_recv() {
            if s.kind() == zenoh::sample::SampleKind::Delete && self.routed && !has_router(self.session) {
                // zenoh would reconnect this session by itself, but a client that comes back
                // to the router it lost re-declares its key expressions under ids the router
                // still maps to others ("Remapping unsupported!"), and messages then arrive
                // on the wrong keys (deploy/multihost/README.md §5): a fresh session instead.
                tracing::warn!("lost the router: leaving this session for a fresh one");
                let _ = self.session.close().wait();
                return Err(ActorError::RouterLost);
            }
            if s.kind() == zenoh::sample::SampleKind::Delete {
                tracing::warn!("the learner left: pausing until one is back");
                self.ledger.learner_left(self.routed, Instant::now());
            } else {
                self.ledger.learner_appeared();
            }
        }
        if let Some(gone) = self.ledger.reopen_due(Instant::now()) {
            // (The router may still be there: the Delete can come while zenoh has this
            // session's link closing but not closed, or the break was the learner's.)
            tracing::warn!(
                after_s = gone.as_secs(),
                "no learner since it left: leaving this session for a fresh one, which reaches a learner that is back"
            );
            let _ = self.session.close().wait();
            return Err(ActorError::RouterLost);
        }
        Ok(())
    }

    /// Joins when [`Ledger::join_due`] says so, with the steps and batches sent so far.
    fn rejoin(&mut self) -> Result<(), ActorError> {
        if self.ledger.join_due(Instant::now()) {
            put(&self.join_pub, &Join { sent: self.ledger.sent, next_seq: self.ledger.seq, ..self.join.clone() })?;
        }
        Ok(())
    }

    /// A newer policy from the subscription (not one refused).
    fn take_policy_update(&mut self) {
        let (obs_dim, act_dim) = (self.spec.obs_dim, self.spec.action_dim());
        if let Ok(Some(s)) = self.policy_sub.try_recv()
            && let Some(u) = decode_sample::<PolicyUpdate>(&s, &self.drops)
            && self.policy.as_ref().is_none_or(|(v, _)| u.version > *v)
            && !self.refused_versions.contains(&u.version)
            && let Some(p) = load_policy(&u, obs_dim, act_dim)
        {
            self.previous = self.policy.replace((u.version, p)).or(self.previous.take());
        }
    }

    /// Asks the learner's queryable for its policy: one of at least `min_version`, not refused.
    fn fetch_policy(&mut self, min_version: u64, timeout: Duration) {
        let (obs_dim, act_dim) = (self.spec.obs_dim, self.spec.action_dim());
        let Ok(replies) = self.session.get(self.keys.policy()).timeout(timeout).wait() else { return };
        while let Ok(reply) = replies.recv() {
            if let Ok(sample) = reply.result()
                && let Some(u) = decode_sample::<PolicyUpdate>(sample, &self.drops)
                && u.version >= min_version
                && !self.refused_versions.contains(&u.version)
                && let Some(p) = load_policy(&u, obs_dim, act_dim)
            {
                tracing::info!(version = u.version, "fetched the learner's policy");
                self.previous = self.policy.replace((u.version, p)).or(self.previous.take());
            }
        }
    }

    /// The round's policy has not arrived on the subscription: ask for it (every 200 ms).
    fn fetch_required_policy(&mut self) {
        if self.last_fetch.is_none_or(|t| t.elapsed() > Duration::from_millis(200)) {
            self.last_fetch = Some(Instant::now());
            self.fetch_policy(self.ledger.required_version, Duration::from_secs(1));
        }
    }

    /// Evaluation requests for this actor: the requested policy's episodes, the returns back
    /// (a request answered already: the same answer again).
    fn serve_evals(&mut self) -> Result<(), ActorError> {
        let (obs_dim, act_dim) = (self.spec.obs_dim, self.spec.action_dim());
        while let Ok(Some(s)) = self.eval_sub.try_recv() {
            let Some(req) = decode_sample::<EvalRequest>(&s, &self.drops) else { continue };
            if req.actor != self.cfg.id {
                continue;
            }
            let weights = weights_hash(&req.policy.weights);
            if let Some(answer) = self.eval_answers.answered(&req, weights) {
                tracing::debug!(step = req.step, "evaluation asked again: the same answer again");
                put(&self.eval_pub, answer)?;
                continue;
            }
            if req.episodes > MAX_EVAL_EPISODES {
                tracing::warn!(
                    episodes = req.episodes,
                    "an evaluation request over {MAX_EVAL_EPISODES} episodes: ignored"
                );
                continue;
            }
            let Some(p) = load_policy(&req.policy, obs_dim, act_dim) else { continue };
            let (returns, successes) =
                evaluate(&p, self.eval_env.as_mut(), req.episodes, &mut self.summary.env_resets, |_, _, _| {})?;
            self.summary.evals += 1;
            let answer = EvalResult {
                id: req.id,
                actor: self.cfg.id.clone(),
                step: req.step,
                policy_version: req.policy.version,
                returns,
                successes,
            };
            put(&self.eval_pub, &answer)?;
            self.eval_answers.keep(answer, weights);
        }
        Ok(())
    }

    /// Out of credit: what is buffered goes out now (a PPO round waits for it).
    fn flush(&mut self) -> Result<(), ActorError> {
        for slot in self.slots.iter_mut().filter(|s| !s.batch.is_empty()) {
            let env = slot.batch.env;
            let full =
                std::mem::replace(&mut slot.batch, empty_batch(self.cfg, self.ledger.incarnation, env, &self.spec));
            put(&self.tx, &TransitionBatch { seq: self.ledger.next_seq(), ..full })?;
            self.summary.batches += 1;
        }
        Ok(())
    }

    /// Every env's action in one batched forward pass (uniform random before any policy).
    /// False if the policy yielded a non-finite action: it is refused for good and the one
    /// before it acts again (none: random actions).
    fn choose_actions(&mut self) -> bool {
        let act_dim = self.spec.action_dim();
        match &self.policy {
            Some((_, p)) => {
                self.obs_all.clear();
                self.slots.iter().for_each(|s| self.obs_all.extend_from_slice(&s.obs));
                self.noise.clear();
                let rng = &mut self.rng;
                self.noise.extend((0..self.cfg.envs * act_dim).map(|_| standard_normal(rng)));
                if p.is_ppo() {
                    p.draw(&self.obs_all, Some(&self.noise), &mut self.draw_all).expect("sizes checked at load");
                    self.act_all.iter_mut().zip(&self.draw_all).for_each(|(a, &d)| *a = d.clamp(-1.0, 1.0));
                } else {
                    p.act(&self.obs_all, Some(&self.noise), &mut self.act_all).expect("sizes checked at load");
                }
                if self.act_all.iter().chain(self.draw_all.iter()).any(|a| !a.is_finite()) {
                    // Finite weights can still overflow.
                    let (v, _) = self.policy.take().expect("acting with it");
                    self.summary.policies_refused += 1;
                    tracing::warn!(version = v, "policy yields non-finite actions: refused, the previous one acts");
                    self.refused_versions.insert(v);
                    self.policy = self.previous.take();
                    return false;
                }
            }
            None => {
                for (k, a) in self.act_all.iter_mut().enumerate() {
                    let i = k % act_dim;
                    *a = self.rng.random_range(self.spec.action_low[i]..self.spec.action_high[i]) as f32;
                }
            }
        }
        true
    }

    /// One step of every env with the chosen actions; a full batch goes out.
    fn step_all(&mut self) -> Result<(), ActorError> {
        let act_dim = self.spec.action_dim();
        let version = self.policy_version();
        let ppo = self.policy.as_ref().is_some_and(|(_, p)| p.is_ppo());
        if self.destabilise_at.is_some_and(|n| self.summary.steps >= n) {
            self.destabilise_at = None;
            let mut state = self.slots[0].env.physics_state();
            state.qvel.iter_mut().for_each(|v| *v = 1e300);
            self.slots[0].env.set_physics_state(&state)?;
            tracing::info!(steps = self.summary.steps, "--destabilise-at: env 0 put in an unstable state");
        }
        let mut stepped = 0u64;
        for (i, slot) in self.slots.iter_mut().enumerate() {
            let a = &self.act_all[i * act_dim..][..act_dim];
            self.action64.iter_mut().zip(a).for_each(|(d, &s)| *d = s as f64);
            let st = match slot.env.step(&self.action64) {
                Ok(st) => st,
                Err(e) => {
                    restart_episode(slot, i, &e, &mut self.summary)?;
                    continue;
                }
            };
            stepped += 1;
            if ppo {
                slot.batch.sample.extend_from_slice(&self.draw_all[i * act_dim..][..act_dim]);
            }
            let next_obs = f32s(slot.env.obs());
            let b = &mut slot.batch;
            b.obs.extend_from_slice(&slot.obs);
            b.action.extend_from_slice(a);
            b.next_obs.extend_from_slice(&next_obs);
            b.reward.push(st.reward as f32);
            b.terminal.push(false); // DMC tasks never terminate
            b.episode_end.push(st.truncated);
            b.qpos.extend_from_slice(&slot.qpos);
            b.policy_version = version;
            slot.obs = if st.truncated { f32s(slot.env.reset(None)?) } else { next_obs };
            slot.qpos = f32s(&slot.env.physics_state().qpos);
            if b.len() >= self.cfg.batch {
                let full = std::mem::replace(b, empty_batch(self.cfg, self.ledger.incarnation, i as u32, &self.spec));
                put(&self.tx, &TransitionBatch { seq: self.ledger.next_seq(), ..full })?;
                self.summary.batches += 1;
            }
        }
        self.ledger.stepped(stepped);
        self.summary.steps += stepped;
        if self.cfg.crash_after.is_some_and(|n| self.summary.steps >= n) {
            tracing::error!(steps = self.summary.steps, "--crash-after reached: aborting");
            std::process::abort();
        }
        self.summary.policy_version = version;
        Ok(())
    }
}

/// A policy's weights, hashed: which policy an answer kept evaluated.
fn weights_hash(weights: &[u8]) -> u64 {
    use std::hash::{Hash, Hasher};
    let mut h = std::collections::hash_map::DefaultHasher::new();
    weights.hash(&mut h);
    h.finish()
}

fn empty_batch(cfg: &ActorConfig, incarnation: u64, env: u32, spec: &reed_envs::EnvSpec) -> TransitionBatch {
    TransitionBatch {
        actor: cfg.id.clone(),
        incarnation,
        seq: 0,
        env,
        policy_version: 0,
        obs_dim: spec.obs_dim as u32,
        act_dim: spec.action_dim() as u32,
        qpos_dim: spec.nq as u32,
        obs: Vec::new(),
        action: Vec::new(),
        sample: Vec::new(),
        next_obs: Vec::new(),
        reward: Vec::new(),
        terminal: Vec::new(),
        episode_end: Vec::new(),
        qpos: Vec::new(),
    }
}
