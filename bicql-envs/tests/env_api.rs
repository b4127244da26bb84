//! The env API: spaces, seeding, truncation, and clear errors for bad use.

use bicql_envs::sim::Model;
use bicql_envs::{Env, EnvError, Task};
use std::sync::Arc;

fn assert_send<T: Send>() {}

#[test]
fn envs_are_send_and_report_their_spaces() {
    assert_send::<bicql_envs::LocomotionEnv>();
    assert_send::<bicql_envs::sim::Data>();
    let expected = [(Task::HalfCheetah, 17, 6), (Task::Hopper, 11, 3), (Task::Walker2d, 17, 6), (Task::Ant, 27, 8)];
    for (task, obs, act) in expected {
        let env = task.make().unwrap();
        let spec = env.spec();
        assert_eq!((spec.observation_space.dim(), spec.action_space.dim()), (obs, act), "{task}");
        assert_eq!((task.observation_dim(), task.action_dim()), (obs, act));
        assert!(spec.action_space.low.iter().all(|&l| l == -1.0) && spec.action_space.high.iter().all(|&h| h == 1.0));
        assert_eq!(spec.max_episode_steps, 1000);
        assert_eq!(spec.id, task.gym_id());
    }
    assert_eq!(Task::HalfCheetah.make().unwrap().spec().dt, 0.05);
    assert_eq!(Task::Hopper.make().unwrap().spec().dt, 0.002 * 4.0);
}

#[test]
fn task_names_parse() {
    for task in Task::ALL {
        assert_eq!(task.name().parse::<Task>().unwrap(), task);
        assert_eq!(task.gym_id().parse::<Task>().unwrap(), task);
    }
    assert_eq!("half_cheetah".parse::<Task>().unwrap(), Task::HalfCheetah);
    let err = "humanoid".parse::<Task>().unwrap_err();
    assert!(err.to_string().contains("humanoid") && err.to_string().contains("hopper"), "{err}");
}

#[test]
fn same_seed_same_episode_other_seed_other_episode() {
    for task in Task::ALL {
        let mut a = task.make().unwrap();
        let mut b = task.make().unwrap();
        let oa = a.reset(Some(7)).unwrap();
        let ob = b.reset(Some(7)).unwrap();
        assert_eq!(oa, ob, "{task}");
        let action = vec![0.3; task.action_dim()];
        assert_eq!(a.step(&action).unwrap(), b.step(&action).unwrap(), "{task}");
        let oc = b.reset(Some(8)).unwrap();
        assert_ne!(oa, oc, "{task}");
        // An unseeded reset continues the stream: a second episode differs from the first.
        let first = a.reset(None).unwrap();
        let second = a.reset(None).unwrap();
        assert_ne!(first, second, "{task}");
    }
}

#[test]
fn reset_noise_has_the_documented_scale() {
    let mut env = Task::Hopper.make().unwrap();
    for seed in 0..20 {
        env.reset(Some(seed)).unwrap();
        let (qpos, qvel) = (env.data().qpos(), env.data().qvel());
        let qpos0 = [0.0, 1.25, 0.0, 0.0, 0.0, 0.0];
        assert!(qpos.iter().zip(qpos0).all(|(q, q0)| (q - q0).abs() <= 5e-3), "{qpos:?}");
        assert!(qvel.iter().all(|v| v.abs() <= 5e-3), "{qvel:?}");
    }
    let mut cheetah = Task::HalfCheetah.make().unwrap();
    let mut sum_sq = 0.0;
    let n = 200;
    for seed in 0..n {
        cheetah.reset(Some(seed)).unwrap();
        sum_sq += cheetah.data().qvel().iter().map(|v| v * v).sum::<f64>();
    }
    let std = (sum_sq / (n as f64 * 9.0)).sqrt();
    assert!((std - 0.1).abs() < 0.01, "Gaussian qvel noise std {std}, expected 0.1");
    // Ant's quaternion is noisy but normalised by mj_forward.
    let mut ant = Task::Ant.make().unwrap();
    ant.reset(Some(3)).unwrap();
    let q = &ant.data().qpos()[3..7];
    let norm = q.iter().map(|x| x * x).sum::<f64>().sqrt();
    assert!((norm - 1.0).abs() < 1e-12 && q[1] != 0.0, "{q:?}");
}

#[test]
fn halfcheetah_truncates_at_1000_steps() {
    let mut env = Task::HalfCheetah.make().unwrap();
    env.reset(Some(0)).unwrap();
    let action = [0.0; 6];
    for t in 1..=1000 {
        let step = env.step(&action).unwrap();
        assert!(!step.terminated);
        assert_eq!(step.truncated, t == 1000, "step {t}");
    }
    let err = env.step(&action).unwrap_err();
    assert!(matches!(err, EnvError::NeedsReset { reason: "after the episode was truncated", .. }), "{err}");
    env.reset(None).unwrap();
    assert!(env.step(&action).is_ok());
}

#[test]
fn hopper_terminates_when_it_falls_and_refuses_to_step_on() {
    let mut env = Task::Hopper.make().unwrap();
    env.reset(Some(0)).unwrap();
    let mut steps = 0;
    let last = loop {
        let step = env.step(&[1.0, -1.0, 1.0]).unwrap();
        steps += 1;
        if step.done() {
            break step;
        }
    };
    assert!(last.terminated && !last.truncated && steps < 1000, "{steps} steps");
    let err = env.step(&[0.0; 3]).unwrap_err();
    assert!(matches!(err, EnvError::NeedsReset { reason: "after the episode terminated", .. }), "{err}");
}

#[test]
fn bad_actions_are_clear_errors() {
    let mut env = Task::Walker2d.make().unwrap();
    let err = env.step(&[0.0; 6]).unwrap_err();
    assert!(err.to_string().contains("reset()"), "{err}");
    env.reset(Some(0)).unwrap();
    let err = env.step(&[0.0; 5]).unwrap_err();
    assert_eq!(err, EnvError::ActionShape { env: "Walker2d-v4".into(), expected: 6, got: 5 });
    assert!(err.to_string().contains("5 elements") && err.to_string().contains("6"), "{err}");
    let err = env.step(&[0.0, 0.0, f64::NAN, 0.0, 0.0, 0.0]).unwrap_err();
    assert!(matches!(err, EnvError::NonFiniteAction { index: 2, .. }), "{err}");
    let err = env.step(&[0.0, f64::INFINITY, 0.0, 0.0, 0.0, 0.0]).unwrap_err();
    assert!(matches!(err, EnvError::NonFiniteAction { index: 1, .. }), "{err}");
    // A refused action leaves the episode running.
    assert!(env.step(&[0.0; 6]).is_ok());
    // Out-of-range actions are passed on (MuJoCo clamps the force), and cost their full square.
    let big = env.step(&[2.0; 6]).unwrap();
    assert!(big.reward.is_finite());
}

#[test]
fn a_model_that_does_not_fit_the_task_is_refused() {
    let cheetah_model = Arc::new(Model::from_xml_str(Task::HalfCheetah.mjcf()).unwrap());
    let err = Task::Hopper.make_on_model(cheetah_model, Task::Hopper.default_config()).unwrap_err();
    assert_eq!(err, EnvError::ModelMismatch { task: "Hopper-v4".into(), what: "nq", expected: 6, got: 9 });
    // A variant with the same structure (heavier torso) is accepted and behaves differently.
    let heavier = Task::Hopper.mjcf().replace(
        r#"<geom name="torso_geom" type="capsule""#,
        r#"<geom name="torso_geom" type="capsule" density="2000""#,
    );
    assert_ne!(heavier, Task::Hopper.mjcf());
    let model = Arc::new(Model::from_xml_str(&heavier).unwrap());
    let mut variant = Task::Hopper.make_on_model(model, Task::Hopper.default_config()).unwrap();
    let mut standard = Task::Hopper.make().unwrap();
    variant.reset(Some(1)).unwrap();
    standard.reset(Some(1)).unwrap();
    let a = [0.5, 0.5, 0.5];
    assert_ne!(variant.step(&a).unwrap().obs, standard.step(&a).unwrap().obs);
}

#[test]
fn invalid_config_is_refused() {
    let mut config = Task::Ant.default_config();
    config.ctrl_cost_weight = f64::NAN;
    let err = Task::Ant.make_with(config).unwrap_err();
    assert!(err.to_string().contains("ctrl_cost_weight"), "{err}");
    let mut config = Task::Ant.default_config();
    config.max_episode_steps = 0;
    assert!(Task::Ant.make_with(config).is_err());
}

#[test]
fn ant_contact_forces_option_extends_observation_and_costs() {
    let mut config = Task::Ant.default_config();
    config.use_contact_forces = true;
    let mut env = Task::Ant.make_with(config).unwrap();
    assert_eq!(env.spec().observation_space.dim(), 111);
    let obs = env.reset(Some(0)).unwrap();
    assert_eq!(obs.len(), 111);
    let mut plain = Task::Ant.make().unwrap();
    plain.reset(Some(0)).unwrap();
    let action = [0.1; 8];
    let mut rewards = (0.0, 0.0);
    let mut contact_seen = false;
    for _ in 0..20 {
        let with = env.step(&action).unwrap();
        let without = plain.step(&action).unwrap();
        assert_eq!(&with.obs[..27], &without.obs[..]);
        assert!(with.obs[27..33].iter().all(|&f| f == 0.0), "the world's row is zero");
        assert!(with.obs[27..].iter().all(|f| f.abs() <= 1.0));
        contact_seen |= with.obs[33..].iter().any(|&f| f != 0.0);
        rewards.0 += with.reward;
        rewards.1 += without.reward;
    }
    assert!(contact_seen, "the ant's feet never touched the floor");
    assert!(rewards.0 < rewards.1, "contact cost must lower the reward: {rewards:?}");
}

#[test]
fn a_restored_snapshot_continues_bit_for_bit() {
    for task in Task::ALL {
        let actions: Vec<Vec<f64>> = (0..120)
            .map(|t| (0..task.action_dim()).map(|i| 0.2 * ((t * 7 + i * 3) as f64 * 0.37).sin()).collect())
            .collect();
        let mut original = task.make().unwrap();
        original.reset(Some(5)).unwrap();
        let mut snapshot = None;
        let mut tail = Vec::new();
        for (t, a) in actions.iter().enumerate() {
            if t == 30 {
                snapshot = Some(original.snapshot());
            }
            let step = original.step(a);
            if t >= 30 {
                tail.push(step);
            }
        }
        let snapshot = snapshot.unwrap();
        let live = tail.iter().filter(|s| s.as_ref().is_ok_and(|s| !s.done())).count();
        assert!(live >= 25, "{task}: only {live} steps after the snapshot were live");
        // Through JSON, as a checkpoint stores it.
        let snapshot: bicql_envs::EnvSnapshot =
            serde_json::from_str(&serde_json::to_string(&snapshot).unwrap()).unwrap();
        let mut resumed = task.make().unwrap();
        resumed.restore(&snapshot).unwrap();
        for (a, expected) in actions[30..].iter().zip(tail) {
            assert_eq!(resumed.step(a), expected, "{task}");
        }
        // The reset-noise stream continues too.
        assert_eq!(resumed.reset(None).unwrap(), original.reset(None).unwrap(), "{task}");
        let other = Task::ALL.iter().find(|&&t| t != task).unwrap();
        assert!(other.make().unwrap().restore(&snapshot).is_err());
    }
}
