//! Walker2d-v4 (docs/gymnasium-v4-spec.md §4): walk forward on two legs without falling.

use super::hopper::walker_outcome;
use super::{Motion, Noise, Outcome, Progress, Rules, Sizes, TaskConfig};
use crate::sim::Data;

pub(crate) const RULES: Rules = Rules {
    gym_id: "Walker2d-v4",
    mjcf: include_str!("../../../assets/mjcf/walker2d.xml"),
    frame_skip: 4,
    sizes: Sizes { nq: 9, nv: 9, nu: 6 },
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
        healthy_z_range: (0.8, 2.0),
        healthy_angle_range: (-1.0, 1.0),
        // Walker2d-v4 checks no state range (its docstring says otherwise; the code does not).
        healthy_state_range: (f64::NEG_INFINITY, f64::INFINITY),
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

/// Healthy: height and angle strictly inside their ranges (NaN fails both).
fn is_healthy(cfg: &TaskConfig, data: &Data) -> bool {
    let qpos = data.qpos();
    let (z, angle) = (qpos[1], qpos[2]);
    let (lo, hi) = cfg.healthy_state_range;
    let state_ok = lo == f64::NEG_INFINITY && hi == f64::INFINITY
        || qpos[2..].iter().chain(data.qvel()).all(|&v| lo < v && v < hi);
    let z_ok = cfg.healthy_z_range.0 < z && z < cfg.healthy_z_range.1;
    let angle_ok = cfg.healthy_angle_range.0 < angle && angle < cfg.healthy_angle_range.1;
    state_ok && z_ok && angle_ok
}

/// reward = (w_fwd · Δx/dt + healthy_reward) − w_ctrl · Σa², as Hopper's.
fn outcome(cfg: &TaskConfig, data: &Data, action: &[f64], motion: &Motion) -> Outcome {
    walker_outcome(cfg, is_healthy(cfg, data), action, motion)
}
