//! The teacher service: answers the learner's queries over zenoh with a scripted teacher.
//!
//! A query is answered by id and its answer kept, so a query the learner resends (after a
//! timeout, or because this process restarted) gets the same labels it got before from this
//! process; the learner uses the first answer it receives and ignores the rest.

use std::collections::HashMap;

use reed_common::keys::RunKeys;
use reed_net::session::{
    DropCounter, Session, SessionError, data_publisher, decode_sample, fifo_subscriber, liveliness_token, put,
};
use reed_net::wire::{TeacherAnswer, TeacherQuery};
use zenoh::Wait;

use crate::human::fingerprint;
use crate::{ScriptedTeacher, TeacherKind};

#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    #[error(transparent)]
    Session(#[from] SessionError),
    #[error("run name: {0}")]
    Keys(#[from] reed_common::keys::KeyError),
    #[error(transparent)]
    Teacher(#[from] crate::TeacherError),
}

pub struct TeacherService {
    pub kind: TeacherKind,
    pub seed: u64,
    pub bpref_eps_squared: bool,
    /// This teacher's id in liveliness tokens and answers.
    pub id: String,
    /// Wait this long before answering a new query (a slow teacher, as a human is).
    pub delay: std::time::Duration,
}

impl TeacherService {
    /// Serves until the session closes. Bad messages are counted and dropped; a query the
    /// teacher cannot label (non-finite rewards, unequal segments) is logged and left
    /// unanswered.
    pub fn serve(&self, session: &Session, keys: &RunKeys) -> Result<(), ServiceError> {
        let queries = fifo_subscriber(session, keys.teacher_query(), 64)?;
        // The token after the subscriber: declarations on one link arrive in order, so a learner
        // that sees this teacher appear, and sends it the open query at once, finds the
        // subscriber declared (else only its 30 s resend would reach it).
        let _alive = liveliness_token(session, keys.alive("teacher", &self.id)?)?;
        let answers = data_publisher(session, keys.teacher_labels())?;
        let drops = DropCounter::default();
        let mut teacher = ScriptedTeacher::new(self.kind, self.seed);
        let mut answered = AnswerCache::default();
        let mut checked = std::collections::HashSet::new();
        tracing::info!(kind = ?self.kind, id = %self.id, "teacher ready on {}", keys.teacher_query());
        while let Ok(sample) = queries.recv() {
            let Some(q) = decode_sample::<TeacherQuery>(&sample, &drops) else { continue };
            let key = (q.id, fingerprint(&q));
            let answer = match answered.get(&key) {
                Some(a) => {
                    tracing::info!(query = q.id, "query resent: answering again");
                    a.clone()
                }
                None => {
                    tracing::info!(query = q.id, pairs = q.pairs.len(), "query received");
                    // A task this teacher can never label ends it, loudly (a forged query's
                    // unknown task is a bad query, dropped below). Each task is read once.
                    if let Ok(task) = q.task.parse::<reed_envs::TaskName>()
                        && checked.insert(task)
                        && let Err(e @ crate::TeacherError::NoReward(_)) = ScriptedTeacher::can_label(task)
                    {
                        return Err(e.into());
                    }
                    std::thread::sleep(self.delay);
                    match teacher.answer(&q, self.bpref_eps_squared) {
                        Ok(labels) => {
                            tracing::info!(query = q.id, pairs = labels.len(), "answered");
                            // Provenance: the kind that labelled (the learner logs it with every label).
                            let a = TeacherAnswer { id: q.id, teacher: self.kind.name().to_string(), labels };
                            answered.insert(key, a.clone());
                            a
                        }
                        Err(e) => {
                            tracing::warn!(query = q.id, "cannot label this query: {e}");
                            continue;
                        }
                    }
                }
            };
            put(&answers, &answer)?;
        }
        let _ = session.close().wait();
        Ok(())
    }
}

/// The answers already given, by query id *and* content ([`fingerprint`]): a query resent
/// unchanged gets the same labels again, but another query under a known id (a learner
/// restarted without `--resume`, or one forged by a peer) is labelled afresh, never answered
/// with labels for other pairs. Bounded: the oldest answers go first.
#[derive(Default)]
struct AnswerCache {
    answers: HashMap<(u64, String), TeacherAnswer>,
    order: std::collections::VecDeque<(u64, String)>,
}

impl AnswerCache {
    /// More than a run's rounds: a learner resends only its one open query.
    const CAPACITY: usize = 1024;

    fn get(&self, key: &(u64, String)) -> Option<&TeacherAnswer> {
        self.answers.get(key)
    }

    fn insert(&mut self, key: (u64, String), answer: TeacherAnswer) {
        if self.order.len() >= Self::CAPACITY
            && let Some(old) = self.order.pop_front()
        {
            self.answers.remove(&old);
        }
        self.order.push_back(key.clone());
        self.answers.insert(key, answer);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn answer(id: u64) -> TeacherAnswer {
        TeacherAnswer { id, teacher: "t".into(), labels: Vec::new() }
    }

    #[test]
    fn the_cache_answers_only_the_same_query_and_stays_bounded() {
        let mut c = AnswerCache::default();
        c.insert((3, "aaaa".into()), answer(3));
        assert!(c.get(&(3, "aaaa".into())).is_some(), "the same query resent");
        assert!(c.get(&(3, "bbbb".into())).is_none(), "other pairs under the same id");
        for i in 0..AnswerCache::CAPACITY as u64 {
            c.insert((100 + i, "x".into()), answer(100 + i));
        }
        assert!(c.get(&(3, "aaaa".into())).is_none(), "the oldest answer went first");
        assert_eq!(c.answers.len(), AnswerCache::CAPACITY);
    }
}
