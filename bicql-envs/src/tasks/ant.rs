//! Ant-v4 (docs/gymnasium-v4-spec.md §5): walk forward on four legs, staying in the healthy height band.

use super::numpy;
use super::{Motion, Noise, Outcome, Progress, Rules, Sizes, TaskConfig};
use crate::env::Info;
use crate::sim::Data;

pub(crate) const RULES: Rules = Rules {
    gym_id: "Ant-v4",
    mjcf: include_str!("../../../assets/mjcf/ant.xml"),
    frame_skip: 5,
    sizes: Sizes { nq: 15, nv: 14, nu: 8 },
    qvel_noise: Noise::Gaussian,
    // Gymnasium measures Ant's progress on the torso's xpos, which after mj_step lags qpos
    // by one substep (docs/gymnasium-v4-spec.md §1.3); reading the same array keeps rewards bit-identical.
    progress: Progress::TorsoXpos,
    default_config,
    observation_dim,
    observe,
    outcome,
};

/// Bodies in the Ant model, the world included: the rows of `cfrc_ext`.
const NBODY: usize = 14;

fn default_config() -> TaskConfig {
    TaskConfig {
        forward_reward_weight: 1.0,
        ctrl_cost_weight: 0.5,
        healthy_reward: 1.0,
        terminate_when_unhealthy: true,
        healthy_z_range: (0.2, 1.0),
        healthy_angle_range: (f64::NEG_INFINITY, f64::INFINITY),
        healthy_state_range: (f64::NEG_INFINITY, f64::INFINITY),
        reset_noise_scale: 0.1,
        exclude_current_positions_from_observation: true,
        use_contact_forces: false,
        contact_cost_weight: 5e-4,
        max_episode_steps: 1000,
    }
}

fn observation_dim(cfg: &TaskConfig) -> usize {
    let positions = if cfg.exclude_current_positions_from_observation { 13 } else { 15 };
    positions + 14 + if cfg.use_contact_forces { 6 * NBODY } else { 0 }
}

/// `clip(cfrc_ext, −1, 1)` of every body, world row included, row-major.
fn clipped_contact_forces(data: &Data) -> impl Iterator<Item = f64> + '_ {
    data.cfrc_ext().iter().flatten().map(|&f| numpy::clip(f, -1.0, 1.0))
}

/// `[qpos[2:], qvel]`, then the clipped contact forces when `use_contact_forces`.
fn observe(cfg: &TaskConfig, data: &Data, obs: &mut Vec<f64>) {
    let skip = if cfg.exclude_current_positions_from_observation { 2 } else { 0 };
    obs.extend_from_slice(&data.qpos()[skip..]);
    obs.extend_from_slice(data.qvel());
    if cfg.use_contact_forces {
        obs.extend(clipped_contact_forces(data));
    }
}

/// Healthy: the whole state finite and the torso height inside the range, inclusive.
fn is_healthy(cfg: &TaskConfig, data: &Data) -> bool {
    let finite = data.qpos().iter().chain(data.qvel()).all(|v| v.is_finite());
    let z = data.qpos()[2];
    finite && cfg.healthy_z_range.0 <= z && z <= cfg.healthy_z_range.1
}

/// reward = (Δx/dt + healthy_reward) − (w_ctrl · Σa² [+ w_contact · Σ clip(cfrc_ext)²]).
fn outcome(cfg: &TaskConfig, data: &Data, action: &[f64], motion: &Motion) -> Outcome {
    let x_velocity = (motion.after[0] - motion.before[0]) / motion.dt;
    let y_velocity = (motion.after[1] - motion.before[1]) / motion.dt;
    let forward_reward = cfg.forward_reward_weight * x_velocity;
    let healthy = is_healthy(cfg, data);
    let healthy_reward = if healthy || cfg.terminate_when_unhealthy { cfg.healthy_reward } else { 0.0 };
    let ctrl_cost = cfg.ctrl_cost_weight * numpy::sum_of_squares(action);
    let (x, y) = (motion.after[0], motion.after[1]);
    let mut info = Info::from_pairs(&[
        ("reward_forward", forward_reward),
        ("reward_ctrl", -ctrl_cost),
        ("reward_survive", healthy_reward),
        ("x_position", x),
        ("y_position", y),
        // np.linalg.norm goes through BLAS ddot, which accumulates with a fused multiply-add.
        ("distance_from_origin", y.mul_add(y, x * x).sqrt()),
        ("x_velocity", x_velocity),
        ("y_velocity", y_velocity),
        ("forward_reward", forward_reward),
    ]);
    let mut costs = ctrl_cost;
    if cfg.use_contact_forces {
        let squares: Vec<f64> = clipped_contact_forces(data).map(|f| f * f).collect();
        let contact_cost = cfg.contact_cost_weight * numpy::sum(&squares);
        costs += contact_cost;
        // Gymnasium v4 reports -contact_cost under "reward_ctrl" in this mode; kept for parity.
        info.set("reward_ctrl", -contact_cost);
    }
    Outcome {
        reward: (forward_reward + healthy_reward) - costs,
        terminated: cfg.terminate_when_unhealthy && !healthy,
        info,
    }
}
