//! Splitting a dataset's steps into trajectories.
//!
//! A trajectory is a maximal run of steps `start..=end` not cut in between. A terminal at step t
//! always cuts after t; a time-out at step t cuts after t only under
//! [`SplitMode::CutAtTimeouts`]. Observation `end + 1` (if any) belongs to the next trajectory;
//! the successor of the last step of a cut trajectory is therefore not in the data.

use std::ops::RangeInclusive;

use super::dataset::Dataset;

/// Where trajectories end.
///
/// The default is [`SplitMode::Continuous`], the LDCQ reference's treatment of maze2d: its
/// `get_dataset` ignores `timeouts` for maze2d and windows stride-1 segments across goal switches.
/// That is also what the data is: D4RL maze2d is one continuous trajectory of a point mass whose
/// `timeouts` only mark that the waypoint controller got a new navigation target (`terminals` are
/// all false), so a window across a switch shows real dynamics (D4RL's own generator also repeats
/// the observation once at each switch; windows keep that quirk, as LDCQ's did). Choose
/// [`SplitMode::CutAtTimeouts`] for datasets whose time-outs end real episodes (the environment
/// was reset), where a window across one would join two unrelated episodes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum SplitMode {
    /// Only terminals cut; windows run across time-outs (maze2d as LDCQ trains it).
    #[default]
    Continuous,
    /// Terminals and time-outs cut; no window crosses either.
    CutAtTimeouts,
}

impl SplitMode {
    /// Whether step `t`'s flags end its trajectory.
    pub fn cuts_after(self, terminal: bool, timeout: bool) -> bool {
        terminal || (timeout && self == Self::CutAtTimeouts)
    }
}

/// The trajectories of `data` under `mode`, in order, as inclusive step ranges that cover
/// 0..N exactly. The last trajectory ends at N−1 whether or not step N−1 is flagged.
pub fn trajectories(data: &Dataset, mode: SplitMode) -> Vec<RangeInclusive<usize>> {
    let n = data.len();
    let mut out = Vec::new();
    let mut start = 0;
    for (t, (&term, &tout)) in data.terminals().iter().zip(data.timeouts()).enumerate() {
        if mode.cuts_after(term, tout) || t + 1 == n {
            out.push(start..=t);
            start = t + 1;
        }
    }
    out
}
