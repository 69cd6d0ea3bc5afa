//! The learner role over zenoh: transitions in from any number of actors, the schedule of
//! [`LearnerCore`] run on them, queries out to the teacher and labels back, pacing credits,
//! policies and evaluation requests out.
//!
//! One thread owns the core; everything else is message handling around it, never blocking
//! on a peer: SAC steps go on while a query is out; an unanswered query is sent again after
//! `query_timeout` and whenever a teacher appears (liveliness); the first answer to a query
//! id is used, later ones are ignored. Every received label is on disk (`labels.log`,
//! fsync) before the reward model sees it. Bad messages are counted and dropped.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use reed_common::config::RunConfig;
use reed_common::keys::RunKeys;
use reed_common::runlog::{ActorTally, MetricsLine, files};
use reed_common::session::{
    DropCounter, Session, SessionError, control_publisher, data_publisher, decode_sample, fifo_subscriber,
    liveliness_subscriber, liveliness_token, put,
};
use reed_common::wire::{
    EvalRequest, EvalResult, Join, Pace, PolicyUpdate, TeacherAnswer, TeacherQuery, TransitionBatch, WireError, encode,
};
use zenoh::Wait;
use zenoh::qos::Priority;
use zenoh::sample::SampleKind;

use crate::core::{CoreError, Due, EnvDims, LearnerCore, Proceed};
use crate::pebble::RoundError;
use crate::replay::Transition;
use reed_common::fmt_duration;

#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    #[error(transparent)]
    Core(#[from] CoreError),
    #[error(transparent)]
    Session(#[from] SessionError),
    #[error(transparent)]
    Keys(#[from] reed_common::keys::KeyError),
    #[error("zenoh: {0}")]
    Zenoh(String),
}

fn zerr(e: impl std::fmt::Display) -> ServeError {
    ServeError::Zenoh(e.to_string())
}

#[derive(Debug, Clone)]
pub struct ServeOptions {
    /// Grant credits (update-to-data ratio 1); off: actors run free (scaling measurements).
    pub pace: bool,
    /// Resend an unanswered query after this long.
    pub query_timeout: Duration,
    /// Publish the policy every this many steps (and when the seed steps end).
    pub policy_every: u64,
    /// Ask another actor when an evaluation has not come back after this long.
    pub eval_timeout: Duration,
    /// Print a progress line this often.
    pub progress_every: Duration,
    /// Write a checkpoint every this many steps (and after every answered query).
    pub checkpoint_every: u64,
    /// Continue from `runs/<name>/checkpoint/` instead of starting afresh.
    pub resume: bool,
    /// PPO: a round gives up on an actor that has sent nothing for this long (one that leaves
    /// — its liveliness token gone — is given up on at once).
    pub round_timeout: Duration,
    /// PPO: how long the first round waits for actors to bring the configured number of envs.
    pub join_grace: Duration,
    /// SAC: while a query is out, take no step (so no update and no credit) until its
    /// labels are in — for a person, whose labels take minutes: the run keeps the preset's
    /// schedule exactly, labels applied at the step that asked for them.
    pub wait_for_labels: bool,
}

impl Default for ServeOptions {
    fn default() -> Self {
        ServeOptions {
            pace: true,
            query_timeout: Duration::from_secs(30),
            policy_every: 250,
            eval_timeout: Duration::from_secs(120),
            progress_every: Duration::from_secs(10),
            checkpoint_every: 10_000,
            resume: false,
            round_timeout: Duration::from_secs(30),
            join_grace: Duration::from_secs(5),
            wait_for_labels: false,
        }
    }
}

/// What a finished run reports.
#[derive(Debug, Clone, Default)]
pub struct ServeSummary {
    pub steps: u64,
    pub wall_s: f64,
    pub evals: Vec<(u64, f64)>,
    pub labels: usize,
    pub queries_sent: u64,
    pub answers_ignored: u64,
    pub dropped: BTreeMap<String, u64>,
    /// Seconds spent decoding, encoding and publishing (the transport's share of the loop).
    pub transport_s: f64,
    pub batches: u64,
    pub bytes_in: u64,
    /// PPO rounds completed, and those that went on without an actor.
    pub rounds: u64,
    pub short_rounds: u64,
    /// Seconds the run stood still waiting for labels (`wait_for_labels`).
    pub waited_for_labels_s: f64,
    /// What arrived from each actor id (all its incarnations): how a run's data was shared
    /// out, and whether a slow or cut-off link lost any of it.
    pub by_actor: BTreeMap<String, ActorTally>,
}

struct ActorState {
    incarnation: u64,
    envs: u64,
    window: u64,
    received: u64,
    next_seq: u64,
    /// Replay stream of each of its envs.
    streams: HashMap<u32, u32>,
    /// When it joined or last sent a batch.
    last_heard: Instant,
    /// Its id's liveliness token went away since: this incarnation is gone.
    gone: bool,
}

/// An actor that sent nothing for this long is not asked to evaluate (its request moves on).
const ACTOR_SILENT: Duration = Duration::from_secs(15);

/// An actor id whose incarnation sent data this recently (and whose liveliness is up) is not
/// given to another incarnation: a second actor started with the same `--id`, or a forged
/// `Join`, would otherwise evict it.
const ACTOR_ID_HELD: Duration = Duration::from_secs(5);

/// An open PPO round: every participant runs its envs `rollout` steps with policy `version`.
struct Round {
    version: u64,
    /// Participant → the `received` count at which its share is in, and when it last sent.
    targets: BTreeMap<String, (u64, Instant)>,
    started: Instant,
    actors_at_start: usize,
}

struct OutQuery {
    query: TeacherQuery,
    sent_at: Instant,
}

struct OutEval {
    req: EvalRequest,
    sent_at: Instant,
}

/// How actors are paced.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Pacing {
    /// SAC: each batch in grants its actor `received + window` steps (cumulative, so a lost
    /// or repeated grant is harmless).
    CreditWindow,
    /// PPO: on-policy rounds; each live actor is granted `n_envs × rollout` steps of one
    /// policy version, and the update waits for them.
    Rounds { n_envs: u64, rollout: u64 },
}

/// The actor ids whose liveliness token is up.
type LiveActors = std::collections::BTreeSet<String>;

/// A batch to feed from step `start` on (past 0: the rest of one held for labels), on replay
/// stream `stream`.
struct NextBatch {
    batch: TransitionBatch,
    start: usize,
    stream: u32,
}

/// When the last progress line was printed, and the step count then.
struct Progress {
    last: Instant,
    window: (Instant, u64),
}

type Fifo = zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>;
type Publisher = zenoh::pubsub::Publisher<'static>;

/// What the learner listens on and sends to, declared once for the run (dropped with it).
struct Endpoints {
    joins: Fifo,
    transitions: Fifo,
    answers: Fifo,
    evals: Fifo,
    teachers: Fifo,
    actors_alive: Fifo,
    pace: Publisher,
    policy: Publisher,
    query: Publisher,
    eval: Publisher,
    /// The run's last paces (`Block`: what ends the run may not be dropped).
    finish: Publisher,
    _alive: zenoh::liveliness::LivelinessToken,
    _policy: zenoh::query::Queryable<()>,
    _run_info: zenoh::query::Queryable<()>,
}

impl Endpoints {
    fn declare(
        s: &Session,
        k: &RunKeys,
        core: &LearnerCore,
        latest: Arc<Mutex<Option<Vec<u8>>>>,
    ) -> Result<Endpoints, ServeError> {
        let policy_key = k.policy();
        let _policy = s
            .declare_queryable(k.policy())
            .callback(move |q| {
                let bytes = latest.lock().expect("no panics holding the policy").clone();
                if let Some(b) = bytes {
                    let _ = q.reply(policy_key.clone(), b).wait();
                }
            })
            .wait()
            .map_err(zerr)?;
        // What the run is, for actors started without `--task`.
        let d = core.dims();
        let info = reed_common::wire::encode(&reed_common::wire::RunInfo {
            task: core.task().as_str().to_string(),
            obs_dim: d.obs_dim as u32,
            act_dim: d.act_dim as u32,
            qpos_dim: d.qpos_dim as u32,
        });
        let info_key = k.run_info();
        let _run_info = s
            .declare_queryable(k.run_info())
            .callback(move |q| {
                let _ = q.reply(info_key.clone(), info.clone()).wait();
            })
            .wait()
            .map_err(zerr)?;
        Ok(Endpoints {
            _alive: liveliness_token(s, k.alive("learner", "learner")?)?,
            joins: fifo_subscriber(s, k.join(), 256)?,
            transitions: fifo_subscriber(s, k.all_transitions(), 1024)?,
            answers: fifo_subscriber(s, k.teacher_labels(), 64)?,
            evals: fifo_subscriber(s, k.eval(), 64)?,
            teachers: liveliness_subscriber(s, k.alive_all("teacher"), 64)?,
            actors_alive: liveliness_subscriber(s, k.alive_all("actor"), 256)?,
            // What goes to actors and teachers may be dropped under congestion (a dead host's
            // link must not stall the router: session.rs); what ends the run may not.
            pace: control_publisher(s, k.pace(), Priority::InteractiveHigh)?,
            policy: control_publisher(s, k.policy(), Priority::DataLow)?,
            query: control_publisher(s, k.teacher_query(), Priority::Data)?,
            eval: control_publisher(s, k.eval_request(), Priority::InteractiveLow)?,
            finish: data_publisher(s, k.pace())?,
            _policy,
            _run_info,
        })
    }
}

pub struct LearnerService<'a> {
    session: &'a Session,
    keys: RunKeys,
    opts: ServeOptions,
    drops: Arc<DropCounter>,
    summary: ServeSummary,
    actors: BTreeMap<String, ActorState>,
    next_stream: u32,
    latest_policy: Arc<Mutex<Option<Vec<u8>>>>,
    policy_version: u64,
    policy_step: Option<u64>,
    out_query: Option<OutQuery>,
    /// A batch whose steps from the index on wait for the open query's labels, and its stream.
    held: Option<(TransitionBatch, usize, u32)>,
    out_evals: Vec<OutEval>,
    next_eval_id: u64,
    last_eval: Option<(u64, f64)>,
    round: Option<Round>,
    last_success: Option<f64>,
    /// Actors whose liveliness token went away (PPO rounds do not wait for them).
    departed: std::collections::BTreeSet<String>,
    first_join: Option<Instant>,
}

impl<'a> LearnerService<'a> {
    pub fn new(session: &'a Session, keys: RunKeys, opts: ServeOptions) -> Self {
        LearnerService {
            session,
            keys,
            opts,
            drops: Arc::new(DropCounter::default()),
            summary: ServeSummary::default(),
            actors: BTreeMap::new(),
            next_stream: 0,
            latest_policy: Arc::new(Mutex::new(None)),
            policy_version: 0,
            policy_step: None,
            out_query: None,
            held: None,
            out_evals: Vec::new(),
            next_eval_id: 0,
            last_eval: None,
            round: None,
            last_success: None,
            departed: Default::default(),
            first_join: None,
        }
    }

    /// Runs `cfg` to its last step with whatever actors and teacher join, then tells the
    /// actors to stop. `dims` are the task's (the learner reads them; it steps no env).
    ///
    /// Each turn of the loop: the progress line (so a run that stands still still says where
    /// it is), membership and control messages (small, never waiting), then at most one batch
    /// of data through the core's schedule.
    pub fn run(mut self, cfg: &RunConfig, dims: EnvDims, out_dir: &Path) -> Result<ServeSummary, ServeError> {
        let mut core = self.open_core(cfg, dims, out_dir)?;
        let ep = Endpoints::declare(self.session, &self.keys, &core, self.latest_policy.clone())?;
        let pacing = match core.ppo_config() {
            Some(p) => Pacing::Rounds { n_envs: p.n_envs as u64, rollout: p.rollout as u64 },
            None => Pacing::CreditWindow,
        };
        // (PPO's rounds already wait for their rollouts; a query there is out between them.)
        let wait_for_labels = self.opts.wait_for_labels && pacing == Pacing::CreditWindow;
        let mut live = LiveActors::new();
        let mut progress = Progress { last: Instant::now(), window: (Instant::now(), 0) };
        tracing::info!(run = %cfg.name, task = %cfg.task, steps = cfg.num_train_steps, "learner waiting for actors on {}", self.keys.join());
        while !core.done() {
            self.progress(&core, &mut progress, live.len());
            self.membership(&ep, &mut live);
            self.control(&mut core, &ep, &live, pacing, out_dir)?;
            if wait_for_labels && self.out_query.is_some() {
                // A person's round: no step, no update, no credit until the labels are in.
                let t0 = Instant::now();
                std::thread::sleep(Duration::from_millis(20));
                self.summary.waited_for_labels_s += t0.elapsed().as_secs_f64();
                continue;
            }
            if let Some(next) = self.next_batch(&mut core, &ep, pacing)? {
                self.feed(&mut core, next, &ep, &live, pacing, wait_for_labels, out_dir)?;
            }
        }
        self.finish(core, &ep, &mut live, pacing, out_dir)
    }

    /// A fresh core, or the checkpoint's; a resumed run's open query goes out again (same id:
    /// a teacher that answered it answers the same).
    fn open_core(&mut self, cfg: &RunConfig, dims: EnvDims, out_dir: &Path) -> Result<LearnerCore, ServeError> {
        // (`LearnerCore::resume` logs which checkpoint it resumed from.)
        let core = if self.opts.resume {
            LearnerCore::resume(cfg, dims, out_dir)?
        } else {
            LearnerCore::new(cfg, dims, out_dir)?
        };
        if let Some(q) = core.pending_query() {
            self.out_query = Some(OutQuery { query: q.clone(), sent_at: Instant::now() - self.opts.query_timeout });
        }
        Ok(core)
    }

    /// Every `progress_every`: step, steps/s, live actors, the last evaluation, labels, ETA.
    fn progress(&self, core: &LearnerCore, p: &mut Progress, live_actors: usize) {
        if p.last.elapsed() < self.opts.progress_every {
            return;
        }
        p.last = Instant::now();
        let (done, n) = (core.step(), core.config().num_train_steps);
        let rate = (done - p.window.1) as f64 / p.window.0.elapsed().as_secs_f64().max(1e-9);
        p.window = (Instant::now(), done);
        let success = self.last_success.map_or(String::new(), |s| format!(" (success {:.0}%)", 100.0 * s));
        let eval = self.last_eval.map_or("-".to_string(), |(st, r)| format!("{r:.1}{success} @{st}"));
        let labels = core.labels().map_or(String::new(), |(u, m)| format!(" | labels {u}/{m}"));
        let waiting = if self.out_query.is_some() { " (query out)" } else { "" };
        eprintln!(
            "[{}] step {done}/{n} ({:.0}%) | {rate:.0} steps/s | {live_actors} actors live | eval {eval}{labels}{waiting} | ETA {}",
            core.config().name,
            100.0 * done as f64 / n as f64,
            fmt_duration(core.eta_s(n))
        );
    }

    /// Actors' liveliness: who is live, who left (a PPO round stops waiting for it).
    fn membership(&mut self, ep: &Endpoints, live: &mut LiveActors) {
        while let Ok(Some(sample)) = ep.actors_alive.try_recv() {
            let id = sample.key_expr().as_str().rsplit('/').next().unwrap_or("").to_string();
            match sample.kind() {
                SampleKind::Put => {
                    self.departed.remove(&id);
                    live.insert(id);
                }
                SampleKind::Delete => {
                    live.remove(&id);
                    if let Some(a) = self.actors.get_mut(&id) {
                        a.gone = true;
                    }
                    tracing::warn!(actor = %id, "actor left");
                    self.departed.insert(id);
                }
            }
        }
    }

    /// Joins, PPO's round, the teacher's answers (checkpointed with the dataset they change),
    /// a teacher appearing or a query unanswered too long (it goes out again), evaluations
    /// coming back or overdue.
    fn control(
        &mut self,
        core: &mut LearnerCore,
        ep: &Endpoints,
        live: &LiveActors,
        pacing: Pacing,
        out_dir: &Path,
    ) -> Result<(), ServeError> {
        while let Ok(Some(sample)) = ep.joins.try_recv() {
            if let Some(j) = self.decode::<Join>(&sample) {
                self.join(core, j, live, &ep.pace)?;
            }
        }
        if let Pacing::Rounds { n_envs, rollout } = pacing {
            self.drive_round(core, n_envs, rollout, false, &ep.pace, &ep.policy)?;
        }
        while let Ok(Some(sample)) = ep.answers.try_recv() {
            if let Some(a) = self.decode::<TeacherAnswer>(&sample)
                && self.answer(core, a)?
            {
                // The dataset changed: keep the checkpoint and labels.log in step.
                core.checkpoint(out_dir)?;
            }
        }
        while let Ok(Some(sample)) = ep.teachers.try_recv() {
            if sample.kind() == SampleKind::Put
                && let Some(out) = &mut self.out_query
            {
                tracing::info!(query = out.query.id, "a teacher appeared: sending the open query");
                Self::send(&mut self.summary, &ep.query, &out.query)?;
                out.sent_at = Instant::now();
            }
        }
        if let Some(out) = &mut self.out_query
            && out.sent_at.elapsed() > self.opts.query_timeout
        {
            tracing::warn!(query = out.query.id, "no answer after {:?}: sending it again", self.opts.query_timeout);
            Self::send(&mut self.summary, &ep.query, &out.query)?;
            out.sent_at = Instant::now();
        }
        while let Ok(Some(sample)) = ep.evals.try_recv() {
            if let Some(r) = self.decode::<EvalResult>(&sample) {
                self.eval_result(core, r)?;
            }
        }
        self.retry_evals(live, &ep.eval)
    }

    /// The rest of a batch held while a person labels, or the next batch that passes every
    /// check (a known incarnation, the task's sizes, one of the actor's envs, PPO's open
    /// round); `None` after 20 ms without one.
    fn next_batch(
        &mut self,
        core: &mut LearnerCore,
        ep: &Endpoints,
        pacing: Pacing,
    ) -> Result<Option<NextBatch>, ServeError> {
        // (A held batch resumes at the step that asked: its evaluation is out already.)
        if let Some((batch, start, stream)) = self.held.take() {
            return Ok(Some(NextBatch { batch, start, stream }));
        }
        let Ok(Some(sample)) = ep.transitions.recv_timeout(Duration::from_millis(20)) else {
            if let Pacing::Rounds { n_envs, rollout } = pacing {
                // Nothing queued: a silent participant is really silent.
                self.drive_round(core, n_envs, rollout, true, &ep.pace, &ep.policy)?;
            }
            return Ok(None);
        };
        let key = sample.key_expr().as_str();
        let bytes = sample.payload().len() as u64;
        let Some(batch) = self.decode::<TransitionBatch>(&sample) else { return Ok(None) };
        let refuse = |drops: &DropCounter, why: &str| {
            drops.record(key, &WireError::Shape(why.into()));
            Ok(None)
        };
        let Some(actor) = self.actors.get_mut(&batch.actor).filter(|a| a.incarnation == batch.incarnation) else {
            // A batch of an incarnation that never joined, or one that has been replaced.
            return refuse(&self.drops, "unknown actor incarnation");
        };
        let d = core.dims();
        if (batch.obs_dim as usize, batch.act_dim as usize, batch.qpos_dim as usize)
            != (d.obs_dim, d.act_dim, d.qpos_dim)
        {
            return refuse(&self.drops, "dimensions differ from the task's");
        }
        if pacing != Pacing::CreditWindow {
            let in_round = self
                .round
                .as_ref()
                .is_some_and(|r| r.version == batch.policy_version && r.targets.contains_key(&batch.actor));
            if !in_round || batch.sample.len() != batch.action.len() {
                // A late batch of a round given up on, or one without PPO's draws.
                return refuse(
                    &self.drops,
                    if in_round { "a PPO batch without its draws" } else { "not of the open round" },
                );
            }
            if let Some(r) = self.round.as_mut()
                && let Some(t) = r.targets.get_mut(&batch.actor)
            {
                t.1 = Instant::now();
            }
        }
        let missing = batch.seq.saturating_sub(actor.next_seq);
        if batch.seq != actor.next_seq {
            tracing::warn!(actor = %batch.actor, "batch {} after {}: {missing} missing", batch.seq, actor.next_seq);
            // Whichever of the actor's envs the lost batches were of, that stream's open
            // episode now has a hole.
            for &stream in actor.streams.values() {
                core.break_stream(stream);
            }
        }
        if u64::from(batch.env) >= actor.envs {
            // Each env is a replay stream: only the envs the actor joined with.
            return refuse(&self.drops, "an env beyond the actor's");
        }
        actor.next_seq = batch.seq.saturating_add(1);
        actor.last_heard = Instant::now();
        let stream = *actor.streams.entry(batch.env).or_insert_with(|| {
            self.next_stream += 1;
            self.next_stream - 1
        });
        self.summary.batches += 1;
        self.summary.bytes_in += bytes;
        let tally = self.summary.by_actor.entry(batch.actor.clone()).or_default();
        (tally.batches, tally.steps) = (tally.batches + 1, tally.steps + batch.len() as u64);
        tally.missing += missing;
        Ok(Some(NextBatch { batch, start: 0, stream }))
    }

    /// A batch's steps through the core in B-Pref's order ([`LearnerCore::before_step`]: an
    /// evaluation asked of an actor, a round's query sent, the update; then the transition),
    /// publishing the policy and checkpointing as due; then (SAC) the actor's next credit.
    /// With `wait_for_labels` a round's query holds the batch's rest until its labels are in.
    #[allow(clippy::too_many_arguments)]
    fn feed(
        &mut self,
        core: &mut LearnerCore,
        next: NextBatch,
        ep: &Endpoints,
        live: &LiveActors,
        pacing: Pacing,
        wait_for_labels: bool,
        out_dir: &Path,
    ) -> Result<(), ServeError> {
        let NextBatch { batch, start, stream } = next;
        let d = core.dims();
        let (o, a, q) = (d.obs_dim, d.act_dim, d.qpos_dim);
        for i in start..batch.len() {
            if core.done() {
                break;
            }
            // (A held batch begins its step again: the core asks for its evaluation once.)
            let proceed = core.before_step(|core, due| -> Result<Proceed, ServeError> {
                match due {
                    Due::Eval(step) => self.request_eval(core, step, live, &ep.eval)?,
                    Due::Query(query) => {
                        // The round's pairs are in a checkpoint before anyone can answer them:
                        // a learner that dies after their labels are on disk resumes with both.
                        core.checkpoint(out_dir)?;
                        let step = core.step();
                        tracing::info!(query = query.id, pairs = query.pairs.len(), step, "feedback round: query out");
                        Self::send(&mut self.summary, &ep.query, &query)?;
                        self.out_query = Some(OutQuery { query, sent_at: Instant::now() });
                        if wait_for_labels {
                            return Ok(Proceed::Hold);
                        }
                    }
                }
                Ok(Proceed::Update)
            })?;
            if proceed == Proceed::Hold {
                // This step and the batch's rest wait for the labels.
                self.held = Some((batch, i, stream));
                return Ok(());
            }
            let draw = (!batch.sample.is_empty()).then(|| &batch.sample[i * a..][..a]);
            core.push_drawn(
                stream,
                &Transition {
                    obs: &batch.obs[i * o..][..o],
                    action: &batch.action[i * a..][..a],
                    next_obs: &batch.next_obs[i * o..][..o],
                    true_reward: batch.reward[i],
                    terminal: batch.terminal[i],
                    episode_end: batch.episode_end[i],
                    qpos: &batch.qpos[i * q..][..q],
                    predicted_reward: None,
                },
                draw,
            )?;
            if pacing == Pacing::CreditWindow
                && core.policy_acts()
                && self.policy_step.is_none_or(|p| core.step() >= p + self.opts.policy_every)
            {
                self.publish_policy(core, &ep.policy)?;
            }
            if core.step().is_multiple_of(self.opts.checkpoint_every) {
                core.checkpoint(out_dir)?;
            }
        }
        // (The actor may have been replaced while its batch was held.)
        let Some(actor) = self.actors.get_mut(&batch.actor) else { return Ok(()) };
        actor.received = actor.received.saturating_add(batch.len() as u64);
        if pacing == Pacing::CreditWindow {
            let grant = Pace {
                actor: batch.actor.clone(),
                incarnation: actor.incarnation,
                granted: if self.opts.pace { actor.received.saturating_add(actor.window) } else { u64::MAX },
                policy_version: 0,
                finished: false,
                refused: None,
            };
            let t0 = Instant::now();
            put(&ep.pace, &grant)?;
            self.summary.transport_s += t0.elapsed().as_secs_f64();
        }
        Ok(())
    }

    /// The final evaluation (PPO: after the last round's update, however many steps came
    /// in), the actors told to stop, the final weights and reward model written, the summary.
    fn finish(
        mut self,
        mut core: LearnerCore,
        ep: &Endpoints,
        live: &mut LiveActors,
        pacing: Pacing,
        out_dir: &Path,
    ) -> Result<ServeSummary, ServeError> {
        if pacing != Pacing::CreditWindow && core.ppo_update()?.is_some() {
            self.summary.rounds += 1;
        }
        self.publish_policy(&core, &ep.policy)?;
        let n = core.config().num_train_steps;
        self.request_eval(&core, n, live, &ep.eval)?;
        let deadline = Instant::now() + self.opts.eval_timeout;
        while !self.out_evals.is_empty() && Instant::now() < deadline {
            if let Ok(Some(sample)) = ep.evals.recv_timeout(Duration::from_millis(50))
                && let Some(r) = self.decode::<EvalResult>(&sample)
            {
                self.eval_result(&mut core, r)?;
            }
            self.membership(ep, live);
            self.retry_evals(live, &ep.eval)?;
        }
        for (id, a) in &self.actors {
            put(
                &ep.finish,
                &Pace {
                    actor: id.clone(),
                    incarnation: a.incarnation,
                    granted: a.received,
                    policy_version: 0,
                    finished: true,
                    refused: None,
                },
            )?;
        }
        let path = out_dir.join(files::ACTOR_WEIGHTS);
        std::fs::write(&path, core.actor_weights()).map_err(crate::error::io(format!("writing {}", path.display())))?;
        core.save_reward_model(out_dir)?;
        self.summary.steps = core.step();
        self.summary.wall_s = core.wall_s();
        self.summary.labels = core.labels().map_or(0, |l| l.0);
        self.summary.dropped = self.drops.summary();
        let s = &self.summary;
        core.metrics().write(&MetricsLine::Summary {
            step: s.steps,
            wall_s: s.wall_s,
            labels: s.labels,
            queries_sent: s.queries_sent,
            answers_ignored: s.answers_ignored,
            dropped: self.drops.total(),
            transport_s: s.transport_s,
            batches: s.batches,
            bytes_in: s.bytes_in,
            rounds: s.rounds,
            short_rounds: s.short_rounds,
            waited_for_labels_s: s.waited_for_labels_s,
            actors: s.by_actor.clone(),
        })?;
        Ok(self.summary)
    }

    fn decode<M: reed_common::wire::Message>(&mut self, sample: &zenoh::sample::Sample) -> Option<M> {
        let t0 = Instant::now();
        let m = decode_sample::<M>(sample, &self.drops);
        self.summary.transport_s += t0.elapsed().as_secs_f64();
        m
    }

    fn send(
        summary: &mut ServeSummary,
        publisher: &zenoh::pubsub::Publisher<'_>,
        q: &TeacherQuery,
    ) -> Result<(), ServeError> {
        put(publisher, q)?;
        summary.queries_sent += 1;
        Ok(())
    }

    fn join(
        &mut self,
        core: &LearnerCore,
        j: Join,
        live: &LiveActors,
        pace: &zenoh::pubsub::Publisher<'_>,
    ) -> Result<(), ServeError> {
        let d = core.dims();
        let refuse = |why: String| {
            tracing::error!(actor = %j.actor.chars().take(64).collect::<String>(), "refusing an actor: {why}");
            put(
                pace,
                &Pace {
                    actor: j.actor.clone(),
                    incarnation: j.incarnation,
                    granted: 0,
                    policy_version: 0,
                    finished: true,
                    refused: Some(why),
                },
            )
        };
        if self.keys.transitions(&j.actor).is_err() {
            self.drops.record(&self.keys.join(), &WireError::Value("an actor id that is not a key segment".into()));
            return Ok(());
        }
        if let Some(a) = self.actors.get(&j.actor)
            && a.incarnation != j.incarnation
            && !a.gone
            && live.contains(&j.actor)
            && a.last_heard.elapsed() < ACTOR_ID_HELD
        {
            // Counted (and logged once), not logged each time: a forger may send many.
            self.drops.record(&self.keys.join(), &WireError::Value("a join under the id of a live actor".into()));
            let why = format!("actor id {} belongs to a live actor: give this one another --id", j.actor);
            put(
                pace,
                &Pace {
                    actor: j.actor,
                    incarnation: j.incarnation,
                    granted: 0,
                    policy_version: 0,
                    finished: true,
                    refused: Some(why),
                },
            )?;
            return Ok(());
        }
        if j.task != core.task().as_str()
            || (j.obs_dim as usize, j.act_dim as usize, j.qpos_dim as usize) != (d.obs_dim, d.act_dim, d.qpos_dim)
        {
            let why = format!(
                "`--task {}` ({}/{}/{} obs/act/qpos) does not fit this run: `task = \"{}\"` ({}/{}/{})",
                j.task,
                j.obs_dim,
                j.act_dim,
                j.qpos_dim,
                core.task().as_str(),
                d.obs_dim,
                d.act_dim,
                d.qpos_dim
            );
            refuse(why)?;
            return Ok(());
        }
        let known = self.actors.get(&j.actor).is_some_and(|a| a.incarnation == j.incarnation);
        if !known {
            tracing::info!(actor = %j.actor, window = j.window, "actor joined");
            self.actors.insert(
                j.actor.clone(),
                ActorState {
                    incarnation: j.incarnation,
                    envs: j.envs.max(1) as u64,
                    window: j.window,
                    // Credits count in the actor's own steps (it may have joined an earlier
                    // learner process of this run).
                    received: j.sent,
                    next_seq: j.next_seq,
                    streams: HashMap::new(),
                    last_heard: Instant::now(),
                    gone: false,
                },
            );
            // A restarted participant's share of the open round was its old incarnation's
            // (whose steps are gone with it): the new one waits for the next round.
            if let Some(r) = self.round.as_mut()
                && r.targets.remove(&j.actor).is_some()
            {
                tracing::warn!(actor = %j.actor, round = r.version, "actor restarted mid-round: going on without it");
            }
        }
        self.first_join.get_or_insert_with(Instant::now);
        let a = &self.actors[&j.actor];
        let (granted, policy_version) = match (core.ppo_config(), &self.round) {
            // PPO: credit comes with a round; a re-sent join of a participant gets its share again.
            (Some(_), Some(r)) if r.targets.contains_key(&j.actor) => (r.targets[&j.actor].0, r.version),
            (Some(_), _) => (a.received, 0),
            (None, _) if self.opts.pace => (a.received.saturating_add(a.window), 0),
            (None, _) => (u64::MAX, 0),
        };
        put(
            pace,
            &Pace {
                actor: j.actor,
                incarnation: j.incarnation,
                granted,
                policy_version,
                finished: false,
                refused: None,
            },
        )?;
        Ok(())
    }

    /// PPO's rounds: opens the first once the actors joined bring `n_envs` envs (or the join
    /// grace is over); closes the open one when every participant's share is in, or it left,
    /// or (`idle`: nothing is queued) it has been silent for `round_timeout`; then updates
    /// and opens the next with the new policy.
    fn drive_round(
        &mut self,
        core: &mut LearnerCore,
        n_envs: u64,
        rollout: u64,
        idle: bool,
        pace: &zenoh::pubsub::Publisher<'_>,
        policy_pub: &zenoh::pubsub::Publisher<'_>,
    ) -> Result<(), ServeError> {
        if core.done() {
            return Ok(());
        }
        if let Some(r) = &mut self.round {
            let departed = &self.departed;
            let timeout = self.opts.round_timeout;
            let actors = &self.actors;
            r.targets.retain(|id, (target, heard)| {
                let have = actors.get(id).map_or(0, |a| a.received);
                if have >= *target {
                    return true;
                }
                let gone = departed.contains(id);
                let silent = idle && heard.elapsed() > timeout;
                if gone || silent {
                    let why = if gone { "left" } else { "went silent" };
                    tracing::warn!(actor = %id, round = r.version, "actor {why} mid-round: going on without its remaining {} steps", *target - have);
                }
                !(gone || silent)
            });
            let complete =
                r.targets.iter().all(|(id, (target, _))| actors.get(id).is_some_and(|a| a.received >= *target));
            if !complete {
                return Ok(());
            }
            let r = self.round.take().expect("checked");
            self.summary.rounds += 1;
            if r.targets.len() < r.actors_at_start {
                self.summary.short_rounds += 1;
            }
            let steps = core.rollout_len();
            if let Some(st) = core.ppo_update()? {
                tracing::debug!(
                    version = r.version,
                    steps,
                    actors = r.targets.len(),
                    kl = st.approx_kl,
                    "PPO round done in {:.2?}",
                    r.started.elapsed()
                );
            }
            if core.done() {
                return Ok(());
            }
        }
        let alive: Vec<String> = self.actors.keys().filter(|id| !self.departed.contains(*id)).cloned().collect();
        let envs: u64 = alive.iter().map(|id| self.actors[id].envs).sum();
        let grace_over = self.first_join.is_some_and(|t| t.elapsed() > self.opts.join_grace);
        if alive.is_empty() || (self.summary.rounds == 0 && envs < n_envs && !grace_over) {
            return Ok(());
        }
        if self.summary.rounds == 0 && envs != n_envs {
            tracing::warn!("PPO rounds with {envs} envs over {} actors; the config asks for {n_envs}", alive.len());
        }
        self.publish_policy(core, policy_pub)?;
        let version = self.policy_version;
        let mut targets = BTreeMap::new();
        for id in alive {
            let a = &self.actors[&id];
            let target = a.received.saturating_add(a.envs.saturating_mul(rollout));
            put(
                pace,
                &Pace {
                    actor: id.clone(),
                    incarnation: a.incarnation,
                    granted: target,
                    policy_version: version,
                    finished: false,
                    refused: None,
                },
            )?;
            targets.insert(id, (target, Instant::now()));
        }
        let actors_at_start = targets.len();
        self.round = Some(Round { version, targets, started: Instant::now(), actors_at_start });
        Ok(())
    }

    /// Whether the answer was used.
    fn answer(&mut self, core: &mut LearnerCore, a: TeacherAnswer) -> Result<bool, ServeError> {
        // (A peer's string: bounded before it goes into every label's line.)
        let teacher: String = a.teacher.chars().take(256).collect();
        match core.answer(a.id, &a.labels, &teacher) {
            Ok(true) => {
                self.out_query = None;
                let (used, max) = core.labels().unwrap_or((0, 0));
                tracing::info!(query = a.id, teacher = %a.teacher, "labels in: {used}/{max} used");
                Ok(true)
            }
            Ok(false) => {
                self.summary.answers_ignored += 1;
                Ok(false)
            }
            // The labels could not be put on disk: using them would break "on disk before
            // used", and dropping them would lose them. The run stops, saying why (its
            // checkpoint still holds the open query, so `--resume` asks it again).
            Err(e @ CoreError::Round(RoundError::LabelLog(_) | RoundError::Prefs(_))) => Err(e.into()),
            Err(CoreError::Round(e)) => {
                // A wrong-sized answer: drop it, the query stays out and will be resent.
                tracing::warn!(query = a.id, teacher = %a.teacher, "bad answer dropped: {e}");
                self.summary.answers_ignored += 1;
                Ok(false)
            }
            Err(e) => Err(e.into()),
        }
    }

    fn publish_policy(
        &mut self,
        core: &LearnerCore,
        publisher: &zenoh::pubsub::Publisher<'_>,
    ) -> Result<(), ServeError> {
        // Versions follow the step, so they keep increasing across a resume.
        self.policy_version = self.policy_version.max(core.step() + 1);
        self.policy_step = Some(core.step());
        let update = PolicyUpdate { version: self.policy_version, step: core.step(), weights: core.actor_weights() };
        let t0 = Instant::now();
        let bytes = encode(&update);
        *self.latest_policy.lock().expect("no panics holding the policy") = Some(bytes.clone());
        publisher.put(bytes).wait().map_err(zerr)?;
        self.summary.transport_s += t0.elapsed().as_secs_f64();
        Ok(())
    }

    fn current_policy(&self, core: &LearnerCore) -> PolicyUpdate {
        PolicyUpdate { version: self.policy_version, step: core.step(), weights: core.actor_weights() }
    }

    fn request_eval(
        &mut self,
        core: &LearnerCore,
        step: u64,
        live: &LiveActors,
        publisher: &zenoh::pubsub::Publisher<'_>,
    ) -> Result<(), ServeError> {
        let actor = live.iter().find(|a| self.actors.contains_key(*a)).or_else(|| self.actors.keys().next());
        let Some(actor) = actor.cloned() else { return Ok(()) };
        let req = EvalRequest {
            id: self.next_eval_id,
            actor,
            step,
            episodes: core.config().num_eval_episodes as u32,
            policy: self.current_policy(core),
        };
        self.next_eval_id += 1;
        put(publisher, &req)?;
        self.out_evals.push(OutEval { req, sent_at: Instant::now() });
        Ok(())
    }

    /// An evaluation whose actor left or has not answered goes to another live actor.
    fn retry_evals(&mut self, live: &LiveActors, publisher: &zenoh::pubsub::Publisher<'_>) -> Result<(), ServeError> {
        for out in &mut self.out_evals {
            // Gone by its liveliness, or silent: a host cut off with data in flight keeps its
            // token at the router until TCP gives up (deploy/multihost/README.md §5).
            let silent = self.actors.get(&out.req.actor).is_none_or(|a| a.last_heard.elapsed() > ACTOR_SILENT)
                && out.sent_at.elapsed() > ACTOR_SILENT;
            let gone = !live.contains(&out.req.actor) || silent;
            if gone || out.sent_at.elapsed() > self.opts.eval_timeout {
                let heard = |a: &String| self.actors.get(a).is_some_and(|s| s.last_heard.elapsed() <= ACTOR_SILENT);
                let other = live
                    .iter()
                    .find(|a| heard(a) && **a != out.req.actor)
                    .or_else(|| live.iter().find(|a| self.actors.contains_key(*a) && (**a != out.req.actor || !gone)));
                if let Some(other) = other {
                    tracing::warn!(step = out.req.step, "evaluation moved from {} to {other}", out.req.actor);
                    out.req.actor = other.clone();
                    put(publisher, &out.req)?;
                    out.sent_at = Instant::now();
                }
            }
        }
        Ok(())
    }

    fn eval_result(&mut self, core: &mut LearnerCore, r: EvalResult) -> Result<(), ServeError> {
        // Only the addressed actor's answer, for the policy it was sent, with finite returns,
        // is an evaluation (anything else is counted and dropped; the request stays out).
        let Some(i) = self.out_evals.iter().position(|o| o.req.id == r.id) else { return Ok(()) };
        let req = &self.out_evals[i].req;
        let why = if r.actor != req.actor || r.policy_version != req.policy.version || r.step != req.step {
            Some("an evaluation result that does not answer its request")
        } else if r.returns.len() != req.episodes as usize || r.returns.iter().any(|x| !x.is_finite()) {
            Some("an evaluation result without one finite return per episode")
        } else {
            None
        };
        if let Some(why) = why {
            self.drops.record(&self.keys.eval(), &WireError::Value(why.into()));
            return Ok(());
        }
        let out = self.out_evals.remove(i);
        let mean = r.returns.iter().sum::<f64>() / r.returns.len() as f64;
        let success_rate = (!r.successes.is_empty())
            .then(|| r.successes.iter().filter(|&&s| s).count() as f64 / r.successes.len() as f64);
        core.record_eval(out.req.step, mean, success_rate)?;
        self.last_success = success_rate;
        self.summary.evals.push((out.req.step, mean));
        self.last_eval = Some((out.req.step, mean));
        Ok(())
    }
}
