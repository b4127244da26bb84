//! Sweeps: a grid of [`pipeline`](crate::pipeline) runs from one TOML spec, run by worker processes on this
//! machine or as a Slurm job array, resumable at any moment.
//!
//! **The spec** ([`SweepSpec`], e.g. `assets/sweeps/paper.toml`) names the tasks, trajectory
//! counts, seeds, methods, budget, the evaluation protocol and per-learner config overrides:
//!
//! ```toml
//! name = "tiny"
//! tasks = ["hopper"]
//! trajectories = [1, 10]
//! seeds = 3                          # seeds 0, 1, 2; or a list: [0, 7, 9]
//! budget = "quick"
//! methods = ["bicql-gated", "bc", "dac"]
//! [evaluation]                       # SAC's and DAC's evaluations (the paper: every 1000, 10 episodes)
//! every = 1000
//! episodes = 10
//! [overrides.sac]                    # fields of SacConfig, replacing the budget's
//! total_steps = 5000
//! ```
//!
//! **Jobs.** The pipeline runs a cell's methods together in one run folder (the demonstrations
//! are generated once; BC's and SAC's policies go into the reward audit), so a job is one
//! *cell × seed × BiCQL-ML preset*: its run folder holds the learned reward, SAC on it and the
//! baselines the spec lists. The baselines do not depend on the preset, so they run once per
//! cell × seed, in the job of the first preset listed. A job's id is
//! `<task>-<N>traj-<preset>-seed<seed>` (e.g. `hopper-10traj-gated-seed3`): it depends only on
//! the job's own coordinates, so expanding a changed spec (more seeds, another task) keeps the
//! ids, folders and results of the jobs it shares with the old one.
//!
//! **The sweep folder** (`--out DIR`):
//!
//! * `spec.toml` — the spec the sweep was last started with (workers read their job from it);
//! * `jobs/<id>/` — a [`pipeline`](crate::pipeline) run folder; `job.json` in it is the job's configuration
//!   (every learner's config, as JSON); a job whose configuration the spec has since changed is
//!   refused, never mixed. A job is **done** when its `result.json` is there, **failed** when its
//!   `failed.json` is (the error and the log), **running** while a process holds its folder's lock
//!   (or `squeue` lists it), and **pending** otherwise;
//! * `logs/<id>.log` — the output of a local worker (appended on every attempt);
//!   `logs/slurm-<array job>_<index>.out` — a Slurm task's;
//! * `slurm/array-<k>.sh`, `slurm/submissions.json` — the scripts submitted and which array
//!   index ran which job.
//!
//! **Running.** [`run_local`] keeps `workers` child processes busy (`bicql sweep run-job DIR ID`,
//! one 1-thread job per core by default), so a crash of one cannot take down the others; a failed
//! job is reported with its log and the rest go on; a job another process on this machine is
//! running (a Slurm task on this node, the worker of a coordinator just killed) is waited for, not
//! started twice, and resumed here if that process stops before it is done (a lock's holder is
//! looked up in this machine's processes: a Slurm task on another node is not seen, so run a sweep
//! either `--local` or on Slurm, not both at once across nodes). [`submit_slurm`] writes an `sbatch` array
//! script with one index per unfinished job and submits it. Either way the state lives in the
//! run folders alone: a sweep killed at any moment (the coordinator, a worker, a Slurm task) and
//! started again skips what is done and resumes the rest from their checkpoints, and since every
//! stage resumes exactly, it ends with the same files as a sweep that never stopped (on any
//! thread count per job).
//!
//! ```
//! use bicql_core::sweep::SweepSpec;
//! let spec = SweepSpec::parse(
//!     "tasks = [\"hopper\", \"ant\"]\ntrajectories = [1, 10]\nseeds = 2\nbudget = \"quick\"\n\
//!      methods = [\"bicql-gated\", \"bc\"]\n",
//!     "tiny.toml",
//! )?;
//! let jobs = spec.jobs();
//! assert_eq!(jobs.len(), 8);
//! assert_eq!(jobs[0].id, "hopper-1traj-gated-seed0");
//! assert!(SweepSpec::parse("tasks = [\"hoper\"]", "bad.toml").unwrap_err().to_string().contains("tasks"));
//! # Ok::<(), bicql_core::sweep::SweepError>(())
//! ```

use crate::bc::BcConfig;
use crate::bicql::{BiCqlConfig, Preset};
use crate::budget::Budget;
use crate::csil::CsilConfig;
use crate::dac::DacConfig;
use crate::iqlearn::IqLearnConfig;
use crate::pipeline::{RunPlan, RunResult, StageUnit, TimedStage};
use crate::reward::RewardScaling;
use crate::sac::SacConfig;
use crate::store::{self, OutputLock, StoreError};
use crate::timing::Timings;
use crate::valuedice::ValueDiceConfig;
use bicql_envs::Task;
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};
use thiserror::Error;

/// Why a sweep could not be expanded, started or inspected.
#[derive(Debug, Error)]
pub enum SweepError {
    /// The spec is not valid TOML of the spec's shape, or a value is out of range; the message
    /// names the file and the field.
    #[error("{file}: {message}")]
    Spec {
        /// The spec file (as given).
        file: String,
        /// What is wrong, naming the field and the fix.
        message: String,
    },
    /// A job's folder holds a run of another configuration than the spec now gives it.
    #[error(
        "{dir} was started with another configuration than the spec now gives job {id} ({field} differs); \
         restore the spec, or start the changed sweep in another --out folder"
    )]
    Changed {
        /// The job.
        id: String,
        /// Its run folder.
        dir: PathBuf,
        /// The first top-level part of `job.json` that differs (`irl`, `sac`, …).
        field: String,
    },
    /// The sweep folder has no job of that id (`bicql sweep run-job`).
    #[error("the sweep in {dir} has no job {id} (its spec.toml lists {count} jobs)")]
    NoSuchJob {
        /// The sweep folder.
        dir: PathBuf,
        /// The id asked for.
        id: String,
        /// How many jobs the spec has.
        count: usize,
    },
    /// A file of the sweep folder could not be read or written, or the sweep is in use.
    #[error(transparent)]
    Store(#[from] StoreError),
    /// A worker or `sbatch`/`squeue` could not be started, or said no.
    #[error("{what}: {message}")]
    Process {
        /// What was being run.
        what: String,
        /// Why it did not work (its error output).
        message: String,
    },
    /// The job's run stopped with an error.
    #[error(transparent)]
    Pipeline(#[from] crate::pipeline::PipelineError),
}

/// A method of a sweep: a BiCQL-ML preset (its reward → SAC) or a baseline.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Method {
    /// BiCQL-ML with the `gated` preset, then SAC on its reward.
    BicqlGated,
    /// BiCQL-ML with the `paper` preset (the paper's reward as learned), then SAC on it.
    BicqlPaper,
    /// Behavioural cloning on the same demonstrations.
    Bc,
    /// Offline ValueDICE on the same demonstrations.
    Valuedice,
    /// Online DAC on the same demonstrations and env steps as SAC.
    Dac,
    /// Offline IQ-Learn (its own policy, and SAC on its implicit reward).
    Iqlearn,
    /// CSIL's coherent reward, then SAC on it.
    Csil,
    /// SAC on the task's true reward with the job's SAC settings and seed: the evaluator's
    /// reach at each seed, the control beside the learned rewards (`bicql run --true-reward`).
    SacTrueReward,
}

impl Method {
    /// The BiCQL-ML preset this method is (None for the baselines).
    pub fn preset(self) -> Option<Preset> {
        match self {
            Method::BicqlGated => Some(Preset::Gated),
            Method::BicqlPaper => Some(Preset::Paper),
            Method::Bc | Method::Valuedice | Method::Dac | Method::Iqlearn | Method::Csil | Method::SacTrueReward => {
                None
            }
        }
    }
}

/// The evaluation protocol of SAC (on the learned reward) and DAC's agent.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Evaluation {
    /// Env steps between evaluations (the paper: 1,000; the budgets: 5,000 or 10,000).
    pub every: u64,
    /// Deterministic episodes per evaluation (the paper: 10).
    pub episodes: usize,
}

/// Config fields replacing the budget's, per learner (TOML tables of the configs' JSON fields).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Overrides {
    /// Fields of [`BiCqlConfig`] (applied after the preset).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub irl: Option<toml::Table>,
    /// Fields of [`SacConfig`] (SAC on the learned reward, and DAC's agent).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sac: Option<toml::Table>,
    /// Fields of [`BcConfig`].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bc: Option<toml::Table>,
    /// Fields of [`ValueDiceConfig`].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub valuedice: Option<toml::Table>,
    /// Fields of [`DacConfig`] (the discriminator).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dac: Option<toml::Table>,
    /// Fields of [`IqLearnConfig`].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub iqlearn: Option<toml::Table>,
    /// Fields of [`CsilConfig`].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub csil: Option<toml::Table>,
}

/// The paper's grid, `assets/sweeps/paper.toml` (embedded: `bicql reproduce` needs no checkout).
pub const PAPER_SPEC: &str = include_str!("../../assets/sweeps/paper.toml");

/// A spec's text with its budget and/or seed count replaced (`seeds`: seeds 0 to N − 1), as
/// `bicql reproduce --budget B --seeds N` runs the paper's grid. Comments are not kept.
///
/// ```
/// use bicql_core::{budget::Budget, sweep::{self, SweepSpec}};
/// let text = sweep::adjusted(sweep::PAPER_SPEC, "paper.toml", Some(Budget::Quick), Some(2))?;
/// let spec = SweepSpec::parse(&text, "paper.toml")?;
/// assert_eq!((spec.budget, spec.seeds.clone(), spec.jobs().len()), (Budget::Quick, vec![0, 1], 16));
/// # Ok::<(), bicql_core::sweep::SweepError>(())
/// ```
pub fn adjusted(text: &str, file: &str, budget: Option<Budget>, seeds: Option<usize>) -> Result<String, SweepError> {
    let bad = |message: String| SweepError::Spec { file: file.to_string(), message };
    let mut table: toml::Table = toml::from_str(text).map_err(|e| bad(e.to_string()))?;
    if let Some(b) = budget {
        table.insert("budget".into(), toml::Value::String(b.name().into()));
    }
    if let Some(n) = seeds {
        table.insert("seeds".into(), toml::Value::Integer(n as i64));
    }
    let text = toml::to_string(&table).map_err(|e| bad(e.to_string()))?;
    SweepSpec::parse(&text, file)?;
    Ok(text)
}

/// The file's shape, before the checks that need more than serde.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawSpec {
    #[serde(default)]
    name: Option<String>,
    tasks: Vec<Task>,
    trajectories: Vec<usize>,
    seeds: toml::Value,
    #[serde(default)]
    budget: Budget,
    methods: Vec<Method>,
    #[serde(default)]
    reward_scaling: RewardScaling,
    #[serde(default)]
    evaluation: Option<Evaluation>,
    #[serde(default)]
    overrides: Overrides,
}

/// A sweep: every task × trajectory count × seed × method, at one budget. Made by
/// [`SweepSpec::parse`] (or [`SweepSpec::read`]), which checks every field.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SweepSpec {
    /// A name for the sweep (the Slurm job name); default: the spec file's stem.
    pub name: String,
    /// The tasks.
    pub tasks: Vec<Task>,
    /// Expert trajectory counts (the paper: 1 and 10).
    pub trajectories: Vec<usize>,
    /// The seeds (`seeds = N` in the file: 0..N).
    pub seeds: Vec<u64>,
    /// The budget every learner's configuration starts from.
    pub budget: Budget,
    /// The methods, in the order given (the first BiCQL-ML preset's jobs carry the baselines).
    pub methods: Vec<Method>,
    /// How SAC sees the learned reward.
    pub reward_scaling: RewardScaling,
    /// SAC's and DAC's evaluation protocol (None: the budget's).
    pub evaluation: Option<Evaluation>,
    /// Per-learner config overrides.
    pub overrides: Overrides,
}

/// The most seeds a `seeds = N` count may ask for (the paper's grid has 42).
pub const MAX_SEED_COUNT: usize = 10_000;

impl SweepSpec {
    /// Reads and checks a spec file.
    pub fn read(path: &Path) -> Result<SweepSpec, SweepError> {
        let text = std::fs::read_to_string(path).map_err(|source| StoreError::Io {
            action: "read",
            path: path.to_path_buf(),
            source,
        })?;
        SweepSpec::parse(&text, &path.display().to_string())
    }

    /// Parses and checks a spec's text; `file` names it in errors (and its stem is the default
    /// name).
    pub fn parse(text: &str, file: &str) -> Result<SweepSpec, SweepError> {
        let bad = |message: String| SweepError::Spec { file: file.to_string(), message };
        let raw: RawSpec = toml::from_str(text).map_err(|e| bad(e.to_string().trim_end().to_string()))?;
        let seeds = match &raw.seeds {
            toml::Value::Integer(n) if (1..=MAX_SEED_COUNT as i64).contains(n) => (0..*n as u64).collect(),
            toml::Value::Integer(n) if *n > MAX_SEED_COUNT as i64 => {
                return Err(bad(format!(
                    "seeds: {n} is more than a sweep runs ({MAX_SEED_COUNT} at most: each seed is a job per cell); \
                     give fewer, or a list of the seeds you want"
                )))
            }
            toml::Value::Array(list) => list
                .iter()
                .map(|v| v.as_integer().filter(|s| *s >= 0).map(|s| s as u64))
                .collect::<Option<Vec<u64>>>()
                .ok_or_else(|| bad("seeds: every seed of the list must be an integer ≥ 0".into()))?,
            _ => {
                return Err(
                    bad("seeds: give a count ≥ 1 (seeds = 42: seeds 0 to 41) or a list (seeds = [0, 7])".into()),
                )
            }
        };
        let name = raw.name.unwrap_or_else(|| {
            Path::new(file).file_stem().map_or("sweep".into(), |s| s.to_string_lossy().into_owned())
        });
        let spec = SweepSpec {
            name,
            tasks: raw.tasks,
            trajectories: raw.trajectories,
            seeds,
            budget: raw.budget,
            methods: raw.methods,
            reward_scaling: raw.reward_scaling,
            evaluation: raw.evaluation,
            overrides: raw.overrides,
        };
        spec.check().map_err(bad)?;
        Ok(spec)
    }

    /// The checks serde cannot make, each message naming its field.
    fn check(&self) -> Result<(), String> {
        if self.name.is_empty() || !self.name.chars().all(|c| c.is_ascii_alphanumeric() || "-_.".contains(c)) {
            return Err(format!(
                "name: {:?} must be letters, digits, '-', '_' or '.' (it names the Slurm job)",
                self.name
            ));
        }
        fn distinct<T: PartialEq + std::fmt::Debug>(field: &str, list: &[T]) -> Result<(), String> {
            if list.is_empty() {
                return Err(format!("{field}: the list is empty; give at least one"));
            }
            for (i, x) in list.iter().enumerate() {
                if list[..i].contains(x) {
                    return Err(format!("{field}: {x:?} is listed twice"));
                }
            }
            Ok(())
        }
        distinct("tasks", &self.tasks)?;
        distinct("trajectories", &self.trajectories)?;
        distinct("seeds", &self.seeds)?;
        distinct("methods", &self.methods)?;
        if self.trajectories.contains(&0) {
            return Err("trajectories: every count must be at least 1".into());
        }
        if !self.methods.iter().any(|m| m.preset().is_some()) {
            return Err("methods: list at least one BiCQL-ML preset (bicql-gated or bicql-paper): the baselines \
                        run in its jobs, beside SAC on its reward"
                .into());
        }
        if let Some(e) = self.evaluation {
            if e.every == 0 || e.episodes == 0 {
                return Err("evaluation: every and episodes must be at least 1".into());
            }
            if let Some(sac) = &self.overrides.sac {
                if let Some(key) = ["eval_every", "eval_episodes"].into_iter().find(|k| sac.contains_key(*k)) {
                    return Err(format!("overrides.sac.{key}: set by [evaluation] already; give it in one place"));
                }
            }
        }
        // Every override on every task: the errors come now, not hours into the sweep.
        for job in self.jobs() {
            let plan = self.plan(&job)?;
            plan.sac.validate().map_err(|e| format!("overrides.sac: {e}"))?;
            plan.irl.validate().map_err(|e| format!("overrides.irl: {e}"))?;
        }
        Ok(())
    }

    /// The jobs, seed by seed (so the first results cover every cell), with stable ids.
    pub fn jobs(&self) -> Vec<Job> {
        let presets: Vec<Preset> = self.methods.iter().filter_map(|m| m.preset()).collect();
        let mut jobs = Vec::new();
        for &seed in &self.seeds {
            for &task in &self.tasks {
                for &trajectories in &self.trajectories {
                    for (i, &preset) in presets.iter().enumerate() {
                        let with = |m: Method| i == 0 && self.methods.contains(&m);
                        jobs.push(Job {
                            id: format!("{}-{trajectories}traj-{}-seed{seed}", task.name(), preset.name()),
                            task,
                            trajectories,
                            seed,
                            preset,
                            bc: with(Method::Bc),
                            valuedice: with(Method::Valuedice),
                            dac: with(Method::Dac),
                            iqlearn: with(Method::Iqlearn),
                            csil: with(Method::Csil),
                            true_reward: with(Method::SacTrueReward),
                        });
                    }
                }
            }
        }
        jobs
    }

    /// The job's run plan: the budget's configurations at the job's seed and preset, the
    /// evaluation protocol and the overrides.
    pub fn plan(&self, job: &Job) -> Result<RunPlan, String> {
        let mut plan = RunPlan::new(job.task, job.trajectories, self.budget, job.preset, job.seed)
            .with_baselines(job.valuedice, job.dac)
            .with_reward_peers(job.iqlearn, job.csil)
            .with_true_reward_control(job.true_reward);
        plan.reward_scaling = self.reward_scaling;
        if !job.bc {
            plan.bc = None;
        }
        if let Some(e) = self.evaluation {
            plan.sac.eval_every = e.every;
            plan.sac.eval_episodes = e.episodes;
        }
        let o = &self.overrides;
        plan.irl = apply("irl", &plan.irl, o.irl.as_ref())?;
        plan.sac = apply("sac", &plan.sac, o.sac.as_ref())?;
        if let Some(c) = &plan.bc {
            plan.bc = Some(apply("bc", c, o.bc.as_ref())?);
        }
        if let Some(c) = &plan.valuedice {
            plan.valuedice = Some(apply("valuedice", c, o.valuedice.as_ref())?);
        }
        if let Some(c) = &plan.dac {
            plan.dac = Some(apply("dac", c, o.dac.as_ref())?);
        }
        if let Some(c) = &plan.iqlearn {
            plan.iqlearn = Some(apply("iqlearn", c, o.iqlearn.as_ref())?);
        }
        if let Some(c) = &plan.csil {
            plan.csil = Some(apply("csil", c, o.csil.as_ref())?);
        }
        Ok(plan)
    }
}

/// `config` with the table's fields replaced (a field the config does not have, or of the wrong
/// type, is an error naming `overrides.<learner>`).
fn apply<T: Serialize + DeserializeOwned + Clone>(
    learner: &str,
    config: &T,
    table: Option<&toml::Table>,
) -> Result<T, String> {
    let Some(table) = table else { return Ok(config.clone()) };
    if table.contains_key("seed") {
        return Err(format!("overrides.{learner}.seed: every learner's seed is the job's seed (the spec's seeds)"));
    }
    let mut value = json(config);
    let object = value.as_object_mut().ok_or_else(|| format!("overrides.{learner}: not a table of fields"))?;
    for (key, v) in table {
        let v = serde_json::to_value(v).map_err(|e| format!("overrides.{learner}.{key}: {e}"))?;
        object.insert(key.clone(), v);
    }
    serde_json::from_value(value).map_err(|e| format!("overrides.{learner}: {e}"))
}

fn json<T: Serialize>(value: &T) -> serde_json::Value {
    serde_json::to_value(value).unwrap_or(serde_json::Value::Null)
}

/// One job of a sweep: one cell × seed × BiCQL-ML preset, and the baselines it carries.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct Job {
    /// `<task>-<N>traj-<preset>-seed<seed>`: the name of its run folder.
    pub id: String,
    /// The task.
    pub task: Task,
    /// Expert trajectories.
    pub trajectories: usize,
    /// The seed of every stage.
    pub seed: u64,
    /// The reward learner's preset.
    pub preset: Preset,
    /// Whether BC runs in this job.
    pub bc: bool,
    /// Whether ValueDICE runs in this job.
    pub valuedice: bool,
    /// Whether DAC runs in this job.
    pub dac: bool,
    /// Whether offline IQ-Learn (and SAC on its reward) runs in this job.
    pub iqlearn: bool,
    /// Whether CSIL (and SAC on its reward) runs in this job.
    pub csil: bool,
    /// Whether SAC on the true reward (the control) runs in this job.
    pub true_reward: bool,
}

/// What `job.json` holds: every learner's configuration of the job (None: not run).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct JobRecord {
    task: Task,
    trajectories: usize,
    seed: u64,
    budget: Budget,
    reward_scaling: RewardScaling,
    irl: BiCqlConfig,
    sac: SacConfig,
    bc: Option<BcConfig>,
    valuedice: Option<ValueDiceConfig>,
    dac: Option<DacConfig>,
    // Absent in the job.json of sweeps from before the reward peers: they ran neither.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    iqlearn: Option<IqLearnConfig>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    csil: Option<CsilConfig>,
    // Absent (false) in the job.json of sweeps from before the control.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    true_reward_control: bool,
}

impl JobRecord {
    fn of(plan: &RunPlan) -> JobRecord {
        JobRecord {
            task: plan.task,
            trajectories: plan.trajectories,
            seed: plan.seed,
            budget: plan.budget,
            reward_scaling: plan.reward_scaling,
            irl: plan.irl.clone(),
            sac: plan.sac.clone(),
            bc: plan.bc.clone(),
            valuedice: plan.valuedice.clone(),
            dac: plan.dac.clone(),
            iqlearn: plan.iqlearn.clone(),
            csil: plan.csil.clone(),
            true_reward_control: plan.true_reward_control,
        }
    }
}

/// The sweep folder's paths.
#[derive(Debug, Clone)]
pub struct SweepDir {
    /// The sweep folder (`--out`).
    pub root: PathBuf,
}

impl SweepDir {
    /// The folder (not created).
    pub fn new(root: &Path) -> SweepDir {
        SweepDir { root: root.to_path_buf() }
    }
    /// `spec.toml`: the spec the sweep was last started with.
    pub fn spec(&self) -> PathBuf {
        self.root.join("spec.toml")
    }
    /// `jobs/<id>`: the job's run folder.
    pub fn job(&self, id: &str) -> PathBuf {
        self.root.join("jobs").join(id)
    }
    /// `logs/<id>.log`: a local worker's output.
    pub fn log(&self, id: &str) -> PathBuf {
        self.root.join("logs").join(format!("{id}.log"))
    }
    /// `slurm/`: the array scripts and `submissions.json`.
    pub fn slurm(&self) -> PathBuf {
        self.root.join("slurm")
    }
    /// The spec the sweep was last started with.
    pub fn read_spec(&self) -> Result<SweepSpec, SweepError> {
        SweepSpec::read(&self.spec())
    }
}

/// What [`prepare`] did: the sweep's jobs, and those to which the spec now adds methods (each
/// with the ones added: BC, ValueDICE, DAC, IQ-Learn, CSIL or the true-reward control, by their
/// spec names).
#[derive(Debug, Clone)]
pub struct Prepared {
    /// Every job of the spec, in its order.
    pub jobs: Vec<Job>,
    /// Jobs given more methods than they were started with, by id, with the methods added.
    pub extended: Vec<(String, Vec<String>)>,
}

/// Checks every job's folder against the spec (refusing a changed configuration before anything
/// is written), records the spec as the folder's `spec.toml`, and extends the jobs the spec gives
/// more methods: their `job.json` takes the new record and a finished job's `result.json` is
/// kept as `result.previous.json`, so the job runs again and its pipeline skips the stages that
/// are done and runs only the added ones. A finished run folder moved in as a job (a
/// `result.json`, no `job.json`) is set aside the same way, for all the plan's methods.
pub fn prepare(dir: &SweepDir, spec: &SweepSpec, spec_text: &str) -> Result<Prepared, SweepError> {
    // Refused while a local coordinator runs this sweep: its workers read `spec.toml`.
    let _lock = OutputLock::acquire(&dir.root)?;
    let jobs = spec.jobs();
    let mut extended = Vec::new();
    for job in &jobs {
        let plan = spec.plan(job).map_err(|message| SweepError::Spec { file: "the spec".into(), message })?;
        match check_record(dir, job, &plan, false)? {
            Record::Extended(added) => extended.push((job, plan, added)),
            // A run folder moved in as the job (no `job.json`) with a `result.json`: that result
            // need not cover the plan's methods (a `bicql run` without `--valuedice --dac`), so the
            // job runs again, its finished stages skipped, as if the spec had added them all.
            Record::New if dir.job(&job.id).join("result.json").exists() => {
                let methods = planned_methods(&plan);
                extended.push((job, plan, methods));
            }
            Record::New | Record::Same => {}
        }
    }
    std::fs::create_dir_all(dir.root.join("logs")).map_err(|source| StoreError::Io {
        action: "create the folder",
        path: dir.root.join("logs"),
        source,
    })?;
    store::write_atomic(&dir.spec(), spec_text.as_bytes())?;
    let mut report = Vec::new();
    for (job, plan, added) in extended {
        let folder = dir.job(&job.id);
        // A worker of another coordinator may hold the job; refuse rather than race it.
        let _job_lock = OutputLock::acquire(&folder)?;
        let result = folder.join("result.json");
        if result.exists() {
            let previous = folder.join("result.previous.json");
            std::fs::rename(&result, &previous).map_err(|source| StoreError::Io {
                action: "rename",
                path: result.clone(),
                source,
            })?;
        }
        store::write_json(&folder.join("job.json"), &JobRecord::of(&plan))?;
        report.push((job.id.clone(), added));
    }
    Ok(Prepared { jobs, extended: report })
}

/// How a job's folder stands against its plan ([`check_record`]).
#[derive(Debug, Clone, PartialEq)]
enum Record {
    /// No `job.json` yet (a new job, or a run folder moved in: its learners check their own
    /// configurations when they resume).
    New,
    /// `job.json` is the plan's.
    Same,
    /// `job.json` is the plan's but for these methods, which the plan adds.
    Extended(Vec<String>),
}

/// The parts of `job.json` that say whether a method runs: a spec may add them to a started job.
const METHOD_FIELDS: [(&str, &str); 6] = [
    ("bc", "bc"),
    ("valuedice", "valuedice"),
    ("dac", "dac"),
    ("iqlearn", "iqlearn"),
    ("csil", "csil"),
    ("true_reward_control", "sac-true-reward"),
];

/// A `job.json` field that runs no method: absent, null or false.
fn unset(v: Option<&serde_json::Value>) -> bool {
    matches!(v, None | Some(serde_json::Value::Null | serde_json::Value::Bool(false)))
}

/// The methods a plan runs besides its BiCQL-ML preset, by their spec names ([`METHOD_FIELDS`]).
fn planned_methods(plan: &RunPlan) -> Vec<String> {
    let record = json(&JobRecord::of(plan));
    METHOD_FIELDS.iter().filter(|(field, _)| !unset(record.get(*field))).map(|(_, method)| method.to_string()).collect()
}

/// Compares the job's `job.json` with its plan (writing it when `write` and it is not there).
/// A plan that only adds methods ([`METHOD_FIELDS`] absent, null or false in the record, set in
/// the plan) is [`Record::Extended`]; any other difference is [`SweepError::Changed`].
fn check_record(dir: &SweepDir, job: &Job, plan: &RunPlan, write: bool) -> Result<Record, SweepError> {
    let folder = dir.job(&job.id);
    let path = folder.join("job.json");
    let record = JobRecord::of(plan);
    if !path.exists() {
        if write {
            store::write_json(&path, &record)?;
        }
        return Ok(Record::New);
    }
    let kept: serde_json::Value = store::read_json(&path)?;
    let now = json(&record);
    if kept == now {
        return Ok(Record::Same);
    }
    let empty = serde_json::Map::new();
    let (kept_fields, now_fields) = (kept.as_object().unwrap_or(&empty), now.as_object().unwrap_or(&empty));
    for key in kept_fields.keys().chain(now_fields.keys().filter(|k| !kept_fields.contains_key(*k))) {
        let (k, n) = (kept_fields.get(key), now_fields.get(key));
        let is_method = METHOD_FIELDS.iter().any(|(field, _)| field == key);
        if k != n && !(unset(k) && unset(n)) && !(is_method && unset(k)) {
            return Err(SweepError::Changed { id: job.id.clone(), dir: folder, field: key.clone() });
        }
    }
    let added: Vec<String> = METHOD_FIELDS
        .iter()
        .filter(|(field, _)| unset(kept_fields.get(*field)) && !unset(now_fields.get(*field)))
        .map(|(_, method)| method.to_string())
        .collect();
    Ok(if added.is_empty() { Record::Same } else { Record::Extended(added) })
}

/// `failed.json` of a job: why it stopped, and where its output is.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Failure {
    /// The error, or how the worker ended (`exit status 101`, `signal 9`).
    pub message: String,
    /// The worker's log.
    pub log: PathBuf,
}

/// The job `id` of the sweep in `dir` and its plan (from the sweep's `spec.toml`).
pub fn load_job(dir: &SweepDir, id: &str) -> Result<(Job, RunPlan), SweepError> {
    let spec = dir.read_spec()?;
    let count = spec.jobs().len();
    let job = spec.jobs().into_iter().find(|j| j.id == id).ok_or_else(|| SweepError::NoSuchJob {
        dir: dir.root.clone(),
        id: id.to_string(),
        count,
    })?;
    let plan =
        spec.plan(&job).map_err(|message| SweepError::Spec { file: dir.spec().display().to_string(), message })?;
    Ok((job, plan))
}

/// Runs one job in its run folder (what a worker, `bicql sweep run-job`, does): checks its
/// configuration against `job.json`, clears an old failure, runs the pipeline (which skips what
/// is done and resumes the rest), and on an error records it in `failed.json` with `log`.
pub fn run_job(
    dir: &SweepDir,
    id: &str,
    log: &Path,
    on_event: &mut dyn FnMut(crate::pipeline::RunEvent<'_>),
) -> Result<crate::pipeline::RunOutcome, SweepError> {
    let (job, plan) = load_job(dir, id)?;
    let folder = dir.job(id);
    // The job's lock for the handshake (the pipeline takes it again, after this one is dropped).
    {
        let _lock = OutputLock::acquire(&folder)?;
        // `prepare` extends a job before its workers start; a record left behind is brought up.
        if let Record::Extended(_) = check_record(dir, &job, &plan, true)? {
            store::write_json(&folder.join("job.json"), &JobRecord::of(&plan))?;
        }
        let failed = folder.join("failed.json");
        if failed.exists() {
            std::fs::remove_file(&failed).map_err(|source| StoreError::Io {
                action: "remove",
                path: failed.clone(),
                source,
            })?;
        }
    }
    match crate::pipeline::run(&plan, &folder, on_event) {
        Ok(outcome) => Ok(outcome),
        Err(e) => {
            // Busy: another worker runs this job; its failure record is not ours to write.
            if !matches!(e, crate::pipeline::PipelineError::Store(StoreError::Busy { .. })) {
                // The whole chain: the top error names the file, its sources say why.
                let mut message = e.to_string();
                let mut source = std::error::Error::source(&e);
                while let Some(s) = source {
                    message.push_str(&format!(": {s}"));
                    source = s.source();
                }
                store::write_json(&folder.join("failed.json"), &Failure { message, log: log.to_path_buf() })?;
            }
            Err(e.into())
        }
    }
}

/// A job's state, from its run folder (and `squeue`).
#[derive(Debug, Clone)]
pub enum JobState {
    /// `result.json` is there.
    Done(Box<RunResult>),
    /// A process holds the folder's lock, or Slurm runs it (its `squeue` state).
    Running(String),
    /// Slurm has it queued (its `squeue` state).
    Queued(String),
    /// The last attempt failed (`failed.json`).
    Failed(Failure),
    /// Not finished: `started` when its folder holds anything yet (it resumes from there).
    Pending {
        /// Whether an earlier attempt left files to resume from.
        started: bool,
    },
}

impl JobState {
    /// One word: done, running, queued, failed, pending.
    pub fn word(&self) -> &'static str {
        match self {
            JobState::Done(_) => "done",
            JobState::Running(_) => "running",
            JobState::Queued(_) => "queued",
            JobState::Failed(_) => "failed",
            JobState::Pending { .. } => "pending",
        }
    }
}

/// The state of a job from its folder alone (`slurm`: the `squeue` states of the sweep's array
/// tasks by job id, from [`squeue_states`]).
pub fn job_state(dir: &SweepDir, id: &str, slurm: &BTreeMap<String, String>) -> JobState {
    let folder = dir.job(id);
    if let Ok(result) = store::read_json::<RunResult>(&folder.join("result.json")) {
        return JobState::Done(Box::new(result));
    }
    if let Some(state) = slurm.get(id) {
        return match state.as_str() {
            "PENDING" | "CONFIGURING" | "REQUEUED" | "SUSPENDED" => JobState::Queued(state.clone()),
            _ => JobState::Running(state.clone()),
        };
    }
    if lock_holder_alive(&folder) {
        return JobState::Running("local".into());
    }
    if let Ok(failure) = store::read_json::<Failure>(&folder.join("failed.json")) {
        return JobState::Failed(failure);
    }
    JobState::Pending { started: folder.join("demonstrations.hdf5").exists() }
}

/// Whether the process named in the folder's lock file is alive on this machine and is bicql
/// (the lock itself is not probed: taking it, even for a moment, could refuse a worker starting).
fn lock_holder_alive(folder: &Path) -> bool {
    let Ok(pid) = std::fs::read_to_string(folder.join(OutputLock::FILE_NAME)) else { return false };
    let pid = pid.trim();
    if pid.is_empty() || !pid.bytes().all(|b| b.is_ascii_digit()) {
        return false;
    }
    std::fs::read(Path::new("/proc").join(pid).join("cmdline"))
        .is_ok_and(|cmd| cmd.windows(5).any(|w| w == b"bicql") && cmd.windows(7).any(|w| w == b"run-job"))
}

/// Counts of job states.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Tally {
    /// Finished.
    pub done: usize,
    /// Running now.
    pub running: usize,
    /// Queued by Slurm.
    pub queued: usize,
    /// Whose last attempt failed.
    pub failed: usize,
    /// Not finished and not running.
    pub pending: usize,
}

impl Tally {
    /// The counts of `states`.
    pub fn of<'a>(states: impl IntoIterator<Item = &'a JobState>) -> Tally {
        let mut t = Tally::default();
        for s in states {
            match s {
                JobState::Done(_) => t.done += 1,
                JobState::Running(_) => t.running += 1,
                JobState::Queued(_) => t.queued += 1,
                JobState::Failed(_) => t.failed += 1,
                JobState::Pending { .. } => t.pending += 1,
            }
        }
        t
    }
}

impl std::fmt::Display for Tally {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let total = self.done + self.running + self.queued + self.failed + self.pending;
        write!(f, "{}/{total} done, {} running, ", self.done, self.running)?;
        if self.queued > 0 {
            write!(f, "{} queued, ", self.queued)?;
        }
        write!(f, "{} failed, {} pending", self.failed, self.pending)
    }
}

/// Every job of the sweep in `dir` with its state (from the run folders and, when the sweep has
/// Slurm submissions and `squeue` answers, from Slurm).
pub fn status(dir: &SweepDir) -> Result<Vec<(Job, JobState)>, SweepError> {
    let spec = dir.read_spec()?;
    let slurm = squeue_states(dir).unwrap_or_default();
    Ok(spec
        .jobs()
        .into_iter()
        .map(|j| {
            let s = job_state(dir, &j.id, &slurm);
            (j, s)
        })
        .collect())
}

/// One job's cost so far, for [`core_hours_left`].
#[derive(Debug, Clone)]
pub struct JobCost<'a> {
    /// The job.
    pub job: &'a Job,
    /// Whether it has finished (its `result.json` is there).
    pub done: bool,
    /// The stages its plan runs ([`RunPlan::timed_stages`]).
    pub stages: Vec<TimedStage>,
    /// Where the first stage it has not finished stands (None: it has not started one).
    pub progress: Option<Progress>,
    /// Its run folder's `timings.json`: the stages it has finished (None: no such file yet).
    pub timings: Option<Timings>,
}

impl JobCost<'_> {
    /// The core-hours its `timings.json` counts (None: no such file yet).
    pub fn core_hours(&self) -> Option<f64> {
        self.timings.as_ref().map(|t| t.total().core_s / 3600.0)
    }
}

/// What a sweep's unfinished jobs will still cost ([`core_hours_left`]).
#[derive(Debug, Clone, PartialEq)]
pub struct Left {
    /// Core-hours, over the stages some job has timed.
    pub core_hours: f64,
    /// The stages still to run that no job has timed yet (not in `core_hours`), by name.
    pub unmeasured: Vec<&'static str>,
}

/// What the unfinished jobs of a sweep (pending, running, queued or failed) will still cost, in
/// core-hours, stage by stage: each stage of a job's plan that its `timings.json` does not list
/// yet is taken to cost what that stage cost, on average, in the jobs that have timed it — of the
/// same task, trajectories and preset, else the same task and preset, else the same task, else
/// any task, its online stages scaled by their env steps. So a job that only adds methods is
/// charged for those alone, and a task's DAC is estimated from another task's as soon as one
/// has run. A stage under way counts for the part after its last checkpoint ([`Progress`]; BiCQL-ML's
/// part at its configured outer iterations, of which its selection rule may run fewer). Stages that no
/// job has timed are named in [`Left::unmeasured`]; None while no job has timed any stage.
///
/// ```
/// use bicql_core::sweep::{core_hours_left, JobCost, SweepSpec};
/// use bicql_core::timing::{StageTime, Timings};
/// let spec = SweepSpec::parse(
///     "tasks = [\"hopper\"]\ntrajectories = [1]\nseeds = 2\nbudget = \"quick\"\nmethods = [\"bicql-gated\", \"dac\"]\n",
///     "s.toml",
/// )?;
/// let jobs = spec.jobs();
/// let stage = |name: &str, hours: f64| (name.to_string(), StageTime { wall_s: hours * 3600.0, core_s: hours * 3600.0 });
/// let cost = |i: usize, done, timed: Vec<(String, StageTime)>| JobCost {
///     job: &jobs[i],
///     done,
///     stages: spec.plan(&jobs[i]).unwrap().timed_stages(),
///     progress: None,
///     timings: Some(Timings { stages: timed, ..Default::default() }),
/// };
/// // Seed 0 has learned its reward (0.25 core-hours) and trained SAC on it (0.5); seed 1 its reward.
/// let costs = [
///     cost(0, false, vec![stage("demonstrations", 0.0), stage("irl", 0.25), stage("sac", 0.5)]),
///     cost(1, false, vec![stage("demonstrations", 0.0), stage("irl", 0.25)]),
/// ];
/// let left = core_hours_left(&costs).unwrap();
/// assert!((left.core_hours - 0.5).abs() < 1e-12); // seed 1's SAC, as seed 0's
/// assert_eq!(left.unmeasured, ["dac", "audit, figure and clip"]);
/// # Ok::<(), bicql_core::sweep::SweepError>(())
/// ```
pub fn core_hours_left(costs: &[JobCost<'_>]) -> Option<Left> {
    // Every timed stage: (its job, its name, its env steps in that job's plan (0: offline), its core-hours).
    let env_steps = |stages: &[TimedStage], name: &str| {
        stages.iter().find(|s| s.name == name && s.unit == StageUnit::EnvSteps).map_or(0, |s| s.length)
    };
    let timed: Vec<(&Job, &str, u64, f64)> = costs
        .iter()
        .filter_map(|c| c.timings.as_ref().map(|t| (c, t)))
        .flat_map(|(c, t)| {
            t.by_stage()
                .into_iter()
                .map(move |(name, time)| (c.job, name, env_steps(&c.stages, name), time.core_s / 3600.0))
        })
        .collect();
    if timed.is_empty() {
        return None;
    }
    let mut left = Left { core_hours: 0.0, unmeasured: Vec::new() };
    for c in costs.iter().filter(|c| !c.done) {
        let finished = c.timings.as_ref().map(Timings::by_stage).unwrap_or_default();
        for stage in c.stages.iter().filter(|s| !finished.contains_key(s.name)) {
            let steps = env_steps(&c.stages, stage.name);
            // An online stage of another length costs in proportion to its env steps.
            let scaled = |their_steps: u64, hours: f64| {
                if their_steps > 0 {
                    hours * steps as f64 / their_steps as f64
                } else {
                    hours
                }
            };
            // The stage under way: the part after its last checkpoint.
            let share = match &c.progress {
                Some(p) if p.stage == stage.name && p.of > 0 => 1.0 - (p.step as f64 / p.of as f64).min(1.0),
                _ => 1.0,
            };
            let kinds: [&dyn Fn(&Job) -> bool; 4] = [
                &|j| j.task == c.job.task && j.trajectories == c.job.trajectories && j.preset == c.job.preset,
                &|j| j.task == c.job.task && j.preset == c.job.preset,
                &|j| j.task == c.job.task,
                &|_| true,
            ];
            let estimate = kinds.iter().find_map(|kind| {
                let hours: Vec<f64> = timed
                    .iter()
                    .filter(|(j, name, _, _)| *name == stage.name && kind(j))
                    .map(|&(_, _, their_steps, h)| scaled(their_steps, h))
                    .collect();
                (!hours.is_empty()).then(|| hours.iter().sum::<f64>() / hours.len() as f64)
            });
            match estimate {
                Some(h) => left.core_hours += h * share,
                None if !left.unmeasured.contains(&stage.name) => left.unmeasured.push(stage.name),
                None => {}
            }
        }
    }
    Some(left)
}

/// Every job's [`JobCost`]: `states` as [`status`] gives them, the stages from the sweep's spec,
/// the core-hours from each run folder's `timings.json` (wall time × threads, so a job that
/// shared its cores counts more).
pub fn costs<'a>(dir: &SweepDir, states: &'a [(Job, JobState)]) -> Result<Vec<JobCost<'a>>, SweepError> {
    let spec = dir.read_spec()?;
    states
        .iter()
        .map(|(job, state)| {
            let plan = spec
                .plan(job)
                .map_err(|message| SweepError::Spec { file: dir.spec().display().to_string(), message })?;
            let (stages, timings) = (plan.timed_stages(), Timings::read(&dir.job(&job.id)));
            let done = matches!(state, JobState::Done(_));
            let progress = if done { None } else { progress(&dir.job(&job.id), &stages, timings.as_ref()) };
            Ok(JobCost { job, done, stages, progress, timings })
        })
        .collect()
}

/// Where an unfinished job stands: the first stage of its plan that its `timings.json` does not
/// list as finished, and that stage's last checkpoint.
#[derive(Debug, Clone, PartialEq)]
pub struct Progress {
    /// The stage, by its name in `timings.json`.
    pub stage: &'static str,
    /// Its last checkpoint's step, in its unit (0: none yet).
    pub step: u64,
    /// The stage's length in the same unit (0: a stage without checkpoints).
    pub of: u64,
    /// What `step` and `of` count.
    pub unit: StageUnit,
}

impl std::fmt::Display for Progress {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self.unit {
            StageUnit::Once => write!(f, "{}", self.stage),
            unit => write!(f, "{} at {} of {} {}", self.stage, self.step, self.of, unit.words()),
        }
    }
}

/// [`Progress`] of the run folder `job` whose plan runs `stages` (None: every stage is finished,
/// or the folder has no `timings.json` and no checkpoint of its first stage yet).
pub fn progress(job: &Path, stages: &[TimedStage], timings: Option<&Timings>) -> Option<Progress> {
    let finished = timings.map(Timings::by_stage).unwrap_or_default();
    let stage = stages.iter().find(|s| !finished.contains_key(s.name))?;
    let step = match stage.unit {
        StageUnit::Once => 0,
        _ => store::Checkpoints::new(job.join(stage.name).join("checkpoints")).latest_step().unwrap_or(0),
    };
    (timings.is_some() || step > 0).then_some(Progress { stage: stage.name, step, of: stage.length, unit: stage.unit })
}

/// What [`run_local`] tells its caller.
#[derive(Debug)]
pub enum LocalEvent<'a> {
    /// The queue: `todo` of `total` jobs are left (the others are done).
    Queue {
        /// Jobs in the sweep.
        total: usize,
        /// Jobs to run (not done).
        todo: usize,
    },
    /// A worker started (or resumed) a job.
    Started {
        /// The job.
        id: &'a str,
        /// Its log.
        log: &'a Path,
    },
    /// A job finished.
    Finished {
        /// The job.
        id: &'a str,
        /// Its result.
        result: &'a RunResult,
        /// The counts after it.
        tally: Tally,
    },
    /// A job failed; the others go on.
    Failed {
        /// The job.
        id: &'a str,
        /// Why, and where its log is.
        failure: &'a Failure,
        /// The counts after it.
        tally: Tally,
    },
    /// Another process on this machine runs the job (a live `bicql sweep run-job` holds its
    /// folder's lock: a Slurm task of the same sweep on this node, or a worker of a coordinator
    /// just killed): the job is left to it, neither started nor failed here, and joins the queue if
    /// that process ends before it is done.
    Elsewhere {
        /// The job.
        id: &'a str,
    },
}

/// How [`run_local`] runs its workers.
#[derive(Debug, Clone)]
pub struct LocalOptions {
    /// Worker processes at a time.
    pub workers: usize,
    /// `--threads` of each worker (the results are the same on any count).
    pub threads_per_job: usize,
    /// The `bicql` binary the workers run (`bicql sweep run-job DIR ID --exit-with-parent`).
    pub exe: PathBuf,
}

/// Runs every unfinished job of the sweep in `dir` on this machine, `workers` at a time, each
/// in its own child process; returns the final states. Failed jobs are reported and the rest
/// go on. One coordinator per sweep folder (its lock); the workers take their jobs' locks.
pub fn run_local(
    dir: &SweepDir,
    jobs: &[Job],
    options: &LocalOptions,
    on_event: &mut dyn FnMut(LocalEvent<'_>),
) -> Result<Tally, SweepError> {
    let _lock = OutputLock::acquire(&dir.root)?;
    let none = BTreeMap::new();
    let mut states: BTreeMap<&str, JobState> =
        jobs.iter().map(|j| (j.id.as_str(), job_state(dir, &j.id, &none))).collect();
    let mut queue: std::collections::VecDeque<&Job> =
        jobs.iter().filter(|j| !matches!(states[j.id.as_str()], JobState::Done(_))).collect();
    on_event(LocalEvent::Queue { total: jobs.len(), todo: queue.len() });
    // A job another process runs now is watched, not started: its worker would only find the lock
    // taken. If that process ends with the job unfinished, the job joins the queue.
    let mut elsewhere: Vec<&Job> = Vec::new();
    queue.retain(|job| {
        let taken = matches!(states[job.id.as_str()], JobState::Running(_));
        if taken {
            on_event(LocalEvent::Elsewhere { id: &job.id });
            elsewhere.push(job);
        }
        !taken
    });
    let mut running: Vec<(&Job, Child, PathBuf)> = Vec::new();
    loop {
        let mut i = 0;
        while i < elsewhere.len() {
            match job_state(dir, &elsewhere[i].id, &none) {
                JobState::Running(_) => i += 1,
                JobState::Done(result) => {
                    let job = elsewhere.swap_remove(i);
                    states.insert(&job.id, JobState::Done(result.clone()));
                    on_event(LocalEvent::Finished { id: &job.id, result: &result, tally: Tally::of(states.values()) });
                }
                _ => queue.push_back(elsewhere.swap_remove(i)),
            }
        }
        while running.len() < options.workers.max(1) {
            let Some(job) = queue.pop_front() else { break };
            let log = dir.log(&job.id);
            let child = spawn_worker(dir, job, &log, options)?;
            states.insert(&job.id, JobState::Running("local".into()));
            on_event(LocalEvent::Started { id: &job.id, log: &log });
            running.push((job, child, log));
        }
        if running.is_empty() && elsewhere.is_empty() {
            break;
        }
        std::thread::sleep(Duration::from_millis(100));
        let mut i = 0;
        while i < running.len() {
            let status = running[i].1.try_wait().map_err(|e| SweepError::Process {
                what: format!("waiting for the worker of {}", running[i].0.id),
                message: e.to_string(),
            })?;
            let Some(status) = status else {
                i += 1;
                continue;
            };
            let (job, _, log) = running.swap_remove(i);
            let state = job_state(dir, &job.id, &none);
            match state {
                JobState::Done(result) => {
                    states.insert(&job.id, JobState::Done(result.clone()));
                    on_event(LocalEvent::Finished { id: &job.id, result: &result, tally: Tally::of(states.values()) });
                }
                // Taken by another process between the queue and the worker's start: watched, as above.
                JobState::Running(_) => {
                    on_event(LocalEvent::Elsewhere { id: &job.id });
                    elsewhere.push(job);
                }
                other => {
                    // The worker wrote failed.json for an error; a crash or a signal did not.
                    let failure = match other {
                        JobState::Failed(f) => f,
                        _ => {
                            let mut f =
                                Failure { message: format!("the worker ended with {status}"), log: log.clone() };
                            // A folder that cannot take the record fails this job only, not the sweep.
                            if let Err(e) = store::write_json(&dir.job(&job.id).join("failed.json"), &f) {
                                f.message.push_str(&format!(" (and {e})"));
                            }
                            f
                        }
                    };
                    states.insert(&job.id, JobState::Failed(failure.clone()));
                    on_event(LocalEvent::Failed { id: &job.id, failure: &failure, tally: Tally::of(states.values()) });
                }
            }
        }
    }
    Ok(Tally::of(states.values()))
}

fn spawn_worker(dir: &SweepDir, job: &Job, log: &Path, options: &LocalOptions) -> Result<Child, SweepError> {
    let open = || {
        std::fs::OpenOptions::new().create(true).append(true).open(log).map_err(|source| StoreError::Io {
            action: "open",
            path: log.to_path_buf(),
            source,
        })
    };
    let (out, err) = (open()?, open()?);
    Command::new(&options.exe)
        .arg("--threads")
        .arg(options.threads_per_job.to_string())
        .args(["sweep", "run-job"])
        .arg(&dir.root)
        .arg(&job.id)
        .arg("--exit-with-parent")
        .stdin(Stdio::null())
        .stdout(out)
        .stderr(err)
        .spawn()
        .map_err(|e| SweepError::Process {
            what: format!("starting {} for job {}", options.exe.display(), job.id),
            message: e.to_string(),
        })
}

/// How [`submit_slurm`] asks for resources.
#[derive(Debug, Clone, PartialEq)]
pub struct SlurmOptions {
    /// `--cpus-per-task` (each job runs with `--threads $SLURM_CPUS_PER_TASK`).
    pub cpus_per_task: usize,
    /// `--time` of each array task (a task that times out resumes on resubmission).
    pub time: String,
    /// `--partition`, when given.
    pub partition: Option<String>,
    /// `--account`, when given.
    pub account: Option<String>,
    /// The `bicql` binary the tasks run (an absolute path, reachable from the nodes).
    pub exe: PathBuf,
}

impl SlurmOptions {
    /// A time limit per task for the budget (the whole pipeline of one job on one core, with
    /// room): quick 1 h, default 8 h, full 3 days.
    pub fn default_time(budget: Budget) -> &'static str {
        match budget {
            Budget::Quick => "01:00:00",
            Budget::Default => "08:00:00",
            Budget::Full => "3-00:00:00",
        }
    }
}

/// One `sbatch` submission of a sweep: which array index runs which job.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Submission {
    /// Slurm's job id of the array (empty for a dry run).
    pub job_id: String,
    /// The script.
    pub script: PathBuf,
    /// The job of every array index.
    pub ids: Vec<String>,
}

/// The `sbatch` script for `ids` of the sweep in `dir` (its folder given absolute: the tasks
/// may start anywhere).
pub fn slurm_script(dir: &SweepDir, name: &str, ids: &[String], options: &SlurmOptions) -> String {
    let q = |p: &Path| shell_quote(&p.display().to_string());
    let mut s = String::from("#!/bin/bash\n");
    s.push_str(&format!("#SBATCH --job-name=bicql-{name}\n"));
    s.push_str(&format!("#SBATCH --array=0-{}\n", ids.len().saturating_sub(1)));
    s.push_str("#SBATCH --ntasks=1\n");
    s.push_str(&format!("#SBATCH --cpus-per-task={}\n", options.cpus_per_task));
    s.push_str(&format!("#SBATCH --time={}\n", options.time));
    if let Some(p) = &options.partition {
        s.push_str(&format!("#SBATCH --partition={p}\n"));
    }
    if let Some(a) = &options.account {
        s.push_str(&format!("#SBATCH --account={a}\n"));
    }
    s.push_str(&format!("#SBATCH --output={}\n", dir.root.join("logs").join("slurm-%A_%a.out").display()));
    s.push_str("# Written by `bicql sweep --slurm`: one array index per unfinished job of the sweep. A task\n");
    s.push_str("# killed or timed out resumes from its checkpoints when the sweep is submitted again.\n");
    s.push_str("set -euo pipefail\n");
    s.push_str("ids=(\n");
    for id in ids {
        s.push_str(&format!("  {id}\n"));
    }
    s.push_str(")\n");
    s.push_str(&format!(
        "exec {} --threads \"${{SLURM_CPUS_PER_TASK:-1}}\" sweep run-job {} \"${{ids[$SLURM_ARRAY_TASK_ID]}}\"\n",
        q(&options.exe),
        q(&dir.root)
    ));
    s
}

fn shell_quote(s: &str) -> String {
    if s.bytes().all(|b| b.is_ascii_alphanumeric() || b"/._-+=:,".contains(&b)) {
        s.to_string()
    } else {
        format!("'{}'", s.replace('\'', "'\\''"))
    }
}

/// The submissions of the sweep so far (`slurm/submissions.json`; none when there is none).
pub fn submissions(dir: &SweepDir) -> Result<Vec<Submission>, SweepError> {
    let path = dir.slurm().join("submissions.json");
    if !path.exists() {
        return Ok(Vec::new());
    }
    Ok(store::read_json(&path)?)
}

/// The `squeue` state of every job of the sweep's submissions that Slurm still lists, by job id
/// (empty when there are no submissions; an error when `squeue` cannot be run).
pub fn squeue_states(dir: &SweepDir) -> Result<BTreeMap<String, String>, SweepError> {
    let subs = submissions(dir)?;
    let ids: Vec<&str> = subs.iter().map(|s| s.job_id.as_str()).filter(|j| !j.is_empty()).collect();
    let mut states = BTreeMap::new();
    if ids.is_empty() {
        return Ok(states);
    }
    let out = Command::new("squeue")
        .args(["-h", "-r", "-o", "%i %T", "-j", &ids.join(",")])
        .output()
        .map_err(|e| SweepError::Process { what: "squeue".into(), message: e.to_string() })?;
    // squeue exits 1 with "Invalid job id" once every listed job has aged out of slurmctld:
    // nothing is queued then. Any other failure (slurmctld unreachable) is not "nothing queued".
    if !out.status.success() {
        let err = String::from_utf8_lossy(&out.stderr);
        if !err.contains("Invalid job id") {
            return Err(SweepError::Process { what: "squeue".into(), message: err.trim().to_string() });
        }
    }
    let text = String::from_utf8_lossy(&out.stdout);
    for line in text.lines() {
        let mut f = line.split_whitespace();
        let (Some(task), Some(state)) = (f.next(), f.next()) else { continue };
        let Some((array, index)) = task.split_once('_') else { continue };
        let Ok(index) = index.parse::<usize>() else { continue };
        if let Some(id) = subs.iter().find(|s| s.job_id == array).and_then(|s| s.ids.get(index)) {
            if !matches!(
                state,
                "COMPLETED" | "FAILED" | "CANCELLED" | "TIMEOUT" | "PREEMPTED" | "NODE_FAIL" | "OUT_OF_MEMORY"
            ) {
                states.insert(id.clone(), state.to_string());
            }
        }
    }
    Ok(states)
}

/// Writes an array script for every job of the sweep that is neither done nor queued or running
/// in Slurm, and submits it with `sbatch` (unless `dry_run`: then the script is only returned).
/// Returns the submission (None: nothing left to run) and the script's text.
pub fn submit_slurm(
    dir: &SweepDir,
    spec: &SweepSpec,
    jobs: &[Job],
    options: &SlurmOptions,
    dry_run: bool,
) -> Result<Option<(Submission, String)>, SweepError> {
    let slurm = squeue_states(dir)?;
    let ids: Vec<String> = jobs
        .iter()
        .filter(|j| matches!(job_state(dir, &j.id, &slurm), JobState::Pending { .. } | JobState::Failed(_)))
        .map(|j| j.id.clone())
        .collect();
    if ids.is_empty() {
        return Ok(None);
    }
    let text = slurm_script(dir, &spec.name, &ids, options);
    let mut subs = submissions(dir)?;
    let script = dir.slurm().join(format!("array-{}.sh", subs.len()));
    if dry_run {
        return Ok(Some((Submission { job_id: String::new(), script, ids }, text)));
    }
    store::write_atomic(&script, text.as_bytes())?;
    let out = Command::new("sbatch")
        .arg("--parsable")
        .arg(&script)
        .stdin(Stdio::null())
        .output()
        .map_err(|e| SweepError::Process { what: "sbatch (is Slurm installed?)".into(), message: e.to_string() })?;
    if !out.status.success() {
        return Err(SweepError::Process {
            what: format!("sbatch {}", script.display()),
            message: String::from_utf8_lossy(&out.stderr).trim().to_string(),
        });
    }
    // --parsable: "<job id>" or "<job id>;<cluster>".
    let stdout = String::from_utf8_lossy(&out.stdout);
    let job_id = stdout.trim().split(';').next().unwrap_or_default().to_string();
    let submission = Submission { job_id, script, ids };
    subs.push(submission.clone());
    store::write_json(&dir.slurm().join("submissions.json"), &subs)?;
    Ok(Some((submission, text)))
}

/// Waits until no job of the sweep's submissions is queued or running in Slurm, or `timeout`
/// passes (then an error).
pub fn wait_slurm(dir: &SweepDir, timeout: Duration) -> Result<(), SweepError> {
    let start = Instant::now();
    loop {
        if squeue_states(dir)?.is_empty() {
            return Ok(());
        }
        if start.elapsed() > timeout {
            return Err(SweepError::Process {
                what: "waiting for Slurm".into(),
                message: format!("jobs still queued or running after {} s", timeout.as_secs()),
            });
        }
        std::thread::sleep(Duration::from_millis(500));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec(extra: &str) -> Result<SweepSpec, SweepError> {
        SweepSpec::parse(
            &format!(
                "tasks = [\"hopper\", \"walker2d\"]\ntrajectories = [1, 10]\nseeds = 2\nbudget = \"quick\"\n{extra}"
            ),
            "t.toml",
        )
    }

    #[test]
    fn the_shipped_paper_sweep_is_the_papers_grid() {
        let text = include_str!("../../assets/sweeps/paper.toml");
        let paper = SweepSpec::parse(text, "assets/sweeps/paper.toml").unwrap();
        let jobs = paper.jobs();
        assert_eq!(jobs.len(), 4 * 2 * 42);
        assert_eq!(paper.budget, Budget::Full);
        assert_eq!(paper.evaluation, Some(Evaluation { every: 1000, episodes: 10 }));
        let plan = paper.plan(&jobs[0]).unwrap();
        assert_eq!((plan.sac.total_steps, plan.sac.eval_every, plan.sac.eval_episodes), (1_000_000, 1000, 10));
        assert!(plan.bc.is_some() && plan.valuedice.is_some() && plan.dac.is_some());
        // The default grid: each job is `bicql run --task T --trajectories N --seed S --valuedice --dac`.
        let default = SweepSpec::parse(include_str!("../../assets/sweeps/default.toml"), "default.toml").unwrap();
        assert_eq!((default.jobs().len(), default.seeds.clone(), default.budget), (24, vec![1, 2, 3], Budget::Default));
        for job in default.jobs() {
            let run = RunPlan::new(job.task, job.trajectories, Budget::Default, Preset::Gated, job.seed)
                .with_baselines(true, true);
            assert_eq!(JobRecord::of(&default.plan(&job).unwrap()), JobRecord::of(&run), "{}", job.id);
        }
        let ci = SweepSpec::parse(include_str!("../../assets/sweeps/tiny.toml"), "tiny.toml").unwrap();
        assert!(ci.jobs().len() >= 2);
    }

    #[test]
    fn what_is_left_is_read_off_the_stages_other_jobs_have_timed() {
        // hopper (300k env steps) and walker2d (1M) × 1 and 10 trajectories × 2 seeds; BC and DAC
        // ride with the paper preset's jobs, the gated ones learn and run SAC only.
        let s = SweepSpec::parse(
            "tasks = [\"hopper\", \"walker2d\"]\ntrajectories = [1, 10]\nseeds = 2\nbudget = \"default\"\n\
             methods = [\"bicql-paper\", \"bc\", \"dac\", \"bicql-gated\"]\n",
            "t.toml",
        )
        .unwrap();
        let jobs = s.jobs();
        let find = |id: &str| jobs.iter().find(|j| j.id == id).unwrap();
        let cost = |id: &str, done: bool, timed: &[(&str, f64)]| JobCost {
            job: find(id),
            done,
            stages: s.plan(find(id)).unwrap().timed_stages(),
            progress: None,
            timings: (!timed.is_empty()).then(|| Timings {
                stages: timed
                    .iter()
                    .map(|&(n, h)| (n.to_string(), crate::timing::StageTime { wall_s: h * 3600.0, core_s: h * 3600.0 }))
                    .collect(),
                ..Default::default()
            }),
        };
        let all = |irl: f64, sac: f64, dac: f64| {
            [
                ("demonstrations", 0.0),
                ("irl", irl),
                ("sac", sac),
                ("bc", 0.01),
                ("dac", dac),
                ("audit, figure and clip", 0.0),
            ]
        };
        let measured = [
            cost("hopper-1traj-paper-seed0", true, &all(0.1, 1.0, 2.0)),
            cost("hopper-10traj-paper-seed0", true, &all(0.3, 1.2, 2.2)),
        ];
        let left = |rest: &[JobCost]| core_hours_left(&[&measured[..], rest].concat()).unwrap();
        let close = |a: f64, b: f64| assert!((a - b).abs() < 1e-9, "{a} against {b}");
        // Its other seed: every stage as seed 0's, nothing unmeasured.
        let other_seed = left(&[cost("hopper-1traj-paper-seed1", false, &[])]);
        close(other_seed.core_hours, 0.1 + 1.0 + 0.01 + 2.0);
        assert!(other_seed.unmeasured.is_empty(), "{other_seed:?}");
        // A job that has run some stages (a finished cell that the spec gives DAC) is charged for
        // the rest alone; a finished job for nothing.
        let grown = cost("hopper-10traj-paper-seed1", false, &[("irl", 0.3), ("sac", 1.5), ("bc", 0.01)]);
        close(left(&[grown]).core_hours, 2.2 + 0.0 + 0.0);
        close(left(&[cost("hopper-10traj-paper-seed1", true, &[])]).core_hours, 0.0);
        // Another task: both of hopper's trajectory counts, the online stages scaled by their env
        // steps (1M against 300k), the offline ones as they are.
        close(
            left(&[cost("walker2d-1traj-paper-seed0", false, &[])]).core_hours,
            0.2 + 0.01 + (1.1 + 2.1) * 10.0 / 3.0,
        );
        // The same task's other preset (its learner and SAC only), when no job of its own preset has run.
        close(left(&[cost("hopper-1traj-gated-seed0", false, &[])]).core_hours, 0.2 + 1.1);
        // The stage under way counts from its last checkpoint: half of DAC's 300k env steps left.
        let mut under_way = cost("hopper-10traj-paper-seed1", false, &[("irl", 0.3), ("sac", 1.5), ("bc", 0.01)]);
        under_way.progress =
            Some(Progress { stage: "dac", step: 150_000, of: 300_000, unit: crate::pipeline::StageUnit::EnvSteps });
        close(left(&[under_way]).core_hours, 2.2 / 2.0);
        // A stage that no job has timed is named, and not counted.
        let early = core_hours_left(&[
            cost("hopper-1traj-paper-seed0", false, &[("demonstrations", 0.0), ("irl", 0.1)]),
            cost("hopper-1traj-paper-seed1", false, &[]),
        ])
        .unwrap();
        close(early.core_hours, 0.1);
        assert_eq!(early.unmeasured, ["sac", "bc", "dac", "audit, figure and clip"]);
        // Nothing timed yet: no estimate.
        assert_eq!(core_hours_left(&[cost("hopper-1traj-paper-seed0", false, &[])]), None);
    }

    #[test]
    fn progress_is_the_first_unfinished_stage_at_its_last_checkpoint() {
        let plan = RunPlan::new(Task::Hopper, 1, Budget::Default, Preset::Gated, 0).with_baselines(false, true);
        let stages = plan.timed_stages();
        let dir = std::env::temp_dir().join(format!("bicql-progress-test-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        // Nothing yet: no progress.
        assert_eq!(progress(&dir, &stages, None), None);
        let time = crate::timing::StageTime { wall_s: 1.0, core_s: 1.0 };
        let timed = |names: &[&str]| Timings {
            stages: names.iter().map(|n| (n.to_string(), time)).collect(),
            ..Default::default()
        };
        // The reward learned, SAC without a checkpoint yet.
        let t = timed(&["demonstrations", "irl"]);
        let p = progress(&dir, &stages, Some(&t)).unwrap();
        assert_eq!((p.stage, p.step, p.of), ("sac", 0, 300_000));
        // SAC at its checkpoint of 50k env steps.
        std::fs::create_dir_all(dir.join("sac/checkpoints")).unwrap();
        std::fs::write(dir.join("sac/checkpoints/LATEST"), "step_0000050000").unwrap();
        let p = progress(&dir, &stages, Some(&t)).unwrap();
        assert_eq!(p.to_string(), "sac at 50000 of 300000 env steps");
        // SAC and BC done: DAC next; every stage done: none.
        let p = progress(&dir, &stages, Some(&timed(&["demonstrations", "irl", "sac", "bc"]))).unwrap();
        assert_eq!((p.stage, p.step), ("dac", 0));
        let all: Vec<&str> = stages.iter().map(|s| s.name).collect();
        assert_eq!(progress(&dir, &stages, Some(&timed(&all))), None);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn ids_are_stable_and_the_baselines_ride_with_the_first_preset() {
        let s = spec("methods = [\"bicql-paper\", \"bc\", \"bicql-gated\", \"dac\"]").unwrap();
        let jobs = s.jobs();
        assert_eq!(jobs.len(), 2 * 2 * 2 * 2);
        assert_eq!(jobs[0].id, "hopper-1traj-paper-seed0");
        assert_eq!(jobs[1].id, "hopper-1traj-gated-seed0");
        assert!(jobs[0].bc && jobs[0].dac && !jobs[0].valuedice);
        assert!(!jobs[1].bc && !jobs[1].dac);
        // Another seed and another task keep every id the smaller spec had.
        let bigger = SweepSpec::parse(
            "tasks = [\"ant\", \"hopper\", \"walker2d\"]\ntrajectories = [10, 1]\nseeds = [1, 0, 5]\n\
             budget = \"quick\"\nmethods = [\"bicql-paper\", \"bc\", \"bicql-gated\", \"dac\"]",
            "b.toml",
        )
        .unwrap();
        let ids: Vec<String> = bigger.jobs().into_iter().map(|j| j.id).collect();
        for j in &jobs {
            assert!(ids.contains(&j.id), "{}", j.id);
            let same = bigger.jobs().into_iter().find(|b| b.id == j.id).unwrap();
            assert_eq!(bigger.plan(&same).unwrap(), s.plan(j).unwrap());
        }
    }

    #[test]
    fn errors_name_the_field() {
        let err = |extra: &str| spec(extra).unwrap_err().to_string();
        assert!(err("methods = [\"bicql\"]").contains("methods"), "{}", err("methods = [\"bicql\"]"));
        assert!(err("methods = [\"bc\"]").contains("at least one BiCQL-ML preset"));
        assert!(err("methods = [\"bc\", \"bc\", \"bicql-gated\"]").contains("listed twice"));
        assert!(err("methods = [\"bicql-gated\"]\nbudjet = \"full\"").contains("budjet"));
        let e = err("methods = [\"bicql-gated\"]\n[overrides.sac]\ntotal_stepz = 3");
        assert!(e.contains("overrides.sac") && e.contains("total_stepz") && e.contains("t.toml"), "{e}");
        let e = err("methods = [\"bicql-gated\"]\n[overrides.sac]\ntotal_steps = \"many\"");
        assert!(e.contains("overrides.sac"), "{e}");
        let e = err("methods = [\"bicql-gated\"]\n[overrides.sac]\ntotal_steps = 0");
        assert!(e.contains("overrides.sac") && e.contains("total_steps"), "{e}");
        let e = err("methods = [\"bicql-gated\"]\n[overrides.irl]\nseed = 3");
        assert!(e.contains("overrides.irl.seed"), "{e}");
        let e = err("methods = [\"bicql-gated\"]\n[evaluation]\nevery = 0\nepisodes = 10");
        assert!(e.contains("evaluation"), "{e}");
        let e = err("methods = [\"bicql-gated\"]\n[overridez.sac]\nx = 1");
        assert!(e.contains("overridez"), "{e}");
        let e = SweepSpec::parse(
            "tasks = [\"hopper\"]\ntrajectories = [1]\nseeds = 0\nmethods = [\"bicql-gated\"]",
            "s.toml",
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("seeds"), "{e}");
        // A count no sweep runs is refused before any list of that length is made.
        let e = SweepSpec::parse(
            "tasks = [\"hopper\"]\ntrajectories = [1]\nseeds = 100000000000000\nmethods = [\"bicql-gated\"]",
            "s.toml",
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("seeds") && e.contains("10000"), "{e}");
    }

    #[test]
    fn overrides_and_the_evaluation_protocol_reach_the_plan() {
        let s = spec(
            "methods = [\"bicql-gated\", \"valuedice\"]\n[evaluation]\nevery = 1000\nepisodes = 3\n\
             [overrides.sac]\ntotal_steps = 4000\nhidden = [16, 16]\n[overrides.valuedice]\nsteps = 50",
        )
        .unwrap();
        let job = &s.jobs()[3];
        let plan = s.plan(job).unwrap();
        assert_eq!((plan.sac.total_steps, plan.sac.hidden.clone(), plan.sac.eval_every), (4000, vec![16, 16], 1000));
        assert_eq!(plan.sac.seed, job.seed);
        assert_eq!(plan.valuedice.as_ref().map(|v| v.steps), Some(50));
        assert!(plan.bc.is_none() && plan.dac.is_none());
        assert_eq!(plan.setting(), "gated", "the preset's fields are untouched");
    }

    #[test]
    fn sac_on_the_true_reward_is_a_method_run_in_the_first_presets_job() {
        let s = spec("methods = [\"bicql-gated\", \"bicql-paper\", \"sac-true-reward\"]").unwrap();
        let jobs = s.jobs();
        let (gated, paper) = (&jobs[0], &jobs[1]);
        assert!(gated.true_reward && !paper.true_reward, "one control per cell and seed");
        let plan = s.plan(gated).unwrap();
        assert!(plan.true_reward_control && plan.stages().contains(&crate::pipeline::Stage::TrueReward));
        assert!(!s.plan(paper).unwrap().true_reward_control);
        // The control adds to job.json only when it runs: earlier sweeps' records compare equal.
        let plain = spec("methods = [\"bicql-gated\"]").unwrap();
        let record = serde_json::to_string(&JobRecord::of(&plain.plan(&plain.jobs()[0]).unwrap())).unwrap();
        assert!(!record.contains("true_reward_control"), "{record}");
    }

    #[test]
    fn the_reward_peers_are_methods_with_their_own_overrides() {
        let s = spec(
            "methods = [\"bicql-gated\", \"iqlearn\", \"csil\"]\n\
             [overrides.iqlearn]\nsteps = 40\n[overrides.csil]\nsteps = 30",
        )
        .unwrap();
        let job = &s.jobs()[0];
        assert!(job.iqlearn && job.csil && !job.bc && !job.dac);
        let plan = s.plan(job).unwrap();
        assert_eq!(plan.iqlearn.as_ref().map(|c| (c.steps, c.seed)), Some((40, job.seed)));
        assert_eq!(plan.csil.as_ref().map(|c| (c.steps, c.seed)), Some((30, job.seed)));
        let e = spec("methods = [\"bicql-gated\", \"csil\"]\n[overrides.csil]\nno_such_field = 1").unwrap_err();
        assert!(e.to_string().contains("overrides.csil"), "{e}");
    }

    #[test]
    fn the_array_script_runs_one_job_per_index_with_the_tasks_cpus() {
        let dir = SweepDir::new(Path::new("/sweeps/my sweep"));
        let options = SlurmOptions {
            cpus_per_task: 2,
            time: "01:00:00".into(),
            partition: Some("cpu".into()),
            account: None,
            exe: PathBuf::from("/opt/bicql"),
        };
        let s = slurm_script(&dir, "t", &["a-seed0".into(), "b-seed1".into()], &options);
        for line in [
            "#SBATCH --array=0-1\n",
            "#SBATCH --cpus-per-task=2\n",
            "#SBATCH --time=01:00:00\n",
            "#SBATCH --partition=cpu\n",
            "#SBATCH --output=/sweeps/my sweep/logs/slurm-%A_%a.out\n",
            "  b-seed1\n",
            "exec /opt/bicql --threads \"${SLURM_CPUS_PER_TASK:-1}\" sweep run-job '/sweeps/my sweep' \"${ids[$SLURM_ARRAY_TASK_ID]}\"",
        ] {
            assert!(s.contains(line), "{line:?} not in\n{s}");
        }
        assert!(!s.contains("--account"));
    }

    #[test]
    fn a_spec_may_add_methods_to_a_started_job_but_not_change_or_drop_one() {
        let root = std::env::temp_dir().join(format!("bicql-sweep-record-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        let dir = SweepDir::new(&root);
        let first = spec("methods = [\"bicql-gated\", \"bc\"]").unwrap();
        let job = first.jobs().remove(0);
        let plan = first.plan(&job).unwrap();
        std::fs::create_dir_all(dir.job(&job.id)).unwrap();
        assert_eq!(check_record(&dir, &job, &plan, true).unwrap(), Record::New);
        assert_eq!(check_record(&dir, &job, &plan, false).unwrap(), Record::Same);

        // The same job with two baselines and the control added.
        let more = spec("methods = [\"bicql-gated\", \"bc\", \"valuedice\", \"dac\", \"sac-true-reward\"]").unwrap();
        let job_more = more.jobs().remove(0);
        assert_eq!(job_more.id, job.id);
        let plan_more = more.plan(&job_more).unwrap();
        assert_eq!(
            check_record(&dir, &job_more, &plan_more, false).unwrap(),
            Record::Extended(vec!["valuedice".into(), "dac".into(), "sac-true-reward".into()])
        );
        // Dropping a method, or changing a learner, is another configuration.
        let fewer = spec("methods = [\"bicql-gated\"]").unwrap();
        let e = check_record(&dir, &job, &fewer.plan(&fewer.jobs()[0]).unwrap(), false).unwrap_err();
        assert!(matches!(&e, SweepError::Changed { field, .. } if field == "bc"), "{e}");
        let changed = spec("methods = [\"bicql-gated\", \"bc\", \"dac\"]\n[overrides.sac]\ntotal_steps = 7").unwrap();
        let e = check_record(&dir, &job, &changed.plan(&changed.jobs()[0]).unwrap(), false).unwrap_err();
        assert!(matches!(&e, SweepError::Changed { field, .. } if field == "sac"), "{e}");

        // prepare() refuses a changed job before it touches any folder, and extends the others.
        std::fs::write(dir.job(&job.id).join("result.json"), b"{}").unwrap();
        assert!(prepare(&dir, &changed, "").is_err());
        assert!(dir.job(&job.id).join("result.json").exists() && !dir.spec().exists());
        let prepared = prepare(&dir, &more, "spec").unwrap();
        assert_eq!(
            prepared.extended,
            vec![(job.id.clone(), vec!["valuedice".into(), "dac".into(), "sac-true-reward".into()])]
        );
        assert!(!dir.job(&job.id).join("result.json").exists());
        assert!(dir.job(&job.id).join("result.previous.json").exists());
        assert_eq!(check_record(&dir, &job_more, &plan_more, false).unwrap(), Record::Same);
        std::fs::remove_dir_all(&root).unwrap();
    }

    #[test]
    fn a_finished_run_folder_moved_in_as_a_job_runs_again_for_the_specs_methods() {
        let root = std::env::temp_dir().join(format!("bicql-sweep-moved-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        let dir = SweepDir::new(&root);
        let spec = spec("methods = [\"bicql-gated\", \"bc\", \"valuedice\", \"dac\"]").unwrap();
        let [moved, fresh] = [0, 1].map(|i| spec.jobs().remove(i));
        // `moved`: a finished `bicql run` folder (result.json, no job.json); `fresh`: a new job.
        std::fs::create_dir_all(dir.job(&moved.id)).unwrap();
        std::fs::write(dir.job(&moved.id).join("result.json"), b"{}").unwrap();
        let prepared = prepare(&dir, &spec, "spec").unwrap();
        assert_eq!(prepared.extended, vec![(moved.id.clone(), vec!["bc".into(), "valuedice".into(), "dac".into()])]);
        assert!(!dir.job(&moved.id).join("result.json").exists());
        assert!(dir.job(&moved.id).join("result.previous.json").exists());
        assert_eq!(check_record(&dir, &moved, &spec.plan(&moved).unwrap(), false).unwrap(), Record::Same);
        assert!(!dir.job(&fresh.id).join("job.json").exists());
        // Started again, nothing more is set aside.
        assert!(prepare(&dir, &spec, "spec").unwrap().extended.is_empty());
        std::fs::remove_dir_all(&root).unwrap();
    }
}
