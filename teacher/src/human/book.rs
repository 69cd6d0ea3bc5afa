//! The label book: the rounds a person is labelling, who holds which pair, and the
//! append-only log on disk that every label reaches before anything else sees it.
//!
//! A pair is handed to one labeller at a time (a lease, renewed while that labeller's page
//! keeps asking); several pages share a round without labelling the same pair twice, and a
//! page that closes gives its pairs back when its leases run out. A round is answered a
//! short grace after its last label, so that label can still be undone. On start, and
//! whenever a query arrives, the log is replayed: a restarted teacher or a reloaded page
//! loses no given label and shows only the pairs still unanswered.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use reed_common::Label;
use reed_net::wire::{TeacherAnswer, TeacherQuery, encode};
use serde::{Deserialize, Serialize};

#[derive(Debug, thiserror::Error)]
pub enum BookError {
    #[error("label log {path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("label log {path} line {line}: {why}")]
    Corrupt { path: PathBuf, line: usize, why: String },
    #[error("query {0} is not open (answered already, or never received)")]
    NotOpen(u64),
    #[error("query {query} has no pair {pair}")]
    NoPair { query: u64, pair: usize },
    #[error("pair {pair} of query {query} is labelled already")]
    Taken { query: u64, pair: usize },
    #[error("nothing of yours to undo in an open round")]
    NothingToUndo,
    #[error("query {0} was asked again with other pairs: this pair is gone")]
    Stale(u64),
    #[error("pair {pair} of query {query} is another page's (its lease has {left_s:.0} s to run)")]
    Leased { query: u64, pair: usize, left_s: f64 },
}

/// Answered rounds kept (to answer a resent query again): the learner resends only its
/// open one, so a few are plenty, and the book does not grow with the run.
const ANSWERED_KEPT: usize = 16;

/// One line of the label log: a label, or the undoing of one.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct LogLine {
    query: u64,
    /// Of the whole query: a query id reused for other pairs (a learner restarted without
    /// its checkpoint) does not inherit these labels.
    fingerprint: String,
    pair: usize,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    label: Option<Label>,
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    undo: bool,
    labeller: String,
    unix_ms: u128,
}

/// Progress of a round as a labelling page shows it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct Progress {
    pub query: u64,
    pub round: u32,
    pub labelled: usize,
    pub requested: usize,
    /// Labels given in this run so far (earlier rounds' asked plus this round's labelled).
    pub run_labelled: usize,
    pub budget: usize,
}

struct Given {
    label: Label,
    labeller: String,
}

struct Lease {
    labeller: String,
    until: Instant,
}

/// What a round needs of its query once its pairs are posed for the page (the segments
/// themselves are not kept).
struct Asked {
    id: u64,
    round: u32,
    asked_before: u32,
    budget: u32,
}

struct Round {
    query: Asked,
    fingerprint: String,
    arrived: Instant,
    labels: Vec<Option<Given>>,
    leases: Vec<Option<Lease>>,
    /// Pairs in the order they were labelled (undo takes a labeller's latest).
    order: Vec<usize>,
    complete_at: Option<Instant>,
    answer: Option<TeacherAnswer>,
    first_shown: Option<Duration>,
}

impl Round {
    fn labelled(&self) -> usize {
        self.labels.iter().filter(|l| l.is_some()).count()
    }
}

pub struct LabelBook {
    path: PathBuf,
    log: std::fs::File,
    /// Every line of the log, kept to replay onto a query that arrives (again).
    history: Vec<LogLine>,
    rounds: BTreeMap<u64, Round>,
    lease: Duration,
}

/// A 64-bit FNV-1a of the query's wire encoding, as hex.
pub fn fingerprint(q: &TeacherQuery) -> String {
    let mut h: u64 = 0xcbf29ce484222325;
    for b in encode(q) {
        h ^= b as u64;
        h = h.wrapping_mul(0x100000001b3);
    }
    format!("{h:016x}")
}

impl LabelBook {
    /// Opens (or creates) the log at `path` and reads what it holds.
    pub fn open(path: &Path, lease: Duration) -> Result<LabelBook, BookError> {
        let io = |source| BookError::Io { path: path.to_path_buf(), source };
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir).map_err(io)?;
        }
        let mut history = Vec::new();
        if path.exists() {
            // Bytes, not text: a torn tail may end inside a character (found by the fuzz test).
            let bytes = std::fs::read(path).map_err(io)?;
            // A line without its newline was being written when the teacher died: its label
            // was never acknowledged (that happens after the fsync), so it goes.
            let whole = reed_common::label_log::cut_torn_tail(path, &bytes).map_err(io)?;
            for (i, line) in bytes[..whole].split(|&b| b == b'\n').enumerate() {
                if line.trim_ascii().is_empty() {
                    continue;
                }
                let parsed: LogLine = serde_json::from_slice(line).map_err(|e| BookError::Corrupt {
                    path: path.to_path_buf(),
                    line: i + 1,
                    why: e.to_string(),
                })?;
                history.push(parsed);
            }
        }
        let log = std::fs::OpenOptions::new().create(true).append(true).open(path).map_err(io)?;
        Ok(LabelBook { path: path.to_path_buf(), log, history, rounds: BTreeMap::new(), lease })
    }

    /// Labels in the log (given and not undone), over every query it has seen.
    pub fn logged_labels(&self) -> usize {
        let mut live = std::collections::HashSet::new();
        for l in &self.history {
            let key = (l.query, l.fingerprint.clone(), l.pair);
            if l.undo {
                live.remove(&key);
            } else {
                live.insert(key);
            }
        }
        live.len()
    }

    /// The fingerprint of the round held under query `id`.
    pub fn fingerprint_of(&self, id: u64) -> Option<&str> {
        self.rounds.get(&id).map(|r| r.fingerprint.as_str())
    }

    /// A query arrived (`fp`: its [`fingerprint`]). Returns false if it is one this book
    /// holds already (a resend). A new one gets the log's labels for it; it may be complete
    /// at once.
    pub fn offer(&mut self, q: TeacherQuery, fp: String, now: Instant) -> bool {
        if let Some(r) = self.rounds.get(&q.id) {
            if r.fingerprint == fp {
                return false;
            }
            tracing::warn!(query = q.id, "query id reused with other pairs: its earlier round is dropped");
        }
        let n = q.pairs.len();
        let mut round = Round {
            query: Asked { id: q.id, round: q.round, asked_before: q.asked_before, budget: q.budget },
            fingerprint: fp,
            arrived: now,
            labels: (0..n).map(|_| None).collect(),
            leases: (0..n).map(|_| None).collect(),
            order: Vec::new(),
            complete_at: None,
            answer: None,
            first_shown: None,
        };
        for l in self.history.iter().filter(|l| l.query == round.query.id && l.fingerprint == round.fingerprint) {
            if l.pair >= n {
                continue;
            }
            match (l.undo, l.label) {
                (true, _) => {
                    round.labels[l.pair] = None;
                    round.order.retain(|&p| p != l.pair);
                }
                (false, Some(label)) => {
                    round.labels[l.pair] = Some(Given { label, labeller: l.labeller.clone() });
                    round.order.push(l.pair);
                }
                (false, None) => {}
            }
        }
        if n > 0 && round.labelled() == n {
            round.complete_at = Some(now);
        }
        let recovered = round.labelled();
        if recovered > 0 {
            tracing::info!(query = round.query.id, recovered, pairs = n, "labels recovered from the log");
        }
        self.rounds.insert(round.query.id, round);
        true
    }

    /// The answer already sent for query `id`, to send again to a learner that resent it.
    pub fn sent_answer(&self, id: u64) -> Option<&TeacherAnswer> {
        self.rounds.get(&id).and_then(|r| r.answer.as_ref())
    }

    /// Extends every lease `labeller` holds: its page is still open.
    pub fn renew(&mut self, labeller: &str, now: Instant) {
        let until = now + self.lease;
        for r in self.rounds.values_mut().filter(|r| r.answer.is_none()) {
            for lease in r.leases.iter_mut().flatten().filter(|l| l.labeller == labeller) {
                lease.until = until;
            }
        }
    }

    /// The next pair for `labeller`, leased to it: first one it holds a lease on but is not
    /// showing (`holding` lists what its page has), then a free one. Renews its leases.
    pub fn next(&mut self, labeller: &str, holding: &[(u64, usize)], now: Instant) -> Option<(u64, usize)> {
        self.renew(labeller, now);
        let until = now + self.lease;
        let mut free = None;
        for (&id, r) in self.rounds.iter().filter(|(_, r)| r.answer.is_none()) {
            for pair in 0..r.labels.len() {
                if r.labels[pair].is_some() || holding.contains(&(id, pair)) {
                    continue;
                }
                match &r.leases[pair] {
                    Some(l) if l.labeller == labeller => return self.lease_to(id, pair, labeller, until),
                    Some(l) if l.until > now => {}
                    _ if free.is_none() => free = Some((id, pair)),
                    _ => {}
                }
            }
        }
        let (id, pair) = free?;
        self.lease_to(id, pair, labeller, until)
    }

    fn lease_to(&mut self, id: u64, pair: usize, labeller: &str, until: Instant) -> Option<(u64, usize)> {
        let r = self.rounds.get_mut(&id)?;
        r.leases[pair] = Some(Lease { labeller: labeller.to_string(), until });
        Some((id, pair))
    }

    /// Records a label for pair `pair` of the round `id` with fingerprint `fp` (as the page
    /// was shown it): on disk (fsync) first, then in the round.
    pub fn label(
        &mut self,
        labeller: &str,
        (id, fp): (u64, &str),
        pair: usize,
        label: Label,
        now: Instant,
    ) -> Result<Progress, BookError> {
        let r = self.rounds.get(&id).filter(|r| r.answer.is_none()).ok_or(BookError::NotOpen(id))?;
        if r.fingerprint != fp {
            return Err(BookError::Stale(id));
        }
        if pair >= r.labels.len() {
            return Err(BookError::NoPair { query: id, pair });
        }
        if r.labels[pair].is_some() {
            return Err(BookError::Taken { query: id, pair });
        }
        // A pair is one page's while its lease runs (two people never judge the same pair).
        if let Some(l) = r.leases[pair].as_ref().filter(|l| l.labeller != labeller && l.until > now) {
            return Err(BookError::Leased { query: id, pair, left_s: (l.until - now).as_secs_f64() });
        }
        let line = LogLine {
            query: id,
            fingerprint: r.fingerprint.clone(),
            pair,
            label: Some(label),
            undo: false,
            labeller: labeller.to_string(),
            unix_ms: unix_ms(),
        };
        self.append(line)?;
        let r = self.rounds.get_mut(&id).expect("checked");
        r.labels[pair] = Some(Given { label, labeller: labeller.to_string() });
        r.leases[pair] = None;
        r.order.push(pair);
        if r.labelled() == r.labels.len() {
            r.complete_at = Some(now);
        }
        Ok(self.progress(id).expect("the round exists"))
    }

    /// Takes back `labeller`'s latest label in a round not yet answered; the pair is leased
    /// to it again. Returns the pair.
    pub fn undo(&mut self, labeller: &str, now: Instant) -> Result<(u64, usize), BookError> {
        let found = self.rounds.iter().rev().filter(|(_, r)| r.answer.is_none()).find_map(|(&id, r)| {
            r.order
                .iter()
                .rev()
                .find(|&&p| r.labels[p].as_ref().is_some_and(|g| g.labeller == labeller))
                .map(|&p| (id, p))
        });
        let (id, pair) = found.ok_or(BookError::NothingToUndo)?;
        let fingerprint = self.rounds[&id].fingerprint.clone();
        self.append(LogLine {
            query: id,
            fingerprint,
            pair,
            label: None,
            undo: true,
            labeller: labeller.to_string(),
            unix_ms: unix_ms(),
        })?;
        let until = now + self.lease;
        let r = self.rounds.get_mut(&id).expect("found");
        r.labels[pair] = None;
        r.order.retain(|&p| p != pair);
        r.complete_at = None;
        r.leases[pair] = Some(Lease { labeller: labeller.to_string(), until });
        Ok((id, pair))
    }

    /// Rounds whose last label is older than `grace`: their answers, now final.
    pub fn due_answers(&mut self, now: Instant, grace: Duration) -> Vec<TeacherAnswer> {
        let mut out = Vec::new();
        for (&id, r) in self.rounds.iter_mut() {
            if r.answer.is_none() && r.complete_at.is_some_and(|t| now.duration_since(t) >= grace) {
                let labels = r.labels.iter().map(|g| g.as_ref().expect("complete").label).collect();
                // Provenance: `human:<labellers>` (which person gave which label is in this
                // book's log, each line with its labeller).
                let who: std::collections::BTreeSet<&str> =
                    r.labels.iter().flatten().map(|g| g.labeller.as_str()).collect();
                let mut teacher = format!("human:{}", who.iter().copied().collect::<Vec<_>>().join(","));
                if teacher.chars().count() > reed_net::wire::MAX_TEACHER_NAME {
                    teacher = format!("human:{} labellers", who.len());
                }
                let a = TeacherAnswer { id, teacher, labels };
                r.answer = Some(a.clone());
                out.push(a);
            }
        }
        let answered: Vec<u64> = self.rounds.iter().filter(|(_, r)| r.answer.is_some()).map(|(&id, _)| id).collect();
        for id in answered.iter().take(answered.len().saturating_sub(ANSWERED_KEPT)) {
            self.rounds.remove(id);
        }
        out
    }

    pub fn progress(&self, id: u64) -> Option<Progress> {
        let r = self.rounds.get(&id)?;
        let labelled = r.labelled();
        Some(Progress {
            query: id,
            round: r.query.round,
            labelled,
            requested: r.labels.len(),
            run_labelled: r.query.asked_before as usize + labelled,
            budget: r.query.budget as usize,
        })
    }

    /// The open round's progress (the newest round not answered), for an idle page.
    pub fn open_progress(&self) -> Option<Progress> {
        self.rounds.iter().rev().find(|(_, r)| r.answer.is_none()).and_then(|(&id, _)| self.progress(id))
    }

    /// A page showed a pair of query `id`: the first time, how long after the query arrived.
    pub fn shown(&mut self, id: u64, now: Instant) -> Option<Duration> {
        let r = self.rounds.get_mut(&id)?;
        if r.first_shown.is_some() {
            return None;
        }
        let latency = now.duration_since(r.arrived);
        r.first_shown = Some(latency);
        Some(latency)
    }

    fn append(&mut self, line: LogLine) -> Result<(), BookError> {
        let io = |source| BookError::Io { path: self.path.clone(), source };
        let mut text = serde_json::to_string(&line).expect("a log line serialises");
        text.push('\n');
        // (A failed write is cut back off: the next label does not join a torn line.)
        reed_common::label_log::append_durably(&mut self.log, text.as_bytes()).map_err(io)?;
        self.history.push(line);
        Ok(())
    }
}

fn unix_ms() -> u128 {
    SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_millis())
}

#[cfg(test)]
mod tests {
    use reed_net::wire::QuerySegment;

    use super::*;

    fn query(id: u64, pairs: usize) -> TeacherQuery {
        let seg = |x: f32| QuerySegment { rewards: vec![x; 2], qpos: vec![x; 2] };
        TeacherQuery {
            id,
            task: "walker-walk".into(),
            round: id as u32,
            margin: 1.0,
            qpos_dim: 1,
            asked_before: 10 * id as u32,
            budget: 50,
            pairs: (0..pairs).map(|i| (seg(i as f32), seg(-(i as f32)))).collect(),
        }
    }

    fn offer(b: &mut LabelBook, q: TeacherQuery, t: Instant) -> bool {
        let fp = fingerprint(&q);
        b.offer(q, fp, t)
    }

    /// Labels pair `pair` of query `id` as held in `b`.
    fn give(b: &mut LabelBook, who: &str, id: u64, pair: usize, l: Label, t: Instant) -> Result<Progress, BookError> {
        let fp = b.fingerprint_of(id).unwrap_or("").to_string();
        b.label(who, (id, &fp), pair, l, t)
    }

    fn book(dir: &Path) -> LabelBook {
        LabelBook::open(&dir.join("labels.jsonl"), Duration::from_secs(60)).unwrap()
    }

    fn scratch(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("reed-book-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        d
    }

    #[test]
    fn two_labellers_never_get_the_same_pair_and_the_answer_waits_for_the_grace() {
        let dir = scratch("two");
        let mut b = book(&dir);
        let t = Instant::now();
        assert!(offer(&mut b, query(0, 3), t));
        assert!(!offer(&mut b, query(0, 3), t), "a resend is not a new round");
        let a = b.next("a", &[], t).unwrap();
        let c = b.next("c", &[], t).unwrap();
        assert_ne!(a, c);
        // "a" prefetches: it gets the third pair, "c" then has nothing new.
        let a2 = b.next("a", &[a], t).unwrap();
        assert!(a2 != a && a2 != c);
        assert_eq!(b.next("c", &[c], t), None);
        assert!(matches!(give(&mut b, "c", a.0, a.1, Label::PreferSecond, t), Err(BookError::Leased { .. })));
        give(&mut b, "a", a.0, a.1, Label::PreferFirst, t).unwrap();
        assert!(matches!(give(&mut b, "c", a.0, a.1, Label::PreferSecond, t), Err(BookError::Taken { .. })));
        give(&mut b, "c", c.0, c.1, Label::Equal, t).unwrap();
        let p = give(&mut b, "a", a2.0, a2.1, Label::Skip, t).unwrap();
        assert_eq!((p.labelled, p.requested, p.run_labelled, p.budget), (3, 3, 3, 50));
        let grace = Duration::from_secs(2);
        assert!(b.due_answers(t + Duration::from_secs(1), grace).is_empty(), "still undoable");
        let answers = b.due_answers(t + grace, grace);
        assert_eq!(answers.len(), 1);
        let mut want = vec![Label::Skip; 3];
        want[a.1] = Label::PreferFirst;
        want[c.1] = Label::Equal;
        assert_eq!(answers[0].labels, want);
        assert!(matches!(give(&mut b, "a", 0, 0, Label::Equal, t), Err(BookError::NotOpen(0))));
        assert_eq!(b.sent_answer(0), Some(&answers[0]));
    }

    #[test]
    fn answered_rounds_are_let_go_and_a_resend_of_one_is_answered_from_the_log() {
        let dir = scratch("prune");
        let mut b = book(&dir);
        let t = Instant::now();
        let grace = Duration::ZERO;
        for id in 0..(ANSWERED_KEPT as u64 + 4) {
            offer(&mut b, query(id, 1), t);
            give(&mut b, "a", id, 0, Label::PreferSecond, t).unwrap();
            assert_eq!(b.due_answers(t, grace).len(), 1);
        }
        assert_eq!(b.rounds.len(), ANSWERED_KEPT, "the book keeps a bounded number of answered rounds");
        assert!(b.sent_answer(0).is_none() && b.sent_answer(ANSWERED_KEPT as u64 + 3).is_some());
        // The learner resends query 0: it is complete at once from the log, with its label.
        assert!(offer(&mut b, query(0, 1), t));
        let again = b.due_answers(t, grace);
        assert_eq!((again.len(), again[0].id, again[0].labels.clone()), (1, 0, vec![Label::PreferSecond]));
    }

    #[test]
    fn an_expired_lease_frees_the_pair_and_a_reload_gets_its_own_pairs_back() {
        let dir = scratch("lease");
        let mut b = book(&dir);
        let t = Instant::now();
        offer(&mut b, query(0, 2), t);
        let a = b.next("a", &[], t).unwrap();
        // The page reloaded (it holds nothing now): it is shown its own pair again.
        assert_eq!(b.next("a", &[], t + Duration::from_secs(30)), Some(a));
        let c = b.next("c", &[], t).unwrap();
        assert_ne!(a, c);
        // "a" went away: after its lease, "c" may take its pair (or label it straight away).
        assert_eq!(b.next("c", &[c], t + Duration::from_secs(100)), Some(a));
        give(&mut b, "d", c.0, c.1, Label::Equal, t + Duration::from_secs(200)).unwrap();
    }

    #[test]
    fn undo_takes_back_the_labellers_latest_and_the_log_replays_after_a_restart() {
        let dir = scratch("undo");
        let t = Instant::now();
        {
            let mut b = book(&dir);
            offer(&mut b, query(4, 3), t);
            give(&mut b, "a", 4, 0, Label::PreferFirst, t).unwrap();
            give(&mut b, "a", 4, 1, Label::PreferSecond, t).unwrap();
            give(&mut b, "c", 4, 2, Label::Equal, t).unwrap();
            assert_eq!(b.undo("a", t).unwrap(), (4, 1));
            assert_eq!(b.next("a", &[], t), Some((4, 1)), "the undone pair goes back to its labeller");
            assert!(b.due_answers(t + Duration::from_secs(9), Duration::ZERO).is_empty(), "no longer complete");
            assert_eq!(b.logged_labels(), 2);
        }
        // A restart: the same query comes again and keeps pairs 0 and 2.
        let mut b = book(&dir);
        offer(&mut b, query(4, 3), t);
        assert_eq!(b.progress(4).unwrap().labelled, 2);
        assert_eq!(b.next("z", &[], t), Some((4, 1)));
        give(&mut b, "z", 4, 1, Label::PreferFirst, t).unwrap();
        let a = b.due_answers(t, Duration::ZERO);
        assert_eq!(a[0].labels, [Label::PreferFirst, Label::PreferFirst, Label::Equal]);
        // Another query under the same id (other pairs) inherits nothing.
        let mut other = book(&dir);
        let mut q = query(4, 3);
        q.pairs[0].0.rewards[0] = 7.0;
        offer(&mut other, q, t);
        assert_eq!(other.progress(4).unwrap().labelled, 0);
        // A page still showing the old pairs cannot label the new ones by index.
        let old = fingerprint(&query(4, 3));
        assert!(matches!(other.label("a", (4, &old), 0, Label::Equal, t), Err(BookError::Stale(4))));
    }

    #[test]
    fn a_torn_last_line_is_dropped_and_the_log_stays_appendable() {
        let dir = scratch("torn");
        let t = Instant::now();
        {
            let mut b = book(&dir);
            offer(&mut b, query(1, 2), t);
            give(&mut b, "a", 1, 0, Label::PreferSecond, t).unwrap();
        }
        let path = dir.join("labels.jsonl");
        let mut text = std::fs::read_to_string(&path).unwrap();
        text.push_str("{\"query\":1,\"fingerp");
        std::fs::write(&path, text).unwrap();
        let mut b = book(&dir);
        offer(&mut b, query(1, 2), t);
        assert_eq!(b.progress(1).unwrap().labelled, 1);
        give(&mut b, "a", 1, 1, Label::Equal, t).unwrap();
        assert_eq!(book(&dir).logged_labels(), 2, "the next line starts on a line of its own");
    }

    #[test]
    fn a_corrupt_log_is_refused_naming_the_line() {
        let dir = scratch("corrupt");
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join("labels.jsonl"), "{\"query\":1}\n").unwrap();
        let e = LabelBook::open(&dir.join("labels.jsonl"), Duration::from_secs(1)).err().unwrap();
        assert!(e.to_string().contains("line 1"), "{e}");
    }
}
