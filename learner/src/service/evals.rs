//! The evaluations asked of actors and not answered yet: whom each is asked, when it is asked
//! again or of another actor, and whether a result answers one. Bookkeeping only — the
//! service passes the time and the actors' state in and puts what it is handed — so the
//! orders of events that lose an evaluation are tested without zenoh.

use std::collections::{BTreeMap, BTreeSet};
use std::time::{Duration, Instant};

use reed_net::wire::{EvalRequest, EvalResult, PolicyUpdate, Refusal};

use super::LiveActors;

/// An actor that sent nothing for this long is not asked to evaluate (its request moves on).
const ACTOR_SILENT: Duration = Duration::from_secs(15);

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
pub(super) struct OutEval {
    pub(super) req: EvalRequest,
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
pub(super) enum EvalVerdict {
    /// It answers this evaluation, now no longer out.
    Taken(OutEval),
    /// It answers an evaluation taken already (the actor answered a request put again).
    Repeat,
    /// A bad message: why (it is counted and dropped; a request it names stays out).
    Refused(Refusal),
}

/// The evaluations asked of actors and not answered yet: whom each is asked, when it is asked
/// again or of another actor, and whether a result answers one. Bookkeeping only — the
/// caller passes the time and the actors' state in and puts what it is handed — so the
/// orders of events that lose an evaluation are tested without zenoh.
#[derive(Default)]
pub(super) struct PendingEvals {
    out: Vec<OutEval>,
    next_id: u64,
    /// Ids answered already: an answer to one again is a repeat, not a bad message.
    taken: BTreeSet<u64>,
}

impl PendingEvals {
    pub(super) fn is_empty(&self) -> bool {
        self.out.is_empty()
    }

    /// A request for `step`'s evaluation of `policy`, to a live actor the learner knows (else
    /// any it knows; none: `None`, no evaluation); the caller puts it.
    pub(super) fn ask(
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
    pub(super) fn resends(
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
    pub(super) fn take(&mut self, r: &EvalResult) -> EvalVerdict {
        let Some(i) = self.out.iter().position(|o| o.req.id == r.id) else {
            return if self.taken.contains(&r.id) {
                EvalVerdict::Repeat
            } else {
                EvalVerdict::Refused(Refusal::EvalForNoRequest)
            };
        };
        let out = &self.out[i];
        let req = &out.req;
        if !out.asked.contains(&r.actor) || r.policy_version != req.policy.version || r.step != req.step {
            EvalVerdict::Refused(Refusal::EvalNotItsRequest)
        } else if r.returns.len() != req.episodes as usize || r.returns.iter().any(|x| !x.is_finite()) {
            EvalVerdict::Refused(Refusal::EvalReturns)
        } else {
            self.taken.insert(r.id);
            EvalVerdict::Taken(self.out.remove(i))
        }
    }

    /// Each evaluation out: its step, its actor, and how long since it was first asked.
    pub(super) fn waiting(&self, now: Instant) -> impl Iterator<Item = (u64, &str, Duration)> {
        self.out.iter().map(move |o| (o.req.step, o.req.actor.as_str(), now.saturating_duration_since(o.first_asked)))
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
        assert!(matches!(evals.take(&stray), EvalVerdict::Refused(Refusal::EvalForNoRequest)));
    }

    #[test]
    fn an_answer_for_another_step_policy_or_actor_or_without_its_returns_is_refused() {
        let t0 = Instant::now();
        let mut evals = PendingEvals::default();
        let live = actors(&["a0", "a1"]);
        let req = evals.ask(ROUND_STEP, EPISODES, policy(25_001), &live, &heard_at(&["a0", "a1"], t0), t0).unwrap();
        let good = answer(&req, "a0");
        let (mismatch, returns) = (Refusal::EvalNotItsRequest, Refusal::EvalReturns);
        for (bad, why) in [
            (EvalResult { step: ROUND_STEP + 1, ..good.clone() }, mismatch),
            (EvalResult { policy_version: 1, ..good.clone() }, mismatch),
            // a1 was never asked.
            (EvalResult { actor: "a1".into(), ..good.clone() }, mismatch),
            (EvalResult { returns: vec![1.0; EPISODES as usize - 1], ..good.clone() }, returns),
            (EvalResult { returns: vec![f64::NAN; EPISODES as usize], ..good.clone() }, returns),
        ] {
            assert!(matches!(evals.take(&bad), EvalVerdict::Refused(r) if r == why), "{bad:?}");
        }
        assert!(matches!(evals.take(&good), EvalVerdict::Taken(_)), "the request stayed out");
    }
}
