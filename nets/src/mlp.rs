//! Plain multilayer perceptrons: `in -> hidden[0] -> ... -> hidden[k-1] -> out`, an
//! activation after every hidden layer and none after the output.
//!
//! Variables are named `<path>/layer<i>/{weight,bias}` (i from 0, the output layer last),
//! so a network rebuilt from the same sizes under the same path loads the same weights.
//! Initialization is libtorch's default for linear layers (Kaiming-uniform weights,
//! uniform biases), as in PyTorch's `nn.Linear` and therefore rsl_rl.

use serde::{Deserialize, Serialize};
use tch::nn::{self, Module};
use tch::Tensor;

/// The nonlinearity after each hidden layer.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Activation {
    /// ELU (alpha 1), the MBPO-PPO policy's activation (paper Table S9).
    Elu,
    /// ReLU, the world-model heads' activation (paper Table S8).
    Relu,
    /// tanh.
    Tanh,
}

impl Activation {
    /// Applies the activation elementwise.
    pub(crate) fn apply(self, x: &Tensor) -> Tensor {
        match self {
            Activation::Elu => x.elu(),
            Activation::Relu => x.relu(),
            Activation::Tanh => x.tanh(),
        }
    }
}

/// A multilayer perceptron.
#[derive(Debug)]
pub struct Mlp {
    layers: Vec<nn::Linear>,
    activation: Activation,
}

impl Mlp {
    /// An MLP `input -> hidden... -> output` whose variables live under `path`.
    pub fn new(path: &nn::Path<'_>, input: usize, hidden: &[usize], output: usize, activation: Activation) -> Self {
        let sizes: Vec<usize> =
            std::iter::once(input).chain(hidden.iter().copied()).chain(std::iter::once(output)).collect();
        let layers = sizes
            .windows(2)
            .enumerate()
            .map(|(i, w)| nn::linear(path / format!("layer{i}"), w[0] as i64, w[1] as i64, Default::default()))
            .collect();
        Self { layers, activation }
    }

    /// y = W_k act(... act(W_0 x + b_0) ...) + b_k.
    ///
    /// Shapes: `x`: `[..., input]` -> `[..., output]`.
    pub fn forward(&self, x: &Tensor) -> Tensor {
        let last = self.layers.len().saturating_sub(1);
        let mut h = x.shallow_clone();
        for (i, layer) in self.layers.iter().enumerate() {
            h = layer.forward(&h);
            if i < last {
                h = self.activation.apply(&h);
            }
        }
        h
    }

    /// Multiplies the output layer's weights and biases by `gain` (in place, no grad): a
    /// small gain (e.g. 0.01) starts a policy near its mean action (CleanRL's init).
    pub(crate) fn scale_output_layer(&self, gain: f64) {
        if let Some(layer) = self.layers.last() {
            tch::no_grad(|| {
                let mut ws = layer.ws.shallow_clone();
                let _ = ws.f_mul_scalar_(gain);
                if let Some(bs) = &layer.bs {
                    let mut bs = bs.shallow_clone();
                    let _ = bs.f_mul_scalar_(gain);
                }
            });
        }
    }
}

impl Module for Mlp {
    fn forward(&self, xs: &Tensor) -> Tensor {
        Mlp::forward(self, xs)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{nn::VarStore, Device, Kind};

    #[test]
    fn shapes_and_variable_names() {
        tch::set_num_threads(1);
        let vs = VarStore::new(Device::Cpu);
        let mlp = Mlp::new(&(vs.root() / "net"), 3, &[8, 4], 2, Activation::Elu);
        let y = mlp.forward(&Tensor::zeros([5, 3], (Kind::Float, Device::Cpu)));
        assert_eq!(y.size(), [5, 2]);
        let mut names: Vec<String> = vs.variables().into_keys().collect();
        names.sort();
        assert_eq!(
            names,
            [
                "net.layer0.bias",
                "net.layer0.weight",
                "net.layer1.bias",
                "net.layer1.weight",
                "net.layer2.bias",
                "net.layer2.weight"
            ]
        );
    }

    #[test]
    fn no_hidden_layer_is_affine_and_activations_differ() {
        tch::set_num_threads(1);
        let vs = VarStore::new(Device::Cpu);
        let lin = Mlp::new(&vs.root(), 2, &[], 1, Activation::Relu);
        let x = Tensor::from_slice(&[1.0f32, -2.0]).view([1, 2]);
        // Affine: f(2x) - f(0) = 2 (f(x) - f(0)).
        let zero = lin.forward(&x.zeros_like());
        let d1 = &lin.forward(&x) - &zero;
        let d2 = &lin.forward(&(&x * 2.0)) - &zero;
        assert!((d2 - d1 * 2.0).abs().max().double_value(&[]) < 1e-6);
        let v = Tensor::from_slice(&[-1.0f32, 0.5]);
        let elu: Vec<f32> = Vec::try_from(Activation::Elu.apply(&v)).unwrap();
        let relu: Vec<f32> = Vec::try_from(Activation::Relu.apply(&v)).unwrap();
        assert!((elu[0] - ((-1.0f32).exp() - 1.0)).abs() < 1e-6 && relu[0] == 0.0 && relu[1] == 0.5);
    }
}
