//! The support of the demonstrations: how far a state (or state-action pair) is from D_E, and a
//! gate that pays a learned reward only where the demonstrations say something.
//!
//! A reward regressed at dataset pairs is an unconstrained extrapolation everywhere else, and an
//! agent optimising it goes exactly there (standing still on Walker2d, flailing on HalfCheetah:
//! the exploits `bicql audit` finds). The gate multiplies the (non-negatively scaled) reward by a
//! kernel of the distance to the nearest demonstration:
//!
//! ```text
//! r'(s, a) = g(d(x)) · r(s, a),   g(d) = 1 / (1 + (d / d₀)²),   x = standardised s or [s; a]
//! d(x)     = min over x_i ∈ D_E of ‖x − x_i‖
//! d₀       = width × median over x_i of min ‖x_i − x_j‖ over x_j not within ±10 steps of x_i's episode
//! ```
//!
//! so on the demonstrations r' ≈ r, and off them r' falls toward 0 — the value of ending an
//! episode — instead of growing. d₀ is the distance at which a demonstration's neighbours from
//! elsewhere in the data lie (leave-the-temporal-neighbourhood-out, so it works with one
//! trajectory too). The heavy (Cauchy) tail keeps a gradient far away, where a Gaussian kernel
//! would pay an agent that has not yet found the demonstrations nothing at all. Distances,
//! not a learned model, so the gate itself cannot be exploited by extrapolation; the evidence that
//! a distance alone is a poor reward (RED/DRIL, docs/reward-robustness.md) is why it only gates.
//!
//! ```
//! use bicql_core::support::{Support, SupportFeatures};
//! // Two demonstration "episodes" on a line; a point far away is gated toward 0.
//! let points: Vec<Vec<f32>> = (0..40).map(|i| vec![i as f32 * 0.1]).collect();
//! let episodes = vec![0..20, 20..40];
//! let support = Support::fit(&points, &episodes, SupportFeatures::States, 1.0).unwrap();
//! assert!(support.gate(&[1.0]) > 0.9);
//! assert!(support.gate(&[100.0]) < 0.01);
//! ```

use crate::nn::NamedTensor;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::ops::Range;

/// What the distance is measured on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SupportFeatures {
    /// The observation s.
    States,
    /// The pair [s; a].
    StateActions,
}

/// Neighbours within this many steps of the same episode do not count for d₀.
const TEMPORAL_EXCLUSION: usize = 10;

/// The standardised demonstrations and the gate's width. Saved as [`SupportCard`] (JSON) and the
/// points as one tensor.
#[derive(Debug, Clone, PartialEq)]
pub struct Support {
    pub features: SupportFeatures,
    /// Per-feature mean and std of the demonstrations (std floored at 1e-3 · the mean std, so a
    /// constant feature does not divide by zero).
    pub mean: Vec<f32>,
    pub std: Vec<f32>,
    /// d₀, in standardised units.
    pub width: f64,
    /// The standardised points, one after another (`len × dim`).
    pub points: Vec<f32>,
    pub dim: usize,
}

impl Support {
    /// Fits the support of `points` (raw features, one per demonstration step) whose episodes are
    /// `episodes` (ranges into `points`); `width_scale` multiplies the median neighbour distance.
    /// `None` when there are fewer than two points or the width comes out 0.
    pub fn fit(
        points: &[Vec<f32>],
        episodes: &[Range<usize>],
        features: SupportFeatures,
        width_scale: f64,
    ) -> Option<Support> {
        let dim = points.first()?.len();
        if points.len() < 2 || dim == 0 {
            return None;
        }
        let n = points.len() as f64;
        let mean: Vec<f64> = (0..dim).map(|k| points.iter().map(|p| p[k] as f64).sum::<f64>() / n).collect();
        let std: Vec<f64> = (0..dim)
            .map(|k| (points.iter().map(|p| (p[k] as f64 - mean[k]).powi(2)).sum::<f64>() / n).sqrt())
            .collect();
        let floor = 1e-3 * std.iter().sum::<f64>() / dim as f64;
        let std: Vec<f32> = std.iter().map(|&s| s.max(floor).max(1e-12) as f32).collect();
        let mean: Vec<f32> = mean.iter().map(|&m| m as f32).collect();
        let mut standardised = Vec::with_capacity(points.len() * dim);
        for p in points {
            standardised.extend(p.iter().zip(mean.iter().zip(&std)).map(|(x, (m, s))| (x - m) / s));
        }
        let mut support = Support { features, mean, std, width: 1.0, points: standardised, dim };
        let episode_of: Vec<Option<usize>> =
            (0..points.len()).map(|i| episodes.iter().position(|r| r.contains(&i))).collect();
        // O(n²): seconds for 10 trajectories; in parallel, each point's minimum is exact, so the
        // result does not depend on the thread count.
        let mut nearest: Vec<f64> = (0..points.len())
            .into_par_iter()
            .filter_map(|i| {
                let x = &support.points[i * dim..(i + 1) * dim];
                (0..points.len())
                    .filter(|&j| episode_of[j] != episode_of[i] || j.abs_diff(i) > TEMPORAL_EXCLUSION)
                    .map(|j| squared_distance(x, &support.points[j * dim..(j + 1) * dim]))
                    .min_by(f64::total_cmp)
                    .map(f64::sqrt)
            })
            .collect();
        if nearest.is_empty() {
            return None;
        }
        nearest.sort_by(f64::total_cmp);
        let width = nearest[nearest.len() / 2] * width_scale;
        if !(width.is_finite() && width > 0.0) {
            return None;
        }
        support.width = width;
        Some(support)
    }

    /// The number of demonstration points.
    pub fn len(&self) -> usize {
        self.points.len() / self.dim.max(1)
    }

    /// Whether there are no points.
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// The standardised distance of raw features `x` to the nearest demonstration.
    pub fn distance(&self, x: &[f32]) -> f64 {
        let z: Vec<f32> = x.iter().zip(self.mean.iter().zip(&self.std)).map(|(x, (m, s))| (x - m) / s).collect();
        self.points.chunks_exact(self.dim).map(|p| squared_distance(&z, p)).fold(f64::INFINITY, f64::min).sqrt()
    }

    /// g(d(x)) = 1 / (1 + (d/d₀)²) ∈ (0, 1].
    pub fn gate(&self, x: &[f32]) -> f64 {
        let d = self.distance(x) / self.width;
        1.0 / (1.0 + d * d)
    }

    /// The features of a transition, as [`Support::features`] says.
    pub fn features_of(&self, obs: &[f64], action: &[f64]) -> Vec<f32> {
        match self.features {
            SupportFeatures::States => obs.iter().map(|&v| v as f32).collect(),
            SupportFeatures::StateActions => obs.iter().chain(action).map(|&v| v as f32).collect(),
        }
    }
}

/// Everything of a [`Support`] but its points: what a reward's card records.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SupportCard {
    pub features: SupportFeatures,
    pub mean: Vec<f32>,
    pub std: Vec<f32>,
    pub width: f64,
    /// Number of points.
    pub points: usize,
}

impl Support {
    /// The card and the points tensor (`support.points`, `len × dim`).
    pub fn to_parts(&self) -> (SupportCard, NamedTensor) {
        let card = SupportCard {
            features: self.features,
            mean: self.mean.clone(),
            std: self.std.clone(),
            width: self.width,
            points: self.len(),
        };
        (
            card,
            NamedTensor { name: "support.points".into(), shape: vec![self.len(), self.dim], data: self.points.clone() },
        )
    }

    /// The inverse of [`Support::to_parts`]; the error says what does not fit.
    pub fn from_parts(card: &SupportCard, tensors: &[NamedTensor]) -> Result<Support, String> {
        let t = tensors.iter().find(|t| t.name == "support.points").ok_or("no tensor `support.points`")?;
        let dim = card.mean.len();
        if card.std.len() != dim || t.shape != [card.points, dim] || t.data.len() != card.points * dim {
            return Err(format!(
                "`support.points` has shape {:?}, the card says {} points of {dim} features",
                t.shape, card.points
            ));
        }
        if !(card.width.is_finite() && card.width > 0.0) || card.std.iter().any(|s| !(*s > 0.0)) {
            return Err("the support's width and stds must be positive".into());
        }
        Ok(Support {
            features: card.features,
            mean: card.mean.clone(),
            std: card.std.clone(),
            width: card.width,
            points: t.data.clone(),
            dim,
        })
    }
}

fn squared_distance(a: &[f32], b: &[f32]) -> f64 {
    a.iter().zip(b).map(|(x, y)| ((x - y) * (x - y)) as f64).sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_width_is_the_median_distance_to_a_neighbour_outside_the_temporal_window() {
        // One episode on a line, spacing 1 (standardised by its std): the nearest point more than
        // 10 steps away is 11 steps away, for every point.
        let points: Vec<Vec<f32>> = (0..100).map(|i| vec![i as f32]).collect();
        let s = Support::fit(&points, &[0..100], SupportFeatures::States, 1.0).unwrap();
        let step = 1.0 / s.std[0] as f64;
        assert!((s.width - 11.0 * step).abs() < 1e-4, "{} vs {}", s.width, 11.0 * step);
        // Two interleaved episodes: a neighbour from the other episode is 1 step away.
        let two = Support::fit(&points, &[0..50, 50..100], SupportFeatures::States, 1.0).unwrap();
        assert!(two.width <= s.width);
    }

    #[test]
    fn the_gate_is_one_on_the_data_half_at_the_width_and_falls_off_it() {
        let points: Vec<Vec<f32>> = (0..50).map(|i| vec![(i % 10) as f32, (i / 10) as f32]).collect();
        let s = Support::fit(&points, &[0..25, 25..50], SupportFeatures::States, 1.0).unwrap();
        assert_eq!(s.gate(&points[7]), 1.0);
        // A point at distance d₀ from the nearest demonstration, along the first axis past its end.
        let beyond = 9.0 + (s.width * s.std[0] as f64) as f32;
        assert!((s.gate(&[beyond, 0.0]) - 0.5).abs() < 1e-3, "{}", s.gate(&[beyond, 0.0]));
        assert!(s.gate(&[1e3, 1e3]) < 1e-3);
    }

    #[test]
    fn state_action_features_join_observation_and_action() {
        let points = vec![vec![0.0, 1.0, 2.0], vec![1.0, 0.0, 1.0], vec![2.0, 2.0, 0.0]];
        let s = Support::fit(&points, &[0..3], SupportFeatures::StateActions, 1.0).unwrap();
        assert_eq!(s.features_of(&[1.0, 2.0], &[3.0]), vec![1.0, 2.0, 3.0]);
        assert!(Support::fit(&points[..1], &[0..1], SupportFeatures::States, 1.0).is_none());
    }
}
