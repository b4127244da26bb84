//! The one error type of the nn module: what can go wrong with caller-supplied configuration or saved state.

/// Errors of [`crate::nn`] that come from user input (configurations, checkpoints), never from internal bugs.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum NnError {
    /// A network description that cannot be built (e.g. fewer than two layer sizes, or a zero width).
    #[error("invalid network configuration: {0}")]
    InvalidConfig(String),
    /// A saved tensor does not fit the network or optimiser it is loaded into.
    #[error("tensor {name}: expected shape {expected:?}, found {found:?}")]
    ShapeMismatch {
        /// The tensor's name, e.g. `layers.0.weight` (without the prefix of
        /// [`with_prefix`](crate::nn::with_prefix)).
        name: String,
        /// The shape the network needs: `[out, in]` for a weight, `[out]` for a bias.
        expected: Vec<usize>,
        /// The saved tensor's shape (equal to `expected` when its data has another length than
        /// the shape says).
        found: Vec<usize>,
    },
    /// A tensor the network needs is absent from the saved set.
    #[error("missing tensor {0}")]
    MissingTensor(String),
    /// Optimiser state that was made for a different set of parameters.
    #[error("optimiser state does not match the parameters: {0}")]
    StateMismatch(String),
}
