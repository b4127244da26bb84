//! `bicql figures`: the paper's figures (true return vs env steps, one panel per task, one figure
//! per data regime) and their table, from the folders of many `bicql run`s — typically the grid
//! of `scripts/grid.sh`. Seeds of one cell are drawn as their mean with the range over seeds as
//! a band; DAC (online, on the same env steps) is a curve too; BC and ValueDICE (learned offline
//! from the same demonstrations) and the shipped expert and random policy are dashed levels.

use bicql_core::pipeline::{demonstrations_suffix, eval_curve, parse_eval_curve, run_folders, RunResult};
use bicql_core::plot::{svg_figure, Panel, Series};
use bicql_core::reproduce::at_common_steps;
use bicql_core::stats::{mean_sd_sample, mean_sd_text};
use bicql_core::store;
use clap::Args;
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

#[derive(Args)]
pub struct FiguresArgs {
    /// `bicql run` folders, or folders holding them (searched one level down, e.g. runs/grid).
    /// Unfinished runs (no result.json) are skipped and named.
    #[arg(required = true)]
    runs: Vec<PathBuf>,
    /// Where to write `figure-<budget>-<N>traj.svg` (one per budget and regime) and `figures.md`.
    #[arg(long)]
    out: PathBuf,
}

/// The seeds of one cell (task × regime × budget): run folder and result.
type Seeds<'a> = Vec<&'a (PathBuf, RunResult)>;

/// The finished runs among `paths` (each a run folder or a folder of run folders), sorted.
fn collect(paths: &[PathBuf]) -> anyhow::Result<Vec<(PathBuf, RunResult)>> {
    let dirs = run_folders(paths).map_err(anyhow::Error::msg)?;
    let mut runs = Vec::new();
    for dir in dirs {
        let path = dir.join("result.json");
        if !path.exists() {
            eprintln!("skipped {}: no result.json (unfinished run?)", dir.display());
            continue;
        }
        let result: RunResult = store::read_json(&path)?;
        runs.push((dir, result));
    }
    Ok(runs)
}

/// A learning curve of a run (`stage`: `sac` for SAC on the learned reward, `dac`): its
/// `<stage>/evals.csv`, or `<stage>_evals.csv` of a result committed under docs/results (which
/// keeps the small files only).
fn run_curve(dir: &Path, stage: &str) -> Vec<(u64, f64)> {
    let curve = eval_curve(&dir.join(stage));
    if curve.is_empty() {
        let committed = std::fs::read_to_string(dir.join(format!("{stage}_evals.csv"))).unwrap_or_default();
        return parse_eval_curve(&committed);
    }
    curve
}

/// The cell a run is drawn in besides its task and regime: the budget, then the preset when it is
/// not the paper's, then `-demos<share>` when SAC mixed the demonstrations into its batches (an
/// evaluator option, never averaged with the runs on the reward alone).
fn setting(r: &RunResult) -> String {
    let base = if r.preset == "paper" { r.budget.clone() } else { format!("{}-{}", r.budget, r.preset) };
    base + &demonstrations_suffix(r.sac_demonstration_share)
}

/// The seeds' learning curves on the env steps every one of them evaluated at: `(step, mean, min, max)`.
fn seed_band(curves: &[Vec<(u64, f64)>]) -> Vec<(f64, f64, f64, f64)> {
    at_common_steps(curves)
        .into_iter()
        .map(|(step, values)| {
            let mean = values.iter().sum::<f64>() / values.len() as f64;
            let lo = values.iter().copied().fold(f64::INFINITY, f64::min);
            let hi = values.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            (step as f64, mean, lo, hi)
        })
        .collect()
}

pub fn run(args: FiguresArgs) -> anyhow::Result<ExitCode> {
    let runs = collect(&args.runs)?;
    if runs.is_empty() {
        anyhow::bail!("no finished `bicql run` among the folders given (none holds a result.json yet)");
    }
    // (setting, trajectories) → task → runs (seeds); the setting is the budget, and the preset
    // too when it is not the paper's (`default-gated`), and SAC's demonstration share when it
    // has one (`default-gated-demos0.25`), so variants are never averaged together.
    let mut cells: BTreeMap<(String, usize), BTreeMap<String, Seeds<'_>>> = BTreeMap::new();
    for run in &runs {
        let r = &run.1;
        cells.entry((setting(r), r.trajectories)).or_default().entry(r.task.clone()).or_default().push(run);
    }
    let mut md = String::from("# Figures\n\nMade by `bicql figures`; every number is the last evaluation of each run ");
    md.push_str("(10 deterministic episodes), mean ± std over the seeds of its cell (the mean alone for one seed; for the baselines: over the\n");
    md.push_str(
        "seeds that ran them, their count in brackets). BC and ValueDICE learn offline from the same\n\
         demonstrations; DAC learns online from them, on the same env steps as SAC on the learned reward;\n\
         IQ-Learn and CSIL learn rewards offline from them, each followed by the same SAC.\n\n",
    );
    md.push_str("| budget | trajectories | task | seeds | BiCQL-ML normalised | BiCQL-ML final return | BC normalised | ValueDICE normalised | DAC normalised | IQ-Learn policy normalised | SAC on IQ-Learn r normalised | SAC on CSIL r normalised | env steps to 90 (per seed) |\n");
    md.push_str("|---|---|---|---|---|---|---|---|---|---|---|---|---|\n");
    let mut figures = Vec::new();
    for ((budget, trajectories), tasks) in &cells {
        let mut panels = Vec::new();
        for (task, seeds) in tasks {
            let r0 = &seeds[0].1;
            let curves: Vec<Vec<(u64, f64)>> = seeds.iter().map(|(dir, _)| run_curve(dir, "sac")).collect();
            let dac_curves: Vec<Vec<(u64, f64)>> = seeds
                .iter()
                .filter(|s| s.1.dac_final_return.is_some())
                .map(|(dir, _)| run_curve(dir, "dac"))
                .filter(|c| !c.is_empty())
                .collect();
            let band = seed_band(&curves);
            let scores: Vec<f64> = seeds.iter().map(|s| s.1.normalised_score).collect();
            let finals: Vec<f64> = seeds.iter().map(|s| s.1.final_return).collect();
            let bc_scores: Vec<f64> = seeds.iter().filter_map(|s| s.1.bc_normalised_score).collect();
            let bc_returns: Vec<f64> = seeds.iter().filter_map(|s| s.1.bc_final_return).collect();
            let vd_scores: Vec<f64> = seeds.iter().filter_map(|s| s.1.valuedice_normalised_score).collect();
            let vd_returns: Vec<f64> = seeds.iter().filter_map(|s| s.1.valuedice_final_return).collect();
            let dac_scores: Vec<f64> = seeds.iter().filter_map(|s| s.1.dac_normalised_score).collect();
            let iq_policy: Vec<f64> = seeds.iter().filter_map(|s| s.1.iqlearn_policy_normalised_score).collect();
            let iq_sac: Vec<f64> = seeds.iter().filter_map(|s| s.1.iqlearn_sac_normalised_score).collect();
            let csil_sac: Vec<f64> = seeds.iter().filter_map(|s| s.1.csil_sac_normalised_score).collect();
            let summary = |xs: &[f64]| {
                if xs.is_empty() {
                    "-".to_string()
                } else {
                    format!("{} ({})", mean_sd_text(xs), xs.len())
                }
            };
            let _ = writeln!(
                md,
                "| {budget} | {trajectories} | {task} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
                seeds.len(),
                mean_sd_text(&scores),
                mean_sd_text(&finals),
                summary(&bc_scores),
                summary(&vd_scores),
                summary(&dac_scores),
                summary(&iq_policy),
                summary(&iq_sac),
                summary(&csil_sac),
                seeds
                    .iter()
                    .map(|s| s.1.steps_to_90.map_or("not reached".to_string(), |v| v.to_string()))
                    .collect::<Vec<_>>()
                    .join(", ")
            );
            let mut series = vec![Series {
                band: if seeds.len() > 1 {
                    band.iter().map(|&(x, _, lo, hi)| (x, lo, hi)).collect()
                } else {
                    Vec::new()
                },
                ..Series::curve("BiCQL-ML → SAC", "#1f77b4", band.iter().map(|&(x, m, _, _)| (x, m)).collect())
            }];
            if !dac_curves.is_empty() {
                let dac_band = seed_band(&dac_curves);
                series.push(Series {
                    band: if dac_curves.len() > 1 {
                        dac_band.iter().map(|&(x, _, lo, hi)| (x, lo, hi)).collect()
                    } else {
                        Vec::new()
                    },
                    ..Series::curve("DAC (online)", "#8c564b", dac_band.iter().map(|&(x, m, _, _)| (x, m)).collect())
                });
            }
            // SAC on the other reward learners' rewards, mean over the seeds that ran them.
            for (stage, name, colour, ran) in [
                (
                    "iqlearn/sac",
                    "IQ-Learn → SAC",
                    "#e377c2",
                    seeds.iter().map(|s| s.1.iqlearn_sac_final_return.is_some()).collect::<Vec<_>>(),
                ),
                (
                    "csil/sac",
                    "CSIL → SAC",
                    "#17becf",
                    seeds.iter().map(|s| s.1.csil_sac_final_return.is_some()).collect(),
                ),
            ] {
                let curves: Vec<Vec<(u64, f64)>> = seeds
                    .iter()
                    .zip(&ran)
                    .filter(|(_, &ran)| ran)
                    .map(|((dir, _), _)| run_curve(dir, stage))
                    .filter(|c| !c.is_empty())
                    .collect();
                if !curves.is_empty() {
                    let mean = seed_band(&curves).iter().map(|&(x, m, _, _)| (x, m)).collect();
                    series.push(Series::curve(name, colour, mean));
                }
            }
            if !bc_returns.is_empty() {
                series.push(Series::level("BC", "#ff7f0e", mean_sd_sample(&bc_returns).0));
            }
            if !vd_returns.is_empty() {
                series.push(Series::level("ValueDICE", "#9467bd", mean_sd_sample(&vd_returns).0));
            }
            series.push(Series::level("expert", "#2ca02c", r0.expert_return));
            series.push(Series::level("random", "#d62728", r0.random_return));
            let seeds_note = if seeds.len() == 1 { "1 seed".to_string() } else { format!("{} seeds", seeds.len()) };
            let name = task.parse::<bicql_envs::Task>().map_or(task.clone(), |t| t.gym_id().to_string());
            panels.push(Panel { title: format!("{name} ({seeds_note})"), series });
        }
        let title = format!(
            "{trajectories} expert {} (budget {budget})",
            if *trajectories == 1 { "trajectory" } else { "trajectories" }
        );
        let subtitle = if budget.contains("-demos") {
            "true return of SAC trained on the BiCQL-ML reward with demonstrations in its batches: mean over seeds, band: their range"
        } else {
            "true return of SAC trained on the BiCQL-ML reward: mean over seeds, band: their range"
        };
        let name = format!("figure-{budget}-{trajectories}traj.svg");
        store::write_atomic(&args.out.join(&name), svg_figure(&title, subtitle, &panels, 4).as_bytes())?;
        figures.push(name);
    }
    md.push('\n');
    for name in &figures {
        let _ = writeln!(md, "![{name}]({name})\n");
    }
    let _ = writeln!(
        md,
        "Runs: {}.",
        runs.iter().map(|(d, _)| format!("`{}`", d.display())).collect::<Vec<_>>().join(", ")
    );
    store::write_atomic(&args.out.join("figures.md"), md.as_bytes())?;
    print!("{}", md.lines().take_while(|l| !l.starts_with("![")).collect::<Vec<_>>().join("\n"));
    println!();
    for name in &figures {
        println!("wrote {}", Path::new(&args.out).join(name).display());
    }
    Ok(ExitCode::SUCCESS)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seeds_are_averaged_on_the_steps_all_of_them_reached() {
        let a = vec![(10, 1.0), (20, 3.0), (30, 5.0)];
        let b = vec![(10, 3.0), (20, 7.0)];
        assert_eq!(seed_band(&[a, b]), vec![(10.0, 2.0, 1.0, 3.0), (20.0, 5.0, 3.0, 7.0)]);
        assert_eq!(mean_sd_sample(&[1.0, 3.0]), (2.0, 2f64.sqrt()));
        assert_eq!(mean_sd_sample(&[4.0]), (4.0, 0.0));
    }

    #[test]
    fn runs_with_demonstrations_in_the_batches_are_a_cell_of_their_own() {
        let text = r#"{"task":"hopper","trajectories":1,"budget":"quick","seed":0,"reward_scaling":"non-negative",
            "preset":"gated","proposal":null,"demonstrations":1000,"demonstration_return":3000,"final_return":1,
            "final_return_std":0,"normalised_score":0,"best_return":1,"steps_to_90":null,"env_steps":10,
            "expert_return":3000,"random_return":10,"outer_iterations":1,"selected_iteration":1,
            "chosen_reward_change":null,"chosen_spearman":null}"#;
        let default: RunResult = serde_json::from_str(text).unwrap();
        assert_eq!(default.sac_demonstration_share, 0.0, "results from before the option read as without it");
        assert_eq!(setting(&default), "quick-gated");
        let demos = RunResult { sac_demonstration_share: 0.25, ..default.clone() };
        assert_eq!(setting(&demos), "quick-gated-demos0.25");
        let paper = RunResult { preset: "paper".into(), ..demos };
        assert_eq!(setting(&paper), "quick-demos0.25");
    }
}
