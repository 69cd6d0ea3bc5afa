//! `examples/gym_actor.py`, an actor in plain Python (eclipse-zenoh, numpy and Gymnasium, in
//! `third_party/gym-venv` from `deploy/setup.sh --gym`), is a tiny PEBBLE run's only actor on
//! Gymnasium's Pendulum-v1 and Hopper-v5 (examples/tasks/): it joins with the task file's
//! identity, steps on the learner's credit with the learner's policies, answers every
//! evaluation, and the scripted oracle labels its steps by the env's own reward to the run's
//! exact budget. The `spec` commands of docs/actor-protocol.md write the committed task files.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use reed_tests::{Cluster, Proc, assert_labels_exact, root};

const PRESET: &str = "tiny/walker-walk/pebble/50/oracle";

fn python() -> PathBuf {
    let python = root().join("third_party/gym-venv/bin/python");
    assert!(python.exists(), "{} is missing: run deploy/setup.sh --gym (deploy/test.sh does)", python.display());
    python
}

fn script() -> String {
    root().join("examples/gym_actor.py").display().to_string()
}

/// `gym_actor.py spec ARGS --out DIR` writes the committed task file `example` (and its model)
/// byte for byte.
fn spec_writes(args: &[&str], example: &Path, dir: &Path) {
    let out = spec_into(args, dir);
    for entry in std::fs::read_dir(example.parent().unwrap()).unwrap() {
        let committed = entry.unwrap().path();
        let written = out.join(committed.file_name().unwrap());
        assert_eq!(
            std::fs::read_to_string(&written).unwrap_or_default(),
            std::fs::read_to_string(&committed).unwrap(),
            "gym_actor.py spec {args:?} does not write {} as committed",
            committed.display()
        );
    }
}

/// `gym_actor.py spec ARGS --out DIR/spec`: the directory it wrote.
fn spec_into(args: &[&str], dir: &Path) -> std::path::PathBuf {
    let out = dir.join("spec");
    let made = std::process::Command::new(python())
        .arg(script())
        .arg("spec")
        .args(args)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(made.status.success(), "gym_actor.py spec: {}", String::from_utf8_lossy(&made.stderr));
    out
}

/// `reed-learner credentials --run RUN --actors a0`: the learner's, the teacher's and a0's
/// zenoh configs, as `--zenoh-config=PATH` flags.
fn credentials(c: &Cluster) -> Vec<String> {
    let out = std::process::Command::new(reed_tests::bin("reed-learner"))
        .args(["credentials", "--run", &c.run, "--actors", "a0", "--dir"])
        .arg(c.dir.join("zenoh"))
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8(out.stdout).unwrap().lines().map(|p| format!("--zenoh-config={p}")).collect()
}

/// A tiny PEBBLE run of `spec`'s env with the Python actor as its only actor and the oracle
/// teacher (with the run's credentials, each process its own, when `secured`); returns the
/// run's metrics lines and the actor's log.
fn pebble_run(test: &str, spec: &Path, secured: bool) -> (Vec<serde_json::Value>, String) {
    let task: reed_envs::TaskName = format!("file:{}", spec.display()).parse().unwrap();
    let info = reed_envs::TaskInfo::of(task).unwrap();
    let c = Cluster::new(test);
    let t0 = Instant::now();
    let set = format!("task=file:{}", spec.display());
    let zc = if secured { credentials(&c) } else { vec![String::new(); 3] };
    let flag = |i: usize| -> Vec<&str> { if secured { vec![zc[i].as_str()] } else { vec![] } };
    let mut learner = c.learner(PRESET, &[["--set", &set].as_slice(), &flag(0)].concat());
    let _teacher = c.teacher("teacher", &flag(1));
    let args: Vec<String> = [&script(), "--run", &c.run, "--connect", &c.endpoint, "--spec"]
        .map(String::from)
        .into_iter()
        .chain([spec.display().to_string()])
        .chain(["--id", "a0", "--seed", "100"].map(String::from))
        .chain(flag(2).into_iter().map(String::from))
        .collect();
    let mut actor = Proc::spawn("gym-actor", &python(), &args, &c.dir);
    reed_tests::wait_until("the run's first steps", Duration::from_secs(120), || c.step() >= 200);
    assert_eq!(reed_tests::listening_tcp_ports(actor.child.id()), [] as [u16; 0], "the actor listens nowhere");
    assert!(learner.wait_exit(Duration::from_secs(600)).success(), "{}\n{}", learner.log_text(), actor.log_text());
    let wall = t0.elapsed().as_secs_f64();
    assert!(actor.wait_exit(Duration::from_secs(30)).success(), "{}", actor.log_text());
    let log = actor.log_text();
    assert!(log.contains(&format!("as task {}", info.identity)), "the identity reed computes: {log}");
    assert!(log.contains("the learner finished the run"), "{log}");

    assert_labels_exact(&c.labels(), 5, 10);
    assert!(c.labels().iter().all(|l| l["teacher"] == "oracle"));
    let m = c.metrics();
    let evals: Vec<(u64, f64)> = m
        .iter()
        .filter(|v| v["kind"] == "eval")
        .map(|v| (v["step"].as_u64().unwrap(), v["eval_return"].as_f64().unwrap()))
        .collect();
    assert_eq!(evals.iter().map(|e| e.0).collect::<Vec<_>>(), [1000, 2000, 3000, 4000], "every evaluation came back");
    let rounds: Vec<u64> = m.iter().filter(|v| v["kind"] == "query").map(|v| v["step"].as_u64().unwrap()).collect();
    assert_eq!(rounds, [2000, 2300, 2600, 2900, 3200], "the tiny preset's schedule");
    let summary = m.iter().find(|v| v["kind"] == "summary").expect("a summary line");
    assert_eq!((summary["step"].as_u64(), summary["labels"].as_u64()), (Some(4000), Some(50)), "{summary}");
    assert_eq!(summary["preferences"], "complete", "{summary}");
    assert_eq!(summary["dropped"], 0, "no message of the Python actor was refused: {summary}");
    assert_eq!(summary["actors"]["a0"]["missing"], 0, "{summary}");
    assert!(summary["actors"]["a0"]["steps"].as_u64().unwrap() >= 4000, "{summary}");
    let episodes = m.iter().filter(|v| v["kind"] == "train_episode").count();
    assert_eq!(episodes as u64, 4000 / info.sizes.episode_len as u64, "every episode whole, of the spec's length");
    assert!(log.contains("evaluations") && !log.contains(" 0 evaluations"), "{log}");
    eprintln!(
        "{test}: {} steps, {} labels in {wall:.1} s; evaluations {evals:?}; {}",
        summary["step"],
        summary["labels"],
        log.lines().find(|l| l.starts_with("actor a0:")).unwrap_or("")
    );
    (m, log)
}

#[test]
fn a_gymnasium_pendulum_trains_to_its_label_budget() {
    let spec = root().join("examples/tasks/pendulum/pendulum.toml");
    spec_writes(
        &[
            "Pendulum-v1",
            "--name",
            "pendulum",
            "--instruction",
            "Which pendulum swings up and stays upright?",
            "--reward=-16.3,0",
        ],
        &spec,
        &reed_tests::scratch("gym_spec_pendulum"),
    );
    let (_, log) = pebble_run("gym_pendulum", &spec, true);
    assert!(log.contains("0 qpos") && log.contains("label it with a scripted teacher"), "{log}");
    assert!(log.contains(" 0 episodes terminated, 0 rewards clipped"), "{log}");
}

#[test]
fn a_gymnasium_hopper_trains_to_its_label_budget_with_its_qpos() {
    // Its spec and model are written where the guide writes them (the model is gymnasium's,
    // copied from the installed package: nothing a registry ships is committed).
    let dir = spec_into(
        &[
            "Hopper-v5(terminate_when_unhealthy=False)",
            "--name",
            "hopper",
            "--instruction",
            "Which hopper hops forward faster without falling over?",
            "--reward=-20,20",
        ],
        &reed_tests::scratch("gym_spec_hopper"),
    );
    let spec = dir.join("hopper.toml");
    let text = std::fs::read_to_string(&spec).unwrap();
    for line in
        ["model = \"hopper.xml\"", "obs_dim = 11", "act_dim = 3", "reward = [-20.0, 20.0]", "follow = \"torso\""]
    {
        assert!(text.contains(line), "{line} in:\n{text}");
    }
    assert!(dir.join("hopper.xml").exists(), "gymnasium's model beside it");
    let (_, log) = pebble_run("gym_hopper", &spec, false);
    // Its model gives the page the hopper's 6 joint positions per step.
    assert!(log.contains("3 actions, 6 qpos") && !log.contains("label it with a scripted teacher"), "{log}");
    assert!(!log.contains("is not the model"), "the spec's model is the env's own: {log}");
}

/// A SAC actor `obs → 4 → 2·act` as safetensors bytes (no header: read as B-Pref's layout), its
/// weights small and finite but for `poison`, which replaces the first.
fn sac_weights(obs: usize, act: usize, poison: Option<f32>) -> Vec<u8> {
    let shapes = [
        ("trunk.0.weight", vec![4, obs]),
        ("trunk.0.bias", vec![4]),
        ("trunk.2.weight", vec![2 * act, 4]),
        ("trunk.2.bias", vec![2 * act]),
    ];
    let (mut header, mut data) = (serde_json::Map::new(), Vec::new());
    for (name, shape) in shapes {
        let n: usize = shape.iter().product();
        let start = data.len();
        for i in 0..n {
            let x = match poison {
                Some(p) if data.is_empty() => p,
                _ => ((i as f32) * 0.37).sin() * 0.3,
            };
            data.extend_from_slice(&x.to_le_bytes());
        }
        header.insert(
            name.into(),
            serde_json::json!({"dtype": "F32", "shape": shape, "data_offsets": [start, data.len()]}),
        );
    }
    let h = serde_json::to_vec(&header).unwrap();
    [(h.len() as u64).to_le_bytes().as_slice(), &h, &data].concat()
}

/// The test plays the learner of a Pendulum run: the actor's join and batches decode with
/// reed's own decoder; it acts with the policy it is sent; a policy of other sizes and one with
/// a NaN weight are refused by name while the good one acts on; an evaluation comes back, and
/// the same answer again when the request is put again; the end of the run stops it.
#[test]
fn a_policy_that_does_not_fit_is_refused_and_the_last_good_one_acts() {
    use reed_common::keys::RunKeys;
    use reed_common::transport::TransportConfig;
    use reed_net::session::Zenoh as _;
    use reed_net::wire::{self, EvalRequest, EvalResult, Join, Pace, PolicyUpdate, TransitionBatch};
    use zenoh::Wait;

    let spec = root().join("examples/tasks/pendulum/pendulum.toml");
    let task: reed_envs::TaskName = format!("file:{}", spec.display()).parse().unwrap();
    let identity = reed_envs::TaskInfo::of(task).unwrap().identity;
    let c = Cluster::new("gym_policy_refused");
    let t = TransportConfig { listen: vec![c.endpoint.clone()], ..Default::default() };
    let session = t.open().unwrap();
    let keys = RunKeys::new(&c.run).unwrap();
    let joins = session.declare_subscriber(keys.join("a0").unwrap()).wait().unwrap();
    let batches = session.declare_subscriber(keys.transitions("a0").unwrap()).wait().unwrap();
    let results = session.declare_subscriber(keys.eval_result("a0").unwrap()).wait().unwrap();
    let args: Vec<String> = [&script(), "--run", &c.run, "--connect", &c.endpoint, "--spec"]
        .map(String::from)
        .into_iter()
        .chain([spec.display().to_string(), "--id".into(), "a0".into()])
        .collect();
    let mut actor = Proc::spawn("gym-actor", &python(), &args, &c.dir);

    let join: Join =
        wire::decode(&joins.recv_timeout(Duration::from_secs(60)).unwrap().unwrap().payload().to_bytes()).unwrap();
    assert_eq!(
        (join.task.as_str(), join.obs_dim, join.act_dim, join.qpos_dim, join.envs),
        (identity.as_str(), 3, 1, 0, 1)
    );
    assert_eq!((join.window, join.sent, join.next_seq), (100, 0, 0));
    let pace = |p: Pace| session.put(keys.pace("a0").unwrap(), wire::encode(&p)).wait().unwrap();
    let policy = |version, weights| PolicyUpdate { version, step: 0, weights };
    // Batches until one acted with `version`, every one checked as the learner checks it;
    // `again` each second meanwhile (a put made once can be lost).
    let acted_with = |version: u64, again: &dyn Fn()| {
        let (end, mut last) = (Instant::now() + Duration::from_secs(60), Instant::now());
        loop {
            if last.elapsed() > Duration::from_secs(1) {
                again();
                last = Instant::now();
            }
            assert!(Instant::now() < end, "no batch of policy v{version}: {}", actor_log(&c));
            let Ok(Some(s)) = batches.recv_timeout(Duration::from_millis(200)) else { continue };
            let b: TransitionBatch = wire::decode(&s.payload().to_bytes()).unwrap();
            assert!(b.outside_bounds(1e4, 1e4, (-16.3, 0.0)).is_none());
            assert!(b.sample.is_empty() && b.qpos.is_empty() && b.terminal.iter().all(|t| !t));
            if b.policy_version == version {
                return b.seq;
            }
        }
    };
    acted_with(0, &|| pace(Pace::grant("a0", join.incarnation, u64::MAX / 2, 0)));
    let put_policy = |u: &PolicyUpdate| session.put(keys.policy(), wire::encode(u)).wait().unwrap();
    let good = policy(5, sac_weights(3, 1, None));
    put_policy(&good);
    acted_with(5, &|| put_policy(&good));
    for (v, weights, says) in [
        (
            6,
            sac_weights(4, 1, None),
            "policy v6 refused, the last good one acts: a policy for 4->1 does not fit this task's 3->1",
        ),
        (7, sac_weights(3, 1, Some(f32::NAN)), "policy v7 refused, the last good one acts: unreadable policy"),
    ] {
        reed_tests::put_until(
            &format!("policy v{v} refused"),
            Duration::from_secs(30),
            Duration::from_secs(1),
            || put_policy(&policy(v, weights.clone())),
            || actor_log(&c).contains(says),
        );
    }
    assert!(actor_log(&c).contains("'trunk.0.weight' has a value that is not finite"), "{}", actor_log(&c));
    let seq = acted_with(5, &|| {});
    assert!(seq > 0, "v5 acts on");

    let req =
        EvalRequest { id: 3, actor: "a0".into(), step: 1000, episodes: 2, policy: policy(5, sac_weights(3, 1, None)) };
    let mut answers: Vec<EvalResult> = Vec::new();
    reed_tests::put_until(
        "two answers to one request",
        Duration::from_secs(60),
        Duration::from_secs(2),
        || session.put(keys.eval_request("a0").unwrap(), wire::encode(&req)).wait().unwrap(),
        || {
            // The actor goes on stepping on its credit: its batches are drained too, or their
            // full channel would stall this session's delivery of everything, answers included.
            while let Ok(Some(_)) = batches.try_recv() {}
            while let Ok(Some(s)) = results.try_recv() {
                answers.push(wire::decode(&s.payload().to_bytes()).unwrap());
            }
            answers.len() >= 2
        },
    );
    let a = &answers[0];
    assert_eq!((a.id, a.actor.as_str(), a.step, a.policy_version, a.returns.len()), (3, "a0", 1000, 5, 2));
    assert!(a.returns.iter().all(|r| (-16.3 * 200.0..=0.0).contains(r)) && a.successes.is_empty(), "{a:?}");
    assert!(answers.iter().all(|b| b == a), "asked again, the same answer: {answers:?}");

    reed_tests::put_until(
        "the actor to stop at the run's end",
        Duration::from_secs(30),
        Duration::from_secs(1),
        || pace(Pace::finish("a0", join.incarnation, 0)),
        || !actor.running(),
    );
    assert!(actor.wait_exit(Duration::from_secs(5)).success(), "{}", actor.log_text());
    let log = actor.log_text();
    assert!(log.contains("1 evaluations") && log.contains("2 policies refused"), "{log}");
}

fn actor_log(c: &Cluster) -> String {
    std::fs::read_to_string(c.dir.join("gym-actor.log")).unwrap_or_default()
}
