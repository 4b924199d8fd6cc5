//! Decoder-only transformer baseline (paper Table S8: d 64, 8 heads, 2 layers, context
//! 32, sinusoidal positions).
//!
//! One token per step, x_t = W [o_t, a_t] + PE(t); pre-norm blocks
//! x <- x + MHA(LN(x)) (causal), x <- x + FFN(LN(x)) (GELU, 4 d); the output at token t
//! predicts o_{t+1} = o_t + W_out LN(x_t). During a forecast the context slides: the
//! model sees the last `context` steps (history first, then its own predictions), with
//! positions counted from the oldest token in view. Deterministic (squared-error trained).

use serde::{Deserialize, Serialize};
use tch::nn::{self, Module};
use tch::Tensor;

use super::{Forecast, ForecastFeedback, ForecastModel};

/// Sizes of the transformer.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub(crate) struct TransformerConfig {
    /// Observation width.
    pub(crate) obs_dim: usize,
    /// Action width.
    pub(crate) act_dim: usize,
    /// Model width d (default: 64).
    pub(crate) d_model: usize,
    /// Attention heads (default: 8; must divide d).
    pub(crate) heads: usize,
    /// Blocks (default: 2).
    pub(crate) layers: usize,
    /// Tokens in view (default: 32).
    pub(crate) context: usize,
}

impl TransformerConfig {
    /// The paper's sizes for the given widths.
    pub(crate) fn new(obs_dim: usize, act_dim: usize) -> Self {
        Self { obs_dim, act_dim, d_model: 64, heads: 8, layers: 2, context: 32 }
    }
}

/// One pre-norm block.
#[derive(Debug)]
struct Block {
    norm_attention: nn::LayerNorm,
    qkv: nn::Linear,
    projection: nn::Linear,
    norm_ffn: nn::LayerNorm,
    ffn_in: nn::Linear,
    ffn_out: nn::Linear,
    heads: i64,
}

impl Block {
    fn new(path: nn::Path<'_>, d: i64, heads: i64) -> Self {
        Self {
            norm_attention: nn::layer_norm(&path / "norm_attention", vec![d], Default::default()),
            qkv: nn::linear(&path / "qkv", d, 3 * d, Default::default()),
            projection: nn::linear(&path / "projection", d, d, Default::default()),
            norm_ffn: nn::layer_norm(&path / "norm_ffn", vec![d], Default::default()),
            ffn_in: nn::linear(&path / "ffn_in", d, 4 * d, Default::default()),
            ffn_out: nn::linear(&path / "ffn_out", 4 * d, d, Default::default()),
            heads,
        }
    }

    /// Shape: `x` `[B, T, d]` -> `[B, T, d]`.
    fn forward(&self, x: &Tensor) -> Tensor {
        let (b, t, d) = x.size3().unwrap_or((0, 0, 0));
        let per_head = d / self.heads;
        let qkv = self.qkv.forward(&self.norm_attention.forward(x)).chunk(3, 2);
        // [B, T, d] -> [B, heads, T, d / heads]
        let split = |z: &Tensor| z.view([b, t, self.heads, per_head]).transpose(1, 2);
        // softmax(q k^T / sqrt(d_h) + causal mask) v
        let attended = Tensor::scaled_dot_product_attention::<Tensor>(
            &split(&qkv[0]),
            &split(&qkv[1]),
            &split(&qkv[2]),
            None,
            0.0,
            true,
            None,
            false,
        );
        let x = x + self.projection.forward(&attended.transpose(1, 2).reshape([b, t, d]));
        let ffn = self.ffn_out.forward(&self.ffn_in.forward(&self.norm_ffn.forward(&x)).gelu("none"));
        x + ffn
    }
}

/// The decoder-only transformer dynamics model.
#[derive(Debug)]
pub(crate) struct TransformerDynamics {
    cfg: TransformerConfig,
    embed: nn::Linear,
    blocks: Vec<Block>,
    norm_out: nn::LayerNorm,
    out: nn::Linear,
    /// PE(p, 2i) = sin(p / 10000^(2i/d)), PE(p, 2i+1) = cos(p / 10000^(2i/d)). Shape: `[context, d]`.
    positions: Tensor,
}

impl TransformerDynamics {
    /// Creates the variables under `path`; `heads` must divide `d_model` (an error names both).
    pub(crate) fn new(path: &nn::Path<'_>, cfg: &TransformerConfig) -> Result<Self, String> {
        if cfg.heads == 0
            || !cfg.d_model.is_multiple_of(cfg.heads)
            || !cfg.d_model.is_multiple_of(2)
            || cfg.context == 0
        {
            return Err(format!(
                "transformer: d_model {} must be even and divisible by heads {}, context {} at least 1",
                cfg.d_model, cfg.heads, cfg.context
            ));
        }
        let d = cfg.d_model as i64;
        let blocks = (0..cfg.layers).map(|i| Block::new(path / format!("block{i}"), d, cfg.heads as i64)).collect();
        let mut table = vec![0f32; cfg.context * cfg.d_model];
        for p in 0..cfg.context {
            for i in 0..cfg.d_model / 2 {
                let angle = p as f64 / 10000f64.powf(2.0 * i as f64 / d as f64);
                table[p * cfg.d_model + 2 * i] = angle.sin() as f32;
                table[p * cfg.d_model + 2 * i + 1] = angle.cos() as f32;
            }
        }
        Ok(Self {
            cfg: cfg.clone(),
            embed: nn::linear(path / "embed", (cfg.obs_dim + cfg.act_dim) as i64, d, Default::default()),
            blocks,
            norm_out: nn::layer_norm(path / "norm_out", vec![d], Default::default()),
            out: nn::linear(path / "out", d, cfg.obs_dim as i64, Default::default()),
            positions: Tensor::from_slice(&table).view([cfg.context as i64, d]).to_device(path.device()),
        })
    }

    /// Predictions of o_{t+1} at every token.
    ///
    /// Shapes: `obs` `[B, T, obs]`, `act` `[B, T, act]`, T <= context -> `[B, T, obs]`.
    pub(crate) fn forward(&self, obs: &Tensor, act: &Tensor) -> Tensor {
        let t = obs.size()[1];
        let mut x = self.embed.forward(&Tensor::cat(&[obs, act], 2)) + self.positions.narrow(0, 0, t);
        for block in &self.blocks {
            x = block.forward(&x);
        }
        // o_{t+1} = o_t + W_out LN(x_t)
        obs + self.out.forward(&self.norm_out.forward(&x))
    }
}

impl ForecastModel for TransformerDynamics {
    fn forecast(&self, history_obs: &Tensor, actions: &Tensor, horizon: usize, _: ForecastFeedback) -> Forecast {
        let m = history_obs.size()[1];
        let context = self.cfg.context as i64;
        // o_0 .. o_{M+k-2}, ground truth first, then predictions.
        let mut seen: Vec<Tensor> = (0..m).map(|j| history_obs.select(1, j)).collect();
        let mut means = Vec::with_capacity(horizon);
        for _ in 0..horizon {
            let end = seen.len() as i64;
            let start = (end - context).max(0);
            let obs = Tensor::stack(&seen[start as usize..], 1);
            let act = actions.narrow(1, start, end - start);
            let next = self.forward(&obs, &act).select(1, -1);
            means.push(next.shallow_clone());
            seen.push(next);
        }
        let mean = Tensor::stack(&means, 1);
        Forecast { fed_back: mean.shallow_clone(), mean, log_std: None, aux_loss: None }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use tch::{Device, Kind};

    fn tiny() -> TransformerConfig {
        TransformerConfig { d_model: 16, heads: 4, layers: 2, context: 4, ..TransformerConfig::new(3, 2) }
    }

    #[test]
    fn attention_is_causal_and_context_slides() {
        let vs = nn::VarStore::new(Device::Cpu);
        let model = TransformerDynamics::new(&vs.root(), &tiny()).unwrap();
        let obs = Tensor::randn([2, 4, 3], (Kind::Float, Device::Cpu));
        let act = Tensor::randn([2, 4, 2], (Kind::Float, Device::Cpu));
        let full = model.forward(&obs, &act);
        // Changing the last token changes nothing before it.
        let changed = obs.copy();
        let _ = changed.narrow(1, 3, 1).fill_(5.0);
        let other = model.forward(&changed, &act);
        assert!(full.narrow(1, 0, 3).allclose(&other.narrow(1, 0, 3), 1e-5, 1e-5, false));
        assert!(!full.select(1, 3).allclose(&other.select(1, 3), 1e-3, 1e-3, false));
        // A forecast longer than the context runs and has the right shape.
        let long_act = Tensor::cat(&[&act, &Tensor::randn([2, 6, 2], (Kind::Float, Device::Cpu))], 1);
        let f = model.forecast(&obs, &long_act, 7, ForecastFeedback::Mean);
        assert_eq!(f.mean.size(), [2, 7, 3]);
        assert!(f.mean.select(1, 0).allclose(&full.select(1, 3), 1e-5, 1e-5, false));
        assert!(TransformerDynamics::new(&vs.root(), &TransformerConfig { heads: 3, ..tiny() }).is_err());
    }
}
