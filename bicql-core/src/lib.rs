//! Learning for bicql: neural networks, replay buffers, SAC and BiCQL-ML.
//!
//! * [`nn`]: f32 MLPs with hand-written backward passes at the machine's GEMM speed, Adam,
//!   the tanh-squashed Gaussian policy head, named parameters.
//! * [`replay_buffer`]: the ring of transitions off-policy learners sample from.
//! * [`store`]: atomic file writes, JSON and safetensors tensor files.

pub mod nn;
pub mod replay_buffer;
pub mod store;
