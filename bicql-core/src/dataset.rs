//! Offline datasets in D4RL's HDF5 layout, and their generation from the shipped policies.
//!
//! A file holds, for N transitions (row i is transition i, episodes one after another):
//!
//! | dataset | shape | type | meaning |
//! |---|---|---|---|
//! | `observations` | N × obs_dim | f32 | s |
//! | `actions` | N × act_dim | f32 | a |
//! | `rewards` | N | f32 | the task's reward (never used for learning) |
//! | `next_observations` | N × obs_dim | f32 | s' |
//! | `terminals` | N | bool | s' is terminal |
//! | `timeouts` | N | bool | the episode was truncated after this step |
//! | `infos/is_expert` | N | bool | bicql: the transition belongs to D_E (absent: every row is) |
//! | `metadata/bicql` | scalar | string | bicql: JSON [`DatasetMetadata`] (task, policy, seed, returns) |
//!
//! so a D4RL file is read as it is (a file without `infos/is_expert` is all demonstrations,
//! D = D_E) and ours open in h5py. Files are written to a temporary name and renamed.

use crate::eval::EVAL_SEED_BASE;
use crate::nn::MlpTape;
use crate::policy::Policy;
use bicql_envs::{Env, EnvError, Task};
use nalgebra::DMatrix;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::ops::Range;
use std::path::{Path, PathBuf};
use thiserror::Error;

/// Facts about how a dataset was made.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct DatasetMetadata {
    /// Short task name (`hopper`), if known.
    pub task: Option<String>,
    /// `expert`, `mixed`, or where the data came from.
    pub kind: String,
    /// The seed [`generate`] was given; `None` for files from elsewhere.
    pub seed: Option<u64>,
    /// Per episode: which policy made it (`expert`, `medium`, `random`) and its true return.
    pub episodes: Vec<EpisodeInfo>,
    /// Free-form provenance (policy files, command).
    #[serde(default)]
    pub source: serde_json::Value,
}

/// One generated episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeInfo {
    /// The behaviour's name: `expert`, `medium`, `random` (or a name given in
    /// [`Behaviour::Policy`]).
    pub policy: String,
    /// Undiscounted sum of the task's rewards.
    pub episode_return: f64,
    /// Transitions in the episode.
    pub length: usize,
}

/// An offline dataset; row-major f32 arrays, one row per transition.
#[derive(Debug, Clone, PartialEq)]
pub struct Dataset {
    /// Entries per observation (a row of `observations` and `next_observations`).
    pub obs_dim: usize,
    /// Entries per action (a row of `actions`).
    pub act_dim: usize,
    /// The states s, `len() × obs_dim`, row-major.
    pub observations: Vec<f32>,
    /// The actions a, `len() × act_dim`, row-major, as passed to the env.
    pub actions: Vec<f32>,
    /// The task's reward of each transition; kept for reports, never learned from.
    pub rewards: Vec<f32>,
    /// The next states s', `len() × obs_dim`, row-major.
    pub next_observations: Vec<f32>,
    /// s' is terminal (the env terminated): no bootstrapping from it.
    pub terminals: Vec<bool>,
    /// The episode was truncated (timed out) after this transition.
    pub timeouts: Vec<bool>,
    /// Membership in the demonstrations D_E.
    pub is_expert: Vec<bool>,
    /// How the dataset was made (for a file without bicql's metadata, `kind` says it is
    /// external).
    pub metadata: DatasetMetadata,
}

/// `n` transitions of uniform random numbers in [−1, 1] of the given sizes, none terminal, all
/// marked expert: data for benchmarks, whose cost depends only on the sizes.
pub fn random_transitions(obs_dim: usize, act_dim: usize, n: usize, rng: &mut impl rand::Rng) -> Dataset {
    let mut uniform = |k: usize| (0..k).map(|_| rng.gen_range(-1.0f32..1.0)).collect::<Vec<f32>>();
    Dataset {
        obs_dim,
        act_dim,
        observations: uniform(n * obs_dim),
        actions: uniform(n * act_dim),
        rewards: vec![0.0; n],
        next_observations: uniform(n * obs_dim),
        terminals: vec![false; n],
        timeouts: vec![false; n],
        is_expert: vec![true; n],
        metadata: DatasetMetadata { kind: "random (benchmark)".into(), ..DatasetMetadata::default() },
    }
}

/// Why a dataset cannot be read, written or used.
#[derive(Debug, Error)]
pub enum DatasetError {
    /// The file is missing or HDF5 cannot open it.
    #[error("{path} is not a readable HDF5 file: {message}")]
    NotHdf5 {
        /// The file's path.
        path: PathBuf,
        /// HDF5's error, or `no such file`.
        message: String,
    },
    /// One of the file's datasets is missing, has the wrong shape or type, or holds non-finite
    /// numbers.
    #[error("{path}: dataset `{name}` {problem}")]
    Field {
        /// The file's path.
        path: PathBuf,
        /// The HDF5 dataset's name, e.g. `observations` or `infos/is_expert`.
        name: String,
        /// What is wrong with it, as a predicate (`is missing ...`, `has 3 rows, ...`).
        problem: String,
    },
    /// The dataset cannot be used as a whole: no transitions, sizes that do not fit the task,
    /// or no expert transition.
    #[error("{path}: {message}")]
    Invalid {
        /// The file's path.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// The file (or its directory) could not be created or written, or the temporary file not
    /// renamed.
    #[error("cannot write {path}: {message}")]
    Write {
        /// The path being written.
        path: PathBuf,
        /// The HDF5 or I/O error.
        message: String,
    },
    /// An env failed while generating episodes.
    #[error(transparent)]
    Env(#[from] EnvError),
}

impl Dataset {
    /// Transitions held.
    pub fn len(&self) -> usize {
        self.rewards.len()
    }

    /// Whether no transition is held.
    pub fn is_empty(&self) -> bool {
        self.rewards.is_empty()
    }

    /// Row `i` of the observations.
    pub fn obs(&self, i: usize) -> &[f32] {
        &self.observations[i * self.obs_dim..(i + 1) * self.obs_dim]
    }

    /// Row `i` of the actions.
    pub fn action(&self, i: usize) -> &[f32] {
        &self.actions[i * self.act_dim..(i + 1) * self.act_dim]
    }

    /// Row `i` of the next observations.
    pub fn next_obs(&self, i: usize) -> &[f32] {
        &self.next_observations[i * self.obs_dim..(i + 1) * self.obs_dim]
    }

    /// The inputs `[s; a]` of `rows`, one column each (`(obs_dim + act_dim) × rows.len()`): what a
    /// critic or [`crate::reward::RewardModel::evaluate`] takes.
    pub fn state_actions(&self, rows: &[usize]) -> DMatrix<f32> {
        let (o, a) = (self.obs_dim, self.act_dim);
        let mut x = DMatrix::zeros(o + a, rows.len());
        for (j, &i) in rows.iter().enumerate() {
            let mut column = x.column_mut(j);
            column.rows_mut(0, o).copy_from_slice(self.obs(i));
            column.rows_mut(o, a).copy_from_slice(self.action(i));
        }
        x
    }

    /// Indices of the demonstrations D_E.
    pub fn expert_indices(&self) -> Vec<usize> {
        (0..self.len()).filter(|&i| self.is_expert[i]).collect()
    }

    /// The demonstrations D_E for a learner of `task`: their indices, or why this dataset cannot
    /// serve (another task's sizes, no transitions). The baselines (BC, ValueDICE) start here.
    pub fn demonstrations_for(&self, task: Task) -> Result<Vec<usize>, String> {
        let (o, d) = (task.observation_dim(), task.action_dim());
        if self.obs_dim != o || self.act_dim != d {
            return Err(format!(
                "the dataset has {} + {} dims, {} has {o} + {d}",
                self.obs_dim,
                self.act_dim,
                task.gym_id()
            ));
        }
        let rows = self.expert_indices();
        if rows.is_empty() {
            return Err("the dataset holds no transitions".into());
        }
        Ok(rows)
    }

    /// Episodes as row ranges: an episode ends at a terminal or a time-out (or the file's end).
    pub fn episodes(&self) -> Vec<Range<usize>> {
        let mut out = Vec::new();
        let mut start = 0;
        for i in 0..self.len() {
            if self.terminals[i] || self.timeouts[i] || i + 1 == self.len() {
                out.push(start..i + 1);
                start = i + 1;
            }
        }
        out
    }

    /// Checks the dataset fits `task` (observation and action sizes) and holds only finite numbers.
    pub fn check(&self, path: &Path, task: Option<Task>) -> Result<(), DatasetError> {
        let invalid = |message: String| DatasetError::Invalid { path: path.into(), message };
        if self.is_empty() {
            return Err(invalid("it holds no transition".into()));
        }
        if let Some(task) = task {
            if (self.obs_dim, self.act_dim) != (task.observation_dim(), task.action_dim()) {
                return Err(invalid(format!(
                    "observations have {} entries and actions {}, but {} has {} and {}",
                    self.obs_dim,
                    self.act_dim,
                    task.gym_id(),
                    task.observation_dim(),
                    task.action_dim()
                )));
            }
            // HalfCheetah and Walker2d have the same sizes: the metadata's task decides.
            if let Some(name) = &self.metadata.task {
                task.check_named(name)
                    .map_err(|why| invalid(format!("the task of its transitions (metadata's `task`) {why}")))?;
            }
        }
        for (name, values, width) in [
            ("observations", &self.observations, self.obs_dim),
            ("actions", &self.actions, self.act_dim),
            ("rewards", &self.rewards, 1),
            ("next_observations", &self.next_observations, self.obs_dim),
        ] {
            if let Some(k) = values.iter().position(|v| !v.is_finite()) {
                return Err(DatasetError::Field {
                    path: path.into(),
                    name: name.into(),
                    problem: format!(
                        "holds {} at row {}: only finite numbers can be learned from",
                        values[k],
                        k / width
                    ),
                });
            }
        }
        if !self.is_expert.iter().any(|&e| e) {
            return Err(invalid("no transition is marked as expert (infos/is_expert)".into()));
        }
        Ok(())
    }

    /// Writes the dataset as HDF5 in D4RL's layout, atomically (what may stand at `path` is
    /// [`crate::store::atomic_target`]'s).
    pub fn write_hdf5(&self, path: &Path) -> Result<(), DatasetError> {
        let fail = |e: hdf5::Error| DatasetError::Write { path: path.into(), message: e.to_string() };
        let (target, temporary) = crate::store::atomic_target(path)
            .map_err(|e| DatasetError::Write { path: path.into(), message: store_reason(e) })?;
        let result = (|| -> Result<(), hdf5::Error> {
            let file = hdf5::File::create(&temporary)?;
            let n = self.len();
            fn matrix(data: &[f32], rows: usize, width: usize) -> ndarray::ArrayView2<'_, f32> {
                ndarray::ArrayView2::from_shape((rows, width), data).expect("row-major data of n rows")
            }
            file.new_dataset_builder().with_data(matrix(&self.observations, n, self.obs_dim)).create("observations")?;
            file.new_dataset_builder().with_data(matrix(&self.actions, n, self.act_dim)).create("actions")?;
            file.new_dataset_builder().with_data(self.rewards.as_slice()).create("rewards")?;
            file.new_dataset_builder()
                .with_data(matrix(&self.next_observations, n, self.obs_dim))
                .create("next_observations")?;
            file.new_dataset_builder().with_data(self.terminals.as_slice()).create("terminals")?;
            file.new_dataset_builder().with_data(self.timeouts.as_slice()).create("timeouts")?;
            let infos = file.create_group("infos")?;
            infos.new_dataset_builder().with_data(self.is_expert.as_slice()).create("is_expert")?;
            let metadata = file.create_group("metadata")?;
            let json = serde_json::to_string(&self.metadata).expect("metadata serialises");
            let text: hdf5::types::VarLenUnicode = json.parse().expect("JSON has no NUL byte");
            metadata.new_dataset::<hdf5::types::VarLenUnicode>().create("bicql")?.write_scalar(&text)?;
            file.flush()?;
            Ok(())
        })();
        if let Err(e) = result {
            let _ = std::fs::remove_file(&temporary);
            return Err(fail(e));
        }
        std::fs::rename(&temporary, &target).map_err(|e| {
            let _ = std::fs::remove_file(&temporary);
            DatasetError::Write { path: path.into(), message: e.to_string() }
        })
    }

    /// Reads a dataset in D4RL's layout (ours, or D4RL's own files).
    pub fn read_hdf5(path: &Path) -> Result<Dataset, DatasetError> {
        if !path.is_file() {
            return Err(DatasetError::NotHdf5 { path: path.into(), message: "no such file".into() });
        }
        let file =
            hdf5::File::open(path).map_err(|e| DatasetError::NotHdf5 { path: path.into(), message: e.to_string() })?;
        let field = |name: &str, problem: String| DatasetError::Field { path: path.into(), name: name.into(), problem };
        let matrix = |name: &str| -> Result<(Vec<f32>, usize, usize), DatasetError> {
            let ds = file.dataset(name).map_err(|_| field(name, "is missing (a D4RL file has it)".into()))?;
            let shape = ds.shape();
            let (rows, cols) = match shape.as_slice() {
                [r, c] => (*r, *c),
                [r] => (*r, 1),
                other => return Err(field(name, format!("has shape {other:?}, expected N × width"))),
            };
            let data = ds.read_raw::<f32>().map_err(|e| field(name, format!("cannot be read as numbers: {e}")))?;
            Ok((data, rows, cols))
        };
        let flags = |name: &str, n: usize, default: Option<bool>| -> Result<Vec<bool>, DatasetError> {
            let Ok(ds) = file.dataset(name) else {
                return default
                    .map(|d| vec![d; n])
                    .ok_or_else(|| field(name, "is missing (a D4RL file has it)".into()));
            };
            let values = match ds.read_raw::<bool>() {
                Ok(v) => v,
                Err(_) => ds
                    .read_raw::<f32>()
                    .map_err(|e| field(name, format!("is neither booleans nor numbers: {e}")))?
                    .into_iter()
                    .map(|x| x != 0.0)
                    .collect(),
            };
            if values.len() != n {
                return Err(field(name, format!("has {} rows, the observations {n}", values.len())));
            }
            Ok(values)
        };
        let (observations, n, obs_dim) = matrix("observations")?;
        let rows_of = |name: &str| -> Result<(Vec<f32>, usize), DatasetError> {
            let (data, rows, cols) = matrix(name)?;
            if rows != n {
                return Err(field(name, format!("has {rows} rows, the observations {n} (a truncated file?)")));
            }
            Ok((data, cols))
        };
        let (actions, act_dim) = rows_of("actions")?;
        let (rewards, reward_columns) = rows_of("rewards")?;
        if reward_columns != 1 {
            return Err(field(
                "rewards",
                format!("has {reward_columns} columns; it holds one reward per row (shape (N,) or (N, 1))"),
            ));
        }
        let (next_observations, next_dim) = rows_of("next_observations")?;
        if next_dim != obs_dim {
            return Err(field("next_observations", format!("has {next_dim} columns, the observations {obs_dim}")));
        }
        let terminals = flags("terminals", n, None)?;
        let timeouts = flags("timeouts", n, Some(false))?;
        let is_expert = flags("infos/is_expert", n, Some(true))?;
        let metadata = match file.dataset("metadata/bicql") {
            Ok(ds) => {
                let text: hdf5::types::VarLenUnicode =
                    ds.read_scalar().map_err(|e| field("metadata/bicql", format!("cannot be read: {e}")))?;
                serde_json::from_str(text.as_str())
                    .map_err(|e| field("metadata/bicql", format!("is not bicql's JSON: {e}")))?
            }
            Err(_) => DatasetMetadata { kind: "external (D4RL layout)".into(), ..DatasetMetadata::default() },
        };
        Ok(Dataset {
            obs_dim,
            act_dim,
            observations,
            actions,
            rewards,
            next_observations,
            terminals,
            timeouts,
            is_expert,
            metadata,
        })
    }
}

/// Which episodes a generated dataset holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DatasetKind {
    /// `episodes` expert episodes: D = D_E (the GAIL setting).
    Expert,
    /// `episodes` each of random, medium and expert episodes; the expert ones are D_E.
    Mixed,
    /// `episodes` expert episodes (D_E, the same rows as [`DatasetKind::Expert`] with the same
    /// seed) and `episodes` each of three behaviours made without any policy or reward — the
    /// reward audit's scripted sets: uniform random actions, the zero action and a PD hold of
    /// the initial pose ([`crate::audit::Behaviour`]). The non-expert part a contrast can take
    /// its negatives from (`contrast.data_negatives`) when no non-expert data was recorded:
    /// standing, falling limp and flailing, the go-nowhere behaviours an agent settles in.
    Scripted,
}

/// The scripted behaviours of [`DatasetKind::Scripted`] after its expert episodes, with the names
/// their episodes are recorded under (the audit's set names).
static SCRIPTED_BEHAVIOURS: [(&str, crate::audit::Behaviour); 3] = [
    ("random", crate::audit::Behaviour::UniformRandom),
    ("zero-action", crate::audit::Behaviour::ZeroAction),
    ("hold-initial-pose", crate::audit::Behaviour::HoldInitialPose),
];

impl DatasetKind {
    /// The behaviours a dataset of this kind is generated from, in order, each with whether it
    /// belongs to D_E: the expert's always (last for `mixed`, first otherwise, so that the
    /// expert rows of `scripted` are those of `expert` with the same seed). `medium` is needed
    /// for [`DatasetKind::Mixed`] only.
    ///
    /// ```
    /// # use bicql_core::dataset::DatasetKind;
    /// # use bicql_core::policy::Policy;
    /// # use rand::SeedableRng;
    /// let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
    /// let expert = Policy::new("hopper", 11, 3, &[8], &mut rng).unwrap();
    /// assert_eq!(DatasetKind::Scripted.behaviours(&expert, None).unwrap().len(), 4);
    /// assert!(DatasetKind::Mixed.behaviours(&expert, None).is_err());
    /// ```
    pub fn behaviours<'a>(
        self,
        expert: &'a Policy,
        medium: Option<&'a Policy>,
    ) -> Result<Vec<(Behaviour<'a>, bool)>, String> {
        let expert = (Behaviour::Policy { name: "expert", policy: expert }, true);
        Ok(match self {
            DatasetKind::Expert => vec![expert],
            DatasetKind::Mixed => {
                let medium = medium.ok_or("a mixed dataset needs a medium policy")?;
                vec![(Behaviour::Random, false), (Behaviour::Policy { name: "medium", policy: medium }, false), expert]
            }
            DatasetKind::Scripted => std::iter::once(expert)
                .chain(SCRIPTED_BEHAVIOURS.iter().map(|(name, b)| (Behaviour::Audit { name, behaviour: b }, false)))
                .collect(),
        })
    }
}

impl std::str::FromStr for DatasetKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "expert" => Ok(DatasetKind::Expert),
            "mixed" => Ok(DatasetKind::Mixed),
            "scripted" => Ok(DatasetKind::Scripted),
            other => Err(format!("unknown dataset kind {other:?}: expert, mixed or scripted")),
        }
    }
}

/// A policy to generate data with.
pub enum Behaviour<'a> {
    /// Actions sampled from a squashed-Gaussian policy (as D4RL's datasets are).
    Policy {
        /// Recorded as [`EpisodeInfo::policy`], e.g. `expert` or `medium`.
        name: &'a str,
        /// The policy whose actions are sampled (stochastically, not its mean).
        policy: &'a Policy,
    },
    /// Uniform random actions.
    Random,
    /// One of the reward audit's behaviours (scripted ones need no policy), recorded as `name`.
    Audit {
        /// Recorded as [`EpisodeInfo::policy`], e.g. `hold-initial-pose`.
        name: &'a str,
        /// How its actions are chosen, with its own random stream per episode.
        behaviour: &'a crate::audit::Behaviour,
    },
}

/// One episode's transitions.
struct Episode {
    obs: Vec<f32>,
    actions: Vec<f32>,
    rewards: Vec<f32>,
    next_obs: Vec<f32>,
    terminals: Vec<bool>,
    timeouts: Vec<bool>,
    info: EpisodeInfo,
}

fn run_episode(task: Task, behaviour: &Behaviour<'_>, seed: u64) -> Result<Episode, EnvError> {
    let mut env = task.make()?;
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x0da7_a5e7_0000_0000);
    let mut obs = env.reset(Some(seed))?;
    let a_dim = task.action_dim();
    let mut tape = MlpTape::default();
    let mut sample = crate::nn::PolicySample::default();
    let mut ep = Episode {
        obs: vec![],
        actions: vec![],
        rewards: vec![],
        next_obs: vec![],
        terminals: vec![],
        timeouts: vec![],
        info: EpisodeInfo { policy: String::new(), episode_return: 0.0, length: 0 },
    };
    ep.info.policy = match behaviour {
        Behaviour::Policy { name, .. } | Behaviour::Audit { name, .. } => name.to_string(),
        Behaviour::Random => "random".into(),
    };
    let mut actor = None;
    loop {
        let action: Vec<f64> = match behaviour {
            Behaviour::Audit { behaviour, .. } => {
                actor.get_or_insert_with(|| crate::audit::Actor::new(task, behaviour, seed, &env)).act(&obs, &env)
            }
            Behaviour::Policy { policy, .. } => crate::nn::serial(|| {
                let x = DMatrix::from_iterator(obs.len(), 1, obs.iter().map(|&v| v as f32));
                let head = policy.net.forward(&x, &mut tape);
                policy.head.sample(head, &mut rng, &mut sample);
                sample.action.iter().map(|&a| a as f64).collect()
            }),
            Behaviour::Random => (0..a_dim).map(|_| rng.gen_range(-1.0..1.0)).collect(),
        };
        let step = env.step(&action)?;
        ep.obs.extend(obs.iter().map(|&v| v as f32));
        ep.actions.extend(action.iter().map(|&v| v as f32));
        ep.rewards.push(step.reward as f32);
        ep.next_obs.extend(step.obs.iter().map(|&v| v as f32));
        ep.terminals.push(step.terminated);
        ep.timeouts.push(step.truncated && !step.terminated);
        ep.info.episode_return += step.reward;
        ep.info.length += 1;
        if step.done() {
            return Ok(ep);
        }
        obs = step.obs;
    }
}

/// Generates `episodes` episodes of each behaviour in order (episode `i` of behaviour `b`
/// resets with a seed derived from `seed`, `b` and `i`), in parallel; `expert` says which
/// behaviours form D_E. The result does not depend on the thread count.
pub fn generate(
    task: Task,
    behaviours: &[(Behaviour<'_>, bool)],
    episodes: usize,
    seed: u64,
    kind: &str,
) -> Result<Dataset, DatasetError> {
    let jobs: Vec<(usize, usize)> = (0..behaviours.len()).flat_map(|b| (0..episodes).map(move |i| (b, i))).collect();
    let runs: Vec<Episode> = jobs
        .par_iter()
        .map(|&(b, i)| {
            // Seeds far from the evaluation seeds, distinct per behaviour and episode.
            let episode_seed = seed.wrapping_mul(1_000_003).wrapping_add((b * 100_000 + i) as u64) % EVAL_SEED_BASE;
            run_episode(task, &behaviours[b].0, episode_seed)
        })
        .collect::<Result<_, _>>()?;
    let (o, a) = (task.observation_dim(), task.action_dim());
    let mut d = Dataset {
        obs_dim: o,
        act_dim: a,
        observations: vec![],
        actions: vec![],
        rewards: vec![],
        next_observations: vec![],
        terminals: vec![],
        timeouts: vec![],
        is_expert: vec![],
        metadata: DatasetMetadata {
            task: Some(task.name().into()),
            kind: kind.into(),
            seed: Some(seed),
            ..Default::default()
        },
    };
    for (run, &(b, _)) in runs.into_iter().zip(&jobs) {
        let n = run.rewards.len();
        d.observations.extend(run.obs);
        d.actions.extend(run.actions);
        d.rewards.extend(run.rewards);
        d.next_observations.extend(run.next_obs);
        d.terminals.extend(run.terminals);
        d.timeouts.extend(run.timeouts);
        d.is_expert.extend(std::iter::repeat_n(behaviours[b].1, n));
        d.metadata.episodes.push(run.info);
    }
    Ok(d)
}

/// The reason of a [`crate::store::StoreError`], without the path [`DatasetError::Write`] names already.
fn store_reason(e: crate::store::StoreError) -> String {
    match e {
        crate::store::StoreError::Io { source, .. } => source.to_string(),
        other => other.to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn small(task: Task) -> Dataset {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let policy = Policy::new(task.name(), task.observation_dim(), task.action_dim(), &[16], &mut rng).unwrap();
        let behaviours = [(Behaviour::Random, false), (Behaviour::Policy { name: "expert", policy: &policy }, true)];
        generate(task, &behaviours, 2, 5, "mixed").unwrap()
    }

    fn scratch(name: &str) -> PathBuf {
        std::env::temp_dir().join(format!("bicql-dataset-{}-{name}.hdf5", std::process::id()))
    }

    #[test]
    fn generated_data_is_consistent_and_round_trips_through_hdf5() {
        let d = small(Task::Hopper);
        assert_eq!(d.metadata.episodes.len(), 4);
        assert_eq!(d.episodes().len(), 4);
        let lengths: Vec<usize> = d.episodes().iter().map(|r| r.len()).collect();
        assert_eq!(lengths, d.metadata.episodes.iter().map(|e| e.length).collect::<Vec<_>>());
        // Within an episode, s' of one row is s of the next.
        for r in d.episodes() {
            for i in r.start..r.end - 1 {
                assert_eq!(d.next_obs(i), d.obs(i + 1));
            }
            assert!(d.terminals[r.end - 1] || d.timeouts[r.end - 1]);
        }
        let expert_rows = d.expert_indices().len();
        assert_eq!(expert_rows, d.metadata.episodes[2].length + d.metadata.episodes[3].length);
        let path = scratch("roundtrip");
        d.write_hdf5(&path).unwrap();
        let back = Dataset::read_hdf5(&path).unwrap();
        assert_eq!(back, d);
        back.check(&path, Some(Task::Hopper)).unwrap();
        let err = back.check(&path, Some(Task::Ant)).unwrap_err().to_string();
        assert!(err.contains("Ant-v4") && err.contains("11"), "{err}");
        std::fs::remove_file(&path).unwrap();
        // Generation is seeded.
        assert_eq!(small(Task::Hopper), d);
    }

    /// `--kind scripted`: its expert rows are those of the expert-only dataset of the same seed
    /// (the demonstrations every other method of a cell sees), and its scripted episodes do what
    /// they are named for: the pose hold stands for the whole episode with the actions its PD law
    /// gives, the zero action sends the joints nowhere, random actions are spread over the box.
    #[test]
    fn scripted_negatives_keep_the_expert_rows_and_behave_as_named() {
        let task = Task::Hopper;
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let policy = Policy::new(task.name(), task.observation_dim(), task.action_dim(), &[16], &mut rng).unwrap();
        let expert_only =
            generate(task, &DatasetKind::Expert.behaviours(&policy, None).unwrap(), 2, 7, "expert").unwrap();
        let d = generate(task, &DatasetKind::Scripted.behaviours(&policy, None).unwrap(), 2, 7, "scripted").unwrap();
        let expert = d.expert_indices();
        assert_eq!(expert.len(), expert_only.len());
        for (k, &i) in expert.iter().enumerate() {
            assert_eq!(d.obs(i), expert_only.obs(k));
            assert_eq!(d.action(i), expert_only.action(k));
        }
        let names: Vec<&str> = d.metadata.episodes.iter().map(|e| e.policy.as_str()).collect();
        let named: Vec<&str> =
            ["expert", "random", "zero-action", "hold-initial-pose"].iter().flat_map(|&n| [n, n]).collect();
        assert_eq!(names, named, "two episodes of each, the expert's first");
        let rows = d.episodes();
        // The pose hold keeps Hopper up to the time limit; the zero action's actions are all 0.
        for r in &rows[6..8] {
            assert_eq!(r.len(), 1000, "the held pose stands for the whole episode");
            assert!(d.timeouts[r.end - 1]);
        }
        for r in &rows[4..6] {
            assert!(r.clone().all(|i| d.action(i).iter().all(|&a| a == 0.0)));
        }
        let spread: f32 = rows[2..4]
            .iter()
            .flat_map(|r| r.clone())
            .flat_map(|i| d.action(i).to_vec())
            .map(f32::abs)
            .fold(0.0, f32::max);
        assert!(spread > 0.5, "uniform actions reach far into the box: {spread}");
        assert!(!d.is_expert[rows[2].start] && d.is_expert[rows[0].start]);
    }

    #[test]
    fn bad_files_are_clear_errors() {
        let path = scratch("not-hdf5");
        std::fs::write(&path, b"this is not HDF5").unwrap();
        let err = Dataset::read_hdf5(&path).unwrap_err().to_string();
        assert!(err.contains("not a readable HDF5 file") && err.contains("not-hdf5"), "{err}");
        // Truncated: a valid HDF5 prefix only.
        let d = small(Task::Hopper);
        d.write_hdf5(&path).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        std::fs::write(&path, &bytes[..bytes.len() / 2]).unwrap();
        assert!(Dataset::read_hdf5(&path).is_err());
        // NaN in the data.
        let mut bad = d.clone();
        bad.actions[7] = f32::NAN;
        bad.write_hdf5(&path).unwrap();
        let err = Dataset::read_hdf5(&path).unwrap().check(&path, Some(Task::Hopper)).unwrap_err().to_string();
        assert!(err.contains("`actions`") && err.contains("NaN") && err.contains("row 2"), "{err}");
        // Rows that do not agree.
        let file = hdf5::File::create(&path).unwrap();
        file.new_dataset_builder()
            .with_data(ndarray::ArrayView2::from_shape((3, 2), &[0.0f32; 6]).unwrap())
            .create("observations")
            .unwrap();
        file.new_dataset_builder()
            .with_data(ndarray::ArrayView2::from_shape((2, 1), &[0.0f32; 2]).unwrap())
            .create("actions")
            .unwrap();
        drop(file);
        let err = Dataset::read_hdf5(&path).unwrap_err().to_string();
        assert!(err.contains("`actions` has 2 rows"), "{err}");
        // Two rewards per row: a reward is one number per transition.
        let file = hdf5::File::create(&path).unwrap();
        for (name, cols) in [("observations", 2), ("actions", 1), ("rewards", 2), ("next_observations", 2)] {
            let values = vec![0.0f32; 3 * cols];
            file.new_dataset_builder()
                .with_data(ndarray::ArrayView2::from_shape((3, cols), &values).unwrap())
                .create(name)
                .unwrap();
        }
        file.new_dataset_builder().with_data(&[false; 3]).create("terminals").unwrap();
        drop(file);
        let err = Dataset::read_hdf5(&path).unwrap_err().to_string();
        assert!(err.contains("`rewards` has 2 columns"), "{err}");
        std::fs::remove_file(&path).unwrap();
    }
}
