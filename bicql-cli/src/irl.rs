//! `bicql irl`: learn a reward from a dataset with BiCQL-ML.

use bicql_core::bicql::{learn, BiCqlConfig, LearnOptions, Preset};
use bicql_core::budget::Budget;
use bicql_core::dataset::Dataset;
use bicql_core::store;
use bicql_envs::Task;
use clap::Args;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Args)]
pub struct IrlArgs {
    /// The dataset (HDF5, D4RL's layout; without an expert mask every transition is D_E).
    #[arg(long)]
    data: PathBuf,
    /// The task (default: the dataset's own, from its metadata); checks the sizes.
    #[arg(long)]
    task: Option<Task>,
    /// Output folder: reward/, q/, iterations.csv, checkpoints/.
    #[arg(long)]
    out: PathBuf,
    /// How much compute to spend [default: default].
    #[arg(long)]
    budget: Option<Budget>,
    /// The variant of the method: `gated` (the default: the reward gated by the occupancy of the
    /// demonstrations' states; on Ant of their state-action pairs) or `paper` (the paper's reward
    /// as learned).
    #[arg(long)]
    preset: Option<Preset>,
    /// A JSON file of BiCqlConfig fields replacing the budget's and the preset's (fields left
    /// out take BiCqlConfig's defaults).
    #[arg(long, conflicts_with_all = ["budget", "preset"])]
    config: Option<PathBuf>,
    /// Continue the run in --out from its latest checkpoint, with the configuration it was
    /// started with (so --budget, --preset and --config are refused).
    #[arg(long, conflicts_with_all = ["budget", "preset", "config"])]
    resume: bool,
    #[arg(long)]
    quiet: bool,
    /// Afterwards, audit every outer iteration's reward (bicql audit, non-negative scaling as SAC
    /// sees it, the standard bank; and the scripted check against the dataset's demonstrations)
    /// and write `iteration_audit.csv`: how the exploits' margins move over the outer loop, and
    /// which iteration each selection rule chooses. Needs --task or a dataset that names its task.
    #[arg(long)]
    audit: bool,
}

pub fn run(args: IrlArgs) -> anyhow::Result<ExitCode> {
    let data = Dataset::read_hdf5(&args.data)?;
    let task = match args.task {
        Some(t) => Some(t),
        None => data.metadata.task.as_deref().and_then(|t| t.parse().ok()),
    };
    data.check(&args.data, task)?;
    let config = if args.resume {
        let (_, saved) = crate::args::saved_run(&args.out)?;
        serde_json::from_value(saved["config"].clone())?
    } else {
        match &args.config {
            Some(path) => store::read_config::<BiCqlConfig>(path)?,
            None => {
                args.preset.unwrap_or_default().apply(task, BiCqlConfig::for_budget(args.budget.unwrap_or_default()))
            }
        }
    };
    let bar = crate::progress::bar(config.outer_iterations as u64, "outer iterations", args.quiet);
    let options = LearnOptions { resume: args.resume, stop_at: None };
    let summary = learn(&data, task, &config, &args.out, &options, &mut |s| show_iteration(&bar, s))?;
    bar.finish_and_clear();
    let last = summary.history.last().expect("at least one iteration");
    let chosen = &summary.history[summary.selected_iteration.max(1) - 1];
    println!(
        "BiCQL-ML: {} outer iterations on {} transitions ({} expert)",
        summary.iterations,
        data.len(),
        data.expert_indices().len()
    );
    println!(
        "  expert log-likelihood {:.3} (first iteration {:.3})",
        last.expert_log_likelihood, summary.history[0].expert_log_likelihood
    );
    if let Some(ll) = last.held_out_log_likelihood {
        println!("  on held-out expert transitions (M = 500) {ll:.3}");
    }
    println!(
        "  reward on expert data {:.3} ± {:.3}; change in the last iteration {}",
        last.reward_mean_expert,
        last.reward_std_expert,
        last.reward_change.map_or("-".into(), |v| format!("{v:.4}"))
    );
    if let Some(rho) = last.spearman_true_reward {
        println!("  Spearman correlation with the true reward on held-out transitions {rho:.3}");
    }
    if summary.selected_iteration != summary.iterations || chosen.scripted_check.is_some() {
        println!(
            "  the reward is iteration {}'s (held-out log-likelihood {}): {}",
            summary.selected_iteration,
            chosen.held_out_log_likelihood.map_or("-".into(), |v| format!("{v:.3}")),
            bicql_core::bicql::RewardSelection::reason(&summary.history, summary.selected_iteration)
        );
    }
    if let Some(dir) = &summary.reward_dir {
        println!("reward written to {}", dir.display());
    }
    if args.audit {
        let task = task.ok_or_else(|| anyhow::anyhow!("--audit needs the task: pass --task"))?;
        audit_iterations(task, &args.out, &data, &summary, config.reward_selection)?;
    }
    Ok(ExitCode::SUCCESS)
}

/// `bicql irl --audit`: one audit row per outer iteration's reward, printed as it is done (the
/// library writes `OUT/iteration_audit.csv`), with the scripted check against the
/// demonstrations, and which iteration each selection rule chooses from them.
fn audit_iterations(
    task: Task,
    out: &std::path::Path,
    data: &Dataset,
    summary: &bicql_core::bicql::LearnSummary,
    rule: bicql_core::bicql::RewardSelection,
) -> anyhow::Result<()> {
    use bicql_core::bicql::RewardSelection;
    let bank = bicql_core::audit::shipped_bank(task, true, Vec::new())?;
    println!(
        "iteration | expert learned/step | smallest margin (set) | expert paid most | Spearman | scripted check against the demonstrations (set)"
    );
    let rows = bicql_core::audit::audit_iterations(task, out, summary.iterations, &bank, Some(data), &mut |r| {
        let scripted = r.scripted.as_ref().map_or("-".into(), |c| format!("{:.2} ({})", c.min_margin, c.worst_set));
        println!(
            "{:>9} | {:>19.3} | {:>8.2} ({}) | {} | {:.3} | {scripted}",
            r.iteration,
            r.expert_learned_per_step,
            r.min_margin,
            r.worst_set,
            r.expert_paid_most,
            r.spearman_learned_true
        )
    })?;
    // The run's own checks where its rule made them (its episodes and scaling), else the audit's.
    let mut history = summary.history.clone();
    for (h, r) in history.iter_mut().zip(&rows) {
        if h.scripted_check.is_none() {
            h.scripted_check = r.scripted.clone();
        }
    }
    let audited = match rule {
        RewardSelection::AuditedHeldOutLikelihood { .. } => rule,
        _ => RewardSelection::AuditedHeldOutLikelihood {
            patience: 5,
            episodes: 5,
            scaling: bicql_core::reward::RewardScaling::NonNegative,
        },
    };
    let held_out = RewardSelection::BestHeldOutLikelihood { patience: 5 }.choose(&history);
    let audited = audited.choose(&history);
    println!(
        "over these {} iterations the best held-out likelihood is iteration {held_out}'s; \
         reward_selection audited_held_out_likelihood chooses iteration {audited}",
        history.len()
    );
    Ok(())
}

/// Updates a bar with an outer iteration's key numbers.
pub fn show_iteration(bar: &indicatif::ProgressBar, s: &bicql_core::bicql::IterationStats) {
    bar.set_position(s.iteration as u64);
    bar.set_message(format!(
        "| expert log-lik {:.2} | Δr {} | gap {:.2}",
        s.expert_log_likelihood,
        s.reward_change.map_or("-".into(), |v| format!("{v:.3}")),
        s.cql_gap
    ));
}
