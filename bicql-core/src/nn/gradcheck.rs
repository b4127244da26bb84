//! Finite-difference checks of every backward pass: Dense with each activation, whole MLPs (parameter and input
//! gradients, overwrite and accumulate), the input-gradient penalty, and the squashed Gaussian head's sample and
//! log-prob.
//!
//! Losses are linear functionals `L = sum C ⊙ y` of the outputs with random `C`, summed in f64; derivatives are
//! central differences in f32 parameters with step `H`, the actual (rounded) step used as the denominator.

use super::*;
use nalgebra::DMatrix;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const H: f32 = 2e-3;

fn random(rows: usize, cols: usize, rng: &mut ChaCha8Rng) -> DMatrix<f32> {
    DMatrix::from_fn(rows, cols, |_, _| rng.gen_range(-1.0f32..1.0))
}

fn dot(a: &DMatrix<f32>, b: &DMatrix<f32>) -> f64 {
    a.iter().zip(b.iter()).map(|(&x, &y)| x as f64 * y as f64).sum()
}

/// Central differences of `loss` w.r.t. every element of the slices `select` picks from `state`.
fn numeric<S: Clone>(state: &S, select: impl Fn(&mut S) -> Vec<&mut [f32]>, loss: impl Fn(&S) -> f64) -> Vec<Vec<f64>> {
    let mut work = state.clone();
    let sizes: Vec<usize> = select(&mut work).iter().map(|s| s.len()).collect();
    let mut out = Vec::new();
    for (t, &n) in sizes.iter().enumerate() {
        let mut grads = Vec::with_capacity(n);
        for e in 0..n {
            let original = select(&mut work)[t][e];
            let (up, down) = (original + H, original - H);
            select(&mut work)[t][e] = up;
            let l_up = loss(&work);
            select(&mut work)[t][e] = down;
            let l_down = loss(&work);
            select(&mut work)[t][e] = original;
            grads.push((l_up - l_down) / (up as f64 - down as f64));
        }
        out.push(grads);
    }
    out
}

fn assert_close(analytic: &[&[f32]], numeric: &[Vec<f64>], what: &str) {
    assert_eq!(analytic.len(), numeric.len());
    let scale = analytic.iter().flat_map(|a| a.iter()).fold(0.0f64, |m, &x| m.max((x as f64).abs())).max(1e-3);
    let mut worst = 0.0f64;
    for (a, n) in analytic.iter().zip(numeric) {
        assert_eq!(a.len(), n.len());
        for (&a, &n) in a.iter().zip(n) {
            let err = (a as f64 - n).abs() / (scale + (a as f64).abs());
            worst = worst.max(err);
            assert!(err < 5e-3, "{what}: analytic {a} vs numeric {n} (gradient scale {scale})");
        }
    }
    assert!(worst.is_finite());
}

fn params_of(net: &mut Mlp) -> Vec<&mut [f32]> {
    net.params_mut().collect()
}

fn check_mlp(sizes: &[usize], hidden: Activation, output: Activation, seed: u64) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let net = Mlp::new(sizes, hidden, output, Init::TorchDefault, &mut rng).unwrap();
    let batch = 5;
    let x = random(net.input_dim(), batch, &mut rng) * 2.0;
    let c = random(net.output_dim(), batch, &mut rng);
    let loss = |n: &Mlp, x: &DMatrix<f32>| dot(n.forward(x, &mut MlpTape::default()), &c);

    let mut tape = MlpTape::default();
    let mut grads = net.zero_grads();
    net.forward(&x, &mut tape);
    net.backward(&mut tape, &c, &mut grads, GradMode::Overwrite, InputGrad::Compute);
    let what = format!("{sizes:?} {hidden:?}/{output:?}");
    let analytic: Vec<&[f32]> = grads.tensors().collect();
    assert_close(&analytic, &numeric(&net, params_of, |n| loss(n, &x)), &format!("{what} params"));
    let dx = tape.input_grad().unwrap();
    let num_dx = numeric(&x, |x| vec![x.as_mut_slice()], |x| loss(&net, x));
    assert_close(&[dx.as_slice()], &num_dx, &format!("{what} input"));

    // Accumulate adds a second pass on top; Skip leaves no input gradient.
    let once = grads.clone();
    net.forward(&x, &mut tape);
    net.backward(&mut tape, &c, &mut grads, GradMode::Accumulate, InputGrad::Skip);
    for (g2, g1) in grads.tensors().zip(once.tensors()) {
        for (a, b) in g2.iter().zip(g1) {
            assert!((a - 2.0 * b).abs() <= 1e-5 * (1.0 + b.abs()));
        }
    }
    assert!(tape.input_grad().is_none());
}

#[test]
fn dense_layer_with_each_activation() {
    for (k, act) in [Activation::Identity, Activation::Relu, Activation::Tanh].into_iter().enumerate() {
        check_mlp(&[4, 3], Activation::Identity, act, 10 + k as u64);
    }
}

#[test]
fn dense_public_backward_matches_numeric() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let layer = Dense::new(3, 4, Init::XavierUniform, &mut rng);
    let x = random(3, 6, &mut rng);
    let c = random(4, 6, &mut rng);
    let mut y = DMatrix::zeros(4, 6);
    layer.forward(&x, Activation::Tanh, &mut y);
    let mut delta = c.clone();
    let mut grads = DenseGrads::zeros(3, 4);
    let mut dx = DMatrix::zeros(3, 6);
    layer.backward(&x, &y, Activation::Tanh, &mut delta, &mut grads, GradMode::Overwrite, Some(&mut dx));
    let loss = |l: &Dense, x: &DMatrix<f32>| {
        let mut y = DMatrix::zeros(4, 6);
        l.forward(x, Activation::Tanh, &mut y);
        dot(&y, &c)
    };
    let num = numeric(&layer, |l| vec![l.weight.as_mut_slice(), l.bias.as_mut_slice()], |l| loss(l, &x));
    assert_close(&[grads.weight.as_slice(), grads.bias.as_slice()], &num, "dense params");
    let num_dx = numeric(&x, |x| vec![x.as_mut_slice()], |x| loss(&layer, x));
    assert_close(&[dx.as_slice()], &num_dx, "dense input");
}

#[test]
fn mlp_relu_and_tanh_params_and_inputs() {
    check_mlp(&[6, 8, 7, 3], Activation::Relu, Activation::Identity, 1);
    check_mlp(&[6, 8, 7, 2], Activation::Tanh, Activation::Tanh, 2);
    check_mlp(&[3, 9, 1], Activation::Relu, Activation::Identity, 3);
}

#[test]
fn mlp_forward_matches_naive_reference() {
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let net = Mlp::new(&[5, 7, 4], Activation::Relu, Activation::Tanh, Init::TorchDefault, &mut rng).unwrap();
    let x = random(5, 3, &mut rng);
    let y = net.forward(&x, &mut MlpTape::default()).clone();
    for j in 0..3 {
        let mut h: Vec<f64> = x.column(j).iter().map(|&v| v as f64).collect();
        for (i, l) in net.layers.iter().enumerate() {
            h = (0..l.fan_out())
                .map(|o| {
                    let z = l.bias[o] as f64 + (0..l.fan_in()).map(|k| l.weight[(o, k)] as f64 * h[k]).sum::<f64>();
                    net.activation(i).apply(z as f32) as f64
                })
                .collect();
        }
        for (o, v) in h.iter().enumerate() {
            assert!((y[(o, j)] as f64 - v).abs() < 1e-5);
        }
    }
}

/// The SAC actor's path: obs -> MLP -> squashed Gaussian -> (a, log pi), loss `sum Ca ⊙ a + sum cl ⊙ log pi`.
#[test]
fn policy_sample_and_log_prob_wrt_params() {
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let head = SquashedGaussian::new(3);
    let net = Mlp::new(&[4, 8, head.head_dim()], Activation::Tanh, Activation::Identity, Init::TorchDefault, &mut rng)
        .unwrap();
    let batch = 6;
    let obs = random(4, batch, &mut rng) * 2.0;
    let noise = DMatrix::from_fn(3, batch, |_, _| rng.sample::<f32, _>(rand_distr::StandardNormal));
    let c_action = random(3, batch, &mut rng);
    let c_logp = random(1, batch, &mut rng);
    let run = |n: &Mlp, c_a: &DMatrix<f32>, c_l: &DMatrix<f32>| {
        let mut sample = PolicySample::default();
        head.sample_with_noise(n.forward(&obs, &mut MlpTape::default()), &noise, &mut sample);
        dot(&sample.action, c_a) + dot(&sample.log_prob, c_l)
    };
    let zero_a = DMatrix::zeros(3, batch);
    let zero_l = DMatrix::zeros(1, batch);
    for (c_a, c_l, what) in
        [(&c_action, &zero_l, "sample"), (&zero_a, &c_logp, "log-prob"), (&c_action, &c_logp, "both")]
    {
        let mut tape = MlpTape::default();
        let mut sample = PolicySample::default();
        head.sample_with_noise(net.forward(&obs, &mut tape), &noise, &mut sample);
        let mut d_head = DMatrix::zeros(0, 0);
        head.backward(&sample, c_a, c_l, &mut d_head);
        let mut grads = net.zero_grads();
        net.backward(&mut tape, &d_head, &mut grads, GradMode::Overwrite, InputGrad::Skip);
        let analytic: Vec<&[f32]> = grads.tensors().collect();
        assert_close(&analytic, &numeric(&net, params_of, |n| run(n, c_a, c_l)), &format!("policy {what}"));
    }
}

#[test]
fn policy_log_prob_matches_the_change_of_variables_formula() {
    let head = SquashedGaussian::new(2);
    let out = DMatrix::from_column_slice(4, 2, &[0.3, -1.2, 0.5, -3.0, 4.0, 0.0, 9.0, -9.0]);
    let noise = DMatrix::from_column_slice(2, 2, &[0.7, -0.1, 2.5, 0.0]);
    let mut s = PolicySample::default();
    head.sample_with_noise(&out, &noise, &mut s);
    for j in 0..2 {
        let mut want = 0.0f64;
        for i in 0..2 {
            let (mu, raw, eps) = (out[(i, j)] as f64, out[(2 + i, j)] as f64, noise[(i, j)] as f64);
            let log_std = -5.0 + 3.5 * (raw.tanh() + 1.0);
            let u = mu + log_std.exp() * eps;
            let gauss = -0.5 * eps * eps - log_std - 0.5 * (2.0 * std::f64::consts::PI).ln();
            // log(1 - tanh²u) = log sech²u = 2 (log 2 - |u| - log1p(exp(-2|u|))), a different form from the code's.
            let log_sech_sq = 2.0 * (std::f64::consts::LN_2 - u.abs() - (-2.0 * u.abs()).exp().ln_1p());
            want += gauss - log_sech_sq;
            assert!((s.action[(i, j)] as f64 - u.tanh()).abs() < 1e-6);
        }
        assert!(
            (s.log_prob[(0, j)] as f64 - want).abs() < 1e-4 * (1.0 + want.abs()),
            "{} vs {want}",
            s.log_prob[(0, j)]
        );
    }
    // Far in the tail tanh(u) rounds to 1 in f32, yet the stable form stays finite.
    assert!(policy::log_one_minus_tanh_sq(30.0).is_finite());
    let mut det = DMatrix::zeros(0, 0);
    head.deterministic(&out, &mut det);
    assert_eq!(det[(0, 1)], 4.0f32.tanh());
}

/// The smallest |pre-activation| of the two hidden layers of `net` at `x`: how close the inputs are to a ReLU kink
/// (∇ₓ f jumps there, so finite differences of an input-gradient penalty are valid only away from them).
fn smallest_preactivation(net: &Mlp, x: &DMatrix<f32>) -> f32 {
    let mut h = x.clone();
    let mut smallest = f32::INFINITY;
    for layer in &net.layers[..2] {
        let mut z = &layer.weight * &h;
        for mut c in z.column_iter_mut() {
            c += &layer.bias;
        }
        smallest = smallest.min(z.iter().fold(f32::INFINITY, |m, v| m.min(v.abs())));
        h = z.map(|v| v.max(0.0));
    }
    smallest
}

#[test]
fn input_gradient_penalty_params_match_numeric() {
    let mut rng = ChaCha8Rng::seed_from_u64(21);
    let net = Mlp::new(&[5, 12, 9, 1], Activation::Relu, Activation::Identity, Init::TorchDefault, &mut rng).unwrap();
    // ∇ₓ f jumps where a ReLU switches, so finite differences are only valid away from the kinks: inputs
    // whose every hidden pre-activation is at least 0.03 from 0 (a step of H moves them by < 0.01).
    let x = (0..10_000)
        .map(|_| random(5, 4, &mut rng) * 2.0)
        .find(|x| smallest_preactivation(&net, x) > 0.03)
        .expect("inputs away from the kinks");
    let weight = 10.0;
    let penalty_of = |net: &Mlp| -> f64 {
        let mut tape = MlpTape::default();
        let mut grads = net.zero_grads();
        net.forward(&x, &mut tape);
        net.input_gradient_penalty(&mut tape, &mut grads, weight).unwrap().0
    };
    // P itself: weight · mean (‖∇ₓ f‖ − 1)², with ∇ₓ f from an ordinary backward pass.
    let mut tape = MlpTape::default();
    let mut grads = net.zero_grads();
    net.forward(&x, &mut tape);
    net.backward(&mut tape, &DMatrix::from_element(1, 4, 1.0), &mut grads, GradMode::Skip, InputGrad::Compute);
    let g = tape.input_grad().unwrap().clone();
    let direct = weight as f64
        * g.column_iter()
            .map(|c| (c.iter().map(|&v| (v as f64).powi(2)).sum::<f64>().sqrt() - 1.0).powi(2))
            .sum::<f64>()
        / 4.0;
    assert!((penalty_of(&net) - direct).abs() < 1e-5 * (1.0 + direct), "{} vs {direct}", penalty_of(&net));
    // dP/dθ against central differences (the ReLU masks do not flip under steps of H here).
    let mut grads = net.zero_grads();
    net.forward(&x, &mut tape);
    net.input_gradient_penalty(&mut tape, &mut grads, weight).unwrap();
    let numeric = numeric(&net, params_of, penalty_of);
    let analytic: Vec<&[f32]> = grads.tensors().collect();
    assert_close(&analytic, &numeric, "gradient penalty");
    // Biases only move the masks: no gradient.
    assert!(grads.layers.iter().all(|l| l.bias.iter().all(|&b| b == 0.0)));
    // Networks it would be wrong for are refused.
    let tanh = Mlp::new(&[5, 8, 1], Activation::Tanh, Activation::Identity, Init::TorchDefault, &mut rng).unwrap();
    let mut tape = MlpTape::default();
    tanh.forward(&x, &mut tape);
    assert!(tanh.input_gradient_penalty(&mut tape, &mut tanh.zero_grads(), 1.0).is_err());
}

#[test]
fn one_sided_gradient_penalty_params_match_numeric_and_vanish_below_the_bound() {
    let mut rng = ChaCha8Rng::seed_from_u64(22);
    let net = Mlp::new(&[5, 12, 9, 1], Activation::Relu, Activation::Identity, Init::TorchDefault, &mut rng).unwrap();
    // Away from the ReLU kinks (as in the two-sided test) and with a clear gap between the middle
    // norms, where the bound goes, so that steps of H flip neither a mask nor the max.
    let norms_at = |net: &Mlp, x: &DMatrix<f32>| -> Vec<f64> {
        let mut tape = MlpTape::default();
        net.forward(x, &mut tape);
        net.backward(
            &mut tape,
            &DMatrix::from_element(1, 6, 1.0),
            &mut net.zero_grads(),
            GradMode::Skip,
            InputGrad::Compute,
        );
        tape.input_grad()
            .unwrap()
            .column_iter()
            .map(|c| c.iter().map(|&v| (v as f64).powi(2)).sum::<f64>().sqrt())
            .collect()
    };
    let gap = |g: &[f64]| {
        let mut sorted = g.to_vec();
        sorted.sort_by(f64::total_cmp);
        sorted[3] - sorted[2]
    };
    let x = (0..10_000)
        .map(|_| random(5, 6, &mut rng) * 2.0)
        .find(|x| smallest_preactivation(&net, x) > 0.03 && gap(&norms_at(&net, x)) > 0.02)
        .expect("inputs away from the kinks");
    let g = norms_at(&net, &x);
    // A bound between the columns' norms: some are penalised, some are not.
    let mut sorted = g.clone();
    sorted.sort_by(f64::total_cmp);
    let bound = 0.5 * (sorted[2] + sorted[3]);
    let weight = 10.0;
    let penalty_of = |net: &Mlp| -> f64 {
        let mut tape = MlpTape::default();
        net.forward(&x, &mut tape);
        net.input_gradient_penalty_above(&mut tape, &mut net.zero_grads(), weight, bound).unwrap().0
    };
    let direct = weight as f64 * g.iter().map(|&n| (n - bound).max(0.0).powi(2)).sum::<f64>() / 6.0;
    assert!(direct > 0.0);
    assert!((penalty_of(&net) - direct).abs() < 1e-5 * (1.0 + direct), "{} vs {direct}", penalty_of(&net));
    let mut tape = MlpTape::default();
    let mut grads = net.zero_grads();
    net.forward(&x, &mut tape);
    net.input_gradient_penalty_above(&mut tape, &mut grads, weight, bound).unwrap();
    let numeric = numeric(&net, params_of, penalty_of);
    let analytic: Vec<&[f32]> = grads.tensors().collect();
    assert_close(&analytic, &numeric, "one-sided gradient penalty");
    // Above every norm: nothing.
    let mut grads = net.zero_grads();
    net.forward(&x, &mut tape);
    let (p, _) = net.input_gradient_penalty_above(&mut tape, &mut grads, weight, sorted[5] + 1.0).unwrap();
    assert_eq!(p, 0.0);
    assert!(grads.tensors().all(|t| t.iter().all(|&v| v == 0.0)));
}
