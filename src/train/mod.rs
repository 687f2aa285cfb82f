//! Training: the paper's three stages, each resumable, producing a servable bundle.
//!
//! 1. [`vae`] — β-VAE skill model + auxiliary transformer denoiser (Algorithm 3);
//! 2. [`denoiser`] — the latent denoiser μψ on encoded segments (Algorithm 4; stage `diffusion`);
//! 3. [`qv`] — twin Q and V with a prioritised replay buffer (Algorithm 1).
//!
//! [`baseline`] trains the action-level baselines (IQL, TD3+BC) on the same data, with the same
//! stage loop and stage-3 pieces, into the action bundle kind.
//!
//! [`train`] runs the requested stages into a run directory (layout in [`run_dir`]), each stage
//! in the one loop of [`stage`] (resume, evaluation, best weights, logs, checkpoints). Every
//! stage saves its weights under `OUT/weights/` and rewrites `OUT/bundle/`, so a finished run is
//! directly servable. Networks of stages not trained yet are seeded-random and the manifest's
//! provenance says which stages are complete.
//!
//! Shared pieces: [`config`] (every hyper-parameter, presets, checks), [`split`] (training and
//! validation segments), [`random`] (seeded draws), [`batch`] (batch tensors), [`encode`]
//! (segments → latents), [`advantage`] (stage 2's optional weights), [`losses`], [`adam`], [`ema`] (weight averages), [`per`],
//! [`checkpoint`] (tensor files and resumable state), [`progress`] (events), `export` (the
//! bundle), `plot` (loss curves); [`from_bundle`] seeds a run's earlier stages from a bundle.

pub mod adam;
pub mod advantage;
pub mod baseline;
pub mod batch;
pub mod checkpoint;
pub mod config;
pub mod denoiser;
pub mod ema;
pub mod encode;
mod export;
pub mod from_bundle;
pub mod losses;
pub mod per;
mod pipeline;
#[cfg(feature = "plot")]
pub mod plot;
pub mod progress;
pub mod qv;
pub mod random;
pub mod run_dir;
pub mod split;
pub mod stage;
pub mod vae;

pub use baseline::train_baseline;
pub use config::TrainConfig;
pub use pipeline::{StageOutcome, Stages, TrainOptions, train};
pub use progress::{Progress, Silent};
