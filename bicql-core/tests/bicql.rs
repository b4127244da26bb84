//! BiCQL-ML end to end on a small generated dataset: the learned reward must prefer the
//! demonstrator's actions, the demonstrations' likelihood must rise, and a run stopped after
//! any outer iteration must resume exactly.

use bicql_core::bicql::{
    learn, BiCqlConfig, Contrast, LearnOptions, RewardGradientPenalty, RewardSelection, StateNormaliser, TargetUpdate,
};
use bicql_core::dataset::{generate, Behaviour, Dataset};
use bicql_core::policy::Policy;
use bicql_core::reward::RewardSource;
use bicql_core::reward::{RewardModel, RewardScaling};
use bicql_core::stats::auc;
use bicql_envs::Task;
use nalgebra::DMatrix;
use rand::SeedableRng;

fn scratch(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("bicql-irl-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

/// A demonstrator whose actions differ clearly from uniform noise (an untrained squashed
/// Gaussian: actions near tanh(small mean) with std ≈ 0.2), and uniform random episodes.
fn data(task: Task) -> Dataset {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
    let demonstrator = Policy::new(task.name(), task.observation_dim(), task.action_dim(), &[32], &mut rng).unwrap();
    let behaviours = [(Behaviour::Policy { name: "expert", policy: &demonstrator }, true), (Behaviour::Random, false)];
    generate(task, &behaviours, 6, 3, "mixed").unwrap()
}

fn config() -> BiCqlConfig {
    BiCqlConfig {
        outer_iterations: 8,
        q_steps: 1000,
        reward_steps: 200,
        alpha: 5.0,
        batch_size: 128,
        hidden: vec![64, 64],
        target_update: TargetUpdate::Periodic { every: 100 },
        held_out_fraction: 0.1,
        probe_size: 256,
        seed: 1,
        reward_selection: RewardSelection::Last,
        ..BiCqlConfig::default()
    }
}

#[test]
fn the_reward_prefers_demonstrated_actions_and_resumes_exactly() {
    // The uniform proposal here (CQL(H)'s); the default mixture has its own test below.
    let task = Task::HalfCheetah;
    let d = data(task);
    let out = scratch("whole");
    let config = || BiCqlConfig { proposal: bicql_core::soft_value::Proposal::Uniform, ..config() };
    let summary = learn(&d, Some(task), &config(), &out, &LearnOptions::default(), &mut |_| {}).unwrap();
    assert!(summary.finished && summary.iterations == 8);
    let h = &summary.history;
    assert!(h[7].expert_log_likelihood > h[0].expert_log_likelihood + 1.0, "likelihood did not rise: {h:#?}");
    assert!(h.iter().all(|s| s.reward_mean_expert.is_finite() && s.cql_gap.is_finite()));
    assert!(h[1].reward_change.is_some_and(f64::is_finite) && h[0].reward_change.is_none());
    // V̂ grows with M toward the true soft value (it is biased low).
    assert!(h[7].soft_value_m500 >= h[7].soft_value_m10 - 1e-3, "{:?}", h[7]);

    // Every iteration's reward is kept; the last one is the final reward.
    for k in 1..=8 {
        assert!(out.join(format!("rewards/iteration_{k:03}/reward.json")).exists(), "iteration {k}");
    }
    assert_eq!(
        std::fs::read(out.join("rewards/iteration_008/reward.safetensors")).unwrap(),
        std::fs::read(out.join("reward/reward.safetensors")).unwrap()
    );
    // The saved reward ranks demonstrator transitions above random ones.
    let mut model = RewardModel::load(&out.join("reward")).unwrap();
    let scores = |rows: Vec<usize>, m: &mut RewardModel| {
        m.evaluate(&d.state_actions(&rows)).iter().map(|&v| v as f64).collect::<Vec<f64>>()
    };
    let expert: Vec<usize> = (0..d.len()).filter(|&i| d.is_expert[i]).collect();
    let random: Vec<usize> = (0..d.len()).filter(|&i| !d.is_expert[i]).collect();
    let area = auc(&scores(expert, &mut model), &scores(random, &mut model));
    assert!(area > 0.6, "AUC of expert vs random transitions {area}");
    // As SAC's reward: the scalings use r_θ's statistics on D. Standardised, D's rewards have
    // mean 0 and std 1; non-negative, none of them is below 0 and the std is 1.
    let all = scores((0..d.len()).collect(), &mut model);
    for scaling in RewardScaling::ALL {
        let mut scaled = model.clone().scaled(scaling);
        let r: Vec<f64> = (0..d.len())
            .map(|i| {
                let obs: Vec<f64> = d.obs(i).iter().map(|&v| v as f64).collect();
                let act: Vec<f64> = d.action(i).iter().map(|&v| v as f64).collect();
                scaled.reward(&obs, &act, &[], 123.0)
            })
            .collect();
        let mean = r.iter().sum::<f64>() / r.len() as f64;
        let std = (r.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / r.len() as f64).sqrt();
        let min = r.iter().copied().fold(f64::INFINITY, f64::min);
        match scaling {
            RewardScaling::Raw => assert!((r[0] - all[0]).abs() < 1e-5 && scaled.describe() == model.describe()),
            RewardScaling::Standardised => assert!(mean.abs() < 1e-3 && (std - 1.0).abs() < 1e-3, "{mean} {std}"),
            RewardScaling::NonNegative => assert!(min.abs() < 1e-4 && (std - 1.0).abs() < 1e-3, "{min} {std}"),
        }
        assert_eq!(scaling.name().parse::<RewardScaling>(), Ok(scaling));
    }
    assert!("standardized".parse::<RewardScaling>().unwrap_err().contains("non-negative"));
    // The lowest of several rewards: the same model standardised and non-negative differ by a
    // constant ((mean − min)/std ≥ 0), so the lowest is the standardised one everywhere.
    let both =
        vec![model.clone().scaled(RewardScaling::NonNegative), model.clone().scaled(RewardScaling::Standardised)];
    let mut lowest = bicql_core::reward::LowestReward::new(both).unwrap();
    let mut standardised = model.clone().scaled(RewardScaling::Standardised);
    for i in [0, d.len() / 2, d.len() - 1] {
        let obs: Vec<f64> = d.obs(i).iter().map(|&v| v as f64).collect();
        let act: Vec<f64> = d.action(i).iter().map(|&v| v as f64).collect();
        assert_eq!(lowest.reward(&obs, &act, &[], 0.0), standardised.reward(&obs, &act, &[], 0.0));
    }
    assert!(lowest.describe().starts_with("the lowest of 2 learned rewards"));
    assert!(bicql_core::reward::LowestReward::new(vec![]).is_none());

    // Stopped after two outer iterations, then resumed: the same reward, bit for bit.
    let parted = scratch("parted");
    let stop = LearnOptions { resume: false, stop_at: Some(5) };
    let partial = learn(&d, Some(task), &config(), &parted, &stop, &mut |_| {}).unwrap();
    assert!(!partial.finished && partial.reward_dir.is_none());
    let resume = LearnOptions { resume: true, stop_at: None };
    learn(&d, Some(task), &config(), &parted, &resume, &mut |_| {}).unwrap();
    for file in ["reward/reward.safetensors", "iterations.csv"] {
        assert_eq!(std::fs::read(out.join(file)).unwrap(), std::fs::read(parted.join(file)).unwrap(), "{file}");
    }
    std::fs::remove_dir_all(&out).unwrap();
    std::fs::remove_dir_all(&parted).unwrap();
}

#[test]
fn adaptive_alpha_moves_toward_its_target_gap() {
    let task = Task::Hopper;
    let d = data(task);
    let mut c = config();
    c.outer_iterations = 2;
    c.q_steps = 100;
    c.reward_steps = 20;
    c.adaptive_alpha = Some(bicql_core::bicql::AdaptiveAlpha { target_gap: 0.0, lr: 0.05 });
    let out = scratch("adaptive");
    let summary = learn(&d, None, &c, &out, &LearnOptions::default(), &mut |_| {}).unwrap();
    let h = &summary.history;
    // A positive gap above the 0 target raises α; a negative one lowers it.
    assert_ne!(h[1].alpha, 1.0);
    assert!(h[1].alpha.is_finite() && h[1].alpha > 0.0);
    std::fs::remove_dir_all(&out).unwrap();
}

#[test]
fn the_mixture_proposal_learns_a_reward_that_ranks_the_demonstrator_first() {
    let task = Task::Hopper;
    let d = data(task);
    let mut c = config();
    c.outer_iterations = 4;
    c.q_steps = 500;
    c.reward_steps = 100;
    assert!(matches!(c.proposal, bicql_core::soft_value::Proposal::Mixture { .. }), "the default proposal");
    let out = scratch("mixture");
    let summary = learn(&d, Some(task), &c, &out, &LearnOptions::default(), &mut |_| {}).unwrap();
    let h = &summary.history;
    assert!(h[3].expert_log_likelihood > h[0].expert_log_likelihood, "{h:#?}");
    let mut model = RewardModel::load(&out.join("reward")).unwrap();
    let mut scores = |expert: bool| {
        let rows: Vec<usize> = (0..d.len()).filter(|&i| d.is_expert[i] == expert).collect();
        model.evaluate(&d.state_actions(&rows)).iter().map(|&v| v as f64).collect::<Vec<f64>>()
    };
    let (expert, random) = (scores(true), scores(false));
    let area = auc(&expert, &random);
    assert!(area > 0.6, "AUC of expert vs random transitions {area}");
    // An invalid proposal is refused before anything runs, naming the field.
    c.proposal = bicql_core::soft_value::Proposal::Mixture { gaussian_share: 0.0, std: 0.2 };
    let err = learn(&d, None, &c, &scratch("bad-proposal"), &LearnOptions::default(), &mut |_| {}).unwrap_err();
    assert!(err.to_string().contains("gaussian_share"), "{err}");
    std::fs::remove_dir_all(&out).unwrap();
}

#[test]
fn the_reward_of_the_best_held_out_likelihood_is_chosen_and_the_loop_stops_after_its_patience() {
    let task = Task::Hopper;
    let d = data(task);
    let mut c = config();
    c.outer_iterations = 12;
    c.q_steps = 300;
    c.reward_steps = 50;
    c.reward_selection = RewardSelection::BestHeldOutLikelihood { patience: 2 };
    let out = scratch("select");
    let s = learn(&d, None, &c, &out, &LearnOptions::default(), &mut |_| {}).unwrap();
    assert!(s.finished);
    let ll: Vec<f64> = s.history.iter().map(|h| h.held_out_log_likelihood.unwrap()).collect();
    let best = 1 + (0..ll.len()).fold(0, |b, i| if ll[i] > ll[b] { i } else { b });
    assert_eq!(s.selected_iteration, best, "{ll:?}");
    // It ran until `patience` iterations had not improved on the best (or to the end).
    assert!(s.iterations == (best + 2).min(12), "{} iterations, best {best}: {ll:?}", s.iterations);
    assert!(ll[best..].iter().all(|&x| x <= ll[best - 1]));
    let chosen = out.join(format!("rewards/iteration_{best:03}"));
    assert_eq!(
        std::fs::read(chosen.join("reward.safetensors")).unwrap(),
        std::fs::read(out.join("reward/reward.safetensors")).unwrap()
    );
    assert!(out.join("q/q.safetensors").exists());
    // Resuming a finished run changes nothing and reports the same choice.
    let again = learn(&d, None, &c, &out, &LearnOptions { resume: true, stop_at: None }, &mut |_| {}).unwrap();
    assert_eq!((again.iterations, again.selected_iteration), (s.iterations, s.selected_iteration));
    // Stopped after two iterations and resumed: the same choice and reward.
    let parted = scratch("select-parted");
    learn(&d, None, &c, &parted, &LearnOptions { resume: false, stop_at: Some(2) }, &mut |_| {}).unwrap();
    let resumed = learn(&d, None, &c, &parted, &LearnOptions { resume: true, stop_at: None }, &mut |_| {}).unwrap();
    assert_eq!(resumed.selected_iteration, s.selected_iteration);
    assert_eq!(
        std::fs::read(parted.join("reward/reward.safetensors")).unwrap(),
        std::fs::read(out.join("reward/reward.safetensors")).unwrap()
    );
    // Without held-out transitions the rule cannot work: said so, with the fix.
    c.held_out_fraction = 0.0;
    let err = learn(&d, None, &c, &scratch("select-none"), &LearnOptions::default(), &mut |_| {}).unwrap_err();
    assert!(err.to_string().contains("held_out_fraction"), "{err}");
    std::fs::remove_dir_all(&out).unwrap();
    std::fs::remove_dir_all(&parted).unwrap();
}

#[test]
fn the_audited_rule_chooses_among_iterations_that_pass_the_scripted_check_and_learns_the_same_rewards() {
    let task = Task::Hopper;
    let d = data(task);
    let mut c = config();
    c.outer_iterations = 6;
    c.q_steps = 200;
    c.reward_steps = 50;
    c.reward_selection = RewardSelection::BestHeldOutLikelihood { patience: 6 };
    let plain = scratch("audited-plain");
    learn(&d, Some(task), &c, &plain, &LearnOptions::default(), &mut |_| {}).unwrap();
    c.reward_selection =
        RewardSelection::AuditedHeldOutLikelihood { patience: 6, episodes: 1, scaling: RewardScaling::NonNegative };
    let out = scratch("audited");
    let s = learn(&d, Some(task), &c, &out, &LearnOptions::default(), &mut |_| {}).unwrap();
    assert!(s.finished && s.iterations == 6);
    // The check reads no random number of the learner's: every iteration's reward is the plain rule's, bit for bit.
    for i in 1..=6 {
        let file = format!("rewards/iteration_{i:03}/reward.safetensors");
        assert_eq!(std::fs::read(plain.join(&file)).unwrap(), std::fs::read(out.join(&file)).unwrap(), "{file}");
    }
    // Each iteration's check is recorded, and the choice is the best held-out likelihood among the passing
    // iterations, or the largest margin when none passes.
    let checks: Vec<_> = s.history.iter().map(|h| h.scripted_check.clone().unwrap()).collect();
    let ll: Vec<f64> = s.history.iter().map(|h| h.held_out_log_likelihood.unwrap()).collect();
    let passing: Vec<usize> = (0..6).filter(|&i| checks[i].min_margin > 0.0).collect();
    let expected = if passing.is_empty() {
        (0..6).max_by(|&a, &b| checks[a].min_margin.total_cmp(&checks[b].min_margin)).unwrap()
    } else {
        *passing.iter().max_by(|&&a, &&b| ll[a].total_cmp(&ll[b])).unwrap()
    } + 1;
    assert_eq!(s.selected_iteration, expected, "margins {:?}, ll {ll:?}", checks.iter().map(|c| c.min_margin));
    assert_eq!(
        std::fs::read(out.join(format!("rewards/iteration_{expected:03}/reward.safetensors"))).unwrap(),
        std::fs::read(out.join("reward/reward.safetensors")).unwrap()
    );
    let csv = std::fs::read_to_string(out.join("scripted_check.csv")).unwrap();
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(lines.len(), 7, "{csv}");
    assert!(lines[0].starts_with("iteration,demonstrations_learned_return,random_learned_return"), "{csv}");
    assert!(lines[0].ends_with("min_margin,worst_set"), "{csv}");
    assert!(lines[3].starts_with("3,"), "{csv}");
    // A run stopped part-way and resumed makes the same choice.
    let parted = scratch("audited-parted");
    learn(&d, Some(task), &c, &parted, &LearnOptions { resume: false, stop_at: Some(3) }, &mut |_| {}).unwrap();
    let resumed =
        learn(&d, Some(task), &c, &parted, &LearnOptions { resume: true, stop_at: None }, &mut |_| {}).unwrap();
    assert_eq!((resumed.selected_iteration, &resumed.history), (s.selected_iteration, &s.history));
    assert_eq!(std::fs::read_to_string(parted.join("scripted_check.csv")).unwrap(), csv);
    // The rule runs scripted behaviours in the task: without a task it is refused up front, saying so.
    let err = learn(&d, None, &c, &scratch("audited-none"), &LearnOptions::default(), &mut |_| {}).unwrap_err();
    assert!(err.to_string().contains("name the task"), "{err}");
    c.reward_selection =
        RewardSelection::AuditedHeldOutLikelihood { patience: 2, episodes: 0, scaling: RewardScaling::NonNegative };
    let err = learn(&d, Some(task), &c, &scratch("audited-zero"), &LearnOptions::default(), &mut |_| {}).unwrap_err();
    assert!(err.to_string().contains("reward_selection.episodes"), "{err}");
    // The rule as a user writes it in a config file: the episodes and the scaling have defaults, a misspelt
    // field is an error that names it.
    let rule: RewardSelection =
        serde_json::from_str(r#"{"kind": "audited_held_out_likelihood", "patience": 3}"#).unwrap();
    assert_eq!(
        rule,
        RewardSelection::AuditedHeldOutLikelihood { patience: 3, episodes: 5, scaling: RewardScaling::NonNegative }
    );
    let err = serde_json::from_str::<RewardSelection>(
        r#"{"kind": "audited_held_out_likelihood", "patience": 3, "episode": 2}"#,
    )
    .unwrap_err();
    assert!(err.to_string().contains("episode"), "{err}");
    // A likelihood that is not a number is never chosen over one that is.
    let mut nan = s.history.clone();
    nan[1].held_out_log_likelihood = Some(f64::NAN);
    for h in &mut nan {
        h.scripted_check = None;
    }
    let plain_rule = RewardSelection::BestHeldOutLikelihood { patience: 6 };
    assert_ne!(plain_rule.choose(&nan), 2);
    // A dataset with no demonstration is refused before any training.
    c.reward_selection =
        RewardSelection::AuditedHeldOutLikelihood { patience: 2, episodes: 1, scaling: RewardScaling::NonNegative };
    let mut unmarked = d.clone();
    unmarked.is_expert.iter_mut().for_each(|e| *e = false);
    let unmarked_out = scratch("audited-unmarked");
    let err = learn(&unmarked, Some(task), &c, &unmarked_out, &LearnOptions::default(), &mut |_| {}).unwrap_err();
    assert!(err.to_string().contains("no expert episode"), "{err}");
    assert!(!unmarked_out.join("iterations.csv").exists());
    for dir in [plain, out, parted] {
        std::fs::remove_dir_all(dir).unwrap();
    }
}

#[test]
fn regressing_alternatives_makes_other_actions_at_expert_states_pay_less() {
    let task = Task::Hopper;
    let d = data(task);
    let mut c = config();
    c.outer_iterations = 3;
    c.q_steps = 400;
    c.reward_steps = 100;
    // (Without alternatives this gap was 0.08 on the same data; with 4 it is 0.95.)
    c.reward_alternatives = 4;
    let out = scratch("alternatives");
    learn(&d, None, &c, &out, &LearnOptions::default(), &mut |_| {}).unwrap();
    let mut model = RewardModel::load(&out.join("reward")).unwrap();
    let (o, a) = (d.obs_dim, d.act_dim);
    let rows: Vec<usize> = (0..d.len()).filter(|&i| d.is_expert[i]).collect();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
    let uniform: Vec<f32> = (0..rows.len() * a).map(|_| rand::Rng::gen_range(&mut rng, -1.0..1.0)).collect();
    let at = |own: bool| {
        DMatrix::from_fn(o + a, rows.len(), |r, col| {
            let i = rows[col];
            match (r < o, own) {
                (true, _) => d.obs(i)[r],
                (false, true) => d.action(i)[r - o],
                (false, false) => uniform[col * a + r - o],
            }
        })
    };
    let mean = |m: &DMatrix<f32>| m.iter().map(|&v| v as f64).sum::<f64>() / m.len() as f64;
    let (own, other) = (mean(&model.evaluate(&at(true))), mean(&model.evaluate(&at(false))));
    assert!(own > other + 0.4, "r at the expert's actions {own}, at uniform ones {other}");
    std::fs::remove_dir_all(&out).unwrap();
}

/// The contrast against D's non-expert part (a mixed D): the reward learnt with random episodes as negatives
/// pays them far below the demonstrator's transitions, much further below than the regression alone does; on
/// expert-only data the option is refused with its field and the fix named.
#[test]
fn data_negatives_lower_the_reward_of_the_non_expert_transitions() {
    let task = Task::Hopper;
    let d = data(task);
    let gap = |data_negatives: usize, name: &str| {
        let mut c = config();
        c.outer_iterations = 3;
        c.q_steps = 400;
        c.reward_steps = 100;
        c.contrast = (data_negatives > 0).then_some(Contrast {
            weight: 1.0,
            l2: 0.05,
            action_negatives: 0,
            state_negatives: 0,
            state_noise: 0.0,
            data_negatives,
        });
        let out = scratch(name);
        learn(&d, None, &c, &out, &LearnOptions::default(), &mut |_| {}).unwrap();
        let mut model = RewardModel::load(&out.join("reward")).unwrap();
        std::fs::remove_dir_all(&out).unwrap();
        let mean = |expert: bool, m: &mut RewardModel| {
            let rows: Vec<usize> = (0..d.len()).filter(|&i| d.is_expert[i] == expert).collect();
            let r = m.evaluate(&d.state_actions(&rows));
            r.iter().map(|&v| v as f64).sum::<f64>() / r.len() as f64
        };
        // In units of r_θ's spread on D, as SAC sees it.
        // Raw r_θ: both rewards regress onto the same kind of target on the demonstrations, which anchors their
        // level there (in stds of D a two-cluster reward cannot separate by more than 2).
        mean(true, &mut model) - mean(false, &mut model)
    };
    let (plain, contrasted) = (gap(0, "negatives-none"), gap(2, "negatives-data"));
    // (Measured: 1.18 without, 7.84 with.)
    assert!(contrasted > 3.0 * plain.max(0.1), "demonstrator over random: {contrasted} with, {plain} without");

    let mut expert_only = d.clone();
    expert_only.is_expert.iter_mut().for_each(|e| *e = true);
    let mut c = config();
    c.contrast = Some(Contrast {
        weight: 1.0,
        l2: 0.05,
        action_negatives: 0,
        state_negatives: 0,
        state_noise: 0.0,
        data_negatives: 1,
    });
    let out = scratch("negatives-refused");
    let err = learn(&expert_only, None, &c, &out, &LearnOptions::default(), &mut |_| {}).unwrap_err().to_string();
    assert!(err.contains("contrast.data_negatives") && err.contains("--kind mixed"), "{err}");
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn the_gated_preset_saves_a_reward_that_pays_in_full_on_the_demonstrations_and_little_far_from_them() {
    use bicql_core::bicql::Preset;
    let task = Task::Hopper;
    let d = data(task);
    let out = scratch("gated");
    let config = Preset::Gated
        .apply(Some(task), BiCqlConfig { outer_iterations: 2, q_steps: 200, reward_steps: 50, ..config() });
    assert_eq!(Preset::Paper.apply(Some(task), config.clone()).support_gate, None);
    learn(&d, Some(task), &config, &out, &LearnOptions::default(), &mut |_| {}).unwrap();
    let gated = RewardModel::load(&out.join("reward")).unwrap().scaled(RewardScaling::NonNegative);
    let support = gated.support.clone().expect("the gated preset saves the support");
    assert_eq!(support.len(), d.expert_indices().len());
    // The preset's gate is the occupancy one: each point pays for 1000/|D_E| steps per episode.
    assert!(gated.card.support.is_some() && gated.describe().contains("gated by the occupancy"));
    assert_eq!(support.capacity, Some(bicql_core::bicql::EPISODE_STEPS as f64 / support.len() as f64));
    // Every iteration's reward carries it too (each folder loads on its own).
    assert!(RewardModel::load(&out.join("rewards/iteration_001")).unwrap().support.is_some());
    let ungated = gated.clone().with_support(None).scaled(RewardScaling::NonNegative);
    let pay = |m: &RewardModel, obs: &[f64], act: &[f64]| m.clone().reward(obs, act, &[], 0.0);
    // On a demonstration the gate is 1: the same reward as ungated.
    let i = d.expert_indices()[5];
    let (obs, act): (Vec<f64>, Vec<f64>) =
        (d.obs(i).iter().map(|&v| v as f64).collect(), d.action(i).iter().map(|&v| v as f64).collect());
    assert!((pay(&gated, &obs, &act) - pay(&ungated, &obs, &act)).abs() < 1e-9);
    // Far from every demonstration (every observation shifted by 50 of its stds) it pays a
    // small fraction of the ungated reward, never more.
    let far: Vec<f64> = obs.iter().zip(&support.std).map(|(o, s)| o + 50.0 * *s as f64).collect();
    let (g, u) = (pay(&gated, &far, &act), pay(&ungated, &far, &act));
    assert!(g.abs() <= 0.01 * u.abs() + 1e-9, "gated {g} vs ungated {u}");
    // The occupancy state travels through a checkpoint: a reward restored mid-episode pays the rest
    // of the episode exactly as the uninterrupted one (what SAC's exact resume relies on).
    let row = |k: usize| -> (Vec<f64>, Vec<f64>) {
        let i = d.expert_indices()[k];
        (d.obs(i).iter().map(|&v| v as f64).collect(), d.action(i).iter().map(|&v| v as f64).collect())
    };
    let mut first = gated.clone();
    first.episode_start();
    let (o, a) = row(0);
    for _ in 0..7 {
        first.reward(&o, &a, &[], 0.0);
    }
    let (tensors, state) = first.checkpoint().expect("the occupancy gate has a state");
    let mut resumed = RewardModel::load(&out.join("reward")).unwrap().scaled(RewardScaling::NonNegative);
    resumed.restore(&tensors, &state).unwrap();
    for k in 0..5 {
        let (o, a) = row(k);
        assert_eq!(first.reward(&o, &a, &[], 0.0), resumed.reward(&o, &a, &[], 0.0), "step {k} after the restore");
    }
    // Standing on one demonstration step uses its capacity up: the same step pays less the 8th time.
    let mut fresh = gated.clone();
    fresh.episode_start();
    let (o, a) = row(0);
    let once = fresh.reward(&o, &a, &[], 0.0);
    let paid: Vec<f64> = (0..40).map(|_| fresh.reward(&o, &a, &[], 0.0)).collect();
    assert!(paid[39] < once, "{once} then {paid:?}");
    // A support that does not fit the reward's inputs is refused by name.
    let card_path = out.join("reward/reward.json");
    let mut card: serde_json::Value = serde_json::from_slice(&std::fs::read(&card_path).unwrap()).unwrap();
    card["support"]["mean"] = serde_json::json!([0.0, 1.0]);
    std::fs::write(&card_path, serde_json::to_vec(&card).unwrap()).unwrap();
    let err = RewardModel::load(&out.join("reward")).unwrap_err().to_string();
    assert!(err.contains("support.safetensors") || err.contains("support"), "{err}");
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn potential_shaping_is_saved_with_the_reward_and_paid_beside_it_not_in_it() {
    use bicql_core::bicql::{PotentialShapingConfig, Preset};
    let task = Task::Hopper;
    let d = data(task);
    let out = scratch("shaped");
    let base = BiCqlConfig { outer_iterations: 1, q_steps: 50, reward_steps: 20, ..config() };
    let shaped = BiCqlConfig {
        potential_shaping: Some(PotentialShapingConfig { scale: 4.0, width: 3.0 }),
        ..Preset::Gated.apply(Some(task), base.clone())
    };
    learn(&d, Some(task), &shaped, &out.join("shaped"), &LearnOptions::default(), &mut |_| {}).unwrap();
    let gated = Preset::Gated.apply(Some(task), base);
    learn(&d, Some(task), &gated, &out.join("gated"), &LearnOptions::default(), &mut |_| {}).unwrap();
    let load =
        |name: &str| RewardModel::load(&out.join(name).join("reward")).unwrap().scaled(RewardScaling::NonNegative);
    let (mut with, mut without) = (load("shaped"), load("gated"));
    assert!(with.describe().contains("shaped toward the demonstrations' states by a potential of scale 4"));
    assert_eq!(without.shaping(&[0.0; 11], &[0.0; 11], false, 0.99), 0.0, "no shaping, nothing paid beside");
    let potential = with.shaping.clone().expect("the shaping is saved");
    assert_eq!(potential.support().unwrap().len(), d.expert_indices().len());
    let f64s = |xs: &[f32]| xs.iter().map(|&v| v as f64).collect::<Vec<f64>>();
    let i = d.expert_indices()[3];
    let (s, a, s2) = (f64s(d.obs(i)), f64s(d.action(i)), f64s(d.next_obs(i)));
    // The reward itself is the gated one (shaping is learned nothing from: same learner, same bits).
    assert_eq!(with.reward(&s, &a, &s2, 0.0), without.reward(&s, &a, &s2, 0.0));
    // Beside it: γΦ(s') − Φ(s), with Φ = β on a demonstration state and Φ(terminal) = 0.
    let mut phi = potential.clone();
    let (here, next) = (phi.potential(&s), phi.potential(&s2));
    assert!((here - 4.0).abs() < 1e-4 && (next - 4.0).abs() < 1e-4, "{here} {next}");
    assert_eq!(with.shaping(&s, &s2, false, 0.9), 0.9 * next - here);
    assert_eq!(with.shaping(&s, &s2, true, 0.9), -here);
    // A shaping whose points are missing is refused by the file's name.
    std::fs::remove_file(out.join("shaped/reward/shaping.safetensors")).unwrap();
    let err = RewardModel::load(&out.join("shaped/reward")).unwrap_err().to_string();
    assert!(err.contains("shaping.safetensors"), "{err}");
    // A shaping scale out of range is refused by the config's field name.
    let bad = BiCqlConfig { potential_shaping: Some(PotentialShapingConfig { scale: -1.0, width: 3.0 }), ..config() };
    let err = learn(&d, Some(task), &bad, &out.join("bad"), &LearnOptions::default(), &mut |_| {}).unwrap_err();
    assert!(err.to_string().contains("potential_shaping.scale"), "{err}");
    let _ = std::fs::remove_dir_all(&out);
}

/// A short learner for the tests of the options: 2 outer iterations of 100 critic and 50 reward steps.
fn short() -> BiCqlConfig {
    BiCqlConfig { outer_iterations: 2, q_steps: 100, reward_steps: 50, ..config() }
}

#[test]
fn input_normalisation_learns_as_on_standardised_data_and_saves_a_reward_on_raw_states() {
    let task = Task::HalfCheetah;
    let raw = data(task);
    let normaliser = StateNormaliser::fit(&raw);
    let standardised = normaliser.apply(&raw);
    // The states are far from standard as generated (HalfCheetah's velocities), so the option changes what is learned.
    assert!(normaliser.std.iter().any(|&s| (s - 1.0).abs() > 0.5), "{:?}", normaliser.std);
    let (on, off) = (scratch("normalised"), scratch("pre-standardised"));
    let with = BiCqlConfig { input_normalisation: true, ..short() };
    let a = learn(&raw, Some(task), &with, &on, &LearnOptions::default(), &mut |_| {}).unwrap();
    let b = learn(&standardised, Some(task), &short(), &off, &LearnOptions::default(), &mut |_| {}).unwrap();
    // The same learner on the same standardised numbers: every diagnostic bit for bit.
    assert_eq!(a.history, b.history);
    // The saved reward takes raw states: on them it pays what the other run's pays on standardised ones.
    let rows: Vec<usize> = (0..raw.len()).step_by(7).collect();
    let from_raw = RewardModel::load(&on.join("reward")).unwrap().evaluate(&raw.state_actions(&rows));
    let from_standardised =
        RewardModel::load(&off.join("reward")).unwrap().evaluate(&standardised.state_actions(&rows));
    let scale = from_standardised.amax().max(1.0);
    assert!((from_raw - &from_standardised).amax() < 1e-3 * scale);
    // And on raw states the other run's reward pays something else: the option is not a no-op.
    let unfolded = RewardModel::load(&off.join("reward")).unwrap().evaluate(&raw.state_actions(&rows));
    assert!((unfolded - from_standardised).amax() > 1e-2 * scale);
    // The option is named in the run's config only when on.
    let config_json = |dir: &std::path::Path| std::fs::read_to_string(dir.join("config.json")).unwrap();
    assert!(config_json(&on).contains("\"input_normalisation\": true"));
    assert!(!config_json(&off).contains("input_normalisation"));
    for dir in [on, off] {
        let _ = std::fs::remove_dir_all(dir);
    }
}

/// The mean input-gradient norm of a saved (ReLU, linear-output) reward at `x`.
fn mean_input_gradient_norm(reward: &std::path::Path, x: &DMatrix<f32>) -> f64 {
    let model = RewardModel::load(reward).unwrap();
    let bicql_core::reward::RewardNets::Mlp(net) = &model.nets else { panic!("an unbounded reward net") };
    let mut tape = bicql_core::nn::MlpTape::default();
    net.forward(x, &mut tape);
    let ones = DMatrix::from_element(1, x.ncols(), 1.0f32);
    let mode = bicql_core::nn::GradMode::Skip;
    net.backward(&mut tape, &ones, &mut net.zero_grads(), mode, bicql_core::nn::InputGrad::Compute);
    let g = tape.input_grad().unwrap();
    g.column_iter().map(|c| c.norm() as f64).sum::<f64>() / x.ncols() as f64
}

#[test]
fn the_gradient_penalty_flattens_the_reward_around_the_demonstrations_and_is_validated() {
    let task = Task::Hopper;
    let d = data(task);
    let (plain_dir, penalised_dir) = (scratch("no-penalty"), scratch("penalty"));
    let penalty = RewardGradientPenalty { weight: 100.0, max_norm: 0.05, state_noise: 1.0 };
    let penalised = BiCqlConfig { reward_gradient_penalty: Some(penalty), ..short() };
    learn(&d, Some(task), &short(), &plain_dir, &LearnOptions::default(), &mut |_| {}).unwrap();
    learn(&d, Some(task), &penalised, &penalised_dir, &LearnOptions::default(), &mut |_| {}).unwrap();
    // At the demonstrations' states with uniform actions (between the data and its negatives).
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
    let expert: Vec<usize> = (0..d.len()).filter(|&i| d.is_expert[i]).step_by(3).collect();
    let mut x = d.state_actions(&expert);
    for j in 0..x.ncols() {
        for a in d.obs_dim..x.nrows() {
            x[(a, j)] = rand::Rng::gen_range(&mut rng, -1.0..1.0);
        }
    }
    let (plain, flat) = (
        mean_input_gradient_norm(&plain_dir.join("reward"), &x),
        mean_input_gradient_norm(&penalised_dir.join("reward"), &x),
    );
    assert!(flat < 0.5 * plain, "penalised {flat} against {plain}");
    // Left out of config files when off; refused with its field named when out of range.
    assert!(!serde_json::to_string(&short()).unwrap().contains("gradient_penalty"));
    let bad = BiCqlConfig {
        reward_gradient_penalty: Some(RewardGradientPenalty { max_norm: f64::NAN, ..penalty }),
        ..short()
    };
    let err = learn(&d, Some(task), &bad, &scratch("bad-penalty"), &LearnOptions::default(), &mut |_| {}).unwrap_err();
    assert!(err.to_string().contains("reward_gradient_penalty.max_norm"), "{err}");
    for dir in [plain_dir, penalised_dir] {
        let _ = std::fs::remove_dir_all(dir);
    }
}
