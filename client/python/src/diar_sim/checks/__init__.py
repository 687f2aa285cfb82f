"""Sanity checks that a trained bundle learned something, run in real MuJoCo.

    python -m diar_sim.checks skill-replay --bundle DIR --dataset FILE.hdf5 [--segments 200] [--seed 0]
    python -m diar_sim.checks value-map --bundle DIR --out v.png \
        [--maze umaze|medium|large|antmaze-umaze|antmaze-medium|antmaze-large] [--resolution N]
    python -m diar_sim.checks loss-curves --run RUN_DIR [--out DIR] [--diar-bin PATH]
    python -m diar_sim.checks sampler --server HOST:PORT --model NAME --bundle DIR --dataset FILE.hdf5 \
        [--sampler ddim:10 --sampler ddpm:5] [--segments 48] [--samples 64]
    python -m diar_sim.checks hold --server HOST:PORT --model NAME --bundle DIR --dataset FILE.hdf5 \
        [--states 32] [--samples 100] [--sampler ddpm:5]
    python -m diar_sim.checks rank --server HOST:PORT --model NAME --bundle DIR --dataset ANTMAZE.hdf5 \
        [--states 48] [--samples 32] [--min-goal-distance 4]
    python -m diar_sim.checks q-latent --bundle DIR --dataset ANTMAZE.hdf5 [--segments 2000] [--awr-beta 3 ...]
    python -m diar_sim.checks demo-replay --bundle DIR --dataset KITCHEN.hdf5 [--demos 10]
    python -m diar_sim.checks revaluation --server HOST:PORT --model NAME --env kitchen-mixed [--episodes 20]
    python -m diar_sim.checks margin --bundle DIR --dataset FILE.hdf5 [--windows 4000] [--alpha 0.1]

* ``skill-replay``: encodes held-out dataset segments with the bundle's encoder (numpy
  re-implementation, :mod:`diar_sim.model_np`), puts the ball at each segment's start state and
  executes π(a | s, z) (mean) closed-loop for H steps in PointMaze; reports the mean final-position
  error against the dataset's s_{t+H}, the state decoder's prediction error, and two baselines:
  the dataset's own actions replayed open-loop (the simulator's reproducibility) and the policy
  with a latent of another segment (how much the latent matters). An AntMaze dataset (its
  ``env_id`` attribute ``antmaze-*``; a 29-dim bundle) runs the same on D4RL's ant, the exact
  dataset state set with ``set_state(obs[:15], obs[15:])`` on the task's generation map, with
  segments that do not span an episode's end (``timeouts``); errors are of the torso (x, y), and
  it adds the fraction of each kind of rollout that ends flipped (``upright`` < 0) and the median
  replay error (:mod:`diar_sim.checks.skill_replay_antmaze`).
* ``sampler``: compares the served samplers (``KIND:STEPS``; for ``ddpm`` STEPS are the extra
  steps at t = 1) on held-out dataset states. For each segment it asks the server for a plan with
  every candidate latent (``Plan``, same seed for every sampler) and reports how far the samples
  lie from the segment's own encoder latent against other segments' latents, their spread against
  the encoder's, the chosen latent's Q, and what happens when the chosen skill is executed in
  PointMaze for H steps: the distance to the state decoder's prediction ŝ_{t+H} (does the plan do
  what it promised?), the distance moved, and the progress toward the evaluation goal in maze
  cells (shortest path, 4-neighbour moves).
* ``hold``: why the ball does not stay at the goal once it arrives. Two sets of start states
  inside the goal radius: dataset states (moving, as the waypoint controller passes through) and
  states at rest. For each it asks the server for a plan with every candidate latent (no
  revaluation), executes *every* candidate's skill in PointMaze for H steps, and reports the
  fraction of the H post-step observations inside the radius (the D4RL reward) for the Q-chosen
  skill, for the best candidate in hindsight (an oracle over the same proposals), and over all
  candidates; how Q ranks the candidates that hold (Spearman per state); and how often
  revaluation would fire (V(s) > V(ŝ_{t+H}) of the chosen plan); and how far the candidates
  spread (per-dimension std of the latents) against the encoder's latents of the data's own
  segments from inside the radius (all of them, and the 16 whose start state is nearest to each
  moving start: the data's spread at one state), which also give the data's rate. A low oracle says the prior rarely proposes staying; a
  high oracle with a low choice says Q cannot tell.
* ``rank`` (AntMaze): which ranker picks the skill that gets the ant furthest. At dataset
  states it executes *every* candidate of a served plan for H steps in MuJoCo and scores each
  ranker (min(Q1, Q2); V of the state decoder's ŝ_{t+H}; V of the real end state; the first
  prior sample; the oracle) by the path progress toward the goal of the skill it picks, with
  each score's Spearman correlation with progress (:mod:`diar_sim.checks.rank_antmaze`).
* ``q-latent`` (AntMaze): does Q use its latent, on the data themselves? On dataset windows with
  their own encoder latent: the rank correlation of the advantage min(Q1, Q2)(s, z) − V(s) with
  the path progress the window made, Q with the window's own latent against another window's,
  and V(s_{t+H}) − V(s_t) against progress, per band of distance to the goal; no server, no
  simulation (:mod:`diar_sim.checks.q_latent_antmaze`).
* ``demo-replay`` (kitchen): can the decoder policy redo a demonstration from its own latents?
  From D4RL's reset, closed loop in the eval env, a latent every H steps: the encoder's mean of the
  demonstration's own window k, or the VAE state prior's mean; the tasks each way completes
  (:mod:`diar_sim.checks.demo_replay_kitchen`).
* ``revaluation`` (kitchen): why Adaptive Revaluation's test fails as often as it does. Episodes
  in mode ``no_revaluation`` report V(s_now) and the plan's V(ŝ_{t+H}) at every step; the test's
  gap V(s_now) − V(ŝ_{t+H}) is split into V's progress along the skill (V(s_now) − V of the state
  the plan really reached) and the prediction's error as V sees it (V of the reached state − V of
  the decoder's ŝ_{t+H}); with the fraction of steps that would re-plan at several margins, by
  plan step, and V's rank correlation with the realised discounted reward-to-go
  (:mod:`diar_sim.checks.revaluation_kitchen`).
* ``margin``: Adaptive Revaluation's margin set offline. The server's test is replayed on the
  dataset's own H-step windows, each with its own encoder latent; a window is interrupted at a
  margin when the test fails at some step of it. Reports the interruption rate at margin 0 and
  the smallest margin at which at most a fraction α of the windows is interrupted, clamped at 0
  (:mod:`diar_sim.checks.margin`).
* ``value-map``: V(x, y, vx = vy = 0) on a grid over the maze, drawn as a heat-map PNG with the
  walls and the evaluation goal; reports whether V rises toward the goal (Spearman of the cells'
  mean V with minus their shortest-path distance to the goal cell). ``--maze antmaze-*`` does the
  same for an AntMaze bundle (29-dim observations) in D4RL's AntMaze frame: the ant standing at
  rest in its nominal pose (the env's ``qpos0``, zero velocities) with its torso moved to each
  grid point, and the goal at the mean of the evaluation goal's per-reset draws, whose square is
  drawn too (:mod:`diar_sim.checks.value_map_antmaze`).
* ``loss-curves``: runs the Rust CLI's ``diar plot RUN_DIR`` (the one implementation of the loss
  plots, ``RUN_DIR/plots/<stage>.png``) and copies the PNGs to ``--out`` as ``loss_<stage>.png``.
"""

from .cli import main
from .demo_replay_kitchen import demo_replay_kitchen
from .execute import execute_skill, held_flags
from .hold import hold_check
from .loss_curves import loss_curves
from .margin import calibrated_margin, margin_check
from .maze_paths import cell_distances, cell_of, goal_path_distances
from .q_latent_antmaze import q_latent_antmaze
from .rank_antmaze import rank_check_antmaze
from .revaluation_kitchen import revaluation_kitchen
from .ranks import average_ranks, spearman, spearman_with_ties
from .sampler import sampler_check
from .skill_replay import skill_replay
from .skill_replay_antmaze import antmaze_skill_replay
from .value_map import value_map
from .value_map_antmaze import value_map_antmaze

__all__ = [
    "antmaze_skill_replay", "average_ranks", "calibrated_margin", "cell_distances", "cell_of", "demo_replay_kitchen", "execute_skill",
    "goal_path_distances",
    "held_flags", "hold_check", "loss_curves", "main", "margin_check", "q_latent_antmaze", "rank_check_antmaze", "revaluation_kitchen", "sampler_check", "skill_replay", "spearman",
    "spearman_with_ties", "value_map", "value_map_antmaze",
]
