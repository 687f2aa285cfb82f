//! # diar-client — typed async client of the DIAR policy server
//!
//! The messages and client stubs of `proto/diar/v1/policy.proto` come from the `diar-proto` crate
//! (feature `client` only), re-exported as [`pb`]; it does not depend on the `diar` core crate or
//! on `diar-server`.
//!
//! ```no_run
//! # async fn demo() -> Result<(), diar_client::ClientError> {
//! use diar_client::{ClientConfig, DiarClient, pb};
//!
//! let client = DiarClient::connect_lazy("127.0.0.1:50051", ClientConfig::default())?;
//! client.wait_for_serving(std::time::Duration::from_secs(30)).await?;
//! let mut ep = client.episode(pb::StartEpisodeRequest { seed: Some(0), ..Default::default() }).await?;
//! let r = ep.act(&[0.1, 0.2, 0.0, 0.0]).await?;
//! println!("action {:?}, replanned {}", r.action, r.replanned);
//! let summary = ep.end().await?;
//! # let _ = summary; Ok(()) }
//! ```
//!
//! * **Deadlines**: each attempt of a call carries [`ClientConfig::deadline`] (or the call's own).
//! * **Retries**: UNAVAILABLE is retried up to [`ClientConfig::retries`] times with exponential
//!   backoff and jitter; RESOURCE_EXHAUSTED at most [`ClientConfig::resource_exhausted_retries`]
//!   times, with a 4× longer backoff. Session steps carry their step index, so a retried step is
//!   answered from the server's replay slot, never decided twice. Streams are not retried.
//! * **Errors**: [`ClientError`], one variant per status code the server uses.
//!
//! Modules: [`DiarClient`] (connection, one method per RPC) and its retry policy; the episode
//! handles [`Episode`] (unary), [`StreamSession`] (StreamEpisode) and [`BatchEpisodes`]
//! (ActBatch); [`ClientConfig`]; and the CLI's subcommands as a library: [`bench`], [`replay`]
//! (over [`dataset`]), with [`stats`] and [`json`].

#![warn(missing_docs)]

mod batch;
pub mod bench;
mod client;
mod config;
pub mod dataset;
mod episode;
pub mod error;
pub mod json;
pub mod replay;
mod retry;
pub mod stats;
mod stream;

pub use batch::BatchEpisodes;
pub use client::{DiarClient, normalize_target};
pub use config::ClientConfig;
/// Types and client stubs of `proto/diar/v1/policy.proto` (package `diar.v1`), from `diar-proto`.
pub use diar_proto::v1 as pb;
pub use episode::Episode;
pub use error::ClientError;
pub use stream::StreamSession;

/// Result alias.
pub type Result<T, E = ClientError> = std::result::Result<T, E>;

/// Short name of a replan reason (`none`, `start`, `horizon`, `revaluation`).
pub fn reason_name(reason: i32) -> &'static str {
    match pb::ReplanReason::try_from(reason) {
        Ok(pb::ReplanReason::None) => "none",
        Ok(pb::ReplanReason::Start) => "start",
        Ok(pb::ReplanReason::Horizon) => "horizon",
        Ok(pb::ReplanReason::Revaluation) => "revaluation",
        Err(_) => "unknown",
    }
}
