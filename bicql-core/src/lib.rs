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
//! * [`iqlearn`]: offline IQ-Learn, inverse soft-Q learning with an actor; its implicit reward Q − γV.
//! * [`csil`]: CSIL, the coherent reward of a stationary behavioural-cloning policy against its prior.
//! * [`soft_value`]: the importance-sampled soft value over the action box.
//! * [`sac`]: Soft Actor-Critic, one file top to bottom, with exact checkpoints.
//! * [`policy`]: a saved policy (safetensors + JSON card); [`eval`]: true returns of a policy.
//! * [`experts`]: the expert and medium policies chosen from a SAC run, measured and shipped.
//! * [`reward`]: where a learner's reward comes from (the task's, or a saved learned
//!   [`reward::RewardModel`]).
//! * [`render`]: clips of episodes (animated GIF) from MuJoCo's renderer, off every training path.
//! * [`stats`]: means, standard deviations (both conventions, stated), rank correlations.
//! * [`replay_buffer`]: the ring of transitions off-policy learners sample from.
//! * [`shaping`]: potential-based shaping toward the demonstrations' states (a slope, no new optimum).
//! * [`support`]: the distance to the demonstrations, and the gate that pays a reward only near them.
//! * [`tensorboard`]: every learner's scalars as TensorBoard event files (written and read by hand).
//! * [`timing`]: each stage's wall and core seconds in a run folder's `timings.json`, over resumes.
//! * [`store`]: atomic file writes, JSON and safetensors tensor files.
//! * [`pipeline`]: the main job (`bicql run`) as a library: plan, stage runner with its resume rules, `result.json`.
//! * [`reproduce`]: the paper's figures (plotters: SVG and PNG), every seed's curve and the table, from a sweep.
//! * [`sweep`]: a grid of runs from one TOML spec, on local worker processes or a Slurm job array, resumable.
//! * [`budget`]: one compute budget for every stage; [`assets`]: the shipped policies, embedded;
//!   [`plot`]: SVG charts.
//!
//! The whole main job (`bicql run`: same folder, same `result.json`, same bits):
//!
//! ```no_run
//! use bicql_core::{bicql::Preset, budget::Budget, pipeline};
//! use bicql_envs::Task;
//!
//! let plan = pipeline::RunPlan::new(Task::Hopper, 10, Budget::Default, Preset::Gated, 0);
//! let outcome = pipeline::run(&plan, &plan.default_out(), &mut |_event| {})?;
//! println!("normalised score {:.1}", outcome.result.normalised_score);
//! # Ok::<(), bicql_core::pipeline::PipelineError>(())
//! ```
//!
//! From demonstrations to an agent trained on the learned reward, stage by stage, auditing the reward first:
//!
//! ```no_run
//! use bicql_core::{audit, bicql, dataset::Dataset, reward, sac};
//! use bicql_envs::Task;
//! use std::path::Path;
//!
//! let data = Dataset::read_hdf5(Path::new("demos.hdf5"))?; // ours or a D4RL file
//! let config = bicql::Preset::Gated.apply(Some(Task::Hopper), bicql::BiCqlConfig::default());
//! let learned = bicql::learn(&data, Some(Task::Hopper), &config, Path::new("out/irl"), &Default::default(), &mut |_| {})?;
//! let mut reward =
//!     reward::RewardModel::load(&learned.reward_dir.unwrap())?.scaled(reward::RewardScaling::NonNegative);
//! // Before training an agent on it: does it pay the expert more than everything else?
//! let bank = audit::shipped_bank(Task::Hopper, true, Vec::new())?; // shipped policies, kept exploits
//! let report = audit::audit(Task::Hopper, &reward, &bank, &audit::AuditOptions::default())?;
//! assert!(report.expert_paid_most, "{} is paid as much as the expert", report.worst_set);
//! let summary = sac::train(
//!     Task::Hopper,
//!     &sac::SacConfig::default(),
//!     &mut reward,
//!     Path::new("out/sac"),
//!     &Default::default(),
//!     &mut |_| {},
//! )?;
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
#![warn(missing_docs)]

pub mod assets;
pub mod audit;
pub mod bc;
pub mod bench;
pub mod bicql;
pub mod budget;
pub mod csil;
pub mod dac;
pub mod dataset;
pub mod eval;
pub mod experts;
pub mod iqlearn;
pub mod nn;
pub mod pipeline;
pub mod plot;
pub mod policy;
pub mod render;
pub mod replay_buffer;
pub mod reproduce;
pub mod reward;
pub mod sac;
pub mod shaping;
pub mod soft_value;
pub mod stats;
pub mod store;
pub mod support;
pub mod sweep;
pub mod tensorboard;
pub mod timing;
pub mod valuedice;
