//! `bicql run`: the main job. Expert demonstrations → BiCQL-ML → SAC on the learned reward →
//! a report. Every stage writes into the output folder and is skipped (or resumed from its
//! checkpoint) when the command is run again, so a killed run continues where it stopped.

use crate::irl::{irl_config, show_iteration, Budget};
use crate::paths::policies_dir;
use crate::report::{svg_plot, Series};
use crate::sac::{eval_curve, show_progress};
use bicql_core::bc::{self, BcConfig, BcSummary};
use bicql_core::bicql::{learn, BiCqlConfig, LearnOptions, LearnSummary, Preset};
use bicql_core::dac::DacConfig;
use bicql_core::dataset::{generate, Behaviour, Dataset};
use bicql_core::eval::{normalized_score, steps_to_reach};
use bicql_core::experts::load_returns;
use bicql_core::policy::Policy;
use bicql_core::reward::{RewardModel, RewardScaling};
use bicql_core::sac::{train, SacConfig, SacSummary, TrainOptions};
use bicql_core::store;
use bicql_core::valuedice::{self, ValueDiceConfig, ValueDiceOptions, ValueDiceSummary};
use bicql_envs::Task;
use clap::Args;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

#[derive(Args)]
pub struct RunArgs {
    /// The task: halfcheetah, hopper, walker2d or ant.
    #[arg(long, default_value = "hopper")]
    task: Task,
    /// Expert trajectories to learn from (the paper's regimes: 1 and 10).
    #[arg(long, default_value_t = 10)]
    trajectories: usize,
    /// quick: a few minutes on 2 cores; default: at most 30 minutes; full: paper scale.
    #[arg(long, value_enum, default_value = "default")]
    budget: Budget,
    /// Seed of the demonstrations, the reward learner and SAC.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Output folder (default: runs/<task>-<trajectories>traj-<budget>-seed<seed>).
    #[arg(long)]
    out: Option<PathBuf>,
    /// The variant of the reward learner: `gated` (the default: the reward gated by the
    /// occupancy of the demonstrations' states) or `paper` (the paper's reward as learned).
    #[arg(long)]
    preset: Option<Preset>,
    /// A JSON file of BiCqlConfig fields replacing the budget's and the preset's reward-learning
    /// settings.
    #[arg(long, conflicts_with = "preset")]
    irl_config: Option<PathBuf>,
    /// A JSON file of SacConfig fields replacing the budget's SAC settings.
    #[arg(long)]
    sac_config: Option<PathBuf>,
    /// How SAC sees the learned reward: raw, standardised ((r − mean)/std on the data) or
    /// non-negative ((r − min)/std: no step the data covers is worth less than falling over).
    #[arg(long, default_value_t = RewardScaling::NonNegative)]
    reward_scaling: RewardScaling,
    /// A JSON file of BcConfig fields replacing the budget's behavioural-cloning settings.
    #[arg(long)]
    bc_config: Option<PathBuf>,
    /// Skip the behavioural-cloning baseline (by default it learns from the same demonstrations,
    /// and its return is reported beside BiCQL-ML's).
    #[arg(long)]
    no_bc: bool,
    /// Also run the offline ValueDICE baseline on the same demonstrations (about 20 minutes per
    /// core at the default budget), reported beside BiCQL-ML's return.
    #[arg(long)]
    valuedice: bool,
    /// A JSON file of ValueDiceConfig fields replacing the budget's ValueDICE settings.
    #[arg(long)]
    valuedice_config: Option<PathBuf>,
    /// Also run the online DAC baseline: SAC, on the same budget of env steps as SAC on the
    /// learned reward, trained on a discriminator learnt against the same demonstrations.
    #[arg(long)]
    dac: bool,
    /// A JSON file of DacConfig fields (the discriminator; its agent is SAC on the budget's settings).
    #[arg(long)]
    dac_config: Option<PathBuf>,
    /// No progress bars.
    #[arg(long)]
    quiet: bool,
}

/// "1 expert trajectory", "10 expert trajectories".
fn trajectories(n: usize) -> String {
    format!("{n} expert {}", if n == 1 { "trajectory" } else { "trajectories" })
}

/// The behavioural-cloning baseline at a budget.
fn bc_config(budget: Budget, seed: u64) -> BcConfig {
    match budget {
        Budget::Quick => BcConfig { steps: 2_000, eval_every: 0, seed, ..BcConfig::default() },
        Budget::Default | Budget::Full => BcConfig { seed, ..BcConfig::default() },
    }
}

/// The ValueDICE baseline at a budget.
fn valuedice_config(budget: Budget, seed: u64) -> ValueDiceConfig {
    match budget {
        Budget::Quick => ValueDiceConfig { steps: 2_000, eval_every: 0, seed, ..ValueDiceConfig::default() },
        Budget::Default => ValueDiceConfig { seed, ..ValueDiceConfig::default() },
        Budget::Full => ValueDiceConfig { steps: 500_000, seed, ..ValueDiceConfig::default() },
    }
}

/// SAC on the learned reward at a budget (and the agent of DAC, on the same budget).
pub(crate) fn sac_config(budget: Budget, task: Task, seed: u64) -> SacConfig {
    let base = SacConfig { seed, ..SacConfig::preset(task) };
    match budget {
        Budget::Quick => SacConfig {
            total_steps: 30_000,
            learning_starts: 5_000,
            eval_every: 5_000,
            checkpoint_every: 10_000,
            ..base
        },
        Budget::Default => SacConfig { total_steps: 300_000, eval_every: 10_000, checkpoint_every: 50_000, ..base },
        Budget::Full => SacConfig { total_steps: 1_000_000, ..base },
    }
}

pub fn run(args: RunArgs) -> anyhow::Result<ExitCode> {
    anyhow::ensure!(args.trajectories > 0, "--trajectories must be at least 1");
    let task = args.task;
    let budget = format!("{:?}", args.budget).to_lowercase();
    let preset = args.preset.unwrap_or_default();
    let out = args.out.clone().unwrap_or_else(|| {
        let setting = if args.irl_config.is_some() { format!("{budget}-custom") } else { format!("{budget}-{preset}") };
        PathBuf::from("runs").join(format!("{}-{}traj-{setting}-seed{}", task.name(), args.trajectories, args.seed))
    });
    let policies = policies_dir(task);
    let returns = load_returns(&policies).map_err(|e| {
        anyhow::anyhow!(
            "{e}\nbicql run needs the shipped expert of {} in {}; make one with \
             `bicql sac --task {} --out RUN` and `bicql experts --run RUN --out {}`",
            task.gym_id(),
            policies.display(),
            task.name(),
            policies.display()
        )
    })?;
    println!(
        "bicql run: {} with {}, budget {budget}, into {}",
        task.gym_id(),
        trajectories(args.trajectories),
        out.display()
    );

    let stages = 3 + usize::from(!args.no_bc) + usize::from(args.valuedice) + usize::from(args.dac);

    // One process per run folder (its stages lock their own subfolders too).
    let _lock = store::OutputLock::acquire(&out)?;

    // 1. The demonstrations.
    let data_path = out.join("demonstrations.hdf5");
    let data = match Dataset::read_hdf5(&data_path) {
        Ok(d) => d,
        Err(_) => {
            let expert = Policy::load(&policies.join("expert"))?;
            let mut d = generate(
                task,
                &[(Behaviour::Policy { name: "expert", policy: &expert }, true)],
                args.trajectories,
                args.seed,
                "expert",
            )?;
            d.metadata.source = serde_json::json!({"policies": policies, "stage": "bicql run"});
            d.write_hdf5(&data_path)?;
            d
        }
    };
    data.check(&data_path, Some(task))?;
    let demo_return = data.metadata.episodes.iter().map(|e| e.episode_return).sum::<f64>()
        / data.metadata.episodes.len().max(1) as f64;
    println!("[1/{stages}] demonstrations: {} transitions, mean true return {demo_return:.1}", data.len());

    // 2. The reward.
    let irl_dir = out.join("irl");
    let irl_cfg = match &args.irl_config {
        Some(path) => store::read_json(path)?,
        None => preset.apply(BiCqlConfig { seed: args.seed, ..irl_config(args.budget) }),
    };
    let reward_dir = irl_dir.join("reward");
    // A finished reward learner resumes to its end at once (the loop has nothing left to do).
    let history: LearnSummary = {
        let resume = has_checkpoint(&irl_dir)?;
        let bar = crate::progress::bar(irl_cfg.outer_iterations as u64, "BiCQL-ML outer iterations", args.quiet);
        let s =
            learn(&data, Some(task.name()), &irl_cfg, &irl_dir, &LearnOptions { resume, stop_at: None }, &mut |s| {
                show_iteration(&bar, s)
            })?;
        bar.finish_and_clear();
        s
    };
    let chosen = history.history.get(history.selected_iteration.wrapping_sub(1));
    println!(
        "[2/{stages}] BiCQL-ML: {} outer iterations, the reward of iteration {}: expert log-likelihood {}, held out {}",
        history.iterations,
        history.selected_iteration,
        chosen.map_or("-".into(), |l| format!("{:.3}", l.expert_log_likelihood)),
        chosen.and_then(|l| l.held_out_log_likelihood).map_or("-".into(), |v| format!("{v:.3}"))
    );

    // 3. SAC on the learned reward (scaled with its statistics on the data), measured by the true return.
    let sac_dir = out.join("sac");
    let sac_cfg = match &args.sac_config {
        Some(path) => store::read_json(path)?,
        None => sac_config(args.budget, task, args.seed),
    };
    let summary: SacSummary = finished_or(&sac_dir, || {
        let resume = has_checkpoint(&sac_dir)?;
        let mut reward = RewardModel::load(&reward_dir)?.scaled(args.reward_scaling);
        let bar = crate::progress::bar(sac_cfg.total_steps, "SAC env steps", args.quiet);
        let s = train(task, &sac_cfg, &mut reward, &sac_dir, &TrainOptions { resume, stop_at: None }, &mut |p| {
            show_progress(&bar, p)
        })?;
        bar.finish_and_clear();
        Ok(s)
    })?;
    let curve = eval_curve(&sac_dir);
    let (expert, random) = (returns.expert.mean_return, returns.random.mean_return);
    let final_return = summary.last_eval.map_or(f64::NAN, |e| e.1);
    let score = normalized_score(final_return, random, expert);
    let to_90 = steps_to_reach(&curve, random + 0.9 * (expert - random));
    println!(
        "[3/{stages}] SAC on the learned reward: final true return {final_return:.1}, normalised score {score:.1}"
    );

    // 4. The behavioural-cloning baseline on the same demonstrations (seconds to a minute).
    let bc_dir = out.join("bc");
    let bc: Option<BcSummary> = if args.no_bc {
        None
    } else {
        let summary: BcSummary = finished_or(&bc_dir, || {
            let bc_cfg = match &args.bc_config {
                Some(path) => store::read_json(path)?,
                None => bc_config(args.budget, args.seed),
            };
            Ok(bc::train(&data, task, &bc_cfg, &bc_dir, &mut |_| {})?)
        })?;
        let last = summary.evals.last().map_or(f64::NAN, |e| e.mean_return);
        println!(
            "[4/{stages}] BC baseline on the same demonstrations: final true return {last:.1}, normalised score {:.1}",
            normalized_score(last, returns.random.mean_return, returns.expert.mean_return)
        );
        Some(summary)
    };
    let bc_final = bc.as_ref().and_then(|s| s.evals.last()).map(|e| (e.mean_return, e.std_return));

    // 5. The offline ValueDICE baseline on the same demonstrations (on request; resumable).
    let vd_dir = out.join("valuedice");
    let vd: Option<ValueDiceSummary> = if !args.valuedice {
        None
    } else {
        let summary: ValueDiceSummary = finished_or(&vd_dir, || {
            let vd_cfg = match &args.valuedice_config {
                Some(path) => store::read_json(path)?,
                None => valuedice_config(args.budget, args.seed),
            };
            let resume = has_checkpoint(&vd_dir)?;
            let bar = crate::progress::bar(vd_cfg.steps as u64, "ValueDICE steps", args.quiet);
            let s = valuedice::train(
                &data,
                task,
                &vd_cfg,
                &vd_dir,
                &ValueDiceOptions { resume, stop_at: None },
                &mut |e| {
                    bar.set_position(e.step as u64);
                    bar.set_message(format!("true return {:.1}", e.mean_return));
                },
            )?;
            bar.finish_and_clear();
            Ok(s)
        })?;
        let last = summary.evals.last().map_or(f64::NAN, |e| e.mean_return);
        println!(
            "[{}/{stages}] ValueDICE baseline on the same demonstrations: final true return {last:.1}, normalised score {:.1}",
            4 + usize::from(!args.no_bc),
            normalized_score(last, returns.random.mean_return, returns.expert.mean_return)
        );
        Some(summary)
    };
    let vd_final = vd.as_ref().and_then(|s| s.evals.last()).map(|e| (e.mean_return, e.std_return));

    // 6. The online DAC baseline on the same demonstrations and env-step budget (on request; resumable).
    let dac_dir = out.join("dac");
    let dac: Option<SacSummary> = if !args.dac {
        None
    } else {
        let summary: SacSummary = finished_or(&dac_dir, || {
            let dac_cfg = match &args.dac_config {
                Some(path) => store::read_json(path)?,
                None => DacConfig { seed: args.seed, ..DacConfig::default() },
            };
            let resume = has_checkpoint(&dac_dir)?;
            let bar = crate::progress::bar(sac_cfg.total_steps, "DAC env steps", args.quiet);
            let s = bicql_core::dac::train(
                &data,
                task,
                &sac_cfg,
                &dac_cfg,
                &dac_dir,
                &TrainOptions { resume, stop_at: None },
                &mut |p| show_progress(&bar, p),
            )?;
            bar.finish_and_clear();
            Ok(s)
        })?;
        let last = summary.last_eval.map_or(f64::NAN, |e| e.1);
        println!(
            "[{stages}/{stages}] DAC baseline (online, {} env steps) on the same demonstrations: final true return {last:.1}, normalised score {:.1}",
            summary.env_steps,
            normalized_score(last, returns.random.mean_return, returns.expert.mean_return)
        );
        Some(summary)
    };
    let dac_curve = if dac.is_some() { eval_curve(&dac_dir) } else { Vec::new() };
    let dac_final = dac.as_ref().and_then(|s| s.last_eval).map(|e| (e.1, e.2));

    // The reward audit: the chosen reward as SAC saw it, against the bank, with this run's BC
    // and SAC policies in it (forward passes: seconds).
    let audit_report = {
        let reward = RewardModel::load(&reward_dir)?.scaled(args.reward_scaling);
        let extra = [("bc", bc_dir.join("policy")), ("sac-on-this-reward", sac_dir.join("policy"))]
            .into_iter()
            .filter(|(_, dir)| dir.join("policy.json").exists())
            .map(|(name, dir)| (name.to_string(), dir))
            .collect();
        let bank = crate::audit::bank(task, true, extra)?;
        let report = bicql_core::audit::audit(task, &reward, &bank, &bicql_core::audit::AuditOptions::default())?;
        store::write_json(&out.join("audit.json"), &report)?;
        println!(
            "reward audit: {} (smallest margin {:.2}, {})",
            if report.expert_paid_most { "the expert is paid most" } else { "a set is paid as much as the expert" },
            report.min_margin,
            report.worst_set
        );
        report
    };

    // The report.
    let svg =
        svg_plot(
            &format!("{}: SAC on the BiCQL-ML reward ({})", task.gym_id(), trajectories(args.trajectories)),
            &[
                Series::curve("SAC on learned r", "#1f77b4", curve.iter().map(|&(s, r)| (s as f64, r)).collect()),
                Series::level("expert", "#2ca02c", expert),
                Series::level("random", "#d62728", random),
            ]
            .into_iter()
            .chain(bc_final.map(|(r, _)| Series::level("BC (offline)", "#ff7f0e", r)))
            .chain(vd_final.map(|(r, _)| Series::level("ValueDICE (offline)", "#9467bd", r)))
            .chain((!dac_curve.is_empty()).then(|| {
                Series::curve("DAC (online)", "#8c564b", dac_curve.iter().map(|&(s, r)| (s as f64, r)).collect())
            }))
            .collect::<Vec<_>>(),
        );
    store::write_atomic(&out.join("return.svg"), svg.as_bytes())?;
    let markdown = report_markdown(
        &args,
        &budget,
        &data,
        demo_return,
        &history,
        &summary,
        [bc_final, vd_final, dac_final],
        expert,
        random,
        score,
        to_90,
    ) + &format!("\n## Reward audit (`audit.json`)\n\n{}", crate::audit::table(&audit_report));
    store::write_atomic(&out.join("report.md"), markdown.as_bytes())?;
    let last = chosen;
    let result = RunResult {
        task: task.name().into(),
        trajectories: args.trajectories,
        budget: budget.clone(),
        seed: args.seed,
        threads: rayon::current_num_threads(),
        reward_scaling: args.reward_scaling.to_string(),
        preset: preset_name(&irl_cfg),
        audit_min_margin: Some(audit_report.min_margin),
        audit_expert_paid_most: Some(audit_report.expert_paid_most),
        proposal: serde_json::to_value(irl_cfg.proposal)?,
        demonstrations: data.len(),
        demonstration_return: demo_return,
        final_return,
        final_return_std: summary.last_eval.map_or(f64::NAN, |e| e.2),
        normalised_score: score,
        best_return: curve.iter().map(|c| c.1).fold(f64::NEG_INFINITY, f64::max),
        steps_to_90: to_90,
        env_steps: summary.env_steps,
        expert_return: expert,
        random_return: random,
        outer_iterations: history.iterations,
        selected_iteration: history.selected_iteration,
        chosen_reward_change: last.and_then(|l| l.reward_change),
        chosen_spearman: last.and_then(|l| l.spearman_true_reward),
        bc_final_return: bc_final.map(|b| b.0),
        bc_normalised_score: bc_final.map(|b| normalized_score(b.0, random, expert)),
        valuedice_final_return: vd_final.map(|b| b.0),
        valuedice_normalised_score: vd_final.map(|b| normalized_score(b.0, random, expert)),
        dac_final_return: dac_final.map(|b| b.0),
        dac_normalised_score: dac_final.map(|b| normalized_score(b.0, random, expert)),
        dac_steps_to_90: dac.as_ref().and_then(|_| steps_to_reach(&dac_curve, random + 0.9 * (expert - random))),
    };
    store::write_json(&out.join("result.json"), &result)?;
    println!("report: {} (plot: {})", out.join("report.md").display(), out.join("return.svg").display());
    Ok(ExitCode::SUCCESS)
}

fn paper_preset() -> String {
    Preset::Paper.name().into()
}

/// The preset `config` is, at some budget and seed.
fn preset_name(config: &BiCqlConfig) -> String {
    Preset::ALL.into_iter().find(|p| p.apply(config.clone()) == *config).map_or("custom".into(), |p| p.name().into())
}

/// A stage's summary: its `summary.json` once it has finished (a run started again skips it),
/// else what `compute` returns (training it, or resuming it from its checkpoint).
fn finished_or<S: serde::de::DeserializeOwned>(
    dir: &Path,
    compute: impl FnOnce() -> anyhow::Result<S>,
) -> anyhow::Result<S> {
    match store::read_json::<S>(&dir.join("summary.json")) {
        Ok(s) => Ok(s),
        Err(_) => compute(),
    }
}

/// Whether a stage's folder holds a checkpoint to resume from.
fn has_checkpoint(dir: &Path) -> anyhow::Result<bool> {
    Ok(store::Checkpoints::new(dir.join("checkpoints")).latest()?.is_some())
}

/// `result.json` of a run: the numbers of its report, for tables over many runs (`bicql results`).
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct RunResult {
    pub task: String,
    pub trajectories: usize,
    pub budget: String,
    pub seed: u64,
    /// The thread count it ran with (results are identical for the same count).
    #[serde(default)]
    pub threads: usize,
    pub reward_scaling: String,
    /// The reward learner's preset (`paper`, `gated`), or `custom` for a configuration that is
    /// neither; runs from before presets existed are the paper's.
    #[serde(default = "paper_preset")]
    pub preset: String,
    /// The reward audit of the chosen reward (bicql audit): the smallest margin and whether the
    /// expert is paid most (absent in runs from before the audit existed).
    #[serde(default)]
    pub audit_min_margin: Option<f64>,
    #[serde(default)]
    pub audit_expert_paid_most: Option<bool>,
    pub proposal: serde_json::Value,
    pub demonstrations: usize,
    pub demonstration_return: f64,
    /// The last evaluation's mean true return (10 deterministic episodes) and its std.
    pub final_return: f64,
    pub final_return_std: f64,
    pub normalised_score: f64,
    /// The best evaluation on the way (not a selection: reported beside the final one).
    pub best_return: f64,
    pub steps_to_90: Option<u64>,
    pub env_steps: u64,
    pub expert_return: f64,
    pub random_return: f64,
    pub outer_iterations: usize,
    /// The outer iteration whose reward SAC was trained on.
    pub selected_iteration: usize,
    pub chosen_reward_change: Option<f64>,
    pub chosen_spearman: Option<f64>,
    /// The behavioural-cloning baseline on the same demonstrations (absent with --no-bc).
    #[serde(default)]
    pub bc_final_return: Option<f64>,
    #[serde(default)]
    pub bc_normalised_score: Option<f64>,
    /// The offline ValueDICE baseline on the same demonstrations (with --valuedice).
    #[serde(default)]
    pub valuedice_final_return: Option<f64>,
    #[serde(default)]
    pub valuedice_normalised_score: Option<f64>,
    /// The online DAC baseline on the same demonstrations and env-step budget (with --dac).
    #[serde(default)]
    pub dac_final_return: Option<f64>,
    #[serde(default)]
    pub dac_normalised_score: Option<f64>,
    #[serde(default)]
    pub dac_steps_to_90: Option<u64>,
}

#[allow(clippy::too_many_arguments)]
fn report_markdown(
    args: &RunArgs,
    budget: &str,
    data: &Dataset,
    demo_return: f64,
    irl: &LearnSummary,
    sac: &SacSummary,
    baselines: [Option<(f64, f64)>; 3],
    expert: f64,
    random: f64,
    score: f64,
    to_90: Option<u64>,
) -> String {
    let mut m = String::new();
    let task = args.task;
    let _ = writeln!(m, "# bicql run: {}, {}, budget {budget}\n", task.gym_id(), trajectories(args.trajectories));
    let _ = writeln!(m, "![true return vs env steps](return.svg)\n");
    let _ = writeln!(m, "| quantity | value |\n|---|---|");
    let final_eval = sac.last_eval.map_or("-".into(), |(s, r, sd)| format!("{r:.1} ± {sd:.1} (at {s} env steps)"));
    let _ = writeln!(m, "| final true return (10 deterministic episodes) | {final_eval} |");
    let _ = writeln!(m, "| normalised score 100·(R − R_random)/(R_expert − R_random) | {score:.1} |");
    let _ = writeln!(m, "| shipped expert / uniform random return | {expert:.1} / {random:.1} |");
    let _ = writeln!(
        m,
        "| env steps to reach a normalised score of 90 | {} |",
        to_90.map_or("not reached".into(), |s| s.to_string())
    );
    let _ = writeln!(m, "| env steps used (SAC; reward learning uses none) | {} |", sac.env_steps);
    let _ = writeln!(m, "| learned reward as SAC sees it | {} |", args.reward_scaling);
    let _ = writeln!(m, "| demonstrations | {} transitions, mean true return {demo_return:.1} |", data.len());
    let _ = writeln!(m, "| wall time of SAC | {:.0} s |", sac.wall_s);
    for (name, result) in ["BC (offline)", "ValueDICE (offline)", "DAC (online, same env steps)"].iter().zip(baselines)
    {
        if let Some((r, sd)) = result {
            let _ = writeln!(
                m,
                "| baseline: {name} on the same demonstrations | {r:.1} ± {sd:.1} (normalised {:.1}) |",
                normalized_score(r, random, expert)
            );
        }
    }
    let _ = writeln!(m, "\n## BiCQL-ML, per outer iteration\n");
    let _ = writeln!(
        m,
        "SAC was trained on the reward of iteration {} ({}).\n",
        irl.selected_iteration,
        if irl.selected_iteration == irl.iterations {
            "the last one"
        } else {
            "the best held-out expert log-likelihood"
        }
    );
    let _ = writeln!(m, "| iteration | expert log-likelihood | held-out (M = 500) | reward change | r on D_E | Spearman with true r | Bellman error | CQL gap | V̂ (M = 10 / 50 / 500) |");
    let _ = writeln!(m, "|---|---|---|---|---|---|---|---|---|");
    let opt = |v: Option<f64>| v.map_or("-".into(), |v| format!("{v:.3}"));
    for s in &irl.history {
        let _ = writeln!(
            m,
            "| {}{} | {:.3} | {} | {} | {:.3} ± {:.3} | {} | {:.3} | {:.3} | {:.2} / {:.2} / {:.2} |",
            s.iteration,
            if s.iteration == irl.selected_iteration { " (chosen)" } else { "" },
            s.expert_log_likelihood,
            opt(s.held_out_log_likelihood),
            opt(s.reward_change),
            s.reward_mean_expert,
            s.reward_std_expert,
            opt(s.spearman_true_reward),
            s.bellman_error,
            s.cql_gap,
            s.soft_value_m10,
            s.soft_value_m50,
            s.soft_value_m500
        );
    }
    let _ = writeln!(m, "\nFiles: `demonstrations.hdf5`, `irl/` (reward, critic, `iterations.csv`), `sac/` (`evals.csv`, `train.csv`, policies), `bc/`, `valuedice/` and `dac/` (the baselines' policies and `evals.csv`).");
    let _ = writeln!(
        m,
        "Reproduce: `scripts/bicql --threads {} run --task {} --trajectories {} --budget {budget} --seed {}{}{}{}{}` \
         (the same thread count gives the same numbers, bit for bit).",
        rayon::current_num_threads(),
        task.name(),
        args.trajectories,
        args.seed,
        if args.reward_scaling == RewardScaling::default() {
            String::new()
        } else {
            format!(" --reward-scaling {}", args.reward_scaling)
        },
        if args.no_bc { " --no-bc" } else { "" },
        if args.valuedice { " --valuedice" } else { "" },
        if args.dac { " --dac" } else { "" }
    );
    m
}
