"""D4RL kitchen in MuJoCo (diar_sim.kitchen): the constants against the fact sheet, the
observation layout and noise, D4RL's velocity-action integration, the completion rule and score
on scripted states, the registration, and the scripted demonstrator's skills."""

import gymnasium
import mujoco
import numpy as np
import pytest

import diar_sim  # noqa: F401  (registers the envs)
from diar_sim.kitchen import model as km
from diar_sim.kitchen.env import KitchenEnv
from diar_sim.kitchen.tasks import MKBL, MKLS, get_task, kitchen_env_id

FACT_SHEET_INDICES = {  # antmaze_kitchen.md §2.2
    "bottom burner": [11, 12], "top burner": [15, 16], "light switch": [17, 18], "slide cabinet": [19],
    "hinge cabinet": [20, 21], "microwave": [22], "kettle": [23, 24, 25, 26, 27, 28, 29],
}
FACT_SHEET_GOALS = {
    "bottom burner": [-0.88, -0.01], "top burner": [-0.92, -0.01], "light switch": [-0.69, -0.05],
    "slide cabinet": [0.37], "hinge cabinet": [0.0, 1.45], "microwave": [-0.75],
    "kettle": [-0.23, 0.75, 1.62, 0.99, 0.0, 0.0, -0.06],
}


def test_constants_are_the_fact_sheets():
    assert {k: list(v) for k, v in km.ELEMENT_INDICES.items()} == FACT_SHEET_INDICES
    assert {k: list(v) for k, v in km.ELEMENT_GOALS.items()} == FACT_SHEET_GOALS
    assert km.DT == pytest.approx(0.08) and km.FRAME_SKIP == 40 and km.ACT_AMP == 2.0
    assert km.BONUS_THRESH == 0.3 and km.MAX_EPISODE_STEPS == 280 and km.OBS_DIM == 60 and km.ACT_DIM == 9
    assert km.POS_NOISE_AMP.shape == (30,) and np.all(km.POS_NOISE_AMP[:9] == 0.1)
    assert np.max(km.NOISE_RATIO * km.POS_NOISE_AMP[9:]) == pytest.approx(0.01)
    m = km.load_model()
    assert (m.nq, m.nv, m.nu) == (30, 29, 9) and m.opt.timestep == pytest.approx(km.TIMESTEP)
    # the scene's joints sit at the fact sheet's qpos indices (the kettle's free joint last)
    assert [m.jnt_qposadr[m.joint(n).id] for n in ("knob_Joint_2", "knob_Joint_4", "light_switch",
                                                   "slide_cabinet", "microwave", "kettle")] == [11, 15, 17, 19, 22, 23]
    assert m.jnt_type[m.joint("kettle").id] == mujoco.mjtJoint.mjJNT_FREE


def test_tasks_and_registration():
    assert get_task("kitchen-complete").targets == MKLS == get_task("kitchen-partial-v0").targets
    assert get_task("diar_sim/kitchen-mixed-v0").targets == MKBL
    env = gymnasium.make(kitchen_env_id("kitchen-mixed"))
    try:
        assert env.spec.max_episode_steps == 280
        assert env.unwrapped.tasks == MKBL
        assert env.observation_space.shape == (60,) and env.action_space.shape == (9,)
    finally:
        env.close()
    with pytest.raises(ValueError, match="unknown kitchen task"):
        get_task("kitchen-hard")
    with pytest.raises(ValueError, match="unknown kitchen task"):
        KitchenEnv(tasks=("oven",))


def test_reset_observation_layout_and_noise():
    env = KitchenEnv()
    obs, info = env.reset(seed=3)
    assert obs.shape == (60,) and info["remaining"] == list(MKLS) and info["completed"] == []
    np.testing.assert_array_equal(env.data.qpos, km.INIT_QPOS)
    noise = obs[:30] - km.INIT_QPOS
    assert np.all(np.abs(noise) <= km.NOISE_RATIO * km.POS_NOISE_AMP + 1e-12)
    assert np.abs(noise[:9]).max() > 1e-4  # noisy, not the clean state
    goal = np.zeros(30)
    for t in MKLS:
        goal[FACT_SHEET_INDICES[t]] = FACT_SHEET_GOALS[t]
    np.testing.assert_array_equal(obs[30:], goal)
    again, _ = KitchenEnv().reset(seed=3)
    np.testing.assert_array_equal(obs, again)  # seeded


def test_action_is_a_velocity_integrated_from_the_noisy_observation():
    env = KitchenEnv()
    obs, _ = env.reset(seed=0)
    a = np.array([1.0, -1.0, 0.5, 0.0, 3.0, -0.25, 0.0, 1.0, -1.0])  # 3.0 is clipped to 1
    env.step(a)
    want = obs[:9] + np.clip(a, -1, 1) * 2.0 * 0.08
    want = np.clip(want, km.ROBOT_POS_BOUND[:, 0], km.ROBOT_POS_BOUND[:, 1])
    np.testing.assert_allclose(env.data.ctrl[:9], want, atol=1e-12)
    with pytest.raises(ValueError, match="finite"):
        env.step(np.full(9, np.nan))


def _place(env, element, value):
    env.data.qpos[list(km.ELEMENT_INDICES[element])] = value
    mujoco.mj_forward(env.model, env.data)


def test_completion_pays_once_per_task_in_any_order_and_ends_the_episode():
    env = KitchenEnv()
    env.reset(seed=0)
    hold = lambda: env.step(np.zeros(9))  # noqa: E731
    # light switch first (not the list's first), at distance 0.2: complete on the noisy observation
    _place(env, "light switch", np.array(FACT_SHEET_GOALS["light switch"]) + [0.2, 0.0])
    _, r, term, _, info = hold()
    assert r == 1.0 and not term and info["step_completions"] == ["light switch"]
    _place(env, "light switch", np.array(FACT_SHEET_GOALS["light switch"]) + [0.2, 0.0])
    _, r, *_ = hold()
    assert r == 0.0  # paid once
    # microwave at 0.35 from its goal: not complete; then at 0.25: complete
    _place(env, "microwave", -0.40)
    _, r, *_ = hold()
    assert r == 0.0
    _place(env, "microwave", -0.50)
    _place(env, "slide cabinet", 0.30)
    _, r, term, _, info = hold()
    assert r == 2.0 and not term and set(info["step_completions"]) == {"microwave", "slide cabinet"}
    _place(env, "kettle", FACT_SHEET_GOALS["kettle"])
    _, r, term, _, info = hold()
    assert r == 1.0 and term and info["remaining"] == []
    assert info["completed"] == ["light switch", "microwave", "slide cabinet", "kettle"]


def test_a_mixed_target_outside_complete_s_set_pays_only_in_mixed():
    for tasks, want in ((MKLS, 0.0), (MKBL, 1.0)):
        env = KitchenEnv(tasks=tasks)
        env.reset(seed=1)
        _place(env, "bottom burner", FACT_SHEET_GOALS["bottom burner"])
        _, r, *_ = env.step(np.zeros(9))
        assert r == want


def test_score_is_25_per_task():
    from diar_sim.evaluation.tasks import eval_task

    t = eval_task("kitchen-complete")
    assert (t.obs_dim, t.act_dim, t.horizon, t.terminates_at_goal) == (60, 9, 280, True)
    assert [t.normalized_score(k) for k in range(5)] == [0.0, 25.0, 50.0, 75.0, 100.0]
    assert t.first_reach_credit({"return": 3.0, "first_success_step": 17, "steps": 280}) == 3.0


def test_summarize_kitchen_first_reach_is_the_d4rl_score():
    from diar_sim.evaluation.scores import summarize

    eps = [{"seed": s, "return": r, "first_success_step": None if r == 0 else 40, "steps": 280 if r < 4 else 200,
            "replans": {}} for s in (0, 1) for r in (0.0, 2.0, 4.0, 3.0)]
    per_seed, overall = summarize("kitchen-mixed", eps)
    assert overall["normalized_score_mean"] == pytest.approx(56.25)
    assert overall["first_reach_score_mean"] == overall["normalized_score_mean"] and overall["first_reach_is_d4rl_score"]
    assert overall["tasks_completed_mean"] == 2.25 and overall["all_tasks_rate"] == 0.25
    assert overall["held_fraction_mean"] is None


@pytest.mark.parametrize("element", ["microwave", "kettle", "light switch", "slide cabinet", "bottom burner", "top burner"])
def test_each_scripted_skill_completes_its_subtask_from_the_reset_state(element):
    from diar_sim.kitchen.demos import run_demo

    d = run_demo((element,), np.random.default_rng(100))
    assert d.skill_reached == [True] and d.completed == [element]
    assert 20 < len(d) < 150
    assert np.all(np.abs(d.actions) <= 1.0)
    np.testing.assert_array_equal(d.observations[1:], d.next_observations[:-1])


def test_the_microwave_is_let_go_at_a_door_angle_not_by_the_stall_detector(monkeypatch):
    """The release must be a function of the state a policy sees: the door's angle within
    ``MICROWAVE_GOAL``, not "the door stopped moving for 6 steps" (the skill's fallback), which a
    Markov policy cannot observe (a decoder trained on stall-ended drives held the handle)."""
    from diar_sim.kitchen import skills as ks
    from diar_sim.kitchen.demos import run_demo
    from diar_sim.kitchen.generate import demo_rng

    ends = []
    drive = ks.Scene.drive_joint

    def recorded(self, joint, goal, *args):
        yield from drive(self, joint, goal, *args)
        ends.append(self.qpos(joint) <= goal)

    monkeypatch.setattr(ks.Scene, "drive_joint", recorded)
    done = [("microwave" in run_demo(("microwave",), demo_rng(0, i, "complete"), max_steps=110).completed)
            for i in range(8)]
    assert len(ends) == 8 and sum(ends) >= 7, ends
    assert all(done)


def test_complete_demonstrations_do_all_four_targets():
    """The kettle is pushed off its centre line (a centred push turned it past the threshold in
    a quarter of the demonstrations): the complete data's demonstrations all do their four tasks."""
    from diar_sim.kitchen.demos import run_demo
    from diar_sim.kitchen.generate import demo_rng

    for i in range(4, 8):  # the centred push turned the kettle too far in demonstrations 4, 6 and 7
        d = run_demo(MKLS, demo_rng(0, i, "complete"))
        assert d.completed == list(MKLS), (i, d.completed)
        assert len(d) < 320


def test_reference_score_runs_the_demonstrator_under_the_eval_protocol():
    from diar_sim.kitchen.reference import kitchen_reference_score

    r = kitchen_reference_score("kitchen-mixed", episodes=1, seed=2)
    assert r["env_id"] == "kitchen-mixed-v0" and r["targets"] == list(MKBL) and r["episodes"] == 1
    assert r["normalized_score"] == 25 * r["tasks_completed_mean"] and r["normalized_score"] in (0, 25, 50, 75, 100)
    assert r["tasks_completed_mean"] >= 3  # the scripted skills do mixed's targets too
    assert r["steps_p50"] <= 280


def test_a_demonstration_stops_when_the_eval_env_terminates():
    from diar_sim.kitchen.demos import run_demo

    env = KitchenEnv(tasks=("light switch",))
    d = run_demo(("light switch", "slide cabinet"), np.random.default_rng(100), env=env)
    assert d.rewards.sum() == 1.0 and d.rewards[-1] == 1.0  # ended on the step that completed it
    assert len(d.skill_steps) == 1
