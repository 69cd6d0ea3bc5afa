//! The human teacher: a labelling page served over HTTP, answering the learner's queries
//! over zenoh with the labels people give (the protocol: `docs/teacher-protocol.md`).
//!
//! Two threads share one [`Hub`]: the zenoh loop takes queries in (posing every segment's
//! geoms with MuJoCo kinematics once, as it arrives) and sends answers out; the HTTP server
//! hands pairs to pages and takes labels back. Every request needs the run's access token;
//! the server binds loopback unless told otherwise.

mod book;
mod http;

use std::collections::HashMap;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};

pub use book::{BookError, LabelBook, Progress, fingerprint};
use reed_common::keys::RunKeys;
use reed_envs::{Kinematics, TaskName};
use reed_net::session::{
    DropCounter, Session, SessionError, data_publisher, decode_sample, fifo_subscriber, liveliness_token, put,
};
use reed_net::wire::TeacherQuery;
use zenoh::Wait;

#[derive(Debug, thiserror::Error)]
pub enum HumanError {
    #[error(transparent)]
    Session(#[from] SessionError),
    #[error("run name: {0}")]
    Keys(#[from] reed_common::keys::KeyError),
    #[error(transparent)]
    Book(#[from] BookError),
    #[error("{0}")]
    Listen(String),
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
}

pub struct HumanOptions {
    /// Where the page is served.
    pub listen: SocketAddr,
    /// Serve on a non-loopback address (anyone who can reach it and has the token labels).
    pub allow_remote: bool,
    /// Holds `labels.jsonl` (every label, on disk before it is sent) and `token`.
    pub state_dir: PathBuf,
    /// This teacher's id in answers and liveliness.
    pub id: String,
    /// How long a round's last label can be undone before the round is answered.
    pub undo_grace: Duration,
    /// How long a pair stays with a page that stopped asking.
    pub lease: Duration,
}

/// What both threads share.
pub(crate) struct Hub {
    pub state: Mutex<HubState>,
    /// Notified when there is something new to hand out (a query, an undone pair).
    pub changed: Condvar,
    pub token: String,
    /// What the page's server refused, by why (`/api/status` shows it).
    pub refused: http::Refusals,
}

pub(crate) struct HubState {
    pub book: LabelBook,
    /// Per (query, pair): the JSON a page draws it from (no rewards: a person judges the
    /// motion only).
    pub pairs: HashMap<(u64, usize), Arc<String>>,
    pub stats: Stats,
}

#[derive(Default)]
pub(crate) struct Stats {
    /// Query arrival to its first pair shown on a page, per query.
    pub show_latency_ms: Vec<f64>,
    /// When each label of this process arrived.
    pub label_times: Vec<Instant>,
}

impl Stats {
    pub fn labels_per_minute(&self) -> Option<f64> {
        let (first, last) = (self.label_times.first()?, self.label_times.last()?);
        let span = last.duration_since(*first).as_secs_f64();
        (self.label_times.len() >= 2 && span > 0.0).then(|| (self.label_times.len() - 1) as f64 * 60.0 / span)
    }
}

/// The token in `state_dir/token`, made (random, 128 bits) on first use: a restarted
/// teacher keeps its URL, so open pages go on working.
fn load_or_make_token(dir: &std::path::Path) -> Result<String, HumanError> {
    let path = dir.join("token");
    let io = |source| HumanError::Io { path: path.clone(), source };
    if let Ok(t) = std::fs::read_to_string(&path) {
        let t = t.trim().to_string();
        if t.len() >= 16 && t.chars().all(|c| c.is_ascii_hexdigit()) {
            return Ok(t);
        }
    }
    std::fs::create_dir_all(dir).map_err(io)?;
    let token = format!("{:032x}", rand::random::<u128>());
    let mut open = std::fs::OpenOptions::new();
    open.write(true).create(true).truncate(true);
    #[cfg(unix)]
    std::os::unix::fs::OpenOptionsExt::mode(&mut open, 0o600);
    std::io::Write::write_all(&mut open.open(&path).map_err(io)?, token.as_bytes()).map_err(io)?;
    Ok(token)
}

/// What posing one query may cost this teacher, in geom poses (steps of every segment ×
/// geoms): a query's frames are held as JSON until its round is answered. Ten pairs of two
/// 50-step walker segments are 20 000; this is 50× the largest round the presets ask.
pub const MAX_QUERY_POSES: usize = 1 << 20;

/// One segment as the page draws it: per step, every geom's pose, and the camera's target.
#[derive(serde::Serialize)]
struct SegmentFrames {
    frames: Vec<Vec<f64>>,
    follow: Vec<[f64; 3]>,
}

#[derive(serde::Serialize)]
struct PairPayload<'a> {
    query: u64,
    fingerprint: &'a str,
    pair: usize,
    round: u32,
    task: &'a str,
    scene: &'a reed_envs::Scene,
    segments: [SegmentFrames; 2],
}

/// Poses both segments of every pair: the page's JSON for each (written straight from the
/// poses, with no JSON tree in between).
fn pair_payloads(q: &TeacherQuery, fp: &str, kin: &mut Kinematics) -> Result<Vec<Arc<String>>, reed_envs::EnvError> {
    let nq = q.qpos_dim as usize;
    let round4 = |x: f64| (x * 1e4).round() / 1e4;
    let segment =
        |s: &reed_net::wire::QuerySegment, kin: &mut Kinematics| -> Result<SegmentFrames, reed_envs::EnvError> {
            let mut out = SegmentFrames { frames: Vec::with_capacity(s.rewards.len()), follow: Vec::new() };
            let mut qpos = vec![0.0; nq];
            for row in s.qpos.chunks_exact(nq) {
                for (d, &v) in qpos.iter_mut().zip(row) {
                    *d = v as f64;
                }
                let f = kin.frame(&qpos)?;
                out.frames.push(f.poses.into_iter().map(round4).collect());
                out.follow.push(f.follow.map(round4));
            }
            Ok(out)
        };
    let mut out = Vec::with_capacity(q.pairs.len());
    for (i, (a, b)) in q.pairs.iter().enumerate() {
        let segments = [segment(a, kin)?, segment(b, kin)?];
        let payload = PairPayload {
            query: q.id,
            fingerprint: fp,
            pair: i,
            round: q.round,
            task: &q.task,
            scene: kin.scene(),
            segments,
        };
        out.push(Arc::new(serde_json::to_string(&payload).expect("poses serialise")));
    }
    Ok(out)
}

/// Serves the page and the run's queries until the session closes.
pub fn serve(session: &Session, keys: &RunKeys, opts: &HumanOptions) -> Result<(), HumanError> {
    if !opts.listen.ip().is_loopback() && !opts.allow_remote {
        return Err(HumanError::Listen(format!(
            "{} is not a loopback address: anyone who reaches it (and has the token) can label; pass \
             --allow-remote to serve it anyway",
            opts.listen
        )));
    }
    let token = load_or_make_token(&opts.state_dir)?;
    let book = LabelBook::open(&opts.state_dir.join("labels.jsonl"), opts.lease)?;
    let logged = book.logged_labels();
    let hub = Arc::new(Hub {
        state: Mutex::new(HubState { book, pairs: HashMap::new(), stats: Stats::default() }),
        changed: Condvar::new(),
        token,
        refused: http::Refusals::default(),
    });
    let listener =
        http::listen(opts.listen).map_err(|e| HumanError::Listen(format!("cannot serve on {}: {e}", opts.listen)))?;
    let addr = listener.local_addr().unwrap_or(opts.listen);
    let url = format!("http://{addr}/?token={}", hub.token);
    // The one line a person needs, on stdout (logs go to stderr).
    println!("label at {url}");
    // (The token stays out of the log files.)
    tracing::info!(%addr, logged, "labelling page ready on http://{addr}/ ({logged} labels in the log)");
    let http_hub = hub.clone();
    std::thread::Builder::new()
        .name("http".into())
        .spawn(move || {
            // The page is half of this teacher: if its server stops (or panics), the process
            // ends, so its liveliness token goes and the learner does not wait on it.
            let end = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| http::run(listener, http_hub)));
            match end {
                Ok(e) => tracing::error!("the labelling page stopped: {e}"),
                Err(_) => tracing::error!("the labelling page's server panicked"),
            }
            std::process::exit(1);
        })
        .map_err(|e| HumanError::Listen(e.to_string()))?;

    let queries = fifo_subscriber(session, keys.teacher_query(), 64)?;
    // The token after the subscriber: declarations on one link arrive in order, so a learner
    // that sees this teacher appear, and sends it the open query at once, finds the
    // subscriber declared (else only its 30 s resend would reach it).
    let _alive = liveliness_token(session, keys.alive("teacher", &opts.id)?)?;
    let answers = data_publisher(session, keys.teacher_labels())?;
    let drops = DropCounter::default();
    let mut kinematics: HashMap<TaskName, Kinematics> = HashMap::new();
    let mut refused = std::collections::HashSet::new();
    tracing::info!(id = %opts.id, "human teacher ready on {}", keys.teacher_query());
    loop {
        match queries.recv_timeout(Duration::from_millis(100)) {
            Ok(Some(sample)) => {
                if let Some(q) = decode_sample::<TeacherQuery>(&sample, &drops) {
                    accept(&hub, q, &mut kinematics, &mut refused, &answers)?;
                }
            }
            Ok(None) => {}
            Err(_) => break,
        }
        let due = {
            let mut st = hub.state.lock().expect("hub lock");
            let due = st.book.due_answers(Instant::now(), opts.undo_grace);
            // An answered round is never shown again: its frames go.
            st.pairs.retain(|(q, _), _| !due.iter().any(|a| a.id == *q));
            due
        };
        for a in due {
            tracing::info!(query = a.id, labels = a.labels.len(), "round labelled: answering");
            put(&answers, &a)?;
            hub.changed.notify_all();
        }
    }
    let _ = session.close().wait();
    Ok(())
}

/// A query this teacher cannot show: said once (the learner resends it every 30 s), and left
/// unanswered for another teacher.
fn refuse(q: &TeacherQuery, why: impl std::fmt::Display) -> Result<(), HumanError> {
    tracing::warn!(query = q.id, task = %q.task, "cannot show this query: {why}");
    Ok(())
}

/// A query from the learner: a new round to label, or a resend (answered again if done).
fn accept(
    hub: &Hub,
    q: TeacherQuery,
    kinematics: &mut HashMap<TaskName, Kinematics>,
    refused: &mut std::collections::HashSet<(u64, String)>,
    answers: &zenoh::pubsub::Publisher<'_>,
) -> Result<(), HumanError> {
    let arrived = Instant::now();
    let fp = fingerprint(&q);
    {
        let st = hub.state.lock().expect("hub lock");
        if st.book.fingerprint_of(q.id) == Some(fp.as_str()) {
            if let Some(a) = st.book.sent_answer(q.id) {
                tracing::info!(query = q.id, "query resent: answering again");
                put(answers, a)?;
            }
            return Ok(());
        }
    }
    if refused.len() >= 1024 {
        refused.clear(); // a peer sending ever new bad queries: say why again rather than grow
    }
    if !refused.insert((q.id, fp.clone())) {
        return Ok(()); // refused before, and said why then
    }
    let kin = match q.task.parse::<TaskName>() {
        Err(e) => return refuse(&q, e),
        Ok(task) => match kinematics.entry(task) {
            std::collections::hash_map::Entry::Occupied(e) => e.into_mut(),
            std::collections::hash_map::Entry::Vacant(v) => match Kinematics::new(task) {
                Ok(k) => v.insert(k),
                Err(e) => return refuse(&q, e),
            },
        },
    };
    let nq = kin.nq();
    if q.qpos_dim as usize != nq {
        return refuse(&q, format!("qpos_dim {} but {} has {} positions", q.qpos_dim, q.task, kin.nq()));
    }
    if q.pairs.is_empty() || q.pairs.iter().any(|(a, b)| a.rewards.is_empty() || b.rewards.is_empty()) {
        return refuse(&q, "a query with no pairs, or an empty segment");
    }
    let steps: usize = q.pairs.iter().map(|(a, b)| a.qpos.len() / nq + b.qpos.len() / nq).sum();
    let poses = steps.saturating_mul(kin.scene().geoms.len());
    if poses > MAX_QUERY_POSES {
        return refuse(
            &q,
            format!("{steps} steps × {} geoms is over {MAX_QUERY_POSES} poses", kin.scene().geoms.len()),
        );
    }
    let payloads = match pair_payloads(&q, &fp, kin) {
        Ok(p) => p,
        Err(e) => return refuse(&q, e),
    };
    refused.remove(&(q.id, fp.clone()));
    let (id, n) = (q.id, q.pairs.len());
    let mut st = hub.state.lock().expect("hub lock");
    st.pairs.retain(|(qid, _), _| *qid != id);
    for (i, p) in payloads.into_iter().enumerate() {
        st.pairs.insert((id, i), p);
    }
    st.book.offer(q, fp, arrived);
    tracing::info!(query = id, pairs = n, "query received: pairs ready to label");
    drop(st);
    hub.changed.notify_all();
    Ok(())
}
