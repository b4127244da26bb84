//! `bicql sweep --local`: worker processes, a failed job among finished ones, and a sweep whose
//! worker and then coordinator are killed with SIGKILL, started again, ending with the same
//! files as a sweep that never stopped. (The Slurm path is tests/slurm.rs.)

use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

fn bicql() -> Command {
    Command::new(env!("CARGO_BIN_EXE_bicql"))
}

fn text(o: &Output) -> String {
    format!("{}{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr))
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("bicql-sweep-test-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// The shipped tiny spec (seconds per job) with `seeds` seeds, written into `dir`.
fn tiny_spec(dir: &Path, seeds: usize) -> PathBuf {
    let shipped = Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/sweeps/tiny.toml");
    let text = std::fs::read_to_string(shipped).unwrap();
    assert!(text.contains("\nseeds = 2\n"));
    let path = dir.join("tiny.toml");
    std::fs::write(&path, text.replace("\nseeds = 2\n", &format!("\nseeds = {seeds}\n"))).unwrap();
    path
}

/// `spec` with SAC run for `steps` env steps (the tiny spec's 2,000 are well under a second): a test that stops
/// a job after its first SAC checkpoint (at 500 steps) needs the stage to be still running when the signal
/// lands, also on a loaded machine.
pub fn with_sac_steps(spec: &Path, steps: u64) {
    let text = std::fs::read_to_string(spec).unwrap();
    assert!(text.contains("\ntotal_steps = 2000\n"));
    std::fs::write(spec, text.replace("\ntotal_steps = 2000\n", &format!("\ntotal_steps = {steps}\n"))).unwrap();
}

fn sweep(spec: &Path, out: &Path, workers: &str) -> Output {
    bicql()
        .args(["sweep", spec.to_str().unwrap(), "--out", out.to_str().unwrap(), "--local", workers])
        .output()
        .unwrap()
}

fn status(out: &Path) -> String {
    let o = bicql().args(["sweep", "status", out.to_str().unwrap()]).output().unwrap();
    assert!(o.status.success(), "{}", text(&o));
    text(&o)
}

/// Waits until `path` exists (panics after two minutes).
fn wait_for(path: &Path) {
    let deadline = Instant::now() + Duration::from_secs(120);
    while !path.exists() {
        assert!(Instant::now() < deadline, "{} did not appear within 2 minutes", path.display());
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// The pid that holds a job's folder lock (its worker).
fn worker_pid(job: &Path) -> String {
    std::fs::read_to_string(job.join(".bicql.lock")).unwrap().trim().to_string()
}

fn alive(pid: &str) -> bool {
    Path::new("/proc").join(pid).exists()
        && !std::fs::read_to_string(Path::new("/proc").join(pid).join("stat")).unwrap_or_default().contains(") Z ")
}

/// The files of a finished job that must be identical between two sweeps (the SAC evaluations
/// without their wall-clock column).
pub fn same_results(a: &Path, b: &Path) {
    for file in [
        "result.json",
        "audit.json",
        "irl/iterations.csv",
        "sac/episodes.csv",
        "sac/policy/policy.safetensors",
        "bc/evals.csv",
    ] {
        let (x, y) = (std::fs::read(a.join(file)), std::fs::read(b.join(file)));
        assert!(x.is_ok(), "{} has no {file}", a.display());
        assert!(x.unwrap() == y.unwrap(), "{file} differs between {} and {}", a.display(), b.display());
    }
    let evals = |d: &Path| {
        let t = std::fs::read_to_string(d.join("sac/evals.csv")).unwrap();
        t.lines().map(|l| l.rsplit_once(',').unwrap().0.to_string()).collect::<Vec<_>>()
    };
    assert_eq!(evals(a), evals(b), "sac/evals.csv differs");
    assert!(evals(a).len() >= 4, "{:?}", evals(a));
}

#[test]
fn a_local_sweep_killed_at_a_worker_and_at_the_coordinator_resumes_to_the_same_results() {
    let dir = scratch("kill");
    let spec = tiny_spec(&dir, 3);
    with_sac_steps(&spec, 10_000);
    let (whole, killed) = (dir.join("whole"), dir.join("killed"));
    let ids = ["hopper-1traj-gated-seed0", "hopper-1traj-gated-seed1", "hopper-1traj-gated-seed2"];

    // The sweep that never stops.
    let out = sweep(&spec, &whole, "2");
    assert!(out.status.success(), "{}", text(&out));
    assert!(text(&out).contains("[3/3 done, 0 running, 0 failed, 0 pending]"), "{}", text(&out));
    // Each finished job but the last says what the rest will cost, from the finished ones.
    let printed = text(&out);
    let finished: Vec<&str> = printed.lines().filter(|l| l.starts_with('[')).collect();
    assert_eq!(finished.len(), 3, "{}", text(&out));
    assert!(finished[0].contains("core-hours left, ~") && finished[0].contains(" on 2 cores"), "{}", text(&out));
    assert!(!finished[2].contains(" left"), "{}", text(&out));
    let s = status(&whole);
    assert!(s.contains("3/3 done") && s.matches("\ndone ").count() == 3, "{s}");
    // What they cost, from each job's timings.json: per job and in all.
    assert!(s.contains("core-hours so far, ") && s.contains(" per finished job"), "{s}");
    let kernels = bicql_core::nn::bench::simd_level();
    assert_eq!(s.matches(&format!(" core-hours, {kernels} kernels\n")).count(), 3, "{s}");
    assert!(!s.contains(" left ("), "a finished sweep has nothing left to estimate: {s}");

    // One worker at a time. SIGKILL the first job's worker after its first SAC checkpoint: the
    // job is reported failed with its log, and the sweep goes on to the next.
    let mut coordinator = bicql()
        .args(["sweep", spec.to_str().unwrap(), "--out", killed.to_str().unwrap(), "--local", "1"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let job = |i: usize| killed.join("jobs").join(ids[i]);
    wait_for(&job(0).join("sac/checkpoints/LATEST"));
    let pid = worker_pid(&job(0));
    assert!(Command::new("kill").args(["-9", &pid]).status().unwrap().success(), "the worker {pid} had ended");
    // Then the coordinator itself, once the second job has a checkpoint: its worker follows it.
    wait_for(&job(1).join("sac/checkpoints/LATEST"));
    let second = worker_pid(&job(1));
    assert_ne!(second, pid);
    // A second sweep on the same folder is refused while this one runs.
    let other = sweep(&spec, &killed, "1");
    assert_eq!(other.status.code(), Some(1), "{}", text(&other));
    assert!(text(&other).contains("in use by another bicql process"), "{}", text(&other));
    coordinator.kill().unwrap();
    let printed = coordinator.wait_with_output().unwrap();
    let printed = text(&printed);
    assert!(printed.contains(&format!("{} FAILED: the worker ended with signal: 9", ids[0])), "{printed}");
    assert!(printed.contains(&format!("logs/{}.log", ids[0])), "{printed}");
    let deadline = Instant::now() + Duration::from_secs(10);
    while alive(&second) {
        assert!(Instant::now() < deadline, "the worker {second} outlived its killed sweep");
        std::thread::sleep(Duration::from_millis(50));
    }
    let s = status(&killed);
    assert!(s.contains("0/3 done, 0 running, 1 failed, 2 pending"), "{s}");
    assert!(s.contains("started: resumes from its checkpoints (sac at "), "{s}");
    assert!(!job(0).join("result.json").exists() && !job(1).join("result.json").exists());

    // Started again: the failed and the killed job resume, the third starts; nothing else changes.
    let out = bicql()
        .env("RUST_LOG", "bicql_core=info")
        .args(["sweep", spec.to_str().unwrap(), "--out", killed.to_str().unwrap(), "--local", "2"])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", text(&out));
    assert!(text(&out).contains("0 of 3 jobs done already, 3 to run"), "{}", text(&out));
    for id in &ids[..2] {
        let log = std::fs::read_to_string(killed.join("logs").join(format!("{id}.log"))).unwrap();
        assert!(log.contains("resumed from"), "{id} started afresh:\n{log}");
    }
    for id in ids {
        same_results(&whole.join("jobs").join(id), &killed.join("jobs").join(id));
    }
    // The killed invocations took no lap, but SAC's time up to its checkpoint is in timings.json:
    // the stage's entry covers SAC's own count over both invocations.
    for (i, id) in ids.iter().enumerate().take(2) {
        let own: serde_json::Value =
            serde_json::from_slice(&std::fs::read(job(i).join("sac/summary.json")).unwrap()).unwrap();
        let timings = bicql_core::timing::Timings::read(&job(i)).unwrap();
        let sac = timings.by_stage()["sac"];
        assert!(sac.wall_s >= own["wall_s"].as_f64().unwrap(), "{id}: {sac:?} against {own}");
    }
    assert!(!job(0).join("failed.json").exists(), "the failure record is cleared by the rerun");
    // A finished sweep started again does nothing.
    let out = sweep(&spec, &killed, "2");
    assert!(text(&out).contains("3 of 3 jobs done already, 0 to run"), "{}", text(&out));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_failed_job_is_reported_with_its_log_and_the_others_go_on() {
    let dir = scratch("fail");
    let spec = tiny_spec(&dir, 2);
    let out_dir = dir.join("sweep");
    // The second job's reward learner points at a checkpoint that is not there: its run stops
    // with an error naming the file.
    let broken = out_dir.join("jobs/hopper-1traj-gated-seed1/irl/checkpoints");
    std::fs::create_dir_all(&broken).unwrap();
    std::fs::write(broken.join("LATEST"), b"step_0000000040").unwrap();
    let out = sweep(&spec, &out_dir, "2");
    assert_eq!(out.status.code(), Some(1), "{}", text(&out));
    let printed = text(&out);
    assert!(printed.contains("hopper-1traj-gated-seed1 FAILED"), "{printed}");
    assert!(printed.contains("logs/hopper-1traj-gated-seed1.log"), "{printed}");
    assert!(printed.contains("1/2 done, 0 running, 1 failed, 0 pending"), "{printed}");
    assert!(out_dir.join("jobs/hopper-1traj-gated-seed0/result.json").exists());
    // The stages the estimate of the time left counts are the ones a run times.
    let spec_read = bicql_core::sweep::SweepSpec::read(&spec).unwrap();
    let job = spec_read.jobs().into_iter().find(|j| j.id == "hopper-1traj-gated-seed0").unwrap();
    let timings = bicql_core::timing::Timings::read(&out_dir.join("jobs").join(&job.id)).unwrap();
    let timed: Vec<&str> = timings.stages.iter().map(|s| s.0.as_str()).collect();
    let planned: Vec<&str> = spec_read.plan(&job).unwrap().timed_stages().iter().map(|s| s.name).collect();
    assert_eq!(timed, planned);
    let s = status(&out_dir);
    assert!(s.contains("failed   hopper-1traj-gated-seed1") && s.contains("step_0000000040"), "{s}");
    // The failed job will run again: what it costs is estimated from the finished one's stages.
    assert!(
        s.contains("; about ")
            && s.contains(" core-hours left (each stage still to run at its mean over the jobs that ran it"),
        "{s}"
    );
    assert!(!s.contains("no job has timed yet") && !s.contains("at least"), "{s}");
    let log = std::fs::read_to_string(out_dir.join("logs/hopper-1traj-gated-seed1.log")).unwrap();
    assert!(log.contains("step_0000000040"), "{log}");

    // A spec that changes a started job's configuration is refused, naming the job and the part.
    let changed = dir.join("changed.toml");
    std::fs::write(
        &changed,
        std::fs::read_to_string(&spec).unwrap().replace("total_steps = 2000", "total_steps = 2500"),
    )
    .unwrap();
    let out = sweep(&changed, &out_dir, "2");
    assert_eq!(out.status.code(), Some(1));
    assert!(text(&out).contains("hopper-1traj-gated-seed0") && text(&out).contains("sac differs"), "{}", text(&out));
    // A bad spec names its field.
    std::fs::write(&changed, "tasks = [\"hopper\"]\ntrajectories = [1]\nseeds = 1\nmethods = [\"gail\"]\n").unwrap();
    let out = sweep(&changed, &out_dir, "2");
    assert_eq!(out.status.code(), Some(1));
    assert!(text(&out).contains("changed.toml") && text(&out).contains("methods"), "{}", text(&out));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_method_added_to_a_finished_sweep_runs_alone_and_ends_as_if_it_had_been_there() {
    let dir = scratch("extend");
    let with_bc = tiny_spec(&dir, 1);
    let text_bc = std::fs::read_to_string(&with_bc).unwrap();
    assert!(text_bc.contains("methods = [\"bicql-gated\", \"bc\"]\n"));
    let without = dir.join("without-bc.toml");
    std::fs::write(&without, text_bc.replace("methods = [\"bicql-gated\", \"bc\"]", "methods = [\"bicql-gated\"]"))
        .unwrap();
    let (whole, grown) = (dir.join("whole"), dir.join("grown"));
    let job = grown.join("jobs/hopper-1traj-gated-seed0");

    let out = sweep(&without, &grown, "1");
    assert!(out.status.success(), "{}", text(&out));
    assert!(!job.join("bc").exists());
    let before = |f: &str| std::fs::read(job.join(f)).unwrap();
    let (iterations, policy, evals) =
        (before("irl/iterations.csv"), before("sac/policy/policy.safetensors"), before("sac/evals.csv"));
    let result: serde_json::Value = serde_json::from_slice(&before("result.json")).unwrap();
    assert!(result["bc_normalised_score"].is_null(), "{result}");

    // The same spec with BC: the job is extended, runs BC only, and ends as a sweep with BC from the start.
    let out = sweep(&with_bc, &grown, "1");
    assert!(out.status.success(), "{}", text(&out));
    assert!(text(&out).contains("hopper-1traj-gated-seed0: adds bc"), "{}", text(&out));
    assert!(text(&out).contains("0 of 1 jobs done already, 1 to run"), "{}", text(&out));
    assert!(job.join("result.previous.json").exists());
    // The finished stages were not run again (SAC's evaluations keep their wall-clock column).
    assert_eq!(before("irl/iterations.csv"), iterations);
    assert_eq!(before("sac/policy/policy.safetensors"), policy);
    assert_eq!(before("sac/evals.csv"), evals);
    let result: serde_json::Value = serde_json::from_slice(&before("result.json")).unwrap();
    assert!(result["bc_normalised_score"].is_number(), "{result}");
    let out = sweep(&with_bc, &whole, "1");
    assert!(out.status.success(), "{}", text(&out));
    same_results(&whole.join("jobs/hopper-1traj-gated-seed0"), &job);
    // Taking the method away again is another configuration: refused, naming the part.
    let out = sweep(&without, &grown, "1");
    assert_eq!(out.status.code(), Some(1));
    assert!(text(&out).contains("bc differs"), "{}", text(&out));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn reproduce_runs_a_grid_and_writes_its_figures_curves_and_table() {
    let dir = scratch("reproduce");
    let spec = tiny_spec(&dir, 2);
    let out = dir.join("grid");
    let run = bicql()
        .args(["reproduce", "--spec", spec.to_str().unwrap(), "--seeds", "2", "--out", out.to_str().unwrap()])
        .args(["--local", "2"])
        .output()
        .unwrap();
    assert!(run.status.success(), "{}", text(&run));
    let figures = out.join("figures");
    let svg = std::fs::read_to_string(figures.join("figure-1traj.svg")).unwrap();
    assert!(svg.contains("Hopper-v4 (2 seeds)") && svg.contains("BiCQL-ML (gated)") && svg.contains("expert"), "{svg}");
    assert_eq!(&std::fs::read(figures.join("figure-1traj.png")).unwrap()[1..4], b"PNG");
    let csv = std::fs::read_to_string(figures.join("curves.csv")).unwrap();
    // 4 SAC evaluations per seed (every 500 of 2000 env steps) and BC's final return per seed.
    assert_eq!(csv.lines().filter(|l| l.starts_with("BiCQL-ML (gated),hopper,1,")).count(), 2 * 4, "{csv}");
    assert_eq!(csv.lines().filter(|l| l.starts_with("BC,hopper,1,")).count(), 2, "{csv}");
    let table = std::fs::read_to_string(figures.join("results.md")).unwrap();
    assert!(table.contains("| 1 | hopper | BiCQL-ML (gated) | 2 |") && table.contains("| 2000 |"), "{table}");
    assert!(table.contains("| 1 | hopper | BC | 2 |"), "{table}");
    // Every job wrote its timings.json: each method's core-hours per seed, and the sweep's in all.
    assert!(table.contains("core-hours per seed |") && table.contains(" method runs timed)."), "{table}");
    assert!(!table.contains("| 2000 | - |"), "every online row has its core-hours: {table}");

    // scripts/keep-sweep.sh keeps the finished jobs' small files as a sweep folder: a sweep started from a copy
    // of it runs nothing, and its figures' CSV and table are the sweep's.
    let keep = Command::new(Path::new(env!("CARGO_MANIFEST_DIR")).join("../scripts/keep-sweep.sh"))
        .args([out.to_str().unwrap(), "kept", dir.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(keep.status.success(), "{}", text(&keep));
    assert!(text(&keep).contains("kept 2 finished job(s)"), "{}", text(&keep));
    let kept_job = dir.join("kept/jobs/hopper-1traj-gated-seed0");
    for small in ["job.json", "result.json", "timings.json", "sac/evals.csv", "sac/policy/policy.safetensors"] {
        assert!(kept_job.join(small).is_file(), "kept job lacks {small}");
    }
    for large in ["demonstrations.hdf5", "sac/checkpoints", "sac/tensorboard", "irl/checkpoints", "sac/log.jsonl"] {
        assert!(!kept_job.join(large).exists(), "kept job has {large}");
    }
    let restored = dir.join("restored");
    std::fs::rename(dir.join("kept"), &restored).unwrap();
    let again = bicql()
        .args(["reproduce", "--spec", spec.to_str().unwrap(), "--seeds", "2", "--out", restored.to_str().unwrap()])
        .args(["--local", "2"])
        .output()
        .unwrap();
    assert!(again.status.success(), "{}", text(&again));
    assert!(text(&again).contains("2 of 2 jobs done already, 0 to run"), "{}", text(&again));
    for file in ["curves.csv", "results.md"] {
        let read = |root: &Path| std::fs::read_to_string(root.join("figures").join(file)).unwrap();
        assert_eq!(read(&restored), read(&out), "{file}");
    }
    // The budget and seeds replace the spec's (the paper's grid at the quick budget, in a dry run).
    let dry = bicql()
        .args(["reproduce", "--budget", "quick", "--seeds", "2", "--out", dir.join("paper").to_str().unwrap()])
        .args(["--slurm", "--dry-run"])
        .output()
        .unwrap();
    assert!(
        text(&dry).contains("#SBATCH --array=0-15\n") && text(&dry).contains("ant-10traj-gated-seed1"),
        "{}",
        text(&dry)
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_job_another_process_runs_is_waited_for_and_resumed_here_when_it_stops_unfinished() {
    let dir = scratch("elsewhere");
    let spec = tiny_spec(&dir, 2);
    let out_dir = dir.join("sweep");
    let taken = out_dir.join("jobs/hopper-1traj-gated-seed1");
    std::fs::create_dir_all(&taken).unwrap();
    let lock = taken.join(".bicql.lock");
    // Another process holds the job: a stand-in for a Slurm task's worker (`flock` keeps the lock,
    // its command line names a `bicql … run-job`, its pid is in the lock file as a worker's is).
    let holder = Command::new("flock")
        .arg("-o")
        .arg(&lock)
        .args(["sh", "-c", "sleep 600", "bicql-sweep", "run-job"])
        .process_group(0)
        .spawn()
        .expect("flock (util-linux) runs");
    let holder = Group(holder);
    let held = Instant::now() + Duration::from_secs(60);
    while Command::new("flock").arg("-n").arg(&lock).arg("true").status().unwrap().success() {
        assert!(Instant::now() < held, "flock did not take {}", lock.display());
        std::thread::sleep(Duration::from_millis(10));
    }
    std::fs::write(&lock, format!("{}\n", holder.0.id())).unwrap();

    let coordinator = bicql()
        .args(["sweep", spec.to_str().unwrap(), "--out", out_dir.to_str().unwrap(), "--local", "2"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // The free job finishes; the taken one is neither started nor failed while its holder lives.
    wait_for(&out_dir.join("jobs/hopper-1traj-gated-seed0/result.json"));
    std::thread::sleep(Duration::from_millis(500));
    let s = status(&out_dir);
    assert!(s.contains("running  hopper-1traj-gated-seed1"), "{s}");
    assert!(!taken.join("failed.json").exists() && !taken.join("irl").exists(), "the taken job was started");
    // The holder stops with the job unfinished: the coordinator runs it to the end.
    drop(holder);
    let out = coordinator.wait_with_output().unwrap();
    let printed = text(&out);
    assert!(out.status.success(), "{printed}");
    assert!(printed.contains("hopper-1traj-gated-seed1: another process runs it"), "{printed}");
    assert!(printed.contains("started hopper-1traj-gated-seed1"), "{printed}");
    assert!(printed.contains("bicql sweep: 2/2 done, 0 running, 0 failed, 0 pending"), "{printed}");
    assert!(!printed.contains("FAILED"), "{printed}");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A process group started by a test, killed with SIGKILL (and reaped) when the test ends, also by a panic.
struct Group(std::process::Child);

impl Drop for Group {
    fn drop(&mut self) {
        let _ = Command::new("kill").args(["-9", "--", &format!("-{}", self.0.id())]).status();
        let _ = self.0.wait();
    }
}
