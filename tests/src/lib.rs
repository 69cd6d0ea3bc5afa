//! Integration tests live in `tests/`: they run reed's real scripts and binaries as separate
//! processes. This is their harness: where the binaries are, a free loopback port, processes
//! that are killed when a test ends however it ends, and polling with a deadline.

#![forbid(unsafe_code)]

pub mod browser;
pub mod slurm;

use reed_common::runlog::{MetricsLine, files, parse_labels};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

pub fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap().to_path_buf()
}

/// A workspace binary of the profile the tests were built with (`deploy/test.sh` builds every
/// target first).
pub fn bin(name: &str) -> PathBuf {
    let exe = std::env::current_exe().unwrap();
    let dir = exe.parent().unwrap().parent().unwrap();
    let p = dir.join(name);
    assert!(p.exists(), "{} is not built: run `cargo build --workspace` (deploy/test.sh does)", p.display());
    p
}

pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

/// deploy/multihost/make_certs.sh for a router at `host` and actors `actors` (comma-separated),
/// into `out`.
pub fn make_certs(host: &str, out: &Path, actors: &str) {
    let made = Command::new("bash")
        .arg(root().join("deploy/multihost/make_certs.sh"))
        .arg(host)
        .arg(out)
        .args(["--actors", actors])
        .output()
        .unwrap();
    assert!(made.status.success(), "make_certs.sh: {}", String::from_utf8_lossy(&made.stderr));
}

/// A copy of `from` with each `(a, b)` replaced, `a` required.
pub fn rewrite(from: &Path, to: &Path, replace: &[(&str, String)]) -> PathBuf {
    let mut text = std::fs::read_to_string(from).unwrap();
    for (a, b) in replace {
        assert!(text.contains(a), "{} has no `{a}`", from.display());
        text = text.replace(a, b);
    }
    std::fs::write(to, text).unwrap();
    to.to_path_buf()
}

/// A scratch directory for one test.
pub fn scratch(test: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("reed-it-{test}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// A child process whose stderr goes to `log`; killed (SIGKILL) when dropped. Its
/// `RUST_LOG` is `REED_IT_RUST_LOG` where set (e.g. `info,zenoh_transport=debug` shows each
/// zenoh link's opening and closing), else `info,zenoh=warn,mujoco=error`.
pub struct Proc {
    pub name: String,
    pub child: Child,
    pub log: PathBuf,
    /// Leads a process group of its own, killed whole (a script's children with it).
    pub group: bool,
}

impl Proc {
    pub fn spawn(name: &str, program: &Path, args: &[String], log_dir: &Path) -> Proc {
        Proc::spawn_with_env(name, program, args, &[], log_dir)
    }

    /// [`Proc::spawn`] with `env` added to its environment.
    pub fn spawn_with_env(name: &str, program: &Path, args: &[String], env: &[(&str, String)], log_dir: &Path) -> Proc {
        Proc::start(name, program, args, env, false, log_dir)
    }

    fn start(name: &str, program: &Path, args: &[String], env: &[(&str, String)], group: bool, log_dir: &Path) -> Proc {
        use std::os::unix::process::CommandExt;
        let log = log_dir.join(format!("{name}.log"));
        let out = log_dir.join(format!("{name}.out"));
        let mut cmd = Command::new(program);
        if group {
            cmd.process_group(0);
        }
        let child = cmd
            .args(args)
            .env("RUST_LOG", std::env::var("REED_IT_RUST_LOG").unwrap_or("info,zenoh=warn,mujoco=error".into()))
            .envs(env.iter().map(|(k, v)| (k, v)))
            .stdout(Stdio::from(std::fs::File::create(&out).unwrap()))
            .stderr(Stdio::from(std::fs::File::create(&log).unwrap()))
            .spawn()
            .unwrap_or_else(|e| panic!("starting {}: {e}", program.display()));
        Proc { name: name.to_string(), child, log, group }
    }

    /// SIGKILL, as a crash would.
    pub fn kill9(&mut self) {
        if self.group {
            let _ = Command::new("kill")
                .args(["-KILL", "--", &format!("-{}", self.child.id())])
                .stderr(Stdio::null())
                .status();
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
    }

    pub fn log_text(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }

    pub fn stdout_text(&self) -> String {
        std::fs::read_to_string(self.log.with_extension("out")).unwrap_or_default()
    }

    /// Waits for the process to exit; panics with its log if it takes longer than `timeout`.
    pub fn wait_exit(&mut self, timeout: Duration) -> ExitStatus {
        let end = Instant::now() + timeout;
        loop {
            if let Some(s) = self.child.try_wait().unwrap() {
                return s;
            }
            if Instant::now() > end {
                let tail: String = self.log_text().lines().rev().take(30).collect::<Vec<_>>().join("\n");
                panic!("{} still running after {timeout:?}; its log (last lines first):\n{tail}", self.name);
            }
            std::thread::sleep(Duration::from_millis(100));
        }
    }

    pub fn running(&mut self) -> bool {
        self.child.try_wait().unwrap().is_none()
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        self.kill9();
    }
}

/// A finished `reed-local train` of `preset` in `dir/name` (its log in `dir/name.log`).
pub fn train(dir: &Path, preset: &str, name: &str) -> PathBuf {
    let args: Vec<String> = ["train", "--preset", preset, "--name", name, "--runs-dir"]
        .map(String::from)
        .into_iter()
        .chain([dir.display().to_string()])
        .collect();
    let mut p = Proc::spawn(name, &bin("reed-local"), &args, dir);
    assert!(p.wait_exit(Duration::from_secs(600)).success(), "{}", p.log_text());
    dir.join(name)
}

/// `deploy/run_local.sh` with `args`, as a user runs it, on the binaries these tests were
/// built with (`REED_BIN`: no set-up, no build); its stdout in `<name>.out`, stderr in
/// `<name>.log` under `log_dir`.
pub fn run_local(name: &str, args: &[&str], log_dir: &Path) -> Proc {
    let dir = bin("reed-learner").parent().unwrap().display().to_string();
    let args: Vec<String> = std::iter::once(root().join("deploy/run_local.sh").display().to_string())
        .chain(args.iter().map(|a| a.to_string()))
        .collect();
    Proc::start(name, Path::new("bash"), &args, &[("REED_BIN", dir)], true, log_dir)
}

/// Polls `f` every 100 ms until it returns true; panics with `what` after `timeout`.
pub fn wait_until(what: &str, timeout: Duration, mut f: impl FnMut() -> bool) {
    let end = Instant::now() + timeout;
    while !f() {
        assert!(Instant::now() < end, "timed out after {timeout:?} waiting for {what}");
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// Calls `put` at once and again every `every` until `done` returns true; panics with `what`
/// after `timeout`. For a test playing a peer: a zenoh put made before the link to the peer
/// is up (or before its subscription has reached this session) reaches no one, and a put
/// made once can be lost so on a loaded machine. The receiver must take a resend as one.
pub fn put_until(
    what: &str,
    timeout: Duration,
    every: Duration,
    mut put: impl FnMut(),
    mut done: impl FnMut() -> bool,
) {
    let mut last: Option<Instant> = None;
    wait_until(what, timeout, || {
        if last.is_none_or(|at| at.elapsed() >= every) {
            put();
            last = Some(Instant::now());
        }
        done()
    });
}

/// One distributed run on loopback: a learner listening on a free port, and the processes
/// that join it.
pub struct Cluster {
    pub run: String,
    pub dir: PathBuf,
    pub endpoint: String,
}

impl Cluster {
    pub fn new(test: &str) -> Cluster {
        let dir = scratch(test);
        Cluster { run: test.replace('_', "-"), dir, endpoint: format!("tcp/127.0.0.1:{}", free_port()) }
    }

    pub fn run_dir(&self) -> PathBuf {
        self.dir.join(&self.run)
    }

    pub fn learner(&self, preset: &str, extra: &[&str]) -> Proc {
        self.learner_as("learner", preset, extra)
    }

    /// A learner whose log is `<log_name>.log` (a restarted one keeps the first one's log).
    pub fn learner_as(&self, log_name: &str, preset: &str, extra: &[&str]) -> Proc {
        let mut args: Vec<String> = ["serve", "--preset", preset, "--name", &self.run, "--listen", &self.endpoint]
            .iter()
            .map(|s| s.to_string())
            .collect();
        args.extend(["--runs-dir".to_string(), self.dir.display().to_string()]);
        if !extra.iter().any(|a| a.starts_with("--zenoh-config")) {
            // (Tests that are not about credentials run open, as they always did.)
            args.push("--insecure-open".into());
        }
        args.extend(extra.iter().map(|s| s.to_string()));
        Proc::spawn(log_name, &bin("reed-learner"), &args, &self.dir)
    }

    /// `reed-teacher`'s arguments for the human teacher of this run, its page on `port` and
    /// its state in `<dir>/human`.
    pub fn human_teacher_args(&self, port: u16) -> Vec<String> {
        let (page, state) = (format!("127.0.0.1:{port}"), self.dir.join("human").display().to_string());
        ["serve", "--run", &self.run, "--human", "--page", &page, "--state-dir", &state, "--connect", &self.endpoint]
            .map(String::from)
            .to_vec()
    }

    pub fn teacher(&self, name: &str, extra: &[&str]) -> Proc {
        let mut args: Vec<String> =
            ["serve", "--run", &self.run, "--kind", "oracle", "--connect", &self.endpoint, "--id", name]
                .iter()
                .map(|s| s.to_string())
                .collect();
        args.extend(extra.iter().map(|s| s.to_string()));
        Proc::spawn(name, &bin("reed-teacher"), &args, &self.dir)
    }

    pub fn actor(&self, id: &str, seed: u32, log_name: &str) -> Proc {
        self.actor_of("cheetah-run", id, seed, log_name)
    }

    pub fn actor_of(&self, task: &str, id: &str, seed: u32, log_name: &str) -> Proc {
        self.actor_with(task, id, seed, log_name, &[])
    }

    /// An actor with extra flags (`--envs 2`, `--crash-after 600`, ...).
    pub fn actor_with(&self, task: &str, id: &str, seed: u32, log_name: &str, extra: &[&str]) -> Proc {
        let mut args: Vec<String> = [
            "run",
            "--run",
            &self.run,
            "--task",
            task,
            "--id",
            id,
            "--seed",
            &seed.to_string(),
            "--connect",
            &self.endpoint,
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        args.extend(extra.iter().map(|s| s.to_string()));
        Proc::spawn(log_name, &bin("reed-actor"), &args, &self.dir)
    }

    /// The run's metrics lines so far.
    pub fn metrics(&self) -> Vec<serde_json::Value> {
        let text = std::fs::read_to_string(self.run_dir().join(files::METRICS)).unwrap_or_default();
        // The whole lines (the learner may be writing the next): each one of the schema's
        // known kinds, so a writer that drifts from `reed_common::runlog` fails every test.
        let whole = &text[..text.rfind('\n').map_or(0, |i| i + 1)];
        for l in whole.lines() {
            match serde_json::from_str::<MetricsLine>(l) {
                Ok(MetricsLine::Other) => panic!("metrics.jsonl: a kind the schema does not know: {l}"),
                Ok(_) => {}
                Err(e) => panic!("metrics.jsonl: not a metrics line ({e}): {l}"),
            }
        }
        whole.lines().map(|l| serde_json::from_str(l).expect("checked above")).collect()
    }

    /// The label log's lines, each a `runlog::LabelLine`.
    pub fn labels(&self) -> Vec<serde_json::Value> {
        let text = std::fs::read_to_string(self.run_dir().join(files::LABELS)).unwrap_or_default();
        let (_, bad) = parse_labels(&text);
        assert!(bad.is_empty(), "labels.log lines {bad:?} are not label lines:\n{text}");
        text.lines().map(|l| serde_json::from_str(l).expect("checked above")).collect()
    }

    /// Steps the learner has reached, by its latest metrics line.
    pub fn step(&self) -> u64 {
        self.metrics().iter().filter_map(|v| v["step"].as_u64()).max().unwrap_or(0)
    }
}

/// Every (query, pair) appears once and each query has `per_query` pairs.
pub fn assert_labels_exact(labels: &[serde_json::Value], queries: u64, per_query: u64) {
    let mut seen = std::collections::BTreeSet::new();
    for l in labels {
        let key = (l["query"].as_u64().unwrap(), l["pair"].as_u64().unwrap());
        assert!(seen.insert(key), "label for query {} pair {} twice", key.0, key.1);
    }
    let want: std::collections::BTreeSet<(u64, u64)> =
        (0..queries).flat_map(|q| (0..per_query).map(move |p| (q, p))).collect();
    assert_eq!(seen, want, "every label exactly once");
}

/// The TCP ports process `pid` listens on (its sockets in `/proc/PID/fd` matched against the
/// listening entries of `/proc/net/tcp` and `tcp6`).
pub fn listening_tcp_ports(pid: u32) -> Vec<u16> {
    let inodes: std::collections::HashSet<String> = std::fs::read_dir(format!("/proc/{pid}/fd"))
        .map(|d| {
            d.filter_map(|e| std::fs::read_link(e.ok()?.path()).ok())
                .filter_map(|l| l.to_string_lossy().strip_prefix("socket:[")?.strip_suffix(']').map(String::from))
                .collect()
        })
        .unwrap_or_default();
    let mut ports = Vec::new();
    for table in ["/proc/net/tcp", "/proc/net/tcp6"] {
        for line in std::fs::read_to_string(table).unwrap_or_default().lines().skip(1) {
            let f: Vec<&str> = line.split_whitespace().collect();
            // local_address is field 1 (ADDR:PORT in hex), st field 3 (0A: LISTEN), inode field 9.
            if f.len() > 9
                && f[3] == "0A"
                && inodes.contains(f[9])
                && let Some(port) = f[1].rsplit(':').next().and_then(|p| u16::from_str_radix(p, 16).ok())
            {
                ports.push(port);
            }
        }
    }
    ports
}

/// A test-made cheetah actor `id` (one env, a wide credit window) joins the run of `keys`
/// through `session`, resending its Join until the learner logs it.
pub fn join_as_test_actor(session: &zenoh::Session, keys: &reed_common::keys::RunKeys, learner: &Proc, id: &str) {
    use zenoh::Wait;
    let join = reed_net::wire::encode(&reed_net::wire::Join {
        actor: id.into(),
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
    wait_until(&format!("the learner to take {id}'s join"), Duration::from_secs(60), || {
        session.put(keys.join(id).unwrap(), join.clone()).wait().unwrap();
        std::thread::sleep(Duration::from_millis(200));
        learner.log_text().contains(&format!("actor joined actor={id}"))
    });
}

/// A cheetah-run batch of `steps` steps of `actor`'s incarnation, all zeros and no episode's
/// end: what a test-made actor sends, its fields set with `..cheetah_batch(...)`.
pub fn cheetah_batch(actor: &str, incarnation: u64, seq: u64, steps: usize) -> reed_net::wire::TransitionBatch {
    reed_net::wire::TransitionBatch {
        actor: actor.into(),
        incarnation,
        seq,
        env: 0,
        policy_version: 0,
        obs_dim: 17,
        act_dim: 6,
        qpos_dim: 9,
        obs: vec![0.0; steps * 17],
        action: vec![0.0; steps * 6],
        sample: vec![],
        next_obs: vec![0.0; steps * 17],
        reward: vec![0.0; steps],
        terminal: vec![false; steps],
        episode_end: vec![false; steps],
        qpos: vec![0.0; steps * 9],
    }
}
