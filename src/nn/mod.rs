//! Building blocks shared by the networks: an autograd-safe LayerNorm, configurable MLP stacks,
//! a PyTorch-compatible multi-layer bidirectional GRU, sinusoidal time embeddings and seeded
//! weight initialisation.

pub mod activation;
pub mod bias_act;
pub mod bigru;
pub mod fastmath;
pub mod gelu;
pub mod gru;
pub mod init;
pub mod kernel;
pub mod linear;
pub mod mlp;
pub mod norm;
pub mod norm_op;
#[cfg(test)]
mod test_util;
pub mod time_embedding;

pub use activation::Activation;
pub use bigru::{BiGru, BiGruConfig};
pub use linear::{Linear, linear};
pub use mlp::{Mlp, MlpConfig};
pub use norm::LayerNorm;
pub use time_embedding::sinusoidal_embedding;
