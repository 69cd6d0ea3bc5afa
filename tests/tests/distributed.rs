//! The distributed runtime as separate processes over real zenoh sessions on 127.0.0.1:
//! a whole tiny run, an actor and a teacher killed with SIGKILL mid-run, and garbage on
//! every key.

use reed_net::session::Zenoh as _;
use std::time::Duration;

use rand::{Rng, SeedableRng};
use reed_net::wire::{self, Join, Pace, TeacherAnswer, TransitionBatch};
use reed_tests::{Cluster, assert_labels_exact, wait_until};
use zenoh::Wait;

const PRESET: &str = "tiny/cheetah-run/reed-contrastive/50/oracle";
const RUN_LIMIT: Duration = Duration::from_secs(300);

fn evals(c: &Cluster) -> Vec<u64> {
    c.metrics().iter().filter(|v| v["kind"] == "eval").map(|v| v["step"].as_u64().unwrap()).collect()
}

#[test]
fn two_actors_finish_a_run_with_the_exact_label_budget() {
    let c = Cluster::new("two_actors");
    let mut learner = c.learner(PRESET, &[]);
    let _teacher = c.teacher("teacher", &[]);
    let mut a0 = c.actor("a0", 100, "a0");
    // a1 is not told the task: it asks the learner.
    let args: Vec<String> =
        ["run", "--run", &c.run, "--id", "a1", "--seed", "200", "--connect", &c.endpoint].map(String::from).to_vec();
    let mut a1 = reed_tests::Proc::spawn("a1", &reed_tests::bin("reed-actor"), &args, &c.dir);
    assert!(learner.wait_exit(RUN_LIMIT).success(), "{}", learner.log_text());
    assert!(a1.log_text().contains("the learner's task task=\"cheetah-run\""), "{}", a1.log_text());
    assert_labels_exact(&c.labels(), 5, 10);
    assert!(c.labels().iter().all(|l| l["teacher"] == "oracle"), "each label names the teacher's kind");
    assert_eq!(evals(&c), [1000, 2000, 3000, 4000]);
    let m = c.metrics();
    let summary = m.iter().find(|v| v["kind"] == "summary").expect("a summary line");
    assert_eq!((summary["step"].as_u64(), summary["labels"].as_u64()), (Some(4000), Some(50)));
    assert_eq!(summary["dropped"], 0);
    let rounds: Vec<u64> = m.iter().filter(|v| v["kind"] == "query").map(|v| v["step"].as_u64().unwrap()).collect();
    assert_eq!(rounds, [2000, 2300, 2600, 2900, 3200], "the tiny preset's schedule");
    assert!(c.run_dir().join("actor.safetensors").exists());
    // The learner writes data only; the plot is reed-report's, from what the run wrote.
    let plot =
        std::process::Command::new(reed_tests::bin("reed-report")).arg("plot").arg(c.run_dir()).output().unwrap();
    assert!(plot.status.success(), "{}", String::from_utf8_lossy(&plot.stderr));
    assert!(String::from_utf8_lossy(&plot.stdout).contains("| 4000 |"), "a row per evaluation");
    assert!(std::fs::read_to_string(c.run_dir().join("curve.svg")).unwrap().contains("<polyline"));
    // The learner told both actors to stop; each stepped its share.
    for a in [&mut a0, &mut a1] {
        assert!(a.wait_exit(Duration::from_secs(20)).success(), "{}", a.log_text());
        assert!(a.stdout_text().is_empty() && a.log_text().contains("the learner finished the run"));
    }
}

#[test]
fn a_killed_actor_rejoins_with_the_newest_policy_and_the_run_finishes() {
    let c = Cluster::new("actor_fault");
    let mut learner = c.learner(PRESET, &[]);
    let _teacher = c.teacher("teacher", &[]);
    let _a0 = c.actor("a0", 100, "a0");
    let mut a1 = c.actor("a1", 200, "a1");
    // Past the seed steps: policies are out.
    wait_until("step 1500", RUN_LIMIT, || c.step() >= 1500);
    a1.kill9();
    let a1_again = c.actor("a1", 300, "a1-restarted");
    wait_until("the restarted actor to fetch a policy", Duration::from_secs(60), || {
        a1_again.log_text().contains("fetched the learner's policy")
    });
    assert!(learner.wait_exit(RUN_LIMIT).success(), "{}", learner.log_text());
    assert_labels_exact(&c.labels(), 5, 10);
    assert_eq!(evals(&c).last(), Some(&4000));
    let log = learner.log_text();
    assert!(log.matches("actor joined").count() >= 3, "a0, a1 and a1's second incarnation joined:\n{log}");
}

#[test]
fn a_teacher_killed_with_a_query_out_is_replaced_and_no_label_is_lost_or_doubled() {
    let c = Cluster::new("teacher_fault");
    let mut learner = c.learner(PRESET, &[]);
    // A slow teacher: it holds the first query for a minute.
    let mut slow = c.teacher("teacher-slow", &["--delay-s", "60"]);
    let _a0 = c.actor("a0", 100, "a0");
    let _a1 = c.actor("a1", 200, "a1");
    wait_until("the first query to go out", RUN_LIMIT, || learner.log_text().contains("feedback round: query out"));
    wait_until("the slow teacher to receive it", Duration::from_secs(30), || {
        slow.log_text().contains("query received")
    });
    slow.kill9();
    assert!(c.labels().is_empty(), "nothing answered yet");
    let _fresh = c.teacher("teacher-fresh", &[]);
    assert!(learner.wait_exit(RUN_LIMIT).success(), "{}", learner.log_text());
    assert_labels_exact(&c.labels(), 5, 10);
    assert!(learner.log_text().contains("a teacher appeared: sending the open query"));
}

#[test]
fn a_killed_learner_resumes_from_its_checkpoint_with_its_steps_labels_and_dataset() {
    let c = Cluster::new("learner_fault");
    let mut learner = c.learner(PRESET, &["--checkpoint-every", "500"]);
    let _teacher = c.teacher("teacher", &[]);
    let _a0 = c.actor("a0", 100, "a0");
    let _a1 = c.actor("a1", 200, "a1");
    wait_until("two answered rounds", RUN_LIMIT, || c.labels().len() >= 20);
    learner.kill9();
    let at_kill = c.labels().len();
    assert!(c.run_dir().join("checkpoint/state.bin").exists(), "a checkpoint was written");
    let mut resumed = c.learner_as("learner-resumed", PRESET, &["--checkpoint-every", "500", "--resume"]);
    assert!(resumed.wait_exit(RUN_LIMIT).success(), "{}", resumed.log_text());
    let m = c.metrics();
    let resume = m.iter().find(|v| v["kind"] == "resume").expect("a resume line");
    let (step, labels) = (resume["step"].as_u64().unwrap(), resume["labels"].as_u64().unwrap());
    assert!(step >= 2300, "resumed from a checkpoint after the second answer, at step {step}");
    assert!(labels as usize >= 20 && labels as usize <= at_kill, "labels continue from the checkpoint: {labels}");
    // The steps before the checkpoint are not done twice: training-episode lines after the
    // resume line start past it.
    let i = m.iter().position(|v| v["kind"] == "resume").unwrap();
    assert!(m[i + 1..].iter().filter(|v| v["kind"] == "train_episode").all(|v| v["step"].as_u64().unwrap() > step));
    let summary = m.iter().find(|v| v["kind"] == "summary").unwrap();
    assert_eq!((summary["step"].as_u64(), summary["labels"].as_u64()), (Some(4000), Some(50)));
    assert_labels_exact(&c.labels(), 5, 10);
    assert!(resumed.log_text().contains("resumed from"));
}

#[test]
fn bad_configs_and_misfit_actors_are_refused_naming_the_field() {
    let c = Cluster::new("refusals");
    let run = |cfg: &str| {
        let path = c.dir.join("bad.toml");
        std::fs::write(&path, cfg).unwrap();
        let out = std::process::Command::new(reed_tests::bin("reed-learner"))
            .args(["serve", "--config", path.to_str().unwrap(), "--runs-dir", c.dir.to_str().unwrap()])
            .output()
            .unwrap();
        assert!(!out.status.success());
        String::from_utf8_lossy(&out.stderr).into_owned()
    };
    let good = "name = \"r\"\ntask = \"cheetah-run\"\nreward = \"true\"\nnum_train_steps = 100\n";
    let err = run(&format!("{good}num_train_step = 5\n"));
    assert!(err.contains("num_train_step"), "unknown key named: {err}");
    let err = run(&good.replace("cheetah-run", "cheetah-walk"));
    assert!(err.contains("task") && err.contains("cheetah-walk"), "bad task named: {err}");
    let err = run(&format!("{good}[sac]\nbatch_size = 0\n"));
    assert!(err.contains("sac.batch_size"), "bad value named: {err}");

    let mut learner = c.learner(PRESET, &[]);
    let mut walker = c.actor_of("walker-walk", "w0", 1, "walker");
    let status = walker.wait_exit(Duration::from_secs(60));
    assert!(!status.success());
    let log = walker.log_text();
    assert!(log.contains("refused") && log.contains("`task = \"cheetah-run\"`"), "{log}");
    assert!(learner.running(), "the learner goes on");
}

/// Random bytes, truncated and version-bumped real messages, and well-formed messages that
/// do not fit, published on every key of a live run.
#[test]
fn garbage_on_every_key_is_counted_and_dropped_and_the_run_finishes() {
    let c = Cluster::new("fuzz");
    // Peers relay nothing and do not gossip (docs/trust.md), so here the actors and the
    // teacher are told to connect to the intruder too: a network where garbage reaches every
    // role's decoders, as it would on a shared router.
    let (session, intruder) = intruder(&c);
    let also = ["--connect", &intruder];
    let mut learner = c.learner(PRESET, &[]);
    let teacher = c.teacher("teacher", &also);
    let mut a0 = c.actor_with("cheetah-run", "a0", 100, "a0", &also);
    let mut a1 = c.actor_with("cheetah-run", "a1", 200, "a1", &also);
    wait_until("the run to start", RUN_LIMIT, || c.step() >= 200);
    std::thread::sleep(Duration::from_secs(1));
    let keys = reed_common::keys::RunKeys::new(&c.run).unwrap();
    let targets = [
        keys.join("x").unwrap(),
        keys.transitions("a0").unwrap(),
        keys.transitions("intruder").unwrap(),
        keys.pace("a0").unwrap(),
        keys.policy(),
        keys.teacher_query(),
        keys.teacher_labels(),
        keys.eval_result("a0").unwrap(),
        keys.eval_request("a0").unwrap(),
    ];
    let real = [
        wire::encode(&Join {
            actor: "x".into(),
            incarnation: 1,
            task: "walker-walk".into(),
            obs_dim: 24,
            act_dim: 6,
            qpos_dim: 9,
            envs: 1,
            window: 10,
            sent: 0,
            next_seq: 0,
        }),
        wire::encode(&Pace {
            actor: "a0".into(),
            incarnation: 0,
            granted: 5,
            policy_version: 0,
            finished: true,
            refused: None,
        }),
        wire::encode(&TeacherAnswer { id: 0, teacher: "x".into(), labels: vec![] }),
        wire::encode(&reed_tests::cheetah_batch("a0", 0, 0, 1)),
    ];
    let mut rng = rand::rngs::StdRng::seed_from_u64(7);
    let mut sent = 0;
    // 10 000 malformed or misplaced messages on every key.
    for round in 0..10_000 {
        for key in &targets {
            let payload: Vec<u8> = match round % 5 {
                0 => (0..rng.random_range(0..200)).map(|_| rng.random()).collect(),
                1 => {
                    let r = &real[rng.random_range(0..real.len())];
                    r[..rng.random_range(0..r.len())].to_vec()
                }
                2 => {
                    let mut r = real[rng.random_range(0..real.len())].clone();
                    r[2] = r[2].wrapping_add(1); // another protocol version
                    r
                }
                3 => real[rng.random_range(0..real.len())].clone(), // well-formed, wrong here
                _ => {
                    let mut r = b"RD".to_vec();
                    r.extend_from_slice(&reed_net::PROTOCOL_VERSION.to_le_bytes());
                    r.extend((0..rng.random_range(0..64)).map(|_| rng.random::<u8>()));
                    r
                }
            };
            session.put(key.as_str(), payload).wait().unwrap();
            sent += 1;
        }
    }
    assert_eq!(sent, 10_000 * targets.len());
    assert!(learner.wait_exit(RUN_LIMIT).success(), "{}", learner.log_text());
    assert_labels_exact(&c.labels(), 5, 10);
    let m = c.metrics();
    let summary = m.iter().find(|v| v["kind"] == "summary").unwrap();
    assert!(summary["dropped"].as_u64().unwrap() > 100, "the learner counted the garbage: {summary}");
    for a in [&mut a0, &mut a1] {
        assert!(a.wait_exit(Duration::from_secs(20)).success(), "{}", a.log_text());
        let out = a.stderr_summary();
        assert!(!out.contains(" 0 bad messages dropped"), "the actor counted garbage too: {out}");
    }
    let log = learner.log_text();
    assert!(log.contains("dropping a bad message"), "drops are logged (once per key and kind)");
    assert!(teacher.log_text().contains("dropping a bad message"), "the teacher saw and dropped garbage");
}

trait Summary {
    fn stderr_summary(&self) -> String;
}

impl Summary for reed_tests::Proc {
    fn stderr_summary(&self) -> String {
        self.log_text().lines().filter(|l| l.contains("bad messages dropped")).collect()
    }
}

#[test]
fn a_label_log_that_cannot_be_written_stops_the_learner_with_the_reason() {
    // /dev/full opens but fails every write (ENOSPC): a full disk under labels.log. The
    // learner must neither use the labels (they are not on disk) nor drop the round as a bad
    // answer and go on (it did: the run ended "successfully" with 0 of 50 labels).
    if !std::path::Path::new("/dev/full").exists() {
        eprintln!("no /dev/full here: skipped");
        return;
    }
    let c = Cluster::new("full_disk");
    std::fs::create_dir_all(c.run_dir()).unwrap();
    std::os::unix::fs::symlink("/dev/full", c.run_dir().join("labels.log")).unwrap();
    let mut learner = c.learner(PRESET, &[]);
    let _teacher = c.teacher("teacher", &[]);
    let _a0 = c.actor("a0", 100, "a0");
    let status = learner.wait_exit(RUN_LIMIT);
    let log = learner.log_text();
    assert!(!status.success(), "the learner went on: {log}");
    assert!(log.contains("writing the label log"), "{log}");
    assert!(!c.run_dir().join("actor.safetensors").exists(), "the run did not finish as if labelled");
}

/// A peer connected to the learner that listens too (on the endpoint returned): processes
/// told to connect to it hear whatever it publishes.
fn intruder(c: &Cluster) -> (zenoh::Session, String) {
    let endpoint = format!("tcp/127.0.0.1:{}", reed_tests::free_port());
    let t = reed_common::transport::TransportConfig {
        connect: vec![c.endpoint.clone()],
        listen: vec![endpoint.clone()],
        ..Default::default()
    };
    (t.open().unwrap(), endpoint)
}

/// The learner's policy with every weight replaced by `f(i)` (the safetensors header kept).
fn forged_policy(session: &zenoh::Session, keys: &reed_common::keys::RunKeys, f: impl Fn(usize) -> f32) -> Vec<u8> {
    let replies = session.get(keys.policy()).timeout(Duration::from_secs(5)).wait().unwrap();
    let reply = replies.recv().expect("the learner's policy");
    let mut update: wire::PolicyUpdate = wire::decode(&reply.result().unwrap().payload().to_bytes()).unwrap();
    let header = 8 + u64::from_le_bytes(update.weights[..8].try_into().unwrap()) as usize;
    for (i, w) in update.weights[header..].chunks_exact_mut(4).enumerate() {
        w.copy_from_slice(&f(i).to_le_bytes());
    }
    update.version = 1 << 40;
    wire::encode(&update)
}

#[test]
fn an_actor_survives_an_unstable_episode_and_refuses_a_policy_that_cannot_act() {
    let c = Cluster::new("actor_recovers");
    // The forger is a peer the actors connect to (no credentials in this test: the trust
    // model's test shows a forger cannot get this far with them).
    let (session, intruder) = intruder(&c);
    let mut learner = c.learner(PRESET, &[]);
    let _teacher = c.teacher("teacher", &[]);
    // a0's env 0 blows up (MuJoCo warns) mid-episode, past the seed steps.
    let mut a0 = c.actor_with("cheetah-run", "a0", 100, "a0", &["--destabilise-at", "1234", "--connect", &intruder]);
    let mut a1 = c.actor_with("cheetah-run", "a1", 200, "a1", &["--connect", &intruder]);
    wait_until("step 1500", RUN_LIMIT, || c.step() >= 1500);
    let keys = reed_common::keys::RunKeys::new(&c.run).unwrap();
    // A policy with NaN weights is refused as it arrives; one whose finite weights overflow
    // into NaN actions is refused when it acts, and the learner's policy acts again.
    // (An actor keeps only the newest policy it has not read, so the forgery is sent until
    // both have read it: a newer one of the learner's may come first.)
    let nan = forged_policy(&session, &keys, |_| f32::NAN);
    wait_until("both actors to refuse the NaN policy", Duration::from_secs(60), || {
        session.put(keys.policy(), nan.clone()).wait().unwrap();
        [&a0, &a1].iter().all(|a| a.log_text().contains("policy weights must be finite"))
    });
    // The overflowing one likewise until both have acted with it: sent once, a newer policy
    // of the learner's can replace it unread (CI's debug build lost it so, 2026-12-20). Sent
    // again after it is refused, it stays refused (its version is), so each counts it once.
    let huge = forged_policy(&session, &keys, |i| if i.is_multiple_of(2) { 3e38 } else { -3e38 });
    wait_until("both actors to refuse the overflowing policy", Duration::from_secs(60), || {
        session.put(keys.policy(), huge.clone()).wait().unwrap();
        [&a0, &a1].iter().all(|a| a.log_text().contains("policy yields non-finite actions"))
    });
    assert!(learner.wait_exit(RUN_LIMIT).success(), "{}", learner.log_text());
    assert_labels_exact(&c.labels(), 5, 10);
    assert_eq!(evals(&c).last(), Some(&4000));
    for a in [&mut a0, &mut a1] {
        assert!(a.wait_exit(Duration::from_secs(20)).success(), "{}", a.log_text());
    }
    let log = a0.log_text();
    assert!(log.contains("env failed mid-episode and was reset") && log.contains("BADQACC"), "{log}");
    assert!(a0.stderr_summary().contains(" 1 envs reset after a failure"), "{}", a0.stderr_summary());
    for a in [&a0, &a1] {
        let log = a.log_text();
        assert!(log.contains("policy weights must be finite"), "the NaN policy refused at load: {log}");
        assert!(log.contains("policy yields non-finite actions"), "the overflowing policy refused: {log}");
        assert!(a.stderr_summary().contains(" 1 policies refused"), "{}", a.stderr_summary());
    }
}

#[test]
fn a_run_that_waits_for_labels_applies_each_round_at_the_step_that_asked() {
    let c = Cluster::new("wait_labels");
    let mut learner = c.learner(PRESET, &["--wait-for-labels"]);
    // A slow teacher: each round's labels take 3 s, as a (fast) person's might.
    let _teacher = c.teacher("teacher", &["--delay-s", "3"]);
    let _a0 = c.actor("a0", 100, "a0");
    assert!(learner.wait_exit(RUN_LIMIT).success(), "{}", learner.log_text());
    assert_labels_exact(&c.labels(), 5, 10);
    let m = c.metrics();
    let rounds: Vec<(u64, u64)> = m
        .iter()
        .filter(|v| v["kind"] == "feedback_round")
        .map(|v| (v["query_step"].as_u64().unwrap(), v["step"].as_u64().unwrap()))
        .collect();
    assert_eq!(
        rounds,
        [(2000, 2000), (2300, 2300), (2600, 2600), (2900, 2900), (3200, 3200)],
        "labels at the asking step"
    );
    assert_eq!(evals(&c), [1000, 2000, 3000, 4000], "one evaluation a step, though a round paused at 2000");
    let summary = m.iter().find(|v| v["kind"] == "summary").unwrap();
    let waited = summary["waited_for_labels_s"].as_f64().unwrap();
    assert!(waited >= 5.0 * 3.0, "the run stood still for the labels: {summary}");
    assert!(learner.stdout_text().contains("of it waiting for them"), "{}", learner.stdout_text());
}

/// Batches lost in transit leave a hole in a stream's open episode: the learner lets that
/// episode go, even when the hole is exactly an episode long and the steps around it add up
/// to a whole one (A's first 500 steps, then — after 1000 lost — B's last 500 and its end).
/// The forger is an actor of its own making, with the wire's own messages.
#[test]
fn steps_lost_in_transit_make_no_episode_of_the_steps_around_them() {
    let c = Cluster::new("lost_batches");
    let learner = c.learner("tiny/cheetah-run/sac", &[]);
    let keys = reed_common::keys::RunKeys::new(&c.run).unwrap();
    let t = reed_common::transport::TransportConfig { connect: vec![c.endpoint.clone()], ..Default::default() };
    let session = t.open().unwrap();
    let _alive = session.liveliness().declare_token(keys.alive("actor", "f0").unwrap()).wait().unwrap();
    reed_tests::join_as_test_actor(&session, &keys, &learner, "f0");
    // Batches of 100 steps; the steps of episode A earn 0.2 each, B's 0.8, C's 0.5 (inside
    // cheetah-run's rewards, [0, 1]).
    let batch = |seq: u64, reward: f32, ends: bool| TransitionBatch {
        reward: vec![reward; 100],
        episode_end: (0..100).map(|i| ends && i == 99).collect(),
        ..reed_tests::cheetah_batch("f0", 1, seq, 100)
    };
    let transitions = keys.transitions("f0").unwrap();
    let sent = (0..5)
        .map(|s| batch(s, 0.2, false))
        .chain((15..20).map(|s| batch(s, 0.8, s == 19)))
        .chain((20..30).map(|s| batch(s, 0.5, s == 29)));
    // Block, as actors publish (zenoh's default Drop can lose a burst on a loaded machine,
    // which would be a hole this test did not make).
    for b in sent {
        session
            .put(&transitions, wire::encode(&b))
            .congestion_control(zenoh::qos::CongestionControl::Block)
            .wait()
            .unwrap();
    }
    wait_until("2000 steps in", Duration::from_secs(120), || {
        learner.log_text().contains("10 missing") && c.metrics().iter().any(|v| v["step"].as_u64() >= Some(2000))
    });
    let returns: Vec<f64> = c
        .metrics()
        .iter()
        .filter(|v| v["kind"] == "train_episode")
        .map(|v| v["episode_return"].as_f64().unwrap())
        .collect();
    assert_eq!(returns, [500.0], "only C is an episode: {}", learner.log_text());
    assert!(learner.log_text().contains("steps of this stream were lost"), "{}", learner.log_text());
}

/// Issue 34: the evaluation due on a feedback round's step (the tiny preset's first round is
/// at 2000) is lost on its way to the only actor — the learner's requests go out with `Drop`,
/// which zenoh may drop while `put` returns Ok. The learner puts it again, the run has that
/// step's evaluation, and it does not sit out `eval_timeout` at the end. The actor is one of
/// the test's making, on the wire's own messages, that loses that request by not reading it.
#[test]
fn an_evaluation_request_lost_at_a_rounds_step_is_asked_again_and_the_run_has_it() {
    use reed_net::wire::{EvalRequest, EvalResult};
    use std::sync::atomic::{AtomicBool, Ordering};
    use std::sync::{Arc, Mutex};

    const ROUND_STEP: u64 = 2000;
    let c = Cluster::new("eval_lost");
    let mut learner = c.learner(PRESET, &[]);
    let _teacher = c.teacher("teacher", &[]);
    let keys = reed_common::keys::RunKeys::new(&c.run).unwrap();
    let t = reed_common::transport::TransportConfig { connect: vec![c.endpoint.clone()], ..Default::default() };
    let session = t.open().unwrap();
    let _alive = session.liveliness().declare_token(keys.alive("actor", "f0").unwrap()).wait().unwrap();
    // f0's evaluations: every request for it answered at once, but the first for ROUND_STEP.
    let requests = session.declare_subscriber(keys.eval_request("f0").unwrap()).wait().unwrap();
    let asked: Arc<Mutex<Vec<u64>>> = Arc::default();
    let stop = Arc::new(AtomicBool::new(false));
    let evaluator = {
        let (session, keys, asked, stop) = (session.clone(), keys.clone(), asked.clone(), stop.clone());
        std::thread::spawn(move || {
            while !stop.load(Ordering::Relaxed) {
                let Ok(Some(s)) = requests.recv_timeout(Duration::from_millis(50)) else { continue };
                let req: EvalRequest = wire::decode(&s.payload().to_bytes()).unwrap();
                let first_of_round = req.step == ROUND_STEP && !asked.lock().unwrap().contains(&ROUND_STEP);
                asked.lock().unwrap().push(req.step);
                if req.actor != "f0" || first_of_round {
                    continue;
                }
                let answer = EvalResult {
                    id: req.id,
                    actor: "f0".into(),
                    step: req.step,
                    policy_version: req.policy.version,
                    returns: vec![7.0; req.episodes as usize],
                    successes: vec![],
                };
                session.put(keys.eval_result("f0").unwrap(), wire::encode(&answer)).wait().unwrap();
            }
        })
    };
    reed_tests::join_as_test_actor(&session, &keys, &learner, "f0");
    // The run's 4000 steps: whole 1000-step episodes of random steps, 100 to a batch.
    let transitions = reed_net::session::data_publisher(&session, keys.transitions("f0").unwrap()).unwrap();
    let mut rng = rand::rngs::StdRng::seed_from_u64(34);
    let mut uniform = |n: usize| (0..n).map(|_| rng.random_range(-1.0f32..1.0)).collect::<Vec<f32>>();
    for seq in 0..40u64 {
        let b = TransitionBatch {
            obs: uniform(100 * 17),
            action: uniform(100 * 6),
            next_obs: uniform(100 * 17),
            reward: uniform(100).iter().map(|r| r.abs()).collect(),
            episode_end: (0..100).map(|i| seq % 10 == 9 && i == 99).collect(),
            qpos: uniform(100 * 9),
            ..reed_tests::cheetah_batch("f0", 1, seq, 100)
        };
        transitions.put(wire::encode(&b)).wait().unwrap();
        std::thread::sleep(Duration::from_millis(20));
    }
    assert!(learner.wait_exit(RUN_LIMIT).success(), "{}", learner.log_text());
    stop.store(true, Ordering::Relaxed);
    evaluator.join().unwrap();
    let asked = asked.lock().unwrap().clone();
    assert!(asked.iter().filter(|&&s| s == ROUND_STEP).count() >= 2, "step {ROUND_STEP} asked again: {asked:?}");
    assert_eq!(evals(&c), [1000, 2000, 3000, 4000], "{}", learner.log_text());
    let m = c.metrics();
    let summary = m.iter().find(|v| v["kind"] == "summary").expect("a summary line");
    assert_eq!(summary["dropped"], 0, "a repeated answer is no bad message: {summary}");
    let rounds: Vec<u64> = m.iter().filter(|v| v["kind"] == "query").map(|v| v["step"].as_u64().unwrap()).collect();
    assert_eq!(rounds.first(), Some(&ROUND_STEP), "the evaluation was due on a round's step");
    // The report's symptom: the summary 120 s (`eval_timeout`) after the last evaluation.
    let wall = |v: &serde_json::Value| v["wall_s"].as_f64().unwrap();
    let last_eval = m.iter().rfind(|v| v["kind"] == "eval").unwrap();
    assert!(wall(summary) - wall(last_eval) < 30.0, "the run waited out an evaluation: {summary}");
}
