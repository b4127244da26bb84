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
    Version { found: i32, expected: i32 },
    /// MuJoCo could not parse or compile a model.
    #[error("cannot load MuJoCo model {source_name}: {message}")]
    Load { source_name: String, message: String },
    /// MuJoCo raised a fatal error (`mju_error`) inside a call.
    #[error("MuJoCo error in {call}: {message}")]
    Mujoco { call: &'static str, message: String },
    /// The simulation blew up: NaN, Inf or a huge value in qpos, qvel or qacc
    /// (`mjWARN_BADQPOS`/`BADQVEL`/`BADQACC`), after which MuJoCo reset the state to the
    /// model's defaults. The caller must reset before using the state again.
    #[error(
        "simulation unstable at t = {time:.6} s (substep {substep} of the step): NaN, Inf or huge \
         value in {quantity} at DOF {dof}; MuJoCo reset the state"
    )]
    Unstable { time: f64, substep: usize, quantity: &'static str, dof: i32 },
    /// A caller-provided vector has the wrong length.
    #[error("{what} has length {got}, expected {expected}")]
    Shape { what: &'static str, expected: usize, got: usize },
    /// Anything else the caller passed that MuJoCo cannot take.
    #[error("{0}")]
    InvalidInput(String),
}
