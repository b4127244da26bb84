//! `bicql sweep --slurm` on a real Slurm: a throwaway single-node cluster (munged, slurmctld and
//! slurmd as child processes of this test, a generated `slurm.conf` in a temporary folder),
//! a tiny sweep submitted as a job array, one task cancelled mid-run, the resubmission resuming
//! it from its checkpoint, the results identical to a local sweep's, and the cluster torn down
//! with no process left behind.
//!
//! Needs root and Debian's `slurm-wlm` and `munge` (`scripts/setup-system.sh` installs them);
//! where they are missing the test fails and says so: it never passes without a cluster. Uses
//! Slurm's default ports (6817, 6818) on 127.0.0.1, so one such test at a time per machine.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

fn text(o: &Output) -> String {
    format!("{}{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr))
}

/// A single-node cluster in a temporary folder; dropping it cancels every job, stops the
/// daemons by their pids and removes the folder.
struct Cluster {
    dir: PathBuf,
    daemons: Vec<(&'static str, Child)>,
}

impl Cluster {
    fn up() -> Cluster {
        let uid = std::fs::read_to_string("/proc/self/status")
            .unwrap_or_default()
            .lines()
            .find_map(|l| l.strip_prefix("Uid:").map(|u| u.split_whitespace().next().unwrap_or("").to_string()));
        assert_eq!(
            uid.as_deref(),
            Some("0"),
            "the Slurm test starts slurmctld and slurmd, which needs root (CI runs as root); \
             run the tests as root, or this test alone will fail"
        );
        for daemon in ["/usr/sbin/munged", "/usr/sbin/slurmctld", "/usr/sbin/slurmd", "/usr/bin/sbatch"] {
            assert!(
                Path::new(daemon).exists(),
                "{daemon} is missing: install Slurm with scripts/setup-system.sh \
                 (apt-get install --no-install-recommends slurm-wlm munge)"
            );
        }
        let dir = std::env::temp_dir().join(format!("bicql-slurm-test-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        for sub in ["state", "spool", "log"] {
            std::fs::create_dir_all(dir.join(sub)).unwrap();
        }
        // munged refuses a socket folder that others cannot enter.
        run("chmod", &["755", dir.to_str().unwrap()]);
        let mut key = [0u8; 1024];
        std::io::Read::read_exact(&mut std::fs::File::open("/dev/urandom").unwrap(), &mut key).unwrap();
        std::fs::write(dir.join("munge.key"), key).unwrap();
        run("chmod", &["600", dir.join("munge.key").to_str().unwrap()]);
        let mut cluster = Cluster { dir: dir.clone(), daemons: Vec::new() };
        let p = |name: &str| dir.join(name).display().to_string();
        let log = |name: &str| std::fs::File::create(dir.join("log").join(name)).unwrap();
        let munged = Command::new("/usr/sbin/munged")
            .args(["-F", "--socket", &p("munge.sock"), "--key-file", &p("munge.key")])
            .args(["--pid-file", &p("munged.pid"), "--seed-file", &p("munged.seed")])
            .stdout(log("munged.out"))
            .stderr(log("munged.err"))
            .spawn()
            .unwrap();
        cluster.daemons.push(("munged", munged));
        cluster.wait_until("munged's socket", || dir.join("munge.sock").exists());

        let node = String::from_utf8(Command::new("/usr/sbin/slurmd").arg("-C").output().unwrap().stdout).unwrap();
        let node = node.lines().next().unwrap_or_default().to_string();
        let host = node.split_whitespace().next().and_then(|w| w.strip_prefix("NodeName=")).unwrap().to_string();
        let conf = format!(
            "ClusterName=bicqltest\nSlurmctldHost={host}(127.0.0.1)\nAuthType=auth/munge\nCredType=cred/munge\n\
             AuthInfo=socket={sock}\nSlurmUser=root\nSlurmdUser=root\nStateSaveLocation={state}\n\
             SlurmdSpoolDir={spool}\nSlurmctldPidFile={d}/slurmctld.pid\nSlurmdPidFile={d}/slurmd.pid\n\
             SlurmctldLogFile={d}/log/slurmctld.log\nSlurmdLogFile={d}/log/slurmd.log\n\
             ProctrackType=proctrack/linuxproc\nTaskPlugin=task/none\nSwitchType=switch/none\nMpiDefault=none\n\
             MailProg=/bin/true\nSchedulerType=sched/backfill\nSelectType=select/cons_tres\n\
             SelectTypeParameters=CR_Core\nEnforcePartLimits=ALL\nReturnToService=2\nMinJobAge=600\n\
             KillWait=5\nAccountingStorageType=accounting_storage/none\nJobAcctGatherType=jobacct_gather/none\n\
             JobCompType=jobcomp/none\n{node} NodeAddr=127.0.0.1 State=UNKNOWN\n\
             PartitionName=test Nodes=ALL Default=YES MaxTime=INFINITE State=UP\n",
            sock = p("munge.sock"),
            state = p("state"),
            spool = p("spool"),
            d = dir.display(),
        );
        std::fs::write(dir.join("slurm.conf"), conf).unwrap();
        let ctld = cluster
            .command("/usr/sbin/slurmctld")
            .args(["-D", "-i"])
            .stdout(log("slurmctld.out"))
            .stderr(log("slurmctld.err"))
            .spawn()
            .unwrap();
        cluster.daemons.push(("slurmctld", ctld));
        let slurmd = cluster
            .command("/usr/sbin/slurmd")
            .args(["-D", "-N", &host])
            .stdout(log("slurmd.out"))
            .stderr(log("slurmd.err"))
            .spawn()
            .unwrap();
        cluster.daemons.push(("slurmd", slurmd));
        cluster.wait_until("the node to be idle (sinfo)", || {
            cluster.command("sinfo").args(["-h", "-N", "-o", "%T"]).output().is_ok_and(|o| o.stdout == b"idle\n")
        });
        cluster
    }

    /// A command that talks to this cluster.
    fn command(&self, program: &str) -> Command {
        let mut c = Command::new(program);
        c.env("SLURM_CONF", self.dir.join("slurm.conf")).stdin(Stdio::null());
        c
    }

    fn wait_until(&self, what: &str, mut done: impl FnMut() -> bool) {
        let deadline = Instant::now() + Duration::from_secs(30);
        while !done() {
            if Instant::now() > deadline {
                let logs: String = std::fs::read_dir(self.dir.join("log"))
                    .unwrap()
                    .flatten()
                    .map(|e| {
                        format!(
                            "== {}\n{}\n",
                            e.path().display(),
                            std::fs::read_to_string(e.path()).unwrap_or_default()
                        )
                    })
                    .collect();
                panic!("no {what} within 30 s; the daemons' logs:\n{logs}");
            }
            std::thread::sleep(Duration::from_millis(100));
        }
    }

    /// Waits until Slurm lists no task of `job` as pending or running.
    fn wait_job(&self, job: &str) {
        let deadline = Instant::now() + Duration::from_secs(600);
        loop {
            let o = self.command("squeue").args(["-h", "-r", "-j", job, "-o", "%i %T"]).output().unwrap();
            assert!(o.status.success(), "squeue: {}", text(&o));
            let out = String::from_utf8_lossy(&o.stdout).to_string();
            if !out.lines().any(|l| ["PENDING", "RUNNING", "COMPLETING", "CONFIGURING"].iter().any(|s| l.contains(s))) {
                return;
            }
            assert!(Instant::now() < deadline, "job {job} still in the queue after 10 minutes:\n{out}");
            std::thread::sleep(Duration::from_millis(250));
        }
    }

    /// The pids of the daemons (for the check that none survives the teardown).
    fn pids(&self) -> Vec<u32> {
        self.daemons.iter().map(|(_, c)| c.id()).collect()
    }
}

impl Drop for Cluster {
    fn drop(&mut self) {
        // Jobs first, while the daemons still run: slurmstepd outlives slurmd otherwise.
        if let Ok(mut c) = self.command("scancel").args(["--user=root"]).spawn() {
            let _ = c.wait();
        }
        let deadline = Instant::now() + Duration::from_secs(20);
        while Instant::now() < deadline {
            match self.command("squeue").arg("-h").output() {
                Ok(o) if o.status.success() && !o.stdout.is_empty() => std::thread::sleep(Duration::from_millis(200)),
                _ => break,
            }
        }
        // slurmd, slurmctld, munged: TERM, then KILL after 10 s.
        for (_, child) in self.daemons.iter_mut().rev() {
            let _ = Command::new("kill").args(["-TERM", &child.id().to_string()]).status();
            let deadline = Instant::now() + Duration::from_secs(10);
            while child.try_wait().ok().flatten().is_none() && Instant::now() < deadline {
                std::thread::sleep(Duration::from_millis(100));
            }
            let _ = child.kill();
            let _ = child.wait();
        }
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

fn run(program: &str, args: &[&str]) {
    let o = Command::new(program).args(args).output().unwrap();
    assert!(o.status.success(), "{program} {args:?}: {}", text(&o));
}

fn alive(pid: &str) -> bool {
    let stat = std::fs::read_to_string(Path::new("/proc").join(pid).join("stat")).unwrap_or_default();
    !stat.is_empty() && !stat.contains(") Z ")
}

/// Processes whose command line mentions `needle`.
fn processes_mentioning(needle: &str) -> Vec<String> {
    std::fs::read_dir("/proc")
        .unwrap()
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().bytes().all(|b| b.is_ascii_digit()))
        .filter_map(|e| {
            let cmd = std::fs::read(e.path().join("cmdline")).ok()?;
            let cmd = String::from_utf8_lossy(&cmd).replace('\0', " ");
            (cmd.contains(needle) && alive(&e.file_name().to_string_lossy())).then_some(cmd)
        })
        .collect()
}

#[test]
fn a_sweep_runs_as_a_slurm_array_and_a_cancelled_task_resumes_on_resubmission() {
    let work = std::env::temp_dir().join(format!("bicql-slurm-sweep-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&work);
    std::fs::create_dir_all(&work).unwrap();
    let shipped = Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/sweeps/tiny.toml");
    let spec = work.join("tiny.toml");
    // Three seeds, and SAC long enough (20,000 env steps, its tiny networks: seconds) that the task cancelled
    // after its first checkpoint (at 500) is still in SAC when the cancel lands, also on a loaded machine.
    let tiny = std::fs::read_to_string(shipped).unwrap();
    assert!(tiny.contains("\nseeds = 2\n") && tiny.contains("\ntotal_steps = 2000\n"));
    let tiny =
        tiny.replace("\nseeds = 2\n", "\nseeds = 3\n").replace("\ntotal_steps = 2000\n", "\ntotal_steps = 20000\n");
    std::fs::write(&spec, tiny).unwrap();
    let ids = ["hopper-1traj-gated-seed0", "hopper-1traj-gated-seed1", "hopper-1traj-gated-seed2"];
    let (local, slurm) = (work.join("local"), work.join("slurm"));

    // The reference: the same sweep on local workers, one thread per job as the array tasks.
    let o = Command::new(env!("CARGO_BIN_EXE_bicql"))
        .args(["sweep", spec.to_str().unwrap(), "--out", local.to_str().unwrap(), "--local", "2"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", text(&o));

    let cluster = Cluster::up();
    let daemons = cluster.pids();
    let bicql = |args: &[&str]| {
        let mut c = cluster.command(env!("CARGO_BIN_EXE_bicql"));
        // Exported to the array tasks (sbatch's default --export=ALL): the resume is logged.
        c.env("RUST_LOG", "bicql_core=info").args(["sweep", spec.to_str().unwrap(), "--out", slurm.to_str().unwrap()]);
        c.args(args).output().unwrap()
    };
    // --dry-run prints the script and submits nothing.
    let o = bicql(&["--slurm", "--dry-run", "--time", "00:10:00"]);
    assert!(o.status.success(), "{}", text(&o));
    let script = text(&o);
    assert!(script.starts_with("#!/bin/bash\n") && script.contains("#SBATCH --array=0-2\n"), "{script}");
    assert!(script.contains("#SBATCH --cpus-per-task=1\n") && script.contains("#SBATCH --time=00:10:00\n"), "{script}");
    assert!(!slurm.join("slurm/submissions.json").exists());

    // The array: 3 tasks, 2 at a time on the 2 CPUs.
    let o = bicql(&["--slurm", "--time", "00:10:00"]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("with 3 of 3 jobs"), "{}", text(&o));
    let first: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(slurm.join("slurm/submissions.json")).unwrap()).unwrap();
    let job = first[0]["job_id"].as_str().unwrap().to_string();
    assert_eq!(first[0]["ids"][0], ids[0]);
    // Cancel the first task once its SAC has a checkpoint.
    let checkpoint = slurm.join("jobs").join(ids[0]).join("sac/checkpoints/LATEST");
    let deadline = Instant::now() + Duration::from_secs(300);
    while !checkpoint.exists() {
        assert!(Instant::now() < deadline, "no SAC checkpoint of {} within 5 minutes", ids[0]);
        std::thread::sleep(Duration::from_millis(10));
    }
    let status_while_running = Command::new(env!("CARGO_BIN_EXE_bicql"))
        .env("SLURM_CONF", cluster.dir.join("slurm.conf"))
        .args(["sweep", "status", slurm.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(text(&status_while_running).contains(&format!("running  {}", ids[0])), "{}", text(&status_while_running));
    let o = cluster.command("scancel").arg(format!("{job}_0")).output().unwrap();
    assert!(o.status.success(), "{}", text(&o));
    cluster.wait_job(&job);
    assert!(!slurm.join("jobs").join(ids[0]).join("result.json").exists(), "cancelled after it had finished");
    for (i, id) in ids.iter().enumerate().skip(1) {
        let log = std::fs::read_to_string(slurm.join(format!("logs/slurm-{job}_{i}.out"))).unwrap();
        assert!(
            log.contains(&format!("bicql sweep run-job: {id} with 1 thread(s)")) && log.contains("report:"),
            "{log}"
        );
    }
    let status = Command::new(env!("CARGO_BIN_EXE_bicql"))
        .env("SLURM_CONF", cluster.dir.join("slurm.conf"))
        .args(["sweep", "status", slurm.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(text(&status).contains("2/3 done, 0 running, 0 failed, 1 pending"), "{}", text(&status));

    // Resubmitted: only the cancelled job runs, from its checkpoint.
    let o = bicql(&["--slurm", "--time", "00:10:00", "--wait"]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("with 1 of 3 jobs") && text(&o).contains("3/3 done"), "{}", text(&o));
    let subs: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(slurm.join("slurm/submissions.json")).unwrap()).unwrap();
    let second = subs[1]["job_id"].as_str().unwrap();
    let log = std::fs::read_to_string(slurm.join(format!("logs/slurm-{second}_0.out"))).unwrap();
    assert!(log.contains("resumed from") && log.contains("report:"), "{log}");
    // Identical to the local sweep's files.
    for id in ids {
        for file in
            ["result.json", "audit.json", "irl/iterations.csv", "sac/episodes.csv", "sac/policy/policy.safetensors"]
        {
            let a = std::fs::read(local.join("jobs").join(id).join(file)).unwrap();
            let b = std::fs::read(slurm.join("jobs").join(id).join(file)).unwrap();
            assert!(a == b, "{id}/{file} differs between the local and the Slurm sweep");
        }
    }
    // Nothing more to submit.
    let o = bicql(&["--slurm"]);
    assert!(text(&o).contains("nothing to submit"), "{}", text(&o));
    // bicql figures merges the array's runs.
    let figures = work.join("figures");
    let o = Command::new(env!("CARGO_BIN_EXE_bicql"))
        .args(["figures", slurm.join("jobs").to_str().unwrap(), "--out", figures.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", text(&o));
    let table = std::fs::read_to_string(figures.join("figures.md")).unwrap();
    assert!(table.contains("| quick-gated | 1 | hopper | 3 |"), "the three seeds in one cell: {table}");

    // Down: no daemon, step or job process left.
    drop(cluster);
    for pid in daemons {
        assert!(!alive(&pid.to_string()), "daemon {pid} survived the teardown");
    }
    let left = processes_mentioning(slurm.to_str().unwrap());
    assert!(left.is_empty(), "left behind: {left:?}");
    std::fs::remove_dir_all(&work).unwrap();
}
