//! What `bicql bench nn [--json]` prints: `cargo run -p bicql-core --release --example bench_nn [-- --json]`.
fn main() {
    let report = bicql_core::nn::bench::run(&bicql_core::nn::bench::NnBenchConfig::default());
    if std::env::args().any(|a| a == "--json") {
        println!("{}", serde_json::to_string_pretty(&report).expect("report serialises"));
    } else {
        print!("{report}");
    }
}
