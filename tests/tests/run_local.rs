//! `deploy/run_local.sh` itself, run as the README and docs/teachers.md show it, in each of
//! its teacher modes: the scripted teacher (the default), a person labelling through the
//! page (`--human`, labelled here through the page's HTTP API), and a teacher of your own
//! (`--teacher external`, `examples/python_teacher.py`); and a run whose teacher fails.
//! Each on the tiny preset, on the binaries the tests were built with (`REED_BIN`).

use std::path::Path;
use std::time::Duration;

use reed_tests::browser::http;
use reed_tests::{Cluster, Proc, assert_labels_exact, free_port, root, run_local, wait_until};
use serde_json::{Value, json};

/// As the README writes it: run_local.sh makes it tiny/cheetah-run/reed-contrastive/50/oracle.
const TINY: &str = "tiny";
const LIMIT: Duration = Duration::from_secs(600);

fn python() -> std::path::PathBuf {
    let p = root().join("third_party/zenoh-venv/bin/python");
    assert!(p.exists(), "{} is missing: run deploy/setup.sh --python-client (deploy/test.sh does)", p.display());
    p
}

/// run_local.sh's arguments for this cluster's run: its name, runs directory and port.
fn args<'a>(c: &'a Cluster, port: &'a str, extra: &[&'a str]) -> Vec<&'a str> {
    let mut a = vec!["--preset", TINY, "--name", &c.run, "--runs-dir", c.dir.to_str().unwrap(), "--port", port];
    a.extend_from_slice(extra);
    a
}

fn port_of(c: &Cluster) -> String {
    c.endpoint.rsplit(':').next().unwrap().to_string()
}

/// Every evaluation the run's config asks for is in its metrics, once each.
fn assert_every_eval(c: &Cluster) {
    let evals: Vec<u64> =
        c.metrics().iter().filter(|m| m["kind"] == "eval").map(|m| m["step"].as_u64().unwrap()).collect();
    assert_eq!(evals, vec![1000, 2000, 3000, 4000], "tiny evaluates every 1000 of its 4000 steps");
}

fn summary(c: &Cluster) -> Value {
    c.metrics().into_iter().rev().find(|m| m["kind"] == "summary").expect("a summary line")
}

/// `  KEY: VALUE` from run_local.sh's printout.
fn printed(out: &str, key: &str) -> String {
    let line = out.lines().find(|l| l.trim_start().starts_with(key)).unwrap_or_else(|| panic!("no `{key}` in:\n{out}"));
    line.trim_start()[key.len()..].split_whitespace().next().unwrap().to_string()
}

#[test]
fn the_default_mode_runs_a_scripted_teacher_and_keeps_every_evaluation() {
    let c = Cluster::new("run_local_default");
    let port = port_of(&c);
    let mut run = run_local("run_local", &args(&c, &port, &["--actors", "2"]), &c.dir);
    let status = run.wait_exit(LIMIT);
    let (out, err) = (run.stdout_text(), run.log_text());
    assert!(status.success(), "run_local.sh: {status}\n{out}\n{err}");
    assert!(out.contains("done; labels on disk: 50"), "{out}");
    assert_labels_exact(&c.labels(), 5, 10);
    assert!(c.labels().iter().all(|l| l["teacher"] == "oracle"), "the scripted oracle labelled");
    assert_every_eval(&c);
    assert_eq!(summary(&c)["preferences"], "complete");
    assert!(c.run_dir().join("curve.svg").exists(), "the plot");
}

#[test]
fn human_mode_serves_the_page_and_takes_a_persons_labels() {
    let c = Cluster::new("run_local_human");
    let port = port_of(&c);
    let page_port = free_port().to_string();
    let run = run_local("run_local", &args(&c, &port, &["--human", "--page-port", &page_port]), &c.dir);
    let mut url = String::new();
    wait_until("run_local.sh to print the page's URL", Duration::from_secs(120), || {
        url = run.stdout_text().lines().find(|l| l.contains("?token=")).unwrap_or_default().trim().to_string();
        !url.is_empty()
    });
    let token = url.split("token=").nth(1).unwrap().to_string();
    let addr = format!("127.0.0.1:{page_port}");
    let auth = [("X-Reed-Token", token.as_str())];
    // A person at the page: take each pair offered and prefer the left one, the whole budget.
    let mut run = run;
    let mut labelled = 0;
    while labelled < 50 {
        assert!(run.running(), "the run ended after {labelled} labels:\n{}", run.log_text());
        let (s, b) = http("GET", &addr, "/api/next?labeller=person&wait_ms=1000", &auth, None);
        assert_eq!(s, 200, "{b}");
        let next: Value = serde_json::from_str(&b).unwrap();
        if next["idle"].as_bool().unwrap_or(false) || next["pair"].is_null() {
            continue;
        }
        let p = &next["pair"];
        let body = json!({"labeller": "person", "query": p["query"], "fingerprint": p["fingerprint"], "pair": p["pair"], "label": "left"});
        let (s, b) = http("POST", &addr, "/api/label", &auth, Some(&body.to_string()));
        assert_eq!(s, 200, "{b}");
        labelled += 1;
    }
    let status = run.wait_exit(LIMIT);
    assert!(status.success(), "run_local.sh: {status}\n{}\n{}", run.stdout_text(), run.log_text());
    assert_eq!(labelled, 50);
    assert_labels_exact(&c.labels(), 5, 10);
    assert!(c.labels().iter().all(|l| l["teacher"] == "human:person"), "every label the person's");
    assert!(c.labels().iter().all(|l| l["label"] == "PreferFirst"), "left is the first segment: {:?}", c.labels()[0]);
    assert_every_eval(&c);
    assert_eq!(summary(&c)["preferences"], "complete");
}

/// run_local.sh --teacher external, and the teacher it tells you to start.
fn external(c: &Cluster, extra: &[&str]) -> (Proc, String, String) {
    let port = port_of(c);
    let mut a = vec!["--teacher", "external"];
    a.extend_from_slice(extra);
    let run = run_local("run_local", &args(c, &port, &a), &c.dir);
    wait_until("run_local.sh to print the teacher's connect line", Duration::from_secs(120), || {
        run.stdout_text().contains("credentials:")
    });
    let out = run.stdout_text();
    (run, printed(&out, "connect:"), printed(&out, "credentials:"))
}

#[test]
fn external_mode_starts_no_teacher_and_the_python_example_is_the_runs_only_teacher() {
    let c = Cluster::new("run_local_external");
    let (mut run, connect, credentials) = external(&c, &[]);
    assert_eq!(connect, c.endpoint);
    assert!(Path::new(&credentials).exists(), "{credentials}");
    // No teacher of run_local.sh's own: nothing answers until ours is there.
    std::thread::sleep(Duration::from_secs(3));
    assert!(!c.run_dir().join("logs/teacher.log").exists(), "run_local.sh started a teacher");
    let teacher_args: Vec<String> = [
        root().join("examples/python_teacher.py").display().to_string(),
        "--run".into(),
        c.run.clone(),
        "--connect".into(),
        connect,
        "--zenoh-config".into(),
        credentials,
    ]
    .to_vec();
    let teacher = Proc::spawn("python-teacher", &python(), &teacher_args, &c.dir);
    let status = run.wait_exit(LIMIT);
    assert!(
        status.success(),
        "run_local.sh: {status}\n{}\n{}\n{}",
        run.stdout_text(),
        run.log_text(),
        teacher.log_text()
    );
    assert_labels_exact(&c.labels(), 5, 10);
    assert!(c.labels().iter().all(|l| l["teacher"] == "python:py"), "every label from the Python teacher");
    assert_eq!(summary(&c)["answers_ignored"], 0, "no other teacher raced it");
    assert_every_eval(&c);
}

/// A teacher whose every answer is refused (one label short), beside one that has no
/// credentials at all: the run must not end looking like success, the learner says why, and
/// the credential-less teacher is told it reaches no learner.
#[test]
fn a_run_whose_teacher_fails_exits_3_and_says_so() {
    let c = Cluster::new("run_local_failing");
    let (mut run, connect, credentials) = external(&c, &["--no-wait"]);
    let short = format!(
        "import sys; sys.path.insert(0, {examples:?}); import python_teacher as t\n\
         orig = t.encode_answer\n\
         t.encode_answer = lambda qid, who, labels: orig(qid, who, labels[:-1])\n\
         sys.argv = ['python_teacher.py', '--run', {run:?}, '--connect', {connect:?}, '--zenoh-config', {credentials:?}, '--id', 'short']\n\
         t.main()\n",
        examples = root().join("examples").display().to_string(),
        run = c.run,
    );
    let bad = Proc::spawn("short-teacher", &python(), &["-c".to_string(), short], &c.dir);
    let lost_args: Vec<String> = [
        root().join("examples/python_teacher.py").display().to_string(),
        "--run".into(),
        c.run.clone(),
        "--connect".into(),
        connect,
        "--id".into(),
        "nologin".into(),
        "--learner-wait-s".into(),
        "2".into(),
    ]
    .to_vec();
    let lost = Proc::spawn("nologin-teacher", &python(), &lost_args, &c.dir);
    let status = run.wait_exit(LIMIT);
    let (out, err) = (run.stdout_text(), run.log_text());
    assert_eq!(status.code(), Some(3), "a preference run that used no label: {status}\n{out}\n{err}");
    assert!(err.contains("FAILED") && err.contains("no preferences"), "{err}");
    assert!(c.labels().is_empty());
    assert_eq!(summary(&c)["preferences"], "none");
    let learner_log = std::fs::read_to_string(c.run_dir().join("logs/learner.log")).unwrap();
    assert!(learner_log.contains("bad answer dropped"), "{learner_log}");
    assert!(learner_log.contains("a login was refused"), "the learner says a login was refused:\n{learner_log}");
    assert!(
        lost.log_text().contains("no learner reached"),
        "the teacher without credentials is told: {}",
        lost.log_text()
    );
    drop(bad);
}
