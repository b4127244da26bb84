//! `bicql sweep`: a grid of runs from a TOML spec (`bicql_core::sweep`), on worker processes of
//! this machine (`--local`) or as a Slurm job array (`--slurm`); `bicql sweep status DIR` shows
//! where it stands; `bicql sweep run-job DIR ID` (hidden) is the worker both of them start.

use crate::run::Printer;
use bicql_core::sweep::{self, JobState, LocalEvent, LocalOptions, SlurmOptions, SweepDir, SweepSpec, Tally};
use clap::{Args, Subcommand};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

#[derive(Args)]
#[command(args_conflicts_with_subcommands = true, subcommand_negates_reqs = true)]
pub struct SweepArgs {
    #[command(subcommand)]
    command: Option<SweepCommand>,
    #[command(flatten)]
    start: StartArgs,
}

#[derive(Subcommand)]
enum SweepCommand {
    /// Every job of a sweep folder: done, running, queued (Slurm), failed (with its log) or pending.
    Status {
        /// The sweep folder (the --out of `bicql sweep`).
        dir: PathBuf,
    },
    /// Runs one job of a sweep folder (what the workers and the Slurm array tasks run).
    #[command(hide = true)]
    RunJob {
        /// The sweep folder.
        dir: PathBuf,
        /// The job's id.
        id: String,
        /// Stop when the process that started this one ends (local workers: a killed sweep
        /// leaves no worker behind; the job resumes when the sweep is started again).
        #[arg(long)]
        exit_with_parent: bool,
    },
}

#[derive(Args)]
struct StartArgs {
    /// The sweep spec (TOML; e.g. assets/sweeps/paper.toml, assets/sweeps/tiny.toml).
    #[arg(required = true)]
    spec: Option<PathBuf>,
    /// The sweep folder (default: runs/<the spec's name>). Starting the same sweep again
    /// skips finished jobs and resumes the others.
    #[arg(long)]
    out: Option<PathBuf>,
    #[command(flatten)]
    exec: ExecArgs,
}

/// Where and how a sweep runs (shared with `bicql reproduce`).
#[derive(Args)]
pub(crate) struct ExecArgs {
    /// Run on this machine with N worker processes (the default, with one worker per core
    /// divided by --job-threads).
    #[arg(long, value_name = "N", num_args = 0..=1, value_parser = clap::value_parser!(u32).range(1..))]
    local: Option<Option<u32>>,
    /// Threads of each local job (the results are the same on any count).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..))]
    job_threads: u32,
    /// Submit the unfinished jobs as a Slurm job array (sbatch), one array index per job.
    #[arg(long, conflicts_with = "local")]
    pub(crate) slurm: bool,
    /// --cpus-per-task of each array task (its job runs with that many threads).
    #[arg(long, default_value_t = 1, requires = "slurm", value_parser = clap::value_parser!(u32).range(1..))]
    cpus_per_task: u32,
    /// --time of each array task (default: 01:00:00 quick, 08:00:00 default, 3-00:00:00 full).
    #[arg(long, requires = "slurm", value_parser = slurm_time)]
    time: Option<String>,
    /// --partition of the array.
    #[arg(long, requires = "slurm")]
    partition: Option<String>,
    /// --account of the array.
    #[arg(long, requires = "slurm")]
    account: Option<String>,
    /// Print the array script, submit nothing.
    #[arg(long, requires = "slurm")]
    pub(crate) dry_run: bool,
    /// Wait until the array has left the queue, then show the status.
    #[arg(long, requires = "slurm", conflicts_with = "dry_run")]
    pub(crate) wait: bool,
}

pub fn run(args: SweepArgs) -> anyhow::Result<ExitCode> {
    match args.command {
        Some(SweepCommand::Status { dir }) => status(&dir),
        Some(SweepCommand::RunJob { dir, id, exit_with_parent }) => run_job(&dir, &id, exit_with_parent),
        None => start(args.start),
    }
}

fn start(args: StartArgs) -> anyhow::Result<ExitCode> {
    let path = args.spec.clone().unwrap_or_default();
    let text = std::fs::read_to_string(&path).map_err(|e| anyhow::anyhow!("cannot read {}: {e}", path.display()))?;
    let spec = SweepSpec::parse(&text, &path.display().to_string())?;
    let out = args.out.clone().unwrap_or_else(|| Path::new("runs").join(&spec.name));
    let (_, code) = execute(&path.display().to_string(), &spec, &text, &out, &args.exec)?;
    Ok(code)
}

/// A time limit in one of sbatch's forms: MM, MM:SS, HH:MM:SS, D-HH, D-HH:MM or D-HH:MM:SS
/// (checked here, so a typo is not first seen by sbatch after the sweep is prepared).
fn slurm_time(text: &str) -> Result<String, String> {
    let numbers = |part: &str| -> Option<usize> {
        let fields: Vec<&str> = part.split(':').collect();
        fields.iter().all(|f| !f.is_empty() && f.bytes().all(|b| b.is_ascii_digit())).then_some(fields.len())
    };
    let ok = match text.split_once('-') {
        Some((days, rest)) => numbers(days) == Some(1) && matches!(numbers(rest), Some(1..=3)),
        None => matches!(numbers(text), Some(1..=3)),
    };
    if ok {
        Ok(text.to_string())
    } else {
        Err(format!(
            "{text:?} is not a Slurm time limit; use MM, MM:SS, HH:MM:SS, D-HH, D-HH:MM or D-HH:MM:SS (e.g. 08:00:00 or 3-00:00:00)"
        ))
    }
}

/// The jobs of a prepared sweep, after saying which of them the spec gave more methods.
fn prepared(p: sweep::Prepared) -> Vec<sweep::Job> {
    for (id, added) in &p.extended {
        println!(
            "{id}: adds {} (its finished stages are kept; result.json is now result.previous.json)",
            added.join(", ")
        );
    }
    p.jobs
}

/// Runs (or submits) the sweep `spec` (its text `text`) into `out`; returns the sweep folder and
/// the exit code (failure when a job failed).
pub(crate) fn execute(
    label: &str,
    spec: &SweepSpec,
    text: &str,
    out: &Path,
    args: &ExecArgs,
) -> anyhow::Result<(SweepDir, ExitCode)> {
    // Absolute: the workers and Slurm tasks may start in another folder.
    std::fs::create_dir_all(out).map_err(|e| anyhow::anyhow!("cannot create {}: {e}", out.display()))?;
    let out = std::fs::canonicalize(out)?;
    let dir = SweepDir::new(&out);
    let exe = std::env::current_exe().map_err(|e| anyhow::anyhow!("cannot find the bicql binary: {e}"))?;
    if args.slurm {
        let options = SlurmOptions {
            cpus_per_task: args.cpus_per_task as usize,
            time: args.time.clone().unwrap_or_else(|| SlurmOptions::default_time(spec.budget).into()),
            partition: args.partition.clone(),
            account: args.account.clone(),
            exe,
        };
        let jobs = if args.dry_run { spec.jobs() } else { prepared(sweep::prepare(&dir, spec, text)?) };
        match sweep::submit_slurm(&dir, spec, &jobs, &options, args.dry_run)? {
            None => {
                println!("bicql sweep: every job of {} is done, queued or running; nothing to submit", out.display())
            }
            Some((_, script)) if args.dry_run => print!("{script}"),
            Some((sub, _)) => println!(
                "bicql sweep: submitted array job {} with {} of {} jobs ({}); `bicql sweep status {}` shows them",
                sub.job_id,
                sub.ids.len(),
                jobs.len(),
                sub.script.display(),
                out.display()
            ),
        }
        if args.wait {
            sweep::wait_slurm(&dir, std::time::Duration::from_secs(u64::MAX / 4))?;
            let failed = print_status(&dir)?;
            return Ok((dir, if failed > 0 { ExitCode::FAILURE } else { ExitCode::SUCCESS }));
        }
        return Ok((dir, ExitCode::SUCCESS));
    }
    let jobs = prepared(sweep::prepare(&dir, spec, text)?);
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let job_threads = args.job_threads as usize;
    let workers = match args.local.flatten() {
        None => (cores / job_threads).max(1),
        Some(n) => n as usize,
    };
    println!(
        "bicql sweep: {label} ({} job{}, budget {}) into {}, {workers} workers of {} thread(s)",
        jobs.len(),
        if jobs.len() == 1 { "" } else { "s" },
        spec.budget,
        out.display(),
        args.job_threads
    );
    let options = LocalOptions { workers, threads_per_job: job_threads, exe };
    let start = std::time::Instant::now();
    let tally = sweep::run_local(&dir, &jobs, &options, &mut |event| match event {
        LocalEvent::Queue { total, todo } => {
            println!("{} of {total} jobs done already, {todo} to run", total - todo)
        }
        LocalEvent::Started { id, log } => println!("started {id} (log {})", log.display()),
        LocalEvent::Finished { id, result, tally } => println!(
            "[{tally}] {id}: normalised score {:.1}{} ({:.0} s){}",
            result.normalised_score,
            result.bc_normalised_score.map_or(String::new(), |b| format!(", BC {b:.1}")),
            start.elapsed().as_secs_f64(),
            time_left(&dir, workers * job_threads)
        ),
        LocalEvent::Failed { id, failure, tally } => {
            println!("[{tally}] {id} FAILED: {} (log {})", first_line(&failure.message), failure.log.display())
        }
        LocalEvent::Elsewhere { id } => {
            println!("{id}: another process runs it (the pid in its folder's .bicql.lock); waiting for it, resumed here if it stops unfinished")
        }
    })?;
    println!("bicql sweep: {tally}");
    Ok((dir, if tally.failed > 0 { ExitCode::FAILURE } else { ExitCode::SUCCESS }))
}

/// `; about X core-hours left, ~Y h (or min) on C cores` (`at least X` while a stage to run has no
/// measured cost) while jobs are unfinished (empty once all are done or before any has a known cost):
/// [`sweep::core_hours_left`] over the folders as they are now.
fn time_left(dir: &SweepDir, cores: usize) -> String {
    let Ok(states) = sweep::status(dir) else { return String::new() };
    if states.iter().all(|(_, s)| matches!(s, JobState::Done(_))) {
        return String::new();
    }
    let Ok(costs) = sweep::costs(dir, &states) else { return String::new() };
    match sweep::core_hours_left(&costs) {
        Some(left) => {
            let wall_h = left.core_hours / cores.max(1) as f64;
            let wall = if wall_h < 1.0 { format!("{:.0} min", wall_h * 60.0) } else { format!("{wall_h:.1} h") };
            format!("; {} core-hours left, ~{wall} on {cores} cores{}", amount(&left), unmeasured(&left))
        }
        None => String::new(),
    }
}

/// `about X`, or `at least X` while some stage still to run has no measured cost ([`sweep::Left::unmeasured`]).
fn amount(left: &sweep::Left) -> String {
    let bound = if left.unmeasured.is_empty() { "about" } else { "at least" };
    format!("{bound} {:.2}", left.core_hours)
}

/// ` (and stages no job has timed yet: …)` when [`sweep::Left::unmeasured`] names any.
fn unmeasured(left: &sweep::Left) -> String {
    if left.unmeasured.is_empty() {
        return String::new();
    }
    format!(" (and stages no job has timed yet: {})", left.unmeasured.join(", "))
}

fn first_line(s: &str) -> &str {
    s.lines().next().unwrap_or_default()
}

fn status(dir: &Path) -> anyhow::Result<ExitCode> {
    print_status(&SweepDir::new(dir))?;
    Ok(ExitCode::SUCCESS)
}

/// Prints every job's state; returns how many failed.
fn print_status(dir: &SweepDir) -> anyhow::Result<usize> {
    let states = sweep::status(dir)?;
    let tally = Tally::of(states.iter().map(|(_, s)| s));
    // What the jobs cost so far, from their run folders' timings.json (done and started ones).
    let costs = sweep::costs(dir, &states)?;
    let hours: Vec<Option<f64>> = costs.iter().map(|c| c.core_hours()).collect();
    let spent: f64 = hours.iter().flatten().sum();
    let done: Vec<f64> = costs.iter().filter(|c| c.done).filter_map(|c| c.core_hours()).collect();
    let per_job = if done.is_empty() {
        String::new()
    } else {
        format!(", {:.2} per finished job", done.iter().sum::<f64>() / done.len() as f64)
    };
    let left = match sweep::core_hours_left(&costs) {
        Some(left) if tally.done < states.len() => format!(
            "; {} core-hours left (each stage still to run at its mean over the jobs that ran it, of the same \
             task, trajectories and preset where there are such; a stage under way from its last checkpoint){}",
            amount(&left),
            unmeasured(&left)
        ),
        _ => String::new(),
    };
    println!("{}: {tally}; {spent:.2} core-hours so far{per_job}{left}", dir.root.display());
    for (((job, state), h), cost) in states.iter().zip(&hours).zip(&costs) {
        let at =
            |open: &str, close: &str| cost.progress.as_ref().map_or(String::new(), |p| format!("{open}{p}{close}"));
        let detail = match state {
            JobState::Done(r) => format!(
                "normalised score {:.1}, {} env steps{}{}{}",
                r.normalised_score,
                r.env_steps,
                r.bc_normalised_score.map_or(String::new(), |b| format!(", BC {b:.1}")),
                h.map_or(String::new(), |h| format!(", {h:.2} core-hours")),
                // The CPUs' kernels: a job's numbers are those of any CPU with the same.
                if r.kernels.is_empty() { String::new() } else { format!(", {} kernels", r.kernels.join(" then ")) }
            ),
            JobState::Running(how) => format!("{how}{}", at(": ", "")),
            JobState::Queued(how) => how.clone(),
            JobState::Failed(f) => format!("{} (log {})", first_line(&f.message), f.log.display()),
            JobState::Pending { started: true } => format!("started: resumes from its checkpoints{}", at(" (", ")")),
            JobState::Pending { started: false } => String::new(),
        };
        println!("{:<8} {:<36} {detail}", state.word(), job.id);
    }
    Ok(tally.failed)
}

fn run_job(dir: &Path, id: &str, exit_with_parent: bool) -> anyhow::Result<ExitCode> {
    if exit_with_parent {
        // A killed coordinator leaves no orphan: every file is written atomically and every
        // stage resumes, so ending here at any moment loses only the work since the checkpoint.
        let parent = std::os::unix::process::parent_id();
        std::thread::spawn(move || loop {
            std::thread::sleep(std::time::Duration::from_millis(200));
            if std::os::unix::process::parent_id() != parent {
                eprintln!("bicql sweep run-job: the sweep that started this job has ended; stopping");
                std::process::exit(143);
            }
        });
    }
    let dir = SweepDir::new(dir);
    let (_, plan) = sweep::load_job(&dir, id)?;
    // The log this job's output goes to, for failed.json: the local worker's, or Slurm's.
    let log = match (std::env::var("SLURM_ARRAY_JOB_ID"), std::env::var("SLURM_ARRAY_TASK_ID")) {
        (Ok(a), Ok(i)) => dir.root.join("logs").join(format!("slurm-{a}_{i}.out")),
        _ => dir.log(id),
    };
    println!("bicql sweep run-job: {id} with {} thread(s)", rayon::current_num_threads());
    let mut printer = Printer::new(&plan, true);
    let outcome = sweep::run_job(&dir, id, &log, &mut |event| printer.show(event))?;
    println!("report: {}", outcome.report.display());
    Ok(ExitCode::SUCCESS)
}

#[cfg(test)]
mod tests {
    #[test]
    fn slurm_time_limits_in_sbatch_forms_only() {
        for good in ["30", "30:00", "08:00:00", "3-00", "3-12:00", "3-00:00:00"] {
            assert_eq!(super::slurm_time(good).as_deref(), Ok(good), "{good}");
        }
        for bad in ["", "bogus", "1:2:3:4", "3-", "-3", "3-1:2:3:4", "8h", "01::00"] {
            let err = super::slurm_time(bad).unwrap_err();
            assert!(err.contains("not a Slurm time limit"), "{bad}: {err}");
        }
    }

    #[test]
    fn what_is_left_is_a_lower_bound_while_a_stage_has_no_measured_cost() {
        use super::{amount, sweep, unmeasured};
        let measured = sweep::Left { core_hours: 2.5, unmeasured: Vec::new() };
        assert_eq!(amount(&measured), "about 2.50");
        assert_eq!(unmeasured(&measured), "");
        let partly = sweep::Left { core_hours: 2.5, unmeasured: vec!["sac", "dac"] };
        assert_eq!(amount(&partly), "at least 2.50");
        assert_eq!(unmeasured(&partly), " (and stages no job has timed yet: sac, dac)");
    }
}
