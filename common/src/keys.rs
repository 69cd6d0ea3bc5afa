//! zenoh key expressions, all under `reed/<run>/`.

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum KeyError {
    #[error("run name '{0}' must be 1-64 characters of [A-Za-z0-9_-]")]
    BadRunName(String),
    #[error("actor id '{0}' must be 1-64 characters of [A-Za-z0-9_-]")]
    BadActorId(String),
}

fn valid_segment(s: &str) -> bool {
    (1..=64).contains(&s.len()) && s.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'-' || b == b'_')
}

/// The key expressions of one run. Names are restricted so that no run or actor id can carry
/// zenoh wildcards (`*`, `$*`) or separators into another run's keys.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RunKeys {
    prefix: String,
}

impl RunKeys {
    pub fn new(run: &str) -> Result<RunKeys, KeyError> {
        if !valid_segment(run) {
            return Err(KeyError::BadRunName(run.to_string()));
        }
        Ok(RunKeys { prefix: format!("reed/{run}") })
    }

    /// `<prefix>/<what>/<actor>`: one actor's key, which only that actor may put on (or, for
    /// what the learner sends it, read) in a run with credentials (`crate::trust`).
    fn of_actor(&self, what: &str, actor: &str) -> Result<String, KeyError> {
        if !valid_segment(actor) {
            return Err(KeyError::BadActorId(actor.to_string()));
        }
        Ok(format!("{}/{what}/{actor}", self.prefix))
    }
    /// The actor a key of [`RunKeys::of_actor`]'s shape names: its last segment. The key a
    /// message came on says who sent it; a payload naming another actor is refused.
    pub fn actor_of(key: &str) -> &str {
        key.rsplit('/').next().unwrap_or("")
    }

    /// One actor's transition stream.
    pub fn transitions(&self, actor: &str) -> Result<String, KeyError> {
        self.of_actor("transitions", actor)
    }
    /// Every actor's transitions (the learner's subscription).
    pub fn all_transitions(&self) -> String {
        format!("{}/transitions/*", self.prefix)
    }
    /// An actor announces itself here; the learner answers on its [`RunKeys::pace`].
    pub fn join(&self, actor: &str) -> Result<String, KeyError> {
        self.of_actor("join", actor)
    }
    pub fn all_joins(&self) -> String {
        format!("{}/join/*", self.prefix)
    }
    /// The learner's credit (and refusal, and end of the run) for one actor.
    pub fn pace(&self, actor: &str) -> Result<String, KeyError> {
        self.of_actor("pace", actor)
    }
    pub fn all_paces(&self) -> String {
        format!("{}/pace/*", self.prefix)
    }
    /// The learner's evaluation requests to one actor.
    pub fn eval_request(&self, actor: &str) -> Result<String, KeyError> {
        self.of_actor("eval/request", actor)
    }
    pub fn all_eval_requests(&self) -> String {
        format!("{}/eval/request/*", self.prefix)
    }
    /// One actor's evaluation results.
    pub fn eval_result(&self, actor: &str) -> Result<String, KeyError> {
        self.of_actor("eval/result", actor)
    }
    pub fn all_eval_results(&self) -> String {
        format!("{}/eval/result/*", self.prefix)
    }
    pub fn policy(&self) -> String {
        format!("{}/policy", self.prefix)
    }
    /// The learner's queryable saying what the run is ([`crate::wire::RunInfo`]).
    pub fn run_info(&self) -> String {
        format!("{}/run", self.prefix)
    }
    pub fn teacher_query(&self) -> String {
        format!("{}/teacher/query", self.prefix)
    }
    pub fn teacher_labels(&self) -> String {
        format!("{}/teacher/labels", self.prefix)
    }
    /// A process's liveliness token: `alive/<role>/<id>`.
    pub fn alive(&self, role: &str, id: &str) -> Result<String, KeyError> {
        self.of_actor(&format!("alive/{role}"), id)
    }
    /// Every liveliness token of a role.
    pub fn alive_all(&self, role: &str) -> String {
        format!("{}/alive/{role}/*", self.prefix)
    }
    /// Every key of the run (for tests that listen to or flood all of it).
    pub fn everything(&self) -> String {
        format!("{}/**", self.prefix)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_live_under_the_run() {
        let k = RunKeys::new("walker-1").unwrap();
        assert_eq!(k.transitions("a0").unwrap(), "reed/walker-1/transitions/a0");
        assert_eq!(k.all_transitions(), "reed/walker-1/transitions/*");
        assert_eq!(k.policy(), "reed/walker-1/policy");
        assert_eq!(k.teacher_query(), "reed/walker-1/teacher/query");
        assert_eq!(k.join("a0").unwrap(), "reed/walker-1/join/a0");
        assert_eq!(k.pace("a0").unwrap(), "reed/walker-1/pace/a0");
        assert_eq!(k.eval_request("a0").unwrap(), "reed/walker-1/eval/request/a0");
        assert_eq!(k.eval_result("a0").unwrap(), "reed/walker-1/eval/result/a0");
        assert_eq!(RunKeys::actor_of(&k.eval_result("a7").unwrap()), "a7");
    }

    #[test]
    fn wildcards_and_separators_are_refused() {
        for bad in ["", "a/b", "*", "run$*", "x y", &"r".repeat(65)] {
            assert_eq!(RunKeys::new(bad), Err(KeyError::BadRunName(bad.to_string())));
        }
        let k = RunKeys::new("r").unwrap();
        for bad in ["**", "*", "a/b", ""] {
            assert!(k.transitions(bad).is_err() && k.join(bad).is_err() && k.pace(bad).is_err(), "{bad}");
        }
    }
}
