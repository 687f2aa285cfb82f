//! The presets: the paper's hyper-parameters (Appendix A tables), budgets sized for a 2-core CPU,
//! and their AntMaze and Kitchen variants (H = 20, cuts at time-outs).

use super::{BaselineStage, DataConfig, DiffusionStage, ModelsConfig, QvStage, Split, TrainConfig, VaeStage};
use crate::diffusion::{SamplerConfig, Variance};

impl TrainConfig {
    /// The paper's hyper-parameters (Appendix A).
    pub fn paper() -> Self {
        let mut models = ModelsConfig { aux_denoiser_steps: 200, ..Default::default() };
        models.schedule.steps = 500;
        Self {
            name: "diar".into(),
            seed: 0,
            data: DataConfig::default(),
            models,
            vae: VaeStage::default(),
            diffusion: DiffusionStage::default(),
            qv: QvStage::default(),
            baseline: BaselineStage::default(),
            planner: crate::bundle::PlannerDefaults {
                num_samples: 500,
                sampler: SamplerConfig::Ddpm { extra_steps: 5, variance: Variance::Beta },
                guidance_weight: 0.0,
                q_ascent: Default::default(),
                ranker: Default::default(),
                revaluation_margin: 0.0,
            },
        }
    }

    /// Same architecture, budgets sized for a 2-core CPU (under two hours for maze2d-umaze):
    /// fewer steps and smaller VAE batches, higher learning rates to match, strided segments for
    /// the encoded diffusion data and the replay buffer, latents for the V target from a DDIM-10
    /// pool, and a DDIM-10 planner default. Every deviation from `paper` is listed here.
    pub fn cpu() -> Self {
        let mut c = Self::paper();
        // Measured on the 2-core machine: a batch-128 VAE step costs ~1.1-1.4 s (the biGRU over
        // H = 30 is compute-bound), batch 64 ~0.55 s; a denoiser step ~0.06 s; a Q/V step ~0.14 s.
        c.vae.batch = 64;
        c.vae.max_steps = 3_000;
        c.vae.adam.lr = 5e-4;
        c.vae.eval_every = 250;
        c.vae.checkpoint_every = 250;
        c.diffusion.max_steps = 12_000;
        c.diffusion.adam.lr = 5e-4;
        c.diffusion.encode_stride = 8;
        c.diffusion.eval_every = 1000;
        c.diffusion.checkpoint_every = 1000;
        c.qv.steps = 10_000;
        c.qv.num_latents = 32;
        c.qv.sampler = SamplerConfig::Ddim { steps: 10, eta: 0.0, extra_steps: 0 };
        c.qv.pool_states = 8_192;
        c.qv.buffer_stride = 8;
        c.qv.lr_step_every = 4_000;
        c.qv.eval_every = 1000;
        c.qv.checkpoint_every = 1000;
        c.planner.num_samples = 500;
        c.planner.sampler = SamplerConfig::Ddim { steps: 10, eta: 0.0, extra_steps: 0 };
        c.baseline.steps = 100_000;
        c
    }

    /// [`TrainConfig::paper`] with the paper's AntMaze (and Kitchen) skill length, H = 20
    /// (Appendix A), and trajectories cut at time-outs: AntMaze's data are 1001-step episodes
    /// from random starts, so no window may run across a reset.
    pub fn paper_antmaze() -> Self {
        Self::for_antmaze(Self::paper())
    }

    /// [`TrainConfig::cpu`] with AntMaze's H = 20 and cuts at time-outs.
    pub fn cpu_antmaze() -> Self {
        Self::for_antmaze(Self::cpu())
    }

    fn for_antmaze(mut c: Self) -> Self {
        c.name = "diar-antmaze".into();
        c.data.horizon = 20;
        c.data.split = Split::CutAtTimeouts;
        c
    }

    /// [`TrainConfig::paper`] with the paper's Kitchen skill length, H = 20 (Appendix A: the
    /// rest of the settings are the shared ones); windows never cross a demonstration's end
    /// (its terminal), as for AntMaze.
    pub fn paper_kitchen() -> Self {
        Self::for_kitchen(Self::paper())
    }

    /// [`TrainConfig::cpu`] with Kitchen's H = 20.
    pub fn cpu_kitchen() -> Self {
        Self::for_kitchen(Self::cpu())
    }

    fn for_kitchen(c: Self) -> Self {
        let mut c = Self::for_antmaze(c);
        c.name = "diar-kitchen".into();
        c
    }

    /// The preset names [`TrainConfig::preset`] knows.
    pub const PRESETS: [&str; 6] = ["paper", "cpu", "paper-antmaze", "cpu-antmaze", "paper-kitchen", "cpu-kitchen"];

    /// A preset by name (one of [`TrainConfig::PRESETS`]).
    pub fn preset(name: &str) -> Option<Self> {
        match name {
            "paper" => Some(Self::paper()),
            "cpu" => Some(Self::cpu()),
            "paper-antmaze" => Some(Self::paper_antmaze()),
            "cpu-antmaze" => Some(Self::cpu_antmaze()),
            "paper-kitchen" => Some(Self::paper_kitchen()),
            "cpu-kitchen" => Some(Self::cpu_kitchen()),
            _ => None,
        }
    }
}
