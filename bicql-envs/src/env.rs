//! The environment interface, in Gymnasium's shape: `reset(seed) → obs`,
//! `step(action) → (obs, reward, terminated, truncated, info)`.

use crate::sim::SimError;
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// A box-shaped space: every element lies in `[low[i], high[i]]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BoxSpace {
    /// Lower bound of each element (`-∞` where unbounded).
    pub low: Vec<f64>,
    /// Upper bound of each element (`+∞` where unbounded); as long as `low`.
    pub high: Vec<f64>,
}

impl BoxSpace {
    /// The number of elements.
    pub fn dim(&self) -> usize {
        self.low.len()
    }

    /// A space unbounded in every direction.
    pub fn unbounded(dim: usize) -> BoxSpace {
        BoxSpace { low: vec![f64::NEG_INFINITY; dim], high: vec![f64::INFINITY; dim] }
    }

    /// Whether `x` has the right length and lies inside the box.
    pub fn contains(&self, x: &[f64]) -> bool {
        x.len() == self.dim() && x.iter().zip(&self.low).zip(&self.high).all(|((v, lo), hi)| lo <= v && v <= hi)
    }
}

/// What an environment is: its name, spaces, episode limit and control period.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EnvSpec {
    /// Gymnasium's id of the task this env reproduces, e.g. `Hopper-v4`.
    pub id: String,
    /// Unbounded in every element, as in Gymnasium: only its dimension informs.
    pub observation_space: BoxSpace,
    /// Actions are not clipped by the env; MuJoCo clamps controls to this range internally.
    pub action_space: BoxSpace,
    /// Episodes are truncated after this many steps (Gymnasium's `TimeLimit`).
    pub max_episode_steps: usize,
    /// Seconds of simulated time per env step (`timestep × frame_skip`).
    pub dt: f64,
}

/// The most named quantities a step reports in its [`Info`].
pub const MAX_INFO_TERMS: usize = 10;

/// Named scalars a step reports besides the reward: Gymnasium's `info` dict (reward terms,
/// positions, velocities), without allocation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Info {
    entries: [(&'static str, f64); MAX_INFO_TERMS],
    len: usize,
}

impl Default for Info {
    fn default() -> Self {
        Info { entries: [("", 0.0); MAX_INFO_TERMS], len: 0 }
    }
}

impl Info {
    /// Builds an info from `(name, value)` pairs.
    ///
    /// # Panics
    /// If given more than [`MAX_INFO_TERMS`] pairs (a bug in the task code).
    pub fn from_pairs(pairs: &[(&'static str, f64)]) -> Info {
        assert!(pairs.len() <= MAX_INFO_TERMS, "at most {MAX_INFO_TERMS} info terms");
        let mut info = Info::default();
        info.entries[..pairs.len()].copy_from_slice(pairs);
        info.len = pairs.len();
        info
    }

    /// The value of `name`, if reported.
    pub fn get(&self, name: &str) -> Option<f64> {
        self.iter().find(|(n, _)| *n == name).map(|(_, v)| v)
    }

    /// Replaces the value of `name` (Gymnasium's Ant overwrites `reward_ctrl` this way).
    pub(crate) fn set(&mut self, name: &'static str, value: f64) {
        match self.entries[..self.len].iter_mut().find(|(n, _)| *n == name) {
            Some(entry) => entry.1 = value,
            None => {
                assert!(self.len < MAX_INFO_TERMS, "at most {MAX_INFO_TERMS} info terms");
                self.entries[self.len] = (name, value);
                self.len += 1;
            }
        }
    }

    /// The `(name, value)` pairs in the order Gymnasium reports them.
    pub fn iter(&self) -> impl Iterator<Item = (&'static str, f64)> + '_ {
        self.entries[..self.len].iter().copied()
    }
}

/// The result of one env step.
#[derive(Debug, Clone, PartialEq)]
pub struct Step {
    /// The observation of the state after the step.
    pub obs: Vec<f64>,
    /// The step's reward, Gymnasium v4's: forward (and healthy) reward minus the costs.
    pub reward: f64,
    /// The episode ended in a terminal state (e.g. the hopper fell): no bootstrapping.
    pub terminated: bool,
    /// The episode hit the step limit; the state is not terminal.
    pub truncated: bool,
    /// The task's named quantities for this step: reward terms, positions, velocities.
    pub info: Info,
}

impl Step {
    /// Whether the episode is over (terminated or truncated) and the env needs a reset.
    pub fn done(&self) -> bool {
        self.terminated || self.truncated
    }
}

/// Why a reset or step was refused.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum EnvError {
    /// MuJoCo failed or the simulation blew up; after a failed step the env needs a reset.
    #[error(transparent)]
    Sim(#[from] SimError),
    /// The action's length is not the action space's dimension.
    #[error("action has {got} elements, but {env} takes {expected}")]
    ActionShape {
        /// Gymnasium's id of the env, e.g. `Hopper-v4`.
        env: String,
        /// The action space's dimension.
        expected: usize,
        /// The length of the action given.
        got: usize,
    },
    /// An action element is NaN or infinite.
    #[error("action[{index}] is {value}: actions must be finite numbers")]
    NonFiniteAction {
        /// Position of the first non-finite element.
        index: usize,
        /// Its value (NaN, `inf` or `-inf`).
        value: f64,
    },
    /// `step()` was called outside an episode: before the first reset, after the episode
    /// terminated or was truncated, or after a failed step.
    #[error("{env}: step() called {reason}; call reset() first")]
    NeedsReset {
        /// Gymnasium's id of the env, e.g. `Hopper-v4`.
        env: String,
        /// When it was called, e.g. `after the episode terminated`.
        reason: &'static str,
    },
    /// A model given to [`Task::make_on_model`](crate::Task::make_on_model) has other qpos,
    /// qvel or actuator sizes than the task.
    #[error("the model does not fit {task}: {what} is {got}, the task needs {expected}")]
    ModelMismatch {
        /// Gymnasium's id of the task, e.g. `Ant-v4`.
        task: String,
        /// The size that differs: `nq`, `nv` or `nu (actuators)`.
        what: &'static str,
        /// The task's size.
        expected: usize,
        /// The model's size.
        got: usize,
    },
    /// The model lacks something every task reads: a body named `torso`.
    #[error("the model does not fit {task}: {what}")]
    ModelLacks {
        /// Gymnasium's id of the task, e.g. `Ant-v4`.
        task: String,
        /// What is missing, in words.
        what: String,
    },
    /// A [`TaskConfig`](crate::TaskConfig) value is out of range (a non-finite weight, a
    /// negative noise scale, a range with low > high, a zero episode limit), or a snapshot of
    /// another task was restored; holds the explanation.
    #[error("invalid task configuration: {0}")]
    InvalidConfig(String),
    /// A name that `Task::from_str` does not recognise; holds the name as given.
    #[error("unknown task {0:?}; the tasks are halfcheetah, hopper, walker2d and ant")]
    UnknownTask(String),
    /// A state vector passed to `reset_to_state`, or held by a restored snapshot, has the wrong
    /// length.
    #[error("state vector {what} has {got} elements, expected {expected}")]
    StateShape {
        /// Which vector: `qpos`, `qvel`, `act`, `ctrl` or `qacc_warmstart`.
        what: &'static str,
        /// The model's size of it (`nq`, `nv`, `na` or `nu`).
        expected: usize,
        /// The length given.
        got: usize,
    },
}

/// An environment in Gymnasium's shape. `Send`, so many envs can step in parallel.
///
/// ```
/// use bicql_envs::{Env, Task};
///
/// let mut env = Task::Hopper.make()?;
/// let obs = env.reset(Some(0))?;
/// assert_eq!(obs.len(), env.spec().observation_space.dim());
/// let step = env.step(&[0.1, -0.2, 0.3])?;
/// println!("reward {} (x velocity {:?})", step.reward, step.info.get("x_velocity"));
/// # Ok::<(), bicql_envs::EnvError>(())
/// ```
pub trait Env: Send {
    /// Name, spaces, episode limit.
    fn spec(&self) -> &EnvSpec;
    /// Starts an episode. `Some(seed)` reseeds the env's reset noise; `None` continues its
    /// random stream (an env never seeded behaves as if seeded with 0, so runs repeat).
    fn reset(&mut self, seed: Option<u64>) -> Result<Vec<f64>, EnvError>;
    /// Applies an action for one control period.
    fn step(&mut self, action: &[f64]) -> Result<Step, EnvError>;
}
