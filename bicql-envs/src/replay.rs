//! Replays recorded Gymnasium transitions and measures how far this crate's tasks deviate.
//!
//! A recording is the JSON written by `tests/fixtures/tools/gym_fixtures.py`:
//! `{ env, timestep, frame_skip, nq, nv, nu, episodes: [ { qpos0, qvel0, obs0,
//! steps: [ { qpos, qvel, action, next_qpos, next_qvel, obs, reward, terminated, truncated,
//! info } ] } ] }`. Two checks are made:
//!
//! * **trajectory**: each episode starts from its recorded `qpos0`/`qvel0` and is driven by
//!   the recorded actions; every observation, reward, info term, next state and flag is
//!   compared. This is bit-exact when the model and the task code are right.
//! * **one step**: from every recorded state `(qpos, qvel)`, one step with the recorded
//!   action, comparing the next state. It localises a model error to a step, but is not
//!   always bit-exact when contacts are active, because the solver's warm start (the previous
//!   step's accelerations) is not in the records.

use crate::env::{Env, EnvError};
use crate::tasks::{LocomotionEnv, Task};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;
use thiserror::Error;

/// A recording of Gymnasium transitions.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Recording {
    /// Gymnasium's env id, e.g. `Hopper-v4`.
    pub env: String,
    /// The Gymnasium version that recorded it, if noted.
    #[serde(default)]
    pub gymnasium: Option<String>,
    /// The MuJoCo (Python bindings) version that recorded it, if noted.
    #[serde(default)]
    pub mujoco: Option<String>,
    /// The model's `opt.timestep` in seconds; must equal the env's.
    pub timestep: f64,
    /// MuJoCo steps per env step; must equal the task's.
    pub frame_skip: usize,
    /// Size of qpos; every qpos vector must have it.
    pub nq: usize,
    /// Size of qvel; every qvel vector must have it.
    pub nv: usize,
    /// Number of actuators; every action must have it.
    pub nu: usize,
    /// The recorded episodes, in order.
    pub episodes: Vec<RecordedEpisode>,
}

/// One recorded episode.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct RecordedEpisode {
    /// The seed Gymnasium's `reset` was given, if noted (the replay starts from `qpos0`/`qvel0`
    /// instead).
    #[serde(default)]
    pub reset_seed: Option<u64>,
    /// qpos right after the reset.
    pub qpos0: Vec<f64>,
    /// qvel right after the reset.
    pub qvel0: Vec<f64>,
    /// The observation `reset` returned.
    pub obs0: Vec<f64>,
    /// The episode's transitions, in order (up to and including the one that ended it).
    pub steps: Vec<RecordedStep>,
}

/// One recorded transition: the state before, the action, and what `env.step` returned.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct RecordedStep {
    /// qpos before the step.
    pub qpos: Vec<f64>,
    /// qvel before the step.
    pub qvel: Vec<f64>,
    /// The action passed to `env.step`.
    pub action: Vec<f64>,
    /// qpos after the step.
    pub next_qpos: Vec<f64>,
    /// qvel after the step.
    pub next_qvel: Vec<f64>,
    /// The observation `env.step` returned.
    pub obs: Vec<f64>,
    /// The reward `env.step` returned.
    pub reward: f64,
    /// Gymnasium's `terminated` flag.
    pub terminated: bool,
    /// Gymnasium's `truncated` flag.
    pub truncated: bool,
    /// The scalar entries of Gymnasium's `info` dict, by name (empty if not recorded).
    #[serde(default)]
    pub info: BTreeMap<String, f64>,
}

/// Why a recording could not be replayed.
#[derive(Debug, Error)]
pub enum ReplayError {
    /// The file could not be read.
    #[error("cannot read {path}")]
    Io {
        /// The file's path.
        path: String,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The file is not JSON of a [`Recording`]'s shape.
    #[error("{path} is not a recording of Gymnasium transitions (JSON as in tests/fixtures/gymnasium-v4)")]
    Parse {
        /// The file's path.
        path: String,
        /// The JSON error.
        source: serde_json::Error,
    },
    /// The recording is inconsistent (a vector of another size than its header declares) or
    /// does not fit the env (task, frame skip, timestep or sizes differ).
    #[error("{path}: {message}")]
    Invalid {
        /// The file's path, or the recording's env id when the replay refused it.
        path: String,
        /// What is wrong.
        message: String,
    },
    /// The env refused a reset or step, or the recording's env id names no task.
    #[error(transparent)]
    Env(#[from] EnvError),
}

/// The largest absolute deviation seen for one quantity, and where.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Deviation {
    /// The largest absolute difference between replayed and recorded values; infinite where one
    /// side is NaN or the lengths differ.
    pub max_abs: f64,
    /// Episode and step index of the largest deviation (`step` is `None` for `obs0`).
    pub episode: usize,
    /// Step index within that episode; `None` when it is in `obs0`.
    pub step: Option<usize>,
    /// How many values were compared.
    pub compared: usize,
}

/// A step where the termination or truncation flag disagreed.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FlagMismatch {
    /// Index of the episode in the recording.
    pub episode: usize,
    /// Index of the step within the episode.
    pub step: usize,
    /// Which flag: `terminated` or `truncated`.
    pub flag: &'static str,
    /// The flag as Gymnasium recorded it.
    pub recorded: bool,
    /// The flag as this crate's env returned it.
    pub replayed: bool,
}

/// Everything a replay measured.
#[derive(Debug, Clone, Serialize)]
pub struct ReplayReport {
    /// Gymnasium's env id of the recording, e.g. `Hopper-v4`.
    pub env: String,
    /// Episodes in the recording.
    pub episodes: usize,
    /// Transitions replayed in the trajectory check (an episode's replay stops where the env
    /// ended it).
    pub steps: usize,
    /// Trajectory replay: per quantity (`obs0`, `obs`, `reward`, `next_qpos`, `next_qvel`,
    /// `info.<name>`), the largest deviation.
    pub trajectory: BTreeMap<String, Deviation>,
    /// One-step checks from each recorded state: `next_qpos`, `next_qvel`.
    pub one_step: BTreeMap<String, Deviation>,
    /// Steps where the replayed `terminated` or `truncated` flag differed from the recording.
    pub flag_mismatches: Vec<FlagMismatch>,
    /// Info terms the recording has and the replay does not report (or vice versa).
    pub missing_info: Vec<String>,
}

impl ReplayReport {
    /// The largest deviation over all trajectory quantities.
    pub fn max_trajectory_deviation(&self) -> f64 {
        self.trajectory.values().map(|d| d.max_abs).fold(0.0, f64::max)
    }

    /// The largest deviation of the one-step checks.
    pub fn max_one_step_deviation(&self) -> f64 {
        self.one_step.values().map(|d| d.max_abs).fold(0.0, f64::max)
    }

    /// Whether the trajectory replay matched within `tolerance`, with every flag and info
    /// term matching.
    pub fn trajectory_within(&self, tolerance: f64) -> bool {
        self.max_trajectory_deviation() <= tolerance && self.flag_mismatches.is_empty() && self.missing_info.is_empty()
    }
}

/// Reads a recording from a JSON file.
pub fn load_recording(path: impl AsRef<Path>) -> Result<Recording, ReplayError> {
    let path = path.as_ref();
    let name = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|source| ReplayError::Io { path: name.clone(), source })?;
    let recording: Recording =
        serde_json::from_str(&text).map_err(|source| ReplayError::Parse { path: name.clone(), source })?;
    recording.validate().map_err(|message| ReplayError::Invalid { path: name, message })?;
    Ok(recording)
}

impl Recording {
    /// The task the recording is of, from its env id.
    pub fn task(&self) -> Result<Task, EnvError> {
        self.env.parse()
    }

    /// Checks every vector has the sizes the header declares.
    fn validate(&self) -> Result<(), String> {
        for (e, ep) in self.episodes.iter().enumerate() {
            let check = |what: &str, step: Option<usize>, got: usize, expected: usize| {
                if got == expected {
                    return Ok(());
                }
                let at = step.map_or(String::new(), |s| format!(".steps[{s}]"));
                Err(format!("episodes[{e}]{at}.{what} has {got} values, the header says {expected}"))
            };
            check("qpos0", None, ep.qpos0.len(), self.nq)?;
            check("qvel0", None, ep.qvel0.len(), self.nv)?;
            for (s, st) in ep.steps.iter().enumerate() {
                check("qpos", Some(s), st.qpos.len(), self.nq)?;
                check("qvel", Some(s), st.qvel.len(), self.nv)?;
                check("next_qpos", Some(s), st.next_qpos.len(), self.nq)?;
                check("next_qvel", Some(s), st.next_qvel.len(), self.nv)?;
                check("action", Some(s), st.action.len(), self.nu)?;
                check("obs", Some(s), st.obs.len(), ep.obs0.len())?;
            }
        }
        Ok(())
    }
}

#[derive(Default)]
struct Tracker(BTreeMap<String, Deviation>);

impl Tracker {
    fn compare(&mut self, quantity: &str, episode: usize, step: Option<usize>, replayed: &[f64], recorded: &[f64]) {
        let entry =
            self.0.entry(quantity.to_string()).or_insert(Deviation { max_abs: 0.0, episode, step, compared: 0 });
        entry.compared += recorded.len();
        for (a, b) in replayed.iter().zip(recorded) {
            // Identical values (infinities included) deviate by 0; a NaN on one side only is infinite.
            let d = if a == b || (a.is_nan() && b.is_nan()) { 0.0 } else { (a - b).abs() };
            let d = if d.is_nan() { f64::INFINITY } else { d };
            if d > entry.max_abs {
                *entry = Deviation { max_abs: d, episode, step, compared: entry.compared };
            }
        }
        if replayed.len() != recorded.len() {
            entry.max_abs = f64::INFINITY;
            entry.episode = episode;
            entry.step = step;
        }
    }
}

/// Replays `recording` on `env` (whose task must match it).
pub fn replay(recording: &Recording, env: &mut LocomotionEnv) -> Result<ReplayReport, ReplayError> {
    let task = env.task();
    let invalid = |message: String| ReplayError::Invalid { path: recording.env.clone(), message };
    if recording.task()? != task {
        return Err(invalid(format!("the recording is of {}, the env is {}", recording.env, task.gym_id())));
    }
    if recording.frame_skip != task.frame_skip() {
        return Err(invalid(format!(
            "frame_skip {} in the recording, {} in the task",
            recording.frame_skip,
            task.frame_skip()
        )));
    }
    let model = env.data().model().clone();
    if recording.timestep != model.timestep()
        || (recording.nq, recording.nv, recording.nu) != (model.nq(), model.nv(), model.nu())
    {
        return Err(invalid(format!(
            "the recording's model (timestep {}, nq {}, nv {}, nu {}) is not the env's (timestep {}, nq {}, nv {}, nu {})",
            recording.timestep,
            recording.nq,
            recording.nv,
            recording.nu,
            model.timestep(),
            model.nq(),
            model.nv(),
            model.nu()
        )));
    }

    let mut trajectory = Tracker::default();
    let mut one_step = Tracker::default();
    let mut flag_mismatches = Vec::new();
    let mut missing_info = std::collections::BTreeSet::new();
    let mut steps = 0;
    for (e, episode) in recording.episodes.iter().enumerate() {
        let obs0 = env.reset_to_state(&episode.qpos0, &episode.qvel0)?;
        trajectory.compare("obs0", e, None, &obs0, &episode.obs0);
        for (s, recorded) in episode.steps.iter().enumerate() {
            let step = env.step(&recorded.action)?;
            steps += 1;
            trajectory.compare("obs", e, Some(s), &step.obs, &recorded.obs);
            trajectory.compare("reward", e, Some(s), &[step.reward], &[recorded.reward]);
            trajectory.compare("next_qpos", e, Some(s), env.data().qpos(), &recorded.next_qpos);
            trajectory.compare("next_qvel", e, Some(s), env.data().qvel(), &recorded.next_qvel);
            for (name, &value) in &recorded.info {
                match step.info.get(name) {
                    Some(v) => trajectory.compare(&format!("info.{name}"), e, Some(s), &[v], &[value]),
                    None => {
                        missing_info.insert(format!("{name} (recorded, not reported)"));
                    }
                }
            }
            for (name, _) in step.info.iter() {
                if !recorded.info.is_empty() && !recorded.info.contains_key(name) {
                    missing_info.insert(format!("{name} (reported, not recorded)"));
                }
            }
            for (flag, rec, rep) in [
                ("terminated", recorded.terminated, step.terminated),
                ("truncated", recorded.truncated, step.truncated),
            ] {
                if rec != rep {
                    flag_mismatches.push(FlagMismatch { episode: e, step: s, flag, recorded: rec, replayed: rep });
                }
            }
            if step.done() && s + 1 < episode.steps.len() {
                // The recording goes on where this env ended: that is a flag mismatch
                // already counted; the rest of the episode cannot be replayed.
                break;
            }
        }
    }
    // One-step checks from each recorded state; the state is set with mj_resetData first,
    // so the warm start is zero where Gymnasium's held the previous step's solution.
    for (e, episode) in recording.episodes.iter().enumerate() {
        for (s, recorded) in episode.steps.iter().enumerate() {
            env.reset_to_state(&recorded.qpos, &recorded.qvel)?;
            env.step(&recorded.action)?;
            one_step.compare("next_qpos", e, Some(s), env.data().qpos(), &recorded.next_qpos);
            one_step.compare("next_qvel", e, Some(s), env.data().qvel(), &recorded.next_qvel);
        }
    }
    Ok(ReplayReport {
        env: recording.env.clone(),
        episodes: recording.episodes.len(),
        steps,
        trajectory: trajectory.0,
        one_step: one_step.0,
        flag_mismatches,
        missing_info: missing_info.into_iter().collect(),
    })
}
