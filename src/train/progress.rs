//! Progress events of a training run (the CLI draws progress bars; tests and benches ignore or
//! time them).

/// Receives progress events.
pub trait Progress {
    /// A stage begins: `total` steps, resuming at `start`.
    fn stage_start(&mut self, stage: &str, total: u64, start: u64);
    /// A step finished, with current metrics.
    fn step(&mut self, step: u64, metrics: &[(&str, f64)]);
    /// A free-form message.
    fn message(&mut self, msg: &str);
    /// The stage finished.
    fn stage_end(&mut self);
}

/// Ignores every event.
pub struct Silent;

impl Progress for Silent {
    fn stage_start(&mut self, _: &str, _: u64, _: u64) {}
    fn step(&mut self, _: u64, _: &[(&str, f64)]) {}
    fn message(&mut self, _: &str) {}
    fn stage_end(&mut self) {}
}
