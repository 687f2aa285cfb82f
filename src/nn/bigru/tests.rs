//! The fused recurrence against the reference formulation: outputs, final states and the
//! gradients of every parameter and of the input.

use candle_core::{DType, Device, Tensor, Var};
use candle_nn::{VarBuilder, VarMap};

use super::{BiGru, BiGruConfig};
use crate::nn::test_util::{assert_same_grads, rel_err};

fn check(cfg: &BiGruConfig, batch: usize, steps: usize) {
    let dev = Device::Cpu;
    let vm = VarMap::new();
    let gru = BiGru::new(cfg, VarBuilder::from_varmap(&vm, DType::F32, &dev)).unwrap();
    let x = Var::from_tensor(&Tensor::randn(0f32, 1.0, (batch, steps, cfg.input_size), &dev).unwrap()).unwrap();
    let w_out = Tensor::randn(0f32, 1.0, (batch, steps, 2 * cfg.hidden_size), &dev).unwrap();
    let w_fin = Tensor::randn(0f32, 1.0, (2 * cfg.layers, batch, cfg.hidden_size), &dev).unwrap();
    let run = |fused: bool| {
        let out = gru.forward_with(x.as_tensor(), fused).unwrap();
        let loss = ((&out.output * &w_out).unwrap().sum_all().unwrap() + (&out.h_n * &w_fin).unwrap().sum_all().unwrap()).unwrap();
        (out, loss.backward().unwrap())
    };
    let (fused, g_fused) = run(true);
    let (reference, g_ref) = run(false);
    assert!(rel_err(&fused.output, &reference.output) < 1e-5, "output");
    assert!(rel_err(&fused.h_n, &reference.h_n) < 1e-5, "h_n");
    let mut vars: Vec<(String, Var)> = vm.data().lock().unwrap().iter().map(|(k, v)| (k.clone(), v.clone())).collect();
    vars.sort_by(|a, b| a.0.cmp(&b.0));
    assert_eq!(vars.len(), 8 * cfg.layers);
    vars.push(("input".into(), x));
    assert_same_grads(&vars, &g_fused, &g_ref, 1e-5);
}

#[test]
fn fused_recurrence_matches_the_reference_forward_and_backward() {
    check(&BiGruConfig { input_size: 5, hidden_size: 7, layers: 2 }, 3, 6);
}

#[test]
fn fused_recurrence_matches_the_reference_on_one_step_and_one_layer() {
    check(&BiGruConfig { input_size: 4, hidden_size: 3, layers: 1 }, 2, 1);
    check(&BiGruConfig { input_size: 9, hidden_size: 16, layers: 1 }, 5, 11);
}
