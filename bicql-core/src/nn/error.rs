//! The one error type of the nn module: what can go wrong with caller-supplied configuration or saved state.

/// Errors of [`crate::nn`] that come from user input (configurations, checkpoints), never from internal bugs.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum NnError {
    /// A network description that cannot be built (e.g. fewer than two layer sizes, or a zero width).
    #[error("invalid network configuration: {0}")]
    InvalidConfig(String),
    /// A saved tensor does not fit the network or optimiser it is loaded into.
    #[error("tensor {name}: expected shape {expected:?}, found {found:?}")]
    ShapeMismatch { name: String, expected: Vec<usize>, found: Vec<usize> },
    /// A tensor the network needs is absent from the saved set.
    #[error("missing tensor {0}")]
    MissingTensor(String),
    /// Optimiser state that was made for a different set of parameters.
    #[error("optimiser state does not match the parameters: {0}")]
    StateMismatch(String),
}
