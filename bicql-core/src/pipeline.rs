//! The main job as a library: expert demonstrations → BiCQL-ML → SAC on the learned reward,
//! measured by the true return → the baselines on the same demonstrations → the reward audit →
//! a report, all in one run folder.
//!
//! A [`RunPlan`] says what to run (one config per stage, each from its `XConfig::for_budget`);
//! [`run`] carries it out. Every stage writes into its own subfolder of the run folder and is
//! **skipped** when its `summary.json` is there (it finished), **resumed** from its latest
//! checkpoint when one is there (it was killed), and **started** otherwise, so a run killed at
//! any moment and started again with the same plan ends with the same files as one that never
//! stopped. A SAC stage that finished shorter than the plan (a folder from a smaller budget) is
//! continued to the plan's length, which gives the files of a run made at that length. The reward learner is always called (a finished one returns at once: its loop has
//! nothing left to do). The folder:
//!
//! * `demonstrations.hdf5` — the expert's episodes (D4RL layout); `irl/` — BiCQL-ML (reward,
//!   critic, `iterations.csv`); `sac/` — SAC on the learned reward (`evals.csv`, policies);
//!   `bc/`, `valuedice/`, `dac/` — the baselines; `iqlearn/`, `csil/` — the other reward
//!   learners, each with `sac/` on its reward;
//! * `audit.json` — the chosen reward's audit ([`crate::audit`]) with this run's BC and SAC
//!   policies in the bank; `report.md`, `return.svg` and `policy.gif` (a clip of the final policy
//!   beside the expert, [`crate::render`]; a failure to render is noted in the report, never fatal)
//!   — what a person reads; every learner's folder has `tensorboard/` ([`crate::tensorboard`]);
//! * `result.json` — a [`RunResult`], the numbers that `bicql results` and `bicql figures` read;
//! * `timings.json` — each stage's wall and core seconds over every invocation
//!   ([`crate::timing`]): the one file that differs between two runs of the same seed.
//!
//! ```no_run
//! use bicql_core::{bicql::Preset, budget::Budget, pipeline};
//! use bicql_envs::Task;
//! let plan = pipeline::RunPlan::new(Task::Hopper, 10, Budget::Quick, Preset::Gated, 0);
//! let out = plan.default_out();
//! let outcome = pipeline::run(&plan, &out, &mut |event| {
//!     if let pipeline::RunEvent::Finished(stage) = event {
//!         println!("{stage:?}");
//!     }
//! })?;
//! println!("normalised score {:.1}", outcome.result.normalised_score);
//! # Ok::<(), pipeline::PipelineError>(())
//! ```

use crate::audit::{self, AuditError, AuditOptions, AuditReport};
use crate::bc::{self, BcConfig, BcError, BcSummary};
use crate::bicql::{self, BiCqlConfig, BiCqlError, IterationStats, LearnOptions, LearnSummary, Preset};
use crate::budget::Budget;
use crate::csil::{self, CsilConfig, CsilError, CsilOptions, CsilSummary};
use crate::dac::{self, DacConfig};
use crate::dataset::{generate, Behaviour, Dataset, DatasetError};
use crate::eval::{normalized_score, steps_to_reach};
use crate::experts::load_returns;
use crate::iqlearn::{self, IqLearnConfig, IqLearnError, IqLearnOptions, IqLearnSummary};
use crate::plot::{svg_plot, Series};
use crate::policy::{Policy, PolicyError};
use crate::reward::{EnvReward, RewardError, RewardModel, RewardScaling};
use crate::sac::{self, SacConfig, SacError, SacSummary, TrainOptions};
use crate::store::{self, StoreError};
use crate::timing::StageClock;
use crate::valuedice::{self, ValueDiceConfig, ValueDiceError, ValueDiceEval, ValueDiceOptions, ValueDiceSummary};
use bicql_envs::Task;
use serde::{Deserialize, Serialize};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use thiserror::Error;

/// What one run does: the task, the demonstrations, and every stage's configuration.
#[derive(Debug, Clone, PartialEq)]
pub struct RunPlan {
    /// The task the demonstrations, the learner and every agent run on.
    pub task: Task,
    /// Expert trajectories to learn from (the paper's regimes: 1 and 10).
    pub trajectories: usize,
    /// The budget the configurations came from (named in the folder, the report and `result.json`).
    pub budget: Budget,
    /// Seed of the demonstrations (every stage's own seed is in its config).
    pub seed: u64,
    /// The reward learner.
    pub irl: BiCqlConfig,
    /// SAC on the learned reward (and DAC's agent, on the same env-step budget).
    pub sac: SacConfig,
    /// How SAC sees the learned reward.
    pub reward_scaling: RewardScaling,
    /// Behavioural cloning on the same demonstrations (None: skipped).
    pub bc: Option<BcConfig>,
    /// Offline ValueDICE on the same demonstrations (None: skipped).
    pub valuedice: Option<ValueDiceConfig>,
    /// Online DAC on the same demonstrations (None: skipped).
    pub dac: Option<DacConfig>,
    /// Offline IQ-Learn, its policy and SAC on its implicit reward (None: skipped).
    pub iqlearn: Option<IqLearnConfig>,
    /// CSIL's reward and SAC on it (None: skipped).
    pub csil: Option<CsilConfig>,
    /// Also SAC on the task's *true* reward, with `sac`'s configuration, seed and env steps
    /// (without demonstrations in its batches): what this evaluator makes of the reward the
    /// learned one stands in for, at this seed. A control for the reader; no learner sees it.
    pub true_reward_control: bool,
}

/// One stage of a run as [`RunPlan::timed_stages`] lists it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TimedStage {
    /// Its name in `timings.json` ([`timed`]); also its folder in the run folder, but for the
    /// demonstrations and the audit, which keep no checkpoints.
    pub name: &'static str,
    /// How long it is, in `unit` (0 for [`StageUnit::Once`]); its checkpoints count the same.
    pub length: u64,
    /// What `length` counts.
    pub unit: StageUnit,
}

/// What a stage's length and checkpoints count.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StageUnit {
    /// Nothing: done at once, without checkpoints (the demonstrations, the audit).
    Once,
    /// BiCQL-ML's outer iterations (the selection rule may stop before the last).
    OuterIterations,
    /// Gradient steps of an offline learner.
    Steps,
    /// Env steps of an online agent: what its cost grows with, from task to task.
    EnvSteps,
}

impl StageUnit {
    /// The unit's words, as progress shows them.
    pub fn words(self) -> &'static str {
        match self {
            StageUnit::Once => "",
            StageUnit::OuterIterations => "outer iterations",
            StageUnit::Steps => "steps",
            StageUnit::EnvSteps => "env steps",
        }
    }
}

/// The stages' names in `timings.json` ([`crate::timing`]): their folders, but for the first and the last.
pub mod timed {
    /// The demonstrations (made or checked).
    pub const DEMONSTRATIONS: &str = "demonstrations";
    /// BiCQL-ML's reward.
    pub const REWARD: &str = "irl";
    /// SAC on the learned reward.
    pub const SAC: &str = "sac";
    /// SAC on the true reward (the control).
    pub const TRUE_REWARD: &str = "true-reward";
    /// Behavioural cloning.
    pub const BC: &str = "bc";
    /// Offline ValueDICE.
    pub const VALUEDICE: &str = "valuedice";
    /// Online DAC.
    pub const DAC: &str = "dac";
    /// Offline IQ-Learn.
    pub const IQLEARN: &str = "iqlearn";
    /// SAC on IQ-Learn's reward, and its audit.
    pub const IQLEARN_SAC: &str = "iqlearn/sac";
    /// CSIL's reward.
    pub const CSIL: &str = "csil";
    /// SAC on CSIL's reward, and its audit.
    pub const CSIL_SAC: &str = "csil/sac";
    /// The reward's audit, the report's figure and the policy's clip.
    pub const AUDIT: &str = "audit, figure and clip";
}

impl RunPlan {
    /// The stages [`run`] times for this plan, in their order, by their names in `timings.json`
    /// ([`timed`]), each with its length: what a sweep's estimate of the time left counts
    /// ([`crate::sweep::core_hours_left`]) and its progress shows.
    ///
    /// ```
    /// use bicql_core::{bicql::Preset, budget::Budget, pipeline::{RunPlan, StageUnit}};
    /// use bicql_envs::Task;
    /// let plan = RunPlan::new(Task::Walker2d, 1, Budget::Default, Preset::Gated, 1).with_baselines(false, true);
    /// let stages = plan.timed_stages();
    /// let names: Vec<&str> = stages.iter().map(|s| s.name).collect();
    /// assert_eq!(names, ["demonstrations", "irl", "sac", "bc", "dac", "audit, figure and clip"]);
    /// assert_eq!((stages[4].length, stages[4].unit), (1_000_000, StageUnit::EnvSteps));
    /// ```
    pub fn timed_stages(&self) -> Vec<TimedStage> {
        let stage = |name, length, unit| TimedStage { name, length, unit };
        let online = |name| stage(name, self.sac.total_steps, StageUnit::EnvSteps);
        let offline = |name, steps: usize| stage(name, steps as u64, StageUnit::Steps);
        let mut stages = vec![
            stage(timed::DEMONSTRATIONS, 0, StageUnit::Once),
            stage(timed::REWARD, self.irl.outer_iterations as u64, StageUnit::OuterIterations),
            online(timed::SAC),
        ];
        if self.true_reward_control {
            stages.push(online(timed::TRUE_REWARD));
        }
        if let Some(c) = &self.bc {
            stages.push(offline(timed::BC, c.steps));
        }
        if let Some(c) = &self.valuedice {
            stages.push(offline(timed::VALUEDICE, c.steps));
        }
        if self.dac.is_some() {
            stages.push(online(timed::DAC));
        }
        if let Some(c) = &self.iqlearn {
            stages.extend([offline(timed::IQLEARN, c.steps), online(timed::IQLEARN_SAC)]);
        }
        if let Some(c) = &self.csil {
            stages.extend([offline(timed::CSIL, c.steps), online(timed::CSIL_SAC)]);
        }
        stages.push(stage(timed::AUDIT, 0, StageUnit::Once));
        stages
    }

    /// The documented run: every stage at `budget` with `seed`, the reward learner's `preset`,
    /// SAC on the non-negatively scaled reward, BC beside it; ValueDICE and DAC off (they cost
    /// as much again each: [`RunPlan::with_baselines`]).
    ///
    /// ```
    /// use bicql_core::{bicql::Preset, budget::Budget, pipeline::RunPlan};
    /// use bicql_envs::Task;
    /// let plan = RunPlan::new(Task::Walker2d, 1, Budget::Default, Preset::Gated, 2);
    /// assert_eq!(plan.sac.total_steps, 1_000_000);
    /// assert_eq!((plan.irl.seed, plan.sac.seed), (2, 2));
    /// assert_eq!(plan.setting(), "gated");
    /// assert_eq!(plan.default_out(), std::path::Path::new("runs/walker2d-1traj-default-gated-seed2"));
    /// ```
    pub fn new(task: Task, trajectories: usize, budget: Budget, preset: Preset, seed: u64) -> RunPlan {
        RunPlan {
            task,
            trajectories,
            budget,
            seed,
            irl: preset.apply(Some(task), BiCqlConfig { seed, ..BiCqlConfig::for_budget(budget) }),
            sac: SacConfig { seed, ..SacConfig::for_budget(budget, task) },
            reward_scaling: RewardScaling::NonNegative,
            bc: Some(BcConfig { seed, ..BcConfig::for_budget(budget) }),
            valuedice: None,
            dac: None,
            iqlearn: None,
            csil: None,
            true_reward_control: false,
        }
    }

    /// The plan with the reward learners beside BiCQL-ML, offline IQ-Learn and/or CSIL, at the
    /// plan's budget and seed; SAC (the plan's) is trained on each one's reward, scaled alike.
    ///
    /// ```
    /// use bicql_core::{bicql::Preset, budget::Budget, pipeline::{RunPlan, Stage}};
    /// use bicql_envs::Task;
    /// let plan = RunPlan::new(Task::Hopper, 1, Budget::Quick, Preset::Gated, 3).with_reward_peers(true, true);
    /// assert_eq!(plan.iqlearn.as_ref().map(|c| (c.steps, c.seed)), Some((2_000, 3)));
    /// assert!(plan.stages().ends_with(&[Stage::IqLearn, Stage::Csil]));
    /// ```
    pub fn with_reward_peers(mut self, iqlearn: bool, csil: bool) -> RunPlan {
        let seed = self.seed;
        self.iqlearn = iqlearn.then(|| IqLearnConfig { seed, ..IqLearnConfig::for_budget(self.budget) });
        self.csil = csil.then(|| CsilConfig { seed, ..CsilConfig::for_budget(self.budget) });
        self
    }

    /// The plan with (or without) SAC on the task's true reward beside SAC on the learned one
    /// ([`RunPlan::true_reward_control`]).
    ///
    /// ```
    /// use bicql_core::{bicql::Preset, budget::Budget, pipeline::{RunPlan, Stage}};
    /// use bicql_envs::Task;
    /// let plan = RunPlan::new(Task::Walker2d, 10, Budget::Default, Preset::Gated, 2).with_true_reward_control(true);
    /// assert_eq!(plan.stages()[3..], [Stage::TrueReward, Stage::Bc]);
    /// ```
    pub fn with_true_reward_control(mut self, control: bool) -> RunPlan {
        self.true_reward_control = control;
        self
    }

    /// The plan with ValueDICE and/or DAC at the plan's budget and seed.
    pub fn with_baselines(mut self, valuedice: bool, dac: bool) -> RunPlan {
        let seed = self.seed;
        self.valuedice = valuedice.then(|| ValueDiceConfig { seed, ..ValueDiceConfig::for_budget(self.budget) });
        self.dac = dac.then(|| DacConfig { seed, ..DacConfig::default() });
        self
    }

    /// The setting as the folder names it: the preset whose configuration at this budget and
    /// seed `irl` is, or `custom`; then `-demos<share>` when SAC mixes the demonstrations into
    /// its batches ([`SacConfig::demonstration_share`], an evaluator option), so such runs never
    /// share a folder with the default ones.
    ///
    /// ```
    /// use bicql_core::{bicql::Preset, budget::Budget, pipeline::RunPlan};
    /// use bicql_envs::Task;
    /// let mut plan = RunPlan::new(Task::Hopper, 1, Budget::Quick, Preset::Gated, 0);
    /// plan.sac.demonstration_share = 0.25;
    /// assert_eq!(plan.setting(), "gated-demos0.25");
    /// ```
    pub fn setting(&self) -> String {
        self.preset_name() + &demonstrations_suffix(self.sac.demonstration_share)
    }

    /// The preset whose configuration at this budget and seed `irl` is, or `custom`.
    fn preset_name(&self) -> String {
        let at_budget = BiCqlConfig { seed: self.seed, ..BiCqlConfig::for_budget(self.budget) };
        Preset::ALL
            .into_iter()
            .find(|p| p.apply(Some(self.task), at_budget.clone()) == self.irl)
            .map_or("custom".into(), |p| p.name().to_string())
    }

    /// `runs/<task>-<N>traj-<budget>-<setting>-seed<seed>`.
    pub fn default_out(&self) -> PathBuf {
        PathBuf::from("runs").join(format!(
            "{}-{}traj-{}-{}-seed{}",
            self.task.name(),
            self.trajectories,
            self.budget,
            self.setting(),
            self.seed
        ))
    }

    /// The stages that report a result, in order (the audit and the report come after them).
    pub fn stages(&self) -> Vec<Stage> {
        let mut stages = vec![Stage::Demonstrations, Stage::Reward, Stage::Sac];
        stages.extend(self.true_reward_control.then_some(Stage::TrueReward));
        stages.extend(self.bc.as_ref().map(|_| Stage::Bc));
        stages.extend(self.valuedice.as_ref().map(|_| Stage::ValueDice));
        stages.extend(self.dac.as_ref().map(|_| Stage::Dac));
        stages.extend(self.iqlearn.as_ref().map(|_| Stage::IqLearn));
        stages.extend(self.csil.as_ref().map(|_| Stage::Csil));
        stages
    }

    /// The command that makes this plan's run again (for the report), when the plan is a
    /// documented one; configurations from files are named as such.
    fn command(&self, threads: usize) -> String {
        let mut c = format!(
            "scripts/bicql --threads {threads} run --task {} --trajectories {} --budget {} --seed {}",
            self.task.name(),
            self.trajectories,
            self.budget,
            self.seed
        );
        match self.preset_name().as_str() {
            "custom" => c.push_str(" --irl-config IRL.json"),
            s => {
                let _ = write!(c, " --preset {s}");
            }
        }
        if self.sac != (SacConfig { seed: self.seed, ..SacConfig::for_budget(self.budget, self.task) }) {
            c.push_str(" --sac-config SAC.json");
        }
        if self.reward_scaling != RewardScaling::default() {
            let _ = write!(c, " --reward-scaling {}", self.reward_scaling);
        }
        if self.true_reward_control {
            c.push_str(" --true-reward");
        }
        if self.bc.is_none() {
            c.push_str(" --no-bc");
        }
        if self.valuedice.is_some() {
            c.push_str(" --valuedice");
        }
        if self.dac.is_some() {
            c.push_str(" --dac");
        }
        if self.iqlearn.is_some() {
            c.push_str(" --iqlearn");
        }
        if self.csil.is_some() {
            c.push_str(" --csil");
        }
        c
    }
}

/// A stage of a run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stage {
    /// The expert's episodes, generated from the shipped expert (`demonstrations.hdf5`).
    Demonstrations,
    /// BiCQL-ML learning the reward (`irl/`).
    Reward,
    /// SAC on the learned reward, measured by the true return (`sac/`).
    Sac,
    /// SAC on the task's true reward, same configuration, seed and env steps (`true-reward/`):
    /// the control of [`RunPlan::true_reward_control`].
    TrueReward,
    /// Behavioural cloning on the same demonstrations (`bc/`).
    Bc,
    /// Offline ValueDICE on the same demonstrations (`valuedice/`).
    ValueDice,
    /// Online DAC on the same demonstrations and env-step budget (`dac/`).
    Dac,
    /// Offline IQ-Learn (`iqlearn/`), then SAC on its implicit reward (`iqlearn/sac/`).
    IqLearn,
    /// CSIL's reward (`csil/`), then SAC on it (`csil/sac/`).
    Csil,
}

/// What [`run`] tells its caller as it goes (for progress bars and printing).
#[derive(Debug)]
pub enum RunEvent<'a> {
    /// A stage starts or resumes training: `total` is its length in the unit of its progress
    /// (outer iterations, env steps, ValueDICE steps).
    Training {
        /// The stage.
        stage: Stage,
        /// Its length: outer iterations, env steps or ValueDICE steps.
        total: u64,
    },
    /// BiCQL-ML finished an outer iteration.
    Iteration(&'a IterationStats),
    /// SAC (on the learned reward, or DAC's agent) made progress.
    Agent(&'a sac::Progress),
    /// ValueDICE measured its policy.
    ValueDice(&'a ValueDiceEval),
    /// A stage is done (trained now, or found finished).
    Finished(StageOutcome),
    /// The reward audit is written.
    Audited(&'a AuditReport),
}

/// A finished stage's key numbers.
#[derive(Debug, Clone, PartialEq)]
pub enum StageOutcome {
    /// The demonstrations are there.
    Demonstrations {
        /// Transitions in the dataset (all of them the expert's).
        transitions: usize,
        /// Mean true return of its episodes.
        mean_return: f64,
    },
    /// The reward is learned.
    Reward {
        /// Outer iterations run (the selection rule may stop before the configured count).
        iterations: usize,
        /// The iteration whose reward SAC is trained on (1-based).
        selected_iteration: usize,
        /// The demonstrations' log-likelihood under the chosen iteration's soft policy.
        expert_log_likelihood: Option<f64>,
        /// The same on held-out expert transitions (M = 500 soft-value samples).
        held_out_log_likelihood: Option<f64>,
    },
    /// A policy-producing stage (SAC, BC, ValueDICE, DAC): its last evaluation.
    Policy {
        /// Which stage.
        stage: Stage,
        /// Env steps it took (0 for the offline learners).
        env_steps: u64,
        /// Mean true return of its last evaluation (deterministic episodes).
        final_return: f64,
        /// 100·(R − R_random)/(R_expert − R_random) against the shipped returns.
        normalised_score: f64,
    },
}

/// Why a run stopped: the failing stage's own error (which names its file or field).
#[derive(Debug, Error)]
pub enum PipelineError {
    /// The plan cannot run as given (the message says which field).
    #[error("the plan: {0}")]
    Plan(String),
    #[error(
        "{source}\nbicql run needs the shipped expert of {gym_id} in {}; make one with \
         `bicql sac --task {task} --out RUN` and `bicql experts --run RUN --out {}`",
        dir.display(), dir.display()
    )]
    /// The task has no shipped expert (its `returns.json` cannot be read).
    NoExpert {
        /// The task's Gymnasium id, for the message.
        gym_id: &'static str,
        /// The task's command-line name, for the commands that make an expert.
        task: &'static str,
        /// The folder the expert was looked for in.
        dir: PathBuf,
        /// Why `returns.json` could not be read.
        #[source]
        source: StoreError,
    },
    /// The shipped assets could not be made available.
    #[error(transparent)]
    Assets(#[from] crate::assets::AssetsError),
    /// A file of the run folder could not be read or written.
    #[error(transparent)]
    Store(#[from] StoreError),
    /// The demonstrations could not be generated, read or checked.
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    /// The shipped expert policy could not be loaded.
    #[error(transparent)]
    Policy(#[from] PolicyError),
    /// The learned reward could not be loaded.
    #[error(transparent)]
    Reward(#[from] RewardError),
    /// The reward learner stopped.
    #[error(transparent)]
    BiCql(#[from] BiCqlError),
    /// SAC (or DAC's agent) stopped.
    #[error(transparent)]
    Sac(#[from] SacError),
    /// Behavioural cloning stopped.
    #[error(transparent)]
    Bc(#[from] BcError),
    /// ValueDICE stopped.
    #[error(transparent)]
    ValueDice(#[from] ValueDiceError),
    /// IQ-Learn stopped.
    #[error(transparent)]
    IqLearn(#[from] IqLearnError),
    /// CSIL stopped.
    #[error(transparent)]
    Csil(#[from] CsilError),
    /// The reward audit could not run.
    #[error(transparent)]
    Audit(#[from] AuditError),
}

/// What a finished run returns: its `result.json`, and the audit.
#[derive(Debug, Clone)]
pub struct RunOutcome {
    /// What `result.json` holds.
    pub result: RunResult,
    /// The chosen reward's audit (`audit.json`).
    pub audit: AuditReport,
    /// `report.md` in the run folder.
    pub report: PathBuf,
    /// `return.svg` in the run folder.
    pub plot: PathBuf,
    /// [`CLIP_FILE`] in the run folder, or why it could not be rendered (the run is complete
    /// either way).
    pub clip: Result<PathBuf, String>,
}

/// Runs `plan` into `out` (or resumes it there), taking the shipped expert and audit bank from
/// [`crate::assets`]. The same plan gives the same bits on any thread count of the calling rayon
/// pool (on CPUs with the same vector units: the `gemm` crate picks its kernels from the CPU).
pub fn run(plan: &RunPlan, out: &Path, on_event: &mut dyn FnMut(RunEvent<'_>)) -> Result<RunOutcome, PipelineError> {
    if plan.trajectories == 0 {
        return Err(PipelineError::Plan("trajectories must be at least 1".into()));
    }
    // The run's result is SAC's last evaluation: without evaluations there is nothing to report.
    if plan.sac.eval_every == 0 {
        return Err(PipelineError::Plan(
            "SAC's eval_every is 0, but a run reports SAC's evaluated true return: give it eval_every > 0".into(),
        ));
    }
    let task = plan.task;
    let policies = crate::assets::policies_dir(task)?;
    let returns = load_returns(&policies).map_err(|source| PipelineError::NoExpert {
        gym_id: task.gym_id(),
        task: task.name(),
        dir: policies.clone(),
        source,
    })?;
    let (expert, random) = (returns.expert.mean_return, returns.random.mean_return);
    let score = |r: f64| normalized_score(r, random, expert);

    // One process per run folder (its stages lock their own subfolders too).
    let _lock = store::OutputLock::acquire(out)?;
    // Each stage's time, over resumes (`timings.json`: a measurement of the machine).
    let mut clock = StageClock::start(out);

    // 1. The demonstrations.
    let data_path = out.join("demonstrations.hdf5");
    let data = match Dataset::read_hdf5(&data_path) {
        Ok(d) => d,
        Err(_) => {
            let policy = Policy::load(&policies.join("expert"))?;
            let mut d = generate(
                task,
                &[(Behaviour::Policy { name: "expert", policy: &policy }, true)],
                plan.trajectories,
                plan.seed,
                "expert",
            )?;
            d.metadata.source = serde_json::json!({
                "policies": format!("assets/policies/{}", task.name()),
                "stage": "bicql run",
            });
            d.write_hdf5(&data_path)?;
            d
        }
    };
    data.check(&data_path, Some(task))?;
    let episodes = &data.metadata.episodes;
    let demo_return = episodes.iter().map(|e| e.episode_return).sum::<f64>() / episodes.len().max(1) as f64;
    on_event(RunEvent::Finished(StageOutcome::Demonstrations { transitions: data.len(), mean_return: demo_return }));
    clock.lap(timed::DEMONSTRATIONS)?;

    // 2. The reward (a finished learner resumes to its end at once).
    let irl_dir = out.join("irl");
    let reward_dir = irl_dir.join("reward");
    on_event(RunEvent::Training { stage: Stage::Reward, total: plan.irl.outer_iterations as u64 });
    // A selection rule that audits the iterations pays them as SAC will see them.
    let mut irl_config = plan.irl.clone();
    if let bicql::RewardSelection::AuditedHeldOutLikelihood { scaling, .. } = &mut irl_config.reward_selection {
        *scaling = plan.reward_scaling;
    }
    let history: LearnSummary = bicql::learn(
        &data,
        Some(task),
        &irl_config,
        &irl_dir,
        &LearnOptions { resume: has_checkpoint(&irl_dir)?, stop_at: None },
        &mut |s| on_event(RunEvent::Iteration(s)),
    )?;
    let chosen = history.history.get(history.selected_iteration.wrapping_sub(1));
    on_event(RunEvent::Finished(StageOutcome::Reward {
        iterations: history.iterations,
        selected_iteration: history.selected_iteration,
        expert_log_likelihood: chosen.map(|l| l.expert_log_likelihood),
        held_out_log_likelihood: chosen.and_then(|l| l.held_out_log_likelihood),
    }));
    clock.lap(timed::REWARD)?;

    // 3. SAC on the learned reward (scaled with its statistics on the data), measured by the true
    // return; with a demonstration_share, the demonstrations (paid the learned reward) fill that
    // much of its batches: an evaluator option, reported as such.
    let sac_dir = out.join("sac");
    let summary = finished_sac_or(&sac_dir, plan.sac.total_steps, || {
        let mut reward = RewardModel::load(&reward_dir)?.scaled(plan.reward_scaling);
        on_event(RunEvent::Training { stage: Stage::Sac, total: plan.sac.total_steps });
        let options = TrainOptions { resume: has_checkpoint(&sac_dir)?, stop_at: None };
        let name = data_path.display().to_string();
        let demonstrations = sac::Demonstrations { data: &data, name: &name };
        Ok(sac::train_with_demonstrations(
            task,
            &plan.sac,
            &mut reward,
            Some(demonstrations),
            &sac_dir,
            &options,
            &mut |p| on_event(RunEvent::Agent(p)),
        )?)
    })?;
    let curve = eval_curve(&sac_dir);
    let final_return = summary.last_eval.map_or(f64::NAN, |e| e.1);
    let to_90 = steps_to_reach(&curve, random + 0.9 * (expert - random));
    on_event(RunEvent::Finished(StageOutcome::Policy {
        stage: Stage::Sac,
        env_steps: summary.env_steps,
        final_return,
        normalised_score: score(final_return),
    }));
    clock.lap_covering(timed::SAC, summary.wall_s)?;

    // 3b. The control: SAC on the true reward with the same configuration and seed (never with
    // the demonstrations in its batches: it measures the evaluator alone).
    let control_dir = out.join("true-reward");
    let (control_final, control_curve) = if plan.true_reward_control {
        let config = SacConfig { demonstration_share: 0.0, ..plan.sac.clone() };
        let s = finished_sac_or(&control_dir, config.total_steps, || {
            on_event(RunEvent::Training { stage: Stage::TrueReward, total: config.total_steps });
            let options = TrainOptions { resume: has_checkpoint(&control_dir)?, stop_at: None };
            Ok(sac::train(task, &config, &mut EnvReward, &control_dir, &options, &mut |p| {
                on_event(RunEvent::Agent(p))
            })?)
        })?;
        let finished = agent_finished(Stage::TrueReward, &control_dir, &s, &score, on_event);
        clock.lap_covering(timed::TRUE_REWARD, s.wall_s)?;
        finished
    } else {
        (None, Vec::new())
    };

    // 4. Behavioural cloning on the same demonstrations (seconds to a minute).
    let bc_dir = out.join("bc");
    let bc_final = match &plan.bc {
        None => None,
        Some(config) => {
            let s: BcSummary = finished_or(&bc_dir, || Ok(bc::train(&data, task, config, &bc_dir, &mut |_| {})?))?;
            let last = s.evals.last().map(|e| (e.mean_return, e.std_return));
            let r = last.map_or(f64::NAN, |l| l.0);
            on_event(RunEvent::Finished(StageOutcome::Policy {
                stage: Stage::Bc,
                env_steps: 0,
                final_return: r,
                normalised_score: score(r),
            }));
            clock.lap(timed::BC)?;
            last
        }
    };

    // 5. Offline ValueDICE on the same demonstrations.
    let vd_dir = out.join("valuedice");
    let vd_final = match &plan.valuedice {
        None => None,
        Some(config) => {
            let s: ValueDiceSummary = finished_or(&vd_dir, || {
                on_event(RunEvent::Training { stage: Stage::ValueDice, total: config.steps as u64 });
                let options = ValueDiceOptions { resume: has_checkpoint(&vd_dir)?, stop_at: None };
                Ok(valuedice::train(&data, task, config, &vd_dir, &options, &mut |e| on_event(RunEvent::ValueDice(e)))?)
            })?;
            let last = s.evals.last().map(|e| (e.mean_return, e.std_return));
            let r = last.map_or(f64::NAN, |l| l.0);
            on_event(RunEvent::Finished(StageOutcome::Policy {
                stage: Stage::ValueDice,
                env_steps: 0,
                final_return: r,
                normalised_score: score(r),
            }));
            clock.lap(timed::VALUEDICE)?;
            last
        }
    };

    // 6. Online DAC on the same demonstrations and env-step budget.
    let dac_dir = out.join("dac");
    let (dac_final, dac_curve) = match &plan.dac {
        None => (None, Vec::new()),
        Some(config) => {
            let s = finished_sac_or(&dac_dir, plan.sac.total_steps, || {
                on_event(RunEvent::Training { stage: Stage::Dac, total: plan.sac.total_steps });
                let options = TrainOptions { resume: has_checkpoint(&dac_dir)?, stop_at: None };
                Ok(dac::train(&data, task, &plan.sac, config, &dac_dir, &options, &mut |p| {
                    on_event(RunEvent::Agent(p))
                })?)
            })?;
            let finished = agent_finished(Stage::Dac, &dac_dir, &s, &score, on_event);
            clock.lap_covering(timed::DAC, s.wall_s)?;
            finished
        }
    };

    // 7. The reward learners beside BiCQL-ML: each one's reward (and IQ-Learn's own policy), then
    // SAC on it exactly as on BiCQL-ML's (same configuration, scaling and evaluator).
    let sac_on = |reward_dir: &Path, dir: &Path, stage: Stage, on_event: &mut dyn FnMut(RunEvent<'_>)| {
        let s = finished_sac_or(dir, plan.sac.total_steps, || {
            let mut reward = RewardModel::load(reward_dir)?.scaled(plan.reward_scaling);
            on_event(RunEvent::Training { stage, total: plan.sac.total_steps });
            let options = TrainOptions { resume: has_checkpoint(dir)?, stop_at: None };
            let name = data_path.display().to_string();
            let demonstrations = sac::Demonstrations { data: &data, name: &name };
            Ok(sac::train_with_demonstrations(
                task,
                &plan.sac,
                &mut reward,
                Some(demonstrations),
                dir,
                &options,
                &mut |p| on_event(RunEvent::Agent(p)),
            )?)
        })?;
        Ok::<_, PipelineError>((agent_finished(stage, dir, &s, &score, on_event), s.wall_s))
    };
    // Each other reward goes through the audit as SAC saw it, with this run's BC policy, the SAC
    // policy trained on it (and IQ-Learn's own policy) in the bank; `<stage>/audit.json`.
    let audit_peer = |reward_dir: &Path, dir: &Path, own: &[(&str, PathBuf)]| {
        let reward = RewardModel::load(reward_dir)?.scaled(plan.reward_scaling);
        let extra = [("bc", bc_dir.join("policy")), (audit::OWN_SAC_SET, dir.join("sac/policy"))]
            .iter()
            .chain(own)
            .filter(|(_, d)| d.join("policy.json").exists())
            .map(|(name, d)| (name.to_string(), d.clone()))
            .collect();
        let bank = audit::shipped_bank(task, true, extra)?;
        let report = audit::audit(task, &reward, &bank, &AuditOptions::default())?;
        store::write_json(&dir.join("audit.json"), &report)?;
        Ok::<_, PipelineError>(report)
    };
    let iq_dir = out.join("iqlearn");
    let (mut iq_policy, mut iq_sac, mut iq_curve, mut iq_audit) = (None, None, Vec::new(), None);
    if let Some(config) = &plan.iqlearn {
        let s: IqLearnSummary = finished_or(&iq_dir, || {
            on_event(RunEvent::Training { stage: Stage::IqLearn, total: config.steps as u64 });
            let options = IqLearnOptions { resume: has_checkpoint(&iq_dir)?, stop_at: None };
            Ok(iqlearn::train(&data, task, config, &iq_dir, &options, &mut |_| {})?)
        })?;
        iq_policy = s.evals.last().map(|e| (e.mean_return, e.std_return));
        clock.lap(timed::IQLEARN)?;
        let sac_wall_s;
        ((iq_sac, iq_curve), sac_wall_s) =
            sac_on(&iq_dir.join("reward"), &iq_dir.join("sac"), Stage::IqLearn, on_event)?;
        iq_audit = Some(audit_peer(&iq_dir.join("reward"), &iq_dir, &[("iqlearn-policy", iq_dir.join("policy"))])?);
        clock.lap_covering(timed::IQLEARN_SAC, sac_wall_s)?;
    }
    let csil_dir = out.join("csil");
    let (mut csil_sac, mut csil_curve, mut csil_audit) = (None, Vec::new(), None);
    if let Some(config) = &plan.csil {
        let _: CsilSummary = finished_or(&csil_dir, || {
            on_event(RunEvent::Training { stage: Stage::Csil, total: config.steps as u64 });
            let options = CsilOptions { resume: has_checkpoint(&csil_dir)?, stop_at: None };
            Ok(csil::train(&data, task, config, &csil_dir, &options, &mut |_| {})?)
        })?;
        clock.lap(timed::CSIL)?;
        let sac_wall_s;
        ((csil_sac, csil_curve), sac_wall_s) =
            sac_on(&csil_dir.join("reward"), &csil_dir.join("sac"), Stage::Csil, on_event)?;
        csil_audit = Some(audit_peer(&csil_dir.join("reward"), &csil_dir, &[])?);
        clock.lap_covering(timed::CSIL_SAC, sac_wall_s)?;
    }

    // The reward audit: the chosen reward as SAC saw it, against the bank, with this run's BC
    // and SAC policies in it (forward passes: seconds).
    let audit_report = {
        let reward = RewardModel::load(&reward_dir)?.scaled(plan.reward_scaling);
        let extra = [("bc", bc_dir.join("policy")), (audit::OWN_SAC_SET, sac_dir.join("policy"))]
            .into_iter()
            .filter(|(_, dir)| dir.join("policy.json").exists())
            .map(|(name, dir)| (name.to_string(), dir))
            .collect();
        let bank = audit::shipped_bank(task, true, extra)?;
        let report = audit::audit(task, &reward, &bank, &AuditOptions::default())?;
        store::write_json(&out.join("audit.json"), &report)?;
        on_event(RunEvent::Audited(&report));
        report
    };

    // The report.
    let with_demos = plan.sac.demonstration_share > 0.0;
    let title = format!(
        "{}: SAC on the BiCQL-ML reward{} ({})",
        task.gym_id(),
        if with_demos { " + demonstrations in its batches" } else { "" },
        trajectories_text(plan.trajectories)
    );
    let as_points = |c: &[(u64, f64)]| c.iter().map(|&(s, r)| (s as f64, r)).collect::<Vec<_>>();
    let mut series = vec![
        Series::curve(
            if with_demos { "SAC on learned r + demos" } else { "SAC on learned r" },
            "#1f77b4",
            as_points(&curve),
        ),
        Series::level("expert", "#2ca02c", expert),
        Series::level("random", "#d62728", random),
    ];
    // The evaluator's reach: SAC on the true reward (the runs the default budget was read off),
    // over the same env steps.
    let (reference_label, true_reward_curve) = crate::experts::reference_curve(&policies);
    let reference_series = format!("SAC on the true r ({reference_label})");
    let reach: Vec<(f64, f64)> =
        true_reward_curve.iter().filter(|c| c.0 <= summary.env_steps).map(|&(s, r)| (s as f64, r)).collect();
    if !reach.is_empty() {
        series.push(Series::curve(&reference_series, "#7f7f7f", reach));
    }
    if !control_curve.is_empty() {
        series.push(Series::curve("SAC on the true r (this seed)", "#bcbd22", as_points(&control_curve)));
    }
    series.extend(bc_final.map(|(r, _)| Series::level("BC (offline)", "#ff7f0e", r)));
    series.extend(vd_final.map(|(r, _)| Series::level("ValueDICE (offline)", "#9467bd", r)));
    if !dac_curve.is_empty() {
        series.push(Series::curve("DAC (online)", "#8c564b", as_points(&dac_curve)));
    }
    if !iq_curve.is_empty() {
        series.push(Series::curve("SAC on IQ-Learn's r", "#e377c2", as_points(&iq_curve)));
    }
    if !csil_curve.is_empty() {
        series.push(Series::curve("SAC on CSIL's r", "#17becf", as_points(&csil_curve)));
    }
    let plot = out.join("return.svg");
    store::write_atomic(&plot, svg_plot(&title, &series).as_bytes())?;
    // A clip of the final policy beside the expert, after all training: a machine without a
    // headless OpenGL still finishes the run, and the report says why there is no clip.
    let clip = final_policy_clip(task, &sac_dir, &policies.join("expert"), &reward_dir, plan.reward_scaling, out);
    if let Err(why) = &clip {
        log::warn!("no clip of the final policy: {why}");
    }
    // The audit, the figure and the clip, timed before the report that prints the times.
    clock.lap(timed::AUDIT)?;
    let threads = rayon::current_num_threads();
    let result = RunResult {
        task: task.name().into(),
        trajectories: plan.trajectories,
        budget: plan.budget.to_string(),
        seed: plan.seed,
        threads,
        kernels: clock.timings().kernels.clone(),
        reward_scaling: plan.reward_scaling.to_string(),
        sac_demonstration_share: plan.sac.demonstration_share,
        preset: preset_of(task, &plan.irl),
        audit_min_margin: Some(audit_report.min_margin),
        audit_expert_paid_most: Some(audit_report.expert_paid_most),
        audit_sac_overpaid: audit_report
            .sets
            .iter()
            .find(|s| s.name == audit::OWN_SAC_SET)
            .and_then(|s| s.learned_score.map(|learned| learned - s.true_score)),
        proposal: serde_json::to_value(plan.irl.proposal).map_err(|e| PipelineError::Plan(e.to_string()))?,
        demonstrations: data.len(),
        demonstration_return: demo_return,
        final_return,
        final_return_std: summary.last_eval.map_or(f64::NAN, |e| e.2),
        normalised_score: score(final_return),
        best_return: curve.iter().map(|c| c.1).fold(f64::NEG_INFINITY, f64::max),
        steps_to_90: to_90,
        env_steps: summary.env_steps,
        expert_return: expert,
        random_return: random,
        outer_iterations: history.iterations,
        selected_iteration: history.selected_iteration,
        chosen_reward_change: chosen.and_then(|l| l.reward_change),
        chosen_spearman: chosen.and_then(|l| l.spearman_true_reward),
        bc_final_return: bc_final.map(|b| b.0),
        bc_normalised_score: bc_final.map(|b| score(b.0)),
        valuedice_final_return: vd_final.map(|b| b.0),
        valuedice_normalised_score: vd_final.map(|b| score(b.0)),
        dac_final_return: dac_final.map(|b| b.0),
        dac_normalised_score: dac_final.map(|b| score(b.0)),
        dac_steps_to_90: dac_final.and_then(|_| steps_to_reach(&dac_curve, random + 0.9 * (expert - random))),
        iqlearn_policy_final_return: iq_policy.map(|b| b.0),
        iqlearn_policy_normalised_score: iq_policy.map(|b| score(b.0)),
        iqlearn_sac_final_return: iq_sac.map(|b| b.0),
        iqlearn_sac_normalised_score: iq_sac.map(|b| score(b.0)),
        csil_sac_final_return: csil_sac.map(|b| b.0),
        csil_sac_normalised_score: csil_sac.map(|b| score(b.0)),
        iqlearn_audit_min_margin: iq_audit.as_ref().map(|a: &AuditReport| a.min_margin),
        iqlearn_audit_expert_paid_most: iq_audit.as_ref().map(|a: &AuditReport| a.expert_paid_most),
        csil_audit_min_margin: csil_audit.as_ref().map(|a: &AuditReport| a.min_margin),
        csil_audit_expert_paid_most: csil_audit.as_ref().map(|a: &AuditReport| a.expert_paid_most),
        true_reward_sac_score: crate::experts::reference_at(&true_reward_curve, summary.env_steps).map(score),
        true_reward_reference: Some(reference_label).filter(|_| !true_reward_curve.is_empty()),
        true_reward_control_final_return: control_final.map(|c| c.0),
        true_reward_control_normalised_score: control_final.map(|c| score(c.0)),
        true_reward_control_steps_to_90: control_final
            .and_then(|_| steps_to_reach(&control_curve, random + 0.9 * (expert - random))),
    };
    let markdown = report_markdown(plan, &result, &history, &summary, [bc_final, vd_final, dac_final], &clip)
        + &peers_markdown(
            [
                ("IQ-Learn's own policy (offline)", iq_policy),
                ("SAC on IQ-Learn's implicit reward (`iqlearn/sac/`)", iq_sac),
                ("SAC on CSIL's reward (`csil/sac/`)", csil_sac),
            ],
            &score,
        )
        + &[
            ("IQ-Learn's implicit reward (`iqlearn/audit.json`)", &iq_audit),
            ("CSIL's reward (`csil/audit.json`)", &csil_audit),
        ]
        .iter()
        .filter_map(|(name, a)| a.as_ref().map(|a| format!("\n### Audit of {name}\n\n{}", audit::table(a))))
        .collect::<String>()
        + &format!("\n## Reward audit (`audit.json`)\n\n{}", audit::table(&audit_report))
        + &format!(
            "\n## Where the time went (`timings.json`)\n\nWall time of each stage over every invocation of \
             this run (a resume adds its part; work a kill threw away is not counted), and core-hours = wall \
             time × the thread count (this invocation's: {threads}).\n\n{}",
            clock.timings().markdown()
        )
        + &format!(
            "\nReproduce: `{}` (on any thread count and a CPU with the same vector units, the same numbers, bit for \
             bit; made with the `gemm` crate's {} kernels).\n",
            plan.command(threads),
            result.kernels.join(" then ")
        );
    let report = out.join("report.md");
    store::write_atomic(&report, markdown.as_bytes())?;
    store::write_json(&out.join("result.json"), &result)?;
    Ok(RunOutcome { result, audit: audit_report, report, plot, clip })
}

/// The report's line for the clip: the picture, or why there is none.
fn clip_markdown(clip: &Result<PathBuf, String>) -> String {
    match clip {
        Ok(_) => format!(
            "![SAC's final policy (left) and the shipped expert (right): one deterministic episode, 160 steps, \
             with the true return and the learned reward's return as SAC is paid]({CLIP_FILE})"
        ),
        Err(why) => format!("No clip of the final policy ({why}); the run's numbers do not depend on it."),
    }
}

/// The clip a run writes beside `return.svg` ([`CLIP_FILE`]).
pub const CLIP_FILE: &str = "policy.gif";

/// Records [`CLIP_FILE`]: SAC's final policy (left) and the shipped expert (right), one
/// deterministic episode from `bicql eval`'s first seed, with the learned reward's return as SAC
/// was paid it. Any failure (no OpenGL, a missing policy) is returned as its message.
fn final_policy_clip(
    task: Task,
    sac_dir: &Path,
    expert_dir: &Path,
    reward_dir: &Path,
    scaling: crate::reward::RewardScaling,
    out: &Path,
) -> Result<PathBuf, String> {
    use crate::render::{policy_pane, record, write_gif, ClipConfig};
    let text = |e: &dyn std::fmt::Display| e.to_string();
    let sac = Policy::load(&sac_dir.join("policy")).map_err(|e| text(&e))?;
    let expert = Policy::load(expert_dir).map_err(|e| text(&e))?;
    let reward = RewardModel::load(reward_dir).map_err(|e| text(&e))?.scaled(scaling);
    let config = ClipConfig { steps: 160, every: 2, width: 240, height: 180, ..ClipConfig::default() };
    let panes = vec![policy_pane("sac on r", &sac), policy_pane("expert", &expert)];
    let clip = record(task, panes, Some(&reward), &config).map_err(|e| text(&e))?;
    let path = out.join(CLIP_FILE);
    write_gif(&clip, &path).map_err(|e| text(&e))?;
    Ok(path)
}

/// The report's table of the reward learners beside BiCQL-ML (empty when none ran).
fn peers_markdown(rows: [(&str, Option<(f64, f64)>); 3], score: &dyn Fn(f64) -> f64) -> String {
    let rows: Vec<String> = rows
        .iter()
        .filter_map(|(name, r)| {
            r.map(|(r, sd)| format!("| {name} | {r:.1} ± {sd:.1} (normalised {:.1}) |\n", score(r)))
        })
        .collect();
    if rows.is_empty() {
        return String::new();
    }
    format!(
        "\n## Other reward learners on the same demonstrations\n\n| | final true return |\n|---|---|\n{}",
        rows.concat()
    )
}

/// How a setting names SAC's [`SacConfig::demonstration_share`]: `-demos<share>` (e.g.
/// `-demos0.25`) when it is above 0, nothing for the default runs (as [`RunPlan::setting`] and
/// `bicql figures` name them).
///
/// ```
/// use bicql_core::pipeline::demonstrations_suffix;
/// assert_eq!(demonstrations_suffix(0.0), "");
/// assert_eq!(demonstrations_suffix(0.5), "-demos0.5");
/// ```
pub fn demonstrations_suffix(share: f64) -> String {
    if share > 0.0 {
        format!("-demos{share}")
    } else {
        String::new()
    }
}

/// "1 expert trajectory", "10 expert trajectories".
pub fn trajectories_text(n: usize) -> String {
    format!("{n} expert {}", if n == 1 { "trajectory" } else { "trajectories" })
}

/// The preset whose gate `config` has (`paper`, `gated`), or `custom` (as in `result.json`:
/// the preset says which variant of the learner ran, whatever the budget).
pub fn preset_of(task: Task, config: &BiCqlConfig) -> String {
    Preset::ALL
        .into_iter()
        .find(|p| p.apply(Some(task), config.clone()) == *config)
        .map_or("custom".into(), |p| p.name().into())
}

/// A stage's summary: its `summary.json` once it has finished (a run started again skips it),
/// else what `compute` returns (training it, or resuming it from its checkpoint).
fn finished_or<S: serde::de::DeserializeOwned>(
    dir: &Path,
    compute: impl FnOnce() -> Result<S, PipelineError>,
) -> Result<S, PipelineError> {
    match store::read_json::<S>(&dir.join("summary.json")) {
        Ok(s) => Ok(s),
        Err(_) => compute(),
    }
}

/// A SAC stage's summary (SAC on a reward, or DAC's agent): its `summary.json` when it finished
/// at the plan's length, else what `compute` returns. A stage that finished **shorter** than the
/// plan (a folder from before the default budget grew, or run at another budget) is continued
/// from its last checkpoint to the plan's length (SAC's resume may change only the number of env
/// steps, and nothing before that step depends on it, so the files are those of a run made at the
/// plan's length from the start); one that ran **longer** is refused, naming the folder.
fn finished_sac_or(
    dir: &Path,
    total_steps: u64,
    compute: impl FnOnce() -> Result<SacSummary, PipelineError>,
) -> Result<SacSummary, PipelineError> {
    match store::read_json::<SacSummary>(&dir.join("summary.json")) {
        Ok(s) if s.env_steps == total_steps => Ok(s),
        Ok(s) if s.env_steps > total_steps => Err(PipelineError::Plan(format!(
            "{} finished at {} env steps, more than this plan's {total_steps}: run it with the budget it was \
             made with, or give another --out",
            dir.display(),
            s.env_steps
        ))),
        _ => compute(),
    }
}

/// Whether a stage's folder holds a checkpoint to resume from.
fn has_checkpoint(dir: &Path) -> Result<bool, StoreError> {
    Ok(store::Checkpoints::new(dir.join("checkpoints")).latest()?.is_some())
}

/// An online agent's last evaluation `(mean, std)` and its evaluation curve `(env step, mean)`.
type AgentResult = (Option<(f64, f64)>, Vec<(u64, f64)>);

/// An online agent's stage (SAC on some reward, DAC) is done: tells the caller its last
/// evaluation and returns that evaluation's `(mean, std)` and the run's evaluation curve.
fn agent_finished(
    stage: Stage,
    dir: &Path,
    summary: &SacSummary,
    score: &dyn Fn(f64) -> f64,
    on_event: &mut dyn FnMut(RunEvent<'_>),
) -> AgentResult {
    let r = summary.last_eval.map_or(f64::NAN, |e| e.1);
    on_event(RunEvent::Finished(StageOutcome::Policy {
        stage,
        env_steps: summary.env_steps,
        final_return: r,
        normalised_score: score(r),
    }));
    (summary.last_eval.map(|e| (e.1, e.2)), eval_curve(dir))
}

/// `(env step, mean true return)` of a SAC run's evaluations (its `evals.csv`; empty when there
/// is none yet).
pub fn eval_curve(run: &Path) -> Vec<(u64, f64)> {
    parse_eval_curve(&std::fs::read_to_string(run.join("evals.csv")).unwrap_or_default())
}

/// `(env step, mean true return)` rows of an `evals.csv` text: the step is the first column, the
/// return the column named `mean_return` in the header (SAC's and DAC's second column, BC's third,
/// IQ-Learn's sixth), or the second column when no header names one. The header is skipped and
/// malformed rows are left out.
///
/// ```
/// use bicql_core::pipeline::parse_eval_curve;
/// let sac = parse_eval_curve("step,mean_return,std\n10000,12.5,1\nbad\n20000,30,2\n");
/// assert_eq!(sac, vec![(10_000, 12.5), (20_000, 30.0)]);
/// let bc = parse_eval_curve("step,loss,mean_return,std_return\n2000,0.4,812.5,3\n");
/// assert_eq!(bc, vec![(2_000, 812.5)]);
/// ```
pub fn parse_eval_curve(evals: &str) -> Vec<(u64, f64)> {
    let mut lines = evals.lines();
    let column = lines.next().and_then(|h| h.split(',').position(|c| c.trim() == "mean_return")).unwrap_or(1);
    lines
        .filter_map(|l| {
            let fields: Vec<&str> = l.split(',').collect();
            Some((fields.first()?.parse().ok()?, fields.get(column)?.parse().ok()?))
        })
        .collect()
}

/// The `bicql run` folders among `paths`, in order: a path that is a run folder (it holds
/// `result.json`, or `irl/` while it runs) stands for itself; any other folder for the run
/// folders one level below it, sorted by name (`runs/grid`, a sweep's `jobs/`, `docs/results`).
/// Finished or not: the caller reads `result.json` and names the unfinished ones. An error names
/// a path that is no folder, or a folder that holds no run folder.
///
/// ```
/// use bicql_core::pipeline::run_folders;
/// let root = std::env::temp_dir().join(format!("bicql-run-folders-{}", std::process::id()));
/// for run in ["b-seed1", "a-seed0"] {
///     std::fs::create_dir_all(root.join(run).join("irl"))?;
/// }
/// std::fs::create_dir_all(root.join("notes"))?; // not a run folder: left out
/// assert_eq!(run_folders(&[root.clone()])?, vec![root.join("a-seed0"), root.join("b-seed1")]);
/// assert_eq!(run_folders(&[root.join("b-seed1")])?, vec![root.join("b-seed1")]);
/// assert!(run_folders(&[root.join("notes")]).unwrap_err().contains("holds no `bicql run` folder"));
/// assert!(run_folders(&[root.join("missing")]).unwrap_err().contains("not a folder"));
/// std::fs::remove_dir_all(&root)?;
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
pub fn run_folders(paths: &[PathBuf]) -> Result<Vec<PathBuf>, String> {
    let is_run = |p: &Path| p.join("result.json").exists() || p.join("irl").is_dir();
    let mut dirs = Vec::new();
    for path in paths {
        if !path.is_dir() {
            return Err(format!(
                "{}: not a folder (pass `bicql run` output folders or folders of them)",
                path.display()
            ));
        }
        if is_run(path) {
            dirs.push(path.clone());
            continue;
        }
        let entries = std::fs::read_dir(path).map_err(|e| format!("{}: cannot list it ({e})", path.display()))?;
        let mut children: Vec<PathBuf> =
            entries.filter_map(|e| e.ok().map(|e| e.path())).filter(|p| p.is_dir() && is_run(p)).collect();
        if children.is_empty() {
            return Err(format!("{}: holds no `bicql run` folder (none has result.json or irl/)", path.display()));
        }
        children.sort();
        dirs.extend(children);
    }
    Ok(dirs)
}

fn paper_preset() -> String {
    Preset::Paper.name().into()
}

/// `result.json` of a run: the numbers of its report, for tables over many runs (`bicql
/// results`) and the figures (`bicql figures`).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct RunResult {
    /// The task's command-line name (`hopper`, …).
    pub task: String,
    /// Expert trajectories learned from.
    pub trajectories: usize,
    /// The budget's name (`quick`, `default`, `full`).
    pub budget: String,
    /// Seed of the demonstrations (and of every stage, for the documented plans).
    pub seed: u64,
    /// The thread count it ran with (results are identical on any count since session 32; before, on the same count).
    #[serde(default)]
    pub threads: usize,
    /// The `gemm` crate's kernel families of the CPUs that made it
    /// ([`Timings::kernels`](crate::timing::Timings::kernels): `avx512f`, `avx2+fma`; two when it
    /// was resumed on another kind of CPU), empty in results from before they were recorded. Its
    /// numbers are those of any CPU with the same family.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub kernels: Vec<String>,
    /// How SAC saw the learned reward (`raw`, `standardised`, `non-negative`).
    pub reward_scaling: String,
    /// The fraction of SAC's batches drawn from the demonstrations
    /// ([`SacConfig::demonstration_share`]): 0 (the default, and in runs from before the
    /// option existed) measures the learned reward alone; above 0 it measures the reward and the
    /// demonstrations together, and is never grouped with the default runs.
    #[serde(default)]
    pub sac_demonstration_share: f64,
    /// The reward learner's preset (`paper`, `gated`), or `custom` for a configuration that is
    /// neither; runs from before presets existed are the paper's.
    #[serde(default = "paper_preset")]
    pub preset: String,
    /// The reward audit of the chosen reward (bicql audit): the smallest margin and whether the
    /// expert is paid most (absent in runs from before the audit existed).
    #[serde(default)]
    pub audit_min_margin: Option<f64>,
    /// Whether the audit paid the expert more than every counted set.
    #[serde(default)]
    pub audit_expert_paid_most: Option<bool>,
    /// Learned score − true score of this run's SAC policy in the audit (`sac-on-this-reward`,
    /// [`audit::SetAudit::learned_score`]): above 0 the reward pays what SAC learned more, relative
    /// to the expert, than the task does — +13 to +40 in every cell where SAC stopped far from the
    /// expert with a passing audit (docs/results.md). Absent in runs from before it was reported.
    #[serde(default)]
    pub audit_sac_overpaid: Option<f64>,
    /// The soft value's proposal distribution of the reward learner (its JSON form).
    pub proposal: serde_json::Value,
    /// Transitions in the demonstrations.
    pub demonstrations: usize,
    /// Mean true return of the demonstrations' episodes.
    pub demonstration_return: f64,
    /// The last evaluation's mean true return (10 deterministic episodes) and its std.
    pub final_return: f64,
    /// The standard deviation of the last evaluation's returns.
    pub final_return_std: f64,
    /// `final_return` as 100·(R − R_random)/(R_expert − R_random).
    pub normalised_score: f64,
    /// The best evaluation on the way (not a selection: reported beside the final one).
    pub best_return: f64,
    /// The first evaluation's env step at a normalised score of 90 or more (None: never).
    pub steps_to_90: Option<u64>,
    /// Env steps SAC took.
    pub env_steps: u64,
    /// The shipped expert's mean return (the 100 of the normalised score).
    pub expert_return: f64,
    /// The uniform random policy's mean return (the 0 of the normalised score).
    pub random_return: f64,
    /// Outer iterations BiCQL-ML ran.
    pub outer_iterations: usize,
    /// The outer iteration whose reward SAC was trained on.
    pub selected_iteration: usize,
    /// The chosen iteration's reward change: mean |r_k − r_{k−1}| on the probe set.
    pub chosen_reward_change: Option<f64>,
    /// The chosen reward's Spearman correlation with the true reward on held-out transitions
    /// (a diagnostic: the learner never sees the true reward).
    pub chosen_spearman: Option<f64>,
    /// The behavioural-cloning baseline on the same demonstrations (absent with --no-bc).
    #[serde(default)]
    pub bc_final_return: Option<f64>,
    /// BC's normalised score.
    #[serde(default)]
    pub bc_normalised_score: Option<f64>,
    /// The offline ValueDICE baseline on the same demonstrations (with --valuedice).
    #[serde(default)]
    pub valuedice_final_return: Option<f64>,
    /// ValueDICE's normalised score.
    #[serde(default)]
    pub valuedice_normalised_score: Option<f64>,
    /// The online DAC baseline on the same demonstrations and env-step budget (with --dac).
    #[serde(default)]
    pub dac_final_return: Option<f64>,
    /// DAC's normalised score.
    #[serde(default)]
    pub dac_normalised_score: Option<f64>,
    /// DAC's first env step at a normalised score of 90 (None: never).
    #[serde(default)]
    pub dac_steps_to_90: Option<u64>,
    /// Offline IQ-Learn's own policy on the same demonstrations (with --iqlearn).
    #[serde(default)]
    pub iqlearn_policy_final_return: Option<f64>,
    /// Its normalised score.
    #[serde(default)]
    pub iqlearn_policy_normalised_score: Option<f64>,
    /// SAC on IQ-Learn's implicit reward, same budget and scaling as on BiCQL-ML's (with --iqlearn).
    #[serde(default)]
    pub iqlearn_sac_final_return: Option<f64>,
    /// Its normalised score.
    #[serde(default)]
    pub iqlearn_sac_normalised_score: Option<f64>,
    /// SAC on CSIL's reward, same budget and scaling as on BiCQL-ML's (with --csil).
    #[serde(default)]
    pub csil_sac_final_return: Option<f64>,
    /// Its normalised score.
    #[serde(default)]
    pub csil_sac_normalised_score: Option<f64>,
    /// The smallest margin of IQ-Learn's reward in its audit (with --iqlearn).
    #[serde(default)]
    pub iqlearn_audit_min_margin: Option<f64>,
    /// Whether that audit paid the expert most.
    #[serde(default)]
    pub iqlearn_audit_expert_paid_most: Option<bool>,
    /// The smallest margin of CSIL's reward in its audit (with --csil).
    #[serde(default)]
    pub csil_audit_min_margin: Option<f64>,
    /// Whether that audit paid the expert most.
    #[serde(default)]
    pub csil_audit_expert_paid_most: Option<bool>,
    /// SAC on the task's *true* reward at the same env steps, normalised: the runs the default
    /// budget was read off ([`crate::experts::reference_curve`]: the mean of the task's shipped
    /// controls, or the shipped expert's own training run, one seed), the evaluator's reach at
    /// this budget (absent when they end before it, and in runs from before it was recorded).
    #[serde(default)]
    pub true_reward_sac_score: Option<f64>,
    /// Which runs `true_reward_sac_score` is read off (absent in runs from before it was
    /// recorded: the shipped expert's run).
    #[serde(default)]
    pub true_reward_reference: Option<String>,
    /// SAC on the task's true reward with this run's SAC configuration and seed (with
    /// `--true-reward`, [`RunPlan::true_reward_control`]): its last evaluation's mean return.
    #[serde(default)]
    pub true_reward_control_final_return: Option<f64>,
    /// Its normalised score.
    #[serde(default)]
    pub true_reward_control_normalised_score: Option<f64>,
    /// Its first env step at a normalised score of 90 (None: never).
    #[serde(default)]
    pub true_reward_control_steps_to_90: Option<u64>,
}

/// The markdown report of a run (the audit and the command follow it).
fn report_markdown(
    plan: &RunPlan,
    result: &RunResult,
    irl: &LearnSummary,
    sac: &SacSummary,
    baselines: [Option<(f64, f64)>; 3],
    clip: &Result<PathBuf, String>,
) -> String {
    let mut m = String::new();
    let (expert, random) = (result.expert_return, result.random_return);
    let _ = writeln!(
        m,
        "# bicql run: {}, {}, budget {}\n",
        plan.task.gym_id(),
        trajectories_text(plan.trajectories),
        plan.budget
    );
    let _ = writeln!(m, "![true return vs env steps](return.svg)\n");
    let _ = writeln!(m, "{}\n", clip_markdown(clip));
    let _ = writeln!(m, "| quantity | value |\n|---|---|");
    let final_eval = sac.last_eval.map_or("-".into(), |(s, r, sd)| format!("{r:.1} ± {sd:.1} (at {s} env steps)"));
    let _ = writeln!(m, "| final true return (10 deterministic episodes) | {final_eval} |");
    let _ =
        writeln!(m, "| normalised score 100·(R − R_random)/(R_expert − R_random) | {:.1} |", result.normalised_score);
    let _ = writeln!(m, "| shipped expert / uniform random return | {expert:.1} / {random:.1} |");
    let _ = writeln!(
        m,
        "| env steps to reach a normalised score of 90 | {} |",
        result.steps_to_90.map_or("not reached".into(), |s| s.to_string())
    );
    let _ = writeln!(m, "| env steps used (SAC; reward learning uses none) | {} |", sac.env_steps);
    if let Some(reach) = result.true_reward_sac_score {
        let _ = writeln!(
            m,
            "| SAC on the task's true reward after as many env steps ({}) | normalised {reach:.1} |",
            result.true_reward_reference.as_deref().unwrap_or(crate::experts::EXPERT_RUN)
        );
    }
    if let Some(r) = result.true_reward_control_final_return {
        let _ = writeln!(
            m,
            "| SAC on the task's true reward, this run's SAC seed and env steps (`true-reward/`, the control) | {r:.1} (normalised {:.1}; at 90 from {}) |",
            normalized_score(r, random, expert),
            result.true_reward_control_steps_to_90.map_or("never".into(), |s| format!("{s} env steps"))
        );
    }
    let _ = writeln!(m, "| learned reward as SAC sees it | {} |", plan.reward_scaling);
    let demos = match plan.sac.demonstration_rows() {
        0 => "none (the default: the return measures the learned reward alone)".to_string(),
        k => format!(
            "{k} of every {} rows (demonstration_share {}), paid the learned reward: an evaluator option, \
             the return measures the reward and the demonstrations together",
            plan.sac.batch_size, plan.sac.demonstration_share
        ),
    };
    let _ = writeln!(m, "| demonstrations mixed into SAC's batches | {demos} |");
    let _ = writeln!(m, "| reward learner | {} |", result.preset);
    let _ = writeln!(
        m,
        "| demonstrations | {} transitions, mean true return {:.1} (normalised {:.1}: what imitating them exactly would score) |",
        result.demonstrations,
        result.demonstration_return,
        normalized_score(result.demonstration_return, random, expert)
    );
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
        if irl.selected_iteration == irl.iterations && irl.history.iter().all(|s| s.scripted_check.is_none()) {
            "the last one".to_string()
        } else {
            crate::bicql::RewardSelection::reason(&irl.history, irl.selected_iteration)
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
    let _ = writeln!(m, "\nFiles: `demonstrations.hdf5`, `irl/` (reward, critic, `iterations.csv`), `sac/` (`evals.csv`, `train.csv`, policies), `bc/`, `valuedice/` and `dac/` (the baselines' policies and `evals.csv`), `true-reward/` (with `--true-reward`: SAC on the true reward, the control).");
    m
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_clip_that_cannot_be_made_is_a_line_of_the_report_not_an_error() {
        let out = std::env::temp_dir().join(format!("bicql-pipeline-clip-{}", std::process::id()));
        let experts = crate::assets::policies_dir(Task::Hopper).unwrap().join("expert");
        let clip = final_policy_clip(
            Task::Hopper,
            &out.join("sac"),
            &experts,
            &out.join("irl/reward"),
            crate::reward::RewardScaling::NonNegative,
            &out,
        );
        let why = clip.as_ref().unwrap_err();
        assert!(why.contains("sac") && why.contains("policy"), "names the missing policy folder: {why}");
        assert!(!out.join(CLIP_FILE).exists());
        let line = clip_markdown(&clip);
        assert!(line.starts_with("No clip of the final policy (") && line.contains(why.as_str()), "{line}");
        assert!(clip_markdown(&Ok(out.join(CLIP_FILE))).contains("](policy.gif)"));
    }

    #[test]
    fn a_plan_names_its_setting_and_its_folder() {
        let plan = RunPlan::new(Task::Hopper, 10, Budget::Quick, Preset::Paper, 0);
        assert_eq!(plan.setting(), "paper");
        assert_eq!(plan.default_out(), Path::new("runs/hopper-10traj-quick-paper-seed0"));
        assert_eq!(plan.stages(), vec![Stage::Demonstrations, Stage::Reward, Stage::Sac, Stage::Bc]);
        // Another learner's field: a custom configuration, named as such.
        let mut custom = plan.clone();
        custom.irl.alpha = 1.0;
        assert_eq!(custom.setting(), "custom");
        assert!(custom.command(1).contains("--irl-config"), "{}", custom.command(1));
        // The baselines at the plan's budget and seed.
        let both = RunPlan::new(Task::Hopper, 1, Budget::Quick, Preset::Gated, 7).with_baselines(true, true);
        assert_eq!(both.valuedice.as_ref().map(|c| (c.steps, c.seed)), Some((2_000, 7)));
        assert_eq!(both.dac.as_ref().map(|c| c.seed), Some(7));
        assert_eq!(both.stages().len(), 6);
        assert_eq!(
            both.command(2),
            "scripts/bicql --threads 2 run --task hopper --trajectories 1 --budget quick --seed 7 --preset gated \
             --valuedice --dac"
        );
        // Demonstrations in SAC's batches: another folder, and the command says the SAC config.
        let mut demos = plan.clone();
        demos.sac.demonstration_share = 0.5;
        assert_eq!(demos.setting(), "paper-demos0.5");
        assert_eq!(demos.default_out(), Path::new("runs/hopper-10traj-quick-paper-demos0.5-seed0"));
        assert_ne!(demos.default_out(), plan.default_out());
        assert!(demos.command(1).contains("--preset paper --sac-config SAC.json"), "{}", demos.command(1));
    }

    #[test]
    fn the_preset_of_a_configuration_ignores_the_budget() {
        let quick = BiCqlConfig::for_budget(Budget::Quick);
        assert_eq!(preset_of(Task::Ant, &Preset::Gated.apply(Some(Task::Ant), quick.clone())), "gated");
        // Hopper's gate on Ant is not Ant's preset.
        assert_eq!(preset_of(Task::Ant, &Preset::Gated.apply(Some(Task::Hopper), quick.clone())), "custom");
        assert_eq!(preset_of(Task::Hopper, &quick), "paper");
    }

    #[test]
    fn a_plan_with_no_trajectories_is_refused_before_anything_is_written() {
        let mut plan = RunPlan::new(Task::Hopper, 1, Budget::Quick, Preset::Gated, 0);
        plan.trajectories = 0;
        let out = std::env::temp_dir().join(format!("bicql-pipeline-none-{}", std::process::id()));
        let err = run(&plan, &out, &mut |_| {}).unwrap_err();
        assert!(err.to_string().contains("trajectories"), "{err}");
        assert!(!out.exists());
    }
}
