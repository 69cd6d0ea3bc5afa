//! A real one-node Slurm cluster for a test: Debian's `munged`, `slurmctld` and `slurmd`
//! (slurm-wlm 22.05, installed by `deploy/setup.sh --slurm`), configured in the test's own
//! scratch directory with its own munge key and free ports, started in the foreground and
//! stopped when the value is dropped (every job of it cancelled first). `slurm.conf` is the
//! smallest that runs jobs on a machine without cgroups or systemd: `proctrack/linuxproc`,
//! `task/none`, no accounting daemon.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use crate::{Proc, free_port, wait_until};

pub struct SlurmCluster {
    pub dir: PathBuf,
    pub conf: PathBuf,
    pub node: String,
    /// Dropped last: munged (the daemons authenticate through it until they stop).
    daemons: Vec<Proc>,
}

/// The daemons' programs, and where a test finds them missing.
const PROGRAMS: [&str; 7] = ["munged", "slurmctld", "slurmd", "sbatch", "squeue", "scontrol", "scancel"];

impl SlurmCluster {
    pub fn start(test: &str) -> SlurmCluster {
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
        for d in ["state", "spool", "logs"] {
            std::fs::create_dir_all(dir.join(d)).unwrap();
        }
        let node = std::fs::read_to_string("/proc/sys/kernel/hostname").unwrap().trim().to_string();
        let socket = dir.join("munge.socket");
        let user =
            String::from_utf8(Command::new("id").arg("-un").output().unwrap().stdout).unwrap().trim().to_string();
        let cpus = std::thread::available_parallelism().map_or(2, |n| n.get());
        let d = |f: &str| dir.join(f).display().to_string();
        let conf = dir.join("slurm.conf");
        std::fs::write(
            &conf,
            format!(
                "ClusterName=reedtest\nSlurmctldHost={node}\nSlurmctldPort={}\nSlurmdPort={}\n\
                 AuthType=auth/munge\nAuthInfo=socket={}\nCredType=cred/munge\n\
                 ProctrackType=proctrack/linuxproc\nTaskPlugin=task/none\nSlurmUser={user}\nSlurmdUser={user}\n\
                 StateSaveLocation={}\nSlurmdSpoolDir={}\nSlurmctldPidFile={}\nSlurmdPidFile={}\n\
                 SlurmctldLogFile={}\nSlurmdLogFile={}\nSchedulerType=sched/backfill\n\
                 SelectType=select/cons_tres\nSelectTypeParameters=CR_Core\nReturnToService=2\nMpiDefault=none\n\
                 JobAcctGatherType=jobacct_gather/none\nAccountingStorageType=accounting_storage/none\n\
                 MinJobAge=600\nKillWait=30\n\
                 NodeName={node} CPUs={cpus} RealMemory=4000 State=UNKNOWN\n\
                 PartitionName=debug Nodes={node} Default=YES MaxTime=INFINITE State=UP\n",
                free_port(),
                free_port(),
                socket.display(),
                d("state"),
                d("spool"),
                d("slurmctld.pid"),
                d("slurmd.pid"),
                d("logs/slurmctld.log"),
                d("logs/slurmd.log"),
            ),
        )
        .unwrap();
        let logs = dir.join("logs");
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
        let f = ["-D".to_string(), "-f".into(), conf.display().to_string()];
        let ctld = Proc::spawn("slurmctld", Path::new("slurmctld"), &f, &logs);
        let slurmd = Proc::spawn("slurmd", Path::new("slurmd"), &f, &logs);
        let c = SlurmCluster { dir, conf, node, daemons: vec![slurmd, ctld, munged] };
        wait_until("the node idle in sinfo", Duration::from_secs(60), || {
            c.command("sinfo")
                .args(["-h", "-o", "%T"])
                .output()
                .is_ok_and(|o| String::from_utf8_lossy(&o.stdout).trim() == "idle")
        });
        c
    }

    /// One of Slurm's commands (or any program) pointed at this cluster.
    pub fn command(&self, program: &str) -> Command {
        let mut c = Command::new(program);
        c.env("SLURM_CONF", &self.conf);
        c
    }

    /// A Slurm command's stdout; panics with its stderr if it fails.
    pub fn run(&self, program: &str, args: &[&str]) -> String {
        let out = self.command(program).args(args).output().unwrap();
        assert!(out.status.success(), "{program} {args:?}: {}", String::from_utf8_lossy(&out.stderr));
        String::from_utf8_lossy(&out.stdout).into_owned()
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
        wait_until(&format!("{job} pending"), Duration::from_secs(60), || {
            self.queue().iter().any(|l| l.starts_with(&format!("{job}|PENDING")))
        });
        std::thread::sleep(Duration::from_secs(5));
        self.run("scontrol", &["update", &format!("JobId={job}"), "StartTime=now"]);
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
    }
}
