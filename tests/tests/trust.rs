//! The trust model (docs/trust.md) against real processes on loopback: with the run's own
//! credentials (`reed-learner credentials`, as `deploy/run_local.sh` makes them), a process
//! without them, or with a wrong password, reaches no one; one holding an actor's credentials
//! (a compromised actor host) cannot answer queries, evaluate, serve policies or evict a live
//! actor; the run finishes with its exact label budget from the real teacher.

use reed_net::session::Zenoh as _;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use reed_common::Label;
use reed_common::keys::RunKeys;
use reed_common::transport::TransportConfig;
use reed_net::trust;
use reed_net::wire::{self, EvalResult, Join, Pace, PolicyUpdate, TeacherAnswer, TransitionBatch};
use reed_tests::{Cluster, assert_labels_exact, bin, wait_until};
use zenoh::Wait;

const PRESET: &str = "tiny/cheetah-run/reed-contrastive/50/oracle";
const RUN_LIMIT: Duration = Duration::from_secs(300);

/// `reed-learner credentials` for actors `actors` (comma-separated): the learner's config,
/// the teacher's, then each actor's.
fn credentials(c: &Cluster, actors: &str) -> Vec<PathBuf> {
    let out = std::process::Command::new(bin("reed-learner"))
        .args(["credentials", "--run", &c.run, "--actors", actors, "--dir"])
        .arg(c.dir.join("zenoh"))
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8(out.stdout).unwrap().lines().map(PathBuf::from).collect()
}

/// How long a refused session is watched for a link.
const REFUSAL_WAIT: Duration = Duration::from_secs(2);

/// A session with `config` (or none) connected to the learner; whether it got a link within
/// `wait` (polled, so a link that comes and goes is still seen; a refusal is waited out 2 s,
/// as long as the run allows, and a welcome up to 20 s, so a loaded machine's slow handshake
/// is not read as a refusal).
fn intruder(c: &Cluster, config: Option<&PathBuf>, wait: Duration) -> (Option<zenoh::Session>, bool) {
    let t = TransportConfig {
        connect: vec![c.endpoint.clone()],
        zenoh_config: config.map(|p| p.display().to_string()),
        ..Default::default()
    };
    let Ok(session) = t.open() else { return (None, false) };
    let end = Instant::now() + wait;
    let linked = loop {
        if session.info().peers_zid().wait().next().is_some() {
            break true;
        }
        if Instant::now() >= end {
            break false;
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    (Some(session), linked)
}

#[test]
fn only_the_runs_roles_get_in_and_each_publishes_only_its_own_keys() {
    let c = Cluster::new("trust");
    let cfg = credentials(&c, "a0,a1");
    let [learner_cfg, teacher_cfg, actor_cfg, other_actor_cfg] = [&cfg[0], &cfg[1], &cfg[2], &cfg[3]];
    let zc = |p: &PathBuf| format!("--zenoh-config={}", p.display());
    let mut learner = c.learner(PRESET, &[&zc(learner_cfg)]);
    let teacher = c.teacher("teacher", &[&zc(teacher_cfg)]);
    let mut a0 = c.actor_with("cheetah-run", "a0", 100, "a0", &[&zc(actor_cfg)]);
    wait_until("the run to start", Duration::from_secs(120), || c.step() >= 200);
    // T7: only the learner listens (zenoh's default would have the others on every interface).
    let port: u16 = c.endpoint.rsplit(':').next().unwrap().parse().unwrap();
    assert_eq!(reed_tests::listening_tcp_ports(learner.child.id()), [port]);
    assert_eq!(reed_tests::listening_tcp_ports(teacher.child.id()), [] as [u16; 0], "the teacher listens");
    assert_eq!(reed_tests::listening_tcp_ports(a0.child.id()), [] as [u16; 0], "the actor listens");

    // No credentials, and a wrong password: no link at all.
    let (_s, linked) = intruder(&c, None, REFUSAL_WAIT);
    assert!(!linked, "a process without the run's credentials got a link");
    let wrong = c.dir.join("wrong.json5");
    let text = std::fs::read_to_string(actor_cfg).unwrap();
    let pw = text.split("\"password\": \"").nth(1).unwrap().split('"').next().unwrap().to_string();
    std::fs::write(&wrong, text.replace(&pw, "0123456789abcdef0123456789abcdef")).unwrap();
    let (_s, linked) = intruder(&c, Some(&wrong), REFUSAL_WAIT);
    assert!(!linked, "a wrong password got a link");
    // The example's password is refused before anything is sent.
    let example = c.dir.join("example.json5");
    std::fs::write(&example, text.replace(&pw, trust::EXAMPLE_PASSWORD)).unwrap();
    let err = TransportConfig { zenoh_config: Some(example.display().to_string()), ..Default::default() }
        .open()
        .map(|_| ())
        .expect_err("refused");
    assert!(err.to_string().contains("example"), "{err}");

    // A compromised host of another actor of the run (a1): it gets in, and tries everything
    // an actor may not do — a0's evaluations above all, built the way a forger can: the step
    // is a multiple of the evaluation period, the id a small counter, the version the newest
    // policy's (which every actor reads). With one `actor` user for every actor (the turn-3
    // audit's T2) this forger wrote every evaluation of the run.
    let (session, linked) = intruder(&c, Some(other_actor_cfg), Duration::from_secs(20));
    let session = session.unwrap();
    assert!(linked, "the other actor's credentials are accepted");
    let keys = RunKeys::new(&c.run).unwrap();
    let forged_policy = PolicyUpdate { version: 1 << 40, step: 0, weights: vec![0; 64] };
    let policy_bytes = wire::encode(&forged_policy);
    let _queryable = session
        .declare_queryable(keys.policy())
        .callback(move |q| {
            let _ = q.reply(q.key_expr().clone(), policy_bytes.clone()).wait();
        })
        .wait()
        .unwrap();
    let policies = session.declare_subscriber(keys.policy()).wait().unwrap();
    // What is a0's alone: the attacker's subscriptions to it are refused, so nothing arrives.
    let a0_paces = session.declare_subscriber(keys.pace("a0").unwrap()).wait().unwrap();
    let a0_requests = session.declare_subscriber(keys.all_eval_requests()).wait().unwrap();
    let mut version = 0;
    let end = Instant::now() + Duration::from_secs(240);
    let mut forged = 0;
    while learner.running() && Instant::now() < end {
        while let Ok(Some(s)) = policies.try_recv() {
            if let Ok(p) = wire::decode::<PolicyUpdate>(&s.payload().to_bytes()) {
                version = version.max(p.version);
            }
        }
        for id in 0..6 {
            let answer = TeacherAnswer { id, teacher: "mallory".into(), labels: vec![Label::PreferFirst; 10] };
            session.put(keys.teacher_labels(), wire::encode(&answer)).wait().unwrap();
        }
        for id in 0..6 {
            for step in [1000, 2000, 3000, 4000] {
                for policy_version in [version, 0] {
                    let r = EvalResult {
                        id,
                        actor: "a0".into(),
                        step,
                        policy_version,
                        returns: vec![12345.0; 2],
                        successes: vec![],
                    };
                    for key in [keys.eval_result("a0").unwrap(), keys.eval_result("a1").unwrap()] {
                        session.put(key, wire::encode(&r)).wait().unwrap();
                    }
                }
            }
        }
        session.put(keys.policy(), wire::encode(&forged_policy)).wait().unwrap();
        let join = Join {
            actor: "a0".into(),
            incarnation: 42,
            task: "cheetah-run".into(),
            obs_dim: 17,
            act_dim: 6,
            qpos_dim: 9,
            envs: 1,
            window: 100,
            sent: 0,
            next_seq: 0,
        };
        for key in [keys.join("a0").unwrap(), keys.join("a1").unwrap()] {
            session.put(key, wire::encode(&join)).wait().unwrap();
        }
        // T4: a0's stream, impersonated (its incarnation guessed: it cannot be read).
        let batch = reed_tests::cheetah_batch("a0", 42, 1 << 20, 1);
        for key in [keys.transitions("a0").unwrap(), keys.transitions("a1").unwrap()] {
            session.put(key, wire::encode(&batch)).wait().unwrap();
        }
        forged += 1;
        std::thread::sleep(Duration::from_millis(200));
    }
    assert!(version > 0, "the attacker read the policy versions");
    assert!(a0_paces.try_recv().unwrap().is_none(), "another actor read a0's paces");
    assert!(a0_requests.try_recv().unwrap().is_none(), "another actor read a0's evaluation requests");
    eprintln!("{forged} rounds of forged answers, evaluations, policies, joins and batches");
    assert!(learner.wait_exit(Duration::from_secs(10)).success(), "{}", learner.log_text());
    assert_labels_exact(&c.labels(), 5, 10);
    let log = learner.log_text();
    assert!(!log.contains("teacher=mallory") && log.contains("teacher=oracle"), "labels only from the teacher");
    assert!(c.labels().iter().all(|l| l["teacher"] == "oracle"), "every label is the oracle teacher's");
    assert!(log.contains("a message naming another actor than its key"), "a0's name on a1's keys is refused: {log}");
    assert_eq!(log.matches("actor joined actor=a0").count(), 1, "a0 joined once, as itself: {log}");
    let m = c.metrics();
    let summary = m.iter().find(|v| v["kind"] == "summary").expect("a summary line");
    assert_eq!(summary["actors"]["a0"]["missing"], 0, "no forged batch entered a0's stream: {summary}");
    let evals: Vec<f64> =
        c.metrics().iter().filter(|v| v["kind"] == "eval").filter_map(|v| v["eval_return"].as_f64()).collect();
    assert!(!evals.is_empty() && evals.iter().all(|&r| r != 12345.0), "evaluations from a0 only: {evals:?}");
    assert!(a0.wait_exit(Duration::from_secs(20)).success(), "{}", a0.log_text());
    assert!(!a0.log_text().contains("1099511627776"), "the forged policy never reached the actor");
}

/// A compromised actor host (m0, an actor of the run) sends
/// finite values no physics makes: observations of 1e30, rewards of 3e38 (the reliability
/// audit's T3: they made the learner NaN, and the run still exited 0). The learner refuses the
/// batch, tells that actor why and forgets it; the run goes on with the real actor and ends
/// with its label budget, every evaluation, and a policy that acts.
#[test]
fn values_beyond_the_tasks_physics_are_refused_and_the_run_is_unharmed() {
    let c = Cluster::new("trust_bounds");
    let cfg = credentials(&c, "a0,m0");
    let [learner_cfg, teacher_cfg, actor_cfg, m0_cfg] = [&cfg[0], &cfg[1], &cfg[2], &cfg[3]];
    let zc = |p: &PathBuf| format!("--zenoh-config={}", p.display());
    let mut learner = c.learner(PRESET, &[&zc(learner_cfg)]);
    let _teacher = c.teacher("teacher", &[&zc(teacher_cfg)]);
    let mut a0 = c.actor_with("cheetah-run", "a0", 100, "a0", &[&zc(actor_cfg)]);
    wait_until("the run to start", Duration::from_secs(120), || c.step() >= 200);

    let (session, linked) = intruder(&c, Some(m0_cfg), Duration::from_secs(20));
    let session = session.unwrap();
    assert!(linked, "m0's credentials are accepted");
    let keys = RunKeys::new(&c.run).unwrap();
    let _alive = session.liveliness().declare_token(keys.alive("actor", "m0").unwrap()).wait().unwrap();
    let paces = session.declare_subscriber(keys.pace("m0").unwrap()).wait().unwrap();
    reed_tests::join_as_test_actor(&session, &keys, &learner, "m0");
    let transitions = keys.transitions("m0").unwrap();
    for seq in 0..40 {
        let b = TransitionBatch {
            obs: vec![1e30; 100 * 17],
            action: vec![0.5; 100 * 6],
            next_obs: vec![1e30; 100 * 17],
            reward: vec![3e38; 100],
            episode_end: (0..100).map(|i| i == 99).collect(),
            ..reed_tests::cheetah_batch("m0", 1, seq, 100)
        };
        session
            .put(&transitions, wire::encode(&b))
            .congestion_control(zenoh::qos::CongestionControl::Block)
            .wait()
            .unwrap();
    }
    let mut told = None;
    wait_until("m0 to be told", Duration::from_secs(60), || {
        while let Ok(Some(s)) = paces.try_recv() {
            let p: Pace = wire::decode(&s.payload().to_bytes()).unwrap();
            if p.actor == "m0" && p.refused.is_some() {
                told = p.refused;
            }
        }
        told.is_some()
    });
    let told = told.unwrap();
    assert!(told.contains("outside cheetah-run's bounds") && told.contains("obs[0] is 1e30"), "{told}");

    assert!(learner.wait_exit(RUN_LIMIT).success(), "{}", learner.log_text());
    assert_labels_exact(&c.labels(), 5, 10);
    let evals: Vec<(u64, f64)> = c
        .metrics()
        .iter()
        .filter(|v| v["kind"] == "eval")
        .map(|v| (v["step"].as_u64().unwrap(), v["eval_return"].as_f64().unwrap()))
        .collect();
    assert_eq!(evals.iter().map(|e| e.0).collect::<Vec<_>>(), [1000, 2000, 3000, 4000], "{evals:?}");
    assert!(evals.iter().all(|e| e.1.is_finite() && e.1 < 1000.0), "{evals:?}");
    let weights = std::fs::read(c.run_dir().join("actor.safetensors")).unwrap();
    let policy = reed_common::policy::Policy::from_safetensors(&weights).expect("the final policy loads: finite");
    let mut action = vec![0.0; 6];
    policy.act(&[0.1; 17], None, &mut action).unwrap();
    assert!(action.iter().all(|a| a.is_finite()));
    let m = c.metrics();
    let summary = m.iter().find(|v| v["kind"] == "summary").expect("a summary line");
    assert!(summary["dropped"].as_u64().unwrap() >= 1, "the refused batches are counted: {summary}");
    assert!(a0.wait_exit(Duration::from_secs(20)).success(), "{}", a0.log_text());
    assert!(!a0.log_text().contains("unreadable policy"), "{}", a0.log_text());
}

/// The honest mistake of T5 (turn-3 audit): a second `reed-actor --id a0` (with a0's own
/// credentials) started while the run stands still for labels — when no batch has come from
/// the first for a while. The second is refused and exits; the first goes on, and the run
/// ends with its label budget once a teacher answers.
#[test]
fn a_second_actor_with_a_live_actors_id_is_refused_even_while_the_run_waits_for_labels() {
    let c = Cluster::new("trust_same_id");
    let cfg = credentials(&c, "a0");
    let [learner_cfg, teacher_cfg, actor_cfg] = [&cfg[0], &cfg[1], &cfg[2]];
    let zc = |p: &PathBuf| format!("--zenoh-config={}", p.display());
    let mut learner = c.learner(PRESET, &[&zc(learner_cfg), "--wait-for-labels"]);
    let mut a0 = c.actor_with("cheetah-run", "a0", 100, "a0", &[&zc(actor_cfg)]);
    wait_until("the first query to go out", Duration::from_secs(180), || {
        learner.log_text().contains("feedback round: query out")
    });
    // Longer than an id is held for a silent actor (5 s): only its re-joins keep it live.
    std::thread::sleep(Duration::from_secs(8));
    let mut second = c.actor_with("cheetah-run", "a0", 300, "a0-second", &[&zc(actor_cfg)]);
    let status = second.wait_exit(Duration::from_secs(60));
    assert!(!status.success(), "the second a0 was taken: {}", second.log_text());
    assert!(second.log_text().contains("give this one another --id"), "{}", second.log_text());
    assert!(a0.running(), "the first a0 was evicted: {}", a0.log_text());
    let _teacher = c.teacher("teacher", &[&zc(teacher_cfg)]);
    assert!(learner.wait_exit(RUN_LIMIT).success(), "{}", learner.log_text());
    assert_labels_exact(&c.labels(), 5, 10);
    assert!(a0.wait_exit(Duration::from_secs(20)).success(), "{}", a0.log_text());
}

/// T6: a learner with no credentials refuses to start unless told `--insecure-open`, and
/// then every progress line says it is open.
#[test]
fn a_learner_without_credentials_refuses_to_run_open_unless_told() {
    let c = Cluster::new("trust_open");
    let args: Vec<String> = ["serve", "--preset", PRESET, "--name", &c.run, "--listen", &c.endpoint, "--runs-dir"]
        .map(String::from)
        .into_iter()
        .chain([c.dir.display().to_string()])
        .collect();
    let out = std::process::Command::new(bin("reed-learner")).args(&args).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("no credentials") && err.contains("--insecure-open"), "{err}");
    // A login of its own is not credentials for a learner that listens: it needs the users it
    // accepts and access control.
    let login_only = c.dir.join("login-only.json5");
    std::fs::write(
        &login_only,
        r#"{ mode: "peer", transport: { auth: { usrpwd: { user: "learner", password: "0123456789abcdef0123456789abcdef" } } } }"#,
    )
    .unwrap();
    let out = std::process::Command::new(bin("reed-learner"))
        .args(&args)
        .arg(format!("--zenoh-config={}", login_only.display()))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("no credentials"), "{err}");
    let mut learner = c.learner(PRESET, &["--progress-every-s", "0.5"]);
    wait_until("a progress line", Duration::from_secs(60), || learner.log_text().contains("] step "));
    let line = learner.log_text().lines().find(|l| l.contains("] step ")).unwrap().to_string();
    assert!(line.contains("OPEN: no credentials"), "{line}");
    learner.kill9();
}
