//! The trust model (docs/trust.md) against real processes on loopback: with the run's own
//! credentials (`reed-learner credentials`, as `deploy/run_local.sh` makes them), a process
//! without them, or with a wrong password, reaches no one; one holding an actor's credentials
//! (a compromised actor host) cannot answer queries, evaluate, serve policies or evict a live
//! actor; the run finishes with its exact label budget from the real teacher.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use reed_common::keys::RunKeys;
use reed_common::session::TransportConfig;
use reed_common::wire::{self, EvalResult, Join, Pace, PolicyUpdate, TeacherAnswer, TransitionBatch};
use reed_common::{Label, trust};
use reed_tests::{Cluster, assert_labels_exact, bin, wait_until};
use zenoh::Wait;

const PRESET: &str = "tiny/cheetah-run/reed-contrastive/50/oracle";
const RUN_LIMIT: Duration = Duration::from_secs(300);

fn credentials(c: &Cluster) -> Vec<PathBuf> {
    let out = std::process::Command::new(bin("reed-learner"))
        .args(["credentials", "--run", &c.run, "--dir"])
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
    let cfg = credentials(&c);
    let [learner_cfg, teacher_cfg, actor_cfg] = [&cfg[0], &cfg[1], &cfg[2]];
    let zc = |p: &PathBuf| format!("--zenoh-config={}", p.display());
    let mut learner = c.learner(PRESET, &[&zc(learner_cfg)]);
    let _teacher = c.teacher("teacher", &[&zc(teacher_cfg)]);
    let mut a0 = c.actor_with("cheetah-run", "a0", 100, "a0", &[&zc(actor_cfg)]);
    wait_until("the run to start", Duration::from_secs(120), || c.step() >= 200);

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

    // A compromised actor host: it gets in, and tries everything an actor may not do.
    let (session, linked) = intruder(&c, Some(actor_cfg), Duration::from_secs(20));
    let session = session.unwrap();
    assert!(linked, "the actor's credentials are accepted");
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
    let end = Instant::now() + Duration::from_secs(240);
    let mut forged = 0;
    while learner.running() && Instant::now() < end {
        for id in 0..6 {
            let answer = TeacherAnswer { id, teacher: "mallory".into(), labels: vec![Label::PreferFirst; 10] };
            session.put(keys.teacher_labels(), wire::encode(&answer)).wait().unwrap();
        }
        for id in 0..8 {
            let r = EvalResult {
                id,
                actor: "a0".into(),
                step: 1000 * (id + 1),
                policy_version: 0,
                returns: vec![12345.0; 2],
                successes: vec![],
            };
            session.put(keys.eval(), wire::encode(&r)).wait().unwrap();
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
        session.put(keys.join(), wire::encode(&join)).wait().unwrap();
        forged += 1;
        std::thread::sleep(Duration::from_millis(200));
    }
    eprintln!("{forged} rounds of forged answers, evaluations, policies and joins");
    assert!(learner.wait_exit(Duration::from_secs(10)).success(), "{}", learner.log_text());
    assert_labels_exact(&c.labels(), 5, 10);
    let log = learner.log_text();
    assert!(!log.contains("teacher=mallory") && log.contains("teacher=oracle"), "labels only from the teacher");
    assert!(c.labels().iter().all(|l| l["teacher"] == "oracle"), "every label is the oracle teacher's");
    assert!(log.contains("a join under the id of a live actor"), "the forged join was refused: {log}");
    let evals: Vec<f64> =
        c.metrics().iter().filter(|v| v["kind"] == "eval").filter_map(|v| v["eval_return"].as_f64()).collect();
    assert!(!evals.is_empty() && evals.iter().all(|&r| r != 12345.0), "evaluations from a0 only: {evals:?}");
    assert!(a0.wait_exit(Duration::from_secs(20)).success(), "{}", a0.log_text());
    assert!(!a0.log_text().contains("1099511627776"), "the forged policy never reached the actor");
}

/// A holder of the actor credentials joins under an id of its own (which it may) and sends
/// finite values no physics makes: observations of 1e30, rewards of 3e38 (the reliability
/// audit's T3: they made the learner NaN, and the run still exited 0). The learner refuses the
/// batch, tells that actor why and forgets it; the run goes on with the real actor and ends
/// with its label budget, every evaluation, and a policy that acts.
#[test]
fn values_beyond_the_tasks_physics_are_refused_and_the_run_is_unharmed() {
    let c = Cluster::new("trust_bounds");
    let cfg = credentials(&c);
    let [learner_cfg, teacher_cfg, actor_cfg] = [&cfg[0], &cfg[1], &cfg[2]];
    let zc = |p: &PathBuf| format!("--zenoh-config={}", p.display());
    let mut learner = c.learner(PRESET, &[&zc(learner_cfg)]);
    let _teacher = c.teacher("teacher", &[&zc(teacher_cfg)]);
    let mut a0 = c.actor_with("cheetah-run", "a0", 100, "a0", &[&zc(actor_cfg)]);
    wait_until("the run to start", Duration::from_secs(120), || c.step() >= 200);

    let (session, linked) = intruder(&c, Some(actor_cfg), Duration::from_secs(20));
    let session = session.unwrap();
    assert!(linked, "the actor's credentials are accepted");
    let keys = RunKeys::new(&c.run).unwrap();
    let _alive = session.liveliness().declare_token(keys.alive("actor", "m0").unwrap()).wait().unwrap();
    let paces = session.declare_subscriber(keys.pace()).wait().unwrap();
    let join = wire::encode(&Join {
        actor: "m0".into(),
        incarnation: 1,
        task: "cheetah-run".into(),
        obs_dim: 17,
        act_dim: 6,
        qpos_dim: 9,
        envs: 1,
        window: 10_000,
        sent: 0,
        next_seq: 0,
    });
    wait_until("the learner to take m0's join", Duration::from_secs(60), || {
        session.put(keys.join(), join.clone()).wait().unwrap();
        std::thread::sleep(Duration::from_millis(200));
        learner.log_text().contains("actor joined actor=m0")
    });
    let transitions = keys.transitions("m0").unwrap();
    for seq in 0..40 {
        let b = TransitionBatch {
            actor: "m0".into(),
            incarnation: 1,
            seq,
            env: 0,
            policy_version: 0,
            obs_dim: 17,
            act_dim: 6,
            qpos_dim: 9,
            obs: vec![1e30; 100 * 17],
            action: vec![0.5; 100 * 6],
            sample: vec![],
            next_obs: vec![1e30; 100 * 17],
            reward: vec![3e38; 100],
            terminal: vec![false; 100],
            episode_end: (0..100).map(|i| i == 99).collect(),
            qpos: vec![0.0; 100 * 9],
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
