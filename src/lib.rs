//! # diar — Diffusion-model-guided Implicit Q-learning with Adaptive Revaluation
//!
//! The core crate of the DIAR reference implementation: the networks, the latent diffusion
//! schedule and samplers, and model bundles. It is synchronous, device-agnostic and knows nothing
//! of networking.
//!
//! DIAR trains in three stages (Park et al., ICLR 2025):
//! 1. a β-VAE skill model over H-step state/action segments ([`models::SkillModel`]), with a
//!    auxiliary transformer denoiser as loss L4 ([`models::AuxDenoiser`]);
//! 2. a latent diffusion model μψ(z | s) predicting z_0 ([`models::Denoiser`], [`diffusion`]);
//! 3. twin Q networks and a V network ([`models::TwinQ`], [`models::ValueNet`]).
//!
//! A [`bundle::Bundle`] holds all trained networks with their manifest and is what the planner and
//! the server load.

#![warn(missing_docs)]

pub mod bundle;
pub mod data;
pub mod device;
pub mod diffusion;
pub mod error;
pub mod fused;
pub mod models;
pub mod nn;
pub mod planner;
#[cfg(feature = "train")]
pub mod train;

pub use bundle::{Bundle, Manifest};
pub use device::DeviceChoice;
pub use error::{BundleError, Error, Result};
