//! The `bicql` binary as a user runs it.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn bicql(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_bicql")).args(args).output().expect("bicql runs")
}

fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn fixture(name: &str) -> String {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../tests/fixtures/gymnasium-v4");
    root.join(name).display().to_string()
}

#[test]
fn envs_lists_the_four_tasks_with_their_sizes() {
    let out = bicql(&["envs"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let text = stdout(&out);
    for (id, obs, act) in [("HalfCheetah-v4", 17, 6), ("Hopper-v4", 11, 3), ("Walker2d-v4", 17, 6), ("Ant-v4", 27, 8)] {
        let line = text.lines().find(|l| l.contains(id)).unwrap_or_else(|| panic!("{id} missing:\n{text}"));
        let fields: Vec<&str> = line.split_whitespace().collect();
        assert_eq!(fields[2..4], [obs.to_string(), act.to_string()], "{line}");
    }
    let out = bicql(&["envs", "--json"]);
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).expect("valid JSON");
    assert_eq!(json["tasks"].as_array().unwrap().len(), 4);
    assert_eq!(json["tasks"][3]["observation_dim"], 27);
}

#[test]
fn replay_passes_on_gymnasium_fixtures() {
    let out = bicql(&["envs", "replay", &fixture("small/walker2d.json")]);
    assert!(out.status.success(), "{}{}", stdout(&out), stderr(&out));
    let text = stdout(&out);
    assert!(text.contains("PASS") && text.contains("next_qvel") && text.contains("one step"), "{text}");
    let out = bicql(&["envs", "replay", "--json", &fixture("hopper.json")]);
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).expect("valid JSON");
    assert_eq!(json["pass"], true);
    assert_eq!(json["trajectory"]["reward"]["max_abs"], 0.0);
}

#[test]
fn replay_on_a_variant_model_reports_the_deviation_and_fails() {
    let dir = std::env::temp_dir().join(format!("bicql-cli-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let xml =
        std::fs::read_to_string(PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../assets/mjcf/hopper.xml")).unwrap();
    let variant = xml.replace(r#"friction="2.0""#, r#"friction="1.0""#);
    assert_ne!(variant, xml);
    let path = dir.join("hopper_low_friction.xml");
    std::fs::write(&path, variant).unwrap();
    let out = bicql(&["envs", "replay", "--mjcf", path.to_str().unwrap(), &fixture("small/hopper.json")]);
    std::fs::remove_dir_all(&dir).ok();
    assert_eq!(out.status.code(), Some(1), "{}", stdout(&out));
    assert!(stdout(&out).contains("FAIL"), "{}", stdout(&out));
}

#[test]
fn replay_errors_name_the_file() {
    let out = bicql(&["envs", "replay", "no/such/recording.json"]);
    assert_eq!(out.status.code(), Some(1));
    assert!(stderr(&out).contains("no/such/recording.json"), "{}", stderr(&out));
    let not_json = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("Cargo.toml");
    let out = bicql(&["envs", "replay", not_json.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(1));
    let err = stderr(&out);
    assert!(err.contains("Cargo.toml") && err.contains("not a recording"), "{err}");
    let out = bicql(&["envs", "replay", "--task", "humanoid", &fixture("hopper.json")]);
    assert_eq!(out.status.code(), Some(2), "clap rejects an unknown task");
    assert!(stderr(&out).contains("humanoid"));
    let out = bicql(&["envs", "replay", "--task", "ant", &fixture("hopper.json")]);
    assert_eq!(out.status.code(), Some(1));
    assert!(stderr(&out).contains("Hopper-v4") && stderr(&out).contains("Ant-v4"), "{}", stderr(&out));
}

#[test]
fn rollout_is_deterministic_across_thread_counts() {
    let run = |threads: &str| {
        let out =
            bicql(&["--threads", threads, "rollout", "--task", "walker2d", "--episodes", "4", "--seed", "3", "--json"]);
        assert!(out.status.success(), "{}", stderr(&out));
        serde_json::from_slice::<serde_json::Value>(&out.stdout).expect("valid JSON")
    };
    let one = run("1");
    let two = run("2");
    assert_eq!(one["episodes"], two["episodes"]);
    assert_eq!(one["episodes"].as_array().unwrap().len(), 4);
    assert_eq!(one["episodes"][0]["seed"], 3);
    let out = bicql(&["--threads", "0", "rollout"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(stderr(&out).contains("--threads"));
}

/// Every learned network (`*.safetensors`), every evaluation curve (`evals.csv`, without a wall-time column)
/// and the audit (its policies' folders named without the run folder's name) of a run folder, by path relative
/// to it.
fn learned_files(root: &Path) -> Vec<(String, Vec<u8>)> {
    fn walk(dir: &Path, root: &Path, out: &mut Vec<(String, Vec<u8>)>) {
        let mut entries: Vec<PathBuf> = std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().path()).collect();
        entries.sort();
        for path in entries {
            let name = path.file_name().unwrap().to_string_lossy().into_owned();
            if path.is_dir() {
                walk(&path, root, out);
                continue;
            }
            let bytes = std::fs::read(&path).unwrap();
            let kept = if name.ends_with(".safetensors") {
                bytes
            } else if name == "audit.json" {
                // The bank's policies are named by their folders, which hold the run folder's name.
                let folder = root.file_name().unwrap().to_string_lossy();
                String::from_utf8(bytes).unwrap().replace(&*folder, "RUN").into_bytes()
            } else if name == "evals.csv" {
                let text = String::from_utf8(bytes).unwrap();
                if text.lines().next().is_some_and(|header| header.ends_with(",wall_s")) {
                    let rows: Vec<&str> = text.lines().map(|l| l.rsplit_once(',').map_or(l, |(row, _)| row)).collect();
                    rows.join("\n").into_bytes()
                } else {
                    text.into_bytes()
                }
            } else {
                continue;
            };
            out.push((path.strip_prefix(root).unwrap().display().to_string(), kept));
        }
    }
    let mut out = Vec::new();
    walk(root, root, &mut out);
    out
}

#[test]
fn a_run_gives_the_same_files_on_one_and_on_two_threads() {
    // Every learner of `bicql run` with 256-unit layers, so that their products are large enough to run on the
    // pool (nn::gemm::PARALLEL_MIN_FLOP), on tiny budgets.
    let dir = scratch("threads");
    let configs = [
        (
            "sac",
            r#"{"total_steps": 1500, "learning_starts": 500, "batch_size": 64, "eval_every": 750, "eval_episodes": 2, "checkpoint_every": 750}"#,
        ),
        ("irl", r#"{"outer_iterations": 2, "q_steps": 30, "reward_steps": 10, "batch_size": 64}"#),
        ("bc", r#"{"steps": 200, "batch_size": 64, "eval_every": 100, "eval_episodes": 2}"#),
        ("valuedice", r#"{"steps": 100, "batch_size": 64, "eval_every": 50, "eval_episodes": 2}"#),
        ("dac", r#"{"batch_size": 64}"#),
        ("iqlearn", r#"{"steps": 100, "batch_size": 64, "eval_every": 50, "eval_episodes": 2}"#),
        ("csil", r#"{"steps": 100, "centres": 64}"#),
    ];
    let mut args: Vec<String> =
        ["run", "--quiet", "--trajectories", "2", "--valuedice", "--dac", "--iqlearn", "--csil"]
            .map(String::from)
            .to_vec();
    for (stage, json) in configs {
        let path = dir.join(format!("{stage}.json"));
        std::fs::write(&path, json).unwrap();
        args.extend([format!("--{stage}-config"), path.display().to_string()]);
    }
    let run = |threads: &str| {
        let out_dir = dir.join(format!("{threads}-threads"));
        let mut all = vec!["--threads".to_string(), threads.to_string()];
        all.extend(args.iter().cloned());
        all.extend(["--out".to_string(), out_dir.display().to_string()]);
        let out = Command::new(env!("CARGO_BIN_EXE_bicql")).args(&all).output().unwrap();
        assert!(out.status.success(), "{}{}", stdout(&out), stderr(&out));
        learned_files(&out_dir)
    };
    let (one, two) = (run("1"), run("2"));
    let names: Vec<&String> = one.iter().map(|(n, _)| n).collect();
    // Each learner's networks and curves are there: the comparison covers all of them.
    for expected in ["sac/policy/policy.safetensors", "irl/reward", "bc/", "valuedice/", "dac/", "iqlearn/", "csil/"] {
        assert!(names.iter().any(|n| n.starts_with(expected)), "no {expected} in {names:?}");
    }
    assert_eq!(names, two.iter().map(|(n, _)| n).collect::<Vec<_>>());
    for ((name, a), (_, b)) in one.iter().zip(&two) {
        assert!(a == b, "{name} differs between 1 and 2 threads");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn bench_env_prints_one_json_object() {
    let out = bicql(&[
        "bench",
        "env",
        "--task",
        "hopper",
        "--steps",
        "200",
        "--repeats",
        "1",
        "--parallel-envs",
        "2",
        "--json",
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).expect("one JSON object on stdout");
    let task = &json["tasks"][0];
    assert_eq!(task["task"], "Hopper-v4");
    for key in ["env_steps_per_s", "bare_steps_per_s", "mj_step_per_s", "ratio"] {
        assert!(task[key].as_f64().unwrap() > 0.0, "{key}: {task}");
    }
    assert_eq!(task["parallel"][0]["envs"], 2);
}

#[test]
fn bench_gate_measures_the_gate_against_the_env_step() {
    let out = bicql(&[
        "bench",
        "gate",
        "--task",
        "ant",
        "--demonstrations",
        "3000",
        "--steps",
        "100",
        "--windows",
        "1",
        "--json",
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).expect("one JSON object on stdout");
    let row = &json["results"][0];
    assert_eq!(row["task"], "Ant-v4");
    // Ant's gate is on state-action pairs: 27 + 8 features.
    assert_eq!((row["demonstrations"].as_u64(), row["features"].as_u64()), (Some(3000), Some(35)));
    for key in ["env_steps_per_s", "occupancy_gates_per_s", "nearest_gates_per_s"] {
        assert!(row[key].as_f64().unwrap() > 0.0, "{key}: {row}");
    }
    let share = row["occupancy_share_of_collection"].as_f64().unwrap();
    assert!(share > 0.0 && share < 1.0, "{row}");
}

/// `bicql [global] run` with one trajectory, no BC, and the given learner and SAC configs.
fn tiny_run(global: &[&str], irl: &Path, sac: &Path, out: &Path) -> Output {
    let p = |x: &Path| x.to_str().unwrap().to_string();
    let (irl, sac, out) = (p(irl), p(sac), p(out));
    let run =
        ["run", "--quiet", "--trajectories", "1", "--no-bc", "--irl-config", &irl, "--sac-config", &sac, "--out", &out];
    bicql(&[global, &run[..]].concat())
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("bicql-cli-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// A fresh scratch folder holding `demos.hdf5`: one Hopper expert episode (`bicql dataset`'s defaults).
fn scratch_with_demonstrations(name: &str) -> (PathBuf, PathBuf) {
    let dir = scratch(name);
    let data = dir.join("demos.hdf5");
    let out = bicql(&["dataset", "--task", "hopper", "--episodes", "1", "--out", data.to_str().unwrap()]);
    assert!(out.status.success(), "{}", stderr(&out));
    (dir, data)
}

#[test]
fn sac_killed_with_sigkill_resumes_to_the_same_result() {
    let dir = scratch("sac-kill");
    let config = dir.join("tiny.json");
    std::fs::write(
        &config,
        r#"{"total_steps": 4000, "learning_starts": 300, "buffer_size": 10000, "batch_size": 32,
            "hidden": [32, 32], "eval_every": 1000, "eval_episodes": 2, "checkpoint_every": 500,
            "log_every": 100, "seed": 3}"#,
    )
    .unwrap();
    let (whole, killed) = (dir.join("whole"), dir.join("killed"));
    let args = |out: &PathBuf| {
        [
            "--threads",
            "2",
            "sac",
            "--task",
            "hopper",
            "--quiet",
            "--config",
            config.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ]
        .map(String::from)
        .to_vec()
    };
    let out = Command::new(env!("CARGO_BIN_EXE_bicql")).args(args(&whole)).output().unwrap();
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(stdout(&out).contains("finished SAC on Hopper-v4: 4000 env steps"), "{}", stdout(&out));

    // Kill -9 somewhere after the second checkpoint, then resume.
    let mut child = Command::new(env!("CARGO_BIN_EXE_bicql")).args(args(&killed)).spawn().unwrap();
    let latest = killed.join("checkpoints/LATEST");
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(120);
    while std::fs::read_to_string(&latest).map_or(true, |s| s.trim() < "step_0000001000") {
        assert!(std::time::Instant::now() < deadline, "no checkpoint at step 1000 within 2 minutes");
        if child.try_wait().unwrap().is_some() {
            break; // finished before we could kill it: the comparison below still holds
        }
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    // While it runs, a second process on the same folder is refused (it would interleave the logs).
    if child.try_wait().unwrap().is_none() {
        let second = bicql(&["sac", "--task", "hopper", "--quiet", "--resume", "--out", killed.to_str().unwrap()]);
        if child.try_wait().unwrap().is_none() {
            assert_eq!(second.status.code(), Some(1), "{}", stdout(&second));
            assert!(stderr(&second).contains("in use by another bicql process"), "{}", stderr(&second));
        }
    }
    child.kill().ok(); // SIGKILL; the lock goes with the process
    child.wait().unwrap();
    let out = bicql(&["sac", "--task", "hopper", "--quiet", "--resume", "--out", killed.to_str().unwrap()]);
    assert!(out.status.success(), "{}", stderr(&out));
    for file in ["policy/policy.safetensors", "episodes.csv"] {
        assert_eq!(
            std::fs::read(whole.join(file)).unwrap(),
            std::fs::read(killed.join(file)).unwrap(),
            "{file} differs"
        );
    }

    // Resuming a finished run's folder with another config is refused; eval reads the policy.
    let out = bicql(&["sac", "--task", "hopper", "--resume", "--seed", "1", "--out", killed.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(1));
    assert!(stderr(&out).contains("only --steps"), "{}", stderr(&out));
    let out = bicql(&["eval", "--policy", whole.join("policy").to_str().unwrap(), "--episodes", "3", "--json"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(json["task"], "Hopper-v4");
    assert_eq!(json["episodes"].as_array().unwrap().len(), 3);
    let out = bicql(&["eval", "--policy", whole.join("policy").to_str().unwrap(), "--task", "ant"]);
    assert_eq!(out.status.code(), Some(1));
    assert!(stderr(&out).contains("Ant-v4"), "{}", stderr(&out));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn sac_config_errors_name_the_field() {
    let dir = scratch("sac-config");
    let config = dir.join("bad.json");
    std::fs::write(&config, r#"{"total_steps": 100, "batch_sise": 32}"#).unwrap();
    let out = bicql(&["sac", "--config", config.to_str().unwrap(), "--out", dir.join("run").to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(1));
    let err = stderr(&out);
    assert!(err.contains("bad.json") && err.contains("batch_sise"), "{err}");
    std::fs::write(&config, r#"{"gamma": 1.5}"#).unwrap();
    let out = bicql(&["sac", "--config", config.to_str().unwrap(), "--out", dir.join("run").to_str().unwrap()]);
    assert!(stderr(&out).contains("gamma"), "{}", stderr(&out));
    let out = bicql(&["sac", "--resume", "--out", dir.join("nothing-here").to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(1));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn sac_from_an_initial_policy_writes_it_into_its_config_and_resumes_only_with_it() {
    let dir = scratch("sac-initial");
    let config = dir.join("tiny.json");
    std::fs::write(
        &config,
        r#"{"total_steps": 400, "learning_starts": 100, "batch_size": 32, "eval_every": 400,
            "eval_episodes": 1, "checkpoint_every": 200, "log_every": 100}"#,
    )
    .unwrap();
    let expert = Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/policies/hopper/expert");
    let run = dir.join("run");
    let (c, e, r) = (config.to_str().unwrap(), expert.to_str().unwrap(), run.to_str().unwrap());
    let args = ["sac", "--task", "hopper", "--quiet", "--config", c, "--initial-policy", e, "--actor-warmup", "300"];
    let out = bicql(&[&args[..], &["--steps", "200", "--out", r]].concat());
    assert!(out.status.success(), "{}", stderr(&out));
    let saved: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("config.json")).unwrap()).unwrap();
    assert_eq!(saved["config"]["actor_warmup"], 300);
    assert_eq!(saved["config"]["initial_policy"], e);
    // Resumed with another warm-up: refused; with its own (or none given): goes on to the end.
    let out = bicql(&["sac", "--task", "hopper", "--resume", "--actor-warmup", "5", "--out", r]);
    assert!(!out.status.success() && stderr(&out).contains("only --steps"), "{}", stderr(&out));
    let out = bicql(&["sac", "--task", "hopper", "--quiet", "--resume", "--steps", "400", "--out", r]);
    assert!(out.status.success(), "{}", stderr(&out));
    // The held actor is the expert: its one evaluation walks as the expert does (3215.6 over 50).
    let evals = std::fs::read_to_string(run.join("evals.csv")).unwrap();
    let last: f64 = evals.lines().last().unwrap().split(',').nth(1).unwrap().parse().unwrap();
    assert!(last > 2500.0, "{evals}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn the_whole_pipeline_runs_from_a_fresh_expert_to_a_report() {
    let dir = scratch("pipeline");
    let tiny_sac = dir.join("sac.json");
    std::fs::write(
        &tiny_sac,
        r#"{"total_steps": 3000, "learning_starts": 500, "batch_size": 64, "hidden": [32, 32],
            "eval_every": 1000, "eval_episodes": 2, "checkpoint_every": 1000, "log_every": 500}"#,
    )
    .unwrap();
    let tiny_bc = dir.join("bc.json");
    std::fs::write(&tiny_bc, r#"{"steps": 300, "eval_every": 0, "eval_episodes": 2}"#).unwrap();
    let tiny_vd = dir.join("valuedice.json");
    std::fs::write(
        &tiny_vd,
        r#"{"steps": 200, "batch_size": 32, "hidden": [32, 32], "eval_every": 0, "eval_episodes": 2}"#,
    )
    .unwrap();
    let tiny_dac = dir.join("dac.json");
    std::fs::write(&tiny_dac, r#"{"batch_size": 64, "hidden": [32, 32]}"#).unwrap();
    let tiny_iq = dir.join("iqlearn.json");
    std::fs::write(
        &tiny_iq,
        r#"{"steps": 200, "batch_size": 32, "hidden": [32, 32], "eval_every": 0, "eval_episodes": 2}"#,
    )
    .unwrap();
    let tiny_csil = dir.join("csil.json");
    std::fs::write(&tiny_csil, r#"{"steps": 200, "centres": 64}"#).unwrap();
    let tiny_irl = dir.join("irl.json");
    std::fs::write(
        &tiny_irl,
        r#"{"outer_iterations": 2, "q_steps": 50, "reward_steps": 20, "hidden": [32, 32], "batch_size": 64}"#,
    )
    .unwrap();
    let p = |x: &PathBuf| x.to_str().unwrap().to_string();
    // An "expert" (a short SAC run), shipped into a private assets folder.
    let run = dir.join("expert-run");
    let out = bicql(&["sac", "--task", "hopper", "--quiet", "--config", &p(&tiny_sac), "--out", &p(&run)]);
    assert!(out.status.success(), "{}", stderr(&out));
    let assets = dir.join("assets");
    let shipped = assets.join("policies/hopper");
    let out = bicql(&["experts", "--run", &p(&run), "--out", &p(&shipped), "--episodes", "3"]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(stdout(&out).contains("expert") && shipped.join("returns.json").exists());
    // The expert is the candidate whose worst selection block is best; each shipped policy carries
    // its blocks of fresh seeds, the first being the shipping measurement itself.
    let returns: serde_json::Value =
        serde_json::from_slice(&std::fs::read(shipped.join("returns.json")).unwrap()).unwrap();
    let worst = |blocks: &serde_json::Value| {
        blocks.as_array().unwrap().iter().map(|b| b["mean_return"].as_f64().unwrap()).fold(f64::INFINITY, f64::min)
    };
    let candidates = returns["selection"].as_array().unwrap();
    assert!((1..=5).contains(&candidates.len()), "{returns}");
    assert!(candidates.iter().all(|c| c["blocks"].as_array().unwrap().len() == 3), "{returns}");
    let chosen = candidates.iter().max_by(|a, b| worst(&a["blocks"]).total_cmp(&worst(&b["blocks"]))).unwrap();
    assert_eq!(chosen["env_steps"], returns["expert"]["env_steps"], "{returns}");
    for policy in ["expert", "medium"] {
        let blocks = returns[policy]["blocks"].as_array().unwrap();
        assert_eq!(blocks.len(), 4, "{returns}");
        assert_eq!(blocks[0]["mean_return"], returns[policy]["mean_return"], "{returns}");
        assert_eq!(blocks[1]["first_seed"], 2_001_000_000u64, "{returns}");
    }
    // Shipping again over them is refused before anything runs, unless --replace says so.
    let before = std::fs::read(shipped.join("returns.json")).unwrap();
    let out = bicql(&["experts", "--run", &p(&run), "--out", &p(&shipped), "--episodes", "3"]);
    assert!(!out.status.success() && stderr(&out).contains("pass --replace"), "{}", stderr(&out));
    assert_eq!(std::fs::read(shipped.join("returns.json")).unwrap(), before);
    // --check re-measures the shipped folder on the same blocks, writing nothing.
    let out = bicql(&["experts", "--check", &p(&shipped), "--task", "hopper", "--episodes", "3"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let text = stdout(&out);
    assert_eq!(text.matches("seeds from").count(), 8, "{text}");
    let first = format!("{:.1}", returns["expert"]["blocks"][0]["mean_return"].as_f64().unwrap());
    assert!(text.contains(&format!("seeds from 2000000000: {first:>8}")), "{first} in {text}");
    assert_eq!(std::fs::read(shipped.join("returns.json")).unwrap(), before);
    let out = bicql(&["experts", "--check", &p(&shipped)]);
    assert_eq!(out.status.code(), Some(2), "--check needs --task: {}", stderr(&out));
    // Datasets from the shipped policies.
    let data = dir.join("mixed.hdf5");
    let out = Command::new(env!("CARGO_BIN_EXE_bicql"))
        .env("BICQL_ASSETS", &assets)
        .args(["dataset", "--task", "hopper", "--kind", "mixed", "--episodes", "2", "--out", &p(&data)])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(stdout(&out).contains("random") && stdout(&out).contains("medium"), "{}", stdout(&out));
    // The uniform random policy falls within a few dozen steps on Hopper, every episode: the summary counts them.
    let random_line = stdout(&out).lines().find(|l| l.trim_start().starts_with("random")).map(str::to_string);
    assert!(
        random_line.as_deref().is_some_and(|l| l.ends_with(", 2 ended by termination (a fall) before the time limit")),
        "{}",
        stdout(&out)
    );
    let out = bicql(&["irl", "--data", &p(&data), "--task", "ant", "--out", &p(&dir.join("wrong"))]);
    assert_eq!(out.status.code(), Some(1));
    assert!(stderr(&out).contains("Ant-v4"), "{}", stderr(&out));
    // The main job, on tiny budgets.
    let report_dir = dir.join("report");
    let main_job = || {
        Command::new(env!("CARGO_BIN_EXE_bicql"))
            .env("BICQL_ASSETS", &assets)
            .args(["run", "--quiet", "--trajectories", "2", "--out", &p(&report_dir)])
            .args(["--irl-config", &p(&tiny_irl), "--sac-config", &p(&tiny_sac), "--bc-config", &p(&tiny_bc)])
            .args(["--valuedice", "--valuedice-config", &p(&tiny_vd), "--dac", "--dac-config", &p(&tiny_dac)])
            .args(["--iqlearn", "--iqlearn-config", &p(&tiny_iq), "--csil", "--csil-config", &p(&tiny_csil)])
            .output()
            .unwrap()
    };
    let out = main_job();
    assert!(out.status.success(), "{}{}", stdout(&out), stderr(&out));
    let text = stdout(&out);
    assert!(text.contains("[3/8]") && text.contains("normalised score"), "{text}");
    assert!(text.contains("[4/8] BC baseline") && text.contains("[5/8] ValueDICE baseline"), "{text}");
    assert!(text.contains("[6/8] DAC baseline (online, 3000 env steps)"), "{text}");
    assert!(
        text.contains("[7/8] SAC on IQ-Learn's implicit reward") && text.contains("[8/8] SAC on CSIL's reward"),
        "{text}"
    );
    let report = std::fs::read_to_string(report_dir.join("report.md")).unwrap();
    assert!(report.contains("normalised score") && report.contains("| 2 (chosen) |"), "{report}");
    // The clip of the final policy beside the expert, shown by the report; every learner's scalars
    // for TensorBoard.
    assert!(report.contains("](policy.gif)"), "{report}");
    assert!(
        report.contains("(normalised ") && report.contains(": what imitating them exactly would score) |"),
        "{report}"
    );
    let (frames, _) = bicql_core::render::read_gif(&report_dir.join("policy.gif")).unwrap();
    assert!(!frames.is_empty() && frames[0].width == 480, "two 240-pixel panes");
    for stage in ["irl", "sac", "bc", "valuedice", "dac"] {
        let scalars = bicql_core::tensorboard::read_scalars(&report_dir.join(stage)).unwrap();
        assert!(!scalars.is_empty(), "{stage}/tensorboard holds the stage's scalars");
    }
    let svg = std::fs::read_to_string(report_dir.join("return.svg")).unwrap();
    assert_eq!(
        svg.matches("<polyline").count(),
        9,
        "SAC, expert, random, BC, ValueDICE, DAC, SAC on IQ-Learn's and CSIL's r, SAC on the true r (expert's run)"
    );
    assert!(report.contains("## Other reward learners") && report.contains("SAC on CSIL's reward"), "{report}");
    // Their rewards went through the audit too, IQ-Learn's own policy in its bank.
    assert!(
        report.contains("### Audit of IQ-Learn's implicit reward") && report.contains("### Audit of CSIL's reward")
    );
    let iq_audit = std::fs::read_to_string(report_dir.join("iqlearn/audit.json")).unwrap();
    assert!(iq_audit.contains("iqlearn-policy") && report_dir.join("csil/audit.json").exists(), "{iq_audit}");
    assert!(svg.contains("DAC (online)"), "{svg}");
    assert!(report.contains("baseline: DAC (online, same env steps)"), "{report}");
    assert!(report.contains("baseline: BC (offline) on the same demonstrations"), "{report}");
    // The chosen reward went through the audit, with the run's own BC and SAC policies in the bank.
    assert!(report.contains("## Reward audit") && report.contains("| sac-on-this-reward"), "{report}");
    let audit: serde_json::Value =
        serde_json::from_slice(&std::fs::read(report_dir.join("audit.json")).unwrap()).unwrap();
    assert!(audit["sets"].as_array().unwrap().iter().any(|s| s["name"] == "bc"), "{audit}");
    // The run's numbers, for tables over many runs; an unfinished run (still learning its reward)
    // is skipped, said so; a folder of runs stands for the runs in it; a wrong path is an error.
    std::fs::create_dir_all(dir.join("unfinished/irl")).unwrap();
    let out = bicql(&["results", &p(&report_dir), &p(&dir.join("unfinished"))]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(stdout(&out).contains("| hopper | 2 | 0 |") && stderr(&out).contains("unfinished"), "{}", stdout(&out));
    let folder = bicql(&["results", &p(&dir)]);
    assert!(folder.status.success(), "{}", stderr(&folder));
    assert_eq!(stdout(&folder), stdout(&out), "the folder of runs gives the same table");
    assert!(stderr(&folder).contains("skipped") && stderr(&folder).contains("unfinished"), "{}", stderr(&folder));
    let missing = bicql(&["results", &p(&dir.join("no-such-run"))]);
    assert!(
        !missing.status.success() && stderr(&missing).contains("no-such-run: not a folder"),
        "{}",
        stderr(&missing)
    );
    std::fs::remove_dir_all(dir.join("unfinished")).unwrap();
    // Where the time went: every stage that ran, in order, in timings.json, the report and the table.
    let timings = bicql_core::timing::Timings::read(&report_dir).expect("timings.json");
    let names: Vec<&str> = timings.stages.iter().map(|s| s.0.as_str()).collect();
    assert_eq!(
        names,
        [
            "demonstrations",
            "irl",
            "sac",
            "bc",
            "valuedice",
            "dac",
            "iqlearn",
            "iqlearn/sac",
            "csil",
            "csil/sac",
            "audit, figure and clip"
        ]
    );
    assert!(timings.stages.iter().all(|(_, t)| t.wall_s >= 0.0 && t.core_s >= t.wall_s), "{timings:?}");
    assert!(timings.by_stage()["sac"].wall_s > 0.1, "SAC's 3000 env steps take time: {timings:?}");
    assert!(report.contains("## Where the time went") && report.contains("| `dac` |"), "{report}");
    let core_hours = format!("| {:.2} | `{}` |", timings.total().core_s / 3600.0, report_dir.display());
    assert!(stdout(&out).contains("core-hours |") && stdout(&out).contains(&core_hours), "{}", stdout(&out));
    let json: serde_json::Value =
        serde_json::from_str(stdout(&bicql(&["results", "--json", &p(&report_dir)])).trim()).unwrap();
    assert_eq!(json["reward_scaling"], "non-negative");
    assert!(json["audit_min_margin"].is_number() && json["audit_expert_paid_most"].is_boolean(), "{json}");
    assert!(json["normalised_score"].is_number() && json["env_steps"] == 3000, "{json}");
    assert!(json["bc_normalised_score"].is_number() && json["valuedice_normalised_score"].is_number(), "{json}");
    assert!(json["dac_normalised_score"].is_number(), "{json}");
    for field in ["iqlearn_policy_normalised_score", "iqlearn_sac_normalised_score", "csil_sac_normalised_score"] {
        assert!(json[field].is_number(), "{field}: {json}");
    }
    assert!(json["iqlearn_audit_expert_paid_most"].is_boolean() && json["csil_audit_min_margin"].is_number(), "{json}");
    // The paper-style figure and table over the runs of a folder (the parent is searched one level down).
    let figures = dir.join("figures");
    let out = bicql(&["figures", &p(&dir), "--out", &p(&figures)]);
    assert!(out.status.success(), "{}", stderr(&out));
    let svg = std::fs::read_to_string(figures.join("figure-default-2traj.svg")).unwrap();
    assert!(svg.contains("Hopper-v4 (1 seed)") && svg.contains(">BC</text>") && svg.contains(">ValueDICE</text>"));
    assert!(svg.contains(">DAC (online)</text>"), "{svg}");
    let table = std::fs::read_to_string(figures.join("figures.md")).unwrap();
    assert!(table.contains("| default | 2 | hopper | 1 |"), "{table}");
    let out = bicql(&["figures", &p(&dir.join("assets")), "--out", &p(&figures)]);
    assert_eq!(out.status.code(), Some(1));
    assert!(stderr(&out).contains("holds no `bicql run` folder"), "{}", stderr(&out));
    // BC on the same demonstrations: a policy `bicql eval` loads.
    let bc_dir = dir.join("bc");
    let demos = report_dir.join("demonstrations.hdf5");
    let out = Command::new(env!("CARGO_BIN_EXE_bicql"))
        .env("BICQL_ASSETS", &assets)
        .args(["bc", "--quiet", "--steps", "300", "--data", &p(&demos), "--out", &p(&bc_dir)])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(stdout(&out).contains("normalised score"), "{}", stdout(&out));
    let out = bicql(&["eval", "--policy", &p(&bc_dir.join("policy")), "--task", "hopper", "--episodes", "2"]);
    assert!(out.status.success(), "{}", stderr(&out));
    // A second BC over it needs --replace; a run's folder (another command's files) is refused outright.
    let policy_before = std::fs::read(bc_dir.join("policy/policy.safetensors")).unwrap();
    let again = |out: &PathBuf, extra: &[&str]| {
        bicql(&[&["bc", "--quiet", "--steps", "300", "--data", &p(&demos), "--out", &p(out)][..], extra].concat())
    };
    refused(&again(&bc_dir, &[]), &["already holds a BC policy", "--replace"]);
    refused(&again(&report_dir, &["--replace"]), &["it exists and is not empty"]);
    assert_eq!(std::fs::read(bc_dir.join("policy/policy.safetensors")).unwrap(), policy_before);
    // ValueDICE from the command line: stopped, refused without --resume, resumed; a bad config names its field.
    let vd_dir = dir.join("valuedice");
    let vd = |extra: &[&str]| {
        Command::new(env!("CARGO_BIN_EXE_bicql"))
            .env("BICQL_ASSETS", &assets)
            .args(["valuedice", "--quiet", "--data", &p(&demos), "--out", &p(&vd_dir)])
            .args(extra)
            .output()
            .unwrap()
    };
    let out = vd(&["--config", &p(&tiny_vd), "--stop-at", "100"]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(stdout(&out).contains("stopped before the first evaluation"), "{}", stdout(&out));
    let out = vd(&["--config", &p(&tiny_vd)]);
    assert_eq!(out.status.code(), Some(1));
    assert!(stderr(&out).contains("--resume"), "{}", stderr(&out));
    let out = vd(&["--resume"]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(stdout(&out).contains("at step 200") && stdout(&out).contains("normalised score"), "{}", stdout(&out));
    std::fs::write(dir.join("bad-vd.json"), r#"{"policy_learning_rate": 1e-5}"#).unwrap();
    let out = bicql(&[
        "valuedice",
        "--data",
        &p(&demos),
        "--config",
        &p(&dir.join("bad-vd.json")),
        "--out",
        &p(&dir.join("vd-bad")),
    ]);
    assert_eq!(out.status.code(), Some(1));
    assert!(stderr(&out).contains("policy_learning_rate") && stderr(&out).contains("bad-vd.json"), "{}", stderr(&out));
    // DAC from the command line: stopped, refused without --resume, resumed from its own dac.json.
    let dac_dir = dir.join("dac");
    let dac = |extra: &[&str]| {
        Command::new(env!("CARGO_BIN_EXE_bicql"))
            .env("BICQL_ASSETS", &assets)
            .args(["dac", "--quiet", "--data", &p(&demos), "--out", &p(&dac_dir)])
            .args(extra)
            .output()
            .unwrap()
    };
    let out = dac(&["--config", &p(&tiny_dac), "--sac-config", &p(&tiny_sac), "--stop-at", "1500"]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(stdout(&out).contains("stopped DAC") && stdout(&out).contains("at step 1000"), "{}", stdout(&out));
    let out = dac(&["--config", &p(&tiny_dac), "--sac-config", &p(&tiny_sac)]);
    assert_eq!(out.status.code(), Some(1));
    assert!(stderr(&out).contains("--resume"), "{}", stderr(&out));
    let out = dac(&["--resume", "--config", &p(&tiny_dac)]);
    assert_eq!(out.status.code(), Some(1));
    assert!(stderr(&out).contains("only --steps may change"), "{}", stderr(&out));
    let out = dac(&["--resume", "--seed", "5"]);
    assert_eq!(out.status.code(), Some(1), "another seed is another run");
    let out = dac(&["--resume", "--seed", "0"]); // the run's own seed (DAC's default, 0)
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(stdout(&out).contains("finished DAC") && stdout(&out).contains("at step 3000"), "{}", stdout(&out));
    assert!(stdout(&out).contains("normalised score"), "{}", stdout(&out));
    // What the learned reward thinks of a policy, beside the true return.
    let reward = report_dir.join("irl/reward");
    let out =
        bicql(&["eval", "--policy", &p(&bc_dir.join("policy")), "--episodes", "2", "--reward", &p(&reward), "--json"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let v: serde_json::Value = serde_json::from_str(&stdout(&out)).unwrap();
    assert!(v["mean_learned_return"].is_number() && v["episodes"].as_array().unwrap().len() == 2, "{v}");
    let out = bicql(&["eval", "--policy", &p(&bc_dir.join("policy")), "--task", "ant", "--reward", &p(&reward)]);
    assert_eq!(out.status.code(), Some(1));
    // Run again: every stage is found done, nothing is recomputed.
    let before = std::fs::read(report_dir.join("sac/policy/policy.safetensors")).unwrap();
    let out = main_job();
    assert!(out.status.success());
    assert_eq!(std::fs::read(report_dir.join("sac/policy/policy.safetensors")).unwrap(), before);
    // The second invocation's laps (loading what is done) are added to the same stages.
    let again = bicql_core::timing::Timings::read(&report_dir).unwrap();
    assert_eq!(again.stages.len(), timings.stages.len());
    assert!(again.total().wall_s >= timings.total().wall_s, "{again:?}");
    // Without a shipped expert, the error says how to make one.
    let out = Command::new(env!("CARGO_BIN_EXE_bicql"))
        .env("BICQL_ASSETS", dir.join("empty"))
        .args(["run", "--task", "walker2d", "--out", &p(&dir.join("none"))])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    assert!(stderr(&out).contains("bicql experts"), "{}", stderr(&out));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_closed_pipe_on_stdout_ends_quietly_without_a_panic() {
    use std::process::Stdio;
    // The reader goes away before bicql writes: every println! meets a broken pipe.
    let mut child = Command::new(env!("CARGO_BIN_EXE_bicql"))
        .args(["envs"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("bicql runs");
    drop(child.stdout.take());
    let out = child.wait_with_output().expect("bicql ends");
    let err = stderr(&out);
    assert!(!err.contains("panicked") && !err.contains("Broken pipe"), "{err}");
}

#[test]
fn audit_reports_every_set_and_refuses_bad_policy_specs() {
    let reward = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../docs/results/hopper-1traj-default-seed0/reward");
    let reward = reward.display().to_string();
    let out = bicql(&["audit", "--reward", &reward, "--episodes", "1", "--json"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).expect("valid JSON");
    let names: Vec<&str> = json["sets"].as_array().unwrap().iter().map(|s| s["name"].as_str().unwrap()).collect();
    for name in ["expert", "medium", "random", "zero-action", "hold-initial-pose", "full-torque", "expert-noise-0.3"] {
        assert!(names.contains(&name), "{name} missing from {names:?}");
    }
    assert!(names.iter().any(|n| n.starts_with("sac-on-paper-reward")), "the kept exploits are in the bank: {names:?}");
    // The paper reward pays the kept SAC policy more than the expert (docs/results.md): the
    // margin check must say so with a non-zero exit.
    let out = bicql(&["audit", "--reward", &reward, "--episodes", "1", "--require-margin"]);
    assert_eq!(out.status.code(), Some(3), "{}{}", stdout(&out), stderr(&out));
    assert!(stdout(&out).contains("FAIL") && stderr(&out).contains("margin"), "{}", stdout(&out));
    let out = bicql(&["audit", "--reward", &reward, "--policy", "no-equals-sign"]);
    assert!(!out.status.success() && stderr(&out).contains("NAME=DIR"), "{}", stderr(&out));

    // With demonstrations, the reward-free part of the audit against them too: on the terminal and in the JSON.
    let (dir, data) = scratch_with_demonstrations("audit-demonstrations");
    let data = data.display().to_string();
    let out = bicql(&["audit", "--reward", &reward, "--episodes", "1", "--no-kept", "--demonstrations", &data]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(stdout(&out).contains("Scripted check against the demonstrations"), "{}", stdout(&out));
    assert!(stdout(&out).contains("| demonstrations (as recorded) |"), "{}", stdout(&out));
    let out =
        bicql(&["audit", "--reward", &reward, "--episodes", "1", "--no-kept", "--demonstrations", &data, "--json"]);
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).expect("valid JSON");
    let check = &json["scripted_check"];
    assert_eq!(check["sets"].as_array().unwrap().len(), 4, "{check}");
    assert!(check["min_margin"].as_f64().unwrap().is_finite() && check["worst_set"].is_string(), "{check}");
    // Demonstrations of another task are refused, naming the file.
    let other = dir.join("cheetah.hdf5");
    let made = bicql(&["dataset", "--task", "halfcheetah", "--episodes", "1", "--out", other.to_str().unwrap()]);
    assert!(made.status.success(), "{}", stderr(&made));
    let out = bicql(&["audit", "--reward", &reward, "--demonstrations", other.to_str().unwrap()]);
    assert!(!out.status.success() && stderr(&out).contains("cheetah.hdf5"), "{}", stderr(&out));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_missing_policy_or_reward_folder_is_named_as_given() {
    let out = bicql(&["eval", "--policy", "/nonexistent/policy-dir"]);
    assert!(!out.status.success());
    assert!(
        stderr(&out).contains("/nonexistent/policy-dir") && stderr(&out).contains("no such folder"),
        "{}",
        stderr(&out)
    );
    let out = bicql(&["audit", "--reward", "/nonexistent/reward-dir"]);
    assert!(
        stderr(&out).contains("/nonexistent/reward-dir") && stderr(&out).contains("no such folder"),
        "{}",
        stderr(&out)
    );
}

#[test]
fn irl_resume_refuses_settings_it_would_ignore() {
    for extra in [["--budget", "quick"], ["--preset", "paper"], ["--config", "c.json"]] {
        let out = bicql(&["irl", "--data", "d.hdf5", "--out", "o", "--resume", extra[0], extra[1]]);
        assert_eq!(out.status.code(), Some(2), "{extra:?}: {}", stderr(&out));
        assert!(stderr(&out).contains("cannot be used with"), "{extra:?}: {}", stderr(&out));
    }
}

#[test]
fn an_installed_binary_finds_the_shipped_policies_without_the_checkout() {
    // As `cargo install` leaves it: the binary alone in a folder of its own, run from an
    // unrelated working directory, with no BICQL_ASSETS and a fresh home.
    let dir = scratch("installed");
    let bin = dir.join("bin/bicql");
    std::fs::create_dir_all(bin.parent().unwrap()).unwrap();
    std::fs::copy(env!("CARGO_BIN_EXE_bicql"), &bin).unwrap();
    let (home, work) = (dir.join("home"), dir.join("work"));
    std::fs::create_dir_all(&home).unwrap();
    std::fs::create_dir_all(&work).unwrap();
    let installed = |args: &[&str]| {
        Command::new(&bin)
            .args(args)
            .current_dir(&work)
            .env_remove("BICQL_ASSETS")
            .env_remove("BICQL_CACHE")
            .env_remove("XDG_CACHE_HOME")
            .env("HOME", &home)
            .output()
            .unwrap()
    };
    let out = installed(&["dataset", "--task", "hopper", "--episodes", "1", "--out", "demos.hdf5"]);
    assert!(out.status.success(), "{}", stderr(&out));
    // The shipped expert's episode: its return is what returns.json promises of it.
    assert!(stdout(&out).contains("expert dataset: 1000 transitions"), "{}", stdout(&out));
    // The assets went to the cache under the home folder; the working directory got only the output.
    let cache = home.join(".cache/bicql");
    let versions: Vec<_> = std::fs::read_dir(&cache).unwrap().map(|e| e.unwrap().path()).collect();
    assert_eq!(versions.len(), 1, "{versions:?}");
    assert!(versions[0].join("assets/policies/hopper/returns.json").exists());
    let left: Vec<_> = std::fs::read_dir(&work).unwrap().map(|e| e.unwrap().file_name()).collect();
    assert_eq!(left, ["demos.hdf5"]);
    // The audit's bank (shipped policies and kept exploits) comes from the same place.
    let reward = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../docs/results/hopper-1traj-default-seed0/reward");
    let out = installed(&["audit", "--reward", &reward.display().to_string(), "--episodes", "1"]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(stdout(&out).contains("sac-on-paper-reward-10traj"), "{}", stdout(&out));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn irl_audit_writes_one_row_per_outer_iteration() {
    let (dir, data) = scratch_with_demonstrations("irl-audit");
    let p = |x: &PathBuf| x.to_str().unwrap().to_string();
    let tiny = dir.join("irl.json");
    std::fs::write(
        &tiny,
        r#"{"outer_iterations": 2, "q_steps": 30, "reward_steps": 10, "hidden": [16, 16], "batch_size": 32,
            "reward_selection": {"kind": "last"}}"#,
    )
    .unwrap();
    let run = dir.join("irl");
    let out = bicql(&["irl", "--data", &p(&data), "--out", &p(&run), "--config", &p(&tiny), "--audit", "--quiet"]);
    assert!(out.status.success(), "{}{}", stdout(&out), stderr(&out));
    let csv = std::fs::read_to_string(run.join("iteration_audit.csv")).unwrap();
    let rows: Vec<&str> = csv.lines().collect();
    assert_eq!(rows.len(), 3, "{csv}");
    assert!(rows[0].starts_with("iteration,expert_learned_per_step,min_margin"));
    for (k, row) in rows[1..].iter().enumerate() {
        let fields: Vec<&str> = row.split(',').collect();
        assert_eq!(fields[0], (k + 1).to_string());
        assert!(fields[1].parse::<f64>().unwrap().is_finite() && ["true", "false"].contains(&fields[4]), "{row}");
        // The scripted check against the demonstrations, beside the full bank's verdict.
        assert_eq!(fields.len(), 8, "{row}");
        assert!(fields[6].parse::<f64>().unwrap().is_finite() && !fields[7].is_empty(), "{row}");
    }
    // The table on the terminal has the same rows, and says what each selection rule would choose.
    assert_eq!(stdout(&out).lines().filter(|l| l.trim_start().starts_with(|c: char| c.is_ascii_digit())).count(), 2);
    assert!(stdout(&out).contains("audited_held_out_likelihood chooses iteration"), "{}", stdout(&out));

    // The selection rule that sees exploits, as a user sets it in a config file: every iteration's check is kept
    // and the terminal says why the reward is the one it is.
    let audited = dir.join("irl-audited.json");
    std::fs::write(
        &audited,
        r#"{"outer_iterations": 2, "q_steps": 30, "reward_steps": 10, "hidden": [16, 16], "batch_size": 32,
            "reward_selection": {"kind": "audited_held_out_likelihood", "patience": 2, "episodes": 1}}"#,
    )
    .unwrap();
    let run_audited = dir.join("irl-audited");
    let out = bicql(&["irl", "--data", &p(&data), "--out", &p(&run_audited), "--config", &p(&audited), "--quiet"]);
    assert!(out.status.success(), "{}{}", stdout(&out), stderr(&out));
    assert_eq!(std::fs::read_to_string(run_audited.join("scripted_check.csv")).unwrap().lines().count(), 3);
    assert!(stdout(&out).contains("scripted behaviour"), "{}", stdout(&out));

    // `bicql shape` writes the same reward with the potential beside it; SAC reads it and says so.
    let shaped = dir.join("shaped");
    let reward = p(&run.join("reward"));
    let out = bicql(&["shape", "--reward", &reward, "--data", &p(&data), "--scale", "5", "--out", &p(&shaped)]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(stdout(&out).contains("potential of scale 5 on 1000 expert states"), "{}", stdout(&out));
    let card: serde_json::Value = serde_json::from_slice(&std::fs::read(shaped.join("reward.json")).unwrap()).unwrap();
    assert_eq!(card["shaping"]["scale"], 5.0);
    assert!(shaped.join("shaping.safetensors").exists());
    let (sac, sac_config) = (dir.join("sac"), dir.join("sac.json"));
    let tiny_sac =
        r#"{"total_steps": 300, "learning_starts": 200, "batch_size": 32, "hidden": [16, 16], "eval_every": 0}"#;
    std::fs::write(&sac_config, tiny_sac).unwrap();
    // A short SAC run on a reward folder; what its config.json says of the reward.
    let sac_on = |reward: &PathBuf, out: &PathBuf| -> String {
        let run = bicql(&[
            "sac",
            "--task",
            "hopper",
            "--quiet",
            "--config",
            &p(&sac_config),
            "--reward",
            &p(reward),
            "--out",
            &p(out),
        ]);
        assert!(run.status.success(), "{}", stderr(&run));
        std::fs::read_to_string(out.join("config.json")).unwrap()
    };
    assert!(sac_on(&shaped, &sac).contains("shaped toward the demonstrations"));
    for (bad, says) in [("0", "--scale must be a positive number"), ("nan", "--scale must be a positive number")] {
        let out = bicql(&["shape", "--reward", &reward, "--data", &p(&data), "--scale", bad, "--out", &p(&shaped)]);
        assert!(!out.status.success() && stderr(&out).contains(says), "{}", stderr(&out));
    }
    // A shaped (or gated) reward is a new folder: never written over its input, under any spelling
    // of the path, nor over another reward; the input stays as it was.
    let before = std::fs::read(Path::new(&reward).join("reward.json")).unwrap();
    for out_path in [
        reward.clone(),
        format!("{reward}/"),
        format!("{reward}/../{}", Path::new(&reward).file_name().unwrap().to_string_lossy()),
    ] {
        let out = bicql(&["shape", "--reward", &reward, "--data", &p(&data), "--scale", "1", "--out", &out_path]);
        assert!(!out.status.success() && stderr(&out).contains("exists and is not empty"), "{}", stderr(&out));
        let out = bicql(&["gate", "--reward", &reward, "--data", &p(&data), "--out", &out_path]);
        assert!(!out.status.success() && stderr(&out).contains("exists and is not empty"), "{}", stderr(&out));
    }
    let out = bicql(&["gate", "--reward", &reward, "--data", &p(&data), "--out", &p(&shaped)]);
    assert!(!out.status.success() && stderr(&out).contains("choose a new --out"), "{}", stderr(&out));
    assert_eq!(std::fs::read(Path::new(&reward).join("reward.json")).unwrap(), before);
    // An empty folder made beforehand is fine, and is then the whole reward folder.
    let empty = dir.join("made-empty");
    std::fs::create_dir_all(&empty).unwrap();
    let out = bicql(&["gate", "--reward", &reward, "--data", &p(&data), "--out", &p(&empty)]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(empty.join("reward.json").is_file() && empty.join("support.safetensors").is_file());
    let leftovers: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().contains(".tmp-"))
        .collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");
    // By the critic learned with the reward: its card names the critic's constants, SAC reads it.
    let by_critic = dir.join("by-critic");
    let q = p(&run.join("q/q.safetensors"));
    let out = bicql(&["shape", "--reward", &reward, "--critic", &q, "--scale", "1", "--out", &p(&by_critic)]);
    assert!(out.status.success(), "{}", stderr(&out));
    let card: serde_json::Value =
        serde_json::from_slice(&std::fs::read(by_critic.join("reward.json")).unwrap()).unwrap();
    assert_eq!(card["shaping"]["critic"]["sizes"], serde_json::json!([14, 16, 16, 1]));
    assert_eq!(card["shaping"]["critic"]["samples"], 64);
    assert!(sac_on(&by_critic, &dir.join("sac-critic")).contains("its critic's soft value"));
    // A file that is no critic of this reward is refused by its name.
    let elsewhere = p(&dir.join("by-critic-again"));
    let out = bicql(&["shape", "--reward", &reward, "--critic", &p(&data), "--scale", "1", "--out", &elsewhere]);
    assert!(!out.status.success() && stderr(&out).contains("demos.hdf5"), "{}", stderr(&out));
    let out = bicql(&["shape", "--reward", &reward, "--scale", "1", "--out", &elsewhere]);
    assert!(!out.status.success() && stderr(&out).contains("--data"), "{}", stderr(&out));
    // `bicql paid`: a row per action choice, and the shaping's potential when there is one.
    let out = bicql(&["paid", "--reward", &p(&by_critic), "--data", &p(&data)]);
    assert!(out.status.success(), "{}", stderr(&out));
    let text = stdout(&out);
    for row in ["| the data's | ", "| zero | ", "| uniform | "] {
        let line = text.lines().find(|l| l.starts_with(row)).unwrap_or_else(|| panic!("no row {row}: {text}"));
        let cells: Vec<f64> = line.split('|').filter_map(|c| c.trim().parse().ok()).collect();
        assert!(cells.len() == 2 && cells.iter().all(|x| x.is_finite()), "{line}");
    }
    assert!(text.contains("the shaping's potential Φ(s) over the data's states: mean"), "{text}");
    let out = bicql(&["paid", "--reward", &reward, "--data", &p(&data)]);
    assert!(out.status.success() && !stdout(&out).contains("potential"), "{}", stdout(&out));
    // `bicql gate --occupancy --occupancy-slack S`: each point pays for S times its share.
    let gate = |slack: &str, out: &PathBuf| {
        let args = ["gate", "--reward", &reward, "--data", &p(&data), "--width", "3", "--occupancy"];
        bicql(&[&args[..], &["--occupancy-slack", slack, "--out", &p(out)]].concat())
    };
    let (tight, slack) = (dir.join("tight"), dir.join("slack"));
    for (s, out) in [("1", &tight), ("2", &slack)] {
        let run = gate(s, out);
        assert!(run.status.success(), "{}", stderr(&run));
    }
    let capacity = |dir: &PathBuf| {
        let card: serde_json::Value = serde_json::from_slice(&std::fs::read(dir.join("reward.json")).unwrap()).unwrap();
        card["support"]["capacity"].as_f64().unwrap()
    };
    assert!((capacity(&slack) - 2.0 * capacity(&tight)).abs() < 1e-9);
    // What SAC and the audit print of the reward names the slack when it is not 1.
    let describe = |dir: &PathBuf| {
        let out = bicql(&["paid", "--reward", &p(dir), "--data", &p(&data)]);
        assert!(out.status.success(), "{}", stderr(&out));
        stdout(&out).lines().next().unwrap().to_string()
    };
    assert!(describe(&slack).contains(", slack 2.000)") && !describe(&tight).contains("slack"));
    let out = gate("0.5", &dir.join("bad"));
    assert!(!out.status.success() && stderr(&out).contains("--occupancy-slack must be a number ≥ 1"));
    let out = bicql(&["gate", "--reward", &reward, "--data", &p(&data), "--occupancy-slack", "2", "--out", "x"]);
    assert!(!out.status.success() && stderr(&out).contains("--occupancy"), "{}", stderr(&out));
    // `bicql paid --along N`: a row per N steps of episode time, the occupancy gate beside the
    // nearest-neighbour gate and the reward ungated.
    let out = bicql(&["paid", "--reward", &p(&tight), "--data", &p(&data), "--along", "250"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let text = stdout(&out);
    assert!(text.contains("| steps | transitions | as saved | nearest-neighbour gate | ungated |"), "{text}");
    let rows: Vec<&str> = text.lines().filter(|l| l.starts_with("| ") && l.contains('–')).collect();
    assert!(!rows.is_empty() && rows[0].starts_with("| 0–249 | "), "{text}");
    let mut transitions = 0;
    for row in &rows {
        let cells: Vec<f64> = row.split('|').skip(2).filter_map(|c| c.trim().parse().ok()).collect();
        assert!(cells.len() == 4 && cells[1..].iter().all(|x| x.is_finite() && *x >= 0.0), "{row}");
        transitions += cells[0] as usize;
    }
    let paid_on = text.lines().next().unwrap();
    assert!(paid_on.contains(&format!("on {transitions} transitions")), "{paid_on} vs {transitions}");
    // The step-to-step table: each variant and the data's own rewards; the saved reward's mean
    // per step is the one of the first table (the data's actions).
    let row = |start: &str| -> Vec<f64> {
        let line = text.lines().find(|l| l.starts_with(start)).unwrap_or_else(|| panic!("no {start:?} in {text}"));
        line.split('|').skip(2).filter_map(|c| c.trim().parse().ok()).collect()
    };
    assert!(text.contains("| reward | mean per step | std per step | lag-1 autocorrelation |"), "{text}");
    let (saved, first) = (row("| as saved | "), row("| the data's | "));
    assert!(saved.len() == 4 && (saved[0] - first[0]).abs() < 1e-3, "{saved:?} {first:?}");
    for name in
        ["| nearest-neighbour gate | ", "| ungated | ", "| ungated, the zero action | ", "| the data's rewards | "]
    {
        let r = row(name);
        assert!(r.len() == 4 && r[1] >= 0.0 && (-1.0..=1.0).contains(&r[2]), "{name} {r:?}");
    }
    let out = bicql(&["paid", "--reward", &p(&tight), "--data", &p(&data), "--along", "0"]);
    assert!(!out.status.success() && stderr(&out).contains("--along must be a positive"));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn sac_mixes_demonstrations_into_its_batches_only_when_asked() {
    let dir = scratch("sac-demos");
    let p = |x: &PathBuf| x.to_str().unwrap().to_string();
    let data = dir.join("demos.hdf5");
    let out = bicql(&["dataset", "--task", "hopper", "--kind", "expert", "--episodes", "1", "--out", &p(&data)]);
    assert!(out.status.success(), "{}", stderr(&out));
    let tiny = dir.join("sac.json");
    std::fs::write(
        &tiny,
        r#"{"total_steps": 400, "learning_starts": 200, "batch_size": 32, "hidden": [16, 16],
            "eval_every": 0, "checkpoint_every": 200, "log_every": 100}"#,
    )
    .unwrap();
    let sac = |extra: &[&str], out: &str| {
        let run = dir.join(out);
        let mut args = vec!["sac", "--task", "hopper", "--quiet", "--config", tiny.to_str().unwrap()];
        args.extend_from_slice(extra);
        let run = p(&run);
        args.extend_from_slice(&["--out", &run]);
        bicql(&args)
    };
    // A share without demonstrations, demonstrations without a share, a share out of range.
    let out = sac(&["--demonstration-share", "0.25"], "no-data");
    assert_eq!(out.status.code(), Some(1));
    assert!(
        stderr(&out).contains("demonstration_share") && stderr(&out).contains("--demonstrations"),
        "{}",
        stderr(&out)
    );
    let out = sac(&["--demonstrations", &p(&data)], "no-share");
    assert_eq!(out.status.code(), Some(1));
    assert!(stderr(&out).contains("--demonstration-share"), "{}", stderr(&out));
    let out = sac(&["--demonstrations", &p(&data), "--demonstration-share", "1"], "too-much");
    assert_eq!(out.status.code(), Some(1));
    assert!(stderr(&out).contains("demonstration_share: must lie in [0, 1)"), "{}", stderr(&out));
    // Stopped and resumed with the same demonstrations; config.json records the share.
    let args = ["--demonstrations", &p(&data), "--demonstration-share", "0.25"];
    let out = sac(&[&args[..], &["--stop-at", "300"]].concat(), "mixed");
    assert!(out.status.success(), "{}", stderr(&out));
    let config = std::fs::read_to_string(dir.join("mixed/config.json")).unwrap();
    assert!(config.contains("\"demonstration_share\": 0.25") && config.contains("1000 expert transitions"), "{config}");
    let resume = |extra: &[&str]| {
        let run = p(&dir.join("mixed"));
        bicql(&[&["sac", "--task", "hopper", "--quiet", "--resume", "--out", &run][..], extra].concat())
    };
    let out = resume(&[]);
    assert_eq!(out.status.code(), Some(1), "a resume without the demonstrations is refused");
    assert!(stderr(&out).contains("--demonstrations"), "{}", stderr(&out));
    let out = resume(&["--demonstrations", &p(&data)]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(stdout(&out).contains("finished SAC"), "{}", stdout(&out));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn run_with_a_demonstration_share_passes_its_demonstrations_to_sac_and_reports_it_separately() {
    let dir = scratch("run-demos");
    let p = |x: &PathBuf| x.to_str().unwrap().to_string();
    let tiny_sac = dir.join("sac.json");
    std::fs::write(
        &tiny_sac,
        r#"{"total_steps": 600, "learning_starts": 300, "batch_size": 32, "hidden": [16, 16],
            "eval_every": 300, "eval_episodes": 1, "checkpoint_every": 300, "log_every": 100,
            "demonstration_share": 0.25}"#,
    )
    .unwrap();
    let tiny_irl = dir.join("irl.json");
    std::fs::write(
        &tiny_irl,
        r#"{"outer_iterations": 1, "q_steps": 20, "reward_steps": 10, "hidden": [16, 16], "batch_size": 32}"#,
    )
    .unwrap();
    let run = dir.join("run");
    let out = tiny_run(&[], &tiny_irl, &tiny_sac, &run);
    assert!(out.status.success(), "{}{}", stdout(&out), stderr(&out));
    let description = std::fs::read_to_string(run.join("sac/config.json")).unwrap();
    assert!(description.contains("\"demonstration_share\": 0.25"), "{description}");
    assert!(description.contains("expert transitions, fingerprint"), "the run's demonstrations: {description}");
    let report = std::fs::read_to_string(run.join("report.md")).unwrap();
    assert!(report.contains("| demonstrations mixed into SAC's batches | 8 of every 32 rows"), "{report}");
    let result: serde_json::Value = serde_json::from_slice(&std::fs::read(run.join("result.json")).unwrap()).unwrap();
    assert_eq!(result["sac_demonstration_share"], 0.25);
    // 600 env steps come before the expert's first evaluation (10k): no reference is invented.
    assert!(result["true_reward_sac_score"].is_null(), "{result}");
    let out = bicql(&["results", &p(&run)]);
    assert!(stdout(&out).contains("| hopper | 1 | 0 | default | 0.25 |"), "{}", stdout(&out));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn run_with_true_reward_trains_the_control_as_bicql_sac_on_the_true_reward_would() {
    let dir = scratch("run-control");
    let p = |x: &PathBuf| x.to_str().unwrap().to_string();
    // SAC with demonstrations in its batches on the learned reward; the control has none.
    let sac = r#"{"total_steps": 600, "learning_starts": 300, "batch_size": 32, "hidden": [16, 16],
        "eval_every": 300, "eval_episodes": 1, "checkpoint_every": 300, "log_every": 100"#;
    let (tiny_sac, plain_sac) = (dir.join("sac.json"), dir.join("plain.json"));
    std::fs::write(&tiny_sac, format!("{sac}, \"demonstration_share\": 0.25}}")).unwrap();
    std::fs::write(&plain_sac, format!("{sac}}}")).unwrap();
    let tiny_irl = dir.join("irl.json");
    std::fs::write(
        &tiny_irl,
        r#"{"outer_iterations": 1, "q_steps": 20, "reward_steps": 10, "hidden": [16, 16], "batch_size": 32}"#,
    )
    .unwrap();
    let run = dir.join("run");
    let args = ["run", "--quiet", "--trajectories", "1", "--no-bc", "--true-reward", "--seed", "3"];
    let config = ["--irl-config", &p(&tiny_irl), "--sac-config", &p(&tiny_sac), "--out", &p(&run)];
    let out = bicql(&["--threads", "1"].iter().chain(&args).chain(&config).copied().collect::<Vec<_>>());
    assert!(out.status.success(), "{}{}", stdout(&out), stderr(&out));
    assert!(stdout(&out).contains("[4/4] SAC on the task's true reward (the control"), "{}", stdout(&out));
    // The same as SAC on the true reward run directly with the same settings and seed, share 0.
    let direct = dir.join("direct");
    let out = bicql(
        &["--threads", "1", "sac", "--quiet", "--task", "hopper", "--seed", "3"]
            .iter()
            .copied()
            .chain(["--config", &p(&plain_sac), "--out", &p(&direct)].iter().map(|s| &**s))
            .collect::<Vec<_>>(),
    );
    assert!(out.status.success(), "{}", stderr(&out));
    let evals = |d: &PathBuf| std::fs::read_to_string(d.join("evals.csv")).unwrap();
    let strip_wall = |t: String| t.lines().map(|l| l.rsplit_once(',').unwrap().0.to_string()).collect::<Vec<_>>();
    assert_eq!(strip_wall(evals(&run.join("true-reward"))), strip_wall(evals(&direct)));
    let result: serde_json::Value = serde_json::from_slice(&std::fs::read(run.join("result.json")).unwrap()).unwrap();
    let last: f64 = evals(&direct).lines().last().unwrap().split(',').nth(1).unwrap().parse().unwrap();
    assert_eq!(result["true_reward_control_final_return"].as_f64(), Some(last), "{result}");
    assert!(result["true_reward_control_normalised_score"].is_f64(), "{result}");
    let report = std::fs::read_to_string(run.join("report.md")).unwrap();
    assert!(report.contains("this run's SAC seed and env steps (`true-reward/`, the control)"), "{report}");
    let control = result["true_reward_control_normalised_score"].as_f64().unwrap();
    let out = bicql(&["results", &p(&run)]);
    let core_hours = bicql_core::timing::Timings::read(&run).unwrap().total().core_s / 3600.0;
    assert!(
        stdout(&out).contains(&format!(" | {control:.1} | {core_hours:.2} | `")),
        "the control's column, then the run's core-hours: {}",
        stdout(&out)
    );
    // Resumed, the finished control is found finished (the same numbers, nothing trained again).
    let out = bicql(&["--threads", "1"].iter().chain(&args).chain(&config).copied().collect::<Vec<_>>());
    assert!(out.status.success(), "{}", stderr(&out));
    let again: serde_json::Value = serde_json::from_slice(&std::fs::read(run.join("result.json")).unwrap()).unwrap();
    assert_eq!(again["true_reward_control_final_return"], result["true_reward_control_final_return"]);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn iqlearn_and_csil_write_rewards_that_sac_and_eval_read() {
    let dir = scratch("peers");
    let p = |x: &PathBuf| x.to_str().unwrap().to_string();
    let demos = dir.join("demos.hdf5");
    let out = bicql(&[
        "dataset",
        "--task",
        "hopper",
        "--kind",
        "expert",
        "--episodes",
        "2",
        "--seed",
        "0",
        "--out",
        &p(&demos),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    // IQ-Learn: stopped, refused without --resume, resumed; its policy and reward are written.
    let tiny_iq = dir.join("iq.json");
    std::fs::write(&tiny_iq, r#"{"steps": 200, "batch_size": 32, "hidden": [32, 32], "eval_every": 0, "eval_episodes": 2, "checkpoint_every": 50}"#).unwrap();
    let iq_dir = dir.join("iqlearn");
    let iq =
        |extra: &[&str]| bicql(&[&["iqlearn", "--quiet", "--data", &p(&demos), "--out", &p(&iq_dir)], extra].concat());
    let out = iq(&["--config", &p(&tiny_iq), "--seed", "3", "--stop-at", "100"]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(stdout(&out).contains("stopped before the first evaluation"), "{}", stdout(&out));
    let out = iq(&["--config", &p(&tiny_iq)]);
    assert_eq!(out.status.code(), Some(1));
    assert!(stderr(&out).contains("--resume"), "{}", stderr(&out));
    let out = iq(&["--resume", "--seed", "4"]);
    assert_eq!(out.status.code(), Some(1), "another seed is another run");
    assert!(stderr(&out).contains("only --steps may change"), "{}", stderr(&out));
    // The run's own seed given again (as scripts/peers.sh does) resumes it.
    let out = iq(&["--resume", "--seed", "3"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let text = stdout(&out);
    assert!(text.contains("at step 200") && text.contains("implicit reward written"), "{text}");
    // CSIL, with a bad field named first.
    std::fs::write(dir.join("bad-csil.json"), r#"{"prior": 1.0}"#).unwrap();
    let csil_dir = dir.join("csil");
    let out =
        bicql(&["csil", "--data", &p(&demos), "--config", &p(&dir.join("bad-csil.json")), "--out", &p(&csil_dir)]);
    assert_eq!(out.status.code(), Some(1));
    assert!(stderr(&out).contains("prior") && stderr(&out).contains("bad-csil.json"), "{}", stderr(&out));
    let out = bicql(&["csil", "--quiet", "--data", &p(&demos), "--steps", "300", "--out", &p(&dir.join("csil2"))]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(stdout(&out).contains("reward written"), "{}", stdout(&out));
    let csil_reward = dir.join("csil2/reward");
    // Every consumer reads them: eval (the policy, and both rewards over its episodes), SAC.
    let policy = p(&iq_dir.join("policy"));
    let iq_reward = p(&iq_dir.join("reward"));
    let out =
        bicql(&["eval", "--policy", &policy, "--episodes", "1", "--reward", &iq_reward, "--reward", &p(&csil_reward)]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(stdout(&out).contains("learned reward per step"), "{}", stdout(&out));
    let tiny_sac = dir.join("sac.json");
    std::fs::write(
        &tiny_sac,
        r#"{"total_steps": 600, "learning_starts": 300, "batch_size": 32, "hidden": [32, 32],
            "eval_every": 600, "eval_episodes": 1, "checkpoint_every": 600, "log_every": 300}"#,
    )
    .unwrap();
    for (name, reward) in [("sac-iq", iq_reward.clone()), ("sac-csil", p(&csil_reward))] {
        let out = bicql(&[
            "sac",
            "--task",
            "hopper",
            "--quiet",
            "--config",
            &p(&tiny_sac),
            "--reward",
            &reward,
            "--out",
            &p(&dir.join(name)),
        ]);
        assert!(out.status.success(), "{}", stderr(&out));
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_run_whose_sac_stage_finished_shorter_than_the_plan_continues_it_to_the_same_files() {
    // A run folder made when the budget gave SAC fewer env steps (as the kept grid's 300k ones
    // under today's per-task default): `bicql run` with the longer plan continues the finished
    // stage from its last checkpoint, to the files of a run made at the longer plan from the start.
    let dir = scratch("continue");
    let p = |x: &PathBuf| x.to_str().unwrap().to_string();
    let sac_of = |steps: u32| {
        let path = dir.join(format!("sac-{steps}.json"));
        std::fs::write(
            &path,
            format!(
                r#"{{"total_steps": {steps}, "learning_starts": 200, "batch_size": 32, "hidden": [16, 16],
                    "eval_every": 200, "eval_episodes": 1, "checkpoint_every": 200, "log_every": 100}}"#
            ),
        )
        .unwrap();
        path
    };
    let tiny_irl = dir.join("irl.json");
    std::fs::write(
        &tiny_irl,
        r#"{"outer_iterations": 1, "q_steps": 20, "reward_steps": 10, "hidden": [16, 16], "batch_size": 32}"#,
    )
    .unwrap();
    let run_with = |steps: u32, out: &PathBuf| tiny_run(&["--threads", "1"], &tiny_irl, &sac_of(steps), out);
    let (grown, direct) = (dir.join("grown"), dir.join("direct"));
    for (steps, out) in [(400, &grown), (600, &grown), (600, &direct)] {
        let o = run_with(steps, out);
        assert!(o.status.success(), "{steps}: {}{}", stdout(&o), stderr(&o));
    }
    let evals = |run: &PathBuf| {
        let text = std::fs::read_to_string(run.join("sac/evals.csv")).unwrap();
        // Step and the true return's mean and std: the wall-clock columns differ by run.
        text.lines().map(|l| l.split(',').take(3).collect::<Vec<_>>().join(",")).collect::<Vec<_>>()
    };
    assert_eq!(evals(&grown).len(), 4, "a header and evaluations at 200, 400, 600: {:?}", evals(&grown));
    assert_eq!(evals(&grown), evals(&direct));
    let weights = |run: &PathBuf| std::fs::read(run.join("sac/policy/policy.safetensors")).unwrap();
    assert_eq!(weights(&grown), weights(&direct), "the continued run's final policy is the direct run's");
    let result: serde_json::Value = serde_json::from_slice(&std::fs::read(grown.join("result.json")).unwrap()).unwrap();
    assert_eq!(result["env_steps"], 600, "{result}");
    let config = std::fs::read_to_string(grown.join("sac/config.json")).unwrap();
    assert!(config.contains("\"total_steps\": 600"), "config.json says the run's length now: {config}");
    // A plan shorter than the finished stage is refused, naming the folder; nothing is changed.
    let before = weights(&grown);
    let o = run_with(400, &grown);
    assert_eq!(o.status.code(), Some(1), "{}", stdout(&o));
    assert!(stderr(&o).contains("finished at 600 env steps, more than this plan's 400"), "{}", stderr(&o));
    assert!(stderr(&o).contains(&p(&grown.join("sac"))), "{}", stderr(&o));
    assert_eq!(weights(&grown), before);
    std::fs::remove_dir_all(&dir).unwrap();
}

/// `bicql dataset --kind scripted`: the demonstrations beside the audit's reward-free scripted episodes, which
/// the contrast takes as negatives (`data_negatives` is refused on expert-only data, accepted here).
#[test]
fn scripted_dataset_feeds_the_contrast_its_negatives() {
    let dir = scratch("scripted");
    let p = |x: &PathBuf| x.to_str().unwrap().to_string();
    let data = dir.join("scripted.hdf5");
    let out = bicql(&["dataset", "--task", "hopper", "--kind", "scripted", "--episodes", "1", "--out", &p(&data)]);
    assert!(out.status.success(), "{}", stderr(&out));
    let text = stdout(&out);
    let line = |who: &str| text.lines().find(|l| l.trim_start().starts_with(who)).map(str::to_string);
    // The pose hold stands to the time limit; the zero action and random actions fall.
    assert!(
        line("hold-initial-pose")
            .is_some_and(|l| l.ends_with(", 0 ended by termination (a fall) before the time limit")),
        "{text}"
    );
    assert!(
        line("zero-action").is_some_and(|l| l.ends_with(", 1 ended by termination (a fall) before the time limit")),
        "{text}"
    );
    assert!(line("random").is_some() && line("expert").is_some(), "{text}");
    let expert_only = dir.join("expert.hdf5");
    let out = bicql(&["dataset", "--task", "hopper", "--episodes", "1", "--out", &p(&expert_only)]);
    assert!(out.status.success(), "{}", stderr(&out));
    let tiny = dir.join("irl.json");
    std::fs::write(
        &tiny,
        r#"{"outer_iterations": 1, "q_steps": 20, "reward_steps": 10, "hidden": [16, 16], "batch_size": 32,
            "reward_selection": {"kind": "last"},
            "contrast": {"weight": 1.0, "l2": 0.05, "action_negatives": 0, "state_negatives": 0, "state_noise": 0.0, "data_negatives": 2}}"#,
    )
    .unwrap();
    let out = bicql(&[
        "irl",
        "--quiet",
        "--data",
        &p(&expert_only),
        "--config",
        &p(&tiny),
        "--out",
        &p(&dir.join("refused")),
    ]);
    assert!(!out.status.success() && stderr(&out).contains("data_negatives"), "{}", stderr(&out));
    let out = bicql(&["irl", "--quiet", "--data", &p(&data), "--config", &p(&tiny), "--out", &p(&dir.join("irl"))]);
    assert!(out.status.success(), "{}{}", stdout(&out), stderr(&out));
    assert!(dir.join("irl/reward/reward.json").exists());
}

#[test]
fn reach_reads_the_budget_rule_off_true_reward_runs() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    // Without --run, the three shipped controls (seeds 1-3, assets/policies/walker2d/controls/) give the
    // shipped default: their mean holds 90 only from 1M, their last row.
    let out = bicql(&["reach", "--task", "walker2d"]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(
        stdout(&out).contains("controls/seed3.csv")
            && stdout(&out).contains(": 1000000 (the shipped default: 1000000)"),
        "{}",
        stdout(&out)
    );
    // Hopper has no controls: the shipped expert's own run alone gives its default.
    let out = bicql(&["reach", "--task", "hopper"]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(
        stdout(&out).contains("the shipped expert's run")
            && stdout(&out).contains(": 300000 (the shipped default: 300000)"),
        "{}",
        stdout(&out)
    );
    // The kept Xeon controls (seeds 1 and 2; session 11's runs, continued in session 18) beside it: the rows
    // end at 490k with the expert's run; at 400k the mean is 82.7, short of 90.
    let kept =
        |seed: u32| root.join(format!("docs/results/screening/truesac/walker2d-seed{seed}")).display().to_string();
    let out =
        bicql(&["reach", "--task", "walker2d", "--run", &kept(1), "--run", &kept(2), "--with-expert-run", "--json"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let rows = json["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 4, "100k to 400k, within the expert's run (490k): {json}");
    let last = &rows[3];
    assert_eq!(last["steps"], 400_000);
    let scores: Vec<f64> = last["scores"].as_array().unwrap().iter().map(|s| s.as_f64().unwrap()).collect();
    assert_eq!(scores.iter().map(|s| format!("{s:.1}")).collect::<Vec<_>>(), ["97.5", "85.6", "64.9"]);
    assert!((last["mean"].as_f64().unwrap() - 82.7).abs() < 0.05, "{last}");
    // Each run's mean over its ten evaluations in (300k, 400k]: 79.0, 89.9, 63.6.
    let windows: Vec<String> =
        last["window_scores"].as_array().unwrap().iter().map(|s| format!("{:.1}", s.as_f64().unwrap())).collect();
    assert_eq!(windows, ["79.0", "89.9", "63.6"], "{last}");
    assert!((last["window_mean"].as_f64().unwrap() - 77.5).abs() < 0.05, "{last}");
    assert!(json["budget"].is_null(), "the mean never holds 90 within these runs: {json}");
    // A run on a learned reward is not the evaluator's reach: refused, naming the field.
    let dir = scratch("reach");
    std::fs::write(dir.join("config.json"), r#"{"task": "Walker2d-v4", "reward": "learned reward x", "config": {}}"#)
        .unwrap();
    let out = bicql(&["reach", "--task", "walker2d", "--run", dir.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(1));
    assert!(stderr(&out).contains("field `reward`") && stderr(&out).contains("config.json"), "{}", stderr(&out));
    let out = bicql(&["reach", "--task", "hopper", "--run", &kept(1)]);
    assert_eq!(out.status.code(), Some(1));
    assert!(stderr(&out).contains("field `task`") && stderr(&out).contains("Walker2d-v4"), "{}", stderr(&out));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_reward_of_the_next_state_is_learned_audited_regated_and_optimised_from_the_command_line() {
    let (dir, data) = scratch_with_demonstrations("state-reward");
    let p = |x: &PathBuf| x.to_str().unwrap().to_string();
    // Refused beside an option of [s; a], naming the field and the file.
    let bad = dir.join("bad.json");
    std::fs::write(&bad, r#"{"reward_inputs": "next_state", "reward_alternatives": 2}"#).unwrap();
    let out = bicql(&["irl", "--data", &p(&data), "--out", &p(&dir.join("bad")), "--config", &p(&bad), "--quiet"]);
    assert_eq!(out.status.code(), Some(1));
    assert!(stderr(&out).contains("reward_alternatives") && stderr(&out).contains("reward_inputs"), "{}", stderr(&out));
    let tiny = dir.join("irl.json");
    std::fs::write(
        &tiny,
        r#"{"outer_iterations": 2, "q_steps": 30, "reward_steps": 10, "hidden": [16, 16], "batch_size": 32,
            "reward_selection": {"kind": "last"}, "reward_inputs": "next_state",
            "support_gate": {"features": "states", "width": 3.0, "occupancy": true}}"#,
    )
    .unwrap();
    let run = dir.join("irl");
    let out = bicql(&["irl", "--data", &p(&data), "--out", &p(&run), "--config", &p(&tiny), "--quiet"]);
    assert!(out.status.success(), "{}{}", stdout(&out), stderr(&out));
    let reward = run.join("reward");
    let card: serde_json::Value = serde_json::from_slice(&std::fs::read(reward.join("reward.json")).unwrap()).unwrap();
    assert_eq!((card["kind"].as_str(), &card["form"]["of"]), (Some("bicql_reward_state_mlp"), &"next_state".into()));
    assert_eq!(card["sizes"][0], 11, "{card}");
    // The audit and `bicql gate` read it as any reward; SAC is paid it and names it.
    let out = bicql(&["audit", "--reward", &p(&reward), "--episodes", "1", "--no-kept", "--json"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let audit: serde_json::Value = serde_json::from_str(&stdout(&out)).unwrap();
    assert!(audit["sets"].as_array().unwrap().iter().all(|s| s["learned_return"].as_f64().unwrap().is_finite()));
    let regated = dir.join("regated");
    let out = bicql(&["gate", "--reward", &p(&reward), "--data", &p(&data), "--width", "2", "--out", &p(&regated)]);
    assert!(out.status.success(), "{}", stderr(&out));
    let tiny = r#"{"total_steps": 300, "learning_starts": 200, "batch_size": 32, "hidden": [16, 16], "eval_every": 0}"#;
    let (sac, out) = hopper_sac(&dir, tiny, &["--reward", &p(&regated)]);
    assert!(out.status.success(), "{}", stderr(&out));
    let config = std::fs::read_to_string(sac.join("config.json")).unwrap();
    assert!(config.contains("BiCQL-ML reward of the next state"), "{config}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// `bicql sac --task hopper --quiet --config DIR/sac.json ARGS --out DIR/sac`, with `config` (SacConfig fields as
/// JSON) written to DIR/sac.json first: the run's folder and what the command gave.
fn hopper_sac(dir: &Path, config: &str, args: &[&str]) -> (PathBuf, Output) {
    let (file, sac) = (dir.join("sac.json"), dir.join("sac"));
    std::fs::write(&file, config).unwrap();
    let head = ["sac", "--task", "hopper", "--quiet", "--config", file.to_str().unwrap()];
    let out = bicql(&[&head[..], args, &["--out", sac.to_str().unwrap()]].concat());
    (sac, out)
}

/// The JSON of a run's latest checkpoint (`checkpoints/LATEST` → `state.json`), edited by `edit`.
fn edit_latest_checkpoint(run: &Path, edit: impl FnOnce(&mut serde_json::Value)) {
    let latest = std::fs::read_to_string(run.join("checkpoints/LATEST")).unwrap();
    let path = run.join("checkpoints").join(latest.trim()).join("state.json");
    let mut state: serde_json::Value = serde_json::from_slice(&std::fs::read(&path).unwrap()).unwrap();
    edit(&mut state);
    std::fs::write(&path, serde_json::to_vec(&state).unwrap()).unwrap();
}

/// Bad input ends with exit 1 and an error naming what is wrong, never a panic (exit 101) or an abort.
fn refused(out: &Output, says: &[&str]) {
    let err = stderr(out);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(!err.contains("panicked"), "{err}");
    for s in says {
        assert!(err.contains(s), "expected {s:?} in: {err}");
    }
}

#[test]
fn damaged_or_mismatched_inputs_are_errors_that_name_them_never_panics() {
    let (dir, data) = scratch_with_demonstrations("damaged");
    let p = |x: &Path| x.to_str().unwrap().to_string();
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    let ant = root.join("assets/policies/ant");

    // Another task's policies, for data or for a check of shipped experts.
    let out = bicql(&[
        "dataset",
        "--task",
        "hopper",
        "--episodes",
        "1",
        "--policies",
        &p(&ant),
        "--out",
        &p(&dir.join("x.hdf5")),
    ]);
    refused(&out, &["ant/expert", "takes 27 observations", "Hopper-v4 has 11"]);
    let out = bicql(&["experts", "--check", &p(&ant), "--task", "hopper", "--episodes", "1"]);
    refused(&out, &["takes 27 observations"]);

    // A policy card whose sizes its weights file does not hold (here: a hidden width of 2^40).
    let policy = dir.join("policy");
    std::fs::create_dir_all(&policy).unwrap();
    let expert = root.join("assets/policies/hopper/expert");
    std::fs::copy(expert.join("policy.safetensors"), policy.join("policy.safetensors")).unwrap();
    let mut card: serde_json::Value =
        serde_json::from_slice(&std::fs::read(expert.join("policy.json")).unwrap()).unwrap();
    card["sizes"] = serde_json::json!([11, 1u64 << 40, 256, 6]);
    std::fs::write(policy.join("policy.json"), serde_json::to_vec(&card).unwrap()).unwrap();
    refused(&bicql(&["eval", "--policy", &p(&policy), "--episodes", "1"]), &["policy.safetensors", "layers.0.weight"]);

    // A NaN in the data a reward is paid on.
    let reward = root.join("docs/results/hopper-10traj-default-gated-seed0/reward");
    let mut nan = bicql_core::dataset::Dataset::read_hdf5(&data).unwrap();
    nan.observations[5] = f32::NAN;
    let nan_path = dir.join("nan.hdf5");
    nan.write_hdf5(&nan_path).unwrap();
    refused(
        &bicql(&["paid", "--reward", &p(&reward), "--data", &p(&nan_path)]),
        &["nan.hdf5", "`observations`", "NaN"],
    );

    // A SAC checkpoint whose saved observation does not fit the task.
    let tiny = r#"{"total_steps": 60, "learning_starts": 10, "batch_size": 4, "hidden": [8], "eval_every": 0,
            "checkpoint_every": 20, "log_every": 10, "buffer_size": 100}"#;
    let (sac, out) = hopper_sac(&dir, tiny, &["--stop-at", "40"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let latest = std::fs::read_to_string(sac.join("checkpoints/LATEST")).unwrap();
    let good = std::fs::read(sac.join("checkpoints").join(latest.trim()).join("state.json")).unwrap();
    edit_latest_checkpoint(&sac, |s| s["obs"] = serde_json::json!([0.0, 1.0, 2.0]));
    refused(&bicql(&["sac", "--task", "hopper", "--quiet", "--resume", "--out", &p(&sac)]), &["`obs`", "damaged"]);
    // …or whose replay buffer is not the run's (a capacity of 0 against its buffer_size of 100).
    std::fs::write(sac.join("checkpoints").join(latest.trim()).join("state.json"), &good).unwrap();
    edit_latest_checkpoint(&sac, |s| s["buffer"]["capacity"] = serde_json::json!(0));
    refused(
        &bicql(&["sac", "--task", "hopper", "--quiet", "--resume", "--out", &p(&sac)]),
        &["buffer_size is 100", "damaged"],
    );

    // Sizes no machine holds, in any learner's configuration, are refused before anything is allocated.
    std::fs::write(dir.join("bc.json"), r#"{"hidden": [1000000000000]}"#).unwrap();
    let out = bicql(&["bc", "--data", &p(&data), "--config", &p(&dir.join("bc.json")), "--out", &p(&dir.join("bc"))]);
    refused(&out, &["hidden", "1 to 16384"]);
    std::fs::write(dir.join("dac.json"), r#"{"batch_size": 1000000000000}"#).unwrap();
    let out =
        bicql(&["dac", "--data", &p(&data), "--config", &p(&dir.join("dac.json")), "--out", &p(&dir.join("dac"))]);
    refused(&out, &["batch_size"]);
    let q = root.join("docs/results/hopper-10traj-default-gated-seed0/reward");
    let critic = p(&dir.join("q.safetensors"));
    let out = bicql(&[
        "shape",
        "--reward",
        &p(&q),
        "--critic",
        &critic,
        "--samples",
        "1000000000000",
        "--scale",
        "1",
        "--out",
        &p(&dir.join("shaped")),
    ]);
    refused(&out, &["--samples"]);
    // A run whose SAC is never evaluated would have no result to report.
    std::fs::write(dir.join("noeval.json"), r#"{"eval_every": 0}"#).unwrap();
    let out = bicql(&[
        "run",
        "--quiet",
        "--trajectories",
        "1",
        "--sac-config",
        &p(&dir.join("noeval.json")),
        "--out",
        &p(&dir.join("run")),
    ]);
    refused(&out, &["eval_every"]);

    // A BiCQL-ML checkpoint whose history does not match its iteration.
    let irl_config = dir.join("irl.json");
    std::fs::write(
        &irl_config,
        r#"{"outer_iterations": 3, "q_steps": 2, "reward_steps": 2, "hidden": [8], "batch_size": 8, "num_samples": 2}"#,
    )
    .unwrap();
    let irl = dir.join("irl");
    let out = bicql(&["irl", "--quiet", "--data", &p(&data), "--config", &p(&irl_config), "--out", &p(&irl)]);
    assert!(out.status.success(), "{}", stderr(&out));
    edit_latest_checkpoint(&irl, |s| {
        s["history"].as_array_mut().unwrap().pop();
    });
    refused(&bicql(&["irl", "--quiet", "--data", &p(&data), "--resume", "--out", &p(&irl)]), &["history", "damaged"]);

    // A proposal too wide to draw from, and a sweep of more seeds than any sweep runs.
    std::fs::write(&irl_config, r#"{"proposal": {"kind": "mixture", "gaussian_share": 0.5, "std": 1e300}}"#).unwrap();
    let out =
        bicql(&["irl", "--quiet", "--data", &p(&data), "--config", &p(&irl_config), "--out", &p(&dir.join("wide"))]);
    refused(&out, &["proposal.std"]);
    let spec = dir.join("huge.toml");
    std::fs::write(
        &spec,
        "tasks = [\"hopper\"]\ntrajectories = [1]\nseeds = 100000000000000\nmethods = [\"bicql-gated\"]\n",
    )
    .unwrap();
    refused(
        &bicql(&["sweep", &p(&spec), "--out", &p(&dir.join("sweep")), "--slurm", "--dry-run"]),
        &["huge.toml", "seeds"],
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn bad_input_is_refused_before_any_work_naming_the_file() {
    let dir = std::env::temp_dir().join(format!("bicql-cli-refusals-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let p = |x: &Path| x.to_str().unwrap().to_string();
    let shipped = |rel: &str| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..").join(rel);
    // HalfCheetah and Walker2d have the same sizes: the card's task decides, for a reward, a
    // policy and a dataset alike.
    let walker_reward = p(&shipped("docs/results/walker2d-10traj-default-gated-seed1/reward"));
    let out = bicql(&["audit", "--reward", &walker_reward, "--task", "halfcheetah", "--episodes", "1", "--no-kept"]);
    refused(&out, &["the task the reward was learned on (its `task`) is Walker2d-v4, not HalfCheetah-v4"]);
    let walker_expert = p(&shipped("assets/policies/walker2d/expert"));
    let out = bicql(&["eval", "--policy", &walker_expert, "--task", "halfcheetah", "--episodes", "1"]);
    refused(&out, &["the task the policy was trained on (policy.json's `task`) is Walker2d-v4"]);
    let data = dir.join("walker.hdf5");
    let out = bicql(&["--threads", "1", "dataset", "--task", "walker2d", "--episodes", "1", "--out", &p(&data)]);
    assert!(out.status.success(), "{}", stderr(&out));
    let out = bicql(&["bc", "--data", &p(&data), "--task", "halfcheetah", "--out", &p(&dir.join("bc"))]);
    refused(&out, &["the task of its transitions (metadata's `task`) is Walker2d-v4"]);
    // An output path a rename would destroy is refused before the episodes are made, leaving nothing.
    let folder = dir.join("a-folder");
    std::fs::create_dir_all(&folder).unwrap();
    let fifo = dir.join("a-fifo.hdf5");
    assert!(Command::new("mkfifo").arg(&fifo).status().unwrap().success());
    for (target, says) in [(&folder, "it is a folder"), (&fifo, "not a regular file")] {
        let out = bicql(&["dataset", "--task", "hopper", "--episodes", "1", "--out", &p(target)]);
        refused(&out, &[says]);
    }
    let names: Vec<String> =
        std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
    assert!(names.iter().all(|n| !n.contains(".tmp-")), "{names:?}");
    // `bicql run` checks every configuration file before its first stage, and names the file.
    let bad_bc = dir.join("bad-bc.json");
    std::fs::write(&bad_bc, r#"{"steps": 0}"#).unwrap();
    let run = dir.join("run");
    let out = bicql(&["run", "--budget", "quick", "--bc-config", &p(&bad_bc), "--quiet", "--out", &p(&run)]);
    refused(&out, &["bad-bc.json", "steps"]);
    assert!(!run.join("demonstrations.hdf5").exists(), "a refused run makes no demonstrations");
    // A configuration file is a JSON object: `[]` is not "every default".
    let array = dir.join("array.json");
    std::fs::write(&array, "[]").unwrap();
    let out = bicql(&["bc", "--data", &p(&data), "--config", &p(&array), "--out", &p(&dir.join("bc"))]);
    refused(&out, &["expected a JSON object"]);
    // Sweep options out of range are refused by the parser.
    let tiny = p(&shipped("assets/sweeps/tiny.toml"));
    let sweep = p(&dir.join("sweep"));
    for args in [
        vec!["--local", "0"],
        vec!["--local", "1", "--job-threads", "0"],
        vec!["--slurm", "--dry-run", "--cpus-per-task", "0"],
        vec!["--slurm", "--dry-run", "--time", "bogus"],
    ] {
        let out = bicql(&[&["sweep", tiny.as_str(), "--out", sweep.as_str()][..], &args[..]].concat());
        assert!(!out.status.success() && stderr(&out).contains("invalid value"), "{args:?}: {}", stderr(&out));
    }
    assert!(!dir.join("sweep").exists(), "a refused sweep prepares nothing");
    std::fs::remove_dir_all(&dir).unwrap();
}
