//! Recording a network's parameters and initialising them from a seed.
//!
//! candle's CPU RNG cannot be seeded, so [`seeded_parameters`] re-creates a network's parameters
//! with the initialisation each layer asked for (its `Init` hint), drawn from a ChaCha stream
//! keyed by the seed and the parameter's name — independent of construction order.

use std::collections::{BTreeMap, HashMap};
use std::sync::{Arc, Mutex};

use candle_core::{DType, Device, Result, Shape, Tensor};
use candle_nn::init::NormalOrUniform;
use candle_nn::var_builder::SimpleBackend;
use candle_nn::{Init, VarBuilder, VarMap};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal, Uniform};

/// A parameter requested by a network under construction.
#[derive(Debug, Clone)]
pub struct ParamSpec {
    /// Shape the network asked for.
    pub shape: Vec<usize>,
    /// Initialisation hint.
    pub init: Init,
}

#[derive(Clone, Default)]
struct Recorder(Arc<Mutex<BTreeMap<String, ParamSpec>>>);

impl SimpleBackend for Recorder {
    fn get(&self, s: Shape, name: &str, h: Init, dtype: DType, dev: &Device) -> Result<Tensor> {
        let spec = ParamSpec { shape: s.dims().to_vec(), init: h };
        self.0.lock().expect("recorder lock poisoned. This is a bug.").insert(name.to_string(), spec);
        // A zero scalar broadcast to the shape: recording allocates nothing, so a manifest asking
        // for absurd sizes is refused by the weight-file check instead of aborting the process.
        Tensor::zeros((), dtype, dev)?.broadcast_as(s)
    }

    fn get_unchecked(&self, name: &str, _dtype: DType, _dev: &Device) -> Result<Tensor> {
        candle_core::bail!("parameter `{name}` requested without a shape")
    }

    fn contains_tensor(&self, _name: &str) -> bool {
        true
    }
}

/// Builds a network on (broadcast, unallocated) zero tensors and returns every parameter it requested, by full name.
pub fn record_parameters<T>(
    build: impl FnOnce(VarBuilder) -> Result<T>,
) -> Result<BTreeMap<String, ParamSpec>> {
    let rec = Recorder::default();
    let vb = VarBuilder::from_backend(Box::new(rec.clone()), DType::F32, Device::Cpu);
    build(vb)?;
    let map = rec.0.lock().expect("recorder lock poisoned. This is a bug.").clone();
    Ok(map)
}

fn stream(seed: u64, name: &str) -> ChaCha8Rng {
    // FNV-1a of the name, mixed with the seed: a stable per-parameter stream.
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in name.bytes() {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    ChaCha8Rng::seed_from_u64(h ^ seed.rotate_left(17))
}

/// Draws one parameter according to its init hint.
pub fn init_tensor(spec: &ParamSpec, name: &str, seed: u64, device: &Device) -> Result<Tensor> {
    let shape = Shape::from_dims(&spec.shape);
    let n = shape.elem_count();
    let mut rng = stream(seed, name);
    let uniform = |lo: f64, up: f64, rng: &mut ChaCha8Rng| -> Vec<f32> {
        if up <= lo {
            return vec![lo as f32; n];
        }
        let d = Uniform::new(lo, up).expect("lo < up checked above. This is a bug.");
        (0..n).map(|_| d.sample(rng) as f32).collect()
    };
    let normal = |mean: f64, std: f64, rng: &mut ChaCha8Rng| -> Vec<f32> {
        let d = Normal::new(mean, std.max(0.0)).expect("std is non-negative. This is a bug.");
        (0..n).map(|_| d.sample(rng) as f32).collect()
    };
    let data = match spec.init {
        Init::Const(c) => vec![c as f32; n],
        Init::Uniform { lo, up } => uniform(lo, up, &mut rng),
        Init::Randn { mean, stdev } => normal(mean, stdev, &mut rng),
        Init::Kaiming { dist, fan, non_linearity } => {
            let std = non_linearity.gain() / (fan.for_shape(&shape).max(1) as f64).sqrt();
            match dist {
                NormalOrUniform::Uniform => {
                    let b = 3f64.sqrt() * std;
                    uniform(-b, b, &mut rng)
                }
                NormalOrUniform::Normal => normal(0.0, std, &mut rng),
            }
        }
    };
    Tensor::from_vec(data, shape, device)
}

/// Initial parameters for the network `build` constructs, reproducible from `seed`.
pub fn seeded_parameters<T>(
    build: impl FnOnce(VarBuilder) -> Result<T>,
    seed: u64,
    device: &Device,
) -> Result<HashMap<String, Tensor>> {
    record_parameters(build)?
        .iter()
        .map(|(name, spec)| Ok((name.clone(), init_tensor(spec, name, seed, device)?)))
        .collect()
}

/// Overwrites every variable of `varmap` with its seeded initial value (call after building the
/// network on `varmap`'s builder with the same `build`).
pub fn reseed_varmap<T>(
    varmap: &VarMap,
    build: impl FnOnce(VarBuilder) -> Result<T>,
    seed: u64,
) -> Result<()> {
    let specs = record_parameters(build)?;
    let vars = varmap.data().lock().expect("varmap lock poisoned. This is a bug.");
    for (name, var) in vars.iter() {
        let spec = specs
            .get(name)
            .ok_or_else(|| candle_core::Error::Msg(format!("variable `{name}` not built by the network")))?;
        var.set(&init_tensor(spec, name, seed, var.device())?)?;
    }
    Ok(())
}

/// Snapshot of a varmap's tensors by name (detached copies).
pub fn varmap_tensors(varmap: &VarMap) -> HashMap<String, Tensor> {
    let vars = varmap.data().lock().expect("varmap lock poisoned. This is a bug.");
    vars.iter().map(|(k, v)| (k.clone(), v.as_tensor().detach())).collect()
}
