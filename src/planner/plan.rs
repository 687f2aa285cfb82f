//! Batched plan construction (Algorithm 2, lines 4–8): sample n latents from μψ(z | s), rank
//! them by min(Q1, Q2) (or by another [`Ranker`]), keep z*, predict ŝ_{t+H} and evaluate
//! V(ŝ_{t+H}).

use candle_core::Tensor;

use super::{EpisodeOptions, Planner, PolicyNetworks, Ranker};
use crate::diffusion::SeededNoise;
use crate::error::{Error, Result};

/// A plan for one state, in environment units, with every candidate (for the stateless Plan API).
#[derive(Debug, Clone)]
pub struct Plan {
    /// Sampled latents, (n, latent) row-major.
    pub latents: Vec<f32>,
    /// min(Q1, Q2) of each latent, length n.
    pub q: Vec<f32>,
    /// Index of the chosen latent (argmax of `q` under the default ranker).
    pub best: usize,
    /// The chosen latent z*.
    pub z: Vec<f32>,
    /// Predicted state after H steps, ŝ_{t+H} = f(s_t, z*) (decoder mean), de-normalised.
    pub predicted_future: Vec<f32>,
    /// V(ŝ_{t+H}), unless the mode never evaluates V.
    pub v_future: Option<f32>,
    /// The first action π(a | s_t, z*) (mean), de-normalised and clipped.
    pub first_action: Vec<f32>,
    /// Best Q.
    pub q_best: f32,
    /// Standard deviation of the n Q values.
    pub q_spread: f32,
}

/// A plan in network units, as the episode keeps it.
#[derive(Debug, Clone)]
pub(crate) struct PlanCore {
    pub z: Vec<f32>,
    pub future: Vec<f32>,
    pub v_future: Option<f32>,
    pub q_best: f32,
    pub q_spread: f32,
    pub candidates: Option<(Vec<f32>, Vec<f32>, usize)>,
}

impl<M: PolicyNetworks> Planner<M> {
    /// Plans for `k` normalised states that share `opts`, one noise stream each, in one batched
    /// pass through every network. The candidates climb Q (`opts.q_ascent`) when `ascend`.
    pub(crate) fn plan_normalized(
        &self,
        states: &[&[f32]],
        opts: &EpisodeOptions,
        noise: &mut [SeededNoise],
        keep_candidates: bool,
        ascend: bool,
    ) -> Result<Vec<PlanCore>> {
        let st = self.tensor(states, self.nets.obs_dim())?;
        let mut lat = self.nets.sample_latents(&st, opts.num_samples, &opts.sampler, opts.guidance_weight, noise)?;
        if ascend {
            lat = self.climb(&st, lat, opts)?;
        }
        self.rank(&st, &lat, opts, keep_candidates)
    }

    /// Q-ascent (`opts.q_ascent`) of candidates `lat` (k, n, latent) at states `st` (k, obs):
    /// `z ← z + η·g/‖g‖` per latent, `steps` times (a zero gradient leaves its latent in place).
    fn climb(&self, st: &Tensor, mut lat: Tensor, opts: &EpisodeOptions) -> Result<Tensor> {
        let a = opts.q_ascent;
        for _ in 0..a.steps {
            let g = self.nets.min_q_grad(st, &lat)?;
            let norm = g.sqr()?.sum_keepdim(2)?.sqrt()?.clamp(1e-12, f64::INFINITY)?;
            lat = (lat + (g.broadcast_div(&norm)? * a.step_size)?)?;
        }
        Ok(lat)
    }

    /// Plans for `k` normalised states from given candidates instead of sampled ones: `draws[i]`
    /// holds state i's latents, (n, latent) row-major, the same n for every state (a draw kept
    /// from an earlier plan, see [`super::RevaluationOptions::reuse_steps`], or the candidates of a
    /// plan that Q-ascent `when = stuck` climbs). The candidates climb Q first when `ascend`.
    pub(crate) fn plan_from_draws(
        &self,
        states: &[&[f32]],
        draws: &[&[f32]],
        opts: &EpisodeOptions,
        keep_candidates: bool,
        ascend: bool,
    ) -> Result<Vec<PlanCore>> {
        let latent = self.nets.latent_dim();
        let n = draws.first().map_or(0, |d| d.len() / latent.max(1));
        if draws.len() != states.len() || n == 0 || draws.iter().any(|d| d.len() != n * latent) {
            return Err(Error::Planning(format!("{} kept draws do not hold n × {latent} values for {} states", draws.len(), states.len())));
        }
        let st = self.tensor(states, self.nets.obs_dim())?;
        let flat: Vec<f32> = draws.concat();
        let mut lat = candle_core::Tensor::from_vec(flat, (states.len(), n, latent), self.device())?;
        if ascend {
            lat = self.climb(&st, lat, opts)?;
        }
        self.rank(&st, &lat, opts, keep_candidates)
    }

    /// Lines 5–8 of Algorithm 2 for candidates `lat` (k, n, latent) of states `st` (k, obs):
    /// min(Q1, Q2), argmax of the ranker's score, the state decoder's ŝ_{t+H} and V(ŝ_{t+H}).
    fn rank(&self, st: &Tensor, lat: &Tensor, opts: &EpisodeOptions, keep_candidates: bool) -> Result<Vec<PlanCore>> {
        let (k, latent) = (st.dim(0)?, self.nets.latent_dim());
        let q = self.nets.min_q(st, lat)?.to_vec2::<f32>()?;
        let lat_rows = lat.to_vec3::<f32>()?;
        let (scores, what) = match opts.ranker {
            Ranker::Q => (None, "Q"),
            Ranker::FutureValue => (Some(self.future_values(st, lat)?), "V(ŝ_{t+H})"),
        };
        let mut best = Vec::with_capacity(k);
        for (i, qs) in q.iter().enumerate() {
            let row = scores.as_ref().map_or(qs, |s| &s[i]);
            let b = argmax(row).ok_or_else(|| Error::Planning(format!("every {what} value of state {i} is non-finite")))?;
            best.push(b);
        }
        let zs: Vec<&[f32]> = best.iter().enumerate().map(|(i, &b)| lat_rows[i][b].as_slice()).collect();
        let zt = self.tensor(&zs, latent)?;
        let future = self.nets.predict_future(st, &zt)?;
        let v_future = if opts.mode.uses_value() { Some(self.nets.value(&future)?.to_vec1::<f32>()?) } else { None };
        let future = future.to_vec2::<f32>()?;
        Ok((0..k)
            .map(|i| {
                let qs = &q[i];
                PlanCore {
                    z: zs[i].to_vec(),
                    future: future[i].clone(),
                    v_future: v_future.as_ref().map(|v| v[i]),
                    q_best: qs[best[i]],
                    q_spread: std_dev(qs),
                    candidates: keep_candidates.then(|| (lat_rows[i].concat(), qs.clone(), best[i])),
                }
            })
            .collect())
    }

    /// V(f(s, z)) of every candidate: (k, obs), (k, n, latent) → k rows of n values.
    fn future_values(&self, st: &Tensor, lat: &Tensor) -> Result<Vec<Vec<f32>>> {
        let (k, n, latent) = lat.dims3()?;
        let obs = st.dim(1)?;
        let st_rep = st.unsqueeze(1)?.broadcast_as((k, n, obs))?.contiguous()?.reshape((k * n, obs))?;
        let future = self.nets.predict_future(&st_rep, &lat.reshape((k * n, latent))?)?;
        Ok(self.nets.value(&future)?.reshape((k, n))?.to_vec2::<f32>()?)
    }

    /// Stateless planning for raw observations (one seed each): every candidate, the choice,
    /// the predicted future state, its value and the first action.
    pub fn plan(&self, observations: &[&[f32]], opts: &EpisodeOptions, seeds: &[u64]) -> Result<Vec<Plan>> {
        opts.validate(&self.schedule)?;
        if observations.is_empty() || observations.len() != seeds.len() {
            return Err(Error::invalid("observations", "need one seed per observation and at least one observation"));
        }
        let norm: Vec<Vec<f32>> = observations.iter().map(|o| self.normalizer.observation(o)).collect::<Result<_>>()?;
        let rows: Vec<&[f32]> = norm.iter().map(Vec::as_slice).collect();
        let mut noise: Vec<SeededNoise> = seeds.iter().map(|&s| SeededNoise::new(s)).collect();
        let mut cores = self.plan_normalized(&rows, opts, &mut noise, true, opts.q_ascent.on_every_plan())?;
        if opts.q_ascent.when_stuck() {
            // As an episode's step does: a plan that leads below the present state is replaced by
            // the plan its own candidates make once they climb Q.
            let v_now = self.nets.value(&self.tensor(&rows, self.nets.obs_dim())?)?.to_vec1::<f32>()?;
            let stuck: Vec<usize> =
                (0..rows.len()).filter(|&i| opts.climbs_when_stuck(Some(v_now[i]), cores[i].v_future)).collect();
            if !stuck.is_empty() {
                let st: Vec<&[f32]> = stuck.iter().map(|&i| rows[i]).collect();
                let draws: Vec<&[f32]> = stuck.iter().map(|&i| candidates_of(&cores[i])).collect::<Result<_>>()?;
                let climbed = self.plan_from_draws(&st, &draws, opts, true, true)?;
                for (&i, c) in stuck.iter().zip(climbed) {
                    cores[i] = c;
                }
            }
        }
        let zs: Vec<&[f32]> = cores.iter().map(|c| c.z.as_slice()).collect();
        let actions = self
            .nets
            .policy_mean(&self.tensor(&rows, self.nets.obs_dim())?, &self.tensor(&zs, self.nets.latent_dim())?)?
            .to_vec2::<f32>()?;
        Ok(cores
            .into_iter()
            .zip(actions)
            .map(|(c, a)| {
                let (latents, q, best) = c.candidates.expect("requested above. This is a bug.");
                Plan {
                    latents,
                    q,
                    best,
                    z: c.z,
                    predicted_future: self.normalizer.denormalize_observation(&c.future),
                    v_future: c.v_future,
                    first_action: self.normalizer.action(&a),
                    q_best: c.q_best,
                    q_spread: c.q_spread,
                }
            })
            .collect())
    }
}

/// The candidate latents a plan kept, (n, latent) row-major.
pub(crate) fn candidates_of(p: &PlanCore) -> Result<&[f32]> {
    p.candidates.as_ref().map(|(l, _, _)| l.as_slice()).ok_or_else(|| Error::Planning("the plan kept no candidates. This is a bug.".into()))
}

/// Index of the largest finite value (first on ties); `None` when none is finite.
pub(crate) fn argmax(v: &[f32]) -> Option<usize> {
    let mut best: Option<(usize, f32)> = None;
    for (i, &x) in v.iter().enumerate() {
        if x.is_finite() && best.is_none_or(|(_, b)| x > b) {
            best = Some((i, x));
        }
    }
    best.map(|(i, _)| i)
}

fn std_dev(v: &[f32]) -> f32 {
    let finite: Vec<f64> = v.iter().filter(|x| x.is_finite()).map(|&x| x as f64).collect();
    if finite.len() < 2 {
        return 0.0;
    }
    let mean = finite.iter().sum::<f64>() / finite.len() as f64;
    (finite.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / finite.len() as f64).sqrt() as f32
}
