//! The labelling page's HTTP API. Every route needs the token (`?token=` or the
//! `X-Reed-Token` header); bodies and answers are JSON. Each request gets its own thread, so
//! a page's long poll for the next pair blocks nobody (at most 64 at once).
//!
//! | route | what |
//! |---|---|
//! | `GET /` | the page |
//! | `GET /api/next?labeller=L&holding=Q:P,..&wait_ms=N` | a pair leased to L (or `idle` after the wait) |
//! | `POST /api/label` `{labeller,query,fingerprint,pair,label}` | label is `left`, `right`, `equal` or `skip` |
//! | `POST /api/undo` `{labeller}` | takes back L's latest label of an open round; returns that pair |
//! | `POST /api/shown` `{labeller,query,pair}` | the page drew a pair (latency is measured to the first) |
//! | `POST /api/hold` `{labeller}` | a heartbeat: L's leased pairs stay L's |
//! | `GET /api/status` | progress, latency, labels per minute |

use std::io::Read;
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use reed_common::Label;
use serde::Deserialize;
use serde_json::json;
use tiny_http::{Header, Method, Request, Response, Server};

use super::{BookError, Hub};

const PAGE: &str = include_str!("page.html");
/// A long poll waits at most this long (pages poll again).
const MAX_WAIT: Duration = Duration::from_secs(20);
/// A labeller id: what a page makes up for itself.
const MAX_ID: usize = 64;
/// Request bodies are a few ids; anything longer is refused.
const MAX_BODY: usize = 1 << 14;

/// Requests handled at once; more get 503 (a page makes at most two at a time).
const MAX_REQUESTS: usize = 64;

pub(crate) fn run(server: Server, hub: Arc<Hub>) {
    let busy = Arc::new(AtomicUsize::new(0));
    for request in server.incoming_requests() {
        // The token is checked here, before anything is spent on the request.
        let url = request.url().to_string();
        let (path, query) = url.split_once('?').unwrap_or((&url, ""));
        if !authorised(&request, query, &hub.token) {
            let reply = if path == "/" {
                Reply {
                    status: 401,
                    body: "reed: this page needs the token the teacher printed (…/?token=…)\n".into(),
                    content_type: "text/plain; charset=utf-8",
                }
            } else {
                error(401, "missing or wrong token")
            };
            respond(request, reply);
            continue;
        }
        if busy.load(Ordering::SeqCst) >= MAX_REQUESTS {
            respond(request, error(503, "too many requests at once"));
            continue;
        }
        busy.fetch_add(1, Ordering::SeqCst);
        let (hub, done) = (hub.clone(), busy.clone());
        let spawned = std::thread::Builder::new().name("http-request".into()).spawn(move || {
            handle(request, &hub);
            done.fetch_sub(1, Ordering::SeqCst);
        });
        if let Err(e) = spawned {
            busy.fetch_sub(1, Ordering::SeqCst);
            tracing::warn!("cannot serve a request: {e}");
        }
    }
}

fn authorised(request: &Request, query: &str, token: &str) -> bool {
    let header = request.headers().iter().find(|h| h.field.equiv("x-reed-token")).map(|h| h.value.as_str().to_string());
    header.or_else(|| param(query, "token")).is_some_and(|t| same(&t, token))
}

fn respond(request: Request, reply: Reply) {
    let response = Response::from_string(reply.body)
        .with_status_code(reply.status)
        .with_header(Header::from_bytes("Content-Type", reply.content_type).expect("a valid header"))
        .with_header(Header::from_bytes("Cache-Control", "no-store").expect("a valid header"));
    let _ = request.respond(response);
}

struct Reply {
    status: u16,
    body: String,
    content_type: &'static str,
}

fn json_reply(status: u16, body: String) -> Reply {
    Reply { status, body, content_type: "application/json" }
}

fn error(status: u16, why: impl std::fmt::Display) -> Reply {
    json_reply(status, json!({ "error": why.to_string() }).to_string())
}

fn handle(mut request: Request, hub: &Hub) {
    let url = request.url().to_string();
    let (path, query) = url.split_once('?').unwrap_or((&url, ""));
    let mut body = String::new();
    let read = request.as_reader().take(MAX_BODY as u64 + 1).read_to_string(&mut body);
    let reply = match (request.method(), path, read) {
        (_, _, Err(e)) => error(400, format!("unreadable body: {e}")),
        (_, _, Ok(n)) if n > MAX_BODY => error(413, format!("a body over {MAX_BODY} bytes")),
        (Method::Get, "/", _) => {
            Reply { status: 200, body: PAGE.to_string(), content_type: "text/html; charset=utf-8" }
        }
        (Method::Get, "/api/next", _) => next(hub, query),
        (Method::Get, "/api/status", _) => status(hub),
        (Method::Post, "/api/label", _) => label(hub, &body),
        (Method::Post, "/api/undo", _) => undo(hub, &body),
        (Method::Post, "/api/shown", _) => shown(hub, &body),
        (Method::Post, "/api/hold", _) => hold(hub, &body),
        _ => error(404, format!("no route {} {path}", request.method())),
    };
    respond(request, reply);
}

/// Compares without stopping at the first difference.
fn same(a: &str, b: &str) -> bool {
    a.len() == b.len() && a.bytes().zip(b.bytes()).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

/// One `key=value` of a query string (values here are plain: ids, numbers, hex).
fn param(query: &str, key: &str) -> Option<String> {
    query.split('&').filter_map(|kv| kv.split_once('=')).find(|(k, _)| *k == key).map(|(_, v)| v.to_string())
}

/// A JSON body of the shape `shape` names, or the 400 reply saying so.
fn parse<T: serde::de::DeserializeOwned>(body: &str, shape: &str) -> Result<T, Reply> {
    serde_json::from_str(body).map_err(|e| error(400, format!("body must be {shape}: {e}")))
}

fn labeller_ok(l: &str) -> bool {
    !l.is_empty() && l.len() <= MAX_ID && l.chars().all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
}

fn progress_json(p: Option<super::Progress>) -> serde_json::Value {
    serde_json::to_value(p).expect("progress serialises")
}

fn next(hub: &Hub, query: &str) -> Reply {
    let Some(labeller) = param(query, "labeller").filter(|l| labeller_ok(l)) else {
        return error(400, "labeller must be 1-64 letters, digits, '-' or '_'");
    };
    let holding: Vec<(u64, usize)> = param(query, "holding")
        .unwrap_or_default()
        .split(',')
        .filter_map(|qp| qp.split_once(':'))
        .filter_map(|(q, p)| Some((q.parse().ok()?, p.parse().ok()?)))
        .collect();
    let wait = param(query, "wait_ms").and_then(|w| w.parse().ok()).map_or(Duration::ZERO, Duration::from_millis);
    let deadline = Instant::now() + wait.min(MAX_WAIT);
    let mut st = hub.state.lock().expect("hub lock");
    loop {
        let now = Instant::now();
        if let Some((q, p)) = st.book.next(&labeller, &holding, now) {
            let pair = st.pairs.get(&(q, p)).cloned();
            let progress = progress_json(st.book.progress(q));
            return match pair {
                Some(pair) => json_reply(200, format!("{{\"progress\":{progress},\"pair\":{pair}}}")),
                None => error(500, format!("pair {p} of query {q} has no frames")),
            };
        }
        if now >= deadline {
            let progress = progress_json(st.book.open_progress());
            return json_reply(200, json!({ "idle": true, "progress": progress }).to_string());
        }
        st = hub.changed.wait_timeout(st, deadline - now).expect("hub lock").0;
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct LabelBody {
    labeller: String,
    query: u64,
    /// The round's fingerprint as the pair was served: a query id asked again with other
    /// pairs does not take this label.
    fingerprint: String,
    pair: usize,
    label: String,
}

fn label(hub: &Hub, body: &str) -> Reply {
    let b: LabelBody = match parse(body, "{labeller, query, fingerprint, pair, label}") {
        Ok(b) => b,
        Err(reply) => return reply,
    };
    let label = match b.label.as_str() {
        "left" => Label::PreferFirst,
        "right" => Label::PreferSecond,
        "equal" => Label::Equal,
        "skip" => Label::Skip,
        other => return error(400, format!("label '{other}': use left, right, equal or skip")),
    };
    if !labeller_ok(&b.labeller) {
        return error(400, "labeller must be 1-64 letters, digits, '-' or '_'");
    }
    let mut st = hub.state.lock().expect("hub lock");
    let now = Instant::now();
    match st.book.label(&b.labeller, (b.query, &b.fingerprint), b.pair, label, now) {
        Ok(p) => {
            st.stats.label_times.push(now);
            tracing::info!(query = b.query, pair = b.pair, ?label, labeller = %b.labeller, "labelled ({}/{})", p.labelled, p.requested);
            json_reply(200, json!({ "progress": p }).to_string())
        }
        Err(e @ (BookError::NotOpen(_) | BookError::Taken { .. } | BookError::Stale(_))) => error(409, e),
        Err(e @ BookError::NoPair { .. }) => error(400, e),
        Err(e) => {
            tracing::error!("label not recorded: {e}");
            error(500, e)
        }
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct LabellerBody {
    labeller: String,
}

fn undo(hub: &Hub, body: &str) -> Reply {
    let b: LabellerBody = match parse(body, "{labeller}") {
        Ok(b) => b,
        Err(reply) => return reply,
    };
    let mut st = hub.state.lock().expect("hub lock");
    match st.book.undo(&b.labeller, Instant::now()) {
        Ok((q, p)) => {
            tracing::info!(query = q, pair = p, labeller = %b.labeller, "label undone");
            let pair = st.pairs.get(&(q, p)).cloned().map_or_else(|| "null".to_string(), |s| s.to_string());
            let progress = progress_json(st.book.progress(q));
            json_reply(200, format!("{{\"progress\":{progress},\"pair\":{pair}}}"))
        }
        Err(e @ BookError::NothingToUndo) => error(409, e),
        Err(e) => error(500, e),
    }
}

/// A page's heartbeat while a person looks at its pairs: its leases stay its own.
fn hold(hub: &Hub, body: &str) -> Reply {
    let b: LabellerBody = match parse(body, "{labeller}") {
        Ok(b) => b,
        Err(reply) => return reply,
    };
    hub.state.lock().expect("hub lock").book.renew(&b.labeller, Instant::now());
    json_reply(200, "{}".into())
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ShownBody {
    labeller: String,
    query: u64,
    pair: usize,
}

fn shown(hub: &Hub, body: &str) -> Reply {
    let b: ShownBody = match parse(body, "{labeller, query, pair}") {
        Ok(b) => b,
        Err(reply) => return reply,
    };
    let mut st = hub.state.lock().expect("hub lock");
    if let Some(latency) = st.book.shown(b.query, Instant::now()) {
        let ms = latency.as_secs_f64() * 1e3;
        st.stats.show_latency_ms.push(ms);
        tracing::info!(query = b.query, pair = b.pair, labeller = %b.labeller, "first pair shown {ms:.0} ms after the query arrived");
    }
    json_reply(200, "{}".into())
}

fn status(hub: &Hub) -> Reply {
    let st = hub.state.lock().expect("hub lock");
    json_reply(
        200,
        json!({
            "progress": st.book.open_progress(),
            "labels": st.stats.label_times.len(),
            "logged": st.book.logged_labels(),
            "labels_per_minute": st.stats.labels_per_minute(),
            "show_latency_ms": st.stats.show_latency_ms.iter().rev().take(100).rev().collect::<Vec<_>>(),
        })
        .to_string(),
    )
}
