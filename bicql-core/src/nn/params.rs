//! Parameters as flat tensors: iteration for optimisers and target-net updates, and stable names for saving.
//!
//! Names follow PyTorch's `state_dict` style, `layers.{i}.weight` (shape `[out, in]`, row-major data as PyTorch
//! and safetensors store it) and `layers.{i}.bias` (shape `[out]`), so a saved network reads the same in both.

use super::dense::{Dense, DenseGrads};
use super::error::NnError;
use super::mlp::{Mlp, MlpGrads};
use super::Activation;
use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

/// One named tensor with row-major data (the safetensors/PyTorch convention).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct NamedTensor {
    /// Stable name, e.g. `layers.0.weight`.
    pub name: String,
    /// Dimensions, outermost first.
    pub shape: Vec<usize>,
    /// `shape.iter().product()` values, row-major.
    pub data: Vec<f32>,
}

impl Mlp {
    /// Every parameter tensor as a flat slice, in a fixed order (layer by layer, weight then bias). The weight's
    /// slice is nalgebra's column-major storage: fine for element-wise optimisers, not for saving.
    pub fn params(&self) -> impl Iterator<Item = &[f32]> {
        self.layers.iter().flat_map(|l| [l.weight.as_slice(), l.bias.as_slice()])
    }

    /// [`Mlp::params`], mutable.
    pub fn params_mut(&mut self) -> impl Iterator<Item = &mut [f32]> {
        self.layers.iter_mut().flat_map(|l| [l.weight.as_mut_slice(), l.bias.as_mut_slice()])
    }

    /// The parameters with stable names and row-major data, e.g. to write a safetensors file.
    ///
    /// ```
    /// use bicql_core::nn::{Activation, Init, Mlp};
    /// use rand::SeedableRng;
    /// let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
    /// let net = Mlp::new(&[3, 4, 1], Activation::Relu, Activation::Identity, Init::TorchDefault, &mut rng).unwrap();
    /// let names: Vec<_> = net.named_tensors().into_iter().map(|t| (t.name, t.shape)).collect();
    /// assert_eq!(names[0], ("layers.0.weight".to_string(), vec![4, 3]));
    /// assert_eq!(names[3], ("layers.1.bias".to_string(), vec![1]));
    /// ```
    pub fn named_tensors(&self) -> Vec<NamedTensor> {
        let mut out = Vec::with_capacity(2 * self.layers.len());
        for (i, l) in self.layers.iter().enumerate() {
            out.push(NamedTensor {
                name: format!("layers.{i}.weight"),
                shape: vec![l.fan_out(), l.fan_in()],
                data: l.weight.transpose().as_slice().to_vec(), // column-major of Wᵀ = row-major of W
            });
            out.push(NamedTensor {
                name: format!("layers.{i}.bias"),
                shape: vec![l.fan_out()],
                data: l.bias.as_slice().to_vec(),
            });
        }
        out
    }

    /// Overwrites the parameters with tensors of the same names and shapes (extra tensors are ignored, so one set
    /// can hold several networks under different names after [`with_prefix`]).
    pub fn load_named_tensors(&mut self, tensors: &[NamedTensor]) -> Result<(), NnError> {
        // Check everything before changing anything, so a failed load leaves the network as it was.
        let shapes: Vec<(usize, usize)> = self.layers.iter().map(|l| (l.fan_in(), l.fan_out())).collect();
        let found = find_layers(&shapes, tensors)?;
        for (l, (w, b)) in self.layers.iter_mut().zip(found) {
            l.weight = DMatrix::from_row_slice(l.fan_out(), l.fan_in(), &w.data);
            l.bias.as_mut_slice().copy_from_slice(&b.data);
        }
        Ok(())
    }

    /// The network of layer widths `sizes` (input first) whose parameters are `tensors` (names and shapes as
    /// [`Mlp::named_tensors`] writes them; extra tensors are ignored). Every tensor is checked against `sizes`
    /// before anything is allocated, so a description whose sizes do not fit its weights file is an error, never
    /// a network of the description's sizes.
    ///
    /// ```
    /// use bicql_core::nn::{Activation, Init, Mlp};
    /// use rand::SeedableRng;
    /// let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
    /// let net = Mlp::new(&[3, 4, 1], Activation::Relu, Activation::Identity, Init::TorchDefault, &mut rng).unwrap();
    /// let saved = net.named_tensors();
    /// let back = Mlp::from_named_tensors(&[3, 4, 1], Activation::Relu, Activation::Identity, &saved).unwrap();
    /// assert_eq!(back, net);
    /// // Sizes the file does not hold are refused, however large.
    /// assert!(Mlp::from_named_tensors(&[3, 1 << 40, 1], Activation::Relu, Activation::Identity, &saved).is_err());
    /// ```
    pub fn from_named_tensors(
        sizes: &[usize],
        hidden_activation: Activation,
        output_activation: Activation,
        tensors: &[NamedTensor],
    ) -> Result<Mlp, NnError> {
        if sizes.len() < 2 || sizes.contains(&0) {
            return Err(NnError::InvalidConfig(format!(
                "an MLP needs an input and an output width, all positive, got {sizes:?}"
            )));
        }
        let shapes: Vec<(usize, usize)> = sizes.windows(2).map(|w| (w[0], w[1])).collect();
        let found = find_layers(&shapes, tensors)?;
        let layers = shapes
            .iter()
            .zip(found)
            .map(|(&(fan_in, fan_out), (w, b))| Dense {
                weight: DMatrix::from_row_slice(fan_out, fan_in, &w.data),
                bias: DVector::from_column_slice(&b.data),
            })
            .collect();
        Ok(Mlp { layers, hidden_activation, output_activation })
    }
}

/// The weight and bias tensors of each `(fan_in, fan_out)` layer, checked for their names and shapes (and that
/// each holds as many values as its shape says).
fn find_layers<'t>(
    shapes: &[(usize, usize)],
    tensors: &'t [NamedTensor],
) -> Result<Vec<(&'t NamedTensor, &'t NamedTensor)>, NnError> {
    let find = |name: &str, shape: &[usize]| -> Result<&'t NamedTensor, NnError> {
        let t = tensors.iter().find(|t| t.name == name).ok_or_else(|| NnError::MissingTensor(name.into()))?;
        // Compared shape by shape (never multiplied out first: a description's sizes may be anything).
        if t.shape != shape || Some(t.data.len()) != shape.iter().try_fold(1usize, |n, &d| n.checked_mul(d)) {
            return Err(NnError::ShapeMismatch { name: name.into(), expected: shape.to_vec(), found: t.shape.clone() });
        }
        Ok(t)
    };
    shapes
        .iter()
        .enumerate()
        .map(|(i, &(fan_in, fan_out))| {
            Ok((
                find(&format!("layers.{i}.weight"), &[fan_out, fan_in])?,
                find(&format!("layers.{i}.bias"), &[fan_out])?,
            ))
        })
        .collect()
}

/// The same tensors with `prefix` and a dot put before every name (e.g. `"critic1"`).
pub fn with_prefix(prefix: &str, tensors: Vec<NamedTensor>) -> Vec<NamedTensor> {
    tensors.into_iter().map(|t| NamedTensor { name: format!("{prefix}.{}", t.name), ..t }).collect()
}

/// The tensors whose names start with `prefix.`, with that prefix removed (the inverse of [`with_prefix`]).
pub fn strip_prefix(prefix: &str, tensors: &[NamedTensor]) -> Vec<NamedTensor> {
    let p = format!("{prefix}.");
    tensors
        .iter()
        .filter_map(|t| t.name.strip_prefix(&p).map(|n| NamedTensor { name: n.to_string(), ..t.clone() }))
        .collect()
}

impl MlpGrads {
    /// Every gradient tensor as a flat slice, in the order of [`Mlp::params`].
    pub fn tensors(&self) -> impl Iterator<Item = &[f32]> {
        self.layers.iter().flat_map(|g| [g.weight.as_slice(), g.bias.as_slice()])
    }

    /// [`MlpGrads::tensors`], mutable (e.g. to scale or clip).
    pub fn tensors_mut(&mut self) -> impl Iterator<Item = &mut [f32]> {
        self.layers.iter_mut().flat_map(|g| [g.weight.as_mut_slice(), g.bias.as_mut_slice()])
    }

    /// Sets every gradient to zero.
    pub fn fill_zero(&mut self) {
        for DenseGrads { weight, bias } in &mut self.layers {
            weight.fill(0.0);
            bias.fill(0.0);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::{Activation, Init};
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn named_tensors_round_trip_and_use_row_major_torch_layout() {
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let net = Mlp::new(&[3, 5, 2], Activation::Relu, Activation::Tanh, Init::TorchDefault, &mut rng).unwrap();
        let saved = with_prefix("q", net.named_tensors());
        assert_eq!(saved[0].name, "q.layers.0.weight");
        assert_eq!(saved[0].data[1], net.layers[0].weight[(0, 1)]); // row-major: second value is W[0, 1]
        let mut other = Mlp::new(&[3, 5, 2], Activation::Relu, Activation::Tanh, Init::TorchDefault, &mut rng).unwrap();
        assert_ne!(other, net);
        other.load_named_tensors(&strip_prefix("q", &saved)).unwrap();
        assert_eq!(other, net);
    }

    #[test]
    fn load_rejects_wrong_shape_and_missing_names_without_changing_the_net() {
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let mut net =
            Mlp::new(&[3, 5, 2], Activation::Relu, Activation::Identity, Init::TorchDefault, &mut rng).unwrap();
        let before = net.clone();
        let mut saved = net.named_tensors();
        saved[2].shape = vec![5, 2];
        saved[0].data[0] = 42.0;
        assert!(matches!(net.load_named_tensors(&saved), Err(NnError::ShapeMismatch { .. })));
        saved[2].shape = vec![2, 5];
        saved.pop();
        assert_eq!(net.load_named_tensors(&saved[..3]), Err(NnError::MissingTensor("layers.1.bias".into())));
        assert_eq!(net, before);
    }
}
