//! The episode table: live episodes by id, idle-TTL reaping, per-episode statistics, and the
//! step protocol: which step index a call may ask for ([`EpisodeEntry::admit`]: the next step is
//! computed, a retry of the last one with the same observation is replayed from the cache, any
//! other index or an ended episode is refused) and what a decided step leaves behind
//! ([`EpisodeEntry::record`]).

use std::collections::{HashMap, VecDeque};
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, MutexGuard, TryLockError};
use std::time::{Duration, Instant};

use diar::planner::{Decision, Episode, EpisodeCounters, EpisodeOptions, Mode, ReplanReason};

use crate::latency::LatencyTracker;
use crate::metrics::Metrics;
use crate::registry::LoadedModel;
use crate::resume::Resumer;
use crate::status::ServeError;

/// Locks a mutex, recovering the data of a poisoned one (episode state is only committed after
/// every network call succeeded, so a panic mid-step leaves it consistent).
pub fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

/// Locks a mutex if no other thread holds it (`None` when one does), recovering a poisoned one
/// as [`lock`] does.
pub fn try_lock<T>(m: &Mutex<T>) -> Option<MutexGuard<'_, T>> {
    match m.try_lock() {
        Ok(guard) => Some(guard),
        Err(TryLockError::Poisoned(p)) => Some(p.into_inner()),
        Err(TryLockError::WouldBlock) => None,
    }
}

/// One decided step, as the worker reports it and the episode caches it for replays.
#[derive(Debug, Clone)]
pub struct StepOutcome {
    /// 0-based step index.
    pub step: u64,
    /// The planner's decision.
    pub decision: Decision,
    /// Time from arrival to answer.
    pub server_time: Duration,
    /// Part of it spent queued.
    pub queue_time: Duration,
    /// Steps in the same forward pass.
    pub batch_size: usize,
    /// A repeat of an already-decided step.
    pub replayed: bool,
    /// Resumable episodes: the token of the episode's state after this step.
    pub resume_token: Option<Arc<[u8]>>,
}

/// Statistics the worker updates after each step; readers never wait on a running step.
#[derive(Debug, Clone, Default)]
pub struct EpisodeStats {
    /// The planner's counters after the last step.
    pub counters: EpisodeCounters,
    /// Every step.
    pub all: LatencyTracker,
    /// Steps that re-planned.
    pub replan: LatencyTracker,
    /// Steps that did not.
    pub plain: LatencyTracker,
}

/// What the worker needs under the episode's lock.
#[derive(Debug)]
pub struct EpisodeCore {
    /// The planner's episode state.
    pub episode: Episode,
    /// The last step and the observation it was decided for (for replays).
    pub last: Option<(Vec<f32>, StepOutcome)>,
}

impl EpisodeCore {
    /// The index the next decided step gets.
    pub fn next_step(&self) -> u64 {
        self.episode.counters().steps
    }

    /// Whether a step asking for index `step` (none: whatever is next) would be computed rather
    /// than replayed or refused.
    pub fn computes(&self, step: Option<u64>) -> bool {
        step.is_none_or(|s| s == self.next_step())
    }

    /// Whether a step asking for `step` may re-plan by Adaptive Revaluation, which only V(s_now)
    /// can tell: it is computed, the planner schedules no re-plan, and the episode revaluates
    /// (mode diar).
    pub fn may_revaluate(&self, step: Option<u64>) -> bool {
        self.computes(step) && self.episode.scheduled_replan().is_none() && self.episode.options().mode == Mode::Diar
    }
}

/// What the episode says about a step before anything is computed.
#[derive(Debug)]
pub enum Admission {
    /// A new step: decide it.
    Compute,
    /// A retry of the last decided step with the same observation: its cached answer (marked
    /// `replayed`; the caller sets the times).
    Replay(StepOutcome),
    /// Refused: the episode has ended (NOT_FOUND), or the index is neither the next step nor a
    /// retry of the last one (FAILED_PRECONDITION).
    Reject(ServeError),
}

/// One live episode.
#[derive(Debug)]
pub struct EpisodeEntry {
    /// Server-issued id.
    pub id: String,
    /// The model version it is pinned to.
    pub model: Arc<LoadedModel>,
    /// Its sampling seed.
    pub seed: u64,
    /// The resolved options.
    pub options: EpisodeOptions,
    /// Start time (of the episode, across resumes).
    pub started: Instant,
    /// The same, as Unix time in milliseconds (carried in resume tokens).
    pub started_unix_ms: i64,
    /// Resumable episodes: what seals their tokens.
    pub resume: Option<Arc<Resumer>>,
    /// Times the episode was resumed before it came to this server.
    pub resumes: u64,
    /// Held by the worker while it decides a step.
    pub core: Mutex<EpisodeCore>,
    /// Updated after each step.
    pub stats: Mutex<EpisodeStats>,
    last_used: AtomicU64,
    in_flight: AtomicUsize,
    closed: AtomicBool,
}

impl EpisodeEntry {
    /// Whether the episode was ended or reaped.
    pub fn is_closed(&self) -> bool {
        self.closed.load(Ordering::Acquire)
    }

    /// Admits a step asking for index `step` with `observation`; `core` is this episode's core,
    /// locked by the caller.
    pub fn admit(&self, core: &EpisodeCore, step: Option<u64>, observation: &[f32]) -> Admission {
        if self.is_closed() {
            return Admission::Reject(ServeError::EpisodeNotFound { id: self.id.clone(), why: "ended" });
        }
        let Some(s) = step.filter(|_| !core.computes(step)) else { return Admission::Compute };
        let next = core.next_step();
        if s + 1 == next {
            return match &core.last {
                Some((obs, out)) if out.step == s && obs == observation => {
                    Admission::Replay(StepOutcome { replayed: true, ..out.clone() })
                }
                _ => Admission::Reject(ServeError::StepMismatch(format!(
                    "step {s} was already decided for a different observation; the next step is {next}"
                ))),
            };
        }
        Admission::Reject(ServeError::StepMismatch(match next {
            0 => format!("got {s}, the episode's next step is 0"),
            _ => format!("got {s}, expected {next} (the next step) or {} (a retry of the last)", next - 1),
        }))
    }

    /// Records a decided step: caches it (with its observation) for replays in `core`, this
    /// episode's locked core, seals its resume token (resumable episodes) and adds it to the
    /// statistics. Returns the step as answered.
    pub fn record(&self, core: &mut EpisodeCore, observation: &[f32], mut out: StepOutcome) -> StepOutcome {
        core.last = Some((observation.to_vec(), out.clone()));
        if let Some(token) = self.seal(core) {
            out.resume_token = Some(Arc::clone(&token));
            if let Some((_, last)) = core.last.as_mut() {
                last.resume_token = Some(token);
            }
        }
        let mut st = lock(&self.stats);
        st.counters = core.episode.counters();
        st.all.record(out.server_time);
        if out.decision.replanned.is_some() {
            st.replan.record(out.server_time);
        } else {
            st.plain.record(out.server_time);
        }
        out
    }

    /// The resume token of the episode's state in `core` (locked by the caller), if it is
    /// resumable.
    pub fn seal(&self, core: &EpisodeCore) -> Option<Arc<[u8]>> {
        let r = self.resume.as_ref()?;
        Some(r.seal(crate::convert::resume_state(self, core)).into())
    }

    /// Marks a step as queued (the reaper leaves the episode alone until it is done).
    pub fn begin_step(self: &Arc<Self>, store: &EpisodeStore) -> InFlight {
        self.in_flight.fetch_add(1, Ordering::AcqRel);
        store.touch(self);
        InFlight { entry: Arc::clone(self), epoch: store.epoch }
    }
}

/// Guard for a queued step; dropping it marks the step done and refreshes the idle timer.
#[derive(Debug)]
pub struct InFlight {
    entry: Arc<EpisodeEntry>,
    epoch: Instant,
}

impl Drop for InFlight {
    fn drop(&mut self) {
        self.entry.last_used.store(self.epoch.elapsed().as_millis() as u64, Ordering::Release);
        self.entry.in_flight.fetch_sub(1, Ordering::AcqRel);
    }
}

/// The table.
#[derive(Debug)]
pub struct EpisodeStore {
    map: Mutex<HashMap<String, Arc<EpisodeEntry>>>,
    tombstones: Mutex<(VecDeque<String>, HashMap<String, &'static str>)>,
    max: usize,
    ttl: Duration,
    epoch: Instant,
    metrics: Metrics,
}

const TOMBSTONES: usize = 4096;

impl EpisodeStore {
    /// An empty table.
    pub fn new(max: usize, ttl: Duration, metrics: Metrics) -> Self {
        Self {
            map: Mutex::new(HashMap::new()),
            tombstones: Mutex::new((VecDeque::new(), HashMap::new())),
            max,
            ttl,
            epoch: Instant::now(),
            metrics,
        }
    }

    /// The idle TTL.
    pub fn ttl(&self) -> Duration {
        self.ttl
    }

    /// Live episodes.
    pub fn len(&self) -> usize {
        lock(&self.map).len()
    }

    /// Whether there is none.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    fn touch(&self, e: &EpisodeEntry) {
        e.last_used.store(self.epoch.elapsed().as_millis() as u64, Ordering::Release);
    }

    /// Starts an episode on `model`; `resume` makes it resumable.
    pub fn start(
        &self,
        model: Arc<LoadedModel>,
        options: EpisodeOptions,
        seed: u64,
        resume: Option<Arc<Resumer>>,
    ) -> Result<Arc<EpisodeEntry>, ServeError> {
        let episode = model.planner.start_episode(options.clone(), seed)?;
        let mut map = lock(&self.map);
        if map.len() >= self.max {
            return Err(ServeError::TooManyEpisodes(self.max));
        }
        let id = loop {
            let id = format!("{:032x}", rand::random::<u128>());
            if !map.contains_key(&id) {
                break id;
            }
        };
        let parts = Restored {
            id,
            seed,
            options,
            episode,
            last: None,
            started_unix_ms: crate::resume::unix_ms(std::time::SystemTime::now()),
            resumes: 0,
        };
        let entry = self.insert(&mut map, model, parts, resume);
        drop(map);
        self.metrics.episode_started();
        Ok(entry)
    }

    /// Adds an episode to the table (locked by the caller; the id is free and there is room).
    fn insert(
        &self,
        map: &mut HashMap<String, Arc<EpisodeEntry>>,
        model: Arc<LoadedModel>,
        parts: Restored,
        resume: Option<Arc<Resumer>>,
    ) -> Arc<EpisodeEntry> {
        let Restored { id, seed, options, episode, last, started_unix_ms, resumes } = parts;
        let age = crate::resume::unix_ms(std::time::SystemTime::now()).saturating_sub(started_unix_ms).max(0);
        let now = Instant::now();
        let stats = EpisodeStats { counters: episode.counters(), ..EpisodeStats::default() };
        let entry = Arc::new(EpisodeEntry {
            id: id.clone(),
            model,
            seed,
            options,
            started: now.checked_sub(Duration::from_millis(age as u64)).unwrap_or(now),
            started_unix_ms,
            resume,
            resumes,
            core: Mutex::new(EpisodeCore { episode, last }),
            stats: Mutex::new(stats),
            last_used: AtomicU64::new(self.epoch.elapsed().as_millis() as u64),
            in_flight: AtomicUsize::new(0),
            closed: AtomicBool::new(false),
        });
        map.insert(id, Arc::clone(&entry));
        self.metrics.episodes_active(map.len());
        entry
    }

    /// The live episode `id`.
    pub fn get(&self, id: &str) -> Result<Arc<EpisodeEntry>, ServeError> {
        if id.is_empty() {
            return Err(ServeError::invalid("episode_id", "must not be empty"));
        }
        if let Some(e) = lock(&self.map).get(id) {
            self.touch(e);
            return Ok(Arc::clone(e));
        }
        let why = lock(&self.tombstones).1.get(id).copied().unwrap_or("unknown");
        Err(ServeError::EpisodeNotFound { id: truncate(id), why })
    }

    /// Ends episode `id` for `reason`; returns it when it was live.
    pub fn remove(&self, id: &str, reason: &'static str) -> Option<Arc<EpisodeEntry>> {
        let mut map = lock(&self.map);
        let entry = map.remove(id)?;
        self.metrics.episodes_active(map.len());
        drop(map);
        self.close(&entry, reason);
        Some(entry)
    }

    /// Marks a removed episode ended: its tombstone, the ended counter. (The caller sets the
    /// active gauge while it still holds the table's lock.)
    fn close(&self, entry: &EpisodeEntry, reason: &'static str) {
        entry.closed.store(true, Ordering::Release);
        let mut t = lock(&self.tombstones);
        if t.0.len() == TOMBSTONES
            && let Some(old) = t.0.pop_front()
        {
            t.1.remove(&old);
        }
        t.0.push_back(entry.id.clone());
        t.1.insert(entry.id.clone(), tombstone_word(reason));
        drop(t);
        self.metrics.episode_ended(reason);
        tracing::debug!(episode = %entry.id, reason, "episode ended");
    }

    /// Frees every episode idle longer than the TTL with no step in flight; returns how many.
    pub fn reap(&self) -> usize {
        let now = self.epoch.elapsed().as_millis() as u64;
        let ttl = self.ttl.as_millis() as u64;
        let mut map = lock(&self.map);
        let expired: Vec<String> = map
            .values()
            .filter(|e| {
                e.in_flight.load(Ordering::Acquire) == 0
                    && now.saturating_sub(e.last_used.load(Ordering::Acquire)) > ttl
            })
            .map(|e| e.id.clone())
            .collect();
        let mut removed = Vec::with_capacity(expired.len());
        for id in &expired {
            if let Some(e) = map.remove(id) {
                removed.push(e);
            }
        }
        if !removed.is_empty() {
            self.metrics.episodes_active(map.len());
        }
        drop(map);
        for e in &removed {
            self.close(e, "expired");
        }
        removed.len()
    }

    /// Ends every episode (at shutdown).
    pub fn clear(&self, reason: &'static str) {
        let mut map = lock(&self.map);
        let drained: Vec<Arc<EpisodeEntry>> = map.drain().map(|(_, e)| e).collect();
        self.metrics.episodes_active(0);
        drop(map);
        for e in drained {
            self.close(&e, reason);
        }
    }
}

fn tombstone_word(reason: &'static str) -> &'static str {
    match reason {
        "expired" => "expired after the idle TTL",
        "shutdown" => "ended at shutdown",
        "stream_closed" | "stream_dropped" => "ended with its stream",
        _ => "ended",
    }
}

/// Echoes at most 64 characters of a caller-supplied id.
fn truncate(id: &str) -> String {
    id.chars().take(64).collect()
}

/// Which counter a reason belongs to (for summaries).
pub fn reason_index(r: ReplanReason) -> usize {
    match r {
        ReplanReason::Start => 0,
        ReplanReason::Horizon => 1,
        ReplanReason::Revaluation => 2,
    }
}

mod resume;
#[cfg(test)]
mod tests;

pub use resume::Restored;
