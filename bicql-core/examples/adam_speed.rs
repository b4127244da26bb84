//! Adam step time on a 23-256-256-1 critic (best of many): `cargo run --release --example adam_speed`.
use bicql_core::nn::{Activation, Adam, AdamConfig, Init, Mlp};
use rand::SeedableRng;
use std::time::Instant;
fn main() {
    for threads in [1, 2] {
        rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap().install(|| run(threads));
    }
}

fn run(threads: usize) {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
    let mut net =
        Mlp::new(&[23, 256, 256, 1], Activation::Relu, Activation::Identity, Init::TorchDefault, &mut rng).unwrap();
    let grads = net.zero_grads();
    let mut adam = Adam::new(AdamConfig::default());
    let mut best = f64::INFINITY;
    let mut times = vec![];
    for _ in 0..3000 {
        let t = Instant::now();
        adam.step_mlp(&mut net, &grads).unwrap();
        let e = t.elapsed().as_secs_f64() * 1e6;
        best = best.min(e);
        times.push(e);
    }
    times.sort_by(f64::total_cmp);
    println!(
        "{threads} thread(s): Adam over {} params: best {best:.1} us, median {:.1} us",
        net.num_params(),
        times[1500]
    );
}
