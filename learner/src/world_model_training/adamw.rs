//! AdamW (Loshchilov and Hutter 2019, arXiv 1711.05101) over a VarStore's trainable
//! variables, written out so that its moment estimates can be checkpointed by name
//! (tch's `COptimizer` keeps its state inside libtorch, out of reach).
//!
//! Per parameter p with gradient g, at step t:
//!   p <- p (1 - lr wd)                      (decoupled weight decay)
//!   m <- beta1 m + (1 - beta1) g
//!   v <- beta2 v + (1 - beta2) g^2
//!   p <- p - lr (m / (1 - beta1^t)) / (sqrt(v / (1 - beta2^t)) + eps)

use tch::nn::VarStore;
use tch::Tensor;

/// AdamW state: hyperparameters, step count and per-parameter moments.
#[derive(Debug)]
pub struct AdamW {
    /// Learning rate.
    pub(crate) lr: f64,
    /// Decoupled weight decay.
    pub(crate) weight_decay: f64,
    /// First-moment decay (default: 0.9).
    pub(crate) beta1: f64,
    /// Second-moment decay (default: 0.999).
    pub(crate) beta2: f64,
    /// Denominator epsilon (default: 1e-8).
    pub(crate) eps: f64,
    /// Updates made.
    pub(crate) step: u64,
    /// (name, parameter, m, v), names sorted.
    params: Vec<(String, Tensor, Tensor, Tensor)>,
}

impl AdamW {
    /// AdamW over the trainable variables of `vs`.
    pub fn new(vs: &VarStore, lr: f64, weight_decay: f64) -> Self {
        let mut named: Vec<(String, Tensor)> = vs.variables().into_iter().filter(|(_, t)| t.requires_grad()).collect();
        named.sort_by(|a, b| a.0.cmp(&b.0));
        let params = named
            .into_iter()
            .map(|(name, p)| {
                let (m, v) = (p.zeros_like(), p.zeros_like());
                (name, p, m, v)
            })
            .collect();
        Self { lr, weight_decay, beta1: 0.9, beta2: 0.999, eps: 1e-8, step: 0, params }
    }

    /// Clears the gradients.
    pub fn zero_grad(&mut self) {
        for (_, p, _, _) in &mut self.params {
            p.zero_grad();
        }
    }

    /// Scales the gradients so that their global L2 norm is at most `max`; returns the
    /// norm before scaling.
    pub fn clip_grad_norm(&mut self, max: f64) -> f64 {
        tch::no_grad(|| {
            let squares: Vec<Tensor> = self
                .params
                .iter()
                .map(|(_, p, _, _)| p.grad())
                .filter(Tensor::defined)
                .map(|g| g.square().sum(tch::Kind::Float))
                .collect();
            if squares.is_empty() {
                return 0.0;
            }
            let norm = Tensor::stack(&squares, 0).sum(tch::Kind::Float).sqrt().double_value(&[]);
            if norm > max {
                let scale = max / (norm + 1e-6);
                for (_, p, _, _) in &self.params {
                    let mut g = p.grad();
                    if g.defined() {
                        let _ = g.g_mul_scalar_(scale);
                    }
                }
            }
            norm
        })
    }

    /// One update of every parameter that has a gradient.
    pub fn step(&mut self) {
        self.step += 1;
        let t = self.step as i32;
        let (b1, b2) = (self.beta1, self.beta2);
        let (bias1, bias2) = (1.0 - b1.powi(t), 1.0 - b2.powi(t));
        let (lr, wd, eps) = (self.lr, self.weight_decay, self.eps);
        tch::no_grad(|| {
            for (_, p, m, v) in &mut self.params {
                let g = p.grad();
                if !g.defined() {
                    continue;
                }
                if wd != 0.0 {
                    let _ = p.g_mul_scalar_(1.0 - lr * wd);
                }
                // m <- beta1 m + (1 - beta1) g
                let _ = m.lerp_(&g, 1.0 - b1);
                // v <- beta2 v + (1 - beta2) g^2
                let _ = v.g_mul_scalar_(b2);
                let _ = v.addcmul_(&(&g * (1.0 - b2)), &g);
                // p <- p - lr m_hat / (sqrt(v_hat) + eps)
                let denom = (&*v / bias2).sqrt() + eps;
                let _ = p.g_sub_(&(&*m / denom * (lr / bias1)));
            }
        });
    }

    /// The moments as named tensors (`m/<name>`, `v/<name>`), for a checkpoint.
    pub(crate) fn state_tensors(&self) -> Vec<(String, Tensor)> {
        let mut out = Vec::with_capacity(2 * self.params.len());
        for (name, _, m, v) in &self.params {
            out.push((format!("m/{name}"), m.shallow_clone()));
            out.push((format!("v/{name}"), v.shallow_clone()));
        }
        out
    }

    /// Restores the moments saved by [`Self::state_tensors`] and the step count; fails
    /// naming the first moment that is missing or has another shape.
    pub(crate) fn load_state(&mut self, named: &[(String, Tensor)], step: u64) -> anyhow::Result<()> {
        let find = |key: &str| named.iter().find(|(n, _)| n == key).map(|(_, t)| t);
        for (name, p, _, _) in &self.params {
            for key in [format!("m/{name}"), format!("v/{name}")] {
                let t = find(&key).ok_or_else(|| {
                    anyhow::anyhow!("optimizer state has no `{key}` (parameter shape {:?})", p.size())
                })?;
                if t.size() != p.size() {
                    anyhow::bail!("optimizer state `{key}` has shape {:?}, the parameter has {:?}", t.size(), p.size());
                }
            }
        }
        tch::no_grad(|| {
            for (name, p, m, v) in &mut self.params {
                if let (Some(ms), Some(vs)) = (find(&format!("m/{name}")), find(&format!("v/{name}"))) {
                    m.copy_(&ms.to_device(p.device()));
                    v.copy_(&vs.to_device(p.device()));
                }
            }
        });
        self.step = step;
        Ok(())
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use tch::{nn, Device, Kind};

    #[test]
    fn minimizes_a_quadratic_and_decays_weights() {
        let vs = VarStore::new(Device::Cpu);
        let x = vs.root().var("x", &[3], nn::Init::Const(5.0));
        let mut opt = AdamW::new(&vs, 0.1, 0.0);
        for _ in 0..300 {
            opt.zero_grad();
            let loss = (&x - Tensor::from_slice(&[1.0f32, -2.0, 0.5])).square().sum(Kind::Float);
            loss.backward();
            opt.step();
        }
        let got = Vec::<f32>::try_from(&x).unwrap();
        assert!(got.iter().zip([1.0, -2.0, 0.5]).all(|(a, b)| (a - b).abs() < 0.05), "{got:?}");
        // Without a gradient signal, decay shrinks the weights by (1 - lr wd) per step.
        let vs = VarStore::new(Device::Cpu);
        let y = vs.root().var("y", &[1], nn::Init::Const(1.0));
        let mut opt = AdamW::new(&vs, 0.1, 0.5);
        opt.zero_grad();
        (&y * 0.0).sum(Kind::Float).backward();
        opt.step();
        assert!((y.double_value(&[0]) - 0.95).abs() < 1e-6);
        assert_eq!(opt.state_tensors().len(), 2);
    }
}
