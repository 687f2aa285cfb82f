//! Re-plan lanes: how many workers may run re-plans (and stateless plans) at once.
//!
//! A re-plan takes tens of milliseconds and, with the compute threads, can use every core; a step
//! that only executes its plan takes well under a millisecond. With fewer lanes than workers, a
//! worker is always left to decide those cheap steps while the others re-plan, so they never
//! queue behind a re-plan. Lanes go to the workers in the order they asked (a worker that keeps
//! re-planning cannot starve another one holding re-plans), and a worker with nothing to plan
//! leaves the line.

use std::collections::VecDeque;
use std::sync::Mutex;

use crate::episodes::lock;

/// The lanes shared by the workers of one pool.
#[derive(Debug)]
pub(super) struct Lanes {
    state: Mutex<State>,
}

#[derive(Debug)]
struct State {
    /// Lanes not held.
    free: usize,
    /// Workers waiting for a lane, longest first.
    waiting: VecDeque<usize>,
}

/// A held lane, given back on drop.
#[derive(Debug)]
pub(super) struct Lane<'a> {
    lanes: &'a Lanes,
}

impl Lanes {
    /// `n` lanes (at least 1).
    pub(super) fn new(n: usize) -> Self {
        Self { state: Mutex::new(State { free: n.max(1), waiting: VecDeque::new() }) }
    }

    /// A lane for worker `worker` if one is free for it (no worker that asked earlier is still
    /// waiting for it); else `worker` joins the line (once) and gets `None`: it asks again later.
    pub(super) fn try_take(&self, worker: usize) -> Option<Lane<'_>> {
        let mut s = lock(&self.state);
        let place = match s.waiting.iter().position(|&w| w == worker) {
            Some(p) => p,
            None => {
                s.waiting.push_back(worker);
                s.waiting.len() - 1
            }
        };
        if place >= s.free {
            return None;
        }
        s.waiting.remove(place);
        s.free -= 1;
        Some(Lane { lanes: self })
    }

    /// Worker `worker` has nothing to plan any more: out of the line.
    pub(super) fn leave(&self, worker: usize) {
        lock(&self.state).waiting.retain(|&w| w != worker);
    }
}

impl Drop for Lane<'_> {
    fn drop(&mut self) {
        lock(&self.lanes.state).free += 1;
    }
}

#[cfg(test)]
mod tests {
    use super::Lanes;

    #[test]
    fn lanes_are_bounded_and_go_in_the_order_asked() {
        let lanes = Lanes::new(1);
        let a = lanes.try_take(0).expect("a free lane");
        assert!(lanes.try_take(1).is_none(), "the only lane is held");
        assert!(lanes.try_take(2).is_none());
        drop(a);
        assert!(lanes.try_take(0).is_none(), "workers 1 and 2 asked first");
        assert!(lanes.try_take(2).is_none(), "worker 1 is ahead of 2");
        let b = lanes.try_take(1).expect("worker 1's turn");
        drop(b);
        lanes.leave(2);
        assert!(lanes.try_take(0).is_some(), "worker 2 left the line: worker 0's turn");
    }

    #[test]
    fn several_lanes_are_held_at_once() {
        let lanes = Lanes::new(2);
        let (a, b) = (lanes.try_take(0), lanes.try_take(1));
        assert!(a.is_some() && b.is_some());
        assert!(lanes.try_take(2).is_none());
        drop(a);
        assert!(lanes.try_take(2).is_some());
        assert!(Lanes::new(0).try_take(0).is_some(), "at least one lane");
    }
}
