//! Actors on other hosts, with hosts as network namespaces (`deploy/multihost/sim.sh`): a
//! router host, a learner host, a teacher host and actor hosts, each with its own address on
//! one switch, running a tiny run as deploy/multihost/ documents it (a `reed-router`
//! with TLS and user/password, every role logged in as itself), under the faults a real
//! network has. Each run must end complete, with the exact label budget spent and no (query,
//! pair) labelled twice; each fault's stall (the longest time the learner's step stood still
//! in it) is printed as a table.
//!
//! The namespaces are made and removed by the test; nothing listens outside them. Where `ip
//! netns` is not permitted (it needs root or CAP_SYS_ADMIN) the test says so and passes
//! without running.

use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use reed_tests::{Proc, assert_labels_exact, bin, make_certs, rewrite, root, scratch, wait_until};

const PRESET: &str = "tiny/cheetah-run/reed-contrastive/50/oracle";
const RUN: &str = "netns";
const RUN_LIMIT: Duration = Duration::from_secs(420);
const ROUTER_PORT: u16 = 7447;

fn sim_sh() -> PathBuf {
    root().join("deploy/multihost/sim.sh")
}

/// A network of namespace hosts, removed (every process in it killed) when dropped.
struct Net {
    name: String,
}

impl Net {
    /// None where namespaces cannot be made here, after saying why.
    fn up(test: &str, hosts: &[&str]) -> Option<Net> {
        let name = format!("{test}{}", std::process::id() % 100_000);
        let probe = std::process::Command::new("ip").args(["netns", "add", &format!("{name}-probe")]).output();
        match probe {
            Ok(o) if o.status.success() => {
                let _ = std::process::Command::new("ip").args(["netns", "del", &format!("{name}-probe")]).status();
            }
            Ok(o) => {
                eprintln!(
                    "SKIPPED {test}: `ip netns add` is not permitted here ({}); run as root to test the multi-host path",
                    String::from_utf8_lossy(&o.stderr).trim()
                );
                return None;
            }
            Err(e) => {
                eprintln!("SKIPPED {test}: iproute2's `ip` is not available ({e})");
                return None;
            }
        }
        let net = Net { name };
        let mut args = vec!["up"];
        args.extend(hosts);
        net.sim(&args);
        Some(net)
    }

    fn sim(&self, args: &[&str]) -> String {
        let mut full = vec![args[0], self.name.as_str()];
        full.extend(&args[1..]);
        let out = std::process::Command::new(sim_sh()).args(&full).output().unwrap();
        assert!(out.status.success(), "sim.sh {}: {}", full.join(" "), String::from_utf8_lossy(&out.stderr));
        String::from_utf8_lossy(&out.stdout).into_owned()
    }

    fn addr(&self, host: &str) -> String {
        self.sim(&["addr", host]).trim().to_string()
    }

    /// `program args` on `host`; its log is `<dir>/<name>.log`.
    fn spawn(&self, host: &str, name: &str, program: &Path, args: &[String], dir: &Path) -> Proc {
        let mut full: Vec<String> = ["exec", &self.name, host].map(String::from).to_vec();
        full.push(program.display().to_string());
        full.extend(args.iter().cloned());
        Proc::spawn(name, &sim_sh(), &full, dir)
    }
}

impl Drop for Net {
    fn drop(&mut self) {
        let _ = std::process::Command::new(sim_sh()).args(["down", &self.name]).status();
    }
}

/// deploy/multihost/ set up for a router at `router_ip`, as its README tells it:
/// make_certs.sh's certificates, credentials and role configs, the router's config.
struct Deployment {
    dir: PathBuf,
    certs: PathBuf,
    router_cfg: PathBuf,
    connect: String,
}

impl Deployment {
    /// Clients connect over `link`: `tls` (TLS over TCP) or `quic`; the router listens on both.
    fn new(dir: &Path, router_ip: &str, link: &str) -> Deployment {
        let certs = dir.join("certs");
        // The hosts' actors, and x1: a host of the run turned intruder.
        make_certs(router_ip, &certs, "a1,a2,a3,x1");
        let router_cfg = rewrite(
            &certs.join("router.json5"),
            &dir.join("router.json5"),
            &[
                ("tls/0.0.0.0:7447", format!("tls/{router_ip}:{ROUTER_PORT}")),
                ("quic/0.0.0.0:7447", format!("quic/{router_ip}:{ROUTER_PORT}")),
            ],
        );
        Deployment { dir: dir.to_path_buf(), certs, router_cfg, connect: format!("{link}/{router_ip}:{ROUTER_PORT}") }
    }

    /// `--zenoh-config <name>.json5 --connect LINK/ROUTER:7447` (name: learner, teacher or
    /// actor-ID)
    fn client(&self, role: &str) -> Vec<String> {
        vec![
            "--zenoh-config".into(),
            self.certs.join(format!("{role}.json5")).display().to_string(),
            "--connect".into(),
            self.connect.clone(),
        ]
    }

    fn router(&self, net: &Net, name: &str) -> Proc {
        let args = vec!["--zenoh-config".to_string(), self.router_cfg.display().to_string()];
        let p = net.spawn("router", name, &bin("reed-router"), &args, &self.dir);
        wait_until("the router to listen", Duration::from_secs(20), || p.log_text().contains(" up;"));
        p
    }

    /// The learner of a tiny run of `steps` steps (its rounds and budget stay the preset's),
    /// logging to `<name>.log`, with `extra` arguments.
    fn learner(&self, net: &Net, name: &str, steps: u64, extra: &[&str]) -> Proc {
        let mut args: Vec<String> =
            ["serve", "--preset", PRESET, "--name", RUN, "--progress-every-s", "0.5"].map(String::from).to_vec();
        args.extend(["--set".into(), format!("num_train_steps={steps}")]);
        args.extend(["--runs-dir".into(), self.dir.display().to_string(), "--query-timeout-s".into(), "15".into()]);
        args.extend(self.client("learner"));
        args.extend(extra.iter().map(|a| a.to_string()));
        net.spawn("learner", name, &bin("reed-learner"), &args, &self.dir)
    }

    fn teacher(&self, net: &Net) -> Proc {
        let mut args: Vec<String> =
            ["serve", "--run", RUN, "--kind", "oracle", "--id", "t0"].map(String::from).to_vec();
        args.extend(self.client("teacher"));
        net.spawn("teacher", "teacher", &bin("reed-teacher"), &args, &self.dir)
    }

    fn actor(&self, net: &Net, host: &str, seed: u32) -> Proc {
        let mut args: Vec<String> =
            ["run", "--run", RUN, "--task", "cheetah-run", "--id", host, "--seed"].map(String::from).to_vec();
        args.push(seed.to_string());
        args.extend(self.client(&format!("actor-{host}")));
        net.spawn(host, host, &bin("reed-actor"), &args, &self.dir)
    }

    /// The run's processes as deploy/multihost/README.md §3 starts them: the router, the
    /// learner (its step watched), the teacher, and actors a1 and a2.
    fn start(&self, net: &Net, steps: u64) -> Run {
        let router = self.router(net, "router");
        let learner = self.learner(net, "learner", steps, &[]);
        let clock = StepClock::watch(learner.log.clone());
        let others = vec![self.teacher(net), self.actor(net, "a1", 100), self.actor(net, "a2", 200)];
        Run { router, learner, clock, _others: others }
    }

    fn run_dir(&self) -> PathBuf {
        self.dir.join(RUN)
    }

    fn labels(&self) -> Vec<serde_json::Value> {
        let text = std::fs::read_to_string(self.run_dir().join("labels.log")).unwrap_or_default();
        text.lines().map(|l| serde_json::from_str(l).unwrap()).collect()
    }

    fn summary(&self) -> serde_json::Value {
        let text = std::fs::read_to_string(self.run_dir().join("metrics.jsonl")).unwrap();
        text.lines()
            .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
            .find(|v| v["kind"] == "summary")
            .expect("a summary line")
    }
}

struct Run {
    router: Proc,
    learner: Proc,
    clock: StepClock,
    _others: Vec<Proc>,
}

/// The learner's step over time, read off its progress lines (`step N/M`, every 0.5 s).
#[derive(Clone)]
struct StepClock {
    samples: Arc<Mutex<Vec<(Instant, u64)>>>,
}

impl StepClock {
    fn watch(log: PathBuf) -> StepClock {
        let clock = StepClock { samples: Default::default() };
        let samples = clock.samples.clone();
        std::thread::spawn(move || {
            loop {
                let text = std::fs::read_to_string(&log).unwrap_or_default();
                let step = text
                    .lines()
                    .rev()
                    .find_map(|l| l.split("] step ").nth(1).and_then(|r| r.split('/').next()?.parse::<u64>().ok()));
                samples.lock().unwrap().push((Instant::now(), step.unwrap_or(0)));
                if Arc::strong_count(&samples) == 1 {
                    return;
                }
                std::thread::sleep(Duration::from_millis(100));
            }
        });
        clock
    }

    fn step(&self) -> u64 {
        self.samples.lock().unwrap().last().map_or(0, |s| s.1)
    }

    fn wait_step(&self, step: u64) {
        wait_until(&format!("the learner at step {step}"), RUN_LIMIT, || self.step() >= step);
    }

    /// The longest time the step stood still between `from` and `to`, and the steps taken.
    fn stall(&self, from: Instant, to: Instant) -> (f64, u64) {
        let s = self.samples.lock().unwrap();
        let window: Vec<&(Instant, u64)> = s.iter().filter(|(t, _)| *t >= from && *t <= to).collect();
        let (mut longest, mut since) = (0.0f64, from);
        for w in window.windows(2) {
            if w[1].1 > w[0].1 {
                longest = longest.max(w[1].0.duration_since(since).as_secs_f64());
                since = w[1].0;
            }
        }
        longest = longest.max(to.duration_since(since).as_secs_f64());
        let steps = window.last().map_or(0, |l| l.1) - window.first().map_or(0, |f| f.1);
        (longest, steps)
    }
}

/// One fault's line in the table.
struct Fault {
    what: String,
    at_step: u64,
    stall_s: f64,
    steps_meanwhile: u64,
    note: String,
}

fn table(title: &str, faults: &[Fault], d: &Deployment) {
    let labels = d.labels();
    let pairs: std::collections::BTreeSet<(u64, u64)> =
        labels.iter().map(|l| (l["query"].as_u64().unwrap(), l["pair"].as_u64().unwrap())).collect();
    println!("\n{title}: labels {} of a budget of 50, duplicates {}", labels.len(), labels.len() - pairs.len());
    println!("| fault | at step | longest stall (s) | steps taken in the window | what happened |");
    println!("|---|---:|---:|---:|---|");
    for f in faults {
        println!("| {} | {} | {:.1} | {} | {} |", f.what, f.at_step, f.stall_s, f.steps_meanwhile, f.note);
    }
    println!("summary: {}", d.summary());
}

/// The run ended complete: every step, the exact label budget, each label once and from the
/// teacher; returns its summary line.
fn finish(d: &Deployment, learner: &mut Proc, steps: u64) -> serde_json::Value {
    let status = learner.wait_exit(RUN_LIMIT);
    assert!(status.success(), "{}", learner.log_text());
    assert_labels_exact(&d.labels(), 5, 10);
    assert!(d.labels().iter().all(|l| l["teacher"] == "oracle"), "every label from the teacher");
    let s = d.summary();
    assert_eq!((s["step"].as_u64(), s["labels"].as_u64()), (Some(steps), Some(50)), "{s}");
    s
}

/// Every batch of `actor` that the learner's log says is missing went with a break of a
/// session: an `actor left actor=ID` (its liveliness gone, its link's or the learner's)
/// since the batch before.
fn assert_losses_only_at_breaks(log: &str, actor: &str) {
    let (left, missing) = (format!("actor left actor={actor}"), format!("missing actor={actor}"));
    let mut broken = false;
    for line in log.lines() {
        if line.contains(&left) {
            broken = true;
        } else if line.contains(&missing) {
            assert!(broken, "{actor}'s batches went missing with its session up: {line}");
            broken = false;
        }
    }
}

/// A client logged in as an actor (its certificate, its password) on host `x1` that puts
/// `n` random payloads on every key of the run, its own and the learner's and teacher's; in
/// Python (`deploy/setup.sh --python-client`), another zenoh implementation than reed's.
const INTRUDER: &str = r#"
import os, random, sys, time, zenoh
cfg = zenoh.Config.from_file(sys.argv[1])
cfg.insert_json5("connect/endpoints", '["' + sys.argv[2] + '"]')
run, n = sys.argv[3], int(sys.argv[4])
rng = random.Random(7)
with zenoh.open(cfg) as s:
    keys = ["transitions/x1", "join/x1", "eval/result/x1", "transitions/a1", "teacher/labels", "policy", "pace/a1", "teacher/query"]
    for i in range(n):
        for k in keys:
            body = bytes(rng.getrandbits(8) for _ in range(rng.randrange(0, 600)))
            if i % 3 == 0:
                body = b"RD" + bytes([3, 0]) + body
            s.put(f"reed/{run}/{k}", body)
    time.sleep(1)
print("intruder: sent", n * len(keys))
"#;

#[test]
fn actor_hosts_cut_off_slowed_added_and_removed() {
    actor_hosts_faults("act", "tls");
}

/// The same faults with every client on the router's QUIC link: no TLS-over-TCP link to
/// break by itself (deploy/multihost/README.md §5), a cut host seen gone by zenoh's lease.
#[test]
fn actor_hosts_cut_off_slowed_added_and_removed_over_quic() {
    actor_hosts_faults("acq", "quic");
}

fn actor_hosts_faults(net_name: &str, link: &str) {
    let Some(net) = Net::up(net_name, &["router", "learner", "teacher", "a1", "a2"]) else { return };
    let dir = scratch(&format!("netns_actors_{link}"));
    let d = Deployment::new(&dir, &net.addr("router"), link);
    // a2's link is a 2 Mbit/s token bucket from the start, both ways.
    net.sim(&["shape", "a2", "2mbit"]);
    // Long enough to outlast the faults: 30 000 steps (the preset's 4000 pass in ~25 s here).
    let run_steps = 30_000;
    let Run { router: _router, mut learner, clock, _others } = d.start(&net, run_steps);
    let mut faults = Vec::new();

    // a1's cable out for 20 s, then back.
    clock.wait_step(1200);
    let (t0, at) = (Instant::now(), clock.step());
    let left = |p: &Proc| p.log_text().matches("actor left actor=a1").count();
    net.sim(&["link", "a1", "down"]);
    // (TCP gives up after ~13 s at tcp_retries2=5, then the router drops the token: 13.7 s
    // and 16.0 s measured on a loaded 2-core machine, over 20 s once with a build beside it.)
    wait_until("the learner to see a1 go", Duration::from_secs(40), || left(&learner) >= 1);
    let seen_gone = t0.elapsed().as_secs_f64();
    std::thread::sleep(Duration::from_secs(20).saturating_sub(t0.elapsed()));
    net.sim(&["link", "a1", "up"]);
    let t1 = Instant::now();
    let (stall, steps) = clock.stall(t0, t1);
    assert!(steps > 0, "the learner went on with a2's data while a1 was cut off");
    let joined = |p: &Proc| p.log_text().matches("actor joined actor=a1").count();
    wait_until("a1 to join again", Duration::from_secs(60), || joined(&learner) >= 2);
    faults.push(Fault {
        what: "a1's link down 20 s".into(),
        at_step: at,
        stall_s: stall,
        steps_meanwhile: steps,
        note: format!(
            "a2 (2 Mbit/s) kept the run going; a1 seen gone after {seen_gone:.1} s, back in a fresh session {:.1} s after its link",
            t1.elapsed().as_secs_f64()
        ),
    });

    // a3's host joins; then a1's host goes for good.
    clock.wait_step(12_000);
    let at = clock.step();
    net.sim(&["add", "a3"]);
    let _a3 = d.actor(&net, "a3", 300);
    wait_until("a3 to join", Duration::from_secs(60), || learner.log_text().contains("actor=a3"));
    // Gone as a host that loses power goes: its cable first (no FIN), then the rest.
    let t0 = Instant::now();
    net.sim(&["link", "a1", "down"]);
    net.sim(&["del", "a1"]);
    let before = left(&learner);
    wait_until("the learner to see a1 go for good", Duration::from_secs(60), || left(&learner) > before);
    let seen_gone = t0.elapsed().as_secs_f64();
    let after = clock.step();
    wait_until("steps after a1 is gone", Duration::from_secs(60), || clock.step() > after + 200);
    let (stall, steps) = clock.stall(t0, Instant::now());
    faults.push(Fault {
        what: "a3's host added, then a1's removed for good".into(),
        at_step: at,
        stall_s: stall,
        steps_meanwhile: steps,
        note: format!("a3 joined and acted; a1 seen gone after {seen_gone:.1} s, the run never waited for it"),
    });

    let s = finish(&d, &mut learner, run_steps);
    assert_eq!(s["dropped"], 0, "{s}");
    let tally = |id: &str| s["actors"][id].clone();
    // The slow link's batches arrive whole while its session lives, and it did its share.
    // (What was in flight when a session broke is lost and counted: zenoh-link-tls drops a
    // link now and then, deploy/multihost/README.md §5; the learner's link went so in CI.)
    assert_losses_only_at_breaks(&learner.log_text(), "a2");
    assert!(tally("a2")["steps"].as_u64().unwrap() > 500, "{s}");
    assert!(tally("a3")["steps"].as_u64().unwrap() > 0, "{s}");
    table(&format!("actor hosts ({link})"), &faults, &d);
}

#[test]
fn learner_host_cut_off_with_a_query_out_and_the_router_restarted() {
    let Some(net) = Net::up("lrn", &["router", "learner", "teacher", "a1", "a2"]) else { return };
    let dir = scratch("netns_learner");
    let d = Deployment::new(&dir, &net.addr("router"), "tls");
    let run_steps = 8000;
    let Run { mut router, mut learner, clock, _others } = d.start(&net, run_steps);
    let mut faults = Vec::new();

    // The learner's cable out for 10 s just after its first query went out.
    wait_until("the first query", RUN_LIMIT, || learner.log_text().contains("feedback round: query out"));
    let (t0, at) = (Instant::now(), clock.step());
    net.sim(&["link", "learner", "down"]);
    std::thread::sleep(Duration::from_secs(10));
    net.sim(&["link", "learner", "up"]);
    wait_until("the first answer", RUN_LIMIT, || !d.labels().is_empty());
    let (stall, steps) = clock.stall(t0, Instant::now());
    faults.push(Fault {
        what: "the learner's link down 10 s, a query out".into(),
        at_step: at,
        stall_s: stall,
        steps_meanwhile: steps,
        note: format!("first answer {:.1} s after the cut", t0.elapsed().as_secs_f64()),
    });

    // The router killed and started again.
    clock.wait_step(4500);
    let (t0, at) = (Instant::now(), clock.step());
    router.kill9();
    std::thread::sleep(Duration::from_secs(2));
    let _router2 = d.router(&net, "router-restarted");
    let after = clock.step();
    wait_until("steps after the router is back", Duration::from_secs(120), || clock.step() > after + 200);
    let (stall, steps) = clock.stall(t0, Instant::now());
    faults.push(Fault {
        what: "the router killed, restarted 2 s later".into(),
        at_step: at,
        stall_s: stall,
        steps_meanwhile: steps,
        note: format!("the run moved again {:.1} s after the kill", t0.elapsed().as_secs_f64()),
    });

    // A host that logs in as an actor and sends garbage on every key.
    let python = root().join("third_party/zenoh-venv/bin/python");
    let mut intruder_sent = false;
    if python.exists() {
        net.sim(&["add", "x1"]);
        let args: Vec<String> = vec![
            "-c".into(),
            INTRUDER.into(),
            d.certs.join("actor-x1.json5").display().to_string(),
            d.connect.clone(),
            RUN.into(),
            "1500".into(),
        ];
        let mut intruder = net.spawn("x1", "intruder", &python, &args, &d.dir);
        assert!(intruder.wait_exit(Duration::from_secs(120)).success(), "{}", intruder.log_text());
        intruder_sent = intruder.stdout_text().contains("intruder: sent");
    } else {
        eprintln!("no third_party/zenoh-venv (deploy/setup.sh --python-client): the garbage-sending host is left out");
    }

    let s = finish(&d, &mut learner, run_steps);
    if intruder_sent {
        // Its transitions, joins and evaluations reached the learner and were counted and
        // dropped; its labels, policies and paces were stopped by the router.
        assert!(s["dropped"].as_u64().unwrap() > 0, "{s}");
        assert!(s["actors"].get("x1").is_none(), "nothing of x1's entered the replay: {s}");
    }
    table("learner host and router", &faults, &d);
}

#[test]
fn the_learner_killed_and_resumed_later_gets_its_actors_back_in_fresh_sessions() {
    let Some(net) = Net::up("res", &["router", "learner", "teacher", "a1", "a2"]) else { return };
    let dir = scratch("netns_resume");
    let d = Deployment::new(&dir, &net.addr("router"), "tls");
    let run_steps = 6000;
    let Run { router: _router, mut learner, clock, _others: others } = d.start(&net, run_steps);
    let actor_log = |host: &str| others.iter().find(|p| p.name == host).expect("an actor of the run").log_text();

    // Killed after its labels and a checkpoint (one every 1000 steps, the preset's
    // evaluations); back after LEARNER_GONE_REOPEN (10 s), as a learner host that reboots.
    wait_until("every label", RUN_LIMIT, || d.labels().len() >= 50);
    clock.wait_step(4000);
    let (t0, at) = (Instant::now(), clock.step());
    learner.kill9();
    // Each actor sees the learner go and, the router still there, pauses; 10 s on, it
    // leaves that session for a fresh one (a session kept through a break at the router
    // may never reach the learner again, deploy/multihost/README.md §5).
    wait_until("both actors to take a fresh session", Duration::from_secs(40), || {
        ["a1", "a2"].iter().all(|h| actor_log(h).contains("no learner since it left"))
    });
    let reopened_s = t0.elapsed().as_secs_f64();
    let mut resumed = d.learner(&net, "learner-resumed", run_steps, &["--resume"]);
    let clock = StepClock::watch(resumed.log.clone());
    wait_until("the resumed learner past the kill's step", RUN_LIMIT, || clock.step() > at);
    let moving_s = t0.elapsed().as_secs_f64();
    let status = resumed.wait_exit(RUN_LIMIT);
    assert!(status.success(), "{}", resumed.log_text());
    for h in ["a1", "a2"] {
        let log = actor_log(h);
        assert!(log.contains("a fresh session to the router"), "{h}: {log}");
        assert!(log.contains("the learner finished the run"), "{h} was there at the end: {log}");
    }
    let log = resumed.log_text();
    assert!(log.contains("resumed from"), "{log}");
    assert!(log.contains("actor joined actor=a1") && log.contains("actor joined actor=a2"), "{log}");
    assert_labels_exact(&d.labels(), 5, 10);
    let s = d.summary();
    assert_eq!((s["step"].as_u64(), s["labels"].as_u64()), (Some(run_steps), Some(50)), "{s}");
    let fault = Fault {
        what: "the learner killed, started again with --resume once its actors had left for fresh sessions".into(),
        at_step: at,
        stall_s: moving_s,
        steps_meanwhile: 0,
        note: format!(
            "both actors in fresh sessions {reopened_s:.1} s after the kill; the resumed learner past step {at} {moving_s:.1} s after it"
        ),
    };
    table("learner resumed", &[fault], &d);
}
