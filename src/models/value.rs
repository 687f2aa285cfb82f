//! The state-value network V(s) (paper §4.1, Appendix A.3): the state is encoded to 256-d and an
//! MLP with LayerNorm + GELU outputs V(s). Optionally V reads only some of the observation's
//! columns ([`ValueConfig::inputs`], a departure from the paper, off by default).

use candle_core::{D, Module, Result, Tensor};
use candle_nn::VarBuilder;
use serde::{Deserialize, Serialize};

use crate::nn::{Activation, Mlp, MlpConfig};

/// Configuration of the [`ValueNet`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct ValueConfig {
    /// Observation width.
    pub obs_dim: usize,
    /// State encoding width (paper: 256).
    pub state_embed: usize,
    /// Hidden widths after the encoding.
    pub hidden: Vec<usize>,
    /// Activation.
    pub activation: Activation,
    /// The observation columns V reads, in this order (empty: all `obs_dim`, the paper). A
    /// departure from the paper for tasks where V should value only part of the state, e.g. an
    /// ant's position `[0, 1]` without its posture (docs/results_antmaze.md): Q's Bellman targets
    /// r + γ·V(s_{t+H}) and every V-based decision of the planner then see only those columns.
    pub inputs: Vec<usize>,
}

impl Default for ValueConfig {
    fn default() -> Self {
        Self { obs_dim: 4, state_embed: 256, hidden: vec![256, 256], activation: Activation::GeluErf, inputs: Vec::new() }
    }
}

impl ValueConfig {
    /// The width of what V reads: `inputs.len()`, or `obs_dim` when `inputs` is empty.
    pub fn input_dim(&self) -> usize {
        if self.inputs.is_empty() { self.obs_dim } else { self.inputs.len() }
    }

    /// Checks `inputs`: each column below `obs_dim`, none twice.
    pub fn check_inputs(&self) -> std::result::Result<(), String> {
        for (i, &c) in self.inputs.iter().enumerate() {
            if c >= self.obs_dim {
                return Err(format!("inputs[{i}] = {c} is not a column of the {}-wide observation", self.obs_dim));
            }
            if self.inputs[..i].contains(&c) {
                return Err(format!("inputs names column {c} twice"));
            }
        }
        Ok(())
    }
}

/// V(s). Parameter prefixes `state_enc`, `head`.
#[derive(Debug, Clone)]
pub struct ValueNet {
    /// (inputs,) u32 column indices when V reads a subset of the observation.
    columns: Option<Tensor>,
    state_enc: Mlp,
    head: Mlp,
}

impl ValueNet {
    /// Builds the network; refuses `inputs` that [`ValueConfig::check_inputs`] refuses.
    pub fn new(cfg: &ValueConfig, vb: VarBuilder) -> Result<Self> {
        cfg.check_inputs().map_err(candle_core::Error::Msg)?;
        let columns = if cfg.inputs.is_empty() {
            None
        } else {
            let idx: Vec<u32> = cfg.inputs.iter().map(|&c| c as u32).collect();
            Some(Tensor::from_vec(idx, cfg.inputs.len(), vb.device())?)
        };
        let state_enc = Mlp::new(
            &MlpConfig::embedding(&[cfg.input_dim(), cfg.state_embed, cfg.state_embed], cfg.activation, true),
            vb.pp("state_enc"),
        )?;
        let mut dims = vec![cfg.state_embed];
        dims.extend(&cfg.hidden);
        dims.push(1);
        let head = Mlp::new(&MlpConfig::head(&dims, cfg.activation, true), vb.pp("head"))?;
        Ok(Self { columns, state_enc, head })
    }
}

impl Module for ValueNet {
    /// # Shapes
    /// `states`: (B, obs) → (B,).
    fn forward(&self, states: &Tensor) -> Result<Tensor> {
        let read = match &self.columns {
            Some(c) => states.index_select(c, 1)?,
            None => states.clone(),
        };
        self.head.forward(&self.state_enc.forward(&read)?)?.squeeze(D::Minus1)
    }
}

#[cfg(test)]
mod tests {
    use candle_core::{DType, Device};
    use candle_nn::VarMap;

    use super::*;

    fn net(cfg: &ValueConfig, vm: &VarMap) -> ValueNet {
        ValueNet::new(cfg, VarBuilder::from_varmap(vm, DType::F32, &Device::Cpu)).unwrap()
    }

    #[test]
    fn a_value_on_some_columns_reads_only_those_columns() {
        let sub = ValueConfig { obs_dim: 5, state_embed: 8, hidden: vec![8], inputs: vec![3, 1], ..Default::default() };
        let vm = VarMap::new();
        let v = net(&sub, &vm);
        // The same weights as a 2-wide V fed the columns (3, 1) by hand.
        let narrow = net(&ValueConfig { obs_dim: 2, inputs: vec![], ..sub.clone() }, &vm);
        let s = Tensor::new(&[[0.1f32, -0.7, 2.0, 0.4, 9.0], [1.5, 0.2, -3.0, -0.9, 0.0]], &Device::Cpu).unwrap();
        let picked = Tensor::new(&[[0.4f32, -0.7], [-0.9, 0.2]], &Device::Cpu).unwrap();
        let got = v.forward(&s).unwrap().to_vec1::<f32>().unwrap();
        assert_eq!(got, narrow.forward(&picked).unwrap().to_vec1::<f32>().unwrap());
        // The other columns change nothing; a read column does.
        let other = Tensor::new(&[[-5.0f32, -0.7, 7.0, 0.4, -1.0], [0.0, 0.2, 4.0, -0.9, 3.0]], &Device::Cpu).unwrap();
        assert_eq!(got, v.forward(&other).unwrap().to_vec1::<f32>().unwrap());
        let moved = Tensor::new(&[[0.1f32, -0.7, 2.0, 1.4, 9.0], [1.5, 0.2, -3.0, -0.9, 0.0]], &Device::Cpu).unwrap();
        assert_ne!(got[0], v.forward(&moved).unwrap().to_vec1::<f32>().unwrap()[0]);
    }

    #[test]
    fn columns_outside_the_observation_or_named_twice_are_refused() {
        let cfg = |inputs: Vec<usize>| ValueConfig { obs_dim: 4, state_embed: 8, hidden: vec![8], inputs, ..Default::default() };
        assert!(cfg(vec![]).check_inputs().is_ok());
        assert!(cfg(vec![4]).check_inputs().unwrap_err().contains("not a column"));
        assert!(cfg(vec![1, 1]).check_inputs().unwrap_err().contains("twice"));
        let err = ValueNet::new(&cfg(vec![0, 9]), VarBuilder::from_varmap(&VarMap::new(), DType::F32, &Device::Cpu)).unwrap_err();
        assert!(err.to_string().contains("inputs[1] = 9"), "{err}");
    }
}
