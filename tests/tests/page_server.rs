//! The labelling page's server against hostile and unlucky clients (the reliability review's
//! H1–H6, H8, H10 and H11, each re-run against the real teacher): nothing sent before the
//! token can crash, stall or fill it, running out of file descriptors passes, and one query
//! cannot make the teacher pose more than it may hold.

use reed_net::session::Zenoh as _;
use std::io::{Read, Write};
use std::net::TcpStream;
use std::time::{Duration, Instant};

use reed_common::keys::RunKeys;
use reed_common::transport::TransportConfig;
use reed_net::wire::{self, QuerySegment, TeacherQuery};
use reed_tests::browser::http;
use reed_tests::{Cluster, Proc, bin, free_port, put_until, wait_until};
use serde_json::Value;
use zenoh::Wait;

/// A human teacher whose page is on `port`, with at most `fds` open files, listening for
/// zenoh on the cluster's endpoint (the test plays the learner where it needs one).
fn teacher(c: &Cluster, port: u16, fds: u32) -> Proc {
    let script = format!("ulimit -n {fds} && exec \"$0\" \"$@\"");
    let mut args = vec!["-c".to_string(), script, bin("reed-teacher").display().to_string()];
    args.extend(c.human_teacher_args(port));
    Proc::spawn("teacher", std::path::Path::new("/bin/sh"), &args, &c.dir)
}

fn token(t: &Proc) -> String {
    let mut url = String::new();
    wait_until("the teacher to print its URL", Duration::from_secs(30), || {
        url = t.stdout_text().lines().find_map(|l| l.strip_prefix("label at ")).unwrap_or("").to_string();
        !url.is_empty()
    });
    url.split("token=").nth(1).unwrap().to_string()
}

/// Sends `bytes` as they are and reads the reply's status line; `None` if the server closed
/// the connection without one (or sent none within `wait`).
fn raw(addr: &str, bytes: &[u8], wait: Duration) -> Option<u16> {
    let mut s = TcpStream::connect(addr).unwrap();
    s.set_read_timeout(Some(wait)).unwrap();
    s.set_write_timeout(Some(wait)).unwrap();
    let _ = s.write_all(bytes); // the server may close before it has read everything
    let mut reply = [0u8; 64];
    let n = s.read(&mut reply).ok()?;
    String::from_utf8_lossy(&reply[..n]).split_whitespace().nth(1)?.parse().ok()
}

/// The teacher's resident memory, in MB.
fn rss_mb(t: &Proc) -> f64 {
    let status = std::fs::read_to_string(format!("/proc/{}/status", t.child.id())).unwrap();
    let kb: f64 =
        status.lines().find_map(|l| l.strip_prefix("VmRSS:")).unwrap().trim().trim_end_matches(" kB").parse().unwrap();
    kb / 1024.0
}

/// `/api/status` with the token, timed: the page is up and answers at once.
fn status(addr: &str, token: &str) -> (Value, Duration) {
    let t0 = Instant::now();
    let (code, body) = http("GET", addr, "/api/status", &[("X-Reed-Token", token)], None);
    assert_eq!(code, 200, "{body}");
    (serde_json::from_str(&body).unwrap(), t0.elapsed())
}

#[test]
fn nothing_sent_before_the_token_crashes_stalls_or_fills_the_page() {
    let c = Cluster::new("page_hostile");
    let port = free_port();
    let addr = format!("127.0.0.1:{port}");
    let mut t = teacher(&c, port, 200);
    let token = token(&t);
    let head = |extra: &str| format!("POST /api/label HTTP/1.1\r\nHost: {addr}\r\n{extra}\r\n");
    let rss0 = rss_mb(&t);

    // H1, H3: a huge declared body, no token: refused, nothing allocated, nobody dies.
    for length in ["1000000000000", "18446744073709551615"] {
        let code = raw(&addr, head(&format!("Content-Length: {length}\r\n")).as_bytes(), Duration::from_secs(5));
        assert!(code.is_some_and(|c| (400..500).contains(&c)), "Content-Length {length}: {code:?}");
        assert!(t.running(), "the teacher died on Content-Length {length}");
        status(&addr, &token);
    }

    // H2: a body announced and never sent (with and without the token) stalls nobody.
    let mut held = Vec::new();
    for auth in ["", &format!("X-Reed-Token: {token}\r\nContent-Type: application/json\r\n")] {
        let mut s = TcpStream::connect(&addr).unwrap();
        s.write_all(head(&format!("{auth}Content-Length: 100\r\nExpect: 100-continue\r\n")).as_bytes()).unwrap();
        held.push(s);
    }
    let (_, took) = status(&addr, &token);
    assert!(took < Duration::from_secs(2), "status took {took:?} beside two stalled bodies");
    // The authorised one is given up on: 408 once the body timeout passes.
    held[1].set_read_timeout(Some(Duration::from_secs(30))).unwrap();
    let mut reply = [0u8; 256];
    let n = held[1].read(&mut reply).unwrap();
    let reply = String::from_utf8_lossy(&reply[..n]).to_string();
    assert!(reply.contains(" 100 ") || reply.contains(" 408 "), "{reply}");
    drop(held);

    // H5: a header line of 4 MiB is cut off after the head limit, and memory stays flat.
    let mut big = head("").into_bytes();
    big.truncate(big.len() - 2);
    big.extend(b"X-Big: ");
    big.extend(std::iter::repeat_n(b'a', 4 << 20));
    let code = raw(&addr, &big, Duration::from_secs(5));
    assert!(code.is_none_or(|c| c == 431 || c == 400), "a 4 MiB header: {code:?}");
    assert!(rss_mb(&t) < rss0 + 32.0, "RSS {:.0} MB after a 4 MiB header (from {rss0:.0})", rss_mb(&t));

    // H10: a foreign Host (DNS rebinding) is refused even with the token; the token is not
    // taken from an API URL; the printed URL's visit sets a cookie that `/` takes.
    let auth = [("X-Reed-Token", token.as_str())];
    let r = raw(
        &addr,
        format!("GET /api/status HTTP/1.1\r\nHost: evil.example:{port}\r\nX-Reed-Token: {token}\r\n\r\n").as_bytes(),
        Duration::from_secs(5),
    );
    assert_eq!(r, Some(421));
    assert_eq!(http("GET", &addr, &format!("/api/status?token={token}"), &[], None).0, 401);
    let mut s = TcpStream::connect(&addr).unwrap();
    write!(s, "GET /?token={token} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n").unwrap();
    let mut page = String::new();
    s.read_to_string(&mut page).unwrap();
    assert!(page.starts_with("HTTP/1.1 200"), "{:.200}", page);
    let cookie = page.lines().find_map(|l| l.strip_prefix("set-cookie: ")).expect("a Set-Cookie").to_string();
    assert!(cookie.contains("HttpOnly") && cookie.contains("SameSite=Strict"), "{cookie}");
    let pair = cookie.split(';').next().unwrap();
    assert_eq!(http("GET", &addr, "/", &[("Cookie", pair)], None).0, 200, "the cookie serves the page");
    assert_eq!(http("GET", &addr, "/api/status", &[("Cookie", pair)], None).0, 401, "but not the API");
    // A body must be JSON (no cross-site form posts), and a GET takes none.
    let mut s = TcpStream::connect(&addr).unwrap();
    write!(s, "POST /api/hold HTTP/1.1\r\nHost: {addr}\r\nX-Reed-Token: {token}\r\nContent-Type: text/plain\r\nContent-Length: 17\r\n\r\n{{\"labeller\":\"x\"}}").unwrap();
    let mut reply = String::new();
    let _ = s.read_to_string(&mut reply);
    assert!(reply.starts_with("HTTP/1.1 415"), "{reply:.120}");
    assert_eq!(http("POST", &addr, "/api/hold", &auth, Some(r#"{"labeller":"x"}"#)).0, 200);
    // H8: every handler checks the labeller before it logs it.
    for route in ["/api/shown", "/api/undo", "/api/hold"] {
        let body = r#"{"labeller":"m\n2030-01-01T00:00:00Z INFO forged","query":0,"pair":0}"#;
        let body = if route == "/api/shown" { body.to_string() } else { r#"{"labeller":"m\nforged"}"#.to_string() };
        assert_eq!(http("POST", &addr, route, &auth, Some(&body)).0, 400, "{route}");
    }
    assert!(!t.log_text().contains("forged"), "a forged labeller reached the log");

    // H6 and H4: 400 idle sockets, past the connection limit and the 200 files the teacher
    // may open. The extra ones are shed or fail to be accepted; nothing is spent on them,
    // and once they go the page serves again.
    let idle: Vec<TcpStream> = (0..400).filter_map(|_| TcpStream::connect(&addr).ok()).collect();
    std::thread::sleep(Duration::from_secs(1));
    let threads = std::fs::read_dir(format!("/proc/{}/task", t.child.id())).unwrap().count();
    assert!(threads < 40, "{threads} threads with {} idle sockets", idle.len());
    drop(idle);
    wait_until("the page to serve again", Duration::from_secs(20), || {
        std::panic::catch_unwind(|| status(&addr, &token)).is_ok()
    });
    let (s, _) = status(&addr, &token);
    let refused = &s["refused"];
    eprintln!("refused: {refused}");
    let closed = ["shed", "reclaimed", "accept_errors"].map(|k| refused[k].as_u64().unwrap());
    assert!(closed.iter().sum::<u64>() > 0, "{refused}");
    assert!(refused["unauthorised"].as_u64().unwrap() >= 2, "{refused}");

    // An idle connection is closed once the head timeout passes.
    let mut quiet = TcpStream::connect(&addr).unwrap();
    quiet.set_read_timeout(Some(Duration::from_secs(30))).unwrap();
    let t0 = Instant::now();
    let n = quiet.read(&mut [0u8; 64]).unwrap_or(0);
    let waited = t0.elapsed();
    assert!(waited < Duration::from_secs(20), "an idle connection was held {waited:?}");
    eprintln!("an idle connection closed after {:.1} s ({n} bytes)", waited.as_secs_f64());
    assert!(t.running(), "the teacher is still up: {}", t.log_text());
}

/// T1 of the turn-3 audit: 260 idle sockets without the token, each reopened as soon as the
/// server closes it, held for 20 s. Throughout, authorised requests — each on a new
/// connection, as a page's after a reload — are answered within 1 s, and a page's kept-alive
/// connection is never the one given up. T13: one `Host` header, and no absolute-form URI
/// naming another host.
#[test]
fn sockets_held_open_without_the_token_do_not_lock_people_out() {
    use std::sync::Arc;
    use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
    let c = Cluster::new("page_lockout");
    let port = free_port();
    let addr = format!("127.0.0.1:{port}");
    let t = teacher(&c, port, 2048);
    let token = token(&t);
    // A page's connection, kept alive from before the siege.
    let mut page = TcpStream::connect(&addr).unwrap();
    page.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
    let ask = |s: &mut TcpStream| -> u16 {
        write!(s, "GET /api/status HTTP/1.1\r\nHost: {addr}\r\nX-Reed-Token: {token}\r\n\r\n").unwrap();
        let mut buf = [0u8; 8192];
        let n = s.read(&mut buf).unwrap_or(0);
        String::from_utf8_lossy(&buf[..n]).split_whitespace().nth(1).and_then(|c| c.parse().ok()).unwrap_or(0)
    };
    assert_eq!(ask(&mut page), 200);

    let stop = Arc::new(AtomicBool::new(false));
    let reopened = Arc::new(AtomicU64::new(0));
    let sieges: Vec<_> = (0..4)
        .map(|_| {
            let (addr, stop, reopened) = (addr.clone(), stop.clone(), reopened.clone());
            std::thread::spawn(move || {
                let mut held: Vec<TcpStream> = Vec::new();
                while !stop.load(Ordering::Relaxed) {
                    // Keep 65 open (260 in all): whichever the server closed, open again.
                    held.retain(|s| {
                        s.set_nonblocking(true).unwrap();
                        let mut b = [0u8; 1];
                        let open = matches!((&*s).read(&mut b), Err(e) if e.kind() == std::io::ErrorKind::WouldBlock);
                        s.set_nonblocking(false).unwrap();
                        open
                    });
                    while held.len() < 65 {
                        if let Ok(s) = TcpStream::connect(&addr) {
                            held.push(s);
                            reopened.fetch_add(1, Ordering::Relaxed);
                        }
                    }
                    std::thread::sleep(Duration::from_millis(5));
                }
            })
        })
        .collect();
    std::thread::sleep(Duration::from_secs(1));
    let end = Instant::now() + Duration::from_secs(20);
    let (mut asked, mut slowest) = (0, Duration::ZERO);
    while Instant::now() < end {
        let t0 = Instant::now();
        let (code, body) = http("GET", &addr, "/api/status", &[("X-Reed-Token", &token)], None);
        let took = t0.elapsed();
        assert_eq!(code, 200, "an authorised request refused during the siege: {body}");
        assert!(took < Duration::from_secs(1), "an authorised request took {took:?} during the siege");
        slowest = slowest.max(took);
        asked += 1;
        if asked % 10 == 0 {
            // The page's own connection, idle meanwhile, still answers.
            assert_eq!(ask(&mut page), 200, "the page's kept-alive connection was given up");
        }
        if asked % 10 == 5 {
            // A client slow to write after its connect (a busy machine): the server cannot
            // tell it from the siege's silent sockets until its head arrives. Unpaced, the
            // siege's churn reclaimed it within a millisecond or so.
            let mut late = TcpStream::connect(&addr).unwrap();
            late.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
            std::thread::sleep(Duration::from_millis(30));
            assert_eq!(ask(&mut late), 200, "a connection that wrote 30 ms after its connect was given up");
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    stop.store(true, Ordering::Relaxed);
    for s in sieges {
        s.join().unwrap();
    }
    let (s, _) = status(&addr, &token);
    eprintln!(
        "{asked} authorised requests, the slowest {slowest:?}; {} sockets opened by the siege; refused: {}",
        reopened.load(Ordering::Relaxed),
        s["refused"]
    );
    assert!(reopened.load(Ordering::Relaxed) > 260, "the siege reopened what was closed");
    assert!(s["refused"]["reclaimed"].as_u64().unwrap() > 0, "{}", s["refused"]);

    // T13: two Host headers, or an absolute-form URI for another host, even with the token.
    let two =
        format!("GET /api/status HTTP/1.1\r\nHost: {addr}\r\nHost: evil.example\r\nX-Reed-Token: {token}\r\n\r\n");
    assert_eq!(raw(&addr, two.as_bytes(), Duration::from_secs(5)), Some(421));
    let absolute =
        format!("GET http://evil.example/api/status HTTP/1.1\r\nHost: {addr}\r\nX-Reed-Token: {token}\r\n\r\n");
    assert_eq!(raw(&addr, absolute.as_bytes(), Duration::from_secs(5)), Some(421));
    let same = format!("GET http://{addr}/api/status HTTP/1.1\r\nHost: {addr}\r\nX-Reed-Token: {token}\r\n\r\n");
    assert_eq!(raw(&addr, same.as_bytes(), Duration::from_secs(5)), Some(200));
}

#[test]
fn a_costly_query_is_refused_and_connections_past_the_limit_are_shed() {
    let c = Cluster::new("page_costly");
    let port = free_port();
    let session = TransportConfig { listen: vec![c.endpoint.clone()], ..Default::default() }.open().unwrap();
    let keys = RunKeys::new(&c.run).unwrap();
    let t = teacher(&c, port, 1024);
    let token = token(&t);
    std::thread::sleep(Duration::from_secs(2));
    let rss0 = rss_mb(&t);
    // One pair of two 100 000-step walker segments: 200 000 steps × the walker's geoms.
    let steps = 100_000;
    let segment = QuerySegment { rewards: vec![0.0; steps], qpos: vec![0.0; steps * 9] };
    let q = TeacherQuery {
        id: 0,
        task: "walker-walk".into(),
        round: 0,
        margin: 1.0,
        qpos_dim: 9,
        asked_before: 0,
        budget: 1,
        pairs: vec![(segment.clone(), segment)],
    };
    // The link first: a small query the teacher refuses at once (no such task), put until it
    // is refused. Then the costly one once, on the link that is up now: resent, each copy
    // would cost the teacher tens of MB while it decodes it, and the RSS bound below is the
    // point of the test.
    let tiny = QuerySegment { rewards: vec![0.0], qpos: vec![0.0; 9] };
    let probe = wire::encode(&TeacherQuery {
        id: 99,
        task: "no-such-task".into(),
        round: 0,
        margin: 1.0,
        qpos_dim: 9,
        asked_before: 0,
        budget: 1,
        pairs: vec![(tiny.clone(), tiny)],
    });
    put_until(
        "the teacher to refuse a small query (the link is up)",
        Duration::from_secs(60),
        Duration::from_millis(500),
        || session.put(keys.teacher_query(), probe.clone()).wait().unwrap(),
        || t.log_text().contains("cannot show this query"),
    );
    session.put(keys.teacher_query(), wire::encode(&q)).wait().unwrap();
    wait_until("the teacher to refuse the costly query", Duration::from_secs(60), || t.log_text().contains("poses"));
    let why = t.log_text().lines().find(|l| l.contains("poses")).unwrap().to_string();
    eprintln!("{why}");
    assert!(why.contains("cannot show this query"), "{why}");
    assert!(rss_mb(&t) < rss0 + 64.0, "RSS {:.0} MB after the query (from {rss0:.0})", rss_mb(&t));
    // Past the connection limit (with files to spare) the extra connections are shed.
    let addr = format!("127.0.0.1:{port}");
    let idle: Vec<TcpStream> = (0..300).filter_map(|_| TcpStream::connect(&addr).ok()).collect();
    std::thread::sleep(Duration::from_secs(1));
    drop(idle);
    wait_until("the page to serve again", Duration::from_secs(20), || {
        std::panic::catch_unwind(|| status(&addr, &token)).is_ok()
    });
    let reclaimed = status(&addr, &token).0["refused"]["reclaimed"].as_u64().unwrap();
    assert!(reclaimed >= 200, "{reclaimed} of 300 idle connections reclaimed past the 32 unproven slots");
    // A query of the usual size is taken.
    let segment = QuerySegment { rewards: vec![0.0; 50], qpos: vec![0.0; 50 * 9] };
    let q = TeacherQuery { id: 1, pairs: vec![(segment.clone(), segment); 10], budget: 10, ..q };
    // Resent as the learner does: a resend of a round the teacher holds is taken as one.
    let usual = wire::encode(&q);
    put_until(
        "the usual query to be ready",
        Duration::from_secs(30),
        Duration::from_millis(500),
        || session.put(keys.teacher_query(), usual.clone()).wait().unwrap(),
        || status(&addr, &token).0["progress"]["requested"].as_u64() == Some(10),
    );
}

/// Fuzz target: the page's JSON bodies and query strings. Any body on any route is answered
/// with a 2xx or 4xx (a refusal naming what is wrong), never a 5xx, a hang or a crash.
#[test]
fn every_route_answers_any_body_with_a_reply_or_a_refusal() {
    let c = Cluster::new("page_fuzz");
    let port = free_port();
    let addr = format!("127.0.0.1:{port}");
    let mut t = teacher(&c, port, 1024);
    let token = token(&t);
    let auth = [("X-Reed-Token", token.as_str())];
    let bodies = [
        r#"{"labeller":"tab-a","query":0,"fingerprint":"00ff00ff00ff00ff","pair":1,"label":"left"}"#,
        r#"{"labeller":"tab-a"}"#,
        r#"{"labeller":"tab-a","query":3,"pair":2}"#,
    ];
    let mut f = reed_common::fuzz::Fuzzer::new("page JSON", bodies.iter().map(|b| b.as_bytes().to_vec()).collect())
        .with_tokens(&[
            "\"",
            ":",
            ",",
            "{",
            "}",
            "[",
            "]",
            "null",
            "1e999",
            "-1",
            "18446744073709551616",
            "\"labeller\"",
            "\\u0000",
        ]);
    let routes = ["/api/label", "/api/undo", "/api/shown", "/api/hold"];
    let mut codes = std::collections::BTreeMap::<u16, u64>::new();
    while let Some(input) = f.next_input() {
        let hint = f.replay_hint();
        let body = String::from_utf8_lossy(&input).into_owned();
        let route = routes[f.runs as usize % routes.len()];
        let (code, reply) = if f.runs.is_multiple_of(5) {
            // The query string of the long poll, mutated the same way.
            let q: String = body.chars().filter(|c| c.is_ascii_graphic() && *c != '#').take(200).collect();
            http("GET", &addr, &format!("/api/next?labeller=tab-a&wait_ms=0&holding={q}"), &auth, None)
        } else {
            http("POST", &addr, route, &auth, Some(&body))
        };
        assert!(code < 500, "{hint}: {route} answered {code} {reply}");
        *codes.entry(code).or_default() += 1;
    }
    eprintln!("page JSON: {} requests, replies by status {codes:?}", f.runs);
    assert!(t.running());
}
