//! The learner role over zenoh: transitions in from any number of actors, the schedule of
//! [`LearnerCore`] run on them, queries out to the teacher and labels back, pacing credits,
//! policies and evaluation requests out.
//!
//! One thread owns the core; everything else is message handling around it, never blocking
//! on a peer: SAC steps go on while a query is out; an unanswered query is sent again after
//! `query_timeout` and whenever a teacher appears (liveliness); the first answer to a query
//! id is used, later ones are ignored. Every received label is on disk (`labels.log`,
//! fsync) before the reward model sees it. Evaluation requests are idempotent by id too: one
//! not answered is put again (its actor answers from its cache), and moved to another actor
//! if its own leaves or goes silent; an answer from any actor it was sent to is taken.
//! Bad messages are counted and dropped.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use reed_common::config::RunConfig;
use reed_common::keys::RunKeys;
use reed_common::runlog::{ActorTally, MetricsLine, Preferences, files};
use reed_envs::TaskSizes;
use reed_net::session::{
    DropCounter, Session, SessionError, control_publisher, decode_sample, fifo_subscriber, liveliness_subscriber,
    liveliness_token, put,
};
use reed_net::wire::{
    EvalRequest, EvalResult, Join, Pace, PolicyUpdate, Refusal, TeacherAnswer, TeacherQuery, TransitionBatch,
    WireError, encode,
};
use zenoh::Wait;
use zenoh::qos::Priority;
use zenoh::sample::SampleKind;

use crate::core::{CoreError, Due, LearnerCore, Proceed};
use crate::eta::{Evaluations, RunEta};
use crate::pebble::RoundError;
use crate::replay::Transition;
use evals::{EvalVerdict, PendingEvals};
use reed_common::fmt_duration;
use roster::{Admission, Fit, Outcome, Pacing, Roster, RoundNow};

mod evals;
mod roster;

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
    /// Ask another actor when an evaluation has not come back after this long (its own is
    /// asked again meanwhile); at the end, how long the run waits for evaluations still out.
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
    /// The session has no credentials (`--insecure-open`): every progress line says so.
    pub open: bool,
    /// `--resume` takes a checkpoint without a MANIFEST (`--accept-unverified`).
    pub unverified: crate::core::checkpoint::Unverified,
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
            open: false,
            unverified: Default::default(),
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
    /// The labels the config asked for, and whether the run learned from them.
    pub label_budget: usize,
    pub preferences: Preferences,
}

struct OutQuery {
    query: TeacherQuery,
    sent_at: Instant,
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
    /// The ETA's model, fed at each progress line.
    eta: RunEta,
    /// When the core opened: the time before the first actor joined is a wait, not work.
    opened: Instant,
}

type Fifo = zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>;
type Publisher = zenoh::pubsub::Publisher<'static>;

/// What the learner listens on and sends to, declared once for the run (dropped with it).
/// A message for one actor: it goes on that actor's own key.
trait ForActor: reed_net::wire::Message {
    fn actor(&self) -> &str;
}
impl ForActor for Pace {
    fn actor(&self) -> &str {
        &self.actor
    }
}
impl ForActor for EvalRequest {
    fn actor(&self) -> &str {
        &self.actor
    }
}

/// What the learner sends each actor on that actor's own key (`pace/<id>`,
/// `eval/request/<id>`), which in a run with credentials only that actor may read
/// (`reed_net::trust`): no actor learns another's incarnation or answers its evaluations.
struct ToActors {
    session: Session,
    keys: RunKeys,
    key: fn(&RunKeys, &str) -> Result<String, reed_common::keys::KeyError>,
    congestion: zenoh::qos::CongestionControl,
    priority: Priority,
}

impl ToActors {
    fn put<M: ForActor>(&self, msg: &M) -> Result<(), ServeError> {
        let key = (self.key)(&self.keys, msg.actor())?;
        self.session
            .put(key, encode(msg))
            .congestion_control(self.congestion)
            .priority(self.priority)
            .wait()
            .map_err(zerr)?;
        Ok(())
    }
}

struct Endpoints {
    joins: Fifo,
    transitions: Fifo,
    answers: Fifo,
    evals: Fifo,
    teachers: Fifo,
    actors_alive: Fifo,
    pace: ToActors,
    policy: Publisher,
    query: Publisher,
    eval: ToActors,
    /// The run's last paces (`Block`: what ends the run may not be dropped).
    finish: ToActors,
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
        let info = reed_net::wire::encode(&reed_net::wire::RunInfo {
            task: core.task().as_str().to_string(),
            obs_dim: d.obs_dim as u32,
            act_dim: d.act_dim as u32,
            qpos_dim: d.nq as u32,
        });
        let info_key = k.run_info();
        let _run_info = s
            .declare_queryable(k.run_info())
            .callback(move |q| {
                let _ = q.reply(info_key.clone(), info.clone()).wait();
            })
            .wait()
            .map_err(zerr)?;
        use zenoh::qos::CongestionControl::{Block, Drop};
        let to_actors =
            |key, congestion, priority| ToActors { session: s.clone(), keys: k.clone(), key, congestion, priority };
        Ok(Endpoints {
            _alive: liveliness_token(s, k.alive("learner", "learner")?)?,
            joins: fifo_subscriber(s, k.all_joins(), 256)?,
            transitions: fifo_subscriber(s, k.all_transitions(), 1024)?,
            answers: fifo_subscriber(s, k.teacher_labels(), 64)?,
            evals: fifo_subscriber(s, k.all_eval_results(), 64)?,
            teachers: liveliness_subscriber(s, k.alive_all("teacher"), 64)?,
            actors_alive: liveliness_subscriber(s, k.alive_all("actor"), 256)?,
            // What goes to actors and teachers may be dropped under congestion (a dead host's
            // link must not stall the router: session.rs); what ends the run may not.
            pace: to_actors(RunKeys::pace, Drop, Priority::InteractiveHigh),
            policy: control_publisher(s, k.policy(), Priority::DataLow)?,
            query: control_publisher(s, k.teacher_query(), Priority::Data)?,
            eval: to_actors(RunKeys::eval_request, Drop, Priority::InteractiveLow),
            finish: to_actors(RunKeys::pace, Block, Priority::InteractiveHigh),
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
    roster: Roster,
    latest_policy: Arc<Mutex<Option<Vec<u8>>>>,
    policy_version: u64,
    policy_step: Option<u64>,
    out_query: Option<OutQuery>,
    /// A batch whose steps from the index on wait for the open query's labels, and its stream.
    held: Option<(TransitionBatch, usize, u32)>,
    evals: PendingEvals,
    last_eval: Option<(u64, f64)>,
    last_success: Option<f64>,
    /// The run's task, as joins and batches must fit it.
    fit: Fit,
}

impl<'a> LearnerService<'a> {
    pub fn new(session: &'a Session, keys: RunKeys, opts: ServeOptions, task: &reed_envs::TaskInfo) -> Self {
        LearnerService {
            fit: Fit::of(task),
            session,
            keys,
            opts,
            drops: Arc::new(DropCounter::default()),
            summary: ServeSummary::default(),
            roster: Roster::default(),
            latest_policy: Arc::new(Mutex::new(None)),
            policy_version: 0,
            policy_step: None,
            out_query: None,
            held: None,
            evals: PendingEvals::default(),
            last_eval: None,
            last_success: None,
        }
    }

    /// Runs `cfg` to its last step with whatever actors and teacher join, then tells the
    /// actors to stop. The task's sizes are the service's (the learner reads them; it steps no
    /// env).
    ///
    /// Each turn of the loop: the progress line (so a run that stands still still says where
    /// it is), membership and control messages (small, never waiting), then at most one batch
    /// of data through the core's schedule.
    pub fn run(mut self, cfg: &RunConfig, out_dir: &Path) -> Result<ServeSummary, ServeError> {
        let mut core = self.open_core(cfg, self.fit.sizes, out_dir)?;
        let ep = Endpoints::declare(self.session, &self.keys, &core, self.latest_policy.clone())?;
        let pacing = match core.ppo_config() {
            Some(p) => Pacing::Rounds { n_envs: p.n_envs as u64, rollout: p.rollout as u64 },
            None => Pacing::CreditWindow { paced: self.opts.pace },
        };
        // (PPO's rounds already wait for their rollouts; a query there is out between them.)
        let wait_for_labels = self.opts.wait_for_labels && matches!(pacing, Pacing::CreditWindow { .. });
        let mut live = LiveActors::new();
        let mut progress = Progress {
            last: Instant::now(),
            window: (Instant::now(), 0),
            // Evaluations run on actors: the learner goes on (or waits) meanwhile.
            eta: RunEta::new(&core, Evaluations::Elsewhere).recording(out_dir),
            opened: Instant::now(),
        };
        tracing::info!(run = %cfg.name, task = %cfg.task, steps = cfg.num_train_steps, "learner waiting for actors on {}", self.keys.all_joins());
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
                progress.eta.at_step(&core, self.waited_s(&progress));
            }
        }
        self.finish(core, &ep, &mut live, pacing, out_dir)
    }

    /// A fresh core, or the checkpoint's; a resumed run's open query goes out again (same id:
    /// a teacher that answered it answers the same).
    fn open_core(&mut self, cfg: &RunConfig, dims: TaskSizes, out_dir: &Path) -> Result<LearnerCore, ServeError> {
        // (`LearnerCore::resume` logs which checkpoint it resumed from.)
        let core = if self.opts.resume {
            LearnerCore::resume(cfg, dims, out_dir, self.opts.unverified)?
        } else {
            LearnerCore::new(cfg, dims, out_dir)?
        };
        if let Some(q) = core.pending_query() {
            self.out_query = Some(OutQuery { query: q.clone(), sent_at: Instant::now() - self.opts.query_timeout });
        }
        Ok(core)
    }

    /// Seconds this learner has waited, which are no work: the labels held for, and the time
    /// before the first actor joined.
    fn waited_s(&self, p: &Progress) -> f64 {
        let before_actors = self.roster.first_join().unwrap_or_else(Instant::now).saturating_duration_since(p.opened);
        self.summary.waited_for_labels_s + before_actors.as_secs_f64()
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
        // (Anyone who reaches this learner can join, label and evaluate.)
        let open = if self.opts.open { " | OPEN: no credentials" } else { "" };
        p.eta.observe(core, self.waited_s(p));
        let eta = p.eta.estimate(core).map_or("-".to_string(), fmt_duration);
        eprintln!(
            "[{}] step {done}/{n} ({:.0}%) | {rate:.0} steps/s | {live_actors} actors live | eval {eval}{labels}{waiting} | ETA {eta}{open}",
            core.config().name,
            100.0 * done as f64 / n as f64,
        );
    }

    /// Actors' liveliness: who is live, who left (a PPO round stops waiting for it).
    fn membership(&mut self, ep: &Endpoints, live: &mut LiveActors) {
        while let Ok(Some(sample)) = ep.actors_alive.try_recv() {
            let id = sample.key_expr().as_str().rsplit('/').next().unwrap_or("").to_string();
            match sample.kind() {
                SampleKind::Put => {
                    self.roster.arrived(&id);
                    live.insert(id);
                }
                SampleKind::Delete => {
                    live.remove(&id);
                    tracing::warn!(actor = %id, "actor left");
                    self.roster.left(&id);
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
            if let Some(j) = self.decode::<Join>(&sample)
                && self.sent_as_itself(&sample, &j.actor)
            {
                self.join(j, live, &ep.pace, pacing)?;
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
            if let Some(r) = self.decode::<EvalResult>(&sample)
                && self.sent_as_itself(&sample, &r.actor)
            {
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
        if !self.sent_as_itself(&sample, &batch.actor) {
            return Ok(None);
        }
        let verdict = self.roster.take(&batch, &self.fit, pacing, Instant::now());
        for &stream in &verdict.broken {
            core.break_stream(stream);
        }
        let (stream, missing) = match verdict.outcome {
            Outcome::Taken { stream, missing } => (stream, missing),
            Outcome::Refused(why) => {
                self.drops.record(key, &WireError::Refused(why));
                return Ok(None);
            }
            Outcome::OutOfBounds { why, expel } => {
                self.drops.record(key, &WireError::Value(why));
                if let Some(refusal) = expel {
                    tracing::error!(actor = %batch.actor, "refusing an actor: {}", refusal.refused.as_deref().unwrap_or(""));
                    ep.pace.put(&refusal)?;
                }
                return Ok(None);
            }
        };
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
        let (o, a, q) = (d.obs_dim, d.act_dim, d.nq);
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
            if matches!(pacing, Pacing::CreditWindow { .. })
                && core.policy_acts()
                && self.policy_step.is_none_or(|p| core.step() >= p + self.opts.policy_every)
            {
                self.publish_policy(core, &ep.policy)?;
            }
            if core.step().is_multiple_of(self.opts.checkpoint_every) {
                core.checkpoint(out_dir)?;
            }
        }
        // (The actor may have been replaced while its batch was held: no credit then.)
        if let Some(grant) = self.roster.credit(&batch.actor, batch.len() as u64, pacing) {
            let t0 = Instant::now();
            ep.pace.put(&grant)?;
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
        if matches!(pacing, Pacing::Rounds { .. }) && core.ppo_update()?.is_some() {
            self.summary.rounds += 1;
        }
        self.publish_policy(&core, &ep.policy)?;
        let n = core.config().num_train_steps;
        self.request_eval(&core, n, live, &ep.eval)?;
        let deadline = Instant::now() + self.opts.eval_timeout;
        let mut said = Instant::now();
        while !self.evals.is_empty() && Instant::now() < deadline {
            if let Ok(Some(sample)) = ep.evals.recv_timeout(Duration::from_millis(50))
                && let Some(r) = self.decode::<EvalResult>(&sample)
            {
                self.eval_result(&mut core, r)?;
            }
            self.membership(ep, live);
            self.retry_evals(live, &ep.eval)?;
            // The progress lines have stopped: say what the run still waits for.
            if said.elapsed() >= self.opts.progress_every {
                said = Instant::now();
                for (step, actor, waited) in self.evals.waiting(said) {
                    tracing::info!("waiting for evaluation at step {step} from actor {actor} ({}s)", waited.as_secs());
                }
            }
        }
        for (step, actor, waited) in self.evals.waiting(Instant::now()) {
            tracing::warn!(
                "no evaluation at step {step}: actor {actor} did not answer in {}s (eval_timeout {:?})",
                waited.as_secs(),
                self.opts.eval_timeout
            );
        }
        for pace in self.roster.finish() {
            ep.finish.put(&pace)?;
        }
        let path = out_dir.join(files::ACTOR_WEIGHTS);
        std::fs::write(&path, core.actor_weights()).map_err(crate::error::io(format!("writing {}", path.display())))?;
        core.save_reward_model(out_dir)?;
        // Finished: nothing is left to estimate.
        let _ = std::fs::remove_file(out_dir.join(files::ETA));
        self.summary.steps = core.step();
        self.summary.wall_s = core.wall_s();
        self.summary.labels = core.labels().map_or(0, |l| l.0);
        self.summary.label_budget = core.labels().map_or(0, |l| l.1);
        self.summary.preferences =
            Preferences::of(core.labels().is_some(), self.summary.labels, self.summary.label_budget);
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
            label_budget: Some(s.label_budget),
            preferences: Some(s.preferences),
        })?;
        Ok(self.summary)
    }

    fn decode<M: reed_net::wire::Message>(&mut self, sample: &zenoh::sample::Sample) -> Option<M> {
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

    /// Whether a message's payload names the actor whose key it came on: the key is who sent
    /// it (with credentials, only that actor may put there); one that claims another actor is
    /// counted and dropped.
    fn sent_as_itself(&self, sample: &zenoh::sample::Sample, actor: &str) -> bool {
        let key = sample.key_expr().as_str();
        let same = RunKeys::actor_of(key) == actor;
        if !same {
            self.drops.record(key, &WireError::Refused(Refusal::NamesAnotherActor));
        }
        same
    }

    /// A join, by [`Roster::admit`]: the actor is told its credit, or why it is refused.
    fn join(&mut self, j: Join, live: &LiveActors, pace: &ToActors, pacing: Pacing) -> Result<(), ServeError> {
        let id_is_key = self.keys.transitions(&j.actor).is_ok();
        match self.roster.admit(&j, &self.fit, id_is_key, live, pacing, Instant::now()) {
            Admission::Refused(why) => self.drops.record(&self.keys.all_joins(), &WireError::Refused(why)),
            Admission::Held(refusal) => {
                // Counted (and logged once), not logged each time: a forger may send many.
                self.drops.record(&self.keys.all_joins(), &WireError::Refused(Refusal::IdHeld));
                pace.put(&refusal)?;
            }
            Admission::Misfit(refusal) => {
                let why = refusal.refused.as_deref().unwrap_or("");
                tracing::error!(actor = %j.actor.chars().take(64).collect::<String>(), "refusing an actor: {why}");
                pace.put(&refusal)?;
            }
            Admission::Admitted { grant, new } => {
                if new {
                    tracing::info!(actor = %j.actor, window = j.window, "actor joined");
                }
                pace.put(&grant)?;
            }
        }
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
        pace: &ToActors,
        policy_pub: &zenoh::pubsub::Publisher<'_>,
    ) -> Result<(), ServeError> {
        if core.done() {
            return Ok(());
        }
        match self.roster.settle_round(idle, self.opts.round_timeout, Instant::now()) {
            RoundNow::Waiting => return Ok(()),
            RoundNow::None => {}
            RoundNow::Complete(r) => {
                self.summary.rounds += 1;
                if r.short() {
                    self.summary.short_rounds += 1;
                }
                let steps = core.rollout_len();
                if let Some(st) = core.ppo_update()? {
                    tracing::debug!(
                        version = r.version,
                        steps,
                        actors = r.participants(),
                        kl = st.approx_kl,
                        "PPO round done in {:.2?}",
                        r.started.elapsed()
                    );
                }
                if core.done() {
                    return Ok(());
                }
            }
        }
        let grace_over = self.roster.first_join().is_some_and(|t| t.elapsed() > self.opts.join_grace);
        if !self.roster.round_ready(n_envs, self.summary.rounds == 0, grace_over) {
            return Ok(());
        }
        self.publish_policy(core, policy_pub)?;
        for grant in self.roster.open_round(self.policy_version, rollout, Instant::now()) {
            pace.put(&grant)?;
        }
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
        requests: &ToActors,
    ) -> Result<(), ServeError> {
        let episodes = core.config().num_eval_episodes as u32;
        let heard = self.roster.last_heard();
        if let Some(req) = self.evals.ask(step, episodes, self.current_policy(core), live, &heard, Instant::now()) {
            requests.put(&req)?;
        }
        Ok(())
    }

    /// Evaluations not answered in time are asked again ([`PendingEvals::resends`]).
    fn retry_evals(&mut self, live: &LiveActors, requests: &ToActors) -> Result<(), ServeError> {
        let heard = self.roster.last_heard();
        for req in self.evals.resends(live, &heard, Instant::now(), self.opts.eval_timeout) {
            requests.put(&req)?;
        }
        Ok(())
    }

    fn eval_result(&mut self, core: &mut LearnerCore, r: EvalResult) -> Result<(), ServeError> {
        let out = match self.evals.take(&r) {
            EvalVerdict::Taken(out) => out,
            EvalVerdict::Repeat => {
                tracing::debug!(step = r.step, actor = %r.actor, "an evaluation answered again: taken already");
                return Ok(());
            }
            EvalVerdict::Refused(why) => {
                // (Counted per kind and logged once by the counter; each one here at debug:
                // a forger may send many.)
                tracing::debug!(step = r.step, actor = %r.actor.chars().take(64).collect::<String>(), "evaluation result dropped: {why}");
                self.drops.record(&self.keys.all_eval_results(), &WireError::Refused(why));
                return Ok(());
            }
        };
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
