//! Seeded noise for the samplers.
//!
//! candle's CPU RNG cannot be seeded, so all sampling noise is drawn here, one independent stream
//! per conditioning state: the latents drawn for a state depend only on that state's stream, never
//! on which other states share the batch.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

/// A source of standard-normal f32 noise.
pub trait NoiseSource {
    /// Fills `out` with independent N(0, 1) draws.
    fn fill_standard_normal(&mut self, out: &mut [f32]);
}

/// ChaCha8-based noise stream, reproducible from its seed on every platform.
#[derive(Debug, Clone)]
pub struct SeededNoise {
    rng: ChaCha8Rng,
}

impl SeededNoise {
    /// A stream from a 64-bit seed.
    pub fn new(seed: u64) -> Self {
        Self { rng: ChaCha8Rng::seed_from_u64(seed) }
    }

    /// Derives an independent stream from this one (e.g. one per plan).
    pub fn fork(&mut self) -> Self {
        Self { rng: ChaCha8Rng::from_rng(&mut self.rng) }
    }

    /// Access to the underlying RNG (for non-Gaussian draws).
    pub fn rng(&mut self) -> &mut ChaCha8Rng {
        &mut self.rng
    }

    /// Where the stream stands: enough to continue it exactly ([`SeededNoise::from_state`]).
    pub fn state(&self) -> NoiseState {
        NoiseState { key: self.rng.get_seed(), stream: self.rng.get_stream(), word_pos: self.rng.get_word_pos() }
    }

    /// The stream at `state`: it draws what the stream `state` was taken from would have drawn next.
    pub fn from_state(state: &NoiseState) -> Self {
        let mut rng = ChaCha8Rng::from_seed(state.key);
        rng.set_stream(state.stream);
        rng.set_word_pos(state.word_pos);
        Self { rng }
    }
}

/// The position of a [`SeededNoise`] stream: its ChaCha8 key, stream id and the index of the next
/// 32-bit word it hands out (a value, so it can be stored and a stream continued elsewhere).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct NoiseState {
    /// The 256-bit ChaCha key (derived from the 64-bit seed, or from the parent stream of a fork).
    pub key: [u8; 32],
    /// The ChaCha stream id.
    pub stream: u64,
    /// Index of the next 32-bit word (only the low 68 bits are used).
    pub word_pos: u128,
}

impl NoiseSource for SeededNoise {
    fn fill_standard_normal(&mut self, out: &mut [f32]) {
        for v in out {
            *v = StandardNormal.sample(&mut self.rng);
        }
    }
}

/// Replays a fixed sequence of values (tests and fixtures). Panics when exhausted.
#[derive(Debug, Clone)]
pub struct ReplayNoise {
    values: Vec<f32>,
    pos: usize,
}

impl ReplayNoise {
    /// Replays `values` in order.
    pub fn new(values: Vec<f32>) -> Self {
        Self { values, pos: 0 }
    }
}

impl NoiseSource for ReplayNoise {
    fn fill_standard_normal(&mut self, out: &mut [f32]) {
        let end = self.pos + out.len();
        out.copy_from_slice(&self.values[self.pos..end]);
        self.pos = end;
    }
}
