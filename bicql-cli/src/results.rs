//! `bicql results`: one markdown table over many `bicql run` folders (the paper's grid).

use bicql_core::pipeline::{run_folders, RunResult};
use bicql_core::store;
use bicql_core::timing::Timings;
use clap::Args;
use std::fmt::Write as _;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Args)]
pub struct ResultsArgs {
    /// `bicql run` output folders (each holds a result.json once its run has finished), or folders
    /// holding them (searched one level down, e.g. a sweep's `jobs/`). Unfinished runs are skipped
    /// and named.
    #[arg(required = true)]
    runs: Vec<PathBuf>,
    /// Print the results as JSON lines instead of a markdown table.
    #[arg(long)]
    json: bool,
}

pub fn run(args: ResultsArgs) -> anyhow::Result<ExitCode> {
    let mut rows = Vec::new();
    let dirs = run_folders(&args.runs).map_err(anyhow::Error::msg)?;
    for dir in &dirs {
        let path = dir.join("result.json");
        match store::read_json::<RunResult>(&path) {
            Ok(r) => rows.push((dir, r)),
            Err(_) if !path.exists() => eprintln!("skipped {}: no result.json (unfinished run?)", dir.display()),
            Err(e) => return Err(e.into()),
        }
    }
    // Runs with demonstrations in SAC's batches (an evaluator option) after those without.
    let key = |r: &RunResult| (r.task.clone(), r.trajectories, r.sac_demonstration_share.to_bits(), r.seed);
    rows.sort_by_key(|(_, r)| key(r));
    if args.json {
        for (_, r) in &rows {
            println!("{}", serde_json::to_string(r)?);
        }
        return Ok(ExitCode::SUCCESS);
    }
    let rows: Vec<_> = rows
        .iter()
        .map(|(d, r)| (d.display().to_string(), r, Timings::read(d).map(|t| t.total().core_s / 3600.0)))
        .collect();
    print!("{}", table(&rows));
    Ok(ExitCode::SUCCESS)
}

/// The markdown table of `rows` (folder, result, core-hours from its `timings.json` where the run
/// has one).
pub fn table(rows: &[(String, &RunResult, Option<f64>)]) -> String {
    let mut m = String::new();
    let _ = writeln!(m, "| task | trajectories | seed | budget | demos in SAC's batches | reward learner | reward audit (smallest margin) | SAC's policy overpaid (learned − true score) | final return | normalised | best return | steps to 90 | env steps | BC normalised | ValueDICE normalised | DAC normalised | IQ-Learn policy normalised | SAC on IQ-Learn r normalised | SAC on CSIL r normalised | SAC on the true r, same seed (control) normalised | core-hours | run |");
    let _ = writeln!(m, "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|");
    for (dir, r, core_hours) in rows {
        let _ = writeln!(
            m,
            "| {} | {} | {} | {} | {} | {} | {} | {} | {:.1} ± {:.1} | {:.1} | {:.1} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | `{}` |",
            r.task,
            r.trajectories,
            r.seed,
            r.budget,
            if r.sac_demonstration_share > 0.0 { r.sac_demonstration_share.to_string() } else { "-".into() },
            r.preset,
            match (r.audit_expert_paid_most, r.audit_min_margin) {
                (Some(true), Some(m)) => format!("pass, {m:.2}"),
                (Some(false), Some(m)) => format!("fail, {m:.2}"),
                _ => "-".into(),
            },
            r.audit_sac_overpaid.map_or("-".into(), |v| format!("{v:+.1}")),
            r.final_return,
            r.final_return_std,
            r.normalised_score,
            r.best_return,
            r.steps_to_90.map_or("not reached".into(), |s| s.to_string()),
            r.env_steps,
            r.bc_normalised_score.map_or("-".into(), |v| format!("{v:.1}")),
            r.valuedice_normalised_score.map_or("-".into(), |v| format!("{v:.1}")),
            r.dac_normalised_score.map_or("-".into(), |v| format!("{v:.1}")),
            r.iqlearn_policy_normalised_score.map_or("-".into(), |v| format!("{v:.1}")),
            r.iqlearn_sac_normalised_score.map_or("-".into(), |v| format!("{v:.1}")),
            r.csil_sac_normalised_score.map_or("-".into(), |v| format!("{v:.1}")),
            r.true_reward_control_normalised_score.map_or("-".into(), |v| format!("{v:.1}")),
            core_hours.map_or("-".into(), |h| format!("{h:.2}")),
            dir
        );
    }
    m
}
