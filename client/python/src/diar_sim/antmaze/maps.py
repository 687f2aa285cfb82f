"""D4RL AntMaze maps, the D4RL frame, and the wall boxes built from a map.

Maps (fact sheet ``antmaze_kitchen.md`` §1.2): one string per row, ``#`` wall, ``.`` free,
``R`` start, ``G`` goal. The evaluation maps (``*_TEST``) have one G each; the generation maps
(used to collect data) have the same walls and other G marks.

The frame (D4RL's, *not* gymnasium-robotics'; all lengths in metres)
--------------------------------------------------------------------
* One cell is ``CELL_SIZE`` = 4 m (D4RL's ``maze_size_scaling=4.0``).
* The centre of cell ``(i, j)`` (row ``i``, column ``j``) is ``(x, y) = (4 (j - 1), 4 (i - 1))``:
  ``+x`` follows the column index, ``+y`` follows the row index, and the origin is the centre of
  the start cell ``(1, 1)`` (D4RL subtracts the R cell's position from every block).
* A wall cell is a box with half-sizes ``(2, 2, 1)`` centred at ``(x, y, 1)``: 4 x 4 x 2 m.
* So an ``H x W`` map spans ``x in [-6, 4 W - 6]``, ``y in [-6, 4 H - 6]``; large (9 x 12):
  ``x in [-6, 42]``, ``y in [-6, 30]``.

D4RL's ``_xy_to_rowcol`` floors instead of rounding (:func:`d4rl_xy_to_rowcol`); only D4RL's
data-collection planner uses it. Geometry here always uses :meth:`AntMazeMap.cell_center`.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

#: Side of one maze cell in metres (D4RL ``maze_size_scaling``).
CELL_SIZE = 4.0
#: Half-sizes (x, y, z) of a wall box in metres, and the z of its centre.
WALL_HALF_SIZE = (2.0, 2.0, 1.0)
WALL_Z = 1.0
#: The cell whose centre is the frame's origin (D4RL's R cell in every AntMaze map).
ORIGIN_CELL = (1, 1)

# ---- evaluation maps (one G: the evaluation goal) ------------------------------------------
U_MAZE_TEST = (
    "#####",
    "#R..#",
    "###.#",
    "#G..#",
    "#####",
)
BIG_MAZE_TEST = (
    "########",
    "#R.##..#",
    "#..#...#",
    "##...###",
    "#..#...#",
    "#.#..#.#",
    "#...#.G#",
    "########",
)
HARDEST_MAZE_TEST = (
    "############",
    "#R...#.....#",
    "#.##.#.#.#.#",
    "#......#...#",
    "#.####.###.#",
    "#..#.#.....#",
    "##.#.#.#.###",
    "#..#...#.G.#",
    "############",
)

# ---- generation maps (same walls; the G cells are the data's commanded-goal cells) ---------
# The fact sheet gives the G cells; R at (1, 1) is inferred (it must be there for the frame to
# be the same as the evaluation maps').
U_MAZE = U_MAZE_TEST
BIG_MAZE = (
    "########",
    "#R.##..#",
    "#..#..G#",
    "##...###",
    "#..#...#",
    "#G#..#.#",
    "#...#G.#",
    "########",
)
HARDEST_MAZE = (
    "############",
    "#R...#G....#",
    "#.##.#.#.#.#",
    "#....G.#..G#",
    "#.####.###.#",
    "#.G#.#.....#",
    "##.#.#.#.###",
    "#..#G.G#.G.#",
    "############",
)


@dataclass(frozen=True)
class AntMazeMap:
    """One maze layout in D4RL's AntMaze frame (see module doc)."""

    name: str
    rows: tuple[str, ...]

    def __post_init__(self):
        if len({len(r) for r in self.rows}) != 1 or set("".join(self.rows)) - set("#.RG"):
            raise ValueError(f"map {self.name!r}: rows must have one length and only '#.RG'")
        if self.cells("R") != (ORIGIN_CELL,):
            raise ValueError(f"map {self.name!r}: exactly one R, at {ORIGIN_CELL}")

    @property
    def height(self) -> int:
        return len(self.rows)

    @property
    def width(self) -> int:
        return len(self.rows[0])

    @cached_property
    def grid(self) -> np.ndarray:
        """(H, W) int8, 1 = wall, 0 = not a wall."""
        return np.array([[ch == "#" for ch in row] for row in self.rows], dtype=np.int8)

    def cells(self, marks: str) -> tuple[tuple[int, int], ...]:
        """(row, col) cells whose mark is one of ``marks``, in row-major order."""
        return tuple((i, j) for i, row in enumerate(self.rows) for j, ch in enumerate(row) if ch in marks)

    @property
    def wall_cells(self) -> tuple[tuple[int, int], ...]:
        return self.cells("#")

    @property
    def goal_cells(self) -> tuple[tuple[int, int], ...]:
        return self.cells("G")

    @property
    def open_cells(self) -> tuple[tuple[int, int], ...]:
        """Every cell that is not a wall (R and G included)."""
        return self.cells(".RG")

    @property
    def start_cells(self) -> tuple[tuple[int, int], ...]:
        """D4RL's multi-start cells: the map-array zeros, i.e. ``.`` and ``R`` (G cells excluded)."""
        return self.cells(".R")

    @staticmethod
    def cell_center(cell) -> np.ndarray:
        """Centre (x, y) in metres of cell(s) ``(i, j)``: ``(4 (j - 1), 4 (i - 1))``. (..., 2) -> (..., 2)."""
        c = np.asarray(cell, dtype=np.float64)
        return np.stack([CELL_SIZE * (c[..., 1] - ORIGIN_CELL[1]), CELL_SIZE * (c[..., 0] - ORIGIN_CELL[0])], axis=-1)

    def wall_boxes(self) -> list[tuple[str, np.ndarray, np.ndarray]]:
        """One ``(name, centre (3,), half_size (3,))`` per wall cell, metres; name ``block_i_j``."""
        half = np.array(WALL_HALF_SIZE)
        return [(f"block_{i}_{j}", np.append(self.cell_center((i, j)), WALL_Z), half) for i, j in self.wall_cells]

    def extent(self) -> tuple[float, float, float, float]:
        """Outer bounds ``(x_min, x_max, y_min, y_max)`` of the walls, metres."""
        lo = self.cell_center((0, 0)) - CELL_SIZE / 2
        hi = self.cell_center((self.height - 1, self.width - 1)) + CELL_SIZE / 2
        return float(lo[0]), float(hi[0]), float(lo[1]), float(hi[1])

    def xy_to_cell(self, xy) -> tuple[int, int]:
        """The cell (i, j) whose square contains ``xy`` (rounding to the nearest centre)."""
        x, y = np.asarray(xy, dtype=np.float64)
        return int(np.floor(y / CELL_SIZE + 0.5)) + ORIGIN_CELL[0], int(np.floor(x / CELL_SIZE + 0.5)) + ORIGIN_CELL[1]


def d4rl_xy_to_rowcol(xy) -> tuple[int, int]:
    """D4RL's ``_xy_to_rowcol`` quirk: ``(int(1 + y / 4), int(1 + x / 4))``, a floor (truncation
    toward zero) instead of a rounding, so its cells are shifted half a cell (+x, +y) from the wall
    geometry. x and y are first clamped at >= 0 (D4RL clamps at 1e-4, which gives the same cells;
    the clamp is in D4RL's ``maze_env.py`` but not in the fact sheet): without it the start cell's
    lower-left quarter would map onto the border wall (0, 0). Only D4RL's data-collection planner
    uses it (:mod:`diar_sim.antmaze.generate`)."""
    x, y = (max(float(v), 0.0) for v in np.asarray(xy, dtype=np.float64)[:2])
    return int(1 + y / CELL_SIZE), int(1 + x / CELL_SIZE)


MAPS: dict[str, AntMazeMap] = {
    m.name: m
    for m in (
        AntMazeMap("U_MAZE_TEST", U_MAZE_TEST),
        AntMazeMap("BIG_MAZE_TEST", BIG_MAZE_TEST),
        AntMazeMap("HARDEST_MAZE_TEST", HARDEST_MAZE_TEST),
        AntMazeMap("U_MAZE", U_MAZE),
        AntMazeMap("BIG_MAZE", BIG_MAZE),
        AntMazeMap("HARDEST_MAZE", HARDEST_MAZE),
    )
}

#: maze size -> (evaluation map, generation map)
MAZE_MAPS: dict[str, tuple[str, str]] = {
    "umaze": ("U_MAZE_TEST", "U_MAZE"),
    "medium": ("BIG_MAZE_TEST", "BIG_MAZE"),
    "large": ("HARDEST_MAZE_TEST", "HARDEST_MAZE"),
}


def get_map(name: str) -> AntMazeMap:
    """A map by its D4RL name (``"HARDEST_MAZE_TEST"``) or by maze size (``"large"``: the eval map)."""
    if name in MAZE_MAPS:
        name = MAZE_MAPS[name][0]
    try:
        return MAPS[name]
    except KeyError:
        raise ValueError(f"unknown AntMaze map {name!r}; choose one of {sorted(MAPS) + sorted(MAZE_MAPS)}") from None
