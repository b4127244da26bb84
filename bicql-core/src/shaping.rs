//! Potential-based shaping toward the demonstrations: a slope for an agent that has not found
//! them yet, which cannot change what it should do once it has.
//!
//! A gated reward ([`crate::support`]) pays little anywhere off the demonstrations, so an agent
//! that starts far from them sees a flat reward: on Ant, SAC stays alive spending torque without
//! moving for 400k steps while the same reward pays the expert's gait six times more once the
//! demonstrations are in SAC's batches (docs/results.md, "Session 12"). What is missing is a
//! gradient toward the demonstrations' states, and paying for being near them would be exploited
//! (standing where they passed). Potential-based shaping (Ng, Harada & Russell, ICML 1999) gives
//! the gradient and provably changes nothing else:
//!
//! ```text
//! F(s, s') = γ Φ(s') − Φ(s),   Φ(s) = β · g(d(s)),   Φ(s') = 0 when s' is terminal
//! g(d)     = 1 / (1 + (d / d₀)²)        (the support gate's Cauchy kernel, on states alone)
//! ```
//!
//! Over any episode the discounted shaping telescopes to Σ_t γᵗ F_t = γᵀ Φ(s_T) − Φ(s₀) (with
//! γᵀ Φ(s_T) = 0 when the episode terminated), so every policy's discounted return moves by the
//! same −E Φ(s₀) up to a term in [0, γᵀβ] at a time limit: the optimal policy of the reward is
//! unchanged, no survival bonus and no death bonus, whatever the task's termination. With
//! 0 ≤ Φ ≤ β the term is bounded by β. The agent's discount γ is the agent's own
//! ([`crate::sac::SacConfig::gamma`]), passed at each step — the invariance needs that γ.
//!
//! Two potentials. The **distance** one above knows only where the demonstrations are. The
//! **critic's soft value** Φ(s) = β · (V̂_φ(s) − r_min/(1 − γ)) / σ_r (the learner's own critic φ,
//! V̂ its soft value over fixed uniform actions, in the units of the non-negatively scaled
//! reward) knows what the learner inferred about acting: r_θ is regressed onto
//! Q(s, a) − γ V̂(s'), so with β = 1 the shaped reward r + γΦ(s') − Φ(s) is about
//! (Q(s, a) − V̂(s))/σ_r, the critic's soft advantage — the log-likelihood of its Boltzmann
//! policy, a dense signal of *how* to act (CSIL's coherent reward has the same form) — while the
//! optimum stays the gated reward's. Φ(terminal) = 0 either way.
//!
//! The shaping is a training signal, not part of the reward: [`crate::reward::RewardSource::reward`]
//! and the audit leave it out (it cannot change any policy's rank), SAC adds it to what it stores.
//!
//! ```
//! use bicql_core::shaping::PotentialShaping;
//! use bicql_core::support::{Support, SupportFeatures};
//! let points: Vec<Vec<f32>> = (0..40).map(|i| vec![i as f32 * 0.1]).collect();
//! let support = Support::fit(&points, &[0..20, 20..40], SupportFeatures::States, 3.0).unwrap();
//! let mut shaping = PotentialShaping::new(10.0, support).unwrap();
//! assert!((shaping.potential(&[1.0]) - 10.0).abs() < 1e-6); // on a demonstration: β
//! // Walking toward the demonstrations is paid, ending the episode costs Φ(s).
//! assert!(shaping.shaping(&[30.0], &[20.0], false, 0.99) > 0.0);
//! assert_eq!(shaping.shaping(&[1.0], &[1.0], true, 0.99), -shaping.potential(&[1.0]));
//! ```

use crate::nn::{serial, strip_prefix, with_prefix, Activation, Mlp, MlpTape, NamedTensor};
use crate::support::{Support, SupportCard, SupportFeatures};
use nalgebra::DMatrix;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// What Φ is measured with.
#[derive(Debug, Clone, PartialEq)]
pub enum Potential {
    /// g(d(s)), the Cauchy kernel of the distance to the demonstrations' states (no occupancy:
    /// Φ must be a function of the state alone for the invariance to hold).
    Distance(Support),
    /// The learner's critic's soft value, in the scaled reward's units.
    SoftValue(CriticValue),
}

/// V̂_φ(s) = τ [logsumexp_i (Q_φ(s, a_i)/τ + d log 2) − log M] over M fixed uniform actions a_i
/// (the uniform proposal of [`crate::soft_value`], drawn once from `seed`), shifted and divided
/// as the non-negative scaling shifts and divides the reward: (V̂ − offset) / unit.
#[derive(Debug, Clone)]
pub struct CriticValue {
    /// Q_φ: `[s; a]` → one value.
    pub critic: Mlp,
    /// The card's description of the critic and its constants.
    pub card: CriticCard,
    actions: DMatrix<f32>,
    tape: MlpTape,
}

impl PartialEq for CriticValue {
    fn eq(&self, other: &Self) -> bool {
        self.card == other.card && self.critic.params().eq(other.critic.params())
    }
}

/// What a card records of a critic potential (its weights are `critic.*` in `shaping.safetensors`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CriticCard {
    /// The critic's layer widths, `[obs_dim + act_dim, …, 1]`.
    pub sizes: Vec<usize>,
    /// M, the fixed uniform actions of V̂.
    pub samples: usize,
    /// The seed they are drawn from.
    pub seed: u64,
    /// τ, the learner's temperature.
    pub temperature: f64,
    /// r_min/(1 − γ): the value of the scaled reward's zero forever.
    pub offset: f64,
    /// σ_r, the reward's std on the data.
    pub unit: f64,
}

impl CriticValue {
    /// The potential of `critic` (its sizes must end in 1 and start with obs + act) with the
    /// card's constants; the error says what does not fit.
    pub fn new(critic: Mlp, card: CriticCard, act_dim: usize) -> Result<CriticValue, String> {
        let sizes = critic.sizes();
        if sizes != card.sizes || sizes.last() != Some(&1) || sizes[0] <= act_dim {
            return Err(format!("the critic's sizes {sizes:?} do not fit the card's {:?}", card.sizes));
        }
        let positive = |x: f64| x.is_finite() && x > 0.0;
        if card.samples == 0 || !positive(card.temperature) || !positive(card.unit) || !card.offset.is_finite() {
            return Err(
                "the critic potential needs samples ≥ 1, a positive temperature and unit, a finite offset".into()
            );
        }
        let mut rng = ChaCha8Rng::seed_from_u64(card.seed);
        let actions = DMatrix::from_fn(act_dim, card.samples, |_, _| rng.gen_range(-1.0f32..1.0));
        Ok(CriticValue { critic, card, actions, tape: MlpTape::default() })
    }

    /// The critic of a BiCQL-ML run (`q.safetensors`, tensors `q.*`) as a potential, with the
    /// constants of the reward it goes with.
    pub fn from_tensors(tensors: &[NamedTensor], card: CriticCard, act_dim: usize) -> Result<CriticValue, String> {
        let critic = Mlp::from_named_tensors(&card.sizes, Activation::Relu, Activation::Identity, tensors)
            .map_err(|e| e.to_string())?;
        CriticValue::new(critic, card, act_dim)
    }

    /// (V̂_φ(s) − offset) / unit.
    pub fn value(&mut self, obs: &[f64]) -> f64 {
        let (o, m) = (obs.len(), self.card.samples);
        let d = self.actions.nrows();
        let x = DMatrix::from_fn(o + d, m, |r, c| if r < o { obs[r] as f32 } else { self.actions[(r - o, c)] });
        let q = serial(|| self.critic.forward(&x, &mut self.tape).clone());
        let tau = self.card.temperature;
        let logits: Vec<f64> = q.iter().map(|&q| q as f64 / tau + d as f64 * std::f64::consts::LN_2).collect();
        let max = logits.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let lse = max + logits.iter().map(|l| (l - max).exp()).sum::<f64>().ln();
        let v = tau * (lse - (m as f64).ln());
        (v - self.card.offset) / self.card.unit
    }
}

/// Φ(s) = β · (a [`Potential`] of s), and F = γ Φ(s') − Φ(s).
#[derive(Debug, Clone)]
pub struct PotentialShaping {
    /// β: for the distance, the potential on a demonstration state (in the units of the scaled
    /// reward); for the critic, the share of its soft value.
    pub scale: f64,
    /// What Φ measures.
    pub potential: Potential,
    /// The last state whose potential was computed, and it: the s' of one step is the s of the
    /// next, so each step computes one distance, not two.
    last: Option<(Vec<f64>, f64)>,
}

/// What a reward's card records of its shaping; the support's points are in
/// `shaping.safetensors` beside the card.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ShapingCard {
    /// As [`PotentialShaping::scale`]: β.
    pub scale: f64,
    /// The state support of [`Potential::Distance`].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub support: Option<SupportCard>,
    /// The critic of [`Potential::SoftValue`].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub critic: Option<CriticCard>,
}

impl PartialEq for PotentialShaping {
    /// β and the support; the cache of the last potential is not part of the shaping.
    fn eq(&self, other: &Self) -> bool {
        self.scale == other.scale && self.potential == other.potential
    }
}

impl PotentialShaping {
    /// The shaping of potential scale `scale` (β > 0, finite) on `support`, which must be on states
    /// without occupancy; the error says which.
    pub fn new(scale: f64, support: Support) -> Result<PotentialShaping, String> {
        if !(scale.is_finite() && scale > 0.0) {
            return Err(format!("the shaping's scale β is {scale}; it must be a positive number"));
        }
        if support.features != SupportFeatures::States || support.capacity.is_some() {
            return Err("the shaping's potential is measured on states alone, without occupancy".into());
        }
        Ok(PotentialShaping { scale, potential: Potential::Distance(support), last: None })
    }

    /// The shaping Φ = β · (the critic's scaled soft value); the error says what is out of range.
    pub fn from_critic(scale: f64, critic: CriticValue) -> Result<PotentialShaping, String> {
        if !(scale.is_finite() && scale > 0.0) {
            return Err(format!("the shaping's scale β is {scale}; it must be a positive number"));
        }
        Ok(PotentialShaping { scale, potential: Potential::SoftValue(critic), last: None })
    }

    /// The distance potential's support, if that is the potential.
    pub fn support(&self) -> Option<&Support> {
        match &self.potential {
            Potential::Distance(support) => Some(support),
            Potential::SoftValue(_) => None,
        }
    }

    /// The number of state features Φ takes.
    pub fn obs_dim(&self) -> usize {
        match &self.potential {
            Potential::Distance(support) => support.dim,
            Potential::SoftValue(c) => c.card.sizes[0] - c.actions.nrows(),
        }
    }

    /// A line for logs and reward descriptions.
    pub fn describe(&self) -> String {
        match &self.potential {
            Potential::Distance(support) => format!(
                "shaped toward the demonstrations' states by a potential of scale {} (width {:.3})",
                self.scale, support.width
            ),
            Potential::SoftValue(c) => {
                format!("shaped by {} × its critic's soft value ({} uniform actions)", self.scale, c.card.samples)
            }
        }
    }

    /// The card and the tensors of `shaping.safetensors` (the support's points, or the critic's
    /// weights as `critic.*`).
    pub fn to_parts(&self) -> (ShapingCard, Vec<NamedTensor>) {
        match &self.potential {
            Potential::Distance(support) => {
                let (card, points) = support.to_parts();
                (ShapingCard { scale: self.scale, support: Some(card), critic: None }, vec![points])
            }
            Potential::SoftValue(c) => (
                ShapingCard { scale: self.scale, support: None, critic: Some(c.card.clone()) },
                with_prefix("critic", c.critic.named_tensors()),
            ),
        }
    }

    /// The inverse of [`PotentialShaping::to_parts`] for a reward of `act_dim` actions; the error
    /// says what does not fit.
    pub fn from_parts(card: &ShapingCard, tensors: &[NamedTensor], act_dim: usize) -> Result<PotentialShaping, String> {
        match (&card.support, &card.critic) {
            (Some(support), None) => PotentialShaping::new(card.scale, Support::from_parts(support, tensors)?),
            (None, Some(critic)) => {
                let value = CriticValue::from_tensors(&strip_prefix("critic", tensors), critic.clone(), act_dim)?;
                PotentialShaping::from_critic(card.scale, value)
            }
            _ => Err("field `shaping` must have exactly one of `support` and `critic`".into()),
        }
    }

    /// Φ(s): β · g(d(s)) ∈ (0, β] for the distance, β · the scaled soft value for the critic.
    pub fn potential(&mut self, obs: &[f64]) -> f64 {
        if let Some((s, phi)) = &self.last {
            if s.as_slice() == obs {
                return *phi;
            }
        }
        let phi = self.scale
            * match &mut self.potential {
                Potential::Distance(support) => support.gate(&obs.iter().map(|&v| v as f32).collect::<Vec<f32>>()),
                Potential::SoftValue(critic) => critic.value(obs),
            };
        self.last = Some((obs.to_vec(), phi));
        phi
    }

    /// F = γ Φ(s') − Φ(s) for an agent of discount `discount` (γ), with Φ(s') = 0 when the step
    /// `terminated` (a terminal state, not a time limit).
    pub fn shaping(&mut self, obs: &[f64], next_obs: &[f64], terminated: bool, discount: f64) -> f64 {
        let here = self.potential(obs);
        let next = if terminated { 0.0 } else { self.potential(next_obs) };
        discount * next - here
    }
}

#[cfg(test)]
#[allow(clippy::single_range_in_vec_init)]
mod tests {
    use super::*;
    use crate::nn::Init;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn shaping(scale: f64) -> PotentialShaping {
        let points: Vec<Vec<f32>> = (0..60).map(|i| vec![i as f32 * 0.1, (i as f32 * 0.3).sin()]).collect();
        let support = Support::fit(&points, &[0..30, 30..60], SupportFeatures::States, 3.0).unwrap();
        PotentialShaping::new(scale, support).unwrap()
    }

    /// Σ γᵗ F_t = γᵀ Φ(s_T) − Φ(s₀) along any path, and −Φ(s₀) when it ends terminated: every
    /// policy's discounted return moves by a term that does not depend on what it did between.
    #[test]
    fn the_discounted_shaping_of_an_episode_telescopes() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut f = shaping(7.0);
        let gamma: f64 = 0.99;
        for terminated in [false, true] {
            for _ in 0..20 {
                let steps = rng.gen_range(1..300);
                let path: Vec<Vec<f64>> =
                    (0..=steps).map(|_| vec![rng.gen_range(-20.0..30.0), rng.gen_range(-5.0..5.0)]).collect();
                let mut total = 0.0;
                for t in 0..steps {
                    let end = terminated && t + 1 == steps;
                    total += gamma.powi(t as i32) * f.shaping(&path[t], &path[t + 1], end, gamma);
                }
                let last = if terminated { 0.0 } else { gamma.powi(steps as i32) * f.potential(&path[steps]) };
                let expected = last - f.potential(&path[0]);
                assert!((total - expected).abs() < 1e-9, "{total} vs {expected}");
                assert!(expected.abs() <= 7.0 + 1e-12, "bounded by β");
            }
        }
    }

    #[test]
    fn the_potential_is_beta_on_the_demonstrations_and_falls_off_them() {
        let mut f = shaping(5.0);
        assert!((f.potential(&[1.0, (10.0f64 * 0.3).sin()]) - 5.0).abs() < 1e-5);
        let (near, far) = (f.potential(&[8.0, 0.0]), f.potential(&[40.0, 0.0]));
        assert!(0.0 < far && far < near && near < 5.0, "{far} < {near} < 5");
        // Cached and fresh values agree, whatever the order they are asked for in.
        let mut fresh = shaping(5.0);
        assert_eq!(fresh.potential(&[40.0, 0.0]), far);
        assert_eq!(f.potential(&[8.0, 0.0]), near);
    }

    #[test]
    fn a_bad_scale_or_support_is_refused() {
        let s = shaping(1.0).support().unwrap().clone();
        assert!(PotentialShaping::new(0.0, s.clone()).unwrap_err().contains("positive"));
        assert!(PotentialShaping::new(f64::NAN, s.clone()).is_err());
        let occupancy = Support { capacity: Some(1.0), ..s.clone() };
        assert!(PotentialShaping::new(1.0, occupancy).unwrap_err().contains("states alone"));
        let (card, points) = shaping(2.5).to_parts();
        assert_eq!(PotentialShaping::from_parts(&card, &points, 1).unwrap(), shaping(2.5));
        let neither = ShapingCard { support: None, ..card };
        assert!(PotentialShaping::from_parts(&neither, &points, 1).unwrap_err().contains("exactly one"));
    }

    /// A critic constant in the action is its own soft value plus τ d log 2 (the box's
    /// log-volume), for any M; the card round-trips; the shaping of a terminal step is −Φ(s).
    #[test]
    fn the_critic_potential_is_its_scaled_soft_value() {
        let (o, a) = (3, 2);
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let mut critic =
            Mlp::new(&[o + a, 8, 1], Activation::Relu, Activation::Identity, Init::TorchDefault, &mut rng).unwrap();
        // Q(s, a) = c: zero weights into the output, bias c.
        let last = critic.layers.last_mut().unwrap();
        last.weight.fill(0.0);
        last.bias[0] = 2.5;
        let card =
            CriticCard { sizes: vec![o + a, 8, 1], samples: 16, seed: 3, temperature: 0.5, offset: 1.0, unit: 2.0 };
        let value = CriticValue::new(critic, card.clone(), a).unwrap();
        let mut f = PotentialShaping::from_critic(3.0, value).unwrap();
        let expected = 3.0 * ((2.5 + 0.5 * 2.0 * std::f64::consts::LN_2) - 1.0) / 2.0;
        let phi = f.potential(&[0.3, -0.2, 0.9]);
        assert!((phi - expected).abs() < 1e-5, "{phi} vs {expected}");
        assert_eq!(f.shaping(&[0.3, -0.2, 0.9], &[0.0; 3], true, 0.99), -phi);
        assert_eq!(f.obs_dim(), o);
        let (saved, tensors) = f.to_parts();
        assert_eq!(saved.critic.as_ref(), Some(&card));
        let mut again = PotentialShaping::from_parts(&saved, &tensors, a).unwrap();
        assert_eq!(again, f);
        assert_eq!(again.potential(&[0.3, -0.2, 0.9]), phi);
        let bad = CriticCard { sizes: vec![o + a, 9, 1], ..card };
        assert!(CriticValue::from_tensors(&strip_prefix("critic", &tensors), bad, a).is_err());
    }
}
