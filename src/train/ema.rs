//! Weight averages by parameter name: [`polyak`], the target networks of stage 3 and the
//! baselines, and [`update`], the in-place exponential moving average of stage 1's skill model
//! (`vae.ema_decay`; the averaged copy diffusion-policy and many behaviour-cloning setups act with).
//!
//! The moving average: θ̄ ← d_t·θ̄ + (1 − d_t)·θ after every optimiser step, with the warm-up
//! d_t = min(d, (1 + t)/(10 + t)) at step t (t = 1 for the first update), so the first
//! updates follow θ closely and the average settles to d as training goes on.

use std::collections::HashMap;
use std::path::Path;

use candle_core::Tensor;
use candle_nn::VarMap;

use super::checkpoint::set_varmap;
use crate::error::{Error, Result};
use crate::nn::init::varmap_tensors;

/// The decay used for the update after `step` optimiser steps (`step` ≥ 1).
pub fn decay_at(decay: f64, step: u64) -> f64 {
    let t = step as f64;
    decay.min((1.0 + t) / (10.0 + t))
}

/// θ̄ ← ρ·θ̄ + (1 − ρ)·θ, by parameter name: `target` (θ̄) blended toward the same-named
/// variables of `online` (θ). Stage 3's and the baselines' Polyak targets, and [`update`].
pub(crate) fn polyak(target: &HashMap<String, Tensor>, online: &VarMap, rho: f64) -> Result<HashMap<String, Tensor>> {
    let online = varmap_tensors(online);
    target
        .iter()
        .map(|(k, t)| {
            // `target` is the online network's copy or a checkpoint checked against it on restore.
            let o = online.get(k).ok_or_else(|| Error::Config(format!("the online network lacks the target's {k}. This is a bug.")))?;
            Ok((k.clone(), ((t * rho)? + (o * (1.0 - rho))?)?))
        })
        .collect()
}

/// θ̄ ← d·θ̄ + (1 − d)·θ in place for every variable of `average` (θ̄), from the same-named
/// variable of `live` (θ). Both maps must hold the same names and shapes.
pub fn update(average: &VarMap, live: &VarMap, d: f64) -> Result<()> {
    set_varmap(average, &polyak(&varmap_tensors(average), live, d)?, Path::new("the weight average"))
}

#[cfg(test)]
mod tests {
    use candle_core::{DType, Device};
    use candle_nn::{Init, VarMap};

    use super::*;

    fn map(v: &[f32]) -> VarMap {
        let vm = VarMap::new();
        vm.get(v.len(), "w", Init::Const(0.0), DType::F32, &Device::Cpu).unwrap();
        crate::train::checkpoint::set_varmap(
            &vm,
            &[("w".to_string(), Tensor::new(v, &Device::Cpu).unwrap())].into(),
            std::path::Path::new("test"),
        )
        .unwrap();
        vm
    }

    fn values(vm: &VarMap) -> Vec<f32> {
        vm.data().lock().unwrap()["w"].as_tensor().to_vec1().unwrap()
    }

    #[test]
    fn the_warm_up_follows_the_formula_and_stops_at_the_decay() {
        assert!((decay_at(0.999, 1) - 2.0 / 11.0).abs() < 1e-12);
        assert!((decay_at(0.999, 90) - 91.0 / 100.0).abs() < 1e-12);
        assert_eq!(decay_at(0.999, 1_000_000), 0.999);
        assert_eq!(decay_at(0.0, 5), 0.0);
    }

    #[test]
    fn an_update_mixes_the_average_and_the_live_weights() {
        let (avg, live) = (map(&[1.0, -2.0]), map(&[3.0, 2.0]));
        update(&avg, &live, 0.75).unwrap();
        // 0.75·1 + 0.25·3 = 1.5; 0.75·(−2) + 0.25·2 = −1.0
        assert_eq!(values(&avg), vec![1.5, -1.0]);
        assert_eq!(values(&live), vec![3.0, 2.0]);
        update(&avg, &live, 0.0).unwrap();
        assert_eq!(values(&avg), vec![3.0, 2.0]);
    }

    #[test]
    fn a_missing_variable_is_an_error_not_a_panic() {
        let avg = map(&[1.0]);
        assert!(update(&avg, &VarMap::new(), 0.5).is_err());
    }
}
