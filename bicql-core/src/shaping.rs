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

use crate::support::{Support, SupportCard, SupportFeatures};
use serde::{Deserialize, Serialize};

/// Φ(s) = β · g(d(s)) on the demonstrations' states, and F = γ Φ(s') − Φ(s).
#[derive(Debug, Clone)]
pub struct PotentialShaping {
    /// β: the potential on a demonstration state (in the units of the scaled reward).
    pub scale: f64,
    /// The demonstrations' states and the kernel's width d₀ (no occupancy: Φ must be a function
    /// of the state alone for the invariance to hold).
    pub support: Support,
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
    /// The state support Φ is measured on.
    pub support: SupportCard,
}

impl PartialEq for PotentialShaping {
    /// β and the support; the cache of the last potential is not part of the shaping.
    fn eq(&self, other: &Self) -> bool {
        self.scale == other.scale && self.support == other.support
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
        Ok(PotentialShaping { scale, support, last: None })
    }

    /// The card (β and the support's card) and the points tensor.
    pub fn to_parts(&self) -> (ShapingCard, crate::nn::NamedTensor) {
        let (support, points) = self.support.to_parts();
        (ShapingCard { scale: self.scale, support }, points)
    }

    /// The inverse of [`PotentialShaping::to_parts`]; the error says what does not fit.
    pub fn from_parts(card: &ShapingCard, tensors: &[crate::nn::NamedTensor]) -> Result<PotentialShaping, String> {
        PotentialShaping::new(card.scale, Support::from_parts(&card.support, tensors)?)
    }

    /// Φ(s) = β · g(d(s)) ∈ (0, β].
    pub fn potential(&mut self, obs: &[f64]) -> f64 {
        if let Some((s, phi)) = &self.last {
            if s.as_slice() == obs {
                return *phi;
            }
        }
        let x: Vec<f32> = obs.iter().map(|&v| v as f32).collect();
        let phi = self.scale * self.support.gate(&x);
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
        let s = shaping(1.0).support;
        assert!(PotentialShaping::new(0.0, s.clone()).unwrap_err().contains("positive"));
        assert!(PotentialShaping::new(f64::NAN, s.clone()).is_err());
        let occupancy = Support { capacity: Some(1.0), ..s.clone() };
        assert!(PotentialShaping::new(1.0, occupancy).unwrap_err().contains("states alone"));
        let (card, points) = shaping(2.5).to_parts();
        assert_eq!(PotentialShaping::from_parts(&card, &[points]).unwrap(), shaping(2.5));
    }
}
