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
use reed_common::policy::Policy;
use reed_common::session::{
    DropCounter, Session, SessionError, data_publisher, decode_sample, fifo_subscriber, latest_subscriber,
    liveliness_token, put,
};
use reed_common::wire::{EvalRequest, EvalResult, Join, Pace, PolicyUpdate, RunInfo, TransitionBatch};
use reed_envs::{Env, TaskName};
use zenoh::Wait;

#[derive(Debug, thiserror::Error)]
pub enum ActorError {
    #[error(transparent)]
    Session(#[from] SessionError),
    #[error(transparent)]
    Keys(#[from] reed_common::keys::KeyError),
    #[error("environment: {0}")]
    Env(#[from] reed_envs::EnvError),
    #[error("the learner refused this actor: {0}")]
    Refused(String),
    #[error("no learner of this run said its task within {0} s: pass --task, or start the learner")]
    NoLearner(u64),
    /// The session lost its router (a link down past the lease): the caller opens a fresh
    /// session and joins again as a new incarnation.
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

/// Out of credit this long with no pace: the grant may have been lost, join again (at most
/// once a second).
const PACE_LOST: Duration = Duration::from_secs(2);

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

/// A standard normal draw (Box–Muller; one of the pair is enough here).
fn normal(rng: &mut ChaCha8Rng) -> f32 {
    let u1: f64 = 1.0 - rng.random::<f64>();
    let u2: f64 = rng.random();
    ((-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()) as f32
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
/// last step it has buffered ends the episode, and the env starts a new one. If that step has
/// gone out already, the learner sees the episode run past its length and lets it go.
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
                    let task = info.task.parse::<TaskName>()?;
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

pub fn run(session: &Session, keys: &RunKeys, cfg: &ActorConfig) -> Result<ActorSummary, ActorError> {
    let incarnation = {
        let t = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap_or_default();
        (t.as_nanos() as u64) ^ ((std::process::id() as u64) << 32)
    };
    let _alive = liveliness_token(session, keys.alive("actor", &cfg.id)?)?;
    // A client of a router (deploy/multihost/) starts over with a fresh session when it
    // loses it; a peer of the learner waits for it to come back.
    let routed = has_router(session);
    let pace_sub = fifo_subscriber(session, keys.pace(), 1024)?;
    let policy_sub = latest_subscriber(session, keys.policy())?;
    let eval_sub = fifo_subscriber(session, keys.eval_request(), 16)?;
    let tx = data_publisher(session, keys.transitions(&cfg.id)?)?;
    let join_pub = data_publisher(session, keys.join())?;
    let eval_pub = data_publisher(session, keys.eval())?;
    let drops = DropCounter::default();

    let mut slots = Vec::with_capacity(cfg.envs);
    for i in 0..cfg.envs {
        let mut env = reed_envs::make(cfg.task, cfg.seed.wrapping_add(i as u32))?;
        let obs = f32s(env.reset(None)?);
        let qpos = f32s(&env.physics_state().qpos);
        let batch = empty_batch(cfg, incarnation, i as u32, env.spec());
        slots.push(Slot { env, obs, qpos, batch });
    }
    let spec = slots[0].env.spec().clone();
    let (obs_dim, act_dim) = (spec.obs_dim, spec.action_dim());
    let mut eval_env = reed_envs::make(cfg.task, cfg.seed.wrapping_add(10_000))?;
    let join = Join {
        actor: cfg.id.clone(),
        incarnation,
        task: cfg.task.as_str().to_string(),
        obs_dim: obs_dim as u32,
        act_dim: act_dim as u32,
        qpos_dim: spec.nq as u32,
        envs: cfg.envs as u32,
        window: (2 * cfg.envs * cfg.batch) as u64,
        sent: 0,
        next_seq: 0,
    };
    // A learner that restarts (`--resume`) is joined again.
    let learners = session
        .liveliness()
        .declare_subscriber(keys.alive_all("learner"))
        .history(true)
        .with(zenoh::handlers::FifoChannel::new(16))
        .wait()
        .map_err(|e| SessionError::Zenoh(e.to_string()))?;

    // The newest policy, if the learner already has one.
    let mut policy: Option<(u64, Policy)> = None;
    if let Ok(replies) = session.get(keys.policy()).timeout(Duration::from_secs(2)).wait() {
        while let Ok(reply) = replies.recv() {
            if let Ok(sample) = reply.result()
                && let Some(u) = decode_sample::<PolicyUpdate>(sample, &drops)
                && let Some(p) = load_policy(&u, obs_dim, act_dim)
            {
                tracing::info!(version = u.version, "fetched the learner's policy");
                policy = Some((u.version, p));
            }
        }
    }

    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed as u64 ^ incarnation);
    let mut summary = ActorSummary::default();
    let (mut granted, mut sent, mut seq) = (0u64, 0u64, 0u64);
    let mut last_join: Option<Instant> = None;
    let mut last_pace = Instant::now();
    let mut joined = false;
    // The policy version the granted steps must act with (PPO rounds), and when it was last
    // asked for.
    let (mut required_version, mut last_fetch) = (0u64, None::<Instant>);
    let (mut obs_all, mut act_all, mut noise) = (Vec::new(), vec![0.0f32; cfg.envs * act_dim], Vec::new());
    let mut draw_all = vec![0.0f32; cfg.envs * act_dim];
    let mut action64 = vec![0.0f64; act_dim];
    // The policy acting before the current one (kept for when the current one is refused),
    // and the versions refused.
    let mut previous: Option<(u64, Policy)> = None;
    let mut destabilise_at = cfg.destabilise_at;
    let mut refused_versions = std::collections::BTreeSet::new();
    tracing::info!(id = %cfg.id, envs = cfg.envs, task = cfg.task.as_str(), "actor joining {}", keys.join());
    loop {
        // Pacing (cumulative, so only the largest grant matters). Out of credit, wait for it.
        let out_of_credit = sent + cfg.envs as u64 > granted;
        let mut paces = Vec::new();
        if out_of_credit && let Ok(Some(s)) = pace_sub.recv_timeout(Duration::from_millis(20)) {
            paces.push(s);
        }
        while let Ok(Some(s)) = pace_sub.try_recv() {
            paces.push(s);
        }
        for s in paces {
            if let Some(p) = decode_sample::<Pace>(&s, &drops)
                && p.actor == cfg.id
                && p.incarnation == incarnation
            {
                if let Some(why) = p.refused {
                    let _ = session.close().wait();
                    return Err(ActorError::Refused(why));
                }
                if p.finished {
                    tracing::info!(steps = summary.steps, "the learner finished the run");
                    summary.dropped = drops.total();
                    let _ = session.close().wait();
                    return Ok(summary);
                }
                if p.granted > granted {
                    required_version = required_version.max(p.policy_version);
                }
                granted = granted.max(p.granted);
                joined = true;
                last_pace = Instant::now();
            }
        }
        while let Ok(Some(s)) = learners.try_recv() {
            if s.kind() == zenoh::sample::SampleKind::Delete && routed && !has_router(session) {
                // zenoh would reconnect this session by itself, but a client that comes back
                // to the router it lost re-declares its key expressions under ids the router
                // still maps to others ("Remapping unsupported!"), and messages then arrive
                // on the wrong keys (deploy/multihost/README.md §5): a fresh session instead.
                tracing::warn!("lost the router: leaving this session for a fresh one");
                let _ = session.close().wait();
                return Err(ActorError::RouterLost);
            }
            if s.kind() == zenoh::sample::SampleKind::Delete {
                tracing::warn!("the learner left: pausing until one is back");
                // Credits were the old learner's; wait for the next one's.
                (joined, granted) = (false, sent);
            } else if joined {
                joined = false;
            }
        }
        // Paces may be lost under congestion (session.rs): out of credit and unanswered for
        // a while, join again, and the learner repeats its grant.
        let stalled = out_of_credit && last_pace.elapsed() > PACE_LOST;
        if (!joined || stalled) && last_join.is_none_or(|t| t.elapsed() > Duration::from_secs(1)) {
            put(&join_pub, &Join { sent, next_seq: seq, ..join.clone() })?;
            last_join = Some(Instant::now());
        }
        if let Ok(Some(s)) = policy_sub.try_recv()
            && let Some(u) = decode_sample::<PolicyUpdate>(&s, &drops)
            && policy.as_ref().is_none_or(|(v, _)| u.version > *v)
            && !refused_versions.contains(&u.version)
            && let Some(p) = load_policy(&u, obs_dim, act_dim)
        {
            previous = policy.replace((u.version, p)).or(previous);
        }
        while let Ok(Some(s)) = eval_sub.try_recv() {
            let Some(req) = decode_sample::<EvalRequest>(&s, &drops) else { continue };
            if req.actor != cfg.id {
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
                evaluate(&p, eval_env.as_mut(), req.episodes, &mut summary.env_resets, |_, _, _| {})?;
            summary.evals += 1;
            put(
                &eval_pub,
                &EvalResult {
                    id: req.id,
                    actor: cfg.id.clone(),
                    step: req.step,
                    policy_version: req.policy.version,
                    returns,
                    successes,
                },
            )?;
        }
        if sent + cfg.envs as u64 > granted {
            // Out of credit: what is buffered goes out now (a PPO round waits for it).
            for slot in slots.iter_mut().filter(|s| !s.batch.is_empty()) {
                let env = slot.batch.env;
                let full = std::mem::replace(&mut slot.batch, empty_batch(cfg, incarnation, env, &spec));
                put(&tx, &TransitionBatch { seq, ..full })?;
                seq += 1;
                summary.batches += 1;
            }
            continue;
        }
        if policy.as_ref().map_or(0, |(v, _)| *v) < required_version {
            // The round's policy has not arrived on the subscription: ask for it.
            if last_fetch.is_none_or(|t| t.elapsed() > Duration::from_millis(200)) {
                last_fetch = Some(Instant::now());
                if let Ok(replies) = session.get(keys.policy()).timeout(Duration::from_secs(1)).wait() {
                    while let Ok(reply) = replies.recv() {
                        if let Ok(sample) = reply.result()
                            && let Some(u) = decode_sample::<PolicyUpdate>(sample, &drops)
                            && u.version >= required_version
                            && !refused_versions.contains(&u.version)
                            && let Some(p) = load_policy(&u, obs_dim, act_dim)
                        {
                            previous = policy.replace((u.version, p)).or(previous);
                        }
                    }
                }
            }
            std::thread::sleep(Duration::from_millis(2));
            continue;
        }

        // One step of every env: actions in one batched forward pass.
        let version = policy.as_ref().map_or(0, |(v, _)| *v);
        match &policy {
            Some((_, p)) => {
                obs_all.clear();
                slots.iter().for_each(|s| obs_all.extend_from_slice(&s.obs));
                noise.clear();
                noise.extend((0..cfg.envs * act_dim).map(|_| normal(&mut rng)));
                if p.is_ppo() {
                    p.draw(&obs_all, Some(&noise), &mut draw_all).expect("sizes checked at load");
                    act_all.iter_mut().zip(&draw_all).for_each(|(a, &d)| *a = d.clamp(-1.0, 1.0));
                } else {
                    p.act(&obs_all, Some(&noise), &mut act_all).expect("sizes checked at load");
                }
                if act_all.iter().chain(draw_all.iter()).any(|a| !a.is_finite()) {
                    // Finite weights can still overflow: this policy is refused for good and
                    // the one before it acts again (none: random actions).
                    let (v, _) = policy.take().expect("acting with it");
                    summary.policies_refused += 1;
                    tracing::warn!(version = v, "policy yields non-finite actions: refused, the previous one acts");
                    refused_versions.insert(v);
                    policy = previous.take();
                    continue;
                }
            }
            None => {
                for (k, a) in act_all.iter_mut().enumerate() {
                    let i = k % act_dim;
                    *a = rng.random_range(spec.action_low[i]..spec.action_high[i]) as f32;
                }
            }
        }
        let ppo = policy.as_ref().is_some_and(|(_, p)| p.is_ppo());
        if destabilise_at.is_some_and(|n| summary.steps >= n) {
            destabilise_at = None;
            let mut state = slots[0].env.physics_state();
            state.qvel.iter_mut().for_each(|v| *v = 1e300);
            slots[0].env.set_physics_state(&state)?;
            tracing::info!(steps = summary.steps, "--destabilise-at: env 0 put in an unstable state");
        }
        let mut stepped = 0u64;
        for (i, slot) in slots.iter_mut().enumerate() {
            let a = &act_all[i * act_dim..][..act_dim];
            action64.iter_mut().zip(a).for_each(|(d, &s)| *d = s as f64);
            let st = match slot.env.step(&action64) {
                Ok(st) => st,
                Err(e) => {
                    restart_episode(slot, i, &e, &mut summary)?;
                    continue;
                }
            };
            stepped += 1;
            if ppo {
                slot.batch.sample.extend_from_slice(&draw_all[i * act_dim..][..act_dim]);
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
            if b.len() >= cfg.batch {
                let full = std::mem::replace(b, empty_batch(cfg, incarnation, i as u32, &spec));
                let full = TransitionBatch { seq, ..full };
                seq += 1;
                put(&tx, &full)?;
                summary.batches += 1;
            }
        }
        sent += stepped;
        summary.steps += stepped;
        if cfg.crash_after.is_some_and(|n| summary.steps >= n) {
            tracing::error!(steps = summary.steps, "--crash-after reached: aborting");
            std::process::abort();
        }
        summary.policy_version = version;
    }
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
