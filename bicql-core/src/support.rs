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
    /// Whether distances are measured on s or on [s; a].
    pub features: SupportFeatures,
    /// Per-feature mean and std of the demonstrations (std floored at 1e-3 · the mean std, so a
    /// constant feature does not divide by zero).
    pub mean: Vec<f32>,
    /// Per-feature std (population, floored as said above); features are divided by it.
    pub std: Vec<f32>,
    /// d₀, in standardised units.
    pub width: f64,
    /// The standardised points, one after another (`len × dim`).
    pub points: Vec<f32>,
    /// Features per point: `obs_dim`, or `obs_dim + act_dim` for
    /// [`SupportFeatures::StateActions`].
    pub dim: usize,
    /// For the occupancy gate: agent steps each point can pay for per episode (none: the
    /// nearest-neighbour gate, the same at every visit).
    pub capacity: Option<f64>,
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
        Support::fit_with(points, episodes, features, width_scale, None)
    }

    /// [`Support::fit`], for the occupancy gate when `episode_steps` is given: each point can then
    /// be paid for `episode_steps / len` agent steps per episode ([`Support::coupled_gate`]), and
    /// d₀ is the median mean distance to the ⌈len / episode_steps⌉ nearest neighbours outside the
    /// temporal window (what a demonstration-like step costs when coupled that way).
    pub fn fit_with(
        points: &[Vec<f32>],
        episodes: &[Range<usize>],
        features: SupportFeatures,
        width_scale: f64,
        episode_steps: Option<usize>,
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
        let capacity = episode_steps.map(|t| t as f64 / points.len() as f64);
        let neighbours = capacity.map_or(1, |c| (1.0 / c).ceil().max(1.0) as usize);
        let mut support = Support { features, mean, std, width: 1.0, points: standardised, dim, capacity };
        let episode_of: Vec<Option<usize>> =
            (0..points.len()).map(|i| episodes.iter().position(|r| r.contains(&i))).collect();
        // O(n²): seconds for 10 trajectories; in parallel, each point's minimum is exact, so the
        // result does not depend on the thread count.
        let mut nearest: Vec<f64> = (0..points.len())
            .into_par_iter()
            .filter_map(|i| {
                let x = &support.points[i * dim..(i + 1) * dim];
                let mut d: Vec<f64> = (0..points.len())
                    .filter(|&j| episode_of[j] != episode_of[i] || j.abs_diff(i) > TEMPORAL_EXCLUSION)
                    .map(|j| squared_distance(x, &support.points[j * dim..(j + 1) * dim]).sqrt())
                    .collect();
                let k = neighbours.min(d.len());
                if k == 0 {
                    return None;
                }
                d.select_nth_unstable_by(k - 1, f64::total_cmp);
                Some(d[..k].iter().sum::<f64>() / k as f64)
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

    /// What every point can still pay for at the start of an episode (the occupancy gate).
    pub fn fresh_capacity(&self) -> Vec<f32> {
        vec![self.capacity.unwrap_or(0.0) as f32; self.len()]
    }

    /// The occupancy gate (a greedy Wasserstein coupling, as PWIL's reward, Dadashi et al.,
    /// ICLR 2021): the step's unit mass is matched to the nearest points that still have
    /// capacity in this episode (`remaining`, from [`Support::fresh_capacity`], used up here),
    /// and the gate is g(c) of the mass-weighted mean distance c. Revisiting the same states —
    /// standing still where the demonstrations passed once — uses their capacity up, so it stops
    /// paying; following the demonstrations keeps finding fresh points. `scratch` is reused
    /// storage. Without any capacity left it is the nearest-neighbour gate.
    /// Capacities are f32 so that a checkpoint holds them exactly.
    pub fn coupled_gate(&self, x: &[f32], remaining: &mut [f32], scratch: &mut Vec<(f64, usize)>) -> f64 {
        let z: Vec<f32> = x.iter().zip(self.mean.iter().zip(&self.std)).map(|(x, (m, s))| (x - m) / s).collect();
        scratch.clear();
        scratch.extend(
            self.points
                .chunks_exact(self.dim)
                .enumerate()
                .filter(|(j, _)| remaining[*j] > 0.0)
                .map(|(j, p)| (squared_distance(&z, p), j)),
        );
        if scratch.is_empty() {
            return self.gate(x);
        }
        // (Saturating: a capacity of 1e-30 asks for every point, not for an overflow.)
        let needed = self.capacity.map_or(1, |c| ((1.0 / c).ceil() as usize).saturating_add(1)).min(scratch.len());
        let by_distance = |a: &(f64, usize), b: &(f64, usize)| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1));
        scratch.select_nth_unstable_by(needed - 1, by_distance);
        scratch[..needed].sort_unstable_by(by_distance);
        let (mut mass, mut cost) = (1.0f64, 0.0f64);
        let mut i = 0;
        while mass > 1e-12 && i < scratch.len() {
            if i == needed {
                // Partly used points did not cover the step: order the rest too (rare).
                scratch[needed..].sort_unstable_by(by_distance);
            }
            let (d2, j) = scratch[i];
            let w = mass.min(remaining[j] as f64);
            cost += w * d2.sqrt();
            remaining[j] = (remaining[j] as f64 - w) as f32;
            mass -= w;
            i += 1;
        }
        let c = cost / (1.0 - mass).max(1e-12) / self.width;
        1.0 / (1.0 + c * c)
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
    /// As [`Support::features`].
    pub features: SupportFeatures,
    /// As [`Support::mean`]: per-feature mean of the demonstrations.
    pub mean: Vec<f32>,
    /// As [`Support::std`]: per-feature std of the demonstrations.
    pub std: Vec<f32>,
    /// As [`Support::width`]: d₀, in standardised units.
    pub width: f64,
    /// Number of points.
    pub points: usize,
    /// The occupancy gate's capacity per point (none: the nearest-neighbour gate).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub capacity: Option<f64>,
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
            capacity: self.capacity,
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
        if !(card.width.is_finite() && card.width > 0.0) || card.std.iter().any(|s| s.is_nan() || *s <= 0.0) {
            return Err("the support's width and stds must be positive".into());
        }
        if card.capacity.is_some_and(|c| !(c.is_finite() && c > 0.0)) {
            return Err("the support's capacity must be positive".into());
        }
        Ok(Support {
            features: card.features,
            mean: card.mean.clone(),
            std: card.std.clone(),
            width: card.width,
            points: t.data.clone(),
            dim,
            capacity: card.capacity,
        })
    }
}

fn squared_distance(a: &[f32], b: &[f32]) -> f64 {
    a.iter().zip(b).map(|(x, y)| ((x - y) * (x - y)) as f64).sum()
}

#[cfg(test)]
// Episodes are ranges of points; a one-episode list is `&[0..n]`.
#[allow(clippy::single_range_in_vec_init)]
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
    fn the_occupancy_gate_stops_paying_for_standing_still_and_keeps_paying_along_the_demonstration() {
        // One demonstration along a line, 100 steps, episodes of 100 steps: capacity 1 per point.
        let points: Vec<Vec<f32>> = (0..100).map(|i| vec![i as f32, 0.0]).collect();
        let s = Support::fit_with(&points, &[0..100], SupportFeatures::States, 1.0, Some(100)).unwrap();
        assert_eq!(s.capacity, Some(1.0));
        let mut scratch = Vec::new();
        // Following the demonstration: every step finds its own point, the gate stays 1.
        let mut remaining = s.fresh_capacity();
        for p in &points {
            assert!((s.coupled_gate(p, &mut remaining, &mut scratch) - 1.0).abs() < 1e-9);
        }
        assert!(remaining.iter().all(|&c| c.abs() < 1e-6));
        // Standing on the first point: paid in full once, then less and less.
        let mut remaining = s.fresh_capacity();
        let gates: Vec<f64> = (0..30).map(|_| s.coupled_gate(&points[0], &mut remaining, &mut scratch)).collect();
        assert!((gates[0] - 1.0).abs() < 1e-9);
        assert!(gates.windows(2).all(|w| w[1] <= w[0] + 1e-12), "{gates:?}");
        // d₀ here is the 11 steps to the nearest point outside the temporal window: after 11
        // steps in place the step is coupled 11 points away, and the gate is ½.
        assert!((gates[11] - 0.5).abs() < 1e-3 && gates[29] < 0.15, "{gates:?}");
        // The nearest-neighbour gate would have paid 1 every time.
        assert_eq!(s.gate(&points[0]), 1.0);
        // Card round trip keeps the capacity.
        let (card, tensor) = s.to_parts();
        assert_eq!(Support::from_parts(&card, std::slice::from_ref(&tensor)).unwrap(), s);
        // A card's capacity so small that one step needs more points than there are (a damaged or
        // hand-made card) couples the step to every point rather than overflowing the count.
        let tiny = Support::from_parts(&SupportCard { capacity: Some(1e-30), ..card }, &[tensor]).unwrap();
        let mut remaining = tiny.fresh_capacity();
        let gate = tiny.coupled_gate(&points[0], &mut remaining, &mut scratch);
        assert!((0.0..=1.0).contains(&gate), "{gate}");
    }

    #[test]
    fn a_slower_episode_is_paid_to_its_end_only_when_the_support_has_slack() {
        // One demonstration along a line, 100 steps; an agent that walks the same line at half
        // the speed covers its first half in an episode of 100 steps.
        let points: Vec<Vec<f32>> = (0..100).map(|i| vec![i as f32, 0.0]).collect();
        let slower: Vec<Vec<f32>> = (0..100).map(|t| vec![t as f32 / 2.0, 0.0]).collect();
        let mut scratch = Vec::new();
        let mut pay = |episode_mass: usize| {
            let s = Support::fit_with(&points, &[0..100], SupportFeatures::States, 1.0, Some(episode_mass)).unwrap();
            let mut remaining = s.fresh_capacity();
            slower.iter().map(|x| s.coupled_gate(x, &mut remaining, &mut scratch)).collect::<Vec<f64>>()
        };
        // Slack 1 (the episode's 100 steps against the demonstration's 100): by its end the
        // near points are used up and the step is paid from the far half.
        let tight = pay(100);
        assert!(tight[99] < 0.5 * tight[50], "{:?}", &tight[40..]);
        // Slack 2: every point pays for two steps, the slower walk finds its own points to the
        // end and is paid as in its middle.
        let slack = pay(200);
        assert!(slack[99] > 0.9 && (slack[99] - slack[50]).abs() < 0.05, "{:?}", &slack[40..]);
    }

    #[test]
    fn state_action_features_join_observation_and_action() {
        let points = vec![vec![0.0, 1.0, 2.0], vec![1.0, 0.0, 1.0], vec![2.0, 2.0, 0.0]];
        let s = Support::fit(&points, &[0..1, 1..2, 2..3], SupportFeatures::StateActions, 1.0).unwrap();
        assert_eq!(s.features_of(&[1.0, 2.0], &[3.0]), vec![1.0, 2.0, 3.0]);
        assert!(Support::fit(&points[..1], &[0..1], SupportFeatures::States, 1.0).is_none());
        // Within one short episode every neighbour is inside the temporal window: no width.
        assert!(Support::fit(&points, &[0..3], SupportFeatures::States, 1.0).is_none());
    }
}
