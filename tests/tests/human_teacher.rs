//! The human teacher with a real browser: headless Chromium opens the labelling page with
//! its token, both canvases draw, the keys label pairs, and the learner receives exactly
//! those labels; an undo and a page reload lose nothing. Without the token every request is
//! refused. A second test shares one round between a browser and two more labellers, kills
//! the teacher mid-round and shows that its restart keeps every given label.
//!
//! Set `REED_SCREENSHOTS=docs` to write the page's screenshots into `docs/`.

use reed_net::session::Zenoh as _;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use reed_common::{Label, keys::RunKeys, transport::TransportConfig};
use reed_net::wire::{self, QuerySegment, TeacherAnswer, TeacherQuery};
use reed_tests::browser::{Browser, http, keys};
use reed_tests::{Cluster, Proc, bin, free_port, put_until, root, wait_until};
use serde_json::{Value, json};
use zenoh::Wait;

const LIMIT: Duration = Duration::from_secs(240);

fn human_teacher(c: &Cluster, name: &str, port: u16, extra: &[&str]) -> Proc {
    let mut args = c.human_teacher_args(port);
    args.extend(["--undo-grace-s", "1"].iter().chain(extra).map(|s| s.to_string()));
    Proc::spawn(name, &bin("reed-teacher"), &args, &c.dir)
}

/// The URL the teacher printed.
fn page_url(t: &Proc) -> String {
    let mut url = String::new();
    wait_until("the teacher to print its URL", Duration::from_secs(30), || {
        url = t.stdout_text().lines().find_map(|l| l.strip_prefix("label at ")).unwrap_or("").to_string();
        !url.is_empty()
    });
    url
}

fn token_of(url: &str) -> String {
    url.split("token=").nth(1).unwrap().to_string()
}

fn screenshot(b: &Browser, name: &str, scratch: &Path) -> PathBuf {
    let dir = std::env::var("REED_SCREENSHOTS").map_or(scratch.to_path_buf(), |d| root().join(d));
    let path = dir.join(name);
    let png = b.screenshot_png();
    assert_eq!(&png[1..4], b"PNG");
    std::fs::write(&path, png).unwrap();
    path
}

/// The pair the page shows now ("query:pair"), once it shows one.
fn shown(b: &Browser) -> String {
    let mut pair = String::new();
    wait_until("the page to show a pair", LIMIT, || {
        pair = b
            .eval("return document.body.dataset.state === 'showing' ? document.body.dataset.pair : '';", json!([]))
            .as_str()
            .unwrap_or("")
            .to_string();
        !pair.is_empty()
    });
    pair
}

/// Both canvases have drawn frames, and each holds a picture (many colours), not a blank.
fn assert_both_canvases_draw(b: &Browser) {
    wait_until("both canvases to draw", Duration::from_secs(20), || {
        let v = b.eval("return window.reed.framesDrawn;", json!([]));
        v[0].as_u64() > Some(5) && v[1].as_u64() > Some(5)
    });
    let colours = b.eval(
        "return [0, 1].map(i => { const c = document.getElementById('c' + i); \
         const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data; \
         const seen = new Set(); for (let k = 0; k < d.length; k += 4 * 7) seen.add(d[k] << 16 | d[k + 1] << 8 | d[k + 2]); \
         return seen.size; });",
        json!([]),
    );
    for i in 0..2 {
        assert!(colours[i].as_u64().unwrap() > 50, "canvas {i} holds {} colours: {colours}", colours[i]);
    }
}

/// Presses `key` on the pair shown and waits for the page to take the label; the pair.
fn label_with(b: &Browser, key: &str) -> String {
    let pair = shown(b);
    let sent = b.eval("return window.reed.labelsSent;", json!([])).as_u64().unwrap();
    b.press(key);
    wait_until("the page to send the label", Duration::from_secs(20), || {
        b.eval("return window.reed.labelsSent;", json!([])).as_u64() == Some(sent + 1)
    });
    pair
}

fn label_name(key: &str) -> &'static str {
    match key {
        keys::LEFT => "PreferFirst",
        keys::RIGHT => "PreferSecond",
        keys::UP => "Equal",
        keys::DOWN => "Skip",
        _ => unreachable!(),
    }
}

#[test]
fn a_browser_labels_with_the_keys_and_the_learner_gets_exactly_those_labels() {
    let c = Cluster::new("human_page");
    let port = free_port();
    let mut learner = c.learner("tiny/walker-walk/pebble/50/oracle", &[]);
    let teacher = human_teacher(&c, "teacher", port, &[]);
    let _a0 = c.actor_of("walker-walk", "a0", 100, "a0");
    let url = page_url(&teacher);
    let addr = format!("127.0.0.1:{port}");

    // Without the token (or with a wrong one) nothing is served.
    let token = token_of(&url);
    for (path, headers) in [
        ("/", vec![]),
        ("/api/status", vec![]),
        ("/api/next?labeller=x", vec![("X-Reed-Token", "0123456789abcdef0123456789abcdef")]),
    ] {
        assert_eq!(http("GET", &addr, path, &headers, None).0, 401, "{path} without the token");
    }
    let (status, body) =
        http("POST", &addr, "/api/label", &[], Some(r#"{"labeller":"x","query":0,"pair":0,"label":"left"}"#));
    assert_eq!(status, 401, "{body}");
    assert_eq!(http("GET", &addr, "/api/status", &[("X-Reed-Token", &token)], None).0, 200);

    let browser = Browser::start(&c.dir);
    browser.goto(&url);
    let t_query = Instant::now();
    let first = shown(&browser);
    eprintln!("first pair {first} shown {:.1} s after the page opened", t_query.elapsed().as_secs_f64());
    assert_both_canvases_draw(&browser);
    // What to prefer, above the pair: the task's instruction.
    let said = browser.eval("return document.getElementById('instruction').textContent;", json!([]));
    assert_eq!(said.as_str(), reed_envs::TaskName::WalkerWalk.instruction(), "the page says what to prefer");
    let shot = screenshot(&browser, "labelling-walker-walk.png", &c.dir);
    eprintln!("screenshot: {}", shot.display());

    // Round 0 (10 pairs): the four keys, an undo, a reload halfway.
    let mut want: std::collections::BTreeMap<String, &str> = Default::default();
    for key in [keys::LEFT, keys::RIGHT, keys::UP, keys::DOWN, keys::LEFT] {
        want.insert(label_with(&browser, key), label_name(key));
    }
    // Undo takes back the fifth label; the same pair comes back and gets →.
    let before = shown(&browser);
    browser.press(keys::BACKSPACE);
    wait_until("the undone pair to come back", Duration::from_secs(20), || shown(&browser) != before);
    let again = label_with(&browser, keys::RIGHT);
    assert_eq!(want.get(&again), Some(&"PreferFirst"), "the undone pair is the one labelled last");
    want.insert(again, "PreferSecond");
    browser.refresh();
    let t0 = Instant::now();
    for key in [keys::LEFT, keys::LEFT, keys::RIGHT, keys::RIGHT, keys::UP] {
        let pair = label_with(&browser, key);
        assert!(!want.contains_key(&pair), "pair {pair} shown again after it was labelled");
        want.insert(pair, label_name(key));
    }
    let keyed = t0.elapsed();
    assert_eq!(want.len(), 10);
    assert!(want.keys().all(|k| k.starts_with("0:")), "round 0's pairs: {want:?}");

    // The learner's label log holds exactly these, and the teacher's own log agrees.
    wait_until("the learner to log round 0", LIMIT, || c.labels().iter().filter(|l| l["query"] == 0).count() == 10);
    for l in c.labels().iter().filter(|l| l["query"] == 0) {
        let k = format!("0:{}", l["pair"]);
        assert_eq!(l["label"].as_str(), want.get(&k).copied(), "pair {k}");
        // Provenance: a person (the page's labeller id), not the preset's oracle.
        assert!(l["teacher"].as_str().is_some_and(|t| t.starts_with("human:tab-")), "{l}");
    }
    let rounds = || -> Vec<Value> { c.metrics().into_iter().filter(|m| m["kind"] == "feedback_round").collect() };
    wait_until("round 0's metrics", LIMIT, || !rounds().is_empty());
    let rounds = rounds();
    assert!(rounds[0]["teacher"].as_str().is_some_and(|t| t.starts_with("human:")), "{}", rounds[0]);
    let (_, status) = http("GET", &addr, "/api/status", &[("X-Reed-Token", &token)], None);
    let status: Value = serde_json::from_str(&status).unwrap();
    let lines = std::fs::read_to_string(c.dir.join("human/labels.jsonl")).unwrap();
    let undos = lines.lines().filter(|l| l.contains("\"undo\":true")).count();
    assert_eq!((lines.lines().count(), undos), (12, 1), "11 labels given and 1 undone, on disk: {lines}");
    eprintln!(
        "latency query → first pair shown: {} ms; 5 keyed labels in {:.2} s ({:.0} labels/min); teacher status {status}",
        status["show_latency_ms"],
        keyed.as_secs_f64(),
        5.0 * 60.0 / keyed.as_secs_f64()
    );
    learner.kill9();
}

fn quadruped_query(id: u64, pairs: usize) -> TeacherQuery {
    let mut env = reed_envs::make(reed_envs::TaskName::QuadrupedWalk, 5).unwrap();
    let mut segment = |seed: u32| {
        env.reset(Some(seed)).unwrap();
        let (mut rewards, mut qpos) = (vec![], vec![]);
        for t in 0..50 {
            let a: Vec<f64> = (0..12).map(|i| (0.2 * t as f64 + i as f64 + seed as f64).sin()).collect();
            rewards.push(env.step(&a).unwrap().reward as f32);
            qpos.extend(env.physics_state().qpos.iter().map(|&q| q as f32));
        }
        QuerySegment { rewards, qpos }
    };
    TeacherQuery {
        id,
        task: "quadruped-walk".into(),
        round: id as u32,
        margin: 1.0,
        qpos_dim: 23,
        asked_before: 0,
        budget: pairs as u32,
        pairs: (0..pairs as u32).map(|i| (segment(2 * i), segment(2 * i + 1))).collect(),
    }
}

#[test]
fn tabs_share_a_round_and_a_restarted_teacher_keeps_every_label() {
    let c = Cluster::new("human_tabs");
    let port = free_port();
    let addr = format!("127.0.0.1:{port}");
    // The test plays the learner: it listens, sends the query and takes the answer.
    let session = TransportConfig { listen: vec![c.endpoint.clone()], ..Default::default() }.open().unwrap();
    let keys_ = RunKeys::new(&c.run).unwrap();
    let answers = session.declare_subscriber(keys_.teacher_labels()).wait().unwrap();
    let q = quadruped_query(0, 4);
    let send = |q: &TeacherQuery| session.put(keys_.teacher_query(), wire::encode(q)).wait().unwrap();

    let mut teacher = human_teacher(&c, "teacher", port, &[]);
    let url = page_url(&teacher);
    let token = token_of(&url);
    put_until(
        "the teacher to take the query",
        LIMIT,
        Duration::from_secs(1),
        || send(&q),
        || teacher.log_text().contains("query received"),
    );
    let browser = Browser::start(&c.dir);
    browser.goto(&url);
    let page_pair = shown(&browser);
    assert_both_canvases_draw(&browser);
    screenshot(&browser, "labelling-quadruped-walk.png", &c.dir);

    // Two more labellers over the API: none is handed a pair another holds.
    wait_until("the page to prefetch a second pair", Duration::from_secs(20), || {
        browser.eval("return window.reed.queue.length;", json!([])).as_u64() == Some(2)
    });
    let auth = [("X-Reed-Token", token.as_str())];
    let next = |who: &str| -> Value {
        let (s, b) = http("GET", &addr, &format!("/api/next?labeller={who}&wait_ms=0"), &auth, None);
        assert_eq!(s, 200, "{b}");
        serde_json::from_str(&b).unwrap()
    };
    let label = |who: &str, pair: &Value, l: &str| -> u16 {
        let body = json!({
            "labeller": who, "query": pair["query"], "fingerprint": pair["fingerprint"], "pair": pair["pair"], "label": l,
        });
        http("POST", &addr, "/api/label", &auth, Some(&body.to_string())).0
    };
    let (x, y) = (next("tab-x")["pair"].clone(), next("tab-y")["pair"].clone());
    let held: std::collections::BTreeSet<String> =
        [page_pair.clone(), format!("{}:{}", x["query"], x["pair"]), format!("{}:{}", y["query"], y["pair"])]
            .into_iter()
            .collect();
    let ids: std::collections::BTreeSet<u64> = [
        page_pair.split(':').nth(1).unwrap().parse().unwrap(),
        x["pair"].as_u64().unwrap(),
        y["pair"].as_u64().unwrap(),
    ]
    .into();
    assert_eq!(ids.len(), 3, "three labellers hold three different pairs: {held:?}");
    // The page's prefetched pair is the fourth: nothing is left for a fourth labeller.
    assert!(next("tab-z")["idle"].as_bool().unwrap_or(false), "the page prefetched the last pair");
    let mut stale = x.clone();
    stale["fingerprint"] = json!("0000000000000000");
    assert_eq!(label("tab-x", &stale, "left"), 409, "a pair of other pairs under the same query id");
    let big = format!("{{\"labeller\":\"{}\"}}", "x".repeat(20_000));
    assert_eq!(http("POST", &addr, "/api/hold", &auth, Some(&big)).0, 413);
    assert_eq!(http("POST", &addr, "/api/hold", &auth, Some(r#"{"labeller":"tab-x"}"#)).0, 200);
    assert_eq!(label("tab-y", &x, "left"), 409, "tab-x's pair, while its lease runs");
    assert_eq!(label("tab-x", &x, "left"), 200);
    assert_eq!(label("tab-y", &x, "right"), 409, "a labelled pair cannot be labelled again");
    assert_eq!(label("tab-y", &y, "equal"), 200);
    let page_first = label_with(&browser, keys::DOWN);
    assert_eq!(page_first, page_pair);

    // The teacher dies with one pair unlabelled; a new one (same state) recovers the rest.
    teacher.kill9();
    let teacher2 = human_teacher(&c, "teacher2", port, &[]);
    assert_eq!(page_url(&teacher2), url, "the restarted teacher keeps its URL and token");
    // The learner resends its open query every 30 s and when a teacher appears; so does this.
    put_until(
        "the new teacher to take the query",
        Duration::from_secs(30),
        Duration::from_secs(1),
        || send(&q),
        || teacher2.log_text().contains("labels recovered from the log"),
    );
    let last = label_with(&browser, keys::RIGHT);
    let mut want = vec![None; 4];
    let idx = |s: &str| s.split(':').nth(1).unwrap().parse::<usize>().unwrap();
    want[x["pair"].as_u64().unwrap() as usize] = Some(Label::PreferFirst);
    want[y["pair"].as_u64().unwrap() as usize] = Some(Label::Equal);
    want[idx(&page_first)] = Some(Label::Skip);
    want[idx(&last)] = Some(Label::PreferSecond);
    let want: Vec<Label> = want.into_iter().map(|l| l.expect("every pair labelled once")).collect();
    let end = Instant::now() + Duration::from_secs(30);
    let answer: TeacherAnswer = loop {
        let s = answers.recv_timeout(end - Instant::now()).unwrap().expect("an answer within 30 s");
        let a: TeacherAnswer = wire::decode(&s.payload().to_bytes()).unwrap();
        if a.id == 0 {
            break a;
        }
    };
    assert_eq!(answer.labels, want);
}
