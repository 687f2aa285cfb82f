"""D4RL AntMaze evaluation env: geometry, goal formula, model, termination and score against
the fact sheet (``shared/research/antmaze_kitchen.md`` §1)."""

import warnings

import gymnasium
import mujoco
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import diar_sim  # noqa: F401  (registers the ids)
from diar_sim.antmaze import TASKS, antmaze_env_id, get_map, get_task, make_antmaze_env, register_antmaze_envs
from diar_sim.antmaze.ant_xml import ACTUATOR_JOINTS, JOINTS, ant_maze_xml
from diar_sim.antmaze.env import AntMazeEnv, normalized_score, sample_goal, success_score
from diar_sim.antmaze.maps import MAPS, d4rl_xy_to_rowcol

# fact sheet §1.3: goal ranges of the evaluation maps
GOAL_RANGES = {"umaze": ((0, 1.5), (8, 9.5)), "medium": ((20, 21.5), (20, 21.5)), "large": ((32, 33.5), (24, 25.5))}
MAZES = tuple(GOAL_RANGES)


def _name(m, obj, i):
    return mujoco.mj_id2name(m, obj, i)


# ---- geometry --------------------------------------------------------------------------------

def test_maps_as_the_fact_sheet_draws_them():
    assert get_map("umaze").rows == ("#####", "#R..#", "###.#", "#G..#", "#####")
    assert get_map("medium").rows[6] == "#...#.G#" and get_map("large").rows[7] == "#..#...#.G.#"
    sizes = {"umaze": (5, 5), "medium": (8, 8), "large": (9, 12)}
    goals = {"umaze": (3, 1), "medium": (6, 6), "large": (7, 9)}
    for maze, (h, w) in sizes.items():
        m = get_map(maze)
        assert (m.height, m.width) == (h, w) and m.goal_cells == (goals[maze],) and m.cells("R") == ((1, 1),)
        # the border is all wall
        assert m.grid[0].all() and m.grid[-1].all() and m.grid[:, 0].all() and m.grid[:, -1].all()
    # generation maps: same walls, the fact sheet's G cells
    gen_goals = {"U_MAZE": ((3, 1),), "BIG_MAZE": ((2, 6), (5, 1), (6, 5)),
                 "HARDEST_MAZE": ((1, 6), (3, 5), (3, 10), (5, 2), (7, 4), (7, 6), (7, 9))}
    for gen, test in (("U_MAZE", "U_MAZE_TEST"), ("BIG_MAZE", "BIG_MAZE_TEST"), ("HARDEST_MAZE", "HARDEST_MAZE_TEST")):
        np.testing.assert_array_equal(MAPS[gen].grid, MAPS[test].grid)
        assert MAPS[gen].goal_cells == gen_goals[gen]
    assert (6, 6) not in MAPS["BIG_MAZE"].goal_cells and (7, 9) in MAPS["HARDEST_MAZE"].goal_cells
    # multi-start cells: '.' and 'R', not 'G' nor walls
    big = MAPS["BIG_MAZE"]
    assert (1, 1) in big.start_cells and not set(big.goal_cells) & set(big.start_cells)
    assert len(big.start_cells) + len(big.goal_cells) == len(big.open_cells) == int((big.grid == 0).sum())


def test_cell_centres_and_extent():
    m = get_map("large")
    np.testing.assert_allclose(m.cell_center((1, 1)), [0, 0])
    np.testing.assert_allclose(m.cell_center((1, 2)), [4, 0])  # +x along the columns
    np.testing.assert_allclose(m.cell_center((2, 1)), [0, 4])  # +y along the rows
    for maze, c in (("umaze", (0, 8)), ("medium", (20, 20)), ("large", (32, 24))):
        np.testing.assert_allclose(get_map(maze).cell_center(get_map(maze).goal_cells[0]), c)
    assert m.extent() == (-6.0, 42.0, -6.0, 30.0)
    assert get_map("umaze").extent() == (-6.0, 14.0, -6.0, 14.0)
    assert get_map("medium").extent() == (-6.0, 26.0, -6.0, 26.0)
    for i in range(m.height):
        for j in range(m.width):
            assert m.xy_to_cell(m.cell_center((i, j)) + [1.9, -1.9]) == (i, j)


@pytest.mark.parametrize("maze", MAZES)
def test_wall_boxes_of_the_compiled_model(maze):
    """Every box geom of the MuJoCo model is a 4 x 4 x 2 m wall centred on a '#' cell at z = 1,
    one per '#', and nothing else is a box."""
    spec = get_map(maze)
    m = mujoco.MjModel.from_xml_string(ant_maze_xml(spec))
    boxes = [g for g in range(m.ngeom) if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX]
    want = {(4.0 * (j - 1), 4.0 * (i - 1)) for i, row in enumerate(spec.rows) for j, ch in enumerate(row) if ch == "#"}
    got = {tuple(np.round(m.geom_pos[g][:2], 9)) for g in boxes}
    assert got == want and len(boxes) == len(want) == int(spec.grid.sum())
    for g in boxes:
        np.testing.assert_allclose(m.geom_size[g], [2, 2, 1])
        assert m.geom_pos[g][2] == 1.0 and m.geom_bodyid[g] == 0
        assert m.geom_contype[g] == 1 and m.geom_conaffinity[g] == 1
    lo = np.min([m.geom_pos[g][:2] - 2 for g in boxes], axis=0)
    hi = np.max([m.geom_pos[g][:2] + 2 for g in boxes], axis=0)
    np.testing.assert_allclose([lo[0], hi[0], lo[1], hi[1]], spec.extent())


def test_d4rl_flooring_quirk():
    # (3, 3) is in the square of cell (2, 2) (centre (4, 4)); D4RL's _xy_to_rowcol says (1, 1)
    assert get_map("large").xy_to_cell((3.0, 3.0)) == (2, 2)
    assert d4rl_xy_to_rowcol((3.0, 3.0)) == (1, 1)
    assert d4rl_xy_to_rowcol((0.0, 0.0)) == (1, 1)
    assert d4rl_xy_to_rowcol((32.0, 24.0)) == (7, 9)
    assert d4rl_xy_to_rowcol((35.9, 27.9)) == (7, 9)
    assert d4rl_xy_to_rowcol((4.0, 8.0)) == (3, 2)


# ---- goal formula ------------------------------------------------------------------------------

@pytest.mark.parametrize("maze", MAZES)
def test_goal_formula_ranges(maze):
    (x0, x1), (y0, y1) = GOAL_RANGES[maze]
    g = np.array([sample_goal(get_map(maze), np.random.default_rng(s)) for s in range(3000)])
    assert g[:, 0].min() >= x0 and g[:, 0].max() <= x1 and g[:, 1].min() >= y0 and g[:, 1].max() <= y1
    # two one-sided uniform terms: mean offset 0.75, both ends of the range approached
    centre = np.array([x0, y0])
    np.testing.assert_allclose(g.mean(axis=0) - centre, [0.75, 0.75], atol=0.03)
    assert np.all(g.min(axis=0) - centre < 0.1) and np.all(centre + 1.5 - g.max(axis=0) < 0.1)


def test_goal_clamped_at_zero():
    # an open map whose only goal cell is the origin's left neighbour: x = -4 + U(0, 1.5) -> 0
    from diar_sim.antmaze.maps import AntMazeMap

    m = AntMazeMap("t", ("#####", "GR..#", "#####"))
    g = np.array([sample_goal(m, np.random.default_rng(s)) for s in range(100)])
    assert np.all(g[:, 0] == 0.0) and np.all(g[:, 1] >= 0)


def test_goal_seeding_and_redraw():
    env = make_antmaze_env("antmaze-large-diverse-v2", seed=3)
    goals = [env.reset()[1]["goal"] for _ in range(5)]
    assert len({tuple(g) for g in goals}) == 5  # re-drawn at every reset (v2 resets)
    other = make_antmaze_env("antmaze-large-diverse-v2", seed=3)
    np.testing.assert_array_equal([other.reset()[1]["goal"] for _ in range(5)], goals)  # same seed, same goals
    a = env.reset(seed=11)[1]["goal"]
    np.random.seed(0)  # the global RNG plays no part (unlike D4RL)
    b = env.reset(seed=11)[1]["goal"]
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(env.unwrapped.goal, b)
    assert not np.array_equal(env.reset(seed=12)[1]["goal"], a)
    # the same seed gives the same start state too
    o1, o2 = env.reset(seed=5)[0], env.reset(seed=5)[0]
    np.testing.assert_array_equal(o1, o2)


def test_reset_noise():
    env = AntMazeEnv("umaze", seed=0)
    q0 = env.init_qpos
    np.testing.assert_allclose(q0[:7], [0, 0, 0.75, 1, 0, 0, 0])
    qs, vs = [], []
    for _ in range(300):
        obs, _ = env.reset()
        mujoco.mj_forward(env.model, env.data)
        qs.append(env.data.qpos.copy())
        vs.append(env.data.qvel.copy())
    qs, vs = np.array(qs), np.array(vs)
    assert np.all(np.abs(qs - q0) <= 0.1) and np.all(np.abs(qs - q0).max(axis=0) > 0.09)
    assert abs(vs.std() - 0.1) < 0.01 and abs(vs.mean()) < 0.01


# ---- model -------------------------------------------------------------------------------------

def test_model_spaces_timing_actuators_and_joints():
    env = make_antmaze_env("antmaze-umaze-v2", seed=0)
    u = env.unwrapped
    m = u.model
    assert env.observation_space.shape == (29,) and env.action_space.shape == (8,)
    assert np.all(env.action_space.low == -1) and np.all(env.action_space.high == 1)
    assert m.opt.timestep == 0.02 and m.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4
    assert u.frame_skip == 5 and u.dt == pytest.approx(0.1)
    assert (m.nq, m.nv, m.nu) == (15, 14, 8)
    assert tuple(_name(m, mujoco.mjtObj.mjOBJ_JOINT, j) for j in range(1, 9)) == JOINTS
    # actuator k drives D4RL's k-th joint, ±30, gear 1
    assert ACTUATOR_JOINTS == ("hip_4", "ankle_4", "hip_1", "ankle_1", "hip_2", "ankle_2", "hip_3", "ankle_3")
    assert tuple(_name(m, mujoco.mjtObj.mjOBJ_JOINT, m.actuator_trnid[k, 0]) for k in range(8)) == ACTUATOR_JOINTS
    np.testing.assert_array_equal(m.actuator_ctrlrange, np.tile([-30.0, 30.0], (8, 1)))
    assert np.all(m.actuator_ctrllimited == 1) and np.all(m.actuator_gear[:, 0] == 1)
    ranges = {name: np.degrees(m.jnt_range[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)]) for name in JOINTS}
    for k in (1, 2, 3, 4):
        np.testing.assert_allclose(ranges[f"hip_{k}"], [-30, 30])
    for k in (1, 4):
        np.testing.assert_allclose(ranges[f"ankle_{k}"], [30, 70])
    for k in (2, 3):
        np.testing.assert_allclose(ranges[f"ankle_{k}"], [-70, -30])
    torso = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "torso_geom")
    assert m.geom_type[torso] == mujoco.mjtGeom.mjGEOM_SPHERE and m.geom_size[torso][0] == 0.25
    assert m.body_mass[m.geom_bodyid[torso]] == pytest.approx(5 * 4 / 3 * np.pi * 0.25**3)
    legs = [g for g in range(m.ngeom) if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE]
    assert len(legs) == 12 and all(m.geom_size[g][0] == 0.08 for g in legs)


def test_action_scaling_order_and_obs_layout():
    env = AntMazeEnv("umaze", seed=0)
    env.reset()
    a = np.array([0.5, 2.0, -3.0, 0.1, 0.0, -0.2, 1.0, -1.0])
    obs, *_ = env.step(a)
    np.testing.assert_allclose(env.data.ctrl, 30 * np.clip(a, -1, 1))  # NormalizedBoxEnv: 30 a, clipped
    np.testing.assert_array_equal(obs, np.concatenate([env.data.qpos, env.data.qvel]))
    # action k's torque lands on ACTUATOR_JOINTS[k]'s dof
    m = env.model
    for k, joint in enumerate(ACTUATOR_JOINTS):
        env.reset(seed=0)
        e = np.zeros(8)
        e[k] = 0.5
        env.data.ctrl[:] = 30 * e
        mujoco.mj_forward(m, env.data)
        dof = m.jnt_dofadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, joint)]
        f = env.data.qfrc_actuator.copy()
        assert f[dof] == pytest.approx(15.0) and np.count_nonzero(f) == 1


# ---- termination, truncation, score -------------------------------------------------------

def _settled_qpos(env) -> np.ndarray:
    env.reset(options={"qpos": env.init_qpos, "qvel": np.zeros(14)})
    for _ in range(30):
        env.step(np.zeros(8))
    return env.data.qpos.copy()


@pytest.mark.parametrize("maze", MAZES)
def test_reward_and_termination_radius(maze):
    env = AntMazeEnv(maze, seed=0)
    q = _settled_qpos(env)
    goal = env.reset()[1]["goal"]
    for offset, hit in ((0.0, True), (0.49, True), (0.51, False), (2.0, False)):
        d = -np.sqrt(0.5) * np.ones(2) * offset  # towards the cell centre: no leg touches a wall
        qq = q.copy()
        qq[:2] = goal + d
        env.reset(options={"qpos": qq, "qvel": np.zeros(14), "goal": goal})
        obs, r, term, trunc, info = env.step(np.zeros(8))
        assert np.linalg.norm(obs[:2] - goal) == pytest.approx(offset, abs=1e-3)  # a settled ant stays put
        assert (r, term, trunc, info["success"]) == ((1.0, True, False, True) if hit else (0.0, False, False, False))
        np.testing.assert_array_equal(info["goal"], goal)


@pytest.mark.parametrize("task,horizon", [("antmaze-umaze-v2", 700), ("antmaze-medium-diverse-v2", 1000)])
def test_truncation(task, horizon):
    env = make_antmaze_env(task, seed=0)
    assert env.spec.max_episode_steps == horizon
    env.reset()
    steps = 0
    while True:
        _, r, term, trunc, _ = env.step(np.zeros(8))
        steps += 1
        assert not term and r == 0.0
        if trunc:
            break
    assert steps == horizon


def test_flipped_ant_does_not_terminate():
    env = make_antmaze_env("antmaze-umaze-v2", seed=0)
    env.reset()
    qpos = env.unwrapped.init_qpos.copy()
    qpos[2], qpos[3:7] = 0.6, [0.0, 1.0, 0.0, 0.0]  # upside down (180 deg about x)
    env.reset(options={"qpos": qpos, "qvel": np.zeros(14)})
    rng = np.random.default_rng(0)
    for _ in range(100):
        obs, r, term, trunc, info = env.step(rng.uniform(-1, 1, 8))
        assert not term and not trunc
    assert info["upright"] < 0  # still on its back


def test_score_is_success_rate():
    assert success_score([1.0, 0.0, 1.0, 1.0]) == pytest.approx(75.0)
    assert success_score([0.0] * 10) == 0.0 and success_score([1.0] * 3) == 100.0
    assert normalized_score(1.0) == 100.0 and normalized_score(0.0) == 0.0
    assert AntMazeEnv("umaze").get_normalized_score(1.0) == 1.0
    with pytest.raises(ValueError):
        success_score([])


# ---- registration --------------------------------------------------------------------------

def test_registered_ids_pass_gymnasiums_checker():
    ids = register_antmaze_envs()
    for eid in ("antmaze-umaze-v2", "antmaze-umaze-diverse-v2", "antmaze-medium-diverse-v2", "antmaze-large-diverse-v2",
                "antmaze-medium-play-v2", "antmaze-large-play-v2"):
        assert f"diar_sim/{eid}" in ids and f"diar_sim/{eid}" in gymnasium.registry
    assert antmaze_env_id("antmaze-umaze-diverse") == "diar_sim/antmaze-umaze-diverse-v2"
    assert get_task("diar_sim/antmaze-large-diverse-v2").maze == "large" and len(TASKS) == 6
    for task in ("antmaze-umaze-v2", "antmaze-large-diverse-v2"):
        env = gymnasium.make(antmaze_env_id(task))
        assert isinstance(env.unwrapped, AntMazeEnv)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            check_env(env.unwrapped, skip_render_check=True)
        assert all("infinity" in str(w.message) for w in caught), [str(w.message) for w in caught]
    with pytest.raises(ValueError):
        get_task("antmaze-huge-v2")


def test_render_rgb_array():
    env = AntMazeEnv("umaze", seed=0, render_mode="rgb_array", width=64, height=64)
    env.reset()
    try:
        img = env.render()
    except Exception as exc:  # no OpenGL on this machine (MUJOCO_GL=egl/osmesa needed)
        pytest.skip(f"no OpenGL context: {type(exc).__name__}")
    assert img.shape == (64, 64, 3) and img.dtype == np.uint8
    env.close()
