//! The gRPC policy server end to end: each test starts `diar_server` in-process on
//! `127.0.0.1:0` over a tiny random bundle written to a temp dir, and talks to it with the
//! generated tonic client. Loopback only; every wait is bounded.
//!
//! * `rpc`: every PolicyService RPC, reflection, coalescing, step replays.
//! * `errors`: each error code (INVALID_ARGUMENT naming the field, NOT_FOUND,
//!   RESOURCE_EXHAUSTED, DEADLINE_EXCEEDED, FAILED_PRECONDITION, UNAUTHENTICATED) and cancellation.
//! * `stream`: StreamEpisode (start, attach, half-close, dropped stream, errors).
//! * `lifecycle`: health transitions, idle TTL, graceful shutdown, startup failure.
//! * `reload`: ReloadModels under traffic with a new and a corrupt bundle.
//! * `metrics`: `/metrics` after traffic.
//! * `faults`: vanished clients, abandoned episodes, corrupt reloads under load, a full queue, a
//!   deadline shorter than a re-plan (SIGTERM against the binary: `server/tests/sigterm.rs`).
//! * `fuzz`: property tests of request validation and bundle parsing (`PROPTEST_CASES`).
//! * `security`: tokens on every RPC, TLS, loopback default, message size limits.
//! * `shapes`: the AntMaze-shaped fixture bundle (29 in, 8 out, H = 20) on every transport.

pub(crate) mod harness;

mod errors;
mod faults;
mod fuzz;
mod lifecycle;
mod metrics;
mod reload;
mod rpc;
mod security;
mod shapes;
mod stream;
