//! Hopper-v4 (docs/gymnasium-v4-spec.md §3): hop forward without falling.

use super::numpy;
use super::{Motion, Noise, Outcome, Progress, Rules, Sizes, TaskConfig};
use crate::env::Info;
use crate::sim::Data;

pub(crate) const RULES: Rules = Rules {
    gym_id: "Hopper-v4",
    mjcf: include_str!("../../../assets/mjcf/hopper.xml"),
    frame_skip: 4,
    sizes: Sizes { nq: 6, nv: 6, nu: 3 },
    qvel_noise: Noise::Uniform,
    progress: Progress::RootX,
    default_config,
    observation_dim,
    observe,
    outcome,
};

fn default_config() -> TaskConfig {
    TaskConfig {
        forward_reward_weight: 1.0,
        ctrl_cost_weight: 1e-3,
        healthy_reward: 1.0,
        terminate_when_unhealthy: true,
        healthy_z_range: (0.7, f64::INFINITY),
        healthy_angle_range: (-0.2, 0.2),
        healthy_state_range: (-100.0, 100.0),
        reset_noise_scale: 5e-3,
        exclude_current_positions_from_observation: true,
        use_contact_forces: false,
        contact_cost_weight: 0.0,
        max_episode_steps: 1000,
    }
}

fn observation_dim(cfg: &TaskConfig) -> usize {
    super::planar_observation_dim(cfg, RULES.sizes)
}

/// `[qpos[1:], clip(qvel, −10, 10)]`.
fn observe(cfg: &TaskConfig, data: &Data, obs: &mut Vec<f64>) {
    super::planar_observation(cfg, data, Some(10.0), obs);
}

/// Healthy: every entry of `state_vector()[2:]` (qpos[2:] then the unclipped qvel) inside the
/// state range, height and angle inside theirs, all strict (NaN fails every test).
pub(super) fn is_healthy(cfg: &TaskConfig, data: &Data) -> bool {
    let (qpos, qvel) = (data.qpos(), data.qvel());
    let (z, angle) = (qpos[1], qpos[2]);
    let (lo, hi) = cfg.healthy_state_range;
    let state_ok = qpos[2..].iter().chain(qvel).all(|&v| lo < v && v < hi);
    let z_ok = cfg.healthy_z_range.0 < z && z < cfg.healthy_z_range.1;
    let angle_ok = cfg.healthy_angle_range.0 < angle && angle < cfg.healthy_angle_range.1;
    state_ok && z_ok && angle_ok
}

/// reward = (w_fwd · Δx/dt + healthy_reward) − w_ctrl · Σa²; v4 pays the healthy reward on
/// the terminating step too.
fn outcome(cfg: &TaskConfig, data: &Data, action: &[f64], motion: &Motion) -> Outcome {
    walker_outcome(cfg, is_healthy(cfg, data), action, motion)
}

/// The reward shared by Hopper and Walker2d.
pub(super) fn walker_outcome(cfg: &TaskConfig, healthy: bool, action: &[f64], motion: &Motion) -> Outcome {
    let x_velocity = (motion.after[0] - motion.before[0]) / motion.dt;
    let ctrl_cost = cfg.ctrl_cost_weight * numpy::sum_of_squares(action);
    let forward_reward = cfg.forward_reward_weight * x_velocity;
    let healthy_reward = if healthy || cfg.terminate_when_unhealthy { cfg.healthy_reward } else { 0.0 };
    Outcome {
        reward: (forward_reward + healthy_reward) - ctrl_cost,
        terminated: cfg.terminate_when_unhealthy && !healthy,
        info: Info::from_pairs(&[("x_position", motion.after[0]), ("x_velocity", x_velocity)]),
    }
}
