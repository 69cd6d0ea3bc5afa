//! The actor's rules, without zenoh: what it may step (the learner's cumulative grants against
//! what it sent), when it joins again, when it gives up on a learner that left, and the
//! answers it keeps for evaluation requests put again. The loop (`service.rs`) passes in what
//! arrived and the time; each rule is tested here on its own.

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use reed_net::wire::{EvalRequest, EvalResult, Pace};

/// Out of credit this long with no pace: the grant may have been lost, join again (at most
/// once a second).
pub const PACE_LOST: Duration = Duration::from_secs(2);

/// Joins again at most this often.
pub const JOIN_EVERY: Duration = Duration::from_secs(1);

/// A client of a router whose learner left and has not granted credit again this long
/// leaves its session for a fresh one. A session that lived through a break at the router
/// (its own link's, or the learner's: zenoh-link-tls drops a TLS link now and then,
/// deploy/multihost/README.md §5) can be left with routes that no longer reach the learner
/// — its joins unanswered, the learner's return never announced — while a fresh session
/// reaches it (measured in tests/tests/netns.rs: an actor paused 70 s, to the run's end).
pub const LEARNER_GONE_REOPEN: Duration = Duration::from_secs(10);

/// The last answers kept, for requests the learner puts again: it does until it has an
/// answer (a request or its answer may be lost on the way), and the same answer goes back
/// instead of the episodes being run again.
pub const EVAL_ANSWERS_KEPT: usize = 8;

/// What a pace is to this incarnation.
#[derive(Debug, PartialEq)]
pub enum PaceEffect {
    /// For another actor or incarnation: nothing.
    NotOurs,
    /// The learner will not take this actor: why.
    Refused(String),
    /// The run is over.
    Finished,
    /// Credit (perhaps none new: grants are cumulative).
    Granted,
}

/// One incarnation's credit: steps granted and sent, batches numbered, and whether a learner
/// is there to grant more.
#[derive(Debug)]
pub struct Ledger {
    pub incarnation: u64,
    envs: u64,
    /// Steps the learner allowed in all, and steps sent.
    pub granted: u64,
    pub sent: u64,
    /// The next batch's sequence number.
    pub seq: u64,
    /// The policy version the granted steps must act with (PPO rounds).
    pub required_version: u64,
    joined: bool,
    last_join: Option<Instant>,
    last_pace: Instant,
    /// When the learner's liveliness went (a client of a router); cleared by the next pace.
    learner_left: Option<Instant>,
}

impl Ledger {
    pub fn new(incarnation: u64, envs: usize, now: Instant) -> Ledger {
        Ledger {
            incarnation,
            envs: envs as u64,
            granted: 0,
            sent: 0,
            seq: 0,
            required_version: 0,
            joined: false,
            last_join: None,
            last_pace: now,
            learner_left: None,
        }
    }

    /// Whether one step of every env would pass the grant.
    pub fn out_of_credit(&self) -> bool {
        self.sent + self.envs > self.granted
    }

    /// A pace on this actor's key. Grants are cumulative, so only the largest matters; a
    /// larger one brings its round's policy version.
    pub fn pace(&mut self, id: &str, p: Pace, now: Instant) -> PaceEffect {
        if p.actor != id || p.incarnation != self.incarnation {
            return PaceEffect::NotOurs;
        }
        if let Some(why) = p.refused {
            return PaceEffect::Refused(why);
        }
        if p.finished {
            return PaceEffect::Finished;
        }
        if p.granted > self.granted {
            self.required_version = self.required_version.max(p.policy_version);
        }
        self.granted = self.granted.max(p.granted);
        (self.joined, self.last_pace, self.learner_left) = (true, now, None);
        PaceEffect::Granted
    }

    /// The learner's liveliness went: its credit was the old learner's, so the actor pauses
    /// until one grants again (`routed`: and counts the time, [`Ledger::reopen_due`]).
    pub fn learner_left(&mut self, routed: bool, now: Instant) {
        (self.joined, self.granted) = (false, self.sent);
        if routed {
            self.learner_left.get_or_insert(now);
        }
    }

    /// A learner appeared: join it (its credit is not known yet).
    pub fn learner_appeared(&mut self) {
        self.joined = false;
    }

    /// Whether to join now: while no learner granted credit, or out of credit with no pace
    /// for [`PACE_LOST`] (paces may be lost under congestion and the learner repeats its
    /// grant); at most every [`JOIN_EVERY`]. The caller sends the join.
    pub fn join_due(&mut self, now: Instant) -> bool {
        let stalled = self.out_of_credit() && now.saturating_duration_since(self.last_pace) > PACE_LOST;
        let due =
            (!self.joined || stalled) && self.last_join.is_none_or(|t| now.saturating_duration_since(t) > JOIN_EVERY);
        if due {
            self.last_join = Some(now);
        }
        due
    }

    /// How long the learner has been gone, once past [`LEARNER_GONE_REOPEN`]: the session is
    /// left for a fresh one.
    pub fn reopen_due(&self, now: Instant) -> Option<Duration> {
        self.learner_left.map(|t| now.saturating_duration_since(t)).filter(|d| *d > LEARNER_GONE_REOPEN)
    }

    /// The number of the batch going out now.
    pub fn next_seq(&mut self) -> u64 {
        self.seq += 1;
        self.seq - 1
    }

    /// `steps` more stepped (their batches may still be filling).
    pub fn stepped(&mut self, steps: u64) {
        self.sent += steps;
    }
}

/// The last [`EVAL_ANSWERS_KEPT`] answers, oldest first, each with the hash of the weights it
/// evaluated. (Ids start again with each learner process: the step, the version and the
/// weights themselves tell requests apart.)
#[derive(Default)]
pub struct EvalAnswers(VecDeque<(EvalResult, u64)>);

impl EvalAnswers {
    /// The answer given to `req` already (weights hashed to `weights`), if kept.
    pub fn answered(&self, req: &EvalRequest, weights: u64) -> Option<&EvalResult> {
        self.0
            .iter()
            .find(|(a, w)| (a.id, a.step, a.policy_version, *w) == (req.id, req.step, req.policy.version, weights))
            .map(|(a, _)| a)
    }

    pub fn keep(&mut self, answer: EvalResult, weights: u64) {
        if self.0.len() == EVAL_ANSWERS_KEPT {
            self.0.pop_front();
        }
        self.0.push_back((answer, weights));
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use reed_net::wire::PolicyUpdate;

    fn ledger(t0: Instant) -> Ledger {
        Ledger::new(7, 2, t0)
    }

    #[test]
    fn credit_is_the_largest_grant_of_this_incarnation_and_a_larger_one_brings_its_version() {
        let t0 = Instant::now();
        let mut l = ledger(t0);
        assert!(l.out_of_credit());
        assert_eq!(l.pace("a0", Pace::grant("a0", 7, 100, 3), t0), PaceEffect::Granted);
        assert_eq!((l.granted, l.required_version), (100, 3));
        // A late, smaller grant changes nothing, not even the version.
        assert_eq!(l.pace("a0", Pace::grant("a0", 7, 50, 9), t0), PaceEffect::Granted);
        assert_eq!((l.granted, l.required_version), (100, 3));
        assert_eq!(l.pace("a0", Pace::grant("a0", 8, 1000, 0), t0), PaceEffect::NotOurs, "another incarnation's");
        assert_eq!(l.pace("a0", Pace::grant("a1", 7, 1000, 0), t0), PaceEffect::NotOurs, "another actor's");
        assert_eq!(l.granted, 100);
        l.stepped(98);
        assert!(!l.out_of_credit(), "two envs, two steps left");
        l.stepped(2);
        assert!(l.out_of_credit());
        assert_eq!((l.next_seq(), l.next_seq(), l.seq), (0, 1, 2));
        assert_eq!(l.pace("a0", Pace::finish("a0", 7, 100), t0), PaceEffect::Finished);
        assert_eq!(l.pace("a0", Pace::refusal("a0", 7, "no".into()), t0), PaceEffect::Refused("no".into()));
    }

    #[test]
    fn it_joins_until_granted_and_again_when_a_grant_seems_lost_at_most_once_a_second() {
        let t0 = Instant::now();
        let mut l = ledger(t0);
        assert!(l.join_due(t0));
        assert!(!l.join_due(t0 + Duration::from_millis(500)), "at most every second");
        assert!(l.join_due(t0 + Duration::from_millis(1001)), "no grant yet");
        l.pace("a0", Pace::grant("a0", 7, 10, 0), t0 + Duration::from_secs(2));
        assert!(!l.join_due(t0 + Duration::from_secs(3)), "granted, with credit");
        l.stepped(10);
        assert!(!l.join_due(t0 + Duration::from_secs(3)), "out of credit, but a pace came just now");
        assert!(l.join_due(t0 + Duration::from_secs(2) + PACE_LOST + Duration::from_millis(1)), "the grant seems lost");
    }

    #[test]
    fn a_learner_that_left_takes_its_credit_and_a_routed_actor_reopens_after_a_while() {
        let t0 = Instant::now();
        let mut l = ledger(t0);
        l.pace("a0", Pace::grant("a0", 7, 100, 0), t0);
        l.stepped(20);
        l.learner_left(true, t0);
        assert!(l.out_of_credit(), "the old learner's credit is gone");
        assert!(l.join_due(t0 + Duration::from_secs(2)));
        assert_eq!(l.reopen_due(t0 + LEARNER_GONE_REOPEN), None);
        assert!(l.reopen_due(t0 + LEARNER_GONE_REOPEN + Duration::from_millis(1)).is_some());
        // A pace from a learner that is back: no reopening.
        l.pace("a0", Pace::grant("a0", 7, 120, 0), t0 + Duration::from_secs(3));
        assert_eq!(l.reopen_due(t0 + Duration::from_secs(60)), None);
        // A peer (no router) waits for its learner however long.
        l.learner_left(false, t0);
        assert_eq!(l.reopen_due(t0 + Duration::from_secs(60)), None);
    }

    #[test]
    fn an_answer_is_given_again_only_to_the_same_request_of_the_same_weights() {
        let req = EvalRequest {
            id: 1,
            actor: "a0".into(),
            step: 1000,
            episodes: 2,
            policy: PolicyUpdate { version: 5, step: 1000, weights: vec![1, 2] },
        };
        let answer = EvalResult {
            id: 1,
            actor: "a0".into(),
            step: 1000,
            policy_version: 5,
            returns: vec![1.0, 2.0],
            successes: vec![],
        };
        let mut kept = EvalAnswers::default();
        kept.keep(answer.clone(), 42);
        assert_eq!(kept.answered(&req, 42), Some(&answer));
        assert_eq!(kept.answered(&req, 43), None, "other weights: a new learner's request");
        assert_eq!(kept.answered(&EvalRequest { step: 2000, ..req.clone() }, 42), None);
        for i in 0..EVAL_ANSWERS_KEPT as u64 {
            kept.keep(EvalResult { id: 10 + i, ..answer.clone() }, 42);
        }
        assert_eq!(kept.answered(&req, 42), None, "only the last {EVAL_ANSWERS_KEPT} are kept");
    }
}
