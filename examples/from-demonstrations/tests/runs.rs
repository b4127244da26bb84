//! The outside-crate example builds (it is a workspace member) and runs end to end.

#[test]
fn the_example_runs_from_demonstrations_to_an_agent() {
    let out = std::env::temp_dir().join(format!("bicql-from-demonstrations-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let run = std::process::Command::new(env!("CARGO_BIN_EXE_from-demonstrations"))
        .arg(&out)
        .arg("--smoke")
        .output()
        .expect("the example runs");
    let text = String::from_utf8_lossy(&run.stdout);
    assert!(run.status.success(), "{text}{}", String::from_utf8_lossy(&run.stderr));
    assert!(text.contains("demonstrations: 2000 transitions"), "{text}");
    assert!(text.contains("audit: expert paid most:"), "{text}");
    assert!(text.contains("SAC on the learned reward: true return") && text.contains("after 2000 env steps"), "{text}");
    assert!(out.join("irl/reward/reward.json").exists() && out.join("sac/policy/policy.json").exists());
    std::fs::remove_dir_all(&out).unwrap();
}
