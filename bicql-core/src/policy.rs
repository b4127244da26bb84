//! A saved, reloadable policy: SAC's actor, a tanh-squashed Gaussian MLP.
//!
//! On disk a policy is a folder with two files:
//! * `policy.safetensors`: the actor's tensors, `actor.layers.{i}.weight` (`[out, in]`,
//!   row-major, as PyTorch stores it) and `actor.layers.{i}.bias`; readable from Python with
//!   `safetensors.numpy.load_file`;
//! * `policy.json`: a [`PolicyCard`] — task, sizes, activation, head constants, observation
//!   normalisation (always none: bicql's policies take raw observations), and how it was trained.

use crate::nn::{strip_prefix, with_prefix, Activation, Init, Mlp, MlpTape, NnError, SquashedGaussian};
use crate::store::{self, StoreError};
use bicql_envs::Task;
use nalgebra::DMatrix;
use rand::Rng;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use thiserror::Error;

/// The name of the weights file in a policy folder.
pub const WEIGHTS_FILE: &str = "policy.safetensors";
/// The name of the description file in a policy folder.
pub const CARD_FILE: &str = "policy.json";

/// What a policy is and where it came from (the JSON sidecar of the weights).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PolicyCard {
    /// Always `"squashed_gaussian_mlp"`.
    pub kind: String,
    /// The task's short name, e.g. `hopper`.
    pub task: String,
    /// Observation size the policy takes.
    pub obs_dim: usize,
    /// Action size; actions lie in `[-1, 1]^act_dim`.
    pub act_dim: usize,
    /// Layer widths, input first: `[obs_dim, 256, 256, 2 * act_dim]`.
    pub sizes: Vec<usize>,
    /// Activation of the hidden layers (ReLU for SAC's actors); the output layer is linear.
    pub hidden_activation: Activation,
    /// Lower end of the range the head maps the raw log-std into (CleanRL's -5).
    pub log_std_min: f32,
    /// Upper end of that range (CleanRL's 2).
    pub log_std_max: f32,
    /// Mean and std per observation entry of a policy that takes normalised observations.
    /// Always `None` (raw observations): nothing in bicql normalises, so [`Policy::load`] refuses
    /// a card that has one rather than run the network on inputs it was not trained on.
    pub obs_normalization: Option<(Vec<f32>, Vec<f32>)>,
    /// Free-form facts of the training run (algorithm, env steps, seed, command, ...).
    #[serde(default)]
    pub training: BTreeMap<String, serde_json::Value>,
}

/// Why a policy cannot be loaded or used.
#[derive(Debug, Error)]
pub enum PolicyError {
    /// The card or the weights file is missing or unreadable (not JSON of a card, not a
    /// safetensors file).
    #[error(transparent)]
    Store(#[from] StoreError),
    /// The path does not exist, or the card contradicts itself (an unknown `kind`, `sizes` that
    /// do not fit `obs_dim` and `act_dim`) or asks for what bicql does not do (an
    /// `obs_normalization`).
    #[error("{path}: {message}")]
    Invalid {
        /// The path given, or the card's path.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// The weights file's tensors do not fit the network the card describes (a tensor missing
    /// or of another shape).
    #[error("{path}: the weights do not fit the card's `sizes`")]
    Weights {
        /// The weights file (`policy.safetensors`).
        path: PathBuf,
        /// Which tensor did not fit, and how.
        #[source]
        source: NnError,
    },
}

/// A tanh-squashed Gaussian policy over `[-1, 1]^act_dim`.
#[derive(Debug, Clone, PartialEq)]
pub struct Policy {
    /// Observation → `[mean; raw log-std]` (`2 act_dim` outputs).
    pub net: Mlp,
    /// The squashing head: turns the net's output into actions, with the card's log-std range.
    pub head: SquashedGaussian,
    /// The policy's description, saved beside the weights as `policy.json`.
    pub card: PolicyCard,
}

impl Policy {
    /// A freshly initialised policy (PyTorch's default init) with ReLU hidden layers `hidden`.
    pub fn new(
        task: &str,
        obs_dim: usize,
        act_dim: usize,
        hidden: &[usize],
        rng: &mut impl Rng,
    ) -> Result<Policy, NnError> {
        let head = SquashedGaussian::new(act_dim);
        let sizes: Vec<usize> =
            std::iter::once(obs_dim).chain(hidden.iter().copied()).chain([head.head_dim()]).collect();
        let net = Mlp::new(&sizes, Activation::Relu, Activation::Identity, Init::TorchDefault, rng)?;
        let card = PolicyCard {
            kind: "squashed_gaussian_mlp".into(),
            task: task.into(),
            obs_dim,
            act_dim,
            sizes,
            hidden_activation: Activation::Relu,
            log_std_min: head.log_std_min,
            log_std_max: head.log_std_max,
            obs_normalization: None,
            training: BTreeMap::new(),
        };
        Ok(Policy { net, head, card })
    }

    /// The deterministic action `tanh(mean)` for each column of `obs` (`obs_dim × batch`).
    pub fn act_deterministic_batch(&self, obs: &DMatrix<f32>, tape: &mut MlpTape, actions: &mut DMatrix<f32>) {
        let head = self.net.forward(obs, tape);
        self.head.deterministic(head, actions);
    }

    /// The deterministic action for one observation.
    pub fn act_deterministic(&self, obs: &[f64], tape: &mut MlpTape) -> Vec<f64> {
        let x = DMatrix::from_iterator(obs.len(), 1, obs.iter().map(|&v| v as f32));
        let mut action = DMatrix::zeros(self.card.act_dim, 1);
        self.act_deterministic_batch(&x, tape, &mut action);
        action.iter().map(|&a| a as f64).collect()
    }

    /// Writes `DIR/policy.safetensors` and `DIR/policy.json` (each atomically).
    pub fn save(&self, dir: &Path) -> Result<(), StoreError> {
        let metadata = BTreeMap::from([("format".to_string(), "bicql policy".to_string())]);
        store::save_tensors(&dir.join(WEIGHTS_FILE), &with_prefix("actor", self.net.named_tensors()), &metadata)?;
        store::write_json(&dir.join(CARD_FILE), &self.card)
    }

    /// [`Policy::load`], then checks that the policy acts on `task`: it takes the task's
    /// observations and gives its actions (a policy of another task is an error naming both sizes,
    /// never a network run on inputs of the wrong width).
    ///
    /// ```
    /// use bicql_core::policy::Policy;
    /// use bicql_envs::Task;
    /// use std::path::Path;
    /// let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/policies/hopper/expert");
    /// assert!(Policy::load_for(&dir, Task::Hopper).is_ok());
    /// let err = Policy::load_for(&dir, Task::Ant).unwrap_err().to_string();
    /// assert!(err.contains("takes 11 observations"), "{err}");
    /// ```
    pub fn load_for(path: &Path, task: Task) -> Result<Policy, PolicyError> {
        let policy = Policy::load(path)?;
        policy.check_fits(path, task)?;
        Ok(policy)
    }

    /// Whether this policy (loaded from `path`, named in the error) takes `task`'s observations
    /// and gives its actions ([`Policy::load_for`]).
    /// The task its card names must be `task` too: HalfCheetah and Walker2d have the same sizes.
    pub fn check_fits(&self, path: &Path, task: Task) -> Result<(), PolicyError> {
        let (o, a) = (self.card.obs_dim, self.card.act_dim);
        if (o, a) != (task.observation_dim(), task.action_dim()) {
            return Err(PolicyError::Invalid {
                path: path.to_path_buf(),
                message: format!(
                    "the policy takes {o} observations and gives {a} actions, but {} has {} and {}",
                    task.gym_id(),
                    task.observation_dim(),
                    task.action_dim()
                ),
            });
        }
        task.check_named(&self.card.task).map_err(|why| PolicyError::Invalid {
            path: path.to_path_buf(),
            message: format!("the task the policy was trained on (policy.json's `task`) {why}"),
        })?;
        Ok(())
    }

    /// Loads a policy folder (or the path of its `policy.safetensors` or `policy.json`). A card
    /// with an `obs_normalization` is refused ([`PolicyCard::obs_normalization`]).
    pub fn load(path: &Path) -> Result<Policy, PolicyError> {
        if !path.exists() {
            return Err(PolicyError::Invalid {
                path: path.to_path_buf(),
                message: format!("no such folder (a policy folder holds {CARD_FILE} and {WEIGHTS_FILE})"),
            });
        }
        let dir =
            if path.is_dir() { path.to_path_buf() } else { path.parent().unwrap_or(Path::new(".")).to_path_buf() };
        let card_path = dir.join(CARD_FILE);
        let card: PolicyCard = store::read_json(&card_path)?;
        let invalid = |message: String| PolicyError::Invalid { path: card_path.clone(), message };
        if card.kind != "squashed_gaussian_mlp" {
            return Err(invalid(format!("field `kind` is {:?}; bicql knows \"squashed_gaussian_mlp\"", card.kind)));
        }
        if card.sizes.len() < 2 || card.sizes[0] != card.obs_dim || card.sizes.last() != Some(&(2 * card.act_dim)) {
            return Err(invalid(format!(
                "field `sizes` {:?} does not fit obs_dim {} and act_dim {} (expected [obs_dim, ..., 2 act_dim])",
                card.sizes, card.obs_dim, card.act_dim
            )));
        }
        if card.obs_normalization.is_some() {
            return Err(invalid(
                "field `obs_normalization` is set, but bicql's policies act on raw observations and nothing \
                 would apply it; save the policy with `obs_normalization: null` (fold the normalisation into \
                 the first layer's weights and bias)"
                    .into(),
            ));
        }
        let weights_path = dir.join(WEIGHTS_FILE);
        let (tensors, _) = store::load_finite_tensors(&weights_path)?;
        // The card's sizes are checked against the file's tensors before any network is made.
        let net = Mlp::from_named_tensors(
            &card.sizes,
            card.hidden_activation,
            Activation::Identity,
            &strip_prefix("actor", &tensors),
        )
        .map_err(|source| PolicyError::Weights { path: weights_path.clone(), source })?;
        let head =
            SquashedGaussian { action_dim: card.act_dim, log_std_min: card.log_std_min, log_std_max: card.log_std_max };
        Ok(Policy { net, head, card })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn save_and_load_round_trip() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let mut policy = Policy::new("hopper", 11, 3, &[16, 16], &mut rng).unwrap();
        policy.card.training.insert("env_steps".into(), serde_json::json!(1234));
        let dir = std::env::temp_dir().join(format!("bicql-policy-{}", std::process::id()));
        policy.save(&dir).unwrap();
        let back = Policy::load(&dir).unwrap();
        assert_eq!(back, policy);
        let back = Policy::load(&dir.join(WEIGHTS_FILE)).unwrap();
        let obs = [0.1; 11];
        let (mut t1, mut t2) = (MlpTape::default(), MlpTape::default());
        let a = back.act_deterministic(&obs, &mut t1);
        assert_eq!(a, policy.act_deterministic(&obs, &mut t2));
        assert!(a.iter().all(|x| x.abs() < 1.0));
        // A card that contradicts itself is refused with the file and field named.
        let mut card = policy.card.clone();
        card.obs_dim = 12;
        store::write_json(&dir.join(CARD_FILE), &card).unwrap();
        let err = Policy::load(&dir).unwrap_err().to_string();
        assert!(err.contains("policy.json") && err.contains("sizes"), "{err}");
        // A card whose sizes its weights file does not hold is refused before a network of those sizes
        // is made (a hidden width of 2^40 would otherwise ask for terabytes).
        let mut card = policy.card.clone();
        card.sizes = vec![11, 1 << 40, 6];
        store::write_json(&dir.join(CARD_FILE), &card).unwrap();
        let err = Policy::load(&dir).unwrap_err();
        assert!(matches!(err, PolicyError::Weights { .. }), "{err:?}");
        assert!(err.to_string().contains("policy.safetensors"), "{err}");
        // So is one whose observation normalisation nothing would apply.
        let mut card = policy.card.clone();
        card.obs_normalization = Some((vec![0.0; 11], vec![1.0; 11]));
        store::write_json(&dir.join(CARD_FILE), &card).unwrap();
        let err = Policy::load(&dir).unwrap_err();
        assert!(matches!(err, PolicyError::Invalid { .. }), "{err:?}");
        let err = err.to_string();
        assert!(err.contains("policy.json") && err.contains("obs_normalization"), "{err}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
