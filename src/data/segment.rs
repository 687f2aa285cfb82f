//! H-step segments as index windows over a [`Dataset`] (no copies until a batch is gathered).
//!
//! Segment `t` (its start step) covers steps t..t+H:
//!
//! * states s_t … s_{t+H−1} and actions a_t … a_{t+H−1};
//! * return R = Σ_{j<H} γ^j (r_{t+j} + c) (rewards t … t+H−1, accumulated in f64), where c is the
//!   index's reward shift ([`SegmentIndex::with_reward_shift`]; 0 unless set, IQL's antmaze
//!   recipe uses −1);
//! * next state s_{t+H}: **exactly observation t+H**, the state after the window's last action
//!   (LDCQ used s_{t+H−1}, valvarl s_{t+H+1}; both are off by one);
//! * done: whether a terminal occurs in t..t+H. Terminals always end a trajectory, so a terminal can
//!   only be at the window's last step t+H−1; then the value target is R alone (no γ^H·V(s_{t+H})),
//!   and `next_state` holds s_{t+H−1} as a finite placeholder, since the true successor of a
//!   terminal step is not in the data.
//!
//! A start t is valid iff the window lies in one trajectory ([`super::trajectories`]) `start..=end`
//! and either t+H ≤ end (s_{t+H} is in the same trajectory; done = false) or step end is a terminal
//! and t+H−1 = end (done = true). Under [`SplitMode::CutAtTimeouts`] the last step of a timed-out
//! trajectory is thus never inside a window: its successor is unknown.

use candle_core::{Device, Tensor};

use super::dataset::Dataset;
use super::DataError;
use super::split::{SplitMode, trajectories};

/// The valid segment starts of a dataset for one horizon, discount and split mode.
#[derive(Clone)]
pub struct SegmentIndex<'a> {
    data: &'a Dataset,
    horizon: usize,
    gamma: f64,
    reward_shift: f64,
    mode: SplitMode,
    starts: Vec<usize>,
}

/// A gathered batch of B segments, as flat row-major f32 buffers ready for `Tensor::from_vec`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct SegmentBatch {
    /// Batch size B.
    pub batch: usize,
    /// Horizon H.
    pub horizon: usize,
    /// Observation width.
    pub obs_dim: usize,
    /// Action width.
    pub act_dim: usize,
    /// Start step t of each segment, (B,).
    pub starts: Vec<usize>,
    /// States s_t … s_{t+H−1}, (B, H, obs_dim).
    pub states: Vec<f32>,
    /// Actions a_t … a_{t+H−1}, (B, H, act_dim).
    pub actions: Vec<f32>,
    /// First state s_t, (B, obs_dim).
    pub s0: Vec<f32>,
    /// Discounted return Σ_{j<H} γ^j r_{t+j}, (B,).
    pub returns: Vec<f32>,
    /// Next state s_{t+H} (s_{t+H−1} as a placeholder where done), (B, obs_dim).
    pub next_state: Vec<f32>,
    /// 1.0 where a terminal ends the segment (do not bootstrap), else 0.0, (B,).
    pub done: Vec<f32>,
}

/// A [`SegmentBatch`] as candle tensors (f32), shapes as in the batch.
#[derive(Debug, Clone)]
pub struct SegmentTensors {
    /// (B, H, obs_dim).
    pub states: Tensor,
    /// (B, H, act_dim).
    pub actions: Tensor,
    /// (B, obs_dim).
    pub s0: Tensor,
    /// (B,).
    pub returns: Tensor,
    /// (B, obs_dim).
    pub next_state: Tensor,
    /// (B,).
    pub done: Tensor,
}

/// Parameters and counts only (the dataset and start list are large).
impl std::fmt::Debug for SegmentIndex<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SegmentIndex")
            .field("dataset", self.data)
            .field("horizon", &self.horizon)
            .field("gamma", &self.gamma)
            .field("reward_shift", &self.reward_shift)
            .field("mode", &self.mode)
            .field("segments", &self.starts.len())
            .finish()
    }
}

impl SegmentBatch {
    /// Copies the buffers into tensors on `device`.
    pub fn to_tensors(&self, device: &Device) -> candle_core::Result<SegmentTensors> {
        let (b, h) = (self.batch, self.horizon);
        Ok(SegmentTensors {
            states: Tensor::from_slice(&self.states, (b, h, self.obs_dim), device)?,
            actions: Tensor::from_slice(&self.actions, (b, h, self.act_dim), device)?,
            s0: Tensor::from_slice(&self.s0, (b, self.obs_dim), device)?,
            returns: Tensor::from_slice(&self.returns, b, device)?,
            next_state: Tensor::from_slice(&self.next_state, (b, self.obs_dim), device)?,
            done: Tensor::from_slice(&self.done, b, device)?,
        })
    }
}

impl<'a> SegmentIndex<'a> {
    /// Indexes every valid H-step segment of `data` (see the module docs), in increasing start
    /// order. `horizon` must be ≥ 1 and `gamma` finite in [0, 1] (LDCQ's default is 1.0).
    pub fn build(data: &'a Dataset, horizon: usize, gamma: f64, mode: SplitMode) -> Result<Self, DataError> {
        if horizon == 0 {
            return Err(DataError::InvalidParameter { name: "horizon".into(), reason: "must be at least 1".into() });
        }
        if !(gamma.is_finite() && (0.0..=1.0).contains(&gamma)) {
            return Err(DataError::InvalidParameter {
                name: "gamma".into(),
                reason: format!("{gamma} is not in [0, 1]"),
            });
        }
        let h = horizon;
        let mut starts = Vec::with_capacity(data.len().saturating_sub(h));
        for traj in trajectories(data, mode) {
            let (s, e) = (*traj.start(), *traj.end());
            // Windows whose next state s_{t+H} is still in the trajectory: t + H ≤ e.
            if e >= s + h {
                starts.extend(s..=e - h);
            }
            // The window ending exactly at a terminal step: t + H − 1 = e.
            if data.terminals()[e] && e + 1 >= s + h {
                starts.push(e + 1 - h);
            }
        }
        Ok(Self { data, horizon, gamma, reward_shift: 0.0, mode, starts })
    }

    /// The same index with every step's reward read as r + `shift` (a finite constant). The
    /// data are not touched: only [`Self::segment_return`] and gathered returns see the shift.
    pub fn with_reward_shift(mut self, shift: f64) -> Result<Self, DataError> {
        if !shift.is_finite() {
            return Err(DataError::InvalidParameter { name: "reward_shift".into(), reason: format!("{shift} is not finite") });
        }
        self.reward_shift = shift;
        Ok(self)
    }

    /// The constant added to every step's reward.
    pub fn reward_shift(&self) -> f64 {
        self.reward_shift
    }

    /// The indexed dataset.
    pub fn dataset(&self) -> &'a Dataset {
        self.data
    }

    /// Horizon H.
    pub fn horizon(&self) -> usize {
        self.horizon
    }

    /// Discount γ of the returns.
    pub fn gamma(&self) -> f64 {
        self.gamma
    }

    /// The split mode the index was built with.
    pub fn mode(&self) -> SplitMode {
        self.mode
    }

    /// Number of segments.
    pub fn len(&self) -> usize {
        self.starts.len()
    }

    /// Whether no segment fits (every trajectory is shorter than H + 1 steps).
    pub fn is_empty(&self) -> bool {
        self.starts.is_empty()
    }

    /// Start step t of every segment, increasing; segment id `i` starts at `starts()[i]`.
    pub fn starts(&self) -> &[usize] {
        &self.starts
    }

    /// Start step of segment `id`.
    pub fn start(&self, id: usize) -> Option<usize> {
        self.starts.get(id).copied()
    }

    /// States s_t … s_{t+H−1} of segment `id`, a (H, obs_dim) view into the dataset.
    pub fn states(&self, id: usize) -> Option<&'a [f32]> {
        self.data.observation_rows(self.start(id)?, self.horizon)
    }

    /// Actions a_t … a_{t+H−1} of segment `id`, a (H, act_dim) view into the dataset.
    pub fn actions(&self, id: usize) -> Option<&'a [f32]> {
        self.data.action_rows(self.start(id)?, self.horizon)
    }

    /// Whether segment `id` ends at a terminal (its value target must not bootstrap).
    pub fn done(&self, id: usize) -> Option<bool> {
        let t = self.start(id)?;
        self.data.terminals().get(t + self.horizon - 1).copied()
    }

    /// Step of segment `id`'s next state: t+H, or `None` when the segment is done (or `id` is out
    /// of range).
    pub fn next_index(&self, id: usize) -> Option<usize> {
        let t = self.start(id)?;
        (!self.done(id)?).then_some(t + self.horizon)
    }

    /// Next state of segment `id`, (obs_dim,): observation t+H, or the placeholder observation
    /// t+H−1 when the segment is done.
    pub fn next_state(&self, id: usize) -> Option<&'a [f32]> {
        let t = self.start(id)?;
        let step = self.next_index(id).unwrap_or(t + self.horizon - 1);
        self.data.observation(step)
    }

    /// Discounted return Σ_{j<H} γ^j (r_{t+j} + shift) of segment `id`.
    pub fn segment_return(&self, id: usize) -> Option<f32> {
        let t = self.start(id)?;
        let rewards = self.data.rewards().get(t..t + self.horizon)?;
        Some(self.discounted(rewards.iter().copied()))
    }

    /// The return of a segment whose rewards are all 0: the shift's part of every return,
    /// Σ_{j<H} γ^j·shift (0 without a shift). A return above it had some reward.
    pub fn shift_return(&self) -> f32 {
        self.discounted(std::iter::repeat_n(0.0, self.horizon))
    }

    /// Σ_j γ^j (r_j + shift) over `rewards`, accumulated in f64 (one order of operations for
    /// [`Self::segment_return`] and [`Self::shift_return`], so an all-zero window equals the latter exactly).
    fn discounted(&self, rewards: impl Iterator<Item = f32>) -> f32 {
        let (mut acc, mut discount) = (0.0f64, 1.0f64);
        for r in rewards {
            acc += discount * (r as f64 + self.reward_shift);
            discount *= self.gamma;
        }
        acc as f32
    }

    /// Number of segments that end at a terminal.
    pub fn num_done(&self) -> usize {
        (0..self.len()).filter(|&i| self.done(i) == Some(true)).count()
    }

    /// Gathers segments `ids` (each < [`Self::len`]) into a new batch.
    pub fn gather(&self, ids: &[usize]) -> Result<SegmentBatch, DataError> {
        let mut batch = SegmentBatch::default();
        self.gather_into(ids, &mut batch)?;
        Ok(batch)
    }

    /// Gathers segments `ids` into `out`, reusing its buffers. An out-of-range id fails before
    /// `out` is touched.
    pub fn gather_into(&self, ids: &[usize], out: &mut SegmentBatch) -> Result<(), DataError> {
        if let Some(&id) = ids.iter().find(|&&id| id >= self.len()) {
            return Err(DataError::SegmentOutOfRange { id, len: self.len() });
        }
        let (h, od, ad) = (self.horizon, self.data.obs_dim(), self.data.act_dim());
        let b = ids.len();
        out.batch = b;
        out.horizon = h;
        out.obs_dim = od;
        out.act_dim = ad;
        for buf in
            [&mut out.states, &mut out.actions, &mut out.s0, &mut out.returns, &mut out.next_state, &mut out.done]
        {
            buf.clear();
        }
        out.starts.clear();
        out.states.reserve(b * h * od);
        out.actions.reserve(b * h * ad);
        out.s0.reserve(b * od);
        out.next_state.reserve(b * od);
        out.returns.reserve(b);
        out.done.reserve(b);
        out.starts.reserve(b);
        for &id in ids {
            // Every id was checked above and every valid start has its window, its next state and
            // its rewards in the dataset, so these are all `Some`.
            let (Some(t), Some(states), Some(actions), Some(next), Some(ret), Some(done)) = (
                self.start(id),
                self.states(id),
                self.actions(id),
                self.next_state(id),
                self.segment_return(id),
                self.done(id),
            ) else {
                return Err(DataError::SegmentOutOfRange { id, len: self.len() });
            };
            out.starts.push(t);
            out.states.extend_from_slice(states);
            out.actions.extend_from_slice(actions);
            out.s0.extend_from_slice(&states[..od]);
            out.next_state.extend_from_slice(next);
            out.returns.push(ret);
            out.done.push(if done { 1.0 } else { 0.0 });
        }
        Ok(())
    }
}
