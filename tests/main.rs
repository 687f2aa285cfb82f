//! The workspace's test binary (one binary, many modules).
//!
//! * `golden`: numeric parity of the core math against the float64 numpy reference
//!   (`fixtures/gen_fixtures.py` → `fixtures/reference.json`).
//! * `models`: shapes, seeded determinism, every parameter trains, classifier-free guidance.
//! * `sampler`: batching invariance and seeded determinism of latent sampling.
//! * `bundle`: save → load round trip and each corrupt-bundle error.
//! * `baseline`: the action-level bundle kind, IQL and TD3+BC on tiny data, served over gRPC.
//! * `q_ascent`: the Q-guided candidate refinement option.
//! * `ranker`: how a plan picks its latent (min(Q1, Q2) or V of the predicted end state).
//! * `fused`: the fused CPU planner path against the candle networks.
//! * `resume`: episode snapshots (what a resume token carries) continue episodes exactly.

mod common;

mod baseline;
mod bundle;
mod data;
mod decisions;
mod fused;
mod golden;
mod grpc;
mod models;
mod np_parity;
mod planner;
mod q_ascent;
mod ranker;
mod resume;
mod sampler;
mod train;
