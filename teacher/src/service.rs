//! The teacher service: answers the learner's queries over zenoh with a scripted teacher.
//!
//! A query is answered by id and its answer kept, so a query the learner resends (after a
//! timeout, or because this process restarted) gets the same labels it got before from this
//! process; the learner uses the first answer it receives and ignores the rest.

use std::collections::HashMap;

use reed_common::keys::RunKeys;
use reed_common::session::{
    DropCounter, Session, SessionError, data_publisher, decode_sample, fifo_subscriber, liveliness_token, put,
};
use reed_common::wire::{TeacherAnswer, TeacherQuery};
use zenoh::Wait;

use crate::{ScriptedTeacher, TeacherKind};

#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    #[error(transparent)]
    Session(#[from] SessionError),
    #[error("run name: {0}")]
    Keys(#[from] reed_common::keys::KeyError),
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
        let _alive = liveliness_token(session, keys.alive("teacher", &self.id)?)?;
        let queries = fifo_subscriber(session, keys.teacher_query(), 64)?;
        let answers = data_publisher(session, keys.teacher_labels())?;
        let drops = DropCounter::default();
        let mut teacher = ScriptedTeacher::new(self.kind, self.seed);
        let mut answered: HashMap<u64, TeacherAnswer> = HashMap::new();
        tracing::info!(kind = ?self.kind, id = %self.id, "teacher ready on {}", keys.teacher_query());
        while let Ok(sample) = queries.recv() {
            let Some(q) = decode_sample::<TeacherQuery>(&sample, &drops) else { continue };
            if let std::collections::hash_map::Entry::Vacant(slot) = answered.entry(q.id) {
                tracing::info!(query = q.id, pairs = q.pairs.len(), "query received");
                std::thread::sleep(self.delay);
                match teacher.answer(&q, self.bpref_eps_squared) {
                    Ok(labels) => {
                        tracing::info!(query = q.id, pairs = labels.len(), "answered");
                        slot.insert(TeacherAnswer { id: q.id, teacher: self.id.clone(), labels });
                    }
                    Err(e) => {
                        tracing::warn!(query = q.id, "cannot label this query: {e}");
                        continue;
                    }
                }
            } else {
                tracing::info!(query = q.id, "query resent: answering again");
            }
            put(&answers, &answered[&q.id])?;
        }
        let _ = session.close().wait();
        Ok(())
    }
}
