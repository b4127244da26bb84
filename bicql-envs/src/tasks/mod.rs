//! The four Gymnasium v4 locomotion tasks on the project's own MJCF models.
//!
//! One file per task holds what docs/gymnasium-v4-spec.md tabulates for it: the model, frame skip, reset
//! noise, observation, reward terms and health rules, as a `Rules` value. The stepping
//! itself, the same for all four, is [`LocomotionEnv`]: set `ctrl` to the action (unclipped,
//! as Gymnasium does), `frame_skip` × `mj_step`, then observe and score the new state.
//! Every floating-point operation is in Gymnasium's order, so rewards and observations match
//! it bit for bit (see `tests/conformance.rs`).

mod ant;
mod half_cheetah;
mod hopper;
mod numpy;
mod walker2d;

use crate::env::{BoxSpace, Env, EnvError, EnvSpec, Info, Step};
use crate::sim::{Data, Model};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};
use std::sync::Arc;

/// One of the four locomotion tasks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Task {
    /// HalfCheetah-v4: a planar cheetah runs forward; episodes end only by truncation.
    HalfCheetah,
    /// Hopper-v4: a planar one-legged hopper hops forward; by default the episode terminates
    /// when it leaves the healthy set (falls).
    Hopper,
    /// Walker2d-v4: a planar biped walks forward; by default the episode terminates when it
    /// falls.
    Walker2d,
    /// Ant-v4: a four-legged robot walks in 3-D, rewarded along x; by default the episode
    /// terminates when the torso leaves the healthy height band or the state is not finite.
    Ant,
}

/// Parameters of a task: Gymnasium v4's constructor arguments plus the episode limit.
/// [`Task::default_config`] gives Gymnasium's defaults; fields a task does not use are ignored.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TaskConfig {
    /// Weight of the forward velocity term.
    pub forward_reward_weight: f64,
    /// Weight of the control cost Σ a².
    pub ctrl_cost_weight: f64,
    /// Reward for every step alive (Hopper, Walker2d, Ant).
    pub healthy_reward: f64,
    /// End the episode when the state leaves the healthy set.
    pub terminate_when_unhealthy: bool,
    /// Allowed torso height (Hopper and Walker2d strict, Ant inclusive).
    pub healthy_z_range: (f64, f64),
    /// Allowed torso pitch (Hopper, Walker2d).
    pub healthy_angle_range: (f64, f64),
    /// Allowed range of every other state entry (Hopper).
    pub healthy_state_range: (f64, f64),
    /// Half-width (uniform) or standard deviation (Gaussian) of the reset noise.
    pub reset_noise_scale: f64,
    /// Leave the root x (and Ant's y) position out of the observation.
    pub exclude_current_positions_from_observation: bool,
    /// Ant: append clipped contact forces to the observation and subtract a contact cost.
    pub use_contact_forces: bool,
    /// Ant: weight of the contact cost.
    pub contact_cost_weight: f64,
    /// Truncate episodes after this many steps (Gymnasium's TimeLimit: 1000).
    pub max_episode_steps: usize,
}

/// qpos/qvel/ctrl sizes a model must have to fit a task.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Sizes {
    pub nq: usize,
    pub nv: usize,
    pub nu: usize,
}

/// The distribution of the reset noise added to `qvel`.
#[derive(Debug, Clone, Copy)]
pub(crate) enum Noise {
    /// U(−s, s), as for qpos.
    Uniform,
    /// s · N(0, 1).
    Gaussian,
}

/// Where forward progress is measured.
#[derive(Debug, Clone, Copy)]
pub(crate) enum Progress {
    /// `qpos[0]` (the planar root's x slide).
    RootX,
    /// `xpos` of the body named "torso", x and y.
    TorsoXpos,
}

/// The observation of the planar tasks: `[qpos[1:], qvel]` (all of qpos when positions are
/// included), with qvel clipped to `±clip` when given (Hopper and Walker2d clip at 10).
pub(crate) fn planar_observation(cfg: &TaskConfig, data: &Data, qvel_clip: Option<f64>, obs: &mut Vec<f64>) {
    let skip = usize::from(cfg.exclude_current_positions_from_observation);
    obs.extend_from_slice(&data.qpos()[skip..]);
    match qvel_clip {
        Some(c) => obs.extend(data.qvel().iter().map(|&v| numpy::clip(v, -c, c))),
        None => obs.extend_from_slice(data.qvel()),
    }
}

/// The size of [`planar_observation`].
pub(crate) fn planar_observation_dim(cfg: &TaskConfig, sizes: Sizes) -> usize {
    sizes.nq + sizes.nv - usize::from(cfg.exclude_current_positions_from_observation)
}

/// The positions before and after a step, and the step's duration.
pub(crate) struct Motion {
    pub before: [f64; 2],
    pub after: [f64; 2],
    pub dt: f64,
}

/// What a task makes of the state after a step.
pub(crate) struct Outcome {
    pub reward: f64,
    pub terminated: bool,
    pub info: Info,
}

/// Everything that distinguishes one task from another.
pub(crate) struct Rules {
    pub gym_id: &'static str,
    pub mjcf: &'static str,
    pub frame_skip: usize,
    pub sizes: Sizes,
    pub qvel_noise: Noise,
    pub progress: Progress,
    pub default_config: fn() -> TaskConfig,
    pub observation_dim: fn(&TaskConfig) -> usize,
    pub observe: fn(&TaskConfig, &Data, &mut Vec<f64>),
    pub outcome: fn(&TaskConfig, &Data, &[f64], &Motion) -> Outcome,
}

impl Task {
    /// All tasks, in the order the paper lists them.
    pub const ALL: [Task; 4] = [Task::HalfCheetah, Task::Hopper, Task::Walker2d, Task::Ant];

    fn rules(self) -> &'static Rules {
        match self {
            Task::HalfCheetah => &half_cheetah::RULES,
            Task::Hopper => &hopper::RULES,
            Task::Walker2d => &walker2d::RULES,
            Task::Ant => &ant::RULES,
        }
    }

    /// The short name used on the command line and in files: `halfcheetah`, `hopper`, ...
    pub fn name(self) -> &'static str {
        match self {
            Task::HalfCheetah => "halfcheetah",
            Task::Hopper => "hopper",
            Task::Walker2d => "walker2d",
            Task::Ant => "ant",
        }
    }

    /// Gymnasium's id of the task reproduced, e.g. `Hopper-v4`.
    pub fn gym_id(self) -> &'static str {
        self.rules().gym_id
    }

    /// The project's MJCF model of the task (embedded; `assets/mjcf/` in the repository).
    pub fn mjcf(self) -> &'static str {
        self.rules().mjcf
    }

    /// MuJoCo steps per env step.
    pub fn frame_skip(self) -> usize {
        self.rules().frame_skip
    }

    /// Gymnasium v4's default parameters.
    pub fn default_config(self) -> TaskConfig {
        (self.rules().default_config)()
    }

    /// Observation size under the default config.
    pub fn observation_dim(self) -> usize {
        (self.rules().observation_dim)(&self.default_config())
    }

    /// Action size.
    pub fn action_dim(self) -> usize {
        self.rules().sizes.nu
    }

    /// Whether a file made for the task named `name` (its `task` field) may be used on `self`:
    /// `Err` says what it names instead, or that no task has that name, and what to pass. Sizes
    /// alone cannot tell: HalfCheetah and Walker2d both have 17 observations and 6 actions.
    ///
    /// ```
    /// use bicql_envs::Task;
    /// assert!(Task::Hopper.check_named("Hopper-v4").is_ok());
    /// let err = Task::HalfCheetah.check_named("walker2d").unwrap_err();
    /// assert!(err.contains("Walker2d-v4, not HalfCheetah-v4"), "{err}");
    /// ```
    pub fn check_named(self, name: &str) -> Result<(), String> {
        match name.parse::<Task>() {
            Ok(named) if named == self => Ok(()),
            Ok(named) => Err(format!(
                "is {}, not {}; pass --task {} or one made for {}",
                named.gym_id(),
                self.gym_id(),
                named.name(),
                self.name()
            )),
            Err(e) => Err(format!("{name:?}: {e}")),
        }
    }

    /// The task on its embedded model, with Gymnasium's defaults.
    pub fn make(self) -> Result<LocomotionEnv, EnvError> {
        self.make_with(self.default_config())
    }

    /// The task on its embedded model, with `config`.
    pub fn make_with(self, config: TaskConfig) -> Result<LocomotionEnv, EnvError> {
        let model = Arc::new(Model::from_xml_str(self.mjcf())?);
        LocomotionEnv::new(self, model, config)
    }

    /// The task on a user's model (a variant of the MJCF, e.g. other masses or friction).
    /// The model must have the task's qpos, qvel and actuator sizes (and, for Ant, a body
    /// called `torso`).
    pub fn make_on_model(self, model: Arc<Model>, config: TaskConfig) -> Result<LocomotionEnv, EnvError> {
        LocomotionEnv::new(self, model, config)
    }
}

impl std::fmt::Display for Task {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Task {
    type Err = EnvError;

    /// Accepts the short name (`hopper`), Gymnasium's id (`Hopper-v4`) and common spellings
    /// (`half_cheetah`, `HalfCheetah`), case-insensitively.
    fn from_str(s: &str) -> Result<Task, EnvError> {
        let key: String = s.to_ascii_lowercase().chars().filter(|c| c.is_ascii_alphanumeric()).collect();
        let key = key.strip_suffix("v4").unwrap_or(&key);
        match key {
            "halfcheetah" | "cheetah" => Ok(Task::HalfCheetah),
            "hopper" => Ok(Task::Hopper),
            "walker2d" | "walker" => Ok(Task::Walker2d),
            "ant" => Ok(Task::Ant),
            _ => Err(EnvError::UnknownTask(s.to_string())),
        }
    }
}

impl TaskConfig {
    fn validate(&self) -> Result<(), EnvError> {
        let weights = [
            ("forward_reward_weight", self.forward_reward_weight),
            ("ctrl_cost_weight", self.ctrl_cost_weight),
            ("healthy_reward", self.healthy_reward),
            ("reset_noise_scale", self.reset_noise_scale),
            ("contact_cost_weight", self.contact_cost_weight),
        ];
        for (name, value) in weights {
            if !value.is_finite() {
                return Err(EnvError::InvalidConfig(format!("{name} is {value}; it must be a finite number")));
            }
        }
        if self.reset_noise_scale < 0.0 {
            return Err(EnvError::InvalidConfig(format!(
                "reset_noise_scale is {}; it must be ≥ 0",
                self.reset_noise_scale
            )));
        }
        for (name, (lo, hi)) in [
            ("healthy_z_range", self.healthy_z_range),
            ("healthy_angle_range", self.healthy_angle_range),
            ("healthy_state_range", self.healthy_state_range),
        ] {
            if lo.is_nan() || hi.is_nan() || lo > hi {
                return Err(EnvError::InvalidConfig(format!(
                    "{name} is ({lo}, {hi}); it must be (low, high), low ≤ high"
                )));
            }
        }
        if self.max_episode_steps == 0 {
            return Err(EnvError::InvalidConfig("max_episode_steps must be at least 1".into()));
        }
        Ok(())
    }
}

/// Why a [`LocomotionEnv`] cannot step right now.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
enum Phase {
    NeverReset,
    Running,
    Terminated,
    Truncated,
    /// The simulation blew up or MuJoCo raised an error mid-step.
    Failed,
}

/// A locomotion task on a MuJoCo model, with Gymnasium v4's semantics.
pub struct LocomotionEnv {
    task: Task,
    config: TaskConfig,
    data: Data,
    spec: EnvSpec,
    /// Body id of the torso, whose xpos Ant's reward uses.
    torso: usize,
    rng: ChaCha8Rng,
    elapsed_steps: usize,
    phase: Phase,
    /// Whether steps must fill `cfrc_ext` (Ant with contact forces).
    needs_contact_forces: bool,
    /// Where progress was measured at the end of the last step or reset: the next step's
    /// "before" (for Ant the lagged xpos, which cannot be recomputed from the state).
    last_position: [f64; 2],
}

/// Everything that determines how a [`LocomotionEnv`] goes on from here: the simulator state
/// (with the solver's warm start), the episode's progress and the reset-noise stream. Restoring
/// it continues bit for bit as the original env would.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EnvSnapshot {
    /// The task the snapshot was taken of; it restores only into an env of that task.
    pub task: Task,
    /// Joint positions (`nq`).
    pub qpos: Vec<f64>,
    /// Joint velocities (`nv`).
    pub qvel: Vec<f64>,
    /// Actuator activations (`na`; empty for the shipped models, whose actuators are plain
    /// motors).
    pub act: Vec<f64>,
    /// Controls (`nu`): the last action applied, zeros right after a reset.
    pub ctrl: Vec<f64>,
    /// The constraint solver's warm start: the previous step's accelerations (`nv`).
    pub qacc_warmstart: Vec<f64>,
    /// Simulated time in seconds.
    pub time: f64,
    /// Steps taken in the current episode.
    pub elapsed_steps: usize,
    /// Where forward progress was last measured (root x, or Ant's torso x and y): the next
    /// step's "before".
    pub last_position: [f64; 2],
    phase: Phase,
    rng: ChaCha8Rng,
}

impl std::fmt::Debug for LocomotionEnv {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LocomotionEnv")
            .field("task", &self.task)
            .field("elapsed_steps", &self.elapsed_steps)
            .field("phase", &self.phase)
            .finish()
    }
}

impl LocomotionEnv {
    fn new(task: Task, model: Arc<Model>, config: TaskConfig) -> Result<LocomotionEnv, EnvError> {
        config.validate()?;
        let rules = task.rules();
        let mismatch =
            |what, expected, got| EnvError::ModelMismatch { task: task.gym_id().into(), what, expected, got };
        let sizes = rules.sizes;
        if model.nq() != sizes.nq {
            return Err(mismatch("nq", sizes.nq, model.nq()));
        }
        if model.nv() != sizes.nv {
            return Err(mismatch("nv", sizes.nv, model.nv()));
        }
        if model.nu() != sizes.nu {
            return Err(mismatch("nu (actuators)", sizes.nu, model.nu()));
        }
        let torso = model.body_id("torso").ok_or_else(|| EnvError::ModelLacks {
            task: task.gym_id().into(),
            what: "no body is named \"torso\"".into(),
        })?;
        let ctrlrange = model.actuator_ctrlrange();
        let action_space =
            BoxSpace { low: ctrlrange.iter().map(|r| r[0]).collect(), high: ctrlrange.iter().map(|r| r[1]).collect() };
        let spec = EnvSpec {
            id: task.gym_id().to_string(),
            observation_space: BoxSpace::unbounded((rules.observation_dim)(&config)),
            action_space,
            max_episode_steps: config.max_episode_steps,
            dt: model.timestep() * rules.frame_skip as f64,
        };
        let needs_contact_forces = matches!(task, Task::Ant) && config.use_contact_forces;
        Ok(LocomotionEnv {
            task,
            config,
            data: Data::new(model)?,
            spec,
            torso,
            rng: ChaCha8Rng::seed_from_u64(0),
            elapsed_steps: 0,
            phase: Phase::NeverReset,
            needs_contact_forces,
            last_position: [0.0; 2],
        })
    }

    /// The task.
    pub fn task(&self) -> Task {
        self.task
    }

    /// The parameters in force.
    pub fn config(&self) -> &TaskConfig {
        &self.config
    }

    /// The simulator state (read-only: write it through [`LocomotionEnv::reset_to_state`]).
    pub fn data(&self) -> &Data {
        &self.data
    }

    /// Steps taken in the current episode.
    pub fn elapsed_steps(&self) -> usize {
        self.elapsed_steps
    }

    /// Starts an episode from a given state instead of a random one, as Gymnasium's
    /// `reset()` followed by `set_state(qpos, qvel)` does: `mj_resetData`, write the state,
    /// `mj_forward`. Returns the observation.
    pub fn reset_to_state(&mut self, qpos: &[f64], qvel: &[f64]) -> Result<Vec<f64>, EnvError> {
        let (nq, nv) = (self.data.model().nq(), self.data.model().nv());
        if qpos.len() != nq {
            return Err(EnvError::StateShape { what: "qpos", expected: nq, got: qpos.len() });
        }
        if qvel.len() != nv {
            return Err(EnvError::StateShape { what: "qvel", expected: nv, got: qvel.len() });
        }
        self.phase = Phase::Failed;
        self.data.reset()?;
        self.data.set_state(qpos, qvel)?;
        // With contact forces observed, the reset observation holds zeros for them, as in
        // Gymnasium: mj_forward does not run mj_rnePostConstraint.
        self.data.forward()?;
        self.elapsed_steps = 0;
        self.phase = Phase::Running;
        self.last_position = self.position();
        Ok(self.observation())
    }

    /// A snapshot of everything the env's future depends on (see [`EnvSnapshot`]).
    pub fn snapshot(&self) -> EnvSnapshot {
        EnvSnapshot {
            task: self.task,
            qpos: self.data.qpos().to_vec(),
            qvel: self.data.qvel().to_vec(),
            act: self.data.act().to_vec(),
            ctrl: self.data.ctrl().to_vec(),
            qacc_warmstart: self.data.qacc_warmstart().to_vec(),
            time: self.data.time(),
            elapsed_steps: self.elapsed_steps,
            last_position: self.last_position,
            phase: self.phase,
            rng: self.rng.clone(),
        }
    }

    /// Puts the env back to `snapshot` (taken from an env of the same task and model).
    pub fn restore(&mut self, snapshot: &EnvSnapshot) -> Result<(), EnvError> {
        if snapshot.task != self.task {
            return Err(EnvError::InvalidConfig(format!(
                "a snapshot of {} cannot be restored into {}",
                snapshot.task.gym_id(),
                self.task.gym_id()
            )));
        }
        let model = self.data.model().clone();
        for (what, got, expected) in [
            ("qpos", snapshot.qpos.len(), model.nq()),
            ("qvel", snapshot.qvel.len(), model.nv()),
            ("act", snapshot.act.len(), model.na()),
            ("ctrl", snapshot.ctrl.len(), model.nu()),
            ("qacc_warmstart", snapshot.qacc_warmstart.len(), model.nv()),
        ] {
            if got != expected {
                return Err(EnvError::StateShape { what, expected, got });
            }
        }
        self.phase = Phase::Failed;
        self.data.reset()?;
        let write = |data: &mut Data| {
            data.qpos_mut().copy_from_slice(&snapshot.qpos);
            data.qvel_mut().copy_from_slice(&snapshot.qvel);
            data.act_mut().copy_from_slice(&snapshot.act);
            data.ctrl_mut().copy_from_slice(&snapshot.ctrl);
            data.qacc_warmstart_mut().copy_from_slice(&snapshot.qacc_warmstart);
            data.set_time(snapshot.time);
        };
        write(&mut self.data);
        // Derived quantities (positions, contacts) for readers of data(); then the state again,
        // exactly, because mj_forward re-normalises quaternions (an ulp can move).
        self.data.forward()?;
        write(&mut self.data);
        self.elapsed_steps = snapshot.elapsed_steps;
        self.last_position = snapshot.last_position;
        self.rng = snapshot.rng.clone();
        self.phase = snapshot.phase;
        Ok(())
    }

    /// The observation of the current state.
    pub fn current_observation(&self) -> Vec<f64> {
        self.observation()
    }

    fn observation(&self) -> Vec<f64> {
        let mut obs = Vec::with_capacity(self.spec.observation_space.dim());
        (self.task.rules().observe)(&self.config, &self.data, &mut obs);
        obs
    }

    fn position(&self) -> [f64; 2] {
        match self.task.rules().progress {
            Progress::RootX => [self.data.qpos()[0], 0.0],
            Progress::TorsoXpos => {
                let p = self.data.xpos()[self.torso];
                [p[0], p[1]]
            }
        }
    }

    fn check_action(&self, action: &[f64]) -> Result<(), EnvError> {
        let expected = self.spec.action_space.dim();
        if action.len() != expected {
            return Err(EnvError::ActionShape { env: self.spec.id.clone(), expected, got: action.len() });
        }
        if let Some((index, &value)) = action.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(EnvError::NonFiniteAction { index, value });
        }
        Ok(())
    }
}

impl Env for LocomotionEnv {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    /// qpos = qpos0 + U(−s, s), then qvel = U(−s, s) (Hopper, Walker2d) or s·N(0, 1)
    /// (HalfCheetah, Ant), drawn in that order from a ChaCha8 stream.
    fn reset(&mut self, seed: Option<u64>) -> Result<Vec<f64>, EnvError> {
        if let Some(seed) = seed {
            self.rng = ChaCha8Rng::seed_from_u64(seed);
        }
        let s = self.config.reset_noise_scale;
        let model = self.data.model().clone();
        let qpos: Vec<f64> = model.qpos0().iter().map(|&q| q + uniform(&mut self.rng, -s, s)).collect();
        let qvel: Vec<f64> = match self.task.rules().qvel_noise {
            Noise::Uniform => (0..model.nv()).map(|_| uniform(&mut self.rng, -s, s)).collect(),
            Noise::Gaussian => (0..model.nv()).map(|_| s * self.rng.sample::<f64, _>(StandardNormal)).collect(),
        };
        self.reset_to_state(&qpos, &qvel)
    }

    fn step(&mut self, action: &[f64]) -> Result<Step, EnvError> {
        let reason = match self.phase {
            Phase::Running => None,
            Phase::NeverReset => Some("before the first reset()"),
            Phase::Terminated => Some("after the episode terminated"),
            Phase::Truncated => Some("after the episode was truncated"),
            Phase::Failed => Some("after a failed step"),
        };
        if let Some(reason) = reason {
            return Err(EnvError::NeedsReset { env: self.spec.id.clone(), reason });
        }
        self.check_action(action)?;
        let rules = self.task.rules();
        let before = self.last_position;
        self.data.ctrl_mut().copy_from_slice(action);
        let stepped = if self.needs_contact_forces {
            self.data.step_with_contact_forces(rules.frame_skip)
        } else {
            self.data.step(rules.frame_skip)
        };
        if let Err(e) = stepped {
            self.phase = Phase::Failed;
            return Err(e.into());
        }
        let motion = Motion { before, after: self.position(), dt: self.spec.dt };
        self.last_position = motion.after;
        let outcome = (rules.outcome)(&self.config, &self.data, action, &motion);
        self.elapsed_steps += 1;
        let truncated = self.elapsed_steps >= self.config.max_episode_steps;
        self.phase = if outcome.terminated {
            Phase::Terminated
        } else if truncated {
            Phase::Truncated
        } else {
            Phase::Running
        };
        Ok(Step {
            obs: self.observation(),
            reward: outcome.reward,
            terminated: outcome.terminated,
            truncated,
            info: outcome.info,
        })
    }
}

/// `numpy.random.Generator.uniform(low, high)`'s formula, `low + (high − low) · u` with
/// u ∈ [0, 1); unlike `gen_range` it also takes `low == high` (zero noise).
fn uniform(rng: &mut ChaCha8Rng, low: f64, high: f64) -> f64 {
    low + (high - low) * rng.gen::<f64>()
}
