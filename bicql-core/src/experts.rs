//! Choosing and shipping the expert and "medium" policies of a SAC run.
//!
//! From a run folder of [`crate::sac::train`] (policy snapshots at every evaluation):
//! * the **expert** is, of the [`EXPERT_CANDIDATES`] snapshots with the best training evaluations,
//!   the one whose **worst** block of [`SELECTION_EPISODES`] selection episodes, over
//!   [`SELECTION_BLOCKS`] blocks of seeds of their own, has the best mean return (so the shipped
//!   measurement is not the one it was chosen on, and a policy that falls in a few episodes out of
//!   fifty is not chosen for a lucky block: the Ant expert chosen on one block of 20 gave 4658 on
//!   its 50 shipping episodes and 4403–4493 on two other blocks of 50);
//! * the **medium** policy is the snapshot whose evaluation is closest to a third of the
//!   expert's return (D4RL's "medium");
//!
//! and both, plus the uniform random policy, are re-measured on `episodes` fresh deterministic
//! episodes (seeds that no evaluation of the run used), so the shipped numbers are not the
//! maximum the selection picked. The expert and medium policies are also measured on
//! [`SEED_BLOCKS`] − 1 further blocks of as many fresh episodes ([`ShippedPolicy::blocks`]):
//! the spread a user gets from other seeds, which [`check`] re-measures for a shipped folder.

use crate::eval::evaluate;
use crate::policy::Policy;
use crate::store::{self, StoreError};
use bicql_envs::rollout::{random_policy_episodes, ReturnSummary};
use bicql_envs::{EnvError, Task};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use thiserror::Error;

/// Seeds of the shipping measurement start here (evaluations during training use 1e9 + i).
pub const SHIP_SEED_BASE: u64 = 2_000_000_000;
/// Seeds of the expert selection episodes start here.
pub const SELECTION_SEED_BASE: u64 = 3_000_000_000;
/// Snapshots (best training evaluations first) considered for the expert.
pub const EXPERT_CANDIDATES: usize = 5;
/// Episodes of each selection block.
pub const SELECTION_EPISODES: usize = 50;
/// Blocks of selection episodes each candidate is measured on (the worst block decides).
pub const SELECTION_BLOCKS: usize = 3;
/// Blocks of fresh episodes each shipped policy is measured on (the first is the shipping
/// measurement itself).
pub const SEED_BLOCKS: usize = 4;
/// Seeds of block `b` start at its base + `b` × this (blocks never share a seed for up to a
/// million episodes each).
pub const BLOCK_STRIDE: u64 = 1_000_000;

/// Why experts could not be chosen.
#[derive(Debug, Error)]
pub enum ExpertsError {
    /// A file of the run or of the output folder could not be read or written (`config.json`, a
    /// policy's files, `returns.json`).
    #[error(transparent)]
    Store(#[from] StoreError),
    /// An env failed while measuring a policy.
    #[error(transparent)]
    Env(#[from] EnvError),
    /// A policy snapshot could not be loaded.
    #[error(transparent)]
    Policy(#[from] crate::policy::PolicyError),
    /// The folder is not a usable SAC run: `evals.csv` unreadable or naming no saved snapshot,
    /// or `config.json` naming no known task.
    #[error("{path}: {why}")]
    Run {
        /// The file at fault (`evals.csv` or `config.json` in the run folder).
        path: PathBuf,
        /// What is wrong with it.
        why: String,
    },
}

/// One shipped policy's measured return.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ShippedPolicy {
    /// Folder (relative to the returns file) holding `policy.safetensors` and `policy.json`.
    pub path: String,
    /// Env steps the snapshot had trained for.
    pub env_steps: u64,
    /// Its evaluation during training (10 episodes).
    pub training_eval: f64,
    /// Mean return of the deterministic policy over the shipping episodes.
    pub mean_return: f64,
    /// Population standard deviation of those returns.
    pub std_return: f64,
    /// Number of shipping episodes.
    pub episodes: usize,
    /// Seed of the first shipping episode ([`SHIP_SEED_BASE`]); episode i resets with
    /// `first_seed + i`.
    pub first_seed: u64,
    /// The same policy on [`SEED_BLOCKS`] blocks of `episodes` fresh episodes each, the first
    /// being the shipping measurement above (empty in files shipped before the blocks existed:
    /// [`check`] measures them).
    #[serde(default)]
    pub blocks: Vec<BlockReturn>,
}

/// A policy's returns on one block of consecutive episode seeds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BlockReturn {
    /// Seed of the block's first episode; episode i resets with `first_seed + i`.
    pub first_seed: u64,
    /// Episodes in the block.
    pub episodes: usize,
    /// Mean return over the block.
    pub mean_return: f64,
    /// Population standard deviation of the block's returns.
    pub std_return: f64,
    /// The block's lowest episode return.
    pub min_return: f64,
    /// Episodes of the block that ended by termination (a fall) rather than by the time limit.
    pub terminated: usize,
}

/// Measures `policy` on `blocks` blocks of `episodes` deterministic episodes, block `b` from seed
/// `base + b ×` [`BLOCK_STRIDE`].
///
/// ```no_run
/// use bicql_core::{experts::{seed_blocks, SHIP_SEED_BASE}, policy::Policy};
/// use bicql_envs::Task;
/// let expert = Policy::load(std::path::Path::new("assets/policies/ant/expert"))?;
/// for b in seed_blocks(&expert, Task::Ant, 50, 4, SHIP_SEED_BASE)? {
///     println!("seeds from {}: {:.1} ({} falls)", b.first_seed, b.mean_return, b.terminated);
/// }
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
pub fn seed_blocks(
    policy: &Policy,
    task: Task,
    episodes: usize,
    blocks: usize,
    base: u64,
) -> Result<Vec<BlockReturn>, EnvError> {
    (0..blocks as u64)
        .map(|b| {
            let first_seed = base + b * BLOCK_STRIDE;
            let runs = evaluate(policy, task, episodes, first_seed)?;
            let summary = ReturnSummary::of(&runs);
            Ok(BlockReturn {
                first_seed,
                episodes,
                mean_return: summary.mean_return,
                std_return: summary.std_return,
                min_return: runs.iter().map(|e| e.episode_return).fold(f64::INFINITY, f64::min),
                terminated: runs.iter().filter(|e| e.terminated).count(),
            })
        })
        .collect()
}

/// The lowest block mean of `blocks` (NaN for none).
pub fn worst_block(blocks: &[BlockReturn]) -> f64 {
    blocks.iter().map(|b| b.mean_return).reduce(f64::min).unwrap_or(f64::NAN)
}

/// A shipped folder's expert and medium policies re-measured on [`SEED_BLOCKS`] blocks of
/// `episodes` fresh episodes (the first block is the shipping measurement's seeds), for
/// `bicql experts --check`: whether the shipped numbers hold on other seeds.
pub fn check(dir: &Path, task: Task, episodes: usize) -> Result<(ShippedReturns, [Vec<BlockReturn>; 2]), ExpertsError> {
    let returns = load_returns(dir)?;
    let measure = |name: &str| -> Result<Vec<BlockReturn>, ExpertsError> {
        let policy = Policy::load_for(&dir.join(name), task)?;
        Ok(seed_blocks(&policy, task, episodes, SEED_BLOCKS, SHIP_SEED_BASE)?)
    };
    let blocks = [measure(&returns.expert.path)?, measure(&returns.medium.path)?];
    Ok((returns, blocks))
}

/// The `returns.json` of a shipped task.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ShippedReturns {
    /// Gymnasium's id of the task, e.g. `Hopper-v4`.
    pub task: String,
    /// The chosen expert (module docs), measured on the shipping episodes.
    pub expert: ShippedPolicy,
    /// The medium policy: the snapshot, no later than the expert's, whose training evaluation
    /// is closest to a third of the way from the random return to the expert's.
    pub medium: ShippedPolicy,
    /// The uniform random policy (for normalised scores).
    pub random: ReturnSummary,
    /// Env steps and wall time of the whole training run.
    pub run_env_steps: u64,
    /// Wall-clock seconds of the run (the last row of its `train.csv`; 0 when unreadable).
    pub run_wall_s: f64,
    /// The run's seed (`config.seed` in its `config.json`; 0 when absent).
    pub run_seed: u64,
    /// The commands that made these files.
    pub commands: Vec<String>,
    /// The expert's candidates as they were measured for the choice (empty in files shipped
    /// before session 10, whose rule was the best mean on one block of 20 episodes among 3).
    #[serde(default)]
    pub selection: Vec<SelectionCandidate>,
}

/// One candidate snapshot of the expert choice and its selection blocks.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SelectionCandidate {
    /// Env steps the snapshot had trained for.
    pub env_steps: u64,
    /// Its evaluation during training (10 episodes).
    pub training_eval: f64,
    /// Its [`SELECTION_BLOCKS`] blocks of [`SELECTION_EPISODES`] selection episodes.
    pub blocks: Vec<BlockReturn>,
}

/// A snapshot of the run: folder, env step, evaluation.
struct Snapshot {
    dir: PathBuf,
    step: u64,
    eval: f64,
}

fn snapshots(run: &Path) -> Result<Vec<Snapshot>, ExpertsError> {
    let evals = run.join("evals.csv");
    let text = std::fs::read_to_string(&evals).map_err(|e| ExpertsError::Run {
        path: evals.clone(),
        why: format!("cannot read it ({e}); is this a SAC run folder?"),
    })?;
    let mut out = Vec::new();
    for line in text.lines().skip(1) {
        let fields: Vec<&str> = line.split(',').collect();
        let (Some(step), Some(mean)) =
            (fields.first().and_then(|s| s.parse().ok()), fields.get(1).and_then(|s| s.parse().ok()))
        else {
            continue;
        };
        let dir = run.join("policies").join(format!("step_{step:010}"));
        if dir.join(crate::policy::WEIGHTS_FILE).exists() {
            out.push(Snapshot { dir, step, eval: mean });
        }
    }
    if out.is_empty() {
        return Err(ExpertsError::Run { path: evals, why: "no evaluated policy snapshot found".into() });
    }
    Ok(out)
}

/// Picks, measures and copies the expert and medium policies of `run` into `out`
/// (`out/expert/`, `out/medium/`, `out/returns.json`).
pub fn ship(
    run: &Path,
    task: Task,
    episodes: usize,
    out: &Path,
    mut commands: Vec<String>,
) -> Result<ShippedReturns, ExpertsError> {
    let snaps = snapshots(run)?;
    let mut ranked: Vec<&Snapshot> = snaps.iter().collect();
    ranked.sort_by(|a, b| b.eval.total_cmp(&a.eval));
    let mut best: Option<(&Snapshot, f64)> = None;
    let mut selection = Vec::new();
    for candidate in ranked.into_iter().take(EXPERT_CANDIDATES) {
        let policy = Policy::load_for(&candidate.dir, task)?;
        let blocks = seed_blocks(&policy, task, SELECTION_EPISODES, SELECTION_BLOCKS, SELECTION_SEED_BASE)?;
        let worst = worst_block(&blocks);
        if best.is_none_or(|(_, m)| worst > m) {
            best = Some((candidate, worst));
        }
        selection.push(SelectionCandidate { env_steps: candidate.step, training_eval: candidate.eval, blocks });
    }
    let best = best.expect("not empty").0;
    let expert = Policy::load_for(&best.dir, task)?;
    // Block 0 of the shipped blocks is the shipping measurement itself.
    let expert_blocks = seed_blocks(&expert, task, episodes, SEED_BLOCKS, SHIP_SEED_BASE)?;
    let random = ReturnSummary::of(&random_policy_episodes(task, episodes, SHIP_SEED_BASE)?);
    let target = random.mean_return + (expert_blocks[0].mean_return - random.mean_return) / 3.0;
    let medium_snap = snaps
        .iter()
        .filter(|s| s.step <= best.step)
        .min_by(|a, b| (a.eval - target).abs().total_cmp(&(b.eval - target).abs()))
        .expect("the best snapshot itself qualifies");
    let medium = Policy::load_for(&medium_snap.dir, task)?;
    let medium_blocks = seed_blocks(&medium, task, episodes, SEED_BLOCKS, SHIP_SEED_BASE)?;
    expert.save(&out.join("expert"))?;
    medium.save(&out.join("medium"))?;
    let config: serde_json::Value = store::read_json(&run.join("config.json"))?;
    let seed = config["config"]["seed"].as_u64().unwrap_or(0);
    for c in &mut commands {
        *c = c.replace("<seed>", &seed.to_string());
    }
    let (run_env_steps, run_wall_s) = last_train_row(run);
    let shipped = |path: &str, snap: &Snapshot, blocks: Vec<BlockReturn>| ShippedPolicy {
        path: path.into(),
        env_steps: snap.step,
        training_eval: snap.eval,
        mean_return: blocks[0].mean_return,
        std_return: blocks[0].std_return,
        episodes: blocks[0].episodes,
        first_seed: SHIP_SEED_BASE,
        blocks,
    };
    let returns = ShippedReturns {
        task: task.gym_id().into(),
        expert: shipped("expert", best, expert_blocks),
        medium: shipped("medium", medium_snap, medium_blocks),
        selection,
        random,
        run_env_steps,
        run_wall_s,
        run_seed: seed,
        commands,
    };
    store::write_json(&out.join("returns.json"), &returns)?;
    // The run's evaluation curve, for provenance (small).
    if let Ok(curve) = std::fs::read(run.join("evals.csv")) {
        store::write_atomic(&out.join("training_evals.csv"), &curve)?;
    }
    Ok(returns)
}

/// Env steps and wall seconds of the last row of the run's `train.csv`.
fn last_train_row(run: &Path) -> (u64, f64) {
    let text = std::fs::read_to_string(run.join("train.csv")).unwrap_or_default();
    let last = text.lines().skip(1).last().unwrap_or("");
    let fields: Vec<&str> = last.split(',').collect();
    let step = fields.first().and_then(|s| s.parse().ok()).unwrap_or(0);
    let wall = fields.last().and_then(|s| s.parse().ok()).unwrap_or(0.0);
    (step, wall)
}

/// The task a run folder trained on (from its `config.json`).
pub fn run_task(run: &Path) -> Result<Task, ExpertsError> {
    let path = run.join("config.json");
    let config: serde_json::Value = store::read_json(&path)?;
    let id = config["task"].as_str().unwrap_or_default();
    id.parse().map_err(|_| ExpertsError::Run { path, why: format!("field `task` is {id:?}, not a known task") })
}

/// The shipped expert's own training run on the task's true reward, as `(env step, mean true
/// return)` of its evaluations (`training_evals.csv` beside `returns.json`; empty when the
/// file is missing or unreadable: it is provenance, not needed to run).
///
/// It is the evaluator's own reach: what SAC with these hyperparameters got from the *true*
/// reward after so many env steps (one seed, the expert's), the reference a learned reward's
/// curve is read against at a budget shorter than the expert's run.
pub fn true_reward_curve(dir: &Path) -> Vec<(u64, f64)> {
    crate::pipeline::parse_eval_curve(&std::fs::read_to_string(dir.join("training_evals.csv")).unwrap_or_default())
}

/// The name [`budget_runs`] and `bicql reach` give the shipped expert's own training run.
pub const EXPERT_RUN: &str = "the shipped expert's run";

/// How many shipped control runs ([`control_curves`]) the default budget's rule needs before it
/// reads them in place of the expert's one run.
pub const BUDGET_RUNS: usize = 3;

/// The shipped controls of a task: SAC runs on the task's true reward with the default budget's
/// SAC settings at other seeds than the expert's, as `(env step, mean true return)` curves, one
/// per `controls/*.csv` beside `returns.json` (the runs' `evals.csv`, in file-name order; their
/// `config.json` beside each as `<name>.config.json`, which the shipped-default test checks is
/// the default budget's SAC on the true reward, run to the csv's last row), each named by its
/// path in `dir`. Empty when there are none.
pub fn control_curves(dir: &Path) -> Vec<(String, Vec<(u64, f64)>)> {
    let Ok(entries) = std::fs::read_dir(dir.join("controls")) else { return Vec::new() };
    let mut files: Vec<std::path::PathBuf> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "csv"))
        .collect();
    files.sort();
    files
        .into_iter()
        .map(|p| {
            let curve = crate::pipeline::parse_eval_curve(&std::fs::read_to_string(&p).unwrap_or_default());
            (format!("controls/{}", p.file_name().unwrap_or_default().to_string_lossy()), curve)
        })
        .filter(|(_, c)| !c.is_empty())
        .collect()
}

/// The runs the default budget's rule reads for a task ([`crate::sac::default_env_steps`]): its
/// shipped controls when there are at least [`BUDGET_RUNS`] of them, the expert's own training run
/// ([`true_reward_curve`]) otherwise; each with a name.
pub fn budget_runs(dir: &Path) -> Vec<(String, Vec<(u64, f64)>)> {
    let controls = control_curves(dir);
    if controls.len() >= BUDGET_RUNS {
        return controls;
    }
    let curve = true_reward_curve(dir);
    if curve.is_empty() {
        return Vec::new();
    }
    vec![(EXPERT_RUN.to_string(), curve)]
}

/// The evaluator's reach a learned reward's run is read against: SAC on the task's true reward,
/// the mean return of the task's [`budget_runs`] at every evaluation step they all have, with a
/// label that says which runs. Empty when there is none.
///
/// ```
/// use bicql_core::experts::reference_curve;
/// let dir = bicql_core::assets::policies_dir(bicql_envs::Task::Walker2d).unwrap();
/// let (label, curve) = reference_curve(&dir);
/// assert_eq!(label, "the mean of 3 shipped controls");
/// assert_eq!(curve.last().unwrap().0, 1_000_000);
/// ```
pub fn reference_curve(dir: &Path) -> (String, Vec<(u64, f64)>) {
    let runs = budget_runs(dir);
    let label = match runs.as_slice() {
        [(name, _)] => name.clone(),
        _ => format!("the mean of {} shipped controls", runs.len()),
    };
    let Some(((_, first), rest)) = runs.split_first() else { return (label, Vec::new()) };
    let curve = first
        .iter()
        .filter_map(|&(step, r)| {
            let others: Option<Vec<f64>> =
                rest.iter().map(|(_, c)| c.iter().find(|e| e.0 == step).map(|e| e.1)).collect();
            others.map(|o| (step, (r + o.iter().sum::<f64>()) / (1 + o.len()) as f64))
        })
        .collect();
    (label, curve)
}

/// The reference's return after `steps` env steps (its last evaluation at or before): None when
/// the reference ends before `steps`, which it then says nothing about.
///
/// ```
/// use bicql_core::experts::reference_at;
/// let curve = [(10_000, 5.0), (20_000, 9.0)];
/// assert_eq!(reference_at(&curve, 20_000), Some(9.0));
/// assert_eq!(reference_at(&curve, 30_000), None, "the run ended at 20k");
/// ```
pub fn reference_at(curve: &[(u64, f64)], steps: u64) -> Option<f64> {
    curve.last().filter(|last| last.0 >= steps)?;
    return_at(curve, steps)
}

/// The last evaluation of `curve` at or before `steps` (None: none that early).
///
/// ```
/// use bicql_core::experts::return_at;
/// let curve = [(10_000, 5.0), (20_000, 9.0), (30_000, 7.0)];
/// assert_eq!(return_at(&curve, 25_000), Some(9.0));
/// assert_eq!(return_at(&curve, 30_000), Some(7.0));
/// assert_eq!(return_at(&curve, 5_000), None);
/// ```
pub fn return_at(curve: &[(u64, f64)], steps: u64) -> Option<f64> {
    curve.iter().take_while(|&&(s, _)| s <= steps).last().map(|&(_, r)| r)
}

/// The default budget's bar: SAC's mean normalised score on the task's true reward that the
/// budget must give it time to reach ([`budget_rule`]).
pub const BUDGET_BAR: f64 = 90.0;
/// The default budget never gives SAC fewer env steps than this.
pub const BUDGET_FLOOR: u64 = 300_000;
/// The default budget is a multiple of this many env steps.
pub const BUDGET_GRAIN: u64 = 100_000;

/// One point of the evaluator's reach ([`reach`]): how far SAC runs on a task's true reward got
/// by `steps` env steps.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ReachRow {
    /// Env steps, a multiple of the grain.
    pub steps: u64,
    /// Each run's normalised score there (its last evaluation at or before `steps`), in the
    /// runs' order.
    pub scores: Vec<f64>,
    /// The runs' mean score.
    pub mean: f64,
    /// Each run's mean normalised score over its evaluations in the `grain` env steps up to
    /// `steps` (the window `(steps − grain, steps]`; its score at `steps` when it has none
    /// there): a reading past single evaluations, which move by ±10 on a gait that falls in
    /// some episodes. The rule ([`budget_rule`]) reads `mean`, as a cell is scored on its last
    /// evaluation.
    pub window_scores: Vec<f64>,
    /// The runs' mean of `window_scores`.
    pub window_mean: f64,
}

/// The evaluator's reach over SAC runs on a task's true reward (evaluation curves `(env step,
/// mean return)`, e.g. [`true_reward_curve`] or a `bicql sac` folder's `evals.csv`): at every
/// multiple of `grain` env steps up to the shortest run's last evaluation, each run's
/// normalised score ([`crate::eval::normalized_score`] against `random` and `expert`) and their
/// mean. Empty when there is no run or one has no evaluation.
///
/// ```
/// use bicql_core::experts::reach;
/// let a = [(50, 40.0), (100, 80.0), (150, 95.0), (200, 100.0)];
/// let b = [(100, 60.0), (200, 90.0), (250, 99.0)];
/// let rows = reach(&[a.to_vec(), b.to_vec()], 0.0, 100.0, 100);
/// assert_eq!(rows.iter().map(|r| r.steps).collect::<Vec<_>>(), [100, 200]);
/// assert_eq!((rows[0].scores.clone(), rows[0].mean), (vec![80.0, 60.0], 70.0));
/// assert_eq!(rows[1].mean, 95.0);
/// // Over (100, 200]: a's 95 and 100, b's 90.
/// assert_eq!((rows[1].window_scores.clone(), rows[1].window_mean), (vec![97.5, 90.0], 93.75));
/// ```
pub fn reach(curves: &[Vec<(u64, f64)>], random: f64, expert: f64, grain: u64) -> Vec<ReachRow> {
    let Some(shortest) = curves.iter().map(|c| c.last().map_or(0, |&(s, _)| s)).min() else { return Vec::new() };
    let grain = grain.max(1);
    (1..=shortest / grain)
        .map(|k| k * grain)
        .filter_map(|steps| {
            let scores = curves
                .iter()
                .map(|c| return_at(c, steps).map(|r| crate::eval::normalized_score(r, random, expert)))
                .collect::<Option<Vec<f64>>>()?;
            let mean = scores.iter().sum::<f64>() / scores.len() as f64;
            let window_scores: Vec<f64> = curves
                .iter()
                .zip(&scores)
                .map(|(c, &at)| {
                    let inside: Vec<f64> = c
                        .iter()
                        .filter(|&&(s, _)| s + grain > steps && s <= steps)
                        .map(|&(_, r)| crate::eval::normalized_score(r, random, expert))
                        .collect();
                    if inside.is_empty() {
                        at
                    } else {
                        inside.iter().sum::<f64>() / inside.len() as f64
                    }
                })
                .collect();
            let window_mean = window_scores.iter().sum::<f64>() / window_scores.len() as f64;
            Some(ReachRow { steps, scores, mean, window_scores, window_mean })
        })
        .collect()
}

/// The default budget's rule over the evaluator's reach: the first row at or above `floor` env
/// steps from which on the runs' mean score is at least `bar` in every later row (a mean that
/// touches the bar once and falls back does not count). None: not within the runs.
///
/// [`crate::sac::default_env_steps`] is this rule at [`BUDGET_FLOOR`], [`BUDGET_GRAIN`] and
/// [`BUDGET_BAR`] over each task's [`budget_runs`]; `bicql reach` prints it over any runs.
///
/// ```
/// use bicql_core::experts::{budget_rule, reach};
/// let run = [(100, 50.0), (200, 92.0), (300, 85.0), (400, 91.0), (500, 97.0)];
/// let rows = reach(&[run.to_vec()], 0.0, 100.0, 100);
/// assert_eq!(budget_rule(&rows, 100, 90.0), Some(400), "200 touched the bar, 300 fell back");
/// assert_eq!(budget_rule(&rows, 450, 90.0), Some(500), "the floor");
/// assert_eq!(budget_rule(&rows, 100, 99.0), None);
/// ```
pub fn budget_rule(rows: &[ReachRow], floor: u64, bar: f64) -> Option<u64> {
    let from = rows.iter().rposition(|r| r.mean < bar).map_or(0, |i| i + 1);
    rows[from..].iter().find(|r| r.steps >= floor).map(|r| r.steps)
}

/// Reads a shipped task's `returns.json`.
pub fn load_returns(dir: &Path) -> Result<ShippedReturns, StoreError> {
    store::read_json(&dir.join("returns.json"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_true_reward_reference_reads_the_shipped_experts_run() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/policies/hopper");
        let curve = true_reward_curve(&dir);
        assert!(curve.len() >= 30, "one evaluation every 10k steps of the expert's run: {}", curve.len());
        assert!(curve.windows(2).all(|w| w[0].0 < w[1].0), "in step order");
        // The row of step 300000 of assets/policies/hopper/training_evals.csv.
        let at_300k = return_at(&curve, 300_000).unwrap();
        assert!((at_300k - 3187.1675).abs() < 1e-3, "{at_300k}");
        assert_eq!(return_at(&curve, 305_000), Some(at_300k), "the last evaluation at or before");
        assert!(true_reward_curve(&dir.join("missing")).is_empty(), "no file: no reference, no error");
    }

    #[test]
    fn the_rule_reads_three_shipped_controls_in_place_of_the_experts_run() {
        let dir = std::env::temp_dir().join(format!("bicql-budget-runs-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(dir.join("controls")).unwrap();
        std::fs::write(dir.join("training_evals.csv"), "step,mean_return\n100,1\n").unwrap();
        let control = |name: &str, ret: f64| {
            std::fs::write(dir.join("controls").join(name), format!("step,mean_return,std\n100,{ret},0\n")).unwrap()
        };
        control("seed2.csv", 2.0);
        control("seed1.csv", 3.0);
        std::fs::write(dir.join("controls/seed1.config.json"), "{}").unwrap();
        let names = |runs: Vec<(String, Vec<(u64, f64)>)>| runs.into_iter().map(|r| r.0).collect::<Vec<_>>();
        assert_eq!(control_curves(&dir).len(), 2, "the config files are not runs");
        assert_eq!(names(budget_runs(&dir)), [EXPERT_RUN], "two controls are not enough");
        control("seed3.csv", 4.0);
        let runs = budget_runs(&dir);
        assert_eq!(names(runs.clone()), ["controls/seed1.csv", "controls/seed2.csv", "controls/seed3.csv"]);
        assert_eq!(runs[0].1, vec![(100, 3.0)]);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn the_default_budget_gives_sac_the_steps_it_needs_on_each_tasks_true_reward() {
        // The rule of `sac::default_env_steps`, recomputed from the shipped files: the first
        // multiple of 100k env steps (at least 300k) from which on the mean of the shipped
        // controls (the expert's own SAC run where there are fewer than three) scored ≥ 90.
        for task in [Task::Hopper, Task::Walker2d, Task::HalfCheetah, Task::Ant] {
            let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/policies").join(task.name());
            let returns = load_returns(&dir).unwrap();
            let (expert, random) = (returns.expert.mean_return, returns.random.mean_return);
            let runs = budget_runs(&dir);
            // A control is SAC on the task's true reward with the default budget's settings, at its
            // own seed and length: its `<name>.config.json` (the run's config.json) says so.
            for (name, curve) in runs.iter().filter(|(name, _)| name != EXPERT_RUN) {
                let path = dir.join(name.replace(".csv", ".config.json"));
                let run: serde_json::Value = store::read_json(&path).unwrap();
                assert_eq!(run["task"], task.gym_id(), "{}", path.display());
                assert_eq!(run["reward"], "the task's true reward", "{}", path.display());
                let config: crate::sac::SacConfig = serde_json::from_value(run["config"].clone()).unwrap();
                let default = crate::sac::SacConfig::for_budget(crate::budget::Budget::Default, task);
                let expected =
                    crate::sac::SacConfig { seed: config.seed, total_steps: config.total_steps, ..default.clone() };
                assert_eq!(config, expected, "{}: not the default budget's SAC", path.display());
                assert_eq!(curve.last().map(|c| c.0), Some(config.total_steps), "{name}: finished");
                assert!(config.total_steps >= default.total_steps, "{name}: shorter than the default it sets");
            }
            let curves: Vec<_> = runs.into_iter().map(|(_, c)| c).collect();
            assert!(!curves.is_empty(), "{}: no run to read the rule off", task.name());
            let rows = super::reach(&curves, random, expert, BUDGET_GRAIN);
            let reach = budget_rule(&rows, BUDGET_FLOOR, BUDGET_BAR)
                .unwrap_or_else(|| panic!("{}: SAC on the true reward never held 90", task.name()));
            assert_eq!(crate::sac::default_env_steps(task), reach, "{}", task.name());
        }
    }
}
