//! The in-memory offline dataset.

use diar_d4rl::DataError;
pub use diar_d4rl::{KEY_ACTIONS, KEY_GOALS, KEY_OBSERVATIONS, KEY_REWARDS, KEY_TERMINALS, KEY_TIMEOUTS};

/// An offline dataset of N steps, in D4RL's layout: step t is (s_t, a_t, r_t, terminal_t,
/// timeout_t), where r_t is the reward for taking a_t in s_t.
///
/// * `terminals[t]`: the episode ended in an absorbing state after a_t. Observation t+1, if present,
///   belongs to the next episode; a value target through step t must not bootstrap.
/// * `timeouts[t]`: the episode was truncated after step t (D4RL maze2d: the navigation goal was
///   switched, the trajectory itself goes on). Whether this cuts a trajectory is the caller's
///   choice ([`super::SplitMode`]).
///
/// Arrays are row-major f32 (`observations` is (N, obs_dim), `actions` (N, act_dim), optional
/// `goals` (N, goal_dim)); every value is finite. Units are the environment's own.
#[derive(Clone, PartialEq)]
pub struct Dataset {
    obs_dim: usize,
    act_dim: usize,
    observations: Vec<f32>,
    actions: Vec<f32>,
    rewards: Vec<f32>,
    terminals: Vec<bool>,
    timeouts: Vec<bool>,
    goals: Option<(usize, Vec<f32>)>,
}

/// Shapes only: a dataset holds millions of values.
impl std::fmt::Debug for Dataset {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Dataset")
            .field("len", &self.len())
            .field("obs_dim", &self.obs_dim)
            .field("act_dim", &self.act_dim)
            .field("goal_dim", &self.goal_dim())
            .field("terminals", &self.terminals.iter().filter(|&&t| t).count())
            .field("timeouts", &self.timeouts.iter().filter(|&&t| t).count())
            .finish()
    }
}

/// Rows of a flat (rows, width) buffer, or the error naming `key`.
fn rows(key: &str, len: usize, width: usize) -> Result<usize, DataError> {
    if width == 0 {
        return Err(DataError::ZeroWidth { key: key.into() });
    }
    if !len.is_multiple_of(width) {
        return Err(DataError::Ragged { key: key.into(), len, width });
    }
    Ok(len / width)
}

/// Fails on the first non-finite value of a (rows, width) buffer.
fn check_finite(key: &str, values: &[f32], width: usize) -> Result<(), DataError> {
    match values.iter().position(|v| !v.is_finite()) {
        None => Ok(()),
        Some(i) => Err(DataError::NonFinite {
            key: key.into(),
            row: i / width.max(1),
            col: i % width.max(1),
            value: values[i] as f64,
        }),
    }
}

fn check_len(key: &str, n: usize, found: usize) -> Result<(), DataError> {
    if found != n {
        return Err(DataError::LengthMismatch { key: key.into(), expected: n, found });
    }
    Ok(())
}

impl Dataset {
    /// Builds a dataset from flat row-major buffers: `observations` (N·obs_dim), `actions`
    /// (N·act_dim), `rewards`, `terminals`, `timeouts` (N each).
    ///
    /// Fails, naming the key, if a width is 0, a buffer does not form whole rows, N is 0, a buffer
    /// has a different N than `observations`, or a value is NaN/±∞.
    pub fn new(
        obs_dim: usize,
        observations: Vec<f32>,
        act_dim: usize,
        actions: Vec<f32>,
        rewards: Vec<f32>,
        terminals: Vec<bool>,
        timeouts: Vec<bool>,
    ) -> Result<Self, DataError> {
        let n = rows(KEY_OBSERVATIONS, observations.len(), obs_dim)?;
        if n == 0 {
            return Err(DataError::Empty { key: KEY_OBSERVATIONS.into() });
        }
        check_len(KEY_ACTIONS, n, rows(KEY_ACTIONS, actions.len(), act_dim)?)?;
        check_len(KEY_REWARDS, n, rewards.len())?;
        check_len(KEY_TERMINALS, n, terminals.len())?;
        check_len(KEY_TIMEOUTS, n, timeouts.len())?;
        check_finite(KEY_OBSERVATIONS, &observations, obs_dim)?;
        check_finite(KEY_ACTIONS, &actions, act_dim)?;
        check_finite(KEY_REWARDS, &rewards, 1)?;
        Ok(Self { obs_dim, act_dim, observations, actions, rewards, terminals, timeouts, goals: None })
    }

    /// Attaches per-step goals, (N, goal_dim) row-major, validated like the other arrays under the
    /// key `infos/goal`.
    pub fn with_goals(mut self, goal_dim: usize, goals: Vec<f32>) -> Result<Self, DataError> {
        let n = rows(KEY_GOALS, goals.len(), goal_dim)?;
        check_len(KEY_GOALS, self.len(), n)?;
        check_finite(KEY_GOALS, &goals, goal_dim)?;
        self.goals = Some((goal_dim, goals));
        Ok(self)
    }

    /// Number of steps N (≥ 1).
    pub fn len(&self) -> usize {
        self.rewards.len()
    }

    /// Always false: a dataset holds at least one step.
    pub fn is_empty(&self) -> bool {
        self.rewards.is_empty()
    }

    /// Observation width.
    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }

    /// Action width.
    pub fn act_dim(&self) -> usize {
        self.act_dim
    }

    /// Goal width, if the dataset has goals.
    pub fn goal_dim(&self) -> Option<usize> {
        self.goals.as_ref().map(|(d, _)| *d)
    }

    /// All observations, (N, obs_dim) row-major.
    pub fn observations(&self) -> &[f32] {
        &self.observations
    }

    /// All actions, (N, act_dim) row-major.
    pub fn actions(&self) -> &[f32] {
        &self.actions
    }

    /// Rewards r_t, (N,).
    pub fn rewards(&self) -> &[f32] {
        &self.rewards
    }

    /// Terminal flags, (N,).
    pub fn terminals(&self) -> &[bool] {
        &self.terminals
    }

    /// Time-out flags, (N,).
    pub fn timeouts(&self) -> &[bool] {
        &self.timeouts
    }

    /// Goals, (N, goal_dim) row-major, if present.
    pub fn goals(&self) -> Option<&[f32]> {
        self.goals.as_ref().map(|(_, g)| g.as_slice())
    }

    /// Observations t..t+len as one contiguous (len, obs_dim) slice, or `None` past the end.
    pub fn observation_rows(&self, t: usize, len: usize) -> Option<&[f32]> {
        let end = t.checked_add(len)?.checked_mul(self.obs_dim)?;
        self.observations.get(t * self.obs_dim..end)
    }

    /// Actions t..t+len as one contiguous (len, act_dim) slice, or `None` past the end.
    pub fn action_rows(&self, t: usize, len: usize) -> Option<&[f32]> {
        let end = t.checked_add(len)?.checked_mul(self.act_dim)?;
        self.actions.get(t * self.act_dim..end)
    }

    /// Observation s_t, (obs_dim,), or `None` if t ≥ N.
    pub fn observation(&self, t: usize) -> Option<&[f32]> {
        self.observation_rows(t, 1)
    }

    /// Action a_t, (act_dim,), or `None` if t ≥ N.
    pub fn action(&self, t: usize) -> Option<&[f32]> {
        self.action_rows(t, 1)
    }
}
