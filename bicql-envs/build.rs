//! Compiles the C shim that turns MuJoCo's fatal errors into return codes (src/sim/guard.c),
//! against the headers mujoco-sys checked (passed on as DEP_MUJOCO_INCLUDE).
fn main() {
    println!("cargo:rerun-if-changed=src/sim/guard.c");
    let include = std::env::var("DEP_MUJOCO_INCLUDE").unwrap_or_else(|_| "/usr/include".to_string());
    cc::Build::new()
        .file("src/sim/guard.c")
        .include(include)
        .std("c11")
        .warnings(true)
        .extra_warnings(true)
        .compile("bicql_guard");
}
