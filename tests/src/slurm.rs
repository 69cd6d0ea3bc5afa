//! A real Slurm cluster for a test: Debian's `munged`, `slurmctld` and `slurmd` (slurm-wlm
//! 22.05, installed by `deploy/setup.sh --slurm`), configured in the test's own scratch
//! directory with its own munge key and free ports, started in the foreground and stopped
//! when the value is dropped (every job of it cancelled first). `slurm.conf` is the smallest
//! that runs jobs on a machine without cgroups or systemd: `proctrack/linuxproc`,
//! `task/none`, no accounting daemon.
//!
//! One node is this host. Two or more are hosts of `deploy/multihost/sim.sh` (network
//! namespaces on one switch, root): the controller on `ctl` (10.77.0.1), node `nK` on
//! 10.77.0.(K+1) with a hostname of its own (a UTS namespace) and one CPU. They share this
//! machine's file system, as a cluster's nodes share theirs, and munged's socket on it.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use crate::{Proc, free_port, root, wait_until};

pub struct SlurmCluster {
    pub dir: PathBuf,
    pub conf: PathBuf,
    /// The nodes' names (this host's, for one node).
    pub nodes: Vec<String>,
    /// The `sim.sh` network of a cluster of several nodes.
    net: Option<String>,
    /// Dropped in order, munged last (the daemons authenticate through it until they stop).
    daemons: Vec<Proc>,
}

/// The daemons' programs, and where a test finds them missing.
const PROGRAMS: [&str; 7] = ["munged", "slurmctld", "slurmd", "sbatch", "squeue", "scontrol", "scancel"];

impl SlurmCluster {
    /// A one-node cluster: this host.
    pub fn start(test: &str) -> SlurmCluster {
        SlurmCluster::start_nodes(test, 1)
    }

    pub fn start_nodes(test: &str, nodes: usize) -> SlurmCluster {
        for p in PROGRAMS {
            let found = ["/usr/sbin", "/usr/bin", "/sbin", "/bin"].iter().any(|d| Path::new(d).join(p).exists());
            assert!(found, "{p} is not installed: run `deploy/setup.sh --slurm` (deploy/test.sh does)");
        }
        use std::os::unix::fs::PermissionsExt;
        let dir = crate::scratch(test);
        // munged wants its socket's directory open to all, its key's closed to all but it.
        std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o755)).unwrap();
        let key_dir = dir.join("munge-key");
        std::fs::create_dir_all(&key_dir).unwrap();
        std::fs::set_permissions(&key_dir, std::fs::Permissions::from_mode(0o700)).unwrap();
        let key = key_dir.join("munge.key");
        let bytes: Vec<u8> = (0..1024).map(|_| rand::random::<u8>()).collect();
        std::fs::write(&key, bytes).unwrap();
        std::fs::set_permissions(&key, std::fs::Permissions::from_mode(0o400)).unwrap();
        let logs = dir.join("logs");
        std::fs::create_dir_all(dir.join("state")).unwrap();
        std::fs::create_dir_all(&logs).unwrap();
        let d = |f: &str| dir.join(f).display().to_string();

        let net = (nodes > 1).then(|| format!("sl{}", std::process::id() % 1_000_000));
        let (controller, names, node_lines) = match &net {
            None => {
                let node = std::fs::read_to_string("/proc/sys/kernel/hostname").unwrap().trim().to_string();
                let cpus = std::thread::available_parallelism().map_or(2, |n| n.get());
                let line = format!("NodeName={node} CPUs={cpus} RealMemory=4000 State=UNKNOWN\n");
                (node.clone(), vec![node], line)
            }
            Some(net) => {
                let names: Vec<String> = (1..=nodes).map(|k| format!("n{k}")).collect();
                let sim = Command::new("bash")
                    .arg(root().join("deploy/multihost/sim.sh"))
                    .args(["up", net, "ctl"])
                    .args(&names)
                    .output()
                    .unwrap();
                assert!(sim.status.success(), "sim.sh up: {}", String::from_utf8_lossy(&sim.stderr));
                let lines: String = (0..nodes)
                    .map(|i| {
                        format!(
                            "NodeName={} NodeAddr=10.77.0.{} CPUs=1 RealMemory=2000 State=UNKNOWN\n",
                            names[i],
                            i + 2
                        )
                    })
                    .collect();
                ("ctl(10.77.0.1)".to_string(), names, lines)
            }
        };
        let user =
            String::from_utf8(Command::new("id").arg("-un").output().unwrap().stdout).unwrap().trim().to_string();
        let socket = dir.join("munge.socket");
        let conf = dir.join("slurm.conf");
        let text = [
            "ClusterName=reedtest".to_string(),
            format!("SlurmctldHost={controller}"),
            format!("SlurmctldPort={}", free_port()),
            format!("SlurmdPort={}", free_port()),
            "AuthType=auth/munge".into(),
            format!("AuthInfo=socket={}", socket.display()),
            "CredType=cred/munge".into(),
            "ProctrackType=proctrack/linuxproc".into(),
            "TaskPlugin=task/none".into(),
            format!("SlurmUser={user}"),
            format!("SlurmdUser={user}"),
            format!("StateSaveLocation={}", d("state")),
            format!("SlurmdSpoolDir={}-%n", d("spool")),
            format!("SlurmctldPidFile={}", d("slurmctld.pid")),
            format!("SlurmdPidFile={}-%n", d("slurmd.pid")),
            format!("SlurmctldLogFile={}", d("logs/slurmctld.log")),
            format!("SlurmdLogFile={}-%n", d("logs/slurmd.log")),
            "SchedulerType=sched/backfill".into(),
            "SelectType=select/cons_tres".into(),
            "SelectTypeParameters=CR_Core".into(),
            "ReturnToService=2".into(),
            "MpiDefault=none".into(),
            "JobAcctGatherType=jobacct_gather/none".into(),
            "AccountingStorageType=accounting_storage/none".into(),
            "MinJobAge=600".into(),
            "KillWait=30".into(),
            // A node silent for 10 s is down (its jobs requeued), not after Slurm's 300 s.
            "SlurmdTimeout=10".into(),
            format!(
                "{}PartitionName=debug Nodes={} Default=YES MaxTime=INFINITE State=UP",
                node_lines,
                names.join(",")
            ),
        ]
        .join("\n");
        std::fs::write(&conf, text + "\n").unwrap();
        for n in &names {
            std::fs::create_dir_all(format!("{}-{n}", d("spool"))).unwrap();
        }

        let munged = Proc::spawn(
            "munged",
            Path::new("munged"),
            &[
                "-F".into(),
                format!("--key-file={}", key.display()),
                format!("--socket={}", socket.display()),
                format!("--pid-file={}", d("munged.pid")),
                format!("--log-file={}", d("logs/munged.log")),
                format!("--seed-file={}", d("munge.seed")),
            ],
            &logs,
        );
        wait_until("munged's socket", Duration::from_secs(20), || socket.exists());
        let conf_s = conf.display().to_string();
        let mut daemons = Vec::new();
        match &net {
            None => {
                let f = ["-D".to_string(), "-f".into(), conf_s.clone()];
                daemons.push(Proc::spawn("slurmd", Path::new("slurmd"), &f, &logs));
                daemons.push(Proc::spawn("slurmctld", Path::new("slurmctld"), &f, &logs));
            }
            Some(net) => {
                // `nsenter --net`, not `ip netns exec`: that mounts a sysfs of its own, without
                // /sys/fs/cgroup, and slurmd does not start without it.
                let on = |h: &str, daemon: &str| -> Vec<String> {
                    let node = if daemon == "slurmd" { format!("-N {h}") } else { String::new() };
                    let exec = format!("hostname {h} && exec {daemon} -D -f {conf_s} {node}");
                    let ns = format!("--net=/var/run/netns/{net}-{h}");
                    [ns, "unshare".into(), "--uts".into(), "sh".into(), "-c".into(), exec].to_vec()
                };
                for n in &names {
                    daemons.push(Proc::spawn(&format!("slurmd-{n}"), Path::new("nsenter"), &on(n, "slurmd"), &logs));
                }
                daemons.push(Proc::spawn("slurmctld", Path::new("nsenter"), &on("ctl", "slurmctld"), &logs));
            }
        }
        daemons.push(munged);
        let c = SlurmCluster { dir, conf, nodes: names, net, daemons };
        let idle = vec!["idle"; nodes].join("\n");
        wait_until("every node idle in sinfo", Duration::from_secs(60), || {
            c.command("sinfo")
                .args(["-h", "-N", "-o", "%T"])
                .output()
                .is_ok_and(|o| String::from_utf8_lossy(&o.stdout).trim() == idle)
        });
        c
    }

    /// One of Slurm's commands (or any program) pointed at this cluster; for a cluster of
    /// several nodes, run on the controller's host.
    pub fn command(&self, program: &str) -> Command {
        let mut c = match &self.net {
            None => Command::new(program),
            Some(net) => {
                let mut c = Command::new("nsenter");
                c.arg(format!("--net=/var/run/netns/{net}-ctl")).arg(program);
                c
            }
        };
        c.env("SLURM_CONF", &self.conf);
        c
    }

    /// A Slurm command's stdout; panics with its stderr if it fails.
    pub fn run(&self, program: &str, args: &[&str]) -> String {
        let out = self.command(program).args(args).output().unwrap();
        assert!(out.status.success(), "{program} {args:?}: {}", String::from_utf8_lossy(&out.stderr));
        String::from_utf8_lossy(&out.stdout).into_owned()
    }

    /// `reed-exp ARGS` against this cluster: whether it succeeded, and its stdout then stderr.
    pub fn reed_exp(&self, args: &[&str]) -> (bool, String) {
        let o = self.command(&crate::bin("reed-exp").display().to_string()).args(args).output().unwrap();
        (o.status.success(), format!("{}{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr)))
    }

    /// `squeue`'s lines (`%i|%T|%N|%r`: id, state, node, reason), one per array task.
    pub fn queue(&self) -> Vec<String> {
        self.run("squeue", &["-h", "-r", "-o", "%i|%T|%N|%r"]).lines().map(str::to_string).collect()
    }

    /// A requeued job waits two minutes by Slurm's rule (`BeginTime`): the test's cluster
    /// lets it go 5 s after it is pending. (Not at once: slurmd refuses to launch a job it
    /// is still killing — "Job N already killed, do not launch batch job" — and the job ends
    /// failed.)
    pub fn release(&self, job: &str) {
        wait_until(&format!("{job} pending"), Duration::from_secs(120), || {
            self.queue().iter().any(|l| l.starts_with(&format!("{job}|PENDING")))
        });
        std::thread::sleep(Duration::from_secs(5));
        self.run("scontrol", &["update", &format!("JobId={job}"), "StartTime=now"]);
    }

    /// A node dies: every process on it (its slurmd, the jobs' slurmstepd and everything they
    /// run) is SIGKILLed. Its runs' locks stay behind, naming it.
    pub fn kill_node(&self, node: &str) {
        let net = self.net.as_ref().expect("a node of a cluster of several");
        let pids = Command::new("ip").args(["netns", "pids", &format!("{net}-{node}")]).output().unwrap();
        for pid in String::from_utf8_lossy(&pids.stdout).split_whitespace() {
            let _ = Command::new("kill").args(["-KILL", pid]).status();
        }
    }
}

impl Drop for SlurmCluster {
    fn drop(&mut self) {
        // Jobs first: their processes are slurmstepd's, not the daemons' children.
        let _ = self.command("scancel").args(["--full", "--me"]).output();
        for _ in 0..100 {
            if self.command("squeue").args(["-h"]).output().is_ok_and(|o| o.stdout.is_empty()) {
                break;
            }
            std::thread::sleep(Duration::from_millis(100));
        }
        self.daemons.clear();
        if let Some(net) = &self.net {
            let _ = Command::new("bash").arg(root().join("deploy/multihost/sim.sh")).args(["down", net]).output();
        }
        // A passed test leaves nothing (its matrices' binary copies are ~100 MB); a failed
        // one keeps its directory, logs and runs, to be read.
        if !std::thread::panicking() {
            let _ = std::fs::remove_dir_all(&self.dir);
        }
    }
}
