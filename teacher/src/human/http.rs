//! The labelling page's HTTP API, on hyper (HTTP/1.1) over tokio. Bodies and answers are
//! JSON.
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
//!
//! Everything a client sends is bounded before it is authenticated, while it is read (the
//! reliability review, H1–H6 and H10, is what this answers):
//! - at most [`MAX_CONNECTIONS`] connections, of which at most [`MAX_UNPROVEN`] have not yet
//!   carried an authorised request; an unproven one must send its first request head within
//!   [`UNPROVEN_TIMEOUT`]. A new connection past either limit takes the slot of the idlest
//!   connection that is not answering a request — an unproven one first, so a page's
//!   connection (one that has shown the token) is never given up for an idle stranger, and
//!   sockets held open by anyone without the token cannot lock people out (T1 of the turn-3
//!   audit: 260 such sockets had left 1 of 76 authorised requests answered). Only when every
//!   slot is answering a request is the new connection closed at once. While slots are being
//!   reclaimed the accept loop paces itself ([`SIEGE_PACE`]), so a page's connection that is
//!   slow to send its head (a busy client) is not reclaimed by the siege's churn first;
//! - a request head of at most [`MAX_HEAD`] bytes, read within [`HEAD_TIMEOUT`]; a connection
//!   lives at most [`MAX_CONNECTION_LIFE`], then finishes its request and closes;
//! - exactly one `Host` header, naming this server (DNS rebinding), and an absolute-form URI
//!   only if it names the same host;
//! - the token: the `X-Reed-Token` header on every API route. `GET /?token=` (the printed
//!   URL) is the one place it may be in a URL: that visit sets it as an `HttpOnly`,
//!   `SameSite=Strict` cookie, good for `GET /` only, and the page takes it out of the
//!   address bar;
//! - only then a body: routes that take none refuse one, the others at most [`MAX_BODY`]
//!   bytes of `application/json`, read within [`BODY_TIMEOUT`];
//! - at most [`MAX_REQUESTS`] authorised requests at once (each on a blocking thread, as a
//!   long poll and an fsync block); more get 503.
//!
//! An `accept` error (out of file descriptors) is counted and retried, never the end of the
//! loop; if the loop ends anyway, [`super::serve`] ends the process, so the teacher's
//! liveliness goes with its page.

use std::convert::Infallible;
use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use http_body_util::{BodyExt, Full, Limited};
use hyper::body::{Bytes, Incoming};
use hyper::header::{self, HeaderMap, HeaderValue};
use hyper::{Method, Request, Response, StatusCode};
use hyper_util::rt::{TokioIo, TokioTimer};
use reed_common::Label;
use serde::Deserialize;
use serde_json::json;
use tokio::sync::Semaphore;

use super::{BookError, Hub};

const PAGE_TEMPLATE: &str = include_str!("page.html");

/// The page, with the renderer it shares with the policy player put in.
fn page() -> &'static str {
    static PAGE: std::sync::OnceLock<String> = std::sync::OnceLock::new();
    PAGE.get_or_init(|| PAGE_TEMPLATE.replace("/*RENDER_JS*/", reed_envs::RENDER_JS))
}
/// A long poll waits at most this long (pages poll again).
const MAX_WAIT: Duration = Duration::from_secs(20);
/// A labeller id: what a page makes up for itself.
const MAX_ID: usize = 64;
/// Request bodies are a few ids; anything longer is refused.
pub(crate) const MAX_BODY: usize = 1 << 14;
/// A request line and its headers (hyper's smallest read buffer is 8 KiB).
pub(crate) const MAX_HEAD: usize = 16 << 10;
/// Open connections at once: a page keeps one or two.
pub(crate) const MAX_CONNECTIONS: usize = 256;
/// Connections at once that have not yet carried an authorised request: a browser sends its
/// request head within milliseconds of connecting, so a new connection is reclaimed only if
/// this many arrive before its head does.
pub(crate) const MAX_UNPROVEN: usize = 32;
/// Under a siege (new connections taking reclaimed slots, or shed) the accept loop waits this
/// long after every [`SIEGE_BURST`]-th: strangers' sockets then turn over at most ~2000 a
/// second (tokio's timer rounds a millisecond up to about two), and a page's connection queued
/// among theirs has ~0.1 s from its connect to its first write before its slot can be reclaimed.
pub(crate) const SIEGE_PACE: Duration = Duration::from_millis(1);
pub(crate) const SIEGE_BURST: u32 = 4;
/// A connection's first request head must arrive within this (a browser's preconnect that
/// sends nothing is closed, and the browser opens another when it needs one).
pub(crate) const UNPROVEN_TIMEOUT: Duration = Duration::from_secs(2);
/// Authorised requests handled at once; more get 503 (a page makes at most two at a time).
pub(crate) const MAX_REQUESTS: usize = 64;
/// A request head must arrive within this of the connection (or the previous request).
pub(crate) const HEAD_TIMEOUT: Duration = Duration::from_secs(10);
/// A body must arrive within this of its head.
pub(crate) const BODY_TIMEOUT: Duration = Duration::from_secs(10);
/// After this a connection takes no new request; it closes once the one in hand is answered,
/// or this again later whatever the client does.
pub(crate) const MAX_CONNECTION_LIFE: Duration = Duration::from_secs(60);

/// What the server refused or could not do, by why (`/api/status` shows it).
#[derive(Default, serde::Serialize)]
pub(crate) struct Refusals {
    /// New connections closed at once: every slot was answering a request.
    pub shed: AtomicU64,
    /// Idle connections closed to make room for a new one.
    pub reclaimed: AtomicU64,
    /// Connections closed for sending no request head within [`UNPROVEN_TIMEOUT`].
    pub silent: AtomicU64,
    pub accept_errors: AtomicU64,
    pub unauthorised: AtomicU64,
    pub bad_host: AtomicU64,
    pub bad_body: AtomicU64,
    pub busy: AtomicU64,
}

/// The server's fixed facts: who it is, and what it shares with the zenoh loop.
struct Server {
    hub: Arc<Hub>,
    /// `Host` values that name this server.
    hosts: Vec<String>,
    /// The token cookie's name: per port, as cookies are not kept apart by port.
    cookie: String,
    requests: Arc<Semaphore>,
}

/// The `Host` values that name a server at `addr`: its own address, and for loopback the
/// names a browser on this machine uses. An unspecified address (`0.0.0.0`, with
/// `--allow-remote`) cannot be told from the outside: any host is taken, the token guards.
fn allowed_hosts(addr: SocketAddr) -> Vec<String> {
    let port = addr.port();
    let mut hosts = vec![addr.to_string()];
    if addr.ip().is_loopback() {
        hosts.extend(["127.0.0.1", "localhost", "[::1]"].iter().map(|h| format!("{h}:{port}")));
        if port == 80 {
            hosts.extend(["127.0.0.1", "localhost", "[::1]"].iter().map(|h| h.to_string()));
        }
    }
    hosts
}

/// Connections the kernel queues before the page accepts them: more than a lock-out attempt's
/// sockets (the audit held 260), so a person's connection is queued behind them, not dropped
/// (a dropped SYN is retried only after a second; std's `bind` queues 128).
const BACKLOG: i32 = 1024;

/// The page's listening socket on `addr`.
pub(crate) fn listen(addr: SocketAddr) -> std::io::Result<std::net::TcpListener> {
    let listener = std::net::TcpListener::bind(addr)?;
    // (A second `listen` on a listening socket sets its queue's length.)
    socket2::SockRef::from(&listener).listen(BACKLOG)?;
    Ok(listener)
}

/// Serves the page on `listener` until the process ends; returns only if the server cannot
/// go on (its runtime could not start).
pub(crate) fn run(listener: std::net::TcpListener, hub: Arc<Hub>) -> std::io::Error {
    let addr = match listener.local_addr() {
        Ok(a) => a,
        Err(e) => return e,
    };
    let runtime = match tokio::runtime::Builder::new_current_thread().enable_all().build() {
        Ok(r) => r,
        Err(e) => return e,
    };
    let server = Arc::new(Server {
        hub,
        hosts: if addr.ip().is_unspecified() { Vec::new() } else { allowed_hosts(addr) },
        cookie: format!("reed_token_{}", addr.port()),
        requests: Arc::new(Semaphore::new(MAX_REQUESTS)),
    });
    runtime.block_on(accept_loop(listener, server))
}

/// One open connection, as the accept loop and the connection's task both see it (one
/// thread runs both: the runtime is single-threaded, so what one reads the other cannot
/// change meanwhile).
struct Connection {
    opened: Instant,
    /// It has carried an authorised request (or its first bytes held the token): a page's.
    proven: AtomicBool,
    /// Request heads it has sent.
    requests: AtomicU64,
    /// Requests being answered now (a long poll, a label's fsync): never reclaimed meanwhile.
    busy: AtomicU64,
    /// When it last finished answering (ms after `opened`): the idlest goes first.
    idle_since_ms: AtomicU64,
    /// Its slot is reclaimed: the task closes it.
    close: tokio::sync::Notify,
}

impl Connection {
    fn idle_since(&self) -> Instant {
        self.opened + Duration::from_millis(self.idle_since_ms.load(Ordering::Relaxed))
    }
}

/// The open connections, and the rule for which one gives up its slot to a new one.
#[derive(Default)]
struct Connections {
    open: std::sync::Mutex<Vec<Arc<Connection>>>,
}

/// Whether what `stream` has sent already, by the time it is accepted, holds the token
/// (header, cookie or the printed URL's query): a page's connection (a browser sends its
/// request head at once). Read with a `peek` into `buf`, so the stream goes back to tokio as
/// it was. Only the order in which slots are reclaimed depends on it; [`Server::respond`]
/// still checks the token as ever.
fn shows_token(
    stream: tokio::net::TcpStream,
    token: &str,
    buf: &mut [u8],
) -> std::io::Result<(tokio::net::TcpStream, bool)> {
    let std = stream.into_std()?;
    let token = matches!(std.peek(buf), Ok(n) if memchr::memmem::find(&buf[..n], token.as_bytes()).is_some());
    Ok((tokio::net::TcpStream::from_std(std)?, token))
}

/// What a new connection gets.
enum Admission {
    /// A slot; `by_reclaiming` when another connection's was given up for it.
    Taken { conn: Arc<Connection>, by_reclaiming: bool },
    /// Every slot is answering a request.
    Shed,
}

impl Connections {
    fn admit(&self, token: bool, refused: &Refusals) -> Admission {
        let mut open = self.open.lock().expect("no panics holding the connections");
        let mut by_reclaiming = false;
        let unproven = open.iter().filter(|c| !c.proven.load(Ordering::Relaxed)).count();
        let only_unproven = !token && unproven >= MAX_UNPROVEN;
        if only_unproven || open.len() >= MAX_CONNECTIONS {
            // The idlest connection not answering a request: an unproven one if any (and
            // when the unproven share is what is full, only an unproven one). (By idleness
            // alone: what a stranger's socket has sent says nothing of it.)
            let victim = open
                .iter()
                .filter(|c| c.busy.load(Ordering::Relaxed) == 0)
                .filter(|c| !only_unproven || !c.proven.load(Ordering::Relaxed))
                .min_by_key(|c| (c.proven.load(Ordering::Relaxed), c.idle_since()))
                .cloned();
            let Some(victim) = victim else {
                refused.shed.fetch_add(1, Ordering::Relaxed);
                return Admission::Shed;
            };
            open.retain(|c| !Arc::ptr_eq(c, &victim));
            victim.close.notify_one();
            refused.reclaimed.fetch_add(1, Ordering::Relaxed);
            by_reclaiming = true;
        }
        let c = Arc::new(Connection {
            opened: Instant::now(),
            proven: AtomicBool::new(token),
            requests: AtomicU64::new(0),
            busy: AtomicU64::new(0),
            idle_since_ms: AtomicU64::new(0),
            close: tokio::sync::Notify::new(),
        });
        open.push(c.clone());
        Admission::Taken { conn: c, by_reclaiming }
    }

    fn remove(&self, c: &Arc<Connection>) {
        self.open.lock().expect("no panics holding the connections").retain(|o| !Arc::ptr_eq(o, c));
    }
}

async fn accept_loop(listener: std::net::TcpListener, server: Arc<Server>) -> std::io::Error {
    if let Err(e) = listener.set_nonblocking(true) {
        return e;
    }
    let listener = match tokio::net::TcpListener::from_std(listener) {
        Ok(l) => l,
        Err(e) => return e,
    };
    let connections = Arc::new(Connections::default());
    let mut peeked = vec![0u8; MAX_HEAD];
    let mut last_warning: Option<Instant> = None;
    // New connections in a row that took a reclaimed slot or were shed, modulo SIEGE_BURST.
    let mut siege_run = 0u32;
    loop {
        let stream = match listener.accept().await {
            Ok((stream, _)) => stream,
            Err(e) => {
                // EMFILE and the like pass: wait a little and take the next one.
                let n = server.hub.refused.accept_errors.fetch_add(1, Ordering::Relaxed) + 1;
                if last_warning.is_none_or(|t| t.elapsed() > Duration::from_secs(10)) {
                    tracing::warn!(errors = n, "labelling page: cannot accept a connection: {e}");
                    last_warning = Some(Instant::now());
                }
                tokio::time::sleep(Duration::from_millis(50)).await;
                continue;
            }
        };
        let Ok((stream, token)) = shows_token(stream, &server.hub.token, &mut peeked) else { continue };
        let under_siege = match connections.admit(token, &server.hub.refused) {
            Admission::Taken { conn, by_reclaiming } => {
                let (server, connections) = (server.clone(), connections.clone());
                tokio::spawn(async move {
                    serve_connection(stream, &server, &conn).await;
                    connections.remove(&conn);
                });
                by_reclaiming
            }
            Admission::Shed => true,
        };
        // The new connection reads the head it has sent (and shows its token) before the
        // next is accepted: a burst of strangers' connections cannot reclaim its slot first.
        // When slots have to be reclaimed (or none can be), the loop also waits [`SIEGE_PACE`]
        // after every [`SIEGE_BURST`]-th: a client can take milliseconds between its connect
        // and its first write on a busy machine, and an unpaced siege's churn (~38 000
        // sockets a second here) reclaimed such a connection, still silent, within one. Paced,
        // a page's connection queues among the siege's, and has sent its head by the time it
        // is accepted, or soon after.
        siege_run = if under_siege { (siege_run + 1) % SIEGE_BURST } else { 0 };
        if under_siege && siege_run == 0 {
            tokio::time::sleep(SIEGE_PACE).await;
        } else {
            tokio::task::yield_now().await;
        }
    }
}

/// One connection's requests, until the client closes it, its slot is reclaimed, it sends no
/// request head within [`UNPROVEN_TIMEOUT`], or it has lived [`MAX_CONNECTION_LIFE`].
async fn serve_connection(stream: tokio::net::TcpStream, server: &Arc<Server>, conn: &Arc<Connection>) {
    let service = {
        let (server, conn) = (server.clone(), conn.clone());
        hyper::service::service_fn(move |req| {
            let (server, conn) = (server.clone(), conn.clone());
            async move {
                conn.requests.fetch_add(1, Ordering::Relaxed);
                conn.busy.fetch_add(1, Ordering::Relaxed);
                let response = server.respond(req, &conn).await;
                conn.busy.fetch_sub(1, Ordering::Relaxed);
                conn.idle_since_ms.store(conn.opened.elapsed().as_millis() as u64, Ordering::Relaxed);
                Ok::<_, Infallible>(response)
            }
        })
    };
    let mut http = hyper::server::conn::http1::Builder::new();
    http.timer(TokioTimer::new()).header_read_timeout(HEAD_TIMEOUT).max_buf_size(MAX_HEAD);
    let serving = http.serve_connection(TokioIo::new(stream), service);
    tokio::pin!(serving);
    let silent = tokio::time::sleep(UNPROVEN_TIMEOUT);
    tokio::pin!(silent);
    let mut spoke = false;
    let life = tokio::time::sleep(MAX_CONNECTION_LIFE);
    tokio::pin!(life);
    loop {
        tokio::select! {
            _ = serving.as_mut() => return,
            // (Dropping the connection closes its socket.)
            _ = conn.close.notified() => return,
            _ = silent.as_mut(), if !spoke => {
                if conn.requests.load(Ordering::Relaxed) == 0 {
                    server.hub.refused.silent.fetch_add(1, Ordering::Relaxed);
                    return;
                }
                spoke = true;
            }
            _ = life.as_mut() => break,
        }
    }
    serving.as_mut().graceful_shutdown();
    tokio::select! {
        _ = serving => {}
        _ = conn.close.notified() => {}
        _ = tokio::time::sleep(MAX_CONNECTION_LIFE) => {}
    }
}

type Body = Full<Bytes>;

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

impl Reply {
    fn into_response(self) -> Response<Body> {
        let mut r = Response::new(Full::new(Bytes::from(self.body)));
        *r.status_mut() = StatusCode::from_u16(self.status).unwrap_or(StatusCode::INTERNAL_SERVER_ERROR);
        let h = r.headers_mut();
        h.insert(header::CONTENT_TYPE, HeaderValue::from_static(self.content_type));
        h.insert(header::CACHE_CONTROL, HeaderValue::from_static("no-store"));
        h.insert("x-content-type-options", HeaderValue::from_static("nosniff"));
        r
    }

    /// A refusal sent before the body is read: the connection closes after it (hyper would
    /// otherwise have to read the body to reuse the connection).
    fn closing(self) -> Response<Body> {
        let mut r = self.into_response();
        r.headers_mut().insert(header::CONNECTION, HeaderValue::from_static("close"));
        r
    }
}

/// Why a request is not for this page (421).
#[derive(Debug, thiserror::Error)]
enum HostRefusal {
    #[error("a request needs exactly one Host header")]
    NotOne,
    #[error("Host '{0}' does not name this server")]
    NotThisServer(String),
    #[error("the URI names '{uri}', the Host header '{host}'")]
    OtherUri { uri: String, host: String },
}

impl Server {
    async fn respond(&self, req: Request<Incoming>, conn: &Connection) -> Response<Body> {
        let path = req.uri().path().to_string();
        let query = req.uri().query().unwrap_or("").to_string();
        if let Err(why) = self.check_host(&req) {
            self.hub.refused.bad_host.fetch_add(1, Ordering::Relaxed);
            return error(421, why).closing();
        }
        // The token, before anything is spent on the request.
        let page = req.method() == Method::GET && path == "/";
        let from_url = page.then(|| param(&query, "token")).flatten();
        let given = req
            .headers()
            .get("x-reed-token")
            .and_then(|v| v.to_str().ok())
            .map(str::to_string)
            .or_else(|| from_url.clone())
            .or_else(|| page.then(|| cookie(req.headers(), &self.cookie)).flatten());
        if !given.is_some_and(|t| same(&t, &self.hub.token)) {
            self.hub.refused.unauthorised.fetch_add(1, Ordering::Relaxed);
            let reply = if page {
                Reply {
                    status: 401,
                    body: "reed: this page needs the token the teacher printed (…/?token=…)\n".into(),
                    content_type: "text/plain; charset=utf-8",
                }
            } else {
                error(401, "missing or wrong token")
            };
            return reply.closing();
        }
        // A page's connection from here on: it keeps its slot before any stranger's.
        conn.proven.store(true, Ordering::Relaxed);
        let Ok(permit) = self.requests.clone().try_acquire_owned() else {
            self.hub.refused.busy.fetch_add(1, Ordering::Relaxed);
            return error(503, "too many requests at once").closing();
        };
        let method = req.method().clone();
        let body = match self.read_body(req).await {
            Ok(body) => body,
            Err(reply) => {
                self.hub.refused.bad_body.fetch_add(1, Ordering::Relaxed);
                return reply.closing();
            }
        };
        let hub = self.hub.clone();
        let handled = tokio::task::spawn_blocking(move || {
            let _permit = permit;
            route(&hub, &method, &path, &query, &body)
        })
        .await;
        let mut response = handled.unwrap_or_else(|e| error(500, format!("the request failed: {e}"))).into_response();
        if let Some(token) = from_url {
            // The printed URL's visit: from here on the token travels in a cookie (for `/`)
            // and in the page's header (for the API), not in the address bar.
            let c = format!("{}={token}; Path=/; HttpOnly; SameSite=Strict; Max-Age=2592000", self.cookie);
            if let Ok(v) = HeaderValue::from_str(&c) {
                response.headers_mut().insert(header::SET_COOKIE, v);
            }
        }
        response
    }

    /// One `Host` header naming this server, and an absolute-form URI (`GET http://h/…`) only
    /// naming the same host: a proxy-style request for another host is not for this page.
    fn check_host(&self, req: &Request<Incoming>) -> Result<(), HostRefusal> {
        let mut given = req.headers().get_all(header::HOST).iter();
        let (Some(host), None) = (given.next(), given.next()) else {
            return Err(HostRefusal::NotOne);
        };
        let host = host.to_str().unwrap_or("");
        // (A peer's text: at most 64 characters of it go into the reply.)
        let shown = |s: &str| s.chars().take(64).collect::<String>();
        if !self.hosts.is_empty() && !self.hosts.iter().any(|h| h.eq_ignore_ascii_case(host)) {
            return Err(HostRefusal::NotThisServer(shown(host)));
        }
        if let Some(authority) = req.uri().authority()
            && !authority.as_str().eq_ignore_ascii_case(host)
        {
            return Err(HostRefusal::OtherUri { uri: shown(authority.as_str()), host: shown(host) });
        }
        Ok(())
    }

    /// The body of an authorised request: none where the route takes none, else JSON of at
    /// most [`MAX_BODY`] bytes, arriving within [`BODY_TIMEOUT`].
    async fn read_body(&self, req: Request<Incoming>) -> Result<String, Reply> {
        let declared = req.headers().get(header::CONTENT_LENGTH).and_then(|v| v.to_str().ok()).map(str::parse::<u64>);
        let chunked = req.headers().contains_key(header::TRANSFER_ENCODING);
        if req.method() != Method::POST {
            return match (declared, chunked) {
                (None | Some(Ok(0)), false) => Ok(String::new()),
                _ => Err(error(400, format!("{} takes no body", req.method()))),
            };
        }
        match declared {
            Some(Ok(n)) if n > MAX_BODY as u64 => return Err(error(413, format!("a body over {MAX_BODY} bytes"))),
            Some(Err(_)) => return Err(error(400, "an unreadable Content-Length")),
            _ => {}
        }
        let json =
            req.headers().get(header::CONTENT_TYPE).and_then(|v| v.to_str().ok()).is_some_and(|t| {
                t.split(';').next().is_some_and(|m| m.trim().eq_ignore_ascii_case("application/json"))
            });
        if !json {
            return Err(error(415, "a body must be Content-Type: application/json"));
        }
        let read = Limited::new(req.into_body(), MAX_BODY).collect();
        match tokio::time::timeout(BODY_TIMEOUT, read).await {
            Err(_) => Err(error(408, format!("the body did not arrive within {} s", BODY_TIMEOUT.as_secs()))),
            Ok(Err(e)) => Err(error(413, format!("a body over {MAX_BODY} bytes, or unreadable: {e}"))),
            Ok(Ok(b)) => String::from_utf8(b.to_bytes().to_vec()).map_err(|_| error(400, "a body that is not UTF-8")),
        }
    }
}

fn route(hub: &Hub, method: &Method, path: &str, query: &str, body: &str) -> Reply {
    match (method, path) {
        (&Method::GET, "/") => {
            Reply { status: 200, body: page().to_string(), content_type: "text/html; charset=utf-8" }
        }
        (&Method::GET, "/api/next") => next(hub, query),
        (&Method::GET, "/api/status") => status(hub),
        (&Method::POST, "/api/label") => label(hub, body),
        (&Method::POST, "/api/undo") => undo(hub, body),
        (&Method::POST, "/api/shown") => shown(hub, body),
        (&Method::POST, "/api/hold") => hold(hub, body),
        _ => error(404, format!("no route {method} {path:.200}")),
    }
}

/// Compares without stopping at the first difference.
fn same(a: &str, b: &str) -> bool {
    a.len() == b.len() && a.bytes().zip(b.bytes()).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

/// One `key=value` of a query string (values here are plain: ids, numbers, hex).
fn param(query: &str, key: &str) -> Option<String> {
    query.split('&').filter_map(|kv| kv.split_once('=')).find(|(k, _)| *k == key).map(|(_, v)| v.to_string())
}

/// The cookie `name`'s value, if the request carries it.
fn cookie(headers: &HeaderMap, name: &str) -> Option<String> {
    headers
        .get_all(header::COOKIE)
        .iter()
        .filter_map(|v| v.to_str().ok())
        .flat_map(|v| v.split(';'))
        .filter_map(|kv| kv.trim().split_once('='))
        .find(|(k, _)| *k == name)
        .map(|(_, v)| v.to_string())
}

/// A JSON body of the shape `shape` names, or the 400 reply saying so.
fn parse<T: serde::de::DeserializeOwned>(body: &str, shape: &str) -> Result<T, Reply> {
    serde_json::from_str(body).map_err(|e| error(400, format!("body must be {shape}: {e}")))
}

/// A labeller id every handler checks before it is used or logged.
fn labeller(l: &str) -> Result<&str, Reply> {
    let ok = !l.is_empty() && l.len() <= MAX_ID && l.chars().all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_');
    if ok { Ok(l) } else { Err(error(400, "labeller must be 1-64 letters, digits, '-' or '_'")) }
}

fn progress_json(p: Option<super::Progress>) -> serde_json::Value {
    serde_json::to_value(p).expect("progress serialises")
}

fn next(hub: &Hub, query: &str) -> Reply {
    let given = param(query, "labeller").unwrap_or_default();
    let labeller = match labeller(&given) {
        Ok(l) => l,
        Err(reply) => return reply,
    };
    let holding: Vec<(u64, usize)> = param(query, "holding")
        .unwrap_or_default()
        .split(',')
        .take(1024)
        .filter_map(|qp| qp.split_once(':'))
        .filter_map(|(q, p)| Some((q.parse().ok()?, p.parse().ok()?)))
        .collect();
    let wait = param(query, "wait_ms").and_then(|w| w.parse().ok()).map_or(Duration::ZERO, Duration::from_millis);
    let deadline = Instant::now() + wait.min(MAX_WAIT);
    let mut st = hub.state.lock().expect("hub lock");
    loop {
        let now = Instant::now();
        if let Some((q, p)) = st.book.next(labeller, &holding, now) {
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
        other => return error(400, format!("label '{other:.32}': use left, right, equal or skip")),
    };
    let who = match labeller(&b.labeller) {
        Ok(l) => l,
        Err(reply) => return reply,
    };
    let mut st = hub.state.lock().expect("hub lock");
    let now = Instant::now();
    match st.book.label(who, (b.query, &b.fingerprint), b.pair, label, now) {
        Ok(p) => {
            st.stats.label_times.push(now);
            tracing::info!(query = b.query, pair = b.pair, ?label, labeller = %who, "labelled ({}/{})", p.labelled, p.requested);
            json_reply(200, json!({ "progress": p }).to_string())
        }
        Err(e @ (BookError::NotOpen(_) | BookError::Taken { .. } | BookError::Stale(_) | BookError::Leased { .. })) => {
            error(409, e)
        }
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
    let who = match labeller(&b.labeller) {
        Ok(l) => l,
        Err(reply) => return reply,
    };
    let mut st = hub.state.lock().expect("hub lock");
    match st.book.undo(who, Instant::now()) {
        Ok((q, p)) => {
            tracing::info!(query = q, pair = p, labeller = %who, "label undone");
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
    let who = match labeller(&b.labeller) {
        Ok(l) => l,
        Err(reply) => return reply,
    };
    hub.state.lock().expect("hub lock").book.renew(who, Instant::now());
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
    let who = match labeller(&b.labeller) {
        Ok(l) => l,
        Err(reply) => return reply,
    };
    let mut st = hub.state.lock().expect("hub lock");
    if let Some(latency) = st.book.shown(b.query, Instant::now()) {
        let ms = latency.as_secs_f64() * 1e3;
        st.stats.show_latency_ms.push(ms);
        tracing::info!(query = b.query, pair = b.pair, labeller = %who, "first pair shown {ms:.0} ms after the query arrived");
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
            "refused": &hub.refused,
        })
        .to_string(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn loopback_hosts_are_the_names_a_local_browser_uses() {
        let hosts = allowed_hosts("127.0.0.1:8737".parse().unwrap());
        for h in ["127.0.0.1:8737", "localhost:8737", "[::1]:8737"] {
            assert!(hosts.iter().any(|x| x == h), "{h} in {hosts:?}");
        }
        assert!(!hosts.iter().any(|x| x == "evil.example:8737" || x == "localhost"));
        assert_eq!(allowed_hosts("10.0.0.5:80".parse().unwrap()), vec!["10.0.0.5:80"]);
    }

    #[test]
    fn a_cookie_is_found_by_its_name_among_others() {
        let mut h = HeaderMap::new();
        h.insert(header::COOKIE, HeaderValue::from_static("a=1; reed_token_8737=abc; reed_token_9=x"));
        assert_eq!(cookie(&h, "reed_token_8737").as_deref(), Some("abc"));
        assert_eq!(cookie(&h, "reed_token_87"), None);
    }
}
