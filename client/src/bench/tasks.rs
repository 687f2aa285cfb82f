//! The load loops, one per [`super::BenchMode`]. Each task starts at its place in the ramp, paces
//! its steps, takes each call from the run's budget, retries a step refused with
//! RESOURCE_EXHAUSTED or DEADLINE_EXCEEDED with the same index, and replaces an episode that
//! failed otherwise or ran its course (ending it, or abandoning every k-th one).

use std::future::Future;
use std::sync::Arc;
use std::time::{Duration, Instant};

use rand::Rng;
use rand::rngs::StdRng;

use super::run::{Pacer, Run};
use super::tally::Tally;
use crate::{BatchEpisodes, ClientError, DiarClient, pb};

/// One task's own state: its counts, observation generator and pacer, and how many episodes it
/// opened.
struct Task {
    run: Arc<Run>,
    t: Tally,
    rng: StdRng,
    pace: Pacer,
    /// The task's index.
    index: u64,
    /// Episodes opened so far.
    opened: u64,
}

impl Task {
    /// Task `i` of `n`, once its place in the ramp has come.
    async fn start(run: Arc<Run>, i: u64, n: u64) -> Self {
        let mut rng = run.rng(i);
        tokio::time::sleep_until(run.start_of(i, n).into()).await;
        let pace = Pacer::new(&run, &mut rng);
        Self { run, t: Tally::default(), rng, pace, index: i, opened: 0 }
    }

    /// The StartEpisode request of the next episode; its seed derives from the task and the
    /// episode's number, so a failed start is retried with the same seed.
    fn start_request(&self) -> pb::StartEpisodeRequest {
        self.run.start_request(self.run.cfg.seed.wrapping_add(self.index << 32 | self.opened))
    }

    /// Awaits the opening of the next episode: counts it and returns it with whether it is to be
    /// abandoned at its end; or counts the failure, pauses and returns `None`.
    async fn open<E>(&mut self, open: impl Future<Output = Result<E, ClientError>>) -> Option<(E, bool)> {
        match open.await {
            Ok(episode) => {
                let abandon = self.run.abandons(self.opened);
                self.opened += 1;
                self.t.episodes_started += 1;
                Some((episode, abandon))
            }
            Err(e) => {
                self.failed(&e).await;
                None
            }
        }
    }

    /// Waits for the next slot, then takes one call from the budget; false once the run is over.
    async fn next_call(&mut self) -> bool {
        self.pace.tick().await;
        self.run.take()
    }

    /// An observation uniform in [-1.5, 1.5]^obs_dim.
    fn observation(&mut self) -> Vec<f32> {
        (0..self.run.dim).map(|_| self.rng.random_range(-1.5f32..1.5)).collect()
    }

    /// Counts an answered step call sent at `at`.
    fn answered(&mut self, at: Instant, rs: &[pb::ActResponse]) {
        self.t.answered(&self.run, at.elapsed(), rs);
    }

    /// Counts a failed call, then pauses (longer while the server is unavailable or shedding).
    async fn failed(&mut self, e: &ClientError) {
        self.t.error(&self.run, e);
        let ms = match e.code() {
            Some(tonic::Code::Unavailable | tonic::Code::ResourceExhausted) => 20,
            _ => 2,
        };
        tokio::time::sleep(Duration::from_millis(ms)).await;
    }

    /// Closes `n` episodes that ran their course: abandoned (`end` is dropped unawaited, which
    /// drops a stream), or ended by awaiting `end`.
    async fn close<T>(&mut self, n: u64, abandon: bool, end: impl Future<Output = Result<T, ClientError>>) {
        if abandon {
            self.t.episodes_abandoned += n;
            return;
        }
        match end.await {
            Ok(_) => self.t.episodes_done += n,
            Err(e) => self.t.error(&self.run, &e),
        }
    }
}

/// Whether a failed step is retried as is (shedding, or a deadline the server may have met late).
fn retried(e: &ClientError) -> bool {
    matches!(e.code(), Some(tonic::Code::ResourceExhausted | tonic::Code::DeadlineExceeded))
}

/// Task `task` of `tasks` in unary mode: one Act call per step.
pub(super) async fn unary(client: DiarClient, run: Arc<Run>, task: u64, tasks: u64) -> Tally {
    if run.shape.resumable {
        return resumable(client, run, task, tasks).await;
    }
    let mut w = Task::start(run, task, tasks).await;
    'episodes: while w.run.running() {
        let Some((started, abandon)) = w.open(client.start_episode(w.start_request())).await else { continue };
        let id = started.episode_id;
        let mut step = 0u64;
        let mut obs = w.observation();
        while step < w.run.cfg.steps_per_episode && w.next_call().await {
            let at = Instant::now();
            let req = pb::ActRequest { episode_id: id.clone(), observation: obs.clone(), step: Some(step) };
            match client.act(req, None).await {
                Ok(r) => {
                    w.answered(at, std::slice::from_ref(&r));
                    step += 1;
                    obs = w.observation();
                }
                Err(e) => {
                    w.failed(&e).await;
                    if !retried(&e) {
                        w.t.episodes_lost += 1;
                        let _ = client.end_episode(&id).await;
                        continue 'episodes;
                    }
                }
            }
        }
        w.close(1, abandon, client.end_episode(&id)).await;
    }
    w.t
}

/// Unary mode with resumable episodes ([`crate::Episode`]): a step whose server is lost resumes
/// on a fallback and is answered there; its latency is counted apart.
async fn resumable(client: DiarClient, run: Arc<Run>, task: u64, tasks: u64) -> Tally {
    let mut w = Task::start(run, task, tasks).await;
    'episodes: while w.run.running() {
        let open = client.resumable_episode(w.start_request(), w.run.fallbacks.clone());
        let Some((mut ep, abandon)) = w.open(open).await else { continue };
        let mut obs = w.observation();
        while ep.step() < w.run.cfg.steps_per_episode && w.next_call().await {
            let (at, moved) = (Instant::now(), ep.failovers());
            match ep.act(&obs).await {
                Ok(r) => {
                    if ep.failovers() > moved {
                        w.t.failed_over(at.elapsed());
                    }
                    w.answered(at, std::slice::from_ref(&r));
                    obs = w.observation();
                }
                Err(e) => {
                    w.failed(&e).await;
                    if !retried(&e) {
                        w.t.episodes_lost += 1;
                        continue 'episodes;
                    }
                }
            }
        }
        if abandon {
            w.t.episodes_abandoned += 1;
            ep.abandon();
            continue;
        }
        w.close(1, false, ep.end()).await;
    }
    w.t
}

/// Task `task` of `tasks` in stream mode: one StreamEpisode call per episode.
pub(super) async fn stream(client: DiarClient, run: Arc<Run>, task: u64, tasks: u64) -> Tally {
    let mut w = Task::start(run, task, tasks).await;
    'episodes: while w.run.running() {
        // The server starts a streamed episode with its first step, so the call for that step is
        // taken before the stream opens: a run that ends in between must not count an episode
        // the server never saw.
        if !w.next_call().await {
            break;
        }
        let Some((mut s, abandon)) = w.open(client.stream(w.start_request(), None)).await else { continue };
        let mut first_call = true;
        while s.step() < w.run.cfg.steps_per_episode && (std::mem::take(&mut first_call) || w.next_call().await) {
            let obs = w.observation();
            let at = Instant::now();
            match s.act(&obs).await {
                Ok(r) => w.answered(at, std::slice::from_ref(&r)),
                Err(e) => {
                    // A failed stream is gone (and its episode freed); start another.
                    w.failed(&e).await;
                    continue 'episodes;
                }
            }
        }
        w.close(1, abandon, s.finish()).await;
    }
    w.t
}

/// Group `group` of `groups` in batch mode: `size` episodes, one ActBatch call per step.
pub(super) async fn batch(client: DiarClient, run: Arc<Run>, group: u64, groups: u64, size: usize) -> Tally {
    let mut w = Task::start(run, group, groups).await;
    let template = pb::StartEpisodeRequest { seed: None, ..w.run.start_request(0) };
    let mut round = 0u64;
    'rounds: while w.run.running() {
        let seeds: Vec<Option<u64>> =
            (0..size as u64).map(|i| Some(w.run.cfg.seed.wrapping_add(group << 48 | round << 24 | i))).collect();
        let abandon = w.run.abandons(round);
        round += 1;
        let mut b = match BatchEpisodes::start(&client, template.clone(), &seeds).await {
            Ok(b) => b,
            Err(e) => {
                w.failed(&e).await;
                continue;
            }
        };
        let n = b.len() as u64;
        w.t.episodes_started += n;
        let mut obs: Vec<Vec<f32>> = (0..n).map(|_| w.observation()).collect();
        let mut step = 0;
        while step < w.run.cfg.steps_per_episode && w.next_call().await {
            let at = Instant::now();
            match b.act(&obs).await {
                Ok(rs) => {
                    w.answered(at, &rs);
                    step += 1;
                    obs = (0..n).map(|_| w.observation()).collect();
                }
                Err(e) => {
                    w.failed(&e).await;
                    if !retried(&e) {
                        b.end_quietly().await;
                        continue 'rounds;
                    }
                }
            }
        }
        w.close(n, abandon, b.end()).await;
    }
    w.t
}
