//! Learning for bicql: neural networks, replay buffers, SAC and BiCQL-ML.
//!
//! * [`dataset`]: offline datasets in D4RL's HDF5 layout, generated from the shipped policies.
//! * [`nn`]: f32 MLPs with hand-written backward passes at the machine's GEMM speed, Adam,
//!   the tanh-squashed Gaussian policy head, named parameters.
//! * [`bicql`]: BiCQL-ML, the bi-level reward learner.
//! * [`audit`]: does a learned reward pay the expert more than a bank of other behaviours?
//! * [`bc`]: behavioural cloning, the baseline that regresses the expert's actions.
//! * [`dac`]: DAC, the online adversarial baseline: SAC on a discriminator's logit.
//! * [`valuedice`]: offline ValueDICE, the baseline that matches the expert's state-action distribution.
//! * [`soft_value`]: the importance-sampled soft value over the action box.
//! * [`sac`]: Soft Actor-Critic, one file top to bottom, with exact checkpoints.
//! * [`policy`]: a saved policy (safetensors + JSON card); [`eval`]: true returns of a policy.
//! * [`experts`]: the expert and medium policies chosen from a SAC run, measured and shipped.
//! * [`reward`]: where a learner's reward comes from (the task's, or a saved learned
//!   [`reward::RewardModel`]).
//! * [`stats`]: means, standard deviations (both conventions, stated), rank correlations.
//! * [`replay_buffer`]: the ring of transitions off-policy learners sample from.
//! * [`support`]: the distance to the demonstrations, and the gate that pays a reward only near them.
//! * [`store`]: atomic file writes, JSON and safetensors tensor files.

pub mod audit;
pub mod bc;
pub mod bench;
pub mod bicql;
pub mod dac;
pub mod dataset;
pub mod eval;
pub mod experts;
pub mod nn;
pub mod policy;
pub mod replay_buffer;
pub mod reward;
pub mod sac;
pub mod soft_value;
pub mod stats;
pub mod store;
pub mod support;
pub mod valuedice;
