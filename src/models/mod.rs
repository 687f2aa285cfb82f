//! The DIAR networks, each with one name used the same way in code, manifests, docs and metrics:
//! - the **skill model** ([`SkillModel`], β-VAE): encoder q(z | s, a), policy decoder π(a | s, z),
//!   state decoder f(s_{t+H} | s_t, z) and **state prior** p(z | s_t);
//! - the **latent denoiser** μψ(z | s) ([`Denoiser`], a U-Net; stage 2, used for planning);
//! - the **auxiliary denoiser** ([`AuxDenoiser`], a small transformer trained with the VAE as its
//!   loss L4; training only);
//! - the twin **Q** and **V** networks;
//! - the action-level **actor** π(a | s) of the baselines ([`Actor`]; its Q and V are the same
//!   [`TwinQ`] and [`ValueNet`] with the action in the latent's place).

pub mod actor;
pub mod aux_denoiser;
pub mod denoiser;
pub mod gaussian;
pub mod q;
pub mod skill;
pub mod value;

pub use actor::{Actor, ActorConfig};
pub use aux_denoiser::{AuxDenoiser, AuxDenoiserConfig};
pub use denoiser::{Denoiser, DenoiserConfig};
pub use gaussian::DiagGaussian;
pub use q::{QConfig, QNet, TwinQ};
pub use skill::{SkillConfig, SkillModel};
pub use value::{ValueConfig, ValueNet};
