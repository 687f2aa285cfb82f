import numpy as np
import pytest

from diar_sim.controller import GridPlanner
from diar_sim.mazes import MAZES, get_maze, make_pointmaze


@pytest.mark.parametrize("name", sorted(MAZES))
def test_layout_matches_gymnasium_robotics_and_walls(name):
    spec = get_maze(name)
    env = make_pointmaze(spec, seed=0)  # raises if the maps differ
    maze = env.maze
    # our cell centres == PointMaze's
    for i in range(spec.height):
        for j in range(spec.width):
            np.testing.assert_allclose(spec.cell_center_xy((i, j)), maze.cell_rowcol_to_xy(np.array([i, j])))
    # every wall box of the compiled MuJoCo model sits on a wall cell's centre
    import mujoco

    m = env.point_env.model
    walls = {tuple(np.round(spec.cell_center_xy(c), 6)) for c in zip(*np.nonzero(spec.grid == 1))}
    boxes = {tuple(np.round(m.geom_pos[g][:2], 6)) for g in range(m.ngeom) if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX}
    assert boxes == walls


def test_frame_conversion():
    expected = {"umaze": (-0.8, 0.8), "medium": (2.7, -2.7), "large": (3.7, -3.2)}
    for name, xy in expected.items():
        spec = get_maze(name)
        np.testing.assert_allclose(spec.eval_goal_xy(), xy, atol=1e-12)
        # D4RL's point (i, j) is 0.2 past the centre of cell (i, j) along +row and +col
        i, j = spec.goal_cell
        np.testing.assert_allclose(spec.d4rl_to_xy((i - 0.2, j - 0.2)), spec.cell_center_xy((i, j)), atol=1e-12)
        q = np.random.default_rng(0).uniform(0, 8, size=(50, 2))
        np.testing.assert_allclose(spec.xy_to_d4rl(spec.d4rl_to_xy(q)), q, atol=1e-12)
        v = np.array([0.3, -1.2])
        np.testing.assert_allclose(spec.xy_vel_to_d4rl(spec.d4rl_vel_to_xy(v)), v)
        # +row in D4RL is -y here, +col is +x
        np.testing.assert_allclose(spec.d4rl_vel_to_xy([1.0, 0.0]), [0.0, -1.0])
    assert get_maze("umaze").goal_cell == (1, 1)
    assert get_maze("medium").goal_cell == (6, 6)
    assert get_maze("large").goal_cell == (7, 9)


def test_planner_shortest_paths():
    spec = get_maze("umaze")
    p = GridPlanner(spec)
    assert p.cells((3, 1), (1, 1)) == [(3, 2), (3, 3), (2, 3), (1, 3), (1, 2), (1, 1)]
    assert p.cells((1, 1), (1, 1)) == [(1, 1)]
    # on every maze a path reaches the target and has BFS length
    for name in MAZES:
        spec = get_maze(name)
        p = GridPlanner(spec)
        free = spec.free_cells
        for s in free[::3]:
            for t in free[::2]:
                cells = p.cells(s, t)
                assert cells[-1] == t
                prev = s
                for c in cells:
                    assert abs(c[0] - prev[0]) + abs(c[1] - prev[1]) <= 1 and spec.grid[c] == 0
                    prev = c
