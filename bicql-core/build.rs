//! Rebuilds bicql-core when a shipped asset changes: `src/assets.rs` embeds `assets/policies`
//! and `assets/audit`, and a proc macro's file reads are not tracked by cargo on stable Rust.
fn main() {
    println!("cargo:rerun-if-changed=../assets/policies");
    println!("cargo:rerun-if-changed=../assets/audit");
}
