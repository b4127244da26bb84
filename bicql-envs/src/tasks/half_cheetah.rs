//! HalfCheetah-v4 (docs/gymnasium-v4-spec.md §2): run forward; never terminates.

use super::numpy;
use super::{Motion, Noise, Outcome, Progress, Rules, Sizes, TaskConfig};
use crate::env::Info;
use crate::sim::Data;

pub(crate) const RULES: Rules = Rules {
    gym_id: "HalfCheetah-v4",
    mjcf: include_str!("../../../assets/mjcf/half_cheetah.xml"),
    frame_skip: 5,
    sizes: Sizes { nq: 9, nv: 9, nu: 6 },
    qvel_noise: Noise::Gaussian,
    progress: Progress::RootX,
    default_config,
    observation_dim,
    observe,
    outcome,
};

fn default_config() -> TaskConfig {
    TaskConfig {
        forward_reward_weight: 1.0,
        ctrl_cost_weight: 0.1,
        healthy_reward: 0.0,
        terminate_when_unhealthy: false,
        healthy_z_range: (f64::NEG_INFINITY, f64::INFINITY),
        healthy_angle_range: (f64::NEG_INFINITY, f64::INFINITY),
        healthy_state_range: (f64::NEG_INFINITY, f64::INFINITY),
        reset_noise_scale: 0.1,
        exclude_current_positions_from_observation: true,
        use_contact_forces: false,
        contact_cost_weight: 0.0,
        max_episode_steps: 1000,
    }
}

fn observation_dim(cfg: &TaskConfig) -> usize {
    super::planar_observation_dim(cfg, RULES.sizes)
}

/// `[qpos[1:], qvel]`, unclipped.
fn observe(cfg: &TaskConfig, data: &Data, obs: &mut Vec<f64>) {
    super::planar_observation(cfg, data, None, obs);
}

/// reward = w_fwd · Δx/dt − w_ctrl · Σa².
fn outcome(cfg: &TaskConfig, _data: &Data, action: &[f64], motion: &Motion) -> Outcome {
    let x_velocity = (motion.after[0] - motion.before[0]) / motion.dt;
    let ctrl_cost = cfg.ctrl_cost_weight * numpy::sum_of_squares(action);
    let forward_reward = cfg.forward_reward_weight * x_velocity;
    Outcome {
        reward: forward_reward - ctrl_cost,
        terminated: false,
        info: Info::from_pairs(&[
            ("x_position", motion.after[0]),
            ("x_velocity", x_velocity),
            ("reward_run", forward_reward),
            ("reward_ctrl", -ctrl_cost),
        ]),
    }
}
