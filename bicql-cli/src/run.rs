//! `bicql run`: the main job (`bicql_core::pipeline`): expert demonstrations → BiCQL-ML → SAC
//! on the learned reward → the baselines → the reward audit → a report. This file turns the
//! arguments into a `RunPlan`, shows progress and prints each stage's line; the pipeline skips
//! finished stages and resumes killed ones, so running the command again continues a run.

use crate::progress::bar;
use bicql_core::bc::BcConfig;
use bicql_core::bicql::{BiCqlConfig, Preset};
use bicql_core::budget::Budget;
use bicql_core::csil::CsilConfig;
use bicql_core::dac::DacConfig;
use bicql_core::iqlearn::IqLearnConfig;
use bicql_core::pipeline::{self, RunEvent, RunPlan, Stage, StageOutcome};
use bicql_core::reward::RewardScaling;
use bicql_core::sac::SacConfig;
use bicql_core::store;
use bicql_core::valuedice::ValueDiceConfig;
use bicql_envs::Task;
use clap::Args;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Args)]
pub struct RunArgs {
    /// The task: halfcheetah, hopper, walker2d or ant.
    #[arg(long, default_value = "hopper")]
    task: Task,
    /// Expert trajectories to learn from (the paper's regimes: 1 and 10).
    #[arg(long, default_value_t = 10)]
    trajectories: usize,
    /// quick: a few minutes on 2 cores; default: SAC given the env steps it needs on the task's
    /// true reward (Hopper 300k, Walker2d 1M, HalfCheetah 400k, Ant 900k), from 40 minutes (Hopper) to
    /// 2½ hours (Ant) of one core; full: paper scale (1M).
    #[arg(long, default_value_t = Budget::Default)]
    budget: Budget,
    /// Seed of the demonstrations, the reward learner, SAC and the baselines.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Output folder (default: runs/<task>-<trajectories>traj-<budget>-<preset>-seed<seed>).
    #[arg(long)]
    out: Option<PathBuf>,
    /// The variant of the reward learner: `gated` (the default: the reward gated by the
    /// occupancy of the demonstrations' states; on Ant of their state-action pairs) or `paper`
    /// (the paper's reward as learned).
    #[arg(long)]
    preset: Option<Preset>,
    /// A JSON file of BiCqlConfig fields replacing the budget's and the preset's reward-learning
    /// settings.
    #[arg(long, conflicts_with = "preset")]
    irl_config: Option<PathBuf>,
    /// A JSON file of SacConfig fields replacing the budget's SAC settings (the fields it leaves
    /// out take SacConfig's defaults, its seed --seed).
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
    #[arg(long, conflicts_with = "bc_config")]
    no_bc: bool,
    /// Also run the offline ValueDICE baseline on the same demonstrations (about 20 minutes per
    /// core at the default budget), reported beside BiCQL-ML's return.
    #[arg(long)]
    valuedice: bool,
    /// A JSON file of ValueDiceConfig fields replacing the budget's ValueDICE settings.
    #[arg(long, requires = "valuedice")]
    valuedice_config: Option<PathBuf>,
    /// Also run the online DAC baseline: SAC, on the same budget of env steps as SAC on the
    /// learned reward, trained on a discriminator learnt against the same demonstrations.
    #[arg(long)]
    dac: bool,
    /// A JSON file of DacConfig fields (the discriminator; its agent is SAC on the budget's settings).
    #[arg(long, requires = "dac")]
    dac_config: Option<PathBuf>,
    /// Also run offline IQ-Learn on the same demonstrations, then SAC on its implicit reward (as
    /// on BiCQL-ML's): its own policy's and SAC's returns are reported.
    #[arg(long)]
    iqlearn: bool,
    /// A JSON file of IqLearnConfig fields replacing the budget's IQ-Learn settings.
    #[arg(long, requires = "iqlearn")]
    iqlearn_config: Option<PathBuf>,
    /// Also fit CSIL's reward on the same demonstrations, then SAC on it (as on BiCQL-ML's).
    #[arg(long)]
    csil: bool,
    /// A JSON file of CsilConfig fields replacing the budget's CSIL settings.
    #[arg(long, requires = "csil")]
    csil_config: Option<PathBuf>,
    /// Also train SAC on the task's true reward with the same SAC settings, seed and env steps
    /// (`true-reward/`): the control that says what this evaluator reaches at this seed, reported
    /// beside the learned reward's result (as much compute again as SAC). No learner sees it.
    #[arg(long)]
    true_reward: bool,
    /// No progress bars.
    #[arg(long)]
    quiet: bool,
}

/// The plan the arguments describe: the budget's and preset's configurations, replaced by
/// any given file.
fn plan(args: &RunArgs) -> anyhow::Result<RunPlan> {
    let mut plan = RunPlan::new(args.task, args.trajectories, args.budget, args.preset.unwrap_or_default(), args.seed)
        .with_baselines(args.valuedice, args.dac)
        .with_reward_peers(args.iqlearn, args.csil)
        .with_true_reward_control(args.true_reward);
    plan.reward_scaling = args.reward_scaling;
    // A file that does not name a seed takes --seed (as the budget's configurations do), so
    // `--seed 3 --sac-config F` is seed 3 whatever F leaves out.
    // Every file is checked here, before any stage runs: a field out of range in the last
    // stage's file is not found after an hour of the first ones, and the error names the file.
    fn read<T: serde::de::DeserializeOwned, E: std::fmt::Display>(
        path: &Option<PathBuf>,
        seed: u64,
        validate: impl Fn(&T) -> Result<(), E>,
    ) -> anyhow::Result<Option<T>> {
        let Some(path) = path else { return Ok(None) };
        let mut fields: serde_json::Value = store::read_json(path)?;
        let object = fields
            .as_object_mut()
            .ok_or_else(|| anyhow::anyhow!("{}: expected a JSON object of configuration fields", path.display()))?;
        object.entry("seed").or_insert(seed.into());
        let config = serde_json::from_value(fields).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
        validate(&config).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
        Ok(Some(config))
    }
    if let Some(c) = read(&args.irl_config, args.seed, BiCqlConfig::validate)? {
        plan.irl = c;
    }
    if let Some(c) = read(&args.sac_config, args.seed, SacConfig::validate)? {
        plan.sac = c;
    }
    if args.no_bc {
        plan.bc = None;
    } else if let Some(c) = read(&args.bc_config, args.seed, BcConfig::validate)? {
        plan.bc = Some(c);
    }
    if let Some(c) = read(&args.valuedice_config, args.seed, ValueDiceConfig::validate)? {
        plan.valuedice = Some(c);
    }
    if let Some(c) = read(&args.dac_config, args.seed, DacConfig::validate)? {
        plan.dac = Some(c);
    }
    if let Some(c) = read(&args.iqlearn_config, args.seed, IqLearnConfig::validate)? {
        plan.iqlearn = Some(c);
    }
    if let Some(c) = read(&args.csil_config, args.seed, CsilConfig::validate)? {
        plan.csil = Some(c);
    }
    Ok(plan)
}

pub fn run(args: RunArgs) -> anyhow::Result<ExitCode> {
    let plan = plan(&args)?;
    let out = args.out.clone().unwrap_or_else(|| plan.default_out());
    println!(
        "bicql run: {} with {}, budget {}, into {}",
        plan.task.gym_id(),
        pipeline::trajectories_text(plan.trajectories),
        plan.budget,
        out.display()
    );
    let mut printer = Printer::new(&plan, args.quiet);
    let outcome = pipeline::run(&plan, &out, &mut |event| printer.show(event))?;
    println!("report: {} (plot: {})", outcome.report.display(), outcome.plot.display());
    match &outcome.clip {
        Ok(clip) => println!("clip of the final policy: {}", clip.display()),
        Err(why) => println!("no clip of the final policy: {why}"),
    }
    Ok(ExitCode::SUCCESS)
}

/// Progress bars while a stage trains, one line when it is done (also `bicql sweep run-job`'s).
pub(crate) struct Printer {
    quiet: bool,
    stages: Vec<Stage>,
    bar: Option<indicatif::ProgressBar>,
}

impl Printer {
    /// A printer for the plan's stages (`quiet`: no progress bars, the lines only).
    pub(crate) fn new(plan: &RunPlan, quiet: bool) -> Printer {
        Printer { quiet, stages: plan.stages(), bar: None }
    }

    pub(crate) fn show(&mut self, event: RunEvent<'_>) {
        match event {
            RunEvent::Training { stage, total } => {
                let unit = match stage {
                    Stage::Reward => "BiCQL-ML outer iterations",
                    Stage::Sac => "SAC env steps",
                    Stage::TrueReward => "SAC env steps on the true reward (the control)",
                    Stage::ValueDice => "ValueDICE steps",
                    Stage::Dac => "DAC env steps",
                    Stage::IqLearn => "IQ-Learn steps, then SAC env steps on its reward",
                    Stage::Csil => "CSIL steps, then SAC env steps on its reward",
                    Stage::Demonstrations | Stage::Bc => "steps",
                };
                self.bar = Some(bar(total, unit, self.quiet));
            }
            RunEvent::Iteration(s) => {
                if let Some(b) = &self.bar {
                    crate::irl::show_iteration(b, s);
                }
            }
            RunEvent::Agent(p) => {
                if let Some(b) = &self.bar {
                    crate::sac::show_progress(b, p);
                }
            }
            RunEvent::ValueDice(e) => {
                if let Some(b) = &self.bar {
                    b.set_position(e.step as u64);
                    b.set_message(format!("true return {:.1}", e.mean_return));
                }
            }
            RunEvent::Finished(outcome) => {
                if let Some(b) = self.bar.take() {
                    b.finish_and_clear();
                }
                self.finished(&outcome);
            }
            RunEvent::Audited(report) => println!(
                "reward audit: {} (smallest margin {:.2}, {})",
                if report.expert_paid_most { "the expert is paid most" } else { "a set is paid as much as the expert" },
                report.min_margin,
                report.worst_set
            ),
        }
    }

    fn finished(&self, outcome: &StageOutcome) {
        let stage = match outcome {
            StageOutcome::Demonstrations { .. } => Stage::Demonstrations,
            StageOutcome::Reward { .. } => Stage::Reward,
            StageOutcome::Policy { stage, .. } => *stage,
        };
        let number = self.stages.iter().position(|s| *s == stage).map_or(0, |i| i + 1);
        let prefix = format!("[{number}/{}]", self.stages.len());
        let opt = |v: &Option<f64>| v.map_or("-".into(), |v| format!("{v:.3}"));
        match outcome {
            StageOutcome::Demonstrations { transitions, mean_return } => {
                println!("{prefix} demonstrations: {transitions} transitions, mean true return {mean_return:.1}")
            }
            StageOutcome::Reward { iterations, selected_iteration, expert_log_likelihood, held_out_log_likelihood } => {
                println!(
                    "{prefix} BiCQL-ML: {iterations} outer iterations, the reward of iteration {selected_iteration}: \
                     expert log-likelihood {}, held out {}",
                    opt(expert_log_likelihood),
                    opt(held_out_log_likelihood)
                )
            }
            StageOutcome::Policy { stage, env_steps, final_return, normalised_score } => {
                let what = match stage {
                    Stage::Sac => "SAC on the learned reward:".to_string(),
                    Stage::TrueReward => {
                        "SAC on the task's true reward (the control: same SAC seed and env steps):".to_string()
                    }
                    Stage::Bc => "BC baseline on the same demonstrations:".to_string(),
                    Stage::ValueDice => "ValueDICE baseline on the same demonstrations:".to_string(),
                    Stage::IqLearn => "SAC on IQ-Learn's implicit reward (same demonstrations):".to_string(),
                    Stage::Csil => "SAC on CSIL's reward (same demonstrations):".to_string(),
                    _ => format!("DAC baseline (online, {env_steps} env steps) on the same demonstrations:"),
                };
                println!("{prefix} {what} final true return {final_return:.1}, normalised score {normalised_score:.1}")
            }
        }
    }
}
