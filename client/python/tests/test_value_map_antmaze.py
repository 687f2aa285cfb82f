"""The value-map check on an AntMaze-shaped bundle (29-dim observations, D4RL's AntMaze frame)."""
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("mujoco")

from diar_sim.antmaze.env import AntMazeEnv  # noqa: E402
from diar_sim.antmaze.maps import get_map  # noqa: E402
from diar_sim.checks import cell_distances, value_map  # noqa: E402
from diar_sim.checks.cli import main  # noqa: E402
from diar_sim.checks.value_map_antmaze import antmaze_map, cell_grid, goal_region, standing_states  # noqa: E402
from diar_sim.model_np import Bundle  # noqa: E402

FIXTURE = Path(__file__).resolve().parents[3] / "tests" / "fixtures" / "bundles" / "tiny-antmaze"


def test_antmaze_value_map_draws_a_png_and_counts_the_reachable_cells(tmp_path):
    pytest.importorskip("matplotlib")
    import matplotlib.image

    out = tmp_path / "v.png"
    r = value_map(str(FIXTURE), "antmaze-umaze", str(out), resolution=4)
    img = matplotlib.image.imread(out)
    assert img.shape[0] > 100 and img.shape[1] > 100
    assert len(np.unique(img.reshape(-1, img.shape[-1]).round(3), axis=0)) > 20
    assert r["maze"] == "antmaze-umaze" and r["map"] == "U_MAZE_TEST"
    assert np.isfinite(r["v_min"]) and np.isfinite(r["v_max"]) and r["v_min"] <= r["v_max"]
    umaze = get_map("umaze")
    dist = cell_distances(umaze.grid, umaze.goal_cells[0])
    reachable = sum(np.isfinite(dist[c]) for c in umaze.open_cells)
    assert r["cells"] == reachable == 7
    # V at the goal is the network's value of the standing ant at the mean goal point (0.75, 8.75).
    b = Bundle(FIXTURE)
    env = AntMazeEnv("umaze")
    goal = goal_region(umaze)[2]
    np.testing.assert_allclose(goal, [0.75, 8.75])
    assert r["v_at_goal"] == pytest.approx(float(b.value(b.normalize(standing_states(env, goal)))))
    assert -1.0 <= r["spearman_v_vs_negative_path_distance"] <= 1.0


def test_grid_states_are_the_envs_observations_in_d4rls_frame():
    """The obs built for a grid point is what the env itself reports after set_state with the
    standing pose moved there, and the point lies in the cell the map's geometry says."""
    umaze = antmaze_map("antmaze-umaze-diverse-v2")
    assert umaze is get_map("U_MAZE_TEST")
    env = AntMazeEnv(umaze)
    xy, row, col = cell_grid(umaze, 4)
    k = (3 * 4 + 1, 2 * 4 + 3)  # a point in the goal-side row's cell (3, 2)
    assert (row[k], col[k]) == (3, 2) and umaze.xy_to_cell(xy[k]) == (3, 2)
    qpos = env.init_qpos.copy()
    qpos[:2] = xy[k]
    env.set_state(qpos, np.zeros(env.model.nv))
    np.testing.assert_array_equal(standing_states(env, xy)[k], env._obs())
    assert env.xy() == pytest.approx(xy[k]) and env.upright() == pytest.approx(1.0)
    # Every grid point lies in its own cell (row, col), and the grid spans the map's extent.
    cells = np.array([umaze.xy_to_cell(p) for p in xy.reshape(-1, 2)])
    np.testing.assert_array_equal(cells, np.stack([row.ravel(), col.ravel()], axis=-1))
    x0, x1, y0, y1 = umaze.extent()
    assert x0 < xy[..., 0].min() < xy[..., 0].max() < x1 and y0 < xy[..., 1].min() < xy[..., 1].max() < y1


def test_cli_value_map_antmaze(tmp_path, capsys):
    pytest.importorskip("matplotlib")
    import json

    out = tmp_path / "v.png"
    assert main(["value-map", "--bundle", str(FIXTURE), "--maze", "antmaze-umaze", "--out", str(out),
                 "--resolution", "2"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert out.exists() and r["cells"] == 7


def test_antmaze_maze_needs_an_antmaze_bundle(tmp_path):
    maze2d = FIXTURE.parent / "tiny-parity"
    with pytest.raises(ValueError, match="29-dim"):
        value_map(str(maze2d), "antmaze-umaze", str(tmp_path / "v.png"), resolution=2)


def test_value_map_of_an_action_level_bundle(tmp_path):
    """An IQL bundle has V but no skill model: the map draws its V (the shipped umaze IQL bundle's
    V rises toward the goal), and asking it for a skill says what is missing."""
    pytest.importorskip("matplotlib")
    iql = FIXTURE.parents[3] / "models" / "antmaze-umaze-diverse-iql"
    r = value_map(str(iql), "antmaze-umaze", str(tmp_path / "v.png"), resolution=2)
    assert r["cells"] == 7 and r["spearman_v_vs_negative_path_distance"] > 0.5
    b = Bundle(iql)
    assert b.is_action and b.horizon is None
    with pytest.raises(ValueError, match="action-level bundle"):
        b.state_prior(np.zeros(29))
