//! The DIAR networks: the β-VAE skill model (encoder, policy decoder, state decoder, state
//! prior), the transformer diffusion prior used as the VAE's auxiliary loss, the latent diffusion
//! U-Net denoiser, and the twin Q and V networks.

pub mod denoiser;
pub mod gaussian;
pub mod prior_transformer;
pub mod q;
pub mod skill;
pub mod value;

pub use denoiser::{Denoiser, DenoiserConfig};
pub use gaussian::DiagGaussian;
pub use prior_transformer::{PriorTransformer, PriorTransformerConfig};
pub use q::{QConfig, QNet, TwinQ};
pub use skill::{SkillConfig, SkillModel};
pub use value::{ValueConfig, ValueNet};
