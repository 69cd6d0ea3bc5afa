//! The learner's rules for its actors, without zenoh: who may join under which id, what each
//! is granted, which batch is taken and which refused, and PPO's rounds. The service
//! (`service/mod.rs`) moves the messages: it passes in what arrived, what it heard and the
//! time, and sends what it is handed, so each rule is tested here on its own.

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::time::{Duration, Instant};

use reed_envs::{TaskBounds, TaskName, TaskSizes};
use reed_net::wire::{Join, Pace, Refusal, TransitionBatch};

use super::LiveActors;

/// Batches outside the task's bounds an actor may send before it is told to stop: one may be
/// a physics blow-up MuJoCo did not flag (its stream is broken, the batch dropped); more are
/// an actor that should not be in this run.
pub(super) const OUT_OF_BOUNDS_TOLERATED: u32 = 2;

/// An actor id whose incarnation sent data this recently (and whose liveliness is up) is not
/// given to another incarnation: a second actor started with the same `--id`, or a forged
/// `Join`, would otherwise evict it.
pub(super) const ACTOR_ID_HELD: Duration = Duration::from_secs(5);

/// How actors are paced.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Pacing {
    /// SAC: each batch in grants its actor `received + window` steps (cumulative, so a lost
    /// or repeated grant is harmless). `paced: false`: everything granted at once.
    CreditWindow { paced: bool },
    /// PPO: on-policy rounds; each live actor is granted `n_envs × rollout` steps of one
    /// policy version, and the update waits for them.
    Rounds { n_envs: u64, rollout: u64 },
}

/// What the run is, as a join or a batch must fit it.
#[derive(Debug, Clone)]
pub(super) struct Fit {
    pub task: TaskName,
    pub sizes: TaskSizes,
    pub bounds: TaskBounds,
    /// What an actor's join names (`reed_envs::TaskInfo::identity`): a built-in task's name,
    /// or a task file's name and digest, so an actor with its own copy of the files fits.
    pub identity: String,
}

impl Fit {
    pub fn of(info: &reed_envs::TaskInfo) -> Fit {
        Fit { task: info.task, sizes: info.sizes, bounds: info.bounds, identity: info.identity.clone() }
    }
}

pub(super) struct ActorState {
    pub incarnation: u64,
    envs: u64,
    window: u64,
    /// Steps taken from it (in its own count: it may have joined an earlier learner process).
    pub received: u64,
    next_seq: u64,
    /// Replay stream of each of its envs.
    streams: HashMap<u32, u32>,
    /// When it joined (or joined again) or last sent a batch.
    pub last_heard: Instant,
    /// Its id's liveliness token went away since: this incarnation is gone.
    gone: bool,
    /// Its batches refused for values outside the task's bounds.
    out_of_bounds: u32,
}

/// An open PPO round: every participant runs its envs `rollout` steps with policy `version`.
pub(super) struct Round {
    pub version: u64,
    /// Participant → the `received` count at which its share is in, and when it last sent.
    targets: BTreeMap<String, (u64, Instant)>,
    pub started: Instant,
    actors_at_start: usize,
}

impl Round {
    /// Participants it went on without (left, silent, restarted): a short round.
    pub fn short(&self) -> bool {
        self.targets.len() < self.actors_at_start
    }
    pub fn participants(&self) -> usize {
        self.targets.len()
    }
}

/// What a join is to the run.
#[derive(Debug, PartialEq)]
pub(super) enum Admission {
    /// Its id cannot name a key: counted, and nothing sent (a reply could not be keyed).
    Refused(Refusal),
    /// Its id is a live actor's: counted, and told.
    Held(Pace),
    /// Another task, or other sizes: told why.
    Misfit(Pace),
    /// In, with its credit; `new`: a new incarnation (not a join again).
    Admitted { grant: Pace, new: bool },
}

/// What a batch is to the run. `broken`: the replay streams whose open episode has a hole now
/// (the caller lets them go), whatever the verdict.
#[derive(Debug, PartialEq)]
pub(super) struct Verdict {
    pub broken: Vec<u32>,
    pub outcome: Outcome,
}

#[derive(Debug, PartialEq)]
pub(super) enum Outcome {
    /// Counted and dropped.
    Refused(Refusal),
    /// Values outside the task's bounds: counted and dropped; `expel`: past the tolerance the
    /// actor is told to stop and forgotten.
    OutOfBounds { why: String, expel: Option<Pace> },
    /// Taken, into replay stream `stream`; `missing`: batches lost before it.
    Taken { stream: u32, missing: u64 },
}

/// Where PPO's open round stands.
pub(super) enum RoundNow {
    /// No round is open.
    None,
    /// Its participants' shares are not all in.
    Waiting,
    /// Every share is in (or its participant is gone): the update's turn.
    Complete(Round),
}

/// Every actor the learner knows, its replay streams and PPO's open round.
#[derive(Default)]
pub(super) struct Roster {
    actors: BTreeMap<String, ActorState>,
    next_stream: u32,
    round: Option<Round>,
    /// Actors whose liveliness token went away (PPO rounds do not wait for them).
    departed: BTreeSet<String>,
    first_join: Option<Instant>,
}

impl Roster {
    #[cfg(test)]
    pub fn get(&self, id: &str) -> Option<&ActorState> {
        self.actors.get(id)
    }

    /// When the first actor joined (the time before is a wait, not work).
    pub fn first_join(&self) -> Option<Instant> {
        self.first_join
    }

    /// `id`'s liveliness token is up.
    pub fn arrived(&mut self, id: &str) {
        self.departed.remove(id);
    }

    /// `id`'s liveliness token went away: its incarnation is gone, a round goes on without it.
    pub fn left(&mut self, id: &str) {
        if let Some(a) = self.actors.get_mut(id) {
            a.gone = true;
        }
        self.departed.insert(id.to_string());
    }

    /// When each actor the learner knows last sent.
    pub fn last_heard(&self) -> BTreeMap<String, Instant> {
        self.actors.iter().map(|(id, a)| (id.clone(), a.last_heard)).collect()
    }

    /// The end of the run: every actor told to stop after the steps taken from it.
    pub fn finish(&self) -> Vec<Pace> {
        self.actors.iter().map(|(id, a)| Pace::finish(id, a.incarnation, a.received)).collect()
    }

    /// A join: `id_is_key` whether its id can name a key; `live` the actor ids whose
    /// liveliness is up. A join again of a known incarnation is word from it (it is not
    /// silent); a new incarnation replaces the old unless that one is live and was heard
    /// within [`ACTOR_ID_HELD`].
    pub fn admit(
        &mut self,
        j: &Join,
        fit: &Fit,
        id_is_key: bool,
        live: &LiveActors,
        pacing: Pacing,
        now: Instant,
    ) -> Admission {
        if !id_is_key {
            return Admission::Refused(Refusal::IdNotAKeySegment);
        }
        if let Some(a) = self.actors.get(&j.actor)
            && a.incarnation != j.incarnation
            && !a.gone
            && live.contains(&j.actor)
            && now.saturating_duration_since(a.last_heard) < ACTOR_ID_HELD
        {
            let why = format!("actor id {} belongs to a live actor: give this one another --id", j.actor);
            return Admission::Held(Pace::refusal(&j.actor, j.incarnation, why));
        }
        let d = fit.sizes;
        if j.task != fit.identity
            || (j.obs_dim as usize, j.act_dim as usize, j.qpos_dim as usize) != (d.obs_dim, d.act_dim, d.nq)
        {
            let why = format!(
                "`--task {}` ({}/{}/{} obs/act/qpos) does not fit this run: `task = \"{}\"` ({}/{}/{})",
                j.task, j.obs_dim, j.act_dim, j.qpos_dim, fit.identity, d.obs_dim, d.act_dim, d.nq
            );
            return Admission::Misfit(Pace::refusal(&j.actor, j.incarnation, why));
        }
        let known = self.actors.get(&j.actor).is_some_and(|a| a.incarnation == j.incarnation);
        if known {
            // A join again (it is out of credit, e.g. while SPR held the loop) is word from
            // it: it is not silent, and its evaluation does not move off it.
            self.actors.get_mut(&j.actor).expect("known").last_heard = now;
        } else {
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
                    last_heard: now,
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
        self.first_join.get_or_insert(now);
        let a = &self.actors[&j.actor];
        let (granted, policy_version) = match (pacing, &self.round) {
            // PPO: credit comes with a round; a re-sent join of a participant gets its share again.
            (Pacing::Rounds { .. }, Some(r)) if r.targets.contains_key(&j.actor) => (r.targets[&j.actor].0, r.version),
            (Pacing::Rounds { .. }, _) => (a.received, 0),
            (Pacing::CreditWindow { paced: true }, _) => (a.received.saturating_add(a.window), 0),
            (Pacing::CreditWindow { paced: false }, _) => (u64::MAX, 0),
        };
        Admission::Admitted { grant: Pace::grant(&j.actor, j.incarnation, granted, policy_version), new: !known }
    }

    /// A batch, in the order its checks are cheapest and most telling: a known incarnation,
    /// the task's sizes and bounds, PPO's open round with its draws, a sequence that never goes
    /// back, one of the actor's envs. A gap in the sequence breaks every stream of the actor
    /// (whichever env the lost batches were of).
    pub fn take(&mut self, b: &TransitionBatch, fit: &Fit, pacing: Pacing, now: Instant) -> Verdict {
        let refused = |r| Verdict { broken: Vec::new(), outcome: Outcome::Refused(r) };
        let Some(actor) = self.actors.get_mut(&b.actor).filter(|a| a.incarnation == b.incarnation) else {
            return refused(Refusal::UnknownIncarnation);
        };
        let d = fit.sizes;
        if (b.obs_dim as usize, b.act_dim as usize, b.qpos_dim as usize) != (d.obs_dim, d.act_dim, d.nq) {
            return refused(Refusal::Sizes);
        }
        let bounds = fit.bounds;
        if let Some(why) = b.outside_bounds(bounds.obs_abs, bounds.qpos_abs, bounds.reward) {
            // Its open episodes have a hole now. Past a few, no honest actor sends this: it is
            // told and forgotten (its later batches are an unknown incarnation's).
            actor.out_of_bounds += 1;
            let broken = actor.streams.values().copied().collect();
            let expel = (actor.out_of_bounds > OUT_OF_BOUNDS_TOLERATED).then(|| {
                let why = format!("{} batches outside {}'s bounds, the last: {why}", actor.out_of_bounds, fit.task);
                Pace::refusal(&b.actor, b.incarnation, why)
            });
            if expel.is_some() {
                self.actors.remove(&b.actor);
            }
            return Verdict { broken, outcome: Outcome::OutOfBounds { why, expel } };
        }
        if let Pacing::Rounds { .. } = pacing {
            let target =
                self.round.as_mut().filter(|r| r.version == b.policy_version).and_then(|r| r.targets.get_mut(&b.actor));
            match target {
                // A late batch of a round given up on.
                None => return refused(Refusal::NotOfOpenRound),
                Some(_) if b.sample.len() != b.action.len() => return refused(Refusal::NoDraws),
                Some(t) => t.1 = now,
            }
        }
        if b.seq < actor.next_seq {
            // A stream never goes back: a replay of old batches, not new steps.
            return refused(Refusal::OlderThanTaken);
        }
        let missing = b.seq - actor.next_seq;
        let broken = if missing > 0 {
            tracing::warn!(actor = %b.actor, "batch {} after {}: {missing} missing", b.seq, actor.next_seq);
            actor.streams.values().copied().collect()
        } else {
            Vec::new()
        };
        if u64::from(b.env) >= actor.envs {
            // Each env is a replay stream: only the envs the actor joined with.
            return Verdict { broken, outcome: Outcome::Refused(Refusal::EnvBeyond) };
        }
        actor.next_seq = b.seq.saturating_add(1);
        actor.last_heard = now;
        let next_stream = &mut self.next_stream;
        let stream = *actor.streams.entry(b.env).or_insert_with(|| {
            *next_stream += 1;
            *next_stream - 1
        });
        Verdict { broken, outcome: Outcome::Taken { stream, missing } }
    }

    /// `steps` of `id`'s batch are in; its next credit (SAC's window), if it is still known.
    pub fn credit(&mut self, id: &str, steps: u64, pacing: Pacing) -> Option<Pace> {
        let a = self.actors.get_mut(id)?;
        a.received = a.received.saturating_add(steps);
        match pacing {
            Pacing::CreditWindow { paced } => {
                let granted = if paced { a.received.saturating_add(a.window) } else { u64::MAX };
                Some(Pace::grant(id, a.incarnation, granted, 0))
            }
            Pacing::Rounds { .. } => None,
        }
    }

    /// PPO's open round: participants that left, or (`idle`: nothing is queued) have been
    /// silent for `timeout`, are gone on without; it is complete when every remaining share
    /// is in.
    pub fn settle_round(&mut self, idle: bool, timeout: Duration, now: Instant) -> RoundNow {
        let Some(r) = &mut self.round else { return RoundNow::None };
        let (actors, departed) = (&self.actors, &self.departed);
        r.targets.retain(|id, (target, heard)| {
            let have = actors.get(id).map_or(0, |a| a.received);
            if have >= *target {
                return true;
            }
            let gone = departed.contains(id);
            let silent = idle && now.saturating_duration_since(*heard) > timeout;
            if gone || silent {
                let why = if gone { "left" } else { "went silent" };
                tracing::warn!(actor = %id, round = r.version, "actor {why} mid-round: going on without its remaining {} steps", *target - have);
            }
            !(gone || silent)
        });
        if r.targets.iter().all(|(id, (target, _))| actors.get(id).is_some_and(|a| a.received >= *target)) {
            RoundNow::Complete(self.round.take().expect("open"))
        } else {
            RoundNow::Waiting
        }
    }

    /// Whether the next PPO round can open: some actor is here, and the first round waits
    /// until the actors bring `n_envs` envs or `grace_over`. (The first says if the envs
    /// differ from the config's.)
    pub fn round_ready(&self, n_envs: u64, first: bool, grace_over: bool) -> bool {
        let alive = self.actors.keys().filter(|id| !self.departed.contains(*id));
        let (count, envs) = alive.fold((0, 0), |(n, e), id| (n + 1, e + self.actors[id].envs));
        if count == 0 || (first && envs < n_envs && !grace_over) {
            return false;
        }
        if first && envs != n_envs {
            tracing::warn!("PPO rounds with {envs} envs over {count} actors; the config asks for {n_envs}");
        }
        true
    }

    /// Opens a round of policy `version`: each actor here is granted `envs × rollout` steps more.
    pub fn open_round(&mut self, version: u64, rollout: u64, now: Instant) -> Vec<Pace> {
        let mut targets = BTreeMap::new();
        let mut grants = Vec::new();
        for (id, a) in self.actors.iter().filter(|(id, _)| !self.departed.contains(*id)) {
            let target = a.received.saturating_add(a.envs.saturating_mul(rollout));
            grants.push(Pace::grant(id, a.incarnation, target, version));
            targets.insert(id.clone(), (target, now));
        }
        let actors_at_start = targets.len();
        self.round = Some(Round { version, targets, started: now, actors_at_start });
        grants
    }
}

#[cfg(test)]
mod tests {
    //! Each rule against the message that would break it.
    use super::*;

    fn fit() -> Fit {
        Fit::of(&reed_envs::TaskInfo::of(TaskName::CheetahRun).unwrap())
    }
    const SAC: Pacing = Pacing::CreditWindow { paced: true };
    const PPO: Pacing = Pacing::Rounds { n_envs: 2, rollout: 10 };

    fn join(actor: &str, incarnation: u64) -> Join {
        Join {
            actor: actor.into(),
            incarnation,
            task: "cheetah-run".into(),
            obs_dim: 17,
            act_dim: 6,
            qpos_dim: 9,
            envs: 1,
            window: 100,
            sent: 0,
            next_seq: 0,
        }
    }

    fn batch(actor: &str, incarnation: u64, seq: u64) -> TransitionBatch {
        TransitionBatch { actor: actor.into(), incarnation, seq, ..one_step() }
    }

    /// A one-step cheetah batch within the task's bounds.
    fn one_step() -> TransitionBatch {
        TransitionBatch {
            actor: String::new(),
            incarnation: 0,
            seq: 0,
            env: 0,
            policy_version: 0,
            obs_dim: 17,
            act_dim: 6,
            qpos_dim: 9,
            obs: vec![0.0; 17],
            action: vec![0.0; 6],
            sample: Vec::new(),
            next_obs: vec![0.0; 17],
            reward: vec![0.5],
            terminal: vec![false],
            episode_end: vec![false],
            qpos: vec![0.0; 9],
        }
    }

    fn live(ids: &[&str]) -> LiveActors {
        ids.iter().map(|s| s.to_string()).collect()
    }

    fn admitted(r: &mut Roster, actor: &str, incarnation: u64, now: Instant) -> Pace {
        match r.admit(&join(actor, incarnation), &fit(), true, &live(&[actor]), SAC, now) {
            Admission::Admitted { grant, .. } => grant,
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn a_join_is_granted_its_window_and_a_join_again_the_same_credit() {
        let (mut r, t0) = (Roster::default(), Instant::now());
        let j = Join { sent: 40, ..join("a0", 1) };
        let Admission::Admitted { grant, new: true } = r.admit(&j, &fit(), true, &live(&["a0"]), SAC, t0) else {
            panic!()
        };
        assert_eq!(grant, Pace::grant("a0", 1, 140, 0), "credit counts in the actor's own steps");
        let Admission::Admitted { grant: again, new: false } = r.admit(&j, &fit(), true, &live(&["a0"]), SAC, t0)
        else {
            panic!()
        };
        assert_eq!(again, grant);
        let unpaced = Pacing::CreditWindow { paced: false };
        let Admission::Admitted { grant, .. } = r.admit(&join("a1", 1), &fit(), true, &live(&[]), unpaced, t0) else {
            panic!()
        };
        assert_eq!(grant.granted, u64::MAX);
        assert_eq!(r.first_join(), Some(t0));
    }

    #[test]
    fn an_id_that_is_no_key_or_a_live_actors_is_refused_and_a_quiet_ones_is_taken_over() {
        let (mut r, t0) = (Roster::default(), Instant::now());
        assert_eq!(
            r.admit(&join("a/b", 1), &fit(), false, &live(&[]), SAC, t0),
            Admission::Refused(Refusal::IdNotAKeySegment)
        );
        admitted(&mut r, "a0", 1, t0);
        // A second incarnation under a0's id while a0 is live and heard: refused, a0 kept.
        let held = r.admit(&join("a0", 2), &fit(), true, &live(&["a0"]), SAC, t0 + Duration::from_secs(1));
        assert!(matches!(&held, Admission::Held(p) if p.refused.is_some() && p.incarnation == 2), "{held:?}");
        assert_eq!(r.get("a0").unwrap().incarnation, 1);
        // a0 quiet past ACTOR_ID_HELD (a restart whose token lingers): the new one takes the id.
        let later = t0 + ACTOR_ID_HELD + Duration::from_millis(1);
        assert!(matches!(
            r.admit(&join("a0", 2), &fit(), true, &live(&["a0"]), SAC, later),
            Admission::Admitted { new: true, .. }
        ));
        assert_eq!(r.get("a0").unwrap().incarnation, 2);
        // Gone (its token went away): taken over at once.
        r.left("a0");
        assert!(matches!(
            r.admit(&join("a0", 3), &fit(), true, &live(&["a0"]), SAC, later),
            Admission::Admitted { .. }
        ));
    }

    #[test]
    fn a_join_of_another_task_or_sizes_is_told_why() {
        let (mut r, t0) = (Roster::default(), Instant::now());
        for j in [Join { task: "walker-walk".into(), ..join("a0", 1) }, Join { qpos_dim: 8, ..join("a0", 1) }] {
            let Admission::Misfit(p) = r.admit(&j, &fit(), true, &live(&[]), SAC, t0) else { panic!("{j:?}") };
            assert!(p.finished && p.refused.as_deref().is_some_and(|w| w.contains("does not fit this run")), "{p:?}");
        }
        assert!(r.get("a0").is_none());
    }

    #[test]
    fn batches_are_taken_in_sequence_and_each_bad_one_refused_by_name() {
        let (mut r, t0) = (Roster::default(), Instant::now());
        admitted(&mut r, "a0", 1, t0);
        let refused = |v: Verdict| match v.outcome {
            Outcome::Refused(why) => why,
            other => panic!("{other:?}"),
        };
        assert_eq!(refused(r.take(&batch("a0", 2, 0), &fit(), SAC, t0)), Refusal::UnknownIncarnation);
        assert_eq!(refused(r.take(&batch("a9", 1, 0), &fit(), SAC, t0)), Refusal::UnknownIncarnation);
        assert_eq!(
            refused(r.take(&TransitionBatch { obs_dim: 16, ..batch("a0", 1, 0) }, &fit(), SAC, t0)),
            Refusal::Sizes
        );
        assert_eq!(
            refused(r.take(&TransitionBatch { env: 1, ..batch("a0", 1, 0) }, &fit(), SAC, t0)),
            Refusal::EnvBeyond
        );
        let first = r.take(&batch("a0", 1, 0), &fit(), SAC, t0);
        assert_eq!(first, Verdict { broken: vec![], outcome: Outcome::Taken { stream: 0, missing: 0 } });
        assert_eq!(refused(r.take(&batch("a0", 1, 0), &fit(), SAC, t0)), Refusal::OlderThanTaken, "a replay");
        // One batch lost, then two: taken, and each time the stream's open episode has a hole.
        let gap = r.take(&batch("a0", 1, 2), &fit(), SAC, t0);
        assert_eq!(gap, Verdict { broken: vec![0], outcome: Outcome::Taken { stream: 0, missing: 1 } });
        let gap = r.take(&batch("a0", 1, 5), &fit(), SAC, t0);
        assert_eq!(gap, Verdict { broken: vec![0], outcome: Outcome::Taken { stream: 0, missing: 2 } });
        // Another actor's env is another stream.
        admitted(&mut r, "a1", 1, t0);
        assert_eq!(r.take(&batch("a1", 1, 0), &fit(), SAC, t0).outcome, Outcome::Taken { stream: 1, missing: 0 });
    }

    #[test]
    fn an_actor_past_the_tolerated_out_of_bounds_batches_is_told_and_forgotten() {
        let (mut r, t0) = (Roster::default(), Instant::now());
        admitted(&mut r, "a0", 1, t0);
        r.take(&batch("a0", 1, 0), &fit(), SAC, t0);
        let wild = TransitionBatch { reward: vec![1e30], ..batch("a0", 1, 1) };
        for n in 1..=OUT_OF_BOUNDS_TOLERATED + 1 {
            let v = r.take(&wild, &fit(), SAC, t0);
            assert_eq!(v.broken, vec![0], "its open episode has a hole");
            let Outcome::OutOfBounds { expel, .. } = v.outcome else { panic!("{v:?}") };
            assert_eq!(expel.is_some(), n > OUT_OF_BOUNDS_TOLERATED, "batch {n}");
        }
        assert!(r.get("a0").is_none());
        assert_eq!(r.take(&batch("a0", 1, 1), &fit(), SAC, t0).outcome, Outcome::Refused(Refusal::UnknownIncarnation));
    }

    #[test]
    fn credit_follows_the_steps_taken_and_a_forgotten_actor_gets_none() {
        let (mut r, t0) = (Roster::default(), Instant::now());
        admitted(&mut r, "a0", 1, t0);
        assert_eq!(r.credit("a0", 50, SAC), Some(Pace::grant("a0", 1, 150, 0)));
        assert_eq!(r.credit("a0", 50, SAC), Some(Pace::grant("a0", 1, 200, 0)));
        assert_eq!(r.credit("a0", 50, PPO), None, "PPO's credit comes with its rounds");
        assert_eq!(r.credit("a9", 50, SAC), None);
        assert_eq!(r.finish(), vec![Pace::finish("a0", 1, 150)]);
    }

    #[test]
    fn a_ppo_round_waits_for_every_share_goes_on_without_who_left_and_refuses_late_batches() {
        let (mut r, t0) = (Roster::default(), Instant::now());
        for id in ["a0", "a1"] {
            r.admit(&join(id, 1), &fit(), true, &live(&[id]), PPO, t0);
        }
        assert!(matches!(r.settle_round(false, Duration::from_secs(5), t0), RoundNow::None));
        assert!(!r.round_ready(3, true, false), "the first round waits for the config's envs");
        assert!(r.round_ready(2, true, false));
        let grants = r.open_round(7, 10, t0);
        assert_eq!(grants, vec![Pace::grant("a0", 1, 10, 7), Pace::grant("a1", 1, 10, 7)]);
        // A batch of another policy version, or without PPO's draws, is not the round's.
        let ppo_batch = |seq| TransitionBatch { policy_version: 7, sample: vec![0.0; 6], ..batch("a0", 1, seq) };
        let stale = TransitionBatch { policy_version: 6, ..ppo_batch(0) };
        assert_eq!(r.take(&stale, &fit(), PPO, t0).outcome, Outcome::Refused(Refusal::NotOfOpenRound));
        let drawless = TransitionBatch { sample: vec![], ..ppo_batch(0) };
        assert_eq!(r.take(&drawless, &fit(), PPO, t0).outcome, Outcome::Refused(Refusal::NoDraws));
        assert!(matches!(r.take(&ppo_batch(0), &fit(), PPO, t0).outcome, Outcome::Taken { .. }));
        r.credit("a0", 10, PPO);
        assert!(matches!(r.settle_round(false, Duration::from_secs(5), t0), RoundNow::Waiting), "a1's share is out");
        // a1 restarts mid-round: its share was its old incarnation's, the round goes on without it.
        r.admit(&join("a1", 2), &fit(), true, &live(&[]), PPO, t0);
        let RoundNow::Complete(done) = r.settle_round(false, Duration::from_secs(5), t0) else {
            panic!("a1 restarted")
        };
        assert!(done.short() && done.participants() == 1);
        // A participant silent past the timeout is gone on without (only when nothing is queued).
        r.open_round(8, 10, t0);
        let later = t0 + Duration::from_secs(6);
        assert!(matches!(r.settle_round(false, Duration::from_secs(5), later), RoundNow::Waiting));
        r.left("a0");
        assert!(matches!(r.settle_round(true, Duration::from_secs(5), later), RoundNow::Complete(_)));
    }
}
