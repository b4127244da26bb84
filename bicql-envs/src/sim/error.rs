//! Errors of the simulator layer.

use thiserror::Error;

/// What can go wrong when loading or stepping a MuJoCo model.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum SimError {
    /// The MuJoCo library loaded at run time is not the release the bindings are for.
    #[error(
        "libmujoco at run time is version {found}, but bicql is built for {expected} (MuJoCo 2.2.2); \
         install Debian's libmujoco2.2.2 or point the loader (LD_LIBRARY_PATH) at a 2.2.2 build"
    )]
    Version {
        /// `mj_version()` of the loaded library, e.g. 231 for 2.3.1.
        found: i32,
        /// The release the bindings are for: [`MUJOCO_VERSION`](super::MUJOCO_VERSION), 222.
        expected: i32,
    },
    /// MuJoCo could not parse or compile a model.
    #[error("cannot load MuJoCo model {source_name}: {message}")]
    Load {
        /// The file's path, or `<in-memory MJCF>` for a model compiled from a string.
        source_name: String,
        /// MuJoCo's compiler message, or why the file could not be opened.
        message: String,
    },
    /// MuJoCo raised a fatal error (`mju_error`) inside a call.
    #[error("MuJoCo error in {call}: {message}")]
    Mujoco {
        /// The MuJoCo function called, e.g. `mj_step` or `mj_forward`.
        call: &'static str,
        /// MuJoCo's error text.
        message: String,
    },
    /// The simulation blew up: NaN, Inf or a huge value in qpos, qvel or qacc
    /// (`mjWARN_BADQPOS`/`BADQVEL`/`BADQACC`), after which MuJoCo reset the state to the
    /// model's defaults. The caller must reset before using the state again.
    #[error(
        "simulation unstable at t = {time:.6} s (substep {substep} of the step): NaN, Inf or huge \
         value in {quantity} at {} {dof}; MuJoCo reset the state",
        if *quantity == "qpos" { "qpos index" } else { "DOF" }
    )]
    Unstable {
        /// Simulated time in seconds of the bad state: the time the failing `mj_step` started
        /// at (MuJoCo's reset has since set the clock back to 0).
        time: f64,
        /// Index, from 0, of the `mj_step` call (of the `nstep` asked for) that found the bad
        /// state.
        substep: usize,
        /// Which check fired: `qpos`, `qvel` or `qacc`.
        quantity: &'static str,
        /// Index of the bad element, as MuJoCo reports it (`warning.lastinfo`): into qpos for
        /// `qpos`, a DOF otherwise.
        dof: i32,
    },
    /// A caller-provided vector has the wrong length.
    #[error("{what} has length {got}, expected {expected}")]
    Shape {
        /// Which vector: `qpos` or `qvel`.
        what: &'static str,
        /// The model's size of it (`nq` or `nv`).
        expected: usize,
        /// The length given.
        got: usize,
    },
    /// Anything else the caller passed that MuJoCo cannot take.
    #[error("{0}")]
    InvalidInput(String),
}
