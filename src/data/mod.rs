//! The offline-RL data pipeline: datasets, trajectory splitting, H-step segments, statistics.
//!
//! ```text
//! D4RL .hdf5 ──read_d4rl──▶ Dataset ──SegmentIndex::build(H, γ, SplitMode)──▶ SegmentIndex
//!                             │                                                 │ gather(ids)
//!                             └──Statistics::compute                            ▼
//!                                                                           SegmentBatch
//! ```
//!
//! * [`Dataset`]: N steps of (s_t, a_t, r_t, terminal_t, timeout_t), row-major f32, validated.
//! * [`SplitMode`]: whether time-outs end trajectories (terminals always do). The default,
//!   [`SplitMode::Continuous`], windows maze2d across goal switches as LDCQ did.
//! * [`SegmentIndex`]: the valid segment starts t, with views of s_{t..t+H} and a_{t..t+H}, the
//!   return Σ_{j<H} γ^j r_{t+j}, the next state s_{t+H} (exactly observation t+H) and the done flag;
//!   [`SegmentIndex::gather`] fills a [`SegmentBatch`] of flat buffers for `Tensor::from_vec`.
//! * [`Statistics`]: per-dimension mean/std of observations and actions.
//! * [`d4rl`] (feature `hdf5`): [`d4rl::read_d4rl`] and [`d4rl::write_d4rl`].

#[cfg(feature = "hdf5")]
pub mod d4rl;
mod dataset;
mod segment;
mod split;
mod stats;

pub use dataset::{Dataset, KEY_ACTIONS, KEY_GOALS, KEY_OBSERVATIONS, KEY_REWARDS, KEY_TERMINALS, KEY_TIMEOUTS};
/// The error type of D4RL-format data, shared with the `diar-d4rl` reader.
pub use diar_d4rl::DataError;
pub use segment::{SegmentBatch, SegmentIndex, SegmentTensors};
pub use split::{SplitMode, trajectories};
pub use stats::{STD_FLOOR, Statistics};
