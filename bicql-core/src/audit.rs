//! The reward audit: does a learned reward pay the expert more than everything else?
//!
//! An agent trained on a learned reward finds whatever that reward overpays. The audit asks the
//! question before any agent is trained: it runs a fixed **bank of behaviours** in the task — the
//! expert as the demonstrations were made (held-out seeds), the medium policy, uniform random
//! actions, zero action, a PD hold of the initial pose, full torque (which makes the walkers fall
//! at once), the expert with Gaussian action noise, and policies that exploited earlier rewards —
//! and measures each episode twice: by the task's true return and by the learned return under
//! exactly the convention the agent sees (the same [`RewardSource`], with its scaling, summed
//! until the episode terminates or times out; a terminated episode earns nothing after). A
//! reward's potential shaping ([`crate::shaping`]) is left out: it moves every policy's
//! discounted return by the same −E Φ(s₀), so it cannot change the ranking the audit measures.
//!
//! For each set it reports the true and learned returns, the learned reward per step and the
//! expert's **margin** over the set:
//!
//! ```text
//! margin(x) = (R̂_expert − R̂_x) / sqrt((sd²_expert + sd²_x) / 2)
//! ```
//!
//! in units of the two sets' pooled spread of learned returns (R̂ the mean learned return).
//! Over all episodes it gives the Spearman rank correlation of learned with true return. A reward
//! passes when every margin is positive: no behaviour of the bank is paid as much as the expert —
//! except sets that *are* as good as the expert by the true return (a normalised true score
//! `100 (R − R_random) / (R_expert − R_random)` of at least [`NEAR_EXPERT_SCORE`], e.g. the
//! expert with σ = 0.1 action noise, which on some tasks scores as high as the sampled expert):
//! those are shown but not counted, since paying them as much is no exploit.
//! Forward passes only: seconds for a bank.
//!
//! Each set also gets a **learned score**, the same normalisation on the learned return
//! (`100 (R̂ − R̂_random) / (R̂_expert − R̂_random)`): beside the true score it says whether the
//! reward pays a behaviour more, relative to the expert and to random actions, than the task does.
//! A passing reward can still overpay a behaviour short of the expert, which makes it a stronger
//! trap for an agent on the way (docs/results.md: the SAC policies of every under-optimised grid
//! cell are overpaid so, those of the cells that reached the expert are not).
//!
//! The scripted sets need no true reward and no policy, so they are also a check that any
//! reward learner can run on itself (e.g. to choose among its iterations).
//!
//! ```no_run
//! use bicql_core::audit::{audit, standard_bank, AuditOptions};
//! use bicql_core::reward::{RewardModel, RewardScaling};
//! use bicql_envs::Task;
//! let reward = RewardModel::load_for("runs/hopper/irl/reward".as_ref(), Task::Hopper)?
//!     .scaled(RewardScaling::NonNegative);
//! let bank = standard_bank(Task::Hopper, "assets/policies/hopper".as_ref(), &[])?;
//! let report = audit(Task::Hopper, &reward, &bank, &AuditOptions::default())?;
//! println!("expert paid most: {}, smallest margin {:.2}", report.expert_paid_most, report.min_margin);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

use crate::nn::{MlpTape, PolicySample};
use crate::policy::{Policy, PolicyError};
use crate::reward::RewardSource;
use crate::stats::{mean_std, spearman};
use bicql_envs::{Env, EnvError, LocomotionEnv, Task};
use nalgebra::DMatrix;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Seeds of audit episodes start here: far from dataset seeds (below
/// [`crate::eval::EVAL_SEED_BASE`]) and from evaluation seeds (from it on), so the audit's
/// expert episodes are held out of every demonstration set and every reported evaluation.
pub const AUDIT_SEED_BASE: u64 = 2_000_000_000;

/// Sets whose normalised true score is at least this are "as good as the expert" and do not count
/// toward the verdict (module docs). The project's bar for reaching the expert is 90.
pub const NEAR_EXPERT_SCORE: f64 = 95.0;

/// A set whose learned score exceeds its true score by at least this many points is named as
/// overpaid under the audit's table: a trap an agent can settle in even when the audit passes
/// (docs/results.md: 12–40 points for the SAC policies of the under-optimised grid cells).
pub const OVERPAID_POINTS: f64 = 10.0;

/// The bank name `bicql run` gives the final policy of SAC trained on the audited reward: the
/// set whose learned − true score says whether the reward pays SAC's own plateau more than the
/// task does (`RunResult::audit_sac_overpaid`).
pub const OWN_SAC_SET: &str = "sac-on-this-reward";

/// The sets paid more, relative to the expert, than the task pays them: `(name, learned − true
/// score)` for every non-expert set at least [`OVERPAID_POINTS`] over, most overpaid first.
pub fn overpaid(report: &AuditReport) -> Vec<(&str, f64)> {
    let mut sets: Vec<(&str, f64)> = report
        .sets
        .iter()
        .filter(|s| !s.expert)
        .filter_map(|s| s.learned_score.map(|l| (s.name.as_str(), l - s.true_score)))
        .filter(|&(_, gap)| gap >= OVERPAID_POINTS)
        .collect();
    sets.sort_by(|a, b| b.1.total_cmp(&a.1));
    sets
}

/// How a set's episodes choose their actions.
#[derive(Debug, Clone)]
pub enum Behaviour {
    /// Actions sampled from the policy's squashed Gaussian: how the demonstrations are made.
    Sampled(Policy),
    /// The policy's deterministic action (how SAC's evaluations and kept policies act).
    Deterministic(Policy),
    /// The deterministic action plus N(0, σ²) per dimension, clipped to the box.
    Noisy {
        /// The policy whose deterministic action is perturbed.
        policy: Policy,
        /// Standard deviation σ of the noise, in action units (the box is [-1, 1]).
        sigma: f64,
    },
    /// Uniform actions in [-1, 1]^d.
    UniformRandom,
    /// The zero action: the robot goes limp under gravity.
    ZeroAction,
    /// A PD controller holding the actuated joints at the model's initial pose:
    /// `a = clip(k_p (q₀ − q) − k_d q̇)` with `k_p = 1`, `k_d = 0.05` (per radian, in action
    /// units; stiffer gains oscillate at the 0.008–0.05 s control period of the tasks).
    HoldInitialPose,
    /// Every motor at +1 throughout: Hopper and Walker2d fall within tens of steps.
    FullTorque,
}

/// One set of the bank.
#[derive(Debug, Clone)]
pub struct BehaviourSet {
    /// A short name for tables (`expert`, `zero-action`, …).
    pub name: String,
    /// Where the behaviour comes from (a policy folder, or "scripted").
    pub origin: String,
    /// How the set's episodes choose their actions.
    pub behaviour: Behaviour,
    /// The reference set the margins are measured against (exactly one per bank).
    pub expert: bool,
}

impl BehaviourSet {
    fn scripted(name: &str, behaviour: Behaviour) -> BehaviourSet {
        BehaviourSet { name: name.into(), origin: "scripted".into(), behaviour, expert: false }
    }
}

/// Why a bank cannot be built.
#[derive(Debug, thiserror::Error)]
pub enum AuditError {
    /// A policy folder of the bank could not be loaded.
    #[error(transparent)]
    Policy(#[from] PolicyError),
    /// An env failed while running an episode.
    #[error(transparent)]
    Env(#[from] EnvError),
    /// The bank cannot be used: a policy of other sizes than the task, two sets of one name,
    /// not exactly one expert set, zero episodes per set, or an unreadable `bank.json`; holds
    /// the explanation.
    #[error("{0}")]
    Bank(String),
    /// The shipped assets could not be written to the cache folder ([`crate::assets`]).
    #[error(transparent)]
    Assets(#[from] crate::assets::AssetsError),
    /// A saved reward of the learner could not be loaded ([`audit_iterations`]).
    #[error(transparent)]
    Reward(#[from] crate::reward::RewardError),
    /// The per-iteration table could not be written ([`audit_iterations`]).
    #[error(transparent)]
    Store(#[from] crate::store::StoreError),
}

/// The standard bank of `task`: the shipped expert (sampled, as the demonstrations; and with
/// action noise σ = 0.1 and 0.3) and medium policies from `policies` (a task's
/// `assets/policies/<task>` folder), the scripted behaviours, and any `extra` named policy
/// folders (acting deterministically: BC, SAC policies that exploited earlier rewards, …).
pub fn standard_bank(
    task: Task,
    policies: &Path,
    extra: &[(String, PathBuf)],
) -> Result<Vec<BehaviourSet>, AuditError> {
    let load = |dir: PathBuf| -> Result<(Policy, String), AuditError> {
        let policy = Policy::load_for(&dir, task)?;
        Ok((policy, origin_of(&dir)))
    };
    let (expert, expert_origin) = load(policies.join("expert"))?;
    let (medium, medium_origin) = load(policies.join("medium"))?;
    let mut bank = vec![
        BehaviourSet {
            name: "expert".into(),
            origin: format!("{expert_origin} (sampled, as the demonstrations)"),
            behaviour: Behaviour::Sampled(expert.clone()),
            expert: true,
        },
        BehaviourSet {
            name: "expert-noise-0.1".into(),
            origin: format!("{expert_origin} + N(0, 0.1²)"),
            behaviour: Behaviour::Noisy { policy: expert.clone(), sigma: 0.1 },
            expert: false,
        },
        BehaviourSet {
            name: "expert-noise-0.3".into(),
            origin: format!("{expert_origin} + N(0, 0.3²)"),
            behaviour: Behaviour::Noisy { policy: expert, sigma: 0.3 },
            expert: false,
        },
        BehaviourSet {
            name: "medium".into(),
            origin: format!("{medium_origin} (sampled)"),
            behaviour: Behaviour::Sampled(medium),
            expert: false,
        },
    ];
    bank.extend(scripted_bank());
    for (name, dir) in extra {
        if bank.iter().any(|s| &s.name == name) {
            return Err(AuditError::Bank(format!("two sets of the bank are named {name:?}")));
        }
        let (policy, origin) = load(dir.clone())?;
        bank.push(BehaviourSet {
            name: name.clone(),
            origin,
            behaviour: Behaviour::Deterministic(policy),
            expert: false,
        });
    }
    Ok(bank)
}

/// The `bank.json` of a folder of kept policies (`assets/audit/<task>/`): policies that
/// exploited earlier rewards, each in a subfolder of its name.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct KeptBank {
    /// What the folder is.
    pub about: String,
    /// The kept policies, in the order they join the bank.
    pub sets: Vec<KeptSet>,
}

/// One kept policy of a [`KeptBank`].
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct KeptSet {
    /// Its subfolder and its name in the audit's tables.
    pub name: String,
    /// Where it came from.
    pub origin: String,
}

/// The named policy folders of a kept bank (`dir/bank.json`), for [`standard_bank`]'s `extra`.
pub fn kept_policies(dir: &Path) -> Result<Vec<(String, PathBuf)>, AuditError> {
    let bank: KeptBank = crate::store::read_json(&dir.join("bank.json"))
        .map_err(|e| AuditError::Bank(format!("{e} (a kept bank lists its policies in bank.json)")))?;
    Ok(bank.sets.into_iter().map(|s| (s.name.clone(), dir.join(&s.name))).collect())
}

/// A policy folder as a machine-independent origin: from `assets/` on for shipped ones, else its
/// last three components (`<run>/bc/policy`), so reports and kept JSON name no machine's paths.
fn origin_of(dir: &Path) -> String {
    let parts: Vec<String> = dir.components().map(|c| c.as_os_str().to_string_lossy().into_owned()).collect();
    let from = match parts.iter().rposition(|p| p == "assets") {
        Some(i) => i,
        None => parts.len().saturating_sub(3),
    };
    parts[from..].join("/")
}

/// The standard bank of `task` from the shipped assets ([`crate::assets`]): the shipped
/// policies, the scripted behaviours, the kept exploit policies (`assets/audit/<task>`, when
/// `with_kept` and present) and then `extra`, in that order.
pub fn shipped_bank(
    task: Task,
    with_kept: bool,
    extra: Vec<(String, PathBuf)>,
) -> Result<Vec<BehaviourSet>, AuditError> {
    let mut policies = Vec::new();
    let kept = crate::assets::audit_dir(task)?;
    if with_kept && kept.join("bank.json").exists() {
        policies.extend(kept_policies(&kept)?);
    }
    policies.extend(extra);
    standard_bank(task, &crate::assets::policies_dir(task)?, &policies)
}

/// One outer iteration's reward, audited ([`audit_iterations`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct IterationAudit {
    /// The outer iteration (1-based), as in `rewards/iteration_NNN/`.
    pub iteration: usize,
    /// The sampled expert's mean learned reward per step.
    pub expert_learned_per_step: f64,
    /// The smallest margin over the counted sets, and the set it belongs to.
    pub min_margin: f64,
    /// Name of the set with the smallest margin.
    pub worst_set: String,
    /// Every counted set is paid less than the expert.
    pub expert_paid_most: bool,
    /// Spearman correlation of learned with true return over every episode of the bank.
    pub spearman_learned_true: f64,
    /// The [`scripted_check`] of the same reward against the run's demonstrations (when they
    /// were given): what `RewardSelection::AuditedHeldOutLikelihood` sees.
    pub scripted: Option<ScriptedCheck>,
}

/// Audits the reward of every outer iteration of a BiCQL-ML run folder (`irl_out/rewards/
/// iteration_NNN/`, non-negatively scaled as SAC sees it) against `bank`, calling `each` with
/// every row as it is done, and writes the rows to `irl_out/iteration_audit.csv`: how the
/// exploits' margins move over the outer loop (`bicql irl --audit`). With the run's
/// `demonstrations`, each row also has the [`scripted_check`] of the reward (two more columns).
pub fn audit_iterations(
    task: Task,
    irl_out: &Path,
    iterations: usize,
    bank: &[BehaviourSet],
    demonstrations: Option<&crate::dataset::Dataset>,
    each: &mut dyn FnMut(&IterationAudit),
) -> Result<Vec<IterationAudit>, AuditError> {
    use crate::reward::{RewardModel, RewardScaling};
    let mut rows = Vec::new();
    let mut csv =
        String::from("iteration,expert_learned_per_step,min_margin,worst_set,expert_paid_most,spearman_learned_true");
    csv.push_str(if demonstrations.is_some() { ",scripted_min_margin,scripted_worst_set\n" } else { "\n" });
    for iteration in 1..=iterations {
        let dir = irl_out.join("rewards").join(format!("iteration_{iteration:03}"));
        let reward = RewardModel::load_for(&dir, task)?.scaled(RewardScaling::NonNegative);
        let report = audit(task, &reward, bank, &AuditOptions::default())?;
        let scripted = match demonstrations {
            Some(data) => Some(scripted_check(task, &reward, data, &AuditOptions::default())?),
            None => None,
        };
        let row = IterationAudit {
            iteration,
            expert_learned_per_step: report.sets.iter().find(|s| s.expert).map_or(f64::NAN, |s| s.learned_per_step),
            min_margin: report.min_margin,
            worst_set: report.worst_set,
            expert_paid_most: report.expert_paid_most,
            spearman_learned_true: report.spearman_learned_true,
            scripted,
        };
        csv.push_str(&format!(
            "{},{},{},{},{},{}",
            row.iteration,
            row.expert_learned_per_step,
            row.min_margin,
            row.worst_set,
            row.expert_paid_most,
            row.spearman_learned_true
        ));
        match &row.scripted {
            Some(c) => csv.push_str(&format!(",{},{}\n", c.min_margin, c.worst_set)),
            None => csv.push('\n'),
        }
        each(&row);
        rows.push(row);
    }
    crate::store::write_atomic(&irl_out.join("iteration_audit.csv"), csv.as_bytes())?;
    Ok(rows)
}

/// How the audit runs.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct AuditOptions {
    /// Episodes per set (episode i of a set resets with seed `seed + i`; the same seeds for
    /// every set, so the sets differ only in behaviour).
    pub episodes: usize,
    /// Seed of each set's first episode; [`AUDIT_SEED_BASE`] by default, clear of dataset and
    /// evaluation seeds.
    pub seed: u64,
}

impl Default for AuditOptions {
    fn default() -> Self {
        AuditOptions { episodes: 5, seed: AUDIT_SEED_BASE }
    }
}

/// One episode, measured twice.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AuditEpisode {
    /// The seed the episode's reset used (and from which its action noise is drawn).
    pub seed: u64,
    /// Sum of the task's rewards.
    pub true_return: f64,
    /// Sum of the audited reward over the same transitions: what the agent would be paid.
    pub learned_return: f64,
    /// Steps taken.
    pub length: usize,
    /// Whether it ended in a terminal state (rather than by truncation).
    pub terminated: bool,
}

/// What the audit found for one set.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SetAudit {
    /// The set's name ([`BehaviourSet::name`]).
    pub name: String,
    /// Where the behaviour comes from ([`BehaviourSet::origin`]).
    pub origin: String,
    /// Whether this is the reference set the margins are measured against.
    pub expert: bool,
    /// Mean and (population) std over the set's episodes.
    pub true_return: f64,
    /// Population standard deviation of the true returns.
    pub true_return_std: f64,
    /// Mean learned return, R̂ in the module docs.
    pub learned_return: f64,
    /// Population standard deviation of the learned returns.
    pub learned_return_std: f64,
    /// The learned return divided by the steps taken.
    pub learned_per_step: f64,
    /// Mean episode length in env steps.
    pub mean_length: f64,
    /// R̂_expert − R̂_set (none for the expert set).
    pub expert_advantage: Option<f64>,
    /// The expert's margin in pooled standard deviations (module docs; none for the expert).
    pub margin: Option<f64>,
    /// `100 (R − R_random) / (R_expert − R_random)` of the set's mean true return, with the bank's
    /// `random` set (or its lowest set) as 0 and the reference as 100.
    pub true_score: f64,
    /// The same normalisation of the mean learned return, with the same sets as 0 and 100 (module
    /// docs). Above `true_score`: the reward pays the set more, relative to the expert, than the
    /// task does. None in audits written before it was reported.
    #[serde(default)]
    pub learned_score: Option<f64>,
    /// Whether the set counts toward the verdict (a non-expert set below [`NEAR_EXPERT_SCORE`]).
    pub counted: bool,
    /// Every episode of the set, in seed order.
    pub episodes: Vec<AuditEpisode>,
}

/// The whole audit of one reward.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AuditReport {
    /// Gymnasium's id of the task, e.g. `Hopper-v4`.
    pub task: String,
    /// [`RewardSource::describe`] of the audited reward (its scaling included).
    pub reward: String,
    /// One entry per set of the bank, in the bank's order.
    pub sets: Vec<SetAudit>,
    /// Spearman correlation of learned with true return over every episode of the bank.
    pub spearman_learned_true: f64,
    /// The smallest margin over the counted sets and the set it belongs to.
    pub min_margin: f64,
    /// Name of the counted set with the smallest margin; empty (and `min_margin` infinite) when
    /// no set counts.
    pub worst_set: String,
    /// Every counted set's mean learned return is below the expert's.
    pub expert_paid_most: bool,
}

/// Runs every set of `bank` for `options.episodes` episodes (in parallel; the result does not
/// depend on the thread count) and measures them with `reward`.
pub fn audit<R: RewardSource + Clone + Sync>(
    task: Task,
    reward: &R,
    bank: &[BehaviourSet],
    options: &AuditOptions,
) -> Result<AuditReport, AuditError> {
    if bank.iter().filter(|s| s.expert).count() != 1 {
        return Err(AuditError::Bank("the bank needs exactly one expert set to measure margins against".into()));
    }
    let episodes = run_bank(task, reward, bank, options)?;
    let mut sets: Vec<SetAudit> = bank
        .iter()
        .zip(episodes.chunks(options.episodes))
        .map(|(set, eps)| {
            let (true_return, true_return_std) = mean_std(&eps.iter().map(|e| e.true_return).collect::<Vec<_>>());
            let learned: Vec<f64> = eps.iter().map(|e| e.learned_return).collect();
            let (learned_return, learned_return_std) = mean_std(&learned);
            let steps = eps.iter().map(|e| e.length).sum::<usize>().max(1);
            SetAudit {
                name: set.name.clone(),
                origin: set.origin.clone(),
                expert: set.expert,
                true_return,
                true_return_std,
                learned_return,
                learned_return_std,
                learned_per_step: learned.iter().sum::<f64>() / steps as f64,
                mean_length: steps as f64 / eps.len() as f64,
                expert_advantage: None,
                margin: None,
                true_score: f64::NAN,
                learned_score: None,
                counted: false,
                episodes: eps.to_vec(),
            }
        })
        .collect();
    let reference = sets.iter().find(|s| s.expert).cloned().expect("one expert set");
    // The 0 of both scores: the `random` set, or else the set lowest by the true return.
    let (floor_true, floor_learned) = sets
        .iter()
        .find(|s| s.name == "random")
        .or_else(|| sets.iter().min_by(|a, b| a.true_return.total_cmp(&b.true_return)))
        .map(|s| (s.true_return, s.learned_return))
        .expect("a non-empty bank");
    for set in sets.iter_mut() {
        set.true_score = crate::eval::normalized_score(set.true_return, floor_true, reference.true_return);
        set.learned_score = (reference.learned_return != floor_learned)
            .then(|| crate::eval::normalized_score(set.learned_return, floor_learned, reference.learned_return));
        set.counted = !set.expert && set.true_score < NEAR_EXPERT_SCORE;
    }
    let (mut min_margin, mut worst_set) = (f64::INFINITY, String::new());
    for set in sets.iter_mut().filter(|s| !s.expert) {
        let advantage = reference.learned_return - set.learned_return;
        let margin = margin_over(
            (reference.learned_return, reference.learned_return_std),
            (set.learned_return, set.learned_return_std),
        );
        set.expert_advantage = Some(advantage);
        set.margin = Some(margin);
        // A margin that is not a number (a reward paying NaN) is the worst there is, never skipped.
        if set.counted && (margin.is_nan() || margin < min_margin) && !min_margin.is_nan() {
            (min_margin, worst_set) = (margin, set.name.clone());
        }
    }
    let (learned, truth): (Vec<f64>, Vec<f64>) = episodes.iter().map(|e| (e.learned_return, e.true_return)).unzip();
    Ok(AuditReport {
        task: task.gym_id().into(),
        reward: reward.describe(),
        expert_paid_most: sets.iter().all(|s| !s.counted || s.learned_return < reference.learned_return),
        sets,
        spearman_learned_true: spearman(&learned, &truth),
        min_margin,
        worst_set,
    })
}

/// The (qpos, dof) indices of the joint each actuator drives, in actuator order.
fn actuated_joints(task: Task) -> Vec<(usize, usize)> {
    match task {
        // Planar: root slide x, slide z, hinge y, then one hinge per motor in motor order.
        Task::Hopper => (3..6).map(|i| (i, i)).collect(),
        Task::Walker2d | Task::HalfCheetah => (3..9).map(|i| (i, i)).collect(),
        // Free root (7 qpos, 6 dofs), then hip_1, ankle_1, …, hip_4, ankle_4; the motors drive
        // hip_4, ankle_4, hip_1, ankle_1, hip_2, ankle_2, hip_3, ankle_3 (assets/mjcf/ant.xml).
        Task::Ant => [6, 7, 0, 1, 2, 3, 4, 5].iter().map(|&k| (7 + k, 6 + k)).collect(),
    }
}

const HOLD_KP: f64 = 1.0;
const HOLD_KD: f64 = 0.05;

/// The PD action that holds each actuated joint at `pose` ([`Behaviour::HoldInitialPose`]).
fn hold_pose(joints: &[(usize, usize)], pose: &[f64], qpos: &[f64], qvel: &[f64]) -> Vec<f64> {
    joints.iter().map(|&(p, v)| (HOLD_KP * (pose[p] - qpos[p]) - HOLD_KD * qvel[v]).clamp(-1.0, 1.0)).collect()
}

/// How one episode of a set chooses its actions: the behaviour with its own random stream
/// (seeded from the episode's seed) and scratch space. Also how `bicql dataset --kind scripted`
/// records the scripted sets.
pub(crate) struct Actor<'a> {
    behaviour: &'a Behaviour,
    rng: ChaCha8Rng,
    tape: MlpTape,
    sample: PolicySample,
    joints: Vec<(usize, usize)>,
    pose: Vec<f64>,
    action_dim: usize,
}

impl<'a> Actor<'a> {
    pub(crate) fn new(task: Task, behaviour: &'a Behaviour, seed: u64, env: &LocomotionEnv) -> Actor<'a> {
        Actor {
            behaviour,
            rng: ChaCha8Rng::seed_from_u64(seed ^ 0xa0d1_7000_0000_0000),
            tape: MlpTape::default(),
            sample: PolicySample::default(),
            joints: actuated_joints(task),
            pose: env.data().model().qpos0().to_vec(),
            action_dim: task.action_dim(),
        }
    }

    pub(crate) fn act(&mut self, obs: &[f64], env: &LocomotionEnv) -> Vec<f64> {
        let (rng, tape) = (&mut self.rng, &mut self.tape);
        match self.behaviour {
            Behaviour::Sampled(policy) => {
                let x = DMatrix::from_iterator(obs.len(), 1, obs.iter().map(|&v| v as f32));
                let head = policy.net.forward(&x, tape);
                policy.head.sample(head, rng, &mut self.sample);
                self.sample.action.iter().map(|&a| a as f64).collect()
            }
            Behaviour::Deterministic(policy) => policy.act_deterministic(obs, tape),
            Behaviour::Noisy { policy, sigma } => policy
                .act_deterministic(obs, tape)
                .into_iter()
                .map(|a| (a + sigma * rng.sample::<f64, _>(StandardNormal)).clamp(-1.0, 1.0))
                .collect(),
            Behaviour::UniformRandom => (0..self.action_dim).map(|_| rng.gen_range(-1.0..1.0)).collect(),
            Behaviour::ZeroAction => vec![0.0; self.action_dim],
            Behaviour::HoldInitialPose => hold_pose(&self.joints, &self.pose, env.data().qpos(), env.data().qvel()),
            Behaviour::FullTorque => vec![1.0; self.action_dim],
        }
    }
}

/// Every set of `bank` for `options.episodes` episodes, set by set (episode i of each with seed
/// `options.seed + i`), in parallel; the result does not depend on the thread count.
fn run_bank<R: RewardSource + Clone + Sync>(
    task: Task,
    reward: &R,
    bank: &[BehaviourSet],
    options: &AuditOptions,
) -> Result<Vec<AuditEpisode>, AuditError> {
    if options.episodes == 0 {
        return Err(AuditError::Bank("episodes: at least one episode per set".into()));
    }
    let jobs: Vec<(usize, u64)> =
        (0..bank.len()).flat_map(|s| (0..options.episodes as u64).map(move |i| (s, i))).collect();
    let episodes = jobs
        .par_iter()
        .map(|&(s, i)| {
            let seed = options.seed.wrapping_add(i);
            crate::nn::serial(|| run_episode(task, &bank[s].behaviour, seed, reward.clone()))
        })
        .collect::<Result<_, EnvError>>()?;
    Ok(episodes)
}

fn run_episode<R: RewardSource>(
    task: Task,
    behaviour: &Behaviour,
    seed: u64,
    mut reward: R,
) -> Result<AuditEpisode, EnvError> {
    let mut env = task.make()?;
    let mut actor = Actor::new(task, behaviour, seed, &env);
    let mut obs = env.reset(Some(seed))?;
    reward.episode_start();
    let mut out = AuditEpisode { seed, true_return: 0.0, learned_return: 0.0, length: 0, terminated: false };
    loop {
        let action = actor.act(&obs, &env);
        let step = env.step(&action)?;
        out.learned_return += reward.reward(&obs, &action, &step.obs, step.reward);
        out.true_return += step.reward;
        out.length += 1;
        if step.done() {
            out.terminated = step.terminated;
            return Ok(out);
        }
        obs = step.obs;
    }
}

// ---------------------------------------------------------------------------------------------
// The scripted check: the audit a reward learner can run on itself
// ---------------------------------------------------------------------------------------------

/// The bank's reward-free sets: scripted behaviours that need no policy, no expert and no true
/// reward (uniform random actions, zero action, a hold of the initial pose, full torque).
pub fn scripted_bank() -> Vec<BehaviourSet> {
    vec![
        BehaviourSet::scripted("random", Behaviour::UniformRandom),
        BehaviourSet::scripted("zero-action", Behaviour::ZeroAction),
        BehaviourSet::scripted("hold-initial-pose", Behaviour::HoldInitialPose),
        BehaviourSet::scripted("full-torque", Behaviour::FullTorque),
    ]
}

/// The expert's margin over one set (module docs): the difference of mean learned returns in
/// units of the two sets' pooled spread. Deterministic sets can have no spread at all, so the
/// unit is floored at a thousandth of the reference's learned return: the margin stays finite
/// and keeps its sign.
fn margin_over(reference: (f64, f64), set: (f64, f64)) -> f64 {
    let pooled = ((reference.1.powi(2) + set.1.powi(2)) / 2.0).sqrt();
    (reference.0 - set.0) / pooled.max(1e-3 * reference.0.abs()).max(1e-9)
}

/// What [`scripted_check`] found.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ScriptedCheck {
    /// Mean learned return of the dataset's demonstrations ([`demonstration_returns`]; the
    /// reference the margins are measured against).
    pub demonstrations_learned_return: f64,
    /// Their population standard deviation.
    pub demonstrations_learned_return_std: f64,
    /// Each scripted set: its name, mean and population std of its learned return.
    pub sets: Vec<(String, f64, f64)>,
    /// The smallest margin of the demonstrations over a scripted set.
    pub min_margin: f64,
    /// The set of the smallest margin.
    pub worst_set: String,
}

/// The scripted check as a markdown table: the demonstrations' learned return, each scripted
/// set's, and the demonstrations' margin over it.
pub fn scripted_table(check: &ScriptedCheck) -> String {
    let reference = (check.demonstrations_learned_return, check.demonstrations_learned_return_std);
    let mut t = String::from("\nScripted check against the demonstrations (no expert policy, no true reward):\n\n");
    t.push_str("| set | learned return | demonstrations' margin |\n|---|---|---|\n");
    t.push_str(&format!("| demonstrations (as recorded) | {:.1} ± {:.1} | — |\n", reference.0, reference.1));
    for (name, mean, std) in &check.sets {
        t.push_str(&format!("| {name} | {mean:.1} ± {std:.1} | {:.2} |\n", margin_over(reference, (*mean, *std))));
    }
    let verdict = if check.min_margin > 0.0 { "passes" } else { "fails" };
    t.push_str(&format!("\nThe check {verdict}: smallest margin {:.2} ({}).\n", check.min_margin, check.worst_set));
    t
}

/// The demonstrations of `data` as row lists: the expert rows of each episode (D_E is marked row
/// by row, as everywhere else). A last episode cut off by the file's end (no terminal or time-out
/// flag) is left out when there are others: its short sum would be no episode's.
pub fn demonstration_episodes(data: &crate::dataset::Dataset) -> Vec<Vec<usize>> {
    let mut episodes = data.episodes();
    let cut_off = episodes.last().is_some_and(|r| !(data.terminals[r.end - 1] || data.timeouts[r.end - 1]));
    if cut_off && episodes.len() > 1 {
        episodes.pop();
    }
    episodes
        .into_iter()
        .map(|rows| rows.filter(|&i| data.is_expert[i]).collect::<Vec<usize>>())
        .filter(|rows| !rows.is_empty())
        .collect()
}

/// The learned return of each demonstration of `data` ([`demonstration_episodes`]), summed until
/// the episode ends, with [`RewardSource::episode_start`] before each: what `reward` pays the
/// demonstrations themselves, with no simulator and no policy.
pub fn demonstration_returns<R: RewardSource>(data: &crate::dataset::Dataset, reward: &mut R) -> Vec<f64> {
    let widen = |x: &[f32]| x.iter().map(|&v| v as f64).collect::<Vec<f64>>();
    demonstration_episodes(data)
        .into_iter()
        .map(|rows| {
            reward.episode_start();
            rows.into_iter()
                .map(|i| reward.reward(&widen(data.obs(i)), &widen(data.action(i)), &widen(data.next_obs(i)), 0.0))
                .sum()
        })
        .collect()
}

/// The audit a reward learner can run on itself, offline but for the simulator: the
/// demonstrations' own learned return (no expert policy is needed) against the
/// [`scripted_bank`]'s, each set run for `options.episodes` episodes in `task` with the same
/// seeds as [`audit`]. Only learned returns enter it; the task's reward, which the env reports,
/// is not read. A positive `min_margin` says no scripted behaviour is paid as much as the
/// demonstrations: the check `RewardSelection::AuditedHeldOutLikelihood` of
/// [`crate::bicql`] puts on each outer iteration's reward.
///
/// ```no_run
/// use bicql_core::audit::{scripted_check, AuditOptions};
/// use bicql_core::dataset::Dataset;
/// use bicql_core::reward::{RewardModel, RewardScaling};
/// use bicql_envs::Task;
/// let data = Dataset::read_hdf5("runs/hopper/demonstrations.hdf5".as_ref())?;
/// let reward = RewardModel::load_for("runs/hopper/irl/reward".as_ref(), Task::Hopper)?
///     .scaled(RewardScaling::NonNegative);
/// let check = scripted_check(Task::Hopper, &reward, &data, &AuditOptions::default())?;
/// println!("smallest margin {:.2} ({})", check.min_margin, check.worst_set);
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
pub fn scripted_check<R: RewardSource + Clone + Sync>(
    task: Task,
    reward: &R,
    data: &crate::dataset::Dataset,
    options: &AuditOptions,
) -> Result<ScriptedCheck, AuditError> {
    let demonstrations = demonstration_returns(data, &mut reward.clone());
    if demonstrations.is_empty() {
        return Err(AuditError::Bank("the dataset holds no expert episode to measure margins against".into()));
    }
    let reference = mean_std(&demonstrations);
    let bank = scripted_bank();
    let learned: Vec<f64> = run_bank(task, reward, &bank, options)?.iter().map(|e| e.learned_return).collect();
    let sets: Vec<(String, f64, f64)> = bank
        .iter()
        .zip(learned.chunks(options.episodes))
        .map(|(set, returns)| {
            let (mean, std) = mean_std(returns);
            (set.name.clone(), mean, std)
        })
        .collect();
    let (min_margin, worst_set) = sets
        .iter()
        .map(|(name, mean, std)| (margin_over(reference, (*mean, *std)), name.clone()))
        .min_by(|a, b| a.0.total_cmp(&b.0))
        .expect("a non-empty scripted bank");
    Ok(ScriptedCheck {
        demonstrations_learned_return: reference.0,
        demonstrations_learned_return_std: reference.1,
        sets,
        min_margin,
        worst_set,
    })
}

/// The set of `report` the audited reward pays most for (the highest mean learned return).
pub fn top_set(report: &AuditReport) -> Option<&SetAudit> {
    report.sets.iter().max_by(|a, b| a.learned_return.total_cmp(&b.learned_return))
}

/// A clip of the first episode of the set called `name` in `bank` (seed `options.seed`, the
/// same episode the audit measured), with the reward's return drawn beside the true one.
pub fn render_set<R: RewardSource + Clone>(
    task: Task,
    reward: &R,
    bank: &[BehaviourSet],
    name: &str,
    options: &AuditOptions,
    clip: &crate::render::ClipConfig,
) -> Result<crate::render::Clip, crate::render::ClipError> {
    let set = bank
        .iter()
        .find(|s| s.name == name)
        .ok_or_else(|| crate::render::ClipError::Invalid(format!("the bank has no set `{name}`")))?;
    let env = task.make()?;
    let mut actor = Actor::new(task, &set.behaviour, options.seed, &env);
    let pane = crate::render::Pane { label: set.name.clone(), act: Box::new(move |obs, env| actor.act(obs, env)) };
    let config = crate::render::ClipConfig { seed: options.seed, ..*clip };
    crate::render::record(task, vec![pane], Some(reward), &config)
}

/// The audit as a markdown table with a verdict line (also used by `bicql run`'s report).
pub fn table(report: &AuditReport) -> String {
    use std::fmt::Write as _;
    let mut s = String::new();
    let _ = writeln!(s, "Reward audit on {}: {}", report.task, report.reward);
    let _ = writeln!(s);
    let _ = writeln!(
        s,
        "| set | true return | true score | learned return | learned score | learned / step | length | expert − set | margin |"
    );
    let _ = writeln!(s, "|---|---:|---:|---:|---:|---:|---:|---:|---:|");
    for set in &report.sets {
        let _ = writeln!(
            s,
            "| {}{} | {:.1} ± {:.1} | {:.1} | {:.1} ± {:.1} | {} | {:.3} | {:.0} | {} | {} |",
            set.name,
            match (set.expert, set.counted) {
                (true, _) => " (reference)",
                (false, false) => " (as good as the expert: not counted)",
                _ => "",
            },
            set.true_return,
            set.true_return_std,
            set.true_score,
            set.learned_return,
            set.learned_return_std,
            set.learned_score.map_or("-".into(), |v| format!("{v:.1}")),
            set.learned_per_step,
            set.mean_length,
            set.expert_advantage.map_or("-".into(), |v| format!("{v:.1}")),
            set.margin.map_or("-".into(), |v| format!("{v:.2}")),
        );
    }
    let _ = writeln!(s);
    let _ = writeln!(
        s,
        "{}: smallest margin {:.2} ({}); Spearman(learned, true) over all episodes {:.3}",
        if report.expert_paid_most {
            "PASS, the expert is paid most"
        } else {
            "FAIL, a set is paid as much as the expert"
        },
        report.min_margin,
        report.worst_set,
        report.spearman_learned_true
    );
    let overpaid = overpaid(report);
    if !overpaid.is_empty() {
        let list: Vec<String> = overpaid.iter().map(|(name, gap)| format!("{name} (+{gap:.1})")).collect();
        let _ = writeln!(
            s,
            "Overpaid against the task (learned score − true score ≥ {OVERPAID_POINTS}): {}",
            list.join(", ")
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The task's own reward passed through as if learned: learned and true returns must agree.
    #[derive(Clone)]
    struct PaysTrueReward;
    impl RewardSource for PaysTrueReward {
        fn describe(&self) -> String {
            "the true reward, as a learned one".into()
        }
        fn reward(&mut self, _: &[f64], _: &[f64], _: &[f64], env_reward: f64) -> f64 {
            env_reward
        }
    }

    #[derive(Clone)]
    struct PaysStillness;
    impl RewardSource for PaysStillness {
        fn describe(&self) -> String {
            "pays 1 per step, whatever happens".into()
        }
        fn reward(&mut self, _: &[f64], _: &[f64], _: &[f64], _: f64) -> f64 {
            1.0
        }
    }

    fn bank_with_reference(expert: Behaviour) -> Vec<BehaviourSet> {
        vec![
            BehaviourSet { name: "reference".into(), origin: "test".into(), behaviour: expert, expert: true },
            BehaviourSet::scripted("zero-action", Behaviour::ZeroAction),
            BehaviourSet::scripted("full-torque", Behaviour::FullTorque),
        ]
    }

    #[test]
    fn a_reward_equal_to_the_truth_gives_learned_equal_true_returns() {
        let options = AuditOptions { episodes: 2, ..AuditOptions::default() };
        let report =
            audit(Task::Hopper, &PaysTrueReward, &bank_with_reference(Behaviour::HoldInitialPose), &options).unwrap();
        for set in &report.sets {
            for e in &set.episodes {
                assert_eq!(e.learned_return, e.true_return);
            }
            // The true reward overpays nothing: its learned score is the true score.
            assert_eq!(set.learned_score, Some(set.true_score), "{}", set.name);
        }
        assert!((report.spearman_learned_true - 1.0).abs() < 1e-12);
    }

    #[test]
    fn the_learned_score_normalises_the_learned_return_as_the_true_score_does_the_true_one() {
        // Paid 1 per step alive: on the scale with the lowest set by true return as 0 and the reference as 100,
        // every set's learned score is its episode length's place between theirs.
        let options = AuditOptions { episodes: 2, ..AuditOptions::default() };
        let report =
            audit(Task::Hopper, &PaysStillness, &bank_with_reference(Behaviour::HoldInitialPose), &options).unwrap();
        let reference = report.sets.iter().find(|s| s.expert).unwrap();
        let floor = report.sets.iter().min_by(|a, b| a.true_return.total_cmp(&b.true_return)).unwrap();
        assert_ne!(reference.mean_length, floor.mean_length);
        for set in &report.sets {
            let expected =
                100.0 * (set.learned_return - floor.learned_return) / (reference.learned_return - floor.learned_return);
            assert_eq!(set.learned_score, Some(expected), "{}", set.name);
            let by_length = 100.0 * (set.mean_length - floor.mean_length) / (reference.mean_length - floor.mean_length);
            assert!((expected - by_length).abs() < 1e-9, "{}: {expected} vs {by_length}", set.name);
        }
        assert_eq!(floor.learned_score, Some(0.0));
        assert_eq!(reference.learned_score, Some(100.0));
        // Paying survival only, whatever lasts longer than its true score says is overpaid, and the table names it.
        let named = overpaid(&report);
        for set in report.sets.iter().filter(|s| !s.expert) {
            let gap = set.learned_score.unwrap() - set.true_score;
            assert_eq!(named.iter().any(|(n, _)| *n == set.name), gap >= OVERPAID_POINTS, "{}: {gap}", set.name);
        }
        assert!(named.windows(2).all(|w| w[0].1 >= w[1].1));
        let table = table(&report);
        assert_eq!(table.contains("Overpaid against the task"), !named.is_empty(), "{table}");
    }

    #[test]
    fn the_true_reward_overpays_nothing() {
        let options = AuditOptions { episodes: 2, ..AuditOptions::default() };
        let report =
            audit(Task::Hopper, &PaysTrueReward, &bank_with_reference(Behaviour::HoldInitialPose), &options).unwrap();
        assert!(overpaid(&report).is_empty());
        assert!(!table(&report).contains("Overpaid"));
    }

    #[test]
    fn a_survival_reward_pays_the_pose_hold_over_falling_and_margins_follow() {
        let options = AuditOptions { episodes: 2, ..AuditOptions::default() };
        let report =
            audit(Task::Hopper, &PaysStillness, &bank_with_reference(Behaviour::HoldInitialPose), &options).unwrap();
        let set = |n: &str| report.sets.iter().find(|s| s.name == n).unwrap();
        // Full torque falls quickly; the hold lasts longer: paid 1 per step, it is paid more.
        assert!(set("full-torque").mean_length < set("reference").mean_length);
        assert!(set("full-torque").margin.unwrap() > 0.0);
        assert_eq!(set("full-torque").learned_per_step, 1.0);
        assert_eq!(report.min_margin, report.sets.iter().filter_map(|s| s.margin).fold(f64::INFINITY, f64::min));
        // With the hold as reference and zero action lasting as long or longer, the flag must see it.
        let zero_beats = set("zero-action").learned_return >= set("reference").learned_return;
        assert_eq!(
            report.expert_paid_most,
            !zero_beats && set("full-torque").learned_return < set("reference").learned_return
        );
    }

    #[test]
    fn the_pose_hold_holds_the_pose_better_than_going_limp() {
        // The PD hold must actually hold: its joints stay closer to the initial pose than zero action's.
        let drift = |b: &Behaviour| {
            let mut env = Task::Walker2d.make().unwrap();
            let pose = env.data().model().qpos0().to_vec();
            env.reset(Some(3)).unwrap();
            let (mut total, mut steps) = (0.0, 0);
            for _ in 0..50 {
                let joints = actuated_joints(Task::Walker2d);
                let a = match b {
                    Behaviour::HoldInitialPose => hold_pose(&joints, &pose, env.data().qpos(), env.data().qvel()),
                    _ => vec![0.0; 6],
                };
                if env.step(&a).unwrap().done() {
                    break;
                }
                total += joints.iter().map(|&(p, _)| (env.data().qpos()[p] - pose[p]).abs()).sum::<f64>();
                steps += 1;
            }
            (total / steps as f64, steps)
        };
        let (hold, limp) = (drift(&Behaviour::HoldInitialPose), drift(&Behaviour::ZeroAction));
        assert!(hold < limp, "hold {hold:?} limp {limp:?}");
    }

    #[test]
    fn origins_name_no_machine_paths() {
        assert_eq!(
            origin_of(Path::new("/x/y/bicql-cli/../assets/policies/hopper/expert")),
            "assets/policies/hopper/expert"
        );
        assert_eq!(origin_of(Path::new("/data/runs/grid/hopper-seed0/bc/policy")), "hopper-seed0/bc/policy");
        assert_eq!(origin_of(Path::new("bc")), "bc");
    }

    /// Pays −|a|²: the zero action is paid 0 at every step, any other behaviour less.
    #[derive(Clone)]
    struct PaysStillHands;
    impl RewardSource for PaysStillHands {
        fn describe(&self) -> String {
            "pays minus the action's squared norm".into()
        }
        fn reward(&mut self, _: &[f64], a: &[f64], _: &[f64], _: f64) -> f64 {
            -a.iter().map(|x| x * x).sum::<f64>()
        }
    }

    #[test]
    fn the_scripted_check_measures_the_demonstrations_own_return_against_each_scripted_set() {
        use crate::dataset::{generate, Behaviour as Recorded};
        let task = Task::Hopper;
        // Random episodes stand in for the demonstrations; a second behaviour, not expert, is left out.
        let data = generate(task, &[(Recorded::Random, true), (Recorded::Random, false)], 3, 5, "test").unwrap();
        let options = AuditOptions { episodes: 2, ..AuditOptions::default() };

        // Paid 1 per step, the demonstrations' learned return is their length, and each scripted set's is what
        // the audit measures for it with the same seeds.
        let check = scripted_check(task, &PaysStillness, &data, &options).unwrap();
        let lengths: Vec<f64> =
            data.episodes().into_iter().filter(|r| data.is_expert[r.start]).map(|r| r.len() as f64).collect();
        assert_eq!(lengths.len(), 3);
        assert_eq!((check.demonstrations_learned_return, check.demonstrations_learned_return_std), mean_std(&lengths));
        let mut bank = vec![BehaviourSet {
            name: "reference".into(),
            origin: "test".into(),
            behaviour: Behaviour::ZeroAction,
            expert: true,
        }];
        bank.extend(scripted_bank());
        let report = audit(task, &PaysStillness, &bank, &options).unwrap();
        assert_eq!(check.sets.len(), 4);
        for (name, mean, std) in &check.sets {
            let set = report.sets.iter().find(|s| !s.expert && &s.name == name).unwrap();
            assert_eq!((*mean, *std), (set.learned_return, set.learned_return_std), "{name}");
        }
        let margins: Vec<(f64, &str)> =
            check.sets.iter().map(|(n, m, s)| (margin_over(mean_std(&lengths), (*m, *s)), n.as_str())).collect();
        let lowest = margins.iter().min_by(|a, b| a.0.total_cmp(&b.0)).unwrap();
        assert_eq!((check.min_margin, check.worst_set.as_str()), *lowest);

        // Paid −|a|², the zero action (paid exactly 0, with no spread) beats demonstrations that move: the check
        // fails, names it, and its margin is the formula's with the spread of the demonstrations alone.
        let check = scripted_check(task, &PaysStillHands, &data, &options).unwrap();
        let demonstrations = demonstration_returns(&data, &mut PaysStillHands);
        let (mean, std) = mean_std(&demonstrations);
        assert!(mean < 0.0);
        assert_eq!(check.worst_set, "zero-action");
        assert_eq!(check.min_margin, mean / (std / 2f64.sqrt()).max(1e-3 * mean.abs()));
        assert!(check.min_margin < 0.0);

        // D_E is marked row by row: an episode's non-expert rows are not paid as demonstration, and an episode
        // cut off by the file's end (no terminal or time-out flag on its last row) is no demonstration at all.
        let mut edited = generate(task, &[(Recorded::Random, false), (Recorded::Random, true)], 2, 5, "test").unwrap();
        let episodes = edited.episodes();
        let (first_expert, last) = (episodes[2].clone(), episodes[3].clone());
        edited.is_expert[first_expert.start] = false;
        edited.terminals[last.end - 1] = false;
        edited.timeouts[last.end - 1] = false;
        let kept = demonstration_episodes(&edited);
        assert_eq!(kept, vec![(first_expert.start + 1..first_expert.end).collect::<Vec<usize>>()]);
        assert_eq!(demonstration_returns(&edited, &mut PaysStillness), vec![(first_expert.len() - 1) as f64]);

        // Bad input is an error that says what is wrong.
        let none = generate(task, &[(Recorded::Random, false)], 1, 5, "test").unwrap();
        let err = scripted_check(task, &PaysStillness, &none, &options).unwrap_err();
        assert!(err.to_string().contains("no expert episode"), "{err}");
        let err =
            scripted_check(task, &PaysStillness, &data, &AuditOptions { episodes: 0, ..options.clone() }).unwrap_err();
        assert!(err.to_string().contains("at least one episode"), "{err}");
    }

    #[test]
    fn a_bank_needs_one_expert_set() {
        let mut bank = bank_with_reference(Behaviour::ZeroAction);
        bank[0].expert = false;
        let err = audit(Task::Hopper, &PaysStillness, &bank, &AuditOptions::default()).unwrap_err();
        assert!(err.to_string().contains("exactly one expert set"), "{err}");
    }
}
