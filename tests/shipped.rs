//! The shipped policies (`assets/policies/<task>/`) are what their `returns.json` says:
//! re-evaluating them on the same seeds gives the same numbers, to the last bit.

use bicql_core::audit::OWN_SAC_SET;
use bicql_core::eval::evaluate_summary;
use bicql_core::experts::load_returns;
use bicql_core::policy::Policy;
use bicql_envs::Task;
use std::path::PathBuf;

#[test]
fn shipped_policies_reproduce_their_returns() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../assets/policies");
    let mut checked = 0;
    for task in Task::ALL {
        let dir = root.join(task.name());
        let Ok(returns) = load_returns(&dir) else { continue };
        assert_eq!(returns.task, task.gym_id());
        for shipped in [&returns.expert, &returns.medium] {
            let policy = Policy::load(&dir.join(&shipped.path)).unwrap();
            assert_eq!((policy.card.obs_dim, policy.card.act_dim), (task.observation_dim(), task.action_dim()));
            let again = evaluate_summary(&policy, task, shipped.episodes, shipped.first_seed).unwrap();
            assert_eq!(again.mean_return, shipped.mean_return, "{task} {}", shipped.path);
            assert_eq!(again.std_return, shipped.std_return, "{task} {}", shipped.path);
            println!(
                "{task} {}: {:.1} ± {:.1} over {} episodes, as shipped",
                shipped.path, again.mean_return, again.std_return, again.episodes
            );
        }
        assert!(
            returns.expert.mean_return > returns.medium.mean_return
                && returns.medium.mean_return > returns.random.mean_return
        );
        checked += 1;
    }
    assert!(checked >= 1, "no shipped policy found under {}", root.display());
}

/// The committed result of the main command (docs/results/hopper-10traj-default-seed0/): its
/// SAC policy, trained only on the learned reward, re-evaluates to the report's final return bit
/// for bit, that return is ≥ 90 normalised, and the learned reward it was trained on loads.
#[test]
fn the_committed_main_result_reproduces() {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../docs/results/hopper-10traj-default-seed0");
    let result: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("result.json")).unwrap()).unwrap();
    let policy = Policy::load(&dir.join("policy")).unwrap();
    let again = evaluate_summary(&policy, Task::Hopper, 10, bicql_core::eval::EVAL_SEED_BASE).unwrap();
    assert_eq!(again.mean_return, result["final_return"].as_f64().unwrap());
    assert_eq!(again.std_return, result["final_return_std"].as_f64().unwrap());
    assert!(result["normalised_score"].as_f64().unwrap() >= 90.0, "{result}");
    let reward = bicql_core::reward::RewardModel::load(&dir.join("reward")).unwrap();
    assert_eq!((reward.card.obs_dim, reward.card.act_dim), (11, 3));
    println!("main result: {:.1} ± {:.1}, as committed", again.mean_return, again.std_return);
}

/// A kept `bicql run`: a cell kept by scripts/keep-result.sh (`docs/results/<name>/`, its stages' files side by
/// side: `policy/`, `sac_config.json`, `dac_policy/`, `bc_policy/`, `reward/`), or a finished job of a sweep kept
/// by scripts/keep-sweep.sh (`docs/results/<sweep>/jobs/<id>/`, in the run folder's own layout).
struct KeptRun {
    dir: PathBuf,
    result: serde_json::Value,
    /// SAC's final policy on the learned reward.
    policy: PathBuf,
    reward: PathBuf,
    bc_policy: PathBuf,
    /// The final policies kept of the stages whose final return `result.json` holds: the key, the policy, the
    /// stage's `config.json` (its evaluation episodes), and whether the layout always keeps that policy.
    finals: Vec<(&'static str, PathBuf, PathBuf, bool)>,
}

/// The folders of a kept sweep (`docs/results/<sweep>/` with a `spec.toml` and `jobs/`).
fn kept_sweeps() -> Vec<PathBuf> {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../docs/results");
    sorted_entries(&root).into_iter().filter(|d| d.join("spec.toml").is_file() && d.join("jobs").is_dir()).collect()
}

/// Every kept run with its `result.json` and SAC policy, the kept cells and the kept sweeps' jobs.
fn kept_runs() -> Vec<KeptRun> {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../docs/results");
    let read = |dir: &std::path::Path| {
        let text = std::fs::read_to_string(dir.join("result.json")).ok()?;
        Some(serde_json::from_str::<serde_json::Value>(&text).unwrap_or_else(|e| panic!("{}: {e}", dir.display())))
    };
    let mut runs = Vec::new();
    for dir in sorted_entries(&root) {
        let Some(result) = read(&dir) else { continue };
        if dir.join("policy").is_dir() {
            runs.push(KeptRun {
                policy: dir.join("policy"),
                reward: dir.join("reward"),
                bc_policy: dir.join("bc_policy"),
                finals: vec![
                    ("final_return", dir.join("policy"), dir.join("sac_config.json"), true),
                    // DAC's policy is kept since DAC ran in `bicql run`; older cells have its return only.
                    ("dac_final_return", dir.join("dac_policy"), dir.join("dac_sac_config.json"), false),
                ],
                dir,
                result,
            });
        }
    }
    for sweep in kept_sweeps() {
        for dir in sorted_entries(&sweep.join("jobs")) {
            // A dot folder is a copy keep-sweep.sh was building when it stopped.
            if dir.file_name().unwrap().to_string_lossy().starts_with('.') {
                continue;
            }
            let result = read(&dir).unwrap_or_else(|| panic!("{}: a kept job without its result.json", dir.display()));
            let stage =
                |key, stage: &str| (key, dir.join(stage).join("policy"), dir.join(stage).join("config.json"), true);
            runs.push(KeptRun {
                policy: dir.join("sac/policy"),
                reward: dir.join("irl/reward"),
                bc_policy: dir.join("bc/policy"),
                finals: vec![
                    stage("final_return", "sac"),
                    stage("dac_final_return", "dac"),
                    stage("bc_final_return", "bc"),
                    stage("valuedice_final_return", "valuedice"),
                ],
                dir,
                result,
            });
        }
    }
    runs
}

/// A folder's sub-folders, by name.
fn sorted_entries(dir: &std::path::Path) -> Vec<PathBuf> {
    let mut entries: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.unwrap().path())
        .filter(|p| p.is_dir())
        .collect();
    entries.sort();
    entries
}

/// The evaluation episodes of a stage's `config.json` (`{"config": {"eval_episodes": …}}`); 10, every learner's
/// default, where a kept cell has no config of the stage.
fn eval_episodes(path: &std::path::Path) -> usize {
    let Ok(text) = std::fs::read_to_string(path) else { return 10 };
    let config: serde_json::Value = serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    config["config"]["eval_episodes"].as_u64().unwrap_or_else(|| panic!("{}: no eval_episodes", path.display()))
        as usize
}

/// Every result kept under docs/results/ (by scripts/keep-result.sh, and the jobs of a sweep kept by
/// scripts/keep-sweep.sh) re-evaluates to its result.json bit for bit, whatever its score: SAC's final policy on
/// the learned reward, DAC's where it is kept, and in a kept sweep's jobs BC's and ValueDICE's too. The numbers
/// in docs/results.md are the files'.
#[test]
fn every_kept_result_reproduces() {
    let mut checked = 0;
    for run in kept_runs() {
        let (dir, result) = (&run.dir, &run.result);
        let task: Task = result["task"].as_str().unwrap().parse().unwrap();
        for (key, policy, config, always_kept) in &run.finals {
            let Some(kept) = result[*key].as_f64() else { continue };
            if !always_kept && !policy.is_dir() {
                continue;
            }
            let policy = Policy::load(policy).unwrap_or_else(|e| panic!("{}: {key}: {e}", dir.display()));
            let again =
                evaluate_summary(&policy, task, eval_episodes(config), bicql_core::eval::EVAL_SEED_BASE).unwrap();
            assert_eq!(again.mean_return, kept, "{}: {key}", dir.display());
        }
        checked += 1;
    }
    assert!(checked >= 2, "expected the kept results of two seeds at least, found {checked}");
}

/// A kept sweep (scripts/keep-sweep.sh) is a sweep folder: copied to a new place and prepared with its own spec,
/// as `bicql sweep` does when it starts, every kept job is already done (its `job.json` is the spec's job, none
/// is run again) and the figures' collection finds BiCQL-ML and every baseline of each kept job.
#[test]
fn every_kept_sweep_is_a_sweep_its_jobs_done() {
    use bicql_core::sweep::{self, JobState, SweepDir};
    let sweeps = kept_sweeps();
    assert!(!sweeps.is_empty(), "no kept sweep (scripts/keep-sweep.sh) under docs/results");
    for kept in sweeps {
        let copy = std::env::temp_dir().join(format!(
            "bicql-kept-sweep-{}-{}",
            kept.file_name().unwrap().to_string_lossy(),
            std::process::id()
        ));
        let _ = std::fs::remove_dir_all(&copy);
        copy_tree(&kept, &copy);
        let dir = SweepDir::new(&copy);
        let text = std::fs::read_to_string(dir.spec()).unwrap();
        let spec = sweep::SweepSpec::parse(&text, "spec.toml").unwrap();
        let prepared = sweep::prepare(&dir, &spec, &text).unwrap();
        assert!(prepared.extended.is_empty(), "{}: jobs run again: {:?}", kept.display(), prepared.extended);
        let ids: Vec<String> = sorted_entries(&kept.join("jobs"))
            .iter()
            .map(|d| d.file_name().unwrap().to_string_lossy().into_owned())
            .filter(|id| !id.starts_with('.'))
            .collect();
        assert!(!ids.is_empty(), "{}: no kept job", kept.display());
        let runs = bicql_core::reproduce::collect(&dir).unwrap();
        for id in &ids {
            let state = sweep::job_state(&dir, id, &Default::default());
            assert!(matches!(state, JobState::Done(_)), "{}: {id} is {}", kept.display(), state.word());
            let (job, plan) = sweep::load_job(&dir, id).unwrap();
            let methods: Vec<&str> = runs
                .iter()
                .filter(|r| r.task == job.task.name() && r.trajectories == job.trajectories && r.seed == job.seed)
                .map(|r| r.method.as_str())
                .collect();
            let bicql = format!("BiCQL-ML ({})", job.preset.name());
            let wanted = [
                (true, bicql.as_str()),
                (plan.bc.is_some(), "BC"),
                (plan.valuedice.is_some(), "ValueDICE"),
                (plan.dac.is_some(), "DAC"),
            ];
            for (_, method) in wanted.iter().filter(|w| w.0) {
                assert!(methods.contains(method), "{}: {id}: the figures lack {method} ({methods:?})", kept.display());
            }
        }
        std::fs::remove_dir_all(&copy).unwrap();
    }
}

/// Copies a folder tree.
fn copy_tree(from: &std::path::Path, to: &std::path::Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap() {
        let entry = entry.unwrap();
        let target = to.join(entry.file_name());
        if entry.file_type().unwrap().is_dir() {
            copy_tree(&entry.path(), &target);
        } else {
            std::fs::copy(entry.path(), &target).unwrap();
        }
    }
}

/// The reward audit of every kept run that has one reproduces: the same bank as `bicql run` used (the
/// kept exploit policies, the run's BC and SAC policies) gives the same true returns and verdict as its
/// `audit.json`, and the same learned returns (to rounding on a CPU other than the one that made them). (The verdict itself is reported in docs/results.md, failures included:
/// issue 13's bar is that every kept reward passes.)
#[test]
fn every_kept_reward_audit_reproduces() {
    use bicql_core::audit::{audit, kept_policies, standard_bank, AuditOptions};
    use bicql_core::reward::{RewardModel, RewardScaling};
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    let mut checked = 0;
    for run in kept_runs() {
        let (dir, result) = (&run.dir, &run.result);
        let Ok(kept) = std::fs::read_to_string(dir.join("audit.json")) else { continue };
        let kept: serde_json::Value = serde_json::from_str(&kept).unwrap();
        let task: Task = result["task"].as_str().unwrap().parse().unwrap();
        let scaling: RewardScaling = result["reward_scaling"].as_str().unwrap().parse().unwrap();
        let reward = RewardModel::load_for(&run.reward, task).unwrap().scaled(scaling);
        let mut extra = kept_policies(&root.join("assets/audit").join(task.name())).unwrap();
        if run.bc_policy.is_dir() {
            extra.push(("bc".into(), run.bc_policy.clone()));
        }
        extra.push((OWN_SAC_SET.into(), run.policy.clone()));
        // A run made with an earlier shipped expert names that expert's folder in its bank.json (the
        // bank's expert, noisy-expert and medium sets are that expert's), else the current one.
        let policies = match std::fs::read_to_string(dir.join("bank.json")) {
            Ok(text) => {
                let bank: serde_json::Value = serde_json::from_str(&text).unwrap();
                dir.join(bank["policies"].as_str().expect("bank.json: policies, a folder relative to the run"))
            }
            Err(_) => root.join("assets/policies").join(task.name()),
        };
        let bank = standard_bank(task, &policies, &extra).unwrap();
        let again = audit(task, &reward, &bank, &AuditOptions::default()).unwrap();
        assert_audit_reproduces(dir, &kept, &again);
        assert_eq!(result["audit_expert_paid_most"].as_bool(), Some(again.expert_paid_most), "{}", dir.display());
        checked += 1;
    }
    assert!(checked >= 3, "expected the audits of three kept runs at least, found {checked}");
}

/// How far a re-run audit's learned return may be from the kept one, relative, on another CPU than the one
/// that made it ([`assert_audit_reproduces`]).
///
/// The bound: each step's reward passes three layers of 256-term f32 dot products, so another summation order
/// moves it by some ulps of the pre-activations (f32's unit roundoff is 6e-8), and the scaling's shift
/// (r − min, the non-negative scaling) leaves that error on a smaller number. Measured: 1.8e-7 between the
/// AVX2 EPYC that made IQ-Learn's Hopper 1-trajectory audit and an AVX-512 Xeon (session 18's CI, 741.23821
/// against 741.23834), over the 1e-7 this test first allowed; 1e-5 leaves 50× that and is still far below
/// any margin an audit reads (they are reported to one decimal of a return in the hundreds or thousands).
const LEARNED_RETURN_TOLERANCE: f64 = 1e-5;

/// A re-run audit against the kept `audit.json`: the same sets in the same order, the same true returns to
/// the last bit and verdict, and the same learned returns — to the last bit on the CPU that made them and to
/// f32 rounding (relative [`LEARNED_RETURN_TOLERANCE`]) on another: the episodes are the same on any CPU, but
/// the reward network (f32) sums each layer's products in the order of the GEMM kernels and blocking the `gemm`
/// crate picks from the CPU at run time (AVX-512 or AVX2, the cache sizes).
fn assert_audit_reproduces(dir: &std::path::Path, kept: &serde_json::Value, again: &bicql_core::audit::AuditReport) {
    let sets = kept["sets"].as_array().unwrap();
    assert_eq!(again.sets.len(), sets.len(), "{}", dir.display());
    for (set, kept_set) in again.sets.iter().zip(sets) {
        assert_eq!(set.name, kept_set["name"].as_str().unwrap(), "{}", dir.display());
        let kept_learned = kept_set["learned_return"].as_f64().unwrap();
        assert!(
            (set.learned_return - kept_learned).abs() <= LEARNED_RETURN_TOLERANCE * kept_learned.abs().max(1.0),
            "{}: {}: learned return {} against the kept {kept_learned}",
            dir.display(),
            set.name,
            set.learned_return
        );
        assert_eq!(set.true_return, kept_set["true_return"].as_f64().unwrap(), "{}: {}", dir.display(), set.name);
    }
    assert_eq!(again.expert_paid_most, kept["expert_paid_most"].as_bool().unwrap(), "{}", dir.display());
}

/// The last evaluation's mean return in an `evals.csv` (SAC's or IQ-Learn's: a `mean_return` column).
fn last_mean_return(path: &std::path::Path) -> f64 {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let curve = bicql_core::pipeline::parse_eval_curve(&text);
    curve.last().unwrap_or_else(|| panic!("{}: no evaluation rows", path.display())).1
}

/// Every kept peer reward learner (`docs/results/peers/<cell>/<method>/` from scripts/keep-peer.sh, and a kept
/// run's `iqlearn/` and `csil/` stages): SAC's final policy on its reward re-evaluates to the last row of its
/// evaluations, IQ-Learn's own policy likewise, and the reward's audit reproduces with the same bank (the
/// shipped sets, the kept exploits, the cell's BC policy when it was in the bank, SAC's policy, IQ-Learn's).
/// The peers' numbers in docs/results.md are these files'.
#[test]
fn every_kept_peer_reproduces() {
    use bicql_core::audit::{audit, shipped_bank, AuditOptions};
    use bicql_core::reward::{RewardModel, RewardScaling};
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../docs/results");
    let cells = |dir: PathBuf| std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().path()).collect::<Vec<_>>();
    let mut checked = 0;
    for cell in cells(root.join("peers")).into_iter().chain(cells(root.clone())) {
        for method in ["iqlearn", "csil"] {
            let dir = cell.join(method);
            let Ok(kept) = std::fs::read_to_string(dir.join("audit.json")) else { continue };
            let kept: serde_json::Value = serde_json::from_str(&kept).unwrap();
            let task: Task = kept["task"].as_str().unwrap().parse().unwrap();
            let sac = Policy::load(&dir.join("sac_policy")).unwrap();
            let again = evaluate_summary(&sac, task, 10, bicql_core::eval::EVAL_SEED_BASE).unwrap();
            assert_eq!(again.mean_return, last_mean_return(&dir.join("sac_evals.csv")), "{}: SAC", dir.display());
            let mut extra = Vec::new();
            let names: Vec<&str> =
                kept["sets"].as_array().unwrap().iter().map(|s| s["name"].as_str().unwrap()).collect();
            if names.contains(&"bc") {
                extra.push(("bc".to_string(), cell.join("bc_policy")));
            }
            extra.push((OWN_SAC_SET.to_string(), dir.join("sac_policy")));
            if method == "iqlearn" {
                let own = Policy::load(&dir.join("policy")).unwrap();
                let again = evaluate_summary(&own, task, 10, bicql_core::eval::EVAL_SEED_BASE).unwrap();
                assert_eq!(
                    again.mean_return,
                    last_mean_return(&dir.join("evals.csv")),
                    "{}: own policy",
                    dir.display()
                );
                extra.push(("iqlearn-policy".to_string(), dir.join("policy")));
            }
            // SAC saw the reward with non-negative scaling (scripts/peers.sh, `bicql run`); its config says so.
            let sac_config = std::fs::read_to_string(dir.join("sac_config.json")).unwrap();
            assert!(sac_config.contains("non-negative"), "{}: SAC did not see the non-negative scaling", dir.display());
            let reward = RewardModel::load_for(&dir.join("reward"), task).unwrap().scaled(RewardScaling::NonNegative);
            let bank = shipped_bank(task, true, extra).unwrap();
            let report = audit(task, &reward, &bank, &AuditOptions::default()).unwrap();
            assert_audit_reproduces(&dir, &kept, &report);
            checked += 1;
        }
    }
    assert!(checked >= 3, "expected the kept peers of two cells at least, found {checked}");
    // The online peer (DAC, scripts/keep-peer.sh OUT dac): its final policy gives its last evaluation.
    let mut online = 0;
    for cell in cells(root.join("peers")) {
        let dir = cell.join("dac");
        let Ok(dac) = Policy::load(&dir.join("policy")) else { continue };
        let task: Task = dac.card.task.parse().unwrap();
        let again = evaluate_summary(&dac, task, 10, bicql_core::eval::EVAL_SEED_BASE).unwrap();
        assert_eq!(again.mean_return, last_mean_return(&dir.join("evals.csv")), "{}: DAC", dir.display());
        online += 1;
    }
    assert!(online >= 4, "expected the four kept DAC peers (Hopper 1, Walker2d 1 and 10, the earlier variant on Walker2d 10), found {online}");
}

/// The README's table of the gated grid ("What the learned reward gives today") states what the kept cells
/// hold: each number is its cell's `result.json` (normalised score and BC's, to the digit shown), a bold one
/// is at the task's default budget and "at Nk" names the env steps of one that is not, "earlier expert" marks
/// a cell made with the expert shipped before (its folder keeps that expert's `bank.json`), and every kept
/// cell of the grid (`<task>-<n>traj-default-gated-seed<S>`) has its place in the table.
#[test]
fn the_readme_table_states_the_kept_results() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    let readme = std::fs::read_to_string(root.join("README.md")).unwrap();
    let section = readme
        .split("\n## What the learned reward gives today")
        .nth(1)
        .expect("README.md has no section \"What the learned reward gives today\"");
    let rows: Vec<Vec<String>> = section
        .lines()
        .skip_while(|l| !l.starts_with('|'))
        .take_while(|l| l.starts_with('|'))
        .map(|l| l.trim_matches('|').split('|').map(|c| c.trim().to_string()).collect())
        .collect();
    assert!(rows.len() >= 6, "the README's table has {} rows", rows.len());
    // Header columns after the first: "10 trajectories: seeds 0 / 1 / 2 / 3".
    let columns: Vec<(usize, Vec<u64>)> = rows[0][1..]
        .iter()
        .map(|h| {
            let n = h.split_whitespace().next().unwrap().parse().unwrap();
            let seeds = h.split("seeds").nth(1).unwrap().split('/').map(|s| s.trim().parse().unwrap()).collect();
            (n, seeds)
        })
        .collect();
    let number = |s: &str| s.trim().replace('−', "-");
    let mut stated = std::collections::BTreeSet::new();
    for row in &rows[2..] {
        let task: Task = row[0].split_whitespace().next().unwrap().parse().unwrap();
        let budget = row[0].split('(').nth(1).unwrap().trim_end_matches(')');
        let default_steps = bicql_core::sac::default_env_steps(task);
        assert_eq!(steps_in_text(budget), default_steps, "README row {}: not the default budget", row[0]);
        for ((n, seeds), cells) in columns.iter().zip(&row[1..]) {
            let cells: Vec<&str> = cells.split(" / ").collect();
            assert_eq!(cells.len(), seeds.len(), "README row {}: {} cells for seeds {seeds:?}", row[0], cells.len());
            for (seed, cell) in seeds.iter().zip(cells) {
                if cell == "—" {
                    continue;
                }
                let name = format!("{}-{n}traj-default-gated-seed{seed}", task.name());
                let dir = root.join("docs/results").join(&name);
                let result: serde_json::Value = serde_json::from_str(
                    &std::fs::read_to_string(dir.join("result.json"))
                        .unwrap_or_else(|e| panic!("README cell {cell:?} names {}: {e}", dir.display())),
                )
                .unwrap();
                let (score_text, bc_text) = cell.rsplit_once(" (").expect("a cell is `score (BC)`");
                let bc_text = bc_text.trim_end_matches(')');
                let bold = score_text.starts_with("**");
                let score_text = score_text.trim_start_matches("**");
                let (score, note) = match score_text.split_once("**") {
                    Some((score, rest)) => (score, rest),
                    None => score_text.split_once(' ').unwrap_or((score_text, "")),
                };
                let at = note.split("at ").nth(1).map(|s| steps_in_text(s.split(',').next().unwrap()));
                let env_steps = result["env_steps"].as_u64().unwrap();
                assert_eq!(result["task"], task.name(), "{name}");
                assert_eq!((result["trajectories"].as_u64(), result["seed"].as_u64()), (Some(*n as u64), Some(*seed)));
                assert_eq!((result["preset"].as_str(), result["threads"].as_u64()), (Some("gated"), Some(1)), "{name}");
                let shown = |key: &str| format!("{:.1}", result[key].as_f64().unwrap());
                assert_eq!(shown("normalised_score"), number(score), "README cell {cell:?} against {name}");
                assert_eq!(shown("bc_normalised_score"), number(bc_text), "README cell {cell:?}: BC, against {name}");
                match at {
                    Some(steps) => assert!(!bold && env_steps == steps, "README cell {cell:?}: {name} ran {env_steps}"),
                    None => assert!(bold && env_steps == default_steps, "README cell {cell:?}: {name} ran {env_steps}"),
                }
                let earlier = note.contains("earlier expert");
                assert_eq!(dir.join("bank.json").exists(), earlier, "README cell {cell:?}: {name}'s expert");
                stated.insert(name);
            }
        }
    }
    let kept: std::collections::BTreeSet<String> = std::fs::read_dir(root.join("docs/results"))
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .filter(|name| {
            let Some((_, seed)) = name.split_once("-default-gated-seed") else { return false };
            seed.parse::<u64>().is_ok()
        })
        .collect();
    let missing: Vec<_> = kept.difference(&stated).collect();
    assert!(missing.is_empty(), "kept cells missing from the README's table: {missing:?}");
    println!("README table: {} cells, each its kept result", stated.len());
}

/// Env steps as the docs write them: `400k`, `1M`.
fn steps_in_text(text: &str) -> u64 {
    let text = text.trim();
    let (digits, unit) = text.split_at(text.len() - 1);
    let unit = match unit {
        "k" => 1_000,
        "M" => 1_000_000,
        _ => panic!("{text:?}: env steps are written as 400k or 1M"),
    };
    digits.parse::<u64>().unwrap_or_else(|e| panic!("{text:?}: {e}")) * unit
}
