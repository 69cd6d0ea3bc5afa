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

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::path::Path;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use reed_common::config::RunConfig;
use reed_common::keys::RunKeys;
use reed_common::runlog::{ActorTally, MetricsLine, Preferences, files};
use reed_common::session::{
    DropCounter, Session, SessionError, control_publisher, decode_sample, fifo_subscriber, liveliness_subscriber,
    liveliness_token, put,
};
use reed_common::wire::{
    EvalRequest, EvalResult, Join, Pace, PolicyUpdate, TeacherAnswer, TeacherQuery, TransitionBatch, WireError, encode,
};
use reed_envs::TaskSizes;
use zenoh::Wait;
use zenoh::qos::Priority;
use zenoh::sample::SampleKind;

use crate::core::{CoreError, Due, LearnerCore, Proceed};
use crate::eta::{Evaluations, RunEta};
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

struct ActorState {
    incarnation: u64,
    envs: u64,
    window: u64,
    received: u64,
    next_seq: u64,
    /// Replay stream of each of its envs.
    streams: HashMap<u32, u32>,
    /// When it joined (or joined again) or last sent a batch.
    last_heard: Instant,
    /// Its id's liveliness token went away since: this incarnation is gone.
    gone: bool,
    /// Its batches refused for values outside the task's bounds.
    out_of_bounds: u32,
}

/// Batches outside the task's bounds an actor may send before it is told to stop: one may be
/// a physics blow-up MuJoCo did not flag (its stream is broken, the batch dropped); more are
/// an actor that should not be in this run.
const OUT_OF_BOUNDS_TOLERATED: u32 = 2;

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

/// An evaluation not answered yet is put again to its actor after this long, then after twice
/// that, up to [`EVAL_RESEND_MAX`]. A request goes out with `Drop` (session.rs) and carries
/// the policy's weights, several 64 KB fragments: zenoh drops it, while `put` returns Ok,
/// when its priority's two batches are not freed within `wait_before_drop` (1 ms; 50 ms over
/// all the fragments) — a busy host is enough. Only the learner can notice, by the answer
/// not coming. The actor answers a request it has answered from its cache, so a request put
/// again costs no episodes.
const EVAL_RESEND_FIRST: Duration = Duration::from_secs(2);
const EVAL_RESEND_MAX: Duration = Duration::from_secs(30);

/// An evaluation asked of an actor and not answered yet.
#[derive(Debug)]
struct OutEval {
    req: EvalRequest,
    /// Every actor it was sent to: any of them may answer (one it moved off may have been
    /// evaluating it, slowed by the learner's SPR on the same cores, and answer after).
    asked: BTreeSet<String>,
    /// When it was first asked (the wait at the end says how long), when `req.actor` was
    /// given it (silence and `eval_timeout` count from then), and when it was last put.
    first_asked: Instant,
    addressed_at: Instant,
    last_put: Instant,
    /// Puts to `req.actor` since it was given it.
    puts: u32,
}

impl OutEval {
    fn new(req: EvalRequest, now: Instant) -> OutEval {
        let asked = BTreeSet::from([req.actor.clone()]);
        OutEval { req, asked, first_asked: now, addressed_at: now, last_put: now, puts: 1 }
    }

    /// Gives the request to `actor`, put now.
    fn address(&mut self, actor: &str, now: Instant) {
        self.req.actor = actor.to_string();
        self.asked.insert(actor.to_string());
        (self.addressed_at, self.last_put, self.puts) = (now, now, 1);
    }

    /// How long after its last put the request is put again to the same actor.
    fn resend_after(&self) -> Duration {
        EVAL_RESEND_FIRST.saturating_mul(1 << self.puts.saturating_sub(1).min(8)).min(EVAL_RESEND_MAX)
    }
}

/// What an evaluation result is to the evaluations out.
#[derive(Debug)]
enum EvalVerdict {
    /// It answers this evaluation, now no longer out.
    Taken(OutEval),
    /// It answers an evaluation taken already (the actor answered a request put again).
    Repeat,
    /// A bad message: why (it is counted and dropped; a request it names stays out).
    Refused(&'static str),
}

/// The evaluations asked of actors and not answered yet: whom each is asked, when it is asked
/// again or of another actor, and whether a result answers one. Bookkeeping only — the
/// caller passes the time and the actors' state in and puts what it is handed — so the
/// orders of events that lose an evaluation are tested without zenoh.
#[derive(Default)]
struct PendingEvals {
    out: Vec<OutEval>,
    next_id: u64,
    /// Ids answered already: an answer to one again is a repeat, not a bad message.
    taken: BTreeSet<u64>,
}

impl PendingEvals {
    fn is_empty(&self) -> bool {
        self.out.is_empty()
    }

    /// A request for `step`'s evaluation of `policy`, to a live actor the learner knows (else
    /// any it knows; none: `None`, no evaluation); the caller puts it.
    fn ask(
        &mut self,
        step: u64,
        episodes: u32,
        policy: PolicyUpdate,
        live: &LiveActors,
        heard: &BTreeMap<String, Instant>,
        now: Instant,
    ) -> Option<EvalRequest> {
        let actor = live.iter().find(|a| heard.contains_key(*a)).or_else(|| heard.keys().next())?.clone();
        let req = EvalRequest { id: self.next_id, actor, step, episodes, policy };
        self.next_id += 1;
        self.out.push(OutEval::new(req.clone(), now));
        Some(req)
    }

    /// The requests to put now. One whose actor left goes to another live actor; one whose
    /// actor is silent, or has not answered in `eval_timeout`, to another live actor heard
    /// from recently, if there is one. Otherwise it is put again to its own actor while that
    /// one is live, backing off ([`EVAL_RESEND_FIRST`]). `heard`: when each actor the learner
    /// knows last sent.
    fn resends(
        &mut self,
        live: &LiveActors,
        heard: &BTreeMap<String, Instant>,
        now: Instant,
        eval_timeout: Duration,
    ) -> Vec<EvalRequest> {
        let recent = |a: &String| heard.get(a).is_some_and(|t| now.saturating_duration_since(*t) <= ACTOR_SILENT);
        let mut again = Vec::new();
        for out in &mut self.out {
            let addressed = now.saturating_duration_since(out.addressed_at);
            let left = !live.contains(&out.req.actor);
            // Silent: a host cut off with data in flight keeps its token at the router until
            // TCP gives up (deploy/multihost/README.md §5). (An actor out of credit, or busy
            // evaluating, is silent too: it is asked again below if no one else is heard.)
            let silent = !recent(&out.req.actor) && addressed > ACTOR_SILENT;
            let heard_other = live.iter().find(|a| recent(a) && **a != out.req.actor);
            let other = if left {
                heard_other.or_else(|| live.iter().find(|a| heard.contains_key(*a) && **a != out.req.actor))
            } else if silent || addressed > eval_timeout {
                heard_other
            } else {
                None
            };
            if let Some(other) = other.cloned() {
                tracing::warn!(step = out.req.step, "evaluation moved from {} to {other}", out.req.actor);
                out.address(&other, now);
                again.push(out.req.clone());
            } else if !left && now.saturating_duration_since(out.last_put) >= out.resend_after() {
                tracing::debug!(step = out.req.step, actor = %out.req.actor, puts = out.puts, "evaluation not answered: asking again");
                (out.last_put, out.puts) = (now, out.puts.saturating_add(1));
                again.push(out.req.clone());
            }
        }
        again
    }

    /// Whether `r` answers an evaluation out: an answer from an actor it was sent to, for
    /// the policy and step it was sent with, with one finite return per episode, is the
    /// evaluation. One to an evaluation taken already is a repeat; anything else is refused.
    fn take(&mut self, r: &EvalResult) -> EvalVerdict {
        let Some(i) = self.out.iter().position(|o| o.req.id == r.id) else {
            return if self.taken.contains(&r.id) {
                EvalVerdict::Repeat
            } else {
                EvalVerdict::Refused("an evaluation result for no request of this learner")
            };
        };
        let out = &self.out[i];
        let req = &out.req;
        if !out.asked.contains(&r.actor) || r.policy_version != req.policy.version || r.step != req.step {
            EvalVerdict::Refused("an evaluation result that does not answer its request")
        } else if r.returns.len() != req.episodes as usize || r.returns.iter().any(|x| !x.is_finite()) {
            EvalVerdict::Refused("an evaluation result without one finite return per episode")
        } else {
            self.taken.insert(r.id);
            EvalVerdict::Taken(self.out.remove(i))
        }
    }

    /// Each evaluation out: its step, its actor, and how long since it was first asked.
    fn waiting(&self, now: Instant) -> impl Iterator<Item = (u64, &str, Duration)> {
        self.out.iter().map(move |o| (o.req.step, o.req.actor.as_str(), now.saturating_duration_since(o.first_asked)))
    }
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
    /// The ETA's model, fed at each progress line.
    eta: RunEta,
    /// When the core opened: the time before the first actor joined is a wait, not work.
    opened: Instant,
}

type Fifo = zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>;
type Publisher = zenoh::pubsub::Publisher<'static>;

/// What the learner listens on and sends to, declared once for the run (dropped with it).
/// A message for one actor: it goes on that actor's own key.
trait ForActor: reed_common::wire::Message {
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
/// (`reed_common::trust`): no actor learns another's incarnation or answers its evaluations.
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
        let info = reed_common::wire::encode(&reed_common::wire::RunInfo {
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
    actors: BTreeMap<String, ActorState>,
    next_stream: u32,
    latest_policy: Arc<Mutex<Option<Vec<u8>>>>,
    policy_version: u64,
    policy_step: Option<u64>,
    out_query: Option<OutQuery>,
    /// A batch whose steps from the index on wait for the open query's labels, and its stream.
    held: Option<(TransitionBatch, usize, u32)>,
    evals: PendingEvals,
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
            evals: PendingEvals::default(),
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
    pub fn run(mut self, cfg: &RunConfig, dims: TaskSizes, out_dir: &Path) -> Result<ServeSummary, ServeError> {
        let mut core = self.open_core(cfg, dims, out_dir)?;
        let ep = Endpoints::declare(self.session, &self.keys, &core, self.latest_policy.clone())?;
        let pacing = match core.ppo_config() {
            Some(p) => Pacing::Rounds { n_envs: p.n_envs as u64, rollout: p.rollout as u64 },
            None => Pacing::CreditWindow,
        };
        // (PPO's rounds already wait for their rollouts; a query there is out between them.)
        let wait_for_labels = self.opts.wait_for_labels && pacing == Pacing::CreditWindow;
        let mut live = LiveActors::new();
        let mut progress = Progress {
            last: Instant::now(),
            window: (Instant::now(), 0),
            // Evaluations run on actors: the learner goes on (or waits) meanwhile.
            eta: RunEta::new(&core, Evaluations::Elsewhere),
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
        // Waits are no work: the labels held for, and the time before the first actor joined.
        let before_actors = self.first_join.unwrap_or_else(Instant::now).saturating_duration_since(p.opened);
        p.eta.observe(core, self.summary.waited_for_labels_s + before_actors.as_secs_f64());
        let eta = p.eta.remaining_s(core).map_or("-".to_string(), fmt_duration);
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
            if let Some(j) = self.decode::<Join>(&sample)
                && self.sent_as_itself(&sample, &j.actor)
            {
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
        let refuse = |drops: &DropCounter, why: &str| {
            drops.record(key, &WireError::Shape(why.into()));
            Ok(None)
        };
        if self.actors.get(&batch.actor).is_none_or(|a| a.incarnation != batch.incarnation) {
            // A batch of an incarnation that never joined, or one that has been replaced.
            return refuse(&self.drops, "unknown actor incarnation");
        }
        let d = core.dims();
        if (batch.obs_dim as usize, batch.act_dim as usize, batch.qpos_dim as usize) != (d.obs_dim, d.act_dim, d.nq) {
            return refuse(&self.drops, "dimensions differ from the task's");
        }
        let b = core.task().bounds();
        if let Some(why) = batch.outside_bounds(b.obs_abs, b.qpos_abs, b.reward) {
            // Dropped and counted, and the actor's open episodes let go (they have a hole
            // now). Past a few, no honest actor sends this: it is told and forgotten (its
            // later batches are an unknown incarnation's).
            self.drops.record(key, &WireError::Value(why.clone()));
            let actor = self.actors.get_mut(&batch.actor).expect("checked above");
            actor.out_of_bounds += 1;
            for &stream in actor.streams.values() {
                core.break_stream(stream);
            }
            if actor.out_of_bounds > OUT_OF_BOUNDS_TOLERATED {
                let why = format!("{} batches outside {}'s bounds, the last: {why}", actor.out_of_bounds, core.task());
                tracing::error!(actor = %batch.actor, "refusing an actor: {why}");
                ep.pace.put(&Pace::refusal(&batch.actor, batch.incarnation, why))?;
                self.actors.remove(&batch.actor);
            }
            return Ok(None);
        }
        let Some(actor) = self.actors.get_mut(&batch.actor) else { return Ok(None) };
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
        if batch.seq < actor.next_seq {
            // A stream never goes back: a replay of old batches, not new steps.
            self.drops.record(key, &WireError::Shape("a batch older than one taken".into()));
            return Ok(None);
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
        if pacing != Pacing::CreditWindow && core.ppo_update()?.is_some() {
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
        for (id, a) in &self.actors {
            ep.finish.put(&Pace {
                actor: id.clone(),
                incarnation: a.incarnation,
                granted: a.received,
                policy_version: 0,
                finished: true,
                refused: None,
            })?;
        }
        let path = out_dir.join(files::ACTOR_WEIGHTS);
        std::fs::write(&path, core.actor_weights()).map_err(crate::error::io(format!("writing {}", path.display())))?;
        core.save_reward_model(out_dir)?;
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

    /// Whether a message's payload names the actor whose key it came on: the key is who sent
    /// it (with credentials, only that actor may put there); one that claims another actor is
    /// counted and dropped.
    fn sent_as_itself(&self, sample: &zenoh::sample::Sample, actor: &str) -> bool {
        let key = sample.key_expr().as_str();
        let same = RunKeys::actor_of(key) == actor;
        if !same {
            self.drops.record(key, &WireError::Value("a message naming another actor than its key".into()));
        }
        same
    }

    fn join(&mut self, core: &LearnerCore, j: Join, live: &LiveActors, pace: &ToActors) -> Result<(), ServeError> {
        let d = core.dims();
        let refuse = |why: String| {
            tracing::error!(actor = %j.actor.chars().take(64).collect::<String>(), "refusing an actor: {why}");
            pace.put(&Pace::refusal(&j.actor, j.incarnation, why))
        };
        if self.keys.transitions(&j.actor).is_err() {
            self.drops
                .record(&self.keys.all_joins(), &WireError::Value("an actor id that is not a key segment".into()));
            return Ok(());
        }
        if let Some(a) = self.actors.get(&j.actor)
            && a.incarnation != j.incarnation
            && !a.gone
            && live.contains(&j.actor)
            && a.last_heard.elapsed() < ACTOR_ID_HELD
        {
            // Counted (and logged once), not logged each time: a forger may send many.
            self.drops.record(&self.keys.all_joins(), &WireError::Value("a join under the id of a live actor".into()));
            let why = format!("actor id {} belongs to a live actor: give this one another --id", j.actor);
            pace.put(&Pace::refusal(&j.actor, j.incarnation, why))?;
            return Ok(());
        }
        if j.task != core.task().as_str()
            || (j.obs_dim as usize, j.act_dim as usize, j.qpos_dim as usize) != (d.obs_dim, d.act_dim, d.nq)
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
                d.nq
            );
            refuse(why)?;
            return Ok(());
        }
        let known = self.actors.get(&j.actor).is_some_and(|a| a.incarnation == j.incarnation);
        if let Some(a) = self.actors.get_mut(&j.actor)
            && known
        {
            // A join again (it is out of credit, e.g. while SPR held this loop) is word from
            // it: it is not silent, and its evaluation does not move off it.
            a.last_heard = Instant::now();
        }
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
                    out_of_bounds: 0,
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
        pace.put(&Pace {
            actor: j.actor,
            incarnation: j.incarnation,
            granted,
            policy_version,
            finished: false,
            refused: None,
        })?;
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
            pace.put(&Pace {
                actor: id.clone(),
                incarnation: a.incarnation,
                granted: target,
                policy_version: version,
                finished: false,
                refused: None,
            })?;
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
        requests: &ToActors,
    ) -> Result<(), ServeError> {
        let episodes = core.config().num_eval_episodes as u32;
        let heard = self.last_heard();
        if let Some(req) = self.evals.ask(step, episodes, self.current_policy(core), live, &heard, Instant::now()) {
            requests.put(&req)?;
        }
        Ok(())
    }

    /// When each actor the learner knows last sent.
    fn last_heard(&self) -> BTreeMap<String, Instant> {
        self.actors.iter().map(|(id, a)| (id.clone(), a.last_heard)).collect()
    }

    /// Evaluations not answered in time are asked again ([`PendingEvals::resends`]).
    fn retry_evals(&mut self, live: &LiveActors, requests: &ToActors) -> Result<(), ServeError> {
        let heard = self.last_heard();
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
                self.drops.record(&self.keys.all_eval_results(), &WireError::Value(why.into()));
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

#[cfg(test)]
mod tests {
    //! The evaluations' bookkeeping in the orders of events that lost one (issue 34): the
    //! evaluation due on the last feedback round's step (25000 of `quick`'s 30000), asked
    //! just before REED's SPR training holds the learner's loop for a while.
    use super::*;

    const ROUND_STEP: u64 = 25_000;
    const EPISODES: u32 = 5;
    const EVAL_TIMEOUT: Duration = Duration::from_secs(120);

    fn policy(version: u64) -> PolicyUpdate {
        PolicyUpdate { version, step: ROUND_STEP, weights: Vec::new() }
    }

    fn actors(ids: &[&str]) -> LiveActors {
        ids.iter().map(|id| id.to_string()).collect()
    }

    fn heard_at(ids: &[&str], at: Instant) -> BTreeMap<String, Instant> {
        ids.iter().map(|id| (id.to_string(), at)).collect()
    }

    /// `actor`'s answer to `req`, as `serve_evals` sends it.
    fn answer(req: &EvalRequest, actor: &str) -> EvalResult {
        EvalResult {
            id: req.id,
            actor: actor.into(),
            step: req.step,
            policy_version: req.policy.version,
            returns: vec![100.0; req.episodes as usize],
            successes: Vec::new(),
        }
    }

    #[test]
    fn a_round_steps_request_lost_on_the_way_is_asked_again_before_the_run_ends() {
        // One actor, a0, live and sending batches throughout. The request for step 25000
        // goes out (zenoh's `Drop` may lose it while `put` returns Ok) and nothing answers.
        let t0 = Instant::now();
        let mut evals = PendingEvals::default();
        let live = actors(&["a0"]);
        let req = evals.ask(ROUND_STEP, EPISODES, policy(25_001), &live, &heard_at(&["a0"], t0), t0).unwrap();
        assert_eq!(req.actor, "a0");
        // SPR trains, the round's labels come in, a0's batches keep coming: the run's last 5000
        // steps take about a minute, well inside `eval_timeout`.
        let mut asked_again = Vec::new();
        for s in 1..=60 {
            let now = t0 + Duration::from_secs(s);
            asked_again.extend(evals.resends(&live, &heard_at(&["a0"], now), now, EVAL_TIMEOUT));
        }
        assert!(
            asked_again.iter().any(|r| r.id == req.id && r.actor == "a0"),
            "an unanswered request is put again to its live actor before the run's end"
        );
        // The answer to the request put again is the evaluation.
        assert!(matches!(evals.take(&answer(&req, "a0")), EvalVerdict::Taken(o) if o.req.step == ROUND_STEP));
        assert!(evals.is_empty());
    }

    #[test]
    fn at_the_end_a_lone_actor_out_of_credit_is_asked_again_rather_than_waited_out() {
        // The run is done: no credit, so a0 sends no batch and looks silent, but its
        // liveliness is up; the round step's request is still out, and a0 is the only actor.
        let t0 = Instant::now();
        let mut evals = PendingEvals::default();
        let live = actors(&["a0"]);
        let req = evals.ask(ROUND_STEP, EPISODES, policy(25_001), &live, &heard_at(&["a0"], t0), t0).unwrap();
        let end = t0 + Duration::from_secs(65);
        let last_batch = heard_at(&["a0"], end);
        let mut asked_again = Vec::new();
        for s in 1..=EVAL_TIMEOUT.as_secs() {
            let now = end + Duration::from_secs(s);
            asked_again.extend(evals.resends(&live, &last_batch, now, EVAL_TIMEOUT));
        }
        assert!(asked_again.iter().any(|r| r.id == req.id && r.actor == "a0"), "the one live actor is asked again");
    }

    #[test]
    fn the_first_actors_answer_is_taken_after_its_request_moved_while_spr_trained() {
        // Two actors. The request goes to a0, which evaluates it (sending no batch meanwhile);
        // SPR holds the learner's loop 20 s. After it, a1's batch is read first: a1 is
        // heard, a0 has been silent past ACTOR_SILENT, and the request moves to a1.
        let t0 = Instant::now();
        let mut evals = PendingEvals::default();
        let live = actors(&["a0", "a1"]);
        let req = evals.ask(ROUND_STEP, EPISODES, policy(25_001), &live, &heard_at(&["a0", "a1"], t0), t0).unwrap();
        assert_eq!(req.actor, "a0");
        let after_spr = t0 + Duration::from_secs(20);
        let heard = BTreeMap::from([("a0".to_string(), t0), ("a1".to_string(), after_spr)]);
        let moved = evals.resends(&live, &heard, after_spr, EVAL_TIMEOUT);
        assert_eq!(moved.iter().map(|r| r.actor.as_str()).collect::<Vec<_>>(), ["a1"]);
        // a0's answer, slowed by SPR on the same cores, comes a moment later. It is the
        // evaluation of that policy at that step, whoever the request was last addressed to.
        assert!(
            matches!(evals.take(&answer(&req, "a0")), EvalVerdict::Taken(o) if o.req.step == ROUND_STEP),
            "an answer from an actor the request was sent to is taken"
        );
        // a1's answer comes after: a repeat, not a bad message.
        assert!(matches!(evals.take(&answer(&req, "a1")), EvalVerdict::Repeat));
    }

    #[test]
    fn a_repeated_answer_is_no_bad_message_and_one_to_no_request_is() {
        let t0 = Instant::now();
        let mut evals = PendingEvals::default();
        let live = actors(&["a0"]);
        let req = evals.ask(ROUND_STEP, EPISODES, policy(25_001), &live, &heard_at(&["a0"], t0), t0).unwrap();
        assert!(matches!(evals.take(&answer(&req, "a0")), EvalVerdict::Taken(_)));
        // The actor answers a request put again from its cache: the same result twice.
        assert!(matches!(evals.take(&answer(&req, "a0")), EvalVerdict::Repeat));
        // An id this learner never gave out: counted and dropped.
        let stray = EvalResult { id: 7, ..answer(&req, "a0") };
        assert!(matches!(evals.take(&stray), EvalVerdict::Refused(_)));
    }

    #[test]
    fn an_answer_for_another_step_policy_or_actor_or_without_its_returns_is_refused() {
        let t0 = Instant::now();
        let mut evals = PendingEvals::default();
        let live = actors(&["a0", "a1"]);
        let req = evals.ask(ROUND_STEP, EPISODES, policy(25_001), &live, &heard_at(&["a0", "a1"], t0), t0).unwrap();
        let good = answer(&req, "a0");
        for bad in [
            EvalResult { step: ROUND_STEP + 1, ..good.clone() },
            EvalResult { policy_version: 1, ..good.clone() },
            // a1 was never asked.
            EvalResult { actor: "a1".into(), ..good.clone() },
            EvalResult { returns: vec![1.0; EPISODES as usize - 1], ..good.clone() },
            EvalResult { returns: vec![f64::NAN; EPISODES as usize], ..good.clone() },
        ] {
            assert!(matches!(evals.take(&bad), EvalVerdict::Refused(_)), "{bad:?}");
        }
        assert!(matches!(evals.take(&good), EvalVerdict::Taken(_)), "the request stayed out");
    }
}
