//! `bicql envs`: the task list, and `bicql envs replay FILE`.

use anyhow::Context;
use bicql_envs::replay::{load_recording, replay, Deviation, ReplayReport};
use bicql_envs::sim::Model;
use bicql_envs::{Env, Task};
use clap::{Args, Subcommand};
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;

#[derive(Args)]
pub struct EnvsArgs {
    #[command(subcommand)]
    command: Option<EnvsCommand>,
    /// Print the list as one JSON object.
    #[arg(long)]
    json: bool,
}

#[derive(Subcommand)]
enum EnvsCommand {
    /// Replay a recording of Gymnasium transitions (JSON, as in tests/fixtures/gymnasium-v4)
    /// and print the largest deviation of every quantity. Exits with 1 when the trajectory
    /// replay deviates by more than the tolerance.
    Replay {
        /// The recording.
        file: PathBuf,
        /// The task, if not the recording's own `env`.
        #[arg(long)]
        task: Option<Task>,
        /// Replay on this MJCF model instead of the embedded one (a variant of the task).
        #[arg(long)]
        mjcf: Option<PathBuf>,
        /// Largest absolute deviation accepted.
        #[arg(long, default_value_t = 1e-9)]
        tolerance: f64,
        /// Print the report as one JSON object.
        #[arg(long)]
        json: bool,
    },
}

pub fn run(args: EnvsArgs) -> anyhow::Result<ExitCode> {
    match args.command {
        None => list(args.json),
        Some(EnvsCommand::Replay { file, task, mjcf, tolerance, json }) => {
            replay_file(file, task, mjcf, tolerance, json)
        }
    }
}

fn list(json: bool) -> anyhow::Result<ExitCode> {
    let mut rows = Vec::new();
    for task in Task::ALL {
        let env = task.make()?;
        let spec = env.spec();
        rows.push(serde_json::json!({
            "task": task.name(),
            "gymnasium_id": spec.id,
            "observation_dim": spec.observation_space.dim(),
            "action_dim": spec.action_space.dim(),
            "action_low": spec.action_space.low,
            "action_high": spec.action_space.high,
            "dt": spec.dt,
            "frame_skip": task.frame_skip(),
            "max_episode_steps": spec.max_episode_steps,
        }));
    }
    if json {
        println!("{}", serde_json::to_string_pretty(&serde_json::json!({ "tasks": rows }))?);
        return Ok(ExitCode::SUCCESS);
    }
    println!(
        "{:<12} {:<15} {:>8} {:>8} {:>7} {:>11} {:>10}",
        "task", "reproduces", "obs dim", "act dim", "dt (s)", "frame skip", "max steps"
    );
    for task in Task::ALL {
        let env = task.make()?;
        let spec = env.spec();
        println!(
            "{:<12} {:<15} {:>8} {:>8} {:>7} {:>11} {:>10}",
            task.name(),
            spec.id,
            spec.observation_space.dim(),
            spec.action_space.dim(),
            spec.dt,
            task.frame_skip(),
            spec.max_episode_steps
        );
    }
    println!("\nActions lie in [-1, 1]^act_dim (not clipped by the env; MuJoCo clamps the controls).");
    Ok(ExitCode::SUCCESS)
}

fn replay_file(
    file: PathBuf,
    task: Option<Task>,
    mjcf: Option<PathBuf>,
    tolerance: f64,
    json: bool,
) -> anyhow::Result<ExitCode> {
    anyhow::ensure!(tolerance >= 0.0, "--tolerance must be ≥ 0, got {tolerance}");
    let recording = load_recording(&file)?;
    let task = match task {
        Some(t) => t,
        None => {
            recording.task().with_context(|| format!("{}: field `env`; pass --task to choose one", file.display()))?
        }
    };
    let mut env = match &mjcf {
        Some(path) => task.make_on_model(Arc::new(Model::from_xml_file(path)?), task.default_config())?,
        None => task.make()?,
    };
    let report = replay(&recording, &mut env)?;
    let pass = report.trajectory_within(tolerance);
    if json {
        let mut value = serde_json::to_value(&report)?;
        value["tolerance"] = serde_json::json!(tolerance);
        value["pass"] = serde_json::json!(pass);
        println!("{}", serde_json::to_string_pretty(&value)?);
    } else {
        print_report(&file, &report, tolerance, pass);
    }
    Ok(if pass { ExitCode::SUCCESS } else { ExitCode::FAILURE })
}

fn print_table(title: &str, rows: &BTreeMap<String, Deviation>) {
    println!("{title}");
    println!("  {:<28} {:>12} {:>10}  where", "quantity", "max |Δ|", "values");
    for (quantity, d) in rows {
        let at = match d.step {
            Some(s) => format!("episode {} step {s}", d.episode),
            None => format!("episode {} reset", d.episode),
        };
        println!("  {quantity:<28} {:>12.3e} {:>10}  {at}", d.max_abs, d.compared);
    }
}

fn print_report(file: &std::path::Path, report: &ReplayReport, tolerance: f64, pass: bool) {
    println!("{}: {} ({} episodes, {} steps replayed)\n", file.display(), report.env, report.episodes, report.steps);
    print_table("trajectory replay (from each episode's reset state, recorded actions):", &report.trajectory);
    println!();
    print_table("one step from each recorded state (cold solver warm start, so not always exact):", &report.one_step);
    for m in &report.flag_mismatches {
        println!(
            "flag mismatch: episode {} step {}: {} recorded {}, replayed {}",
            m.episode, m.step, m.flag, m.recorded, m.replayed
        );
    }
    for name in &report.missing_info {
        println!("info term mismatch: {name}");
    }
    println!(
        "\n{}: largest trajectory deviation {:.3e} (tolerance {tolerance:e})",
        if pass { "PASS" } else { "FAIL" },
        report.max_trajectory_deviation()
    );
}
